"""File readers: every format returns exactly the voxels of the matching real .npy, region reads
equal slices of the full array, spacing comes from the header, and bad input fails in one line."""

from __future__ import annotations

import json
import os
import shutil

import numpy as np
import pytest

from lfsim.errors import LfsimError
from lfsim.volume.open import NonFiniteFilter, check_finite, open_volume
from lfsim.volume.raw import ArraySource, RawSource

ALL = (slice(None),) * 3


def regions(shape, seed=0):
    """Full, corner, last-voxel, border-straddling (clipped) and random regions as slices."""
    nz, ny, nx = shape
    out = [ALL, (slice(0, 1),) * 3, (slice(nz - 1, nz), slice(ny - 1, ny), slice(nx - 1, nx)),
           (slice(nz - 3, nz + 5), slice(-4, None), slice(0, nx + 100)),
           (slice(5, 5), slice(0, 2), slice(0, 2))]
    rng = np.random.default_rng(seed)
    for _ in range(4):
        lo = [int(rng.integers(0, n)) for n in shape]
        out.append(tuple(slice(a, a + int(rng.integers(1, 40))) for a in lo))
    return out


def assert_reads(src, ref):
    """The source equals ``ref`` in shape, dtype and every test region."""
    assert src.shape == ref.shape and src.dtype == ref.dtype.newbyteorder("=")
    for r in regions(ref.shape):
        got = src.read(*r)
        assert got.flags.c_contiguous and got.dtype.isnative
        np.testing.assert_array_equal(got, ref[r], err_msg=str(r))


def one_line(excinfo, *parts):
    msg = str(excinfo.value)
    assert "\n" not in msg, msg
    for p in parts:
        assert p in msg, (p, msg)


@pytest.fixture(scope="module")
def orig(volumes_dir):
    return lambda name, file: volumes_dir / name / "original" / file


# -- real files in their published formats ---------------------------------------------------
@pytest.mark.parametrize("name, file, fmt, spacing", [
    ("embryo", "embryo.slc", "slc", (1.0, 1.0, 1.0)),
    ("neghip", "neghip.slc", "slc", (1.0, 1.0, 1.0)),
    ("hydrogen", "hydrogen.vti", "vti", (1.0, 1.0, 1.0)),
    ("ironprot", "ironProt.vtk", "vtk", (1.0, 1.0, 1.0)),
    ("chris_t1", "chris_t1.nii.gz", "nifti", (0.88, 0.88, 0.88)),
    ("mni152_2009a_t1", "mni_icbm152_t1_tal_nlin_sym_09a_converted.nii.gz", "nifti", (1, 1, 1)),
    ("headsq", "quarter.nhdr", "nrrd", (3.2, 3.2, 1.5)),  # detached header, 93 raw slice files
])
def test_real_file_matches_npy(orig, real_volume, name, file, fmt, spacing):
    src = open_volume(orig(name, file))
    assert_reads(src, real_volume(name))
    np.testing.assert_allclose(src.spacing, spacing, rtol=1e-6)
    d = src.describe()
    assert d["format"] == fmt and d["path"].endswith(file) and d["shape_zyx"] == list(src.shape)
    json.dumps(d)


def test_headsq_concatenated_raw(orig, real_volume, tmp_path):
    p = tmp_path / "headsq.raw"
    p.write_bytes(b"".join(orig("headsq", f"quarter.{i}").read_bytes() for i in range(1, 94)))
    src = open_volume(p, shape=(93, 64, 64), dtype="int16", byte_order="little",
                      spacing=(3.2, 3.2, 1.5))
    assert_reads(src, real_volume("headsq"))
    assert src.spacing == (3.2, 3.2, 1.5) and src.describe()["format"] == "raw"
    series = RawSource([orig("headsq", f"quarter.{i}") for i in range(1, 94)], (93, 64, 64),
                       "int16", byte_order="little")
    assert_reads(series, real_volume("headsq"))


# -- formats written here from a real volume -------------------------------------------------
def test_raw_big_endian_and_offset(real_volume, tmp_path):
    ref = np.asarray(real_volume("stent_ct"))
    p = tmp_path / "stent.bin"
    p.write_bytes(b"HDR!" * 4 + ref.astype(">i2").tobytes())
    assert_reads(open_volume(p, shape=ref.shape, dtype="int16", byte_order="big", offset=16), ref)


