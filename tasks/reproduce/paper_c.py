"""Paper C's rows: the fleet's categories (Tables 2–3), the HILS vehicle (Table 1), Figs. 1–2 and 10, candidates
of the paper's lengths and their equivalents (paper D's NLP, paper C §5.4's three-step method, our
three-step-shape), Table 4 cell by cell with the paper's value beside ours, Figs. 11–14, the fuel study
(Figs. 6–8) and the three-step method far from its target.

Every function here is short; :func:`paper_c` calls them in the paper's order.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np

import tasks.reproduce.figures as F
import tasks.reproduce.quotes as Q
from equicycle.units import KMH_PER_MPS
from tasks.reproduce.row import OURS, PAPER_D_VEHICLE, Context, Row, exact_row, residual_row, tight

CATEGORIES = ("mixed", "urban", "short")
#: the category windows on the mean positive speed [km/h] (paper C §6); Short is by distance (≤ 14 km)
CATEGORY_SPEED_KMH = {"mixed": (40.0, 72.0), "urban": (0.0, 40.0), "short": (None, None)}
SHORT_MAX_KM = 14.0
#: paper C §6's EqDC residuals α, β, γ [%] per category, with their quotations
PAPER_THREE_STEP = {"mixed": ((0.06, 0.003, 0.001), Q.C_MIXED_RES), "urban": ((0.03, 0.002, 0.001), Q.C_URBAN_RES),
                    "short": ((0.008, 0.001, 0.001), Q.C_SHORT_RES)}
#: the paper's candidate offsets from NEDC on F̄_air, F̄_roll, F̄_m [%] (signs from Table 4's MTF cells)
PAPER_CANDIDATE_DEV = {"mixed": ((4, -1, 17), Q.C_MIXED_CDC), "urban": ((1, -1, 11), Q.C_URBAN_CDC),
                       "short": ((1, -1, 21), Q.C_SHORT_CDC)}
#: Table 4's rows: (key, label); the paper's cells are read from the quotation of the row (quotes.C_TABLE4)
TABLE4_ROWS = (("distance_km", "Distance [km]"), ("mean_pos_speed_kmh", "Mean pos. vel. [km/h]"),
               ("std_speed_kmh", "Std. vel. [km/h]"), ("mean_pos_accel", "Mean pos. acc. [m/s²]"),
               ("std_accel", "Std. acc. [m/s²]"), ("idle_pct", "Idle [%]"), ("mtf", "F̄_air, F̄_roll, F̄_m [J/m]"))
TABLE4_COLUMNS = ("NEDC", "EqDC mixed", "CDC mixed", "EqDC urban", "CDC urban", "EqDC short", "CDC short")


def table4_cells(key: str) -> dict[str, str]:
    """The paper's seven cells of one Table 4 row, by column, as printed (read from its quotation)."""
    text = Q.C_TABLE4[key].text
    cells = re.findall(r"\d+, ?\d+, ?\d+", text) if key == "mtf" else re.findall(r"\d+(?:\.\d+)?", text)
    assert len(cells) == 7, (key, cells)
    return dict(zip(TABLE4_COLUMNS, cells))


def paper_cdc_km(cat: str) -> str:
    return table4_cells("distance_km")[f"CDC {cat}"]


def paper_c(quick: bool, ctx: Context) -> list[Row]:
    """The section: categories and Table 1, Figs. 1–2 and 10, each category's candidate and equivalents,
    Table 4, Figs. 11–14, the fuel study, the three-step method far from its target."""
    from tasks.cycles import library_cycle
    from tasks.transform import targets_from_cycle
    from tasks.vehicle import load_vehicle

    veh = load_vehicle(PAPER_D_VEHICLE)
    nedc = library_cycle("nedc-1220")
    rows = _categories(ctx) + _table1(veh)
    _figs_1_2_10(ctx, veh, nedc)
    targets = targets_from_cycle(nedc, veh)
    done = []
    for cat in CATEGORIES:
        got, info = _category(quick, ctx, cat, veh, nedc, targets)
        rows += got
        done.append(info)
    _figs_11_14(ctx, done)
    rows += _table4(ctx, veh, nedc, done)
    rows += _fuel(quick, ctx, veh)
    rows += _three_step_far(veh, targets, ctx.notes.get("p2_ftp75_to_nedc"))
    return rows


