"""The validation report of an order: ``report.html`` (self-contained) and ``report.json``.

Everything in the report is **re-measured** here with :mod:`tasks.measures` from the delivered
speed traces — the transformation's own claims (``transform`` dicts) are shown beside, never
trusted. Contents:

1. reference vs candidate vs equivalent speed traces (paper C Figs 12–14);
2. speed–acceleration points against a_max(v) (paper C Fig 11);
3. speed–acceleration frequency distributions of the category and of the generated cycles,
   with their Hellinger distance to the category;
4. a paper C Table 4 style comparison (distance, mean positive speed, idle share, α, β, γ,
   MTF components, P_avg, E_recup) for the reference, the candidates (CDC) and the
   equivalents (EqDC);
5. MTF deviations |θ/θ′ − 1| of candidates and equivalents;
6. constraint checks per equivalent: targets met (|rel dev| ≤ ``tol``, P_max as a bound),
   operating modes kept (traction stays traction, idle stays idle, outside inserted segments),
   acceleration limit, same length as the candidate;
7. the rig runs (:mod:`tasks.report.rig`): per run driven against reference speed in the trace
   tolerance band with the excursions marked, the speed error, SAE J2951 with units and the
   regulations' limits where there are any, fuel; the delivered files listed with relative links;
8. for cycles with a grade: their roads (elevation over distance), the elevation gain against the
   RDE-style bound of :data:`tasks.grade.RDE_ELEVATION_GAIN_M_PER_100KM`, and the grade component
   F̄_grade in the table. Every measure of a graded cycle is taken on its slope.

:func:`build_report` writes the two files and returns the JSON document;
:func:`report_markdown` turns it into the Markdown published as a Prefect artifact.
"""

from __future__ import annotations

import base64
import html
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from equicycle.jsonable import jsonable
from equicycle.units import KMH_PER_MPS
from tasks.cycles import Cycle
from tasks.grade import RDE_ELEVATION_GAIN_M_PER_100KM, distance_m, elevation_m, grade_statistics
from tasks.measures import measure
from tasks.report.figures import (
    cycles_sa_points,
    fig_roads,
    fig_sa_distributions,
    fig_speed_accel,
    fig_traces,
    sa_histogram,
)
from tasks.report.html_table import _fmt, _html_table, _wrap
from tasks.vehicle import IDLE, TRACTION, Vehicle, a_max_mps2, modes

#: equality targets are met when |achieved/target − 1| ≤ this
DEFAULT_TOL = 1e-6
#: acceleration-limit slack [m/s²]
A_MAX_TOL_MPS2 = 1e-6
REPORT_HTML = "report.html"
REPORT_JSON = "report.json"

TABLE4_KEYS = ("duration_s", "distance_km", "mean_pos_speed_kmh", "std_speed_kmh", "mean_pos_accel_mps2",
               "std_accel_mps2", "idle_pct", "alpha", "beta", "gamma",
               "mtf_air_n", "mtf_roll_n", "mtf_m_n", "mtf_total_n", "p_avg_kw", "e_recup_kj", "p_max_kw")
EQUALITY_KEYS = ("alpha", "beta", "gamma", "p_avg_w", "e_recup_j", "delta")
#: table columns of cycles with a grade
GRADE_TABLE_KEYS = ("mtf_grade_n", "elevation_gain_m_per_100km", "max_grade_pct")


def table4_row(label: str, kind: str, c: Cycle, veh: Vehicle) -> dict[str, Any]:
    m = measure(veh, c.speed_mps, c.dt_s, where=label, grade=c.grade_frac)
    row = {"label": label, "kind": kind, "duration_s": m["duration_s"], "distance_km": m["distance_m"] / 1000.0,
           "mean_pos_speed_kmh": m["mean_pos_speed_mps"] * KMH_PER_MPS, "std_speed_kmh": m["std_speed_mps"] * KMH_PER_MPS,
           "mean_pos_accel_mps2": m["mean_pos_accel_mps2"], "std_accel_mps2": m["std_accel_mps2"],
           "idle_pct": 100.0 * m["idle_share"],
           "alpha": m["alpha"], "beta": m["beta"], "gamma": m["gamma"], "mtf_air_n": m["mtf_air_n"],
           "mtf_roll_n": m["mtf_roll_n"], "mtf_m_n": m["mtf_m_n"], "mtf_total_n": m["mtf_total_n"],
           "p_avg_kw": m["p_avg_w"] / 1000.0, "e_recup_kj": m["e_recup_j"] / 1000.0,
           "p_max_kw": m["p_max_w"] / 1000.0, "_m": m}
    if c.grade_frac is not None:
        row.update({"mtf_grade_n": m["mtf_grade_n"], "elevation_gain_m_per_100km": m["elevation_gain_m_per_100km"],
                    "max_grade_pct": 100.0 * m["max_grade"]})
    return row


