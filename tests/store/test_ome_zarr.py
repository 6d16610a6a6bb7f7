"""The store is valid OME-Zarr 0.5 and describes itself (issue 14), checked by other readers.

A real volume with known spacing (headsq: 3.2, 3.2, 1.5 mm), unit and a non-trivial orientation
is built once; then the OME-Zarr spec's own model (``ome-zarr-models``), zarr-python, TensorStore
and ``ome_zarr``'s reader open it, and the expected metadata and the pyramid's contents are
computed here from the source voxels, not by lfsim. The snippet of ``FORMAT.md`` is run as
written, so the document cannot go stale.
"""

from __future__ import annotations

import re
import warnings
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
import zarr

from lfsim.store.build import BuildParams, preprocess
from lfsim.volume.raw import NpySource

SPACING_XYZ = (3.2, 3.2, 1.5)
ROOT = Path(__file__).resolve().parents[2]
#: a rotation about z by 90° with x reflected: columns are the world directions of array x, y, z
ORIENTATION = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])


@pytest.fixture(scope="module")
def built(volumes_dir, tmp_path_factory):
    """(source voxels (z, y, x), store path, brick) for headsq in millimetres, oriented."""
    src = NpySource(volumes_dir / "headsq" / "headsq.npy", spacing=SPACING_XYZ)
    src.unit, src.orientation, src.space = "millimeter", ORIENTATION, "RAS"
    out = tmp_path_factory.mktemp("ome") / "headsq.zarr"
    preprocess(src, out, BuildParams(brick=16, empty_below=200.0, workers=1, parallel="threads"),
               progress=False)
    return src.read(slice(None), slice(None), slice(None)), out, 16


