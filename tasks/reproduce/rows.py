"""The dissertation's numbers, regenerated: one :class:`Row` per quantity, beside the paper's value.

Every row names its place in the dissertation (paper, section, table or figure) and its source:
either the paper's wording quoted verbatim (``quote`` in double quotes), or, where only the number
is at hand, ``number as restated in …`` with where it is restated (the dissertation itself is not
on this machine; METHOD.md and issue 21 restate it).

Kinds and verdicts:

- ``tight``: the paper prints a number for its own data, vehicle and definition; passes (``pass``)
  only within half a unit of the paper's last printed digit, else ``fails``. A residual row is tight
  with "≤ the paper's" (smaller is better).
- ``differs``: we differ by definition or data (another fleet, another objective); the verdict is
  ``differs`` and ``why`` says how. Never ``pass``.
- ``qualitative``: the paper's direction or observation on other data: ``holds`` / ``does not hold``.
- ``measured``: a measurement of this machine beside the paper's (paper B's link): ``measured``.

Every section takes ``quick`` and the run's :class:`Context` (figures, tables, delivered files).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from equicycle.units import KMH, KMH_PER_MPS
from tasks.reproduce import figures as F
from tasks.reproduce.row import (  # noqa: F401  (re-exported: `from tasks.reproduce.rows import Row` keeps working)
    RESTATED_ISSUE,
    RESTATED_METHOD,
    TITLE_B,
    TITLE_LINK,
    TITLE_RECUPERATION,
    Context,
    Row,
)

PAPER_D_VEHICLE = "paper-d"

# ----------------------------------------------------------------------------------- sources
#: the paper's wording, verbatim as issue 21 quotes it
Q_D63_POWER = '"E_recup = 1.33 MJ, the maximum power is P_max = 41.8 kW, and the average power is P_avg = 3.66 kW"'
Q_D62_FTP = ('"To fulfill the constraints the vehicle speed need to be reduced during the traction regions, as '
             'can be seen have been done in the figure"')
Q_C6_URBAN = '"0.03 %, 0.002 %, and 0.001 %"'
Q_C6_SHORT = '"0.008 %, 0.001 %, and 0.001 %"'
Q_C54 = ('step 1: "the speed points within the traction regions are altered iteratively"; step 2: "the speed '
         'points at the start or end of each traction region"; step 3: "keeping the average speed"')
Q_C_LONGER = '"the distance is somewhat higher in EqDC_mixed"'
Q_D_FIG5 = '"(332.0, 0.855, 0.111)"'
Q_D_P1_INEQ = '"1220 … additional 1220", then 2400'
def half_unit(printed: str) -> float:
    """Half a unit of the last printed digit of ``printed`` ("41.8" → 0.05, "333" → 0.5)."""
    s = printed.strip()
    if "e" in s.lower():
        mant, exp = s.lower().split("e")
        return half_unit(mant) * 10 ** int(exp)
    return 0.5 * 10 ** -(len(s.split(".")[1]) if "." in s else 0)


def tight(paper: str, item: str, quantity: str, printed: str, ours: float, quote: str,
          why: str = "same cycle, same vehicle, same definition", files: list[str] | None = None,
          exact: bool = False) -> Row:
    """Passes when |ours − paper| ≤ half a unit of the paper's last printed digit (``exact``: equal)."""
    pv = float(printed)
    tol = 0.0 if exact else half_unit(printed)
    ok = abs(float(ours) - pv) <= tol * (1 + 1e-12)
    return Row(paper, item, quantity, printed, quote, _num(ours), "= (exact)" if exact else f"±{tol:g}", "tight",
               why, "pass" if ok else "fails", files or [])


def _num(x: Any) -> Any:
    if isinstance(x, (float, np.floating)):
        return float(f"{float(x):.6g}")
    return x


def residual_row(paper: str, item: str, res: Any, paper_pct: tuple[float, float, float] | None, quote: str,
                 files: list[str] | None = None, extra_ok: bool = True, why: str = "") -> Row:
    """Tight "≤ the paper's" on each of |residual| α, β, γ [%], re-measured; modes and a_max kept too."""
    ours = [abs(float(res.rel_dev.get(k, 0.0))) * 100 for k in ("alpha", "beta", "gamma")]
    txt = ", ".join(f"{x:.2g}" for x in ours)
    if paper_pct is None:
        bound, pv = [1e-2] * 3, "10⁻⁵ … 10⁻² (all problems)"
    else:
        bound, pv = list(paper_pct), ", ".join(f"{x:g}" for x in paper_pct)
    ok = all(o <= b * (1 + 1e-9) for o, b in zip(ours, bound)) and res.modes_kept and res.a_max_ok and extra_ok
    why = (why + "; " if why else "") + (f"re-measured on the output; modes kept: {res.modes_kept}, a_max kept: "
                                         f"{res.a_max_ok}; {res.method}, {res.solver_status}")
    return Row(paper, item, "|residual| α, β, γ [%]", pv, quote, txt, "≤ the paper's, each", "tight", why,
               "pass" if ok else "fails", files or [])


