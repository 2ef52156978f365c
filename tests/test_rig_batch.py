"""The studies' compiled rig loop (tasks/rig/kernel.py via tasks/rig/batch.py) against the scalar loop.

Bit for bit, not within a tolerance: the kernel performs the scalar loop's IEEE 754 double operations in the
same order (numba without fastmath), so every trace column, the stop reason, the link's and the dyno's records
and the packet table must be *equal*. The runs cover what the loop branches on: the PI and the Smith driver,
no link and an impaired one (delay, jitter, Bernoulli and burst loss, reordering, duplicates, late commands
dropped, paper B's 0.22 ms), a constant grade with head wind, a vehicle with a dyno road-load polynomial, the
dyno envelope clipping (and only observed), and every stop: the rig's and the client's link silence (outages),
the driver's abort (weak brakes), the cycle's end.
"""

from __future__ import annotations

import numpy as np
import pytest

from tasks.cycles import cycle_from_arrays, library_cycle
from tasks.rig.base import drive
from tasks.rig.batch import drive_many, drive_one
from tasks.rig.impair import DirectionImpairment, LinkImpairment, symmetric
from tasks.rig.params import RigParams
from tasks.rig.simulated import SimulatedRig
from tasks.vehicle import load_vehicle

VEH = load_vehicle("paper-d")
BASE = RigParams()


def _nedc(seconds: int, start: int = 0):
    c = library_cycle("nedc-1220")
    return cycle_from_arrays(f"nedc-{start}-{seconds}", c.t_s[start:start + seconds + 1] - c.t_s[start],
                             c.speed_mps[start:start + seconds + 1])


def _imp(**kw) -> dict:
    return {"impairment": LinkImpairment(**kw).model_dump(mode="json")}


#: a small dyno (500 / 700 N m, power to match at 1000 rpm): the envelope clips NEDC's accelerations
LOW_DYNO = {"continuous_torque_nm": 500.0, "momentary_torque_nm": 700.0, "continuous_power_kw": 52.36,
            "momentary_power_kw": 73.3}
CASES = {
    "pi": BASE,
    "smith": BASE.with_(driver={"delay_compensation": "smith"}),
    "50ms-5%-pi": BASE.with_(link={"impairment": symmetric(0.05, 0.05, seed=1).model_dump()}),
    "50ms-5%-smith": BASE.with_(link={"impairment": symmetric(0.05, 0.05, seed=1).model_dump()},
                                driver={"delay_compensation": "smith"}),
    "paper-b": BASE.with_(link={"impairment": symmetric(0.00022).model_dump()}),
    "everything": BASE.with_(link=_imp(seed=4, up=DirectionImpairment(delay_s=0.012, jitter_s=0.004, loss=0.02,
                                                                      reorder=0.05, duplicate=0.05),
                                       down=DirectionImpairment(delay_s=0.031, jitter_s=0.006, jitter_dist="uniform",
                                                                burst={"p": 0.01, "r": 0.3}, duplicate=0.02),
                                       late_command="drop", max_command_age_s=0.04),
                             driver={"delay_compensation": "smith"}),
    "grade-headwind": BASE.with_(road={"grade": 0.02, "headwind_mps": 3.0}),
    "dyno-clips": BASE.with_(dyno={**LOW_DYNO, "momentary_max_s": 1.0}),
    "dyno-observed": BASE.with_(dyno={**LOW_DYNO, "enabled": False}),
    "rig-silent": BASE.with_(link=_imp(up=DirectionImpairment(delay_s=0.01, outage_at_s=30.0, outage_s=1.0))),
    "client-silent": BASE.with_(link=_imp(down=DirectionImpairment(delay_s=0.02, outage_at_s=40.0, outage_s=1.0))),
    "weak-brakes": BASE.with_(brakes={"max_decel_mps2": 0.05}, driver={"abort_error_kmh": 3.0, "abort_after_s": 0.5}),
}


def _same(a, b) -> None:
    assert a.completed == b.completed and a.reason == b.reason
    assert np.array_equal(a.t_s, b.t_s) and set(a.trace) == set(b.trace)
    for k in a.trace:
        assert a.trace[k].dtype == b.trace[k].dtype and np.array_equal(a.trace[k], b.trace[k]), k
    assert a.link == b.link and a.dyno == b.dyno and a.road == b.road and a.params == b.params
    assert (a.packets is None) == (b.packets is None)
    if a.packets is not None:
        pa, pb = a.packets(), b.packets()
        assert all(np.array_equal(pa[k], pb[k], equal_nan=pa[k].dtype.kind == "f") for k in pa)


@pytest.mark.parametrize("case", list(CASES))
def test_the_compiled_loop_gives_the_scalar_loops_run_bit_for_bit(case):
    cyc = _nedc(200, 0)
    a = drive(SimulatedRig(), cyc, VEH, CASES[case])
    b = drive_one(cyc, VEH, CASES[case])
    _same(a, b)
    # the cases do reach what they are for
    if case in ("rig-silent", "client-silent"):
        assert not a.completed and ("rig received no command" if case == "rig-silent" else "client received") in a.reason
    elif case == "weak-brakes":
        assert not a.completed and "cannot follow" in a.reason
    elif case == "dyno-clips":
        assert not a.completed and "momentary envelope" in a.reason and (a.trace["dyno_zone"] == 2).any()
    else:
        assert a.completed, a.reason


def test_a_vehicle_with_a_road_load_polynomial_and_a_road_profile():
    from tasks.vehicle import vehicle_from_dict

    poly = vehicle_from_dict({"base": "paper-d", "road_load_n": [110.0, 0.8, 0.38]}, name="poly")
    cyc = _nedc(150, 0)
    run = drive_one(cyc, poly, CASES["smith"])
    _same(drive(SimulatedRig(), cyc, poly, CASES["smith"]), run)
    # the polynomial is the road load the runs drive against: the axle torque is not paper-d's own
    assert run.completed and not np.array_equal(run.trace["axle_torque_nm"],
                                                drive_one(cyc, VEH, CASES["smith"]).trace["axle_torque_nm"])
    hill = cycle_from_arrays("hill", cyc.t_s, cyc.speed_mps, grade_frac=0.03 * np.sin(cyc.t_s / 20.0))
    uphill = drive_one(hill, VEH)
    _same(drive(SimulatedRig(), hill, VEH), uphill)  # (a road profile runs the scalar loop)
    assert uphill.completed and not np.array_equal(uphill.trace["wheel_torque_nm"], drive_one(cyc, VEH).trace["wheel_torque_nm"])


def test_a_run_does_not_depend_on_the_runs_beside_it():
    cycs = [_nedc(60, 0), _nedc(90, 50), _nedc(60, 0)]
    ps = [CASES["50ms-5%-smith"], CASES["pi"], CASES["everything"]]
    fwd = drive_many(cycs, VEH, ps)
    got: dict[int, object] = {}
    assert drive_many(cycs[::-1], VEH, ps[::-1], on_run=lambda i, r: got.__setitem__(i, r)) == []
    for i, run in enumerate(fwd):
        _same(run, got[2 - i])
