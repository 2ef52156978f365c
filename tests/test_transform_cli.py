"""``equicycle transform`` end to end: JSON fields, output file, insert, plot, infeasible exit code."""

import json

import numpy as np
import pytest

from equicycle.cli import main
from tasks.cycles import Cycle, library_cycle, read_cycle, write_cycle
from tasks.measures import measure
from tasks.transform import max_accel_segment
from tasks.vehicle import KMH, PRESETS, modes


def run_json(capsys, argv):
    code = main(argv + ["--json"])
    return code, json.loads(capsys.readouterr().out)


def test_transform_to_target_cycle_writes_checked_output_and_plot(tmp_path, capsys):
    out = tmp_path / "nedc-like.parquet"
    code, doc = run_json(capsys, ["transform", "nedc-1220", "--target", "ftp75", "--out", str(out),
                                  "--plot", str(tmp_path / "p.png")])
    assert code == 0
    for k in ("status", "target", "achieved", "rel_dev", "modes_kept", "solve_s", "iterations", "out"):
        assert k in doc
    assert doc["status"] == "solved" and doc["modes_kept"] is True
    assert max(abs(x) for x in doc["rel_dev"].values()) <= 1e-6
    c = read_cycle(out)
    m = measure(PRESETS["paper-d"], c.speed_mps)
    for k in ("alpha", "beta", "gamma"):
        assert m[k] == pytest.approx(doc["target"][k], rel=1e-6)
    assert (tmp_path / "p.png").stat().st_size > 10_000


def test_transform_with_insert_file_and_power_targets(tmp_path, capsys):
    seg = max_accel_segment(70 * KMH, 120 * KMH, 17)
    seg_file = write_cycle(Cycle("seg", seg), tmp_path / "seg.parquet")
    out = tmp_path / "p1.parquet"
    # the segment itself needs ~65 kW at 120 km/h: a lower P_max is rejected before solving
    code, doc = run_json(capsys, ["transform", "nedc-1220", "--insert", str(seg_file), "--at", "1072",
                                  "--p-max", "45000", "--out", str(out)])
    assert code == 3 and doc["target"] == "p_max_w" and "fixed sample" in doc["message"] and not out.exists()
    code, doc = run_json(capsys, ["transform", "nedc-1220", "--insert", str(seg_file), "--at", "1072",
                                  "--p-max", "70000", "--out", str(out)])
    assert code == 0 and doc["status"] == "solved" and doc["n_fixed"] == 333 + 17
    v = read_cycle(out).speed_mps
    np.testing.assert_allclose(v[1072:1089], seg)
    assert doc["achieved"]["p_max_w"] <= 70000 * (1 + 1e-7)
    nedc = library_cycle("nedc-1220")
    outside = np.r_[0:1072, 1089:1220]
    assert np.array_equal(modes(PRESETS["paper-d"], v)[outside], modes(PRESETS["paper-d"], nedc.speed_mps)[outside])


def test_infeasible_target_exits_non_zero_without_output(tmp_path, capsys):
    out = tmp_path / "never.parquet"
    code, doc = run_json(capsys, ["transform", "nedc-1220", "--alpha", "317", "--beta", "0.99999",
                                  "--gamma", "0.11", "--out", str(out)])
    assert code == 3 and not out.exists()
    assert doc["error"] == "InfeasibleTargetError" and doc["target"] == "beta"
    assert "β′=0.99999 is above what the fixed traction set allows (max β =" in doc["message"]


def test_ipopt_infeasibility_is_a_typed_error_too(tmp_path, capsys):
    out = tmp_path / "never.parquet"
    code, doc = run_json(capsys, ["transform", "nedc-1220", "--beta", "0.9995", "--out", str(out)])
    assert code == 3 and not out.exists()
    # the default objective's last (unguarded) attempt may stop at its iteration limit rather than prove it
    assert doc["error"] in ("InfeasibleTargetError", "SolverError") and "β′" in doc["message"]
    code, doc = run_json(capsys, ["transform", "nedc-1220", "--beta", "0.9995", "--objective", "change",
                                  "--out", str(out)])
    assert code == 3 and doc["error"] == "InfeasibleTargetError" and "IPOPT" in doc["message"]


def test_mismatched_insert_and_at_is_an_input_error(tmp_path, capsys):
    code, doc = run_json(capsys, ["transform", "nedc-1220", "--insert", "x.csv", "--out", str(tmp_path / "o.parquet")])
    assert code == 2 and "--at" in doc["message"]


def test_three_step_method_reports_what_it_reaches(tmp_path, capsys):
    out = tmp_path / "ts.parquet"
    code, doc = run_json(capsys, ["transform", "nedc-1220", "--alpha", "320", "--method", "three-step",
                                  "--out", str(out)])
    assert code == 0 and out.exists() and doc["method"] == "three-step"
    assert doc["status"] in ("solved", "inaccurate")
    assert set(doc["rel_dev"]) == {"alpha", "beta", "gamma"}