@contextmanager
def strict():
    """Any warning (zarr-python's 'not recognized as a component', ...) fails the test."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        yield


def box_pyramid(volume: np.ndarray, levels: int) -> list[np.ndarray]:
    """Reference: 2× box filter, odd last voxel replicated, integers rounded half to even."""
    out = [volume]
    for _ in range(levels - 1):
        v = np.pad(out[-1].astype(np.float64), [(0, n % 2) for n in out[-1].shape], mode="edge")
        mean = sum(v[i::2, j::2, k::2] for i in (0, 1) for j in (0, 1) for k in (0, 1)) / 8
        out.append(np.rint(mean).astype(volume.dtype))
    return out


def expected_transforms(level: int) -> tuple[list[float], list[float]]:
    """(scale, translation) of pyramid level ``level``, (z, y, x) in mm: voxel i of level L
    averages level-0 voxels 2^L i .. 2^L i + 2^L - 1, centred at 2^L i + (2^L - 1)/2."""
    zyx = np.array(SPACING_XYZ[::-1])
    return list(zyx * 2 ** level), list(zyx * (2 ** level - 1) / 2)


# -- the spec's own model -------------------------------------------------------------------------
def test_ome_zarr_models_validates_the_store(built):
    from ome_zarr_models.v05.image import Image

    _, path, _ = built
    with strict():
        image = Image.from_zarr(zarr.open_group(path, mode="r"))
    ms = image.attributes.ome.multiscales[0]
    assert [(a.name, a.type, a.unit) for a in ms.axes] == [(n, "space", "millimeter") for n in "zyx"]
    assert ms.type == "local_mean" and ms.metadata["args"]["factor"] == 2
    for level, ds in enumerate(ms.datasets):
        scale, translation = expected_transforms(level)
        assert ds.path == str(level)
        assert ds.coordinateTransformations[0].scale == pytest.approx(scale, rel=1e-12)
        assert ds.coordinateTransformations[1].translation == pytest.approx(translation, rel=1e-12)


# -- zarr-python: no warnings, names, and the pyramid's contents -------------------------------
def test_zarr_python_lists_the_store_without_warnings(built):
    volume, path, _ = built
    with strict():
        root = zarr.open_group(path, mode="r")
        members = dict(root.members(max_depth=None))
        root.tree()
    arrays = {k: v for k, v in members.items() if isinstance(v, zarr.Array)}
    assert all(a.metadata.dimension_names == ("z", "y", "x") for a in arrays.values())
    levels = [k for k in arrays if k.isdigit()]
    assert len(levels) == root.attrs["lfsim"]["levels"] == len(root.attrs["ome"]["multiscales"][0]["datasets"])
    ref = box_pyramid(volume, len(levels))
    for level in range(len(levels)):
        np.testing.assert_array_equal(arrays[str(level)][:], ref[level], err_msg=f"level {level}")


def test_orientation_unit_and_every_array_say_what_they_are(built):
    _, path, brick = built
    root = zarr.open_group(path, mode="r")
    lf = root.attrs["lfsim"]
    assert lf["unit"] == "millimeter" and lf["spacing_xyz"] == list(SPACING_XYZ)
    np.testing.assert_array_equal(lf["orientation"]["matrix"], ORIENTATION)
    assert lf["orientation"]["space"] == "RAS"
    for level in range(lf["levels"]):
        lv = root[f"lfsim/levels/{level}"]
        for name in ("bricks", "offset", "scale", "vmin", "vmax", "flags", "occupancy"):
            assert lv[name].attrs["lfsim"]["what"], name
        assert "offset" in lv["bricks"].attrs["lfsim"]["decode"]
        assert lv["bricks"].attrs["lfsim"]["padded"] == brick + 2 * lf["apron"]
        flags = np.unique(lv["flags"][:])
        assert set(map(str, flags)) <= set(lv["flags"].attrs["lfsim"]["values"])
    assert "manifest" in root["lfsim"].attrs["lfsim"]


# -- TensorStore and ome_zarr ---------------------------------------------------------------------
def test_tensorstore_reads_the_pyramid_with_axis_labels(built):
    import tensorstore as ts

    volume, path, _ = built
    root = zarr.open_group(path, mode="r")
    for level in range(root.attrs["lfsim"]["levels"]):
        arr = ts.open({"driver": "zarr3", "kvstore": {"driver": "file",
                                                      "path": str(path / str(level))}}).result()
        assert list(arr.domain.labels) == ["z", "y", "x"]
        np.testing.assert_array_equal(arr.read().result(), root[str(level)][:])
        assert arr.dtype.numpy_dtype == volume.dtype
    bricks = ts.open({"driver": "zarr3", "kvstore": {"driver": "file",          # sharded
                                                     "path": str(path / "lfsim/levels/0/bricks")}}).result()
    np.testing.assert_array_equal(bricks.read().result(), root["lfsim/levels/0/bricks"][:])


def test_ome_zarr_reader_finds_the_multiscale_image(built):
    from ome_zarr.io import parse_url
    from ome_zarr.reader import Reader

    volume, path, _ = built
    nodes = list(Reader(parse_url(str(path)))())
    image = nodes[0]
    assert [a["name"] for a in image.metadata["axes"]] == ["z", "y", "x"]
    assert [a.get("unit") for a in image.metadata["axes"]] == ["millimeter"] * 3
    ref = box_pyramid(volume, len(image.data))
    for level, data in enumerate(image.data):
        np.testing.assert_array_equal(np.asarray(data), ref[level])
        scale, translation = expected_transforms(level)
        ct = image.metadata["coordinateTransformations"][level]
        assert ct[0]["scale"] == pytest.approx(scale) and ct[1]["translation"] == pytest.approx(translation)


# -- FORMAT.md's snippet, as written ----------------------------------------------------------------
def format_snippet() -> str:
    text = (ROOT / "FORMAT.md").read_text()
    section = text[text.index("## Reading a brick without lfsim"):]
    return re.search(r"```python\n(.*?)```", section, re.DOTALL).group(1)


def test_format_md_snippet_decodes_a_brick(built):
    volume, path, B = built
    scope = {"STORE": str(path)}
    exec(compile(format_snippet(), "FORMAT.md", "exec"), scope)  # noqa: S102 -- our own doc
    assert scope["flag"] == 4, "the snippet's brick should be a stored one"
    i, j, k = scope["i"], scope["j"], scope["k"]
    want = volume[i * B:(i + 1) * B, j * B:(j + 1) * B, k * B:(k + 1) * B].astype(np.float32)
    scale = float(zarr.open_group(path, mode="r")["lfsim/levels/0/scale"][i, j, k])
    assert np.abs(scope["interior"] - want).max() <= scale / 2 * (1 + 1e-5)


# -- the sharded pyramid ------------------------------------------------------------------------------
@pytest.mark.parametrize("shape, brick", [((4096,) * 3, 32), ((93, 64, 64), 16), ((300, 70, 513), 32)])
def test_every_pyramid_shard_has_one_writer(shape, brick):
    """Each work unit's pyramid write (level 0 from its units; level L+1 from the units of level
    L, half their extent) starts on a shard boundary and stays inside one shard, so no two
    workers ever rewrite the same shard file."""
    from lfsim.store import format as fmt
    from lfsim.store.layout import OctreeLayout

    lay = OctreeLayout(shape, brick)
    writes = [(0, vox) for vox in (lay.unit_voxels(0, u) for u in lay.units(0))]
    writes += [(level + 1, tuple(slice(s.start // 2, -(-s.stop // 2)) for s in lay.unit_voxels(level, u)))
               for level in range(lay.levels - 1) for u in lay.units(level)]
    for level, region in writes:
        shard = fmt.pyramid_shard(level, brick, lay.unit) or (fmt.PYRAMID_CHUNK,) * 3
        for s, e in zip(region, shard):
            assert s.start % e == 0 and (s.stop - 1) // e == s.start // e, (level, region, shard)
    if shape == (4096,) * 3:                    # the count FORMAT.md gives: 16³ files, not 64³
        assert np.prod([n // e for n, e in zip(shape, fmt.pyramid_shard(0, 32, 8))]) == 16 ** 3


def test_pyramid_level_0_is_sharded_and_counted_in_files(built):
    _, path, brick = built
    root = zarr.open_group(path, mode="r")
    meta = root["0"].metadata
    assert meta.chunk_grid.chunk_shape == (8 * brick,) * 3         # one work unit of 8³ bricks
    assert root["0"].chunks == (64, 64, 64)                        # inner chunks, as zarr reads
    files = [p for p in (path / "0" / "c").rglob("*") if p.is_file()]
    shards = np.prod([-(-n // (8 * brick)) for n in root["0"].shape])
    assert len(files) == shards < np.prod([-(-n // 64) for n in root["0"].shape])


@pytest.mark.parametrize("how", ["flip", "delete", "truncate"])
def test_damaged_inner_chunk_of_a_pyramid_shard_is_refused(built, tmp_path, how):
    """A dropped inner chunk (its index entry removed, the index checksum recomputed) would read
    as zeros; the manifest's inner-chunk map refuses it, as the crc32c refuses a flip."""
    import shutil

    from lfsim.errors import LfsimError
    from lfsim.store import faults
    from lfsim.store.reader import BrickStore

    _, path, _ = built
    inner = [t for t in faults.targets(path) if t.array == "0"]
    assert inner and all(t.in_shard and not t.is_brick for t in inner)
    for n, target in enumerate(inner):
        copy = tmp_path / f"s{n}"
        shutil.copytree(path, copy)
        t = faults.Target(target.array, target.index, copy / target.file.relative_to(path),
                          target.span, target.inner)
        faults.damage(t, how, np.random.default_rng(n))
        with pytest.raises(LfsimError, match=r"0: .*(chunk|shard)"):
            BrickStore(copy).read_level(0)
        report = BrickStore(copy).verify(raise_on_problem=False)
        assert (target.array, target.index) in report.damaged, report.problems   # named