def deviations(m: dict[str, Any], targets: dict[str, float]) -> dict[str, float]:
    """θ(v)/θ′ − 1 for every target (P_max included, as a plain ratio)."""
    return {k: float(m[k]) / float(t) - 1.0 for k, t in targets.items() if t not in (0, None) and k in m}


def check_equivalent(veh: Vehicle, cand: Cycle | None, eq: Cycle, targets: dict[str, float],
                     fixed_mask: np.ndarray | None = None, tol: float = DEFAULT_TOL) -> dict[str, Any]:
    """Constraint checks of one equivalent cycle, re-measured (see the module docstring)."""
    m = measure(veh, eq.speed_mps, eq.dt_s, where=eq.name, grade=eq.grade_frac)
    dev = deviations(m, targets)
    eq_targets = {k: v for k, v in dev.items() if k in EQUALITY_KEYS}
    targets_ok = all(abs(v) <= tol for v in eq_targets.values())
    p_max_ok = True
    if "p_max_w" in targets:
        p_max_ok = bool(m["p_max_w"] <= targets["p_max_w"] * (1 + tol))
    vp, a = eq.speed_mps[:-1], np.diff(eq.speed_mps) / eq.dt_s
    excess = a - a_max_mps2(vp)
    a_max_excess = float(excess.max()) if excess.size else 0.0
    out: dict[str, Any] = {
        "targets_ok": targets_ok, "max_abs_rel_dev": max((abs(v) for v in eq_targets.values()), default=0.0),
        "p_max_ok": p_max_ok, "a_max_ok": a_max_excess <= A_MAX_TOL_MPS2, "a_max_max_excess_mps2": a_max_excess,
        "tol": tol,
    }
    if cand is not None:
        same_len = len(cand) == len(eq)
        out["same_length"] = same_len
        if same_len:
            mc = modes(veh, cand.speed_mps, cand.dt_s, grade=cand.grade_frac)
            me = modes(veh, eq.speed_mps, eq.dt_s, grade=eq.grade_frac)
            free = np.ones(len(eq), bool) if fixed_mask is None else ~np.asarray(fixed_mask, bool)
            trac_diff = int(np.sum(((mc == TRACTION) != (me == TRACTION)) & free))
            idle_diff = int(np.sum(((mc == IDLE) != (me == IDLE)) & free))
            out["mode_mismatches"] = trac_diff + idle_diff
            out["modes_kept"] = trac_diff + idle_diff == 0
        else:
            out["modes_kept"] = False
    out["passed"] = bool(out["targets_ok"] and out["p_max_ok"] and out["a_max_ok"]
                         and out.get("modes_kept", True) and out.get("same_length", True))
    return out



def _img(png: bytes, alt: str) -> str:
    return f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{base64.b64encode(png).decode()}"/>'


_CSS = """
body{font-family:system-ui,Segoe UI,Helvetica,Arial,sans-serif;margin:2em auto;padding:0 1em;max-width:1250px;color:#222}
h1{font-size:1.5em} h2{font-size:1.2em;margin-top:1.6em;border-bottom:1px solid #ccc}
table{border-collapse:collapse;font-size:0.85em;margin:0.6em 0} td,th{border:1px solid #ccc;padding:3px 5px;text-align:right}
th{background:#f0f0f0} td:first-child,th:first-child{text-align:left;white-space:nowrap}
tr.reference td{background:#f4f4f4} tr.equivalent td{background:#fff5f5} tr.candidate td{background:#f5f8ff}
img{max-width:100%;height:auto} .ok{color:#170} .bad{color:#b00;font-weight:bold}
code{background:#f4f4f4;padding:1px 4px;overflow-wrap:anywhere}
.tw{max-width:100%;overflow-x:auto;margin:0.6em 0} .tw table{margin:0}
td{white-space:nowrap} th{white-space:normal;vertical-align:bottom;min-width:3.5em} .tw table.wide{font-size:0.78em} td.wrap{white-space:normal;text-align:left;min-width:14em;max-width:28em;overflow-wrap:anywhere}
ul.meta li,ul.files li{overflow-wrap:anywhere;margin:0.15em 0} figure{margin:1em 0} figcaption{font-size:0.9em;color:#444}
h3{font-size:1.05em;margin-top:1.2em}
"""


