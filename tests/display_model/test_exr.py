"""Multi-part EXR light fields: round trip of names, poses, display and pixels; atomic writes."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from lfsim.display_model import Display, exr
from lfsim.errors import LfsimError


@pytest.fixture(scope="module")
def small():
    return Display.preset("small")


def _images(n, h=6, w=8, seed=0):
    rng = np.random.default_rng(seed)
    a = rng.random((n, h, w, 4), dtype=np.float32) * 3.0
    a[..., 3] = np.clip(a[..., 3], 0, 1)
    return a


def test_round_trip_float32_is_bit_exact(tmp_path, small):
    images = _images(small.projector_count)
    path = exr.write_lightfield(tmp_path / "lf.exr", images, small, extra={"volume": "neghip"})
    got, display, views, headers = exr.read_lightfield(path)
    assert got.dtype == np.float32 and got.shape == images.shape
    assert np.array_equal(got.view(np.uint32), images.view(np.uint32))
    assert display == small and display.to_dict() == small.to_dict()
    assert views == list(range(small.projector_count))
    assert [h["name"] for h in headers] == [f"proj_{k:02d}" for k in range(8)]
    assert [h["view"] for h in headers] == [h["name"] for h in headers]
    assert json.loads(headers[0]["lfsim.extra"]) == {"volume": "neghip"}


def test_part_headers_carry_projector_pose(tmp_path, small):
    views = [6, 1, 3]
    exr.write_lightfield(tmp_path / "lf.exr", _images(3), small, views)
    _, _, got_views, headers = exr.read_lightfield(tmp_path / "lf.exr")
    assert got_views == views
    for view, h in zip(views, headers):
        p = small.projectors[view]
        assert h["name"] == f"proj_{view:02d}"
        assert h["lfsim.projector.index"] == view
        np.testing.assert_array_equal(h["lfsim.projector.position"], p.position)   # doubles: exact
        np.testing.assert_array_equal(h["lfsim.projector.physical"], p.physical_position)
        np.testing.assert_array_equal(h["lfsim.projector.orientation"], p.orientation)
        np.testing.assert_array_equal(h["lfsim.projector.frustum_x"], p.frustum[:2])
        np.testing.assert_array_equal(h["lfsim.projector.frustum_y"], p.frustum[2:])
        np.testing.assert_array_equal(h["lfsim.projector.lens_fov_deg"], p.lens_fov_deg)
        np.testing.assert_array_equal(h["lfsim.projector.resolution"], (8, 6))
        assert h["lfsim.projector.mirrored"] == int(p.mirrored)
        np.testing.assert_array_equal(h["lfsim.display.observer"], small.observer)
        assert h["lfsim.display.h"] == pytest.approx(small.h, rel=1e-7)


def test_mirrored_display_and_wide_part_names(tmp_path):
    d = Display.from_dict({**Display.preset("small").to_dict(), "name": "m"} | {
        "projectors": {**{k: v for k, v in Display.preset("small").to_dict()["projectors"].items()
                          if k != "spacing"}, "count": 120, "mirrors": True, "resolution": [4, 3]}})
    assert any(p.mirrored for p in d.projectors)
    views = [0, 7, 119]
    exr.write_lightfield(tmp_path / "m.exr", _images(3, 3, 4), d, views)
    _, display, _, headers = exr.read_lightfield(tmp_path / "m.exr")
    assert display == d
    assert [h["name"] for h in headers] == ["proj_000", "proj_007", "proj_119"]
    assert [h["lfsim.projector.mirrored"] for h in headers] == [int(d.projectors[v].mirrored)
                                                                for v in views]


def test_half_round_trip_and_size(tmp_path, small):
    images = _images(small.projector_count, 48, 64)
    exr.write_lightfield(tmp_path / "f.exr", images, small)
    exr.write_lightfield(tmp_path / "h.exr", images, small, dtype="float16")
    got, *_ = exr.read_lightfield(tmp_path / "h.exr")
    assert got.dtype == np.float16
    assert np.array_equal(got, images.astype(np.float16))          # exact after the one rounding
    assert (tmp_path / "h.exr").stat().st_size < 0.75 * (tmp_path / "f.exr").stat().st_size
    with pytest.raises(LfsimError, match="half-float range"):
        exr.write_lightfield(tmp_path / "x.exr", images * 1e5, small, dtype="float16")


@pytest.mark.parametrize("bad, views, match", [
    (np.zeros((7, 4, 4, 4), np.float32), None, "7 images for a display of 8"),
    (np.zeros((2, 4, 4, 4), np.float32), [0, 1, 2], "2 images for 3 views"),
    (np.zeros((2, 4, 4, 3), np.float32), [0, 1], r"shape \(n_views, H, W, 4\)"),
    (np.zeros((4, 4, 4), np.float32), None, "shape"),
    (np.zeros((2, 4, 4, 4), np.float32), [0, 8], "distinct projector indices"),
    (np.zeros((2, 4, 4, 4), np.float32), [3, 3], "distinct projector indices"),
])
def test_bad_input(tmp_path, small, bad, views, match):
    with pytest.raises(LfsimError, match=match):
        exr.write_lightfield(tmp_path / "x.exr", bad, small, views)
    assert list(tmp_path.iterdir()) == []


def test_nan_images_are_refused(tmp_path, small):
    images = _images(2)
    images[1, 2, 3, 0] = np.nan
    with pytest.raises(LfsimError, match="1 NaN/inf values \\(first in view 5\\)"):
        exr.write_lightfield(tmp_path / "x.exr", images, small, [4, 5])
    with pytest.raises(LfsimError, match="JSON"):
        exr.write_lightfield(tmp_path / "x.exr", _images(2), small, [4, 5],
                             extra={"a": np.zeros(2)})


def test_failed_write_leaves_nothing_and_keeps_old_file(tmp_path, small, monkeypatch):
    import OpenEXR
    path = tmp_path / "lf.exr"
    exr.write_lightfield(path, _images(1), small, [0])
    before = path.read_bytes()

    class Broken(OpenEXR.File):
        def write(self, filename):
            with open(filename, "wb") as f:                         # half-written output
                f.write(b"v/1\x01partial")
            raise RuntimeError("disk full")

    monkeypatch.setattr(OpenEXR, "File", Broken)
    with pytest.raises(RuntimeError, match="disk full"):
        exr.write_lightfield(path, _images(1, seed=1), small, [0])
    assert [p.name for p in tmp_path.iterdir()] == ["lf.exr"]
    assert path.read_bytes() == before


def test_read_errors(tmp_path):
    with pytest.raises(LfsimError, match="not found"):
        exr.read_lightfield(tmp_path / "missing.exr")
    (tmp_path / "junk.exr").write_bytes(b"not an exr")
    with pytest.raises(LfsimError, match="not a readable OpenEXR"):
        exr.read_lightfield(tmp_path / "junk.exr")
    import OpenEXR
    OpenEXR.File({"type": OpenEXR.scanlineimage},
                 {"RGBA": np.zeros((2, 2, 4), np.float32)}).write(str(tmp_path / "plain.exr"))
    with pytest.raises(LfsimError, match="not an lfsim light field"):
        exr.read_lightfield(tmp_path / "plain.exr")


# -- the render record (lfsim.render) and malformed headers -----------------------------------
def _record():
    from lfsim.display_model import Placement
    from lfsim.display_model.provenance import RenderRecord
    from lfsim.renderer.tf.transfer_function import TransferFunction

    return RenderRecord(Placement((0.1, 0.0, -0.02), (0.0, 30.0, 0.0), 0.43),
                        TransferFunction.preset("ct_bone"), "stores/embryo.lfs", "ab" * 32,
                        {"settings": {"step": 0.5, "traversal": "kd_restart"},
                         "working_set": {"voxels_per_pixel": 2.0}, "culling": False,
                         "frames": 3, "overlay": None}, "9.9.9")


def test_render_record_round_trips_every_control_point(tmp_path, small):
    from lfsim.renderer.tf.transfer_function import TransferFunction

    rec = _record()
    path = exr.write_lightfield(tmp_path / "lf.exr", _images(1), small, [2], render=rec)
    _, _, _, headers = exr.read_lightfield(path)
    got = exr.read_render_record(path, headers)
    assert got.placement == rec.placement and got.store_digest == "ab" * 32
    # the full control points, not a preset name: equal to the preset as loaded from its TOML
    assert got.tf == TransferFunction.preset("ct_bone")
    assert json.loads(headers[0]["lfsim.render"])["transfer_function"]["extinction"] == \
        [list(p) for p in TransferFunction.preset("ct_bone").extinction]
    assert got.version == "9.9.9" and got.culling is False
    s, ws = got.render_settings(), got.working_set()
    assert (s.step, s.traversal, ws.voxels_per_pixel) == (0.5, "kd_restart", 2.0)


def _rewrite(src, dst, edit):
    """Copy an EXR, applying ``edit(header)`` to every part's header."""
    import OpenEXR

    f = OpenEXR.File(str(src))
    parts = []
    for p in f.parts:
        h = dict(p.header)
        edit(h)
        parts.append(OpenEXR.Part(h, {"RGBA": p.channels["RGBA"].pixels}, name=p.name()))
    OpenEXR.File(parts).write(str(dst))
    return dst


