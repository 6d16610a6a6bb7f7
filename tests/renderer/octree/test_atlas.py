"""The brick-atlas layouts against a slow trilinear reference."""

from __future__ import annotations

import numpy as np
import pytest

from lfsim.renderer.octree.atlas import BrickAtlas, GradientAtlas, TextureAtlas, make_atlas


def trilinear_reference(brick: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Clamp-to-edge trilinear filter of a (z, y, x) brick at (x, y, z) points, voxel centres +0.5."""
    P = brick.shape[0]
    out = []
    for x, y, z in p:
        q = np.clip(np.array([x, y, z]) - 0.5, 0, P - 1)
        i0 = np.minimum(np.floor(q).astype(int), P - 2)
        f = q - i0
        v = 0.0
        for dz in (0, 1):
            for dy in (0, 1):
                for dx in (0, 1):
                    w = (f[0] if dx else 1 - f[0]) * (f[1] if dy else 1 - f[1]) * (f[2] if dz else 1 - f[2])
                    v += w * brick[i0[2] + dz, i0[1] + dy, i0[0] + dx]
        out.append(v)
    return np.array(out)


def neghip_bricks(real_volume, P: int) -> np.ndarray:
    """Two real (P, P, P) bricks of neghip, (z, y, x)."""
    vol = np.asarray(real_volume("neghip"))
    return np.stack([vol[10:10 + P, 20:20 + P, 30:30 + P], vol[30:30 + P, 30:30 + P, 30:30 + P]])


@pytest.mark.parametrize("cls", [BrickAtlas, GradientAtlas, TextureAtlas])
def test_atlas_samples_its_bricks(backend_name, real_volume, cls, jit_debug):
    from lfsim import backend

    m = backend.array_module()
    P = 12
    bricks = neghip_bricks(real_volume, P)
    atlas = cls(9, P, m)
    atlas.upload([7, 3], bricks)
    rng = np.random.default_rng(4)
    p = rng.uniform(0.5, P - 0.5, (200, 3))
    for slot, brick in ((7, bricks[0]), (3, bricks[1])):
        got = np.asarray(atlas.sample(m.UInt32(slot), m.Array3f(*(m.Float(p[:, k]) for k in range(3)))))
        # Codes are 0..255. Software filtering (both layouts on LLVM, the array one on CUDA) is
        # float32 trilinear: measured ≤ 4e-5 (array) and ≤ 2.1e-4 (texture, normalised texel
        # coordinates) on LLVM, so 2e-3. A broken filter is far off: sampling half a voxel off
        # scores 28, nearest-voxel 40, the other brick 141. CUDA's texture units interpolate
        # with 8 fractional bits: up to about one code off.
        tol = 1.0 if backend_name == "cuda" and cls is TextureAtlas else 2e-3
        np.testing.assert_allclose(got, trilinear_reference(brick, p), atol=tol)
    empty = np.asarray(atlas.sample(m.UInt32(0), m.Array3f(1.0, 2.0, 3.0)))
    assert (empty == 0).all()
    np.testing.assert_array_equal(atlas.bricks([3, 7, 0]), [bricks[1], bricks[0], 0 * bricks[0]])


def test_make_atlas_picks_a_layout(backend_name):
    from lfsim import backend

    m = backend.array_module()
    assert type(make_atlas(4, 6, m, "texture")) is TextureAtlas
    assert type(make_atlas(4, 6, m, "array")) is BrickAtlas
    assert type(make_atlas(4, 6, m, "gradient")) is GradientAtlas
    want = TextureAtlas if backend_name == "cuda" else GradientAtlas    # hardware filtering or not
    assert type(make_atlas(4, 6, m)) is want
    with pytest.raises(Exception, match="atlas kind"):
        make_atlas(4, 6, m, "holographic")


@pytest.mark.parametrize("kind", ["array", "gradient", "texture"])
def test_paged_atlas_equals_one_atlas(backend_name, real_volume, kind):
    """Caches beyond 2³² voxels are split into pages; a paged atlas samples like a single one."""
    from lfsim import backend
    from lfsim.renderer.octree.atlas import PagedAtlas

    m = backend.array_module()
    P = 8
    vol = np.asarray(real_volume("neghip"))
    bricks = np.stack([vol[i:i + P, 20:20 + P, 30:30 + P] for i in range(0, 40, 4)])
    slots = np.arange(1, 11)
    single = make_atlas(11, P, m, kind)
    paged = make_atlas(11, P, m, kind, page_slots=4)            # pages of 3 usable slots
    assert isinstance(paged, PagedAtlas) and len(paged.pages) == 4
    single.upload(slots, bricks)
    paged.upload(slots, bricks)
    rng = np.random.default_rng(2)
    n = 300
    s = m.UInt32(rng.integers(0, 11, n).astype(np.uint32))
    p = m.Array3f(*(m.Float(rng.uniform(0.5, P - 0.5, n)) for _ in range(3)))
    tol = 1.0 if backend_name == "cuda" and kind == "texture" else 1e-3   # texel-grid rounding
    np.testing.assert_allclose(np.asarray(paged.sample(s, p)), np.asarray(single.sample(s, p)),
                               atol=tol)
    np.testing.assert_array_equal(paged.bricks(slots[::-1]), bricks[::-1])


def test_gradient_atlas_packs_every_central_difference(backend_name):
    """The packed differences are ``v[i+1] − v[i−1]`` per axis, exactly (9 bits hold ±255),
    checked against differences taken directly on the brick; the brick's outer faces hold 0
    along the axis they face."""
    rng = np.random.default_rng(4)
    bricks = rng.integers(0, 256, (2, 6, 7, 8)).astype(np.uint8)
    bricks[0, :, :, :4], bricks[0, :, :, 4:] = 0, 255                 # the extreme differences
    packed = GradientAtlas.pack_differences(bricks).astype(np.int64)
    fields = [(packed >> (9 * k)) & 511 for k in range(3)]            # x, y, z
    v = bricks.astype(np.int64)
    for k, axis in enumerate((3, 2, 1)):
        d = fields[k] - 255
        inner = np.moveaxis(d, axis, 0)[1:-1]
        want = np.moveaxis(v, axis, 0)[2:] - np.moveaxis(v, axis, 0)[:-2]
        np.testing.assert_array_equal(inner, want)
        assert (np.moveaxis(d, axis, 0)[[0, -1]] == 0).all()
    assert fields[0].max() == 510 and (fields[0] - 255).min() >= -255


def test_gradient_atlas_gradient_is_the_central_difference_of_the_trilinear_filter(
        backend_name, real_volume):
    """Filtering the stored differences (8 reads) gives the central difference of the trilinear
    filter at ±1 voxel (NumPy, on the brick), wherever the 2×2×2 cell lies one voxel inside."""
    from lfsim import backend

    m = backend.array_module()
    P = 12
    bricks = neghip_bricks(real_volume, P)
    atlas = GradientAtlas(9, P, m)
    atlas.upload([7, 3], bricks)
    np.testing.assert_array_equal(atlas.bricks([3, 7]), bricks[::-1])
    # the device's differences (one kernel at upload) are the NumPy oracle's, bit for bit
    stored = np.asarray(atlas.grad).reshape(9, P, P, P)[[7, 3]]
    np.testing.assert_array_equal(stored, GradientAtlas.pack_differences(bricks))
    rng = np.random.default_rng(6)
    p = rng.uniform(1.5, P - 1.5, (400, 3))
    slot = np.repeat([7, 3], 200)
    got = atlas.gradient_at(atlas.locate(m.UInt32(slot)), m.Array3f(*p.T))
    got = np.stack([np.asarray(c) for c in got], 1)
    for k, b in ((7, 0), (3, 1)):
        sel = slot == k
        for axis in range(3):
            e = np.eye(3)[axis]
            want = 0.5 * (trilinear_reference(bricks[b], p[sel] + e)
                          - trilinear_reference(bricks[b], p[sel] - e))
            np.testing.assert_allclose(got[sel, axis], want, atol=2e-3)
