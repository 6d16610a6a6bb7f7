"""The renderer's display footprint is SPEC §1's ``s(z) = s0 + 2 |z| tan(Φ/2)``, checked against the
formula evaluated here from the preset files' own numbers (not from ``spatial_resolution`` or the
``Display`` properties), and the light-field cut follows it for a model *behind* the screen (the
``|z|`` side that ``test_lightfield.py``'s accuracy test, in front of the screen, does not see).
"""

from __future__ import annotations

import dataclasses
import math
import tomllib

import numpy as np
import pytest

from lfsim.display_model import Display, Placement
from lfsim.display_model.display import PRESETS_DIR
from lfsim.display_model.lightfield import LightFieldRenderer, display_footprint
from lfsim.renderer.octree.spatial_index import unpack_keys
from lfsim.renderer.tf.transfer_function import TransferFunction
from lfsim.store.build import BuildParams, preprocess
from lfsim.store.reader import BrickStore
from lfsim.volume.raw import NpySource


def spec_s(z, s0: float, phi_deg: float):
    """SPEC §1: s(z) = s0 + 2 |z| tan(Φ/2), Φ in degrees, metres."""
    return s0 + 2.0 * np.abs(z) * math.tan(math.radians(phi_deg) / 2.0)


@pytest.mark.parametrize("name", sorted(p.stem for p in PRESETS_DIR.glob("*.toml")))
def test_display_footprint_is_the_spec_s_of_z(name):
    raw = tomllib.loads((PRESETS_DIR / f"{name}.toml").read_text())["screen"]
    display = Display.preset(name)
    # Φ as the file gives it; split layouts derive it from the projector pitch (display model)
    s0, phi = raw["pixel_size"], raw.get("angular_accuracy_deg", display.angular_accuracy_deg)
    fp = display_footprint(display)
    assert fp.depth == "screen" and fp.vertical is None
    z = np.linspace(-0.8, 0.8, 33)
    t = np.full_like(z, 123.0)                        # the ray distance must not matter
    np.testing.assert_allclose(fp.size(t, z), spec_s(z, s0, phi), rtol=1e-12, atol=0)
    # the cut's criterion: the smallest s(z) over a box of depths [z_lo, z_hi] (0 if it
    # straddles the screen plane)
    z_lo, z_hi = np.array([-0.5, -0.2, 0.1, -0.3]), np.array([-0.3, 0.4, 0.6, -0.3])
    near = np.array([0.3, 0.0, 0.1, 0.3])
    np.testing.assert_allclose(fp.smallest(t[:4], z_lo, z_hi), spec_s(near, s0, phi), rtol=1e-12)


def test_cut_behind_the_screen_follows_s_of_z(volumes_dir, tmp_path):
    """Without culling, every non-empty node behind the screen is refined exactly until its
    voxels are no larger than s(z) at the node's point nearest the screen plane (z < 0 here)."""
    out = tmp_path / "neghip.lfs"
    preprocess(NpySource(volumes_dir / "neghip" / "neghip.npy"), out, BuildParams(brick=16))
    store = BrickStore(out)
    s0, phi = 0.0015, 0.8
    display = dataclasses.replace(Display.preset("small"), angular_accuracy_deg=phi)
    # behind the screen, tilted: |z| = 0.37–0.63 m, s(z) = 6.6–10.3 mm against level-0 voxels of
    # 3.9 mm and level-1 voxels of 7.9 mm, so the cut mixes levels 0 and 1
    far = Placement(position=(0.0, 0.0, -0.5), rotation_deg=(0.0, 25.0, 0.0), scale=0.26)
    with LightFieldRenderer(store, display, TransferFunction.preset("moderately_opaque"),
                            placement=far, resolution=(32, 24), culling=False) as lfr:
        lf = lfr.converge()
        cut = lfr.renderer.ws.cut
        keys, inner, empty = cut.keys, cut.inner, cut.empty
    assert lf.frames[-1].stats.pending == 0

    spacing = tuple(store.manifest["source"]["spacing_xyz"])
    level, kz, ky, kx = (v.astype(np.int64) for v in unpack_keys(keys))
    size = store.layout.brick << level
    lo = np.stack([kx, ky, kz], 1) * size[:, None]
    hi = np.minimum(lo + size[:, None], np.array(store.layout.shape[::-1]))
    to_display = far.index_to_display(store.layout.shape, spacing)      # voxel (x, y, z) → m
    corners = np.stack([np.where(np.array([(c >> a) & 1 for a in range(3)], bool), hi, lo)
                        for c in range(8)], 1)
    zc = corners @ to_display[2, :3] + to_display[2, 3]
    assert (zc < 0).all()                                             # all behind the screen
    s = spec_s(np.abs(zc).min(1), s0, phi)
    voxel = np.linalg.norm(to_display[:3, :3], axis=0).max()          # m per level-0 voxel
    node = voxel * np.exp2(level)
    is_inner = np.isin(keys, inner)
    leaf = ~is_inner & ~empty
    assert (node[is_inner] > s[is_inner] * (1 - 1e-9)).all()
    assert (node[leaf & (level > 0)] <= s[leaf & (level > 0)] * (1 + 1e-9)).all()
    assert {0, 1} <= set(level[leaf].tolist())
