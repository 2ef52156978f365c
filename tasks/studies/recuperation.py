"""The outlook's recuperation study (dissertation §1.5): what the recuperation energy of a cycle does to
a BEV, an HEV and a conventional car.

"The sensitivity of the sizing of the energy buffer or the fuel consumption in a hybrid electric
vehicle, of the recuperation energy can be evaluated by changing the available recuperation energy
in the driving cycle." Paper D's P3 changes E_recup at equal α, β, γ; FASTSim's powertrains use it.

:func:`recuperation_study`:

1. the reference (NEDC-1220 by default, any cycle or an order's delivered equivalent) is measured
   with the measures vehicle (``paper-d`` by default, or a FASTSim vehicle's mapping): α, β, γ and
   E_recup = −Σ_braking P_k Δt (:func:`tasks.vehicle.power_w`);
2. P3 (:func:`tasks.transform.core.transform`, the public transformation API) moves it to
   E′_recup = (1 + f) E_recup for ``points`` fractions f evenly from −``span`` to +``span``
   (default 7 points, ±40 %), at the reference's own α, β, γ. A point the NLP cannot reach is
   kept in the table as infeasible with the solver's reason (never dropped);
3. each feasible cycle is driven on the BEV, the HEV (defaults: 2022 Tesla Model 3 RWD,
   2016 Toyota Prius Two) and the conventional car (2012 Ford Fusion) by the FASTSim back-end
   (:func:`tasks.rig.fastsim_backend.run_fastsim`);
4. against E′_recup the table gives: HEV fuel charge-corrected to ΔSOC = 0 (SAE J1711-style
   linear correction) [MJ, l/100 km]; BEV kWh/100 km; battery throughput (out + in) [MJ] and SOC
   swing (max − min) [%] of BEV and HEV — what sizes the energy buffer; regenerated energy [MJ];
   the conventional car's fuel; every run's trace miss, flagged.

Note what P3 does at fixed duration: α, β, γ are per metre, E_recup is a total, so a cycle with
more E′_recup at the same α, β, γ is also longer (the ``distance_km`` column). The per-100-km figures
and the totals (MJ) therefore move differently; both are in the table, and so are the trends with the
length divided out: each energy per MJ of traction energy at the wheels, E_trac = F̄ · x_tot of the
measures vehicle (:func:`per_traction_mj`). Each run's excursions outside the trace band
(:mod:`tasks.rig.trace_band`, the one setting) are in ``{bev,hev,conventional}_band_excursions``.

:func:`recuperation_section_html` renders the result for a report page (``equicycle reproduce``
may place it as a "beyond the papers" section).
"""

from __future__ import annotations

import base64
import html
import io
import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from equicycle.errors import InfeasibleTargetError, InputError, SolverError
from equicycle.jsonable import jsonable
from tasks.cycles import Cycle, resolve_cycle, write_cycle
from tasks.rig.tables import write_rows_csv
from tasks.rig.trace_band import trace_band
from tasks.vehicle import Vehicle, load_vehicle

DEFAULT_BEV = "2022 Tesla Model 3 RWD"
DEFAULT_HEV = "2016 Toyota Prius Two"
DEFAULT_CONVENTIONAL = "2012 Ford Fusion"
#: the keys P3 holds (the reference's own values) and the one it moves
HELD = ("alpha", "beta", "gamma")


@dataclass
class RecuperationStudy:
    """The study's result: ``rows`` (one per E′_recup point), the reference's measures, the files."""

    reference: str
    measures_vehicle: str
    vehicles: dict[str, str]
    reference_measures: dict[str, float]
    rows: list[dict[str, Any]]
    plot: str | None = None
    table_csv: str | None = None
    wall_s: float = 0.0
    files: list[str] = field(default_factory=list)

    @property
    def infeasible(self) -> list[dict[str, Any]]:
        return [r for r in self.rows if not r["feasible"]]

    def to_dict(self) -> dict[str, Any]:
        return jsonable({"reference": self.reference, "measures_vehicle": self.measures_vehicle,
                         "vehicles": self.vehicles, "reference_measures": self.reference_measures,
                         "n_points": len(self.rows), "n_feasible": sum(r["feasible"] for r in self.rows),
                         "infeasible": [{"fraction": r["fraction"], "e_recup_j": r["e_recup_j"], "reason": r["reason"]}
                                        for r in self.infeasible],
                         "trace_misses": [{"fraction": r["fraction"], "vehicle": k} for r in self.rows
                                          for k in ("bev", "hev", "conventional") if r.get(f"{k}_trace_miss")],
                         "trace_band": trace_band().to_dict(),
                         "charge_correction": "SAE J1711-style linear correction from single passes at initial SOC "
                                              "30/50/70 % of the window (tasks/rig/fastsim_backend.py)",
                         "rows": self.rows, "plot": self.plot, "table_csv": self.table_csv, "wall_s": self.wall_s,
                         "files": self.files})


