"""Pre-integrated transfer-function tables and the per-segment optical quantities (SPEC §3, Eq. 2).

For each attribute ``f`` (``k̃ = τ c`` and ``τ`` packed as 4 channels like the seed, importance
``i`` and refraction index ``n`` as 1 channel each) we tabulate ``f`` at ``N`` nodes
``u_j = j / (N − 1)`` of the normalised scalar axis and its running integral ``F(u_j) = ∫0^u_j f``.
A ray segment of length ``d`` from scalar ``s_{i−1}`` to ``s_i`` gets the segment average

    f_i = (F(u_i) − F(u_{i−1})) / (u_i − u_{i−1})   if |u_i − u_{i−1}| > ε,   else f(u_i)

(``ε = 1e-4`` on the normalised axis), then ``α_i = 1 − exp(−τ_i d)`` and the opacity-weighted
colour ``c_i α_i = k̃_i α_i / τ_i`` (→ ``k̃_i d`` as ``τ_i → 0``).

Exactness. Between nodes, ``f`` is the linear interpolant of the table (what any lookup returns),
and ``F`` is that interpolant's *exact* integral: the trapezoid rule between nodes, plus
``t h (f_j + f(u)) / 2`` inside the cell ``[u_j, u]`` — piecewise quadratic, so the segment average
and the ``|Δu| ≤ ε`` fallback ``f(u_i)`` agree to ``O(ε)`` and nothing jumps at the switch. The
table interpolant equals the transfer function exactly when its control points lie on nodes;
otherwise the two differ only inside the ``1/(N−1)``-wide cells holding a kink (by at most
``h/4`` × the slope change), and ``k̃ = τ c``, a product of two piecewise-linear functions, is
tabulated at the nodes and interpolated linearly. ``F`` is kept as a float64 node value plus a
float32 in-cell part, so a short segment's difference does not drown in float32 rounding of a
large ``F`` (float32 nodes cost up to 6e-4 relative at ``|Δu| ≈ ε``; float64 nodes cost 5 %
speed on coherent segments, 38 % on random ones, LLVM, 1 thread). Beyond ``[0, 1]``
every attribute keeps its end value and ``F`` continues linearly, so segments that leave the
value range are still exact averages.

The opacity uses ``g(x) = (1 − e^{−x}) / x`` with ``x = τ d``: ``α = x g``, ``c α = k̃ d g``. For
``x < 0.1`` a 5-term series (truncation < 1.4e-8 relative) replaces the cancelling difference, so
there is no division by a vanishing ``τ``; above, float32 ``1 − e^{−x}`` is within 7e-7 relative.

Tables are looked up with ``dr.gather`` rather than ``dr.Texture1f``: the in-cell integral needs
both neighbouring nodes and the in-cell position, which a hardware linear fetch does not return,
and on the LLVM backend a texture lookup is software gathers anyway (DRJIT_NOTES.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...backend import module_of
from ...errors import LfsimError
from .._device import aligned
from .transfer_function import TransferFunction, validate_value_range

DEFAULT_RESOLUTION = 4096
EPSILON = 1e-4          # |Δu| below which the segment average becomes the point value (normalised u)
_SERIES_BELOW = 0.1     # optical depth below which g(x) uses its Taylor series


# =============================================================================================
# NumPy tables and the slow reference
# =============================================================================================
@dataclass(frozen=True, repr=False)
class PreintegrationTables:
    """Tables of a transfer function at ``N`` nodes ``u_j = j / (N − 1)`` (float64).

    ``kt`` / ``kt_integral``: shape ``(N, 4)``, channels ``(k̃_r, k̃_g, k̃_b, τ)``;
    ``importance``, ``refraction`` and their ``_integral``: shape ``(N,)``.
    ``X_integral[j] = ∫0^u_j X`` of the table's linear interpolant.
    """

    kt: np.ndarray
    kt_integral: np.ndarray
    importance: np.ndarray
    importance_integral: np.ndarray
    refraction: np.ndarray
    refraction_integral: np.ndarray
    max_importance: float

    @property
    def resolution(self) -> int:
        return self.kt.shape[0]

    def __repr__(self) -> str:
        return f"PreintegrationTables(resolution={self.resolution}, max_importance={self.max_importance:g})"


def preintegrate(tf: TransferFunction, resolution: int = DEFAULT_RESOLUTION) -> PreintegrationTables:
    """Sample ``tf`` at ``resolution`` nodes and integrate (trapezoid, exact for the interpolant)."""
    if not isinstance(resolution, (int, np.integer)) or resolution < 2:
        raise LfsimError(f"pre-integration resolution must be an integer >= 2, got {resolution!r}")
    u = np.linspace(0.0, 1.0, int(resolution))
    kt = np.concatenate([tf.weighted_color(u), tf.evaluate("extinction", u)[:, None]], axis=1)
    imp, ior = tf.evaluate("importance", u), tf.evaluate("refraction", u)
    h = 1.0 / (resolution - 1)
    return PreintegrationTables(kt, _running_integral(kt, h), imp, _running_integral(imp, h),
                                ior, _running_integral(ior, h), tf.max_importance)


def _running_integral(f: np.ndarray, h: float) -> np.ndarray:
    """``F[j] = ∫0^u_j f`` along axis 0 by the trapezoid rule (exact for piecewise-linear f)."""
    steps = 0.5 * h * (f[1:] + f[:-1])
    return np.concatenate([np.zeros_like(f[:1]), np.cumsum(steps, axis=0)], axis=0)


def segment_reference(tables: PreintegrationTables, s_prev, s_cur, d, *,
                      value_range=(0.0, 1.0), eps: float = EPSILON):
    """Slow float64 reference of :meth:`PreintegratedTF.segment` (same arguments, NumPy arrays).

    Returns ``(c_alpha (..., 3), alpha, importance, refraction)``.
    """
    lo, hi = validate_value_range(value_range)
    u0 = (np.asarray(s_prev, np.float64) - lo) / (hi - lo)
    u1 = (np.asarray(s_cur, np.float64) - lo) / (hi - lo)
    d = np.asarray(d, np.float64)

    def average(f, F):
        return np.stack([_average_ref(f[:, k], F[:, k], u0, u1, eps) for k in range(f.shape[1])], -1)

    kt = average(tables.kt, tables.kt_integral)
    tau = np.maximum(kt[..., 3], 0.0)
    alpha = -np.expm1(-tau * d)
    safe = np.where(tau > 0, tau, 1.0)
    c_alpha = np.where((tau > 0)[..., None], kt[..., :3] * (alpha / safe)[..., None],
                       kt[..., :3] * d[..., None])
    imp = _average_ref(tables.importance, tables.importance_integral, u0, u1, eps)
    ior = _average_ref(tables.refraction, tables.refraction_integral, u0, u1, eps)
    return c_alpha, alpha, imp, ior


def _average_ref(f, F, u0, u1, eps):
    """Segment average of one channel, from the table's exact integral."""
    nodes = np.linspace(0.0, 1.0, len(f))

    def integral(u):                                     # ∫0^u f, f constant beyond [0, 1]
        uc = np.clip(u, 0.0, 1.0)
        j = np.minimum((uc * (len(f) - 1)).astype(np.int64), len(f) - 2)
        fu = np.interp(uc, nodes, f)
        return F[j] + (uc - nodes[j]) * (f[j] + fu) / 2 + fu * (u - uc)

    du = u1 - u0
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = (integral(u1) - integral(u0)) / du
    return np.where(np.abs(du) > eps, mean, np.interp(np.clip(u1, 0.0, 1.0), nodes, f))