# ------------------------------------------------------------------------------------- paper D
def paper_d(quick: bool, ctx: Context) -> list[Row]:
    """Paper D §6: NEDC's measures and power, FTP-75's measures, P1–P3 with residuals, Fig. 5, solve times."""
    from tasks.cycles import Cycle, library_cycle
    from tasks.measures import measure
    from tasks.transform import max_accel_segment, targets_from_cycle, transform
    from tasks.vehicle import load_vehicle

    veh = load_vehicle(PAPER_D_VEHICLE)
    nedc, ftp = library_cycle("nedc-1220"), library_cycle("ftp75")
    m, mf = measure(veh, nedc.speed_mps), measure(veh, ftp.speed_mps)
    src = RESTATED_METHOD.format("§3 (paper D §6's NEDC anchor)")
    rows = [tight("D", "§6 NEDC-1220", "α [m²/s²]", "317.1", m["alpha"], src),
            tight("D", "§6 NEDC-1220", "β [-]", "0.86", m["beta"], src),
            tight("D", "§6 NEDC-1220", "γ [m/s²]", "0.11", m["gamma"], src),
            tight("D", "§6 NEDC-1220", "idle samples", "333", m["idle_samples"], src, exact=True)]
    pw_why = ("P_k = (m a_k + F_res(v̄_k)) v̄_k with v̄_k = (v_k + v_{k−1})/2 and a_k = (v_k − v_{k−1})/Δt; "
              "E_recup = −Σ_braking P_k Δt (README, Power and recuperation)")
    rows += [tight("D", "§6.3 NEDC-1220 power", "P_avg [kW]", "3.66", m["p_avg_w"] / 1e3, Q_D63_POWER, pw_why),
             tight("D", "§6.3 NEDC-1220 power", "P_max [kW]", "41.8", m["p_max_w"] / 1e3, Q_D63_POWER, pw_why),
             tight("D", "§6.3 NEDC-1220 power", "E_recup [MJ]", "1.33", m["e_recup_j"] / 1e6, Q_D63_POWER,
                   pw_why + f"; {m['e_recup_j'] / 1.33e6 - 1:+.2%} from the paper: no discretisation tried (README) "
                   "reaches 1.33 together with 3.66 and 41.8 — the trapezoidal resistive power gives 1.3356, "
                   "negative power on every sample 1.3445, the resistance at v_k 1.3647")]
    fsrc = RESTATED_ISSUE.format("paper D, FTP-75: (223.3, 0.79, 0.15)")
    rows += [tight("D", "§6 FTP-75", "α [m²/s²]", "223.3", mf["alpha"], fsrc,
                   "the regulation's FTP-75 at 1 Hz, same vehicle; a miss here is the speed table's digits"),
             tight("D", "§6 FTP-75", "β [-]", "0.79", mf["beta"], fsrc),
             tight("D", "§6 FTP-75", "γ [m/s²]", "0.15", mf["gamma"], fsrc)]
    abg = targets_from_cycle(nedc, veh)
    # P1: 70 → 120 km/h at the normal maximum acceleration on [1072, 1088] s, α β γ kept
    seg = max_accel_segment(70 * KMH, 120 * KMH, 17)
    t0 = time.perf_counter()
    p1 = transform(nedc, abg, veh, inserts=[(seg, 1072.0)])
    solve = [time.perf_counter() - t0]
    f_p1 = ctx.data.add("p1-nedc-with-insert", Cycle("P1", p1.cycle.speed_mps, 1.0), "paper D P1 (NLP)")
    msrc = RESTATED_METHOD.format("§7 (paper D §6, P1)")
    rows += [tight("D", "P1 (Fig. 2)", "free variables", "870", p1.n_free, msrc,
                   "1220 samples − 333 idle − 17 inserted, as in the paper", exact=True),
             tight("D", "P1 (Fig. 2)", "equalities", "3", sum(k in p1.target for k in ("alpha", "beta", "gamma")),
                   msrc, "α, β, γ", exact=True),
             Row("D", "P1 (Fig. 2)", "inequalities", "2400", Q_D_P1_INEQ + " (as issue 21 quotes it)",
                 p1.extra.get("n_ineq"), "—", "differs",
                 "the paper counts one mode and one a_max row per sample (1220 + 1220; it prints 2400); ours "
                 "writes only the rows that touch a free variable (rows between fixed samples are constants)",
                 "differs"),
             residual_row("D", "P1 (Fig. 2)", p1, (1.3e-5, 9.6e-5, 0.02),
                          RESTATED_ISSUE.format("P1 (1.3·10⁻⁵, 9.6·10⁻⁵, 0.02) %"), f_p1)]
    ctx.figures["D2"] = (F.png(F.trace, nedc, p1.cycle, "P1: NEDC with 70 → 120 km/h inserted on [1072, 1088] s",
                               (1072, 1088)),
                         "Paper D Fig. 2: NEDC with a 70 → 120 km/h acceleration inserted; α, β, γ and every mode kept.")
    # P2: FTP-75 → NEDC, NEDC → FTP-75
    p2: dict[str, tuple[Any, Any, list[str]]] = {}
    for name, s, d, fig, key in (("P2 (Fig. 3)", ftp, nedc, "D3", "p2-ftp75-to-nedc"),
                                 ("P2 (Fig. 4)", nedc, ftp, "D4", "p2-nedc-to-ftp75")):
        t0 = time.perf_counter()
        res = transform(s, targets_from_cycle(d, veh), veh)
        solve.append(time.perf_counter() - t0)
        files = ctx.data.add(key, Cycle(key, res.cycle.speed_mps, 1.0), f"paper D {name} (NLP)")
        rows.append(residual_row("D", f"{name} {s.name} → {d.name}", res, None,
                                 RESTATED_METHOD.format("§7 (paper D §6, P2: 10⁻⁵…10⁻² %)"), files))
        ctx.figures[fig] = (F.png(F.trace, s, res.cycle, f"{s.name} → equivalent to {d.name}"),
                            f"Paper D Fig. {fig[1]}: {s.name} transformed to {d.name}'s α, β, γ.")
        p2[key] = (s, res, files)
    # P3: E_recup 1.597 MJ (the paper's +20 %), P_avg 4.0 kW, P_max ≤ 40 kW
    t0 = time.perf_counter()
    p3 = transform(nedc, {**abg, "e_recup_j": 1.597e6, "p_avg_w": 4000.0, "p_max_w": 40e3}, veh)
    solve.append(time.perf_counter() - t0)
    m3 = measure(veh, p3.cycle.speed_mps)
    f_p3 = ctx.data.add("p3-nedc-power", Cycle("P3", p3.cycle.speed_mps, 1.0), "paper D P3 (NLP)")
    p3src = RESTATED_METHOD.format("§7 (paper D §6, P3: P_max 38.81 kW, P_avg 4.000 kW, E_recup 1.597 MJ)")
    rows += [tight("D", "P3 (Fig. 6)", "P_avg [kW]", "4.000", m3["p_avg_w"] / 1e3, p3src, files=f_p3),
             tight("D", "P3 (Fig. 6)", "E_recup [MJ]", "1.597", m3["e_recup_j"] / 1e6, p3src,
                   f"the paper's target 1.597 MJ (its 1.33 + 20 %) asked directly: {1.597e6 / m['e_recup_j'] - 1:+.1%} "
                   "on our base", files=f_p3),
             Row("D", "P3 (Fig. 6)", "P_max [kW]", "38.81", p3src, _num(m3["p_max_w"] / 1e3), "≤ 40", "differs",
                 "the constraint is P_max ≤ 40 kW (it holds: "
                 f"{'yes' if m3['p_max_w'] <= 40e3 * (1 + 1e-7) else 'NO'}); where under it the optimum lands is "
                 "the objective's: ours (smooth) minimises ‖Δ²v‖² + 3·10⁻² Σ(v − v₀)² with the braking samples and the "
                 "peak held, the paper's ‖v̈‖² as far as fmincon went",
                 "differs", f_p3),
             residual_row("D", "P3 (Fig. 6)", p3, (0.006, 1.6e-6, 0.05),
                          RESTATED_ISSUE.format("P3 (0.006, 1.6·10⁻⁶, 0.05) %"), f_p3)]
    ctx.figures["D6"] = (F.png(F.trace, nedc, p3.cycle, "P3: E_recup 1.597 MJ, P_avg = 4.0 kW, P_max ≤ 40 kW"),
                         "Paper D Fig. 6: NEDC with raised recuperation energy, fixed average power, capped power.")
    # Fig. 5: a generated cycle transformed to NEDC
    rows += _fig5(quick, ctx, veh, nedc, abg, solve)
    rows += _shapes(ctx, veh, nedc, ftp, abg, seg, p1, p2)
    rows.append(Row("D", "§6 solve times", "seconds per problem", "60–120 (fmincon)",
                    RESTATED_METHOD.format("§7 (\"1–2 minutes per problem on a 2.66 GHz quad-core\")"),
                    f"{max(solve):.2f} (max of {len(solve)})", "faster", "qualitative",
                    "CasADi's exact derivatives + IPOPT against fmincon with 30,000 evaluations, on a shared 2-core "
                    "machine", "holds" if max(solve) < 60 else "does not hold"))
    return rows


