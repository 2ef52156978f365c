"""The dissertation's numbers, regenerated: one :class:`Row` per quantity, beside the paper's value.

Every row names its place in the dissertation (paper, section, table or figure) and quotes the paper's
sentence or table cell it stands beside (:mod:`tasks.reproduce.quotes`: ``place: "verbatim"``, found in
the dissertation's text by ``tests/test_reproduce_quotes.py``); a row of ours only (no number in the
papers) says so instead.

Kinds and verdicts:

- ``tight``: the paper prints a number for its own data, vehicle and definition; passes (``pass``)
  only within half a unit of the paper's last printed digit, else ``fails``. A residual row is tight
  with "≤ the paper's" (smaller is better).
- ``differs``: we differ by definition or data (another fleet, another objective); the verdict is
  ``differs`` and ``why`` says how. Never ``pass``.
- ``qualitative``: the paper's direction or observation on other data: ``holds`` / ``does not hold``.
- ``measured``: a measurement of this machine beside the paper's (paper B's link): ``measured``.

Every section takes ``quick`` and the run's :class:`Context` (figures, tables, delivered files). Paper D's
section is the list :data:`PAPER_D_PARTS` of short functions, each giving its rows: a part is appended there.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

import tasks.reproduce.figures as F
import tasks.reproduce.quotes as Q
from equicycle.units import KMH, KMH_PER_MPS
from tasks.reproduce.row import (  # noqa: F401  (re-exported: `from tasks.reproduce.rows import Row` keeps working)
    OURS,
    PAPER_D_VEHICLE,
    RESTATED_ISSUE,
    RESTATED_METHOD,
    TITLE_A,
    TITLE_B,
    TITLE_LINK,
    TITLE_RECUPERATION,
    Context,
    Row,
    _num,
    exact_row,
    half_unit,
    residual_row,
    tight,
)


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


# ------------------------------------------------------------------------------------- paper D
def paper_d(quick: bool, ctx: Context) -> list[Row]:
    """Paper D §6: Table 1, NEDC's and FTP-75's measures and mean speeds, NEDC's power, P1, P2 (Figs. 3–4),
    Fig. 5, P3 (Fig. 6) with residuals, solve times — one short function per part (:data:`PAPER_D_PARTS`)."""
    from tasks.cycles import library_cycle
    from tasks.measures import measure
    from tasks.transform import targets_from_cycle
    from tasks.vehicle import load_vehicle

    veh = load_vehicle(PAPER_D_VEHICLE)
    nedc, ftp = library_cycle("nedc-1220"), library_cycle("ftp75")
    d = {"veh": veh, "nedc": nedc, "ftp": ftp, "m": measure(veh, nedc.speed_mps), "solve": [],
         "abg": targets_from_cycle(nedc, veh)}
    rows: list[Row] = []
    for part in PAPER_D_PARTS:
        rows += part(quick, ctx, d)
    return rows


def _timed(d: dict[str, Any], fn: Callable[..., Any], *args: Any, **kw: Any) -> Any:
    """``fn(*args, **kw)``, its wall time appended to the section's solve times."""
    t0 = time.perf_counter()
    out = fn(*args, **kw)
    d["solve"].append(time.perf_counter() - t0)
    return out


def _d_table1(quick: bool, ctx: Context, d: dict[str, Any]) -> list[Row]:
    """Paper D Table 1 against the ``paper-d`` preset."""
    printed = {"frontal_area_m2": 2.15, "cd": 0.4, "cr": 0.013, "mass_kg": 1600.0, "rho_air_kgpm3": 1.29,
               "g_mps2": 9.81}
    return [exact_row("D", "Table 1 (paper-d)", "A_f, c_d, c_r, m, ρ_a, g", printed,
                      {k: getattr(d["veh"], k) for k in printed}, Q.D_TABLE1,
                      "the paper-d preset every paper D and C row uses")]


