"""Properties: random targets near a cycle's own measures are met; random infeasible ones raise the typed error."""

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from equicycle.errors import InfeasibleTargetError, SolverError
from tasks.cycles import library_cycle
from tasks.measures import measure
from tasks.transform import targets_from_cycle, transform
from tasks.transform.feasibility import target_bounds
from tasks.transform.problem import build_problem
from tasks.vehicle import PRESETS, modes

PAPER_D = PRESETS["paper-d"]
NEDC = library_cycle("nedc-1220")
OWN = targets_from_cycle(NEDC, PAPER_D)
BOUNDS = target_bounds(build_problem(NEDC, OWN, PAPER_D))
REL = st.floats(-0.02, 0.02, allow_nan=False)


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(da=REL, db=REL, dg=REL)
def test_targets_within_two_percent_are_met_keeping_every_mode(da, db, dg):
    t = {"alpha": OWN["alpha"] * (1 + da), "beta": OWN["beta"] * (1 + db), "gamma": OWN["gamma"] * (1 + dg)}
    res = transform(NEDC, t, PAPER_D)
    m = measure(PAPER_D, res.cycle.speed_mps)
    for k, want in t.items():
        assert abs(m[k] / want - 1) <= 1e-6
    assert np.array_equal(modes(PAPER_D, res.cycle.speed_mps), modes(PAPER_D, NEDC.speed_mps))
    assert res.a_max_ok


INFEASIBLE = st.one_of(
    st.tuples(st.just("beta"), st.floats(BOUNDS.beta[1] * 1.000001, 3.0)),
    st.tuples(st.just("beta"), st.floats(-1.0, BOUNDS.beta[0] * 0.999)),
    st.tuples(st.just("alpha"), st.floats(BOUNDS.alpha[1] * 1.001, 1e5)),
    st.tuples(st.just("alpha"), st.floats(-1e3, 0.0)),
    st.tuples(st.just("gamma"), st.floats(BOUNDS.gamma[1] * 1.001, 1e4)),
    st.tuples(st.just("e_recup_j"), st.floats(-1e7, 0.0)),
)


@settings(max_examples=15, deadline=None)
@given(bad=INFEASIBLE)
def test_infeasible_targets_raise_naming_the_target(bad):
    key, value = bad
    with pytest.raises(InfeasibleTargetError) as ei:
        transform(NEDC, {**OWN, key: value}, PAPER_D)
    assert ei.value.context["target"] == key
    assert "infeasible target" in str(ei.value)


@pytest.mark.slow
@settings(max_examples=2, deadline=None)
@given(beta=st.floats(0.999, 0.9999))
@example(beta=0.9998643376163949)
def test_beta_near_one_passes_the_bounds_but_ipopt_proves_it_infeasible(beta):
    """IPOPT proves most of these infeasible; at a few β (e.g. 0.99986433761…, 0.99989) it runs to
    its iteration limit instead. Either way the result is a typed error and no cycle."""
    assert beta < BOUNDS.beta[1]  # not caught a priori
    with pytest.raises((InfeasibleTargetError, SolverError), match="IPOPT|did not converge") as ei:
        transform(NEDC, {**OWN, "beta": beta}, PAPER_D)
    if isinstance(ei.value, InfeasibleTargetError):
        assert ei.value.context["solver_status"] == "Infeasible_Problem_Detected"
    else:
        assert ei.value.context["solver_status"] == "Maximum_Iterations_Exceeded"