def build_report(out_dir: str | Path, *, order_id: str, vehicle: Vehicle, targets: dict[str, float],
                 items: Sequence[dict[str, Any]], reference: Cycle | None = None,
                 category: str = "", category_sa: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
                 meta: dict[str, Any] | None = None, tol: float = DEFAULT_TOL,
                 trace_tolerance: str | None = None, fleet: Any = None) -> dict[str, Any]:
    """Write ``report.html`` and ``report.json`` into ``out_dir``; return the JSON document.

    Parameters
    ----------
    items : one mapping per delivered cycle: ``name``, ``candidate`` (Cycle or None),
        ``equivalent`` (Cycle or None, e.g. when the target was infeasible), ``transform``
        (the transformation stage's summary dict or None), ``rig`` (rig metrics dict or None),
        ``fixed_mask`` (bool array of inserted samples, optional), ``error`` (str, optional).
    targets : the numeric targets (α [m²/s²], β, γ [m/s²], P_avg [W], E_recup [J], P_max [W]).
    category_sa : (v [m/s], a [m/s²], weight) points of the category's speed–acceleration
        distribution, e.g. the TPM's states with their counts (section 3's picture).
    fleet : the category chain's :class:`tasks.quality.FleetReference`; section 3's Hellinger distances of the
        pooled candidates and equivalents are :func:`tasks.quality.safd_hellinger` against it, the figure
        section 6a gives per cycle (none without it).
    trace_tolerance : the rig section's trace tolerance band, ``unece`` (±2 km/h within ±1 s, the
        default) or ``epa`` (±2 mph within ±1 s); None: ``$EQUICYCLE_TRACE_TOLERANCE`` or the default
        (:data:`tasks.report.rig.TRACE_TOLERANCES`, each with its source).
    """
    import os

    from tasks.report.rig import rig_section
    from tasks.report.rig import trace_tolerance as _band

    band = _band(trace_tolerance or os.environ.get("EQUICYCLE_TRACE_TOLERANCE"))
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    meta = meta or {}
    rows, cycles_out = _cycle_entries(items, vehicle, targets, tol, reference)
    panels, distances = _sa_panels(items, category, category_sa, fleet)
    ref_trace, traces, sa_cycles, roads = _figure_inputs(items, reference)
    figs = {"traces": fig_traces(traces, ref_trace) if traces else None,
            "roads": fig_roads(roads, RDE_ELEVATION_GAIN_M_PER_100KM) if roads else None,
            "speed_accel": fig_speed_accel(sa_cycles) if sa_cycles else None,
            "sa_distributions": fig_sa_distributions(panels) if panels else None}
    # the rig runs on the hub-dyno envelope (issue 29; tasks.rig.envelope_plot)
    from tasks.rig.envelope_plot import report_envelope_png

    figs["dyno_envelope"] = report_envelope_png(vehicle, [it.get("rig") for it in items], out_dir)

    rig = rig_section(out_dir, cycles_out, band)
    figs["rig"] = rig.pop("figures")
    rig["band"] = band["key"]
    from tasks.report.rig import J2951_COLUMNS

    rig["j2951_units"] = {k: unit for k, (_, unit) in J2951_COLUMNS.items()}
    files = _delivered_files(out_dir)
    passed = bool(cycles_out) and all(c["checks"].get("passed") for c in cycles_out)
    doc = jsonable({
        "kind": "equicycle.validation-report", "order_id": order_id, "category": category,
        "vehicle": vehicle.to_dict(), "targets": targets, "tolerance": tol, "passed": passed,
        "table4": rows, "cycles": cycles_out, "sa_hellinger_to_category": distances,
        "rig": rig, "delivered_files": files, "meta": meta,
    })
    from tasks.report.phases import reference_phase_table  # per phase (issue 37)

    doc["reference_phases"] = jsonable(reference_phase_table(reference, vehicle))
    (out_dir / REPORT_JSON).write_text(json.dumps(doc, indent=2) + "\n")
    from tasks.report.energy import energy_section_html  # FASTSim runs: energy table, SOC and energy figures

    figs["energy_html"] = energy_section_html(doc, out_dir)  # type: ignore[assignment]
    (out_dir / REPORT_HTML).write_text(_render_html(doc, figs, files))
    return doc


def _cycle_entries(items: Sequence[dict[str, Any]], vehicle: Vehicle, targets: dict[str, float], tol: float,
                   reference: Cycle | None) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Table 4's rows (reference, then each cycle's CDC and EqDC) and each cycle's report entry (deviations,
    checks, transformation, quality, rig runs)."""
    rows: list[dict[str, Any]] = []
    if reference is not None:
        rows.append(table4_row(reference.name, "reference", reference, vehicle))
    cycles_out: list[dict[str, Any]] = []
    for it in items:
        entry: dict[str, Any] = {"name": it["name"], "error": it.get("error")}
        cand, eq = it.get("candidate"), it.get("equivalent")
        if cand is not None:
            r = table4_row(f"{it['name']} CDC", "candidate", cand, vehicle)
            rows.append(r)
            entry["candidate_rel_dev"] = deviations(r["_m"], targets)
        if eq is not None:
            r = table4_row(f"{it['name']} EqDC", "equivalent", eq, vehicle)
            rows.append(r)
            entry["equivalent_rel_dev"] = deviations(r["_m"], targets)
            entry["checks"] = check_equivalent(vehicle, cand, eq, targets, it.get("fixed_mask"), tol)
        else:
            entry["checks"] = {"passed": False, "reason": it.get("error") or "no equivalent cycle"}
        entry["transform"] = it.get("transform")
        entry["quality"], entry["guards"], entry["attempts"] = it.get("quality"), it.get("guards"), it.get("attempts")
        _rig_entry(entry, it)
        cycles_out.append(entry)
    for r in rows:
        r.pop("_m", None)
    return rows, cycles_out


def _rig_entry(entry: dict[str, Any], it: dict[str, Any]) -> None:
    """The cycle's rig runs in its entry; a driven cycle passes only if its rig run counts."""
    entry["rig"] = rig = it.get("rig")
    if it.get("rigs"):  # several rig vehicles (FASTSim orders): every run
        entry["rigs"] = it["rigs"]
    if rig is not None and not rig.get("skipped"):
        from tasks.rig.step import rig_failure

        why = next((w for w in map(rig_failure, it.get("rigs") or [rig]) if w is not None), None)
        entry["checks"]["rig_completed"] = why is None
        if why is not None:
            entry["checks"]["passed"] = False
            entry["checks"]["reason"] = why