def _shapes(ctx: Context, veh: Any, nedc: Any, ftp: Any, abg: dict[str, float], seg: Any,
            p1: Any, p2: dict[str, tuple[Any, Any, list[str]]]) -> list[Row]:
    """Paper D's words on the shapes, re-measured (tasks.reproduce.shapes), every objective side by side."""
    from tasks.reproduce import shapes as S
    from tasks.transform import targets_from_cycle

    instances = [("P1", nedc, abg, [(seg, 1072.0)]), ("FTP-75 → NEDC", ftp, abg, []),
                 ("NEDC → FTP-75", nedc, targets_from_cycle(ftp, veh), [])]
    budget, p1_x = S.budget_rows(veh, instances)
    (f_src, f_res, f_files), (n_src, n_res, n_files) = p2["p2-ftp75-to-nedc"], p2["p2-nedc-to-ftp75"]
    out = [S.p1_row(veh, nedc.speed_mps, p1.cycle.speed_mps, p1_x),
           S.direction_row("§6.2 FTP-75 → NEDC (Fig. 3)", S.Q_FTP_UP, veh, f_src.speed_mps, f_res.cycle.speed_mps,
                           up=True, files=f_files),
           S.direction_row("§6.2 NEDC → FTP-75 (Fig. 4)", S.Q_NEDC_DOWN, veh, n_src.speed_mps, n_res.cycle.speed_mps,
                           up=False, peak_kmh=120.0, files=n_files),
           S.smoother_row("§6.2 NEDC → FTP-75 (Fig. 4)", S.Q_NEDC_SMOOTH, veh, n_src.speed_mps, n_res.cycle.speed_mps,
                          files=n_files)]
    if "fig5_pair" in ctx.notes:
        cand, eq, files = ctx.notes["fig5_pair"]
        out.append(S.smoother_row("§6.2 Fig. 5", S.Q_FIG5_SMOOTH, veh, cand.speed_mps, eq.cycle.speed_mps, files))
    ref = S.mixed_fleet(ctx.notes["fleet"], veh, ctx.notes["mixed_tpm"]) if "mixed_tpm" in ctx.notes else None
    pairs = [("P1 (NEDC + insert)", nedc.speed_mps, p1.cycle.speed_mps),
             ("P2 FTP-75 → NEDC", f_src.speed_mps, f_res.cycle.speed_mps),
             ("P2 NEDC → FTP-75", n_src.speed_mps, n_res.cycle.speed_mps)]
    if "fig5_pair" in ctx.notes:
        c5, e5, _ = ctx.notes["fig5_pair"]
        pairs.append(("Fig. 5 equivalent", c5.speed_mps, e5.cycle.speed_mps))
    ctx.tables["D-quality"] = (S.quality_table(veh, pairs, ref), "Paper D's delivered cycles, cycle quality "
                               "(tasks.quality; docs: quality): each figure of the cycle, its input's in "
                               "brackets, against the sample fleet's Mixed category (its median drive first)")
    table, cycles = S.objective_table(veh, instances)
    if ("NEDC → FTP-75", "paper-d-budget") in cycles and ("NEDC → FTP-75", "paper-d") in cycles:
        ctx.figures["D4"] = (F.png(F.trace, nedc, n_res.cycle, "NEDC → equivalent to FTP-75, by objective",
                                   labels=("smooth (default)", "paper D's ‖v̈‖², fmincon's budget"),
                                   also=cycles[("NEDC → FTP-75", "paper-d-budget")],
                                   extra=(cycles[("NEDC → FTP-75", "paper-d")], "paper D's ‖v̈‖², converged")),
                             "Paper D Fig. 4: NEDC transformed to FTP-75's α, β, γ — the default objective (red), "
                             "paper D's ‖v̈‖² stopped after fmincon's budget (blue dashed), and solved to optimality "
                             "(green dotted: a crawl).")
    ctx.tables["D-objectives"] = (table, "Paper D §6, every objective of the product on the three paper instances "
                                  "(smooth is the default; paper-d is the paper's ‖v̈‖² solved to optimality, "
                                  "paper-d-budget the same stopped after fmincon's 30,000 evaluations)")
    crawl = [r for r in table if r["instance"] == "NEDC → FTP-75" and r["objective"] == "paper-d"]
    if crawl and "distance [km]" in crawl[0]:
        c = crawl[0]
        out.append(S._row("§6.2 NEDC → FTP-75, paper D's ‖v̈‖² to optimality", "what it delivers", "a smooth "
                          "near-copy", S.Q_COST, f"{c['distance [km]']} km at a mean positive speed of "
                          f"{c['mean pos. [km/h]']} km/h (NEDC: 11.03 km, 44.8 km/h)", "does not hold",
                          "a crawl meets α, β, γ and every mode: plain ‖v̈‖² is smallest for a slow, flat trace, so "
                          "its optimum is not the paper's shape; the paper's is the early iterate (rows below)"))
    ctx.notes.pop("fig5_pair", None)
    ctx.notes.pop("mixed_tpm", None)
    return [Row(**d) for d in out + budget]