def _categories(ctx: Context) -> list[Row]:
    """Tables 2–3: the sample fleet's split beside the paper's counts."""
    counts = {c["category"]: c["n_drives"] for c in ctx.notes["categories"]["categories"]}
    rows = []
    for group, paper, quote in ((("urban", "mixed", "highway"), "328 / 133 / 5", Q.C_TABLE2),
                                (("short", "medium", "long"), "409 / 42 / 15", Q.C_TABLE3)):
        total = sum(counts.get(c, 0) for c in group)
        rows.append(Row("C", f"Table {2 if group[0] == 'urban' else 3} categories", " / ".join(group) + " [drives]",
                        f"{paper} of 466", quote.plus(str(Q.C_FLEET)),
                        " / ".join(str(counts.get(c, 0)) for c in group) + f" of {total}", "—", "differs",
                        "the shipped CMAP sample (Chicago, 2007) instead of the paper's 466 drives of western Sweden: "
                        "the split is the fleet's own", "differs"))
    return rows


def _table1(veh: Any) -> list[Row]:
    """Paper C Table 1, the HILS vehicle, against the vehicle preset and the rig file the fuel study drives."""
    from tasks.rig.params import load_rig_params

    printed = {"frontal_area_m2": 2.15, "cd": 0.4, "cr": 0.013, "mass_kg": 1600.0, "wheel_radius_m": 0.3,
               "rho_air_kgpm3": 1.29, "g_mps2": 9.81}
    ours = {k: getattr(veh, k) for k in printed}
    gears = dict(zip((f"gr_{i}" for i in range(1, 6)), (9.97, 5.86, 3.84, 3.68, 2.14)))
    printed.update(gears)
    ours.update(zip(gears, load_rig_params().gearbox.ratios))
    return [exact_row("C", "Table 1 (HILS vehicle)", "A_f, c_d, c_r, m, r_w, ρ_a, g, gr_1…gr_5", printed, ours,
                      Q.C_TABLE1, "the paper-d preset and the default rig file's gearbox (ratios incl. the final "
                      "drive, an ideal driveline as the paper's)")]


def _figs_1_2_10(ctx: Context, veh: Any, nedc: Any) -> None:
    """Fig. 1 (a real-world drive), Fig. 2 (NEDC), both with their traction regions; Fig. 10 (a TPM)."""
    from tasks.categorise.step import stage_tpm
    from tasks.cycles import Cycle

    wh = ctx.notes["fleet"]
    drive_id, dv = max(((i, v) for i, v in wh.iter_drive_speeds()), key=lambda iv: len(iv[1]) if len(iv[1]) < 1500 else 0)
    drive = Cycle(f"fleet drive {drive_id}", dv, 1.0)
    ctx.figures["C1"] = (F.png(F.traction_regions, drive, veh, f"a fleet drive ({drive_id}) with its traction regions"),
                         f"Paper C Fig. 1: a real-world drive (of the sample fleet) with its traction regions shaded; "
                         f"{Q.C_FIG1}.")
    ctx.figures["C2"] = (F.png(F.traction_regions, nedc, veh, "NEDC-1220 with its traction regions"),
                         f"Paper C Fig. 2: NEDC with its traction regions shaded (traction: v_k > v_coast(v_{{k−1}})); "
                         f"{Q.C_FIG2}.")
    tpm = stage_tpm(wh, "urban", vehicle=veh).tpm
    ctx.figures["C10"] = (F.png(F.tpm_probabilities, tpm, 12.0, "urban TPM: p_ij between the states up to 12 km/h"),
                          "Paper C Fig. 10: the transition probability matrix of a category (urban), between the "
                          "states up to 12 km/h: each block is the sub-matrix from one speed bin (1 km/h) to another, "
                          "inside it acceleration (0.2 m/s²) to acceleration.")