def _sa_panels(items: Sequence[dict[str, Any]], category: str,
               category_sa: tuple[np.ndarray, np.ndarray, np.ndarray] | None, fleet: Any = None
               ) -> tuple[list[tuple[str, np.ndarray]], dict[str, float]]:
    """The speed–acceleration distributions (category, candidates, equivalents) to draw, and the pooled
    candidates' and equivalents' SAFD Hellinger distances to the category's chain (section 6a's figure)."""
    from tasks.quality import safd_hellinger

    cand_sp = [it["candidate"].speed_mps for it in items if it.get("candidate") is not None]
    eq_sp = [it["equivalent"].speed_mps for it in items if it.get("equivalent") is not None]
    panels: list[tuple[str, np.ndarray]] = []
    distances: dict[str, float] = {}
    h_cat = None
    if category_sa is not None and len(category_sa[0]):
        h_cat = sa_histogram(category_sa[0], category_sa[1], category_sa[2])
        panels.append((f"category {category}".strip(), h_cat))
    for title, sp in (("candidates (CDC)", cand_sp), ("equivalents (EqDC)", eq_sp)):
        if sp:
            v, a = cycles_sa_points(sp)
            h = sa_histogram(v, a)
            panels.append((title, h))
            if fleet is not None:
                distances[title.split()[0]] = safd_hellinger(fleet, sp)
    return panels, distances


def _figure_inputs(items: Sequence[dict[str, Any]], reference: Cycle | None) -> tuple[Any, list[dict[str, Any]],
                                                                                   list[tuple], list[dict[str, Any]]]:
    """What the figures draw: the reference trace, each cycle's traces, the (v, a) cycles and the roads."""
    ref_trace = (reference.name, reference.t_s, reference.speed_mps) if reference is not None else None
    traces = [{"name": it["name"],
               "candidate": (it["candidate"].t_s, it["candidate"].speed_mps) if it.get("candidate") is not None else None,
               "equivalent": (it["equivalent"].t_s, it["equivalent"].speed_mps) if it.get("equivalent") is not None else None}
              for it in items]
    sa_cycles = []
    for it in items:
        for kind in ("candidate", "equivalent"):
            if it.get(kind) is not None:
                sa_cycles.append((it["name"], kind, it[kind].speed_mps, it[kind].dt_s))
    roads = []
    for it in items:
        row: dict[str, Any] = {"name": it["name"]}
        for kind in ("candidate", "equivalent"):
            c = it.get(kind)
            if c is not None and c.grade_frac is not None:
                x = distance_m(c.speed_mps, c.dt_s)
                gain = float(grade_statistics(c.speed_mps, c.dt_s, c.grade_frac)["elevation_gain_m_per_100km"])
                row[kind] = (x, elevation_m(c.speed_mps, c.dt_s, c.grade_frac), gain)
        if len(row) > 1:
            roads.append(row)
    return ref_trace, traces, sa_cycles, roads


#: how targets and their deviations are shown: key → (symbol, unit, factor from SI to the unit)
TARGET_DISPLAY: dict[str, tuple[str, str, float]] = {
    "alpha": ("α", "m²/s²", 1.0), "beta": ("β", "–", 1.0), "gamma": ("γ", "m/s²", 1.0),
    "delta": ("δ", "m/s²", 1.0), "p_avg_w": ("P_avg", "kW", 1e-3), "e_recup_j": ("E_recup", "kJ", 1e-3),
    "p_max_w": ("P_max", "kW", 1e-3),
}
#: targets that are upper bounds (shown as "≤ bound: holds"), not equalities
BOUND_KEYS = ("p_max_w",)


def _target_text(k: str, v: Any) -> str:
    sym, unit, f = TARGET_DISPLAY.get(k, (k, "", 1.0))
    val = _fmt(float(v) * f) if isinstance(v, (int, float)) else _fmt(v)
    rel = "≤" if k in BOUND_KEYS else "="
    return f"{html.escape(sym)} {rel} {val}{'' if unit in ('', '–') else ' ' + html.escape(unit)}"


