"""The front end's re-planning loop (SPEC §5 "Cluster"): from each frame's per-node reports to
the next frame's assignment. Pure (no MPI): :func:`lfsim.cluster.run.sequence` drives it.

The dynamic strategy models each node's frame as an affine function of the cost of its views,

    ``time_j = a_j + s_j × C_j``,   ``C_j = Σ_{v ∈ node j} cost_v``,

* per-view cost (:func:`view_costs`): samples + leaf visits of each view in one trace (the
  node's last renderer frame; + one per pixel), counted by the kernel per lane. A node traces
  all its views in one launch, so no per-view *time* exists; the counts are its time proxy, and
  they belong to the view and the pose, not to the node, so they move with a view to its new
  node. Counts are exact (no noise); the EMA (weight ``smoothing``) of each view's *share* of
  the total damps a cut that refines back and forth, while the total is the last frame's: with
  a fixed part the best split depends on the level (a zoom that halves every view's cost
  halves what a slow node can take on top of its fixed part), and an EMA of the level lags a
  zooming model (the benchmark's interactive sequence: next frame's total off by 38 % on
  average with weight 0.5, by 20 % taking the last frame's).
* per-node fixed part ``a_j`` (ms): what a frame costs the node whatever views it has — the
  working-set update, kernel launch and thread start-up, gathering its stats, its share of the
  exchange. Moving views cannot equalise it, so a model without it (``a = 0``, ``model =
  'proportional'``) reads it as speed: it overrates how much a view costs the node, moves too few
  views off a slow node, and stops short once the remaining predicted gain is inside the
  hysteresis.
* per-node speed ``s_j`` (ms per unit of cost): folds in what the counts miss — brick loads, a
  converging node's extra renderer frames, a slower or busier host.

Both are fitted per node (:func:`fit_affine`) to its last ``window`` frames, weighted by
``(1 − speed_smoothing)^age`` (they are properties of the node, the costs change with the pose).
A node's first frame (kernels compiled, its cut built from the root) and a frame in which its
views changed (the move's one-off price, below) are left out: that time would read as a slow
node and send the views straight back.

The two parameters are separable only where the node's cost varied over the window (the model
turned or zoomed, or views moved). Where it did not, every line through the mean point
``(C̄, t̄)`` fits equally well; a ridge toward ``a = 0`` then picks the proportional line,
``s = t̄ / C̄``. That fallback is safe: at the node's current cost the prediction *is* the
measured time, and the slope it implies errs on the side of moving too few views, never on
overshooting (which would oscillate). In relative units (``x = C/C̄``, ``y = t/t̄``, ``α = a/t̄``)
the ridge is ``σ² α²``, the prior ``α ~ N(0, 1)`` weighed against data of relative noise ``σ``
(Bayesian linear regression's posterior mode): the data take over as soon as the spread of ``C``
stands out of the noise, and noise-free data are fitted exactly. ``α`` is kept in
``[0, FIXED_MAX × min y]`` (a node's time is never below its fixed part).

Moving views has a price, measured here: the frame after a move takes longer than predicted (new
rays and a new recording of the frozen kernel for a ray count that node has not rendered before;
the node's culled cut refining for what it had not seen). A re-plan is adopted only if
(:meth:`Planner.next`) its predicted max/avg is lower by more than the hysteresis *and* the time
it saves per frame, over ``payback`` frames, exceeds the last measured price of a move (none
measured yet: one frame's time, the order of new rays and a cut refining; the first move made
teaches the real price). Costs lag the rotating model by a frame.

The hysteresis is ``gain`` or, if larger, what the measured noise allows. ``σ`` (relative, one
node frame) is pooled over the nodes' fit residuals ``t / (a + s C) − 1`` (residuals of the
node's own fit, so a speed not yet learnt is not read as noise), with ``NOISE_PRIOR_DOF`` prior
degrees of freedom at ``NOISE_PRIOR``. A node's prediction at its last cost has a relative
standard error ``σ × se_j`` (:func:`prediction_se`: ``1 / √n_eff``, ``n_eff = (Σw)² / Σw²``, at
the window's mean cost, more where the model has zoomed away from it); the predicted drop of
max/avg must beat ``z σ max_j se_j``, ``z`` from :func:`noise_z` (the largest of ``k`` errors
above their mean is what a false move chases: Bonferroni, chance ``NOISE_ALPHA`` per frame). The
defaults (``speed_smoothing`` 0.15 over a 24-frame window: ``n_eff`` ≈ 12) were chosen in a
simulation of this shared CPU (``σ`` ≈ 0.15, identical nodes, 40 frames, still or zooming: views
moved in 2 runs of 100 on 4 nodes, 7 of 100 on 2; a node twice as slow of 4, still pose, reached
max/avg ≤ 1.10 in 49 runs of 50; ``test_planner_affine``): the hysteresis is then near 0.1–0.15;
with ``σ`` ≈ 0.3 (this CPU under other jobs) near 0.3, and a node twice as slow (a predicted
drop of 0.33 at the blocks) waits ~10 frames for it. Both the fit and ``σ`` are robust to the
odd frame that takes several times its usual time on a shared machine (a compile, another job):
the fit weighs residuals beyond ``HUBER σ`` less (Huber's loss), ``σ`` clips residuals at 3 σ of
their median.
Before any node's time is measured (the nodes assumed alike, the costs alone) the hysteresis is
``gain``: the counts carry no timing noise.
"""

