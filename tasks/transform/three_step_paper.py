"""Paper C §5.4's three-step method as written: only the traction regions' speed points change.

The paper (after Nyberg 2013) meets β, γ and α in three steps, repeated until every deviation is
below its threshold ε:

1. **β** — "the speed points within the traction regions are altered iteratively" until β is met:
   here every free traction speed is scaled by one factor s₁ (β = Σ_T v Δt / x_tot rises with s₁).
2. **γ** — "the speed points at the start or end of each traction region": γ telescopes per
   traction run to [v²/2] from the speed before the run to its last speed, so the run's *end*
   point is the lever; every run's end point is scaled by one factor s₂.
3. **α** — the speed points within the traction regions are expanded or contracted "keeping the
   average speed": v_i → m_r + k (v_i − m_r) around each run's mean m_r, one factor k for all runs
   (expansion raises Σ v³, so α).

Every other sample (braking, coasting, idle, user segments) keeps its speed exactly. Each step's
factor is solved with ``brentq`` for its target; the trace is then made admissible by a forward
pass that clips each traction speed into [v_coast(v_{i−1}) + margin, v_{i−1} + a_max Δt] (it stays
traction and respects a_max), raises the last traction speed before a braking sample so that the
braking sample stays braking (v_{i+1} < v_coast(v_i)), and caps at v_max. A step whose target
cannot be bracketed within its factor's range, or whose samples sit on their bounds, *stalls*;
the solution names the step and the clipped samples.

Thresholds: the paper names "ϵ_β , ϵ_γ , and ϵ_α" (paper C §5.4) without values; ours is ε = 10⁻⁶
relative for each of α, β, γ by default, below the smallest residual the paper prints (paper C §6:
Mixed 0.06 / 0.003 / 0.001 %, Urban 0.03 / 0.002 / 0.001 %, Short 0.008 / 0.001 / 0.001 %).

The steps, taken one after the other, undo each other near the target (step 1 moves γ and α, step 2
moves β): on Mixed they stall at (0, 0.045, 1.8) %. When the passes stall, the same three deformations
are solved *together*: the three factors (s₁, s₂, k) from the stalled trace, by least squares on the three
deviations (:func:`joint_step`). Still only traction speed points move. Where even that cannot meet γ, the
γ floor (:meth:`_Method.gamma_floor`: every run's end point as low as its bounds allow) above γ′ is the
reason, and the solution says so. A coasting sample after a moved traction sample keeps its speed but may change
mode (its mode depends on the speed before it); the result's re-measurement reports that.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy.optimize import brentq

from equicycle.errors import InputError
from tasks.measures import abg
from tasks.quality import change, drivability
from tasks.transform.problem import Problem
from tasks.vehicle import BRAKING, IDLE_SPEED_MPS, TRACTION, a_max_mps2, modes, v_coast

FloatArray = npt.NDArray[np.float64]

#: the default threshold ε for every target (relative)
EPSILON = 1e-6
#: each step searches its factor in [1/SPAN, SPAN] of the current trace
SPAN = 1.6
STEP_NAMES = {"beta": "step 1 (β: traction speed points)", "gamma": "step 2 (γ: end points of the traction runs)",
              "alpha": "step 3 (α: expand/contract the traction runs about their mean)"}


@dataclass
class PaperThreeStepSolution:
    v: FloatArray
    status: str
    iterations: int
    solve_s: float
    max_rel_dev: float
    devs: dict[str, float]
    epsilon: float
    #: per step: bracketed (bool), the samples clipped in its last evaluation
    stalls: dict[str, dict[str, Any]] = field(default_factory=dict)
    factors: dict[str, float] = field(default_factory=dict)
    #: the deviations at the start and after every step
    history: list[dict[str, Any]] = field(default_factory=list)
    #: the joint solve of the three factors after the passes stalled (None: not needed)
    joint: dict[str, Any] | None = None


def _runs(trac: npt.NDArray[np.bool_]) -> list[tuple[int, int]]:
    """(first, last) index of each run of True."""
    out, i, n = [], 0, trac.size
    while i < n:
        if trac[i]:
            j = i
            while j + 1 < n and trac[j + 1]:
                j += 1
            out.append((i, j))
            i = j + 1
        else:
            i += 1
    return out


class _Method:
    def __init__(self, p: Problem, epsilon: float):
        self.p, self.eps = p, epsilon
        self.trac = (p.want == TRACTION) & p.free
        self.idx = np.flatnonzero(self.trac)
        self.runs = _runs(self.trac)
        self.ends = np.asarray([j for _, j in self.runs], dtype=int)
        self.run_of = np.full(p.n, -1)
        for r, (i, j) in enumerate(self.runs):
            self.run_of[i:j + 1] = r
        o = p.options
        self.m = o.margin_mps
        self.vmax = o.v_max_mps
        # the last traction sample before a (fixed) braking sample must stay fast enough for it to brake
        self.lo_next = np.zeros(p.n)
        nxt = self.idx[self.idx + 1 < p.n] + 1
        brk = nxt[p.want[nxt] == BRAKING]
        if brk.size:
            target = p.v_start[brk] + 2 * self.m
            lo, hi = target.copy(), target + 5.0
            g = None if p.grade is None else p.grade[brk]
            for _ in range(60):  # v_coast is increasing: bisect v with v_coast(v) = v_next + 2 margin
                mid = 0.5 * (lo + hi)
                up = v_coast(p.veh, mid, p.dt, grade=g) < target
                lo, hi = np.where(up, mid, lo), np.where(up, hi, mid)
            self.lo_next[brk - 1] = hi
            # ... and the samples before it fast enough to reach that within a_max (backward)
            for j in brk - 1:
                i = j
                while i - 1 >= 0 and self.trac[i - 1]:
                    need = self.lo_next[i]
                    x = need
                    for _ in range(4):  # x + a_max(x) Δt = need (x + a_max(x) Δt increases with x)
                        x = need - float(a_max_mps2(x)) * p.dt
                    if x <= self.lo_next[i - 1]:
                        break
                    self.lo_next[i - 1] = x
                    i -= 1
        self.clipped = np.zeros(0, dtype=int)
        # step 2's weight: 0 at a run's start rising linearly to 1 at its end point
        tilt = np.zeros(p.n)
        for i, j in self.runs:
            tilt[i:j + 1] = np.arange(1, j - i + 2) / (j - i + 1)
        self.tilt = tilt[self.idx]

    def admissible(self, y: FloatArray) -> FloatArray:
        """Clip the traction speeds of ``y`` into their bounds, forward (Jacobi sweeps to a fixed point)."""
        p, idx = self.p, self.idx
        v = y.copy()
        g = None if p.grade is None else p.grade[idx]
        for _ in range(p.n):
            prev = v[idx - 1]
            lo = np.maximum(v_coast(p.veh, prev, p.dt, grade=g) + self.m, self.lo_next[idx])
            lo = np.maximum(lo, IDLE_SPEED_MPS + self.m)
            hi = np.minimum(prev + a_max_mps2(prev) * p.dt, self.vmax)
            new = np.minimum(np.maximum(y[idx], lo), np.maximum(hi, lo))
            if np.array_equal(new, v[idx]):
                break
            v[idx] = new
        self.clipped = idx[np.abs(v[idx] - y[idx]) > 1e-12]
        return v

    def gamma_floor(self, v: FloatArray) -> float:
        """The smallest γ the traction speeds can give with the other samples held, on ``v``'s distance: every
        run's end point as low as its bounds allow (the braking sample after it must stay braking), the speed
        before each run fixed. γ = Σ_runs (v_end² − v_before²)/2 / x_tot."""
        p = self.p
        x = float(v.sum() * p.dt)
        g = 0.0
        for i, j in self.runs:
            before = float(v[i - 1]) if i > 0 else 0.0
            lo = max(float(self.lo_next[j]), float(v_coast(p.veh, before, p.dt)) + self.m if i == j else 0.0,
                     IDLE_SPEED_MPS)
            g += 0.5 * (lo * lo - before * before) if lo > before else 0.0
        return g / x

    def devs(self, v: FloatArray) -> dict[str, float]:
        a, b, g = abg(self.p.veh, v, self.p.dt, mode=self.p.want)
        got = {"alpha": float(a), "beta": float(b), "gamma": float(g)}
        return {k: got[k] / self.p.targets[k] - 1.0 for k in ("alpha", "beta", "gamma") if k in self.p.targets}

    def deform(self, u: FloatArray, key: str, f: float) -> FloatArray:
        y = u.copy()
        if key == "beta":
            y[self.idx] = f * u[self.idx]
        elif key == "gamma":
            y[self.idx] = u[self.idx] * (1.0 + (f - 1.0) * self.tilt)
        else:
            for i, j in self.runs:  # the run's points before its end point (step 2's), about their mean
                if j > i:
                    seg = u[i:j]
                    mean = seg.mean()
                    y[i:j] = mean + f * (seg - mean)
        return self.admissible(y)

    def step(self, u: FloatArray, key: str) -> tuple[FloatArray, dict[str, Any]]:
        def fn(logf: float) -> float:
            return self.devs(self.deform(u, key, math.exp(logf)))[key]

        lo, hi = -math.log(SPAN), math.log(SPAN)
        flo, fhi = fn(lo), fn(hi)
        info: dict[str, Any] = {"bracketed": bool(flo * fhi <= 0), "range": [flo, fhi]}
        if flo * fhi <= 0:
            x = brentq(fn, lo, hi, xtol=1e-13, rtol=1e-13, maxiter=200)
        else:  # no root within the range: the factor nearest the target on a grid (the step stalls)
            grid = np.linspace(lo, hi, 41)
            x = float(grid[int(np.argmin([abs(fn(g)) for g in grid]))])
        v = self.deform(u, key, math.exp(x))
        info["factor"] = math.exp(x)
        info["clipped"] = [int(i) for i in self.clipped]
        return v, info


def joint_step(meth: _Method, u: FloatArray, steps: list[str]) -> tuple[FloatArray, dict[str, Any]]:
    """The three deformations applied in order with factors solved together (least squares on the
    deviations, each factor within [1/SPAN, SPAN]); returns the trace and what the solve did."""
    from scipy.optimize import least_squares

    def apply(x: FloatArray) -> FloatArray:
        y = u
        for key, lx in zip(steps, x):
            y = meth.deform(y, key, math.exp(lx))
        return y

    def fn(x: FloatArray) -> FloatArray:
        d = meth.devs(apply(x))
        return np.asarray([d[k] for k in steps])

    r = least_squares(fn, np.zeros(len(steps)), bounds=(-math.log(SPAN), math.log(SPAN)), xtol=1e-15, ftol=1e-15,
                      gtol=1e-15, diff_step=1e-7, max_nfev=200)
    v = apply(r.x)
    return v, {"factors": {k: float(math.exp(x)) for k, x in zip(steps, r.x)}, "evaluations": int(r.nfev),
               "devs": meth.devs(v), "clipped_samples": int(meth.clipped.size)}


def solve_three_step_paper(p: Problem, epsilon: float = EPSILON) -> PaperThreeStepSolution:
    """Paper C §5.4's three steps on ``p`` (targets α, β, γ only); see the module docstring."""
    extra = sorted(set(p.targets) - {"alpha", "beta", "gamma"})
    if extra:
        raise InputError(f"the three-step method handles α, β, γ only, not {extra}; use method='nlp'",
                         targets=extra)
    t0 = time.perf_counter()
    meth = _Method(p, epsilon)
    v = meth.admissible(p.v_start.astype(float))
    steps = [k for k in ("beta", "gamma", "alpha") if k in p.targets]
    status, it, best = "max_iter", 0, math.inf
    infos: dict[str, dict[str, Any]] = {}
    stale = 0
    trace = [meth.devs(v)]
    for n_pass in range(1, p.options.three_step_iter + 1):
        it = n_pass
        for key in steps:
            v, infos[key] = meth.step(v, key)
            trace.append({"step": key, **meth.devs(v)})
        d = meth.devs(v)
        worst = max((abs(x) for x in d.values()), default=0.0)
        if all(abs(x) <= epsilon for x in d.values()):
            status = "converged"
            break
        stale = stale + 1 if worst >= best * (1 - 1e-3) else 0
        best = min(best, worst)
        if stale >= 4:
            status = "stalled"
            break
    joint = None
    if status != "converged" and steps:
        v_joint, joint = joint_step(meth, v, steps)
        if all(abs(x) <= epsilon for x in meth.devs(v_joint).values()):
            v, status = v_joint, "converged"
            trace.append({"step": "joint", **meth.devs(v)})
    d = meth.devs(v)
    stalls = {}
    for key, info in infos.items():
        if abs(d.get(key, 0.0)) > epsilon or not info["bracketed"]:
            stalls[STEP_NAMES[key]] = {"target": key, "deviation": d.get(key), "bracketed": info["bracketed"],
                                       "factor": info["factor"], "clipped_samples": info["clipped"][:50],
                                       "n_clipped": len(info["clipped"])}
    if "gamma" in p.targets and stalls:
        floor = meth.gamma_floor(v)
        for st in stalls.values():
            if st["target"] == "gamma":
                st["gamma_floor_deviation"] = floor / p.targets["gamma"] - 1.0
    return PaperThreeStepSolution(v=v, status=status, iterations=it, solve_s=time.perf_counter() - t0,
                                  max_rel_dev=max((abs(x) for x in d.values()), default=0.0), devs=d,
                                  epsilon=epsilon, stalls=stalls,
                                  factors={k: float(i["factor"]) for k, i in infos.items()}, history=trace,
                                  joint=joint)


def change_report(veh: Any, before: FloatArray, after: FloatArray, dt: float = 1.0) -> dict[str, Any]:
    """What a transformation changed, re-measured from the two traces alone, in the figures of
    :mod:`tasks.quality`: the samples moved (raised or lowered by more than its ``CHANGE_TOL_KMH``) per mode
    of the input and the largest change (:func:`~tasks.quality.change`), the peak acceleration and
    deceleration before and after (:func:`~tasks.quality.drivability`), and the samples whose mode changed."""
    c = change(veh, before, after, dt)
    pm = c["per_mode"]
    q0, q1 = drivability(before, dt), drivability(after, dt)
    return {"moved": {m: pm[m]["raised"] + pm[m]["lowered"] for m in pm}, "of": {m: pm[m]["samples"] for m in pm},
            "max_change_kmh": c["dv_max_kmh"],
            "peak_accel_mps2": [q0["accel_peak_mps2"], q1["accel_peak_mps2"]],
            "peak_decel_mps2": [q0["decel_peak_mps2"], q1["decel_peak_mps2"]],
            "modes_changed": int((modes(veh, np.asarray(after, float), dt) != modes(veh, np.asarray(before, float), dt)).sum())}