def _delivered_files(out_dir: Path) -> list[str]:
    """The delivered files of the order folder, relative paths (cycles, candidates, rig runs, TPM)."""
    out: list[str] = []
    for pattern in ("cycles/*", "candidates/*", "rig/*", "tpm.parquet"):
        out += sorted(p.relative_to(out_dir).as_posix() for p in out_dir.glob(pattern) if p.is_file())
    return out


def _files_html(files: Sequence[str]) -> str:
    if not files:
        return ""
    groups: dict[str, list[str]] = {}
    for f in files:
        groups.setdefault(f.split("/")[0] if "/" in f else "", []).append(f)
    what = {"cycles": "equivalent cycles (the deliverable)", "candidates": "the Markov candidates they were made from",
            "rig": "rig runs: metrics (JSON) and 10-Hz traces (Parquet)", "": "the category's TPM, the lineage"}
    items = []
    for g, fs in groups.items():
        links = ", ".join(f'<a href="{html.escape(f)}">{html.escape(f)}</a>' for f in fs)
        items.append(f"<li>{html.escape(what.get(g, g))}: {links}</li>")
    return ("<h2>Delivered files</h2><p>Relative to this report's folder (the delivery can be moved as a whole); "
            "<code>manifest.json</code> holds their checksums and lineage.</p><ul class='files'>"
            + "".join(items) + "</ul>")


def _render_html(doc: dict[str, Any], figs: dict[str, Any], files: Sequence[str] = ()) -> str:
    oid = html.escape(str(doc["order_id"]))
    verdict = ('<span class="ok">all checks passed</span>' if doc["passed"]
               else '<span class="bad">some checks FAILED</span>')
    tgt = "; ".join(_target_text(k, v) for k, v in doc["targets"].items())
    parts = [f"<!DOCTYPE html><html><head><meta charset='utf-8'>"
             f"<meta name='viewport' content='width=device-width, initial-scale=1'><title>equicycle order {oid}</title>"
             f"<style>{_CSS}</style></head><body>",
             f"<h1>Validation report — order <code>{oid}</code></h1>",
             f"<p>Category <b>{html.escape(str(doc['category']))}</b>, vehicle <b>{html.escape(doc['vehicle']['name'])}</b>. "
             f"Targets: {tgt}. Tolerance on equality targets: |θ/θ′ − 1| ≤ {doc['tolerance']:.0e}; bounds hold when the "
             f"achieved value is within them. Verdict: {verdict}.</p>"]
    meta = doc.get("meta") or {}
    if meta:
        items = "".join(f"<li>{html.escape(str(k))}: <code>{html.escape(json.dumps(v) if not isinstance(v, str) else v)}</code></li>"
                        for k, v in meta.items())
        parts.append(f"<ul class='meta'>{items}</ul>")
    parts.append(_durations_html(doc, meta))
    parts.append(_files_html(files))
    if figs.get("traces"):
        parts += ["<h2>1. Speed traces: reference, candidates and equivalents (paper C Figs 12–14)</h2>",
                  _img(figs["traces"], "speed traces")]
    scheme = ("A sample's acceleration in sections 2 and 3 is the forward difference (v<sub>k+1</sub> − v<sub>k</sub>)/Δt, "
              "put at the speed v<sub>k</sub> it starts from: the TPM's state (speed, acceleration to the next sample) "
              "and the form of the transformation's limit v<sub>k+1</sub> − v<sub>k</sub> ≤ a<sub>max</sub>(v<sub>k</sub>) Δt. "
              "It is the same number as the measures' backward difference a<sub>k+1</sub> of the next sample.")
    if figs.get("speed_accel"):
        parts += ["<h2>2. Speed–acceleration against a_max (paper C Fig 11)</h2>", f"<p>{scheme}</p>",
                  _img(figs["speed_accel"], "speed-accel")]
    if figs.get("sa_distributions"):
        d = doc.get("sa_hellinger_to_category") or {}
        dist = ("Hellinger distance of the pooled cycles' SAFD to the category's chain (5 km/h × 0.5 m/s² bins, "
                "the realism figure section 6a gives per cycle): " + ", ".join(f"{k} {v:.3f}" for k, v in d.items())
                + ". ") if d else ""
        parts += ["<h2>3. Speed–acceleration frequency distributions</h2>",
                  f"<p>Share of samples per 2 km/h × 1 km/h/s (0.278 m/s²) bin, log colour scale. {dist}"
                  f"Same difference scheme as section 2.</p>",
                  _img(figs["sa_distributions"], "speed-accel distributions")]
    graded = any("mtf_grade_n" in r for r in doc["table4"])
    if figs.get("roads"):
        parts += ["<h2>Roads: elevation over travelled distance</h2>",
                  f"<p>Cycles with a grade are measured on their slope (modes, α, β, γ, power), and their grade "
                  f"component F̄_grade = m δ joins the MTF (table 4). The elevation gain is the sum of the climbs "
                  f"v Δt sin θ, per 100 km; the RDE-style bound is {RDE_ELEVATION_GAIN_M_PER_100KM:.0f} m/100 km.</p>",
                  _img(figs["roads"], "roads")]
    parts.append("<h2>4. Statistics (paper C Table 4 style)</h2>")
    parts.append("<p>Measured on the delivered traces; acceleration is the backward difference "
                 "a<sub>k</sub> = (v<sub>k</sub> − v<sub>k−1</sub>)/Δt of the measures (the same differences as sections 2–3). "
                 "Mean positive acceleration: over the samples with a<sub>k</sub> &gt; 0.</p>")
    from tasks.report.tables import one_precision_per_column

    t4_cols = ["label", *TABLE4_KEYS, *(GRADE_TABLE_KEYS if graded else ())]
    parts.append(_wrap(_html_table(one_precision_per_column(doc["table4"], t4_cols[1:]), t4_cols,
                                   [TABLE4_HEADERS.get(k, k) for k in ("label", *TABLE4_KEYS,
                                                                       *(GRADE_TABLE_KEYS if graded else ()))],
                                   cls_key="kind")))
    parts.append(_deviations_html(doc))
    parts.append(_checks_html(doc))
    from tasks.report.quality_section import quality_html

    parts.append(quality_html(doc))
    parts.append(_rig_html(doc.get("rig") or {}, figs.get("rig") or []))
    from tasks.report.phases import phases_html  # per phase (issue 37)

    parts.append(phases_html(doc))
    if figs.get("dyno_envelope"):  # the runs' operating points on the hub-dyno envelope (issue 29)
        dyno = [(c["name"], (c.get("rig") or {}).get("dyno") or {}) for c in doc["cycles"]]
        from tasks.report.rig import dyno_note

        notes = "; ".join(html.escape(dyno_note(n, d)) for n, d in dyno if d)
        parts += ["<h3>Hub-dyno envelope (axle torque against axle speed)</h3>", f"<p>{notes}.</p>",
                  _img(figs["dyno_envelope"], "dyno envelope")]
    if figs.get("energy_html"):  # its own wide tables scroll in their box like the others
        parts.append(f"<div class='tw'>{figs['energy_html']}</div>")
    parts.append("</body></html>\n")
    return "".join(parts)