def _fig5(quick: bool, ctx: Context, veh: Any, nedc: Any, abg: dict[str, float], solve: list[float]) -> list[Row]:
    """Paper D Fig. 5: a Markov-generated cycle near (332.0, 0.855, 0.111) transformed to NEDC."""
    from tasks.categorise.step import stage_tpm
    from tasks.cycles import Cycle
    from tasks.markov.step import generate_candidates
    from tasks.measures import measure
    from tasks.transform import transform

    wh = ctx.notes["fleet"]
    tpm = stage_tpm(wh, "mixed", vehicle=veh).tpm
    ctx.notes["mixed_tpm"] = tpm
    want = (332.0, 0.855, 0.111)
    gen = generate_candidates(tpm, want, veh, psi=(0.02, 0.01, 0.05), duration_s=1000.0, n=1, seed=5,
                              time_budget_s=20.0, partial_ok=True)
    if not gen.candidates:
        gen = generate_candidates(tpm, want, veh, psi=(0.06, 0.04, 0.24), duration_s=1000.0, n=1, seed=5)
    cand = Cycle("Fig. 5 generated", gen.candidates[0].cycle.speed_mps, 1.0)
    mc = measure(veh, cand.speed_mps)
    t0 = time.perf_counter()
    eq = transform(cand, abg, veh)
    solve.append(time.perf_counter() - t0)
    f_c = ctx.data.add("fig5-generated", cand, "paper D Fig. 5: the generated cycle")
    f_e = ctx.data.add("fig5-equivalent-nlp", Cycle("Fig. 5 equivalent", eq.cycle.speed_mps, 1.0),
                       "paper D Fig. 5: its NEDC equivalent (NLP)")
    ctx.notes["fig5_pair"] = (cand, eq, f_e)
    ctx.figures["D5"] = (F.png(F.trace, cand, eq.cycle, "Fig. 5: a generated (mixed) cycle → equivalent to NEDC"),
                         "Paper D Fig. 5: a Markov-generated cycle (ours from the sample fleet's Mixed chain) "
                         "transformed to NEDC's α, β, γ.")
    ours = f"({mc['alpha']:.1f}, {mc['beta']:.3f}, {mc['gamma']:.3f})"
    return [Row("D", "Fig. 5 generated cycle", "(α, β, γ)", "(332.0, 0.855, 0.111)", Q_D_FIG5 + " (as issue 21 "
                "quotes it)", ours, "—", "differs", "generated from the sample fleet's Mixed chain, selected within ψ = "
                f"(2, 1, 5) % of the paper's values where found ({len(cand.speed_mps)} s); the paper's is of its own "
                "fleet", "differs", f_c),
            residual_row("D", "Fig. 5 → NEDC", eq, None, RESTATED_METHOD.format("§7 (paper D §6, P2: 10⁻⁵…10⁻² %)"),
                         f_e)]


# ------------------------------------------------------------------------------------- paper C
#: the paper's candidate lengths [km] (issue 21: 10.05 Mixed, 5.47 Urban, 3.77 Short)
PAPER_CDC_KM = {"mixed": "10.05", "urban": "5.47", "short": "3.77"}
#: the category windows on the mean positive speed [km/h] (METHOD §4); Short is by distance (≤ 14 km)
CATEGORY_SPEED_KMH = {"mixed": (40.0, 72.0), "urban": (0.0, 40.0), "short": (None, None)}
#: paper C §6's three-step residuals α, β, γ [%] per category
PAPER_THREE_STEP = {"mixed": ((0.06, 0.003, 0.001), RESTATED_ISSUE.format("paper C §6, Mixed: 0.06 / 0.003 / "
                                                                          "0.001 %")),
                    "urban": ((0.03, 0.002, 0.001), Q_C6_URBAN), "short": ((0.008, 0.001, 0.001), Q_C6_SHORT)}
#: the paper's candidate deviations |1 − θ/θ′| for α, β, γ [%] (as the earlier rows restated them)
PAPER_CANDIDATE_DEV = {"mixed": (4, 1, 17), "urban": (1, 1, 11), "short": (1, 1, 21)}
#: Table 4's rows: (key, label, the paper's NEDC value, its source)
TABLE4_ROWS = (("distance_km", "Distance [km]", "11.01"), ("mean_pos_speed_kmh", "Mean pos. vel. [km/h]", "44.66"),
               ("std_speed_kmh", "Std. vel. [km/h]", "31.03"), ("mean_pos_accel", "Mean pos. acc. [m/s²]", "0.59"),
               ("std_accel", "Std. acc. [m/s²]", "0.43"), ("idle_pct", "Idle [%]", "27.0"),
               ("mtf", "F̄_air, F̄_roll, F̄_m [J/m]", "176, 175, 178"))
T4_SRC = ("numbers as restated in the earlier reproduce rows and issue 21 (paper C Table 4, NEDC column; "
          "std. acc. 0.43 from issue 21)")


def _fleet(tmp: Path) -> tuple[Any, Any]:
    """A warehouse with the shipped sample fleet, its statistics and categories, under ``tmp``."""
    from equicycle.paths import SAMPLE_DIR
    from tasks.categorise import categorise_and_store, compute_drive_stats
    from tasks.ingest.step import ingest
    from tasks.ingest.warehouse import Warehouse

    root = tmp / "warehouse"
    ingest([SAMPLE_DIR / "cmap"], SAMPLE_DIR / "profiles" / "cmap.yaml", root, progress=False)
    wh = Warehouse(root)
    compute_drive_stats(wh, PAPER_D_VEHICLE)
    return wh, categorise_and_store(wh, None, None, PAPER_D_VEHICLE)


def _t4(c: Any, veh: Any) -> dict[str, Any]:
    from tasks.measures import measure

    m = measure(veh, c.speed_mps, c.dt_s)
    return {"distance_km": m["distance_m"] / 1e3, "mean_pos_speed_kmh": m["mean_pos_speed_mps"] * KMH_PER_MPS,
            "std_speed_kmh": m["std_speed_mps"] * KMH_PER_MPS, "mean_pos_accel": m["mean_pos_accel_mps2"],
            "std_accel": m["std_accel_mps2"], "idle_pct": 100 * m["idle_share"],
            "mtf": (m["mtf_air_n"], m["mtf_roll_n"], m["mtf_m_n"]), "_m": m}


def _fmt_t4(key: str, v: Any) -> str:
    if key == "mtf":
        return ", ".join(f"{x:.1f}" for x in v)
    return f"{v:.2f}" if key in ("distance_km", "mean_pos_speed_kmh", "std_speed_kmh", "mean_pos_accel",
                                 "std_accel") else f"{v:.1f}"


