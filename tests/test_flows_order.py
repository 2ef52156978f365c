"""The ``ci-sample`` and ``cycle-order`` flows end to end on the CMAP sample fleet (real Prefect).

One session-wide ci-sample run (refresh a fresh warehouse from data/sample, then a 2-cycle
order) is shared by the tests; each test then checks one property of the delivery, or runs
another order against the same warehouse.
"""

from __future__ import annotations

import hashlib
import json
import threading
import time
from pathlib import Path

import pytest

from equicycle.errors import OrderError
from equicycle.paths import SAMPLE_DIR
from tasks.cycles import library_cycle, read_cycle
from tasks.measures import measure
from tasks.order.manifest import read_manifest, verify_files
from tasks.vehicle import load_vehicle

pytestmark = [pytest.mark.slow, pytest.mark.e2e, pytest.mark.skipif(not (SAMPLE_DIR / "cmap").is_dir(),
                                                   reason="data/sample/cmap is absent")]

VEH = load_vehicle("paper-d")


def _hashes(folder: Path) -> dict[str, str]:
    return {p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file() and p.suffix in (".parquet", ".csv")
            and p.parent.name in ("cycles", "candidates")}


@pytest.fixture(scope="module")
def ci_run(prefect_harness, tmp_path_factory):
    from flows.ci_sample import ci_sample

    work = tmp_path_factory.mktemp("ci")
    return ci_sample(work_dir=str(work))


def test_ci_sample_refreshes_the_warehouse_and_delivers_the_order(ci_run):
    ref, res = ci_run["refresh"], ci_run["order"]
    assert ref["version_before"] is None and ref["version_after"] == 0 and ref["n_new"] == 48
    assert {t["category"] for t in ref["tpms"] if t["action"] == "built"} >= {"urban", "mixed"}
    out = Path(res["out_dir"])
    assert out.name == "ci-sample" and (out / "report.html").is_file() and (out / "manifest.json").is_file()
    assert len(res["cycles"]) == 2 and all(Path(c["path"]).is_file() for c in res["cycles"])
    assert not (out.parent / ".staging").exists() or not any((out.parent / ".staging").iterdir())


def test_delivered_cycles_are_nedc_equivalent_when_re_measured(ci_run):
    nedc = library_cycle("nedc-1220")
    target = measure(VEH, nedc.speed_mps)
    for c in ci_run["order"]["cycles"]:
        cyc = read_cycle(c["path"])
        m = measure(VEH, cyc.speed_mps, cyc.dt_s)
        for k in ("alpha", "beta", "gamma"):
            assert m[k] == pytest.approx(target[k], rel=1e-6), (c["name"], k)
        assert cyc.speed_mps[0] == 0.0 and len(cyc) >= 600
    report = json.loads(Path(ci_run["order"]["report_json"]).read_text())
    assert report["passed"] is True
    assert all(c["checks"]["modes_kept"] and c["checks"]["a_max_ok"] for c in report["cycles"])
    assert all(c["rig"]["completed"] and c["rig"]["fuel_l_per_100km"] > 0 for c in report["cycles"])


def test_manifest_records_lineage_and_file_hashes(ci_run):
    out = Path(ci_run["order"]["out_dir"])
    m = read_manifest(out)
    assert m["warehouse"]["dataset_version"] == 0
    assert m["warehouse"]["table_versions"]["at_pin"]["drives"] == 0
    assert m["tpm"]["tpm_id"] == ci_run["order"]["tpm_id"] and m["tpm"]["category"] == "urban"
    assert m["code"]["package"] == "equicycle" and m["code"]["version"]
    assert m["seeds"]["order_seed"] == 7 and len(m["seeds"]["cycle_seeds"]) == 2
    assert all(c["solver"]["status"] == "solved" and c["solver"]["iterations"] > 0 for c in m["cycles"])
    assert all(c["rig"]["fuel_g"] > 0 for c in m["cycles"])
    paths = {f["path"] for f in m["files"]}
    assert {"report.html", "report.json", "tpm.parquet"} <= paths
    assert any(p.startswith("cycles/") for p in paths) and any(p.startswith("rig/") for p in paths)
    assert verify_files(out, m) == []


