"""A patient-frame volume is upright on the display too, not only in ``lfsim render`` (issue 14).

The check is independent of the code's matrices: the NIfTI affine puts a bright marker at the
patient's superior end (the volume of ``tests/volume/test_orientation.py``); the central
projectors' images of ``lfsim lightfield`` must show it in their top half. The turn is recorded
in the light field's render record, and a ``'model'`` mesh follows it.
"""

from __future__ import annotations

import json

import nibabel as nib
import numpy as np
import pytest

from lfsim.cli import main
from lfsim.display_model.exr import read_lightfield, read_render_record


@pytest.fixture(scope="module")
def patient(tmp_path_factory):
    """The store of a (z, y, x) volume whose affine runs i -> inferior, j -> left, k -> anterior,
    a bright block at the superior end (i small) centred on j and k; and that block's centre in
    index coordinates (x, y, z)."""
    ni, nj, nk = 24, 20, 16
    affine = np.array([[0.0, -1.5, 0, 15], [0, 0, 1.0, -8], [-2.0, 0, 0, 24], [0, 0, 0, 1]])
    xyz = np.zeros((ni, nj, nk), np.uint8)     # nibabel's (i, j, k)
    xyz[4:8, 8:12, 5:11] = 1                   # a faint body
    xyz[0:4, 8:12, 5:11] = 255                 # superior end
    tmp_path = tmp_path_factory.mktemp("patient")
    nib.save(nib.Nifti1Image(xyz, affine), tmp_path / "p.nii")
    store = tmp_path / "p.lfs"
    assert main(["preprocess", str(tmp_path / "p.nii"), "-o", str(store), "--brick", "8",
                 "--unit", "mm", "-q"]) == 0            # -q: nothing on stdout
    return store, (2.0, 10.0, 8.0)


def _rows_of_bright(image) -> np.ndarray:
    """Row indices (0 = top) of the pixels brighter than half the image's brightest."""
    lum = np.asarray(image, float)[..., :3].sum(-1)
    return np.nonzero(lum > 0.5 * lum.max())[0]


def test_lightfield_shows_the_head_upright(tmp_path, patient):
    store, _ = patient
    out = tmp_path / "lf.exr"
    assert main(["lightfield", str(store), "--display", "small", "-o", str(out), "--views", "3,4",
                 "--projector-size", "48x36", "--frames", "3", "--tf", "moderately_opaque",
                 "-q"]) == 0
    images, _, views, headers = read_lightfield(out)
    for view, image in zip(views, images):
        rows = _rows_of_bright(image)
        assert rows.size > 0, view
        assert rows.max() < image.shape[0] // 2, (view, rows.min(), rows.max())  # top half
    # the turn is in the render record: observe rebuilds the same ideal view from it
    record = read_render_record(out, headers)
    o = np.asarray(record.placement.orientation)
    np.testing.assert_allclose(o @ [1, 0, 0], [0, -1, 0], atol=1e-12)  # array i (S->I) runs down


def test_display_show_and_json_state_the_turn(tmp_path, patient, capsys):
    store, _ = patient
    assert main(["display", "show", "small", "--store", str(store),
                 "-o", str(tmp_path / "rig.png"), "--json", "-q"]) == 0
    placement = json.loads(capsys.readouterr().out)["placement"]
    o = np.asarray(placement["orientation"])
    # i runs to the patient's inferior: down on the display (-y); j to the patient's left: the
    # viewers' right (+x); k to anterior: towards the viewers (+z)
    np.testing.assert_allclose(o, [[0, 1, 0], [-1, 0, 0], [0, 0, 1]], atol=1e-12)


