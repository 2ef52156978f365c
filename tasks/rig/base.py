"""The rig interface, the rig run record and the cycle-following loop.

A *rig* is anything with ``open(vehicle, params) -> state``, ``step(accel, brake) -> state``
and ``close(completed) -> link stats | None`` (:class:`Rig`): the embedded
:class:`~tasks.rig.simulated.SimulatedRig` or :class:`~tasks.rig.udp.UdpRig`, which talks to a
rig (or ``equicycle rig serve``) over UDP. The driver model runs here, in the flow: at every
control step it reads the rig state and sends pedal positions (METHOD §9 "driving-cycle
following").

:func:`drive` follows a reference cycle and returns a :class:`RigRun` at ``rig.store_hz``
(10 Hz by default; the control loop runs at ``rig.step_hz``, 100 Hz). A run that stops early —
a link fault (:class:`~equicycle.errors.RigError` from the rig) or a vehicle that cannot
follow the reference — is returned with ``completed=False`` and its ``reason``; its fuel and
drive-quality metrics are never reported as valid (:func:`tasks.rig.j2951.rig_metrics`).

A cycle with a grade is driven on its road profile (road-profile mode; :func:`tasks.rig.road.resolve_road`
says which road wins when the rig file has one too): the rig applies the grade at the distance it
has travelled and reports it in every state, the driver's feed-forward carries the grade force at
the reference's position, and the run records the grade and the elevation of every stored sample.
A flat cycle runs exactly as before.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt
import pyarrow as pa

from equicycle.errors import CycleError, RigError
from equicycle.units import KMH_PER_MPS
from tasks.cycles import Cycle
from tasks.rig.driver import SmithDriver, make_driver
from tasks.rig.envelope import RPM_PER_RADPS, DynoGuard, Envelope
from tasks.rig.impair import ImpairedLink
from tasks.rig.params import RigParams, load_rig_params
from tasks.rig.road import elevation_from_trace, feed_forward_grade_n, resolve_road
from tasks.vehicle import Vehicle

FloatArray = npt.NDArray[np.float64]

#: the rig state every step returns, in this order (units in the names)
STATE_FIELDS = ("t_s", "speed_mps", "wheel_torque_nm", "engine_speed_rpm", "engine_torque_nm", "fuel_rate_gps",
                "fuel_g", "distance_m", "gear")

#: the trace columns of a rig run (besides ``t_s``), with their numpy dtype
TRACE_COLUMNS: dict[str, Any] = {
    "ref_speed_mps": np.float64, "speed_mps": np.float64, "wheel_torque_nm": np.float64,
    "accel_pedal": np.float64, "brake_pedal": np.float64, "gear": np.int8,
    "engine_speed_rpm": np.float64, "engine_torque_nm": np.float64, "fuel_rate_gps": np.float64,
    "fuel_g": np.float64, "distance_m": np.float64, "grade_frac": np.float64, "elevation_m": np.float64,
    "axle_torque_nm": np.float64, "axle_speed_rpm": np.float64, "dyno_zone": np.int8,
}
#: trace columns a run made before the road grade was recorded lacks (flat: zeros)
GRADE_COLUMNS = ("grade_frac", "elevation_m")
#: trace columns of the dyno envelope (tasks.rig.envelope); runs stored before them read null
DYNO_COLUMNS = ("axle_torque_nm", "axle_speed_rpm", "dyno_zone")


class Rig(Protocol):
    """What :func:`drive` needs from a rig.

    A rig that applies a road grade also keeps ``last_grade``: the grade it applied over the last
    step (tan θ; at ``open`` the grade under the car). Without the attribute the road is flat.
    """

    name: str

    def open(self, vehicle: Vehicle, params: RigParams) -> tuple: ...

    def step(self, accel: float, brake: float) -> tuple: ...

    def close(self, completed: bool = True) -> dict | None: ...


def cycle_sha256(cycle: Cycle) -> str:
    """sha256 of the cycle's speed array (float64, little-endian) and Δt: links a run to its cycle."""
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(cycle.speed_mps, dtype="<f8").tobytes())
    h.update(f"dt={cycle.dt_s!r}".encode())
    return h.hexdigest()


