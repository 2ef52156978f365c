"""The FASTSim rig back-end: a cycle driven by NREL's FASTSim 3 powertrains (BEV, HEV, conventional).

``equicycle rig run CYCLE --rig fastsim --vehicle "2022 Tesla Model 3 RWD"`` runs the cycle
through ``fastsim.SimDrive`` (:func:`simulate`) with the vehicle's own validated powertrain model,
instead of our hand-written engine map. What it is and is not:

- FASTSim is a *backward-facing* simulation with a speed solver: at each step it asks for the
  cycle's speed and, where the powertrain cannot deliver it, solves for the speed it can reach.
  There is no driver model and no closed loop: the achieved speed is the cycle's wherever the
  vehicle can follow it. Our simulated rig (:mod:`tasks.rig.simulated`) is forward-facing, a PI
  driver on a dyno model, and is the one behind the UDP protocol and HIL benches; FASTSim runs
  in-process only.
- A trace miss is a result: ``SimParams.trace_miss_opts`` is set to ``Allow`` (FASTSim's default
  ``Error`` stops the run, ``Correct`` rewrites the reference), so the achieved speed is recorded
  as FASTSim reached it and :func:`trace_miss` reports the distance and speed missed, the samples
  below the reference, FASTSim's own tolerance verdict (``trace_miss_tol``) and the trace band's
  (:mod:`tasks.rig.trace_band`) violations. The J2951 metrics are those of the achieved speed against the reference.
- A cycle with a grade gives FASTSim its ``grade`` per sample (p = tan θ, FASTSim's definition
  too). With the trace met FASTSim applies the grade of the sample; after a trace miss it looks
  the grade up by the distance it has achieved (its ``grade_interp``), which is the road's grade
  for a cycle graded by distance.

Energy, all from FASTSim's history at the cycle's samples (k = 0 … n−1, Δt_k = t_k − t_{k−1})::

    battery out  E_out = Σ max(P_chem,k, 0) Δt_k       battery in  E_in = Σ max(−P_chem,k, 0) Δt_k
    net          E_out − E_in = FASTSim's energy_out_chemical (= −ΔSOC · capacity)
    throughput   E_out + E_in                           SOC swing   max SOC − min SOC
    fuel         FASTSim's energy_fuel [J];  l = J / 32.05 MJ/l (FASTSim's 33.7 kWh per US gallon
                 of gasoline), g = l · 745 g/l (our rig's density)
    regen        Σ max(−P_elec,EM,k, 0) s_k Δt_k over the samples with negative tractive power:
                 the electrical energy the machine returns while the car brakes; s_k the wheels'
                 share of the machine's mechanical input (an HEV's engine may drive it too)
    braking      Σ max(−P_tractive,k, 0) Δt_k (available at the wheels); friction = FASTSim's brake

kWh/100 km is the net battery energy over the achieved distance (battery-side, not from the
wall). For an HEV the fuel is charge-corrected (:func:`charge_correction`).

**Charge correction (HEV).** FASTSim's ``run()`` already balances an HEV's SOC: it starts at the
middle of the SOC window and re-runs from the last final SOC until initial and final agree
(its ``soc_balance_iter_err``), and that balanced run is the rig run here (so the rig run's
energy equals a direct ``SimDrive(...).run()`` of the same cycle). On top, the fuel is corrected
to ΔSOC = 0 by the SAE J1711-style linear method: three single passes (``run_once``) from
initial SOCs at 30 / 50 / 70 % of the window give (ΔE_batt,i, E_fuel,i), ΔE_batt the net battery
energy out; the least-squares line E_fuel = E_0 + k ΔE_batt gives k [J fuel per J battery] and
the charge-sustaining fuel E_0. A run's corrected fuel is E_fuel − k ΔE_batt. ``fuel_corrected_j``
is the rig run's; the report gives E_0, k, every pass's corrected fuel and their spread (the
acceptance: within 1 %), whether the passes bracket ΔE = 0 (otherwise E_0 is extrapolated) and
FASTSim's balanced fuel beside it.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pyarrow as pa

from equicycle.errors import CycleError, InputError, RigError, WarehouseError
from equicycle.jsonable import jsonable
from equicycle.units import KMH_PER_MPS
from schemas import field
from schemas.rig import RIG_TRACE_SCHEMA
from tasks.cycles import Cycle
from tasks.rig.base import RigRun, cycle_sha256
from tasks.rig.j2951 import j2951
from tasks.rig.phases import phase_metrics
from tasks.rig.road import road_statistics
from tasks.rig.trace_band import trace_band
from tasks.vehicle import Vehicle, vehicle_from_fastsim
from tasks.vehicle_fastsim import battery_of, load_fastsim_vehicle, powertrain

FloatArray = npt.NDArray[np.float64]

#: the rig name of this back-end (``--rig fastsim``, the ``rig`` column of rig_runs)
RIG_NAME = "fastsim"
#: FASTSim's trace-miss option used here: record the miss, neither stop nor correct
TRACE_MISS_OPTS = "Allow"
#: energy of a litre of gasoline: FASTSim's 33.7 kWh per US gallon [J/l]
FUEL_J_PER_L = 33.7 * 3.6e6 / 3.785411784
#: gasoline density used for grams (our simulated rig's) [g/l]
FUEL_G_PER_L = 745.0
#: initial SOC of the charge-correction passes, as fractions of the SOC window [-]
CORRECTION_SOC_FRACTIONS = (0.3, 0.5, 0.7)
#: a sample whose achieved speed is this far below the reference counts as missed [m/s]
MISS_SPEED_TOL_MPS = 0.01
#: J2951 keys reported
J2951_KEYS = ("er", "dr", "eer", "ascr", "iwr", "rmsse_kmh")

#: trace columns of a FASTSim run besides the simulated rig's (units in the names)
FASTSIM_TRACE_FIELDS = [
    field("soc", pa.float64(), "1", "battery state of charge (FASTSim res.soc; null for a conventional car)"),
    field("battery_energy_out_j", pa.float64(), "J", "cumulative chemical energy out of the battery (discharge)"),
    field("battery_energy_in_j", pa.float64(), "J", "cumulative chemical energy into the battery (charge)"),
    field("fuel_j", pa.float64(), "J", "cumulative fuel energy (FASTSim fc.energy_fuel; null for a BEV)"),
    field("tractive_power_w", pa.float64(), "W", "tractive power at the wheels (FASTSim pwr_tractive)"),
    field("regen_power_w", pa.float64(), "W", "electrical power the machine returns while braking"),
]
#: the trace schema of a FASTSim run: the simulated rig's, then :data:`FASTSIM_TRACE_FIELDS`
FASTSIM_TRACE_SCHEMA = pa.schema(list(RIG_TRACE_SCHEMA) + FASTSIM_TRACE_FIELDS,
                                 metadata={**(RIG_TRACE_SCHEMA.metadata or {}), b"equicycle.rig": b"fastsim"})
#: simulated-rig columns FASTSim does not model (stored null)
NOT_MODELLED = ("accel_pedal", "brake_pedal", "gear", "engine_speed_rpm", "engine_torque_nm")


def _fs() -> Any:
    import fastsim

    return fastsim


def sim_params(trace_miss_opts: str = TRACE_MISS_OPTS) -> Any:
    """FASTSim's default ``SimParams`` with ``trace_miss_opts`` (default ``Allow``: a miss is recorded)."""
    fs = _fs()
    d = fs.SimParams.default().to_dict()
    d["trace_miss_opts"] = trace_miss_opts
    return fs.SimParams.from_dict(d)


