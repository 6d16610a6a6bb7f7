"""Orientation and unit carried from the file to the store and the default view (issue 14).

The upright check is independent of the code's matrices: markers are placed by the NIfTI affine
at the patient's superior end and left side; the default ``lfsim render`` must show the superior
marker at the top of the image and the left one on the image's right (a front view).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from lfsim.cli import main
from lfsim.volume.open import open_volume


def _patient_volume(mirrored: bool = False):
    """A (z, y, x) = (k, j, i) volume whose affine stores i -> inferior, j -> left, k -> anterior
    (``mirrored``: k -> posterior, a left-handed array), with a bright block at the superior end
    and one at the left side, both centred on the other axes."""
    ni, nj, nk = 24, 20, 16
    k = -1.0 if mirrored else 1.0
    affine = np.array([[0.0, -1.5, 0, 15], [0, 0, k, -8], [-2.0, 0, 0, 24], [0, 0, 0, 1]])
    xyz = np.zeros((ni, nj, nk), np.uint8)   # nibabel's (i, j, k)
    xyz[4:8, 12:16, 5:11] = 1                # the body: a faint box, centred
    xyz[0:3, 8:12, 5:11] = 255               # superior end: i small (i runs inferior)
    xyz[10:14, 17:20, 5:11] = 255            # left side: j large (j runs left)
    return xyz, affine


def test_nifti_orientation_and_unit_from_the_affine(tmp_path):
    import nibabel as nib

    xyz, affine = _patient_volume()
    img = nib.Nifti1Image(xyz, affine)
    img.header.set_xyzt_units("mm")
    nib.save(img, tmp_path / "p.nii.gz")
    src = open_volume(tmp_path / "p.nii.gz")
    assert src.space == "RAS" and src.unit == "millimeter"
    # nibabel's own reading of the affine: the patient axis each array axis runs along
    codes = nib.aff2axcodes(affine)                 # ('I', 'L', 'A') for i, j, k
    axis = {"R": (0, 1), "L": (0, -1), "A": (1, 1), "P": (1, -1), "S": (2, 1), "I": (2, -1)}
    for col, code in enumerate(codes):
        row, sign = axis[code]
        assert src.orientation[row, col] == pytest.approx(sign)
    np.testing.assert_allclose(src.spacing, (2.0, 1.5, 1.0))
    assert open_volume(tmp_path / "p.nii.gz", unit="um").unit == "micrometer"


def test_nrrd_lps_directions_and_units(tmp_path):
    import nrrd

    vol = np.zeros((6, 5, 4), np.int16)
    dirs = np.array([[0.0, 0.8, 0], [0, 0, -0.5], [-2.0, 0, 0]])  # rows: axes x, y, z in LPS
    nrrd.write(str(tmp_path / "v.nrrd"), vol, {"space": "left-posterior-superior",
                                                "space directions": dirs,
                                                "space units": ["mm", "mm", "mm"]},
               index_order="C")
    src = open_volume(tmp_path / "v.nrrd")
    assert src.space == "RAS" and src.unit == "millimeter"
    # LPS -> RAS negates the first two world coordinates; columns are the unit axes
    lps_cols = dirs.T / np.linalg.norm(dirs, axis=1)
    np.testing.assert_allclose(src.orientation, np.diag([-1, -1, 1]) @ lps_cols, atol=1e-12)
    np.testing.assert_allclose(src.spacing, (0.8, 0.5, 2.0))


@pytest.mark.parametrize("kw, spacing, unit", [
    ({"imagej": True, "resolution": (4.0, 2.0), "metadata": {"spacing": 3.0, "unit": "um"}},
     (0.25, 0.5, 3.0), "micrometer"),
    ({"resolution": (40.0, 20.0), "resolutionunit": "CENTIMETER"}, (0.25, 0.5, 0.25),
     "millimeter"),
    ({"metadata": {"axes": "ZYX", "PhysicalSizeX": 0.25, "PhysicalSizeY": 0.5,
                   "PhysicalSizeZ": 2.0, "PhysicalSizeXUnit": "mm"}}, (0.25, 0.5, 2.0),
     "millimeter"),
    ({}, (1.0, 1.0, 1.0), None),
])
def test_tiff_spacing_from_metadata(tmp_path, kw, spacing, unit):
    import tifffile

    vol = (np.arange(5 * 6 * 7) % 200).astype(np.uint8).reshape(5, 6, 7)
    name = "v.ome.tif" if "PhysicalSizeX" in kw.get("metadata", {}) else "v.tif"
    tifffile.imwrite(tmp_path / name, vol, **kw)
    src = open_volume(tmp_path / name)
    np.testing.assert_array_equal(src.read(*(slice(None),) * 3), vol)
    np.testing.assert_allclose(src.spacing, spacing)
    assert src.unit == unit


@pytest.mark.parametrize("mirrored", [False, True])
def test_default_render_shows_a_head_upright_from_the_front(tmp_path, capsys, mirrored):
    """Superior marker at the top, the patient's left on the image's right, also for a
    left-handed array (a mirror in the affine must not mirror the picture)."""
    import nibabel as nib
    from PIL import Image

    xyz, affine = _patient_volume(mirrored)
    nib.save(nib.Nifti1Image(xyz, affine), tmp_path / "p.nii")
    store = tmp_path / "p.lfs"
    assert main(["preprocess", str(tmp_path / "p.nii"), "-o", str(store), "--brick", "8",
                 "--unit", "mm", "--json"]) == 0
    built = json.loads(capsys.readouterr().out)
    assert built["source"]["space"] == "RAS" and built["source"]["unit"] == "millimeter"
    out = tmp_path / "p.png"
    assert main(["render", str(store), "-o", str(out), "--size", "96x96", "--frames", "2",
                 "--tf", "moderately_opaque"]) == 0
    img = np.asarray(Image.open(out).convert("L"), float)
    bright = img > img.max() * 0.5
    h, w = img.shape
    top = bright[: h // 3, w // 3: 2 * w // 3].sum()       # superior marker: top, centre
    right = bright[h // 3: 2 * h // 3, 2 * w // 3:].sum()  # left marker: the image's right
    wrong = bright[2 * h // 3:].sum() + bright[h // 3: 2 * h // 3, : w // 3].sum()
    assert top > 0 and right > 0 and wrong == 0, (top, right, wrong)


def test_front_view_rotation():
    """The anatomical front view: superior up (+y), anterior towards the camera (+z), the
    patient's left on the image's right (+x); a proper rotation. Other frames are left as the
    file's own (identity: the pre-orientation default view)."""
    from lfsim.renderer.camera import view_rotation

    r = view_rotation(np.eye(3), "RAS")
    np.testing.assert_array_equal(r @ [0, 0, 1], [0, 1, 0])    # superior -> up
    np.testing.assert_array_equal(r @ [0, 1, 0], [0, 0, 1])    # anterior -> towards the camera
    np.testing.assert_array_equal(r @ [-1, 0, 0], [1, 0, 0])   # left -> image right
    assert np.linalg.det(r) == pytest.approx(1.0)
    np.testing.assert_array_equal(view_rotation(None, None), np.eye(3))


def test_unit_and_orientation_follow_wrappers(tmp_path):
    from lfsim.volume.zoom import ZoomedSource

    np.save(tmp_path / "v.npy", np.zeros((4, 5, 6), np.float32))
    src = open_volume(tmp_path / "v.npy", unit="mm")     # float: wrapped by the NaN policy
    assert src.unit == "millimeter" and src.space is None
    d = ZoomedSource(src, 2).describe()
    assert (d["unit"], d["space"], d["orientation"]) == ("millimeter", None, np.eye(3).tolist())
    assert open_volume(tmp_path / "v.npy").describe()["unit"] is None
