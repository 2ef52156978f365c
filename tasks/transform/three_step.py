"""The older three-step iterative transformation (Nyberg 2013; paper C §5.4), as a baseline.

Each pass adjusts the free traction samples three times, each step meeting one target while
the mode set is held at the wanted one:

1. β: scale every free traction speed by c, solved in closed form from
   β′ = X_T / (X_T + X_N) (X_T, X_N traction and non-traction distance);
2. γ: scale the last sample of every traction run by a common factor s until γ(s) = γ′
   (γ x_tot = Σ_runs [v²/2] telescopes to the run ends), found with ``scipy.optimize.brentq``;
3. α: expand/contract the free traction speeds inside the runs (not the run ends, so γ stays)
   around their mean, v ← μ + s (v − μ), which keeps Σ_T v (so β and x_tot) and moves
   Σ_T v³, until α(s) = α′.

Passes repeat until the three relative deviations are within the tolerance or the pass limit is
reached. Nothing keeps the modes, a_max or smoothness: the result is re-measured like the NLP's,
and usually loses some modes, which is why paper D replaced it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.optimize import brentq

from equicycle.errors import InputError
from tasks.measures import abg
from tasks.transform.problem import Problem
from tasks.vehicle import IDLE_SPEED_MPS, TRACTION

FloatArray = npt.NDArray[np.float64]


@dataclass
class ThreeStepSolution:
    v: FloatArray
    status: str
    iterations: int
    solve_s: float
    max_rel_dev: float


def _devs(p: Problem, v: FloatArray) -> dict[str, float]:
    a, b, g = abg(p.veh, v, p.dt, mode=p.want)
    got = {"alpha": float(a), "beta": float(b), "gamma": float(g)}
    return {k: got[k] / p.targets[k] - 1.0 for k in ("alpha", "beta", "gamma") if k in p.targets}


def _root(f, lo: float, hi: float) -> float | None:
    try:
        flo, fhi = f(lo), f(hi)
    except FloatingPointError:
        return None
    if not (np.isfinite(flo) and np.isfinite(fhi)) or flo * fhi > 0:
        return None
    return float(brentq(f, lo, hi, xtol=1e-15, rtol=1e-15, maxiter=200))


def solve_three_step(p: Problem) -> ThreeStepSolution:
    """Run the three-step method on ``p`` (targets α, β, γ only)."""
    extra = sorted(set(p.targets) - {"alpha", "beta", "gamma"})
    if extra:
        raise InputError(f"the three-step method handles α, β, γ only, not {extra}; use method='nlp'",
                         targets=extra)
    t0 = time.perf_counter()
    v = p.v_start.copy()
    dt = p.dt
    lo = IDLE_SPEED_MPS + p.options.margin_mps
    vmax = p.options.v_max_mps
    trac = p.want == TRACTION
    ft = np.flatnonzero(trac & p.free)
    idx = np.flatnonzero(trac)
    ends = idx[np.concatenate([np.diff(idx) > 1, [True]])] if idx.size else idx
    ends = ends[p.free[ends]]
    # α is moved by the interior traction samples only, so step 3 leaves γ (run ends) alone
    inner = np.setdiff1d(ft, ends)
    tol = p.options.tol
    status = "max_iter"
    it = 0
    for it in range(1, p.options.three_step_iter + 1):
        # 1. β by scaling traction speeds
        if "beta" in p.targets and ft.size:
            bt = p.targets["beta"]
            xt_free = v[ft].sum() * dt
            xt_fix = v[trac & ~p.free].sum() * dt
            xn = v[~trac].sum() * dt
            if 0 < bt < 1 and xt_free > 0:
                c = (bt * xn / (1 - bt) - xt_fix) / xt_free
                if c > 0:
                    v[ft] = np.clip(v[ft] * c, lo, vmax)
        # 2. γ by the ends of the traction runs
        if "gamma" in p.targets and ends.size:
            base = v[ends].copy()

            def fg(s: float) -> float:
                w = v.copy()
                w[ends] = np.clip(base * s, lo, vmax)
                return _devs(p, w)["gamma"]

            s = _root(fg, 0.2, 3.0)
            if s is not None:
                v[ends] = np.clip(base * s, lo, vmax)
        # 3. α by expanding/contracting traction speeds around their mean
        if "alpha" in p.targets and inner.size > 1:
            mu = v[inner].mean()
            dev = v[inner] - mu
            def fa(s: float) -> float:
                w = v.copy()
                w[inner] = np.clip(mu + s * dev, lo, vmax)
                return _devs(p, w)["alpha"]

            s = _root(fa, 0.0, 4.0)
            if s is not None:
                v[inner] = np.clip(mu + s * dev, lo, vmax)
        d = _devs(p, v)
        if d and max(abs(x) for x in d.values()) <= tol:
            status = "converged"
            break
    d = _devs(p, v)
    return ThreeStepSolution(v=v, status=status, iterations=it, solve_s=time.perf_counter() - t0,
                             max_rel_dev=max((abs(x) for x in d.values()), default=0.0))
