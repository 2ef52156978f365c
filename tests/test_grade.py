"""Road grade in the measures, the modes and the transformation (issue 16; tasks/grade.py).

Pinned: θ ≡ 0 gives the flat numbers bit for bit; the TSDC trip's grade component and elevation
gain against a hand-worked computation (closed-form coasting on a slope, explicit loops); hilly
targets met with the modes kept, by time and by distance.
"""

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tasks.cycles import Cycle, library_cycle, read_cycle, write_cycle
from tasks.grade import distance_m, grade_at_distance, grade_statistics, sin_theta
from tasks.measures import measure
from tasks.transform import targets_from_cycle, transform
from tasks.vehicle import BRAKING, COASTING, MODE_TOL_MPS, PRESETS, TRACTION, modes, v_coast

PAPER_D = PRESETS["paper-d"]
TSDC = Path(__file__).resolve().parents[2] / "shared" / "data" / "real_world" / "fastsim_TSDC_tripno_42648_cycle.csv"


@pytest.fixture(scope="module")
def tsdc():
    if not TSDC.exists():
        pytest.skip(f"{TSDC} not present")
    return read_cycle(TSDC, speed_column="mps", time_column="time_s")


def _hilly(name: str, amplitude: float = 0.04, wavelength_m: float = 2000.0, by: str = "time") -> Cycle:
    c = library_cycle(name)
    x = np.cumsum(c.speed_mps) * c.dt_s
    return Cycle(f"{name}-hilly", c.speed_mps, c.dt_s, grade_frac=amplitude * np.sin(2 * np.pi * x / wavelength_m),
                 grade_by=by)


@pytest.mark.parametrize("name", ["nedc-1220", "ftp75", "wltc-3b"])
def test_zero_grade_gives_the_flat_numbers_bit_for_bit(name):
    c = library_cycle(name)
    flat = measure(PAPER_D, c.speed_mps, c.dt_s)
    zero = measure(PAPER_D, c.speed_mps, c.dt_s, grade=np.zeros(len(c)))
    assert all(zero[k] == flat[k] for k in flat)
    assert zero["delta"] == 0.0 and zero["mtf_grade_n"] == 0.0 and zero["elevation_gain_m"] == 0.0
    assert np.array_equal(modes(PAPER_D, c.speed_mps, grade=np.zeros(len(c))), modes(PAPER_D, c.speed_mps))


@settings(max_examples=30, deadline=None)
@given(v=st.lists(st.floats(0.0, 40.0), min_size=3, max_size=60))
def test_zero_grade_coasting_is_the_flat_closed_form_bit_for_bit(v):
    v = np.asarray(v)
    assert np.array_equal(v_coast(PAPER_D, v, 1.0, grade=np.zeros(v.size)), v_coast(PAPER_D, v, 1.0))


def _coast_exact(veh, v0: float, sin_th: float, dt: float) -> float:
    """Closed-form coasting on a constant slope: m dv/dt = −k v² − m g (c_r + sin θ)."""
    a = veh.k_air / veh.mass_kg
    b = veh.g_mps2 * (veh.cr + sin_th)
    if b > 0:
        r = math.sqrt(b / a)
        arg = math.atan(v0 / r) - math.sqrt(a * b) * dt
        return r * math.tan(arg) if arg > 0 else 0.0
    if b == 0:
        return v0 / (1 + a * v0 * dt)
    c = -b
    vt = math.sqrt(c / a)
    if v0 < vt:
        return vt * math.tanh(math.atanh(v0 / vt) + math.sqrt(a * c) * dt)
    if v0 == vt:
        return v0
    return vt / math.tanh(math.atanh(vt / v0) + math.sqrt(a * c) * dt)


@settings(max_examples=60, deadline=None)
@given(v0=st.floats(0.0, 45.0), p=st.floats(-0.3, 0.3))
def test_coasting_on_a_slope_matches_the_closed_form(v0, p):
    got = float(v_coast(PAPER_D, v0, 1.0, grade=p))
    assert got == pytest.approx(_coast_exact(PAPER_D, v0, float(sin_theta(p)), 1.0), abs=1e-9)


def test_holding_speed_down_a_hill_is_not_traction():
    """20 m/s held on −5 %: gravity (−0.49 m/s² of m g sin θ) beats the road load, so it is braking."""
    v = np.full(10, 20.0)
    assert (modes(PAPER_D, v)[1:] == TRACTION).all()
    down = modes(PAPER_D, v, grade=np.full(10, -0.05))
    assert (down[1:] == BRAKING).all()
    # and a trace that coasts on that hill (rolling down faster) is coasting there
    w = [20.0]
    for _ in range(9):
        w.append(float(v_coast(PAPER_D, w[-1], 1.0, grade=-0.05)))
    assert w[-1] > 20.0 and (modes(PAPER_D, np.array(w), grade=np.full(10, -0.05))[1:] == COASTING).all()


