"""The light field as one multi-part OpenEXR file: one part per projector image, with its pose.

Part order
----------
Part ``k`` holds projector ``views[k]``: with the default ``views`` (the whole display) part ``k``
is projector ``k``, left to right (``x`` increasing). The part is named ``proj_NN`` after its
projector index (zero-padded to two digits, more if the display has more than 100 projectors) and
its ``view`` attribute (OpenEXR's multi-part multi-view convention) carries the same name; OpenEXR
takes the *first* part as the default view, which is the leftmost written projector. The
**central view** is the projector nearest the screen's vertical mid-line (smallest ``|C_x|`` of
:attr:`Projector.position`, the lower index on a tie: ``(N - 1) // 2`` for a symmetric row of
``N``, 35 for ``holovizio72``); every part names it in ``lfsim.central_view``, so it is part
``views.index(central)`` when it was written. Each part holds that projector's image as the
channels ``R, G, B, A`` (premultiplied, linear Rec. 709, rows top first: pixel ``(i, j)`` is
``image[j, i]``, as :class:`.rays.RayBatch` orders lanes).

Standard attributes (OpenEXR "Standard Attributes", read by any EXR tool)
------------------------------------------------------------------------
==================================  =====================================================
``worldToCamera``                   M44f, display metres -> the projector's camera space
``worldToNDC``                      M44f, display metres -> normalised device coordinates
``screenWindowCenter``              V2f, centre of the off-axis frustum on the ``z = 1`` plane
``screenWindowWidth``               float, its width ``r - l`` (tangents)
``pixelAspectRatio``                float, pixel width / height on the screen (4/3 for the
                                    reference display's 2 x 1.5 mm pixels), so the window's
                                    height derived from it is exactly ``t - b``
``chromaticities``                  Chromaticities, CIE xy of linear Rec. 709 primaries and
                                    D65 white (:data:`REC709_CHROMATICITIES`)
``software``                        string, ``lfsim <version>``
==================================  =====================================================

What the camera attributes describe. A projector is written as a pinhole camera at its unfolded
centre ``C`` (:attr:`Projector.position`) looking along ``+z`` (towards the screen and the
viewers), image plane parallel to the screen, with the off-axis frustum ``[l, r] x [b, t]``
(:attr:`Projector.frustum`: the unfolded image :attr:`Projector.image_range` ``x [-H/2, H/2]`` on
the screen plane, seen from ``C``). Camera space, as OpenEXR defines it: origin at ``C``, ``+x``
towards increasing pixel column, ``+y`` up, ``+z`` the viewing direction (points in front of the
projector have ``z > 0``); with the identity :attr:`Projector.orientation` it is display space
shifted by ``-C``. (A rear projector's image is the mirror image of what a camera at ``C`` would
record, so this matrix is a proper rotation where a front camera's would flip an axis.) NDC is
RenderMan's: ``(0, 0)`` the upper-left corner of the display window, ``(1, 1)`` its lower-right
one, so pixel ``(i, j)``'s centre is at ``((i + 1/2) / n_x, (j + 1/2) / n_y)``; NDC ``z`` is
``1 / z_camera`` (1/m), which keeps the matrix invertible. Matrices follow Imath's convention:
row vectors, ``[x, y, z, 1] @ M``, then divide by the fourth component
(:func:`camera_matrices` derives them).

These attributes describe only the *direct* part of a mirror-split projector (SPEC §1,
:mod:`.projectors`): a pixel whose unfolded beam passes a side mirror (``fold`` with ``m != 0``)
reaches the screen from the mirror image ``E'`` of ``C``, not along the pinhole ray; the pinhole
model still gives its *unfolded* screen point :meth:`Projector.unfolded_point`, and the mirror
fold ``x -> (-1)^m (x - m W)`` maps that onto the real screen point. For the exact per-pixel
model read the ``lfsim.*`` attributes (``lfsim.display`` rebuilds every
:meth:`Projector.pixel_centres`).

lfsim attributes (numbers as typed EXR attributes, tables as JSON, never ``repr()``)
------------------------------------------------------------------------------------
==================================  =====================================================
``view``                            the part name (EXR's standard multi-view attribute)
``lfsim.projector.index``           int, projector index
``lfsim.projector.position``        V3d, centre of projection ``E`` (m; virtual if mirrored)
``lfsim.projector.physical``        V3d, where the hardware sits (m)
``lfsim.projector.orientation``     M33d, projector -> display rotation (columns right, up,
                                    forward)
``lfsim.projector.frustum_x``       V2d, off-axis frustum ``(left, right)`` tangents
``lfsim.projector.frustum_y``       V2d, ``(bottom, top)`` tangents
``lfsim.projector.lens_fov_deg``    V2d, horizontal and vertical lens field of view (deg)
``lfsim.projector.resolution``      V2i, ``(n_x, n_y)`` of the image (the file's, which may
                                    be a preview resolution, not the display's)
``lfsim.projector.mirrored``        int, 1 if the light reaches the screen via a side mirror
``lfsim.central_view``              int, projector index of the central view (above)
``lfsim.display``                   string, the whole :class:`.Display` as JSON
                                    (:meth:`Display.to_dict`); the authoritative copy
``lfsim.display.observer``          V3d, the virtual observer ``V`` (m)
``lfsim.display.h``                 float, Eq. 1's ``h`` (EXR floats are 32-bit: the exact
                                    value is in the JSON)
``lfsim.render``                    string, JSON of the :class:`.provenance.RenderRecord`
                                    (placement, transfer function control points, renderer
                                    settings, store path and digest, lfsim version), if given
``lfsim.extra``                     string, JSON of the caller's ``extra`` dict, if any
==================================  =====================================================

A reader gets a one-line :class:`LfsimError` for a file that lacks these attributes, holds JSON
that does not parse, or a projector index that is not an integer of the display.

Pixels are stored as float32 (``dtype='float32'``, the default: bit-exact round trip) or half
(``dtype='float16'``: half the size, 11-bit mantissa, values above 65504 are refused). Files are
written to a temporary name in the target folder and renamed, so a failed write leaves nothing.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from .. import _atomic
from ..errors import LfsimError
from .display import Display
from .provenance import HEADER, RenderRecord

_DTYPES = {"float32": np.float32, "float16": np.float16}
_HALF_MAX = float(np.finfo(np.float16).max)

#: CIE 1931 xy of the Rec. 709 primaries and its D65 white (ITU-R BT.709-6, items 1.3 and 1.4), in
#: the order of EXR's ``chromaticities`` attribute: red x, y, green x, y, blue x, y, white x, y
REC709_CHROMATICITIES = (0.640, 0.330, 0.300, 0.600, 0.150, 0.060, 0.3127, 0.3290)


def central_view(display: Display) -> int:
    """Projector index of the display's central view: smallest ``|C_x|`` (lower index on a tie)."""
    x = np.array([abs(p.position[0]) for p in display.projectors])
    return int(np.flatnonzero(np.isclose(x, x.min(), rtol=0.0, atol=1e-12))[0])


