"""The holographic screen: a thin, transmissive, anisotropic diffuser (SPEC §1).

Model
-----
Light crossing the screen keeps its direction on average and is spread into a narrow horizontal
lobe (about ``Phi`` wide, the display's angular accuracy) and a wide vertical one. As in published
display simulators (Tampere University's LFDisplay), the lobe is a profile in the *tangents* of the
horizontal and vertical angles. We write a direction ``d = (d_x, d_y, d_z)`` by its slopes
``(a, b) = (d_x / d_z, d_y / d_z)`` (tangents of its horizontal and vertical angles from the screen
normal) and take, for a beam arriving along ``d_in`` and leaving along ``d_out``,

    p(d_out | d_in) da db = h(a_out - a_in) v(b_out - b_in) da db,

a density over the slope plane of the outgoing direction: ``h`` and ``v`` are 1D unit-area profiles
(Gaussian, or box) whose full width at half maximum, in slope units, is ``2 tan(FWHM / 2)``. The
slope plane covers the whole outgoing hemisphere once, so the transmitted lobe integrates to
exactly ``transmittance`` (<= 1): the diffuser conserves energy by construction. Over solid angle,
``da db = dω / |cos θ_out|^3``, so the radiance leaving the screen where the beam brings
irradiance ``E`` is

    L(d_out) = E · τ · h v / |cos θ_out|^4      (BSDF f = τ h v / |cos θ_out|^4).

Field of view (SPEC §1). The screen emits only within the display's horizontal field of view:
with ``fov_deg`` set, the lobe is zero where the outgoing direction's horizontal angle from the
normal exceeds ``fov_deg / 2`` (``|a_out| > tan(FOV/2)``), whatever arrives; an eye beyond it sees
the dark screen. :meth:`Diffuser.for_display` sets it to the display's FOV.

Horizontal is the local ``x`` (first tangent, ``dp/du``) of the surface the BSDF sits on; the
scene builder puts it on a rectangle whose ``x`` is the display's ``x``.

Two entry points share this model: :func:`lobe` (plain Dr.Jit, for the analytic predictor) and the
Mitsuba plugin ``holographic_diffuser`` (:class:`HolographicDiffuserBSDF`, registered by
:func:`register`) with ``eval``, ``pdf`` and ``sample``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .._params import number, reject_unknown
from ..errors import LfsimError

PROFILES = ("gaussian", "box")
PLUGIN_NAME = "holographic_diffuser"

#: FWHM of a Gaussian is this many standard deviations
_FWHM_PER_SIGMA = 2.0 * math.sqrt(2.0 * math.log(2.0))
#: default vertical spread (deg FWHM): wide, so eyes above/below the projector row still see light
DEFAULT_VERTICAL_FWHM_DEG = 60.0


@dataclass(frozen=True)
class Diffuser:
    """Configuration of the holographic screen's scattering lobe.

    Parameters
    ----------
    horizontal_fwhm_deg : float
        Full width at half maximum of the horizontal lobe in degrees, in (0, 180); tied to ``Phi``
        (see :meth:`for_display`).
    vertical_fwhm_deg : float
        Full width at half maximum of the vertical lobe in degrees, in (0, 180).
    profile : str
        ``"gaussian"`` or ``"box"`` (uniform over a slope interval as wide as the FWHM).
    transmittance : float
        Fraction of the incident power transmitted into the lobe, in (0, 1].
    fov_deg : float or None
        Horizontal field of view of the screen in degrees, in (0, 180): no emission beyond
        ``+-fov_deg / 2`` from the normal. ``None``: no cut-off.
    """

    horizontal_fwhm_deg: float
    vertical_fwhm_deg: float = DEFAULT_VERTICAL_FWHM_DEG
    profile: str = "gaussian"
    transmittance: float = 1.0
    fov_deg: float | None = None

    def __post_init__(self) -> None:
        _check(self.horizontal_fwhm_deg, "horizontal_fwhm_deg", 0.0, 180.0)
        _check(self.vertical_fwhm_deg, "vertical_fwhm_deg", 0.0, 180.0)
        _check(self.transmittance, "transmittance", 0.0, 1.0, hi_closed=True)
        if self.profile not in PROFILES:
            raise LfsimError(f"diffuser profile must be one of {', '.join(PROFILES)} "
                             f"(got {self.profile!r})")
        for f in ("horizontal_fwhm_deg", "vertical_fwhm_deg", "transmittance"):
            object.__setattr__(self, f, float(getattr(self, f)))
        if self.fov_deg is not None:
            _check(self.fov_deg, "fov_deg", 0.0, 180.0)
            object.__setattr__(self, "fov_deg", float(self.fov_deg))

    @classmethod
    def for_display(cls, display, **overrides) -> Diffuser:
        """The screen of ``display``: horizontal FWHM = ``Phi`` (``angular_accuracy_deg``), field of
        view = the display's ``fov_deg``."""
        overrides.setdefault("horizontal_fwhm_deg", display.angular_accuracy_deg)
        overrides.setdefault("fov_deg", display.fov_deg)
        return cls(**overrides)

    @property
    def widths(self) -> tuple[float, float]:
        """``(w_h, w_v)``: the FWHM of the horizontal and vertical profiles in slope units."""
        return (2.0 * math.tan(math.radians(self.horizontal_fwhm_deg) / 2),
                2.0 * math.tan(math.radians(self.vertical_fwhm_deg) / 2))

    @property
    def horizontal_reach(self) -> float:
        """Slope offset beyond which the horizontal profile is negligible (< 1e-9 of its peak for a
        Gaussian, exactly zero for a box)."""
        w = self.widths[0]
        return w / 2 if self.profile == "box" else 6.5 * w / _FWHM_PER_SIGMA

    def to_plugin_dict(self) -> dict:
        """The Mitsuba scene-dict entry of the screen's BSDF (call :func:`register` first)."""
        out = {"type": PLUGIN_NAME, "horizontal_fwhm": self.horizontal_fwhm_deg,
               "vertical_fwhm": self.vertical_fwhm_deg, "profile": self.profile,
               "transmittance": self.transmittance}
        if self.fov_deg is not None:
            out["fov"] = self.fov_deg
        return out

    def __repr__(self) -> str:
        fov = "" if self.fov_deg is None else f", FOV {self.fov_deg:g} deg"
        return (f"Diffuser({self.profile}, FWHM {self.horizontal_fwhm_deg:g} deg horizontal x "
                f"{self.vertical_fwhm_deg:g} deg vertical, transmittance {self.transmittance:g}"
                f"{fov})")