# -- the unit and orientation come from the source file, or from --unit --------------------------
def test_nifti_unit_spacing_and_orientation_reach_the_store(volumes_dir, tmp_path):
    """chris_t1.nii.gz: millimetres and the affine, read here with nibabel (not lfsim). Its
    affine is axis-aligned; the fixture above carries a non-trivial orientation."""
    import nibabel
    from ome_zarr_models.v05.image import Image

    from lfsim.volume.open import open_volume

    nii = volumes_dir / "chris_t1" / "original" / "chris_t1.nii.gz"
    header = nibabel.load(nii).header
    zooms = np.array(header.get_zooms()[:3], float)              # (i, j, k) = array (x, y, z)
    assert header.get_xyzt_units()[0] == "mm"
    out = tmp_path / "t1.zarr"
    preprocess(open_volume(str(nii)), out, BuildParams(brick=32, workers=1, parallel="threads"),
               progress=False)
    with strict():
        image = Image.from_zarr(zarr.open_group(out, mode="r"))
    ms = image.attributes.ome.multiscales[0]
    assert [a.unit for a in ms.axes] == ["millimeter"] * 3
    assert ms.datasets[1].coordinateTransformations[0].scale == pytest.approx(list(zooms[::-1] * 2))
    assert ms.datasets[1].coordinateTransformations[1].translation == pytest.approx(list(zooms[::-1] / 2))
    direction = nibabel.load(nii).affine[:3, :3] / zooms        # columns: world dirs of i, j, k
    stored = zarr.open_group(out, mode="r").attrs["lfsim"]["orientation"]
    np.testing.assert_allclose(stored["matrix"], direction, atol=1e-4)
    assert stored["space"] == "RAS"


def test_unit_flag_sets_the_axes_unit(volumes_dir, tmp_path, capsys):
    from lfsim import cli

    out = tmp_path / "h.zarr"
    assert cli.main(["preprocess", str(volumes_dir / "headsq" / "headsq.npy"), "-o", str(out),
                     "--brick", "16", "--spacing", "3.2,3.2,1.5", "--unit", "micrometer"]) == 0
    capsys.readouterr()
    axes = zarr.open_group(out, mode="r").attrs["ome"]["multiscales"][0]["axes"]
    assert [a.get("unit") for a in axes] == ["micrometer"] * 3