def camera_matrices(projector, width: int, height: int) -> dict:
    """The standard EXR camera attributes of ``projector``'s image of ``width`` x ``height``.

    Derivation (module docstring for the conventions). Camera space: ``q = (p - C) R`` for a
    display point ``p`` (row vector), ``R`` = :attr:`Projector.orientation` (columns right, up,
    forward), so ``worldToCamera = [[R, 0], [-C R, 1]]``. The frustum ``[l, r] x [b, t]`` holds
    tangents ``q_x / q_z``, ``q_y / q_z``; NDC (``y`` down) is

        ndc_x = (q_x / q_z - l) / (r - l),    ndc_y = (t - q_y / q_z) / (t - b),

    i.e. with ``w = q_z`` the homogeneous rows ``(q_x - l q_z) / (r - l)``,
    ``(t q_z - q_y) / (t - b)``, ``1`` (NDC ``z = 1 / q_z``) and ``q_z``: a projection matrix
    ``P`` with ``worldToNDC = worldToCamera P`` (both in Imath's row-vector form).

    Returns ``{'worldToCamera', 'worldToNDC'}`` (4x4 float32), ``screenWindowCenter`` (2,
    float32), ``screenWindowWidth`` and ``pixelAspectRatio`` (float).
    """
    l, r, b, t = projector.frustum
    rot = np.asarray(projector.orientation, dtype=np.float64)
    c = np.asarray(projector.position, dtype=np.float64)
    w2c = np.eye(4)
    w2c[:3, :3], w2c[3, :3] = rot, -c @ rot
    proj = np.zeros((4, 4))                        # row-vector form: out = q @ proj
    proj[0, 0], proj[2, 0] = 1.0 / (r - l), -l / (r - l)
    proj[1, 1], proj[2, 1] = -1.0 / (t - b), t / (t - b)
    proj[3, 2] = 1.0                               # NDC z = 1 / q_z
    proj[2, 3] = 1.0                               # w = q_z
    return {"worldToCamera": w2c.astype(np.float32),
            "worldToNDC": (w2c @ proj).astype(np.float32),
            "screenWindowCenter": np.array([(l + r) / 2, (b + t) / 2], dtype=np.float32),
            "screenWindowWidth": float(r - l),
            "pixelAspectRatio": float(((r - l) / width) / ((t - b) / height))}