def test_npy_any_byte_order(real_volume, tmp_path):
    ref = np.asarray(real_volume("stent_ct"))
    np.save(tmp_path / "be.npy", ref.astype(">i2"))
    src = open_volume(tmp_path / "be.npy", spacing=(1, 2, 3))
    assert_reads(src, ref)
    assert src.spacing == (1.0, 2.0, 3.0)


@pytest.mark.parametrize("encoding", ["raw", "gzip"])
def test_nrrd(real_volume, tmp_path, encoding):
    import nrrd
    ref = np.asarray(real_volume("headsq"))
    p = tmp_path / "headsq.nrrd"
    nrrd.write(str(p), ref, {"encoding": encoding, "space": "left-posterior-superior",
                             "space directions": np.diag([0.5, 0.6, 2.0])}, index_order="C")
    src = open_volume(p)
    assert_reads(src, ref)
    np.testing.assert_allclose(src.spacing, (0.5, 0.6, 2.0))


@pytest.mark.parametrize("compression", [None, "zlib"])
def test_tiff(real_volume, tmp_path, compression):
    import tifffile
    ref = np.asarray(real_volume("neghip"))
    tifffile.imwrite(tmp_path / "neghip.tif", ref, compression=compression)
    assert_reads(open_volume(tmp_path / "neghip.tif"), ref)


@pytest.mark.parametrize("zarr_format", [2, 3])
def test_zarr_array(real_volume, tmp_path, zarr_format):
    import zarr
    ref = np.asarray(real_volume("headsq"))
    zarr.create_array(str(tmp_path / "h.zarr"), data=ref.astype(">i2"), chunks=(16, 32, 32),
                      zarr_format=zarr_format)
    src = open_volume(tmp_path / "h.zarr")
    assert_reads(src, ref)
    assert src.describe()["chunks_zyx"] == [16, 32, 32]


@pytest.mark.parametrize("version", ["0.4", "0.5"])
def test_ome_zarr_picks_full_resolution(real_volume, tmp_path, version):
    import zarr
    ref = np.asarray(real_volume("neghip"))
    g = zarr.open_group(str(tmp_path / "img.ome.zarr"), mode="w",
                        zarr_format=2 if version == "0.4" else 3)
    g.create_array("1", data=ref[None, ::2, ::2, ::2], chunks=(1, 16, 16, 16))  # listed first
    g.create_array("0", data=ref[None], chunks=(1, 16, 16, 16))
    axes = [{"name": "c", "type": "channel"}] + \
        [{"name": n, "type": "space", "unit": "micrometer"} for n in "zyx"]
    ms = [{"axes": axes, "datasets": [
        {"path": "1", "coordinateTransformations": [{"type": "scale", "scale": [1, 6, 4, 2]}]},
        {"path": "0", "coordinateTransformations": [{"type": "scale", "scale": [1, 3, 2, 1]}]}]}]
    if version == "0.4":  # attributes of the group; 0.5 nests them under "ome"
        g.attrs["multiscales"] = [{"version": "0.4", **ms[0]}]
    else:
        g.attrs["ome"] = {"version": "0.5", "multiscales": ms}
    src = open_volume(tmp_path / "img.ome.zarr")
    assert_reads(src, ref)
    assert src.spacing == (1.0, 2.0, 3.0) and src.describe()["dataset"] == "0"
    assert src.describe()["unit"] == "micrometer"


# -- VTK's files, written by VTK -------------------------------------------------------------
#: a direction matrix (columns: world directions of array x, y, z): x -> -y, y -> +x, z -> +z
DIRECTION = np.array([[0.0, 1, 0], [-1, 0, 0], [0, 0, 1]])


def _image(ref, spacing, direction=None):
    import pyvista as pv

    img = pv.ImageData(dimensions=ref.shape[::-1], spacing=spacing, origin=(4.0, -2.0, 7.0))
    img.point_data["vectors"] = np.zeros((ref.size, 3), np.float32)  # not the scalar to read
    img.point_data["rho"] = ref.ravel()
    img.point_data.active_scalars_name = "rho"
    if direction is not None:
        img.direction_matrix = direction
    return img


