"""The order report's per-phase section (tasks/report/phases.py): the reference and the rig runs per phase."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tasks.cycles import library_cycle
from tasks.measures import measure
from tasks.report.render import build_report
from tasks.rig.phases import phase_metrics
from tasks.vehicle import load_vehicle

VEH = load_vehicle("paper-d")


def _ftp_rig_metrics():
    c = library_cycle("ftp75")
    t = c.t_s
    v = c.speed_mps
    trace = {"ref_speed_mps": v, "speed_mps": v, "distance_m": np.cumsum(v), "fuel_g": np.cumsum(0.3 + 0.02 * v)}
    ph = phase_metrics(t, trace, c.meta["phases"], VEH, [], 0.745)
    return {"completed": True, "valid": True, "fuel_g": float(trace["fuel_g"][-1]), "distance_m": c.distance_m,
            "fuel_l_per_100km": 7.0, "j2951": {"er": 0.0}, "tolerance_violations": 0, "phases": ph}


def test_the_report_shows_the_reference_and_the_rig_runs_per_phase(tmp_path):
    ref = library_cycle("nedc-1220")
    targets = {k: measure(VEH, ref.speed_mps)[k] for k in ("alpha", "beta", "gamma")}
    ftp = library_cycle("ftp75")
    items = [{"name": "o-01", "candidate": ftp, "equivalent": ftp, "transform": {"status": "ok"},
              "rig": _ftp_rig_metrics()}]
    doc = build_report(tmp_path, order_id="o", vehicle=VEH, targets=targets, items=items, reference=ref,
                       category="urban", meta={"reference": "nedc-1220"})
    rp = doc["reference_phases"]
    assert [r["phase"] for r in rp] == ["idle", "ECE-15 #1", "ECE-15 #2", "ECE-15 #3", "ECE-15 #4", "EUDC"]
    assert sum(r["km"] for r in rp) == pytest.approx(ref.distance_m / 1e3, rel=1e-12)
    assert rp[0]["α [m²/s²]"] is None and rp[5]["v_max km/h"] == pytest.approx(120.0, abs=1e-4)
    html = (tmp_path / "report.html").read_text()
    assert "The reference nedc-1220 per phase" in html and "Per phase (rig runs of cycles with phases)" in html
    assert "FTP-75 weighted (0.43/0.57)" in html and "40 CFR 86.144-94(a)" in html
    back = json.loads((tmp_path / "report.json").read_text())
    ph = back["cycles"][0]["rig"]["phases"]
    assert ph["distance_sum_m"] == pytest.approx(ftp.distance_m, rel=1e-12)
    # weighted by hand from the bags: 0.43 (F1 + F2)/(D1 + D2) + 0.57 (F3 + F2)/(D3 + D2)
    (f1, d1), (f2, d2), (f3, d3) = ((r["fuel_g"], r["distance_m"] / 1e3) for r in ph["rows"])
    assert ph["ftp_weighted"]["fuel_g_per_km"] == pytest.approx(0.43 * (f1 + f2) / (d1 + d2) + 0.57 * (f3 + f2) / (d3 + d2))


def test_a_report_without_phases_has_no_section(tmp_path):
    ref = library_cycle("udds")
    targets = {k: measure(VEH, ref.speed_mps)[k] for k in ("alpha", "beta", "gamma")}
    doc = build_report(tmp_path, order_id="o", vehicle=VEH, targets=targets, items=[], reference=ref)
    assert doc["reference_phases"] is None
    assert "per phase" not in (tmp_path / "report.html").read_text()