def candidate(wh: Any, cat: str, veh: Any, targets: dict[str, float], seed: int = 1) -> Any:
    """A candidate of the paper's length (±2 %) inside its category, with |1 − β/β′| ≤ 1.2 % like the paper's."""
    from tasks.categorise.step import stage_tpm
    from tasks.cycles import Cycle
    from tasks.markov.select import Criteria
    from tasks.markov.step import generate_candidates

    km = float(PAPER_CDC_KM[cat])
    lo, hi = CATEGORY_SPEED_KMH[cat]
    crit = Criteria(distance_m=(km * 980, km * 1020),
                    mean_pos_speed_mps=(None if lo is None else lo / KMH_PER_MPS + 1e-9,
                                        None if hi is None else hi / KMH_PER_MPS))
    tpm = stage_tpm(wh, cat, vehicle=veh).tpm
    # the duration at which the category's chain covers the paper's length at its drives' mean speed (the
    # samples' mean speed, idle included, from the TPM's occupancy); a chain runs on to its next standstill
    occ = np.asarray(tpm.occupancy(), dtype=float)
    v_mean = float(occ @ tpm.speed_of(np.arange(tpm.n_states)) / occ.sum())
    last = None
    for dur in (km * 1000 / v_mean * f for f in (1.0, 0.8, 1.25)):
        try:
            gen = generate_candidates(tpm, targets, veh, psi=(0.06, 0.012, 0.24), duration_s=dur, n=1, seed=seed,
                                      criteria=crit, time_budget_s=30.0)
            c = gen.candidates[0]
            return Cycle(f"CDC {cat}", c.cycle.speed_mps, c.cycle.dt_s), c
        except Exception as exc:  # no candidate at this duration: try a longer chain
            last = exc
    raise RuntimeError(f"no {cat} candidate of {km} km: {last}")