from __future__ import annotations

import numpy as np
from scipy.stats import norm

from ..errors import LfsimError
from . import assign

TIME_SOURCES = ("busy", "cpu", "work")
MODELS = ("affine", "proportional")
NOISE_ALPHA = 0.002     # chance per frame that pure noise passes the hysteresis (all nodes)
NOISE_PRIOR = 0.15      # relative noise of one node frame assumed before any is measured
NOISE_PRIOR_DOF = 2.0   # ... worth this many residuals
HUBER = 1.345           # Huber's threshold, in units of σ (95 % efficient for normal noise)
FIXED_MAX = 0.9         # the largest fixed part, as a fraction of a node's fastest frame


def view_costs(stats, n_views: int, pixels: int) -> np.ndarray:
    """Per-view cost from one frame's NodeStats, shape ``(n_views,)``: ``view_work`` (samples +
    leaf visits) plus one per pixel (every ray is set up and tested against the box even when
    it misses, so a view facing empty space is not free: the floor keeps a node's speed finite)."""
    c = np.zeros(n_views)
    for s in stats:
        c[list(s.views)] = np.asarray(s.view_work, dtype=np.float64) + pixels
    return c


def node_times(stats, costs: np.ndarray, time: str) -> tuple[np.ndarray, np.ndarray]:
    """Each node's summed view cost ``C_j`` (:func:`view_costs` units) and measured time
    (``busy_ms`` or ``cpu_ms``; ``time='work'``: ``C_j`` itself, nodes alike), both shape
    ``(n_nodes,)``."""
    c = np.array([costs[list(s.views)].sum() for s in stats])
    if time == "work":
        return c, c.copy()
    return c, np.array([max(getattr(s, f"{time}_ms"), 1e-3) for s in stats], dtype=np.float64)


def fit_affine(cost, time, weights=None, *, ridge: float = 0.0, fixed_max: float = FIXED_MAX,
               huber: float | None = None):
    """Weighted least squares of ``time = a + s × cost`` over one node's frames, returning
    ``(a, s)`` (units of ``time``, and of ``time`` per unit of ``cost``); batched over leading
    axes (one fit per row; ``(a, s)`` then arrays of the leading shape).

    cost, time : shape ``(..., n)``, > 0. weights : same shape, ≥ 0 (default 1; a row's zero
    weights are frames it does not have). ridge : ``ρ`` of the penalty ``ρ α²`` on the relative
    fixed part ``α = a / t̄`` (module docstring; 0: plain least squares, where ``cost`` varies).
    fixed_max : ``α`` is kept in ``[0, fixed_max × min t / t̄]`` (0: the proportional model,
    ``s = Σ w C t / Σ w C²``). huber : if given, the relative residual ``|t / (a + s C) − 1|``
    beyond which a frame counts less (Huber's loss by iterated reweighting, weight
    ``huber / |r|``): on a shared machine one frame in twenty takes several times its usual time
    (a compile, another job), and squares would let it set the node's speed.

    In ``x = C / C̄``, ``y = t / t̄`` (weighted means) the normal equations of
    ``Σ w (y − α − β x)² + ρ α²`` are ``[[Σw + ρ, Σwx], [Σwx, Σwx²]] (α, β) = (Σwy, Σwxy)``; if
    ``α`` falls outside its range it is clamped and ``β`` refitted, ``β = Σ w x (y − α) / Σ w x²``
    (the convex problem's optimum on that edge)."""
    C, T = np.asarray(cost, dtype=np.float64), np.asarray(time, dtype=np.float64)
    w0 = np.ones_like(C) if weights is None else np.asarray(weights, dtype=np.float64)
    a, s = _fit_affine(C, T, w0, ridge, fixed_max)
    for _ in range(0 if huber is None else 8):
        r = np.abs(T / np.maximum(a[..., None] + s[..., None] * C, 1e-12) - 1.0)
        a, s = _fit_affine(C, T, w0 * np.minimum(1.0, huber / np.maximum(r, 1e-12)), ridge,
                           fixed_max)
    return (float(a), float(s)) if a.ndim == 0 else (a, s)


