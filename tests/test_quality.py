"""The cycle-quality figures (tasks.quality), each pinned on a hand-worked case, and their properties."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from equicycle.errors import QualityBoundError
from tasks.markov.quality_ref import fleet_reference
from tasks.markov.tpm import build_tpm
from tasks.quality import (
    change,
    check_bounds,
    drivability,
    fleet_drivability,
    hellinger,
    quality,
    realism,
    safd,
    sign_changes,
    weighted_percentile,
)
from tasks.vehicle import load_vehicle

VEH = load_vehicle("paper-d")
#: 0, 1, 3, 3, 1, 0 m/s at 1 s: x_tot 8 m; Δ²v = 1, −2, −2, 1; a = 0, 1, 2, 0, −2, −1
HAND = np.array([0.0, 1.0, 3.0, 3.0, 1.0, 0.0])


def test_drivability_on_a_hand_worked_trace():
    d = drivability(HAND)
    assert d["distance_km"] == pytest.approx(0.008)
    assert d["jerk_sq_per_km"] == pytest.approx(10 / 0.008)  # Σ(Δ²v)² = 1 + 4 + 4 + 1
    assert d["jerk_rms_mps3"] == pytest.approx(math.sqrt(10 / 4))
    assert d["jerk_peak_mps3"] == pytest.approx(2.0)
    assert d["accel_peak_mps2"] == pytest.approx(2.0) and d["decel_peak_mps2"] == pytest.approx(2.0)
    assert d["amax_share"] == 0.0  # a_max(v < 60 km/h) = 3 m/s², never reached
    assert d["sign_changes_per_km"] == pytest.approx(1 / 0.008)  # + + (0) − −: one flip
    assert d["rpa_mps2"] == pytest.approx((1 * 1 + 3 * 2) / 8)
    assert d["peak_speed_kmh"] == pytest.approx(10.8) and d["mean_pos_speed_kmh"] == pytest.approx(7.2)


def test_a_max_share_counts_the_steps_at_the_limit():
    v = np.array([0.0, 3.0, 6.0, 7.0, 7.0])  # 3 and 3 m/s² at the limit (below 60 km/h), then 1 and 0
    assert drivability(v)["amax_share"] == pytest.approx(2 / 4)


def test_sign_changes_skip_the_deadband():
    assert sign_changes(np.array([0.5, 0.05, -0.5, -0.05, 0.5])) == 2
    assert sign_changes(np.array([0.05, -0.05, 0.09])) == 0


def test_change_counts_raised_and_lowered_per_mode_of_the_input():
    v0 = np.array([0.0, 2.0, 4.0, 4.0, 2.0, 0.0])
    v1 = np.array([0.0, 2.5, 4.0, 3.0, 2.0, 0.0])
    c = change(VEH, v0, v1)
    assert c["dv_max_kmh"] == pytest.approx(3.6)
    assert c["dv_rms_kmh"] == pytest.approx(math.sqrt((0.5**2 + 1.0**2) / 6) * 3.6)
    tr = c["per_mode"]["traction"]
    assert (tr["raised"], tr["lowered"]) == (1, 1)  # samples 1 (+0.5) and 3 (−1) are traction in v0
    assert c["dx_tot_km"] == pytest.approx(-0.0005)
    assert c["jerk_ratio"] == pytest.approx(float(np.sum(np.diff(v1, 2) ** 2) / np.sum(np.diff(v0, 2) ** 2)))


def test_hellinger_of_hand_worked_distributions():
    assert hellinger({(0, 0): 1.0}, {(0, 0): 1.0}) == 0.0
    assert hellinger({(0, 0): 1.0}, {(1, 0): 1.0}) == 1.0
    assert hellinger({(0, 0): 0.5, (1, 0): 0.5}, {(0, 0): 1.0}) == pytest.approx(math.sqrt(1 - math.sqrt(0.5)))


def test_safd_bins_are_5_kmh_by_half_a_metre_per_second_squared():
    h = safd(np.array([0.0, 1.0, 2.0]), np.array([0.0, 0.3, -0.2]))  # 0, 3.6, 7.2 km/h → bins 0, 1, 1
    assert h == {(0, 0): pytest.approx(1 / 3), (1, 1): pytest.approx(1 / 3), (1, 0): pytest.approx(1 / 3)}


def _drive():
    return np.array([0, 0, 1, 2, 3, 4, 4, 4, 3, 2, 1, 0, 0], dtype=float)


def test_realism_of_the_fleets_own_drive_is_all_in_support_and_a_new_state_is_counted():
    tpm = build_tpm([_drive()], speed_bin_kmh=3.6, accel_bin_mps2=0.2)  # 1 m/s bins: states are exact
    ref = fleet_reference(tpm, "toy")
    r = realism(ref, _drive())
    assert r["unseen_state_share"] == 0.0 and r["unseen_transition_share"] == 0.0
    # the chain's occupancy counts samples with a successor, so the fleet's SAFD lacks the last (0, 0): by hand,
    # p = 3/13 and q = 2/12 on (0, 0), and the 10 other samples alike (c/13 against c/12)
    assert r["safd_hellinger"] == pytest.approx(math.sqrt(1 - (math.sqrt(6) + 10) / math.sqrt(156)))
    v = _drive()
    v[6] = 5.0  # 4 → 5 → 4: the states (speed pairs) (4, 5), (5, 4) never seen, of 12; the triples
    r2 = realism(ref, v)  # (4, 4, 5), (4, 5, 4), (5, 4, 3) never made, of 11
    assert r2["unseen_state_share"] == pytest.approx(2 / 12)
    assert r2["unseen_transition_share"] == pytest.approx(3 / 11)
    assert r2["peak_speed_kmh"] == pytest.approx(18.0) and r2["above_fleet_p99"]


def test_a_cycle_played_back_from_the_chain_is_all_in_support():

    rng = np.random.default_rng(3)
    drives = [np.clip(np.cumsum(rng.normal(0, 0.6, 300)), 0, 30) for _ in range(5)]
    tpm = build_tpm(drives)
    ref = fleet_reference(tpm)
    s = [tpm.idle_state]
    for _ in range(400):  # a walk on the chain's observed transitions
        nxt, p = tpm.successors(int(s[-1]))
        if nxt.size == 0:
            break
        s.append(int(rng.choice(nxt, p=p)))
    r = realism(ref, tpm.trace(np.asarray(s)))
    assert r["unseen_state_share"] == 0.0 and r["unseen_transition_share"] == 0.0


def test_weighted_percentile():
    x, w = np.array([3.0, 1.0, 2.0]), np.array([1.0, 98.0, 1.0])
    assert weighted_percentile(x, w, 0.5) == 1.0 and weighted_percentile(x, w, 0.99) == 2.0
    assert weighted_percentile(x, w, 0.995) == 3.0


def test_bounds_say_which_held_and_why():
    q = quality(VEH, HAND * 1.1, v_input=HAND)
    b = {x["bound"]: x for x in check_bounds(q, {"max_peak_speed_kmh": 11.0, "max_jerk_ratio": 1.0})}
    assert b["max_peak_speed_kmh"]["held"] is False and "11.88 > 11" in b["max_peak_speed_kmh"]["why"]
    assert b["max_jerk_ratio"]["held"] is False  # ×1.1 ⇒ ‖Δ²v‖² × 1.21
    fleet = check_bounds(q, {"max_peak_speed_kmh": "fleet-p99"})[0]
    assert fleet["held"] is False and "not measured" in fleet["why"]


def test_transform_and_write_removes_a_cycle_that_breaks_a_bound(tmp_path):
    from tasks.cycles import library_cycle
    from tasks.transform import targets_from_cycle
    from tasks.transform.step import transform_and_write

    nedc = library_cycle("nedc-1220")
    t = targets_from_cycle(library_cycle("ftp75"), VEH)
    with pytest.raises(QualityBoundError, match="peak speed"):
        transform_and_write(nedc, t, VEH, tmp_path / "eq.parquet", quality_bounds={"max_peak_speed_kmh": 50.0})
    assert not (tmp_path / "eq.parquet").exists()
    done = transform_and_write(nedc, t, VEH, tmp_path / "eq.parquet", quality_bounds={"max_peak_speed_kmh": 50.0},
                               keep_going=True)
    assert not done.ok and done.status == "QualityBoundError" and done.paths == []
    ok = transform_and_write(nedc, t, VEH, tmp_path / "eq2.parquet", quality_bounds={"max_peak_speed_kmh": 120.0})
    assert ok.ok and ok.quality["bounds"][0]["held"] and ok.to_dict()["quality"]["change"]["comparable"]


speeds = st.lists(st.one_of(st.just(0.0), st.floats(0.05, 40.0)), min_size=4, max_size=60).map(np.asarray)


@settings(max_examples=60, deadline=None)
@given(speeds)
def test_reversing_a_trace_keeps_its_jerk_and_swaps_acceleration_and_deceleration(v):
    if v.sum() <= 0:
        return
    d, r = drivability(v), drivability(v[::-1])
    assert r["jerk_sq_per_km"] == pytest.approx(d["jerk_sq_per_km"], rel=1e-9, abs=1e-9)
    # a_0 = 0 on both, and the reversed trace's steps are the original's negated
    assert r["accel_peak_mps2"] == pytest.approx(d["decel_peak_mps2"], abs=1e-9)
    assert r["decel_peak_mps2"] == pytest.approx(d["accel_peak_mps2"], abs=1e-9)
    assert r["distance_km"] == pytest.approx(d["distance_km"])


@settings(max_examples=60, deadline=None)
@given(speeds)
def test_a_trace_against_itself_has_no_change(v):
    c = change(VEH, v, v)
    assert c["dv_max_kmh"] == 0.0 and c["dx_tot_km"] == 0.0
    assert all(m["raised"] == 0 and m["lowered"] == 0 for m in c["per_mode"].values())


def test_fleet_drivability_is_the_distance_weighted_median():
    """Nine 0.1 km hops at 10 km/h and one 10 km drive at 60 km/h: the drives' plain median would be a hop's
    figure; the fleet's kilometres are 92 % the long drive's, so its figures are the long drive's."""
    hop = np.r_[0.0, np.full(36, 10 / 3.6), 0.0]  # 36 s at 10 km/h = 0.1 km
    long_ = np.r_[0.0, np.full(600, 60 / 3.6), 0.0]  # 600 s at 60 km/h = 10 km
    fl = fleet_drivability([hop] * 9 + [long_])
    assert fl["drives"] == 10 and fl["total_distance_km"] == pytest.approx(10.9, abs=0.01)
    assert fl["peak_speed_kmh"] == pytest.approx(60.0) and fl["distance_km"] == drivability(long_)["distance_km"]
    assert fl["mean_pos_speed_kmh"] == pytest.approx(60.0)
    assert fleet_drivability([np.zeros(10)]) is None
