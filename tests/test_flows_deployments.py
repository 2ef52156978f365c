"""prefect.yaml → deployments (no server needed), landing discovery, and the CLI's order validation."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from equicycle.paths import SAMPLE_DIR

REPO = Path(__file__).resolve().parents[1]


def test_prefect_yaml_gives_a_nightly_cron_refresh_and_an_on_demand_order_deployment():
    from flows.deployments import load_deployments

    deps = {d.name: d for d in load_deployments()}
    assert set(deps) == {"nightly", "compact", "order"}
    (sched,) = deps["nightly"].schedules
    assert sched.schedule.cron == "0 2 * * *" and sched.schedule.timezone == "Europe/Stockholm"
    assert deps["order"].schedules == []
    assert deps["nightly"].entrypoint.endswith("flows/refresh.py:refresh_fleet_db")
    assert deps["order"].entrypoint.endswith("flows/order.py:cycle_order")
    assert deps["order"].enforce_parameter_schema and deps["order"].parameters == {"out": "out"}
    (weekly,) = deps["compact"].schedules  # the warehouse's small files, compacted on Sunday night
    assert weekly.schedule.cron == "30 3 * * 0"
    assert deps["compact"].entrypoint.endswith("flows/compact.py:compact_warehouse_flow")


def test_the_refresh_schedule_is_configurable(monkeypatch):
    from flows.deployments import load_deployments

    monkeypatch.setenv("EQUICYCLE_REFRESH_TZ", "UTC")
    deps = {d.name: d for d in load_deployments(cron="30 1 * * 1-5")}
    (sched,) = deps["nightly"].schedules
    assert sched.schedule.cron == "30 1 * * 1-5" and sched.schedule.timezone == "UTC"
    (weekly,) = deps["compact"].schedules  # the override is the refresh's, not the compaction's
    assert weekly.schedule.cron == "30 3 * * 0" and weekly.schedule.timezone == "Europe/Stockholm"


@pytest.mark.skipif(not (SAMPLE_DIR / "cmap").is_dir(), reason="data/sample/cmap is absent")
def test_landing_layouts_are_discovered_with_the_profiles_include_exclude(tmp_path):
    from tasks.refresh.step import discover_sources

    veh = sorted((SAMPLE_DIR / "cmap").iterdir())[:2]
    (tmp_path / "profiles").mkdir()
    shutil.copy(SAMPLE_DIR / "profiles" / "cmap.yaml", tmp_path / "profiles" / "cmap.yaml")
    for v in veh:
        shutil.copytree(v, tmp_path / "cmap" / v.name)
    (tmp_path / "other").mkdir()
    shutil.copy(SAMPLE_DIR / "profiles" / "cmap.yaml", tmp_path / "other" / "profile.yaml")
    shutil.copytree(veh[0], tmp_path / "other" / veh[0].name)
    (tmp_path / "sources.yaml").write_text("- {profile: profiles/cmap.yaml, paths: ['cmap/" + veh[1].name + "']}\n")
    groups = discover_sources(tmp_path)
    assert len(groups) == 3
    names = [sorted(Path(p).name for p in g["paths"]) for g in groups]
    assert all(not any(n.startswith("trips") or n.endswith(".yaml") for n in ns) for ns in names)
    n_files = lambda vs: sum(1 for v in vs for f in v.iterdir() if not f.name.startswith("trips"))  # noqa: E731
    # the folder's profile claims both vehicles, but veh[1]'s files are already listed under the same
    # profile by sources.yaml: each file is kept once (tasks.refresh.step.check_claims)
    assert [len(g["paths"]) for g in groups] == [n_files(veh[1:]), n_files(veh[:1]), n_files(veh[:1])]
    assert len({p for g in groups[:2] for p in g["paths"]}) == n_files(veh)


def test_missing_landing_folder_is_a_clear_input_error(tmp_path):
    from equicycle.errors import InputError
    from tasks.refresh.step import discover_sources

    with pytest.raises(InputError, match="does not exist"):
        discover_sources(tmp_path / "nope")


def test_cli_order_rejects_a_bad_order_with_every_problem_before_any_work(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"order_id": "b", "category": "urban", "vehicle": "tesla",
                               "targets": {"reference": "nedc-9999"}, "n_cycles": 0}))
    p = subprocess.run([sys.executable, "-m", "equicycle", "order", str(bad), "--out", str(tmp_path / "out"),
                        "--warehouse", str(tmp_path / "wh"), "--json"], cwd=REPO, capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 2, p.stderr
    doc = json.loads(p.stdout)
    assert doc["ok"] is False and doc["error"] == "OrderError" and len(doc["problems"]) == 3
    assert not (tmp_path / "out").exists()