def _ftp_borderline(veh: Any, v: np.ndarray) -> str:
    """The FTP-75 sample nearest to coasting among its traction samples, and α, β, γ with it counted as coasting."""
    from tasks.measures import abg
    from tasks.vehicle import COASTING, TRACTION, modes, previous, v_coast

    md = modes(veh, v, 1.0)
    margin = np.where(md == TRACTION, v - v_coast(veh, previous(v), 1.0), np.inf)
    k = int(np.argmin(margin))
    md2 = md.copy()
    md2[k] = COASTING
    a, b, g = (float(x) for x in abg(veh, v, 1.0, mode=md2))
    return (f"one sample decides: at t = {k} s ({v[k - 1] * KMH_PER_MPS:.2f} → {v[k] * KMH_PER_MPS:.2f} km/h) the "
            f"speed is {margin[k] * 1e3:.2f} mm/s above v_coast, so it counts as traction; counted as coasting "
            f"(a rounding of the table or of ρ_a's digits would do it) (α, β, γ) = ({a:.2f}, {b:.4f}, {g:.4f}), "
            f"which the paper's (223.3, 0.79, 0.15) holds at its printed digits. Our FTP-75 equals the EPA table "
            "(mph × 0.44704) to 4·10⁻¹⁵ m/s; which rounding the paper made is not known")


def _d_measures(quick: bool, ctx: Context, d: dict[str, Any]) -> list[Row]:
    """NEDC's α, β, γ and idle samples, its power figures, FTP-75's α, β, γ, and both mean speeds."""
    from tasks.cycles import library_cycle
    from tasks.measures import measure

    veh, m = d["veh"], d["m"]
    mf = measure(veh, d["ftp"].speed_mps)
    rows = [tight("D", "§6.1 NEDC-1220", "α [m²/s²]", "317.1", m["alpha"], Q.D_NEDC_ABG),
            tight("D", "§6.1 NEDC-1220", "β [-]", "0.86", m["beta"], Q.D_NEDC_ABG),
            tight("D", "§6.1 NEDC-1220", "γ [m/s²]", "0.11", m["gamma"], Q.D_NEDC_ABG),
            tight("D", "§6.1 NEDC-1220", "idle samples", "333", m["idle_samples"], Q.D_IDLE, exact=True)]
    pw_why = ("P_k = (m a_k + F_res(v̄_k)) v̄_k with v̄_k = (v_k + v_{k−1})/2 and a_k = (v_k − v_{k−1})/Δt; "
              "E_recup = −Σ_braking P_k Δt (README, Power and recuperation)")
    rows += [tight("D", "§6.3 NEDC-1220 power", "P_avg [kW]", "3.66", m["p_avg_w"] / 1e3, Q.D_POWER, pw_why),
             tight("D", "§6.3 NEDC-1220 power", "P_max [kW]", "41.8", m["p_max_w"] / 1e3, Q.D_POWER, pw_why),
             tight("D", "§6.3 NEDC-1220 power", "E_recup [MJ]", "1.33", m["e_recup_j"] / 1e6, Q.D_POWER,
                   pw_why + f"; {m['e_recup_j'] / 1.33e6 - 1:+.2%} from the paper: no discretisation tried (README) "
                   "reaches 1.33 together with 3.66 and 41.8 — the trapezoidal resistive power gives 1.3356, "
                   "negative power on every sample 1.3445, the resistance at v_k 1.3647")]
    ftp_why = "the regulation's FTP-75 at 1 Hz (1875 samples), the paper's vehicle"
    rows += [tight("D", "§6.2 FTP-75", "α [m²/s²]", "223.3", mf["alpha"], Q.D_FTP_ABG,
                   ftp_why + "; " + _ftp_borderline(veh, d["ftp"].speed_mps)),
             tight("D", "§6.2 FTP-75", "β [-]", "0.79", mf["beta"], Q.D_FTP_ABG, ftp_why),
             tight("D", "§6.2 FTP-75", "γ [m/s²]", "0.15", mf["gamma"], Q.D_FTP_ABG, ftp_why)]
    n1180 = library_cycle("nedc").speed_mps
    rows += [tight("D", "§6.2 FTP-75", "mean speed [km/h]", "34.1", d["ftp"].speed_mps.mean() * KMH_PER_MPS,
                   Q.D_MEAN_SPEED, "x_tot / t_end over the whole cycle, idle included"),
             tight("D", "§6.2 NEDC (1180 s)", "mean speed [km/h]", "33.6", n1180.mean() * KMH_PER_MPS,
                   Q.D_MEAN_SPEED, "the paper's 33.6 is the 1180-s NEDC's (the regulation's); the 1220-s NEDC of "
                   f"the other rows (40 s more idle) has {d['nedc'].speed_mps.mean() * KMH_PER_MPS:.1f} km/h")]
    return rows


