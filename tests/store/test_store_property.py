"""Property test of the store (issue 11): random builds, random damage, loud failure or exact data.

For a random small volume, built with random parameters, one random piece of damage is applied:
a chunk (pyramid, per-brick array or one brick inside a shard) flipped, deleted or truncated, or a
metadata document (any ``zarr.json``, the lfsim group's holding the manifest included) garbled. Then
every read path either returns exactly what it returned before the damage or raises
:class:`LfsimError` -- and ``verify`` always raises, since every damage changes a byte that is
covered by a checksum or a digest (crc32c of every chunk and shard index, sha256 of every
document and of the manifest, the chunk bitmaps and flags for deletions). zarr-python tests its
stores this way (``hypothesis.stateful``); here one build and one damage per example is enough.
"""

from __future__ import annotations

import gc
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from lfsim.errors import LfsimError
from lfsim.store import faults, integrity
from lfsim.store.build import BuildParams, preprocess
from lfsim.store.reader import BrickStore
from lfsim.volume.raw import ArraySource


@st.composite
def volumes(draw):
    """A (z, y, x) volume with blobs over a zero background (EMPTY, CONSTANT and STORED bricks)."""
    shape = tuple(draw(st.integers(5, 20)) for _ in range(3))
    dtype = draw(st.sampled_from([np.uint8, np.uint16, np.float32]))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    vol = np.zeros(shape, np.float64)
    for _ in range(draw(st.integers(1, 3))):
        lo = [int(rng.integers(n)) for n in shape]
        hi = [int(rng.integers(a + 1, n + 1)) for a, n in zip(lo, shape)]
        vol[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]] += rng.uniform(1, 200, size=[b - a for a, b in zip(lo, hi)])
    if draw(st.booleans()):
        vol[:, :, :shape[2] // 2] = 7.0                   # a constant slab
    return vol.astype(dtype)


def read_everything(path: Path) -> dict:
    """What each read path returns (raises :class:`LfsimError` where it fails)."""
    store = BrickStore(path)
    lay = store.layout
    out = {"index": [{n: getattr(lv, n) for n in ("offset", "scale", "flags", "occupancy")}
                     for lv in store.index]}
    for level in range(lay.levels):
        idx = np.argwhere(np.ones(lay.grid(level), bool))
        out[f"bricks{level}"] = store.read_bricks(level, idx)
    for level in store.lossless_levels:
        out[f"level{level}"] = store.read_level(level)
    return out


def render(path: Path) -> np.ndarray:
    """A 24x16 converged desktop render (LLVM), RGBA float32."""
    from lfsim import backend
    from lfsim.renderer.camera import PinholeCamera
    from lfsim.renderer.octree.cut import View
    from lfsim.renderer.renderer import VolumeRenderer
    from lfsim.renderer.tf.transfer_function import TransferFunction

    m = backend.array_module()
    cam = PinholeCamera(position=(0, 0, 2.2), target=(0, 0, 0), up=(0, 1, 0), fov_y_deg=30,
                        width=24, height=16)
    # The collector must not run while dr.freeze records the frame: freeing an earlier example's
    # Dr.Jit variables then aborts the process (seen here 2 runs in 8; a renderer issue).
    gc.collect()
    gc.disable()
    try:
        with VolumeRenderer(BrickStore(path), TransferFunction.preset("moderately_opaque"),
                            module=m) as r:
            frames = r.converge(cam.rays(m), [View.of_camera(cam)])
            return np.asarray(frames[-1].output.image(24, 16))
    finally:
        gc.enable()


def read_or_error(path: Path):
    """Every read path, one by one: its result, or the :class:`LfsimError` it raised."""
    results = {}
    try:
        store = BrickStore(path)
    except LfsimError as e:
        return {"open": e}
    lay = store.layout
    for level in range(lay.levels):
        try:
            idx = np.argwhere(np.ones(lay.grid(level), bool))
            results[f"bricks{level}"] = store.read_bricks(level, idx)
        except LfsimError as e:
            results[f"bricks{level}"] = e
    for level in store.lossless_levels:
        try:
            results[f"level{level}"] = BrickStore(path).read_level(level)
        except LfsimError as e:
            results[f"level{level}"] = e
    try:
        results["index"] = [{n: getattr(lv, n) for n in ("offset", "scale", "flags", "occupancy")}
                            for lv in BrickStore(path).index]
    except LfsimError as e:
        results["index"] = e
    try:
        results["render"] = render(path)
    except LfsimError as e:
        results["render"] = e
    return results


def same(a, b) -> bool:
    if isinstance(a, list):
        return all(same(x, y) for x, y in zip(a, b)) and len(a) == len(b)
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    return a.dtype == b.dtype and np.array_equal(a, b, equal_nan=True)


@settings(max_examples=10, deadline=None, database=None, suppress_health_check=[HealthCheck.too_slow])
@given(vol=volumes(), brick=st.sampled_from([4, 8]), empty=st.booleans(),
       what=st.sampled_from(["chunk", "document"]), how=st.sampled_from(faults.HOW),
       pick=st.floats(0, 1, exclude_max=True), seed=st.integers(0, 2**32 - 1))
def test_every_read_is_exact_or_loud(backend_name, vol, brick, empty, what, how, pick, seed):
    rng = np.random.default_rng(seed)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "s.lfs"
        preprocess(ArraySource(vol), path, BuildParams(brick=brick, apron=1 if brick == 4 else 2,
                                                       empty_below=5.0 if empty else None,
                                                       workers=1, parallel="threads"),
                   progress=False)
        built = read_everything(path)
        built["render"] = render(path)
        assert BrickStore(path).verify().ok
        if what == "chunk":
            targets = faults.targets(path)
            target = targets[int(pick * len(targets))]
            faults.damage(target, how, rng)
            hit = f"{target.array} {target.index} {how}"
        else:
            docs = integrity.metadata_documents(path) + ["lfsim/zarr.json"]
            doc = docs[int(pick * len(docs))]
            faults.garble_document(path / doc, rng)
            hit = f"{doc} garbled"

        for name, got in read_or_error(path).items():
            if isinstance(got, LfsimError):
                assert "\n" not in str(got), (hit, str(got))
                continue
            assert same(got, built[name]), f"{name} silently wrong after {hit}"
        with pytest.raises(LfsimError):                 # and verify always notices
            BrickStore(path, check_documents=False).verify()
