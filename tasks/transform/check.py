"""Check a transformed trace by re-measuring it with :mod:`tasks.measures` (not by trusting the solver).

What is checked: the achieved value of every target and its relative deviation, whether
every sample has the mode it was told to keep (:func:`tasks.vehicle.modes`), whether the
acceleration limit a_max(v) (and the optional deceleration limit) holds between every pair
of samples, whether fixed samples (idle, user segments) are unchanged, and the speed bounds.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from tasks.measures import abg, delta, power_measures, rel_dev
from tasks.transform.problem import EQ_KEYS, Problem
from tasks.vehicle import MODE_NAMES, a_max_mps2, modes

FloatArray = npt.NDArray[np.float64]

#: slack allowed on inequality checks (a_max, P_max, bounds), relative to their scale
INEQ_SLACK = 1e-7


@dataclass
class CheckReport:
    """Outcome of :func:`check_result`."""

    achieved: dict[str, float]
    rel_dev: dict[str, float]
    targets_met: bool
    modes_kept: bool
    mode_violations: list[int] = field(default_factory=list)
    a_max_ok: bool = True
    a_max_violations: list[int] = field(default_factory=list)
    fixed_kept: bool = True
    bounds_ok: bool = True
    max_abs_rel_dev: float = 0.0

    @property
    def ok(self) -> bool:
        return self.targets_met and self.modes_kept and self.a_max_ok and self.fixed_kept and self.bounds_ok

    def to_dict(self) -> dict[str, Any]:
        return {"achieved": self.achieved, "rel_dev": self.rel_dev, "targets_met": self.targets_met,
                "modes_kept": self.modes_kept, "mode_violations": self.mode_violations[:20],
                "a_max_ok": self.a_max_ok, "a_max_violations": self.a_max_violations[:20],
                "fixed_kept": self.fixed_kept, "bounds_ok": self.bounds_ok,
                "max_abs_rel_dev": self.max_abs_rel_dev}


def achieved_measures(p: Problem, v: FloatArray) -> dict[str, float]:
    """The measures named by the problem's targets, re-measured on ``v``."""
    grade = p.grade_of(v)
    m = modes(p.veh, v, p.dt, grade=grade)
    a, b, g = abg(p.veh, v, p.dt, mode=m)
    out = {"alpha": float(a), "beta": float(b), "gamma": float(g)}
    out.update({k: float(x) for k, x in power_measures(p.veh, v, p.dt, grade=grade).items()})
    if "delta" in p.targets:
        out["delta"] = float(delta(p.veh, v, p.dt, grade, mode=m))
    return {k: out[k] for k in p.targets}


def check_result(p: Problem, v: FloatArray) -> CheckReport:
    """Re-measure ``v`` against the problem; see the module docstring."""
    o = p.options
    v = np.asarray(v, dtype=float)
    ach = achieved_measures(p, v)
    rd = rel_dev(ach, p.targets)
    eq_dev = [abs(rd[k]) for k in EQ_KEYS if k in rd]
    met = all(d <= o.tol for d in eq_dev)
    if "p_max_w" in p.targets:
        met = met and ach["p_max_w"] <= p.targets["p_max_w"] * (1 + INEQ_SLACK)
    m = modes(p.veh, v, p.dt, grade=p.grade_of(v))
    mv = np.flatnonzero(m != p.want)
    step = v[1:] - v[:-1] - a_max_mps2(v[:-1]) * p.dt
    av = np.flatnonzero(step > INEQ_SLACK)
    if o.decel_max_mps2 is not None:
        av = np.union1d(av, np.flatnonzero(v[:-1] - v[1:] - o.decel_max_mps2 * p.dt > INEQ_SLACK))
    fixed_kept = bool(np.array_equal(v[~p.free], p.v_start[~p.free]))
    bounds_ok = bool(np.all(v[p.free] <= o.v_max_mps * (1 + INEQ_SLACK)) and np.all(v >= 0))
    return CheckReport(achieved=ach, rel_dev=rd, targets_met=met, modes_kept=mv.size == 0,
                       mode_violations=[int(i) for i in mv], a_max_ok=av.size == 0,
                       a_max_violations=[int(i) for i in av], fixed_kept=fixed_kept, bounds_ok=bounds_ok,
                       max_abs_rel_dev=max(eq_dev) if eq_dev else 0.0)


def describe_mode_violations(p: Problem, v: FloatArray, limit: int = 5) -> str:
    m = modes(p.veh, v, p.dt, grade=p.grade_of(v))
    bad = np.flatnonzero(m != p.want)[:limit]
    return ", ".join(f"sample {i}: {MODE_NAMES[int(m[i])]} instead of {MODE_NAMES[int(p.want[i])]}" for i in bad)
