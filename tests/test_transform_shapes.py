"""Paper D's shapes with the default objective, and why paper D's own ‖v̈‖² gives crawls (issue 33).

The paper's words (paper D §6.1–6.2): P1 "The total distance traveled, x_{tot} , is higher"; FTP-75 → NEDC
"the vehicle speed in the traction region need to be raised"; NEDC → FTP-75 "the vehicle speed need to be
reduced during the traction regions" and "smooth with fewer sharp edges"; fmincon with "The maximum
functions evaluations was set to 30000".
"""

from __future__ import annotations

import numpy as np
import pytest

from tasks.cycles import library_cycle
from tasks.quality import change, drivability
from tasks.reproduce.shapes import is_crawl, traction_change
from tasks.transform import max_accel_segment, targets_from_cycle, transform
from tasks.vehicle import load_vehicle

KMH = 1 / 3.6
VEH = load_vehicle("paper-d")
NEDC, FTP = library_cycle("nedc-1220"), library_cycle("ftp75")
ABG = targets_from_cycle(NEDC, VEH)


def _exact(r) -> None:
    assert r.ok and r.modes_kept and r.a_max_ok
    assert max(abs(x) for x in r.rel_dev.values()) <= 1e-11  # ≤ 10⁻⁹ %


@pytest.fixture(scope="module")
def nedc_to_ftp():
    return transform(NEDC, targets_from_cycle(FTP, VEH), VEH)


def test_nedc_to_ftp75_lowers_the_traction_speeds_keeps_the_peak_and_is_smoother(nedc_to_ftp):
    r = nedc_to_ftp
    _exact(r)
    t = traction_change(VEH, NEDC.speed_mps, r.cycle.speed_mps)
    assert t["lowered"] > 0.9 * t["samples"] and t["mean_kmh"] < -10
    assert r.cycle.speed_mps.max() <= NEDC.speed_mps.max() + 1e-9
    c = change(VEH, NEDC.speed_mps, r.cycle.speed_mps)
    assert c["jerk_ratio"] < 0.9
    # weighted ×10, the braking samples move far less than the traction ones
    assert abs(c["per_mode"]["braking"]["mean_change_kmh"]) < abs(c["per_mode"]["traction"]["mean_change_kmh"]) / 2
    assert r.extra["guards"]["braking"] == "off" and r.extra["guards"]["peak"] == "held"


def test_ftp75_to_nedc_raises_the_traction_speeds_under_ftp75s_peak():
    r = transform(FTP, ABG, VEH)
    _exact(r)
    t = traction_change(VEH, FTP.speed_mps, r.cycle.speed_mps)
    assert t["mean_kmh"] > 0 and t["raised"] > 2 * t["lowered"]
    assert r.extra["guards"]["peak"] == "held" and r.cycle.speed_mps.max() <= FTP.speed_mps.max() + 1e-9


def test_a_braking_band_holds_where_it_can_and_says_why_where_it_cannot():
    band = {"braking_tol_mps": 0.5 * KMH}
    r = transform(NEDC, targets_from_cycle(FTP, VEH), VEH, options=band)
    _exact(r)
    assert r.extra["guards"]["braking"] == "held"
    assert change(VEH, NEDC.speed_mps, r.cycle.speed_mps)["braking_dv_max_kmh"] <= 0.5 + 1e-6
    r = transform(FTP, ABG, VEH, options=band)
    _exact(r)
    g = r.extra["guards"]["braking"]
    assert g.startswith("dropped: with it,") and "γ′" in g


def test_p1_keeps_the_insert_and_is_smoother_but_its_distance_falls_with_the_default_objective():
    seg = max_accel_segment(70 * KMH, 120 * KMH, 17)
    r = transform(NEDC, ABG, VEH, inserts=[(seg, 1072.0)])
    _exact(r)
    np.testing.assert_array_equal(r.cycle.speed_mps[1072:1089], seg)
    assert r.cycle.speed_mps.sum() < NEDC.speed_mps.sum()  # the page says so: the objective's direction
    assert change(VEH, NEDC.speed_mps, r.cycle.speed_mps)["jerk_ratio"] < 1


def test_paper_d_objective_to_optimality_is_a_crawl():
    r = transform(NEDC, targets_from_cycle(FTP, VEH), VEH, options={"cost": "paper-d"})
    _exact(r)
    assert is_crawl(NEDC.speed_mps, r.cycle.speed_mps)
    assert drivability(r.cycle.speed_mps)["distance_km"] < 3.0  # 2.45 km of NEDC's 11.03


def test_paper_d_objective_stopped_after_fmincons_budget_is_a_near_copy_with_the_papers_distance_rise():
    """30000 evaluations ÷ (870 free + 1) per forward-difference gradient = 34 iterations for P1."""
    seg = max_accel_segment(70 * KMH, 120 * KMH, 17)
    r = transform(NEDC, ABG, VEH, inserts=[(seg, 1072.0)], options={"cost": "paper-d-budget"})
    assert r.n_free == 870 and r.iterations == 30000 // 871
    assert r.status == "inaccurate"  # not converged: residuals of the paper's order, not 10⁻¹²
    assert 1e-7 < max(abs(x) for x in r.rel_dev.values()) < 1e-3
    assert not is_crawl(NEDC.speed_mps, r.cycle.speed_mps)
    assert r.cycle.speed_mps.sum() > NEDC.speed_mps.sum()  # "x_tot … is higher", as the paper says


def test_the_old_default_is_kept_as_change_and_raises_speeds_above_nedcs_peak():
    r = transform(NEDC, targets_from_cycle(FTP, VEH), VEH, options={"cost": "jerk-change"})
    assert r.extra["objective"] == "change"
    assert r.cycle.speed_mps.max() * 3.6 > 130  # 138.3 km/h: why it is no longer the default


def test_the_peak_cap_gives_way_only_when_the_targets_need_it():
    """α′ 2.5 × NEDC's: the capped attempt is not met within its iterations, the result says so."""
    t = dict(ABG, alpha=ABG["alpha"] * 2.5)
    r = transform(NEDC, t, VEH, options={"braking_tol_mps": None})
    _exact(r)
    assert r.extra["guards"]["peak"].startswith("dropped: with it,")
    assert r.cycle.speed_mps.max() > NEDC.speed_mps.max()
