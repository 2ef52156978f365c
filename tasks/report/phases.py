"""The order report's per-phase section: the rig results of every driven cycle that has phases.

One table per rig run (:mod:`tasks.rig.phases`: distance, fuel, CO₂, BEV wall energy, J2951 EER and
RMSSE, tolerance-band violations per phase), the phases' distance sum beside the run's distance, and
FTP-75's EPA bag-weighted fuel and CO₂. Cycles without phases (a Markov-generated equivalent) have
no table; the section says so. Rendered by :func:`tasks.report.render._render_html` through one
hook line.
"""

from __future__ import annotations

import html
from typing import Any

from tasks.rig.phases import phase_rows

COLUMNS = ("phase", "km", "l/100 km", "CO2 g/km", "wall kWh/100 km", "EER %", "RMSSE km/h", "violations")


def _runs(doc: dict[str, Any]) -> list[tuple[str, dict[str, Any]]]:
    out = []
    for c in doc.get("cycles") or []:
        for r in c.get("rigs") or [c.get("rig")]:
            if r and not r.get("skipped") and r.get("phases"):
                out.append((f"{c['name']} · {r.get('vehicle')}" if c.get("rigs") else c["name"], r))
    return out


def phases_html(doc: dict[str, Any]) -> str:
    """The section's HTML: the reference per phase, then the rig runs per phase ('' when nothing has phases)."""
    from tasks.report.html_table import _html_table, _wrap

    runs = _runs(doc)
    if not runs:
        return reference_phases_html(doc)
    parts = [reference_phases_html(doc), "<h3>Per phase (rig runs of cycles with phases)</h3>"]
    for label, r in runs:
        ph = r["phases"]
        rows = phase_rows(ph)
        cols = [c for c in COLUMNS if any(x.get(c) is not None for x in rows)]
        note = (f"Σ phase distances {ph['distance_sum_m']:.1f} m (run {r.get('distance_m') or 0:.1f} m); "
                f"CO₂ {ph['co2_g_per_l']:.0f} g per litre of {ph['fuel']} (US EPA, EPA-420-F-18-008)")
        if ph.get("charger_efficiency"):
            note += f"; wall energy at an assumed charger efficiency of {ph['charger_efficiency']:.2f}"
        if ph.get("ftp_weighted"):
            note += "; FTP-75 weighted 0.43 (bags 1+2) / 0.57 (bags 3+2), 40 CFR 86.144-94(a), without the hot soak"
        parts += [f"<p><b>{html.escape(label)}</b>: {html.escape(note)}.</p>", _wrap(_html_table(rows, cols))]
    return "".join(parts)


def reference_phase_table(reference: Any, vehicle: Any) -> list[dict[str, Any]] | None:
    """The order's reference cycle per phase (distance, duration, v_max, α, β, γ, P_max with the order's vehicle),
    None for a reference without phases. A phase that never moves (NEDC-1220's leading idle) has no α, β, γ."""
    from tasks.cycles import Cycle
    from tasks.measures import measure
    from tasks.regulation import phase_summary

    if not isinstance(reference, Cycle) or not reference.phases:
        return None
    rows = []
    for p, s in zip(reference.phases, phase_summary(reference)):
        v = reference.speed_mps[p["first"]:p["end"]]
        row = {"phase": s["name"], "start [s]": s["start_s"], "duration [s]": s["duration_s"],
               "km": s["distance_m"] / 1e3, "v_max km/h": s["max_speed_kmh"], "α [m²/s²]": None, "β [-]": None,
               "γ [m/s²]": None, "P_max kW": None}
        if v.sum() > 0:
            m = measure(vehicle, v, reference.dt_s, where=f"{reference.name} {s['name']}")
            row.update({"α [m²/s²]": m["alpha"], "β [-]": m["beta"], "γ [m/s²]": m["gamma"],
                        "P_max kW": m["p_max_w"] / 1e3})
        rows.append(row)
    return rows


def reference_phases_html(doc: dict[str, Any]) -> str:
    from tasks.report.html_table import _html_table, _wrap

    rows = doc.get("reference_phases")
    if not rows:
        return ""
    ref = (doc.get("meta") or {}).get("reference")
    total = sum(r["km"] for r in rows)
    return (f"<h3>The reference {html.escape(str(ref))} per phase</h3><p>α, β, γ and P_max with "
            f"the order's vehicle; the phases' distances add up to {total:.3f} km. The equivalent cycles match the "
            f"whole reference, not its phases.</p>" + _wrap(_html_table(rows, list(rows[0]))))
