"""Beyond the papers: the dissertation's outlook (§1.5) answered with what the papers did not have.

:func:`recuperation` runs :func:`tasks.studies.recuperation.recuperation_study` (NEDC-1220 moved by
paper D's P3 to other recuperation energies at its own α, β, γ, each driven by FASTSim 3 on a BEV, an
HEV and a conventional car) and gives its rows: measurements, not verdicts — the outlook asks a
question and prints no number to compare with. Its table and figure go on the page as the section's
own HTML (:attr:`Context.section_html`), its cycles and table beside the page under ``recuperation/``.

:func:`link` gives the link study's rows (:mod:`tasks.studies.link`, run by the reproduce step in a process of
its own): paper B's regime per cycle and driver, the acceptable delay per driver, what compensation buys.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from tasks.reproduce.row import TITLE_RECUPERATION, Context, Row
from tasks.studies.link import LinkStudy, delay_text, link_section_html, reproduce_study

#: the outlook's words, as issue 22 quotes them (the dissertation itself is not on this machine)
OUTLOOK_RECUPERATION = ("\"the sensitivity of the sizing of the energy buffer or the fuel consumption in a hybrid "
                        "electric vehicle, of the recuperation energy can be evaluated by changing the available "
                        "recuperation energy in the driving cycle\" (§1.5, as quoted in issue 22)")


def _slope(x: list[float], y: list[Any]) -> float | None:
    """Least-squares slope of y against x over the points where y is known (None below two)."""
    pts = [(a, float(b)) for a, b in zip(x, y) if b is not None and np.isfinite(float(b))]
    if len(pts) < 2:
        return None
    xa, ya = np.array(pts).T
    return float(np.polyfit(xa, ya, 1)[0])


def recuperation(quick: bool, ctx: Context) -> list[Row]:
    """The recuperation study (7 points from −40 % to +40 %; ``quick``: 3 points) as measured rows."""
    from tasks.studies.recuperation import recuperation_section_html, recuperation_study

    out = ctx.out / "recuperation"
    study = recuperation_study("nedc-1220", "paper-d", points=3 if quick else 7, out_dir=out)
    ctx.section_html[TITLE_RECUPERATION] = recuperation_section_html(study, heading="")
    feas = [r for r in study.rows if r["feasible"]]
    pct = [100.0 * r["fraction"] for r in feas]
    files = [str((out / "recuperation.csv").relative_to(ctx.out))]
    rows = [Row("outlook", "§1.5 recuperation study", "feasible points of the E_recup sweep", None,
                OUTLOOK_RECUPERATION, f"{len(feas)} of {len(study.rows)}", "", "measured",
                "P3 at NEDC-1220's own α, β, γ; an infeasible point keeps the solver's reason in the table",
                "measured", files)]
    for key, what, unit in (("hev_fuel_corrected_l_per_100km", "HEV fuel, charge-corrected", "l/100 km"),
                            ("bev_kwh_per_100km", "BEV energy", "kWh/100 km"),
                            ("hev_soc_swing_pct", "HEV SOC swing (what sizes the buffer)", "% SOC"),
                            ("bev_regen_mj", "BEV regenerated energy", "MJ"),
                            ("conventional_fuel_l_per_100km", "conventional car's fuel", "l/100 km")):
        s = _slope(pct, [r.get(key) for r in feas])
        vals = [r.get(key) for r in feas]
        span = (f"{min(v for v in vals if v is not None):.4g} … {max(v for v in vals if v is not None):.4g} {unit}"
                if any(v is not None for v in vals) else "—")
        rows.append(Row("outlook", "§1.5 recuperation study", f"{what} per +10 % E_recup [{unit}]", None,
                        "the same question (first row)", None if s is None else float(f"{10.0 * s:.3g}"), "",
                        "measured", f"least-squares slope over the feasible points ({span}); the table below names "
                        "the vehicles and flags every trace miss", "measured", files))
    rows[0].why += (f"; vehicles {study.vehicles['bev']}, {study.vehicles['hev']}, {study.vehicles['conventional']} "
                    "(FASTSim 3); a cycle with more E_recup at the same α, β, γ is longer, so the per-100-km "
                    "figures and the totals move differently")
    return rows


#: the outlook's question, verbatim (dissertation §1.5, as quoted in issue 26)
OUTLOOK_QUOTE = ('"an interesting continuation would be to conduct studies for examining the effect of delays and lost '
                 'packages on the driving experience. For example, what is an acceptable delay, both for the driver '
                 'and the system, in such a setup can be a research question."')
PAPER_B_SRC = ("paper B's link, as restated in METHOD.md §9: median round trip 0.22 ms, 99.9 % under 0.27 ms, "
               "no drops, no reordering")


def link(quick: bool, ctx: Context, title: str, study: LinkStudy | None = None) -> list[Row]:
    """``equicycle reproduce``'s "beyond the papers" section: paper B's regime row, the acceptable delays
    per driver, what compensation buys; the tables and the figure go on the page as the section's own HTML
    (``ctx.section_html[title]``), the study's files beside the page under ``link/``. ``study``: the study
    already run into ``ctx.out / "link"`` (:func:`reproduce_study`); else it runs here."""
    out = ctx.out / "link"
    if study is None:
        study = reproduce_study(quick, out)
    d = study.to_dict()
    files = [str((out / "link.csv").relative_to(ctx.out)), str((out / "link.json").relative_to(ctx.out))]
    rows = []
    for r in d["paper_b"]:
        diffs = ", ".join(f"{k} {r[k]:.4g} vs {r[f'{k}_unimpaired']:.4g}" for k in ("rmsse_kmh", "iwr", "er",
                                                                                  "fuel_l_per_100km"))
        rows.append(Row("outlook", f"paper B's regime on {r['cycle']} ({'PI' if r['driver'] == 'none' else 'Smith'})",
                        "0.22 ms one way, no loss, against the unimpaired link: RMSSE [km/h], IWR, ER [%], fuel "
                        "[l/100 km]", "no problem (0.22 ms, no drops)", PAPER_B_SRC, diffs,
                        "equal within noise: RMSSE ±0.01 km/h, J2951 ratings ±0.05 pp, fuel ±0.01 l/100 km, the same "
                        "band violations", "qualitative", "a 0.44 ms round trip against a 10 ms control step: the "
                        "command acts 0.44 ms late within its step (time-weighted pedals)",
                        "holds" if r["equal_within_noise"] else "does not hold"))
    summ = d["summary"]
    lim = d["limits"]
    lim_txt = (f"completed, {lim['trace_band']['label']} ({lim['trace_band']['source']}); {lim['iwr_pct']['source']}; "
               f"RMSSE < {lim['rmsse_kmh']['high']:g} km/h (same source)")
    names = {"none": "PI driver as tuned", "smith": "Smith predictor + look-ahead"}
    for drv, per_loss in summ.items():
        txt = "; ".join(f"{lo} %: " + delay_text(v["acceptable_delay_ms"], v["first_failing_delay_ms"])
                        + (f" (fails at {v['first_failing_delay_ms']:g} ms)" if v["first_failing_delay_ms"] is not None
                           and v["acceptable_delay_ms"] is not None else "") for lo, v in per_loss.items())
        rows.append(Row("outlook", "§1.5 the outlook's question", f"largest acceptable one-way delay [ms] by loss rate, "
                        f"{names.get(drv, drv)} (worst of {', '.join(d['settings']['cycles'])})", "— (an open question)",
                        OUTLOOK_QUOTE, txt, lim_txt, "measured", "simulated rig behind a seeded impairment on the "
                        "simulated clock (tasks/rig/impair.py), the same delay and Bernoulli loss both ways; swept "
                        f"delays {', '.join(f'{x:g}' for x in d['settings']['delays_ms'])} ms × loss "
                        f"{', '.join(f'{x:g}' for x in d['settings']['losses_pct'])} %, seeds "
                        f"{', '.join(str(x) for x in d['settings']['seeds'])} ({d['settings']['runs']} runs); a point "
                        "passes when every seed does. This page's grid is smaller than the study's own: `equicycle "
                        "study link` runs delays 0–200 ms (9 values) × loss 0–10 % (5) × 3 seeds", "measured"))
    if "none" in summ and "smith" in summ:
        bits = []
        for lo in summ["none"]:
            a, b = summ["none"][lo]["acceptable_delay_ms"], summ["smith"][lo]["acceptable_delay_ms"]
            bits.append(f"{lo} %: {'none' if a is None else f'{a:g}'} → {'none' if b is None else f'{b:g}'} ms")
        rows.append(Row("outlook", "§1.5 the outlook's question", "what delay compensation buys (acceptable delay, PI → "
                        "Smith)", "—", OUTLOOK_QUOTE, "; ".join(bits), lim_txt, "measured",
                        "the Smith predictor steers the speed it predicts for when its command acts (its own model of "
                        "the car over the measured loop delay) and feeds forward the reference that far ahead",
                        "measured"))
    ctx.section_html[title] = link_section_html(study, heading="")
    for r in rows:
        r.files = files
    ctx.notes["link_study"] = {"summary": summ, "wall_s": study.wall_s, "cpu_s": study.cpu_s, "runs": len(study.rows),
                               "workers": study.workers, "quick": quick}
    return rows


__all__ = ["OUTLOOK_QUOTE", "OUTLOOK_RECUPERATION", "PAPER_B_SRC", "TITLE_RECUPERATION", "link", "recuperation"]
