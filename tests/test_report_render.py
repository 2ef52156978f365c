"""Validation report rendering with library cycles standing in for candidates and equivalents."""

from __future__ import annotations

import base64
import json
import re

import numpy as np
import pytest

from tasks.cycles import Cycle, library_cycle
from tasks.markov.quality_ref import fleet_reference
from tasks.markov.tpm import build_tpm
from tasks.measures import measure
from tasks.quality import hellinger_histograms as hellinger
from tasks.quality import realism
from tasks.report import build_report, check_equivalent, report_markdown
from tasks.report.figures import cycles_sa_points, sa_histogram
from tasks.vehicle import load_vehicle

VEH = load_vehicle("paper-d")


def _targets(c: Cycle) -> dict[str, float]:
    m = measure(VEH, c.speed_mps, c.dt_s)
    return {k: m[k] for k in ("alpha", "beta", "gamma")}


def test_a_cycle_is_its_own_equivalent_and_passes_every_check():
    udds = library_cycle("udds")
    chk = check_equivalent(VEH, udds, udds, _targets(udds))
    assert chk["passed"] and chk["modes_kept"] and chk["a_max_ok"] and chk["max_abs_rel_dev"] == 0.0


def test_checks_catch_missed_targets_changed_modes_and_a_max_violations():
    udds = library_cycle("udds")
    scaled = Cycle("scaled", udds.speed_mps * 1.05)
    chk = check_equivalent(VEH, udds, scaled, _targets(udds))
    assert not chk["targets_ok"] and not chk["passed"]
    jump = udds.speed_mps.copy()
    k = int(np.flatnonzero(jump > 5)[0])
    jump[k] += 4.0  # +4 m/s in one second: above a_max (3 m/s²)
    chk = check_equivalent(VEH, udds, Cycle("jump", jump), _targets(Cycle("jump", jump)))
    assert chk["targets_ok"] and not chk["a_max_ok"] and not chk["passed"]
    idle_changed = udds.speed_mps.copy()
    idle_changed[0] = 0.5
    chk = check_equivalent(VEH, udds, Cycle("moved", idle_changed), _targets(Cycle("moved", idle_changed)))
    assert chk["mode_mismatches"] >= 1 and not chk["modes_kept"]


def test_p_max_is_checked_as_an_upper_bound():
    udds = library_cycle("udds")
    m = measure(VEH, udds.speed_mps)
    assert check_equivalent(VEH, udds, udds, {"p_max_w": m["p_max_w"] * 1.01})["p_max_ok"]
    assert not check_equivalent(VEH, udds, udds, {"p_max_w": m["p_max_w"] * 0.9})["p_max_ok"]


def test_hellinger_distance_of_sa_distributions():
    v, a = cycles_sa_points([library_cycle("udds").speed_mps])
    h = sa_histogram(v, a)
    assert h.sum() == pytest.approx(1.0)
    assert hellinger(h, h) == pytest.approx(0.0)
    v2, a2 = cycles_sa_points([library_cycle("hwfet").speed_mps])
    assert 0.3 < hellinger(h, sa_histogram(v2, a2)) <= 1.0


def test_report_is_self_contained_html_with_plots_and_json(tmp_path):
    ref, udds, cadc = library_cycle("nedc-1220"), library_cycle("udds"), library_cycle("cadc-urban")
    targets = _targets(ref)
    items = [{"name": "o-01", "candidate": udds, "equivalent": udds, "transform": {"status": "ok"},
              "rig": {"completed": True, "fuel_l_per_100km": 7.2, "fuel_g": 620.0, "j2951": {"er": 0.4},
                      "tolerance_violations": 0}},
             {"name": "o-02", "candidate": cadc, "equivalent": None, "error": "InfeasibleTargetError: beta"}]
    v, a = cycles_sa_points([library_cycle("ftp75").speed_mps])
    fleet = fleet_reference(build_tpm([library_cycle("ftp75").speed_mps]), name="urban")
    doc = build_report(tmp_path, order_id="o", vehicle=VEH, targets=targets, items=items, reference=ref,
                       category="urban", category_sa=(v, a, np.ones_like(v)), fleet=fleet)
    html = (tmp_path / "report.html").read_text()
    assert "<img" in html and "http://" not in html and "https://" not in html
    pngs = re.findall(r"data:image/png;base64,([A-Za-z0-9+/=]+)", html)
    assert len(pngs) == 3 and all(base64.b64decode(p)[:8] == b"\x89PNG\r\n\x1a\n" for p in pngs)
    back = json.loads((tmp_path / "report.json").read_text())
    assert back == doc
    assert not doc["passed"]  # udds is not NEDC-equivalent and o-02 has no equivalent
    labels = [r["label"] for r in doc["table4"]]
    assert labels == ["nedc-1220", "o-01 CDC", "o-01 EqDC", "o-02 CDC"]
    assert doc["table4"][0]["mtf_air_n"] == pytest.approx(176, abs=1.5)
    assert doc["cycles"][1]["checks"]["passed"] is False
    assert set(doc["sa_hellinger_to_category"]) == {"candidates", "equivalents"}
    # one answer: section 3's distance of the one equivalent is section 6a's realism figure of that cycle
    assert doc["sa_hellinger_to_category"]["equivalents"] == realism(fleet, udds.speed_mps)["safd_hellinger"]
    # udds and cadc pooled: the Bhattacharyya coefficient is concave, so no farther than the farther alone
    pooled = doc["sa_hellinger_to_category"]["candidates"]
    alone = [realism(fleet, c.speed_mps)["safd_hellinger"] for c in (udds, cadc)]
    assert 0 < pooled <= max(alone)
    md = report_markdown(doc)
    assert "o-01" in md and "7.20" in md
