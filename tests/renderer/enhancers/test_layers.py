"""View-dependent layers: the opacity table against NumPy, and a shell that fades with the view."""

from __future__ import annotations

import numpy as np
import pytest

from lfsim.errors import LfsimError
from lfsim.renderer.enhancers import ViewLayer

from ._scene import Scene, apply, core_in_shell, numpy_of, orbit, random_record, store_of

SHELL = (0.2, 0.25, 0.35, 0.4)      # around the shell's 0.3




@pytest.fixture(scope="module")
def core(m, tmp_path_factory):
    store = store_of(core_in_shell(),
                     tmp_path_factory.mktemp("layers"))
    return Scene(m, store, {"extinction": [[0.0, 0.0], [0.2, 0.0], [0.25, 4.0], [1.0, 4.0]],
                            "color": [[0.0, 0.0, 1.0, 0.0], [0.5, 0.0, 1.0, 0.0],
                                      [0.6, 1.0, 0.0, 0.0], [1.0, 1.0, 0.0, 0.0]]})


def test_step_follows_the_table(m):
    table = ((20.0, 0.1), (60.0, 0.9), (120.0, 0.4))
    tool = ViewLayer(band=(0.1, 0.3, 0.6, 0.9), axis=(0, 1, 0), opacity=table)
    rec, ref = random_record(m, seed=11)
    got = numpy_of(apply(m, tool, rec))
    theta = np.degrees(np.arccos(np.clip(ref["direction"] @ np.array(tool.axis), -1, 1)))
    f = np.interp(theta, [a for a, _ in table], [v for _, v in table])
    s, (s0, s1, s2, s3) = ref["scalar"], tool.band
    b = np.clip(np.minimum((s - s0) / (s1 - s0), (s3 - s) / (s3 - s2)), 0, 1)
    scale = 1 + b * (f - 1)
    np.testing.assert_allclose(got["alpha"], ref["alpha"] * scale, rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(got["c_alpha"], ref["c_alpha"] * scale[:, None], rtol=1e-4, atol=1e-6)


def test_the_layer_fades_with_the_view_direction(core):
    layer = ViewLayer(band=SHELL, axis=(0, 0, -1), opacity=((0.0, 0.0), (30.0, 0.0), (60.0, 1.0)))
    c = 12
    front, plain = core.render(orbit(0), enhancers=[layer]), core.render(orbit(0))
    # rays through the shell alone (image corners) lose it; what stays is the ramps' share
    # (partial band membership) and, round the core, material between the bands (0.4 … 0.6)
    corners = (slice(0, 3), slice(0, 3))
    assert front[corners][..., 1].max() < 0.2 * plain[corners][..., 1].min()
    assert front[c, c, 1] < 0.5 * plain[c, c, 1] and front[c, c, 0] > plain[c, c, 0]
    np.testing.assert_allclose(core.render(orbit(75), enhancers=[layer]), core.render(orbit(75)),
                               atol=1e-6)                            # and fully back from 60°
    greens = [core.render(orbit(a), enhancers=[layer])[c, c, 1] for a in (20, 40, 50, 60)]
    plains = [core.render(orbit(a))[c, c, 1] for a in (20, 60)]
    assert greens[0] < 0.6 * plains[0]                               # still gone at 20°
    assert all(b > a + 0.02 for a, b in zip(greens, greens[1:]))     # back with the angle
    assert greens[-1] == pytest.approx(plains[-1], abs=0.01)         # (rays within ±4° of 60°)


def test_parameters_are_validated():
    with pytest.raises(LfsimError, match="opacity"):
        ViewLayer(opacity=((10.0, 0.5), (5.0, 0.2)))
    with pytest.raises(LfsimError, match="opacity"):
        ViewLayer(opacity=((10.0, 1.5),))
    assert ViewLayer(opacity=[[0, 1]]).opacity == ((0.0, 1.0),)