# -- the lobe, backend-generic -----------------------------------------------------------------
def profile_1d(delta, width: float, profile: str):
    """Unit-area 1D profile of FWHM ``width`` (slope units) at slope offsets ``delta`` (Dr.Jit)."""
    import drjit as dr

    if profile == "box":
        return dr.select(dr.abs(delta) <= 0.5 * width, 1.0 / width, 0.0)
    sigma = width / _FWHM_PER_SIGMA
    return dr.exp(dr.square(delta) * (-0.5 / sigma ** 2)) * (1.0 / (math.sqrt(2 * math.pi) * sigma))


def slope_density(diffuser: Diffuser, d_in, d_out):
    """``h(a_out - a_in) v(b_out - b_in)``: the lobe as a density over the outgoing slope plane.

    ``d_in`` is the direction the beam travels, ``d_out`` the direction it leaves along; Dr.Jit
    ``Array3f``/``Vector3f`` in the screen frame (``z`` the normal), need not be unit. Zero unless
    both go the same way through the screen, and zero where ``d_out`` leaves the screen's field of
    view (``Diffuser.fov_deg``).
    """
    import drjit as dr

    w_h, w_v = diffuser.widths
    ok = (d_in.z * d_out.z > 0) & (dr.abs(d_in.z) > 1e-12)
    inv_zi, inv_zo = dr.rcp(d_in.z), dr.rcp(d_out.z)
    if diffuser.fov_deg is not None:
        ok &= dr.abs(d_out.x * inv_zo) <= math.tan(math.radians(diffuser.fov_deg) / 2)
    p = (profile_1d(d_out.x * inv_zo - d_in.x * inv_zi, w_h, diffuser.profile)
         * profile_1d(d_out.y * inv_zo - d_in.y * inv_zi, w_v, diffuser.profile))
    return dr.select(ok, p, 0.0)


def lobe(diffuser: Diffuser, d_in, d_out):
    """Radiance leaving per unit irradiance arriving, ``τ h v / |cos θ_out|^4`` (1/sr).

    ``d_in``: direction the beam travels; ``d_out``: from the screen point towards the observer
    (see :func:`slope_density`).
    """
    import drjit as dr

    sec2 = 1.0 + (dr.square(d_out.x) + dr.square(d_out.y)) * dr.rcp(dr.square(d_out.z))
    return diffuser.transmittance * slope_density(diffuser, d_in, d_out) * dr.square(sec2)


# -- the Mitsuba plugin ------------------------------------------------------------------------
def register() -> None:
    """Register ``holographic_diffuser`` with Mitsuba (needs a variant set; idempotent)."""
    import mitsuba as mi

    mi.register_bsdf(PLUGIN_NAME, lambda props: _plugin_class()(props))


_CLASS = {}


