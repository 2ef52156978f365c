"""Per-phase rig results (tasks.rig.phases): sums, the EPA FTP-75 weighting, CO₂ and wall energy."""

from __future__ import annotations

import numpy as np
import pytest

from tasks.cycles import Cycle
from tasks.regulation import CO2_G_PER_L, ftp_weighted
from tasks.rig.phases import phase_metrics
from tasks.rig.runner import rig_metrics, run_on_rig
from tasks.vehicle import load_vehicle

VEH = load_vehicle("paper-d")
PH2 = [{"name": "a", "start_s": 0, "end_s": 10}, {"name": "b", "start_s": 10, "end_s": 20}]


def _trace(n=20):
    v = np.full(n, 10.0)
    return {"ref_speed_mps": v, "speed_mps": v, "distance_m": np.cumsum(v), "fuel_g": np.cumsum(np.full(n, 0.5)),
            "battery_energy_out_j": np.cumsum(np.full(n, 1000.0)), "battery_energy_in_j": np.cumsum(np.full(n, 100.0))}


def test_phases_split_the_cumulative_columns_and_add_up():
    ph = phase_metrics(np.arange(20.0), _trace(), PH2, VEH, [{"t_start_s": 12.0}], density_kg_per_l=0.745)
    a, b = ph["rows"]
    assert (a["distance_m"], b["distance_m"]) == (100.0, 100.0) and ph["distance_sum_m"] == 200.0
    assert a["fuel_g"] == 5.0 and a["fuel_l_per_100km"] == pytest.approx(5 / 745 / 0.1 * 100)
    # CO₂ = litres × 8887 g/gal ÷ 3.785411784 l/gal = 2347.697 g/l
    assert a["co2_g"] == pytest.approx(5 / 745 * 2347.697, rel=1e-6) and CO2_G_PER_L["gasoline"] == pytest.approx(
        2347.697, abs=1e-3)
    assert (a["violations"], b["violations"]) == (0, 1)
    assert a["battery_net_j"] == 9000.0 and "wall_kwh" not in a
    assert a["j2951"]["dr"] == pytest.approx(0.0)


def test_a_bev_gets_wall_energy_and_no_fuel():
    ph = phase_metrics(np.arange(20.0), _trace(), PH2, VEH, [], bev=True)
    a = ph["rows"][0]
    assert "fuel_g" not in a and a["wall_kwh"] == pytest.approx(9000 / 0.90 / 3.6e6)
    assert ph["charger_efficiency"] == 0.90


def test_ftp_weighting_by_hand():
    # 0.43 (10 + 20)/(3 + 4) + 0.57 (8 + 20)/(3 + 4) = 0.43·4.2857 + 0.57·4 = 1.84286 + 2.28 = 4.12286
    assert ftp_weighted((10, 3), (20, 4), (8, 3)) == pytest.approx(4.122857, abs=1e-6)
    assert ftp_weighted((None, 3), (20, 4), (8, 3)) is None
    bags = [{"name": f"bag {i}", "start_s": 10 * (i - 1), "end_s": 10 * i} for i in (1, 2, 3)]
    ph = phase_metrics(np.arange(30.0), _trace(30), bags, VEH, [])
    w = ph["ftp_weighted"]
    assert w["fuel_g_per_km"] == pytest.approx(5.0 / 0.1)  # every bag 5 g over 100 m
    assert w["fuel_l_per_100km"] == pytest.approx(50.0 / 0.745 / 10)


def test_no_phases_no_table():
    assert phase_metrics(np.arange(20.0), _trace(), None, VEH) is None


def test_a_simulated_rig_run_reports_its_phases():
    v = np.concatenate([np.linspace(0, 15, 30), np.full(30, 15.0), np.linspace(15, 0, 30), np.zeros(10)])
    c = Cycle("two", v, meta={"phases": [{"name": "first", "start_s": 0, "end_s": 50},
                                         {"name": "second", "start_s": 50, "end_s": 100}]})
    run = run_on_rig(c, VEH)
    m = rig_metrics(run, VEH)
    ph = m["phases"]
    assert [r["name"] for r in ph["rows"]] == ["first", "second"]
    assert ph["distance_sum_m"] == pytest.approx(m["distance_m"], rel=1e-12)
    assert sum(r["fuel_g"] for r in ph["rows"]) == pytest.approx(m["fuel_g"], rel=1e-9)
