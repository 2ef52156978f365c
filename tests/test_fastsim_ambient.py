"""FASTSim's thermal vehicles in a test cell at --ambient-c (tasks.rig.fastsim_backend.run_fastsim)."""

from __future__ import annotations

import pytest

from equicycle.errors import InputError
from tasks.cycles import library_cycle
from tasks.rig.fastsim_backend import run_fastsim

TESLA = "2022 Tesla Model 3 RWD"


def _net_kwh(m):
    return m["energy"]["battery"]["net_j"] / 3.6e6


def test_the_teslas_energy_moves_with_the_ambient():
    c = library_cycle("udds")
    base = _net_kwh(run_fastsim(c, TESLA)[1])
    at = {t: run_fastsim(c, TESLA, ambient_c=t)[1] for t in (-7.0, 22.0, 35.0)}
    # FASTSim's own cabin set point and initial temperatures are 22 °C: a soak at 22 °C is its default run
    assert _net_kwh(at[22.0]) == base
    # heating at −7 °C and cooling at 35 °C cost battery energy (the heat pump / HVAC of its LumpedCabinAndRES)
    assert _net_kwh(at[-7.0]) > 1.5 * base and _net_kwh(at[35.0]) > 1.05 * base
    assert at[-7.0]["ambient_c"] == -7.0 and "ambient_note" not in at[-7.0]
    assert at[-7.0]["phases"] is None  # udds has no phases


def test_a_vehicle_without_a_thermal_model_says_the_ambient_changes_nothing():
    c = library_cycle("udds")
    m = run_fastsim(c, "2022 Renault Zoe ZE50 R135", ambient_c=-7.0)[1]
    assert "no thermal model" in m["ambient_note"]
    assert _net_kwh(m) == _net_kwh(run_fastsim(c, "2022 Renault Zoe ZE50 R135")[1])


def test_an_implausible_ambient_is_refused():
    with pytest.raises(InputError, match="-50 to 60"):
        run_fastsim(library_cycle("udds"), TESLA, ambient_c=300.0)


def test_a_bev_on_a_phased_cycle_gets_wall_energy_per_phase():
    m = run_fastsim(library_cycle("wltc-3b"), TESLA)[1]
    rows = m["phases"]["rows"]
    assert [r["name"] for r in rows] == ["Low3", "Medium3-2", "High3-2", "Extra High3"]
    assert sum(r["battery_net_j"] for r in rows) == pytest.approx(m["energy"]["battery"]["net_j"], rel=1e-9)
    assert rows[0]["wall_kwh"] == pytest.approx(rows[0]["battery_net_j"] / 0.90 / 3.6e6)
    assert m["phases"]["distance_sum_m"] == pytest.approx(m["distance_m"], rel=1e-9)


def test_orders_carry_the_ambient_to_fastsim_only(tmp_path):
    import json

    from equicycle.errors import OrderError
    from tasks.order.model import validate_order
    from tasks.rig.step import drive_and_record

    base = json.loads(open("data/orders/example-urban-nedc.json").read())
    with pytest.raises(OrderError, match="rig.ambient_c: only FASTSim"):
        validate_order({**base, "rig": {"target": "simulated", "ambient_c": 5}})
    assert validate_order({**base, "vehicle": TESLA, "rig": {"backend": "fastsim", "ambient_c": -7}}).rig.ambient_c == -7
    with pytest.raises(InputError, match="only FASTSim"):
        drive_and_record(library_cycle("udds"), "paper-d", "simulated", trace=tmp_path / "t.parquet", ambient_c=5.0)
    res = drive_and_record(library_cycle("udds"), TESLA, "fastsim", trace=tmp_path / "f.parquet", ambient_c=-7.0)
    assert res.metrics["ambient_c"] == -7.0 and res.run.params["ambient_c"] == -7.0


def test_the_reports_energy_table_names_the_ambient(tmp_path):
    from tasks.report.energy import energy_rows, energy_section_html

    m = run_fastsim(library_cycle("udds"), TESLA, ambient_c=-7.0)[1]
    doc = {"cycles": [{"name": "udds", "rig": m}]}
    assert energy_rows(doc["cycles"])[0]["ambient_c"] == -7.0
    assert "ambient [°C], soaked" in energy_section_html(doc, tmp_path)
    plain = {"cycles": [{"name": "udds", "rig": run_fastsim(library_cycle("udds"), TESLA)[1]}]}
    assert "ambient" not in energy_section_html(plain, tmp_path)
