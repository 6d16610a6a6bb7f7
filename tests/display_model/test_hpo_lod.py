"""Level of detail of a horizontal-parallax-only display (issue 10 §4): ``voxels_per_pixel`` and
``lod_bias`` sharpen an edge monotonically; the anisotropic footprint keeps an edge's vertical
width constant with depth in the projector images, where the isotropic ``s(z)`` blurs it, and in
the eye's predicted view the display's optics then blur horizontally by ``s(z)`` while vertical
edges stay sharp.

The scene: a plate (8 of 64 voxels thick) filled in one quadrant, ``x > 0`` and ``y > 0`` of the
volume's centre, seen by every projector of an ``h = 0`` display as the pinhole view from ``V``
(SPEC §2), so the plate's inner edges are a vertical and a horizontal line through the image
centre. Edge widths are 10–90 % rise distances of the opacity, converted to metres at the plate's
depth with the pinhole's magnification ``(V_z − z) / V_z``.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from lfsim.display_model import Display, Placement, spatial_resolution
from lfsim.display_model.lightfield import render_lightfield
from lfsim.renderer.kernel.raycaster import RenderSettings
from lfsim.renderer.tf.transfer_function import TransferFunction
from lfsim.renderer.octree.working_set import WorkingSetSettings
from lfsim.store.build import BuildParams, preprocess
from lfsim.store.reader import BrickStore
from lfsim.volume.raw import NpySource

N = 64                       # voxels per edge of the plate volume
SIZE = 0.5                   # m, the volume's edge in the display: voxels of 7.8 mm
RES = (320, 180)             # preview: 5 mm per pixel on the screen
UNSHADED = dict(ambient=1.0, diffuse=0.0, specular=0.0, early_termination=1.0)
TF = TransferFunction.from_dict({"name": "plate", "extinction": [[0.0, 0.0], [1.0, 30.0]],
                                 "color": [[0.0, 1.0, 1.0, 1.0]]})


@pytest.fixture(scope="module")
def plate_store(tmp_path_factory, backend_name) -> BrickStore:
    vol = np.zeros((N, N, N), np.uint8)                       # (z, y, x)
    vol[N // 2 - 4:N // 2 + 4, N // 2:, N // 2:] = 255        # y index up = display y up
    d = tmp_path_factory.mktemp("hpo")
    np.save(d / "plate.npy", vol)
    preprocess(NpySource(d / "plate.npy"), d / "plate.lfs", BuildParams(brick=8))
    return BrickStore(d / "plate.lfs")


@pytest.fixture(scope="module")
def display() -> Display:
    """The reference screen and rows (p_v = 0.9 m / 600 = 1.5 mm) with a wide Φ = 4° (s(z)
    grows 70 mm per metre), h = 0."""
    return dataclasses.replace(Display.preset("holovizio72"), angular_accuracy_deg=4.0, h=0.0)


def rise_width(profile: np.ndarray) -> float:
    """10–90 % rise distance (pixels) of the first rising edge of ``profile`` (1-D, opacity):
    linear interpolation between samples, levels relative to the profile's plateau."""
    top = np.percentile(profile, 99)
    i90 = int(np.argmax(profile >= 0.9 * top))
    i10 = int(np.flatnonzero(profile[:i90] <= 0.1 * top)[-1])
    cross = lambda lv, i: i + (lv - profile[i]) / (profile[i + 1] - profile[i])  # noqa: E731
    lo = cross(0.1 * top, i10)
    hi = cross(0.9 * top, int(np.flatnonzero(profile[:i90 + 1] < 0.9 * top)[-1]))
    return hi - lo


def edge_widths(store, display, z, *, lod="isotropic", vpp=1.0, bias=0.0):
    """``(horizontal, vertical)`` 10–90 % widths (m at depth ``z``) of the plate's inner edges."""
    lf = render_lightfield(store, display, TF, placement=Placement(position=(0.0, 0.0, z),
                                                                   scale=SIZE),
                           views=[36], resolution=RES, culling=False, lod=lod,
                           settings=RenderSettings(lod_bias=bias, **UNSHADED),
                           working_set=WorkingSetSettings(voxels_per_pixel=vpp))
    alpha = lf.images[0][..., 3].astype(np.float64)
    rows, cols = np.nonzero(alpha > 0.5 * alpha.max())
    row, col = int(np.median(rows)), int(np.median(cols))
    horizontal = rise_width(alpha[row, :])                  # left to right, rises at x = 0
    vertical = rise_width(alpha[::-1, col])                 # bottom to top, rises at y = 0
    metres = display.screen_width / RES[0] * (display.observer_distance - z) / \
        display.observer_distance
    return horizontal * metres, vertical * metres