def fastsim_cycle(cycle: Cycle) -> Any:
    """The cycle as a ``fastsim.Cycle``: time from 0 [s], speed [m/s], and its grade (tan θ) if it has one."""
    if len(cycle) < 2:
        raise CycleError(f"{cycle.name}: a FASTSim run needs at least 2 samples, got {len(cycle)}", where=cycle.name)
    d: dict[str, Any] = {"time_seconds": (cycle.t_s - cycle.t0_s).tolist(),
                         "speed_meters_per_second": np.asarray(cycle.speed_mps, dtype=float).tolist()}
    if cycle.grade_frac is not None:
        d["grade"] = np.asarray(cycle.grade_frac, dtype=float).tolist()
    if cycle.meta.get("ambient_c") is not None:  # the test cell's air (run_fastsim's ambient_c)
        d["temp_amb_air_kelvin"] = [float(cycle.meta["ambient_c"]) + KELVIN_0C] * len(cycle)
    return _fs().Cycle.from_dict(d)


#: 0 °C in K
KELVIN_0C = 273.15


def soaked(fsv: Any, ambient_c: float) -> tuple[Any, int]:
    """A copy of the vehicle with every thermal state (cabin, battery, engine: each ``state.temperature_kelvin``)
    at the ambient temperature, as after a soak in the test cell; and how many thermal states it has (0: the
    vehicle has no thermal model, so the ambient changes nothing)."""
    d = fsv.to_dict()
    n = 0

    def walk(x: Any) -> None:
        nonlocal n
        if isinstance(x, dict):
            st = x.get("state")
            if isinstance(st, dict) and "temperature_kelvin" in st:
                st["temperature_kelvin"] = st["temp_prev_kelvin"] = float(ambient_c) + KELVIN_0C
                n += 1
            for k, v in x.items():
                if k != "history":
                    walk(v)
        elif isinstance(x, list):
            for v in x:
                walk(v)

    walk(d)
    return _fs().Vehicle.from_dict(d), n