def candidate(wh: Any, cat: str, veh: Any, targets: dict[str, float], seed: int = 1,
              psi: tuple[float, ...] = (0.06, 0.012, 0.24), budget_s: float | None = 30.0,
              factors: tuple[float, ...] = (1.0, 0.8, 1.25)) -> Any:
    """A candidate of the paper's length (±2 %) inside its category, within ``psi`` of ``targets``."""
    from tasks.categorise.step import stage_tpm
    from tasks.cycles import Cycle
    from tasks.markov.select import Criteria
    from tasks.markov.step import generate_candidates

    km = float(paper_cdc_km(cat))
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
    for dur in (km * 1000 / v_mean * f for f in factors):
        try:
            gen = generate_candidates(tpm, targets, veh, psi=psi, duration_s=dur, n=1, seed=seed, criteria=crit,
                                      time_budget_s=budget_s)
            c = gen.candidates[0]
            return Cycle(f"CDC {cat}", c.cycle.speed_mps, c.cycle.dt_s), c
        except Exception as exc:  # no candidate at this duration: try a longer chain
            last = exc
    raise RuntimeError(f"no {cat} candidate of {km} km: {last}")


#: a backstop on each of the three tries for a candidate at the paper's offsets (full run) [s, wall]: a try ends
#: first by the sampler's own rule (8 sampler runs in a row without a trace inside), the same on any machine
OFFSET_BUDGET_S = 120.0


def paper_offset_targets(cat: str, targets: dict[str, float]) -> tuple[dict[str, float], tuple[float, ...]]:
    """α′, β′, γ′ at the paper's candidate offsets from NEDC (F̄ ∝ α, β, γ) and ψ = half a printed unit (0.5 %)."""
    off = PAPER_CANDIDATE_DEV[cat][0]
    tg = {k: targets[k] * (1 + o / 100) for k, o in zip(("alpha", "beta", "gamma"), off)}
    return tg, tuple(0.005 / (1 + o / 100) for o in off)


def _candidate_for(quick: bool, wh: Any, cat: str, veh: Any, targets: dict[str, float]) -> tuple[Any, Any, str]:
    """The full run first asks for a candidate at the paper's own offsets (within half a printed unit); where
    the sample fleet's chain gives none in the budget, and always with --quick, one within ψ = (6, 1.2, 24) %."""
    if not quick:
        tg, psi = paper_offset_targets(cat, targets)
        try:
            cand, gen = candidate(wh, cat, veh, tg, psi=psi, budget_s=OFFSET_BUDGET_S, factors=(1.0, 1.25, 0.8))
            return cand, gen, "at the paper's offsets (±0.5 %)"
        except RuntimeError:
            note = "the sample fleet's chain gave none at the paper's offsets (±0.5 %) at three durations, so: "
    else:
        note = "--quick: "
    cand, gen = candidate(wh, cat, veh, targets)
    return cand, gen, note + "within ψ = (6, 1.2, 24) % of NEDC"


def _category(quick: bool, ctx: Context, cat: str, veh: Any, nedc: Any, targets: dict[str, float]
              ) -> tuple[list[Row], dict[str, Any]]:
    """One category: its candidate, the three equivalents, and their rows."""
    from tasks.cycles import Cycle
    from tasks.transform import transform

    cand, gen, how = _candidate_for(quick, ctx.notes["fleet"], cat, veh, targets)
    f_c = ctx.data.add(f"cdc-{cat}", cand, f"paper C {cat} candidate (CDC)")
    eq = transform(cand, targets, veh)
    e = Cycle(f"EqDC {cat}", eq.cycle.speed_mps, 1.0)
    f_e = ctx.data.add(f"eqdc-{cat}-nlp", e, f"paper C {cat} equivalent (NLP, paper D)")
    three = transform(cand, targets, veh, method="three-step")
    e3 = Cycle(f"{cat} three-step", three.cycle.speed_mps, 1.0)
    f_3 = ctx.data.add(f"eqdc-{cat}-three-step", e3, f"paper C {cat} equivalent (paper C §5.4 three-step)")
    t_c, t_e, t_3 = (_t4(c, veh) for c in (cand, e, e3))
    stalled = three.solver_status != "converged" or bool(three.extra.get("stalls"))
    label3 = f"three-step (stalled), F̄_m = {t_3['mtf'][2]:.0f} J/m" if stalled else "EqDC (three-step)"
    rows = _candidate_rows(cat, targets, t_c, how, f_c)
    paper_pct, quote = PAPER_THREE_STEP[cat]
    rows.append(residual_row("C", f"§6 EqDC {cat} (NLP)", eq, paper_pct, quote, f_e,
                             why="paper D's NLP on the same candidate, against paper C's EqDC residuals"))
    rows += _three_step_rows(cat, veh, cand, three, paper_pct, quote, f_3)
    if not quick:  # ours, not the paper's: the full run only (it keeps --quick inside its CPU budget)
        shape = transform(cand, targets, veh, method="three-step-shape")
        f_s = ctx.data.add(f"eqdc-{cat}-three-step-shape", Cycle(f"EqDC {cat} (three-step-shape)",
                                                                 shape.cycle.speed_mps, 1.0),
                           f"{cat} equivalent (ours: three-step-shape)")
        rows.append(_shape_row(cat, veh, cand, shape, f_s))
    rows += [_longer_row(cat, t_c, t_e, targets, f_e), _idle_row(cat, t_c, t_e, t_3, f_e)]
    info = {"cat": cat, "cand": cand, "e": e, "e3": e3, "label3": label3, "stalled": stalled, "t4": (t_c, t_e, t_3)}
    return rows, info


