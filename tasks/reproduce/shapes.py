"""Paper D's shapes, checked: what the paper says of each transformed cycle, re-measured (issue 33).

Paper D prints the residuals of its transformations, and says in words what the shapes do: P1's
distance rises, FTP-75 → NEDC raises the traction speeds, NEDC → FTP-75 lowers them and is
smoother, the Fig. 5 equivalent is "much smoother". Each statement is a row here, decided by a
figure of :mod:`tasks.quality`, for the product's default objective. Beside them, every objective
on the three paper instances, and the test of why paper D's own ‖v̈‖² gives crawls when solved
to optimality but smooth near-copies in the paper: fmincon stopped after 30,000 function
evaluations, i.e. ⌊30000 / (n_free + 1)⌋ finite-difference gradients (the ``paper-d-budget``
objective: L-BFGS from the source, that many iterations).

Rows are returned as plain dicts of :class:`tasks.reproduce.rows.Row`'s fields (this module does
not import the page's row module).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from equicycle.units import KMH_PER_MPS
from tasks.quality import change, drivability

#: the paper's words, verbatim (dissertation text, paper D)
Q_P1_X = '"The total distance traveled, x_{tot} , is higher in \\tilde{v}" (paper D §6.1)'
Q_FTP_UP = ('"Since both α and β need to be raised in the transformation the vehicle speed in the traction region '
            'need to be raised" (paper D §6.2, Fig. 3)')
Q_NEDC_DOWN = ('"To fulfill the constraints the vehicle speed need to be reduced during the traction regions" '
               '(paper D §6.2, Fig. 4)')
Q_NEDC_SMOOTH = '"The driving cycle is smooth with fewer sharp edges compared to the NEDC." (paper D §6.2, Fig. 4)'
Q_FIG5_SMOOTH = ('"Compared to the generated driving cycle the equivalent driving cycle is much smoother" '
                 '(paper D §6.2, Fig. 5)')
Q_FMINCON = '"The maximum functions evaluations was set to 30000" (paper D §6)'
Q_COST = '"the optimization minimizes the jerk and thus gives a smooth driving cycle" (paper D §5.6)'
#: the paper's residuals [%] per instance (paper D §6.1–6.2)
PAPER_RES = {"P1": (1.3e-5, 9.6e-5, 0.02), "FTP-75 → NEDC": (3.5e-5, 2.8e-5, 0.0054),
             "NEDC → FTP-75": (1.6e-4, 1.3e-4, 2.8e-4)}
OBJECTIVES = ("smooth", "near", "change", "paper-d", "paper-d-budget")
#: a trace this much shorter than its input, or this much slower, is a crawl (never "holds")
CRAWL_FRACTION = 0.6


def _row(item: str, quantity: str, paper: str, quote: str, ours: str, verdict: str, why: str,
         kind: str = "qualitative", tol: str = "direction", files: list[str] | None = None) -> dict[str, Any]:
    return {"paper": "D", "item": item, "quantity": quantity, "paper_value": paper, "quote": quote, "ours": ours,
            "tolerance": tol, "kind": kind, "why": why, "verdict": verdict, "files": files or []}


def traction_change(veh: Any, v_in: np.ndarray, v_out: np.ndarray) -> dict[str, float]:
    """Raised / lowered traction samples (the input's modes) and the mean change of their speed [km/h]."""
    t = change(veh, v_in, v_out)["per_mode"]["traction"]
    return {"raised": t["raised"], "lowered": t["lowered"], "samples": t["samples"], "mean_kmh": t["mean_change_kmh"]}


def is_crawl(v_in: np.ndarray, v_out: np.ndarray) -> bool:
    """A trace that keeps < 60 % of its input's distance or of its mean positive speed."""
    a, b = drivability(v_in), drivability(v_out)
    return b["distance_km"] < CRAWL_FRACTION * a["distance_km"] or \
        b["mean_pos_speed_kmh"] < CRAWL_FRACTION * a["mean_pos_speed_kmh"]


def describe(veh: Any, v_in: np.ndarray, v_out: np.ndarray) -> str:
    c = change(veh, v_in, v_out)
    t, q = c["per_mode"]["traction"], drivability(v_out)
    return (f"{t['raised']} raised, {t['lowered']} lowered of {t['samples']} traction samples (mean "
            f"{t['mean_change_kmh']:+.1f} km/h); {q['distance_km']:.2f} km, mean pos. {q['mean_pos_speed_kmh']:.1f} km/h, "
            f"peak {q['peak_speed_kmh']:.1f} km/h; ‖Δ²v‖² × {c['jerk_ratio']:.2f} of the input's")


def direction_row(item: str, quote: str, veh: Any, v_in: np.ndarray, v_out: np.ndarray, up: bool,
                  peak_kmh: float | None = None, files: list[str] | None = None) -> dict[str, Any]:
    """Holds when the mean traction speed moves the paper's way and most traction samples do (and the peak, if given)."""
    t = traction_change(veh, v_in, v_out)
    ok = (t["mean_kmh"] > 0 and t["raised"] > t["lowered"]) if up else (t["mean_kmh"] < 0 and t["lowered"] > t["raised"])
    peak = float(v_out.max() * KMH_PER_MPS)
    if peak_kmh is not None:
        ok = ok and peak <= peak_kmh + 1e-6
    if is_crawl(v_in, v_out):
        ok = False
    want = "raised" if up else "lowered" + (f", peak ≤ {peak_kmh:g} km/h" if peak_kmh is not None else "")
    return _row(item, f"traction speeds {want}", "raised" if up else "reduced", quote, describe(veh, v_in, v_out),
                "holds" if ok else "does not hold",
                "the default objective (smooth); decided by the mean change of the input's traction samples and "
                "the majority of them" + ("; a crawl never holds" if is_crawl(v_in, v_out) else ""), files=files)


def smoother_row(item: str, quote: str, veh: Any, v_in: np.ndarray, v_out: np.ndarray,
                 files: list[str] | None = None) -> dict[str, Any]:
    ratio = change(veh, v_in, v_out)["jerk_ratio"]
    return _row(item, "‖Δ²v‖² of the equivalent / of the input", "< 1 (smoother)", quote, f"{ratio:.2f}",
                "holds" if ratio < 1 and not is_crawl(v_in, v_out) else "does not hold",
                "paper D's own cost ‖v̈‖² (second differences, Δt = 1 s) on both traces; the default objective",
                tol="< 1", files=files)


def p1_row(veh: Any, v_in: np.ndarray, v_out: np.ndarray, budget_x_km: float | None,
           files: list[str] | None = None) -> dict[str, Any]:
    x0, x1 = v_in.sum() / 1e3, v_out.sum() / 1e3
    why = ("the default objective (smooth) lowers x_tot: with α, β, γ fixed, the distance is free, and a smoother "
           "trace is a slower one; the direction is the objective's, not equivalence's")
    if budget_x_km is not None:
        why += (f". Paper D's ‖v̈‖² stopped as fmincon was (paper-d-budget) gives {budget_x_km:.3f} km, higher, as "
                "the paper says: the paper's x_tot is where its solver stopped")
    return _row("§6.1 P1 (Fig. 2)", "x_tot of ṽ against NEDC's [km]", "higher", Q_P1_X, f"{x0:.3f} → {x1:.3f}",
                "holds" if x1 > x0 else "does not hold", why, files=files)


def _solve(src: Any, tg: dict[str, float], veh: Any, inserts: list[Any], objective: str) -> tuple[Any, str, float]:
    from equicycle.errors import EquicycleError
    from tasks.transform import transform

    t0 = time.perf_counter()
    try:
        return transform(src, tg, veh, inserts=inserts, options={"cost": objective}), "", time.perf_counter() - t0
    except EquicycleError as exc:
        return None, f"{type(exc).__name__}: {exc}", time.perf_counter() - t0


def objective_table(veh: Any, instances: list[tuple[str, Any, dict[str, float], list[Any]]]
                    ) -> tuple[list[dict[str, Any]], dict[tuple[str, str], Any]]:
    """Every objective on every instance: status, distance, speed, peak, traction direction, braking, jerk,
    residual; and the solved cycles by (instance, objective)."""
    rows, cycles = [], {}
    for name, src, tg, ins in instances:
        for obj in OBJECTIVES:
            r, err, sec = _solve(src, tg, veh, ins, obj)
            if r is None:
                rows.append({"instance": name, "objective": obj, "status": err[:120]})
                continue
            cycles[(name, obj)] = r.cycle
            v0, v = src.speed_mps, r.cycle.speed_mps
            ch, q, t = change(veh, v0, v), drivability(v), traction_change(veh, v0, v)
            res = [abs(r.rel_dev.get(k, 0.0)) * 100 for k in ("alpha", "beta", "gamma")]
            g = r.extra.get("guards") or {}
            rows.append({"instance": name, "objective": obj,
                         "status": r.status + (" (crawl)" if is_crawl(v0, v) else ""),
                         "distance [km]": f"{q['distance_km']:.2f}", "mean pos. [km/h]": f"{q['mean_pos_speed_kmh']:.1f}",
                         "peak [km/h]": f"{q['peak_speed_kmh']:.1f}",
                         "traction ↑/↓": f"{t['raised']}/{t['lowered']}", "braking max |Δv| [km/h]":
                         f"{ch['braking_dv_max_kmh']:.1f}", "‖Δ²v‖² ratio": f"{ch['jerk_ratio']:.2f}",
                         "|residual| α, β, γ [%]": ", ".join(f"{x:.1e}" for x in res),
                         "iterations": r.iterations, "guards": "; ".join(
                             f"{k} {str(g[k]).split(':')[0]}" for k in ("braking", "peak") if k in g),
                         "solve [s]": f"{sec:.2f}"})
    return rows, cycles


def budget_rows(veh: Any, instances: list[tuple[str, Any, dict[str, float], list[Any]]]) -> tuple[list[dict[str, Any]],
                                                                                                 float | None]:
    """The hypothesis: paper D's solutions are fmincon's iterate after its evaluation budget, not the optimum."""
    out, p1_x = [], None
    for name, src, tg, ins in instances:
        rb, err_b, _ = _solve(src, tg, veh, ins, "paper-d-budget")
        rc, err_c, _ = _solve(src, tg, veh, ins, "paper-d")
        if rb is None or rc is None:
            out.append(_row(f"§6 {name}, fmincon's budget", "paper D's ‖v̈‖² stopped early", "—", Q_FMINCON,
                            (err_b or err_c)[:160], "does not hold", "the budgeted or the converged solve failed"))
            continue
        v0 = src.speed_mps
        xb, xc = rb.cycle.speed_mps.sum() / 1e3, rc.cycle.speed_mps.sum() / 1e3
        if name == "P1":
            p1_x = xb
        res = [abs(rb.rel_dev.get(k, 0.0)) * 100 for k in ("alpha", "beta", "gamma")]
        paper = PAPER_RES.get(name)
        near_copy = not is_crawl(v0, rb.cycle.speed_mps) and is_crawl(v0, rc.cycle.speed_mps)
        out.append(_row(
            f"§6 {name}, fmincon's budget", "paper D's ‖v̈‖²: stopped after the budget vs converged",
            "a smooth near-copy, residuals " + (", ".join(f"{x:g}" for x in paper) + " %" if paper else "—"),
            Q_FMINCON + "; " + Q_COST,
            f"{rb.iterations} L-BFGS iterations (30000 ÷ {rb.n_free + 1}): {xb:.2f} km, ‖Δ²v‖² × "
            f"{change(veh, v0, rb.cycle.speed_mps)['jerk_ratio']:.2f}, residuals {', '.join(f'{x:.1e}' for x in res)} %; "
            f"converged ({rc.iterations} it): {xc:.2f} km of {v0.sum() / 1e3:.2f}",
            "holds" if near_copy else "does not hold",
            "the hypothesis that the paper's shapes are fmincon's unconverged iterate: from the source, the budgeted "
            "solve stays a near-copy with residuals of the paper's order (10⁻⁵…10⁻² %), the converged one is a crawl",
            kind="qualitative", tol="near-copy vs crawl"))
    return out, p1_x


def mixed_fleet(wh: Any, veh: Any, tpm: Any) -> Any:
    """The sample fleet's Mixed category as the fleet reference: its chain, and its drives' median figures."""
    from tasks.categorise import categorise
    from tasks.markov.quality_ref import fleet_reference

    members = categorise(wh, None, None, veh, categories=["mixed"])["mixed"]
    speeds = [sp for _, sp in wh.iter_drive_speeds(None, drive_ids=members)]
    return fleet_reference(tpm, "mixed (sample fleet)", drives=speeds)


QUALITY_COLUMNS = (("jerk_sq_per_km", "‖Δ²v‖²/km [(m/s)²/km]", 2), ("jerk_rms_mps3", "RMS jerk [m/s³]", 3),
                   ("accel_peak_mps2", "peak acc. [m/s²]", 2), ("decel_peak_mps2", "peak dec. [m/s²]", 2),
                   ("sign_changes_per_km", "sign changes [1/km]", 2), ("rpa_mps2", "RPA [m/s²]", 3),
                   ("peak_speed_kmh", "peak [km/h]", 1))


def quality_table(veh: Any, pairs: list[tuple[str, Any, Any]], ref: Any | None) -> list[dict[str, Any]]:
    """One row per cycle (and its input beside it, ``cycle (input)``), and the fleet's median drive first."""
    from tasks.quality import quality, realism

    rows = []
    if ref is not None and ref.drivability:
        d = ref.drivability
        rows.append({"cycle": f"fleet: {ref.name}, median of {int(d['drives'])} drives",
                     **{lab: f"{d[k]:.{n}f}" for k, lab, n in QUALITY_COLUMNS},
                     "unseen states / transitions [%]": "0 / 0", "SAFD Hellinger [-]": "0"})
    for name, src, out in pairs:
        q = quality(veh, out, v_input=src, ref=ref)
        d, di = q["drivability"], q["input_drivability"]
        row = {"cycle": name, **{lab: f"{d[k]:.{n}f} ({di[k]:.{n}f})" for k, lab, n in QUALITY_COLUMNS}}
        if ref is not None:
            r, ri = q["realism"], realism(ref, src)
            row["unseen states / transitions [%]"] = (f"{100 * r['unseen_state_share']:.1f} / "
                                                      f"{100 * r['unseen_transition_share']:.1f} "
                                                      f"({100 * ri['unseen_state_share']:.1f} / "
                                                      f"{100 * ri['unseen_transition_share']:.1f})")
            row["SAFD Hellinger [-]"] = f"{r['safd_hellinger']:.3f} ({ri['safd_hellinger']:.3f})"
        rows.append(row)
    return rows