def with_initial_soc(fsv: Any, soc: float) -> Any:
    """A copy of a fastsim.Vehicle whose battery starts at ``soc`` [-] (checked against its window)."""
    bat = battery_of(fsv)
    if bat is None:
        raise InputError(f"{fsv.to_dict().get('name')!r} has no battery: an initial SOC means nothing for it")
    if not (bat["min_soc"] <= soc <= bat["max_soc"]):
        raise InputError(f"initial SOC {soc!r} is outside {fsv.to_dict().get('name')!r}'s window "
                         f"[{bat['min_soc']}, {bat['max_soc']}]")
    d = fsv.to_dict()
    next(iter(d["pt_type"].values()))["res"]["state"]["soc"] = float(soc)
    return _fs().Vehicle.from_dict(d)


def simulate(fsv: Any, cycle: Cycle, soc_initial: float | None = None) -> Any:
    """Run ``cycle`` on a fastsim.Vehicle; the finished ``SimDrive``.

    Without ``soc_initial`` this is FASTSim's own ``run()`` (an HEV's SOC balanced by its
    iterations). With it, one pass (``run_once``) from that initial SOC: no balancing, so the
    final SOC is what the cycle left.
    """
    fs = _fs()
    veh = fsv if soc_initial is None else with_initial_soc(fsv, soc_initial)
    sd = fs.SimDrive(fs.Vehicle.from_dict(veh.to_dict()), fastsim_cycle(cycle), sim_params())
    if soc_initial is None:
        sd.run()
    else:
        sd.run_once()
    return sd


def simulate_balanced(fsv: Any, cycle: Cycle) -> tuple[Any, str | None]:
    """FASTSim's own ``run()``; where an HEV's SOC balancing does not converge (FASTSim gives up
    after ``soc_balance_iter_err`` iterations, e.g. on a short cruise that only drains or only
    charges), one pass from the middle of the SOC window instead (where FASTSim starts). The note
    says so (None when FASTSim's run stood); the charge correction covers the imbalance."""
    try:
        return simulate(fsv, cycle), None
    except RuntimeError as exc:
        if "SOC balancing" not in str(exc) or battery_of(fsv) is None:
            raise
        bat = battery_of(fsv)
        mid = 0.5 * (bat["min_soc"] + bat["max_soc"])
        first = str(exc).strip().splitlines()
        why = first[1] if len(first) > 1 else first[0]
        return simulate(fsv, cycle, soc_initial=mid), (f"FASTSim's SOC balancing did not converge ({why.strip()}); "
                                                       f"one pass from the window's middle SOC {mid:g} instead")


def history(sd: Any) -> dict[str, FloatArray]:
    """The per-sample arrays of a finished SimDrive the back-end uses (SI, our names)."""
    d = sd.to_dict()
    veh, cyc = d["veh"], d["cyc"]
    h = veh["history"]
    pt_name, pt = next(iter(veh["pt_type"].items()))
    n = len(h["speed_ach_meters_per_second"])
    arr = lambda x: np.asarray(x, dtype=float)[:n]  # noqa: E731
    out = {"t_s": arr(cyc["time_seconds"]), "ref_speed_mps": arr(cyc["speed_meters_per_second"]),
           "speed_mps": arr(h["speed_ach_meters_per_second"]), "distance_m": arr(h["dist_meters"]),
           "grade_frac": arr(h["grade_curr"]), "elev_m": arr(h["elev_curr_meters"]),
           "tractive_power_w": arr(h["pwr_tractive_watts"]), "brake_power_w": arr(h["pwr_brake_watts"])}
    if "fc" in pt:
        out["fuel_power_w"] = arr(pt["fc"]["history"]["pwr_fuel_watts"])
        out["fuel_j_fastsim"] = arr(pt["fc"]["history"]["energy_fuel_joules"])
    if "res" in pt:
        rh = pt["res"]["history"]
        out["soc"] = arr(rh["soc"])
        out["chem_power_w"] = arr(rh["pwr_out_chemical_watts"])
        out["chem_energy_j_fastsim"] = arr(rh["energy_out_chemical_joules"])
    if "em" in pt:
        out["em_elec_power_w"] = arr(pt["em"]["history"]["pwr_elec_prop_in_watts"])
        out["em_mech_power_w"] = arr(pt["em"]["history"]["pwr_mech_prop_out_watts"])
    out["_powertrain"] = pt_name  # type: ignore[assignment]
    return out


def _cum(p: FloatArray, dt: FloatArray) -> FloatArray:
    return np.cumsum(p * dt)


