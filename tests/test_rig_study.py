"""The paper C §4 fuel study on the simulated rig: MTF components predict fuel better than the total."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from equicycle.errors import InputError
from tasks.rig.params import RigParams
from tasks.studies.fuel_mtf import fuel_study, generate_study_cycles, regress

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
CMAP = SHARED / "data" / "real_world" / "cmap_subset"
needs_fleet = pytest.mark.skipif(not CMAP.is_dir(), reason="../shared/data/real_world/cmap_subset is absent")
#: the study's cycles at a 50 Hz control rate keep the test fast; the bench runs 100 Hz
FAST = RigParams().with_(rig={"step_hz": 50.0})


def test_regression_recovers_a_linear_law_and_splits_half_half():
    rng = np.random.default_rng(0)
    comp = rng.uniform(50, 300, size=(20, 3))
    fuel = 1e-4 * (comp @ np.array([1.0, 3.0, 0.5])) + 0.02
    total = comp.sum(axis=1)
    r = regress(comp, total, fuel, seed=1)
    assert r["n_fit"] == 10 and r["n_validate"] == 10
    assert set(r["fit_index"]).isdisjoint(r["validate_index"])
    assert r["r2_components"] == pytest.approx(1.0) and r["mape_components"] < 1e-9
    assert r["r2_total"] < r["r2_components"]
    with pytest.raises(InputError, match="at least 4"):
        regress(comp[:3], total[:3], fuel[:3])


@needs_fleet
def test_fuel_study_components_beat_total_mtf(tmp_path):
    cycles, source = generate_study_cycles(40, seed=0, duration_s=300.0, fleet_dir=CMAP)
    assert len(cycles) == 40 and source["source"] == "markov"
    res = fuel_study(cycles, "paper-d", FAST, seed=0, out_dir=tmp_path)
    s = res.summary
    assert s["n_fit"] + s["n_validate"] + s["n_dropped"] == 40 and s["n_validate"] >= 15
    assert s["r2_components"] > s["r2_total"]
    assert s["mape_components"] < s["mape_total"]
    assert Path(s["plot"]).stat().st_size > 10_000
    fuels = [r["fuel_l_per_100km"] for r in res.rows]
    assert 3 < min(fuels) and max(fuels) < 20


@needs_fleet
def test_microtrip_fallback_makes_cycles_from_real_trips():
    cycles, source = generate_study_cycles(5, seed=3, duration_s=200.0, fleet_dir=CMAP, method="microtrips")
    assert source["source"] == "microtrips" and len(cycles) == 5
    for c in cycles:
        assert len(c) >= 200 and c.speed_mps[0] == 0 and c.speed_mps[-1] == 0


@pytest.mark.slow
@needs_fleet
def test_fuel_study_on_100_generated_cycles(tmp_path):
    cycles, _ = generate_study_cycles(100, seed=0, duration_s=300.0, fleet_dir=CMAP)
    s = fuel_study(cycles, "paper-d", None, seed=0, out_dir=tmp_path).summary
    assert s["r2_components"] > s["r2_total"]


@needs_fleet
def test_cli_study_json(tmp_path, capsys):
    from equicycle.cli import main
    from tasks.cycles import write_cycle

    cycles, _ = generate_study_cycles(6, seed=2, duration_s=120.0, fleet_dir=CMAP)
    d = tmp_path / "cycles"
    for c in cycles:
        write_cycle(c, d / f"{c.name}.parquet")
    code = main(["study", "fuel-mtf", "--cycles", str(d), "--json", "--out", str(tmp_path / "out")])
    out = json.loads(capsys.readouterr().out)
    assert code == 0
    assert {"r2_components", "r2_total", "mape_components", "mape_total", "n_fit", "n_validate", "plot"} <= set(out)
    assert out["n_fit"] + out["n_validate"] + out["n_dropped"] == 6
    code = main(["study", "fuel-mtf", "--json"])
    assert code == 2 and "exactly one" in json.loads(capsys.readouterr().out)["message"]


def test_the_regressors_can_be_the_driven_traces(tmp_path):
    """Paper C §4.1 regresses the MTF of "the resulting speed profiles": with ``regressors="driven"`` each row's
    MTF is the driven trace's (at 1 Hz), near the reference's but not equal; the reference's total is kept."""
    from tasks.cycles import library_cycle
    from tasks.measures import mtf
    from tasks.vehicle import load_vehicle

    veh = load_vehicle("paper-d")
    base = library_cycle("nedc").speed_mps[:195]  # the first ECE-15 runs
    cycles = [type(library_cycle("nedc"))(f"ece-{k}", base * f, 1.0) for k, f in enumerate((0.8, 0.9, 1.0, 1.1))]
    ref = fuel_study(cycles, veh, FAST, seed=0).rows
    drv = fuel_study(cycles, veh, FAST, seed=0, regressors="driven").rows
    for r, d, c in zip(ref, drv, cycles):
        assert r["mtf_total_n"] == pytest.approx(float(mtf(veh, c.speed_mps)["mtf_total_n"]))
        assert d["mtf_total_ref_n"] == pytest.approx(r["mtf_total_n"])
        assert d["mtf_total_n"] != r["mtf_total_n"] and d["mtf_total_n"] == pytest.approx(r["mtf_total_n"], rel=0.15)
    with pytest.raises(InputError, match="regressors"):
        fuel_study(cycles[:1], veh, FAST, regressors="both")