def _candidate_rows(cat: str, targets: dict[str, float], t_c: dict[str, Any], how: str, f_c: list[str]) -> list[Row]:
    lo, hi = CATEGORY_SPEED_KMH[cat]
    inside = (t_c["distance_km"] <= SHORT_MAX_KM) if cat == "short" else (lo < t_c["mean_pos_speed_kmh"] <= hi)
    km = paper_cdc_km(cat)
    dev = [(t_c["_m"][k] / targets[k] - 1) * 100 for k in ("alpha", "beta", "gamma")]  # F̄ ∝ α, β, γ
    off, quote = PAPER_CANDIDATE_DEV[cat]
    return [Row("C", f"Table 4 CDC {cat}", "distance [km], inside its category", km, str(Q.C_TABLE4["distance_km"]),
                f"{t_c['distance_km']:.2f}, {'inside' if inside else 'OUTSIDE'} ({cat}: "
                + ("x_tot ≤ 14 km" if cat == "short" else f"{lo:g} < v̄_pos ≤ {hi:g} km/h") + ")",
                "±2 % by construction", "qualitative", "generated from the sample fleet's chain of the category, "
                f"selected at the paper's length (±2 %), {how}", "holds" if inside and
                abs(t_c["distance_km"] / float(km) - 1) <= 0.02 else "does not hold", f_c),
            Row("C", f"§6 CDC {cat}", "F̄/F̄_NEDC − 1 for F̄_air, F̄_roll, F̄_m [%]", ", ".join(f"{o:+d}" for o in off),
                quote.plus("signs from Table 4's MTF cells"), ", ".join(f"{d:+.1f}" for d in dev), "—", "differs",
                f"the paper's candidate is of its own fleet; ours {how}", "differs", f_c)]


def _stall_text(three: Any) -> str:
    """What stalled in the paper's three steps, in words."""
    parts = []
    for k, v in (three.extra.get("stalls") or {}).items():
        s = (f"{k} stalls at {v['deviation'] * 100:+.2g} % ("
             + ("no root in its range" if not v["bracketed"] else "root found, undone by the other steps")
             + f"; {v['n_clipped']} samples on their bounds, first {v['clipped_samples'][:8]}")
        if "gamma_floor_deviation" in v:
            g = v["gamma_floor_deviation"] * 100
            s += (f"; with every run's end point at its floor γ would still be {g:+.2g} % from γ′: the braking "
                  "samples between the runs, held, pin it — unreachable by traction speeds alone" if g > 0 else
                  f"; the floor of γ (every run's end point as low as its braking sample allows) is {g:+.2g} % from "
                  "γ′, so γ′ is within reach of step 2 alone: the steps undo each other (step 1's β scaling raises γ "
                  "and α; steps 2–3 move β back)")
        parts.append(s + ")")
    return "; ".join(parts)


