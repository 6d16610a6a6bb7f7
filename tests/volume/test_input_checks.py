"""Bad inputs of every reader end in one-line LfsimErrors (issue 11): pipes, truncated files,
broken headers, files changed under a reader; a source's identity tells same from other data."""

from __future__ import annotations

import os
import threading

import numpy as np
import pytest

from lfsim._atomic import check_apart
from lfsim.errors import LfsimError
from lfsim.volume.open import open_volume
from lfsim.volume.raw import ArraySource, NpySource, RawSource
from lfsim.volume.source import check_input, same_identity

ALL = (slice(None),) * 3


def one_line(excinfo, *parts):
    msg = str(excinfo.value)
    assert "\n" not in msg, msg
    for p in parts:
        assert p in msg, (p, msg)


# -- non-regular inputs ----------------------------------------------------------------------
@pytest.fixture
def fifo(tmp_path):
    path = tmp_path / "pipe.raw"
    os.mkfifo(path)
    yield path
    # unblock a reader that (wrongly) opened the pipe, so a failing test cannot hang
    def poke():
        try:
            fd = os.open(path, os.O_WRONLY | os.O_NONBLOCK)
            os.close(fd)
        except OSError:
            pass
    threading.Thread(target=poke, daemon=True).start()


@pytest.mark.parametrize("kwargs", [{}, {"shape": (4, 4, 4), "dtype": "uint8"}, {"format": "npy"}])
def test_named_pipe_is_refused_not_read(fifo, kwargs):
    with pytest.raises(LfsimError) as e:
        open_volume(fifo, **kwargs)
    one_line(e, "named pipe", "regular file")


def test_check_input_kinds(tmp_path, fifo):
    (tmp_path / "f").write_bytes(b"x")
    assert check_input(tmp_path / "f") == tmp_path / "f"
    assert check_input(tmp_path, "dir") == tmp_path
    with pytest.raises(LfsimError, match="is a folder"):
        check_input(tmp_path, "file")
    with pytest.raises(LfsimError, match="file not found"):
        check_input(tmp_path / "missing")
    with pytest.raises(LfsimError, match="named pipe"):
        check_input(fifo, "any")


def test_folder_given_as_a_raw_file(tmp_path):
    with pytest.raises(LfsimError) as e:
        RawSource(tmp_path, (1, 1, 1), "uint8")
    one_line(e, "is a folder")


# -- truncation ------------------------------------------------------------------------------
def _stack(n=66):
    return (np.arange(n * 20 * 30) % 251).astype(np.uint8).reshape(n, 20, 30)


@pytest.mark.parametrize("kw", [{}, {"imagej": True}, {"compression": "zlib"}])
@pytest.mark.parametrize("keep", [1 / 60, 1 / 3, 0.999])
def test_truncated_tiff_is_refused(tmp_path, kw, keep):
    import tifffile

    full, cut = tmp_path / "full.tif", tmp_path / "cut.tif"
    tifffile.imwrite(full, _stack(), **kw)
    data = full.read_bytes()
    np.testing.assert_array_equal(open_volume(full).read(*ALL), _stack())
    cut.write_bytes(data[:int(len(data) * keep)])
    if keep > 0.99 and "compression" not in kw:  # the last bytes may be padding: then all is read
        try:
            np.testing.assert_array_equal(open_volume(cut).read(*ALL), _stack())
            return
        except LfsimError as e:
            assert "\n" not in str(e)
            return
    with pytest.raises(LfsimError) as e:
        open_volume(cut)
    one_line(e, str(cut))


def test_raw_file_truncated_while_open_is_an_error_not_sigbus(tmp_path):
    """A memory map would die of SIGBUS (killing this test run); pread reads come up short."""
    vol = _stack(16)
    path = tmp_path / "v.raw"
    path.write_bytes(vol.tobytes())
    src = RawSource(path, vol.shape, "uint8")
    np.testing.assert_array_equal(src.read(*ALL), vol)
    os.truncate(path, vol[:5].nbytes)
    np.testing.assert_array_equal(src.read(slice(0, 5), *ALL[1:]), vol[:5])
    with pytest.raises(LfsimError) as e:
        src.read(slice(3, 9), slice(2, 7), slice(1, 4))
    one_line(e, str(path), "truncated")


