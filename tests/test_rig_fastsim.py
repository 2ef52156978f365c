"""The FASTSim rig back-end (tasks/rig/fastsim_backend.py) and the FASTSim → Vehicle mapping
(tasks/vehicle_fastsim.py), checked against FASTSim itself and against hand calculations."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

fastsim = pytest.importorskip("fastsim")

from equicycle.cli.app import main  # noqa: E402
from tasks.cycles import cycle_from_arrays, resolve_cycle  # noqa: E402
from tasks.measures import mtf  # noqa: E402
from tasks.rig.fastsim_backend import charge_correction, history, run_fastsim, simulate, simulate_balanced  # noqa: E402
from tasks.vehicle import (  # noqa: E402
    TRACTION,
    load_vehicle,
    modes,
    resistance_n,
    vehicle_from_fastsim,  # noqa: E402
)
from tasks.vehicle_fastsim import fastsim_resource, load_fastsim_vehicle, vehicle_names  # noqa: E402

TESLA, PRIUS, FUSION = "2022 Tesla Model 3 RWD", "2016 Toyota Prius Two", "2012 Ford Fusion"


def _direct(resource: str, cycle) -> dict:
    """A plain fastsim walk of the cycle, written here from FASTSim's own API only."""
    veh = fastsim.Vehicle.from_resource(resource)
    cyc = fastsim.Cycle.from_dict({"time_seconds": list(cycle.t_s - cycle.t0_s),
                                   "speed_meters_per_second": list(cycle.speed_mps)})
    sp = fastsim.SimParams.default().to_dict()
    sp["trace_miss_opts"] = "Allow"
    sd = fastsim.SimDrive(veh, cyc, fastsim.SimParams.from_dict(sp))
    sd.run()
    return sd.to_dict()["veh"]


def test_every_shipped_vehicle_is_found_by_its_listed_name():
    names = vehicle_names()
    assert len(names) == len(fastsim.Vehicle.list_resources()) == 9
    assert TESLA in names and all(fastsim_resource(n) for n in names)
    assert fastsim_resource("2016_TOYOTA_Prius_Two.yaml") == fastsim_resource(PRIUS) == "2016_TOYOTA_Prius_Two.yaml"
    assert fastsim_resource("2026 Chrysler Pacifica Select") == "2026_Chrysler_Pacifica_Select.yaml"
    assert fastsim_resource("a 1998 teapot") is None


def test_bev_energy_equals_a_direct_fastsim_run_of_the_same_cycle():
    c = resolve_cycle("nedc-1220")
    run, m = run_fastsim(c, TESLA)
    ref = _direct(fastsim_resource(TESLA), c)
    rh = ref["pt_type"]["BEV"]["res"]["history"]
    b = m["energy"]["battery"]
    net_ref = rh["energy_out_chemical_joules"][-1]
    assert b["net_j"] == pytest.approx(net_ref, rel=1e-9)
    assert b["energy_out_j"] - b["energy_in_j"] == pytest.approx(net_ref, rel=1e-9)
    # every sample: cumulative out − in is FASTSim's cumulative chemical energy
    np.testing.assert_allclose(run.trace["battery_energy_out_j"] - run.trace["battery_energy_in_j"],
                               rh["energy_out_chemical_joules"], rtol=1e-9, atol=1e-6)
    np.testing.assert_allclose(run.trace["soc"], rh["soc"], rtol=0, atol=1e-15)
    assert b["delta_soc"] == pytest.approx(rh["soc"][-1] - rh["soc"][0], abs=1e-15)
    dist = ref["history"]["dist_meters"][-1]
    assert b["kwh_per_100km"] == pytest.approx(net_ref / 3.6e6 / (dist / 1e5), rel=1e-12)
    # ΔSOC × capacity is the net battery energy (FASTSim's own bookkeeping)
    assert -b["delta_soc"] * b["capacity_j"] == pytest.approx(net_ref, rel=1e-6)
    assert m["energy"]["regen_j"] > 0.5e6 and m["energy"]["fuel_j"] is None
    assert m["trace_miss"]["flagged"] is False and m["j2951"]["rmsse_kmh"] == pytest.approx(0.0, abs=1e-9)


