"""Uploads: the NumPy dtype follows the Dr.Jit array type's element type, plain or AD."""

from __future__ import annotations

import numpy as np
import pytest

from lfsim.renderer._device import aligned, to_device


@pytest.mark.parametrize("name, dtype", [("UInt8", np.uint8), ("Int32", np.int32),
                                         ("UInt32", np.uint32), ("UInt64", np.uint64),
                                         ("Float", np.float32), ("Float64", np.float64)])
def test_to_device_round_trips_in_the_element_type(m, name, dtype):
    import drjit as dr

    values = np.array([[0, 1, 2], [3, 250, 7]])
    for module in (m, m.ad):
        out = to_device(getattr(module, name), values)
        assert type(out) is getattr(module, name) and dr.width(out) == values.size
        np.testing.assert_array_equal(np.asarray(out), values.ravel().astype(dtype))


def test_aligned_copies_start_on_64_bytes():
    a = aligned(np.arange(5, dtype=np.float64)[1:], np.float32)
    assert a.ctypes.data % 64 == 0 and a.dtype == np.float32
    np.testing.assert_array_equal(a, [1, 2, 3, 4])
