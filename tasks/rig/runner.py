"""Public entry points of the rig stage: :func:`run_on_rig` and :func:`rig_metrics`."""

from __future__ import annotations

from typing import Any

import numpy as np

from equicycle.errors import InputError
from tasks.cycles import Cycle, resolve_cycle
from tasks.rig.base import Rig, RigRun, drive
from tasks.rig.envelope import momentary_braking, peaks, zone_counts
from tasks.rig.j2951 import J2951_UNITS, j2951
from tasks.rig.params import RigParams, load_rig_params
from tasks.rig.phases import phase_metrics
from tasks.rig.road import road_statistics
from tasks.rig.simulated import SimulatedRig
from tasks.rig.trace_band import TraceBand, trace_band
from tasks.vehicle import Vehicle, load_vehicle, vehicle_from_dict

#: J2951 keys reported by :func:`rig_metrics`
J2951_KEYS = ("er", "dr", "eer", "ascr", "iwr", "rmsse_kmh")
#: an accelerator at or above this counts as full load in ``full_load_s`` (the pedal lag never quite reaches 1)
FULL_LOAD_PEDAL = 0.99


def make_rig(rig: str | Rig = "simulated") -> Rig:
    """``"simulated"`` → :class:`SimulatedRig`; ``"udp://HOST:PORT[?key-file=F]"`` → :class:`~tasks.rig.udp.UdpRig`."""
    if not isinstance(rig, str):
        return rig
    if rig == "simulated":
        return SimulatedRig()
    if rig.startswith("udp://"):
        from tasks.rig.udp import UdpRig

        return UdpRig.from_url(rig)
    raise InputError(f"rig {rig!r}: expected 'simulated' or 'udp://HOST:PORT'")


def run_on_rig(cycle: Cycle | str, vehicle: Vehicle | str | None = None, rig: str | Rig = "simulated",
               rig_params: RigParams | dict | str | None = None, on_progress: Any = None,
               cycle_grade: bool = True) -> RigRun:
    """Run a reference cycle on a rig and return the :class:`RigRun` (complete or not).

    ``cycle``: a Cycle, a library name or a cycle file; ``vehicle``: a Vehicle, preset or file
    (default ``paper-d``); ``rig``: ``"simulated"`` (embedded) or ``"udp://HOST:PORT"``;
    ``rig_params``: a rig file, mapping or RigParams (default ``data/rigs/default.yaml``).
    Link faults do not raise: the run comes back with ``completed=False`` and ``reason``.
    A cycle with a grade is driven on its road profile unless ``cycle_grade`` is False
    (:func:`tasks.rig.road.resolve_road`: a rig file with another road is an error).
    """
    c = resolve_cycle(cycle) if not isinstance(cycle, Cycle) else cycle
    veh = load_vehicle(vehicle)
    return drive(make_rig(rig), c, veh, load_rig_params(rig_params), on_progress=on_progress, cycle_grade=cycle_grade)


def _vehicle_of(run: RigRun) -> Vehicle:
    d = {k: v for k, v in run.vehicle_params.items() if k != "extra"}
    return vehicle_from_dict(d, name=run.vehicle) if d else load_vehicle(run.vehicle)


def dyno_metrics(run: RigRun) -> dict[str, Any] | None:
    """The run against the dyno envelope (:mod:`tasks.rig.envelope`), None for a trace without it.

    Stored samples outside the continuous envelope, in the momentary band, beyond the momentary
    envelope (each sample carries the worst zone of the control steps since the previous one); the
    longest stretch in the momentary band [s] and the first step beyond (time, axle torque and
    speed, limit, excess), both at the control rate; peak axle torque [N m] and power [kW]; how many
    of the momentary-band samples are braking and the lowest axle torque among them
    (:func:`tasks.rig.envelope.momentary_braking`)."""
    tr = run.trace
    if "dyno_zone" not in tr:
        return None
    out: dict[str, Any] = {**zone_counts(tr["dyno_zone"], run.dt_s), **peaks(tr["axle_torque_nm"], tr["axle_speed_rpm"]),
                           **momentary_braking(tr["dyno_zone"], tr["axle_torque_nm"])}
    d = run.dyno or {}
    out.update({"momentary_longest_s": max(out["momentary_longest_s"], d.get("longest_momentary_s") or 0.0),
                "first_beyond": d.get("first_beyond"), "first_outside_continuous": d.get("first_outside_continuous"),
                "enabled": d.get("enabled"), "driven_axles": d.get("driven_axles"),
                "envelope": run.params.get("dyno"),
                "fits_continuous": out["outside_continuous_samples"] == 0 and d.get("first_outside_continuous") is None,
                "fits": out["beyond_momentary_samples"] == 0 and d.get("first_beyond") is None})
    return out