def _plugin_class():
    """Build the plugin class for the current variant (``mi.BSDF`` is variant-specific)."""
    import mitsuba as mi

    import drjit as dr

    if mi.variant() in _CLASS:
        return _CLASS[mi.variant()]

    class HolographicDiffuserBSDF(mi.BSDF):
        """Mitsuba BSDF of :class:`Diffuser` (properties ``horizontal_fwhm``, ``vertical_fwhm``
        (deg), ``profile``, ``transmittance``). Transmission only; ``sample`` draws the slope
        offset from the profile exactly, so its weight is ``τ (cos θ_wo / cos θ_wi)^4`` in
        radiance mode and ``τ`` in importance mode."""

        def __init__(self, props):
            mi.BSDF.__init__(self, props)
            reject_unknown(props.keys(), ["horizontal_fwhm", "vertical_fwhm", "profile",
                                          "transmittance", "fov"], PLUGIN_NAME, noun="property")
            self.diffuser = Diffuser(
                horizontal_fwhm_deg=props.get("horizontal_fwhm", 0.8),
                vertical_fwhm_deg=props.get("vertical_fwhm", DEFAULT_VERTICAL_FWHM_DEG),
                profile=props.get("profile", "gaussian"),
                transmittance=props.get("transmittance", 1.0),
                fov_deg=props.get("fov") if "fov" in props.keys() else None)
            flags = (mi.BSDFFlags.GlossyTransmission | mi.BSDFFlags.FrontSide
                     | mi.BSDFFlags.BackSide | mi.BSDFFlags.Anisotropic | mi.BSDFFlags.NonSymmetric)
            self.m_components = [flags]
            self.m_flags = flags

        # wi/wo -> (eye side, light side): in radiance mode wi points to the camera
        @staticmethod
        def _sides(ctx, wi, wo):
            if ctx.mode == mi.TransportMode.Radiance:
                return wi, wo
            return wo, wi

        def _value_pdf(self, ctx, si, wo, active):
            d = self.diffuser
            eye, light = self._sides(ctx, si.wi, wo)
            p = slope_density(d, -light, eye)                  # h v over the slope plane
            sec2_eye = 1.0 + (dr.square(eye.x) + dr.square(eye.y)) * dr.rcp(dr.square(eye.z))
            sec2_wo = 1.0 + (dr.square(wo.x) + dr.square(wo.y)) * dr.rcp(dr.square(wo.z))
            value = d.transmittance * p * dr.square(sec2_eye) * dr.abs(wo.z)   # f |cos θ_wo|
            pdf = p * sec2_wo * dr.sqrt(sec2_wo)               # da db = dω / |cos θ_wo|^3
            ok = active & (si.wi.z * wo.z < 0)
            return dr.select(ok, value, 0.0), dr.select(ok, pdf, 0.0)

        def eval(self, ctx, si, wo, active=True):
            if not ctx.is_enabled(mi.BSDFFlags.GlossyTransmission):
                return mi.Color3f(0.0)
            return mi.Color3f(self._value_pdf(ctx, si, wo, active)[0])

        def pdf(self, ctx, si, wo, active=True):
            if not ctx.is_enabled(mi.BSDFFlags.GlossyTransmission):
                return mi.Float(0.0)
            return self._value_pdf(ctx, si, wo, active)[1]

        def eval_pdf(self, ctx, si, wo, active=True):
            value, pdf = self._value_pdf(ctx, si, wo, active)
            if not ctx.is_enabled(mi.BSDFFlags.GlossyTransmission):
                return mi.Color3f(0.0), mi.Float(0.0)
            return mi.Color3f(value), pdf

        def sample(self, ctx, si, sample1, sample2, active=True):
            d = self.diffuser
            w_h, w_v = d.widths
            if d.profile == "box":
                delta = mi.Vector2f((sample2.x - 0.5) * w_h, (sample2.y - 0.5) * w_v)
            else:
                n = mi.warp.square_to_std_normal(sample2)
                delta = mi.Vector2f(n.x * (w_h / _FWHM_PER_SIGMA), n.y * (w_v / _FWHM_PER_SIGMA))
            # slopes of wi, shifted by the offset, on the other side of the screen
            inv_z = dr.rcp(si.wi.z)
            a, b = si.wi.x * inv_z + delta.x, si.wi.y * inv_z + delta.y
            wo = dr.normalize(mi.Vector3f(a, b, 1.0)) * -dr.sign(si.wi.z)
            bs = dr.zeros(mi.BSDFSample3f)
            bs.wo = wo
            value, bs.pdf = self._value_pdf(ctx, si, wo, active)
            bs.eta = 1.0
            bs.sampled_type = mi.UInt32(+mi.BSDFFlags.GlossyTransmission)
            bs.sampled_component = mi.UInt32(0)
            ok = (active & (bs.pdf > 0) & (dr.abs(si.wi.z) > 1e-9)
                  & ctx.is_enabled(mi.BSDFFlags.GlossyTransmission))
            weight = dr.select(ok, value * dr.rcp(bs.pdf), 0.0)
            bs.pdf = dr.select(ok, bs.pdf, 0.0)
            return bs, mi.Color3f(weight)

        def traverse(self, callback):
            pass

        def to_string(self):
            return f"HolographicDiffuserBSDF[{self.diffuser!r}]"

    _CLASS[mi.variant()] = HolographicDiffuserBSDF
    return HolographicDiffuserBSDF


def _check(v, name: str, lo: float, hi: float, hi_closed: bool = False) -> None:
    number(v, f"diffuser: {name}", lo=lo, hi=hi, lo_open=True, hi_open=not hi_closed)
