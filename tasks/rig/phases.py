"""Per-phase results of a rig run: distance, J2951, fuel / energy / CO₂ and trace violations per cycle phase.

A run's trace sample at time t belongs to the phase whose [start, end) holds t (the cycle's phases,
:func:`tasks.cycles.cycle_phases`; t from the cycle's start). Cumulative columns (``distance_m``,
``fuel_g``, ``battery_energy_out_j`` / ``_in_j``) are split by their increments, so the phases'
distances, fuel and energies add up to the run's exactly. Per phase:

* ``distance_m`` [m]; ``fuel_g`` [g], ``fuel_l_per_100km`` (density from the rig's fuel),
  ``co2_g`` and ``co2_g_per_km`` = litres × :data:`tasks.regulation.CO2_G_PER_L` of the fuel (gasoline
  for both rigs' engines) / km;
* ``battery_net_j`` [J] (out − in) and, for a BEV, ``wall_kwh`` = net / η_charger and
  ``wall_kwh_per_100km`` (η_charger: :data:`tasks.regulation.CHARGER_EFFICIENCY`, stated in the result);
* ``j2951``: ER, DR, EER, ASCR, IWR [%] and RMSSE [km/h] on the phase's samples (None for a phase
  of fewer than 10 samples or with no driving, where the ratings divide by zero);
* ``violations``: the run's tolerance-band excursions that start in the phase.

FTP-75 (phases ``bag 1/2/3``): the EPA bag weighting (:func:`tasks.regulation.ftp_weighted`) of
fuel and CO₂ per km. WLTC: the per-phase CO₂ [g/km] is the table itself.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from equicycle.errors import CycleError
from tasks.cycles import phase_bounds
from tasks.regulation import CHARGER_EFFICIENCY, CO2_G_PER_L, ftp_weighted
from tasks.rig.j2951 import j2951
from tasks.vehicle import Vehicle

#: joules in a kilowatt-hour
J_PER_KWH = 3.6e6
#: the J2951 ratings reported per phase (as :data:`tasks.rig.runner.J2951_KEYS`)
J2951_KEYS = ("er", "dr", "eer", "ascr", "iwr", "rmsse_kmh")
#: the rigs' engines burn gasoline (paper C's 2.0 l turbo gasoline; FASTSim's conventional cars)
RIG_FUEL = "gasoline"


def _increments(trace: dict[str, Any], key: str) -> np.ndarray | None:
    x = trace.get(key)
    if x is None or len(x) == 0:
        return None
    x = np.asarray(x, dtype=float)
    return np.diff(np.concatenate([[0.0], x]))


def _j2951_or_none(veh: Vehicle, t: np.ndarray, ref: np.ndarray, v: np.ndarray) -> dict[str, float] | None:
    if t.size < 10 or float(ref.max(initial=0.0)) <= 0.0:
        return None
    jj = j2951(veh, t, ref, v)
    return {k: (None if not math.isfinite(jj[k]) else float(jj[k])) for k in J2951_KEYS}


def phase_metrics(t_s: Any, trace: dict[str, Any], phases: list[dict] | None, veh: Vehicle,
                  violations: list[dict] | None = None, density_kg_per_l: float = 0.745,
                  bev: bool = False) -> dict[str, Any] | None:
    """The per-phase table of a run (see the module docstring), or None for a cycle without phases."""
    if not phases:
        return None
    t = np.asarray(t_s, dtype=float)
    dt = float(np.median(np.diff(t))) if t.size > 1 else 1.0
    n_cycle = int(round((float(phases[-1]["end_s"]) - float(phases[0]["start_s"])) / dt))
    try:
        bounds = phase_bounds(phases, n_cycle, dt, float(phases[0]["start_s"]), "rig run")
    except CycleError:
        return None  # phases of another sampling than the stored trace: no per-phase table
    d_inc, f_inc = _increments(trace, "distance_m"), _increments(trace, "fuel_g")
    e_out, e_in = _increments(trace, "battery_energy_out_j"), _increments(trace, "battery_energy_in_j")
    co2_per_l = CO2_G_PER_L[RIG_FUEL]
    rows = []
    for name, a, b in bounds:
        sl = slice(a, min(b, t.size))
        dist = float(d_inc[sl].sum()) if d_inc is not None else float("nan")
        km = dist / 1e3
        row: dict[str, Any] = {"name": name, "start_s": a * dt, "end_s": b * dt, "distance_m": dist}
        if f_inc is not None and not bev:
            fuel = float(f_inc[sl].sum())
            litres = fuel / (density_kg_per_l * 1e3)
            row.update({"fuel_g": fuel, "fuel_l_per_100km": litres / km * 100 if km > 0 else None,
                        "co2_g": litres * co2_per_l, "co2_g_per_km": litres * co2_per_l / km if km > 0 else None})
        if e_out is not None and e_in is not None:
            net = float(e_out[sl].sum() - e_in[sl].sum())
            row["battery_net_j"] = net
            if bev:
                wall = net / CHARGER_EFFICIENCY / J_PER_KWH
                row.update({"wall_kwh": wall, "wall_kwh_per_100km": wall / km * 100 if km > 0 else None})
        ts = t[sl]
        row["j2951"] = _j2951_or_none(veh, ts, np.asarray(trace["ref_speed_mps"])[sl], np.asarray(trace["speed_mps"])[sl])
        row["violations"] = sum(1 for x in (violations or []) if a * dt <= x["t_start_s"] < b * dt)
        rows.append(row)
    out: dict[str, Any] = {"rows": rows, "fuel": RIG_FUEL, "co2_g_per_l": co2_per_l,
                           "charger_efficiency": CHARGER_EFFICIENCY if bev else None,
                           "distance_sum_m": float(sum(r["distance_m"] for r in rows))}
    if len(rows) == 3 and all(r["name"].startswith(f"bag {i + 1}") for i, r in enumerate(rows)) and "fuel_g" in rows[0]:
        out["ftp_weighted"] = {k: ftp_weighted(*[(r[k.replace("_per_km", "")], r["distance_m"] / 1e3) for r in rows])
                               for k in ("fuel_g_per_km", "co2_g_per_km")}
        out["ftp_weighted"]["fuel_l_per_100km"] = out["ftp_weighted"]["fuel_g_per_km"] / density_kg_per_l / 10
    return out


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