def test_rerunning_the_order_reproduces_identical_cycle_files(ci_run, tmp_path):
    from flows.ci_sample import CI_ORDER
    from flows.order import cycle_order

    first = Path(ci_run["order"]["out_dir"])
    again = cycle_order(CI_ORDER | {"dataset_version": 0}, warehouse=ci_run["warehouse"], out=str(tmp_path))
    h1, h2 = _hashes(first), _hashes(Path(again["out_dir"]))
    assert h1 and h1 == h2


def test_bad_order_fails_with_every_problem_before_any_work(ci_run, tmp_path):
    from flows.order import cycle_order

    bad = {"order_id": "bad", "category": "urban", "vehicle": "tesla", "targets": {"reference": "nedc-9999"},
           "n_cycles": 0, "dataset_version": 99}
    with pytest.raises(OrderError) as ei:
        cycle_order(bad, warehouse=ci_run["warehouse"], out=str(tmp_path))
    problems = ei.value.context["problems"]
    assert len(problems) == 4 and any("dataset_version: 99" in p for p in problems)
    assert list(tmp_path.iterdir()) == []


def test_order_sees_its_pinned_version_while_a_refresh_commits(ci_run, tmp_path):
    """Ingest more drives while an order runs: the order keeps the version it pinned."""
    from flows.ci_sample import CI_ORDER
    from flows.order import cycle_order
    from tasks.ingest.step import ingest
    from tasks.ingest.warehouse import Warehouse

    wh_path = str(tmp_path / "wh")
    vehicles = sorted((SAMPLE_DIR / "cmap").iterdir())
    profile = SAMPLE_DIR / "profiles" / "cmap.yaml"
    ingest(vehicles[:11], profile, wh_path, progress=False)
    wh = Warehouse(wh_path)
    v0, n0 = wh.version(), wh.drives().num_rows
    out = tmp_path / "out"
    result: dict = {}

    def run():
        try:
            result["res"] = cycle_order(CI_ORDER | {"order_id": "pinned"}, warehouse=wh_path, out=str(out))
        except BaseException as exc:  # noqa: BLE001 - re-raised below
            result["err"] = exc

    th = threading.Thread(target=run)
    th.start()
    deadline = time.monotonic() + 120
    while not (out / ".staging").is_dir() and time.monotonic() < deadline:  # staging exists once pinned
        time.sleep(0.05)
    ingest(vehicles[11:], profile, wh_path, progress=False)  # the refresh commits v0 + 1
    th.join(600)
    assert "err" not in result, result.get("err")
    assert wh.version() == v0 + 1 and wh.drives().num_rows > n0
    m = read_manifest(result["res"]["out_dir"])
    assert m["warehouse"]["dataset_version"] == v0
    assert m["tpm"]["dataset_version"] == v0
    from tasks.categorise import categorise

    urban_v0 = categorise(wh, version=v0)["urban"]
    urban_v1 = categorise(wh, version=v0 + 1)["urban"]
    assert len(urban_v1) > len(urban_v0) and m["tpm"]["n_drives"] == len(urban_v0)


def test_fan_out_on_a_local_two_worker_dask_cluster_gives_the_same_cycles(ci_run, tmp_path):
    from flows.ci_sample import CI_ORDER
    from flows.order import cycle_order

    res = cycle_order(CI_ORDER | {"dataset_version": 0}, warehouse=ci_run["warehouse"], out=str(tmp_path),
                      dask="local")
    assert _hashes(Path(res["out_dir"])) == _hashes(Path(ci_run["order"]["out_dir"]))
    assert read_manifest(res["out_dir"])["dask"] == "local"


