"""Projector row layout, frusta and the pixel -> screen map."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from lfsim.display_model import Display
from lfsim.errors import LfsimError


def _small(**changes) -> Display:
    # the default (centre-FOV) spacing unless a test gives one; the preset's own is explicit
    return dataclasses.replace(Display.preset("small"), **{"projector_spacing": None, **changes})


def test_line_row_spans_the_field_of_view():
    d = dataclasses.replace(Display.preset("unsplit72"), projector_spacing=None, mirrors=False)
    e = d.projector_positions
    assert np.all(e[:, 2] == -d.projector_distance) and np.all(e[:, 1] == 0)
    step = np.diff(e[:, 0])
    np.testing.assert_allclose(step, step[0])                       # even spacing
    np.testing.assert_allclose(e[:, 0], -e[::-1, 0], atol=1e-12)    # symmetric about the axis
    # the N cells (each projector +- half a step) subtend exactly the FOV from the screen centre
    edge = math.atan((e[-1, 0] + step[0] / 2) / d.projector_distance)
    assert math.degrees(2 * edge) == pytest.approx(d.fov_deg)
    pitch = np.degrees(np.diff([p.angle for p in d.projectors]))
    assert pitch.min() > 0.8 * 50 / 72 and pitch.max() < 1.1 * 50 / 72   # ~ FOV / N


def test_arc_row_has_exact_angular_pitch():
    d = _small(layout="arc", projector_count=9)
    e = d.projector_positions
    np.testing.assert_allclose(np.linalg.norm(e, axis=1), d.projector_distance)
    angles = np.arctan2(e[:, 0], -e[:, 2])
    np.testing.assert_allclose(np.diff(angles), math.radians(50 / 9))
    assert np.all(e[:, 2] < 0)


def test_explicit_spacing():
    d = _small(projector_spacing=0.05)
    np.testing.assert_allclose(np.diff(d.projector_positions[:, 0]), 0.05)
    a = _small(projector_spacing=0.05, layout="arc")
    np.testing.assert_allclose(np.diff([p.angle for p in a.projectors]), 0.05 / 2.0)


def test_distance_from_lens_fov():
    dd = Display.preset("small").to_dict()
    del dd["projectors"]["distance"]
    dd["projectors"].update(lens_fov_deg=30.0, count=9)
    d = Display.from_dict(dd)
    centre = d.projectors[4]
    assert centre.position[0] == pytest.approx(0.0, abs=1e-12)
    assert centre.lens_fov_deg[0] == pytest.approx(30.0)           # it just covers the screen
    assert d.projector_distance == pytest.approx(0.8 / math.tan(math.radians(15)))


@pytest.mark.parametrize("layout", ["line", "arc"])
def test_pixels_cover_the_screen(layout):
    d = _small(layout=layout)
    (nx, ny), (w, h) = d.projector_resolution, d.screen_size
    jj, ii = np.meshgrid(np.arange(ny), np.arange(nx), indexing="ij")
    for proj in d.projectors:
        p = proj.pixel_to_screen(ii, jj)                           # (ny, nx, 3)
        assert np.all(p[..., 2] == 0)
        # pixel footprints tile the screen: the outer pixel edges are the screen edges
        np.testing.assert_allclose(proj.pixel_to_screen(-0.5, -0.5), [-w / 2, h / 2, 0], atol=1e-12)
        np.testing.assert_allclose(proj.pixel_to_screen(nx - 0.5, ny - 0.5), [w / 2, -h / 2, 0],
                                   atol=1e-12)
        np.testing.assert_allclose(np.diff(p[..., 0], axis=1), w / nx)
        np.testing.assert_allclose(np.diff(p[..., 1], axis=0), -h / ny)
        # each beam starts at E and reaches its screen point, inside the projector's frustum
        e, beam = np.asarray(proj.position), proj.beam(ii, jj)
        t = -e[2] / beam[..., 2]
        np.testing.assert_allclose(e + t[..., None] * beam, p, atol=1e-12)
        left, right, bottom, top = proj.frustum
        tan_x, tan_y = beam[..., 0] / beam[..., 2], beam[..., 1] / beam[..., 2]
        assert left < tan_x.min() and tan_x.max() < right
        assert bottom < tan_y.min() and tan_y.max() < top
        i, j = proj.screen_to_pixel(p)
        np.testing.assert_allclose(i, ii, atol=1e-9)
        np.testing.assert_allclose(j, jj, atol=1e-9)


def test_side_mirrors_fold_the_row():
    d = _small(mirrors=True, projector_count=16)                    # the row spans beyond +-W/2
    w = d.screen_width
    folded = [p for p in d.projectors if p.mirrored]
    assert folded and len(folded) < 16
    for proj in d.projectors:
        e, phys = np.asarray(proj.position), np.asarray(proj.physical_position)
        assert abs(phys[0]) <= w / 2 + 1e-12                        # hardware between the mirrors
        if not proj.mirrored:
            assert np.array_equal(e, phys)
            continue
        plane = math.copysign(w / 2, e[0])
        for p in proj.pixel_to_screen(np.array([0, 31, 63]), np.array([0, 24, 47])):
            # the virtual beam E -> P meets the mirror between the row and the screen ...
            t = (plane - e[0]) / (p[0] - e[0])
            assert 0 < t < 1
            m = e + t * (p - e)
            # ... and the physical beam reflects there: x flips, y and z carry on
            d_in, d_out = m - phys, p - m
            d_in, d_out = d_in / np.linalg.norm(d_in), d_out / np.linalg.norm(d_out)
            np.testing.assert_allclose(d_out, d_in * [-1, 1, 1], atol=1e-12)


def test_rows_that_cannot_be_built():
    with pytest.raises(LfsimError, match=r"projectors\.spacing"):
        _small(layout="arc", projector_spacing=1.0)                 # ends at +-100 deg
    with pytest.raises(LfsimError, match=r"projectors\.mirrors"):
        _small(mirrors=True, projector_spacing=0.7)                 # reaches 2.45 m > 1.5 W


# -- split layout: per-pixel centres ----------------------------------------------------------------
def _trace_beam(c, target, w):
    """Brute force: follow the beam from the physical centre ``c`` towards the unfolded point
    ``target`` (z = 0), reflecting off the planes x = +-W/2 as it meets them. Returns the screen
    point and the centre mirrored by the same reflections (one beam; plain Python)."""
    pos, d, e = np.array(c, float), np.array(target, float) - np.array(c, float), np.array(c, float)
    for _ in range(10):
        # parameter of the screen plane and of each mirror plane along the ray
        t_screen = -pos[2] / d[2]
        hits = [((sx * w / 2 - pos[0]) / d[0], sx) for sx in (-1, 1) if d[0] != 0]
        hits = [(t, sx) for t, sx in hits if 1e-12 < t < t_screen]
        if not hits:
            return pos + t_screen * d, e
        t, sx = min(hits)
        pos = pos + t * d
        d[0] = -d[0]                                        # reflect the beam ...
        e[0] = sx * w - e[0]                                # ... and the centre it comes from
    raise AssertionError("too many reflections")


def test_pixel_centres_against_a_traced_beam():
    d = dataclasses.replace(Display.preset(), projector_resolution=(64, 4))
    w = d.screen_width
    rng = np.random.default_rng(1)
    for k in (0, 17, 35, 36, 60, 71):
        proj = d.projectors[k]
        c = np.asarray(proj.physical_position)
        assert np.array_equal(c, proj.position) and abs(c[0]) < w / 2     # hardware inside
        i = np.concatenate([np.arange(64), rng.uniform(-0.5, 63.5, 20)])
        j = rng.uniform(-0.5, 3.5, i.size)
        e, p = proj.pixel_centres(i, j)
        # the unfolded point of pixel (i, j) written out: the frustum is W wide, centred on C
        x_u = c[0] - w / 2 + (i + 0.5) * w / 64
        y = d.screen_height / 2 - (j + 0.5) * d.screen_height / 4
        for n in range(i.size):
            p_ref, e_ref = _trace_beam(c, (x_u[n], y[n], 0.0), w)
            np.testing.assert_allclose(p[n], p_ref, atol=1e-12)
            np.testing.assert_allclose(e[n], e_ref, atol=1e-12)
        if k in (0, 17, 60, 71):                             # these images are split
            assert np.any(np.abs(e[:, 0]) > w / 2) and np.any(np.abs(e[:, 0]) < w / 2)


def test_two_reflections_fold_as_a_triangle_wave():
    """An image 4 W wide (wider than any split layout makes) meets both mirrors in turn: the
    fold matches the traced beam for every pixel, up to two reflections each way."""
    d = Display.preset()
    w = d.screen_width
    proj = dataclasses.replace(d.projectors[40], unfolded_range=(-2 * w, 2 * w),
                               resolution=(50, 2))
    c = np.asarray(proj.position)
    e, p = proj.pixel_centres(np.arange(50), np.zeros(50))
    for n, xu in enumerate(proj.unfolded_point(np.arange(50), np.zeros(50))):
        p_ref, e_ref = _trace_beam(c, xu, w)
        np.testing.assert_allclose(p[n], p_ref, atol=1e-12)
        np.testing.assert_allclose(e[n], e_ref, atol=1e-12)
    assert np.abs(e[:, 0]).max() > 1.5 * w                  # some pixels reflect twice


def test_split_row_unfolds_into_a_uniform_virtual_row():
    d = Display.preset()
    w, n = d.screen_width, d.projector_count
    centres = d.virtual_centres()
    x = np.array([c.position[0] for c in centres])
    np.testing.assert_allclose(x, -w + (np.arange(2 * n) + 0.5) * w / n, atol=1e-12)
    assert {c.reflections for c in centres} == {0, 1}
    assert sum(c.reflections == 0 for c in centres) == n     # each projector once directly
    # each centre lights exactly the screen points within W/2 of it
    for c in centres:
        lo, hi = c.screen_range
        assert lo == pytest.approx(max(-w / 2, c.position[0] - w / 2), abs=1e-12)
        assert hi == pytest.approx(min(w / 2, c.position[0] + w / 2), abs=1e-12)


def test_mirror_planes_api():
    d = Display.preset()
    left, right = d.mirror_planes
    w, h = d.screen_size
    assert (left.x, right.x) == (-w / 2, w / 2)
    assert left.normal == (1.0, 0.0, 0.0) and right.normal == (-1.0, 0.0, 0.0)   # into the cabinet
    assert left.z_range == (-d.projector_distance, 0.0) and right.y_range == (-h / 2, h / 2)
    np.testing.assert_allclose(right.reflect([0.3, 0.1, -1.0]), [w - 0.3, 0.1, -1.0])
    assert right.corners().shape == (4, 3) and np.all(right.corners()[:, 0] == w / 2)
    assert Display.preset("small").mirror_planes == ()
