"""An order whose rig block names ``backend: fastsim`` and a BEV and an HEV, end to end through
Prefect (the ``cycle-order`` flow), twice: the same outputs on re-run. Kept cheap: one 600-s
urban cycle, a warehouse of 11 sample vehicles."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pytest

from equicycle.errors import OrderError
from equicycle.paths import SAMPLE_DIR

pytest.importorskip("fastsim")
pytestmark = [pytest.mark.slow, pytest.mark.e2e, pytest.mark.skipif(not (SAMPLE_DIR / "cmap").is_dir(),
                                                   reason="data/sample/cmap is absent")]

TESLA, PRIUS = "2022 Tesla Model 3 RWD", "2016 Toyota Prius Two"
ORDER = {"order_id": "ev-order", "category": "urban", "vehicle": TESLA, "targets": {"reference": "nedc-1220"},
         "psi": {"alpha": 0.06, "beta": 0.04, "gamma": 0.24}, "n_cycles": 1, "duration_s": 600, "max_tries": 200,
         "seed": 7, "rig": {"backend": "fastsim", "vehicle": [TESLA, PRIUS]},
         "outputs": {"formats": ["parquet"], "report": True, "candidates": False}}

#: per-run fields that differ between two runs of the same order by nature (ids, clocks, the out folder)
VOLATILE = {"run_id", "wall_time_s", "wall_s", "trace", "started_at"}


def _stable(m: dict) -> dict:
    return {k: v for k, v in m.items() if k not in VOLATILE}


@pytest.fixture(scope="module")
def warehouse(tmp_path_factory):
    from tasks.ingest.step import ingest

    wh = str(tmp_path_factory.mktemp("evwh") / "wh")
    ingest(sorted((SAMPLE_DIR / "cmap").iterdir())[:11], SAMPLE_DIR / "profiles" / "cmap.yaml", wh, progress=False)
    return wh


def test_an_order_with_a_bev_and_an_hev_runs_through_prefect_and_re_runs_the_same(prefect_harness, warehouse,
                                                                                tmp_path):
    from flows.order import cycle_order
    from tasks.cycles import read_cycle, resolve_cycle
    from tasks.measures import measure
    from tasks.vehicle import load_vehicle

    res = [cycle_order(ORDER, warehouse=warehouse, out=str(tmp_path / f"out{i}")) for i in (1, 2)]
    outs = [Path(r["out_dir"]) for r in res]
    rig = [sorted((o / "rig").glob("*.json")) for o in outs]
    assert [p.name for p in rig[0]] == ["ev-order-01--2016-toyota-prius-two.json",
                                        "ev-order-01--2022-tesla-model-3-rwd.json"]
    runs = [[json.loads(p.read_text()) for p in r] for r in rig]
    prius, tesla = runs[0]
    assert tesla["powertrain"] == "BEV" and tesla["energy"]["battery"]["kwh_per_100km"] > 0
    assert prius["powertrain"] == "HEV" and prius["energy"]["fuel_corrected_j"] > 0
    assert all(r["trace_miss"] is not None for r in runs[0])
    # same outputs on re-run: the cycle files byte for byte, every rig figure
    h = [{p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in (o / "cycles").glob("*.parquet")} for o in outs]
    assert h[0] and h[0] == h[1]
    assert [_stable(m) for m in runs[0]] == [_stable(m) for m in runs[1]]
    # the measures are the Tesla's: the delivered cycle meets NEDC-1220's α, β, γ for the mapped Tesla
    veh = load_vehicle(TESLA)
    cyc = read_cycle(res[0]["cycles"][0]["path"])
    nedc = resolve_cycle("nedc-1220")
    ref = measure(veh, nedc.speed_mps, nedc.dt_s)
    m = measure(veh, cyc.speed_mps, cyc.dt_s)
    report = json.loads(Path(res[0]["report_json"]).read_text())
    assert report["vehicle"]["name"] == TESLA and report["passed"] is True
    assert len(report["cycles"][0]["rigs"]) == 2
    assert m["alpha"] == pytest.approx(report["targets"]["alpha"], rel=1e-6)
    assert report["targets"]["alpha"] == pytest.approx(ref["alpha"], rel=1e-9)
    html = (outs[0] / "report.html").read_text()
    assert "Energy on electrified vehicles" in html and "kWh/100 km" in html


def test_an_order_naming_a_non_fastsim_rig_vehicle_is_refused_before_any_work(tmp_path):
    from tasks.order.model import validate_order

    with pytest.raises(OrderError) as ei:
        validate_order({**ORDER, "rig": {"backend": "fastsim", "vehicle": ["paper-d", TESLA]}})
    assert any("rig.vehicle.0" in p for p in ei.value.context["problems"])
    with pytest.raises(OrderError) as ei:
        validate_order({**ORDER, "rig": {"backend": "fastsim", "target": "udp://127.0.0.1:47000"}})
    assert any("UDP and HIL" in p for p in ei.value.context["problems"])