def _xml_writer(img, path, mode: str, compressor: str):
    import vtk

    w = vtk.vtkXMLImageDataWriter()
    w.SetInputData(img)
    w.SetFileName(str(path))
    {"appended-raw": w.SetDataModeToAppended, "appended-base64": w.SetDataModeToAppended,
     "binary": w.SetDataModeToBinary, "ascii": w.SetDataModeToAscii}[mode]()
    w.SetEncodeAppendedData(mode == "appended-base64")
    getattr(w, f"SetCompressorTypeTo{compressor}")()
    w.SetBlockSize(4096)  # many blocks: a region inflates only some
    assert w.Write() == 1


@pytest.mark.parametrize("mode", ["appended-raw", "appended-base64", "binary", "ascii"])
@pytest.mark.parametrize("compressor", ["None", "ZLib", "LZ4", "LZMA"])
def test_vti_written_by_vtk(real_volume, tmp_path, mode, compressor):
    if mode == "ascii" and compressor != "None":
        pytest.skip("VTK writes ASCII uncompressed")
    ref = np.asarray(real_volume("hydrogen"))[:, :40, :50]
    p = tmp_path / "h.vti"
    _xml_writer(_image(ref, (0.5, 1.5, 2.5), DIRECTION), p, mode, compressor)
    src = open_volume(p)
    assert_reads(src, ref)
    assert src.spacing == (0.5, 1.5, 2.5) and src.describe()["array"] == "rho"
    np.testing.assert_array_equal(src.orientation, DIRECTION)
    assert src.space is None and src.unit is None


def test_vti_saved_by_pyvista_lz4(real_volume, tmp_path):
    """The issue's case: pyvista's LZ4-compressed .vti."""
    ref = np.asarray(real_volume("headsq"))
    _image(ref, (3.2, 3.2, 1.5)).save(tmp_path / "h.vti", compression="lz4")
    assert_reads(open_volume(tmp_path / "h.vti"), ref)


def test_vti_appended_truncated(real_volume, tmp_path):
    ref = np.asarray(real_volume("hydrogen"))
    _xml_writer(_image(ref, (1, 1, 1)), tmp_path / "h.vti", "appended-raw", "ZLib")
    with pytest.raises(LfsimError) as e:
        open_volume(_truncate(tmp_path / "h.vti", tmp_path / "cut.vti", 0.5)).read(*ALL)
    one_line(e, "cut.vti", "VTK")


def test_vtr_written_by_vtk(real_volume, tmp_path):
    import pyvista as pv
    ref = np.asarray(real_volume("headsq"))
    nz, ny, nx = ref.shape
    grid = pv.RectilinearGrid(np.arange(nx) * 3.2, np.arange(ny) * 3.2, 10 + np.arange(nz) * 1.5)
    grid.point_data["v"] = ref.ravel()
    grid.save(tmp_path / "h.vtr")
    src = open_volume(tmp_path / "h.vtr")
    assert_reads(src, ref)
    np.testing.assert_allclose(src.spacing, (3.2, 3.2, 1.5))
    uneven = pv.RectilinearGrid(np.arange(nx) ** 2.0, np.arange(ny) * 1.0, np.arange(nz) * 1.0)
    uneven.point_data["v"] = ref.ravel()
    uneven.save(tmp_path / "u.vtr")
    with pytest.raises(LfsimError) as e:
        open_volume(tmp_path / "u.vtr")
    one_line(e, "uneven x spacing", "resample")


@pytest.mark.parametrize("binary", [True, False])
@pytest.mark.parametrize("name", ["headsq", "hydrogen", "neghip"])  # int16, float32, uint8
def test_legacy_vtk_written_by_vtk(real_volume, tmp_path, binary, name):
    """VTK 9 writes legacy files (version 5.1) with METADATA blocks and, for uint8, ASCII
    COLOR_SCALARS as fractions of 255: VTK's reader reads them all back exactly."""
    ref = np.asarray(real_volume(name))
    img = _image(ref, (3.2, 3.2, 1.5))
    img.point_data.remove("vectors")
    img.GetPointData().GetArray("rho").SetComponentName(0, "density")  # VTK writes METADATA
    img.save(tmp_path / "v.vtk", binary=binary)
    if name == "headsq":  # the issue's case: the hand-written parser failed on b'METADATA'
        assert b"\nMETADATA\n" in (tmp_path / "v.vtk").read_bytes()
    src = open_volume(tmp_path / "v.vtk")
    assert_reads(src, ref)
    assert src.spacing == (3.2, 3.2, 1.5)


