"""Unit tests of the rig stage's pure parts: parameters, powertrain, driver, J2951, band."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from equicycle.errors import InputError, RigError
from tasks.cycles import cycle_from_arrays, library_cycle
from tasks.rig.base import RigRun, cycle_sha256
from tasks.rig.j2951 import MPH, j2951, tolerance_violations
from tasks.rig.params import RigParams, load_rig_params, rig_params_from_dict
from tasks.rig.powertrain import Engine, Gearbox
from tasks.rig.runner import rig_metrics
from tasks.rig.simulated import scalar_resistance
from tasks.rig.udp import HEADER, MAGIC, STATE, pack, parse_rig_url, round_trip_stats, unpack
from tasks.vehicle import PRESETS, Vehicle, resistance_n


def test_default_rig_file_equals_the_builtin_defaults():
    assert load_rig_params() == RigParams()


def test_rig_params_reject_bad_values_with_the_key_and_a_hint():
    with pytest.raises(InputError) as ei:
        rig_params_from_dict({"gearbox": {"upshift_kmh": [17, 30, 45, 60], "downshift_kmh": [20, 22, 36, 50]}})
    assert "gearbox" in str(ei.value) and "hysteresis" in str(ei.value) and "default.yaml" in str(ei.value)
    with pytest.raises(InputError, match="engine.idle_rpm"):
        rig_params_from_dict({"engine": {"idle_rpm": -1}})
    with pytest.raises(InputError, match="unknown|Extra"):
        rig_params_from_dict({"engine": {"turbo": True}})
    err = pickle.loads(pickle.dumps(InputError("x", where="w")))
    assert err.context == {"where": "w"}


def test_rig_file_that_does_not_exist_is_a_clear_error(tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        load_rig_params(tmp_path / "nope.yaml")


def test_full_load_curve_gives_paper_c_engine_power():
    eng = Engine(RigParams().engine, RigParams().fuel)
    n = np.arange(800, 6500, 10.0)
    p_kw = np.array([eng.full_load_nm(x) for x in n]) * n * np.pi / 30 / 1e3
    assert 190 <= p_kw.max() <= 198  # ~194 kW
    assert max(eng.full_load_nm(x) for x in n) == pytest.approx(350.0)
    assert eng.full_load_nm(6600) == 0.0  # rev limiter


def test_fuel_cut_off_idle_fuel_and_map_shape():
    p = RigParams()
    eng = Engine(p.engine, p.fuel)
    assert eng.fuel_gps(2000, eng.min_torque_nm(2000), 0.0) == 0.0  # overrun: cut-off
    assert eng.fuel_gps(900, 0.0, 0.0) == p.fuel.idle_fuel_gps  # below cut-off speed: idle fuel
    # more torque costs more fuel; the same power costs different fuel at different speeds
    f = [eng.fuel_gps(2000, t, 0.5) for t in (20, 100, 200, 300)]
    assert all(b > a for a, b in zip(f, f[1:]))
    power = 30e3
    bsfc = []
    for n in (1200, 2500, 4500):
        t = power / (n * np.pi / 30)
        bsfc.append(eng.fuel_gps(n, t, 0.5) / power * 3.6e6)  # g/kWh
    assert all(200 < b < 600 for b in bsfc)
    assert len({round(b) for b in bsfc}) == 3  # depends on speed, not on power alone


def test_gearbox_shifts_with_hysteresis():
    gb = Gearbox(RigParams().gearbox)
    kmh = 1 / 3.6
    assert gb.select(1, 16 * kmh) == 1
    assert gb.select(1, 18 * kmh) == 2
    assert gb.select(2, 12 * kmh) == 2  # inside the hysteresis band
    assert gb.select(2, 9 * kmh) == 1
    assert gb.select(1, 120 * kmh) == 5
    assert gb.ratios == (9.97, 5.86, 3.84, 3.68, 2.14)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(0, 40), min_size=2, max_size=50))
def test_gearbox_never_hunts_within_the_hysteresis_band(speeds):
    """A speed that wobbles by less than the band never causes an up-down-up shift."""
    gb = Gearbox(RigParams().gearbox)
    g = gb.select(1, speeds[0])
    for v in speeds[1:]:
        g2 = gb.select(g, v)
        assert 1 <= g2 <= 5
        # a gear is only left when the speed is outside its shift points
        if g2 > g:
            assert v > gb.up_mps[g - 1]
        if g2 < g:
            assert v < gb.down_mps[g - 2]
        g = g2


@settings(max_examples=80, deadline=None)
@given(st.floats(0, 60), st.sampled_from(["paper-d", "passat-2009", "poly", "wind"]))
def test_scalar_road_load_matches_the_vehicle_model(v, which):
    veh = {"poly": Vehicle("poly", 1500, 0.3, 2.0, 0.01, road_load_n=(120.0, 2.5, 0.42)),
           "wind": PRESETS["paper-d"].with_(headwind_mps=3.0)}.get(which) or PRESETS[which]
    assert_allclose(scalar_resistance(veh)(v), float(resistance_n(veh, v)), rtol=1e-12, atol=1e-9)


def _ramp_trace():
    c = library_cycle("nedc")
    t = np.arange(0, 400, 0.1)
    return t, np.interp(t, c.t_s, c.speed_mps)


def test_j2951_of_a_perfect_drive_is_zero():
    t, v = _ramp_trace()
    m = j2951(PRESETS["paper-d"], t, v, v)
    for k in ("er", "dr", "eer", "ascr", "iwr", "rmsse_kmh"):
        assert m[k] == pytest.approx(0.0, abs=1e-9)


def test_j2951_sees_a_faster_drive():
    t, v = _ramp_trace()
    m = j2951(PRESETS["paper-d"], t, v, 1.05 * v)
    assert m["dr"] == pytest.approx(5.0, rel=1e-6)  # distance 5 % longer
    assert m["er"] > 5.0  # energy grows faster than distance (v², v³ terms)
    # EER > 0: more energy per distance than the target (J2951 sign convention)
    assert m["eer"] == pytest.approx((1 - 1.05 / (1 + m["er"] / 100)) * 100) and m["eer"] > 0
    assert m["ascr"] == pytest.approx(5.0, rel=1e-6)
    assert m["iwr"] == pytest.approx(100 * (1.05**2 - 1), rel=1e-3)
    assert m["rmsse_kmh"] > 0.5


def test_tolerance_band_allows_one_second_shift_and_flags_offsets():
    t, v = _ramp_trace()
    late = np.interp(t - 0.8, t, v)  # 0.8 s late: inside ±1 s
    assert tolerance_violations(t, v, late, band="epa") == []
    off = v + 3 * MPH * ((t > 100) & (t < 105))  # 3 mph too fast for 5 s
    viol = tolerance_violations(t, v, off, band="epa")
    assert len(viol) == 1
    assert viol[0]["side"] == "above" and 99.9 < viol[0]["t_start_s"] < 101 and 104 < viol[0]["t_end_s"] < 105.1
    assert 0 < viol[0]["max_excess_kmh"] <= 1 * MPH * 3.6 + 1e-9  # 3 mph over, 2 mph allowed


def test_incomplete_run_never_reports_fuel_or_quality():
    t = np.arange(0, 5, 0.1)
    z = np.zeros_like(t)
    trace = {k: z.copy() for k in ("ref_speed_mps", "speed_mps", "wheel_torque_nm", "accel_pedal", "brake_pedal",
                                   "engine_speed_rpm", "engine_torque_nm", "fuel_rate_gps", "fuel_g", "distance_m")}
    trace["gear"] = z.astype(np.int8)
    trace["fuel_g"] = np.linspace(0, 3, t.size)
    run = RigRun("x", "0" * 64, "paper-d", "simulated", 0.1, t, trace, completed=False, reason="rig went silent")
    m = rig_metrics(run, PRESETS["paper-d"])
    assert m["valid"] is False and m["reason"] == "rig went silent"
    assert m["fuel_g"] is None and m["j2951"] is None and m["tolerance_violations"] is None


def test_cycle_sha256_follows_the_speed_array():
    a = cycle_from_arrays("a", np.arange(5.0), [0, 1, 2, 1, 0])
    b = cycle_from_arrays("b", np.arange(5.0), [0, 1, 2, 1, 0])
    c = cycle_from_arrays("c", np.arange(5.0), [0, 1, 2.5, 1, 0])
    assert cycle_sha256(a) == cycle_sha256(b) != cycle_sha256(c)


def test_protocol_round_trip_and_malformed_datagrams():
    d = pack(STATE, 7, 6, 123, b"xyz")
    mtype, seq, ack, t_send, t_echo, body = unpack(d)
    assert (mtype, seq, ack, t_echo, body) == (STATE, 7, 6, 123, b"xyz") and t_send > 0
    assert len(d) == HEADER.size + 3 and d[:4] == MAGIC
    with pytest.raises(RigError, match="magic"):
        unpack(b"XXXX" + d[4:])
    with pytest.raises(RigError, match="shorter"):
        unpack(d[:10])
    with pytest.raises(RigError, match="version"):
        unpack(d[:4] + bytes([99]) + d[5:])
    assert parse_rig_url("udp://127.0.0.1:47000") == ("127.0.0.1", 47000)
    with pytest.raises(InputError, match="udp://HOST:PORT"):
        parse_rig_url("udp://localhost")


def test_round_trip_stats_like_paper_b():
    s = round_trip_stats(np.array([200_000, 220_000, 220_000, 2_170_000]), drops=1, reordered=2)
    assert s["rtt_min_ms"] == pytest.approx(0.2) and s["rtt_max_ms"] == pytest.approx(2.17)
    assert s["rtt_median_ms"] == pytest.approx(0.22) and s["drops"] == 1 and s["reordered"] == 2
    assert s["rtt_p999_ms"] <= s["rtt_max_ms"]


def test_j2951_resamples_other_rates_to_10_hz():
    t, v = _ramp_trace()
    t20 = np.arange(0, 399.95, 0.05)
    v20 = np.interp(t20, t, v)
    a = j2951(PRESETS["paper-d"], t, v, 1.02 * v)
    b = j2951(PRESETS["paper-d"], t20, v20, 1.02 * v20)
    for k in ("er", "dr", "ascr", "iwr"):
        assert b[k] == pytest.approx(a[k], rel=1e-3)


@settings(max_examples=25, deadline=None)
@given(st.lists(st.tuples(st.floats(0, 1), st.floats(0, 1), st.integers(1, 300)), min_size=1, max_size=8))
def test_simulated_rig_stays_physical_for_any_pedal_sequence(segments):
    """Speed ≥ 0, fuel never decreases, engine speed within idle…max, gear 0…5."""
    from tasks.rig.simulated import SimulatedRig

    rig = SimulatedRig()
    rig.open(PRESETS["paper-d"], RigParams())
    fuel = 0.0
    for accel, brake, steps in segments:
        for _ in range(steps):
            t, v, _tw, n, _te, rate, f, x, gear = rig.step(accel, brake)
            assert v >= 0 and rate >= 0 and f >= fuel and 0 <= gear <= 5
            assert 800 <= n <= 6500 * 1.2  # the rev limiter cuts torque above 6500 rpm
            fuel = f
    with pytest.raises(InputError, match="0…1"):
        rig.step(1.2, 0.0)