def part_name(index: int, count: int) -> str:
    """``proj_07``: the part name of projector ``index`` of a ``count``-projector display."""
    return f"proj_{index:0{max(2, len(str(count - 1)))}d}"


def write_lightfield(path: str | Path, images, display: Display, views: Sequence[int] | None = None,
                     *, render: RenderRecord | None = None, extra: dict[str, Any] | None = None,
                     dtype: str = "float32") -> Path:
    """Write projector images as a multi-part EXR, atomically.

    Parameters
    ----------
    path : str or Path
        Output file (conventionally ``*.exr``); replaced if it exists.
    images : array_like, shape (n_views, H, W, 4)
        Premultiplied linear RGBA of each view, rows top first. Must be finite.
    display : Display
        The display the images were rendered for.
    views : sequence of int, optional
        Projector index of each image (default ``0 .. n_views-1``, which must then equal the
        display's projector count).
    render : RenderRecord, optional
        How the images were rendered (:mod:`.provenance`), stored as ``lfsim.render``; what
        ``lfsim observe`` needs to compare them with ideal views.
    extra : dict, optional
        Further JSON-serialisable metadata (backend, frame count) stored in every part.
    dtype : {'float32', 'float16'}
        Pixel type in the file.

    Returns
    -------
    Path
        ``path``.
    """
    import OpenEXR

    from .. import __version__

    images, views = _check_images(images, display, views, dtype)
    extra_json = _extra_json(extra)
    display_json = json.dumps(display.to_dict(), sort_keys=True)
    common = {"chromaticities": REC709_CHROMATICITIES, "software": f"lfsim {__version__}",
              "lfsim.central_view": central_view(display)}
    parts = []
    for k, view in enumerate(views):
        header = _part_header(display, view, images.shape[2], images.shape[1], display_json)
        header.update(common)
        header.update(compression=OpenEXR.ZIP_COMPRESSION, type=OpenEXR.scanlineimage)
        if extra_json is not None:
            header["lfsim.extra"] = extra_json
        if render is not None:
            header[HEADER] = render.to_json()
        name = part_name(view, display.projector_count)
        parts.append(OpenEXR.Part(header, {"RGBA": np.ascontiguousarray(images[k])}, name=name))
    path = Path(path)
    _atomic.atomic_write(path, lambda t: OpenEXR.File(parts).write(str(t)), need_bytes=images.nbytes)
    return path


def read_lightfield(path: str | Path) -> tuple[np.ndarray, Display, list[int], list[dict]]:
    """Read a file written by :func:`write_lightfield`.

    Returns
    -------
    images : ndarray, shape (n_views, H, W, 4)
        RGBA in the file's pixel type (float32 or float16).
    display : Display
        Rebuilt from the ``lfsim.display`` JSON of the first part.
    views : list of int
        Projector index of each image.
    headers : list of dict
        The raw header of each part (OpenEXR's attribute values).
    """
    import OpenEXR

    path = Path(path)
    if not path.is_file():
        raise LfsimError(f"light-field file {path} not found")
    try:
        f = OpenEXR.File(str(path))
    except Exception as e:  # OpenEXR raises plain RuntimeError on corrupt files
        raise LfsimError(f"{path}: not a readable OpenEXR file ({e})") from None
    headers = [dict(p.header) for p in f.parts]
    if not headers or any("lfsim.display" not in h for h in headers):
        raise LfsimError(f"{path}: not an lfsim light field (a part lacks 'lfsim.display'); "
                         "write it with lfsim.display_model.exr.write_lightfield")
    display = Display.from_dict(_json(headers[0]["lfsim.display"], path, "lfsim.display"),
                                source=str(path))
    views = [_index(h, display, path) for h in headers]
    images = np.stack([_rgba(p, path) for p in f.parts])
    return images, display, views, headers


def read_render_record(path: str | Path, headers: list[dict]) -> RenderRecord:
    """The :class:`RenderRecord` in ``headers`` (from :func:`read_lightfield` of ``path``); a file
    written without one is an :class:`LfsimError`."""
    if HEADER not in headers[0]:
        raise LfsimError(f"{path}: no {HEADER} header (placement, transfer function, store): it "
                         "was not written by lfsim lightfield; re-render it, or give --store "
                         "and --display to observe and render the light field there")
    return RenderRecord.from_json(headers[0][HEADER], str(path))


