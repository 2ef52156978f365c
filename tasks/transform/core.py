"""Transform a cycle to equivalence targets: the public entry point of the stage.

:func:`transform` builds the problem (free samples, kept modes, user segments), runs cheap
a-priori feasibility checks, solves with IPOPT (``method="nlp"``, paper D) or the older
three-step method (``method="three-step"``), and re-measures the result with
:mod:`tasks.measures`. An unreachable target raises
:class:`~equicycle.errors.InfeasibleTargetError` naming the target and why.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import numpy.typing as npt

from equicycle.errors import InfeasibleTargetError, InputError, SolverError
from equicycle.units import KMH_PER_MPS
from tasks.cycles import Cycle
from tasks.measures import measure
from tasks.transform.check import CheckReport, achieved_measures, check_result, describe_mode_violations
from tasks.transform.feasibility import check_feasible, fixed_mode_violations
from tasks.transform.nlp import INFEASIBLE_STATUSES, LIMIT_STATUSES, solve_nlp
from tasks.transform.problem import (
    EQ_KEYS,
    GUARDED,
    SYMBOL,
    TARGET_KEYS,
    Problem,
    TransformOptions,
    build_problem,
)
from tasks.transform.three_step import solve_three_step
from tasks.transform.three_step_paper import solve_three_step_paper
from tasks.vehicle import BRAKING, Vehicle, a_max_mps2, load_vehicle

FloatArray = npt.NDArray[np.float64]

METHODS = ("nlp", "three-step", "three-step-shape")
#: iterations a guarded attempt gets before the next guard is dropped (the last attempt gets max_iter)
GUARD_MAX_ITER = 80
#: a trace may end this far past its road (by distance) before the result says so [m]
ROAD_END_SLACK_M = 10.0


@dataclass
class TransformResult:
    """Outcome of :func:`transform`; every number is re-measured on the output trace.

    Parameters
    ----------
    status : ``solved`` (all checks pass) or ``inaccurate`` (three-step methods only: it stopped
        before meeting the tolerance or lost modes; see the flags).
    target : the targets, SI units.
    achieved : the re-measured values of the targets.
    rel_dev : achieved/target − 1 per target.
    modes_kept : every sample has the mode it was told to keep.
    a_max_ok : v_{i+1} − v_i ≤ a_max(v_i) Δt between every pair of samples.
    solve_s : solver wall time (CasADi build + IPOPT, or the three-step passes). [s]
    iterations : IPOPT iterations or three-step passes.
    cycle : the transformed cycle.
    method : ``nlp`` or ``three-step``.
    solver_status : IPOPT's return status (or the three-step status).
    check : the full :class:`~tasks.transform.check.CheckReport`.
    """

    status: str
    target: dict[str, float]
    achieved: dict[str, float]
    rel_dev: dict[str, float]
    modes_kept: bool
    a_max_ok: bool
    solve_s: float
    iterations: int
    cycle: Cycle
    method: str = "nlp"
    solver_status: str = ""
    build_s: float = 0.0
    n_free: int = 0
    n_fixed: int = 0
    check: CheckReport | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.status == "solved"

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary (no arrays)."""
        return {"status": self.status, "method": self.method, "solver_status": self.solver_status,
                "target": self.target, "achieved": self.achieved, "rel_dev": self.rel_dev,
                "modes_kept": self.modes_kept, "a_max_ok": self.a_max_ok, "solve_s": self.solve_s,
                "build_s": self.build_s, "cpu_s": self.extra.get("cpu_s"), "iterations": self.iterations,
                "n_free": self.n_free,
                "n_fixed": self.n_fixed,
                "mode_violations": len(self.check.mode_violations) if self.check else None,
                "max_abs_rel_dev": self.check.max_abs_rel_dev if self.check else None}


def targets_from_cycle(cycle: Cycle, vehicle: Vehicle | str | None = None,
                       keys: Iterable[str] = ("alpha", "beta", "gamma")) -> dict[str, float]:
    """The measures of ``cycle`` named by ``keys`` (of alpha, beta, gamma, p_avg_w, e_recup_j, p_max_w)."""
    veh = load_vehicle(vehicle) if not isinstance(vehicle, Vehicle) else vehicle
    keys = list(keys)
    unknown = sorted(set(keys) - set(TARGET_KEYS))
    if unknown:
        raise InputError(f"unknown target key(s) {unknown}; known: {list(TARGET_KEYS)}")
    if "delta" in keys and cycle.grade_frac is None:
        raise InputError(f"cycle {cycle.name} is flat: it has no grade component δ", cycle=cycle.name)
    m = measure(veh, cycle.speed_mps, cycle.dt_s, where=cycle.name, grade=cycle.grade_frac)
    return {k: float(m[k]) for k in keys}