def _three_step_rows(cat: str, veh: Any, cand: Any, three: Any, paper_pct: Any, quote: Any, f_3: list[str]) -> list[Row]:
    from tasks.transform.three_step_paper import change_report

    ch = change_report(veh, cand.speed_mps, three.cycle.speed_mps)
    stall = _stall_text(three)
    why = (f"{three.iterations} passes, {three.solve_s:.2f} s, ε = {three.extra.get('epsilon'):g}; moved: "
           f"{ch['moved']['traction']} of {ch['of']['traction']} traction, {ch['moved']['braking']} of "
           f"{ch['of']['braking']} braking, {ch['moved']['coasting']} coasting; largest change "
           f"{ch['max_change_kmh']:.1f} km/h; peak acc. {ch['peak_accel_mps2'][0]:.2f} → {ch['peak_accel_mps2'][1]:.2f} "
           f"m/s², peak dec. {ch['peak_decel_mps2'][0]:.2f} → {ch['peak_decel_mps2'][1]:.2f} m/s²"
           + (f"; {stall}" if stall else ""))
    item = f"§5.4 three-step (paper's) on CDC {cat}"
    return [residual_row("C", item, three, paper_pct, quote, f_3, extra_ok=ch["moved"]["braking"] == 0, why=why),
            Row("C", item, "braking samples moved", "0", str(Q.C_STEPS), ch["moved"]["braking"], "= 0", "tight",
                "only traction-region speed points change, as the paper's steps say",
                "pass" if ch["moved"]["braking"] == 0 else "fails", f_3)]


def _shape_row(cat: str, veh: Any, cand: Any, shape: Any, f_s: list[str]) -> Row:
    from tasks.transform.three_step_paper import change_report

    chs = change_report(veh, cand.speed_mps, shape.cycle.speed_mps)
    worst = max(abs(float(d)) for d in shape.rel_dev.values()) * 100
    return Row("C", f"three-step-shape (ours) on CDC {cat}", "max |residual| [%], braking moved",
               "— (not the paper's method)", OURS + " (the mode-keeping variant, README)",
               f"{worst:.1g}, {chs['moved']['braking']} of {chs['of']['braking']} braking", "—", "differs",
               f"reshapes the braking runs instead of the traction regions: largest change {chs['max_change_kmh']:.1f} "
               f"km/h, peak dec. {chs['peak_decel_mps2'][0]:.2f} → {chs['peak_decel_mps2'][1]:.2f} m/s²; modes "
               f"kept: {shape.modes_kept}", "differs", f_s)


def _longer_row(cat: str, t_c: dict[str, Any], t_e: dict[str, Any], targets: dict[str, float],
                f_e: list[str]) -> Row:
    """The paper's "somewhat higher" distance and its cause (β raised), weighed on our candidate."""
    beta_c = float(t_c["_m"]["beta"])
    raise_beta = beta_c < targets["beta"]
    longer = t_e["distance_km"] > t_c["distance_km"]
    faster = t_e["mean_pos_speed_kmh"] > t_c["mean_pos_speed_kmh"]
    cause = (f"β of our candidate {beta_c:.4f} against β′ = {targets['beta']:.4f}: β needs to be "
             f"{'raised' if raise_beta else 'lowered'}, so the paper's cause "
             f"{'applies' if raise_beta else 'does not apply'}; the distance "
             f"{'rose' if longer else 'fell'} (the NLP keeps the samples and modes, so x_tot moves with the speeds "
             "all three targets need)")
    about = "" if cat == "mixed" else "the paper's sentence is about Mixed (it says no more of Urban and Short); "
    return Row("C", f"§6 EqDC vs CDC {cat}", "equivalent longer and faster than its candidate", "longer, faster",
               str(Q.C_LONGER), f"{t_e['distance_km'] - t_c['distance_km']:+.2f} km, "
               f"{t_e['mean_pos_speed_kmh'] - t_c['mean_pos_speed_kmh']:+.2f} km/h (NLP)", "both > 0", "qualitative",
               about + cause, "holds" if longer and faster else "does not hold", f_e)


def _idle_row(cat: str, t_c: dict[str, Any], t_e: dict[str, Any], t_3: dict[str, Any], f_e: list[str]) -> Row:
    same = t_e["_m"]["idle_samples"] == t_c["_m"]["idle_samples"] == t_3["_m"]["idle_samples"]
    return Row("C", f"§6 EqDC vs CDC {cat}", "idle samples kept", "not changed", str(Q.C_IDLE_KEPT),
               f"{t_c['_m']['idle_samples']} → {t_e['_m']['idle_samples']} (NLP), {t_3['_m']['idle_samples']} "
               "(three-step)", "equal", "qualitative", "both methods hold every idle sample at 0 (its bounds)",
               "holds" if same else "does not hold", f_e)


