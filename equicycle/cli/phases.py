"""The per-phase table of a rig run's result, for the text output of ``rig run`` (simulated, UDP and FASTSim)."""

from __future__ import annotations

from typing import Any

from equicycle.cli.output import console, table


def phase_rows(ph: dict[str, Any]) -> list[dict[str, Any]]:
    """One flat row per phase (distance, fuel, CO₂, wall energy, EER, RMSSE, violations) and the FTP weighting."""
    rows = []
    for r in ph["rows"]:
        j = r.get("j2951") or {}
        rows.append({"phase": r["name"], "km": r["distance_m"] / 1e3, "l/100 km": r.get("fuel_l_per_100km"),
                     "CO2 g/km": r.get("co2_g_per_km"), "wall kWh/100 km": r.get("wall_kwh_per_100km"),
                     "EER %": j.get("eer"), "RMSSE km/h": j.get("rmsse_kmh"), "violations": r["violations"]})
    w = ph.get("ftp_weighted")
    if w:
        rows.append({"phase": "FTP-75 weighted (0.43/0.57)", "km": None, "l/100 km": w["fuel_l_per_100km"],
                     "CO2 g/km": w["co2_g_per_km"], "wall kWh/100 km": None, "EER %": None, "RMSSE km/h": None,
                     "violations": None})
    return rows


def print_phase_table(metrics: dict[str, Any]) -> None:
    """Print the run's per-phase table (nothing for a cycle without phases or an invalid run)."""
    ph = metrics.get("phases")
    if not ph:
        return
    rows = phase_rows(ph)
    cols = [c for c in rows[0] if any(r[c] is not None for r in rows)]
    fmt = {"km": ".3f", "l/100 km": ".2f", "CO2 g/km": ".1f", "wall kWh/100 km": ".2f", "EER %": ".2f",
           "RMSSE km/h": ".3f"}
    note = f"CO₂ {ph['co2_g_per_l']:.0f} g/l {ph['fuel']} (EPA-420-F-18-008)"
    if ph.get("charger_efficiency"):
        note += f"; wall energy at a charger efficiency of {ph['charger_efficiency']:.2f} (assumed)"
    console.print(table(rows, cols, title=f"per phase — {note}", fmt=fmt))