def _d_p1(quick: bool, ctx: Context, d: dict[str, Any]) -> list[Row]:
    """P1 (Fig. 2): 70 → 120 km/h at the normal maximum acceleration on [1072, 1088] s, α, β, γ kept."""
    from tasks.cycles import Cycle
    from tasks.transform import max_accel_segment, transform

    nedc = d["nedc"]
    seg = max_accel_segment(70 * KMH, 120 * KMH, 17)
    p1 = _timed(d, transform, nedc, d["abg"], d["veh"], inserts=[(seg, 1072.0)])
    d["p1"], d["seg"] = p1, seg
    f_p1 = ctx.data.add("p1-nedc-with-insert", Cycle("P1", p1.cycle.speed_mps, 1.0), "paper D P1 (NLP)")
    rows = [tight("D", "§6.1 P1 (Fig. 2)", "free variables", "870", p1.n_free, Q.D_P1_FREE,
                  "1220 samples − 333 idle − 17 inserted, as in the paper", exact=True),
            tight("D", "§6.1 P1 (Fig. 2)", "equalities", "3", sum(k in p1.target for k in ("alpha", "beta", "gamma")),
                  Q.D_P1_COUNTS, "α, β, γ", exact=True),
            Row("D", "§6.1 P1 (Fig. 2)", "inequalities", "2400", str(Q.D_P1_INEQ), p1.extra.get("n_ineq"), "—",
                "differs", "the paper counts one mode and one a_max row per sample (1220 + 1220; it prints 2400); ours "
                "writes only the rows that touch a free variable (rows between fixed samples are constants)",
                "differs"),
            residual_row("D", "§6.1 P1 (Fig. 2)", p1, (1.3e-5, 9.6e-5, 0.02), Q.D_P1_RES, f_p1)]
    ctx.figures["D2"] = (F.png(F.trace, nedc, p1.cycle, "P1: NEDC with 70 → 120 km/h inserted on [1072, 1088] s",
                               (1072, 1088)),
                         "Paper D Fig. 2: NEDC with a 70 → 120 km/h acceleration inserted; α, β, γ and every mode kept.")
    return rows


def _d_p2(quick: bool, ctx: Context, d: dict[str, Any]) -> list[Row]:
    """P2: FTP-75 → NEDC (Fig. 3) and NEDC → FTP-75 (Fig. 4), each against the paper's printed residuals."""
    from tasks.cycles import Cycle
    from tasks.transform import targets_from_cycle, transform

    veh, nedc, ftp = d["veh"], d["nedc"], d["ftp"]
    rows = []
    for name, s, dst, fig, key, pct, quote in (
            ("§6.2 P2 (Fig. 3)", ftp, nedc, "D3", "p2-ftp75-to-nedc", (3.5e-5, 2.8e-5, 0.0054), Q.D_P2_FTP_RES),
            ("§6.2 P2 (Fig. 4)", nedc, ftp, "D4", "p2-nedc-to-ftp75", (1.6e-4, 1.3e-4, 2.8e-4), Q.D_P2_NEDC_RES)):
        res = _timed(d, transform, s, targets_from_cycle(dst, veh), veh)
        files = ctx.data.add(key, Cycle(key, res.cycle.speed_mps, 1.0), f"paper D {name} (NLP)")
        rows.append(residual_row("D", f"{name} {s.name} → {dst.name}", res, pct, quote, files))
        d.setdefault("p2", {})[key] = (s, res, files)
        if key == "p2-ftp75-to-nedc":
            ctx.notes["p2_ftp75_to_nedc"] = res  # paper C's three-step row compares with it
        ctx.figures[fig] = (F.png(F.trace, s, res.cycle, f"{s.name} → equivalent to {dst.name}"),
                            f"Paper D Fig. {fig[1]}: {s.name} transformed to {dst.name}'s α, β, γ.")
    return rows


def _d_shapes(quick: bool, ctx: Context, d: dict[str, Any]) -> list[Row]:
    """Paper D's words on the shapes, re-measured (tasks.reproduce.shapes), every objective side by side, and the
    delivered cycles' quality (issue 33)."""
    import tasks.reproduce.shapes as S
    from tasks.transform import targets_from_cycle

    veh, nedc, ftp, abg, seg, p1, p2 = d["veh"], d["nedc"], d["ftp"], d["abg"], d["seg"], d["p1"], d["p2"]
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