def _t4(c: Any, veh: Any) -> dict[str, Any]:
    from tasks.measures import measure

    m = measure(veh, c.speed_mps, c.dt_s)
    return {"distance_km": m["distance_m"] / 1e3, "mean_pos_speed_kmh": m["mean_pos_speed_mps"] * KMH_PER_MPS,
            "std_speed_kmh": m["std_speed_mps"] * KMH_PER_MPS, "mean_pos_accel": m["mean_pos_accel_mps2"],
            "std_accel": m["std_accel_mps2"], "idle_pct": 100 * m["idle_share"],
            "mtf": (m["mtf_air_n"], m["mtf_roll_n"], m["mtf_m_n"]), "_m": m, "_n": len(c.speed_mps)}


def _fmt_t4(key: str, v: Any) -> str:
    if key == "mtf":
        return ", ".join(f"{x:.1f}" for x in v)
    return f"{v:.1f}" if key == "idle_pct" else f"{v:.2f}"


def _figs_11_14(ctx: Context, done: list[dict[str, Any]]) -> None:
    from tasks.report.figures import fig_speed_accel

    sa = [(i["cat"], kind, c.speed_mps, 1.0) for i in done for kind, c in (("candidate", i["cand"]),
                                                                         ("equivalent", i["e"]))]
    ctx.figures["C11"] = (fig_speed_accel(sa), "Paper C Fig. 11: speed and acceleration of the generated cycles "
                          "against a_max(v).")
    for n, i in enumerate(done):
        article = "an" if i["cat"][0] in "aeiou" else "a"
        stalled = (f"; dashed: paper C §5.4's three-step method, which stalled here ({i['label3']}; NEDC: 178 J/m), "
                   "so it is not an EqDC" if i["stalled"] else "; dashed: the same by paper C §5.4's three-step method")
        ctx.figures[f"C{12 + n}"] = (
            F.png(F.trace, i["cand"], i["e"], f"{i['cat']}: candidate and its NEDC equivalent", also=i["e3"],
                  labels=("EqDC (NLP)", i["label3"])),
            f"Paper C Fig. {12 + n}: {article} {i['cat']} candidate (CDC, grey) and its equivalent (EqDC, red) by "
            f"paper D's NLP{stalled}.")


def _table4(ctx: Context, veh: Any, nedc: Any, done: list[dict[str, Any]]) -> list[Row]:
    """Table 4 like for like, the paper's cell beside every one of ours; Table 4b the three-step traces;
    the NEDC column's cells as tight rows."""
    t4 = {"NEDC": _t4(nedc, veh)}
    t3: dict[str, Any] = {}
    for i in done:
        t_c, t_e, t_3 = i["t4"]
        t4[f"EqDC {i['cat']}"], t4[f"CDC {i['cat']}"] = t_e, t_c
        t3[f"{i['label3']} ({i['cat']})"] = t_3
    table = []
    for key, label in TABLE4_ROWS:
        paper = table4_cells(key)
        table.append({"row": label, **{col: f"{_fmt_t4(key, t4[col][key])} (paper {paper[col]})"
                                       for col in TABLE4_COLUMNS}})
    ctx.tables["Table 4"] = (table, "Paper C Table 4, like for like: NEDC, each category's equivalent by paper D's "
                             "NLP (EqDC) and its candidate (CDC), in the paper's column order; ours, with the paper's "
                             f"cell in brackets ({Q.C_TABLE4['distance_km'].place}; its candidates and equivalents "
                             "are of its own fleet, so only the NEDC column and the EqDC MTF cells are like for like).")
    ctx.tables["Table 4b"] = ([{"row": label, **{col: _fmt_t4(key, v[key]) for col, v in t3.items()}}
                               for key, label in TABLE4_ROWS],
                              "Paper C Table 4 (ours only), the traces of paper C §5.4's three-step method on the same "
                              "candidates: where it stalled its F̄_m misses NEDC's 178 J/m, so it is no EqDC.")
    return _table4_nedc_rows(t4["NEDC"])


