"""The 3-D rig picture: the mesh has the right parts where the SPEC geometry puts them, and an
off-screen render is a non-blank PNG of the requested size."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from lfsim.display_model import Display, Placement
from lfsim.display_model.rig import rig_mesh, rig_picture
from lfsim.errors import LfsimError

pv = pytest.importorskip("pyvista")


@pytest.fixture(scope="module")
def display() -> Display:
    return Display.preset("holovizio72")


def test_parts_and_dimensions(display):
    place = Placement(position=(0.0, 0.05, 0.1), scale=0.4)
    mesh = rig_mesh(display, placement=place, model_shape=(10, 20, 40), eyes=[(0.1, 0.0, 2.0)],
                    frusta=3)
    assert set(mesh.keys()) == {"screen", "mirrors", "projectors", "mirrored_projectors",
                                "frusta", "model", "viewing_zone", "observer", "eyes"}
    w, h = display.screen_size
    np.testing.assert_allclose(mesh["screen"].bounds, (-w / 2, w / 2, -h / 2, h / 2, 0, 0))
    # mirrors: the planes x = ±W/2, the screen's height, from the screen back to the row
    depth = display.projector_distance
    mx = mesh["mirrors"]
    assert mx.n_cells == 2
    np.testing.assert_allclose(mx.bounds, (-w / 2, w / 2, -h / 2, h / 2, -depth, 0), atol=1e-12)
    # physical projectors: one per projector, on the row z = -D between the mirrors
    phys = mesh["projectors"].points
    assert len(phys) == display.projector_count
    np.testing.assert_allclose(phys[:, 2], -depth)
    assert np.abs(phys[:, 0]).max() <= w / 2
    # mirrored centres lie beyond the mirrors (mirror images of physical positions)
    virt = mesh["mirrored_projectors"].points
    assert len(virt) and (np.abs(virt[:, 0]) > w / 2 - 1e-9).all()
    reflected = np.where(virt[:, 0] > 0, w - virt[:, 0], -w - virt[:, 0])
    assert np.abs(reflected[:, None] - phys[None, :, 0]).min(axis=1).max() < 1e-9
    # frusta: 3 pyramids of 8 edges, apexes on the row, bases on the screen plane
    fr = mesh["frusta"]
    assert fr.n_cells == 24 and fr.n_points == 15
    np.testing.assert_allclose(np.unique(np.round(fr.points[:, 2], 9)), [-depth, 0.0])
    # the model's box: 12 edges, its longest edge = scale (x has 40 voxels), centred at position
    box = mesh["model"]
    assert box.n_cells == 12
    ext = np.subtract(box.bounds[1::2], box.bounds[::2])
    np.testing.assert_allclose(ext, [0.4, 0.2, 0.1], rtol=1e-9)
    np.testing.assert_allclose(box.center, place.position, atol=1e-12)
    # the viewing zone: apex at W / (2 tan(FOV/2)), at the observer's height
    z0 = w / (2 * math.tan(math.radians(display.fov_deg) / 2))
    zone = mesh["viewing_zone"]
    assert zone.bounds[4] == pytest.approx(z0)
    zmax = zone.bounds[5]
    assert zone.bounds[1] == pytest.approx(zmax * math.tan(math.radians(display.fov_deg) / 2) - w / 2)
    np.testing.assert_allclose(zone.points[:, 1], display.observer_height)
    np.testing.assert_allclose(mesh["observer"].points, [display.observer])
    np.testing.assert_allclose(mesh["eyes"].points, [(0.1, 0.0, 2.0)])


def test_optional_parts_are_left_out():
    plain = dataclasses.replace(Display.preset("small"), mirrors=False)
    mesh = rig_mesh(plain, frusta=0)
    assert "mirrors" not in mesh.keys() and "model" not in mesh.keys()
    assert "frusta" not in mesh.keys() and "eyes" not in mesh.keys()
    with pytest.raises(LfsimError, match="frusta"):
        rig_mesh(plain, frusta=-1)
    with pytest.raises(LfsimError, match="eye"):
        rig_mesh(plain, eyes=[(0.0, float("nan"), 1.0)])


def _egl_available() -> str | None:
    """Why an off-screen render cannot run here, or None."""
    import ctypes.util
    if ctypes.util.find_library("EGL") is None:
        return "libEGL not installed (Debian libegl1 libegl-mesa0 libgl1-mesa-dri)"
    return None


def test_off_screen_render_is_a_non_blank_png_of_the_requested_size(display, tmp_path):
    why = _egl_available()
    if why:
        pytest.skip(why)
    from PIL import Image

    out = rig_picture(display, tmp_path / "rig.png", placement=Placement(scale=0.4),
                      eyes=[(0.0, 0.0, 2.0)], size=(320, 200))
    img = np.asarray(Image.open(out).convert("RGB"), np.float64)
    assert img.shape == (200, 320, 3)
    assert (img < 200).any(axis=2).mean() > 0.02          # drawn parts on the white background
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 20
    assert [p.name for p in tmp_path.iterdir()] == ["rig.png"]   # no temporary left behind


def test_rig_picture_checks_the_path_first(display, tmp_path):
    with pytest.raises(LfsimError, match=r"\.png"):
        rig_picture(display, tmp_path / "rig.jpg")
    with pytest.raises(LfsimError, match="does not exist"):
        rig_picture(display, tmp_path / "missing" / "rig.png")
    assert list(tmp_path.iterdir()) == []


def test_whole_screen_mirrors_show_the_folded_centres():
    """unsplit72: projectors beyond |x| = W/2 sit at their mirror images (physical positions
    inside the cabinet) and all their light comes from the folded centre outside it."""
    d = Display.preset("unsplit72")
    mesh = rig_mesh(d)
    w = d.screen_width
    folded = [p for p in d.projectors if tuple(p.position) != tuple(p.physical_position)]
    assert folded
    virt = mesh["mirrored_projectors"].points
    np.testing.assert_allclose(np.sort(virt[:, 0]), np.sort([p.position[0] for p in folded]))
    assert (np.abs(virt[:, 0]) > w / 2).all()
    assert np.abs(mesh["projectors"].points[:, 0]).max() <= w / 2 + 1e-9