def _relative(C, T, w):
    """``x = C / C̄``, ``y = t / t̄`` (weighted means over the last axis) and the means."""
    sw = w.sum(-1)
    cm, tm = (w * C).sum(-1) / sw, (w * T).sum(-1) / sw
    return C / cm[..., None], T / tm[..., None], cm, tm


def _ridged(w, ridge: float):
    """``Σw + ρ``, with ``ρ`` at least 1e-9 Σw: without it a cost that never varied leaves
    the normal equations singular, and rounding would pick the fixed part."""
    sw = w.sum(-1)
    return sw + np.maximum(ridge, 1e-9 * sw)


def _fit_affine(C, T, w, ridge: float, fixed_max: float):
    x, y, cm, tm = _relative(C, T, w)
    sw, sx, sxx = _ridged(w, ridge), (w * x).sum(-1), (w * x * x).sum(-1)
    sy, sxy = (w * y).sum(-1), (w * x * y).sum(-1)
    alpha = (sy * sxx - sx * sxy) / (sw * sxx - sx * sx)             # Cramer's rule
    alpha = np.clip(alpha, 0.0, fixed_max * np.where(w > 0, y, np.inf).min(-1))
    beta = (w * x * (y - alpha[..., None])).sum(-1) / sxx
    return alpha * tm, beta * tm / cm


def prediction_se(cost, weights, *, ridge: float = 0.0, free_fixed=True):
    """Standard error of :func:`fit_affine`'s prediction at the last frame's cost (the last
    entry of each row), relative to the time and in units of the relative noise ``σ`` of one
    frame; batched like :func:`fit_affine` (``free_fixed`` then one flag per row).

    For weighted least squares with weights ``W`` that are not inverse variances (equal noise,
    older frames discounted) the parameters' covariance is the sandwich
    ``σ² A⁻¹ (Xᵀ W² X) A⁻¹``, ``A = Xᵀ W X`` (+ the ridge on ``α``), ``X = [1, x]`` in relative
    cost ``x = C / C̄`` (``[x]`` alone where the fixed part sits on a bound: the proportional
    line); the prediction at ``x₀`` has variance ``x₀ᵀ cov x₀``. At ``x₀ = 1`` without the ridge
    it is ``σ² Σw² / (Σw)² = σ² / n_eff``; away from the window's mean cost (the model zoomed
    since) it grows, as an extrapolation should."""
    C, w = np.asarray(cost, dtype=np.float64), np.asarray(weights, dtype=np.float64)
    x, _, _, _ = _relative(C, C, w)
    x0, w2 = x[..., -1], w * w
    sw, sx, sxx = _ridged(w, ridge), (w * x).sum(-1), (w * x * x).sum(-1)
    det = sw * sxx - sx * sx
    u0, u1 = (sxx - sx * x0) / det, (sw * x0 - sx) / det           # A⁻¹ (1, x₀)
    free = (u0 * u0 * w2.sum(-1) + 2 * u0 * u1 * (w2 * x).sum(-1)
            + u1 * u1 * (w2 * x * x).sum(-1))
    proportional = x0 * x0 * (w2 * x * x).sum(-1) / sxx ** 2
    var = np.where(free_fixed, free, proportional)
    return float(np.sqrt(var)) if np.ndim(var) == 0 else np.sqrt(var)


def noise_z(n_nodes: int) -> float:
    """How many standard errors (of one node's prediction) a predicted gain must beat.

    With ``k`` nodes truly balanced and predictions ``1 + ε_j``, ``ε_j ~ N(0, σ²)``
    independent, the re-plan evens the predictions out, so its predicted drop of max/avg is
    ``D = max_j ε_j − ε̄``. Each ``ε_j − ε̄ ~ N(0, σ² (1 − 1/k))``; Bonferroni over the ``k``
    gives ``P(D > z σ) ≤ NOISE_ALPHA`` for ``z = √(1 − 1/k) Φ⁻¹(1 − NOISE_ALPHA / k)``
    (exact for k = 2, where ``D = |ε₁ − ε₂| / 2``): k = 2: 2.19, 4: 2.85, 18: 3.59."""
    k = max(int(n_nodes), 2)
    return float(np.sqrt(1.0 - 1.0 / k) * norm.ppf(1.0 - NOISE_ALPHA / k))