def energy(h: dict[str, Any], battery_capacity_j: float | None = None) -> dict[str, Any]:
    """Fuel, battery and regen figures of a run's :func:`history` (the module docstring's sums)."""
    t = h["t_s"]
    dt = np.concatenate([[0.0], np.diff(t)])
    dist = float(h["distance_m"][-1])
    per100 = dist / 1e5 if dist > 0 else float("nan")
    out: dict[str, Any] = {"distance_m": dist,
                           "braking_energy_j": float(np.sum(np.maximum(-h["tractive_power_w"], 0.0) * dt)),
                           "friction_brake_j": float(np.sum(np.maximum(-h["brake_power_w"], 0.0) * dt)),
                           "fuel_j": None, "fuel_mj": None, "fuel_l_per_100km": None, "fuel_g": None,
                           "battery": None, "regen_j": None}
    if "fuel_power_w" in h:
        fj = float(h["fuel_j_fastsim"][-1])
        litres = fj / FUEL_J_PER_L
        out.update({"fuel_j": fj, "fuel_mj": fj / 1e6, "fuel_l_per_100km": litres / per100,
                    "fuel_g": litres * FUEL_G_PER_L})
    if "chem_power_w" in h:
        p = h["chem_power_w"]
        e_out, e_in = float(np.sum(np.maximum(p, 0.0) * dt)), float(np.sum(np.maximum(-p, 0.0) * dt))
        soc = h["soc"]
        net = float(h["chem_energy_j_fastsim"][-1])
        out["battery"] = {"energy_out_j": e_out, "energy_in_j": e_in, "net_j": net, "throughput_j": e_out + e_in,
                          "kwh_per_100km": net / 3.6e6 / per100, "soc_initial": float(soc[0]),
                          "soc_final": float(soc[-1]), "delta_soc": float(soc[-1] - soc[0]),
                          "soc_min": float(soc.min()), "soc_max": float(soc.max()),
                          "soc_swing": float(soc.max() - soc.min()), "capacity_j": battery_capacity_j}
    if "em_elec_power_w" in h:
        out["regen_j"] = float(np.sum(regen_power_w(h) * dt))
    return out


def regen_power_w(h: dict[str, Any]) -> FloatArray:
    """Electrical power regenerated from braking at every sample [W].

    While the car brakes (tractive power < 0) the machine generates P_gen = max(−P_elec,EM, 0)
    from a mechanical input P_in = max(−P_mech,EM, 0). In a BEV all of it comes from the wheels;
    in an HEV the engine may drive the generator at the same time, so only the wheels' share
    min(1, −P_tractive / P_in) of it counts as regen.
    """
    braking = h["tractive_power_w"] < 0.0
    p_gen = np.maximum(-h["em_elec_power_w"], 0.0)
    p_in = np.maximum(-h["em_mech_power_w"], 0.0)
    share = np.minimum(1.0, np.divide(-h["tractive_power_w"], p_in, out=np.ones_like(p_in), where=p_in > 0))
    return np.where(braking, p_gen * share, 0.0)


def trace_miss(h: dict[str, Any], tol: dict[str, float] | None = None) -> dict[str, Any]:
    """How far the achieved speed fell short of the reference.

    ``distance_m`` (achieved − reference distance) and ``distance_frac``; ``max_speed_miss_kmh``
    (largest shortfall), ``rms_speed_miss_kmh``; ``missed_samples`` (below the reference by more
    than :data:`MISS_SPEED_TOL_MPS`), ``first_miss_t_s``; ``flagged`` = any missed sample;
    ``beyond_fastsim_tolerance``: FASTSim's own ``trace_miss_tol`` (distance beyond tol_dist and
    tol_dist_frac, or a speed beyond tol_speed and tol_speed_frac of the reference) — the test
    FASTSim's ``Error`` option would have failed the run on.
    """
    tol = tol or sim_params().to_dict()["trace_miss_tol"]
    t, ref, v = h["t_s"], h["ref_speed_mps"], h["speed_mps"]
    dt = np.concatenate([[0.0], np.diff(t)])
    d_ref = float(np.sum(ref * dt))
    d_ach = float(h["distance_m"][-1])
    short = ref - v
    missed = short > MISS_SPEED_TOL_MPS
    dd = d_ach - d_ref
    dist_beyond = abs(dd) > tol["tol_dist"] and (d_ref <= 0 or abs(dd) / d_ref > tol["tol_dist_frac"])
    speed_beyond = bool(np.any((np.abs(short) > tol["tol_speed"]) &
                               (np.abs(short) > tol["tol_speed_frac"] * np.maximum(ref, 1e-9))))
    return {"flagged": bool(missed.any()), "missed_samples": int(missed.sum()),
            "first_miss_t_s": float(t[np.argmax(missed)]) if missed.any() else None,
            "distance_m": dd, "distance_frac": dd / d_ref if d_ref > 0 else None,
            "max_speed_miss_kmh": float(max(short.max(), 0.0) * KMH_PER_MPS),
            "rms_speed_miss_kmh": float(np.sqrt(np.mean(short ** 2)) * KMH_PER_MPS),
            "beyond_fastsim_tolerance": bool(dist_beyond or speed_beyond), "fastsim_tolerance": dict(tol),
            "trace_miss_opts": TRACE_MISS_OPTS}


