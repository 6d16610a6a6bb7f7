"""Shared pieces of the enhancer tests: random sample records with their NumPy twins, synthetic
stores with known answers, and a small renderer around a full-resolution cut."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from lfsim.renderer.camera import PinholeCamera
from lfsim.renderer.incore import full_cut_keys, load_cut
from lfsim.renderer.tf.preintegration import PreintegratedTF
from lfsim.renderer.kernel.raycaster import RayCaster, RenderSettings, SampleRecord
from lfsim.renderer.rays import VolumeGeometry
from lfsim.renderer.kernel.shading import Material
from lfsim.renderer.tf.transfer_function import TransferFunction
from lfsim.store.build import BuildParams, preprocess
from lfsim.store.reader import BrickStore
from lfsim.volume.raw import NpySource

UNSHADED = dict(ambient=1.0, diffuse=0.0, specular=0.0)


# =============================================================================================
# Records: one enhancer step on random inputs, against NumPy
# =============================================================================================
def random_record(m, n=256, seed=0):
    """A :class:`SampleRecord` of ``n`` random lanes and the same values as NumPy arrays."""
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    alpha = rng.uniform(0, 0.6, n)
    np_rec = dict(position=rng.uniform(-0.5, 0.5, (n, 3)), direction=d, t=rng.uniform(0, 2, n),
                  scalar=rng.uniform(0, 1, n), gradient=rng.normal(size=(n, 3)) * 3,
                  c_alpha=alpha[:, None] * rng.uniform(0, 1, (n, 3)), alpha=alpha,
                  importance=rng.uniform(0, 1, n), refraction=rng.uniform(1, 1.5, n),
                  fine_gradient=rng.normal(size=(n, 3)) * 3,
                  coarse_gradient=rng.normal(size=(n, 3)) * 3,
                  ambient=np.full(n, 0.2), diffuse=np.full(n, 0.7), specular=np.full(n, 0.3))
    f = lambda x: m.Float(np.asarray(x, np.float32))  # noqa: E731
    v = lambda x: m.Array3f(*np.asarray(x, np.float32).T)  # noqa: E731
    rec = SampleRecord(position=v(np_rec["position"]), direction=v(d), t=f(np_rec["t"]),
                       scalar=f(np_rec["scalar"]), gradient=v(np_rec["gradient"]),
                       c_alpha=v(np_rec["c_alpha"]), alpha=f(alpha),
                       importance=f(np_rec["importance"]), refraction=f(np_rec["refraction"]),
                       material=Material(f(np_rec["ambient"]), f(np_rec["diffuse"]),
                                         f(np_rec["specular"]), f(np.full(n, 16.0))),
                       fine_gradient=v(np_rec["fine_gradient"]),
                       coarse_gradient=v(np_rec["coarse_gradient"]))
    return rec, np_rec


def apply(m, enhancer, record):
    """Run one enhancer's hooks on ``record`` (all lanes active)."""
    n = len(np.asarray(record.alpha))
    ray = SimpleNamespace(t_near=m.Float(np.zeros(n, np.float32)))
    state = enhancer.ray_start(m, ray)
    record, state = enhancer.sample(record, state, m.Bool(True))
    return record


def numpy_of(rec) -> dict:
    v = lambda x: np.stack([np.asarray(x.x), np.asarray(x.y), np.asarray(x.z)], 1)  # noqa: E731
    return dict(alpha=np.asarray(rec.alpha), c_alpha=v(rec.c_alpha), gradient=v(rec.gradient),
                importance=np.asarray(rec.importance) + np.zeros(len(np.asarray(rec.alpha))),
                ambient=np.asarray(rec.material.ambient), diffuse=np.asarray(rec.material.diffuse),
                specular=np.asarray(rec.material.specular))


def smoothstep(x, a, b):
    t = np.clip((x - a) / (b - a), 0, 1)
    return t * t * (3 - 2 * t)


# =============================================================================================
# Synthetic volumes and rendering
# =============================================================================================
N = 32             # synthetic volumes are N³, spanning [−0.5, 0.5]³ m (centred, size 1)


def core_in_shell() -> np.ndarray:
    """A core (s = 0.7) of radius 0.2 m inside a shell (s = 0.3) of radius 0.45 m, empty outside."""
    r = radius_field()
    return np.where(r < 0.2, 0.7, np.where(r < 0.45, 0.3, 0.0))


def radius_field(n=N):
    """Distance of each voxel centre from the volume centre, metres (volume edge 1 m)."""
    c = (np.arange(n) + 0.5) / n - 0.5
    z, y, x = np.meshgrid(c, c, c, indexing="ij")
    return np.sqrt(x * x + y * y + z * z)


def store_of(volume: np.ndarray, tmp_path, name="v") -> BrickStore:
    np.save(tmp_path / f"{name}.npy", volume.astype(np.float32))
    preprocess(NpySource(tmp_path / f"{name}.npy"), tmp_path / f"{name}.lfs", BuildParams(brick=8))
    return BrickStore(tmp_path / f"{name}.lfs")


class Scene:
    """A store on the device at full resolution, with a transfer function over ``(0, 1)``."""

    def __init__(self, m, store: BrickStore, tf: dict, value_range=(0.0, 1.0)):
        self.m, self.store = m, store
        self.cut = load_cut(store, full_cut_keys(store.layout, 0), m)
        self.geometry = VolumeGeometry.centred(store.layout.shape, size=1.0)
        self.tf = PreintegratedTF.bind(TransferFunction.from_dict({"name": "t", **tf}),
                                       value_range=value_range)

    def render(self, camera, *, enhancers=(), compositor=None, **settings):
        rc = RayCaster(RenderSettings(**{**UNSHADED, **settings}), compositor=compositor,
                       enhancers=enhancers)
        out = rc.render(camera.rays(self.m), self.cut.index, self.cut.atlas, self.tf, self.geometry)
        return out.image(camera.width, camera.height)


def orbit(angle_deg, *, distance=4.0, size=24, fov=8.0, axis="y"):
    """A narrow pinhole camera on a circle round the origin: 0° on +z, turning towards +x
    (``axis='y'``) — nearly parallel rays, so view-dependent factors are almost constant."""
    a = np.radians(angle_deg)
    pos = (distance * np.sin(a), 0.0, distance * np.cos(a))
    return PinholeCamera(position=pos, target=(0, 0, 0), up=(0, 1, 0), fov_y_deg=fov,
                         width=size, height=size)