def test_npy_truncated_while_open(tmp_path):
    vol = _stack(16).astype(np.int16)
    path = tmp_path / "v.npy"
    np.save(path, vol)
    src = NpySource(path)
    np.testing.assert_array_equal(src.read(slice(2, 9), slice(3, 5), slice(0, 30)), vol[2:9, 3:5])
    os.truncate(path, path.stat().st_size // 2)
    with pytest.raises(LfsimError, match="truncated"):
        src.read(*ALL)


def test_nifti_truncated_while_open(tmp_path):
    import nibabel as nib

    xyz = (np.arange(30 * 20 * 10) % 200).astype(np.uint8).reshape(30, 20, 10)
    path = tmp_path / "v.nii"
    nib.save(nib.Nifti1Image(xyz, np.eye(4)), path)
    src = open_volume(path)
    np.testing.assert_array_equal(src.read(*ALL), xyz.transpose(2, 1, 0))
    os.truncate(path, 352 + 3000)
    with pytest.raises(LfsimError) as e:
        src.read(*ALL)
    one_line(e, str(path), "NIfTI")


def test_slc_truncated_after_open_still_reads_what_was_opened(volumes_dir, tmp_path):
    path = tmp_path / "n.slc"
    path.write_bytes((volumes_dir / "neghip" / "original" / "neghip.slc").read_bytes())
    src = open_volume(path)
    os.truncate(path, 100)
    ref = np.load(volumes_dir / "neghip" / "neghip.npy")
    np.testing.assert_array_equal(src.read(*ALL), ref)


def _vti(extent="0 29 0 19 0 15", spacing="1 1 1", data=None) -> bytes:
    """A VTI with raw appended uint8 point scalars, laid out as VTK writes it uncompressed (the
    header is edited to make it bad; a good file is written by VTK in :func:`_vtk_vti`)."""
    data = _stack(16).tobytes() if data is None else data
    head = (f'<?xml version="1.0"?>\n<VTKFile type="ImageData" version="1.0" '
            f'byte_order="LittleEndian" header_type="UInt32">\n<ImageData WholeExtent="{extent}" '
            f'Origin="0 0 0" Spacing="{spacing}">\n<Piece Extent="{extent}">\n'
            '<PointData Scalars="v">\n<DataArray type="UInt8" Name="v" format="appended" '
            'offset="0"/>\n</PointData>\n</Piece>\n</ImageData>\n'
            '<AppendedData encoding="raw">\n_')
    return head.encode() + np.uint32(len(data)).tobytes() + data + b"\n</AppendedData>\n</VTKFile>\n"


def _vtk_vti(path, vol):
    """``vol`` (z, y, x) written by VTK as raw appended, uncompressed ImageData."""
    import pyvista as pv
    import vtk

    img = pv.ImageData(dimensions=vol.shape[::-1])
    img.point_data["v"] = vol.ravel()
    w = vtk.vtkXMLImageDataWriter()
    w.SetInputData(img)
    w.SetFileName(str(path))
    w.SetDataModeToAppended()
    w.EncodeAppendedDataOff()
    w.SetCompressorTypeToNone()
    assert w.Write() == 1


def test_vti_truncated_while_open_is_an_error_not_sigbus(tmp_path):
    path = tmp_path / "v.vti"
    _vtk_vti(path, _stack(16))
    src = open_volume(path)
    np.testing.assert_array_equal(src.read(slice(0, 2), *ALL[1:]), _stack(16)[:2])
    os.truncate(path, path.stat().st_size - 5000)
    with pytest.raises(LfsimError) as e:
        src.read(*ALL)
    one_line(e, str(path), "truncated")


@pytest.mark.parametrize("extent, spacing, what", [
    ("0 29 0 19 0 x", "1 1 1", "VTK"), ("0 29 0 19", "1 1 1", "VTK"),
    ("0 29 0 19 0 15", "1 a 1", "spacing"), ("0 29 0 19 0 15", "1 0 1", "spacing"),
])
def test_bad_vti_header(tmp_path, extent, spacing, what):
    path = tmp_path / "v.vti"
    path.write_bytes(_vti(extent, spacing))
    with pytest.raises(LfsimError) as e:
        open_volume(path).read(*ALL)
    one_line(e, str(path), what)


# -- broken headers --------------------------------------------------------------------------
_VTK = ("# vtk DataFile Version 3.0\nt\nBINARY\nDATASET STRUCTURED_POINTS\nDIMENSIONS {dims}\n"
        "SPACING {sp}\nORIGIN 0 0 0\nPOINT_DATA 64\nSCALARS v unsigned_char 1\nLOOKUP_TABLE default\n")


@pytest.mark.parametrize("dims, sp", [
    ("4 4 x", "1 1 1"), ("4 4", "1 1 1"), ("4 4 4.5", "1 1 1"), ("4 0 4", "1 1 1"),
    ("4 -4 4", "1 1 1"), ("4 4 4", "1 one 1"), ("4 4 4", "1 1"), ("4 4 4", "1 -1 1"),
    ("4 4 4", "1 nan 1"),
])
def test_bad_vtk_header(tmp_path, dims, sp, capfd):
    """VTK's reader parses the header; lfsim turns what it reports into one line, and VTK's own
    log lines stay off stderr."""
    path = tmp_path / "v.vtk"
    path.write_bytes(_VTK.format(dims=dims, sp=sp).encode() + bytes(64))
    with pytest.raises(LfsimError) as e:
        open_volume(path).read(*ALL)
    one_line(e, str(path))
    assert "ERR|" not in capfd.readouterr().err


@pytest.mark.parametrize("sizes", ["0 66 66", "66 0 66", "66 66 0"])
def test_slc_with_a_zero_dimension(tmp_path, sizes):
    path = tmp_path / "z.slc"
    path.write_bytes(f"11111\n{sizes} 8\n1.0 1.0 1.0\n1 6 0 1\n0 0 X".encode())
    with pytest.raises(LfsimError) as e:
        open_volume(path)
    one_line(e, str(path), "shape")


def test_slc_with_bad_spacing(tmp_path):
    path = tmp_path / "s.slc"
    path.write_bytes(b"11111\n2 2 1 8\n1.0 x 1.0\n1 6 0 0\n0 0 X" + bytes(4))
    with pytest.raises(LfsimError) as e:
        open_volume(path)
    one_line(e, "spacing")


# -- identity --------------------------------------------------------------------------------
def test_identity_tells_other_data_of_the_same_shape(tmp_path):
    vol = _stack(16)
    path = tmp_path / "v.npy"
    np.save(path, vol)
    a = NpySource(path).identity()
    assert a["full"] and len(a["files"]) == 1
    os.utime(path, ns=(1, 1))                       # touched, same voxels: still the same
    assert same_identity(a, NpySource(path).identity()) is None
    other = vol.copy()
    other[15, 19, 29] ^= 1                          # one voxel differs, in the last slice
    np.save(path, other)
    assert same_identity(a, NpySource(path).identity()) == "its voxels differ"


def test_sampled_identity_also_compares_size_and_mtime(tmp_path):
    vol = _stack(40)
    path = tmp_path / "v.npy"
    np.save(path, vol)
    a = NpySource(path).identity(full_bytes=0)
    assert not a["full"]
    assert same_identity(a, NpySource(path).identity(full_bytes=0)) is None
    os.utime(path, ns=(10**18, 10**18))
    assert "modification" in same_identity(a, NpySource(path).identity(full_bytes=0))
    # an unsampled slice changed: the sampled digest cannot see it, the mtime does
    other = vol.copy()
    other[1] += 1
    np.save(path, other)
    b = NpySource(path).identity(full_bytes=0)
    assert b["digest"] == a["digest"] and same_identity(a, b) is not None


def test_in_memory_identity():
    a = ArraySource(_stack(8)).identity()
    assert a["files"] == [] and same_identity(a, ArraySource(_stack(8)).identity()) is None
    assert same_identity(a, ArraySource(_stack(8)[::-1].copy()).identity()) is not None


# -- outputs apart from inputs ---------------------------------------------------------------
def test_check_apart(tmp_path):
    src = tmp_path / "d" / "S.npy"
    src.parent.mkdir()
    src.write_bytes(b"x")
    (tmp_path / "link.npy").symlink_to(src)
    os.link(src, tmp_path / "hard.npy")
    for out, rel in [(src, "is"), (tmp_path / "link.npy", "is"), (tmp_path / "hard.npy", "is"),
                     (tmp_path / "d", "contains"), (tmp_path, "contains"),
                     (tmp_path / "d" / "S.npy" / "x.lfs", "lies inside")]:
        with pytest.raises(LfsimError, match=f"{rel} the input"):
            check_apart(out, [src])
    check_apart(tmp_path / "d" / "S.lfs", [src])    # a sibling is fine
    check_apart(tmp_path / "S.npy.lfs", [src])