def test_tsdc_grade_component_and_elevation_gain_against_a_hand_worked_computation(tsdc):
    v, p, dt, veh = tsdc.speed_mps, tsdc.grade_frac, tsdc.dt_s, PAPER_D
    # by hand: the mode of each sample from the closed-form coasting speed on its slope
    trac = np.zeros(v.size, dtype=bool)
    for k in range(v.size):
        prev = v[k - 1] if k else v[0]
        vc = _coast_exact(veh, prev, p[k] / math.sqrt(1 + p[k] ** 2), dt)
        trac[k] = v[k] >= 1e-2 and v[k] > vc + MODE_TOL_MPS
    x_tot = sum(v) * dt
    delta = sum(veh.g_mps2 * p[k] / math.sqrt(1 + p[k] ** 2) * v[k] * dt for k in range(v.size) if trac[k]) / x_tot
    gain = sum(max(v[k] * dt * p[k] / math.sqrt(1 + p[k] ** 2), 0.0) for k in range(v.size))
    m = measure(veh, v, dt, grade=p)
    assert np.array_equal(modes(veh, v, dt, grade=p) == TRACTION, trac)
    assert m["delta"] == pytest.approx(delta, rel=1e-12)
    assert m["mtf_grade_n"] == pytest.approx(veh.mass_kg * delta, rel=1e-12)
    assert m["elevation_gain_m"] == pytest.approx(gain, rel=1e-12)
    assert m["elevation_gain_m_per_100km"] == pytest.approx(gain / x_tot * 1e5, rel=1e-12)
    # the pinned numbers: 3.415 km, 49.3 m climbed (1444 m/100 km, above RDE's 1200), F̄_grade 126 N
    assert x_tot == pytest.approx(3415, abs=1)
    assert (m["elevation_gain_m"], m["mtf_grade_n"]) == (pytest.approx(49.30, abs=0.01), pytest.approx(125.99, abs=0.01))
    assert m["max_grade"] == pytest.approx(float(p.max()))
    # with the grade, the total MTF is the four components
    assert m["mtf_total_n"] == pytest.approx(m["mtf_air_n"] + m["mtf_roll_n"] + m["mtf_m_n"] + m["mtf_grade_n"])


def test_elevation_statistics_of_a_hand_case():
    """100 s at 10 m/s: 500 m up at 10 %, 500 m down at −5 %."""
    v = np.full(100, 10.0)
    p = np.r_[np.full(50, 0.10), np.full(50, -0.05)]
    s = grade_statistics(v, 1.0, p)
    up, down = 500 * 0.10 / math.sqrt(1.01), 500 * 0.05 / math.sqrt(1.0025)
    assert s["elevation_gain_m"] == pytest.approx(up) and s["elevation_loss_m"] == pytest.approx(down)
    assert s["elevation_gain_m_per_100km"] == pytest.approx(up / 1000 * 1e5)
    assert s["mean_grade"] == pytest.approx(0.025) and s["max_grade"] == 0.10 and s["min_grade"] == -0.05


def _check_delivered(r, target, src, by):
    assert r.status == "solved" and r.modes_kept and r.a_max_ok
    assert max(abs(d) for d in r.rel_dev.values()) <= 1e-9
    out = r.cycle
    assert out.grade_by == by and out.grade_frac is not None
    # re-measured from the delivered cycle itself (its own grade column)
    m = measure(PAPER_D, out.speed_mps, out.dt_s, grade=out.grade_frac)
    for k in target:
        assert m[k] == pytest.approx(target[k], rel=1e-8)
    return out


def test_a_hilly_cycle_is_transformed_to_a_hilly_targets_alpha_beta_gamma_delta_with_modes_kept():
    """FTP-75 on its ±3 % road (by time) → the (α, β, γ, δ) of NEDC on a ±4 % road: paper D's P2 with a grade."""
    target = targets_from_cycle(_hilly("nedc-1220"), PAPER_D, keys=("alpha", "beta", "gamma", "delta"))
    src = _hilly("ftp75", amplitude=0.03, wavelength_m=3000.0)
    out = _check_delivered(transform(src, target, PAPER_D), target, src, "time")
    assert np.array_equal(out.grade_frac, src.grade_frac)