def charge_correction(fsv: Any, cycle: Cycle, fractions: tuple[float, ...] = CORRECTION_SOC_FRACTIONS,
                      run_fuel_j: float | None = None, run_net_j: float | None = None) -> dict[str, Any]:
    """SAE J1711-style linear charge correction of an HEV's fuel on ``cycle`` (module docstring).

    Returns ``method``, ``slope_j_per_j`` (k), ``fuel_cs_j`` (E_0, the fuel at ΔE_batt = 0),
    ``passes`` (initial SOC, final SOC, ΔE_batt [J], fuel [J], corrected fuel [J] each),
    ``spread_frac`` ((max − min)/mean of the passes' corrected fuel), ``bracketed`` (passes on both
    sides of ΔE = 0) and, given the rig run's fuel and net battery energy, ``fuel_corrected_j``.
    """
    bat = battery_of(fsv)
    if bat is None:
        raise InputError("charge correction needs a vehicle with a battery")
    passes = []
    for f in fractions:
        soc0 = bat["min_soc"] + f * (bat["max_soc"] - bat["min_soc"])
        h = history(simulate(fsv, cycle, soc_initial=soc0))
        passes.append({"soc_initial": float(h["soc"][0]), "soc_final": float(h["soc"][-1]),
                       "net_battery_j": float(h["chem_energy_j_fastsim"][-1]), "fuel_j": float(h["fuel_j_fastsim"][-1])})
    x = np.array([p["net_battery_j"] for p in passes])
    y = np.array([p["fuel_j"] for p in passes])
    if np.ptp(x) <= 1e-6 * max(1.0, float(np.abs(y).max())):
        raise RigError(f"charge correction of {cycle.name}: the passes from initial SOCs "
                       f"{[round(p['soc_initial'], 3) for p in passes]} end with the same battery energy; "
                       f"no slope to correct by")
    k, e0 = np.polyfit(x, y, 1)
    for p in passes:
        p["fuel_corrected_j"] = float(p["fuel_j"] - k * p["net_battery_j"])
    corr = np.array([p["fuel_corrected_j"] for p in passes])
    out = {"method": "SAE J1711-style linear correction: fuel = E_0 + k * net battery energy, fitted on single "
                     "passes from three initial SOCs; corrected fuel = fuel - k * net battery energy",
           "slope_j_per_j": float(k), "fuel_cs_j": float(e0), "passes": passes,
           "spread_frac": float(np.ptp(corr) / np.mean(corr)), "bracketed": bool(x.min() <= 0.0 <= x.max()),
           "fuel_corrected_j": None}
    if run_fuel_j is not None and run_net_j is not None:
        out["fuel_corrected_j"] = float(run_fuel_j - k * run_net_j)
    return out


class FastsimRun(RigRun):
    """A :class:`~tasks.rig.base.RigRun` made by FASTSim: its trace has :data:`FASTSIM_TRACE_SCHEMA`."""

    def to_table(self) -> pa.Table:
        n = len(self)
        cols: dict[str, Any] = {"run_id": pa.array([self.run_id] * n, pa.string()), "t_s": pa.array(self.t_s)}
        for f in FASTSIM_TRACE_SCHEMA:
            if f.name in cols:
                continue
            a = self.trace.get(f.name)
            cols[f.name] = pa.nulls(n, f.type) if a is None else pa.array(np.asarray(a), f.type, from_pandas=True)
        md = {b"equicycle.run_id": self.run_id.encode(), b"equicycle.cycle": self.cycle_name.encode(),
              b"equicycle.cycle_sha256": self.cycle_sha256.encode(), b"equicycle.completed": str(self.completed).encode(),
              b"equicycle.reason": (self.reason or "").encode(), b"equicycle.dt_s": repr(self.dt_s).encode()}
        return pa.table(cols, schema=FASTSIM_TRACE_SCHEMA.with_metadata({**(FASTSIM_TRACE_SCHEMA.metadata or {}), **md}))


def _fastsim_source(vehicle: Any) -> tuple[Any, Vehicle, str]:
    """(fastsim.Vehicle, mapped Vehicle, source) of a FASTSim name/file or a mapped Vehicle."""
    if isinstance(vehicle, Vehicle):
        src = (vehicle.extra or {}).get("fastsim", {}).get("source")
        if not src:
            raise InputError(f"vehicle {vehicle.name!r} is not a FASTSim vehicle: the FASTSim rig drives FASTSim's "
                             f"vehicles (`equicycle rig vehicles`) or a FASTSim vehicle file")
        vehicle = src
    if vehicle is None:
        raise InputError("the FASTSim rig needs --vehicle: a FASTSim vehicle (`equicycle rig vehicles`) or file")
    fsv = load_fastsim_vehicle(vehicle)
    return fsv, vehicle_from_fastsim(vehicle), str(vehicle)


