"""Paper D §6 problem instances P1–P3 (preset paper-d, NEDC-1220), checked by re-measuring the output.

Every instance: |relative deviation| ≤ 1e-6 on every equality target, every sample in its
original mode, a_max respected, fixed samples unchanged; a plot of original vs transformed is
written to the test's tmp folder (paper D Figs. 2–6).
"""

from pathlib import Path

import numpy as np
import pytest

from equicycle.errors import InfeasibleTargetError
from tasks.cycles import Cycle, library_cycle
from tasks.measures import measure, power_measures
from tasks.transform import max_accel_segment, targets_from_cycle, transform
from tasks.transform.plots import plot_transform
from tasks.vehicle import IDLE, KMH, PRESETS, a_max_mps2, modes

PAPER_D = PRESETS["paper-d"]
SHARED = Path(__file__).resolve().parents[1].parent / "shared"
CMAP_DAY = SHARED / "data" / "real_world" / "cmap_subset" / "4033363_3" / "2007-08-20.csv"


@pytest.fixture(scope="module")
def nedc():
    return library_cycle("nedc-1220")


@pytest.fixture(scope="module")
def nedc_abg(nedc):
    return targets_from_cycle(nedc, PAPER_D)


def assert_accepted(res, original, tmp_path, name, segments=None):
    """The acceptance checks, on our own re-measurement (not the result's flags)."""
    v = res.cycle.speed_mps
    m = measure(PAPER_D, v)
    for k, t in res.target.items():
        if k == "p_max_w":
            assert m[k] <= t * (1 + 1e-7), (k, m[k], t)
        else:
            assert abs(m[k] / t - 1) <= 1e-6, (k, m[k], t)
    want = modes(PAPER_D, original.speed_mps)
    got = modes(PAPER_D, v)
    outside = np.ones(v.size, bool)
    for k0, k1 in segments or []:
        outside[k0:k1 + 1] = False
    assert np.array_equal(got[outside], want[outside]), np.flatnonzero(got[outside] != want[outside])
    assert np.array_equal(v[want == IDLE], original.speed_mps[want == IDLE])  # idle kept
    assert np.all(np.diff(v) <= a_max_mps2(v[:-1]) + 1e-7)
    assert res.status == "solved" and res.modes_kept and res.a_max_ok
    out = plot_transform(original, res.cycle, PAPER_D, tmp_path / f"{name}.png", title=name, segments=segments)
    assert out.stat().st_size > 10_000


def test_p1_nedc_with_70_to_120_kmh_inserted_keeps_abg(nedc, nedc_abg, tmp_path):
    seg = max_accel_segment(70 * KMH, 120 * KMH, 17)
    res = transform(nedc, nedc_abg, PAPER_D, inserts=[(seg, 1072.0)])
    assert res.n_free == 870  # paper D: 1220 samples, 333 idle, 17 fixed → 870 variables
    np.testing.assert_array_equal(res.cycle.speed_mps[1072:1089], seg)
    assert_accepted(res, nedc, tmp_path, "P1", segments=[(1072, 1088)])


@pytest.mark.parametrize("src,dst", [("ftp75", "nedc-1220"), ("nedc-1220", "ftp75"), ("udds", "nedc-1220")])
def test_p2_library_cycle_to_another_cycles_targets(src, dst, tmp_path):
    c = library_cycle(src)
    res = transform(c, targets_from_cycle(library_cycle(dst), PAPER_D), PAPER_D)
    assert_accepted(res, c, tmp_path, f"P2-{src}-to-{dst}")


def cmap_trip(path: Path, index: int) -> Cycle:
    """Trip ``index`` of a CMAP day file (gaps split trips), framed by idle samples."""
    import pandas as pd

    d = pd.read_csv(path)
    v = d["speed_mph"].to_numpy() * 0.44704
    parts = np.split(v, np.flatnonzero(d["timestep"].to_numpy() > 1))
    return Cycle(f"cmap-{path.parent.name}-{path.stem}-{index}", np.r_[0.0, parts[index], 0.0], source=str(path))