@dataclass
class RigRun:
    """One run of a reference cycle on a rig, at the stored rate.

    Trace arrays (one value per stored sample, ``t_s`` from 0 at ``dt_s``): reference and driven
    speed [m/s], wheel torque [N m] (drive minus brake), accelerator and brake pedal [0…1], gear
    (0 = neutral), engine speed [rpm] and torque [N m], fuel rate [g/s], cumulative fuel [g] and
    distance [m], the grade the rig applied (p = tan θ) [-] and the elevation from the start [m].
    ``completed`` is False when the run stopped early; ``reason`` then says why.
    ``link`` holds the UDP round-trip statistics (None on the embedded rig); ``road`` what was
    driven (:class:`tasks.rig.road.Road`: mode flat/constant/profile, source cycle/rig, points).
    """

    cycle_name: str
    cycle_sha256: str
    vehicle: str
    rig: str
    dt_s: float
    t_s: FloatArray
    trace: dict[str, np.ndarray]
    completed: bool
    reason: str | None = None
    link: dict[str, Any] | None = None
    params: dict[str, Any] = field(default_factory=dict)
    vehicle_params: dict[str, Any] = field(default_factory=dict)
    run_id: str = field(default_factory=lambda: uuid.uuid4().hex)
    started_at: str = field(default_factory=lambda: _dt.datetime.now(_dt.UTC).isoformat())
    wall_time_s: float = 0.0
    cycle_duration_s: float = 0.0
    road: dict[str, Any] = field(default_factory=lambda: {"mode": "flat", "source": None, "points": 0})
    dyno: dict[str, Any] | None = None
    #: every packet of an impaired link, made when asked (:meth:`packet_table`); None without an impairment
    packets: Any = None
    #: the driven cycle's phases (``meta["phases"]``: name, start_s, end_s), None without; per-phase results
    phases: list[dict[str, Any]] | None = None

    def packet_table(self) -> pa.Table | None:
        """Every packet of an impaired link (direction 0 up / 1 down, seq, copy, send and arrival time [s] on
        the simulated clock, measured delay [ms], fate) as an Arrow table; None without an impairment."""
        if self.packets is None:
            return None
        d = self.packets()
        return pa.table({"run_id": pa.array([self.run_id] * len(d["seq"]), pa.string()),
                         **{k: pa.array(list(v) if k == "fate" else v) for k, v in d.items()}})

    def __getattr__(self, name: str) -> Any:  # run.speed_mps etc.
        trace = self.__dict__.get("trace")
        if trace is not None and name in trace:
            return trace[name]
        raise AttributeError(name)

    def __len__(self) -> int:
        return int(self.t_s.size)

    @property
    def fuel_total_g(self) -> float:
        return float(self.trace["fuel_g"][-1]) if len(self) else 0.0

    @property
    def distance_total_m(self) -> float:
        return float(self.trace["distance_m"][-1]) if len(self) else 0.0

    def to_table(self) -> pa.Table:
        """The trace as an Arrow table with :data:`schemas.rig.RIG_TRACE_SCHEMA` (plus run id)."""
        from schemas.rig import RIG_TRACE_SCHEMA

        cols = {"run_id": pa.array([self.run_id] * len(self), pa.string()), "t_s": self.t_s}
        cols.update(self.trace)
        for name in GRADE_COLUMNS:  # a trace made without them is flat
            cols.setdefault(name, np.zeros(len(self)))
        for name in DYNO_COLUMNS:  # a trace made without them does not know its axle torque
            if name not in cols:
                cols[name] = pa.nulls(len(self), RIG_TRACE_SCHEMA.field(name).type)
        md = {b"equicycle.run_id": self.run_id.encode(), b"equicycle.cycle": self.cycle_name.encode(),
              b"equicycle.cycle_sha256": self.cycle_sha256.encode(), b"equicycle.completed": str(self.completed).encode(),
              b"equicycle.reason": (self.reason or "").encode(), b"equicycle.dt_s": repr(self.dt_s).encode()}
        return pa.table(cols, schema=RIG_TRACE_SCHEMA.with_metadata({**(RIG_TRACE_SCHEMA.metadata or {}), **md}))

    def write_trace(self, path: str | Path) -> Path:
        """The trace as a Parquet file (units in the schema's field metadata)."""
        import pyarrow.parquet as pq

        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(self.to_table(), p)
        return p

    def summary(self) -> dict[str, Any]:
        """The run's identity and status (no trace), JSON-friendly."""
        return {"run_id": self.run_id, "cycle": self.cycle_name, "cycle_sha256": self.cycle_sha256,
                "vehicle": self.vehicle, "rig": self.rig, "completed": self.completed, "reason": self.reason,
                "samples": len(self), "dt_s": self.dt_s, "duration_driven_s": float(self.t_s[-1]) if len(self) else 0.0,
                "cycle_duration_s": self.cycle_duration_s, "wall_time_s": self.wall_time_s,
                "started_at": self.started_at, "link": self.link, "road": self.road, "dyno": self.dyno}

    def params_json(self) -> str:
        return json.dumps(self.params, sort_keys=True)