def test_an_order_whose_targets_no_candidate_can_meet_is_retried_then_fails_loudly(ci_run, tmp_path):
    """β′ = 0.9995 needs nearly every moving sample in traction: each candidate's transformation
    fails, a replacement is tried (TRANSFORM_ATTEMPTS in all), and the order ends in an
    OrderFailedError naming the delivery, which is kept and says FAILED — never a success."""
    from equicycle.errors import OrderFailedError
    from flows.ci_sample import CI_ORDER
    from flows.order import cycle_order
    from tasks.order.plan import TRANSFORM_ATTEMPTS

    order = CI_ORDER | {"order_id": "no-way", "n_cycles": 1, "rig": {"target": "none"},
                        "targets": {"reference": "nedc-1220", "beta": 0.9995},
                        "psi": {"alpha": 1.0, "beta": 0.5, "gamma": 1.0}}
    with pytest.raises(OrderFailedError) as ei:
        cycle_order(order, warehouse=ci_run["warehouse"], out=str(tmp_path))
    assert ei.value.context["failed"] == ["no-way-01"]
    out = Path(ei.value.context["out_dir"])
    manifest = read_manifest(out)
    attempts = manifest["cycles"][0]["attempts"]
    assert len(attempts) == TRANSFORM_ATTEMPTS
    assert len({a["seed"] for a in attempts}) == TRANSFORM_ATTEMPTS
    assert all(a["status"] != "solved" and a["error"] for a in attempts)
    assert manifest["report_passed"] is False
    assert json.loads((out / "report.json").read_text())["passed"] is False


def test_an_order_whose_rig_is_unreachable_fails_with_the_reason(ci_run, tmp_path):
    """Every rig run incomplete (nothing listens on the port): the order fails (exit 3), the report
    says passed: false with the rig's reason, and the delivery references only its own files."""
    import socket

    from equicycle.errors import OrderFailedError
    from flows.ci_sample import CI_ORDER
    from flows.order import cycle_order

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:  # a free port nobody answers on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    order = CI_ORDER | {"order_id": "dead-rig", "n_cycles": 1, "rig": {"target": f"udp://127.0.0.1:{port}"}}
    with pytest.raises(OrderFailedError) as ei:
        cycle_order(order, warehouse=ci_run["warehouse"], out=str(tmp_path))
    assert ei.value.exit_code == 3 and "the rig run did not complete" in str(ei.value)
    out = Path(ei.value.context["out_dir"])
    report = json.loads((out / "report.json").read_text())
    assert report["passed"] is False and report["cycles"][0]["checks"]["rig_completed"] is False
    for name in ("manifest.json", "report.json", "rig/dead-rig-01.json"):
        text = (out / name).read_text()
        assert ".staging" not in text, name  # nothing points into the staging folder that is gone
    rig = json.loads((out / "rig" / "dead-rig-01.json").read_text())
    assert (out / rig["trace"]).is_file()  # relative to the delivery folder


def test_an_order_whose_link_goes_silent_beyond_the_timeout_fails_with_exit_3(ci_run, tmp_path):
    """Issue 26 acceptance: the order's rig block has a link impairment with a 1 s outage of the commands
    (link.silent_s is 0.5 s): the rig run stops incomplete, saying so, the order fails (exit 3), and the
    delivery records the impairment and every packet."""
    from equicycle.errors import OrderFailedError
    from flows.ci_sample import CI_ORDER
    from flows.order import cycle_order

    order = CI_ORDER | {"order_id": "silent-link", "n_cycles": 1,
                        "rig": {"target": "simulated", "impairment": {"seed": 1, "up": {"delay_s": 0.02,
                                                                                         "outage_at_s": 30.0,
                                                                                         "outage_s": 1.0},
                                                                      "down": {"delay_s": 0.02}}}}
    with pytest.raises(OrderFailedError) as ei:
        cycle_order(order, warehouse=ci_run["warehouse"], out=str(tmp_path))
    assert ei.value.exit_code == 3 and "the rig run did not complete" in str(ei.value)
    out = Path(ei.value.context["out_dir"])
    rig = json.loads((out / "rig" / "silent-link-01.json").read_text())
    assert rig["completed"] is False and "rig link silent" in rig["reason"]
    assert rig["link"]["impairment"]["settings"]["up"]["outage_s"] == 1.0
    assert (out / rig["packets"]).is_file()  # every packet, relative to the delivery folder