def max_accel_segment(v_from_mps: float, v_to_mps: float, n: int | None = None, dt: float = 1.0) -> FloatArray:
    """A speed segment accelerating at the normal maximum a_max(v) from ``v_from`` to ``v_to``. [m/s]

    v_{k+1} = min(v_k + a_max(v_k) Δt, v_to); with ``n`` the segment has n samples (held at
    ``v_to`` once reached), else it ends at the first sample that reaches ``v_to``.
    """
    if not (np.isfinite(v_from_mps) and np.isfinite(v_to_mps)) or v_from_mps < 0 or v_to_mps < v_from_mps:
        raise InputError(f"max_accel_segment: need 0 ≤ v_from ≤ v_to, got {v_from_mps}, {v_to_mps} m/s")
    v = [float(v_from_mps)]
    while (n is None and v[-1] < v_to_mps) or (n is not None and len(v) < n):
        v.append(min(v[-1] + float(a_max_mps2(v[-1])) * dt, float(v_to_mps)))
        if n is None and len(v) > 100000:
            break
    return np.asarray(v)


def transform(cycle: Cycle, targets: Mapping[str, float], vehicle: Vehicle | str | None = None,
              inserts: Sequence[tuple[Any, float]] = (), method: str = "nlp",
              options: TransformOptions | Mapping[str, Any] | None = None) -> TransformResult:
    """Transform ``cycle`` so that its measures equal ``targets`` (paper D).

    Parameters
    ----------
    cycle : the cycle to transform.
    targets : alpha [m²/s²], beta [-], gamma [m/s²] and optionally p_avg_w [W], e_recup_j [J]
        (equalities) and p_max_w [W] (upper bound).
    vehicle : parameter set Ω (preset name, file, Vehicle; default ``paper-d``).
    inserts : (segment speeds [m/s], start time [s]) pairs; each segment replaces the samples
        from its start time on and is kept fixed.
    method : ``nlp`` (CasADi + IPOPT), ``three-step`` (paper C §5.4 as written: only traction
        speeds move; α β γ only) or ``three-step-shape`` (ours: a mode-keeping variant that
        reshapes the braking runs; α β γ only).
    options : :class:`TransformOptions` or a mapping of its fields.

    Raises
    ------
    InfeasibleTargetError : a target that cannot be met (a-priori bound or IPOPT infeasibility).
    SolverError : IPOPT stopped for another reason (iteration or time limit) without a checked result.
    InputError : unknown target keys, bad inserts, unknown method.
    """
    if method not in METHODS:
        raise InputError(f"unknown transformation method {method!r}; use one of {list(METHODS)}", method=method)
    veh = load_vehicle(vehicle) if not isinstance(vehicle, Vehicle) else vehicle
    if options is None:
        opts = TransformOptions()
    elif isinstance(options, TransformOptions):
        opts = options
    else:
        try:
            opts = replace(TransformOptions(), **dict(options))
        except TypeError as exc:
            raise InputError(f"bad transformation options: {exc}") from None
    p = build_problem(cycle, dict(targets), veh, inserts, opts)
    bad_fixed = fixed_mode_violations(p)
    check_feasible(p)
    guards: dict[str, Any] = {}
    if method == "nlp":
        sol, guards, solve_s, cpu_s = _solve_guarded(p, bad_fixed)
        v, status, iters, build_s = sol.v, sol.status, sol.iterations, sol.build_s
        n_ineq = int(sol.g_ineq.size)
    else:
        if p.road is not None:
            raise InputError(f"the three-step method takes a grade by time; cycle {cycle.name}'s grade is by distance "
                             "(use method='nlp', or give the grade by time)", cycle=cycle.name)
        ts = solve_three_step_paper(p) if method == "three-step" else solve_three_step(p)
        v, status, iters, solve_s, build_s = ts.v, ts.status, ts.iterations, ts.solve_s, 0.0
        cpu_s = ts.solve_s
        n_ineq = None
        three_info = ({"epsilon": ts.epsilon, "stalls": ts.stalls, "factors": ts.factors, "joint": ts.joint}
                      if method == "three-step" else {"levers": ts.levers})
    rep = check_result(p, v)
    warnings = []
    if p.road is not None:
        past = float(np.sum(v) * p.dt - p.road[0][-1])
        if past > ROAD_END_SLACK_M:
            warnings.append(f"{cycle.name}: the transformed trace drives {past:.0f} m past the end of its road "
                            f"({p.road[0][-1]:.0f} m); the grade there is held at the road's last value")
    if method == "nlp":
        three_info = {}
    if method == "nlp" and not rep.ok and p.options.cost != "paper-d-budget":
        _raise_for_nlp(p, sol, rep, bad_fixed)
    out = cycle.with_speed(v, f"{cycle.name}-transformed", source=f"transformed from {cycle.name} ({method})",
                           meta={"transform_targets": dict(p.targets), "method": method, "vehicle": veh.name})
    return TransformResult(status="solved" if rep.ok else "inaccurate", target=dict(p.targets),
                           achieved=rep.achieved, rel_dev=rep.rel_dev, modes_kept=rep.modes_kept,
                           a_max_ok=rep.a_max_ok, solve_s=solve_s, iterations=iters, cycle=out, method=method,
                           solver_status=status, build_s=build_s, n_free=int(p.free_idx.size),
                           n_fixed=int(p.n - p.free_idx.size), check=rep,
                           extra={"cpu_s": cpu_s, "segments": p.segments, "n_ineq": n_ineq,
                                  "fixed_mode_violations": [int(i) for i in bad_fixed],
                                  "grade_by": None if cycle.grade_frac is None else cycle.grade_by,
                                  "objective": p.options.cost if method == "nlp" else None,
                                  **({"guards": guards} if guards else {}),
                                  **three_info,
                                  **({"warnings": warnings} if warnings else {})})