class Planner:
    """Per frame: :meth:`next` gives the assignment, :meth:`observe` takes the frame's
    NodeStats (in node order). ``block`` and ``interleaved`` never change; ``dynamic`` starts as
    ``block`` and re-plans from the per-view costs and each node's fitted ``a_j + s_j C``.

    pixels : pixels per view (the cost floor). time : one of :data:`TIME_SOURCES`.
    smoothing : EMA weight of the newest frame in each view's share of the cost, in (0, 1] (the
    total is the newest frame's). speed_smoothing :
    weight of the newest frame in a node's fit, in (0, 1] (older frames ``(1 − w)^age``).
    window : frames of each node's fit. model : ``affine`` (``a_j + s_j C``) or
    ``proportional`` (``a_j = 0``, the model before the fixed part was fitted). gain : the least
    hysteresis, a predicted drop of max/avg (:attr:`hysteresis`). payback : frames within which a
    move must save its measured price (``None``: moves are free)."""

    def __init__(self, strategy: str, n_views: int, n_nodes: int, *, pixels: int = 0,
                 time: str = "busy", smoothing: float = 0.5, speed_smoothing: float = 0.15,
                 gain: float = 0.05, payback: float | None = 24, window: int = 24,
                 model: str = "affine"):
        if time not in TIME_SOURCES:
            raise LfsimError(f"time {time!r} is not one of {', '.join(TIME_SOURCES)}")
        if model not in MODELS:
            raise LfsimError(f"model {model!r} is not one of {', '.join(MODELS)}")
        for name, w in (("smoothing", smoothing), ("speed_smoothing", speed_smoothing)):
            if not 0 < w <= 1:
                raise LfsimError(f"{name} {w:g} must be in (0, 1]")
        if int(window) < 1:
            raise LfsimError(f"window {window} must be at least 1 frame")
        self.strategy, self.n_views, self.n_nodes = strategy, int(n_views), int(n_nodes)
        self.pixels, self.time, self.gain, self.payback = int(pixels), time, gain, payback
        self.smoothing, self.speed_smoothing = smoothing, speed_smoothing
        self.window, self.model = int(window), model
        self.shares = None                          # EMA of each view's share of the cost
        self.costs = None                           # shares × the last frame's total, (n_views,)
        self.speeds = self.offsets = None           # fitted s_j, a_j, (n_nodes,) each
        self.history = [[] for _ in range(self.n_nodes)]   # per node: (C, t) of clean frames
        self.noise2 = NOISE_PRIOR ** 2              # pooled relative residual variance
        self.se = np.inf                            # largest prediction_se over the nodes
        self.seen = 0                               # frames observed
        self.price = 0.0                            # price of a move (time units; see observe)
        self.price_measured = False
        self.assignment = assign.plan(strategy, self.n_views, self.n_nodes)
        self.changed = [False] * self.n_nodes       # which nodes' views changed in `next`
        self.moved = 0                              # views that changed node in `next`

    def __repr__(self) -> str:
        return (f"Planner({self.strategy!r}, {self.n_views}, {self.n_nodes}, pixels={self.pixels},"
                f" time={self.time!r}, smoothing={self.smoothing}, speed_smoothing="
                f"{self.speed_smoothing}, gain={self.gain}, payback={self.payback}, window="
                f"{self.window}, model={self.model!r})")

    def node_model(self) -> tuple[np.ndarray, np.ndarray]:
        """``(speeds, offsets)``, shape ``(n_nodes,)`` each: the fitted ``s_j`` and ``a_j``, or
        all 1 and 0 (nodes alike, time ∝ cost) before any node time is measured."""
        if self.speeds is None:
            return np.ones(self.n_nodes), np.zeros(self.n_nodes)
        return self.speeds, self.offsets

    @property
    def hysteresis(self) -> float:
        """The smallest predicted drop of max/avg that moves views: ``gain`` or the noise's,
        ``z σ se`` (module docstring; ``se``: the largest :func:`prediction_se`)."""
        if self.speeds is None or self.time == "work":
            return self.gain
        return max(self.gain, noise_z(self.n_nodes) * float(np.sqrt(self.noise2)) * self.se)

    def next(self) -> assign.Assignment:
        """This frame's assignment (re-planned from what :meth:`observe` saw so far)."""
        before = self.assignment
        if self.strategy == "dynamic" and self.costs is not None:
            speeds, offsets = self.node_model()
            proposal = assign.rebalance(before, self.costs, speeds, gain=self.hysteresis,
                                        offsets=offsets)
            saving = (assign.node_loads(before, self.costs, speeds, offsets).max()
                      - assign.node_loads(proposal, self.costs, speeds, offsets).max())
            if self.payback is None or saving * self.payback >= self.price:
                self.assignment = proposal
        self.changed = [set(b) != set(a) for b, a in zip(before, self.assignment)]
        self.moved = assign.moved(before, self.assignment)
        return self.assignment

    def observe(self, stats) -> None:
        """Fold one frame's NodeStats (node ``j`` rendered ``assignment[j]``) into the per-view
        costs and each node's fit and, after a move, measure its price: the frame's time beyond
        what the model predicted."""
        c = view_costs(stats, self.n_views, self.pixels)
        w, t = node_times(stats, c, self.time)
        if any(self.changed) and self.speeds is not None:
            predicted = self.offsets + self.speeds * w
            self.price = max(float(t.max() - predicted.max()), 0.0)
            self.price_measured = True
        elif not self.price_measured:
            self.price = float(t.max())             # the prior: a move costs about a frame
        a, total = self.smoothing, max(float(c.sum()), 1e-12)
        self.shares = c / total if self.shares is None else a * c / total + (1 - a) * self.shares
        self.costs = self.shares * total
        if self.seen >= 1 and self.time != "work":
            # frame 0 compiled kernels and built the cut; a node whose views changed paid the
            # move's price: neither is the node's steady time
            for j in np.flatnonzero(~np.asarray(self.changed)):
                self.history[j] = (self.history[j] + [(w[j], t[j])])[-self.window:]
            self._fit()
        self.seen += 1

    def _fit(self) -> None:
        """Refit every node with frames (:func:`fit_affine`, all nodes at once: rows padded with
        zero weights at the front), pool the noise; a node with none yet takes the pooled
        proportional speed of those that have some."""
        have = np.array([bool(h) for h in self.history])
        if not have.any():
            return
        fixed_max = FIXED_MAX if self.model == "affine" else 0.0
        n = max(len(h) for h in self.history)
        shape = (self.n_nodes, n)
        C, T, w = np.ones(shape), np.ones(shape), np.zeros(shape)
        for j, h in enumerate(self.history):
            if h:
                C[j, n - len(h):], T[j, n - len(h):] = np.array(h).T
                w[j, n - len(h):] = (1 - self.speed_smoothing) ** np.arange(len(h))[::-1]
        C, T, w = C[have], T[have], w[have]
        a, s = fit_affine(C, T, w, ridge=self.noise2, fixed_max=fixed_max,
                          huber=HUBER * float(np.sqrt(self.noise2)))
        free = (a > 0) & (a < fixed_max * np.where(w > 0, T, np.inf).min(-1) * (1 - 1e-9))
        self.se = float(prediction_se(C, w, ridge=self.noise2, free_fixed=free).max())
        self.speeds = np.full(self.n_nodes, (T * (w > 0)).sum() / max((C * (w > 0)).sum(), 1.0))
        self.offsets = np.zeros(self.n_nodes)
        self.speeds[have], self.offsets[have] = s, a
        # the residuals' mean square with each clipped at 3 σ of their median (MAD × 1.4826 is σ
        # for normal noise): an outlier frame counts as a 3 σ one, not as its square; corrected
        # for the parameters fitted, with the prior's pseudo-residuals
        r = (T / (a[:, None] + s[:, None] * C) - 1.0)[w > 0]
        dof = float(np.maximum((w > 0).sum(-1) - (2 if self.model == "affine" else 1), 0).sum())
        bound = 3 * 1.4826 * float(np.median(np.abs(r)))
        r = np.clip(r, -bound, bound)
        r2 = float(r @ r) / max(dof, 1.0)
        self.noise2 = (NOISE_PRIOR_DOF * NOISE_PRIOR ** 2 + dof * r2) / (NOISE_PRIOR_DOF + dof)