def test_fan_out_on_an_external_dask_cluster_runs_on_its_workers_with_the_flows_prefect_api(ci_run, tmp_path):
    """A real ``dask scheduler`` and two ``dask worker`` processes on loopback: the order's tasks run
    on the workers, the cycles are byte-identical, and no worker starts a Prefect server of its own;
    a worker without PREFECT_API_URL makes the cluster refused up front."""
    import os
    import subprocess
    import sys
    import time

    from distributed import Client
    from prefect.settings import PREFECT_API_URL

    from equicycle.errors import InputError
    from flows._runners import check_workers
    from flows.ci_sample import CI_ORDER
    from flows.order import cycle_order

    root = Path(__file__).resolve().parents[1]
    dask = str(Path(sys.executable).with_name("dask"))
    api = PREFECT_API_URL.value()
    env = {**os.environ, "PYTHONPATH": str(root), "PREFECT_API_URL": api}
    sched_file = tmp_path / "scheduler.json"
    procs = [subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                               "--scheduler-file", str(sched_file)], env=env, cwd=root,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        deadline = time.monotonic() + 60
        while not sched_file.exists() and time.monotonic() < deadline:
            time.sleep(0.2)
        address = json.loads(sched_file.read_text())["address"]
        logs = [tmp_path / f"worker{i}.log" for i in range(2)]
        for i, log in enumerate(logs):
            procs.append(subprocess.Popen([dask, "worker", address, "--nthreads", "1", "--no-dashboard",
                                           "--name", f"w{i}"], env=env, cwd=root, stdout=log.open("w"),
                                          stderr=subprocess.STDOUT))
        with Client(address, timeout=60) as client:
            client.wait_for_workers(2, timeout=60)
            res = cycle_order(CI_ORDER | {"dataset_version": 0}, warehouse=ci_run["warehouse"],
                              out=str(tmp_path / "out"), dask=address)
            executed = client.run(lambda dask_worker: dask_worker.state.executed_count)
        assert _hashes(Path(res["out_dir"])) == _hashes(Path(ci_run["order"]["out_dir"]))
        assert sum(executed.values()) >= 4, executed  # transform and rig runs of both cycles ran there
        for log in logs:
            assert "Starting temporary server" not in log.read_text(), log.read_text()[-2000:]
        bare = {k: v for k, v in env.items() if k != "PREFECT_API_URL"}
        procs.append(subprocess.Popen([dask, "worker", address, "--nthreads", "1", "--no-dashboard", "--name",
                                       "bare"], env=bare, cwd=root, stdout=subprocess.DEVNULL,
                                      stderr=subprocess.DEVNULL))
        with Client(address, timeout=60) as client:
            client.wait_for_workers(3, timeout=60)
        with pytest.raises(InputError, match=r"have no PREFECT_API_URL.*PREFECT_API_URL=http"):
            check_workers(address, api)
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                p.kill()