def paper_c(quick: bool, ctx: Context) -> list[Row]:
    """Paper C: categories, a TPM, candidates of the paper's lengths and their equivalents (NLP, the paper's
    three-step, our three-step-shape), Table 4 like for like, Figs. 1–2, 7, 10–14, the fuel study."""
    from tasks.categorise.plots import plot_occupancy
    from tasks.categorise.step import stage_tpm
    from tasks.cycles import Cycle, library_cycle
    from tasks.report.figures import fig_speed_accel
    from tasks.transform import targets_from_cycle, transform
    from tasks.transform.three_step_paper import change_report
    from tasks.vehicle import load_vehicle

    veh = load_vehicle(PAPER_D_VEHICLE)
    nedc = library_cycle("nedc-1220")
    wh, cats = ctx.notes["fleet"], ctx.notes["categories"]
    rows: list[Row] = []
    counts = {c["category"]: c["n_drives"] for c in cats["categories"]}
    total = sum(counts.get(c, 0) for c in ("urban", "mixed", "highway"))
    for group in (("urban", "mixed", "highway"), ("short", "medium", "long")):
        rows.append(Row("C", "Tables 2–3 categories", " / ".join(group) + " [drives]", "466 drives (western Sweden)",
                        RESTATED_METHOD.format("§4"), " / ".join(str(counts.get(c, 0)) for c in group) + f" of {total}",
                        "—", "differs", "the shipped CMAP sample (Chicago, 2007) instead of the paper's fleet: the "
                        "split is the fleet's own", "differs"))
    # Figs. 1–2: NEDC and a fleet drive with their traction regions
    drive_id, dv = max(((i, v) for i, v in wh.iter_drive_speeds()), key=lambda iv: len(iv[1]) if len(iv[1]) < 1500 else 0)
    drive = Cycle(f"fleet drive {drive_id}", dv, 1.0)
    ctx.figures["C1"] = (F.png(F.traction_regions, nedc, veh, "NEDC-1220 with its traction regions"),
                         "Paper C Fig. 1: NEDC with its traction regions shaded (traction: v_k > v_coast(v_{k−1})).")
    ctx.figures["C2"] = (F.png(F.traction_regions, drive, veh, f"a fleet drive ({drive_id}) with its traction regions"),
                         "Paper C Fig. 2: a drive of the sample fleet with its traction regions shaded.")
    tpm_png = ctx.out / "data" / "fig10.png"
    tpm_png.parent.mkdir(parents=True, exist_ok=True)
    plot_occupancy(stage_tpm(wh, "urban", vehicle=veh).tpm, tpm_png,
                   title="urban TPM: samples per (speed, acceleration) state")
    ctx.figures["C10"] = (tpm_png.read_bytes(), "Paper C Fig. 10: the transition probability matrix of a category "
                          "(here the occupancy of its states, urban).")
    tpm_png.unlink()
    targets = targets_from_cycle(nedc, veh)
    t4 = {"NEDC": _t4(nedc, veh)}
    t4_three: dict[str, Any] = {}
    sa, pairs = [], []
    for cat in ("mixed", "urban", "short"):
        cand, gen = candidate(wh, cat, veh, targets)
        f_c = ctx.data.add(f"cdc-{cat}", cand, f"paper C {cat} candidate (CDC)")
        eq = transform(cand, targets, veh)
        e = Cycle(f"EqDC {cat}", eq.cycle.speed_mps, 1.0)
        f_e = ctx.data.add(f"eqdc-{cat}-nlp", e, f"paper C {cat} equivalent (NLP, paper D)")
        three = transform(cand, targets, veh, method="three-step")
        e3 = Cycle(f"EqDC {cat} (three-step)", three.cycle.speed_mps, 1.0)
        f_3 = ctx.data.add(f"eqdc-{cat}-three-step", e3, f"paper C {cat} equivalent (paper C §5.4 three-step)")
        shape = transform(cand, targets, veh, method="three-step-shape")
        f_s = ctx.data.add(f"eqdc-{cat}-three-step-shape", Cycle(f"EqDC {cat} (three-step-shape)",
                                                                 shape.cycle.speed_mps, 1.0),
                           f"{cat} equivalent (ours: three-step-shape)")
        dev = [abs(float(gen.rel_dev[k])) * 100 for k in ("alpha", "beta", "gamma")]
        mc = t4_c = _t4(cand, veh)
        lo, hi = CATEGORY_SPEED_KMH[cat]
        inside = (mc["distance_km"] <= 14.0) if cat == "short" else (lo < mc["mean_pos_speed_kmh"] <= hi)
        rows.append(Row("C", f"Table 4 CDC {cat}", "distance [km], inside its category", PAPER_CDC_KM[cat],
                        RESTATED_ISSUE.format(f"paper C Table 4, CDC_{cat}: {PAPER_CDC_KM[cat]} km"),
                        f"{mc['distance_km']:.2f}, {'inside' if inside else 'OUTSIDE'} ({cat}: "
                        + ("x_tot ≤ 14 km" if cat == "short" else f"{lo:g} < v̄_pos ≤ {hi:g} km/h") + ")",
                        "±2 % by construction", "qualitative", "generated from the sample fleet's chain of the "
                        "category, selected at the paper's length (±2 %), |1 − β/β′| ≤ 1.2 %", "holds" if inside and
                        abs(mc["distance_km"] / float(PAPER_CDC_KM[cat]) - 1) <= 0.02 else "does not hold", f_c))
        rows.append(Row("C", f"Table 4 CDC {cat}", "|1 − θ/θ′| α, β, γ [%]", str(PAPER_CANDIDATE_DEV[cat]),
                        "numbers as restated in the earlier reproduce rows (paper C Table 4 / Figs. 12–14)",
                        ", ".join(f"{d:.1f}" for d in dev), "within ψ = 6, 1.2, 24 %", "differs",
                        "the paper's candidate is of its own fleet; ours is selected with ψ_β = 1.2 % (paper: 4 %), "
                        "near the paper's own 1 %", "differs", f_c))
        paper_pct, quote = PAPER_THREE_STEP[cat]
        rows.append(residual_row("C", f"Table 4 EqDC {cat} (NLP)", eq, paper_pct, quote, f_e,
                                 why="paper D's NLP on the same candidate, against paper C's three-step residuals"))
        ch = change_report(veh, cand.speed_mps, three.cycle.speed_mps)
        stall = three.extra.get("stalls") or {}
        stall_txt = "; ".join(
            f"{k} stalls at {v['deviation'] * 100:+.2g} % ({'no root in its range' if not v['bracketed'] else 'root found, undone by the other steps'}; {v['n_clipped']} samples on their bounds, first {v['clipped_samples'][:8]}"
            + ((f"; with every run's end point at its floor γ would still be {v['gamma_floor_deviation'] * 100:+.2g} % "
                "from γ′: the braking samples between the runs, held, pin it — unreachable by traction speeds alone"
                if v["gamma_floor_deviation"] > 0 else
                f"; the floor of γ (every run's end point as low as its braking sample allows) is "
                f"{v['gamma_floor_deviation'] * 100:+.2g} % from γ′, so γ′ is within reach of step 2 alone: the "
                "steps undo each other (step 1's β scaling raises γ and α; steps 2–3 move β back)")
               if "gamma_floor_deviation" in v else "")
            + ")" for k, v in stall.items())
        rows.append(residual_row(
            "C", f"§5.4 three-step (paper's) on CDC {cat}", three, paper_pct, quote, f_3,
            extra_ok=ch["moved"]["braking"] == 0,
            why=(f"{three.iterations} passes, {three.solve_s:.2f} s, ε = {three.extra.get('epsilon'):g}; moved: "
                 f"{ch['moved']['traction']} of {ch['of']['traction']} traction, {ch['moved']['braking']} of "
                 f"{ch['of']['braking']} braking, {ch['moved']['coasting']} coasting; largest change "
                 f"{ch['max_change_kmh']:.1f} km/h; peak acc. {ch['peak_accel_mps2'][0]:.2f} → "
                 f"{ch['peak_accel_mps2'][1]:.2f} m/s², peak dec. {ch['peak_decel_mps2'][0]:.2f} → "
                 f"{ch['peak_decel_mps2'][1]:.2f} m/s²" + (f"; {stall_txt}" if stall_txt else ""))))
        rows.append(Row("C", f"§5.4 three-step (paper's) on CDC {cat}", "braking samples moved", "0",
                        Q_C54 + " (as issue 21 quotes it)", ch["moved"]["braking"], "= 0", "tight",
                        "only traction-region speed points change, as the paper's steps say", "pass" if
                        ch["moved"]["braking"] == 0 else "fails", f_3))
        chs = change_report(veh, cand.speed_mps, shape.cycle.speed_mps)
        worst_s = max(abs(float(d)) for d in shape.rel_dev.values()) * 100
        rows.append(Row("C", f"three-step-shape (ours) on CDC {cat}", "max |residual| [%], braking moved",
                        "— (not the paper's method)", "ours: the mode-keeping variant (README)",
                        f"{worst_s:.1g}, {chs['moved']['braking']} of {chs['of']['braking']} braking", "—", "differs",
                        f"reshapes the braking runs instead of the traction regions: largest change "
                        f"{chs['max_change_kmh']:.1f} km/h, peak dec. {chs['peak_decel_mps2'][0]:.2f} → "
                        f"{chs['peak_decel_mps2'][1]:.2f} m/s²; modes kept: {shape.modes_kept}", "differs", f_s))
        t4[f"CDC {cat}"], t4[f"EqDC {cat}"] = t4_c, _t4(e, veh)
        t4_three[f"EqDC {cat} (three-step)"] = _t4(e3, veh)
        me = t4[f"EqDC {cat}"]
        longer = me["distance_km"] > mc["distance_km"]
        faster = me["mean_pos_speed_kmh"] > mc["mean_pos_speed_kmh"]
        rows.append(Row("C", f"Table 4 EqDC vs CDC {cat}", "equivalent longer and faster than its candidate",
                        "longer, faster", Q_C_LONGER + " (paper C Table 4 discussion, as issue 21 quotes it)",
                        f"{me['distance_km'] - mc['distance_km']:+.2f} km, "
                        f"{me['mean_pos_speed_kmh'] - mc['mean_pos_speed_kmh']:+.2f} km/h (NLP)", "both > 0",
                        "qualitative", "NEDC's α, β, γ against the candidate's decide the direction: the NLP keeps the "
                        "samples and modes, so the distance moves with the speeds it needs", "holds" if longer and faster
                        else "does not hold", f_e))
        sa += [(cat, "candidate", cand.speed_mps, 1.0), (cat, "equivalent", e.speed_mps, 1.0)]
        pairs.append((cat, cand, e, e3))
    ctx.figures["C11"] = (fig_speed_accel(sa), "Paper C Fig. 11: speed and acceleration of the generated cycles "
                          "against a_max(v).")
    for i, (cat, cand, e, e3) in enumerate(pairs):
        ctx.figures[f"C1{2 + i}"] = (F.png(F.trace, cand, e, f"{cat}: candidate and its NEDC equivalents", also=e3,
                                           labels=("EqDC (NLP)", "EqDC (paper's three-step)")),
                                     f"Paper C Fig. {12 + i}: a {cat} candidate (CDC) and its equivalent (EqDC), by paper "
                                     "D's NLP and by paper C §5.4's three-step method.")
    # Table 4, 7 rows × 7 columns, the paper's value beside ours where restated
    paper_cells = {"NEDC": {k: p for k, _, p in TABLE4_ROWS}}
    for cat in ("mixed", "urban", "short"):
        paper_cells[f"CDC {cat}"] = {"distance_km": PAPER_CDC_KM[cat]}
        paper_cells[f"EqDC {cat}"] = {"mtf": "176, 175, 178"}
    cols = ["NEDC"] + [f"{k} {c}" for c in ("mixed", "urban", "short") for k in ("CDC", "EqDC")]
    table = []
    for key, label, _ in TABLE4_ROWS:
        r = {"row": label}
        for col in cols:
            pv = paper_cells.get(col, {}).get(key)
            r[col] = _fmt_t4(key, t4[col][key]) + (f" (paper {pv})" if pv else "")
        table.append(r)
    ctx.tables["Table 4"] = (table, "Paper C Table 4, like for like: NEDC, each category's candidate (CDC) and its "
                             "equivalent by paper D's NLP (EqDC); ours, with the paper's value in brackets where it is "
                             "restated here (" + T4_SRC + "); other cells of the paper's are not on this machine.")
    table3 = []
    for key, label, _ in TABLE4_ROWS:
        r = {"row": label}
        for col, v in t4_three.items():
            r[col] = _fmt_t4(key, v[key])
        table3.append(r)
    ctx.tables["Table 4b"] = (table3, "Paper C Table 4, the equivalents by paper C §5.4's three-step method (ours, "
                              "as the method reached them; see the three-step rows).")
    m = t4["NEDC"]
    for key, label, printed in TABLE4_ROWS:
        if key == "mtf":
            for j, (nm, pv) in enumerate(zip(("F̄_air", "F̄_roll", "F̄_m"), printed.split(", "))):
                rows.append(tight("C", "Table 4 NEDC", f"{nm} [J/m]", pv, m["mtf"][j], T4_SRC,
                                  "the regulation's NEDC at 1 Hz, the paper's vehicle"))
        else:
            rows.append(tight("C", "Table 4 NEDC", label, printed, m[key], T4_SRC,
                              "the regulation's NEDC at 1 Hz, the paper's vehicle; a miss is the NEDC table's or the "
                              "statistic's discretisation (std over all 1220 samples, backward-difference a)"))
    rows += _fuel(quick, ctx, veh)
    # the three-step method far from its target
    ftp = library_cycle("ftp75")
    res, nlp = transform(ftp, targets, veh, method="three-step"), transform(ftp, targets, veh)
    worst, worst_nlp = (max(abs(float(d)) for d in r.rel_dev.values()) * 100 for r in (res, nlp))
    rows.append(Row("C", "§5.4 three-step FTP-75 → NEDC", "max |residual| [%]: three-step / NLP",
                    "— (paper D replaced the method for targets far from the cycle)", "no number in the paper",
                    f"{worst:.2g} / {worst_nlp:.1g}", "three-step > NLP", "qualitative",
                    f"FTP-75's γ is 36 % above NEDC's: the paper's three steps stall ({res.solver_status} after "
                    f"{res.iterations} passes), the NLP meets every target", "holds" if worst > worst_nlp else
                    "does not hold"))
    return rows