# -- helpers ---------------------------------------------------------------------------------
def _json(text, path: Path, key: str):
    try:
        return json.loads(text)
    except (TypeError, ValueError) as e:
        raise LfsimError(f"{path}: the {key} header is not valid JSON ({e}); re-write the "
                         "file with lfsim.display_model.exr.write_lightfield") from None


def _index(header: dict, display: Display, path: Path) -> int:
    v = header.get("lfsim.projector.index")
    if not isinstance(v, (int, np.integer)) or isinstance(v, bool) \
            or not 0 <= v < display.projector_count:
        raise LfsimError(f"{path}: part {header.get('name', '?')!r} has projector index {v!r}; "
                         f"expected an integer in [0, {display.projector_count - 1}]")
    return int(v)


def _check_images(images, display: Display, views, dtype: str) -> tuple[np.ndarray, list[int]]:
    """Validate shape, view list and values; return the images in the file's dtype."""
    if dtype not in _DTYPES:
        raise LfsimError(f"dtype must be one of {', '.join(_DTYPES)} (got {dtype!r})")
    a = np.asarray(images)
    if a.ndim != 4 or a.shape[-1] != 4 or min(a.shape) < 1:
        raise LfsimError(f"images must have shape (n_views, H, W, 4) RGBA (got {a.shape})")
    n = display.projector_count
    if views is None and a.shape[0] != n:
        raise LfsimError(f"got {a.shape[0]} images for a display of {n} projectors; pass one "
                         "image per projector or the views they show")
    views = list(range(n)) if views is None else [int(v) for v in views]
    if len(views) != a.shape[0]:
        raise LfsimError(f"got {a.shape[0]} images for {len(views)} views; pass one image per view")
    if any(v < 0 or v >= n for v in views) or len(set(views)) != len(views):
        raise LfsimError(f"views must be distinct projector indices in [0, {n - 1}] (got {views})")
    bad = ~np.isfinite(a)
    if bad.any():
        k = int(np.argwhere(bad)[0, 0])
        raise LfsimError(f"images contain {int(bad.sum())} NaN/inf values (first in view "
                         f"{views[k]}); fix the renderer output before writing")
    if dtype == "float16" and np.abs(a).max() > _HALF_MAX:
        raise LfsimError(f"values up to {np.abs(a).max():.3g} exceed the half-float range "
                         f"({_HALF_MAX:g}); write with dtype='float32'")
    return a.astype(_DTYPES[dtype], copy=False), views


def _part_header(display: Display, view: int, width: int, height: int, display_json: str) -> dict:
    p = display.projectors[view]
    l, r, b, t = p.frustum
    return {
        **camera_matrices(p, width, height),
        "view": part_name(view, display.projector_count),
        "lfsim.projector.index": int(view),
        "lfsim.projector.position": np.array(p.position, dtype=np.float64),
        "lfsim.projector.physical": np.array(p.physical_position, dtype=np.float64),
        "lfsim.projector.orientation": np.asarray(p.orientation, dtype=np.float64),
        "lfsim.projector.frustum_x": np.array([l, r], dtype=np.float64),
        "lfsim.projector.frustum_y": np.array([b, t], dtype=np.float64),
        "lfsim.projector.lens_fov_deg": np.array(p.lens_fov_deg, dtype=np.float64),
        "lfsim.projector.resolution": np.array([width, height], dtype=np.int32),
        "lfsim.projector.mirrored": int(p.mirrored),
        "lfsim.display": display_json,
        "lfsim.display.observer": np.asarray(display.observer, dtype=np.float64),
        "lfsim.display.h": float(display.h),
    }


def _extra_json(extra) -> str | None:
    if extra is None:
        return None
    if not isinstance(extra, dict):
        raise LfsimError(f"extra must be a dict of JSON-serialisable values "
                         f"(got {type(extra).__name__})")
    try:
        return json.dumps(extra, sort_keys=True)
    except (TypeError, ValueError) as e:
        raise LfsimError(f"extra must be JSON-serialisable ({e}); "
                         "convert arrays with .tolist()") from None


def _rgba(part, path: Path) -> np.ndarray:
    ch = part.channels
    if "RGBA" in ch:
        return ch["RGBA"].pixels
    missing = [c for c in "RGBA" if c not in ch]
    if missing:
        raise LfsimError(f"{path}: part {part.name()!r} lacks channel(s) {', '.join(missing)}")
    return np.stack([ch[c].pixels for c in "RGBA"], axis=-1)