def sweep_fractions(points: int = 7, span: float = 0.4) -> list[float]:
    """``points`` fractions f evenly from −span to +span (0 included when ``points`` is odd)."""
    if points < 2 or not (0.0 < span < 1.0):
        raise InputError(f"recuperation study: need points ≥ 2 and 0 < span < 1 (got points={points}, span={span})")
    return [float(x) for x in np.linspace(-span, span, points)]


def _drive(cycle: Cycle, spec: str, key: str) -> dict[str, Any]:
    from tasks.rig.fastsim_backend import run_fastsim

    run, m = run_fastsim(cycle, spec)
    out: dict[str, Any] = {f"{key}_completed": m["completed"]}
    if not m["valid"]:
        out[f"{key}_reason"] = m["reason"]
        return out
    e, tm = m["energy"], m["trace_miss"]
    b = e.get("battery") or {}
    out[f"{key}_trace_miss"] = bool(tm["flagged"])
    out[f"{key}_trace_miss_kmh"] = tm["max_speed_miss_kmh"]
    out[f"{key}_braking_mj"] = e["braking_energy_j"] / 1e6
    out[f"{key}_band_excursions"] = m["tolerance_violations"]  # in m["tolerance_band"] (tasks.rig.trace_band)
    if e.get("fuel_j") is not None:
        out[f"{key}_fuel_mj"] = e["fuel_mj"]
        out[f"{key}_fuel_l_per_100km"] = e["fuel_l_per_100km"]
    if e.get("fuel_corrected_j") is not None:
        cc = e["charge_correction"]
        out.update({f"{key}_fuel_corrected_mj": e["fuel_corrected_mj"],
                    f"{key}_fuel_corrected_l_per_100km": e["fuel_corrected_l_per_100km"],
                    f"{key}_fuel_cs_mj": cc["fuel_cs_j"] / 1e6, f"{key}_correction_spread": cc["spread_frac"]})
    if b:
        out[f"{key}_battery_net_mj"] = b["net_j"] / 1e6
        out.update({f"{key}_kwh_per_100km": b["kwh_per_100km"], f"{key}_delta_soc_pct": 100 * b["delta_soc"],
                    f"{key}_throughput_mj": b["throughput_j"] / 1e6, f"{key}_soc_swing_pct": 100 * b["soc_swing"]})
    if e.get("regen_j") is not None:
        out[f"{key}_regen_mj"] = e["regen_j"] / 1e6
    return out


