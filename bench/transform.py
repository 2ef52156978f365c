"""Benchmark: paper D's transformation instances with CasADi + IPOPT beside scipy.optimize (SLSQP).

For every instance (a small one-ECE-15 problem that SLSQP can finish, P1, P2 ×3–4, P3 as in the paper) the same problem — the same cost, constraints
and scaling from :mod:`tasks.transform.problem`, evaluated with numpy — is given to
``scipy.optimize.minimize(method="SLSQP")`` with finite-difference gradients (what a Python
user would reach for), in the same run, right after our solve. SLSQP is stopped at its first
iterate that passes the same re-measured acceptance check as ours (targets within 1e-6, modes,
a_max), so both times are "time to an accepted cycle". The baseline is capped at
``--baseline-s`` seconds (it runs in a child process that is terminated at the deadline); when
it stops unconverged its time is a *lower bound*, and the printed speed-up (≥) is one too.
The three-step method is run as well and what it reaches is printed. Plots of original vs
transformed go to ``--plots``.

Also printed: the largest E_recup reachable with P_avg = 4.0 kW, P_max ≤ 40 kW and α, β, γ
kept (an IPOPT maximisation), i.e. how much room paper D's P3 (E_recup +20 %) has with the
energy-consistent power of :func:`tasks.vehicle.power_w` (+27.6 %; the older backward-difference
F(v, a)·v reached only +15.4 %, which made P3 infeasible).

Run: ``.venv/bin/python bench/transform.py`` (≈ 1 min) or ``--quick`` (≈ 40 s); a longer
``--baseline-s 60`` gives SLSQP more rope on the full-size instances (a larger lower bound).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from scipy.optimize import minimize  # noqa: E402

from tasks.cycles import Cycle, library_cycle  # noqa: E402
from tasks.measures import power_measures  # noqa: E402
from tasks.transform import max_accel_segment, targets_from_cycle, transform  # noqa: E402
from tasks.transform.check import check_result  # noqa: E402
from tasks.transform.plots import plot_transform  # noqa: E402
from tasks.transform.problem import NP, TransformOptions, build_problem  # noqa: E402
from tasks.vehicle import KMH, PRESETS  # noqa: E402

VEH = PRESETS["paper-d"]
CMAP_DAY = ROOT.parent / "shared" / "data" / "real_world" / "cmap_subset" / "4033363_3" / "2007-08-20.csv"


def cmap_trip(path: Path, index: int) -> Cycle:
    import pandas as pd

    d = pd.read_csv(path)
    v = d["speed_mph"].to_numpy() * 0.44704
    parts = np.split(v, np.flatnonzero(d["timestep"].to_numpy() > 1))
    return Cycle(f"cmap-{path.parent.name}-{index}", np.r_[0.0, parts[index], 0.0])


def instances(quick: bool):
    nedc = library_cycle("nedc-1220")
    ftp = library_cycle("ftp75")
    t_nedc = targets_from_cycle(nedc, VEH)
    t_ftp = targets_from_cycle(ftp, VEH)
    e0 = power_measures(VEH, nedc.speed_mps)["e_recup_j"]
    seg = max_accel_segment(70 * KMH, 120 * KMH, 17)
    ece = Cycle("ece15", nedc.speed_mps[40:236])  # one ECE-15 (195 s): small enough for SLSQP to finish
    t_ece = targets_from_cycle(ece, VEH)
    t_ece = {"alpha": 1.03 * t_ece["alpha"], "beta": t_ece["beta"], "gamma": 0.98 * t_ece["gamma"]}
    out = [("small: one ECE-15, α+3 %, γ−2 %", ece, t_ece, []),
           ("P1 nedc + 70→120 km/h", nedc, t_nedc, [(seg, 1072.0)]),
           ("P2 ftp75 → nedc", ftp, t_nedc, [])]
    if quick:
        return out[:2]
    out += [("P2 nedc → ftp75", nedc, t_ftp, []),
            ("P2 udds → nedc", library_cycle("udds"), t_nedc, [])]
    if CMAP_DAY.is_file():
        out.append(("P2 cmap drive → nedc", cmap_trip(CMAP_DAY, 8), t_nedc, []))
    out += [("P3 E_recup+20%, P_avg=4kW, P_max≤40kW", nedc,
             {**t_nedc, "e_recup_j": 1.2 * e0, "p_max_w": 40e3, "p_avg_w": 4000.0}, []),
            ("P3 E_recup=1.597MJ P_avg=4kW P_max≤40kW", nedc,
             {**t_nedc, "e_recup_j": 1.597e6, "p_max_w": 40e3, "p_avg_w": 4000.0}, [])]
    return out


def _slsqp_child(cycle, targets, inserts, max_iter: int, queue) -> None:
    """SLSQP with finite-difference gradients on the same problem (runs in a child process)."""
    p = build_problem(cycle, targets, VEH, inserts, TransformOptions())

    def f(x):
        return float(p.cost(p.full(x, NP), NP))

    def g(x):
        return -p.inequalities(p.full(x, NP), NP)[0]

    def h(x):
        return p.equalities(p.full(x, NP), NP)

    lo = 1e-2 + p.options.margin_mps
    state = {"nit": 0, "ok_at": None, "x": p.x_start()}
    t0 = time.perf_counter()

    def cb(xk, *args) -> None:
        # stop at the first iterate that passes the same re-measured acceptance check as ours
        state["nit"] += 1
        state["x"] = np.array(xk)
        if check_result(p, p.full(xk, NP)).ok:
            state["ok_at"] = time.perf_counter() - t0
            raise StopIteration

    r = minimize(f, p.x_start(), method="SLSQP", bounds=[(lo, p.options.v_max_mps)] * p.free_idx.size,
                 constraints=[{"type": "ineq", "fun": g}, {"type": "eq", "fun": h}],
                 options={"maxiter": max_iter, "ftol": 1e-12}, callback=cb)
    dt = state["ok_at"] if state["ok_at"] is not None else time.perf_counter() - t0
    rep = check_result(p, p.full(state["x"] if state["ok_at"] is not None else r.x, NP))
    queue.put((dt, rep.ok, rep.max_abs_rel_dev, state["nit"]))


def scipy_baseline(cycle, targets, inserts, budget_s: float, max_iter: int):
    """(time [s], converged, max |rel dev|, iterations); a run past the budget is stopped and its
    time reported as the budget (a lower bound). SLSQP spends most of its time inside its
    Fortran QP solver, which cannot be interrupted, so it runs in a child process that the
    bench terminates at the deadline."""
    import multiprocessing as mp

    ctx = mp.get_context("fork")
    q = ctx.Queue()
    proc = ctx.Process(target=_slsqp_child, args=(cycle, targets, inserts, max_iter, q), daemon=True)
    t0 = time.perf_counter()
    proc.start()
    proc.join(budget_s)
    if proc.is_alive():
        proc.terminate()
        proc.join()
        return time.perf_counter() - t0, False, float("nan"), -1
    return q.get(timeout=5)


def max_erecup_at_4kw():
    """Largest E_recup with P_avg = 4 kW, P_max ≤ 40 kW and α, β, γ, modes kept (IPOPT maximisation)."""
    import casadi as ca

    from tasks.transform.nlp import ipopt_options
    from tasks.transform.problem import CA
    from tasks.vehicle import BRAKING

    nedc = library_cycle("nedc-1220")
    t = {**targets_from_cycle(nedc, VEH), "p_max_w": 40e3, "p_avg_w": 4000.0}
    p = build_problem(nedc, t, VEH)
    x = ca.MX.sym("x", p.free_idx.size)
    v = p.full(x, CA)
    gi, _ = p.inequalities(v, CA)
    h = p.equalities(v, CA)
    e0 = power_measures(VEH, nedc.speed_mps)["e_recup_j"]
    brk = [int(i) for i in np.flatnonzero(p.want == BRAKING)]
    f = ca.sum1(p.power(v, CA)[brk]) / e0 + 1e-6 * p.cost(v, CA)
    s = ca.nlpsol("maxE", "ipopt", {"x": x, "f": f, "g": ca.vertcat(gi, h)}, ipopt_options(p))
    ni, ne = gi.shape[0], h.shape[0]
    r = s(x0=p.x_start(), lbx=1e-2 + p.options.margin_mps, ubx=p.options.v_max_mps,
          lbg=np.r_[np.full(ni, -np.inf), np.zeros(ne)], ubg=np.zeros(ni + ne))
    vv = p.full(np.asarray(r["x"]).reshape(-1), NP)
    rep = check_result(p, vv)
    return power_measures(VEH, vv)["e_recup_j"], e0, s.stats()["return_status"], rep.ok


def objectives_side_by_side(quick: bool, repeats: int = 3) -> list[float]:
    """Issue 33: the new default objective (smooth, with its guards) against the old one (change) on every
    instance, interleaved in this process; the median of ``repeats`` solves each, and their ratio."""
    from tasks.quality import change

    hdr = (f"{'instance':40s} {'smooth s':>8s} {'change s':>8s} {'ratio':>6s} {'attempts':>8s} {'max|dev|':>9s} "
           f"{'‖Δ²v‖² ×':>8s} {'(change)':>8s}  guards")
    print(hdr)
    print("-" * len(hdr))
    ratios = []
    for name, c, t, ins in instances(quick):
        times: dict[str, list[float]] = {"smooth": [], "change": []}
        res = {}
        for _ in range(repeats):
            for obj in ("smooth", "change"):
                t0 = time.perf_counter()
                res[obj] = transform(c, t, VEH, inserts=ins, options={"cost": obj})
                times[obj].append(time.perf_counter() - t0)
        ts, tc = float(np.median(times["smooth"])), float(np.median(times["change"]))
        ratios.append(ts / tc)
        g = res["smooth"].extra.get("guards") or {}
        jr = {k: change(VEH, c.speed_mps, r.cycle.speed_mps)["jerk_ratio"] for k, r in res.items()}
        print(f"{name:40s} {ts:8.2f} {tc:8.2f} {ts / tc:6.2f} {g.get('attempts', '-')!s:>8s} "
              f"{res['smooth'].check.max_abs_rel_dev:9.1e} {jr['smooth']:8.2f} {jr['change']:8.2f}  "
              f"braking {str(g.get('braking', '-')).split(':')[0]}, peak {str(g.get('peak', '-')).split(':')[0]}",
              flush=True)
    print(f"new default / old default solve time: median {np.median(ratios):.2f}, max {max(ratios):.2f} "
          f"(medians of {repeats} interleaved solves per instance)")
    return ratios


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="the small instance and P1 only")
    ap.add_argument("--baseline-s", type=float, default=4.0,
                    help="time budget of each SLSQP run on the full-size instances [s]")
    ap.add_argument("--small-baseline-s", type=float, default=30.0,
                    help="time budget of SLSQP on the small instance, which it can finish [s]")
    ap.add_argument("--baseline-iter", type=int, default=200, help="SLSQP iteration cap")
    ap.add_argument("--plots", type=Path, default=ROOT / "out" / "transform", help="folder for the plots")
    ap.add_argument("--objectives-only", action="store_true",
                    help="only the new default objective against the old one (no SLSQP baseline)")
    args = ap.parse_args(argv)
    objectives_side_by_side(args.quick)
    if args.objectives_only:
        return 0
    budget = args.baseline_s
    args.plots.mkdir(parents=True, exist_ok=True)
    hdr = (f"{'instance':40s} {'n_free':>6s} {'ipopt it':>8s} {'ours s':>7s} {'cpu s':>6s} {'max|dev|':>9s} "
           f"{'modes':>5s} | {'SLSQP s':>8s} {'conv':>5s} {'its':>4s} {'max|dev|':>9s} | {'speed-up':>9s} | "
           f"{'3-step max|dev|':>15s} {'modes':>5s}")
    print(hdr)
    print("-" * len(hdr))
    ratios = []
    for i, (name, c, t, ins) in enumerate(instances(args.quick)):
        res = transform(c, t, VEH, inserts=ins)
        plot_transform(c, res.cycle, VEH, args.plots / f"instance{i}.png", title=name,
                       segments=res.extra.get("segments"))
        b_s, b_ok, b_dev, b_nit = scipy_baseline(c, t, ins, args.small_baseline_s if i == 0 else budget,
                                                 args.baseline_iter)
        ratio = b_s / res.solve_s
        ratios.append((ratio, b_ok))
        ts_dev, ts_modes = "-", "-"
        if set(t) <= {"alpha", "beta", "gamma"}:
            ts = transform(c, t, VEH, inserts=ins, method="three-step")
            ts_dev, ts_modes = f"{ts.check.max_abs_rel_dev:.1e}", str(ts.modes_kept)
        print(f"{name:40s} {res.n_free:6d} {res.iterations:8d} {res.solve_s:7.2f} {res.extra['cpu_s']:6.2f} "
              f"{res.check.max_abs_rel_dev:9.1e} {str(res.modes_kept):>5s} | {b_s:8.2f} {str(b_ok):>5s} {b_nit:4d} "
              f"{b_dev:9.1e} | {('≥' if not b_ok else ' ') + f'{ratio:.0f}x':>9s} | {ts_dev:>15s} {ts_modes:>5s}",
              flush=True)
    worst = min(r for r, _ in ratios)
    done = [r for r, ok in ratios if ok]
    print(f"\nspeed-up over SLSQP (finite differences): min {worst:.0f}x over all instances "
          f"(≥: SLSQP stopped unaccepted at its {budget:g} s budget); measured where SLSQP finished: "
          + (", ".join(f"{r:.0f}x" for r in done) if done else "none"))
    if not args.quick:
        e, e0, st, ok = max_erecup_at_4kw()
        print(f"P3 check: max E_recup with P_avg = 4.0 kW, P_max ≤ 40 kW, α β γ and modes kept = {e / 1e6:.4f} MJ "
              f"= {e / e0 - 1:+.1%} of NEDC's {e0 / 1e6:.4f} MJ ({st}, checked: {ok}); paper D's +20 % needs "
              f"{1.2 * e0 / 1e6:.4f} MJ (paper: 1.597 MJ)")
    print(f"plots: {args.plots}")
    return 0


if __name__ == "__main__":
    from _record import recorded  # noqa: E402  (bench/results/<bench>.json)

    with recorded(__file__):
        sys.exit(main())