def _fastsim_trace(h: dict[str, Any], veh: Any) -> tuple[np.ndarray, dict[str, Any]]:
    """A FASTSim history as the rig trace's columns (what FASTSim does not model is None): (t_s, trace)."""
    t_s = h["t_s"]
    dt = np.concatenate([[0.0], np.diff(t_s)])
    v = h["speed_mps"]
    omega = v / veh.wheel_radius_m
    trace = {"ref_speed_mps": h["ref_speed_mps"], "speed_mps": v,
             "wheel_torque_nm": np.where(omega > 1e-6, h["tractive_power_w"] / np.maximum(omega, 1e-6), 0.0),
             "distance_m": h["distance_m"], "grade_frac": h["grade_frac"], "elevation_m": h["elev_m"] - h["elev_m"][0],
             "tractive_power_w": h["tractive_power_w"]}
    for name in NOT_MODELLED:
        trace[name] = None
    if "fuel_power_w" in h:
        trace["fuel_j"] = h["fuel_j_fastsim"]
        trace["fuel_rate_gps"] = h["fuel_power_w"] / FUEL_J_PER_L * FUEL_G_PER_L
        trace["fuel_g"] = h["fuel_j_fastsim"] / FUEL_J_PER_L * FUEL_G_PER_L
    else:
        trace["fuel_rate_gps"] = np.zeros_like(v)
        trace["fuel_g"] = np.zeros_like(v)
    if "chem_power_w" in h:
        p = h["chem_power_w"]
        trace["soc"] = h["soc"]
        trace["battery_energy_out_j"] = _cum(np.maximum(p, 0.0), dt)
        trace["battery_energy_in_j"] = _cum(np.maximum(-p, 0.0), dt)
    if "em_elec_power_w" in h:
        trace["regen_power_w"] = regen_power_w(h)
    return t_s, trace