@pytest.mark.slow
def test_voxels_per_pixel_and_negative_bias_sharpen_monotonically(plate_store, display):
    """At z = −0.5 m, s(z) = 36 mm ≈ 4.7 voxels (λ = 2.2): each doubling of voxels_per_pixel,
    and each level of negative bias, must narrow the edge, the two the same way. (Before the
    fix the blend ignored voxels_per_pixel, so the finer cut was drawn at its parents' level,
    and the cut ignored lod_bias, so a negative bias could not go below the cut's level.)"""
    by_vpp = [edge_widths(plate_store, display, -0.5, vpp=v)[0] for v in (1.0, 2.0, 4.0)]
    by_bias = [edge_widths(plate_store, display, -0.5, bias=b)[0] for b in (0.0, -1.0, -2.0)]
    print("widths by vpp", by_vpp, "by bias", by_bias)
    assert by_vpp[0] > 1.05 * by_vpp[1] > 1.05 ** 2 * by_vpp[2]
    np.testing.assert_allclose(by_vpp, by_bias, rtol=1e-6)   # vpp = 2^k is bias = −k
    assert edge_widths(plate_store, display, -0.5, bias=1.0)[0] > by_bias[0]


@pytest.mark.slow
def test_anisotropic_lod_keeps_vertical_edges_sharp_at_every_depth(plate_store, display):
    """Isotropic: both edges widen with s(z) (λ = 0.1 at −0.1 m, 2.5 at −0.6 m). Anisotropic:
    the vertical width stays that of level 0 (p_v ≤ 2 mm < a voxel at both depths)."""
    iso = {z: edge_widths(plate_store, display, z) for z in (-0.1, -0.6)}
    hpo = {z: edge_widths(plate_store, display, z, lod="anisotropic") for z in (-0.1, -0.6)}
    print("iso", iso, "hpo", hpo)
    s = spatial_resolution(np.array([-0.1, -0.6]), display.pixel_size, display.angular_accuracy_deg)
    grow = iso[-0.6][1] / iso[-0.1][1]
    assert grow > 2.0 and iso[-0.6][0] / iso[-0.1][0] > 2.0     # s(z) grows 4.2x
    assert grow < s[1] / s[0]
    assert hpo[-0.6][1] == pytest.approx(hpo[-0.1][1], rel=0.15)
    assert hpo[-0.6][1] < 0.5 * iso[-0.6][1]


@pytest.mark.slow
def test_anisotropic_lod_in_the_eye_view_horizontal_follows_s_of_z(plate_store):
    """What the eye at V sees (analytic predictor, all 72 projectors, h = 1): with the
    anisotropic level of detail the display's own lobe Φ blurs horizontally by about s(z)
    (8.5 → 36 mm from z = −0.1 to −0.5 m at Φ = 4°), while the vertical width stays that of the
    projector rows (112 preview rows: 8 mm) at both depths."""
    from lfsim.observer.eye import EyeCamera
    from lfsim.observer.quality import perceived_views

    display = dataclasses.replace(Display.preset("holovizio72"), angular_accuracy_deg=4.0)
    cam = EyeCamera(tuple(display.observer), resolution=(480, 270))
    widths = {}
    for z in (-0.1, -0.5):
        lf = render_lightfield(plate_store, display, TF,
                               placement=Placement(position=(0.0, 0.0, z), scale=SIZE),
                               resolution=(200, 112), culling=False, lod="anisotropic",
                               settings=RenderSettings(**UNSHADED))
        seen = perceived_views(display, lf.images, [cam])[0].mean(-1).astype(np.float64)
        rows, cols = np.nonzero(seen > 0.5 * seen.max())
        row, col = int(np.median(rows)), int(np.median(cols))
        # an eye pixel is about W / 480 on the screen (the view just spans it), scaled to depth z
        metres = display.screen_width / 480 * (display.observer_distance - z) / \
            display.observer_distance
        widths[z] = (rise_width(seen[row, :]) * metres, rise_width(seen[::-1, col]) * metres)
    print("eye-view widths (h, v) m", widths)
    s = spatial_resolution(-0.5, display.pixel_size, display.angular_accuracy_deg)
    assert widths[-0.5][0] == pytest.approx(s, rel=0.3)
    assert widths[-0.5][0] > 2.5 * widths[-0.1][0]
    assert widths[-0.5][1] == pytest.approx(widths[-0.1][1], rel=0.3)
    assert widths[-0.5][1] < 0.35 * widths[-0.5][0]