# =============================================================================================
# Dr.Jit record
# =============================================================================================
@dataclass(repr=False)
class PreintegratedTF:
    """Pre-integrated tables on a Dr.Jit backend, for use inside ray-marching kernels.

    The tables are data (evaluated arrays) and the value-range mapping and ``max_importance`` are
    opaque scalars, so :meth:`update` to a new transfer function or value range reuses every
    compiled kernel. Only a different ``resolution`` changes the kernel. A dataclass, hence a
    Dr.Jit PyTree (pass it to ``dr.freeze``-d functions as an argument).

    Build with :meth:`bind`. ``kt`` etc. are flat ``Float`` arrays (``kt``: ``N × 4`` interleaved).
    """

    tf: TransferFunction
    value_range: tuple[float, float]
    resolution: int
    kt: object
    kt_integral: object
    importance: object
    importance_integral: object
    refraction: object
    refraction_integral: object
    scale: object               # u = s · scale + offset (opaque Float)
    offset: object
    max_importance: object      # i_max^TF of SPEC Eq. 3 (opaque Float)

    @classmethod
    def bind(cls, tf: TransferFunction, *, resolution: int = DEFAULT_RESOLUTION,
             value_range=None, float_type=None) -> "PreintegratedTF":
        """Pre-integrate ``tf`` and upload the tables.

        Parameters
        ----------
        tf : the transfer function.
        resolution : table nodes ``N`` (>= 2).
        value_range : ``(lo, hi)`` source units for ``u = 0, 1``; default ``tf.value_range``,
            else ``(0, 1)`` (scalars already normalised).
        float_type : Dr.Jit ``Float`` type to use (e.g. an AD one); default the chosen backend's
            ``array_module().Float``.
        """
        if float_type is None:
            from ... import backend
            float_type = backend.array_module().Float
        self = cls.__new__(cls)
        self._float = float_type
        self.resolution = int(resolution)
        self._upload(tf, value_range)
        return self

    def update(self, tf: TransferFunction, *, value_range=None) -> None:
        """Replace the transfer function (and value range) in place; no kernel is recompiled."""
        self._upload(tf, value_range)

    def _upload(self, tf: TransferFunction, value_range) -> None:
        import drjit as dr
        if not isinstance(tf, TransferFunction):
            raise LfsimError(f"expected a TransferFunction, got {type(tf).__name__}")
        vr = value_range if value_range is not None else (tf.value_range or (0.0, 1.0))
        lo, hi = validate_value_range(vr)
        tables = preintegrate(tf, self.resolution)
        Float = self._float
        Float64 = dr.float64_array_t(Float)
        self.tf, self.value_range = tf, (lo, hi)
        for field in ("kt", "importance", "refraction"):
            setattr(self, field, Float(aligned(getattr(tables, field), np.float32)))
            # float64 so that F(u1) − F(u0) of a short segment does not cancel to float32 noise
            setattr(self, field + "_integral", Float64(aligned(getattr(tables, field + "_integral"),
                                                                np.float64)))
        self.scale = dr.opaque(Float, 1.0 / (hi - lo))
        self.offset = dr.opaque(Float, -lo / (hi - lo))
        self.max_importance = dr.opaque(Float, tables.max_importance)

    # -- kernel side -----------------------------------------------------------------------
    def normalise(self, s):
        """Source-unit scalar(s) → normalised ``u`` (not clamped)."""
        import drjit as dr
        return dr.fma(s, self.scale, self.offset)

    def segment(self, s_prev, s_cur, d):
        """Optical quantities of one ray segment (SPEC Eq. 2); traceable inside ``dr.while_loop``.

        Parameters
        ----------
        s_prev, s_cur : Float — scalar (source units) at the segment's start and end.
        d : Float — segment length ``≥ 0``, in the TF length unit (volume's longest edge = 1).

        Returns
        -------
        (c_alpha, alpha, importance, refraction) : ``Array3f`` premultiplied colour ``c_i α_i``,
            ``Float`` opacity ``α_i``, segment-averaged importance ``i_i`` and refraction index.
        """
        return self.segment_from(s_prev, None, s_cur, d)[0]

    def colour_lookup(self, s):
        """The colour–extinction table read at scalar ``s``, what :meth:`segment_from` carries
        from one segment's end to the next one's start."""
        m = module_of(self._float)
        return self._lookup(m, self._locate(m, self.normalise(m.Float(s))), ("kt",))[0]

    def segment_from(self, s_prev, prev, s_cur, d):
        """:meth:`segment` with the colour table at ``s_prev`` already read (``prev``, from the
        last call's second result or :meth:`colour_lookup`; None: read it here). Returns
        ``(segment's result, the colour table at s_cur)``: a ray marcher carries the latter, so
        each sample reads the 12 colour-table words once instead of twice (the other tables are
        read only where the kernel uses them)."""
        import drjit as dr
        m = module_of(self._float)
        la = self._locate(m, self.normalise(m.Float(s_prev)))     # (node j, in-cell t, outside)
        lb = self._locate(m, self.normalise(m.Float(s_cur)))
        a, b = self._lookup(m, la, ("importance", "refraction")), self._lookup(m, lb)
        a = [self._lookup(m, la, ("kt",))[0] if prev is None else prev, *a]

        # ---- segment averages: (F(u1) − F(u0)) / Δu, or f(u1) for |Δu| ≤ ε --------------------
        # Δu is rebuilt from the same pieces F was: a Δu from the rounded u's would be up to
        # 6e-4 off (relative) at Δu ≈ ε, against an F difference taken at the pieces' positions.
        dout = lb[2] - la[2]
        du = ((m.Float(lb[0]) - m.Float(la[0])) + (lb[1] - la[1])) * (1.0 / (self.resolution - 1)) + dout
        big = dr.abs(du) > EPSILON
        inv = dr.select(big, dr.rcp(dr.select(big, du, 1.0)), 0.0)
        kt, imp, ior = (dr.select(big, _difference(Fa, Fb, pa, pb, fa, fb, la[2], dout) * inv, fb)
                        for (fa, Fa, pa), (fb, Fb, pb) in zip(a, b))

        # ---- opacity and premultiplied colour, stable as τ → 0 --------------------------------
        tau = dr.maximum(kt.w, 0.0)
        d = m.Float(d)
        x = tau * d
        xs = dr.maximum(x, _SERIES_BELOW)
        g = dr.select(x < _SERIES_BELOW,
                      dr.fma(x, dr.fma(x, dr.fma(x, dr.fma(x, 1.0 / 120.0, -1.0 / 24.0), 1.0 / 6.0),
                                       -0.5), 1.0),
                      (1.0 - dr.exp(-xs)) / xs)
        c_alpha = dr.maximum(m.Array3f(kt.x, kt.y, kt.z), 0.0) * (d * g)
        return (c_alpha, x * g, imp, ior), b[0]

    def _locate(self, m, u):
        """``(j, t, u − clamp(u))``: node at or below the clamped ``u``, in-cell fraction, and how
        far ``u`` lies beyond [0, 1]."""
        import drjit as dr
        n = self.resolution
        uc = dr.clip(u, 0.0, 1.0)
        x = uc * float(n - 1)
        j = m.UInt32(dr.minimum(dr.floor(x), float(n - 2)))
        return j, x - m.Float(j), u - uc

    def _lookup(self, m, loc, tables=("kt", "importance", "refraction")):
        """Per table of ``tables``: ``(f(u), F(u_j), ∫_{u_j}^{clamp(u)} f)`` (f32, f64, f32)."""
        import drjit as dr
        j, t, _ = loc
        width = t * (1.0 / (self.resolution - 1))
        out = []
        for name in tables:
            kind, kind64 = (m.Array4f, m.Array4f64) if name == "kt" else (m.Float, m.Float64)
            f, F = getattr(self, name), getattr(self, name + "_integral")
            f0, f1 = dr.gather(kind, f, j), dr.gather(kind, f, j + 1)
            fu = dr.fma(t, f1 - f0, f0)
            out.append((fu, dr.gather(kind64, F, j), width * 0.5 * (f0 + fu)))
        return out

    def __repr__(self) -> str:
        lo, hi = self.value_range
        return (f"PreintegratedTF(tf={self.tf.name!r}, resolution={self.resolution}, "
                f"value_range=({lo:g}, {hi:g}), float_type={self._float.__module__}."
                f"{self._float.__name__})")


def _difference(Fa, Fb, ca, cb, fa, fb, out_a, dout):
    """``F(u1) − F(u0)`` from node values ``F`` (float64), in-cell parts ``c`` and the linear
    continuation ``f · out`` beyond [0, 1] (``f`` is the end value there), arranged so that no two
    large float32 terms cancel: ``fb·out_b − fa·out_a = fb·Δout + (fb − fa)·out_a``."""
    return type(fb)(Fb - Fa) + (cb - ca) + fb * dout + (fb - fa) * out_a