def _d_fig5(quick: bool, ctx: Context, d: dict[str, Any]) -> list[Row]:
    """Paper D Fig. 5: a Markov-generated cycle near (332.0, 0.855, 0.111) transformed to NEDC."""
    from tasks.categorise.step import stage_tpm
    from tasks.cycles import Cycle
    from tasks.markov.step import generate_candidates
    from tasks.measures import measure
    from tasks.transform import transform

    veh = d["veh"]
    tpm = stage_tpm(ctx.notes["fleet"], "mixed", vehicle=veh).tpm
    ctx.notes["mixed_tpm"] = tpm
    want = (332.0, 0.855, 0.111)
    gen = generate_candidates(tpm, want, veh, psi=(0.02, 0.01, 0.05), duration_s=1000.0, n=1, seed=5,
                              time_budget_s=20.0, partial_ok=True)
    if not gen.candidates:
        gen = generate_candidates(tpm, want, veh, psi=(0.06, 0.04, 0.24), duration_s=1000.0, n=1, seed=5)
    cand = Cycle("Fig. 5 generated", gen.candidates[0].cycle.speed_mps, 1.0)
    mc = measure(veh, cand.speed_mps)
    eq = _timed(d, transform, cand, d["abg"], veh)
    f_c = ctx.data.add("fig5-generated", cand, "paper D Fig. 5: the generated cycle")
    f_e = ctx.data.add("fig5-equivalent-nlp", Cycle("Fig. 5 equivalent", eq.cycle.speed_mps, 1.0),
                       "paper D Fig. 5: its NEDC equivalent (NLP)")
    ctx.notes["fig5_pair"] = (cand, eq, f_e)
    ctx.figures["D5"] = (F.png(F.trace, cand, eq.cycle, "Fig. 5: a generated (mixed) cycle → equivalent to NEDC"),
                         "Paper D Fig. 5: a Markov-generated cycle (ours from the sample fleet's Mixed chain) "
                         "transformed to NEDC's α, β, γ.")
    ours = f"({mc['alpha']:.1f}, {mc['beta']:.3f}, {mc['gamma']:.3f})"
    return [Row("D", "§6.2 Fig. 5 generated cycle", "(α, β, γ)", "(332.0, 0.855, 0.111)", str(Q.D_FIG5_ABG), ours,
                "—", "differs", "generated from the sample fleet's Mixed chain, selected within ψ = (2, 1, 5) % of the "
                f"paper's values where found ({len(cand.speed_mps)} s); the paper's is of its own fleet", "differs",
                f_c),
            residual_row("D", "§6.2 Fig. 5 → NEDC", eq, (2.2e-4, 0.01, 0.009), Q.D_FIG5_RES, f_e)]