def reference_at(cycle: Cycle, t_s: FloatArray) -> FloatArray:
    """Reference speed interpolated linearly between the cycle's samples at times ``t_s`` [m/s]."""
    return np.interp(t_s, cycle.t_s - cycle.t0_s, cycle.speed_mps)


def prepare_run(cycle: Cycle, vehicle: Vehicle, params: RigParams | dict | str | None, cycle_grade: bool = True
                ) -> tuple[RigParams, Any, int, float, int, FloatArray, list[float] | None]:
    """What a run of ``cycle`` needs before its loop: the rig parameters with the road it drives and the
    :class:`~tasks.rig.road.Road`, steps per stored sample, the step [s], the number of control steps, the
    reference at every step (n + 2 values) [m/s] and the driver's grade feed-forward per step [N] (None: flat)."""
    params = load_rig_params(params)
    if len(cycle) < 2:
        raise CycleError(f"{cycle.name}: a rig run needs at least 2 samples, got {len(cycle)}", where=cycle.name)
    params, road = resolve_road(cycle, params, cycle_grade)
    step_hz = params.rig.step_hz
    every = int(round(step_hz / params.rig.store_hz))
    h = 1.0 / step_hz
    n_steps = int(round((len(cycle) - 1) * cycle.dt_s * step_hz))
    ref_a = reference_at(cycle, np.arange(n_steps + 2) * h)
    # the grade force at the reference's position, for the driver's feed-forward (None: flat road)
    fg = None if road.mode == "flat" else feed_forward_grade_n(params, vehicle.mass_kg, vehicle.g_mps2, ref_a, h)
    return params, road, every, h, n_steps, ref_a, fg