def _durations_html(doc: dict[str, Any], meta: dict[str, Any]) -> str:
    """The paragraph on the candidates' durations against the order's and the reference's."""
    parts: list[str] = []
    durs = [r["duration_s"] for r in doc["table4"] if r.get("kind") == "candidate"]
    if durs:
        want = meta.get("duration_s")
        ref = next((r for r in doc["table4"] if r.get("kind") == "reference"), None)
        parts.append(
            "<p><b>Durations.</b> The candidates last " + ", ".join(f"{d:.0f} s" for d in durs)
            + (f" against the reference's {ref['duration_s']:.0f} s" if ref else "")
            + ". A candidate is a Markov chain run until its first standstill at or after the order's duration"
            + (f" ({float(want):.0f} s)" if want is not None else "")
            + ", so it is as long as that or longer; the duration is not an equivalence target (α, β, γ are per "
              "metre travelled and per sample of a mode, not per second). The transformation keeps each "
              "candidate's samples, so an equivalent is exactly as long as its candidate (checked in section 6).</p>")
    return "".join(parts)


def _deviations_html(doc: dict[str, Any]) -> str:
    """Section 5: every cycle's MTF deviations θ/θ′ − 1 (bounds as achieved against the bound)."""
    parts: list[str] = []
    keys = list(doc["targets"])
    dev_rows = []
    for c in doc["cycles"]:
        for kind in ("candidate", "equivalent"):
            d = c.get(f"{kind}_rel_dev")
            if d is not None:
                row = {"cycle": f"{c['name']} {'CDC' if kind == 'candidate' else 'EqDC'}", "kind": kind}
                for k in keys:
                    v = d.get(k)
                    if k in BOUND_KEYS and v is not None:
                        t = float(doc["targets"][k])
                        sym, unit, f = TARGET_DISPLAY.get(k, (k, "", 1.0))
                        got = (1.0 + float(v)) * t
                        row[k] = (f"{_fmt(got * f)} {unit} ≤ {_fmt(t * f)} {unit}: "
                                  f"{'holds' if got <= t * (1 + doc['tolerance']) else 'VIOLATED'}")
                    else:
                        row[k] = v
                dev_rows.append(row)
    parts.append("<h2>5. MTF deviations θ/θ′ − 1</h2>")
    parts.append("<p>Relative deviation of each measure from its target (dimensionless; 0 is on target). "
                 "Bounds (P_max) are shown as achieved against bound.</p>")
    dev_headers = ["cycle"] + [(f"{TARGET_DISPLAY.get(k, (k,))[0]} ≤ bound" if k in BOUND_KEYS
                                else f"{TARGET_DISPLAY.get(k, (k,))[0]}/{TARGET_DISPLAY.get(k, (k,))[0]}′ − 1 [–]")
                               for k in keys]
    parts.append(_wrap(_html_table(dev_rows, ["cycle", *keys], dev_headers, cls_key="kind")))
    return "".join(parts)