def _guard_stages(p: Problem) -> list[tuple[bool, bool]]:
    """(hold braking, cap the peak) per attempt: all guards first, then dropping the braking band, then the cap."""
    o = p.options
    if o.cost not in GUARDED:
        return [(False, False)]
    brk = (o.braking_tol_mps is not None and bool(np.any(p.want[p.free_idx] == BRAKING))
           and "e_recup_j" not in p.targets)
    stages = [(brk, o.peak_cap), (False, o.peak_cap), (False, False)]
    return [s for i, s in enumerate(stages) if s not in stages[:i]]


def _peak_decel(p: Problem) -> float:
    """The input's largest deceleration (v_i − v_{i+1}) / Δt over the pairs that touch a free sample. [m/s²]"""
    pair = p.free[:-1] | p.free[1:]
    d = (p.v_start[:-1] - p.v_start[1:])[pair] / p.dt
    return float(d.max()) + 1e-6 if d.size else 0.0


def _solve_guarded(p: Problem, bad_fixed: Any) -> tuple[Any, dict[str, Any], float, float]:
    """Solve with the objective's guards (:meth:`Problem.guard_bounds`), dropping one guard at a time
    when the targets cannot be met with it; what held and why a guard was dropped goes into the result."""
    stages = _guard_stages(p)
    o = p.options
    info: dict[str, Any] = {}
    if o.cost in GUARDED:
        info = {"braking_tol_kmh": None if o.braking_tol_mps is None else o.braking_tol_mps * KMH_PER_MPS,
                "braking": "held" if stages[0][0] else "off", "peak_cap_kmh": float(p.v_start.max() * KMH_PER_MPS),
                "decel_cap_mps2": _peak_decel(p), "braking_weight": o.braking_weight,
                "peak": "held" if stages[0][1] else "off", "attempts": 0}
    wall = cpu = 0.0
    if o.cost in GUARDED and "e_recup_j" in p.targets and o.braking_tol_mps is not None:
        info["braking"] = "off: E′_recup is measured on the braking samples, so they must move"
    for k, (brk, peak) in enumerate(stages):
        p.bounds = p.guard_bounds(brk, peak)
        last = k == len(stages) - 1
        # a guarded attempt that cannot be met is let go after GUARD_MAX_ITER iterations (IPOPT may take
        # many more to prove infeasibility); the last attempt has the full budget
        p.options = o if last else replace(o, max_iter=min(o.max_iter, GUARD_MAX_ITER))
        if brk:  # braking held: no deceleration beyond the input's into it (no spike-and-brake)
            d_in = _peak_decel(p)
            p.options = replace(p.options, decel_max_mps2=d_in if o.decel_max_mps2 is None
                                else min(o.decel_max_mps2, d_in))
        sol = solve_nlp(p)
        p.options = o
        wall, cpu = wall + sol.solve_s + sol.build_s, cpu + sol.cpu_s
        if info:
            info["attempts"] = k + 1
        rep = check_result(p, sol.v)
        if k == len(stages) - 1 or bad_fixed.size or rep.ok:
            break
        try:
            _raise_for_nlp(p, sol, rep, bad_fixed)
        except (InfeasibleTargetError, SolverError) as exc:
            nxt = stages[k + 1]
            dropped = "braking" if brk and not nxt[0] else "peak"
            info[dropped] = f"dropped: with it, {exc}"
    p.bounds = None
    return sol, info, wall, cpu