def recuperation_study(reference: Cycle | str = "nedc-1220", vehicle: Vehicle | str | None = "paper-d",
                       bev: str = DEFAULT_BEV, hev: str = DEFAULT_HEV, conventional: str = DEFAULT_CONVENTIONAL,
                       points: int = 7, span: float = 0.4, out_dir: str | Path | None = None,
                       on_progress: Callable[[int, int], Any] | None = None) -> RecuperationStudy:
    """Run the study (module docstring); with ``out_dir`` write the cycles, ``recuperation.csv``,
    ``recuperation.json``, ``recuperation.png`` and ``recuperation.html`` (table and plot) there."""
    from tasks.measures import measure
    from tasks.transform.core import targets_from_cycle, transform

    t0 = time.perf_counter()
    ref = reference if isinstance(reference, Cycle) else resolve_cycle(reference)
    veh = load_vehicle(vehicle)
    m_ref = measure(veh, ref.speed_mps, ref.dt_s, where=ref.name, grade=ref.grade_frac)
    e_ref = float(m_ref["e_recup_j"])
    if e_ref <= 0:
        raise InputError(f"{ref.name}: no recuperation energy for {veh.name} (E_recup = {e_ref:g} J): nothing to sweep")
    held = targets_from_cycle(ref, veh, HELD)
    fracs = sweep_fractions(points, span)
    rows: list[dict[str, Any]] = []
    files: list[str] = []
    out = Path(out_dir) if out_dir is not None else None
    for i, f in enumerate(fracs):
        target = e_ref * (1.0 + f)
        row: dict[str, Any] = {"fraction": f, "e_recup_j": target, "feasible": False, "reason": None}
        try:
            res = transform(ref, {**held, "e_recup_j": target}, veh)
        except (InfeasibleTargetError, SolverError) as exc:
            row["reason"] = str(exc).splitlines()[0]
        else:
            cyc = res.cycle
            cyc.name = f"{ref.name}-erecup{'+' if f >= 0 else '−'}{abs(f) * 100:.0f}pct"
            ach = measure(veh, cyc.speed_mps, cyc.dt_s, grade=cyc.grade_frac)
            row.update({"feasible": True, "e_recup_achieved_j": float(ach["e_recup_j"]),
                        "max_abs_rel_dev": res.check.max_abs_rel_dev if res.check else None,
                        "p_avg_w": float(ach["p_avg_w"]), "p_max_w": float(ach["p_max_w"]),
                        "distance_km": float(np.sum(cyc.speed_mps) * cyc.dt_s / 1e3)})
            # the traction energy at the wheels of the measures vehicle, E_trac = F̄ · x_tot [J] (F̄ is per metre)
            row["traction_mj"] = float(ach["mtf_total_n"]) * float(ach["distance_m"]) / 1e6
            for key, spec in (("bev", bev), ("hev", hev), ("conventional", conventional)):
                row.update(_drive(cyc, spec, key))
            row.update(per_traction_mj(row))
            if out is not None:
                files.append(str(write_cycle(cyc, out / "cycles" / f"{cyc.name}.parquet")))
        rows.append(row)
        if on_progress is not None:
            on_progress(i + 1, len(fracs))
    study = RecuperationStudy(ref.name, veh.name, {"bev": bev, "hev": hev, "conventional": conventional},
                              {k: float(m_ref[k]) for k in (*HELD, "e_recup_j", "p_avg_w", "p_max_w")}, rows,
                              files=files)
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        study.plot = str(out / "recuperation.png")
        (out / "recuperation.png").write_bytes(fig_recuperation(study))
        study.table_csv = str(out / "recuperation.csv")
        write_rows_csv(rows, out / "recuperation.csv")
    study.wall_s = time.perf_counter() - t0
    if out is not None:
        (out / "recuperation.json").write_text(json.dumps(study.to_dict(), indent=2, sort_keys=True) + "\n")
        (out / "recuperation.html").write_text(
            "<!DOCTYPE html><html><head><meta charset='utf-8'><title>recuperation study</title><style>"
            "body{font-family:sans-serif;margin:2em} table{border-collapse:collapse;font-size:0.85em} "
            "td,th{border:1px solid #ccc;padding:3px 7px;text-align:right} .bad{color:#b00;font-weight:bold} "
            "img{max-width:100%}</style></head><body>" + recuperation_section_html(study, heading="Recuperation "
            "study (outlook §1.5)") + "</body></html>\n")
    return study


#: the per-traction-energy trends: key → (numerator key, its unit per MJ of traction energy)
PER_TRACTION = {"hev_fuel_per_traction": ("hev_fuel_corrected_mj", "MJ fuel / MJ"),
                "conventional_fuel_per_traction": ("conventional_fuel_mj", "MJ fuel / MJ"),
                "bev_battery_per_traction": ("bev_battery_net_mj", "MJ battery / MJ")}


def per_traction_mj(row: dict[str, Any]) -> dict[str, float | None]:
    """The energies of a row divided by its traction energy ``traction_mj`` [MJ/MJ]: the trends with the
    cycle's length divided out (P3 at fixed α, β, γ lengthens the cycle as E′_recup grows; per km, the
    longer cycle is most of the trend, per MJ of traction energy it is not)."""
    tr = row.get("traction_mj")
    return {k: (row[num] / tr if tr and row.get(num) is not None else None) for k, (num, _) in PER_TRACTION.items()}