def rig_metrics(run: RigRun, vehicle: Vehicle | None = None, band: str | TraceBand | None = None) -> dict[str, Any]:
    """Fuel, J2951 and tolerance-band results of a run, JSON-friendly.

    For an incomplete run ``valid`` is False and fuel, J2951 and violations are None: a run
    that did not finish is never reported as a good one. ``road`` (always) says what was driven
    — mode flat/constant/profile, source cycle/rig, points — and the driven trace's elevation
    gain and loss [m], final elevation [m] and grade range [-]; ``elevation_gain_m`` repeats the gain;
    ``dyno`` the run against the dyno envelope (:func:`dyno_metrics`);
    ``full_load_s`` is the time the accelerator was at full load (≥ 99 %) [s] (the powertrain's limit: on a
    hill it cannot climb, the run stops incomplete when the error stays beyond the abort limit).
    ``tolerance_violations`` counts the excursions outside the trace band ``band`` (None: the one setting,
    :func:`tasks.rig.trace_band.trace_band`), named in ``tolerance_band`` (key) and ``tolerance_band_label``.
    """
    band = trace_band(band)
    out: dict[str, Any] = {"run_id": run.run_id, "cycle": run.cycle_name, "cycle_sha256": run.cycle_sha256,
                           "vehicle": run.vehicle, "rig": run.rig, "completed": run.completed, "reason": run.reason,
                           "valid": False, "fuel_g": None, "fuel_l_per_100km": None, "distance_m": None,
                           "j2951": None, "tolerance_violations": None, "violations": None,
                           "tolerance_band": band.key, "tolerance_band_label": band.label,
                           "wall_time_s": run.wall_time_s, "link": run.link}
    tr = run.trace
    road = {**run.road, **(road_statistics(tr["distance_m"], tr["grade_frac"]) if "grade_frac" in tr
                           else road_statistics((), ()))}
    # time at full accelerator: where the powertrain, not the driver, limited the tracking (steep hills)
    full = float(np.count_nonzero(np.asarray(tr["accel_pedal"]) >= FULL_LOAD_PEDAL) * run.dt_s) if "accel_pedal" in tr else 0.0
    out.update({"road": road, "elevation_gain_m": road["elevation_gain_m"], "full_load_s": full,
                "dyno": dyno_metrics(run)})
    if not run.completed or len(run) < 10:
        return out
    veh = vehicle or _vehicle_of(run)
    density = float(run.params.get("fuel", {}).get("density_kg_per_l", 0.745))
    dist = run.distance_total_m
    fuel = run.fuel_total_g
    jj = j2951(veh, run.t_s, run.trace["ref_speed_mps"], run.trace["speed_mps"])
    viol = band.excursions(run.t_s, run.trace["ref_speed_mps"], run.trace["speed_mps"])
    out.update({"valid": True, "fuel_g": fuel, "distance_m": dist,
                "fuel_l_per_100km": fuel / (density * 1e3) / (dist / 1e5) if dist > 0 else None,
                "j2951": {k: jj[k] for k in J2951_KEYS}, "j2951_units": {k: J2951_UNITS[k] for k in J2951_KEYS},
                "j2951_parts": {k: v for k, v in jj.items() if k not in J2951_KEYS},
                "tolerance_violations": len(viol), "violations": viol})
    out["phases"] = phase_metrics(run.t_s, run.trace, run.phases, veh, viol, density)  # tasks/rig/phases.py
    return out