def run_fastsim(cycle: Cycle, vehicle: Any, *, soc_initial: float | None = None,
                correct_charge: bool = True, ambient_c: float | None = None) -> tuple[FastsimRun, dict[str, Any]]:
    """Drive ``cycle`` on a FASTSim vehicle: the run (stored at the cycle's samples) and its metrics.

    ``vehicle``: a shipped vehicle's name, a FASTSim vehicle file, or a Vehicle mapped from one.
    ``soc_initial``: start one pass from this SOC instead of FASTSim's own ``run()``.
    ``ambient_c``: the test cell's air temperature [°C] (FASTSim's ``temp_amb_air_kelvin`` at every
    sample) with the vehicle soaked at it (:func:`soaked`); None: FASTSim's defaults (22 °C).
    A FASTSim failure other than a trace miss gives an incomplete run with FASTSim's reason.
    """
    fsv, veh, source = _fastsim_source(vehicle)
    thermal_states = None
    if ambient_c is not None:
        if not (np.isfinite(ambient_c) and -50.0 <= ambient_c <= 60.0):
            raise InputError(f"--ambient-c {ambient_c!r}: give a test-cell temperature from -50 to 60 °C")
        fsv, thermal_states = soaked(fsv, ambient_c)
        cycle = cycle.with_speed(cycle.speed_mps, meta={**cycle.meta, "ambient_c": float(ambient_c)})
    pt = powertrain(fsv)
    t0 = time.perf_counter()
    completed, reason, h, note = True, None, None, None
    try:
        if soc_initial is None:
            sd, note = simulate_balanced(fsv, cycle)
        else:
            sd = simulate(fsv, cycle, soc_initial)
        h = history(sd)
    except (RuntimeError, ValueError) as exc:
        completed = False
        reason = "FASTSim failed: " + (str(exc).strip().splitlines() or [type(exc).__name__])[0]
    bat = battery_of(fsv)
    road = {"mode": "flat", "source": None, "points": 0}
    if cycle.grade_frac is not None:
        road = {"mode": "profile", "source": "cycle", "points": len(cycle), "grade_by": cycle.grade_by}
    params = {"backend": "fastsim", "fastsim_vehicle": source, "powertrain": pt, "soc_initial": soc_initial,
              "ambient_c": ambient_c, "thermal_states": thermal_states,
              "sim_params": json.loads(sim_params().to_json()), "fastsim_version": _fs().__version__}
    t_s, trace = (np.zeros(0), {}) if h is None else _fastsim_trace(h, veh)
    run = FastsimRun(cycle_name=cycle.name, cycle_sha256=cycle_sha256(cycle), vehicle=veh.name, rig=RIG_NAME,
                     dt_s=float(cycle.dt_s), t_s=t_s, trace=trace, completed=completed, reason=reason, params=params,
                     vehicle_params=veh.to_dict(), cycle_duration_s=float((len(cycle) - 1) * cycle.dt_s), road=road)
    metrics: dict[str, Any] = {"run_id": run.run_id, "cycle": cycle.name, "cycle_sha256": run.cycle_sha256,
                               "vehicle": veh.name, "rig": RIG_NAME, "backend": "fastsim", "fastsim_vehicle": source,
                               "powertrain": pt, "completed": completed, "reason": reason, "valid": False,
                               "fuel_g": None, "fuel_l_per_100km": None, "distance_m": None, "j2951": None,
                               "tolerance_violations": None, "violations": None,
                               "tolerance_band": trace_band().key, "tolerance_band_label": trace_band().label,
                               "energy": None, "trace_miss": None,
                               "link": None, "soc_balance_note": note, "road": {**road, **road_statistics(trace.get("distance_m", ()),
                                                                                trace.get("grade_frac", ()))}}
    metrics["elevation_gain_m"] = metrics["road"]["elevation_gain_m"]
    metrics["ambient_c"] = ambient_c
    if ambient_c is not None and not thermal_states:
        metrics["ambient_note"] = (f"{veh.name} has no thermal model in FASTSim: the ambient {ambient_c:g} °C changes "
                                   "nothing (the vehicles with 'thrml' in their file name have one)")
    if completed and h is not None:
        e = energy(h, bat["energy_capacity_j"] if bat else None)
        tm = trace_miss(h)
        metrics.update({"valid": len(t_s) >= 10, "energy": e, "trace_miss": tm, "distance_m": e["distance_m"],
                        "fuel_g": e["fuel_g"] if e["fuel_g"] is not None else 0.0,
                        "fuel_l_per_100km": e["fuel_l_per_100km"] if e["fuel_l_per_100km"] is not None else 0.0})
        if pt == "HEV" and correct_charge and e["battery"] is not None:
            cc = charge_correction(fsv, cycle, run_fuel_j=e["fuel_j"], run_net_j=e["battery"]["net_j"])
            cc["fastsim_balanced_fuel_j"] = e["fuel_j"] if soc_initial is None and note is None else None
            e["charge_correction"] = cc
            e["fuel_corrected_j"] = cc["fuel_corrected_j"]
            e["fuel_corrected_mj"] = cc["fuel_corrected_j"] / 1e6
            e["fuel_corrected_l_per_100km"] = cc["fuel_corrected_j"] / FUEL_J_PER_L / (e["distance_m"] / 1e5)
        if len(t_s) >= 10:
            jj = j2951(veh, t_s, h["ref_speed_mps"], h["speed_mps"])
            viol = trace_band().excursions(t_s, h["ref_speed_mps"], h["speed_mps"])
            metrics.update({"j2951": {k: jj[k] for k in J2951_KEYS},
                            "j2951_parts": {k: v for k, v in jj.items() if k not in J2951_KEYS},
                            "tolerance_violations": len(viol), "violations": viol})
            tm["band_violations"] = len(viol)
            metrics["phases"] = phase_metrics(t_s, trace, cycle.meta.get("phases"), veh, viol,  # tasks/rig/phases.py
                                              FUEL_G_PER_L / 1e3, bev=pt == "BEV")
    run.wall_time_s = time.perf_counter() - t0
    metrics["wall_time_s"] = run.wall_time_s
    return run, jsonable(metrics)


#: rig_runs columns a FASTSim run adds (null on the simulated rig's rows)
def _energy_columns(metrics: dict[str, Any]) -> dict[str, Any]:
    e = metrics.get("energy") or {}
    b = e.get("battery") or {}
    tm = metrics.get("trace_miss")
    return {"backend": "fastsim", "powertrain": metrics.get("powertrain"), "fuel_j": e.get("fuel_j"),
            "fuel_corrected_j": e.get("fuel_corrected_j"), "battery_energy_out_j": b.get("energy_out_j"),
            "battery_energy_in_j": b.get("energy_in_j"), "battery_kwh_per_100km": b.get("kwh_per_100km"),
            "delta_soc": b.get("delta_soc"), "soc_swing": b.get("soc_swing"), "regen_j": e.get("regen_j"),
            "trace_miss_flagged": tm.get("flagged") if tm else None,
            "trace_miss": json.dumps(tm, sort_keys=True) if tm else None,
            "energy": json.dumps(e, sort_keys=True, default=str) if e else None}