def test_conventional_fuel_equals_a_direct_fastsim_run():
    c = resolve_cycle("nedc-1220")
    _, m = run_fastsim(c, FUSION)
    ref = _direct(fastsim_resource(FUSION), c)
    fuel = ref["pt_type"]["Conv"]["fc"]["history"]["energy_fuel_joules"][-1]
    assert m["energy"]["fuel_j"] == pytest.approx(fuel, rel=1e-9)
    litres = fuel / (33.7 * 3.6e6 / 3.785411784)
    assert m["fuel_l_per_100km"] == pytest.approx(litres / (ref["history"]["dist_meters"][-1] / 1e5), rel=1e-12)
    assert m["energy"]["battery"] is None


def test_rig_run_cli_json_gives_kwh_dsoc_regen_and_trace_miss(tmp_path, capsys):
    rc = main(["rig", "run", "nedc-1220", "--rig", "fastsim", "--vehicle", TESLA, "--json", "--no-store",
               "--out", str(tmp_path)])
    assert rc == 0
    d = json.loads(capsys.readouterr().out)
    assert d["completed"] and d["valid"] and d["rig"] == "fastsim" and d["powertrain"] == "BEV"
    b = d["energy"]["battery"]
    assert 5.0 < b["kwh_per_100km"] < 20.0 and -0.1 < b["delta_soc"] < 0.0
    assert d["energy"]["regen_j"] > 0 and d["trace_miss"]["flagged"] is False
    assert set(d["trace_miss"]) >= {"distance_m", "max_speed_miss_kmh", "missed_samples", "beyond_fastsim_tolerance"}


def test_rig_run_fastsim_refuses_a_vehicle_fastsim_does_not_have(tmp_path, capsys):
    rc = main(["rig", "run", "nedc-1220", "--rig", "fastsim", "--vehicle", "paper-d", "--json", "--no-store",
               "--out", str(tmp_path)])
    assert rc == 2
    assert "rig vehicles" in json.loads(capsys.readouterr().out)["message"]


def test_hev_charge_corrected_fuel_agrees_across_initial_socs_within_one_percent():
    c = resolve_cycle("nedc-1220")
    fsv = load_fastsim_vehicle(PRIUS)
    lo, hi = (history(simulate(fsv, c, soc_initial=s)) for s in (0.45, 0.75))
    raw = [h["fuel_j_fastsim"][-1] for h in (lo, hi)]
    net = [h["chem_energy_j_fastsim"][-1] for h in (lo, hi)]
    assert abs(raw[0] - raw[1]) / np.mean(raw) > 0.05  # uncorrected they differ by far more than 1 %
    cc = charge_correction(fsv, c)
    k = cc["slope_j_per_j"]
    corrected = [f - k * e for f, e in zip(raw, net)]
    assert abs(corrected[0] - corrected[1]) / np.mean(corrected) < 0.01
    assert cc["bracketed"] and cc["spread_frac"] < 0.01 and k < 0
    # and FASTSim's own SOC-balanced run agrees with the J1711 charge-sustaining fuel within 1 %
    _, m = run_fastsim(c, PRIUS)
    e = m["energy"]
    assert abs(e["charge_correction"]["fastsim_balanced_fuel_j"] - cc["fuel_cs_j"]) / cc["fuel_cs_j"] < 0.01
    assert abs(e["fuel_corrected_j"] - cc["fuel_cs_j"]) / cc["fuel_cs_j"] < 0.01


def test_a_trace_the_car_cannot_follow_is_flagged_not_hidden_nor_a_crash():
    t = np.arange(0.0, 60.0)
    v = np.where(t < 5, t * 8.0, np.where(t < 40, 40.0, 0.0))  # 0 → 144 km/h in 5 s
    c = cycle_from_arrays("drag-race", t, v)
    run, m = run_fastsim(c, FUSION)
    assert run.completed and m["valid"]
    tm = m["trace_miss"]
    assert tm["flagged"] and tm["missed_samples"] >= 3 and tm["max_speed_miss_kmh"] > 20.0
    assert tm["distance_m"] < -20.0 and m["j2951"]["rmsse_kmh"] > 1.0 and m["tolerance_violations"] >= 1
    # FASTSim's default options would have stopped the run instead
    sd = fastsim.SimDrive(fastsim.Vehicle.from_resource(fastsim_resource(FUSION)),
                          fastsim.Cycle.from_dict({"time_seconds": list(t), "speed_meters_per_second": list(v)}))
    with pytest.raises(RuntimeError, match="speed trace"):
        sd.run()