def test_on_a_road_by_distance_the_trace_moves_along_the_road_and_meets_its_targets():
    """NEDC on a ±4 % road by distance, α +3 %, γ −2 %, δ +10 %: the delivered grade is the road's at
    the new trace's travelled distance, not the samples' old grade."""
    src = _hilly("nedc-1220", by="distance")
    t = targets_from_cycle(src, PAPER_D, keys=("alpha", "beta", "gamma", "delta"))
    target = {**t, "alpha": t["alpha"] * 1.03, "gamma": t["gamma"] * 0.98, "delta": t["delta"] * 1.10}
    out = _check_delivered(transform(src, target, PAPER_D), target, src, "distance")
    assert np.allclose(out.grade_frac, grade_at_distance(*src.road_profile(), distance_m(out.speed_mps, 1.0)),
                       rtol=0, atol=1e-12)
    assert np.max(np.abs(out.grade_frac - src.grade_frac)) > 1e-3


def test_a_delta_target_on_a_flat_cycle_says_so():
    from equicycle.errors import InputError

    with pytest.raises(InputError, match="needs a grade"):
        transform(library_cycle("nedc-1220"), {"alpha": 317.0, "delta": 0.05}, PAPER_D)


def test_an_unreachable_delta_names_the_target():
    from equicycle.errors import InfeasibleTargetError

    c = _hilly("nedc-1220")
    t = targets_from_cycle(c, PAPER_D, keys=("alpha", "delta"))
    with pytest.raises(InfeasibleTargetError) as ei:
        transform(c, {**t, "delta": 5.0}, PAPER_D)
    assert ei.value.context["target"] == "delta"


def test_a_graded_cycle_file_round_trips(tmp_path):
    for by in ("time", "distance"):
        c = _hilly("nedc-1220", by=by)
        back = read_cycle(write_cycle(c, tmp_path / f"{by}.parquet"))
        assert back.grade_by == by and np.array_equal(back.grade_frac, c.grade_frac)
    flat = read_cycle(write_cycle(library_cycle("nedc-1220"), tmp_path / "flat.parquet"))
    assert flat.grade_frac is None


def test_the_cli_measures_and_transforms_a_graded_cycle_file(tmp_path, capsys):
    import json

    from equicycle.cli.app import main

    src = write_cycle(_hilly("nedc-1220", by="distance"), tmp_path / "hilly.parquet")
    assert main(["measures", str(src), "--json"]) == 0
    m = json.loads(capsys.readouterr().out)
    assert m["grade"] == "by distance" and m["delta"] > 0 and m["elevation_gain_m"] > 0
    assert main(["measures", "nedc-1220", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["grade"] == "flat"
    out = tmp_path / "t.parquet"
    assert main(["transform", str(src), "--delta", f"{m['delta'] * 1.05!r}", "--out", str(out), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["status"] == "solved" and abs(doc["rel_dev"]["delta"]) <= 1e-9
    back = read_cycle(out)
    mm = measure(PAPER_D, back.speed_mps, back.dt_s, grade=back.grade_frac)
    assert back.grade_by == "distance" and mm["delta"] == pytest.approx(m["delta"] * 1.05, rel=1e-8)
    assert mm["alpha"] == pytest.approx(m["alpha"], rel=1e-8)


def test_a_distance_column_that_is_not_the_speeds_distance_is_refused(tmp_path):
    from equicycle.errors import CycleError

    c = _hilly("nedc-1220", by="distance")
    x = np.cumsum(c.speed_mps)
    f = tmp_path / "odo.csv"
    rows = ["t_s,speed_mps,grade_frac,distance_m"] + [f"{k},{float(v)!r},{float(g)!r},{float(d) * 1.05!r}" for k, (v, g, d)
                                                       in enumerate(zip(c.speed_mps, c.grade_frac, x))]
    f.write_text("\n".join(rows) + "\n")
    with pytest.raises(CycleError, match="not the distance the speeds travel"):
        read_cycle(f)


def test_a_road_by_distance_refuses_inserts_and_a_trace_past_its_end_says_so():
    from equicycle.errors import InputError
    from tasks.transform import max_accel_segment

    c = _hilly("nedc-1220", by="distance")
    t = targets_from_cycle(c, PAPER_D)
    with pytest.raises(InputError, match="inserted segments on a grade by distance"):
        transform(c, t, PAPER_D, inserts=[(max_accel_segment(70 / 3.6, 120 / 3.6), 1072.0)])
    r = transform(c, {**t, "alpha": t["alpha"] * 1.08}, PAPER_D)  # faster: the trace drives past the road's end
    assert r.status == "solved" and r.cycle.distance_m > c.distance_m + 10
    assert any("past the end of its road" in w for w in r.extra["warnings"])


def test_targets_from_a_graded_cycle_are_measured_on_its_slope():
    from tasks.markov.select import targets_from

    c = _hilly("nedc-1220")
    m = measure(PAPER_D, c.speed_mps, grade=c.grade_frac)
    assert targets_from(c, PAPER_D).as_tuple() == (m["alpha"], m["beta"], m["gamma"])