def test_legacy_vtk_in_memory_limit(real_volume, tmp_path, monkeypatch):
    ref = np.asarray(real_volume("neghip"))
    _image(ref, (1, 1, 1)).save(tmp_path / "v.vtk")
    monkeypatch.setenv("LFSIM_IN_MEMORY_GIB", str(ref.nbytes / 2 / 2**30))
    with pytest.raises(LfsimError) as e:
        open_volume(tmp_path / "v.vtk")
    one_line(e, "loaded whole", "in-memory limit", "Zarr", "--zoom", "LFSIM_IN_MEMORY_GIB")
    monkeypatch.setenv("LFSIM_IN_MEMORY_GIB", str(2 * ref.nbytes / 2**30))
    assert_reads(open_volume(tmp_path / "v.vtk"), ref)
    # refused from the header, before VTK would try to allocate 256 GiB
    monkeypatch.delenv("LFSIM_IN_MEMORY_GIB")
    (tmp_path / "huge.vtk").write_text(
        "# vtk DataFile Version 3.0\nt\nBINARY\nDATASET STRUCTURED_POINTS\nDIMENSIONS 4096 4096 "
        "4096\nSPACING 1 1 1\nORIGIN 0 0 0\nPOINT_DATA 68719476736\nSCALARS v float 1\n"
        "LOOKUP_TABLE default\n")
    with pytest.raises(LfsimError) as e:
        open_volume(tmp_path / "huge.vtk")
    one_line(e, "holds 256.0 GiB", "above the 4.0 GiB in-memory limit")