def test_a_cycle_with_a_grade_by_time_is_driven_on_it():
    t = np.arange(0.0, 120.0)
    v = np.minimum(t, 15.0)
    v[-15:] = np.linspace(15.0, 0.0, 15)
    flat = cycle_from_arrays("climb", t, v)
    hill = cycle_from_arrays("climb", t, v, grade_frac=np.full(t.size, 0.03))
    r_flat, m_flat = run_fastsim(flat, TESLA)
    r_hill, m_hill = run_fastsim(hill, TESLA)
    np.testing.assert_allclose(r_hill.trace["grade_frac"][1:], 0.03)  # sample 0 is FASTSim's initial state
    assert m_hill["road"]["mode"] == "profile" and m_flat["road"]["mode"] == "flat"
    extra = m_hill["energy"]["battery"]["net_j"] - m_flat["energy"]["battery"]["net_j"]
    climb = 1752.0 * 9.8 * math.sin(math.atan(0.03)) * r_hill.distance_total_m  # m g sin θ x, FASTSim's mass
    assert 0.8 * climb < extra < 1.6 * climb  # the climb, through the powertrain's efficiency


def test_a_fastsim_run_is_stored_beside_a_simulated_one(tmp_path):
    from tasks.rig.fastsim_backend import drive_and_record_fastsim
    from tasks.rig.step import drive_and_record
    from tasks.rig.store import read_runs, read_trace

    wh = tmp_path / "wh"
    c = resolve_cycle("nedc-1220")
    sim = drive_and_record(c, "paper-d", trace=tmp_path / "sim.parquet", store=True, warehouse=str(wh))
    fs = drive_and_record_fastsim(c, PRIUS, trace=tmp_path / "fs.parquet", store=True, warehouse=str(wh))
    runs = read_runs(str(wh)).to_pylist()
    by = {r["run_id"]: r for r in runs}
    r = by[fs.run.run_id]
    assert r["rig"] == "fastsim" and r["powertrain"] == "HEV" and r["fuel_corrected_j"] > 0
    assert r["trace_miss_flagged"] is True and json.loads(r["trace_miss"])["missed_samples"] > 0
    assert by[sim.run.run_id]["rig"] == "simulated" and by[sim.run.run_id]["fuel_j"] is None
    tr = read_trace(fs.run.run_id, str(wh))
    assert tr.num_rows == len(c) and tr.column("soc").null_count == 0
    assert tr.column("fuel_j").to_numpy()[-1] == pytest.approx(fs.metrics["energy"]["fuel_j"], rel=1e-12)
    assert tr.column("engine_speed_rpm").null_count == len(c)  # not modelled: null, not a made-up value


# ---------------------------------------------------------------------------------------
# the mapping onto Vehicle
# ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", [TESLA, PRIUS, FUSION])
def test_mapping_field_by_field_against_fastsims_road_load_at_three_speeds(name):
    fsv = load_fastsim_vehicle(name)
    d = fsv.to_dict()
    ch = d["chassis"]
    veh = vehicle_from_fastsim(name)
    m_rot = ch["num_wheels"] * ch["wheel_inertia_kilogram_square_meters"] / ch["wheel_radius_meters"] ** 2
    assert veh.mass_kg == pytest.approx(d["mass_kilograms"] + m_rot, rel=1e-15)
    assert veh.cd == ch["drag_coef"] and veh.frontal_area_m2 == ch["frontal_area_square_meters"]
    assert veh.f_roll_n == pytest.approx(d["mass_kilograms"] * veh.g_mps2 * ch["wheel_rr_coef"], rel=1e-12)
    assert veh.wheel_radius_m == ch["wheel_radius_meters"]
    for v_ss in (10.0, 20.0, 30.0):  # FASTSim's own powers, at a steady speed, over v
        n = int(v_ss) + 6
        t = np.arange(float(n))
        cyc = cycle_from_arrays("steady", t, np.minimum(t, v_ss))
        sd, _ = simulate_balanced(fsv, cyc)
        hist = sd.to_dict()["veh"]["history"]
        f_fastsim = (hist["pwr_drag_watts"][-1] + hist["pwr_rr_watts"][-1]) / hist["speed_ach_meters_per_second"][-1]
        assert float(resistance_n(veh, v_ss)) == pytest.approx(f_fastsim, rel=1e-9)
        # inertia: the step from v−1 to v at 1 m/s², FASTSim's accel + wheel inertia power over the mean speed
        k = int(v_ss)
        p_in = hist["pwr_accel_watts"][k] + hist["pwr_whl_inertia_watts"][k]
        assert veh.mass_kg * (v_ss ** 2 - (v_ss - 1) ** 2) / 2.0 == pytest.approx(p_in, rel=1e-9)


