"""File readers: every format returns exactly the voxels of the matching real .npy, region reads
equal slices of the full array, spacing comes from the header, and bad input fails in one line."""

from __future__ import annotations

import base64
import json
import shutil
import zlib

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


def _vti(path, array, spacing, *, appended: bool, compress: bool, ascii: bool = False,
         joint: bool = False):
    """Write a minimal VTK XML ImageData file the way VTK lays it out (``joint``: header and
    data base64-encoded as one run, as some other writers do)."""
    nz, ny, nx = array.shape
    raw = np.ascontiguousarray(array, "<f4").tobytes()
    if compress:
        bs = 4096
        blocks = [zlib.compress(raw[i:i + bs]) for i in range(0, len(raw), bs)]
        head = np.array([len(blocks), bs, len(raw) % bs] + [len(b) for b in blocks], "<u4")
        payload = [head.tobytes(), b"".join(blocks)]
    else:
        payload = [np.array([len(raw)], "<u4").tobytes(), raw]
    comp = ' compressor="vtkZLibDataCompressor"' if compress else ""
    if ascii:
        fmt, inline = 'format="ascii"', " ".join(f"{v:.9g}" for v in array.ravel())
    elif appended:
        fmt, inline = 'format="appended" offset="0"', ""
    else:
        runs = [b"".join(payload)] if joint else payload
        fmt, inline = 'format="binary"', b"".join(base64.b64encode(p) for p in runs).decode()
    ext = f"0 {nx - 1} 0 {ny - 1} 0 {nz - 1}"
    text = (f'<?xml version="1.0"?>\n<VTKFile type="ImageData" version="0.1" byte_order='
            f'"LittleEndian" header_type="UInt32"{comp}>\n<ImageData WholeExtent="{ext}" '
            f'Origin="0 0 0" Spacing="{" ".join(map(str, spacing))}">\n<Piece Extent="{ext}">\n'
            f'<PointData Scalars="rho">\n<DataArray type="Float32" Name="other" '
            f'NumberOfComponents="3" format="ascii"/>\n<DataArray type="Float32" Name="rho" {fmt}>'
            f'{inline}</DataArray>\n</PointData>\n</Piece>\n</ImageData>\n')
    tail = "</VTKFile>\n"
    if appended:
        data = b'<AppendedData encoding="raw">\n_' + b"".join(payload) + b"\n</AppendedData>\n"
        path.write_bytes(text.encode() + data + tail.encode())
    else:
        path.write_text(text + tail)


@pytest.mark.parametrize("layout", [dict(appended=True, compress=True),
                                    dict(appended=True, compress=False),
                                    dict(appended=False, compress=True, joint=True),
                                    dict(appended=False, compress=False),
                                    dict(appended=False, compress=False, joint=True),
                                    dict(appended=False, compress=False, ascii=True)])
def test_vti_layouts(real_volume, tmp_path, layout):
    ref = np.asarray(real_volume("hydrogen"))[:, :40, :50]
    p = tmp_path / "h.vti"
    _vti(p, ref, (0.5, 1.5, 2.5), **layout)
    src = open_volume(p)
    assert_reads(src, ref)
    assert src.spacing == (0.5, 1.5, 2.5)


def test_vti_appended_truncated(real_volume, tmp_path):
    p = tmp_path / "h.vti"
    _vti(p, np.asarray(real_volume("hydrogen")), (1, 1, 1), appended=True, compress=True)
    src = open_volume(_truncate(p, tmp_path / "cut.vti", 0.5))
    np.testing.assert_array_equal(src.read(slice(0, 2), *ALL[1:]), real_volume("hydrogen")[:2])
    with pytest.raises(LfsimError) as e:
        src.read(*ALL)
    one_line(e, "cut.vti: VTI compressed block", "is cut off")


def test_vtk_ascii_and_big_endian(real_volume, tmp_path):
    ref = np.asarray(real_volume("headsq"))[:20]
    head = ("# vtk DataFile Version 3.0\nheadsq\n{}\nDATASET STRUCTURED_POINTS\nDIMENSIONS 64 64 20"
            "\nSPACING 3.2 3.2 1.5\nORIGIN 0 0 0\nPOINT_DATA 81920\nSCALARS v short 1\n"
            "LOOKUP_TABLE default\n")
    (tmp_path / "b.vtk").write_bytes(head.format("BINARY").encode() + ref.astype(">i2").tobytes())
    (tmp_path / "a.vtk").write_text(head.format("ASCII") + " ".join(map(str, ref.ravel())))
    for name in ("a.vtk", "b.vtk"):
        src = open_volume(tmp_path / name)
        assert_reads(src, ref)
        assert src.spacing == (3.2, 3.2, 1.5)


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
        (orig("hydrogen", "hydrogen.vti"), "h.vti", 0.6, "VTI DataArray is not closed"),
        (orig("ironprot", "ironProt.vtk"), "i.vtk", 0.5, "needs 314432 bytes"),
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