def _fuel(quick: bool, ctx: Context, veh: Any) -> list[Row]:
    """Paper C §4's fuel study on the simulated rig, with a look at why the total MTF predicts here."""
    from tasks.categorise.step import stage_tpm
    from tasks.studies.fuel_mtf import fuel_study, markov_study_cycles

    wh = ctx.notes["fleet"]
    n = 16 if quick else 100  # as in the paper: cycles of the Short category's chain
    cycles, _ = markov_study_cycles(stage_tpm(wh, "short", vehicle=veh).tpm, n, 0, veh, 600.0)
    study = fuel_study(cycles, veh, seed=0, out_dir=ctx.out / "data" / "fuel-study")
    s = study.summary
    comp = np.asarray([[r[k] for k in ("mtf_air_n", "mtf_roll_n", "mtf_m_n")] for r in study.rows])
    tot = np.asarray([r["mtf_total_n"] for r in study.rows])
    fuel = np.asarray([r["fuel_g_per_km"] for r in study.rows])
    cc = np.corrcoef(np.c_[comp, tot, fuel].T)
    share = comp.std(axis=0) / tot.std()
    reason = (f"over our {len(tot)} cycles the components move together: corr(F̄_air, F̄_m) = {cc[0, 2]:.2f}, "
              f"corr(F̄_air, F̄_roll) = {cc[0, 1]:.2f}, corr(F̄_roll, F̄_m) = {cc[1, 2]:.2f}; the total's spread is "
              f"{share[2]:.0%} F̄_m's, {share[0]:.0%} F̄_air's (std ratios), and corr(total, fuel) = {cc[3, 4]:.2f}. "
              "When the components are this collinear the total carries the same information, so its r² comes near "
              "the components'. The paper's cycle set is not restated here, so whether its components were less "
              "collinear cannot be checked; the simulated engine (an efficiency map of speed and torque) is "
              "the other difference")
    ctx.notes["fuel_reason"] = reason
    why = (f"{s['n_fit']} fit, {s['n_validate']} validated, {s['n_dropped']} dropped (the powertrain could not follow); "
           "Short cycles of the sample fleet on a simulated engine: the direction is what must hold. " + reason)
    files = [str(Path(p).relative_to(ctx.out)) for p in (s.get("rows_csv"), s.get("plot")) if p]
    rows = [Row("C", "§4 fuel study (Figs. 7–8)", "r² components / total", "0.68 / 0.09", RESTATED_METHOD.format("§8"),
                f"{s['r2_components']:.2f} / {s['r2_total']:.2f}", "components > total", "qualitative", why,
                "holds" if s["r2_components"] > s["r2_total"] else "does not hold", files),
            Row("C", "§4 fuel study (Figs. 7–8)", "MAPE components / total", "0.026 / 0.048",
                RESTATED_METHOD.format("§8"), f"{s['mape_components']:.3f} / {s['mape_total']:.3f}",
                "components < total", "qualitative", "as above",
                "holds" if s["mape_components"] < s["mape_total"] else "does not hold", files),
            Row("C", "§4 fuel study", "coefficients b (components) / (total)",
                "(0.3982, −0.2038, 0.3558, 0.3379) / (0.6671, 0.2335)",
                "numbers as restated in the earlier reproduce rows (not checked on this machine)",
                "(" + ", ".join(f"{b:.4f}" for b in s["coef_components"]) + ") / ("
                + ", ".join(f"{b:.4f}" for b in s["coef_total"]) + ")", "—", "differs",
                "b₀ + Σ bⱼ xⱼ on regressors and fuel normalised by their maxima; another engine, another fleet",
                "differs", files)]
    if s.get("plot"):
        ctx.figures["C8"] = (Path(s["plot"]).read_bytes(), "Paper C Fig. 8: fuel per distance, predicted against "
                             "measured, from the MTF components and from the total MTF (validation half).")
    ctx.figures["C7"] = (F.png(F.fuel_vs_total, study.rows), "Paper C Fig. 7: fuel per distance against the total "
                         "MTF, each normalised by its maximum.")
    ctx.figures["C6"] = (F.png(F.boxplot, study.rows), "Paper C Fig. 6: the spread of the MTF components, the total "
                         "and the fuel per distance over the study's cycles (each normalised by its maximum).")
    return rows


# ------------------------------------------------------------------------------------- papers A, B
PAPER_B = {"min_ms": "0.20", "median_ms": "0.22", "p999_ms": "0.27", "max_ms": "2.17", "spikes": "18",
           "drops": "0", "reorders": "0"}