@pytest.mark.parametrize("edit, match, record", [
    (lambda h: h.pop("lfsim.render"), "no lfsim.render header", True),
    (lambda h: h.update({"lfsim.render": "{not json"}), "lfsim.render header is not valid JSON",
     True),
    (lambda h: h.update({"lfsim.render": '{"placement": {}}'}), "exactly the keys", True),
    (lambda h: h.update({"lfsim.display": "[1, 2"}), "lfsim.display header is not valid JSON",
     False),
    (lambda h: h.update({"lfsim.projector.index": "2"}), "projector index '2'", False),
    (lambda h: h.update({"lfsim.projector.index": 2.5}), "projector index 2.5", False),
    (lambda h: h.update({"lfsim.projector.index": 99}), "projector index 99", False),
])
def test_malformed_headers_are_one_line_errors(tmp_path, small, edit, match, record):
    good = exr.write_lightfield(tmp_path / "lf.exr", _images(1), small, [2], render=_record())
    bad = _rewrite(good, tmp_path / "bad.exr", edit)
    with pytest.raises(LfsimError, match=match) as e:
        _, _, _, headers = exr.read_lightfield(bad)
        if record:
            exr.read_render_record(bad, headers)
    assert "\n" not in str(e.value) and str(bad) in str(e.value)


