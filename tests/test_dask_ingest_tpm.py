"""Ingest and TPM counting on a Dask cluster give what one process gives.

The cluster is a real ``distributed.LocalCluster`` of two single-threaded worker processes on
loopback, reached by its ``tcp://`` address (the ``--dask ADDRESS`` path): files, profiles and
results are pickled to and from separate processes. The counts' algebra (they add up to
``build_tpm``'s) is checked on hand-worked drives and as a property.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from equicycle.errors import InputError
from equicycle.paths import SAMPLE_DIR
from equicycle.units import KMH
from tasks.markov.tpm import build_tpm
from tasks.markov.tpm_counts import count_transitions, empty_counts, sum_counts

REPO = Path(__file__).resolve().parents[1]
PROFILE = SAMPLE_DIR / "profiles" / "cmap.yaml"
VEHICLES = sorted(p for p in (SAMPLE_DIR / "cmap").iterdir() if p.is_dir()) if (SAMPLE_DIR / "cmap").is_dir() else []
needs_sample = pytest.mark.skipif(not VEHICLES, reason="data/sample/cmap is absent")


# ------------------------------------------------------------------------------------- counts
def test_counts_of_two_hand_worked_drives():
    """w = 1 km/h, b = 0.2 m/s². Drive 1: v = 0, 0.2, 0.4 m/s → speed bins floor(v/w + ½) = 0, 1, 1;
    forward accelerations 0.2, 0.2, 0 (last) m/s² → bins 1, 1, 0: states (0,1) → (1,1) → (1,0).
    Drive 2: one sample at 0 m/s, state (0,0), no transition."""
    c = count_transitions([np.array([0.0, 0.2, 0.4]), np.array([0.0])])
    assert c.pairs.tolist() == [[0, 1, 1, 1], [1, 1, 1, 0]]
    assert c.counts.tolist() == [1, 1]
    assert c.visited.tolist() == [[0, 0], [0, 1], [1, 0], [1, 1]]
    assert (c.n_drives, c.n_samples, c.n_transitions) == (2, 4, 2)
    t = c.to_tpm()  # grid: speed bins 0..1, accel bins m0 = 0 .. 1 → states i·2 + m: (0,1) = 1, (1,1) = 3, (1,0) = 2
    assert (t.n_speed, t.n_accel, t.accel_min_mps2) == (2, 2, -0.1)
    assert t.indptr.tolist() == [0, 0, 1, 1, 2] and t.indices.tolist() == [3, 2]  # 1 → 3, 3 → 2 and t.counts.tolist() == [1, 1]
    assert t.speed_bin_mps == KMH
    assert t.equals(build_tpm([np.array([0.0, 0.2, 0.4]), np.array([0.0])]), meta=True)


def test_counts_add_and_the_sum_of_nothing_is_refused():
    a = count_transitions([np.array([0.0, 0.2, 0.4])])
    b = count_transitions([np.array([0.0])])
    assert (a + b).equals(count_transitions([np.array([0.0, 0.2, 0.4]), np.array([0.0])]))
    assert (a + empty_counts()).equals(a)
    assert count_transitions([np.array([])]).equals(empty_counts())
    with pytest.raises(InputError, match="different binnings"):
        sum_counts([a, count_transitions([np.array([0.0, 1.0])], speed_bin_kmh=2.0)])
    with pytest.raises(InputError, match="no drives"):
        empty_counts().to_tpm()


drive_sets = st.lists(st.lists(st.floats(0, 60, allow_nan=False), min_size=1, max_size=40), min_size=1, max_size=12)


@settings(max_examples=60, deadline=None)
@given(drives=drive_sets, cuts=st.lists(st.integers(0, 12), max_size=5), seed=st.integers(0, 2**16))
def test_counts_of_any_chunking_in_any_order_sum_to_build_tpm(drives, cuts, seed):
    arrays = [np.asarray(d) for d in drives]
    chunks = np.split(np.arange(len(arrays)), sorted({c % len(arrays) for c in cuts}))
    parts = [count_transitions([arrays[i] for i in c]) for c in chunks]
    np.random.default_rng(seed).shuffle(parts)
    got = sum_counts(parts).to_tpm(category="c", tpm_id="x")
    assert got.equals(build_tpm(arrays, category="c", tpm_id="x"), meta=True)


# ------------------------------------------------------------------------------------- cluster
@pytest.fixture(scope="module")
def cluster():
    """A two-worker process cluster; yields its scheduler address."""
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as c:
        yield c.scheduler_address


def _batch(root: Path) -> list[Path]:
    """The sample fleet plus what the quarantine and the duplicate checks must see: one file copied
    under another vehicle (a duplicate by sha256), an empty file and a corrupt one."""
    for v in VEHICLES:
        shutil.copytree(v, root / v.name)
    first = sorted((root / VEHICLES[0].name).glob("2007-*.csv.zst"))[0]
    shutil.copy(first, root / VEHICLES[1].name / "2099-01-01.csv.zst")
    (root / VEHICLES[2].name / "2099-01-02.csv.zst").write_bytes(b"")
    (root / VEHICLES[3].name / "2099-01-03.csv.zst").write_bytes(b"\x28\xb5\x2f\xfd not zstd at all")
    return [root]


def _content(wh) -> dict:
    """What must be equal: drives and samples (but this run's ingest id and time), quarantine, files."""
    drop = ["ingest_id", "ingested_at"]
    return {"drives": wh.drives().drop_columns(drop), "samples": wh.samples().drop_columns(["ingest_id"]),
            "quarantine": sorted((r["file"], r["error"], r["reason"]) for r in wh.quarantine().to_pylist()),
            "files": sorted((r["sha256"], r["file"], r["n_drives"], r["n_samples"]) for r in wh.files().to_pylist())}


def _exported_sha256(wh, drive_ids, out: Path) -> list[str]:
    from tasks.ingest.export import export_drive

    shas = []
    for d in drive_ids:
        p, _ = export_drive(d, out / f"{d}.csv", wh)
        shas.append(hashlib.sha256(p.read_bytes()).hexdigest())
    return shas


@pytest.fixture(scope="module")
def pair(tmp_path_factory, cluster):
    """The same batch ingested in one process and on the cluster, into two local warehouses."""
    from tasks.ingest.step import ingest
    from tasks.ingest.warehouse import Warehouse

    root = tmp_path_factory.mktemp("dask")
    paths = _batch(root / "logs")
    one = ingest(paths, PROFILE, root / "one", progress=False)
    seen = []
    on = ingest(paths, PROFILE, root / "dask", progress=False, dask=cluster, on_file=seen.append)
    return {"root": root, "paths": paths, "one": one, "dask": on, "seen": seen,
            "wh_one": Warehouse(root / "one"), "wh_dask": Warehouse(root / "dask")}


@pytest.mark.slow
@needs_sample
def test_dask_ingest_gives_the_same_warehouse_as_one_process(pair):
    one, on = pair["one"], pair["dask"]
    assert on.drive_ids == one.drive_ids and len(one.drive_ids) > 500
    assert on.table_version == one.table_version == 0
    assert [(q["file"], q["error"], q["reason"]) for q in on.quarantined] == \
           [(q["file"], q["error"], q["reason"]) for q in one.quarantined]
    assert {Path(q["file"]).name for q in on.quarantined} == {"2099-01-02.csv.zst", "2099-01-03.csv.zst"}
    assert [d["file"] for d in on.duplicates] == [d["file"] for d in one.duplicates] and len(on.duplicates) == 1
    assert [r["samples"] for r in on.ingested] == [r["samples"] for r in one.ingested]
    a, b = _content(pair["wh_one"]), _content(pair["wh_dask"])
    assert a["drives"].equals(b["drives"]) and a["samples"].equals(b["samples"])
    assert a["quarantine"] == b["quarantine"] and a["files"] == b["files"]
    some = one.drive_ids[::60]
    out = pair["root"] / "export"
    assert _exported_sha256(pair["wh_dask"], some, out / "d") == _exported_sha256(pair["wh_one"], some, out / "o")
    from tasks.ingest.profile import load_profile
    from tasks.ingest.step import expand_paths

    assert pair["seen"] == expand_paths(pair["paths"], load_profile(PROFILE))  # on_file once per file, in order


@pytest.mark.slow
@needs_sample
def test_dask_tpm_counting_equals_one_process(pair, cluster):
    from tasks.categorise.tpm_store import get_or_build_tpm

    for cat in ("urban", "mixed", "highway"):
        a = get_or_build_tpm(pair["wh_one"], cat)
        b = get_or_build_tpm(pair["wh_dask"], cat, dask=cluster)
        assert not a.meta.pop("reused") and not b.meta.pop("reused")
        assert a.equals(b, meta=True) and a.meta["n_drives"] > 10, cat
        again = get_or_build_tpm(pair["wh_dask"], cat, dask=cluster)  # stored: reused, not recounted
        assert again.meta["reused"] and again.equals(a)


@needs_sample
def test_a_dask_ingest_interrupted_in_the_driver_leaves_the_last_good_version(tmp_path, cluster):
    from tasks.ingest.step import ingest
    from tasks.ingest.warehouse import Warehouse

    wh = Warehouse(tmp_path / "wh")
    ingest(VEHICLES[:4], PROFILE, wh, progress=False, dask=cluster)
    before = wh.drives().drop_columns(["ingested_at"])

    def stop(p, seen=[]):  # noqa: B006 - counts the files taken in
        seen.append(p)
        if len(seen) == 6:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        ingest(VEHICLES[4:], PROFILE, wh, progress=False, dask=cluster, on_file=stop)
    assert wh.version() == 0 and wh.drives().drop_columns(["ingested_at"]).equals(before)
    again = ingest(VEHICLES[4:], PROFILE, wh, progress=False, dask=cluster)
    ref = ingest(VEHICLES[4:], PROFILE, tmp_path / "ref", progress=False)
    assert again.table_version == 1 and again.drive_ids == ref.drive_ids and not again.quarantined


def test_a_session_opens_its_cluster_on_first_use_and_shares_it(cluster):
    from equicycle import cluster as c

    with c.dask_session("local"):  # nothing inside asks for it: no cluster is started
        assert c._OPEN == {"local": []}
    assert c._OPEN == {}
    with c.dask_session(cluster):
        with c.dask_client(cluster) as a, c.dask_client(cluster) as b:
            assert a is b and c.n_workers(a) == 2
        assert c._OPEN[cluster][0] is a and a.status == "running"
    assert c._OPEN == {} and a.status == "closed"


def test_results_come_back_in_order_with_a_bounded_window(cluster):
    from distributed import Client

    from equicycle.cluster import gather_in_order

    with Client(cluster) as client:
        got = list(gather_in_order(client, pow, list(range(20)), 2, window=3))
    assert got == [k * k for k in range(20)]


def test_a_bad_dask_spec_is_one_clear_error():
    from tasks.ingest.step import ingest

    with pytest.raises(InputError, match="use 'local', a scheduler address"):
        ingest([], PROFILE, "/nonexistent/wh", dask="bogus")


@pytest.mark.slow
@needs_sample
def test_cli_ingest_with_dask_local_commits_what_one_process_does(tmp_path):
    from tasks.ingest.step import ingest

    logs = VEHICLES[:3]
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    r = subprocess.run([sys.executable, "-m", "equicycle", "ingest", *map(str, logs), "--profile", str(PROFILE),
                        "--warehouse", str(tmp_path / "wh"), "--dask", "local", "--json"],
                       capture_output=True, text=True, cwd=REPO, env=env, timeout=180)
    assert r.returncode == 0, r.stderr[-2000:]
    got = json.loads(r.stdout)
    ref = ingest(logs, PROFILE, tmp_path / "ref", progress=False)
    assert [d for f in got["ingested"] for d in f["drive_ids"]] == ref.drive_ids
    assert got["table_version"] == 0


@pytest.mark.slow
@needs_sample
def test_refresh_flow_on_dask_equals_the_one_process_refresh(prefect_harness, tmp_path, cluster):
    from flows.refresh import refresh_fleet_db
    from tasks.categorise.tpm_store import load_tpm
    from tasks.ingest.warehouse import Warehouse

    land = tmp_path / "landing"
    (land / "profiles").mkdir(parents=True)
    shutil.copy(PROFILE, land / "profiles" / "cmap.yaml")
    for v in VEHICLES[:3]:
        shutil.copytree(v, land / "cmap" / v.name)
    runs = {}
    for kind, dask in (("one", None), ("dask", cluster)):
        runs[kind] = refresh_fleet_db(landing=str(land), warehouse=str(tmp_path / kind), dask=dask,
                                      report_dir=str(tmp_path / f"r-{kind}"))
    a, b = Warehouse(tmp_path / "one"), Warehouse(tmp_path / "dask")
    assert a.drives()["drive_id"].to_pylist() == b.drives()["drive_id"].to_pylist()
    assert a.samples().drop_columns(["ingest_id"]).equals(b.samples().drop_columns(["ingest_id"]))
    built = {t["category"]: t["tpm_id"] for t in runs["one"]["tpms"] if t["action"] == "built"}
    assert built and built == {t["category"]: t["tpm_id"] for t in runs["dask"]["tpms"] if t["action"] == "built"}
    for tid in built.values():
        assert load_tpm(a, tid).equals(load_tpm(b, tid), meta=True)
