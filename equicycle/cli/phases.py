"""The per-phase table of a rig run's result, for the text output of ``rig run`` (simulated, UDP and FASTSim)."""

from __future__ import annotations

from typing import Any

from equicycle.cli.output import console, table
from tasks.rig.phases import phase_rows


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