B_SRC = ("numbers as restated in METHOD.md §9 (min 0.20, median 0.22, max 2.17 ms, 99.9 % under 0.27 ms, no drops, "
         "no reordering, 10⁶ packets) and issue 21 (18 spikes above 0.5 ms)")


def paper_b(quick: bool, ctx: Context) -> list[Row]:
    """Paper B: a 200 Hz echo between two processes on loopback (with what each tail fix bought), and the
    rig's own lock-step link through its public client/server API."""
    from tasks.reproduce.echo import SPIKE_MS, echo_study, stats

    n_each, n_final = (300, 1200) if quick else (2000, 10000)
    variants, rtts = echo_study(n_each, n_final, blocks=3 if quick else 5)
    final = variants[-1]
    rows = []
    keys = (("min_ms", "min [ms]"), ("median_ms", "median [ms]"), ("p999_ms", "99.9 % [ms]"), ("max_ms", "max [ms]"),
            ("spikes", f"spikes > {SPIKE_MS} ms"), ("drops", "drops"), ("reorders", "reorders"))
    fd = final.to_dict()
    for k, label in keys:
        ours = fd[k]
        rows.append(Row("B", f"UDP echo at 200 Hz ({final.packets} packets)", label, PAPER_B[k], B_SRC,
                        _num(ours) if k.endswith("_ms") else f"{ours} of {final.packets}", "—", "measured",
                        "two processes on loopback of a shared 2-core machine (paper: 10⁶ packets over the lab's "
                        f"network); {final.variant}", "measured"))
    gain = "; ".join(f"{v.variant}: median {v.median_ms:.3f}, 99.9 % {v.p999_ms:.3f}, max {v.max_ms:.2f} ms, "
                     f"{v.spikes} spikes of {v.packets}" for v in variants)
    rows.append(Row("B", "UDP echo: the Python tail", "what each change bought", "—", "ours", gain, "—", "measured",
                    "each variant adds one change to the one before (gc off during the run; preallocated buffers and "
                    "recv_into; 1 ns timer slack); each has its own server process and the variants run interleaved "
                    f"in {3 if quick else 5} rounds so the shared machine's load falls on all alike (see the page's "
                    "load line); the differences are within what the load moves from run to run unless they repeat",
                    "measured"))
    ctx.notes["echo"] = [v.to_dict() for v in variants]
    series = [(rtts, "echo 200 Hz")]
    lock = _lockstep(quick)
    if lock is not None:
        a, drops, reordered = lock
        st = stats(a)
        for k, label in keys:
            val = st.get(k, {"drops": drops, "reorders": reordered}.get(k))
            rows.append(Row("B", f"rig lock-step link ({a.size} packets)", label, PAPER_B[k], B_SRC,
                            _num(val) if k.endswith("_ms") else f"{val} of {a.size}", "—", "measured",
                            "the rig's own lock-step exchange (tasks.rig.udp client/server) driving NEDC at 100 Hz on "
                            "loopback: each step waits for the reply, so it is not the paper's free-running echo",
                            "measured"))
        series.append((a, "rig lock-step"))
    ctx.figures["B"] = (F.png(F.hist, series), "Paper B Fig. 8: round-trip times on loopback, the 200 Hz echo and the "
                        "rig's lock-step link (dashed: 0.5 ms).")
    return rows


def _lockstep(quick: bool) -> tuple[np.ndarray, int, int] | None:
    from tasks.cycles import Cycle, library_cycle
    from tasks.rig.base import drive
    from tasks.rig.params import RigParams
    from tasks.rig.udp import RigServer, UdpRig
    from tasks.vehicle import load_vehicle

    want = 2_000 if quick else 30_000
    rtts: list[float] = []
    drops = reordered = 0
    params = RigParams().with_(link={"max_rtt_s": 1.0, "silent_s": 3.0, "reply_timeout_s": 0.25})
    cycle, veh = library_cycle("nedc-1220"), load_vehicle(PAPER_D_VEHICLE)
    cycle = Cycle("nedc-1220-first-20-s" if quick else "nedc-1220-first-300-s",
                  cycle.speed_mps[:20 if quick else 300], cycle.dt_s)
    with RigServer() as srv:
        while len(rtts) < want:
            link = UdpRig(srv.host, srv.port)
            run = drive(link, cycle, veh, params)
            rtts += (np.asarray(link.rtt, dtype=float) / 1e6).tolist()  # ns → ms
            drops += int((run.link or {}).get("drops") or 0)
            reordered += int((run.link or {}).get("reordered") or 0)
            if not run.completed:
                break
    a = np.asarray(rtts)
    return (a, drops, reordered) if a.size else None


def beyond_recuperation(quick: bool, ctx: Context) -> list[Row]:
    """Beyond the papers: the outlook's recuperation study (issue 22; tasks.reproduce.beyond)."""
    from tasks.reproduce.beyond import recuperation

    return recuperation(quick, ctx)


def paper_a(quick: bool, ctx: Context) -> list[Row]:
    """Papers A and B: the laboratory's hub-dyno envelope (issue 29; tasks.reproduce.dyno)."""
    from tasks.reproduce.dyno import paper_dyno_rows

    return paper_dyno_rows(quick, ctx)


def beyond_link(quick: bool, ctx: Context) -> list[Row]:
    """Beyond the papers: the outlook's delay and packet-loss study on the rig link (issue 26;
    tasks.reproduce.beyond)."""
    from tasks.reproduce.beyond import link as reproduce_rows

    pending = ctx.pending.pop(TITLE_LINK, None)
    return reproduce_rows(quick, ctx, TITLE_LINK, study=None if pending is None else pending.get())


def beyond_downscaling(quick: bool, ctx: Context) -> list[Row]:
    """Beyond the papers: GTR 15's downscaling beside P3 (issue 37; tasks/reproduce/downscaling.py)."""
    from tasks.reproduce.downscaling import downscaling_rows

    return downscaling_rows(quick, ctx)


#: sections that measure time on the machine itself: run last, when no other section's work is running
QUIET_SECTIONS = (TITLE_B,)
SECTIONS: tuple[tuple[str, Callable[[bool, Context], list[Row]]], ...] = (
    ("Paper D — measures and transformation", paper_d), ("Paper C — cycles, three-step method, fuel", paper_c),
    (TITLE_B, paper_b), ("Papers A and B — the hub dyno's envelope", paper_a),
    (TITLE_RECUPERATION, beyond_recuperation), (TITLE_LINK, beyond_link),
    ("Beyond the papers — WLTP downscaling beside P3 (GTR 15 Annex 1 §8)", beyond_downscaling))