def test_model_meshes_follow_the_turn(patient):
    """A ``'model'`` mesh vertex lands where the volume's geometry puts the same model point."""
    import trimesh

    from lfsim.display_model import Display, LightFieldRenderer, index_to_model
    from lfsim.display_model.meshes import MeshOverlay
    from lfsim.display_model.placement import transform_points
    from lfsim.renderer.tf.transfer_function import TransferFunction
    from lfsim.store.reader import BrickStore

    path, marker = patient
    store = BrickStore(path)
    shape, spacing = tuple(store.layout.shape), tuple(store.manifest["source"]["spacing_xyz"])
    model_point = transform_points(index_to_model(shape, spacing), marker)
    mesh = trimesh.Trimesh([model_point, model_point + [1e-3, 0, 0], model_point + [0, 1e-3, 0]],
                           [[0, 1, 2]])
    with LightFieldRenderer(store, Display.load("small"), TransferFunction.load("moderately_opaque"),
                            views=[3], resolution=(8, 6),
                            meshes=[MeshOverlay(mesh, frame="model")]) as lf:
        vertex = lf.meshes.meshes[0].vertices(lf.placement)[0]
        volume = transform_points(np.asarray(lf.renderer.geometry.voxel_to_world, float), marker)
        np.testing.assert_allclose(vertex, volume, atol=1e-12)
        assert vertex[1] > 0.1 * lf.placement.scale                    # superior: above centre


def test_placement_orientation_round_trip_fit_and_errors():
    from lfsim.display_model import Display, Placement
    from lfsim.errors import LfsimError

    o = [[0, 1, 0], [-1, 0, 0], [0, 0, 1]]
    p = Placement((0.1, 0, 0), (0, 30, 0), 0.4, o)
    assert Placement.from_dict(p.to_dict()) == p
    assert "orientation" not in Placement().to_dict()          # old records read the same
    # display = T R S O model: the model's +x (index x) goes where O, then R, send it
    np.testing.assert_allclose(p.model_to_display()[:3, 0], 0.4 * p.rotation @ [0, -1, 0])
    np.testing.assert_allclose(p.display_to_model() @ p.model_to_display(), np.eye(4),
                               atol=1e-12)
    # fit: a box long in x (2:1:1) turned upright must fit the screen's 0.9 m height, not width
    display = Display.load("small")
    fit = Placement.fit(display, (10, 10, 20), orientation=o)
    assert fit.scale == pytest.approx(0.9 * display.screen_height)
    assert Placement.fit(display, (10, 10, 20)).scale == pytest.approx(
        0.9 * min(display.screen_width, 2 * display.screen_height))
    with pytest.raises(LfsimError, match="orthogonal 3x3"):
        Placement(orientation=[[1, 0, 0], [0, 2, 0], [0, 0, 1]])
    with pytest.raises(LfsimError, match="orthogonal 3x3"):
        Placement.from_dict({**p.to_dict(), "orientation": "RAS"})


def test_every_placement_meets_the_store_turned(patient):
    """The study's and sequence's placements (no orientation of their own) are turned where they
    become a geometry; moving to the same placement again keeps the geometry (and so the
    recorded kernels)."""
    from lfsim.display_model import Display, LightFieldRenderer, Placement
    from lfsim.display_model.lightfield import placement_geometry
    from lfsim.renderer.tf.transfer_function import TransferFunction
    from lfsim.store.reader import BrickStore

    path, _ = patient
    store = BrickStore(path)
    plain = Placement(scale=0.4)                      # as sequence.runner._placement builds it
    up = placement_geometry(store, plain).voxel_to_world
    # index x runs inferior: one step along it goes down the display, never sideways
    step = np.asarray(up, float)[:3, 0]
    assert step[1] < 0 and abs(step[0]) < 1e-12 and abs(step[2]) < 1e-12
    with LightFieldRenderer(store, Display.load("small"), TransferFunction.load("moderately_opaque"),
                            views=[3], resolution=(8, 6), placement=plain) as lf:
        assert lf.placement.orientation is not None
        np.testing.assert_allclose(lf.renderer.geometry.voxel_to_world, up)
        geometry = lf.renderer.geometry
        lf.set_placement(plain)
        assert lf.renderer.geometry is geometry
        lf.set_placement(Placement(position=(0.0, 0.1, 0.0), scale=0.4))
        assert lf.renderer.geometry is not geometry and lf.placement.orientation is not None