def _checks_html(doc: dict[str, Any]) -> str:
    """Section 6: the re-measured constraint checks of every cycle."""
    parts: list[str] = []
    chk_rows = []
    for c in doc["cycles"]:
        ch, tr = c.get("checks") or {}, c.get("transform") or {}
        chk_rows.append({"cycle": c["name"], "passed": ch.get("passed"), "targets_ok": ch.get("targets_ok"),
                         "max_abs_rel_dev": ch.get("max_abs_rel_dev"), "modes_kept": ch.get("modes_kept"),
                         "mode_mismatches": ch.get("mode_mismatches"), "a_max_ok": ch.get("a_max_ok"),
                         "p_max_ok": ch.get("p_max_ok"), "same_length": ch.get("same_length"),
                         "rig_completed": ch.get("rig_completed"), "solver_status": tr.get("status"),
                         "iterations": tr.get("iterations"), "solve_s": tr.get("solve_s"),
                         "error": c.get("error") or ch.get("reason")})
    parts.append("<h2>6. Constraint checks (re-measured)</h2>")
    chk_cols = [c for c in CHECK_HEADERS if c != "error" or any(r.get("error") for r in chk_rows)]  # no empty column
    parts.append(_wrap(_html_table(chk_rows, chk_cols, [CHECK_HEADERS[c] for c in chk_cols], wrap_cols=("error",))))
    return "".join(parts)


TABLE4_HEADERS = {
    "label": "cycle", "duration_s": "duration [s]", "distance_km": "distance [km]",
    "mean_pos_speed_kmh": "mean pos. speed [km/h]", "std_speed_kmh": "std. speed [km/h]",
    "mean_pos_accel_mps2": "mean pos. accel. [m/s²]", "std_accel_mps2": "std. accel. [m/s²]",
    "idle_pct": "idle [%]", "alpha": "α [m²/s²]", "beta": "β [–]", "gamma": "γ [m/s²]", "mtf_air_n": "F̄_air [N]",
    "mtf_roll_n": "F̄_roll [N]", "mtf_m_n": "F̄_m [N]", "mtf_total_n": "MTF [N]", "p_avg_kw": "P_avg [kW]",
    "e_recup_kj": "E_recup [kJ]", "p_max_kw": "P_max [kW]", "mtf_grade_n": "F̄_grade [N]",
    "elevation_gain_m_per_100km": "elevation gain [m/100 km]", "max_grade_pct": "max grade [%]",
}
CHECK_HEADERS = {
    "cycle": "cycle", "passed": "passed", "targets_ok": "targets met", "max_abs_rel_dev": "max |rel. dev.| [–]",
    "modes_kept": "modes kept", "mode_mismatches": "mode changes [samples]", "a_max_ok": "a_max respected",
    "p_max_ok": "P_max bound holds", "same_length": "same length as candidate", "rig_completed": "rig run completed",
    "solver_status": "solver status", "iterations": "IPOPT iterations", "solve_s": "solve time [s]",
    "error": "error / reason",
}