def _d_p3(quick: bool, ctx: Context, d: dict[str, Any]) -> list[Row]:
    """P3 (Fig. 6): E_recup 1.597 MJ (the paper's +20 %), P_avg 4.0 kW, P_max ≤ 40 kW at NEDC's α, β, γ."""
    from tasks.cycles import Cycle
    from tasks.measures import measure
    from tasks.transform import transform

    veh, nedc, m = d["veh"], d["nedc"], d["m"]
    p3 = _timed(d, transform, nedc, {**d["abg"], "e_recup_j": 1.597e6, "p_avg_w": 4000.0, "p_max_w": 40e3}, veh)
    m3 = measure(veh, p3.cycle.speed_mps)
    f_p3 = ctx.data.add("p3-nedc-power", Cycle("P3", p3.cycle.speed_mps, 1.0), "paper D P3 (NLP)")
    dev = (abs(m3["p_avg_w"] / 4000.0 - 1) * 100, abs(m3["e_recup_j"] / 1.597e6 - 1) * 100)
    rows = [tight("D", "§6.3 P3 (Fig. 6)", "P_avg [kW]", "4.000", m3["p_avg_w"] / 1e3, Q.D_P3, files=f_p3),
            tight("D", "§6.3 P3 (Fig. 6)", "E_recup [MJ]", "1.597", m3["e_recup_j"] / 1e6, Q.D_P3,
                  f"the paper's target 1.597 MJ (its 1.33 + 20 %) asked directly: {1.597e6 / m['e_recup_j'] - 1:+.1%} "
                  "on our base", files=f_p3),
            Row("D", "§6.3 P3 (Fig. 6)", "|deviation| P_avg, E_recup [%]", "0.0027, 0.009", str(Q.D_P3_DEV),
                f"{dev[0]:.2g}, {dev[1]:.2g}", "≤ the paper's, each", "tight", "re-measured on the output against "
                "the targets 4.0 kW and 1.597 MJ", "pass" if dev[0] <= 0.0027 and dev[1] <= 0.009 else "fails", f_p3),
            Row("D", "§6.3 P3 (Fig. 6)", "P_max [kW]", "38.81", str(Q.D_P3), _num(m3["p_max_w"] / 1e3), "≤ 40",
                "differs", "the constraint is P_max ≤ 40 kW (it holds: "
                f"{'yes' if m3['p_max_w'] <= 40e3 * (1 + 1e-7) else 'NO'}); where under it the optimum lands is "
                "the objective's: ours (smooth) minimises ‖Δ²v‖² + 3·10⁻² Σ w (v − v₀)² (braking ×10) under the input's "
                "peak, the paper's ‖v̈‖² as far as fmincon went (docs: Cycle quality)",
                "differs", f_p3),
            residual_row("D", "§6.3 P3 (Fig. 6)", p3, (0.006, 1.6e-6, 0.05), Q.D_P3_RES, f_p3)]
    ctx.figures["D6"] = (F.png(F.trace, nedc, p3.cycle, "P3: E_recup 1.597 MJ, P_avg = 4.0 kW, P_max ≤ 40 kW"),
                         "Paper D Fig. 6: NEDC with raised recuperation energy, fixed average power, capped power.")
    return rows


def _d_solve(quick: bool, ctx: Context, d: dict[str, Any]) -> list[Row]:
    """The section's solve times against the paper's 1–2 minutes per problem."""
    solve = d["solve"]
    return [Row("D", "§6 solve times", "seconds per problem", "60–120 (fmincon)", str(Q.D_SOLVE),
                f"{max(solve):.2f} (max of {len(solve)})", "faster", "qualitative",
                "CasADi's exact derivatives + IPOPT against fmincon with 30,000 evaluations, on a shared 2-core "
                "machine", "holds" if max(solve) < 60 else "does not hold")]


#: paper D's section, part by part in the paper's order (figures D2, D3, D4, D5, D6); a part is
#: ``fn(quick, ctx, d) -> rows`` with ``d`` the section's shared state (vehicle, cycles, NEDC's measures and
#: targets, solve times): append one here to add rows
PAPER_D_PARTS: list[Callable[[bool, Context, dict[str, Any]], list[Row]]] = [
    _d_table1, _d_measures, _d_p1, _d_p2, _d_fig5, _d_p3, _d_shapes, _d_solve]


def paper_c(quick: bool, ctx: Context) -> list[Row]:
    """Paper C (tasks.reproduce.paper_c)."""
    from tasks.reproduce.paper_c import paper_c as rows_of_c

    return rows_of_c(quick, ctx)


def paper_b(quick: bool, ctx: Context) -> list[Row]:
    """Paper B (tasks.reproduce.paper_b)."""
    from tasks.reproduce.paper_b import paper_b as rows_of_b

    return rows_of_b(quick, ctx)


def beyond_recuperation(quick: bool, ctx: Context) -> list[Row]:
    """Beyond the papers: the outlook's recuperation study (issue 22; tasks.reproduce.beyond)."""
    from tasks.reproduce.beyond import recuperation

    return recuperation(quick, ctx)


def paper_a(quick: bool, ctx: Context) -> list[Row]:
    """Paper A's hub-dyno envelope (§4.2, Fig. 6) and paper B's vehicle (issue 29; tasks.reproduce.dyno)."""
    from tasks.reproduce.dyno import paper_dyno_rows

    return paper_dyno_rows(quick, ctx)


def beyond_link(quick: bool, ctx: Context) -> list[Row]:
    """Beyond the papers: the outlook's delay and packet-loss study on the rig link (issue 26; tasks.studies.link,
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
    (TITLE_B, paper_b), (TITLE_A, paper_a),
    (TITLE_RECUPERATION, beyond_recuperation), (TITLE_LINK, beyond_link),
    ("Beyond the papers — WLTP downscaling beside P3 (GTR 15 Annex 1 §8)", beyond_downscaling))
