"""The three-step method of paper C §5.4 (tasks/transform/three_step.py): its levers hold every mode,
each step moves its own target, and it meets the targets or says it did not."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tasks.cycles import library_cycle
from tasks.transform import targets_from_cycle, transform
from tasks.transform.problem import build_problem
from tasks.transform.three_step import _devs, _shape, rebuild
from tasks.vehicle import PRESETS, Vehicle, a_max_mps2, modes

PAPER_D = PRESETS["paper-d"]
DYNO = Vehicle("dyno", 1500, 0.3, 2.0, 0.01, road_load_n=(120.0, 2.0, 0.4))
CYCLES = {name: library_cycle(name) for name in ("nedc-1220", "ftp75", "wltc-3b")}


def _problem(name, veh=PAPER_D):
    c = CYCLES[name]
    return build_problem(c, targets_from_cycle(c, veh), veh)


PROBLEMS = {(n, v.name): _problem(n, v) for n in CYCLES for v in (PAPER_D, DYNO)}
SHAPES = {k: _shape(p) for k, p in PROBLEMS.items()}


@pytest.mark.parametrize("key", sorted(PROBLEMS))
def test_no_lever_moved_is_the_original_trace(key):
    """Up to the mode margin: samples the original had closer than it to a mode boundary are moved out."""
    p = PROBLEMS[key]
    np.testing.assert_allclose(rebuild(p, SHAPES[key], np.zeros(3)), p.v_start, rtol=0, atol=p.options.margin_mps)


lever = st.floats(-0.5, 0.5, allow_nan=False)


@settings(max_examples=40, deadline=None)
@given(key=st.sampled_from(sorted(PROBLEMS)), x=st.tuples(lever, lever, lever))
def test_every_lever_setting_holds_the_modes_a_max_and_the_fixed_samples(key, x):
    p = PROBLEMS[key]
    v = rebuild(p, SHAPES[key], np.asarray(x))
    bad = np.flatnonzero(modes(p.veh, v, p.dt) != p.want)
    assert bad.size == 0, (bad[:5], p.want[bad[:5]])
    assert np.all(v[1:] - v[:-1] <= a_max_mps2(v[:-1]) * p.dt + 1e-9)
    assert np.array_equal(v[~p.free], p.v_start[~p.free])


@pytest.mark.parametrize("key", [("nedc-1220", "paper-d"), ("ftp75", "paper-d"), ("wltc-3b", "dyno")])
def test_each_step_moves_its_own_target_the_documented_way(key):
    p, sh = PROBLEMS[key], SHAPES[key]

    def dev(lever, value, target):
        x = np.zeros(3)
        x[lever] = value
        return _devs(p, rebuild(p, sh, x))[target]

    # step 1: braking runs that brake earlier (shape > 1) cover less distance: β up
    assert dev(2, -0.3, "beta") < 0 < dev(2, 0.3, "beta")
    # step 2: lower run ends: less kinetic energy gained per metre: γ down
    assert dev(1, -0.3, "gamma") < 0 < dev(1, 0.3, "gamma")
    # step 3: higher cruising speeds: α up
    assert dev(0, -0.3, "alpha") < 0 < dev(0, 0.3, "alpha")


def test_meets_targets_near_the_cycle_to_1e_9_with_the_modes_kept():
    nedc = CYCLES["nedc-1220"]
    t = targets_from_cycle(nedc, PAPER_D)
    t = {"alpha": t["alpha"] * 1.03, "beta": t["beta"] * 1.01, "gamma": t["gamma"] * 0.92}
    r = transform(nedc, t, PAPER_D, method="three-step-shape")
    assert r.status == "solved" and r.solver_status == "converged"
    assert max(abs(d) for d in r.rel_dev.values()) <= 1e-9 and r.modes_kept and r.a_max_ok


def test_far_from_the_target_it_stops_and_says_so():
    """FTP-75 → NEDC (γ 36 % too high) is out of the levers' reach: the result is inaccurate, not solved."""
    t = targets_from_cycle(CYCLES["nedc-1220"], PAPER_D)
    r = transform(CYCLES["ftp75"], t, PAPER_D, method="three-step-shape")
    assert r.status == "inaccurate" and r.solver_status == "stalled"
    assert max(abs(d) for d in r.rel_dev.values()) > 1e-2 and r.modes_kept


def test_paper_three_step_moves_only_traction_samples():
    """Paper C §5.4 as written (method="three-step"): braking, coasting and idle samples keep their speed
    exactly; every moved sample was traction; the re-measured deviations are the solver's own."""
    from tasks.transform.three_step_paper import change_report

    nedc = CYCLES["nedc-1220"]
    t = targets_from_cycle(nedc, PAPER_D)
    t = {"alpha": t["alpha"] * 1.01, "beta": t["beta"] * 1.002, "gamma": t["gamma"] * 0.99}
    r = transform(nedc, t, PAPER_D, method="three-step")
    rep = change_report(PAPER_D, nedc.speed_mps, r.cycle.speed_mps)
    assert rep["moved"]["braking"] == 0 and rep["moved"]["idle"] == 0 and rep["moved"]["coasting"] == 0
    assert rep["moved"]["traction"] > 0
    assert r.extra["epsilon"] > 0
    if r.solver_status == "converged":
        assert max(abs(d) for d in r.rel_dev.values()) <= r.extra["epsilon"] * 1.0001
    else:  # a stall names its step and samples
        assert r.extra["stalls"] and all("clipped_samples" in s for s in r.extra["stalls"].values())


def test_paper_c_three_step_converges_on_the_mixed_candidate_moving_only_traction_speeds():
    """Issue 33: the steps taken one after the other stall at (0, 0.045, 1.8) % on Mixed; solved together they
    meet the paper's residuals (paper C §6, Mixed: "0.06%, 0.003%, and 0.001%") with no braking sample moved."""
    from pathlib import Path

    from tasks.cycles import library_cycle, read_cycle
    from tasks.quality import change
    from tasks.transform import targets_from_cycle, transform
    from tasks.vehicle import load_vehicle

    veh = load_vehicle("paper-d")
    cdc = read_cycle(Path(__file__).parent / "data" / "cdc-mixed-sample-fleet.parquet")
    r = transform(cdc, targets_from_cycle(library_cycle("nedc-1220"), veh), veh, method="three-step")
    assert r.status == "solved" and r.extra["joint"] is not None
    dev = [abs(r.rel_dev[k]) * 100 for k in ("alpha", "beta", "gamma")]
    assert dev[0] <= 0.06 and dev[1] <= 0.003 and dev[2] <= 0.001
    c = change(veh, cdc.speed_mps, r.cycle.speed_mps)
    assert c["per_mode"]["braking"]["raised"] + c["per_mode"]["braking"]["lowered"] == 0
    assert c["per_mode"]["coasting"]["raised"] + c["per_mode"]["coasting"]["lowered"] == 0


def test_paper_c_three_step_on_urban_stops_at_its_gamma_floor_and_says_so():
    from pathlib import Path

    from tasks.cycles import library_cycle, read_cycle
    from tasks.transform import targets_from_cycle, transform
    from tasks.vehicle import load_vehicle

    veh = load_vehicle("paper-d")
    cdc = read_cycle(Path(__file__).parent / "data" / "cdc-urban-sample-fleet.parquet")
    r = transform(cdc, targets_from_cycle(library_cycle("nedc-1220"), veh), veh, method="three-step")
    assert r.status == "inaccurate"
    st = next(s for s in r.extra["stalls"].values() if s["target"] == "gamma")
    assert st["gamma_floor_deviation"] > 0.05  # the lowest γ the traction points can give is above γ′
