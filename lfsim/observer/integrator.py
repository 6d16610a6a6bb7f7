"""``all_projectors``: a direct-lighting integrator that visits every projector.

The stock ``direct`` integrator picks one emitter at random per sample; with 72 delta-position
projectors of which only one or two light a given screen point towards the eye, it stays speckled
at hundreds of samples. Here each camera ray that hits the screen sums the contribution of every
projector in one ``dr.while_loop`` over the projector emitters (a gather of ``mi.EmitterPtr``
per iteration, one kernel for all of them), so one sample per pixel is noise-free:

    L(x -> eye) = sum_k f(E_k -> x -> eye) |cos θ_k| I_k(x) / |x - E_k|^2

(``f``: the screen's BSDF; ``I_k / r^2``: what the projector's ``sample_direction`` returns).
No shadow rays are traced by default: the scene has no occluder between projectors and screen
(``shadow_rays = true`` traces them anyway).

Ambient light (a ``constant`` emitter, if the scene has one) is seen directly where rays miss
the screen, and reflected by the screen's front with diffuse reflectance ``ambient_reflectance``
(Lambertian under a uniform, unoccluded hemisphere: exactly ``rho L_a``). The projector cabinet
behind the screen is dark, so no ambient light is transmitted.
"""

from __future__ import annotations

from ..errors import LfsimError

PLUGIN_NAME = "all_projectors"
_CLASS = {}


def register() -> None:
    """Register ``all_projectors`` with Mitsuba (needs a JIT variant set; idempotent)."""
    import mitsuba as mi

    mi.register_integrator(PLUGIN_NAME, lambda props: _plugin_class()(props))


def _plugin_class():
    import drjit as dr
    import mitsuba as mi

    if mi.variant() in _CLASS:
        return _CLASS[mi.variant()]

    class AllProjectorsIntegrator(mi.SamplingIntegrator):
        """Sum over all delta-position emitters at the first hit (see the module docstring).
        Properties: ``ambient_reflectance`` (float, default 0), ``shadow_rays`` (bool, false)."""

        def __init__(self, props):
            mi.SamplingIntegrator.__init__(self, props)
            known = {"ambient_reflectance", "shadow_rays"}
            unknown = [k for k in props.keys() if k not in known]
            if unknown:
                raise LfsimError(f"{PLUGIN_NAME}: unknown property {', '.join(unknown)}; "
                                 f"expected {', '.join(sorted(known))}")
            self.rho = float(props.get("ambient_reflectance", 0.0))
            if not 0.0 <= self.rho <= 1.0:
                raise LfsimError(f"{PLUGIN_NAME}: ambient_reflectance must be in [0, 1] "
                                 f"(got {self.rho})")
            self.shadow_rays = bool(props.get("shadow_rays", False))
            self._cache = {}

        def _projectors(self, scene):
            """Indices (into ``scene.emitters_dr()``) of the delta-position emitters."""
            key = id(scene)
            if key not in self._cache:
                delta = +mi.EmitterFlags.DeltaPosition
                idx = [i for i, e in enumerate(scene.emitters()) if e.flags() & delta]
                self._cache = {key: mi.UInt32(idx)}
            return self._cache[key]

        def sample(self, scene, sampler, ray, medium=None, active=True):
            # ---- first hit: the screen ---------------------------------------------------
            si = scene.ray_intersect(ray, active)
            hit = mi.Bool(active) & si.is_valid()
            bsdf = si.bsdf(ray)
            ctx = mi.BSDFContext()
            emitters, proj = scene.emitters_dr(), self._projectors(scene)
            n = dr.width(proj)

            # ---- every projector, in one loop ----------------------------------------------
            def body(k, L):
                em = dr.gather(mi.EmitterPtr, emitters, dr.gather(mi.UInt32, proj, k))
                ds, spec = em.sample_direction(si, mi.Point2f(0.5), hit)
                on = hit & (ds.pdf > 0)
                if self.shadow_rays:
                    on &= ~scene.ray_test(si.spawn_ray_to(ds.p), on)
                f = bsdf.eval(ctx, si, si.to_local(ds.d), on)
                return k + 1, L + dr.select(on, f * spec, 0.0)

            k0 = dr.zeros(mi.UInt32, dr.width(hit))
            _, L = dr.while_loop((k0, mi.Spectrum(0.0)), lambda k, L: k < n, body,
                                 labels=("k", "L"), label="all_projectors")

            # ---- ambient room light ----------------------------------------------------------
            env = scene.environment()
            if env is not None:
                la = env.eval(dr.zeros(mi.SurfaceInteraction3f), active)
                L += dr.select(hit, self.rho * la, dr.select(active, la, 0.0))
            return L, mi.Bool(active), []

        def aov_names(self):
            return []

        def to_string(self):
            return (f"AllProjectorsIntegrator[ambient_reflectance = {self.rho:g}, "
                    f"shadow_rays = {self.shadow_rays}]")

    _CLASS[mi.variant()] = AllProjectorsIntegrator
    return AllProjectorsIntegrator