def _moved(p: Problem) -> str:
    """'; from the input: E′_recup +20.0 %, …' — which targets were moved, and how far."""
    start = achieved_measures(p, p.v_start)
    moved = [(k, p.targets[k] / start[k] - 1.0) for k in p.targets if start[k] and k != "p_max_w"]
    moved = [(k, d) for k, d in moved if abs(d) > 1e-6]
    moved.sort(key=lambda kd: -abs(kd[1]))
    return ("; targets moved from the input cycle: " + ", ".join(f"{SYMBOL[k]} {d:+.1%}" for k, d in moved)
            if moved else "")


def _raise_for_nlp(p: Problem, sol: Any, rep: CheckReport, bad_fixed: Any) -> None:
    """Translate an unsuccessful IPOPT run (or a failed re-measurement) into a typed error."""
    if bad_fixed.size:
        k = int(bad_fixed[0])
        raise InfeasibleTargetError(f"infeasible insert: sample {k} lies between fixed samples and cannot keep its "
                                    "mode; move the inserted segment", target="insert",
                                    reason="fixed samples change a mode")
    # the equality with the largest remaining residual names the target
    n_coast = p.n_coast_eq
    h = np.abs(sol.h_eq[n_coast:]) if sol.h_eq.size else np.zeros(0)
    keys = [k for k in EQ_KEYS if k in p.targets]
    worst_eq = (keys[int(np.argmax(h))], float(h.max())) if h.size else (None, 0.0)
    worst_in = None
    if sol.g_ineq.size:
        j = int(np.argmax(sol.g_ineq))
        off = 0
        for name, rows in sol.blocks:
            if j < off + rows.size:
                worst_in = (name, int(rows[j - off]), float(sol.g_ineq[j]))
                break
            off += rows.size
    limit_hit = sol.status in LIMIT_STATUSES
    infeasible = sol.status in INFEASIBLE_STATUSES or (worst_eq[1] > 1e-6 and not limit_hit)
    if infeasible:
        if worst_eq[0] is not None and worst_eq[1] >= (worst_in[2] if worst_in else 0.0):
            key = worst_eq[0]
            others = [SYMBOL[k] for k in keys if k != key]
            reason = (f"IPOPT found no trace meeting {SYMBOL[key]}={p.targets[key]:.6g} together with "
                      f"{', '.join(others) if others else 'the kept modes'} (it stopped {worst_eq[1]:.2e} away "
                      f"relatively; {sol.status}); relax {SYMBOL[key]} or one of the other targets"
                      + _moved(p))
        elif worst_in is not None:
            key = worst_in[0]
            reason = (f"IPOPT cannot keep the {worst_in[0]} constraint at sample {worst_in[1]} "
                      f"(violated by {worst_in[2]:.2e}; {sol.status}) while meeting the targets")
        else:
            key = "targets"
            reason = f"IPOPT reports {sol.status}"
        raise InfeasibleTargetError(f"infeasible target {SYMBOL.get(key, key)}: {reason}", target=key,
                                    reason=reason, solver_status=sol.status)
    detail = []
    if not rep.targets_met:
        worst = max(rep.rel_dev, key=lambda k: abs(rep.rel_dev[k])) if rep.rel_dev else None
        detail.append(f"max |relative deviation| {rep.max_abs_rel_dev:.2e} > {p.options.tol:g}"
                      + (f" (on {SYMBOL.get(worst, worst)})" if worst else ""))
    if not rep.modes_kept:
        detail.append(f"{len(rep.mode_violations)} samples changed mode ({describe_mode_violations(p, sol.v)})")
    if not rep.a_max_ok:
        detail.append(f"a_max exceeded at samples {rep.a_max_violations[:5]}")
    if not rep.fixed_kept:
        detail.append("fixed samples moved")
    raise SolverError(f"the transformation did not converge ({sol.status} after {sol.iterations} iterations): "
                      + "; ".join(detail or ["the re-measured result failed its checks"])
                      + "; the targets may be infeasible together (IPOPT could not prove it either way): "
                      "try targets closer to the cycle's own, or a larger max_iter/max_cpu_s",
                      solver_status=sol.status, iterations=sol.iterations)


__all__ = ["METHODS", "TransformResult", "max_accel_segment", "targets_from_cycle", "transform"]