def _table4_nedc_rows(m: dict[str, Any]) -> list[Row]:
    why = ("the regulation's NEDC (1220 samples) at 1 Hz, the paper's vehicle; a miss is the NEDC table's or the "
           "statistic's discretisation (std over all 1220 samples, backward-difference a; the regulation's nominal "
           "11.007 km against Σ v Δt = 11.028 km of the table)")
    mm = m["_m"]
    moving_s = int(m["_n"] - mm["idle_samples"])
    f_roll_per_beta = mm["mtf_roll_n"] / mm["beta"]
    notes = {"distance_km": "the paper's 11.01 is the regulation's nominal 11.007 km; ",
             "mean_pos_speed_kmh": f"11.007 km over our {moving_s} moving samples would give "
                                   f"{11007 / moving_s * 3.6:.2f} km/h; ",
             "F̄_roll": f"F̄_roll = m g c_r β with β = {mm['beta']:.4f}: the paper's 175 (±0.5) needs β ≤ "
                       f"{175.5 / f_roll_per_beta:.4f}, {mm['beta'] / (175.5 / f_roll_per_beta) - 1:+.2%} from ours; "}
    rows = []
    for key, label in TABLE4_ROWS:
        printed = table4_cells(key)["NEDC"]
        if key == "mtf":
            rows += [tight("C", "Table 4 NEDC", f"{nm} [J/m]", pv, m["mtf"][j], Q.C_TABLE4["mtf"], notes.get(nm, "") + why)
                     for j, (nm, pv) in enumerate(zip(("F̄_air", "F̄_roll", "F̄_m"), printed.split(", ")))]
        else:
            rows.append(tight("C", "Table 4 NEDC", label, printed, m[key], Q.C_TABLE4[key], notes.get(key, "") + why))
    return rows


