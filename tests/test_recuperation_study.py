"""`equicycle study recuperation` (tasks/studies/recuperation.py): P3 sweep of E_recup at the
reference's α, β, γ, each point driven on a BEV, an HEV and a conventional car by FASTSim."""

from __future__ import annotations

import json

import pytest

pytest.importorskip("fastsim")

from equicycle.cli.app import main  # noqa: E402
from tasks.cycles import read_cycle, resolve_cycle  # noqa: E402
from tasks.measures import measure  # noqa: E402
from tasks.studies.recuperation import recuperation_section_html, recuperation_study, sweep_fractions  # noqa: E402
from tasks.vehicle import load_vehicle  # noqa: E402


def test_sweep_fractions_span_minus_to_plus_and_include_zero():
    f = sweep_fractions(7, 0.4)
    assert len(f) == 7 and f[0] == pytest.approx(-0.4) and f[-1] == pytest.approx(0.4) and f[3] == 0.0


def test_the_study_moves_e_recup_at_equal_alpha_beta_gamma_and_drives_three_powertrains(tmp_path):
    s = recuperation_study("nedc-1220", points=3, span=0.2, out_dir=tmp_path)
    veh = load_vehicle("paper-d")
    ref = measure(veh, resolve_cycle("nedc-1220").speed_mps)
    assert [r["feasible"] for r in s.rows] == [True, True, True]
    for r, f in zip(s.rows, (-0.2, 0.0, 0.2)):
        assert r["e_recup_achieved_j"] == pytest.approx(ref["e_recup_j"] * (1 + f), rel=1e-6)
        assert r["hev_fuel_corrected_mj"] > 0 and r["conventional_fuel_l_per_100km"] > 0
        assert 5 < r["bev_kwh_per_100km"] < 20 and r["bev_regen_mj"] > 0 and r["hev_soc_swing_pct"] > 0
        assert "hev_trace_miss" in r  # flagged either way, never absent
    # each delivered cycle keeps the reference's α, β, γ
    for p in s.files:
        m = measure(veh, read_cycle(p).speed_mps)
        for k in ("alpha", "beta", "gamma"):
            assert m[k] == pytest.approx(ref[k], rel=1e-6)
    # more recuperation energy: more regen on both electrified cars
    assert s.rows[0]["bev_regen_mj"] < s.rows[1]["bev_regen_mj"] < s.rows[2]["bev_regen_mj"]
    # at fixed α, β, γ a larger E_recup is a longer cycle: the distance and the traction energy E_trac = F̄ x_tot
    # grow along the sweep, and the per-traction-MJ columns divide them out (issue 36)
    assert s.rows[0]["distance_km"] < s.rows[1]["distance_km"] < s.rows[2]["distance_km"]
    for r in s.rows:
        assert r["traction_mj"] == pytest.approx(ref["mtf_total_n"] * r["distance_km"] * 1e3 / 1e6, rel=1e-6)
        assert r["hev_fuel_per_traction"] == pytest.approx(r["hev_fuel_corrected_mj"] / r["traction_mj"])
        assert r["bev_battery_per_traction"] == pytest.approx(r["bev_battery_net_mj"] / r["traction_mj"])
        assert all(isinstance(r[f"{k}_band_excursions"], int) for k in ("bev", "hev", "conventional"))
    assert (tmp_path / "recuperation.png").stat().st_size > 10_000
    doc = json.loads((tmp_path / "recuperation.json").read_text())
    assert doc["n_points"] == 3 and "J1711" in doc["charge_correction"] and doc["trace_band"]["key"] == "unece"
    assert "Beyond the papers" in recuperation_section_html(doc)
    assert "<table>" in (tmp_path / "recuperation.html").read_text()


def test_an_unreachable_e_recup_is_listed_as_infeasible_not_dropped(tmp_path):
    s = recuperation_study("nedc-1220", points=2, span=0.95, out_dir=tmp_path)
    assert len(s.rows) == 2 and any(not r["feasible"] for r in s.rows)
    bad = [r for r in s.rows if not r["feasible"]]
    assert all(r["reason"] for r in bad)
    assert s.to_dict()["infeasible"]


def test_study_recuperation_cli_json(tmp_path, capsys):
    assert main(["study", "recuperation", "--points", "2", "--span", "0.1", "--out", str(tmp_path), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["n_points"] == 2 and d["vehicles"]["hev"] == "2016 Toyota Prius Two"
    assert main(["study", "recuperation", "--bev", "paper-d", "--json", "--out", str(tmp_path)]) == 2