def fig_recuperation(study: RecuperationStudy) -> bytes:
    """Six panels against E′_recup [MJ]: fuel, kWh/100 km, throughput, SOC swing, regen, braking energy;
    a trace-missed run is drawn as a red ring."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ok = [r for r in study.rows if r["feasible"]]
    x = np.array([r["e_recup_j"] / 1e6 for r in ok])
    fig, axs = plt.subplots(3, 3, figsize=(13, 9.5), dpi=100, constrained_layout=True)
    v = study.vehicles
    panels = [
        ("fuel [l/100 km]", [("hev_fuel_corrected_l_per_100km", f"HEV {v['hev']} (charge-corrected)", "hev"),
                             ("conventional_fuel_l_per_100km", f"conventional {v['conventional']}", "conventional")]),
        ("battery [kWh/100 km]", [("bev_kwh_per_100km", f"BEV {v['bev']}", "bev")]),
        ("battery throughput out + in [MJ]", [("bev_throughput_mj", "BEV", "bev"), ("hev_throughput_mj", "HEV", "hev")]),
        ("SOC swing max − min [%]", [("bev_soc_swing_pct", "BEV", "bev"), ("hev_soc_swing_pct", "HEV", "hev")]),
        ("regenerated [MJ]", [("bev_regen_mj", "BEV", "bev"), ("hev_regen_mj", "HEV", "hev")]),
        ("braking energy at the wheels [MJ]", [("bev_braking_mj", "BEV", "bev"), ("hev_braking_mj", "HEV", "hev"),
                                               ("conventional_braking_mj", "conventional", "conventional")]),
        ("distance [km]; traction energy [MJ]", [("distance_km", "distance [km]", ""),
                                                 ("traction_mj", "traction energy at the wheels [MJ]", "")]),
        ("fuel per traction energy [MJ/MJ]", [("hev_fuel_per_traction", "HEV (charge-corrected)", "hev"),
                                              ("conventional_fuel_per_traction", "conventional", "conventional")]),
        ("battery net per traction energy [MJ/MJ]", [("bev_battery_per_traction", "BEV", "bev")]),
    ]
    for ax, (ylabel, series) in zip(axs.flat, panels):
        for key, label, who in series:
            y = np.array([r.get(key, np.nan) for r in ok], dtype=float)
            ax.plot(x, y, "o-", ms=4, label=label)
            miss = np.array([bool(who) and bool(r.get(f"{who}_trace_miss")) for r in ok])
            if miss.any():
                ax.plot(x[miss], y[miss], "o", ms=10, mfc="none", mec="red", label=f"{label}: trace miss")
        ax.set_xlabel(f"E′_recup ({study.measures_vehicle}) [MJ]")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    for r in study.rows:
        if not r["feasible"]:
            for ax in axs.flat:
                ax.axvline(r["e_recup_j"] / 1e6, color="0.7", ls=":", lw=1)
    fig.suptitle(f"{study.reference} transformed by P3 at its own α, β, γ (dotted: infeasible E′_recup)")
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return buf.getvalue()


#: the table columns shown (key, heading)
TABLE_COLUMNS = [("fraction", "E_recup change [%]"), ("e_recup_j", "E′_recup [MJ]"), ("feasible", "feasible"),
                 ("distance_km", "distance [km]"),
                 ("hev_fuel_corrected_l_per_100km", "HEV fuel, corrected [l/100 km]"),
                 ("hev_fuel_corrected_mj", "HEV fuel, corrected [MJ]"), ("bev_kwh_per_100km", "BEV [kWh/100 km]"),
                 ("bev_throughput_mj", "BEV throughput [MJ]"), ("hev_throughput_mj", "HEV throughput [MJ]"),
                 ("bev_soc_swing_pct", "BEV SOC swing [%]"), ("hev_soc_swing_pct", "HEV SOC swing [%]"),
                 ("bev_regen_mj", "BEV regen [MJ]"), ("hev_regen_mj", "HEV regen [MJ]"),
                 ("conventional_fuel_l_per_100km", "conventional [l/100 km]"),
                 ("traction_mj", "traction energy [MJ]"),
                 ("hev_fuel_per_traction", "HEV fuel per traction energy [MJ/MJ]"),
                 ("conventional_fuel_per_traction", "conventional fuel per traction energy [MJ/MJ]"),
                 ("bev_battery_per_traction", "BEV battery per traction energy [MJ/MJ]"),
                 ("band_excursions", "band excursions BEV / HEV / conv."), ("trace_miss", "trace miss")]


def table_rows(study: RecuperationStudy) -> list[dict[str, Any]]:
    """The rows as shown (percent, MJ), with the trace misses named and the infeasible reason."""
    out = []
    for r in study.rows:
        misses = [k for k in ("bev", "hev", "conventional") if r.get(f"{k}_trace_miss")]
        d = {k: r.get(k) for k, _ in TABLE_COLUMNS}
        d["fraction"] = 100.0 * r["fraction"]
        d["e_recup_j"] = r["e_recup_j"] / 1e6
        exc = [r.get(f"{k}_band_excursions") for k in ("bev", "hev", "conventional")]
        d["band_excursions"] = " / ".join("—" if x is None else str(x) for x in exc) if r["feasible"] else ""
        d["trace_miss"] = ", ".join(misses) if misses else ("" if r["feasible"] else (r.get("reason") or "")[:80])
        out.append(d)
    return out


def recuperation_section_html(study: RecuperationStudy | dict[str, Any], heading: str = "Beyond the papers: "
                              "recuperation energy on electrified vehicles (outlook §1.5)") -> str:
    """An HTML section (heading, text, table, figure) of a study result, for a report page."""
    if isinstance(study, dict):
        study = RecuperationStudy(study["reference"], study["measures_vehicle"], study["vehicles"],
                                  study["reference_measures"], study["rows"], study.get("plot"))
    rows = table_rows(study)
    head = "".join(f"<th>{html.escape(h)}</th>" for _, h in TABLE_COLUMNS)
    body = []
    for r in rows:
        tds = []
        for k, _ in TABLE_COLUMNS:
            v = r.get(k)
            cls = " class='bad'" if (k == "trace_miss" and v) or (k == "feasible" and v is False) else ""
            tds.append(f"<td{cls}>{'' if v is None else html.escape(f'{v:.4g}' if isinstance(v, float) else str(v))}</td>")
        body.append("<tr>" + "".join(tds) + "</tr>")
    img = base64.b64encode(fig_recuperation(study)).decode()
    rm = study.reference_measures
    return ((f"<h2>{html.escape(heading)}</h2>" if heading else "") + f"<p>{html.escape(study.reference)} (α = {rm['alpha']:.1f} m²/s², "
            f"β = {rm['beta']:.3f}, γ = {rm['gamma']:.4f} m/s², E_recup = {rm['e_recup_j'] / 1e6:.3f} MJ for "
            f"{html.escape(study.measures_vehicle)}) transformed by paper D's P3 to other recuperation energies at "
            f"the same α, β, γ, each driven by FASTSim 3 on {html.escape(study.vehicles['bev'])} (BEV), "
            f"{html.escape(study.vehicles['hev'])} (HEV, fuel charge-corrected to ΔSOC = 0, SAE J1711-style) and "
            f"{html.escape(study.vehicles['conventional'])}. Infeasible points are listed with the solver's reason; "
            f"trace misses are flagged; band excursions count in {html.escape(trace_band().label)}. P3 at fixed α, β, γ "
            f"lengthens the cycle as E′_recup grows (see the distance column): the per-100-km figures are mostly "
            f"the longer cycle, the columns per MJ of traction energy (E_trac = F̄ · x_tot of the measures "
            f"vehicle) divide it out.</p><table><tr>{head}</tr>{''.join(body)}</table>"
            f"<img alt='recuperation study' src='data:image/png;base64,{img}'>")


#: the study's step, by the name every study's step has: :func:`recuperation_study` → :class:`RecuperationStudy`
run = recuperation_study

__all__ = ["DEFAULT_BEV", "DEFAULT_CONVENTIONAL", "DEFAULT_HEV", "PER_TRACTION", "RecuperationStudy",
           "fig_recuperation", "per_traction_mj", "recuperation_section_html", "recuperation_study", "run",
           "sweep_fractions", "table_rows"]
