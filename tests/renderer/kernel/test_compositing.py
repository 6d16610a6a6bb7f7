"""The compositor contract (``Compositor``, a ``typing.Protocol``) and who implements it."""

from __future__ import annotations

from lfsim.renderer import Compositor, FrontToBack, MImDA


class _NoDone:
    def init(self, m, n, max_importance=None): ...
    def step(self, state, c_alpha, alpha, importance, active): ...
    def finish(self, state, background): ...


def test_the_shipped_compositors_meet_the_contract_and_a_partial_one_does_not():
    assert isinstance(FrontToBack(), Compositor) and isinstance(MImDA(0.3), Compositor)
    assert not isinstance(_NoDone(), Compositor)


def test_the_enhancer_seam_is_defined_once():
    """The ray caster uses the record and chain of ``enhancers.base``, not copies of them."""
    from lfsim.renderer import enhancers
    from lfsim.renderer.kernel import raycaster
    from lfsim.renderer.enhancers import base

    assert raycaster.SampleRecord is base.SampleRecord is enhancers.SampleRecord
    assert raycaster.EnhancerChain is base.EnhancerChain is enhancers.EnhancerChain
