"""The report's energy section for electrified vehicles (FASTSim rig runs): table, SOC and energy figures.

:func:`energy_section_html` is self-contained (the report places it where it likes): from the
report document's cycles and their ``rigs`` (rig metrics with ``energy``, as the FASTSim back-end
writes them) it tabulates, per cycle and vehicle, fuel [MJ, l/100 km], the HEV's charge-corrected
fuel, battery kWh/100 km, ΔSOC, SOC swing, battery throughput, regen and the trace miss (flagged,
never dropped), and draws the SOC over time (:func:`fig_soc`, from the stored traces) and the
energy per vehicle (:func:`fig_energy`). Runs without ``energy`` (the simulated rig) are left out;
with none at all the section is empty.
"""

from __future__ import annotations

import base64
import html
import io
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def _png(fig: Any) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return buf.getvalue()


def _img(png: bytes, alt: str) -> str:
    return f"<img alt='{html.escape(alt)}' src='data:image/png;base64,{base64.b64encode(png).decode()}'>"


def energy_rows(cycles: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per (cycle, FASTSim run) with the energy figures (None where they do not apply)."""
    rows = []
    for c in cycles:
        for r in c.get("rigs") or ([c["rig"]] if c.get("rig") else []):
            e = (r or {}).get("energy")
            if not e:
                continue
            b = e.get("battery") or {}
            tm = r.get("trace_miss") or {}
            rows.append({"cycle": c.get("name"), "vehicle": r.get("vehicle"), "powertrain": r.get("powertrain"),
                         "ambient_c": r.get("ambient_c"), "fuel_mj": e.get("fuel_mj"), "fuel_l_per_100km": e.get("fuel_l_per_100km"),
                         "fuel_corrected_mj": e.get("fuel_corrected_mj"),
                         "battery_kwh_per_100km": b.get("kwh_per_100km"), "delta_soc_pct": _pct(b.get("delta_soc")),
                         "soc_swing_pct": _pct(b.get("soc_swing")),
                         "throughput_mj": None if not b else b["throughput_j"] / 1e6,
                         "regen_mj": None if e.get("regen_j") is None else e["regen_j"] / 1e6,
                         "trace_miss": ("MISSED: " + f"{tm.get('missed_samples')} samples, up to "
                                        f"{tm.get('max_speed_miss_kmh', 0):.2f} km/h") if tm.get("flagged") else "none",
                         "trace": r.get("trace")})
    return rows


def _pct(x: Any) -> Any:
    return None if x is None else 100.0 * float(x)


def fig_soc(series: Sequence[tuple[str, np.ndarray, np.ndarray]]) -> bytes:
    """SOC [%] over time [s], one line per (label, t_s, soc)."""
    fig, ax = plt.subplots(figsize=(9, 3.2), dpi=100, constrained_layout=True)
    for label, t, soc in series:
        ax.plot(t, 100.0 * np.asarray(soc), lw=1.0, label=label)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("SOC [%]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="best")
    return _png(fig)


def fig_energy(rows: Sequence[dict[str, Any]]) -> bytes:
    """Battery kWh/100 km and (corrected) fuel l/100 km per run, side by side."""
    labels = [f"{r['cycle']}\n{r['vehicle']}" for r in rows]
    x = np.arange(len(rows))
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 3.4), dpi=100, constrained_layout=True)
    a1.bar(x, [r["battery_kwh_per_100km"] or 0.0 for r in rows], color="tab:green")
    a1.set_ylabel("battery [kWh/100 km]")
    fuel = [(r["fuel_corrected_mj"] if r["fuel_corrected_mj"] is not None else r["fuel_mj"]) or 0.0 for r in rows]
    a2.bar(x, fuel, color="tab:orange")
    a2.set_ylabel("fuel (HEV: charge-corrected) [MJ]")
    for a in (a1, a2):
        a.set_xticks(x, labels, fontsize=6, rotation=30, ha="right")
        a.grid(axis="y", alpha=0.3)
    return _png(fig)


def energy_section_html(doc: dict[str, Any], out_dir: str | Path, heading: str = "Energy on electrified vehicles "
                        "(FASTSim)") -> str:
    """The HTML of the energy section ("" without FASTSim runs); traces are read relative to ``out_dir``."""
    import pyarrow.parquet as pq

    rows = energy_rows(doc.get("cycles") or [])
    if not rows:
        return ""
    series = []
    for r in rows:
        p = Path(out_dir) / str(r["trace"]) if r.get("trace") else None
        if p is not None and p.is_file():
            tab = pq.read_table(p, columns=["t_s", "soc"])
            soc = tab.column("soc").to_numpy(zero_copy_only=False)
            if tab.column("soc").null_count < tab.num_rows:
                series.append((f"{r['cycle']} · {r['vehicle']}", tab.column("t_s").to_numpy(), soc))
    cols = ["cycle", "vehicle", "powertrain", "fuel_mj", "fuel_l_per_100km", "fuel_corrected_mj", "battery_kwh_per_100km",
            "delta_soc_pct", "soc_swing_pct", "throughput_mj", "regen_mj", "trace_miss"]
    head = ["cycle", "vehicle", "powertrain", "fuel [MJ]", "fuel [l/100 km]", "HEV fuel, charge-corrected [MJ]",
            "battery [kWh/100 km]", "ΔSOC [%]", "SOC swing [%]", "battery throughput [MJ]", "regen [MJ]", "trace miss"]
    if any(r.get("ambient_c") is not None for r in rows):  # a test cell at --ambient-c / rig.ambient_c (issue 37)
        cols.insert(3, "ambient_c")
        head.insert(3, "ambient [°C], soaked")
    trs = []
    for r in rows:
        tds = []
        for c in cols:
            v = r.get(c)
            cls = " class='bad'" if c == "trace_miss" and str(v).startswith("MISSED") else ""
            tds.append(f"<td{cls}>{'' if v is None else html.escape(f'{v:.4g}' if isinstance(v, float) else str(v))}</td>")
        trs.append("<tr>" + "".join(tds) + "</tr>")
    parts = [f"<h2>{html.escape(heading)}</h2>",
             "<p>Driven by FASTSim 3 (NREL) on the vehicles' own powertrain models. Battery energy is chemical "
             "(ΔSOC × capacity), per achieved distance; HEV fuel is corrected to ΔSOC = 0 by an SAE J1711-style "
             "linear correction; a trace miss (the vehicle below the reference) is shown, never dropped.</p>",
             "<table><tr>" + "".join(f"<th>{html.escape(h)}</th>" for h in head) + "</tr>" + "".join(trs) + "</table>",
             _img(fig_energy(rows), "energy per vehicle")]
    if series:
        parts.append(_img(fig_soc(series), "state of charge"))
    return "".join(parts)


__all__ = ["energy_rows", "energy_section_html", "fig_energy", "fig_soc"]
