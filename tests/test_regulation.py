"""GTR 15 class, downscaling and capped speed (tasks.regulation), and `cycles downscale`."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from equicycle.errors import VehicleError
from tasks.cycles import Cycle, library_cycle
from tasks.regulation import (
    RatedPower,
    cap_speed,
    downscale_factor,
    downscale_trace_kmh,
    downscale_wltc,
    rated_power,
    wltc_class,
)
from tasks.vehicle import load_vehicle, vehicle_from_dict

REPO = Path(__file__).resolve().parents[1]
CLASS1 = REPO / "data" / "vehicles" / "wltc-class1-example.yaml"
KMH = 1 / 3.6


def _rated(kw, vmax_kmh=150.0, electrified=False):
    return RatedPower(kw * 1e3, "test", vmax_kmh * KMH, "test", electrified)


@pytest.mark.parametrize("kw,vmax,cls", [(22.0, 150, "1"), (22.01, 150, "2"), (34.0, 150, "2"), (34.01, 150, "3b"),
                                         (34.01, 119.9, "3a"), (80.0, 120.0, "3b")])
def test_class_limits_are_gtr15s(kw, vmax, cls):
    veh = vehicle_from_dict({"mass_kg": 1000, "cd": 0.3, "frontal_area_m2": 2, "cr": 0.01})
    assert wltc_class(veh, _rated(kw, vmax))["class"] == cls  # PMR = kW / 1000 kg · 1000 = W/kg


def test_an_electrified_vehicle_is_class_3_whatever_its_pmr():
    veh = vehicle_from_dict({"mass_kg": 1000, "cd": 0.3, "frontal_area_m2": 2, "cr": 0.01})
    assert wltc_class(veh, _rated(15.0, 130, electrified=True))["class"] == "3b"


def test_the_class1_factor_by_hand():
    # v = 61.4 km/h = 17.0556 m/s, a = 0.22 m/s² (t = 764 s); F_air = ½·1.29·0.36·2.2·v² = 148.60 N,
    # F_roll = 1000·9.81·0.012 = 117.72 N, 1.03·m·a = 226.60 N: P_req = 492.92 N · v = 8407.0 W;
    # r_max = 8407.0 / 8000 = 1.05088 ≥ 0.978; f = 0.680 · 1.05088 − 0.665 = 0.04960 → 0.050
    veh = load_vehicle(str(CLASS1))
    raw, f, r_max, p_req = downscale_factor(veh, rated_power(veh), "1", [764, 61.4, 0.22])
    assert p_req == pytest.approx(8407.0, abs=0.1)
    assert r_max == pytest.approx(1.05088, abs=1e-5)
    assert raw == pytest.approx(0.04960, abs=1e-5) and f == 0.05


def test_below_r0_or_the_threshold_there_is_no_downscaling():
    veh = load_vehicle("passat-2009")
    assert downscale_factor(veh, rated_power(veh), "3", [1566, 111.9, 0.5])[1] == 0.0
    # class 3: r_max just above r0 = 0.867 gives a raw factor ≤ 0.010 → 0
    weak = veh.with_(name="weak")
    p = downscale_factor(weak, _rated(1.0), "3", [1566, 111.9, 0.5])[3]
    r = 0.867 + 0.01 / 0.588 * 0.5  # raw = 0.588 r − 0.510 = 0.0047
    assert downscale_factor(weak, _rated(p / r / 1e3), "3", [1566, 111.9, 0.5])[1] == 0.0


def test_the_recursion_keeps_start_and_end_and_scales_the_acceleration():
    v = np.array([0, 10, 20, 30, 40, 30, 20, 10, 0, 0], float)
    out = downscale_trace_kmh(v, 0.2, (0, 4, 8))
    # up: 0 + 0.8·(10, 20, 30, 40) = 8, 16, 24, 32; down: f_corr = (32 − 0)/(40 − 0) = 0.8 → 24, 16, 8, 0
    assert out.tolist() == [0, 8, 16, 24, 32, 24, 16, 8, 0, 0]
    assert np.array_equal(downscale_trace_kmh(v, 0.0, (0, 4, 8)), v)


def test_downscaled_wltc_rejoins_the_original_and_keeps_its_phases():
    veh = load_vehicle(str(CLASS1))
    res = downscale_wltc(veh, rated_power(veh))
    base = library_cycle("wltc-1")
    d = np.abs(res.cycle.speed_mps - base.speed_mps)
    assert res.f_dsc == 0.05 and d[:651].max() == 0 and d[907:].max() == 0 and d[651:907].max() > 0
    assert [p["name"] for p in res.cycle.phases] == ["Low1", "Medium1", "Low1"]
    assert res.cycle.speed_mps[651:849].max() < base.speed_mps[651:849].max()


def test_the_capped_speed_keeps_each_phases_distance():
    c = library_cycle("wltc-3b")
    capped, info = cap_speed(c, 110 * KMH)
    assert capped.speed_mps.max() == pytest.approx(110 * KMH)
    for a, b in zip(c.phases, capped.phases):
        d0 = c.speed_mps[a["first"]:a["end"]].sum()
        d1 = capped.speed_mps[b["first"]:b["end"]].sum()
        assert abs(d1 - d0) <= 0.5 * 110 * KMH + 1e-9
    assert info["added_s"]["Low3"] == 0 and info["added_s"]["Extra High3"] > 0
    assert len(capped) == len(c) + sum(info["added_s"].values())


def test_rated_power_of_presets_files_and_fastsim_and_its_absence():
    assert rated_power(load_vehicle("passat-2009")).power_w == 110e3
    r = rated_power(load_vehicle(str(CLASS1)))
    assert r.power_w == 8e3 and "illustrative" in r.source and r.v_max_source.startswith("estimated")
    tesla = rated_power(load_vehicle("2022 Tesla Model 3 RWD"))
    assert tesla.power_w == 239e3 and tesla.electrified and "em.pwr_out_max_watts" in tesla.source
    with pytest.raises(VehicleError, match="has no rated power"):
        rated_power(vehicle_from_dict({"mass_kg": 1000, "cd": 0.3, "frontal_area_m2": 2, "cr": 0.01}))
    with pytest.raises(VehicleError, match="rated_power_kw"):
        vehicle_from_dict({"base": "paper-d", "rated_power_kw": -3})


def test_a_capped_cycle_is_a_cycle():
    c = Cycle("x", np.array([0, 10, 30, 10, 0.0]), meta={"phases": [{"name": "a", "start_s": 0, "end_s": 5}]})
    capped, info = cap_speed(c, 15.0)  # 15 m of the 30 m/s second lost: one second more at 15 m/s
    assert capped.speed_mps.tolist() == [0, 10, 15, 15, 10, 0] and info["added_s"] == {"a": 1}


def test_cli_downscale_json():
    r = subprocess.run([sys.executable, "-m", "equicycle", "cycles", "downscale", "wltc", "--vehicle", str(CLASS1),
                        "--json"], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["class"]["class"] == "1" and doc["f_dsc"] == 0.05 and doc["cycle"] == "wltc-1-dsc0.050"
    assert sum(p["distance_m"] for p in doc["phases"]) == pytest.approx(doc["distance_m"])


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(0, 130), min_size=12, max_size=40), st.floats(0.011, 0.6), st.integers(1, 8))
def test_downscaling_keeps_the_ends_and_never_raises_the_hill(speeds, f, mid_off):
    v = np.round(np.asarray(speeds), 1)
    t0, t2 = 1, len(v) - 2
    t1 = min(t0 + mid_off, t2 - 1)
    if v[t1] == v[t2]:  # f_corr is undefined when the hill's top equals its end (never so in the WLTC)
        return
    out = downscale_trace_kmh(v, f, (t0, t1, t2))
    assert out[t0] == v[t0] and abs(out[t2] - v[t2]) <= 0.05 + 1e-9
    assert np.array_equal(out[:t0], v[:t0]) and np.array_equal(out[t2 + 1:], v[t2 + 1:])
    # the acceleration part is v(t0) + (1 − f)(v − v(t0)): closer to v(t0) than the original, within rounding
    up = slice(t0, t1 + 1)
    assert np.all(np.abs(out[up] - v[t0]) <= np.abs(v[up] - v[t0]) + 0.05 + 1e-9)


def test_rig_vehicles_lists_rated_power_and_class():
    r = subprocess.run([sys.executable, "-m", "equicycle", "rig", "vehicles", "--json"], capture_output=True, text=True,
                       cwd=REPO, timeout=300)
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    pre = {x["name"]: x for x in d["presets"]}
    assert pre["passat-2009"]["rated_power_kw"] == 110.0 and pre["passat-2009"]["wltc_class"] == "3b"
    fs = {x["name"]: x for x in d["fastsim"]}
    assert fs["2022 Tesla Model 3 RWD"]["rated_power_kw"] == 239.0 and "em.pwr_out_max_watts" in fs[
        "2022 Tesla Model 3 RWD"]["rated_power_source"]
    assert fs["2012 Ford Fusion"]["rated_power_kw"] == 130.5