def drive(rig: Rig, cycle: Cycle, vehicle: Vehicle, params: RigParams | dict | str | None = None,
          on_progress: Any = None, cycle_grade: bool = True) -> RigRun:
    """Follow ``cycle`` on ``rig`` with the driver model; a :class:`RigRun` (complete or not).

    The cycle's samples are joined linearly; the run covers t = 0 … (n − 1) Δt. ``on_progress``,
    if given, is called with the fraction done about once per simulated second. A cycle with a
    grade runs on its road profile unless ``cycle_grade`` is False (then the rig file's road);
    a rig file with another road is an :class:`~equicycle.errors.InputError`
    (:func:`tasks.rig.road.resolve_road`).
    """
    params, road, every, h, n_steps, ref_a, fg = prepare_run(cycle, vehicle, params, cycle_grade)
    ref = ref_a.tolist()
    driver = make_driver(vehicle, params)
    imp = params.link.impairment
    link_shim = ImpairedLink(rig, imp, params.link.silent_s) if imp is not None else None
    if isinstance(driver, SmithDriver):  # the look-ahead reads past the end: the reference held at its last value
        ref = ref + [ref[-1]] * (SmithDriver.HISTORY // 2 + 2)

    rows: list[tuple] = []
    t0 = time.perf_counter()
    status: dict[str, Any] = {"completed": True, "reason": None, "envelope_reason": None}
    link: dict | None = None
    guard = None
    try:
        state = rig.open(vehicle, params) if link_shim is None else link_shim.open(vehicle, params, n_steps)
        # the dyno envelope: the rig's own guard (the simulated rig clips), else observed from its states
        guard = getattr(rig, "dyno_guard", None)
        own_guard = guard is None
        if own_guard:
            guard = DynoGuard(Envelope(params.dyno), h)
        rows.append((ref[0], 0.0, 0.0) + tuple(state) + (getattr(rig, "last_grade", 0.0),
                                                          state[2] / params.dyno.driven_axles,
                                                          state[1] / vehicle.wheel_radius_m * RPM_PER_RADPS, 0))
        _follow(rig, link_shim, driver, vehicle, params, road, ref, fg, guard, own_guard, state, n_steps, every,
                rows, on_progress, status)
    except RigError as exc:
        status["completed"] = False
        status["reason"] = str(exc)
    finally:
        try:
            link = rig.close(status["completed"]) if link_shim is None else link_shim.close(status["completed"])
        except RigError as exc:  # closing a dead link must not hide the run
            link = {"close_error": str(exc)}
    t_s, trace = _trace_arrays(rows)
    packets = ((lambda: link_shim.packets) if link_shim is not None and getattr(link_shim, "k", None) is not None
               else None)
    dyno = None if guard is None else {"enabled": params.dyno.enabled, "driven_axles": params.dyno.driven_axles,
                                       "observed": own_guard, **guard.summary()}
    return finish_run(cycle, vehicle, params, road, rig.name, every * h, t_s, trace, status, link, dyno, packets,
                      time.perf_counter() - t0)


def finish_run(cycle: Cycle, vehicle: Vehicle, params: RigParams, road: Any, rig_name: str, dt_s: float,
               t_s: np.ndarray, trace: dict[str, np.ndarray], status: dict[str, Any], link: dict | None,
               dyno: dict | None, packets: Any, wall_s: float) -> RigRun:
    """The :class:`RigRun` of a finished loop (:func:`drive`'s, or the compiled one's, :func:`tasks.rig.batch.drive_one`):
    ``status`` holds ``completed``, ``reason`` and ``envelope_reason``; a link fault or the envelope make the run
    incomplete (the first thing that went wrong leads its reason)."""
    completed, reason = status["completed"], status["reason"]
    if link is not None and link.get("fault") and completed:
        completed, reason = False, link["fault"]
    envelope_reason = status["envelope_reason"]
    if envelope_reason is not None:  # the first thing that went wrong leads; a later stop follows
        reason = envelope_reason if completed else f"{envelope_reason}; then {reason}"
        completed = False
    return RigRun(cycle_name=cycle.name, cycle_sha256=cycle_sha256(cycle), vehicle=vehicle.name, rig=rig_name,
                  dt_s=dt_s, t_s=t_s, trace=trace, completed=completed, reason=reason, link=link,
                  params=params.model_dump(mode="json"), vehicle_params=vehicle.to_dict(), wall_time_s=wall_s,
                  cycle_duration_s=(len(cycle) - 1) * cycle.dt_s, road=road.to_dict(), dyno=dyno, packets=packets,
                  phases=cycle.meta.get("phases") or None)


def cannot_follow_reason(err_mps: float, t_s: float, x_m: float, grade: float, params: RigParams, road: Any) -> str:
    """The reason of a run the driver abandoned: the speed error stayed beyond ``driver.abort_error_kmh`` for
    ``driver.abort_after_s``."""
    where = f" at x={x_m:.0f} m on a grade of {grade * 100:+.1f} %" if road.mode != "flat" else ""
    return (f"the vehicle cannot follow the reference: speed error {err_mps * KMH_PER_MPS:+.1f} km/h for "
            f"{params.driver.abort_after_s:g} s at t={t_s:.1f} s{where} (engine or brake limit)")


def _follow(rig: Rig, link_shim: Any, driver: Any, vehicle: Vehicle, params: RigParams, road: Any, ref: list[float],
            fg: Any, guard: Any, own_guard: bool, state: Any, n_steps: int, every: int, rows: list[tuple],
            on_progress: Any, status: dict[str, Any]) -> None:
    """:func:`drive`'s control loop: the driver's command each step, the rig's (or the link's) answer, the dyno
    zone, the abort rule; a stored sample every ``every`` steps into ``rows``. ``status`` gets ``completed``,
    ``reason`` and ``envelope_reason`` (also when a :class:`RigError` ends the loop)."""
    step_hz = params.rig.step_hz
    compensating = isinstance(driver, SmithDriver)
    abort_err = params.driver.abort_error_kmh / KMH_PER_MPS
    abort_steps = int(round(params.driver.abort_after_s * step_hz))
    seen = state
    src = rig if link_shim is None else link_shim  # the grade and dyno zone of the step just recorded
    axles = params.dyno.driven_axles
    rw = vehicle.wheel_radius_m
    zmax = 0
    bad = 0
    progress_every = int(step_hz)
    for k in range(n_steps):
        if compensating:  # the Smith predictor: the state in hand, its age, the measured loop delay
            age, m = (link_shim.state_age, link_shim.loop_delay_steps) if link_shim is not None else (0, 0)
            accel, brake = driver.command_at(k, ref, seen[1], age, m, seen[8],
                                             0.0 if fg is None else fg[min(k + m, len(fg) - 1)])
        elif fg is None:
            accel, brake = driver.command(ref[k], ref[k + 1], seen[1], seen[8])
        else:
            accel, brake = driver.command(ref[k], ref[k + 1], seen[1], seen[8], fg[k])
        if link_shim is None:
            state = seen = rig.step(accel, brake)
        else:  # the driver gets what the link delivered; the trace records what the rig did
            seen = link_shim.step(accel, brake)
            state = link_shim.rig_state
            accel, brake = link_shim.applied
        if own_guard:
            t_axle, rpm = state[2] / axles, state[1] / rw * RPM_PER_RADPS  # as the simulated rig
            zone = guard.observe(t_axle, rpm)
        else:
            t_axle, rpm, zone = (rig if link_shim is None else link_shim).last_dyno
        if zone > zmax:
            zmax = zone
            if (zone == 2 and status["envelope_reason"] is None and params.dyno.enabled
                    and guard.first_beyond is not None):
                status["envelope_reason"] = f"the dyno left its momentary envelope: {guard.first_beyond.sentence()}"
        err = ref[k + 1] - state[1]
        if err > abort_err or err < -abort_err:
            bad += 1
            if bad >= abort_steps:
                status["completed"] = False
                status["reason"] = cannot_follow_reason(err, state[0], state[7], getattr(src, "last_grade", 0.0),
                                                        params, road)
                return
        else:
            bad = 0
        if (k + 1) % every == 0:
            rows.append((ref[k + 1], accel, brake) + tuple(state) + (getattr(src, "last_grade", 0.0),
                                                                      t_axle, rpm, zmax))
            zmax = 0
        if on_progress is not None and (k + 1) % progress_every == 0:
            on_progress((k + 1) / n_steps)


#: the stored row of a run, in order (the loop's tuples): reference, pedals, rig state, grade, dyno
ROW_FIELDS = ("ref_speed_mps", "accel_pedal", "brake_pedal") + STATE_FIELDS + ("grade_frac",) + DYNO_COLUMNS


def _trace_arrays(rows: list[tuple]) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """The stored samples as the trace's columns (typed as :data:`TRACE_COLUMNS`), with the elevation."""
    arr = list(zip(*rows)) if rows else [[] for _ in ROW_FIELDS]
    return trace_from_columns(dict(zip(ROW_FIELDS, arr)))


def trace_from_columns(cols: dict[str, Any]) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """``t_s`` and the trace (typed as :data:`TRACE_COLUMNS`, with the elevation) from the :data:`ROW_FIELDS`
    columns of the stored samples."""
    t_s = np.asarray(cols["t_s"], dtype=float)
    trace = {name: np.asarray(cols[name], dtype=TRACE_COLUMNS[name]) for name in ROW_FIELDS if name != "t_s"}
    trace["elevation_m"] = elevation_from_trace(trace["distance_m"], trace["grade_frac"])
    return t_s, trace
