"""Band picker: the formula against NumPy, bands from a transfer function, and on a core inside a
shell — looking straight at the tool only the band shows; at an angle the other bands give
context, through which MImDA lets the band shine."""

from __future__ import annotations

import numpy as np
import pytest

from lfsim.errors import LfsimError
from lfsim.renderer.enhancers import BandPicker
from lfsim.renderer.kernel.mimda import MImDA
from lfsim.renderer.tf.transfer_function import TransferFunction

from ._scene import (Scene, apply, core_in_shell, numpy_of, orbit, random_record, smoothstep,
                     store_of)

BAND = (0.6, 0.65, 0.75, 0.8)        # around the core's 0.7




@pytest.fixture(scope="module")
def core(m, tmp_path_factory):
    """Core s = 0.7 (red) of radius 0.2 m inside a shell s = 0.3 (green) of radius 0.45 m."""
    vol = core_in_shell()
    store = store_of(vol, tmp_path_factory.mktemp("band"))
    return Scene(m, store, {"extinction": [[0.0, 0.0], [0.2, 0.0], [0.25, 4.0], [1.0, 4.0]],
                            "color": [[0.0, 0.0, 1.0, 0.0], [0.5, 0.0, 1.0, 0.0],
                                      [0.6, 1.0, 0.0, 0.0], [1.0, 1.0, 0.0, 0.0]],
                            "importance": [[0.0, 0.0], [1.0, 1.0]]})


def trapezoid(s, b):
    up = np.clip((s - b[0]) / max(b[1] - b[0], 1e-30), 0, 1)
    down = np.clip((b[3] - s) / max(b[3] - b[2], 1e-30), 0, 1)
    return np.where((s >= b[0]) & (s <= b[3]), np.minimum(up, down), 0)


def test_step_follows_the_formula(m):
    tool = BandPicker(band=(0.2, 0.4, 0.5, 0.9), axis=(0.6, 0, -0.8), axis_low=-0.2, axis_high=0.6)
    rec, ref = random_record(m, seed=7)
    got = numpy_of(apply(m, tool, rec))
    b = trapezoid(ref["scalar"], tool.band)
    context = 1 - smoothstep(ref["direction"] @ np.array(tool.axis), -0.2, 0.6)
    f = b + (1 - b) * context
    np.testing.assert_allclose(got["importance"], b, atol=1e-6)
    np.testing.assert_allclose(got["alpha"], ref["alpha"] * f, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(got["c_alpha"], ref["c_alpha"] * f[:, None], rtol=1e-5, atol=1e-7)
    assert ((b > 0) & (b < 1)).sum() > 20 and ((context > 0) & (context < 1)).sum() > 20
    assert tool.max_importance(0.3) == 1.0


def test_bands_of_a_transfer_function():
    tf = TransferFunction.from_dict({"name": "two", "color": [[0, 1, 1, 1]], "extinction": [
        [0.0, 0.0], [0.2, 0.0], [0.3, 5.0], [0.4, 5.0], [0.5, 0.0], [0.7, 0.0], [0.8, 9.0]]})
    assert BandPicker.bands_of(tf, (0, 100)) == [(20, 30, 40, 50), (70, 80, 100, 100)]
    with pytest.raises(LfsimError, match="no band"):
        BandPicker.bands_of(TransferFunction.from_dict(
            {"name": "z", "extinction": [[0, 0]], "color": [[0, 1, 1, 1]]}), (0, 1))


def test_straight_at_the_tool_only_the_band_shows(core):
    tool = BandPicker(band=BAND, axis=(0, 0, -1))
    c = 12
    along = core.render(orbit(0), enhancers=[tool])
    plain = core.render(orbit(0))
    # green only from segments that end in the band but were pre-integrated across the edge
    # (a leak that grows with the step: 3.3 % at 0.5 voxel, 7.5 % at 1)
    assert along[c, c, 0] > 0.3 and along[..., 1].max() < 0.08 * along[..., 0].max()
    assert plain[c, c, 1] > 0.3                              # the shell hides the core without it
    # the core alone, as the TF would draw it without the shell: 0.4 m at τ = 4
    assert along[c, c, 3] == pytest.approx(1 - np.exp(-4 * 0.4), abs=0.06)


def test_at_an_angle_the_context_returns_and_mimda_shows_the_band(core):
    tool = BandPicker(band=BAND, axis=(0, 0, -1))
    side = orbit(70)
    dvr = core.render(side, enhancers=[tool])
    np.testing.assert_allclose(dvr, core.render(side), atol=1e-5)           # full context
    mimda = core.render(side, enhancers=[tool], compositor=MImDA(gamma=0.9))
    c = 12
    assert mimda[c, c, 0] > dvr[c, c, 0] + 0.05              # the band shines through
    assert mimda[c, c, 1] < dvr[c, c, 1]


def test_parameters_are_validated():
    with pytest.raises(LfsimError, match="band"):
        BandPicker(band=(0.5, 0.4, 0.6, 0.7))
    with pytest.raises(LfsimError, match="axis_low"):
        BandPicker(axis_low=0.9, axis_high=0.8)
