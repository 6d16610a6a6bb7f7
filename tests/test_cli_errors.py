"""Fault cases of issue 11 through the command line: each ends in one ``lfsim: error:`` line and
exit status 2, never a traceback, and leaves the inputs and any old output as they were."""

from __future__ import annotations

import os
import threading
import weakref

import numpy as np
import pytest

from lfsim._atomic import atomic_write
from lfsim.cli import main
from lfsim.errors import LfsimError


def fails_cleanly(capsys, argv, *parts) -> str:
    assert main([str(a) for a in argv]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("lfsim: error: ") and "\n" not in err and "Traceback" not in err, err
    for p in parts:
        assert p in err, (p, err)
    return err


@pytest.fixture
def npy(tmp_path):
    path = tmp_path / "S.npy"
    np.save(path, np.random.default_rng(0).integers(0, 200, (20, 24, 28), dtype=np.uint8))
    return path


def test_output_equal_to_input(capsys, npy):
    before = npy.read_bytes()
    fails_cleanly(capsys, ["preprocess", npy, "-o", npy, "--force"], "is the input")
    assert npy.read_bytes() == before


@pytest.mark.parametrize("brick", ["1024", str(2 ** 40)])
def test_huge_brick(capsys, npy, tmp_path, brick):
    fails_cleanly(capsys, ["preprocess", npy, "-o", tmp_path / "s.lfs", "--brick", brick],
                  "larger than the volume")


def test_bad_vtk_header(capsys, tmp_path):
    path = tmp_path / "v.vtk"
    path.write_bytes(b"# vtk DataFile Version 3.0\nt\nBINARY\nDATASET STRUCTURED_POINTS\n"
                     b"DIMENSIONS 4 4 four\nSPACING 1 1 1\nPOINT_DATA 64\n"
                     b"SCALARS v unsigned_char 1\nLOOKUP_TABLE default\n" + bytes(64))
    fails_cleanly(capsys, ["preprocess", path, "-o", tmp_path / "s.lfs"], "dimensions")


def test_slc_zero_dimension(capsys, tmp_path):
    path = tmp_path / "z.slc"
    path.write_bytes(b"11111\n66 66 0 8\n1.0 1.0 1.0\n1 6 0 1\n0 0 X")
    fails_cleanly(capsys, ["preprocess", path, "-o", tmp_path / "s.lfs"], "shape")


@pytest.fixture
def fifo(tmp_path):
    path = tmp_path / "pipe.npy"
    os.mkfifo(path)
    # if a reader wrongly opens the pipe, a writer that closes at once ends its wait: the test
    # then fails instead of hanging
    timer = threading.Timer(20, lambda: os.close(os.open(path, os.O_WRONLY)))
    timer.daemon = True
    timer.start()
    yield path
    timer.cancel()


def test_named_pipe_input(capsys, fifo, tmp_path):
    fails_cleanly(capsys, ["preprocess", fifo, "-o", tmp_path / "s.lfs"], "named pipe")


def test_named_pipe_transfer_function(capsys, fifo, tmp_path):
    fails_cleanly(capsys, ["render", tmp_path / "none.lfs", "-o", tmp_path / "a.png",
                           "--tf", fifo], "named pipe")


def test_binary_transfer_function(capsys, tmp_path):
    tf = tmp_path / "tf.toml"
    tf.write_bytes(bytes(range(256)) * 4)
    fails_cleanly(capsys, ["render", tmp_path / "none.lfs", "-o", tmp_path / "a.png", "--tf", tf],
                  "not text")


# -- full disk -------------------------------------------------------------------------------
def test_atomic_write_full_disk_leaves_nothing(tmp_path):
    def write(tmp):
        tmp.write_bytes(b"part")
        raise RuntimeError(f'Failed to write pixel data to image file "{tmp}". No space left on '
                           "device.")
    with pytest.raises(LfsimError) as e:
        atomic_write(tmp_path / "a.exr", write, need_bytes=3 << 20)
    assert "disk full" in str(e.value) and "needs up to 3.0 MB" in str(e.value)
    assert os.listdir(tmp_path) == []
    (tmp_path / "b.exr").write_bytes(b"old")
    with pytest.raises(ZeroDivisionError):            # other errors pass through, old file kept
        atomic_write(tmp_path / "b.exr", lambda tmp: 1 / 0)
    assert os.listdir(tmp_path) == ["b.exr"] and (tmp_path / "b.exr").read_bytes() == b"old"


@pytest.fixture
def tiny(tiny_fs):
    """A 64 kB file system to fill up (root only)."""
    return tiny_fs("64k")


def test_full_disk_preprocess(capsys, volumes_dir, tiny):
    src = volumes_dir / "headsq" / "headsq.npy"
    fails_cleanly(capsys, ["preprocess", src, "-o", tiny / "s.lfs", "--workers", "1"],
                  "disk full", str(tiny / "s.lfs"), "needs up to")
    assert os.listdir(tiny) == []


@pytest.mark.parametrize("suffix", ["exr", "png"])
def test_full_disk_image(tiny, suffix):
    from lfsim.imageio import save_image

    rgba = np.random.default_rng(1).random((256, 256, 4), dtype=np.float32)
    with pytest.raises(LfsimError) as e:
        save_image(tiny / f"a.{suffix}", rgba)
    assert "disk full" in str(e.value) and "needs up to" in str(e.value)
    assert os.listdir(tiny) == []


def test_full_disk_lightfield_exr(tiny):
    from lfsim.display_model.display import Display
    from lfsim.display_model.exr import write_lightfield

    display = Display.preset("holovizio72")
    n = display.projector_count
    images = np.random.default_rng(2).random((n, 16, 16, 4), dtype=np.float32)
    with pytest.raises(LfsimError, match="disk full"):
        write_lightfield(tiny / "lf.exr", images, display)
    assert os.listdir(tiny) == []


# -- render keeps only the frame it writes ----------------------------------------------------
def test_render_frames_keeps_only_the_last(capsys, volumes_dir, tmp_path, monkeypatch):
    from lfsim.renderer import renderer as renderer_mod

    store = tmp_path / "n.lfs"
    assert main(["preprocess", str(volumes_dir / "neghip" / "neghip.npy"), "-o", str(store),
                 "--brick", "16"]) == 0
    alive, real = [], renderer_mod.VolumeRenderer.frame

    def frame(self, *args, **kwargs):
        f = real(self, *args, **kwargs)
        alive.append(weakref.ref(f))
        assert sum(r() is not None for r in alive) <= 2  # the one just made, the one it replaces
        return f
    monkeypatch.setattr(renderer_mod.VolumeRenderer, "frame", frame)
    out = tmp_path / "a.png"
    assert main(["--backend", "llvm", "render", str(store), "-o", str(out), "--size", "32x18",
                 "--frames", "4"]) == 0
    assert len(alive) == 4 and out.is_file()