def _short_cycles(wh: Any, veh: Any, n: int) -> tuple[list[Any], int]:
    """``n`` cycles of the Short chain inside Short (x_tot ≤ 14 km), as the paper's (Table 3), and how many
    generated cycles were left out for being longer."""
    from tasks.categorise.step import stage_tpm
    from tasks.studies.fuel_mtf import markov_study_cycles

    cycles, _ = markov_study_cycles(stage_tpm(wh, "short", vehicle=veh).tpm, n + max(4, n // 10), 0, veh, 600.0)
    inside = [c for c in cycles if float(np.sum(c.speed_mps) * c.dt_s) <= SHORT_MAX_KM * 1e3]
    return inside[:n], len(cycles) - len(inside)


def _fuel(quick: bool, ctx: Context, veh: Any) -> list[Row]:
    """Paper C §4's fuel study on the simulated rig, the regressors from the driven traces as the paper's."""
    from tasks.rig.params import RigParams
    from tasks.studies.fuel_mtf import fuel_study

    n = 16 if quick else 100  # as in the paper: cycles of the Short category's chain
    cycles, left_out = _short_cycles(ctx.notes["fleet"], veh, n)
    # --quick: the simulated rig's control loop at 50 Hz instead of 100 (half the CPU; the paper's dyno link ran 10 Hz)
    params = RigParams().with_(rig={"step_hz": 50.0}) if quick else None
    study = fuel_study(cycles, veh, params, seed=0, out_dir=ctx.out / "data" / "fuel-study", regressors="driven")
    s = study.summary
    reason = _fuel_reason(study.rows)
    ctx.notes["fuel_reason"] = reason
    why = (f"{len(cycles)} Short cycles (x_tot ≤ 14 km; {left_out} longer ones left out), "
           f"{'the rig at 50 Hz (--quick), ' if quick else ''}{s['n_fit']} fit, "
           f"{s['n_validate']} validated, {s['n_dropped']} dropped (the powertrain could not follow); the MTF of each "
           "driven trace (1 Hz); the sample fleet on a simulated engine: the direction is what must hold. " + reason)
    files = [str(Path(p).relative_to(ctx.out)) for p in (s.get("rows_csv"), s.get("plot")) if p]
    rows = [Row("C", "§4.2 fuel study (Figs. 7–8)", "r² components / total", "0.68 / 0.09", str(Q.C_R2),
                f"{s['r2_components']:.2f} / {s['r2_total']:.2f}", "components > total", "qualitative", why,
                "holds" if s["r2_components"] > s["r2_total"] else "does not hold", files),
            Row("C", "§4.2 fuel study (Figs. 7–8)", "MAPE components / total", "0.026 / 0.048", str(Q.C_MAPE),
                f"{s['mape_components']:.3f} / {s['mape_total']:.3f}", "components < total", "qualitative", "as above",
                "holds" if s["mape_components"] < s["mape_total"] else "does not hold", files),
            Row("C", "§4.2 fuel study", "the total MTF too weak to be trusted (r² total < 0.5)", "r² total 0.09",
                str(Q.C_TRUSTED), f"r² total {s['r2_total']:.2f}", "r² total < 0.5", "qualitative",
                "our criterion for the paper's words: the total explains less than half the fuel's variance on the "
                "validation half. " + reason, "holds" if s["r2_total"] < 0.5 else "does not hold", files),
            Row("C", "§4.2 fuel study", "coefficients b (components) / (total)",
                "(0.3982, −0.2038, 0.3558, 0.3379) / (0.6671, 0.2335)", str(Q.C_COEF),
                "(" + ", ".join(f"{b:.4f}" for b in s["coef_components"]) + ") / ("
                + ", ".join(f"{b:.4f}" for b in s["coef_total"]) + ")", "—", "differs",
                "b₀ + Σ bⱼ xⱼ on regressors and fuel normalised by their maxima; another engine, another fleet",
                "differs", files)]
    _fuel_figures(ctx, study)
    return rows


def _fuel_reason(rows: list[dict[str, Any]]) -> str:
    comp = np.asarray([[r[k] for k in ("mtf_air_n", "mtf_roll_n", "mtf_m_n")] for r in rows])
    tot = np.asarray([r["mtf_total_n"] for r in rows])
    fuel = np.asarray([r["fuel_g_per_km"] for r in rows])
    cc = np.corrcoef(np.c_[comp, tot, fuel].T)
    share = comp.std(axis=0) / tot.std()
    return (f"Over our {len(tot)} cycles the components move together: corr(F̄_air, F̄_m) = {cc[0, 2]:.2f}, "
            f"corr(F̄_air, F̄_roll) = {cc[0, 1]:.2f}, corr(F̄_roll, F̄_m) = {cc[1, 2]:.2f}; the total's spread is "
            f"{share[2]:.0%} F̄_m's, {share[0]:.0%} F̄_air's (std ratios), and corr(total, fuel) = {cc[3, 4]:.2f}. "
            "When the components are this collinear the total carries the same information, so its r² comes near "
            "the components'. The paper's cycle set is not in the dissertation, so whether its components were less "
            "collinear cannot be checked; the simulated engine (an efficiency map of speed and torque) is the other "
            "difference")


def _fuel_figures(ctx: Context, study: Any) -> None:
    s = study.summary
    ctx.figures["C6"] = (F.png(F.boxplot, study.rows), "Paper C Fig. 6: the spread of the MTF components, the total "
                         "and the fuel per distance over the study's cycles (each normalised by its maximum).")
    ctx.figures["C7"] = (F.png(F.fuel_vs_total, study.rows), "Paper C Fig. 7: fuel per distance against the total "
                         "MTF, each normalised by its maximum.")
    if s.get("plot"):
        ctx.figures["C8"] = (Path(s["plot"]).read_bytes(), "Paper C Fig. 8: fuel per distance, predicted against "
                             "measured, from the MTF components and from the total MTF (validation half).")


def _three_step_far(veh: Any, targets: dict[str, float], nlp: Any = None) -> list[Row]:
    """The three-step method on FTP-75 → NEDC, beside paper D's NLP on the same problem P2 (``nlp``: paper D's
    section's result, else solved here)."""
    from tasks.cycles import library_cycle
    from tasks.transform import transform

    ftp = library_cycle("ftp75")
    res = transform(ftp, targets, veh, method="three-step")
    nlp = nlp if nlp is not None else transform(ftp, targets, veh)
    worst, worst_nlp = (max(abs(float(d)) for d in r.rel_dev.values()) * 100 for r in (res, nlp))
    return [Row("C", "§5.4 three-step on FTP-75 → NEDC (paper D's P2)", "max |residual| [%]: three-step / NLP",
                "— (no three-step result in the papers)", Q.D_P1_P2_SAME.plus("paper D solves this P2 with its NLP "
                                                                              "and prints no three-step result"),
                f"{worst:.2g} / {worst_nlp:.1g}", "three-step > NLP", "qualitative",
                f"FTP-75's γ is 36 % above NEDC's: the paper's three steps stall ({res.solver_status} after "
                f"{res.iterations} passes), the NLP meets every target. Paper D does not say the NLP replaced the "
                "method for such targets: it calls P1 and P2 the same problems as before and the NLP an alternative "
                "to the equation-based approach", "holds" if worst > worst_nlp else "does not hold")]
