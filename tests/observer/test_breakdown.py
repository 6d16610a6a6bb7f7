"""The error breakdown: the parts add up to the predicted view's error, each vanishes where the
physics says it must and grows where it must not (neghip on the CI display, small sizes).

The rendering tests are marked slow (about 80 s on 2 shared cores, mostly kernel compilation and
the light fields); the geometry and the split are checked in the default run."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from lfsim.observer import EyeCamera
from lfsim.observer.breakdown import PARTS, continuous_centres, error_breakdown, split
from lfsim.observer.ideal import ideal_views
from lfsim.observer.quality import perceived_views

from .test_perceived_quality import ci_display

RES, EYE, FOV = (64, 36), (48, 27), 70.0


# -- fast: the split and the continuous centres -----------------------------------------------
def test_split_telescopes_exactly():
    rng = np.random.default_rng(3)
    chain = {k: rng.random((6, 8, 3)) for k in ("ideal", "geometric", "spatial", "predicted")}
    lit = rng.random((6, 8)) > 0.3
    chain["predicted"][~lit] = 0.0
    b = split(EyeCamera((0, 0, 1.5), resolution=(8, 6)), chain, lit, ~lit)
    e = chain["predicted"] - chain["ideal"]
    assert b.total_mse == pytest.approx(np.mean(e ** 2))
    assert sum(b.share.values()) == pytest.approx(b.total_mse, rel=1e-12)
    assert np.allclose(sum(b.maps.values()), (e ** 2).mean(-1))
    assert b.share["coverage"] == pytest.approx(np.mean((e ** 2)[~lit].sum(-1)) * (~lit).mean() / 3)
    assert np.allclose(b.diffs["angular"][lit], (chain["predicted"] - chain["spatial"])[lit])
    assert np.all(b.diffs["geometric"][~lit] == 0) and np.all(b.diffs["coverage"][lit] == 0)


@pytest.mark.parametrize("layout", ["line", "arc"])
def test_continuous_centres_lie_on_the_row_behind_the_eye_ray(layout):
    d = ci_display().to_dict()
    d["projectors"]["layout"] = layout
    display = type(ci_display()).from_dict(d, layout)
    eye = np.array([0.3, 0.1, 1.5])
    x = np.array([[-0.7, 0.2, 0.0], [0.0, 0.0, 0.0], [0.6, -0.3, 0.0]])
    e = continuous_centres(display, eye, x)
    D = display.projector_distance
    # on the row: z = -D (line) or |(x, z)| = D (arc), behind the screen
    r = -e[:, 2] if layout == "line" else np.hypot(e[:, 0], e[:, 2])
    assert np.allclose(r, D) and np.all(e[:, 2] < 0)
    # collinear with the eye and X seen from above, X between them
    u, w = x[:, [0, 2]] - eye[[0, 2]], e[:, [0, 2]] - x[:, [0, 2]]
    assert np.allclose(u[:, 0] * w[:, 1] - u[:, 1] * w[:, 0], 0, atol=1e-12)
    assert np.all((u * w).sum(-1) > 0)
    # the row's real projectors lie on the same curve
    pos = display.projector_positions
    assert np.allclose(-pos[:, 2] if layout == "line" else np.hypot(pos[:, 0], pos[:, 2]), D)


# -- slow: rendered breakdowns -------------------------------------------------------------------
@pytest.fixture(scope="module")
def store(backend_name, volumes_dir, tmp_path_factory):
    from lfsim.store.build import BuildParams, preprocess
    from lfsim.volume.raw import NpySource

    out = tmp_path_factory.mktemp("breakdown") / "neghip"
    preprocess(NpySource(volumes_dir / "neghip" / "neghip.npy"), out,
               BuildParams(brick=16, empty_below=None), progress=False)
    return out


def display_with(h=1.0, count=None):
    d = ci_display()
    if count is not None:                            # same row span and lobe/pitch ratio
        base = d.to_dict()
        base["projectors"]["count"] = count
        base["screen"]["angular_accuracy_deg"] = 1.2 * 80.0 / count
        d = type(d).from_dict(base, f"ci{count}")
    return dataclasses.replace(d, h=h)


def breakdown(store, display, eyes, eye=EYE, fov=FOV):
    """``(breakdowns, images, light-field renderer)`` of ``eyes`` (x, y, z) on ``display``."""
    from lfsim.display_model.lightfield import LightFieldRenderer
    from lfsim.renderer.tf.transfer_function import TransferFunction

    cams = [EyeCamera(e, resolution=eye, fov_x_deg=fov) for e in eyes]
    lf = LightFieldRenderer(store, display, TransferFunction.preset("moderately_opaque"),
                            resolution=RES)
    images = lf.converge().images
    return error_breakdown(lf.renderer, display, images, cams), images, lf


@pytest.fixture(scope="module")
def full_parallax(store):
    """h = 1: eyes at V's height and distance (centre, 0.3 m aside), one 0.3 m above V, one
    beyond every screen point's FOV and one at the viewing zone's edge."""
    display = display_with(h=1.0)
    V = display.observer
    eyes = [tuple(V), tuple(V + [0.3, 0, 0]), tuple(V + [0, 0.3, 0]), (2.6, 0.1, 1.5),
            (1.4, 0.1, 1.5)]
    bd, images, lf = breakdown(store, display, eyes)
    yield display, bd, images, lf
    lf.close()


@pytest.mark.slow
def test_parts_add_up_to_the_error(full_parallax):
    """Shares sum to the MSE, maps to the squared-error map, and that MSE is the one of the
    public perceived and ideal views computed here."""
    display, bd, images, lf = full_parallax
    cams = [b.camera for b in bd]
    err = perceived_views(display, images[..., :3], cams) - ideal_views(lf.renderer, cams,
                                                                         display.screen_size)
    for b, e in zip(bd[:3], err):
        mse = float(np.mean(e.astype(np.float64) ** 2))
        assert b.total_mse == pytest.approx(mse, rel=1e-5) and mse > 0
        assert sum(b.share.values()) == pytest.approx(b.total_mse, rel=1e-12)
        assert np.allclose(sum(b.maps.values()), (e.astype(np.float64) ** 2).mean(-1), atol=1e-9)
        assert np.allclose(sum(b.diffs.values()), e, atol=1e-6)
        assert sum(b.fractions().values()) == pytest.approx(1.0)
        assert set(b.summary()["parts"]) == set(PARTS)


@pytest.mark.slow
def test_geometric_part_vanishes_at_full_parallax(full_parallax):
    """h = 1 and an eye at V's height and distance: the perfect display's view is the ideal one
    (any x); an eye above V sees the vertical parallax a horizontal-parallax display lacks."""
    _, (at_v, aside, above, _, _), _, _ = full_parallax
    for b in (at_v, aside):
        assert b.mse["geometric"] < 1e-12
        assert np.abs(b.images["geometric"] - b.images["ideal"]).max() < 1e-5
    assert above.mse["geometric"] > 1e-5
    assert above.share["geometric"] > 0.2 * above.total_mse


def nearest_centre_lookup(display, images, cam, tol):
    """Eye pixels whose ray through X continues to within ``tol`` m of a virtual centre E' that
    lights X, and that centre's projector image read there (the analytic predictor's unfolded
    bilinear lookup, written out with scipy): ``(mask (H, W), reference (M, 3), number of those
    centres reached through a mirror)``."""
    from scipy.ndimage import map_coordinates

    d = cam.ray_directions(display.screen_size)
    o = np.asarray(cam.position)
    x = o + d * (-o[2] / d[..., 2])[..., None]
    D = display.projector_distance
    e_x = x[..., 0] + (x[..., 0] - o[0]) * D / o[2]                # continued to z = -D
    (sw, sh), (ny, nx) = display.screen_size, images.shape[1:3]
    mask, ref, reflected = np.zeros(x.shape[:2], bool), [], 0
    for r, c in np.ndindex(*mask.shape):
        X = x[r, c]
        if abs(X[0]) > 0.95 * sw / 2 or abs(X[1]) > 0.95 * sh / 2:
            continue
        for v in display.virtual_centres():
            lo, hi = v.screen_range
            if abs(e_x[r, c] - v.position[0]) < tol and lo <= X[0] <= hi:
                u0, u1 = display.projectors[v.projector].image_range
                fi = (v.sign * X[0] + v.shift - u0) * nx / (u1 - u0) - 0.5
                fj = (sh / 2 - X[1]) * ny / sh - 0.5
                img = images[v.projector]
                ref.append([map_coordinates(img[..., ch], [[fj], [fi]], order=1,
                                            mode="nearest")[0] for ch in range(3)])
                mask[r, c] = True
                reflected += v.reflections != 0
                break
    return mask, np.asarray(ref), reflected


@pytest.mark.slow
def test_spatial_view_is_what_the_nearest_projector_draws(full_parallax):
    """Where the eye's ray through X continues to (nearly) a real projector E_k, the spatial view
    is projector k's rendered image read bilinearly at X (the light field's own rays)."""
    display, (b, *_), images, _ = full_parallax
    near, ref, _ = nearest_centre_lookup(display, images, b.camera, tol=0.01)
    assert near.sum() >= 20 and ref.max() > 0.05
    assert np.abs(b.images["spatial"][near] - ref).max() < 0.02 * ref.max()


@pytest.mark.slow
def test_spatial_view_on_a_split_layout(store):
    """The same on the seed's split layout (side mirrors split every image; a virtual centre's
    pixel grid is the W wide window about it), for direct and reflected centres alike."""
    from lfsim.display_model import Display

    display = Display.design(12, resolution=(64, 36))
    V = display.observer
    bd, images, lf = breakdown(store, display, [tuple(V), tuple(V + [0.25, 0, 0])],
                               eye=(400, 5), fov=40.0)
    lf.close()
    reflected = 0
    for b in bd:
        near, ref, n = nearest_centre_lookup(display, images, b.camera, tol=0.001)
        assert near.sum() >= 10 and ref.max() > 0.02
        assert np.abs(b.images["spatial"][near] - ref).max() < 0.03 * ref.max()
        reflected += n
    assert reflected > 0                       # pixels seen through a mirror-folded centre


@pytest.fixture(scope="module")
def single_view(store):
    """h = 0: one perspective from V; eyes at V and 0.1, 0.2, 0.4 m aside."""
    display = display_with(h=0.0)
    V = display.observer
    bd, _, lf = breakdown(store, display, [tuple(V + [dx, 0, 0]) for dx in (0, 0.1, 0.2, 0.4)])
    lf.close()
    return bd


@pytest.mark.slow
def test_geometric_part_grows_with_the_eye_offset_at_h0(single_view):
    geo = [b.mse["geometric"] for b in single_view]
    assert geo[0] < 1e-12                                          # from V itself: exact
    assert 1e-6 < geo[1] < geo[2] < geo[3]
    assert single_view[3].share["geometric"] > 0.5 * single_view[3].total_mse


@pytest.mark.slow
def test_angular_part_vanishes_when_all_views_agree(single_view):
    """At h = 0 every projector draws the same image, so the finite row adds nothing: the
    predicted view is the spatial one (this also checks the spatial stage's rays exactly)."""
    for b in single_view:
        assert b.mse["angular"] < 1e-10 and b.mse["spatial"] > 1e-6


@pytest.mark.slow
def test_angular_part_shrinks_with_denser_views(store):
    """Three times the projectors (lobe 1.2 x the pitch each): less crosstalk between views."""
    eye = tuple(display_with().observer + [0.15, 0, 0])
    ang = []
    for n in (12, 36):
        bd, _, lf = breakdown(store, display_with(count=n), [eye])
        lf.close()
        ang.append(bd[0].mse["angular"])
    assert ang[1] < 0.5 * ang[0]


@pytest.mark.slow
def test_coverage_is_all_outside_the_viewing_zone(full_parallax):
    """An eye beyond every screen point's FOV sees the dark screen: the whole error is coverage;
    one at the zone's edge sees part of it unlit, which only coverage counts."""
    outside, edge = full_parallax[1][3:]
    assert not outside.lit.any() and outside.unlit.any()
    assert outside.share["coverage"] == pytest.approx(outside.total_mse) and outside.total_mse > 0
    assert outside.total_mse == pytest.approx(np.mean(outside.images["ideal"] ** 2))
    for k in ("geometric", "spatial", "angular"):
        assert outside.mse[k] == 0.0 and outside.share[k] == 0.0
    assert edge.lit.any() and edge.unlit.any() and edge.share["coverage"] > 0
    assert np.all(edge.images["predicted"][edge.unlit] == 0)
    assert np.all(edge.maps["spatial"][edge.unlit] == 0)


@pytest.mark.slow
def test_eye_model_over_the_ideal_view(full_parallax):
    """The thin-lens eye over the ideal-view renderer (another per-pinhole predictor): a 4 mm
    pupil focused on the screen keeps the volume near the screen as sharp as the pinhole (these
    25 mrad pixels); a 30 mm one focused 1.2 m in front of the screen blurs it by about 3 px
    (c = 30 mm x |1/0.3 - 1/1.5| = 80 mrad)."""
    from lfsim.observer import Eye

    display, (b, *_), _, lf = full_parallax
    pin = b.images["ideal"]

    def render(cams):
        return ideal_views(lf.renderer, cams, display.screen_size)

    def detail(img):                                   # mean squared horizontal gradient
        return float(np.mean(np.diff(img.astype(np.float64), axis=1) ** 2))

    sharp = Eye.from_camera(b.camera, focus="screen", samples=16).view(render, display.screen_size)
    blurred = Eye.from_camera(b.camera, focus=1.2, pupil_diameter=0.03,
                              samples=32).view(render, display.screen_size)
    assert np.abs(sharp.mean() - pin.mean()) < 0.02 * pin.mean()    # blur keeps the light
    assert np.abs(blurred.mean() - pin.mean()) < 0.05 * pin.mean()
    assert detail(sharp) > 0.8 * detail(pin) and detail(blurred) < 0.6 * detail(pin)
