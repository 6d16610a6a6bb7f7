"""``all_projectors``: a direct-lighting integrator that visits every projector.

The stock ``direct`` integrator picks one emitter at random per sample; with 72 delta-position
projectors of which only one or two light a given screen point towards the eye, it stays speckled
at hundreds of samples. Here each camera ray that hits the screen sums the contribution of every
projector in one ``dr.while_loop`` over the projector emitters (a gather of ``mi.EmitterPtr``
per iteration, one kernel for all of them), so one sample per pixel is noise-free:

    L(x -> eye) = sum_k f(E_k -> x -> eye) |cos θ_k| I_k(x) / |x - E_k|^2

(``f``: the screen's BSDF; ``I_k / r^2``: what the projector's ``sample_direction`` returns).
No shadow rays are traced for the direct paths by default: nothing stands between a projector
and the screen (``shadow_rays = true`` traces them anyway).

Side mirrors. The projectors sit at their physical positions, and part of their light reaches the
screen through the side mirrors (mirror shapes on the planes ``x = x_0`` listed in the property
``mirrors``, e.g. ``"-0.8, 0.8"``; :mod:`.scene` sets it; Mitsuba merges the two rectangles into
one mesh, so the planes are not read back from the shapes). BSDF sampling cannot find a delta-position light through a mirror, so for
every screen point ``x`` and mirror the integrator also connects ``x`` to the projector's mirror
image: it evaluates the emitter at ``x' = reflect(x)`` (the physical beam towards ``x'`` is the
one that, reflected, reaches ``x``: same pixel, same path length ``r``), then traces the path in
the scene: from ``x`` towards the mirror image, the first hit must lie on that mirror's plane
(so the beam really meets the mirror's rectangle before anything else), and the leg from there to
the projector must be free. One reflection per path: every layout :class:`.Display` builds needs at most one
(a split image is as wide as the screen; a whole-screen projector is folded once), while the
analytic model's fold handles any number. The mirror is perfect
(reflectance 1), and the light arrives at ``x`` along the reflected direction.

Ambient light (a ``constant`` emitter, if the scene has one) is seen directly where rays miss
the screen, and reflected by the screen's front with diffuse reflectance ``ambient_reflectance``
(Lambertian under a uniform, unoccluded hemisphere: exactly ``rho L_a``). The projector cabinet
behind the screen is dark, so no ambient light is transmitted.
"""

from __future__ import annotations

from .._params import reject_unknown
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
        Properties: ``ambient_reflectance`` (float, default 0), ``shadow_rays`` (bool, false),
        ``mirrors`` (string of plane ``x`` values in metres, comma-separated; default none)."""

        def __init__(self, props):
            mi.SamplingIntegrator.__init__(self, props)
            reject_unknown(props.keys(), ["ambient_reflectance", "shadow_rays", "mirrors"],
                           PLUGIN_NAME, noun="property")
            self.rho = float(props.get("ambient_reflectance", 0.0))
            if not 0.0 <= self.rho <= 1.0:
                raise LfsimError(f"{PLUGIN_NAME}: ambient_reflectance must be in [0, 1] "
                                 f"(got {self.rho})")
            self.shadow_rays = bool(props.get("shadow_rays", False))
            text = str(props.get("mirrors", "")) if "mirrors" in props.keys() else ""
            try:
                self.mirrors = [float(v) for v in text.split(",") if v.strip()]
            except ValueError:
                raise LfsimError(f"{PLUGIN_NAME}: mirrors must be comma-separated plane x values "
                                 f"in metres (got {text!r})") from None
            self._cache = {}

        def _projectors(self, scene):
            """Indices (into ``scene.emitters_dr()``) of the delta-position emitters."""
            key = id(scene)
            if key not in self._cache:
                delta = +mi.EmitterFlags.DeltaPosition
                idx = [i for i, e in enumerate(scene.emitters()) if e.flags() & delta]
                self._cache = {key: mi.UInt32(idx)}
            return self._cache[key]

        def _via_mirror(self, scene, em, si, x0, on):
            """Light of emitter ``em`` reaching ``si`` after a reflection on the mirror at
            ``x = x0``: (direction towards the mirror image, irradiance term, valid)."""
            si_m = mi.SurfaceInteraction3f(si)
            si_m.p = mi.Point3f(2.0 * x0 - si.p.x, si.p.y, si.p.z)       # reflect(x)
            ds, spec = em.sample_direction(si_m, mi.Point2f(0.5), on)
            d = mi.Vector3f(-ds.d.x, ds.d.y, ds.d.z)                      # towards the image
            t_m = (x0 - si.p.x) * dr.rcp(d.x)                             # where it meets the plane
            ok = on & (ds.pdf > 0) & (t_m > 0) & (t_m < ds.dist)
            # ---- trace it: the first hit must be on this mirror's plane (not the other one) ---
            hit = scene.ray_intersect(si.spawn_ray(d), ok)     # (origin offset off the screen)
            ok &= hit.is_valid() & (dr.abs(hit.p.x - x0) < 1e-5 * (1.0 + abs(x0)))
            # ---- the leg from the mirror to the projector is free ---------------------------
            ok &= ~scene.ray_test(hit.spawn_ray_to(ds.p), ok)
            return d, spec, ok

        def sample(self, scene, sampler, ray, medium=None, active=True):
            # ---- first hit: the screen (normal +-z; the mirrors' normals are +-x) ------------
            si = scene.ray_intersect(ray, active)
            hit = mi.Bool(active) & si.is_valid() & (dr.abs(si.n.z) > 0.5)
            bsdf = si.bsdf(ray)
            ctx = mi.BSDFContext()
            emitters, proj = scene.emitters_dr(), self._projectors(scene)
            n, mirrors = dr.width(proj), self.mirrors

            # ---- every projector, in one loop: directly and through each mirror ---------------
            def body(k, L):
                em = dr.gather(mi.EmitterPtr, emitters, dr.gather(mi.UInt32, proj, k))
                ds, spec = em.sample_direction(si, mi.Point2f(0.5), hit)
                on = hit & (ds.pdf > 0)
                if self.shadow_rays:
                    on &= ~scene.ray_test(si.spawn_ray_to(ds.p), on)
                f = bsdf.eval(ctx, si, si.to_local(ds.d), on)
                L = L + dr.select(on, f * spec, 0.0)
                for x0 in mirrors:
                    d, spec_m, ok = self._via_mirror(scene, em, si, x0, hit)
                    f = bsdf.eval(ctx, si, si.to_local(d), ok)
                    L = L + dr.select(ok, f * spec_m, 0.0)
                return k + 1, L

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
                    f"shadow_rays = {self.shadow_rays}, mirrors at x = {self.mirrors}]")

    _CLASS[mi.variant()] = AllProjectorsIntegrator
    return AllProjectorsIntegrator