# -- standard camera attributes (OpenEXR "Standard Attributes") ---------------------------------
def _project(m44, points):
    """Imath convention, independent of the module: row vector [x y z 1] @ M, divide by w."""
    h = np.concatenate([points, np.ones((len(points), 1))], axis=1) @ np.asarray(m44, np.float64)
    return h[:, :3] / h[:, 3:4]


@pytest.mark.parametrize("preset", ["holovizio72", "small"])
def test_world_to_ndc_puts_a_direct_pixel_where_the_projector_does(tmp_path, preset):
    from lfsim.display_model.projectors import fold

    d = Display.preset(preset)
    views = [0, d.projector_count // 3, d.projector_count - 1]
    nx, ny = 40, 30                                          # a preview resolution: NDC scales
    exr.write_lightfield(tmp_path / "lf.exr", _images(3, ny, nx), d, views)
    _, _, _, headers = exr.read_lightfield(tmp_path / "lf.exr")
    for view, h in zip(views, headers):
        p = d.projectors[view]
        p = dataclasses.replace(p, resolution=(nx, ny))
        # direct pixels: the unfolded screen point needs no reflection (m == 0)
        i, j = np.meshgrid(np.arange(nx), np.arange(ny))
        direct = fold(p.unfolded_point(i, j)[..., 0], d.screen_width)[2] == 0
        ii, jj = i[direct][::7], j[direct][::7]
        e, s = p.pixel_centres(ii, jj)
        np.testing.assert_allclose(e, np.broadcast_to(p.position, e.shape))  # direct: E' = C
        for frac in (0.3, 1.0, 1.6):                         # before, on and behind the screen
            q = e + frac * (s - e)
            ndc = _project(h["worldToNDC"], q)
            ci, cj = p.screen_to_pixel(s)                    # continuous pixel coordinates
            np.testing.assert_allclose(ndc[:, 0] * nx - 0.5, ci, atol=2e-3)
            np.testing.assert_allclose(ndc[:, 1] * ny - 0.5, cj, atol=2e-3)
            np.testing.assert_allclose(ci, ii, atol=1e-9)
            np.testing.assert_allclose(cj, jj, atol=1e-9)
            cam = _project(h["worldToCamera"], q)
            np.testing.assert_allclose(cam[:, 2], (q - e)[:, 2], rtol=1e-5)   # depth along +z
            # screen window: the z = 1 plane of camera space, centre and width of the frustum
            x1 = cam[:, 0] / cam[:, 2]
            l, r, b, t = p.frustum
            np.testing.assert_allclose(x1, l + (ii + 0.5) / nx * (r - l), atol=1e-5)
        np.testing.assert_allclose(_project(h["worldToCamera"], np.array([p.position])), 0,
                                   atol=1e-6)
        l, r, b, t = p.frustum
        np.testing.assert_allclose(h["screenWindowCenter"], ((l + r) / 2, (b + t) / 2), rtol=1e-6)
        assert h["screenWindowWidth"] == pytest.approx(r - l, rel=1e-6)
        # window height = width * (ny / nx) / pixelAspectRatio (OpenEXR) = t - b
        assert h["screenWindowWidth"] * ny / nx / h["pixelAspectRatio"] == \
            pytest.approx(t - b, rel=1e-6)


def test_reflected_pixels_follow_the_fold_of_the_pinhole_point(tmp_path):
    """A split projector's mirrored pixel: the pinhole model gives its unfolded point; folding it
    across the mirror gives the screen point lfsim's per-pixel model lights."""
    from lfsim.display_model.projectors import fold

    d = Display.preset("holovizio72")
    exr.write_lightfield(tmp_path / "lf.exr", _images(1, 6, 8), d, [0])
    h = exr.read_lightfield(tmp_path / "lf.exr")[3][0]
    p = dataclasses.replace(d.projectors[0], resolution=(8, 6))
    i, j = np.arange(8), np.full(8, 2)
    x_u = p.unfolded_point(i, j)
    m = fold(x_u[:, 0], d.screen_width)[2]
    assert (m != 0).any() and (m == 0).any()
    ndc = _project(h["worldToNDC"], x_u)
    np.testing.assert_allclose(ndc[:, 0] * 8 - 0.5, i, atol=1e-4)
    folded = fold(x_u[:, 0], d.screen_width)[0]
    np.testing.assert_allclose(folded, p.pixel_to_screen(i, j)[:, 0], atol=1e-12)


def test_chromaticities_software_and_attribute_types(tmp_path, small):
    import OpenEXR

    import lfsim

    path = exr.write_lightfield(tmp_path / "lf.exr", _images(2), small, [3, 4], render=_record(),
                                extra={"volume": "neghip"})
    headers = exr.read_lightfield(path)[3]
    rec709_d65 = (0.64, 0.33, 0.30, 0.60, 0.15, 0.06, 0.3127, 0.3290)   # BT.709-6 / D65
    for h in headers:
        np.testing.assert_allclose(h["chromaticities"], rec709_d65, atol=1e-7)
        assert OpenEXR.chromaticitiesToColorInteropID(h["chromaticities"]) == "lin_rec709_scene"
        assert h["software"] == f"lfsim {lfsim.__version__}"
        assert h["worldToCamera"].shape == h["worldToNDC"].shape == (4, 4)
        assert h["lfsim.central_view"] == 3                  # small: 8 projectors -> (8 - 1) // 2
    # the attributes' EXR types, read from the file's own header bytes: name\0type\0
    raw = path.read_bytes()
    for name, kind in (("worldToCamera", "m44f"), ("worldToNDC", "m44f"),
                       ("screenWindowCenter", "v2f"), ("screenWindowWidth", "float"),
                       ("chromaticities", "chromaticities"), ("software", "string"),
                       ("pixelAspectRatio", "float")):
        assert f"{name}\0{kind}\0".encode() in raw, name


def test_central_view_of_the_reference_display():
    d = Display.preset("holovizio72")
    k = exr.central_view(d)
    xs = [abs(p.position[0]) for p in d.projectors]
    assert k == 35 and xs[k] == min(xs)


def test_machine_readable_text_attributes_are_json(tmp_path, small):
    path = exr.write_lightfield(tmp_path / "lf.exr", _images(1), small, [2], render=_record(),
                                extra={"backend": "llvm"})
    headers = exr.read_lightfield(path)[3]
    texts = {k: v for k, v in headers[0].items() if k.startswith("lfsim.") and isinstance(v, str)}
    assert set(texts) == {"lfsim.display", "lfsim.render", "lfsim.extra"}
    for k, v in texts.items():
        parsed = json.loads(v)                               # JSON, not repr()
        assert isinstance(parsed, dict), k
        assert "Placement(" not in v and "TransferFunction(" not in v and "array(" not in v