def test_p2_real_cmap_drive_to_nedc(nedc_abg, tmp_path):
    if not CMAP_DAY.is_file():
        pytest.skip(f"{CMAP_DAY} is absent")
    c = cmap_trip(CMAP_DAY, 8)
    assert len(c) == 952
    res = transform(c, nedc_abg, PAPER_D)
    assert_accepted(res, c, tmp_path, "P2-cmap-to-nedc")


def test_p3_as_in_the_paper_raised_recuperation_average_power_4kw_capped_power(nedc, nedc_abg, tmp_path):
    """Paper D P3 literally: E_recup +20 %, P_avg = 4.0 kW, P_max ≤ 40 kW, α β γ and every mode kept."""
    e0 = power_measures(PAPER_D, nedc.speed_mps)["e_recup_j"]
    res = transform(nedc, {**nedc_abg, "e_recup_j": 1.2 * e0, "p_max_w": 40e3, "p_avg_w": 4000.0}, PAPER_D)
    assert_accepted(res, nedc, tmp_path, "P3-erecup+20-pavg4k-pmax40k")
    m = power_measures(PAPER_D, res.cycle.speed_mps)
    assert abs(m["e_recup_j"] / e0 - 1.2) < 1e-5 and abs(m["p_avg_w"] - 4000.0) < 4e-3
    assert m["p_max_w"] <= 40e3 * (1 + 1e-7)


def test_p3_with_the_papers_absolute_recuperation_1_597_mj(nedc, nedc_abg, tmp_path):
    """The paper's own numbers: E_recup = 1.597 MJ (+17 % on our base of 1.365 MJ), P_avg 4.0 kW, P_max ≤ 40 kW."""
    res = transform(nedc, {**nedc_abg, "e_recup_j": 1.597e6, "p_max_w": 40e3, "p_avg_w": 4000.0}, PAPER_D)
    assert_accepted(res, nedc, tmp_path, "P3-erecup1.597MJ-pavg4k-pmax40k")


def test_p3_beyond_the_reachable_recuperation_is_infeasible(nedc, nedc_abg):
    """E_recup +35 % with P_avg = 4.0 kW: P_avg·T = E_trac − E_recup, and with α, β, γ and the modes
    kept the traction energy cannot grow enough (max E_recup at P_avg = 4 kW ≈ +27.6 %, see
    bench/transform.py); IPOPT proves local infeasibility and the error names the target."""
    e0 = power_measures(PAPER_D, nedc.speed_mps)["e_recup_j"]
    with pytest.raises(InfeasibleTargetError, match="infeasible target") as ei:
        transform(nedc, {**nedc_abg, "e_recup_j": 1.35 * e0, "p_max_w": 40e3, "p_avg_w": 4000.0}, PAPER_D)
    assert ei.value.context["target"] in {"alpha", "beta", "gamma", "p_avg_w", "e_recup_j"}
    assert ei.value.context["solver_status"] == "Infeasible_Problem_Detected"


def test_p1_with_paper_d_plain_jerk_objective(nedc, nedc_abg, tmp_path):
    """cost="jerk", no deviation term: paper D's objective exactly; the checks hold as well."""
    seg = max_accel_segment(70 * KMH, 120 * KMH, 17)
    res = transform(nedc, nedc_abg, PAPER_D, inserts=[(seg, 1072.0)],
                    options={"cost": "jerk", "deviation_weight": 0.0})
    assert_accepted(res, nedc, tmp_path, "P1-plain-jerk", segments=[(1072, 1088)])
    # plain jerk flattens the cycle: the result is much smoother than the default's
    jerk = lambda v: float((np.diff(v, 2) ** 2).sum())  # noqa: E731
    default = transform(nedc, nedc_abg, PAPER_D, inserts=[(seg, 1072.0)])
    assert jerk(res.cycle.speed_mps) < jerk(default.cycle.speed_mps)