def test_load_vehicle_takes_a_fastsim_name_and_a_fastsim_file(tmp_path):
    v = load_vehicle(TESLA)
    assert v.name == TESLA and v.extra["fastsim"]["powertrain"] == "BEV"
    f = tmp_path / "my_tesla.yaml"
    load_fastsim_vehicle(TESLA).to_file(str(f))
    w = load_vehicle(str(f))
    assert (w.mass_kg, w.cd, w.cr) == (v.mass_kg, v.cd, v.cr)


def test_measures_for_a_fastsim_vehicle_by_hand():
    """A trapezoid (10 s at +1 m/s², 10 s at 10 m/s, 10 s at −1 m/s²) on the Tesla, worked by hand
    from the FASTSim parameters: traction = the ramp up and the cruise; braking = the ramp down."""
    d = load_fastsim_vehicle(TESLA).to_dict()
    ch = d["chassis"]
    m, cd, a_f, crr, r_w = (d["mass_kilograms"], ch["drag_coef"], ch["frontal_area_square_meters"],
                            ch["wheel_rr_coef"], ch["wheel_radius_meters"])
    m_eff = m + 4 * 0.815 / r_w ** 2
    rho, g = 1.1728476932776803, 9.8  # FASTSim 3.1.0's drag density and gravity (module docstring)
    v = np.concatenate([np.arange(0.0, 11.0), np.full(10, 10.0), np.arange(9.0, -1.0, -1.0)])
    veh = load_vehicle(TESLA)
    md = modes(veh, v)
    trac = md == TRACTION
    assert trac[1:21].all() and not trac[21:].any()
    x_tot = v.sum()
    alpha = (sum(k ** 3 for k in range(1, 11)) + 10 * 1000.0) / x_tot
    beta = (sum(range(1, 11)) + 10 * 10.0) / x_tot
    gamma = (100.0 / 2) / x_tot
    out = mtf(veh, v)
    assert out["alpha"] == pytest.approx(alpha, rel=1e-12)
    assert out["beta"] == pytest.approx(beta, rel=1e-12) and out["gamma"] == pytest.approx(gamma, rel=1e-12)
    assert out["mtf_air_n"] == pytest.approx(0.5 * rho * cd * a_f * alpha, rel=1e-9)
    assert out["mtf_roll_n"] == pytest.approx(m * g * crr * beta, rel=1e-9)
    assert out["mtf_m_n"] == pytest.approx(m_eff * gamma, rel=1e-12)


@pytest.mark.parametrize("name", [TESLA, PRIUS])
def test_regen_is_at_most_the_braking_energy_at_the_wheels(name):
    _, m = run_fastsim(resolve_cycle("nedc-1220"), name)
    e = m["energy"]
    assert 0.5 * e["braking_energy_j"] < e["regen_j"] <= e["braking_energy_j"]


def test_rig_vehicles_lists_the_presets_and_every_fastsim_vehicle(capsys):
    assert main(["rig", "vehicles", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert {p["name"] for p in d["presets"]} >= {"paper-d", "passat-2009"}
    by = {r["name"]: r for r in d["fastsim"]}
    assert len(by) == 9 and by[TESLA]["powertrain"] == "BEV" and by["2016 TOYOTA Prius Two"]["powertrain"] == "HEV"
    assert by[TESLA]["battery_kwh"] == pytest.approx(54.0) and by[FUSION]["battery_kwh"] is None
