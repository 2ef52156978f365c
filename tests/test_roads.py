"""Generated roads (tasks/markov/road.py): the grade chain by distance, its elevation-gain
distribution against the category's (a KS test that can fail), candidates on roads."""

import numpy as np
import pytest
from scipy.stats import ks_2samp

from tasks.cycles import library_cycle
from tasks.grade import distance_m, grade_at_distance
from tasks.markov.road import (
    GradeChain,
    RoadWindows,
    attach_road,
    build_grade_chain,
    generate_road,
    road_stretches,
    stretch_gain_per_100km,
)

STRETCH_M = 5000.0


def _rolling_roads(n: int, scale: float = 1.0, seed: int = 0):
    """Rolling roads: two sinusoids by distance, amplitude 0.5–5 %, wavelength 0.8–4 km."""
    rng = np.random.default_rng(seed)
    roads = []
    for _ in range(n):
        length = rng.uniform(8000, 20000)
        x = np.arange(0, length, 10.0)
        a, lam, ph = rng.uniform(0.005, 0.05), rng.uniform(800, 4000), rng.uniform(0, 2 * np.pi)
        g = a * np.sin(2 * np.pi * x / lam + ph) + 0.3 * a * np.sin(2 * np.pi * x / (lam / 3.1) + 2 * ph)
        roads.append((x, np.clip(scale * g, -0.3, 0.3)))
    return roads


def _generated_gains(chain: GradeChain, n: int = 80) -> list[float]:
    x = np.arange(0, STRETCH_M, 1.0)
    return [stretch_gain_per_100km(grade_at_distance(*generate_road(chain, STRETCH_M, np.random.default_rng(100 + i)),
                                                     x)) for i in range(n)]


def test_generated_roads_have_the_categorys_elevation_gain_distribution_and_a_hillier_one_is_told_apart():
    category = _rolling_roads(40)
    ref = [stretch_gain_per_100km(s) for s in road_stretches(category, STRETCH_M)]
    assert len(ref) >= 60
    same = ks_2samp(ref, _generated_gains(build_grade_chain(category)))
    hillier = ks_2samp(ref, _generated_gains(build_grade_chain(_rolling_roads(40, scale=2.0, seed=1))))
    assert same.pvalue > 0.05, same
    assert hillier.pvalue < 1e-3, hillier


def test_a_chain_round_trips_and_generates_the_same_road_for_the_same_stream(tmp_path):
    chain = build_grade_chain(_rolling_roads(5))
    back = GradeChain.load(chain.save(tmp_path / "g.json"))
    a = generate_road(chain, 3000.0, np.random.default_rng(7))
    b = generate_road(back, 3000.0, np.random.default_rng(7))
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    assert a[0][-1] >= 3000.0 and np.all(np.abs(a[1]) <= 0.3)


def test_a_cycle_on_a_road_meets_the_roads_grade_where_it_has_driven():
    nedc = library_cycle("nedc-1220")
    road = (np.arange(0, 12000, 50.0), 0.03 * np.sin(np.arange(0, 12000, 50.0) / 700.0))
    c = attach_road(nedc, road)
    assert c.grade_by == "distance"
    assert np.allclose(c.grade_frac, grade_at_distance(*road, distance_m(nedc.speed_mps, 1.0)))
    # standing still, the car stays where it is: the grade does not change during a stop
    idle = np.flatnonzero(nedc.speed_mps == 0)
    run = idle[np.r_[True, np.diff(idle) == 1]][:5]
    assert np.all(np.diff(c.grade_frac[run]) == 0)


def test_no_road_in_the_data_says_so():
    from equicycle.errors import InputError

    with pytest.raises(InputError, match="every drive is flat"):
        build_grade_chain([(np.arange(10.0), np.full(10, np.nan))])


def test_road_windows():
    w = RoadWindows(delta=(0.01, None), elevation_gain_m_per_100km=(None, 1200.0))
    assert w.admits({"delta": 0.02, "elevation_gain_m_per_100km": 900.0})
    assert not w.admits({"delta": 0.005, "elevation_gain_m_per_100km": 900.0})
    assert not w.admits({"delta": 0.02, "elevation_gain_m_per_100km": 1300.0})
