"""One trace tolerance band: one setting, one counter, the band named beside every count (issue 36)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from equicycle.cli import main
from equicycle.errors import InputError
from equicycle.units import KMH, MPH
from tasks.rig.trace_band import BANDS, ENV, trace_band

#: the link-study point the issue re-counted: the urban equivalent, Smith driver, 800 ms one way, no loss
CYCLE, DRIVER, DELAY_MS = "nedc-1220-urban-eq", "smith", 800.0


def test_a_hand_worked_excursion_is_inside_epa_and_outside_unece():
    t = np.arange(0.0, 20.0, 0.1)
    ref = np.full_like(t, 10.0)
    drv = ref + 0.6 * ((t >= 5.0) & (t < 7.0))  # 0.6 m/s = 2.16 km/h too fast for 2 s
    unece, epa = BANDS["unece"], BANDS["epa"]
    assert unece.speed_tol_mps == pytest.approx(2 * KMH) and epa.speed_tol_mps == pytest.approx(2 * MPH)
    (e,) = unece.excursions(t, ref, drv)
    assert e["side"] == "above" and e["t_start_s"] == pytest.approx(5.0) and e["t_end_s"] == pytest.approx(6.9)
    assert e["max_excess_kmh"] == pytest.approx((0.6 - 2 / 3.6) * 3.6)  # 0.16 km/h beyond ±2 km/h
    assert epa.count(t, ref, drv) == 0  # ±2 mph = ±3.22 km/h allows it
    assert unece.describe(1) == "1 excursion outside UNECE ±2 km/h within ±1 s"


def test_the_one_setting_chooses_the_band_and_refuses_an_unknown_one(monkeypatch):
    monkeypatch.delenv(ENV, raising=False)
    assert trace_band().key == "unece"
    monkeypatch.setenv(ENV, "EPA")
    assert trace_band().key == "epa" and trace_band("unece").key == "unece"
    monkeypatch.setenv(ENV, "iso")
    with pytest.raises(InputError, match="EQUICYCLE_TRACE_TOLERANCE.*unece, epa"):
        trace_band()


@pytest.mark.parametrize("band", ["unece", "epa"])
def test_rig_run_text_json_rig_runs_report_link_and_recuperation_give_one_count(band, tmp_path, capsys,
                                                                                 monkeypatch):
    """The same run counted by every surface: rig run (text and --json), the rig_runs column, the order
    report's rig section, the link study's row; and one FASTSim run by rig run and the recuperation study."""
    from tasks.cycles import resolve_cycle
    from tasks.report.rig import rig_section, trace_tolerance
    from tasks.rig.store import read_runs
    from tasks.studies.link import run_point
    from tasks.studies.recuperation import _drive

    monkeypatch.setenv(ENV, band)
    label = BANDS[band].label
    args = ["rig", "run", CYCLE, "--link-delay", f"{DELAY_MS:g}ms", "--delay-compensation", DRIVER,
            "--warehouse", str(tmp_path / "wh")]
    assert main([*args, "--json", "--out", str(tmp_path / "a.parquet")]) == 0
    js = json.loads(capsys.readouterr().out)
    assert main([*args, "--no-store", "--out", str(tmp_path / "b.parquet")]) == 0
    text = capsys.readouterr().out
    n = js["tolerance_violations"]
    assert js["tolerance_band"] == band and js["tolerance_band_label"] == label
    line = next(x for x in text.splitlines() if f"band excursions ({label})" in x)
    assert line.strip("│ ").split("│")[-1].strip() == str(n)
    (row,) = read_runs(tmp_path / "wh").to_pylist()
    assert row["tolerance_violations"] == n and row["tolerance_band"] == band
    rig = {"trace": js["trace"], "name": CYCLE, "completed": True}
    (rep,) = rig_section(tmp_path, [{"name": CYCLE, "rig": rig}], trace_tolerance(None))["runs"]
    assert rep["band"] == band and rep["band_violations"] == n
    link = run_point({"cycle": CYCLE, "driver": DRIVER, "delay_ms": DELAY_MS, "loss_pct": 0.0, "seed": None,
                      "kind": "sweep", "jitter_ms": 0.0, "probe": False})
    assert link["tolerance_violations"] == n and link["tolerance_band"] == band
    # FASTSim: rig run --rig fastsim and the recuperation study drive the same run
    fusion = "2012 Ford Fusion"
    assert main(["rig", "run", CYCLE, "--rig", "fastsim", "--vehicle", fusion, "--json", "--no-store",
                 "--out", str(tmp_path / "fs")]) == 0
    fs = json.loads(capsys.readouterr().out)
    rec = _drive(resolve_cycle(CYCLE), fusion, "conventional")
    assert rec["conventional_band_excursions"] == fs["tolerance_violations"] and fs["tolerance_band"] == band


def test_the_issue_point_counts_more_excursions_in_the_narrower_band(monkeypatch):
    """Urban equivalent, Smith driver, 800 ms: the ±2 km/h band the study names counts more than ±2 mph."""
    from tasks.studies.link import run_point

    spec = {"cycle": CYCLE, "driver": DRIVER, "delay_ms": DELAY_MS, "loss_pct": 0.0, "seed": None, "kind": "sweep",
            "jitter_ms": 0.0, "probe": False}
    counts = {}
    for band in ("unece", "epa"):
        monkeypatch.setenv(ENV, band)
        counts[band] = run_point(spec)["tolerance_violations"]
    assert counts["unece"] > counts["epa"] >= 1
