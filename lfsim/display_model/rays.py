"""Projector-pixel rays of the multiple-centre-of-projection rendering (SPEC §2, Eq. 1).

For projector ``E`` and virtual observer ``V`` the ray that draws a point ``Q`` starts at

    O = ( (1 - h) V_x + h (E_x + (Q_x - E_x) / (Q_z - E_z) * (V_z - E_z)),  V_y,  V_z ).

The ray caster takes ``Q = P``, the screen point (z = 0) hit by the pixel's beam ``E -> P``, and
samples ``r(t) = O + t v`` with ``v = (P - O) / |P - O|`` (from the observer's side through the
screen; ``t`` in metres). With ``h = 1``, ``O``, ``P`` and ``E`` are collinear seen from above, so
every point on the ray is drawn exactly where an observer at the height and distance of ``V``
sees it; ``h = 0`` gives the single perspective view from ``V``.

``E`` is the pixel's own centre of projection (:meth:`.Projector.pixel_centres`): the projector's
centre where the beam reaches the screen directly, its mirror image where a side mirror folds it;
``P`` is the folded screen point. So a split projector's image draws its direct part from ``E``
and its reflected part from ``E'``.

Three entry points: :func:`eq1_origin` / :func:`eq1_ray`, the slow, obvious NumPy reference;
:func:`generate_rays`, the Dr.Jit generator for all pixels of a set of projectors; and
:func:`screen_point_h1`, an independent construction of where a projector draws a 3D point.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import LfsimError

if TYPE_CHECKING:
    from .display import Display


@dataclass
class RayBatch:
    """Rays of every pixel of a set of projector views, as Dr.Jit arrays (one lane per pixel).

    Lanes are ordered view by view, then row by row (``j``, top first), then column (``i``).

    Attributes
    ----------
    origin : Array3f
        ``O`` of Eq. 1, metres (display frame).
    direction : Array3f
        Unit ``v = (P - O) / |P - O|``.
    screen_point : Array3f
        ``P``, where the pixel's beam hits the screen (z = 0), after the side mirrors.
    view_index : UInt32
        Projector index of each lane.
    pixel : Array2u
        ``(i, j)``: column from the left, row from the top.
    resolution : tuple of int
        ``(n_x, n_y)`` of each view.
    centre : Array3f
        The pixel's centre of projection ``E`` (or mirror image ``E'``) seen from the screen.
    """

    origin: Any
    direction: Any
    screen_point: Any
    view_index: Any
    pixel: Any
    resolution: tuple[int, int]
    centre: Any = None

    def __len__(self) -> int:
        import drjit as dr
        return dr.width(self.view_index)


# -- NumPy reference ---------------------------------------------------------------------------
def eq1_origin(e, q, v, h: float) -> np.ndarray:
    """Ray origin ``O`` of Eq. 1 for projector ``e``, point ``q`` and observer ``v``.

    All positions (..., 3) in metres, broadcast against each other; ``q_z != e_z``.
    """
    e, q, v = (np.asarray(a, dtype=np.float64) for a in (e, q, v))
    e, q, v = np.broadcast_arrays(e, q, v)
    ox = (1 - h) * v[..., 0] + h * (e[..., 0] + (q[..., 0] - e[..., 0]) / (q[..., 2] - e[..., 2])
                                    * (v[..., 2] - e[..., 2]))
    return np.stack([ox, v[..., 1], v[..., 2]], axis=-1)


def eq1_ray(e, p, v, h: float) -> tuple[np.ndarray, np.ndarray]:
    """``(O, v)`` for the pixel whose beam from ``e`` hits screen point ``p`` (Q = P in Eq. 1)."""
    o = eq1_origin(e, p, v, h)
    d = np.asarray(p, dtype=np.float64) - o
    return o, d / np.linalg.norm(d, axis=-1, keepdims=True)


def reference_rays(display: Display, views: Sequence[int] | None = None, *,
                   resolution: tuple[int, int] | None = None) -> dict[str, np.ndarray]:
    """All pixel rays in float64, in :class:`RayBatch` lane order, one projector at a time.

    Returns a dict of NumPy arrays: ``origin``, ``direction``, ``screen_point``, ``centre``
    (M, 3), ``view_index`` (M,), ``pixel`` (M, 2). Per-pixel centres and screen points come from
    :meth:`.Projector.pixel_centres` (at the preview resolution, if one is given).
    """
    views = _views(display, views)
    nx, ny = resolution or display.projector_resolution
    jj, ii = np.meshgrid(np.arange(ny), np.arange(nx), indexing="ij")
    out = {k: [] for k in ("origin", "direction", "screen_point", "centre", "view_index", "pixel")}
    for k in views:
        proj = dataclasses.replace(display.projectors[k], resolution=(nx, ny))
        e, p = proj.pixel_centres(ii.ravel(), jj.ravel())
        o, d = eq1_ray(e, p, display.observer, display.h)
        out["origin"].append(o)
        out["direction"].append(d)
        out["screen_point"].append(p)
        out["centre"].append(e)
        out["view_index"].append(np.full(nx * ny, k))
        out["pixel"].append(np.stack([ii.ravel(), jj.ravel()], axis=-1))
    return {k: np.concatenate(v) for k, v in out.items()}


def screen_point_h1(q, e, v) -> np.ndarray:
    """Where projector ``e`` draws point ``q`` under full parallax (h = 1), shape (..., 3).

    Built without Eq. 1: horizontally, the observer who sees ``q`` in projector ``e``'s light
    stands on the line from ``e`` through ``q`` (seen from above), so ``P_x`` is where that line
    meets the screen; vertically the observer's eyes are at ``V_y``, ``V_z``, so ``P_y`` is where
    the line from ``(V_y, V_z)`` through ``(q_y, q_z)`` meets ``z = 0``. Needs ``q_z`` not equal
    to ``e_z`` or ``V_z``.
    """
    q, e, v = (np.asarray(a, dtype=np.float64) for a in (q, e, v))
    q, e, v = np.broadcast_arrays(q, e, v)
    px = e[..., 0] + (q[..., 0] - e[..., 0]) * (0 - e[..., 2]) / (q[..., 2] - e[..., 2])
    py = v[..., 1] + (q[..., 1] - v[..., 1]) * (0 - v[..., 2]) / (q[..., 2] - v[..., 2])
    return np.stack([px, py, np.zeros_like(px)], axis=-1)


# -- Dr.Jit generator --------------------------------------------------------------------------
def generate_rays(display: Display, views: Sequence[int] | None = None, *,
                  resolution: tuple[int, int] | None = None, module=None) -> RayBatch:
    """Eq. 1 rays of every pixel of the projectors ``views`` (default: all), as a :class:`RayBatch`.

    Parameters
    ----------
    display : Display
        Screen, projector row, virtual observer ``V`` and ``h``.
    views : sequence of int, optional
        Projector indices (a render process renders only its own projectors, SPEC §5).
    resolution : (n_x, n_y), optional
        Override the projector resolution (quick previews); the image still covers the screen.
    module : module, optional
        Dr.Jit array namespace (``drjit.llvm``/``drjit.cuda``); default
        :func:`lfsim.backend.array_module`.

    Notes
    -----
    ``V`` and ``h`` are opaque, so changing them between frames does not recompile the kernel.
    The arrays are lazy; ``drjit.eval`` them, or let the ray caster fuse them into its kernel.
    """
    import drjit as dr

    if module is None:
        from .. import backend
        module = backend.array_module()
    m = module
    views = _views(display, views)
    nx, ny = resolution or display.projector_resolution
    (w, hgt), n_pix = display.screen_size, nx * ny

    # ---- lane -> (view, pixel) ---------------------------------------------------------------
    lane = dr.arange(m.UInt32, len(views) * n_pix)
    slot = lane // n_pix
    rest = lane - slot * n_pix
    j = rest // nx
    i = rest - j * nx
    view = dr.gather(m.UInt32, m.UInt32(np.asarray(views, dtype=np.uint32)), slot)

    # ---- unfolded centre C and landing point x_u, per view ----------------------------------
    pos = display.projector_positions.T.astype(np.float32)                  # (3, N)
    c = dr.gather(m.Array3f, m.Array3f(pos), view)
    u = np.array([p.image_range for p in display.projectors], np.float64)   # (N, 2)
    u0 = dr.gather(m.Float, m.Float(np.ascontiguousarray(u[:, 0], np.float32)), view)
    du = dr.gather(m.Float, m.Float(np.ascontiguousarray(u[:, 1] - u[:, 0], np.float32)), view)
    xu = u0 + (m.Float(i) + 0.5) * du * (1.0 / nx)

    # ---- side mirrors: fold x_u onto the screen, the same isometry moves C to E' -------------
    if display.split:
        cell = dr.floor((xu + w / 2) * (1.0 / w))                          # signed reflections
        s = 1.0 - 2.0 * (cell - 2.0 * dr.floor(cell * 0.5))                 # (-1)^cell
        px, ex = s * (xu - cell * w), s * (c.x - cell * w)
    else:
        px, ex = xu, c.x
    e = m.Array3f(ex, c.y, c.z)
    p = m.Array3f(px, hgt / 2 - (m.Float(j) + 0.5) * (hgt / ny), 0.0)

    # ---- Eq. 1 with Q = P --------------------------------------------------------------------
    vx, vy, vz = (dr.opaque(m.Float, float(c)) for c in display.observer)
    h = dr.opaque(m.Float, float(display.h))
    ox = (1 - h) * vx + h * (e.x + (p.x - e.x) / (p.z - e.z) * (vz - e.z))
    o = m.Array3f(ox, vy, vz)
    return RayBatch(origin=o, direction=dr.normalize(p - o), screen_point=p, view_index=view,
                    pixel=m.Array2u(i, j), resolution=(nx, ny), centre=e)


def _views(display: Display, views: Sequence[int] | None) -> list[int]:
    n = display.projector_count
    if views is None:
        return list(range(n))
    out = [int(k) for k in views]
    if not out or any(k < 0 or k >= n for k in out):
        raise LfsimError(f"views must be a non-empty list of projector indices in [0, {n - 1}] "
                         f"(got {list(views)!r})")
    return out