@pytest.mark.parametrize("suffix, compressed", [(".mhd", False), (".mha", False), (".mha", True)])
def test_metaimage_written_by_vtk(real_volume, tmp_path, suffix, compressed):
    import vtk
    ref = np.asarray(real_volume("headsq"))
    w = vtk.vtkMetaImageWriter()
    w.SetInputData(_image(ref, (3.2, 3.2, 1.5), DIRECTION))
    w.SetFileName(str(tmp_path / f"h{suffix}"))
    w.SetCompression(compressed)
    w.Write()
    src = open_volume(tmp_path / f"h{suffix}")
    assert_reads(src, ref)
    assert src.spacing == (3.2, 3.2, 1.5) and src.describe()["format"] == "mha"
    # VTK writes 'AnatomicalOrientation = ???': no patient frame, the direction as written
    np.testing.assert_array_equal(src.orientation, DIRECTION)
    assert src.space is None
    slabbed = getattr(src, "_raw", None) is not None  # read with pread, not loaded whole
    assert slabbed == (not compressed)
    if suffix == ".mhd":
        assert {p.suffix for p in src.inputs()} == {".mhd", ".raw"}
        raw = tmp_path / "h.raw"
        os.truncate(raw, raw.stat().st_size // 2)
        with pytest.raises(LfsimError) as e:
            open_volume(tmp_path / "h.mhd")
        one_line(e, "h.raw", "truncated")


def test_metaimage_with_anatomical_orientation_is_lps(real_volume, tmp_path):
    """A MetaImage naming its orientation (as ITK writes it) lies in LPS: the RAS orientation
    flips the world x and y rows."""
    import vtk
    ref = np.asarray(real_volume("neghip"))
    w = vtk.vtkMetaImageWriter()
    w.SetInputData(_image(ref, (1, 1, 1), DIRECTION))
    w.SetFileName(str(tmp_path / "n.mhd"))
    w.SetCompression(False)
    w.Write()
    hdr = tmp_path / "n.mhd"
    hdr.write_text(hdr.read_text().replace("AnatomicalOrientation = ???",
                                           "AnatomicalOrientation = RAI"))
    src = open_volume(hdr)
    assert src.space == "RAS"
    np.testing.assert_array_equal(src.orientation, np.diag([-1.0, -1.0, 1.0]) @ DIRECTION)


# -- dtype policy ----------------------------------------------------------------------------
def test_dtype_policy(real_volume, tmp_path):
    ref = np.asarray(real_volume("neghip"))
    np.save(tmp_path / "f8.npy", ref.astype(np.float64) / 255)
    src = open_volume(tmp_path / "f8.npy")
    assert src.dtype == np.float32 and src.describe()["stored_dtype"] == "<f8"
    np.testing.assert_array_equal(src.read(*ALL), (ref / 255).astype(np.float32))
    for values, expect in [(ref, np.uint8), (ref.astype(np.int32) - 100, np.int16),
                           (ref.astype(np.int64) * 1000, np.float32)]:
        np.save(tmp_path / "i.npy", values.astype(np.int32))
        src = open_volume(tmp_path / "i.npy")
        assert src.dtype == expect
        np.testing.assert_array_equal(src.read(*ALL), values)
    np.save(tmp_path / "wide.npy", ref.astype(np.int64) << 30)
    with pytest.raises(LfsimError) as e:
        open_volume(tmp_path / "wide.npy")
    one_line(e, "int64 values span [0, 273804165120]", "rescale")
    np.save(tmp_path / "c.npy", ref.astype(np.complex64))
    with pytest.raises(LfsimError) as e:
        open_volume(tmp_path / "c.npy")
    one_line(e, "unsupported dtype complex64")


# -- non-finite values -----------------------------------------------------------------------
@pytest.fixture
def nan_file(real_volume, tmp_path):
    a = np.array(real_volume("hydrogen"))
    a[3, 4, 5], a[3, 4, 6], a[10, 0, 0], a[40, 63, 63] = np.nan, np.inf, -np.inf, np.nan
    np.save(tmp_path / "nan.npy", a)
    return tmp_path / "nan.npy", a


def test_nonfinite_reject(nan_file):
    path, a = nan_file
    src = open_volume(path)
    assert isinstance(src, NonFiniteFilter) and src.describe()["nonfinite"] == "reject"
    np.testing.assert_array_equal(src.read(slice(0, 3), *ALL[1:]), a[:3])  # clean region reads
    with pytest.raises(LfsimError) as e:
        src.read(slice(2, 12), *ALL[1:])
    one_line(e, "3 non-finite voxels", "(z, y, x)=(3, 4, 5)", "nonfinite='zero'")
    for call in (lambda: check_finite(src.inner), lambda: src.stats(),
                 lambda: open_volume(path, validate=True)):
        with pytest.raises(LfsimError) as e:
            call()
        one_line(e, "4 non-finite voxels", "first at (z, y, x)=(3, 4, 5)")


def test_nonfinite_zero_and_clamp(nan_file):
    path, a = nan_file
    finite = np.isfinite(a)
    lo, hi = a[finite].min(), a[finite].max()
    zero = np.where(finite, a, 0)
    clamp = np.where(np.isposinf(a), hi, np.where(finite, a, lo))
    assert_reads(open_volume(path, nonfinite="zero"), zero)
    src = open_volume(path, nonfinite="clamp")
    assert_reads(src, clamp)
    st = src.stats()
    assert (st.vmin, st.vmax, st.nonfinite_count) == (lo, hi, 0)


# -- bad input -------------------------------------------------------------------------------
def test_raw_errors(tmp_path):
    p = tmp_path / "v.raw"
    p.write_bytes(bytes(1000))
    with pytest.raises(LfsimError) as e:
        open_volume(p, shape=(10, 10, 10), dtype="int16", byte_order="little")
    one_line(e, "holds 1000 bytes", "needs 2000 bytes", "truncated")
    with pytest.raises(LfsimError) as e:
        open_volume(p, shape=(10, 10, 5), dtype="int16")
    one_line(e, "byte_order is required for int16")
    with pytest.raises(LfsimError) as e:
        open_volume(p, dtype="uint8")
    one_line(e, "shape")
    with pytest.raises(LfsimError) as e:
        open_volume(p, shape=(10, 10, 10))
    one_line(e, "pass dtype=")
    with pytest.raises(LfsimError) as e:
        open_volume(p, shape=(10, 10, 10), dtype=bool)
    one_line(e, "unsupported dtype bool")
    with pytest.raises(LfsimError) as e:
        open_volume(tmp_path / "missing.raw", shape=(1, 1, 1), dtype="uint8")
    one_line(e, "missing.raw: file not found")
    assert open_volume(p, shape=(10, 10, 10), dtype="uint8").read(*ALL).shape == (10, 10, 10)


def test_header_formats_reject_raw_options(orig):
    with pytest.raises(LfsimError) as e:
        open_volume(orig("neghip", "neghip.slc"), shape=(66, 66, 66), dtype="uint8")
    one_line(e, "shape, dtype apply to raw files only")


def _truncate(src, dst, keep: float):
    data = src.read_bytes()
    dst.write_bytes(data[:int(len(data) * keep)])
    return dst


def test_truncated_and_corrupt_files(orig, real_volume, tmp_path):
    cases = [
        (orig("embryo", "embryo.slc"), "e.slc", 0.5, "SLC slice"),
        (orig("hydrogen", "hydrogen.vti"), "h.vti", 0.6, "VTK cannot read"),
        (orig("ironprot", "ironProt.vtk"), "i.vtk", 0.5, "i.vtk"),
        (orig("neghip", "neghip.slc"), "n.slc", 0.0002, "not an SLC file"),
    ]
    for src, name, keep, expect in cases:
        with pytest.raises(LfsimError) as e:
            open_volume(_truncate(src, tmp_path / name, keep)).read(*ALL)
        one_line(e, expect)
    # a gzip stream cut short fails when the missing slices are read
    nii = _truncate(orig("chris_t1", "chris_t1.nii.gz"), tmp_path / "c.nii.gz", 0.7)
    src = open_volume(nii)
    with pytest.raises(LfsimError) as e:
        src.read(*ALL)
    one_line(e, "c.nii.gz", "cannot read this NIfTI file", "EOFError")
    # .npy: bad header, and data cut off
    np.save(tmp_path / "ok.npy", np.asarray(real_volume("neghip")))
    data = (tmp_path / "ok.npy").read_bytes()
    (tmp_path / "bad.npy").write_bytes(data[:10] + b"garbage!" + data[18:])
    (tmp_path / "short.npy").write_bytes(data[:-100])
    for name in ("bad.npy", "short.npy"):
        with pytest.raises(LfsimError) as e:
            open_volume(tmp_path / name)
        one_line(e, name, ".npy")


def test_tiff_mismatched_pages(tmp_path):
    import tifffile
    p = tmp_path / "stack.tif"
    with tifffile.TiffWriter(p) as w:
        w.write(np.zeros((32, 32), np.uint8))
        w.write(np.zeros((32, 32), np.uint8))
        w.write(np.zeros((32, 30), np.uint8))
    with pytest.raises(LfsimError) as e:
        open_volume(p)
    one_line(e, "TIFF pages differ", "page 0 is (32, 32)", "page 2 is (32, 30)")


def test_zarr_group_ambiguous(tmp_path):
    import zarr
    g = zarr.open_group(str(tmp_path / "g.zarr"), mode="w")
    g.create_array("a", data=np.zeros((2, 3, 4), np.uint8))
    g.create_array("b", data=np.zeros((2, 3, 4), np.uint8))
    with pytest.raises(LfsimError) as e:
        open_volume(tmp_path / "g.zarr")
    one_line(e, "2 3D arrays", "dataset=")


def test_format_from_content_and_unknown(orig, real_volume, tmp_path):
    shutil.copy(orig("neghip", "neghip.slc"), tmp_path / "neghip.data")
    assert_reads(open_volume(tmp_path / "neghip.data"), real_volume("neghip"))
    (tmp_path / "x.data").write_bytes(b"\x00" * 64)
    with pytest.raises(LfsimError) as e:
        open_volume(tmp_path / "x.data")
    one_line(e, "cannot tell the file format")
    with pytest.raises(LfsimError) as e:
        open_volume(tmp_path / "x.data", nonfinite="ignore")
    one_line(e, "nonfinite='ignore' is not one of reject, zero, clamp")


def test_array_source_repr_and_describe(real_volume):
    src = ArraySource(np.asarray(real_volume("neghip")), spacing=(1, 2, 3), name="neghip")
    assert "size(x,y,z)=66x66x66" in repr(src) and "format=array" in repr(src)
    assert src.describe()["spacing_xyz"] == [1.0, 2.0, 3.0]
