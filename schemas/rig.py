"""Arrow schemas of rig runs: the per-sample trace and the one-row-per-run summary table."""

from __future__ import annotations

import pyarrow as pa

from schemas import field

RIG_TRACE_SCHEMA = pa.schema(
    [
        field("run_id", pa.string(), None, "rig run id (rig_runs.run_id)", nullable=False),
        field("t_s", pa.float64(), "s", "time since the start of the run", nullable=False),
        field("ref_speed_mps", pa.float64(), "m/s", "reference (target) speed"),
        field("speed_mps", pa.float64(), "m/s", "driven (wheel) speed"),
        field("wheel_torque_nm", pa.float64(), "N m", "wheel torque: drive minus brake"),
        field("accel_pedal", pa.float64(), "1", "accelerator pedal position 0..1"),
        field("brake_pedal", pa.float64(), "1", "brake pedal position 0..1"),
        field("gear", pa.int8(), None, "gear, 0 = neutral"),
        field("engine_speed_rpm", pa.float64(), "rpm", "engine speed"),
        field("engine_torque_nm", pa.float64(), "N m", "engine torque"),
        field("fuel_rate_gps", pa.float64(), "g/s", "fuel mass flow"),
        field("fuel_g", pa.float64(), "g", "cumulative fuel since the start of the run"),
        field("distance_m", pa.float64(), "m", "cumulative driven distance"),
        field("grade_frac", pa.float64(), "1", "road grade the rig applied, rise over run tan θ (0 flat; null in "
                                              "runs stored before grades were recorded)"),
        field("elevation_m", pa.float64(), "m", "elevation relative to the start of the run"),
        field("axle_torque_nm", pa.float64(), "N m", "torque per axle on the hub dynos (the net wheel torque over the "
                                                     "driven axles; null in runs stored before the envelope)"),
        field("axle_speed_rpm", pa.float64(), "rpm", "axle (hub dyno) speed"),
        field("dyno_zone", pa.int8(), None, "worst dyno envelope zone since the last sample: 0 continuous, 1 momentary "
                                            "band, 2 beyond momentary"),
    ],
    metadata={"equicycle.kind": "rig_trace"},
)

RIG_RUNS_SCHEMA = pa.schema(
    [
        field("run_id", pa.string(), None, "unique run id", nullable=False),
        field("cycle_name", pa.string(), None, "name of the reference cycle", nullable=False),
        field("cycle_sha256", pa.string(), None, "sha256 of the cycle speed array (float64 LE) and dt", nullable=False),
        field("vehicle", pa.string(), None, "vehicle parameter set name"),
        field("vehicle_params", pa.string(), None, "vehicle parameters (JSON)"),
        field("rig", pa.string(), None, "'simulated' or udp://host:port"),
        field("rig_params", pa.string(), None, "rig parameters used (JSON)"),
        field("completed", pa.bool_(), None, "the run reached the end of the cycle", nullable=False),
        field("reason", pa.string(), None, "why the run stopped early (null when completed)"),
        field("valid", pa.bool_(), None, "fuel and drive-quality results are valid", nullable=False),
        field("dt_s", pa.float64(), "s", "sample time of the stored trace"),
        field("n_samples", pa.int64(), None, "samples in the stored trace"),
        field("duration_driven_s", pa.float64(), "s", "time driven before the end or the stop"),
        field("distance_m", pa.float64(), "m", "driven distance (null unless valid)"),
        field("fuel_g", pa.float64(), "g", "fuel used (null unless valid)"),
        field("fuel_l_per_100km", pa.float64(), "l/100km", "fuel per distance (null unless valid)"),
        field("j2951", pa.string(), None, "SAE J2951 metrics ER, DR, EER, ASCR, IWR [%], RMSSE [km/h] (JSON)"),
        field("tolerance_violations", pa.int32(), None, "excursions outside the trace tolerance band named in "
                                                        "tolerance_band (tasks/rig/trace_band.py)"),
        field("tolerance_band", pa.string(), None, "the band tolerance_violations counts in: unece (±2 km/h within "
                                                   "±1 s) or epa (±2 mph within ±1 s); null in runs stored before, "
                                                   "which counted ±2 mph"),
        field("link", pa.string(), None, "UDP link statistics (JSON, null on the embedded rig)"),
        field("started_at", pa.timestamp("us", tz="UTC"), None, "wall-clock start of the run"),
        field("wall_time_s", pa.float64(), "s", "wall-clock duration of the run"),
        field("road", pa.string(), None, "the road driven (JSON: mode flat/constant/profile, source cycle/rig, points, "
                                         "elevation gain/loss, grade range; null in runs stored before)"),
        field("elevation_gain_m", pa.float64(), "m", "cumulative positive elevation of the driven trace"),
        field("dyno", pa.string(), None, "the run against the dyno envelope (JSON: samples outside continuous, in "
                                         "the momentary band, beyond momentary, longest momentary stretch, peaks, "
                                         "first step beyond; null in runs stored before)"),
    ],
    metadata={"equicycle.kind": "rig_runs"},
)