RUNS_EXTRA_FIELDS = [
    field("backend", pa.string(), None, "rig back-end (fastsim; null for the simulated/UDP rig)"),
    field("powertrain", pa.string(), None, "conventional, HEV or BEV (FASTSim runs)"),
    field("fuel_j", pa.float64(), "J", "fuel energy (FASTSim runs)"),
    field("fuel_corrected_j", pa.float64(), "J", "HEV fuel charge-corrected to ΔSOC = 0 (SAE J1711-style)"),
    field("battery_energy_out_j", pa.float64(), "J", "chemical energy out of the battery"),
    field("battery_energy_in_j", pa.float64(), "J", "chemical energy into the battery"),
    field("battery_kwh_per_100km", pa.float64(), "kWh/100km", "net battery energy per distance"),
    field("delta_soc", pa.float64(), "1", "final minus initial SOC"),
    field("soc_swing", pa.float64(), "1", "max minus min SOC"),
    field("regen_j", pa.float64(), "J", "electrical energy regenerated while braking"),
    field("trace_miss_flagged", pa.bool_(), None, "the achieved speed fell below the reference somewhere"),
    field("trace_miss", pa.string(), None, "trace miss: distance, speed, samples, FASTSim tolerance (JSON)"),
    field("energy", pa.string(), None, "every energy figure of the run (JSON)"),
]


def store_fastsim_run(run: FastsimRun, metrics: dict[str, Any], warehouse: Any = None) -> dict[str, Any]:
    """Append a FASTSim run to the warehouse's ``rig_traces`` and ``rig_runs`` (the same tables as the
    simulated rig's, with the FASTSim columns added by Delta schema merge); trace first, then the row."""
    from deltalake import DeltaTable, write_deltalake
    from deltalake.exceptions import DeltaError

    from schemas.rig import RIG_RUNS_SCHEMA
    from tasks.rig.store import RUNS_TABLE, TRACES_TABLE, _storage_options, read_runs, run_row, table_uri

    existing = read_runs(warehouse)
    runs_uri = table_uri(warehouse, RUNS_TABLE)
    opts = _storage_options(warehouse)
    if run.run_id in set(existing.column("run_id").to_pylist()):
        return {"run_id": run.run_id, "version": int(DeltaTable(runs_uri, storage_options=opts).version()),
                "table": runs_uri, "already_stored": True}
    base = run_row(run, metrics)
    extra = _energy_columns(metrics)
    row = base
    for f in RUNS_EXTRA_FIELDS:
        row = row.append_column(f, pa.array([extra[f.name]], f.type))
    row = row.replace_schema_metadata(RIG_RUNS_SCHEMA.metadata)
    traces_uri = table_uri(warehouse, TRACES_TABLE)
    if "://" not in runs_uri:
        Path(runs_uri).parent.mkdir(parents=True, exist_ok=True)
    try:
        if len(run):
            write_deltalake(traces_uri, run.to_table().replace_schema_metadata(RIG_TRACE_SCHEMA.metadata),
                            mode="append", schema_mode="merge", storage_options=opts)
        write_deltalake(runs_uri, row, mode="append", schema_mode="merge", storage_options=opts)
        version = int(DeltaTable(runs_uri, storage_options=opts).version())
    except (DeltaError, OSError) as exc:
        raise WarehouseError(f"cannot store FASTSim run {run.run_id} in {runs_uri}: {exc}; the previous rig_runs "
                             f"version is unchanged", table=RUNS_TABLE) from None
    return {"run_id": run.run_id, "version": version, "table": runs_uri}


def drive_and_record_fastsim(cycle: Cycle, vehicle: Any, *, trace: str | Path,
                             metrics_json: str | Path | None = None, store: bool = False, warehouse: Any = None,
                             relative_to: str | Path | None = None, soc_initial: float | None = None,
                             on_progress: Callable[[float], Any] | None = None, ambient_c: float | None = None) -> Any:
    """The FASTSim twin of :func:`tasks.rig.step.drive_and_record`: run, write the trace (and the
    metrics JSON), store in the warehouse; a :class:`~tasks.rig.result.RigResult`."""
    from tasks.rig.result import RigResult

    t0 = time.perf_counter()
    run, metrics = run_fastsim(cycle, vehicle, soc_initial=soc_initial, ambient_c=ambient_c)
    if on_progress is not None:
        on_progress(1.0)
    wall_s = time.perf_counter() - t0
    trace_path = str(run.write_trace(Path(str(trace).replace("{run_id}", run.run_id[:12]))))
    out = RigResult(run, metrics, trace_path, wall_s=wall_s)
    if metrics_json is not None:
        p = Path(metrics_json)
        p.parent.mkdir(parents=True, exist_ok=True)
        shown = Path(trace_path).relative_to(relative_to).as_posix() if relative_to is not None else trace_path
        p.write_text(json.dumps({**metrics, "wall_s": wall_s, "trace": shown}, indent=2, sort_keys=True) + "\n")
        out.metrics_path = str(p)
    if store:
        out.stored = store_fastsim_run(run, metrics, warehouse)
    return out


__all__ = ["FASTSIM_TRACE_SCHEMA", "FastsimRun", "RIG_NAME", "charge_correction", "drive_and_record_fastsim",
           "energy", "fastsim_cycle", "history", "run_fastsim", "sim_params", "simulate", "simulate_balanced",
           "store_fastsim_run",
           "trace_miss", "with_initial_soc"]