def _rig_html(rig: dict[str, Any], figures: Sequence[tuple[str, str, bytes]]) -> str:
    from tasks.report.rig import J2951_COLUMNS, J2951_LIMITS, J2951_LIMITS_SCOPE, TRACE_TOLERANCES

    runs = rig.get("runs") or []
    out = ["<h2>7. Rig runs: speed tracking, drive quality and fuel</h2>"]
    if not runs:
        out.append("<p>No rig runs in this order.</p>")
        return "".join(out)
    band = TRACE_TOLERANCES[rig["band"]]
    others = [v["label"] for k, v in TRACE_TOLERANCES.items() if k != rig["band"]]
    out.append(f"<p>Trace tolerance band: <b>{html.escape(band['label'])}</b> — {html.escape(band['source'])}. "
               f"The band at time t runs from the lowest reference speed within ±{band['time_tol_s']:g} s minus the "
               f"speed tolerance to the highest plus it; each contiguous stretch outside it is one excursion. "
               f"Other band{'s' if len(others) != 1 else ''}: {html.escape(', '.join(others))} "
               f"(choose with <code>EQUICYCLE_TRACE_TOLERANCE=unece|epa</code> when running the order).</p>")
    # the runs' table: verdicts, fuel
    rows = []
    for r in runs:
        rows.append({"cycle": r["cycle"], "completed": r.get("completed"), "reason": r.get("reason"),
                     "road": r.get("road"), "band_violations": r.get("band_violations"),
                     "distance_km": r.get("distance_km"), "fuel_g": r.get("fuel_g"),
                     "fuel_l_per_100km": r.get("fuel_l_per_100km"),
                     "trace": r.get("trace")})
    heads = {"cycle": "cycle", "completed": "completed", "reason": "reason", "road": "road",
             "band_violations": f"excursions outside the band ({band['label'].split(':')[0]}) [count]",
             "distance_km": "distance driven [km]", "fuel_g": "fuel [g]", "fuel_l_per_100km": "fuel [l/100 km]",
             "trace": "trace file"}
    if not any(r.get("reason") for r in rows):  # no empty column
        heads.pop("reason")
    tbl = _html_table(rows, list(heads), list(heads.values()), wrap_cols=("reason", "trace"))
    for r in rows:  # the trace file as a link
        if r.get("trace"):
            t = html.escape(str(r["trace"]))
            tbl = tbl.replace(f"<td class='wrap'>{t}</td>", f"<td class='wrap'><a href=\"{t}\">{t}</a></td>", 1)
    out += ["<h3>Runs and fuel</h3>", _wrap(tbl)]
    # J2951 with units and limits
    jrows = []
    for r in runs:
        row = {"cycle": r["cycle"]}
        for k in J2951_COLUMNS:
            v = (r.get("j2951") or {}).get(k)
            ok = (r.get("j2951_within_limits") or {}).get(k)
            row[k] = None if v is None else (f"{_fmt(v)} {'✔' if ok else '✘'}" if ok is not None else v)
        jrows.append(row)
    limit_row = {"cycle": "acceptance limit"}
    for k in J2951_COLUMNS:
        if k in J2951_LIMITS:
            lo, hi, _ = J2951_LIMITS[k]
            unit = J2951_COLUMNS[k][1]
            limit_row[k] = (f"{lo:+.1f} … {hi:+.1f} {unit}" if lo is not None and hi is not None
                            else f"< {hi:g} {unit}" if hi is not None else f"> {lo:g} {unit}")
        else:
            limit_row[k] = "none in a regulation"
    jrows.append(limit_row)
    srcs = "; ".join(f"{J2951_COLUMNS[k][0].split(',')[0]}: {src}" for k, (_, _, src) in J2951_LIMITS.items())
    out += ["<h3>SAE J2951 drive-quality metrics</h3>",
            "<p>Ratings of the driven against the reference trace at 10 Hz (SAE J2951): ER, DR, EER, ASCR and IWR are "
            "relative differences in per cent (0 % is a perfect trace); RMSSE is in km/h. SAE J2951 sets no limits; "
            f"limits are shown only where a regulation gives them ({html.escape(srcs)}). "
            f"{html.escape(J2951_LIMITS_SCOPE)}</p>",
            _wrap(_html_table(jrows, ["cycle", *J2951_COLUMNS],
                              ["cycle", *(f"{n} [{u}]" for n, u in J2951_COLUMNS.values())]))]
    if figures:
        out.append("<h3>Driven against reference speed, per run</h3>"
                   "<p>Top: reference (grey) and driven (red, dashed) speed inside the tolerance band (light grey); "
                   "samples outside the band are red dots. Bottom: the speed error driven − reference with the "
                   "error the band allows there (it widens where the reference changes within the time tolerance).</p>")
        for name, fig_name, png in figures:
            out.append(f"<figure><figcaption>{html.escape(name)} — {html.escape(fig_name)}</figcaption>"
                       f"{_img(png, f'{name}: {fig_name}')}</figure>")
    return "".join(out)


def report_markdown(doc: dict[str, Any]) -> str:
    """A Markdown summary of the report (Prefect artifact)."""
    lines = [f"# Order `{doc['order_id']}` — {'passed' if doc['passed'] else 'FAILED'}", "",
             f"Category **{doc['category']}**, vehicle **{doc['vehicle']['name']}**.", "",
             "| cycle | distance [km] | mean pos. speed [km/h] | idle [%] | α | β | γ | F̄_air | F̄_roll | F̄_m |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in doc["table4"]:
        lines.append(f"| {r['label']} | {r['distance_km']:.2f} | {r['mean_pos_speed_kmh']:.1f} | {r['idle_pct']:.1f} | "
                     f"{r['alpha']:.1f} | {r['beta']:.3f} | {r['gamma']:.4f} | {r['mtf_air_n']:.1f} | "
                     f"{r['mtf_roll_n']:.1f} | {r['mtf_m_n']:.1f} |")
    lines += ["", "| cycle | passed | max rel dev | modes kept | a_max ok | fuel [l/100 km] |", "|---|---|---|---|---|---|"]
    for c in doc["cycles"]:
        ch, rig = c.get("checks") or {}, c.get("rig") or {}
        fuel = rig.get("fuel_l_per_100km")
        lines.append(f"| {c['name']} | {ch.get('passed')} | {ch.get('max_abs_rel_dev', float('nan')):.2e} | "
                     f"{ch.get('modes_kept')} | {ch.get('a_max_ok')} | {'' if fuel is None else f'{fuel:.2f}'} |")
    return "\n".join(lines) + "\n"
