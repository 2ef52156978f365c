"""Solve the transformation NLP of paper D with CasADi (MX, exact Hessian) and IPOPT.

The problem (cost, constraints, scaling) is defined once in :mod:`tasks.transform.problem`;
this module turns it into a CasADi ``nlpsol('ipopt')`` and runs it from the start trace.
The Hessian of the Lagrangian is banded (pentadiagonal from the jerk, tridiagonal from the
power terms, diagonal from everything else), so MUMPS factorises it in linear time.

References: Nyberg, Eriksson, Nielsen, "Generating equivalent driving cycles by
transformation" (paper D), §4–5.
"""

from __future__ import annotations

import signal
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np
import numpy.typing as npt

from tasks.grade import eval_road, road_function
from tasks.transform.problem import CA, NP, PAPER_D_EVALUATIONS, Problem

FloatArray = npt.NDArray[np.float64]

#: IPOPT return statuses that mean the constraints could not be met
INFEASIBLE_STATUSES = {"Infeasible_Problem_Detected", "Restoration_Failed", "Not_Enough_Degrees_Of_Freedom",
                       "Search_Direction_Becomes_Too_Small", "Error_In_Step_Computation"}

#: IPOPT return statuses of a run stopped by a limit (no proof either way)
LIMIT_STATUSES = {"Maximum_Iterations_Exceeded", "Maximum_WallTime_Exceeded", "Maximum_CpuTime_Exceeded"}


@dataclass
class NlpSolution:
    """Raw IPOPT outcome (the caller re-measures it; nothing here is trusted)."""

    v: FloatArray
    status: str
    success: bool
    iterations: int
    solve_s: float
    build_s: float
    cost: float
    g_ineq_max: float
    h_eq: FloatArray
    blocks: list[tuple[str, Any]]
    g_ineq: FloatArray
    cpu_s: float = 0.0


def ipopt_options(p: Problem) -> dict[str, Any]:
    o = p.options
    return {
        "ipopt.print_level": int(o.print_level),
        "print_time": False,
        "ipopt.sb": "yes",
        "ipopt.linear_solver": "mumps",
        "ipopt.max_iter": int(o.max_iter),
        "ipopt.max_wall_time": float(o.max_cpu_s),
        "ipopt.tol": 1e-8,
        "ipopt.constr_viol_tol": 1e-10,
        "ipopt.acceptable_tol": 1e-6,
        "ipopt.acceptable_constr_viol_tol": 1e-10,
        "ipopt.acceptable_iter": 10,
        "ipopt.mu_strategy": "adaptive",
        "ipopt.nlp_scaling_method": "gradient-based",
        "ipopt.bound_relax_factor": 1e-10,
        "ipopt.hessian_approximation": "exact",
        **(paper_d_budget(p) if o.cost == "paper-d-budget" else {}),
    }


def paper_d_budget(p: Problem) -> dict[str, Any]:
    """IPOPT set up as paper D's fmincon run: a quasi-Newton Hessian, and as many iterations as
    30,000 function evaluations buy with forward-difference gradients (n_free + 1 each)."""
    return {"ipopt.hessian_approximation": "limited-memory",
            "ipopt.max_iter": max(1, PAPER_D_EVALUATIONS // (int(p.free_idx.size) + 1))}


def build_solver(p: Problem) -> tuple[Any, dict[str, Any], list[tuple[str, Any]], int]:
    """CasADi solver, its bounds, the inequality blocks, and the number of inequalities."""
    # MX: every vector operation is one node, so CasADi derives the exact (sparse, banded)
    # Hessian in ~0.1 s; scalar SX nodes give the same sparsity but take ~20x longer to build.
    x = ca.MX.sym("v", int(p.free_idx.size))
    v = p.full(x, CA)
    lo, hi = p.bounds if p.bounds is not None else p.guard_bounds(braking=False, peak=False)
    grade, link, z = None, [], x
    if p.road is not None:
        # a grade by distance: the travelled distance X_i is a variable too (see tasks.transform.problem)
        pos = ca.MX.sym("x", p.n)
        grade = eval_road(road_function(*p.road), pos)
        link = [ca.vertcat(pos[0] - v[0] * p.dt, pos[1:] - pos[:-1] - v[1:] * p.dt) / max(p.x0 / p.n, 1.0)]
        z = ca.vertcat(x, pos)
        lo = np.concatenate([lo, np.zeros(p.n)])
        hi = np.concatenate([hi, np.full(p.n, np.inf)])
    g_in, blocks = p.inequalities(v, CA, grade)
    h = ca.vertcat(p.equalities(v, CA, grade), *link)
    g = ca.vertcat(g_in, h)
    n_in = int(g_in.shape[0])
    nlp = {"x": z, "f": p.cost(v, CA), "g": g}
    solver = ca.nlpsol("transform", "ipopt", nlp, ipopt_options(p))
    bounds = {"lbx": lo, "ubx": hi, "lbg": np.concatenate([np.full(n_in, -np.inf), np.zeros(int(h.shape[0]))]),
              "ubg": np.zeros(n_in + int(h.shape[0]))}
    return solver, bounds, blocks, n_in


@contextmanager
def interrupt_after() -> Iterator[None]:
    """Hold a Ctrl-C (SIGINT) that arrives during the block and raise it as KeyboardInterrupt after it.

    CasADi turns an interrupt during an IPOPT solve into the status ``NonIpopt_Exception_Thrown``, which
    would read as a solve that did not converge; a solve takes well under a second (or its max_cpu_s), so
    the interrupt waits for it and then stops the run as an interrupt. Only in the main thread, and only
    over Python's own handler (a handler someone installed is left alone)."""
    if threading.current_thread() is not threading.main_thread() or \
            signal.getsignal(signal.SIGINT) is not signal.default_int_handler:
        yield
        return
    hit: list[int] = []
    signal.signal(signal.SIGINT, lambda signum, frame: hit.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    if hit:
        raise KeyboardInterrupt


def solve_nlp(p: Problem, x0: FloatArray | None = None) -> NlpSolution:
    """Solve the problem with IPOPT from ``x0`` (default: the start trace)."""
    t0 = time.perf_counter()
    c0 = time.process_time()
    solver, bounds, blocks, n_in = build_solver(p)
    t1 = time.perf_counter()
    x_init = p.x_start() if x0 is None else np.asarray(x0, dtype=float)
    if p.road is not None:
        x_init = np.concatenate([x_init, np.cumsum(p.full(x_init, NP)) * p.dt])
    with interrupt_after():
        sol = solver(x0=x_init, **bounds)
    t2 = time.perf_counter()
    c2 = time.process_time()
    stats = solver.stats()
    xs = np.asarray(sol["x"], dtype=float).reshape(-1)[:p.free_idx.size]
    g = np.asarray(sol["g"], dtype=float).reshape(-1)
    v = p.full(xs, NP)
    return NlpSolution(v=v, status=str(stats.get("return_status", "unknown")), success=bool(stats.get("success")),
                       iterations=int(stats.get("iter_count", -1)), solve_s=t2 - t1, build_s=t1 - t0,
                       cost=float(sol["f"]), g_ineq_max=float(g[:n_in].max()) if n_in else 0.0,
                       h_eq=g[n_in:], blocks=blocks, g_ineq=g[:n_in], cpu_s=c2 - c0)
