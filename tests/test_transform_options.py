"""Transformation options and corner cases: coasting samples, deceleration limit, the Prefect wrapper."""

import json

import numpy as np
import pytest

from tasks.cycles import Cycle, library_cycle, read_cycle
from tasks.measures import measure
from tasks.transform import TransformOptions, targets_from_cycle, transform
from tasks.transform.prefect_tasks import transform_cycle_task
from tasks.vehicle import COASTING, KMH, PRESETS, modes, v_coast

PAPER_D = PRESETS["paper-d"]


def coasting_cycle() -> Cycle:
    """Accelerate, coast exactly (v_k = v_coast(v_{k−1})) for 15 s, brake, stop; twice."""
    one = [0.0] * 5 + list(np.linspace(0.5, 20.0, 12))
    for _ in range(15):
        one.append(float(v_coast(PAPER_D, one[-1])))
    one += list(np.linspace(one[-1] * 0.8, 0.5, 10)) + [0.0] * 5
    return Cycle("coast", np.array(one * 2))


def test_exact_coasting_samples_stay_coasting():
    c = coasting_cycle()
    m0 = modes(PAPER_D, c.speed_mps)
    assert (m0 == COASTING).sum() == 30
    own = targets_from_cycle(c, PAPER_D)
    t = {"alpha": own["alpha"] * 1.01, "beta": own["beta"] * 1.0, "gamma": own["gamma"] * 0.99}
    res = transform(c, t, PAPER_D)
    assert res.status == "solved"
    assert np.array_equal(modes(PAPER_D, res.cycle.speed_mps), m0)
    assert not np.allclose(res.cycle.speed_mps, c.speed_mps)


def test_deceleration_limit_is_respected():
    nedc = library_cycle("nedc-1220")
    t = targets_from_cycle(library_cycle("ftp75"), PAPER_D)
    res = transform(nedc, t, PAPER_D, options=TransformOptions(decel_max_mps2=1.0))
    v = res.cycle.speed_mps
    assert res.status == "solved" and np.all(v[:-1] - v[1:] <= 1.0 + 1e-7)
    free = v >= 0.0101
    assert res.modes_kept and np.all(v[free] <= 180 * KMH)


def test_speed_bound_is_respected():
    nedc = library_cycle("nedc-1220")
    t = targets_from_cycle(nedc, PAPER_D)
    res = transform(nedc, {**t, "alpha": t["alpha"] * 1.05}, PAPER_D, options={"v_max_mps": 121 * KMH})
    assert res.status == "solved" and res.cycle.speed_mps.max() <= 121 * KMH * (1 + 1e-9)


def test_options_as_mapping_and_bad_option():
    nedc = library_cycle("nedc-1220")
    from equicycle.errors import InputError

    with pytest.raises(InputError, match="bad transformation options"):
        transform(nedc, {"alpha": 300.0}, options={"tolerance": 1})
    with pytest.raises(InputError, match="unknown cost"):
        transform(nedc, {"alpha": 300.0}, options={"cost": "energy"})


def test_prefect_task_writes_the_cycle_and_returns_a_small_dict(tmp_path):
    out = tmp_path / "eq.parquet"
    t = targets_from_cycle(library_cycle("ftp75"), PAPER_D)
    res = transform_cycle_task.fn("nedc-1220", t, str(out))
    d = res.to_dict()
    assert res.ok and d["status"] == "solved" and d["out"] == str(out) and d["paths"] == [str(out)]
    assert all(not isinstance(v, np.ndarray) for v in d.values())
    json.dumps(d)
    m = measure(PAPER_D, read_cycle(out).speed_mps)
    assert m["alpha"] == pytest.approx(t["alpha"], rel=1e-6)
