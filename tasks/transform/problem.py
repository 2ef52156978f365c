"""The transformation problem of paper D §4–5, written once for numpy and for CasADi.

A :class:`Problem` holds the data (the start trace with the user segments pasted in, which
samples are free, the mode every sample must keep, the targets) and builds the cost and the
constraints from a full speed vector ``V`` with an *ops* table: :data:`NP` evaluates them
on numpy arrays (used by the checks and the scipy baseline), :data:`CA` builds CasADi
expressions on SX or MX symbols (the IPOPT solver uses MX: vectorised nodes, so building the
exact Hessian takes ~0.1 s instead of ~2 s with scalar SX nodes). The mode and acceleration-limit expressions are the
foundation's :func:`tasks.vehicle.v_coast` and :func:`tasks.vehicle.a_max_mps2` called with
that ops table, so the solver sees exactly the definitions the measures use.

Constraint forms (all scaled to be O(1), every one with a banded Hessian)::

    traction  i:  margin − (v_i − v_coast(v_{i−1}))          ≤ 0   [m/s]
    braking   i:  (v_i − v_coast(v_{i−1})) + margin          ≤ 0   [m/s]
    coasting  i:  v_i − v_coast(v_{i−1})                     = 0   [m/s]
    a_max     i:  v_{i+1} − v_i − a_max(v_i) Δt              ≤ 0   [m/s]
    d_max     i:  v_i − v_{i+1} − d_max Δt                   ≤ 0   [m/s]   (optional)
    P_max     i:  P_i / P′_max − 1                           ≤ 0          (optional)
    h1: (Σ_T v³ Δt − α′ Σ v Δt) / (α′ x0)                    = 0
    h2: (Σ_T v Δt − β′ Σ v Δt) / (β′ x0)                     = 0
    h3: (Σ_T (v_i² − v_{i−1}²)/2 − γ′ Σ v Δt) / (γ′ x0)       = 0
    P_avg: Σ P_i Δt / (n Δt P′_avg) − 1                       = 0          (optional)
    E_recup: −Σ_B P_i Δt / E′_recup − 1                       = 0          (optional)
    δ:  (Σ_T g sin θ_i v_i Δt − δ′ Σ v Δt) / (|δ′| x0)          = 0          (optional, on a grade)

On a grade the coasting speed is the one on the slope, F_grade = m g sin θ joins the power's
road load, and δ (the grade component, F̄_grade = m δ, :mod:`tasks.measures`) may be a target.
A grade by time (``grade``: p_i under every sample) is data. A grade by distance (``road``: the
profile p(x) over the travelled distance, linear between its points) depends on the solution:
the NLP gets the travelled distance X_i as extra variables, linked by the banded equalities
X_i − X_{i−1} − v_i Δt = 0, and p_i = p(X_i) through the road's smooth p(x)
(:func:`tasks.grade.road_function`, the same function :func:`tasks.grade.grade_at_distance` uses
to re-measure) — so the Hessian stays banded and the check sees what the solver saw.

x0 is the start trace's distance [m], a constant: the ratios α = Σ_T v³Δt / x_tot are
multiplied out (METHOD §7), so no constraint couples all samples non-linearly. Because
h1 = (α(v)/α′ − 1)·x_tot/x0, the constraint residual is the relative deviation of the
re-measured value up to the factor x_tot/x0 ≈ 1.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np
import numpy.typing as npt

from equicycle.errors import InputError
from equicycle.units import KMH_PER_MPS
from tasks.cycles import Cycle
from tasks.grade import distance_m, grade_at_distance, grade_force_n, is_symbolic, sin_theta
from tasks.vehicle import (
    BRAKING,
    COASTING,
    IDLE,
    IDLE_SPEED_MPS,
    TRACTION,
    Vehicle,
    a_max_mps2,
    modes,
    power_w,
    resistance_n,
    tractive_power_w,
    v_coast,
)

FloatArray = npt.NDArray[np.float64]

#: keys of the equality targets, in the order of the constraint vector
EQ_KEYS = ("alpha", "beta", "gamma", "p_avg_w", "e_recup_j", "delta")
#: keys of the bound targets (achieved ≤ target)
UB_KEYS = ("p_max_w",)
TARGET_KEYS = EQ_KEYS + UB_KEYS
#: objective functions of the NLP (see :class:`TransformOptions` and :data:`OBJECTIVES`)
COSTS = ("smooth", "near", "change", "paper-d", "paper-d-budget")
#: older names of two objectives (``jerk`` is paper D's ‖v̈‖², ``jerk-change`` the pre-issue-33 default)
COST_ALIASES = {"jerk": "paper-d", "jerk-change": "change"}
#: what each objective minimises and what it trades (the CLI's --objective help and the docs)
OBJECTIVES = {
    "smooth": "‖Δ²v‖² + λ Σ w_i (v − v₀)² (λ = 3·10⁻² s⁻⁴, w = 10 on braking samples, 1 elsewhere), no free "
              "sample above the input's peak unless the targets cannot be met so (said in the result); "
              "optionally braking samples held within ±braking_tol: smoother than the input, near it, the "
              "change in the traction speeds",
    "near": "Σ w_i (v − v₀)², the same weights and guards as smooth: the nearest equivalent trace; keeps the input's shape "
            "but adds kinks where the change starts and stops (rougher than the input)",
    "change": "‖Δ²(v − v₀)‖² + 10⁻³ Σ(v − v₀)² (the default before issue 33): a smooth change, no bounds; "
              "may raise traction speeds above the input's peak",
    "paper-d": "paper D's f(v) = ‖v̈‖² solved to optimality: its optimum is a crawl (low speeds, a few peaks), "
               "not the paper's near-copy",
    "paper-d-budget": "paper D's ‖v̈‖² solved as the paper did: quasi-Newton (L-BFGS) from the input, stopped "
                      "after fmincon's 30,000 function evaluations ÷ (n_free + 1) finite-difference gradients; "
                      "a local, unconverged iterate (residuals ~10⁻³ %), for reproducing the paper only",
}
#: λ of the Σ(v − v₀)² term per objective when ``deviation_weight`` is not given [1/s⁴]
DEFAULT_DEVIATION_WEIGHT = {"smooth": 3e-2, "near": 1.0, "change": 1e-3, "paper-d": 0.0, "paper-d-budget": 0.0}
#: objectives that hold the braking samples and the peak (see :func:`guard_bounds`)
GUARDED = ("smooth", "near")
#: fmincon's evaluation budget in paper D §6 ("The maximum functions evaluations was set to 30000")
PAPER_D_EVALUATIONS = 30000
#: symbols used in messages
SYMBOL = {"alpha": "α′", "beta": "β′", "gamma": "γ′", "p_avg_w": "P′_avg", "e_recup_j": "E′_recup",
          "p_max_w": "P′_max", "delta": "δ′"}
#: δ′ is scaled by max(|δ′|, this) in its constraint (δ′ may be 0 or negative) [m/s²]
DELTA_SCALE_MPS2 = 1e-3


class _NumpyOps:
    tan = staticmethod(np.tan)
    atan = staticmethod(np.arctan)
    fmax = staticmethod(np.maximum)
    fmin = staticmethod(np.minimum)
    fabs = staticmethod(np.abs)
    if_else = staticmethod(np.where)

    @staticmethod
    def cat(parts: Sequence[Any]) -> FloatArray:
        return np.concatenate([np.atleast_1d(np.asarray(p, dtype=float)) for p in parts]) if parts else np.zeros(0)

    @staticmethod
    def sum(x: Any) -> Any:
        return np.sum(x)

    @staticmethod
    def take(x: Any, idx: npt.NDArray[np.int64]) -> Any:
        return x[idx]


class _CasadiOps:
    DM = staticmethod(ca.DM)
    tan = staticmethod(ca.tan)
    atan = staticmethod(ca.atan)
    fmax = staticmethod(ca.fmax)
    fmin = staticmethod(ca.fmin)
    fabs = staticmethod(ca.fabs)
    if_else = staticmethod(ca.if_else)

    @staticmethod
    def cat(parts: Sequence[Any]) -> Any:
        return ca.vertcat(*parts) if parts else ca.DM(0, 1)

    @staticmethod
    def sum(x: Any) -> Any:
        return ca.sum1(x)

    @staticmethod
    def take(x: Any, idx: npt.NDArray[np.int64]) -> Any:
        return x[[int(i) for i in idx]] if len(idx) else ca.DM(0, 1)


NP = _NumpyOps()
CA = _CasadiOps()


@dataclass(frozen=True)
class TransformOptions:
    """Settings of the transformation.

    Parameters
    ----------
    margin_mps : distance kept from the mode boundaries v_coast(v_{i−1}) and from the idle
        speed, so that re-measuring shows exactly the kept modes (the measures' own
        tolerance is 1e-6 m/s). [m/s]
    v_max_mps : upper speed bound of the free samples. [m/s]
    decel_max_mps2 : optional deceleration limit d_max (v_i − v_{i+1} ≤ d_max Δt). [m/s²]
    tol : accepted |relative deviation| of every equality target after re-measuring. [-]
    max_iter : IPOPT (or three-step) iteration limit.
    max_cpu_s : IPOPT wall-clock limit. [s]
    print_level : IPOPT print level (0 = silent).
    three_step_iter : iteration limit of the three-step method.
    cost : the objective, one of :data:`COSTS` (described in :data:`OBJECTIVES`; ``jerk`` and
        ``jerk-change`` are accepted as the older names of ``paper-d`` and ``change``). The
        default ``smooth`` is paper D's jerk ‖Δ²v‖² made well posed by λ Σ(v − v₀)²: plain jerk
        alone is minimised by flattening the whole cycle (from NEDC, IPOPT converges to a 2.45-km
        crawl), and the paper's smooth near-copies are an early-stopped local iterate of it (the
        ``paper-d-budget`` objective shows this); a ridge term toward the start is the well-posed
        counterpart of stopping early from it.
    deviation_weight : λ of the Σ(v − v_start)² term [1/s⁴]; ``None`` takes the objective's
        default (:data:`DEFAULT_DEVIATION_WEIGHT`).
    braking_tol_mps : ``smooth``/``near``: every braking sample stays within this of the input, and no
        step decelerates harder than the input's hardest (a traction run that must end at a held braking
        speed may not spike and brake), unless the targets cannot be met so (then both are dropped and
        the result says why); ``None`` never holds them. [m/s]
    peak_cap : ``smooth``/``near``: no free sample above the input's peak (its inserts included), unless
        the targets cannot be met so (then it is dropped and the result says why).
    braking_weight : ``smooth``/``near``: weight of a braking sample's (v − v₀)² against a traction
        sample's (default 10): the change goes into the traction speeds, as paper C's method puts it, and
        the braking samples move only as far as the targets need. (A hard band, ``braking_tol_mps``, is
        an option, not the default: holding the braking speeds forces every traction run to end at them,
        and on the demo's urban candidates that made traces up to 4.5 × rougher, with 73 km/h changes.)
    """

    margin_mps: float = 1e-4
    v_max_mps: float = 180.0 / KMH_PER_MPS
    decel_max_mps2: float | None = None
    tol: float = 1e-6
    max_iter: int = 1000
    max_cpu_s: float = 60.0
    print_level: int = 0
    three_step_iter: int = 200
    cost: str = "smooth"
    deviation_weight: float | None = None
    braking_tol_mps: float | None = None
    peak_cap: bool = True
    braking_weight: float = 10.0

    def __post_init__(self) -> None:
        """Every number finite and in range, named in the message (a NaN must not reach IPOPT)."""
        checks = (("margin_mps", self.margin_mps, 0.0, False), ("v_max_mps", self.v_max_mps, 0.0, True),
                  ("decel_max_mps2", self.decel_max_mps2, 0.0, True), ("tol", self.tol, 0.0, True),
                  ("max_iter", self.max_iter, 1.0, False), ("max_cpu_s", self.max_cpu_s, 0.0, True),
                  ("three_step_iter", self.three_step_iter, 1.0, False),
                  ("deviation_weight", self.deviation_weight, 0.0, False),
                  ("braking_tol_mps", self.braking_tol_mps, 0.0, False),
                  ("braking_weight", self.braking_weight, 0.0, True))
        for name, val, lo, strict in checks:
            if val is None and name in ("decel_max_mps2", "deviation_weight", "braking_tol_mps"):
                continue
            try:
                f = float(val)
            except (TypeError, ValueError):
                raise InputError(f"transformation option {name}={val!r} is not a number", option=name) from None
            if not np.isfinite(f) or f < lo or (strict and f == lo):
                raise InputError(f"transformation option {name}={val!r} must be a finite number "
                                 f"{'>' if strict else '≥'} {lo:g}", option=name)
        if self.cost in COST_ALIASES:
            object.__setattr__(self, "cost", COST_ALIASES[self.cost])
        if self.cost not in COSTS:
            raise InputError(f"unknown cost (objective) {self.cost!r}; use one of {list(COSTS)}", option="cost")

    @property
    def lam(self) -> float:
        """λ of the Σ(v − v₀)² term in use. [1/s⁴]"""
        return DEFAULT_DEVIATION_WEIGHT[self.cost] if self.deviation_weight is None else float(self.deviation_weight)


def resistance_sym(veh: Vehicle, v: Any, ops: Any) -> Any:
    """F_air + F_roll [N] of a *moving* sample (v > IDLE_SPEED_MPS), for numpy or CasADi.

    The same formula as :func:`tasks.vehicle.resistance_n` on moving samples (a test pins
    them together): the dyno polynomial Σ F_k v^k when given, else
    ½ ρ c_d A (v + v0)|v + v0| + m g c_r.
    """
    if veh.road_load_n is not None:
        f = 0.0
        for i, c in enumerate(veh.road_load_n):
            f = f + c * v**i
        return f
    w = v + veh.headwind_mps
    return veh.k_air * w * ops.fabs(w) + veh.f_roll_n


@dataclass
class Problem:
    """Data of one transformation instance; see the module docstring for the constraints.

    Parameters
    ----------
    veh : vehicle parameters Ω.
    dt : sample time Δt. [s]
    v_start : the start trace, user segments pasted in. [m/s]
    free : True where the speed is a variable (not idle, not in a user segment).
    want : the mode every sample must have in the result (tasks.vehicle codes).
    targets : target values (keys of :data:`TARGET_KEYS`), SI units.
    options : settings.
    segments : (first sample, last sample) of every user segment, for reports.
    grade : grade p = tan θ under every sample (by time; for a road, the start trace's), or ``None``. [-]
    road : (distance [m], grade [-]) of a road profile by distance, or ``None`` (the grade is by time).
    """

    veh: Vehicle
    dt: float
    v_start: FloatArray
    free: npt.NDArray[np.bool_]
    want: npt.NDArray[np.int8]
    targets: dict[str, float]
    options: TransformOptions = field(default_factory=TransformOptions)
    segments: list[tuple[int, int]] = field(default_factory=list)
    grade: FloatArray | None = None
    road: tuple[FloatArray, FloatArray] | None = None
    #: bounds of the free samples (default: 1e-2 + margin … v_max), set by the guarded solve [m/s]
    bounds: tuple[FloatArray, FloatArray] | None = None

    def __post_init__(self) -> None:
        n = self.v_start.size
        self.n = n
        self.free_idx = np.flatnonzero(self.free)
        self.fixed_idx = np.flatnonzero(~self.free)
        self.x0 = float(self.v_start.sum() * self.dt)
        prev_idx = np.concatenate([[0], np.arange(n - 1)])
        touches = self.free | self.free[prev_idx]  # sample i's mode depends on v_i and v_{i−1}
        self.prev_idx = prev_idx
        self.trac_rows = np.flatnonzero(touches & (self.want == TRACTION))
        self.brake_rows = np.flatnonzero(touches & (self.want == BRAKING))
        self.coast_rows = np.flatnonzero(touches & (self.want == COASTING))
        pair = self.free[:-1] | self.free[1:]
        self.amax_rows = np.flatnonzero(pair)  # constraint between i and i+1
        self.power_rows = np.flatnonzero(touches)
        self.eq_keys = [k for k in EQ_KEYS if k in self.targets]

    # -- assembling the full vector ----------------------------------------------------
    def full(self, x: Any, ops: Any) -> Any:
        """The full speed vector from the free variables ``x``."""
        if ops is NP:
            v = self.v_start.copy()
            v[self.free_idx] = np.asarray(x, dtype=float)
            return v
        kind = ca.MX if isinstance(x, ca.MX) else ca.SX
        v = kind(ca.DM(self.v_start))
        v[[int(i) for i in self.free_idx]] = x
        return v

    def x_start(self) -> FloatArray:
        return self.v_start[self.free_idx].copy()

    def grade_of(self, v: FloatArray) -> FloatArray | None:
        """The grade under every sample of the numeric trace ``v``: by time as given, by distance
        the road's at ``v``'s own travelled distance."""
        if self.road is None:
            return self.grade
        return grade_at_distance(*self.road, distance_m(v, self.dt))

    def _g(self, v: Any, ops: Any, grade: Any) -> Any:
        """The grade to build with: the one passed (a symbolic road grade from the NLP), else by trace."""
        if grade is not None:
            return grade
        return self.grade_of(v) if ops is NP else self.grade

    # -- pieces --------------------------------------------------------------------------
    def _prev(self, v: Any, ops: Any) -> Any:
        return ops.cat([v[0], v[0:self.n - 1]])

    def power(self, v: Any, ops: Any, grade: Any = None) -> Any:
        """P_i = (F_air + F_roll)(v̄_i) v̄_i + m (v_i² − v_{i−1}²)/(2Δt), v̄_i = (v_i + v_{i−1})/2, as
        tasks.vehicle.power_w (midpoint speed, backward acceleration: paper D §6.3's NEDC numbers).

        numpy: the foundation's :func:`tasks.vehicle.power_w` itself. CasADi: the
        foundation's :func:`tasks.vehicle.tractive_power_w` (the same formula) with the road
        load at v̄ from :func:`resistance_sym` where v_i or v_{i−1} is free (v̄ > 0 there: free
        samples always move) and the constant foundation value where both are fixed.
        """
        g = self._g(v, ops, grade)
        if ops is NP:
            return power_w(self.veh, v, self.dt, grade=0.0 if g is None else g)
        vp = self._prev(v, ops)
        touch = self.free | self.free[self.prev_idx]
        m = ca.DM(touch.astype(float))
        vs = self.v_start
        res_fixed = ca.DM(resistance_n(self.veh, 0.5 * (vs + vs[self.prev_idx])) * (~touch))
        f_res = m * resistance_sym(self.veh, 0.5 * (v + vp), ops) + res_fixed
        if g is not None:  # on every sample (idle ones have v = 0, so no power)
            climb = grade_force_n(self.veh.mass_kg, self.veh.g_mps2, g)
            f_res = f_res + (climb if is_symbolic(climb) else ca.DM(climb))
        return tractive_power_w(self.veh, v, vp, f_res, self.dt)

    def cost(self, v: Any, ops: Any) -> Any:
        """Σ (w_{i+1} − 2 w_i + w_{i−1})² with w = v (``smooth``, ``paper-d``), w = v − v_start
        (``change``) or no such term (``near``), plus λ · Σ (v − v_start)². [(m/s)²]"""
        o = self.options
        f = 0.0
        if o.cost != "near":
            w = v - self.v_start if o.cost == "change" else v
            d2 = w[2:self.n] - 2 * w[1:self.n - 1] + w[0:self.n - 2]
            f = ops.sum(d2 * d2)
        if o.lam:
            d = v - self.v_start
            w = self.deviation_weights()
            f = f + o.lam * ops.sum((d * d) if w is None else (CA.DM(w) if ops is CA else w) * d * d)
        return f

    def deviation_weights(self) -> FloatArray | None:
        """Per-sample weights of Σ(v − v₀)²: ``braking_weight`` on the braking samples, 1 elsewhere (None: all 1)."""
        bw = self.options.braking_weight
        if bw == 1.0 or self.options.cost not in GUARDED:
            return None
        return np.where(self.want == BRAKING, bw, 1.0)

    def guard_bounds(self, braking: bool, peak: bool) -> tuple[FloatArray, FloatArray]:
        """Lower and upper bounds of the free samples with the guards asked for: the braking samples
        within ±braking_tol of the start trace, every free sample at most the start trace's peak. [m/s]"""
        o = self.options
        lo = np.full(self.free_idx.size, 1e-2 + o.margin_mps)
        hi = np.full(self.free_idx.size, o.v_max_mps)
        v0 = self.v_start[self.free_idx]
        if peak:
            hi = np.minimum(hi, max(float(self.v_start.max()), lo[0] + o.margin_mps))
        if braking and o.braking_tol_mps is not None:
            brk = self.want[self.free_idx] == BRAKING
            lo[brk] = np.maximum(lo[brk], v0[brk] - o.braking_tol_mps)
            hi[brk] = np.minimum(hi[brk], v0[brk] + o.braking_tol_mps)
        return lo, np.maximum(hi, lo)

    def inequalities(self, v: Any, ops: Any, grade: Any = None) -> tuple[Any, list[tuple[str, npt.NDArray[np.int64]]]]:
        """All inequality constraints g(v) ≤ 0 and the (name, sample index) of each block."""
        o = self.options
        g_road = self._g(v, ops, grade)
        vp = self._prev(v, ops)
        vc = v_coast(self.veh, vp, self.dt, ops=ops, grade=g_road)
        d = v - vc
        blocks: list[tuple[str, npt.NDArray[np.int64]]] = []
        parts = []
        if self.trac_rows.size:
            parts.append(o.margin_mps - ops.take(d, self.trac_rows))
            blocks.append(("traction", self.trac_rows))
        if self.brake_rows.size:
            parts.append(ops.take(d, self.brake_rows) + o.margin_mps)
            blocks.append(("braking", self.brake_rows))
        if self.amax_rows.size:
            nxt = v[1:self.n]
            cur = v[0:self.n - 1]
            g = nxt - cur - a_max_mps2(cur, ops=ops) * self.dt
            parts.append(ops.take(g, self.amax_rows))
            blocks.append(("a_max", self.amax_rows))
            if o.decel_max_mps2 is not None:
                g = cur - nxt - o.decel_max_mps2 * self.dt
                parts.append(ops.take(g, self.amax_rows))
                blocks.append(("d_max", self.amax_rows))
        if "p_max_w" in self.targets and self.power_rows.size:
            p = self.power(v, ops, g_road)
            parts.append(ops.take(p, self.power_rows) / self.targets["p_max_w"] - 1.0)
            blocks.append(("p_max_w", self.power_rows))
        return ops.cat(parts), blocks

    def equalities(self, v: Any, ops: Any, grade: Any = None) -> Any:
        """Equality constraints h(v) = 0: coasting samples, then the targets in EQ_KEYS order."""
        t = self.targets
        dt = self.dt
        g_road = self._g(v, ops, grade)
        parts = []
        if self.coast_rows.size:
            vp = self._prev(v, ops)
            d = v - v_coast(self.veh, vp, dt, ops=ops, grade=g_road)
            parts.append(ops.take(d, self.coast_rows))
        trac = np.flatnonzero(self.want == TRACTION)
        x_tot = ops.sum(v) * dt
        vt = ops.take(v, trac)
        if "alpha" in t:
            parts.append((ops.sum(vt**3) * dt - t["alpha"] * x_tot) / (t["alpha"] * self.x0))
        if "beta" in t:
            parts.append((ops.sum(vt) * dt - t["beta"] * x_tot) / (t["beta"] * self.x0))
        if "gamma" in t:
            vpt = ops.take(self._prev(v, ops), trac)
            parts.append((ops.sum(0.5 * (vt**2 - vpt**2)) - t["gamma"] * x_tot) / (t["gamma"] * self.x0))
        if "p_avg_w" in t or "e_recup_j" in t:
            p = self.power(v, ops, g_road)
            if "p_avg_w" in t:
                parts.append(ops.sum(p) * dt / (self.n * dt * t["p_avg_w"]) - 1.0)
            if "e_recup_j" in t:
                brk = np.flatnonzero(self.want == BRAKING)
                parts.append(-ops.sum(ops.take(p, brk)) * dt / t["e_recup_j"] - 1.0)
        if "delta" in t:
            gs = self.veh.g_mps2 * sin_theta(g_road if g_road is not None else np.zeros(self.n))
            w = ops.take(gs, trac) if is_symbolic(gs) else (ca.DM(gs[trac]) if ops is CA else gs[trac])
            scale = max(abs(t["delta"]), DELTA_SCALE_MPS2) * self.x0
            parts.append((ops.sum(w * vt) * dt - t["delta"] * x_tot) / scale)
        return ops.cat(parts)

    @property
    def n_coast_eq(self) -> int:
        return int(self.coast_rows.size)


# ---------------------------------------------------------------------------------------
# building a problem from a cycle
# ---------------------------------------------------------------------------------------
def paste_inserts(cycle: Cycle, inserts: Sequence[tuple[Any, float]]) -> tuple[FloatArray, npt.NDArray[np.bool_],
                                                                               list[tuple[int, int]]]:
    """The cycle's speeds with every user segment pasted in; mask of segment samples.

    ``inserts`` are (segment speeds [m/s], start time [s]); a segment replaces the samples
    from its start time on (the duration does not change) and is fixed in the solve.
    """
    v = cycle.speed_mps.astype(float).copy()
    n = v.size
    in_seg = np.zeros(n, dtype=bool)
    spans: list[tuple[int, int]] = []
    for j, (seg, t_s) in enumerate(inserts):
        seg = np.asarray(seg, dtype=float).reshape(-1)
        where = f"insert {j + 1} at t={t_s} s"
        if seg.size == 0 or not np.all(np.isfinite(seg)) or np.any(seg < 0):
            raise InputError(f"{where}: the segment must be a non-empty array of finite speeds ≥ 0 [m/s]",
                             where=where)
        k = (float(t_s) - cycle.t0_s) / cycle.dt_s
        k0 = int(round(k))
        if abs(k - k0) > 1e-6:
            raise InputError(f"{where}: t={t_s} s is not on the cycle's time grid "
                             f"(t0={cycle.t0_s} s, Δt={cycle.dt_s} s); give a sample time", where=where)
        k1 = k0 + seg.size - 1
        if k0 < 0 or k1 >= n:
            raise InputError(f"{where}: the segment covers samples {k0}…{k1} but the cycle has samples 0…{n - 1} "
                             f"(t={cycle.t0_s}…{cycle.t_s[-1]} s); move it or shorten it", where=where)
        if in_seg[k0:k1 + 1].any():
            raise InputError(f"{where}: the segment overlaps another inserted segment", where=where)
        v[k0:k1 + 1] = seg
        in_seg[k0:k1 + 1] = True
        spans.append((k0, k1))
    return v, in_seg, spans


def build_problem(cycle: Cycle, targets: dict[str, float], veh: Vehicle,
                  inserts: Sequence[tuple[Any, float]] = (), options: TransformOptions | None = None,
                  grade: Any = None, road: tuple[Any, Any] | None = None) -> Problem:
    """Set up a :class:`Problem`: free samples, wanted modes, targets checked for keys/values.

    ``grade``: the grade under every sample (by time) that the constraints use; default the
    cycle's own ``grade_frac`` (``None`` for a flat cycle). The modes to keep are always the
    cycle's own on its own grade (a grade by distance is re-mapped onto a changed trace, and the
    kept modes must not move with it). ``road``: a road profile (distance [m], grade) by
    distance; default the cycle's own when its ``grade_by`` is ``distance``. A δ target needs a
    grade."""
    options = options or TransformOptions()
    if not options.v_max_mps > IDLE_SPEED_MPS + options.margin_mps:
        raise InputError(f"v_max={options.v_max_mps!r} m/s must be above the idle speed")
    unknown = sorted(set(targets) - set(TARGET_KEYS))
    if unknown:
        raise InputError(f"unknown target(s) {unknown}; known: {list(TARGET_KEYS)}", targets=unknown)
    if not targets:
        raise InputError("no targets given: give at least one of " + ", ".join(TARGET_KEYS))
    clean: dict[str, float] = {}
    for k, val in targets.items():
        try:
            f = float(val)
        except (TypeError, ValueError):
            raise InputError(f"target {k}={val!r} is not a number") from None
        if not np.isfinite(f):
            raise InputError(f"target {k}={val!r} must be finite", target=k)
        clean[k] = f
    if len(cycle) < 3:
        raise InputError(f"cycle {cycle.name} has {len(cycle)} samples: too short to transform (it needs "
                         "traction samples between standstills)", cycle=cycle.name, samples=len(cycle))
    if not np.any(cycle.speed_mps > IDLE_SPEED_MPS):
        raise InputError(f"cycle {cycle.name} never moves: nothing to transform", cycle=cycle.name)
    g = cycle.grade_frac if grade is None else np.asarray(grade, dtype=float)
    if g is not None and g.shape != cycle.speed_mps.shape:
        raise InputError(f"cycle {cycle.name}: {g.size} grades for {len(cycle)} samples", cycle=cycle.name)
    if "delta" in clean and g is None:
        raise InputError(f"a δ′ (grade component) target needs a grade, and cycle {cycle.name} is flat; give it a "
                         "grade_frac column or a road profile", target="delta")
    # the modes to keep are the cycle's own, on its own grade
    orig_modes = modes(veh, cycle.speed_mps, cycle.dt_s, grade=cycle.grade_frac)
    v, in_seg, spans = paste_inserts(cycle, inserts)
    want = orig_modes.copy()
    if spans:
        pasted_modes = modes(veh, v, cycle.dt_s, grade=g)
        want[in_seg] = pasted_modes[in_seg]
    idle = orig_modes == IDLE
    free = ~idle & ~in_seg
    # a non-idle sample starts at least at the idle margin (the solver's bound)
    lo = IDLE_SPEED_MPS + options.margin_mps
    v = np.where(free, np.clip(v, lo, options.v_max_mps), v)
    if road is None and cycle.grade_frac is not None and cycle.grade_by == "distance" and grade is None:
        road = cycle.road_profile()
    if road is not None and spans:
        raise InputError(f"cycle {cycle.name}: inserted segments on a grade by distance are not supported (their "
                         "modes would move with the road); give the grade by time, or no inserts",
                         cycle=cycle.name)
    if road is not None:
        road = (np.asarray(road[0], dtype=float), np.asarray(road[1], dtype=float))
        g = grade_at_distance(*road, distance_m(v, cycle.dt_s))
    return Problem(veh, float(cycle.dt_s), v, free, want, clean, options, spans, grade=g, road=road)


def want_modes_named(p: Problem) -> dict[str, int]:
    return {"idle": int((p.want == IDLE).sum()), "traction": int((p.want == TRACTION).sum()),
            "coasting": int((p.want == COASTING).sum()), "braking": int((p.want == BRAKING).sum())}
