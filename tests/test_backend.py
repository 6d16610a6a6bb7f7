"""The backend dispatch layer: array namespaces and backends read off inputs (no GPU needed: the
CUDA answers come from the types, which exist without a device)."""

from __future__ import annotations

import drjit as dr
import drjit.cuda
import drjit.cuda.ad
import drjit.llvm
import drjit.llvm.ad
import drjit.scalar
import numpy as np
import pytest

from lfsim import backend


def test_module_of_is_the_namespace_the_array_lives_in(backend_name):
    m = backend.array_module()
    assert backend.module_of(m.Float(1.0)) is m
    assert backend.module_of(m.Array3f(1, 2, 3)) is m
    assert backend.module_of(dr.llvm.ad.Float) is dr.llvm.ad          # types as well as values
    assert backend.module_of(dr.cuda.UInt32) is dr.cuda
    for not_drjit in (1.0, np.zeros(3), float):
        with pytest.raises(TypeError, match="not a Dr.Jit array type"):
            backend.module_of(not_drjit)


@pytest.mark.parametrize("value, name", [(dr.llvm.Float, "llvm"), (dr.llvm.ad.Array3f, "llvm"),
                                         (dr.llvm, "llvm"), (dr.cuda.UInt32, "cuda"),
                                         (dr.cuda.ad.Float, "cuda"), (dr.cuda.ad, "cuda")])
def test_backend_of_arrays_types_and_namespaces(value, name):
    assert backend.backend_of(value) == name
    assert backend.mitsuba_variant_of(value) == f"{name}_ad_rgb"
    assert backend.texture_filtering(value) is (name == "cuda")


def test_backend_of_a_scalar_array_is_an_error():
    with pytest.raises(TypeError, match="LLVM or CUDA"):
        backend.backend_of(dr.scalar.Array3f)


def test_the_chosen_backend_and_its_arrays_agree(backend_name):
    m = backend.array_module()
    assert backend.backend_of(m.Float(0.0)) == backend.current()
    assert backend.mitsuba_variant_of(m) == backend.mitsuba_variant()


def test_the_atlas_layout_follows_the_backend(backend_name):
    """``make_atlas(kind='auto')``: hardware-filtered texture on CUDA, gathers with stored
    central differences on LLVM."""
    from lfsim.renderer.octree.atlas import GradientAtlas, TextureAtlas, make_atlas

    m = backend.array_module()
    want = TextureAtlas if backend.current() == "cuda" else GradientAtlas
    assert type(make_atlas(4, 6, m)) is want
