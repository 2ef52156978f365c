"""Many runs of the embedded simulated rig, compiled: the studies' rig loop (fuel against MTF, the link study).

:func:`drive_many` drives each cycle (each with its own rig parameters: its link impairment and driver may
differ) exactly as :func:`tasks.rig.base.drive` does on a :class:`~tasks.rig.simulated.SimulatedRig`, and
returns the same :class:`~tasks.rig.base.RigRun` — the same trace **bit for bit**, the same reason, link and
dyno records (``tests/test_rig_batch.py`` checks it against the scalar loop). The 100 Hz loop of a run is
:func:`tasks.rig.kernel.run_lane`, the scalar loop compiled by numba (same operations, same order, IEEE 754
doubles: the same numbers); what surrounds it is the scalar loop's own code: the run's preparation
(:func:`tasks.rig.base.prepare_run`), the link's schedule (:meth:`tasks.rig.impair.ImpairedLink.schedule`, drawn
when the run opens, so the link is a set of lookups), the reasons and records, the :class:`RigRun`
(:func:`tasks.rig.base.finish_run`). A run does not depend on which runs are driven beside it, so a study
gives the same table on any number of workers.

What stays scalar: a run on a road profile (the rig's cursor over the profile's points) goes through
:func:`tasks.rig.base.drive`; so does everything that is not a study's batch of runs (``equicycle rig run``,
orders, the UDP rig and ``rig serve`` step one run in Python, about 0.6 s for NEDC-1220).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from equicycle.units import KMH_PER_MPS
from tasks.cycles import Cycle
from tasks.rig import kernel
from tasks.rig.base import ROW_FIELDS, RigRun, cannot_follow_reason, drive, finish_run, prepare_run, trace_from_columns
from tasks.rig.driver import SmithDriver
from tasks.rig.envelope import Envelope, Event
from tasks.rig.impair import ImpairedLink
from tasks.rig.params import RigParams, load_rig_params
from tasks.rig.powertrain import _TABLE_RPM, Engine, Gearbox
from tasks.rig.simulated import SimulatedRig
from tasks.vehicle import Vehicle

#: the stored trace's fields (the rows :func:`tasks.rig.kernel.run_lane` fills), :data:`ROW_FIELDS` order
ROW = ROW_FIELDS
_WHY = ("momentary", "duty", "speed")


def constants(vehicle: Vehicle, params: RigParams) -> dict[str, Any]:
    """The kernel's parameters of a run (:data:`tasks.rig.kernel.CF`, :data:`~tasks.rig.kernel.CI`) and its
    tables, from the same objects the scalar rig and driver build (:class:`Engine`, :class:`Gearbox`,
    :class:`Envelope`)."""
    eng, gb, env = Engine(params.engine, params.fuel), Gearbox(params.gearbox), Envelope(params.dyno)
    d, f, grade = params.driver, eng.f, params.road.grade
    hw = params.road.headwind_mps
    h = 1.0 / params.rig.step_hz
    cf = {"h": h, "m": vehicle.mass_kg, "rw": vehicle.wheel_radius_m, "mg": vehicle.mass_kg * vehicle.g_mps2,
          "fbm": vehicle.mass_kg * params.brakes.max_decel_mps2, "grade": grade,
          "sin_grade": grade / np.sqrt(1.0 + grade * grade), "k_air": vehicle.k_air, "f_roll": vehicle.f_roll_n,
          "vw": vehicle.headwind_mps if hw is None else float(hw), "idle": eng.idle_rpm, "max_rpm": eng.max_rpm,
          "cutoff": eng.cutoff_rpm, "a0": eng._a[0], "a1": eng._a[1], "a2": eng._a[2], "pump": eng._pump,
          "lhv": eng._lhv, "idle_fuel": eng.idle_fuel_gps, "eta_opt": f.eta_opt_rpm, "eta_max": f.eta_max,
          "eta_sd": f.eta_speed_drop, "enrich_load": f.enrich_load, "enrich_drop": f.enrich_drop,
          "eff": gb.efficiency, "t_c": env.t_c, "t_m": env.t_m, "p_c": env.p_c, "p_m": env.p_m, "max_s": env.max_s,
          "env_max_rpm": env.max_rpm, "kp": d.kp_per_s, "ki": d.ki_per_s2, "hold": d.hold_brake,
          "lag": h / (d.pedal_lag_s + h), "abort_err": d.abort_error_kmh / KMH_PER_MPS, "table_rpm": _TABLE_RPM}
    ci = {"ng": gb.n_gears, "clip": int(params.dyno.enabled), "axles": params.dyno.driven_axles,
          "ff": int(d.feed_forward), "every": int(round(params.rig.step_hz / params.rig.store_hz)),
          "abort_steps": int(round(d.abort_after_s * params.rig.step_hz)), "hist": SmithDriver.HISTORY}
    poly = () if vehicle.road_load_n is None else tuple(reversed(vehicle.road_load_n))
    return {"c": np.array([float(cf[n]) for n in kernel.CF]), "ci": ci, "fl": np.asarray(eng._fl, dtype=float),
            "ratios": np.asarray(gb.ratios, dtype=float), "up": np.asarray(gb.up_mps, dtype=float),
            "down": np.asarray(gb.down_mps, dtype=float), "poly": np.asarray(poly, dtype=float),
            "idle_fuel": eng.idle_fuel_gps, "idle_rpm": eng.idle_rpm, "grade": grade, "h": h,
            "clip": params.dyno.enabled, "axles": params.dyno.driven_axles}


def _link_arrays(n: int, link: ImpairedLink | None) -> dict[str, Any]:
    """A run's link as the kernel reads it: the pedal segments of every rig step (pointer, command index, weight),
    the state index the driver holds and the loop delay it reads at every tick, the lead and the silence stops.
    Without an impairment: one segment per step (the tick's own command), a fresh state, no lead."""
    if link is None:
        ticks = np.arange(n + 1, dtype=np.int64)
        return {"lead": 0, "rig_abort": -1, "client_abort": -1, "ptr": ticks, "seq": ticks[1:].copy(),
                "w": np.ones(n), "seen": ticks, "lds": np.zeros(n + 1, dtype=np.int64)}
    return {"lead": link.lead, "rig_abort": link.rig_abort_step, "client_abort": link.client_abort_tick,
            "ptr": np.asarray(link.seg_ptr, dtype=np.int64), "seq": np.asarray(link.seg_seq, dtype=np.int64),
            "w": np.asarray(link.seg_w, dtype=float), "seen": np.asarray(link.seen_seq, dtype=np.int64),
            "lds": np.asarray(link.lds, dtype=np.int64)}


def drive_one(cycle: Cycle, vehicle: Vehicle, params: RigParams | dict | str | None = None,
              cycle_grade: bool = True, consts: dict[str, Any] | None = None) -> RigRun:
    """One run as :func:`tasks.rig.base.drive` on a :class:`SimulatedRig` gives it, its loop compiled (module
    docstring); a road profile runs the scalar loop. ``consts``: :func:`constants` of these parameters, when the
    caller has them."""
    t0 = time.perf_counter()
    p, road, every, h, n_steps, ref_a, fg = prepare_run(cycle, vehicle, params, cycle_grade)
    if road.mode == "profile":
        return drive(SimulatedRig(), cycle, vehicle, p, cycle_grade=cycle_grade)
    k = consts if consts is not None else constants(vehicle, p)
    link = None
    if p.link.impairment is not None:
        link = ImpairedLink(SimulatedRig(), p.link.impairment, p.link.silent_s)
        link.schedule(p, n_steps)
    la = _link_arrays(n_steps, link)
    ci = np.array([{**k["ci"], "n_ticks": n_steps, "lead": la["lead"], "rig_abort": la["rig_abort"],
                    "client_abort": la["client_abort"], "smith": int(p.driver.delay_compensation == "smith"),
                    "poly": int(k["poly"].size > 0), "has_fg": int(fg is not None)}[name] for name in kernel.CI],
                  dtype=np.int64)
    ref = np.concatenate([ref_a, np.full(SmithDriver.HISTORY // 2 + 2, ref_a[-1])])  # the look-ahead's end held
    rows = np.zeros((len(ROW), n_steps // every + 1))
    out = np.zeros(len(kernel.OUT))
    kernel.run_lane(k["c"], ci, k["fl"], k["ratios"], k["up"], k["down"], k["poly"], ref,
                    np.asarray(fg if fg is not None else (0.0,), dtype=float), la["ptr"], la["seq"], la["w"],
                    la["seen"], la["lds"], rows, out)
    return _finish(cycle, vehicle, p, road, k, link, la, rows, out, ref_a[0], time.perf_counter() - t0)


def _finish(cycle: Cycle, vehicle: Vehicle, p: RigParams, road: Any, k: dict[str, Any], link: ImpairedLink | None,
            la: dict[str, Any], rows: np.ndarray, out: np.ndarray, ref0: float, wall_s: float) -> RigRun:
    """The kernel's run as :func:`tasks.rig.base.drive` records it: the reason, the link's records at the tick
    the run ended, the dyno's, the trace."""
    o = dict(zip(kernel.OUT, out.tolist()))
    why, tick, rig_k = int(o["why"]), int(o["tick"]), int(o["rig_k"])
    status: dict[str, Any] = {"completed": why == kernel.DONE, "reason": None, "envelope_reason": None}
    if why == kernel.FOLLOW:
        status["reason"] = cannot_follow_reason(o["fa_err"], o["fa_t"], o["fa_x"], k["grade"], p, road)
    rec = None
    if link is not None:  # the link as the scalar loop leaves it: ticks done, the rig's next step, the loop delay
        stopped = why in (kernel.RIG_SILENT, kernel.CLIENT_SILENT)
        link.k = tick if why in (kernel.RIG_SILENT, kernel.DONE) else tick + 1  # (done: tick = n_ticks)
        ld = link.k - 1 if why == kernel.CLIENT_SILENT else link.k
        link.rig_k, link.loop_delay_steps = rig_k, int(la["lds"][ld]) if ld > 0 else 0
        if stopped:
            status["reason"] = link.stopped_by = (link.rig_silent_reason(la["rig_abort"]) if why == kernel.RIG_SILENT
                                                  else link.client_silent_reason(tick + 1))
        rec = link.close(status["completed"])
    fb = None
    if o["fb_k"] >= 0:
        fb = Event(int(o["fb_k"]) * k["h"], int(o["fb_k"]), o["fb_rpm"], o["fb_tq"], o["fb_lim"], _WHY[int(o["fb_why"])])
    foc = None
    if o["foc_k"] >= 0:
        foc = Event(int(o["foc_k"]) * k["h"], int(o["foc_k"]), o["foc_rpm"], o["foc_tq"], o["foc_lim"], "continuous")
    if o["env_tick"] >= 0 and fb is not None:
        status["envelope_reason"] = f"the dyno left its momentary envelope: {fb.sentence()}"
    dyno = {"enabled": k["clip"], "driven_axles": k["axles"], "observed": False, "longest_momentary_s": o["longest"],
            "first_beyond": fb.to_dict() if fb else None, "first_outside_continuous": foc.to_dict() if foc else None}
    n = int(o["rows"])
    first = (ref0, 0.0, 0.0, 0.0, 0.0, 0.0, k["idle_rpm"], 0.0, k["idle_fuel"], 0.0, 0.0, 0.0, k["grade"], 0.0, 0.0, 0.0)
    rows[:, 0] = first
    t_s, trace = trace_from_columns({f: rows[i, :n] for i, f in enumerate(ROW)})
    packets = (lambda: link.packets) if link is not None else None
    return finish_run(cycle, vehicle, p, road, "simulated", k["ci"]["every"] * k["h"], t_s, trace, status, rec, dyno,
                      packets, wall_s)


def _plant_key(params: RigParams) -> str:
    """What :func:`constants` depends on: everything but the link and the driver's delay compensation."""
    d = params.model_dump(mode="json")
    d.pop("link", None)
    d["driver"].pop("delay_compensation", None)
    return repr(sorted(d.items()))


def drive_many(cycles: Sequence[Cycle], vehicle: Vehicle, params: Sequence[RigParams | dict | str | None],
               on_run: Callable[[int, RigRun], None] | None = None, cycle_grade: bool = True) -> list[RigRun]:
    """Drive ``cycles[i]`` with ``params[i]`` (:func:`drive_one`): the runs :func:`tasks.rig.base.drive` gives.
    With ``on_run`` each run is handed to it as ``on_run(i, run)`` when it ends and not kept (a study keeps its
    row, not the trace); else the runs come back in order."""
    if len(cycles) != len(params):
        raise ValueError("drive_many: one rig parameter set per cycle")
    runs: list[RigRun] = []
    cache: dict[str, dict[str, Any]] = {}
    for i, (c, p) in enumerate(zip(cycles, params)):
        pp = load_rig_params(p)
        key = _plant_key(pp)
        if key not in cache:
            cache[key] = constants(vehicle, pp)
        run = drive_one(c, vehicle, pp, cycle_grade, cache[key])
        if on_run is not None:
            on_run(i, run)
        else:
            runs.append(run)
    return runs


__all__ = ["constants", "drive_many", "drive_one"]