def test_the_work_pool_path_delivers_an_order_end_to_end(ci_run, tmp_path):
    """Production's path on loopback: a process work pool, `prefect deploy` of prefect.yaml's order
    deployment, a `prefect worker`, and `prefect deployment run ... --watch`: the order runs in the
    worker's own process and delivers the same cycles as the in-process run."""
    import os
    import subprocess
    import sys

    from prefect.settings import PREFECT_API_URL

    from flows.ci_sample import CI_ORDER

    root = Path(__file__).resolve().parents[1]
    prefect = str(Path(sys.executable).with_name("prefect"))
    env = {**os.environ, "PREFECT_API_URL": PREFECT_API_URL.value(), "EQUICYCLE_ROOT": str(root)}

    def run(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
        r = subprocess.run([prefect, "--no-prompt", *args], cwd=root, env=env, capture_output=True, text=True,
                           timeout=timeout)
        assert r.returncode == 0, f"prefect {' '.join(args)}:\n{r.stdout[-2000:]}\n{r.stderr[-2000:]}"
        return r

    run("work-pool", "create", "equicycle-process", "--type", "process", "--overwrite")
    run("deploy", "--name", "order", "--prefect-file", str(root / "prefect.yaml"))
    worker = subprocess.Popen([prefect, "worker", "start", "--pool", "equicycle-process", "--limit", "1"], cwd=root,
                              env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        order = CI_ORDER | {"dataset_version": 0}
        out = tmp_path / "out"
        run("deployment", "run", "cycle-order/order", "--param", f"order={json.dumps(order)}",
            "--param", f"warehouse={json.dumps(ci_run['warehouse'])}", "--param", f"out={json.dumps(str(out))}",
            "--watch", "--watch-timeout", "280", timeout=300)
    finally:
        worker.terminate()
        worker.wait(timeout=30)
    assert _hashes(out / "ci-sample") == _hashes(Path(ci_run["order"]["out_dir"]))


#: link limits for a lock-step rig on a shared, loaded CI machine (the protocol's defaults suit a bench)
_LOADED_LINK = {"reply_timeout_s": 0.25, "silent_s": 3.0, "max_rtt_s": 2.0}


def _rig_serve(port: int):
    import os
    import subprocess
    import sys

    p = subprocess.Popen([sys.executable, "-m", "equicycle", "rig", "serve", "--port", str(port)],
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                         env={**os.environ, "PYTHONUNBUFFERED": "1", "COLUMNS": "200"})
    assert "listening on" in p.stderr.readline()
    return p


def _rig_log(p) -> str:
    p.terminate()
    return p.communicate(timeout=30)[1]


def test_the_example_order_on_a_rig_serve_process_passes_3_of_3_with_the_simulated_rigs_fuel(ci_run, tmp_path):
    """Issue 27 acceptance: the example order against a real `equicycle rig serve` on loopback; its
    three runs go one after another on that rig (one session each, none refused or cut off)."""
    from flows.order import cycle_order
    from tasks.rig.runner import run_on_rig
    from tasks.rig.udp import free_udp_port

    order = json.loads((Path(__file__).resolve().parents[1] / "data/orders/example-urban-nedc.json").read_text())
    port = free_udp_port()
    srv = _rig_serve(port)
    try:
        order["rig"] = {"target": f"udp://127.0.0.1:{port}", "params": {"link": _LOADED_LINK}}
        res = cycle_order(order, warehouse=ci_run["warehouse"], out=str(tmp_path))
    finally:
        log = _rig_log(srv)
    assert res["passed"] is True and len(res["cycles"]) == 3
    out = Path(res["out_dir"])
    for c in res["cycles"]:
        rig = json.loads((out / "rig" / f"{c['name']}.json").read_text())
        assert rig["completed"] and rig["valid"] and rig["rig"] == f"udp://127.0.0.1:{port}"
        sim = run_on_rig(c["path"], "paper-d", "simulated", {"link": _LOADED_LINK})
        assert rig["fuel_g"] == sim.fuel_total_g  # lock-step: the same numbers as the embedded rig
    assert log.count("ended by STOP") == 3 and "busy" not in log and "silent for" not in log, log


def test_an_order_spreads_its_cycles_over_several_rigs(ci_run, tmp_path):
    from flows.ci_sample import CI_ORDER
    from flows.order import cycle_order
    from tasks.rig.udp import free_udp_port

    ports = [free_udp_port(), free_udp_port()]
    servers = [_rig_serve(p) for p in ports]
    try:
        order = CI_ORDER | {"order_id": "two-rigs", "rig": {"target": [f"udp://127.0.0.1:{p}" for p in ports],
                                                            "params": {"link": _LOADED_LINK}}}
        res = cycle_order(order, warehouse=ci_run["warehouse"], out=str(tmp_path))
    finally:
        logs = [_rig_log(s) for s in servers]
    assert res["passed"] is True
    out = Path(res["out_dir"])
    rigs = [json.loads((out / "rig" / f"{c['name']}.json").read_text())["rig"] for c in res["cycles"]]
    assert rigs == [f"udp://127.0.0.1:{p}" for p in ports]  # cycle i on rig i mod n
    assert [log.count("ended by STOP") for log in logs] == [1, 1]


def test_an_order_and_generate_for_the_same_vehicle_and_rule_on_alpha_use_the_same_drives_and_tpm(
        ci_run, tmp_path, capsys):
    """α depends on the vehicle (through its operating modes), so a user rule on α holds other drives for
    passat-2009 than for paper-d. An order and ``equicycle generate`` for passat-2009 with that rule
    both stage the TPM of the passat's drives (:func:`tasks.categorise.step.stage_tpm`): the same id."""
    import hashlib as _hl

    import yaml

    from equicycle.cli import main
    from equicycle.errors import OrderFailedError
    from flows.order import cycle_order
    from tasks.categorise import categorise, load_tpm
    from tasks.categorise.stats import drive_stats_table
    from tasks.ingest.warehouse import Warehouse

    wh = Warehouse(ci_run["warehouse"])
    alphas = {veh: drive_stats_table(wh, 0, veh).to_pydict() for veh in ("paper-d", "passat-2009")}
    thr = sorted(alphas["passat-2009"]["alpha_m2ps2"])[len(alphas["passat-2009"]["alpha_m2ps2"]) // 2]
    rules = {"version": 1, "categories": {"alpha_hi": {"description": "α above the passat's median",
                                                       "where": {"stat": "alpha_m2ps2", "min": thr}}}}
    members = {veh: categorise(wh, rules, 0, veh, categories=["alpha_hi"])["alpha_hi"] for veh in alphas}
    assert members["paper-d"] != members["passat-2009"]  # the rule depends on the vehicle: the test can fail
    rules_file = tmp_path / "rules.yaml"
    rules_file.write_text(yaml.safe_dump(rules))

    order = {"order_id": "alpha-rule", "filters": rules, "vehicle": "passat-2009", "dataset_version": 0,
             "targets": {"reference": "nedc-1220"}, "psi": {"alpha": 1.0, "beta": 0.5, "gamma": 1.0},
             "n_cycles": 1, "duration_s": 600, "seed": 3, "rig": {"target": "none"},
             "outputs": {"formats": ["parquet"], "report": False, "candidates": True}}
    try:
        out_dir = cycle_order(order, warehouse=wh.root, out=str(tmp_path / "out"))["out_dir"]
    except OrderFailedError as exc:  # a failed transformation still records the TPM it used
        out_dir = exc.context["out_dir"]
    order_tpm = read_manifest(out_dir)["tpm"]

    code = main(["generate", "--category", "alpha_hi", "--rules", str(rules_file), "--vehicle", "passat-2009",
                 "--dataset-version", "0", "--target", "nedc-1220", "--psi", "1,0.5,1", "--duration", "600",
                 "--n", "1", "--warehouse", wh.root, "--out", str(tmp_path / "gen"), "--json"])
    doc = json.loads(capsys.readouterr().out)
    assert code == 0, doc
    assert order_tpm["tpm_id"] == doc["tpm_id"] and order_tpm["vehicle"] == doc["vehicle"] == "passat-2009"
    ids_sha = load_tpm(wh, doc["tpm_id"]).meta["drive_ids_sha256"]
    assert ids_sha == _hl.sha256("\n".join(members["passat-2009"]).encode()).hexdigest()[:16]
    assert order_tpm["n_drives"] == len(members["passat-2009"])


def test_an_order_with_a_peak_speed_bound_no_equivalent_meets_fails_and_names_the_bound(ci_run, tmp_path):
    """Issue 33: a candidate whose equivalent breaks a quality bound is replaced like a failed transformation;
    when none meets it, the order fails and the report says which bound and why."""
    from equicycle.errors import OrderFailedError
    from flows.ci_sample import CI_ORDER
    from flows.order import cycle_order
    from tasks.order.plan import TRANSFORM_ATTEMPTS

    order = CI_ORDER | {"order_id": "too-slow", "n_cycles": 1, "rig": {"target": "none"},
                        "quality": {"max_peak_speed_kmh": 20.0}}
    with pytest.raises(OrderFailedError):
        cycle_order(order, warehouse=ci_run["warehouse"], out=str(tmp_path))
    out = tmp_path / "too-slow"
    attempts = read_manifest(out)["cycles"][0]["attempts"]
    assert len(attempts) == TRANSFORM_ATTEMPTS
    assert all(a["status"] == "QualityBoundError" and "peak speed" in a["error"] for a in attempts)
    doc = json.loads((out / "report.json").read_text())
    assert doc["passed"] is False and doc["meta"]["quality_bounds"] == {"max_peak_speed_kmh": 20.0}
    assert "6a. Cycle quality" in (out / "report.html").read_text()


def test_an_order_with_quality_bounds_it_meets_reports_them_held(ci_run, tmp_path):
    from flows.ci_sample import CI_ORDER
    from flows.order import cycle_order

    order = CI_ORDER | {"order_id": "bounded", "n_cycles": 1, "rig": {"target": "none"},
                        "quality": {"max_peak_speed_kmh": 250.0, "max_unseen_transition_share": 1.0}}
    res = cycle_order(order, warehouse=ci_run["warehouse"], out=str(tmp_path))
    doc = json.loads((Path(res["out_dir"]) / "report.json").read_text())
    q = doc["cycles"][0]["quality"]
    assert doc["passed"] and all(b["held"] for b in q["bounds"]) and len(q["bounds"]) == 2
    assert q["realism"]["unseen_state_share"] >= 0 and q["input_realism"]["unseen_state_share"] == 0.0
    assert q["fleet_drivability"]["drives"] > 0


def test_an_order_delivers_the_bench_formats_it_names(ci_run, tmp_path):
    """outputs.formats with mdf4 and csv-kmh: the delivery holds them beside the Parquet, the manifest hashes
    them, and the MDF4 ingests back to the delivered cycle's speeds (issue 37)."""
    import numpy as np

    from flows.ci_sample import CI_ORDER
    from flows.order import cycle_order
    from tasks.cycle_export import MDF_SPEED_CHANNEL, resample
    from tasks.ingest.profile import profile_from_dict
    from tasks.ingest.readers import read_source

    res = cycle_order(CI_ORDER | {"dataset_version": 0, "outputs": {"formats": ["parquet", "mdf4", "csv-kmh"],
                                                                     "report": False, "candidates": False}},
                      warehouse=ci_run["warehouse"], out=str(tmp_path))
    out = Path(res["out_dir"])
    mf4 = sorted((out / "cycles").glob("*.mf4"))
    assert mf4 and len(mf4) == len(sorted((out / "cycles").glob("*.parquet"))) == len(list((out / "cycles").glob("*.kmh.csv")))
    assert verify_files(out) == []
    c = read_cycle(mf4[0].with_suffix(".parquet"))
    _, tr = read_source(mf4[0], profile_from_dict({"format": "mdf", "speed": {"mdf": {"channel": MDF_SPEED_CHANNEL}}}))
    assert np.max(np.abs(np.asarray(tr.speed_mps) - resample(c, 10.0)[1])) * 3.6 <= 0.01
