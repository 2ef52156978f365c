"""End-to-end tests of the simulated rig: NEDC acceptance, road options, store, CLI."""

from __future__ import annotations

import json

import numpy as np
import pyarrow.parquet as pq
import pytest

from equicycle.cli import main
from tasks.cycles import cycle_from_arrays, library_cycle
from tasks.rig.runner import rig_metrics, run_on_rig
from tasks.rig.store import read_runs, read_trace, store_run


@pytest.fixture(scope="module")
def nedc_run():
    return run_on_rig("nedc-1220", "paper-d")


def test_nedc_1220_completes_with_good_drive_quality_and_plausible_fuel(nedc_run):
    run = nedc_run
    m = rig_metrics(run)
    assert run.completed and run.reason is None and m["valid"]
    assert m["j2951"]["rmsse_kmh"] < 1.0
    assert m["tolerance_violations"] == 0
    assert 6.0 <= m["fuel_l_per_100km"] <= 8.0  # mid-size 2.0 l petrol on NEDC
    assert abs(m["j2951"]["dr"]) < 1.0 and abs(m["j2951"]["er"]) < 2.0
    # 10 Hz trace covering the cycle, with every column of the run data class
    assert run.dt_s == pytest.approx(0.1) and len(run) == 12191
    assert run.t_s[-1] == pytest.approx(1219.0)
    assert set(run.trace) >= {"ref_speed_mps", "speed_mps", "wheel_torque_nm", "accel_pedal", "brake_pedal", "gear",
                              "engine_speed_rpm", "engine_torque_nm", "fuel_rate_gps", "fuel_g"}
    assert 0 <= run.accel_pedal.min() and run.accel_pedal.max() <= 1 and run.brake_pedal.max() <= 1
    assert set(np.unique(run.gear)) == {0, 1, 2, 3, 4, 5}
    assert np.all(np.diff(run.fuel_g) >= 0)
    assert abs(run.distance_total_m - library_cycle("nedc-1220").distance_m) < 0.01 * 11000


def test_idle_burns_idle_fuel_and_overrun_burns_none(nedc_run):
    run = nedc_run
    idle = run.t_s < 39  # the 40 s of idle before NEDC
    assert np.allclose(run.fuel_rate_gps[idle], 0.15)
    overrun = (run.accel_pedal == 0) & (run.engine_speed_rpm > 1200) & (run.speed_mps > 5)
    assert overrun.sum() > 100 and np.all(run.fuel_rate_gps[overrun] == 0)


def test_simulation_is_fast_enough(nedc_run):
    # measured in bench/rig.py; here only a generous sanity bound (shared CI machines)
    assert nedc_run.wall_time_s < 10.0


def test_grade_and_head_wind_cost_fuel():
    c = library_cycle("nedc")
    c = cycle_from_arrays("eudc", c.t_s[780:] - c.t_s[780], c.speed_mps[780:])
    flat = rig_metrics(run_on_rig(c))["fuel_g"]
    uphill = rig_metrics(run_on_rig(c, rig_params={"road": {"grade": 0.02}}))["fuel_g"]
    wind = rig_metrics(run_on_rig(c, rig_params={"road": {"headwind_mps": 5.0}}))["fuel_g"]
    profile = run_on_rig(c, rig_params={"road": {"grade_profile_distance_m": [0, 3000, 3001],
                                                 "grade_profile": [0.0, 0.0, 0.03]}})
    assert uphill > 1.1 * flat and wind > 1.05 * flat
    assert flat < rig_metrics(profile)["fuel_g"] < uphill * 1.5


def test_a_cycle_beyond_the_engine_power_gives_an_incomplete_run():
    v = np.concatenate([np.zeros(5), np.linspace(0, 200 / 3.6, 12), np.full(20, 200 / 3.6), np.linspace(200 / 3.6, 0, 30)])
    run = run_on_rig(cycle_from_arrays("rocket", np.arange(v.size, dtype=float), v))
    assert not run.completed and "cannot follow" in run.reason
    m = rig_metrics(run)
    assert not m["valid"] and m["fuel_l_per_100km"] is None


def test_runs_are_stored_versioned_and_linked_to_their_cycle(tmp_path, nedc_run):
    s1 = store_run(nedc_run, tmp_path / "wh")
    bad = run_on_rig(cycle_from_arrays("rocket", np.arange(10.0), [0, 0, 10, 25, 45, 60, 60, 60, 30, 0]))
    s2 = store_run(bad, tmp_path / "wh")
    assert (s1["version"], s2["version"]) == (0, 1)
    assert store_run(nedc_run, tmp_path / "wh")["already_stored"]
    runs = read_runs(tmp_path / "wh").to_pylist()
    by_id = {r["run_id"]: r for r in runs}
    good = by_id[nedc_run.run_id]
    assert good["cycle_name"] == "nedc-1220" and good["cycle_sha256"] == nedc_run.cycle_sha256
    assert good["completed"] and good["valid"] and 6 < good["fuel_l_per_100km"] < 8
    assert json.loads(good["j2951"])["rmsse_kmh"] < 1
    failed = by_id[bad.run_id]
    assert not failed["completed"] and not failed["valid"] and failed["fuel_g"] is None and failed["reason"]
    assert read_runs(tmp_path / "wh", version=0).num_rows == 1
    tr = read_trace(nedc_run.run_id, tmp_path / "wh")
    assert tr.num_rows == len(nedc_run) and tr.schema.field("speed_mps").metadata[b"unit"] == b"m/s"


def test_cli_rig_run_json(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("EQUICYCLE_WAREHOUSE", str(tmp_path / "wh"))
    c = library_cycle("nedc")
    p = tmp_path / "ece.csv"
    p.write_text("t_s,speed_mps\n" + "\n".join(f"{t},{v}" for t, v in zip(c.t_s[:200], c.speed_mps[:200])))
    code = main(["rig", "run", str(p), "--json", "--out", str(tmp_path / "out")])
    out = json.loads(capsys.readouterr().out)
    assert code == 0 and out["completed"] and out["reason"] is None
    assert set(out["j2951"]) == {"er", "dr", "eer", "ascr", "iwr", "rmsse_kmh"}
    assert out["tolerance_violations"] == 0 and out["fuel_l_per_100km"] > 0 and out["fuel_g"] > 0
    assert pq.read_table(out["trace"]).num_rows == 1991
    assert out["stored"]["version"] == 0


def test_cli_bad_rig_url_is_a_clear_error(capsys):
    code = main(["rig", "run", "nedc", "--rig", "tcp://x", "--json", "--no-store"])
    out = json.loads(capsys.readouterr().out)
    assert code == 2 and "udp://HOST:PORT" in out["message"]
