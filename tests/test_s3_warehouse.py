"""A warehouse on an S3-compatible object store: moto's server on loopback, started by the tests,
through the same deltalake and pyarrow clients production uses (endpoint and credentials from the
environment, as documented in docs/orchestration.md). The results must equal a local warehouse's."""

from __future__ import annotations

import json
import logging
import os
from pathlib import Path

import numpy as np
import pytest

from equicycle.paths import SAMPLE_DIR

moto_server = pytest.importorskip("moto.server")

PROFILE = SAMPLE_DIR / "profiles" / "cmap.yaml"
#: the whole sample fleet (22 vehicles, 48 day files)
FLEET = sorted(p for p in (SAMPLE_DIR / "cmap").iterdir() if p.is_dir())
BUCKET = "equicycle-test"


@pytest.fixture(scope="module")
def s3(tmp_path_factory):
    """A moto S3 server on 127.0.0.1 with one bucket; the AWS_* environment points at it."""
    import boto3

    logging.getLogger("werkzeug").setLevel(logging.ERROR)
    srv = moto_server.ThreadedMotoServer(ip_address="127.0.0.1", port=0, verbose=False)
    srv.start()
    host, port = srv.get_host_and_port()
    env = {"AWS_ACCESS_KEY_ID": "testing", "AWS_SECRET_ACCESS_KEY": "testing", "AWS_REGION": "us-east-1",
           "AWS_DEFAULT_REGION": "us-east-1", "AWS_ENDPOINT_URL": f"http://{host}:{port}", "AWS_ALLOW_HTTP": "true",
           "AWS_CONDITIONAL_PUT": "etag"}
    old = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        boto3.client("s3").create_bucket(Bucket=BUCKET)
        yield f"s3://{BUCKET}"
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
        srv.stop()


@pytest.fixture(scope="module")
def both(s3, tmp_path_factory):
    """The same files ingested and categorised into an S3 warehouse and a local one."""
    from tasks.categorise import categorise_and_store, compute_drive_stats
    from tasks.ingest.step import ingest
    from tasks.ingest.warehouse import Warehouse

    out = {}
    for kind, root in (("s3", f"{s3}/fleet"), ("local", str(tmp_path_factory.mktemp("local") / "wh"))):
        res = ingest(FLEET, PROFILE, root, progress=False)
        wh = Warehouse(root)
        compute_drive_stats(wh, "paper-d")
        out[kind] = {"wh": wh, "ingest": res, "categories": categorise_and_store(wh, None, None, "paper-d")}
    return out


def test_ingest_and_categories_on_s3_equal_the_local_warehouse(both):
    s3, local = both["s3"], both["local"]
    assert s3["ingest"].table_version == local["ingest"].table_version == 0
    assert sorted(s3["ingest"].drive_ids) == sorted(local["ingest"].drive_ids)
    a = s3["wh"].drives().sort_by("drive_id").drop_columns(["ingested_at", "ingest_id", "source_file"])
    b = local["wh"].drives().sort_by("drive_id").drop_columns(["ingested_at", "ingest_id", "source_file"])
    assert a.equals(b)
    counts = {c["category"]: c["n_drives"] for c in s3["categories"]["categories"]}
    assert counts == {c["category"]: c["n_drives"] for c in local["categories"]["categories"]}
    assert counts["urban"] > 0


def test_tpms_live_in_the_object_store_and_equal_the_local_ones(both):
    import pyarrow.fs as pafs

    from tasks.categorise.tpm_store import get_or_build_tpm, load_tpm, tpm_path

    t_s3 = get_or_build_tpm(both["s3"]["wh"], "urban")
    t_local = get_or_build_tpm(both["local"]["wh"], "urban")
    assert t_s3.meta["tpm_id"] == t_local.meta["tpm_id"] and not t_s3.meta["reused"]
    np.testing.assert_array_equal(t_s3.counts, t_local.counts)
    np.testing.assert_array_equal(t_s3.indices, t_local.indices)
    where = tpm_path(both["s3"]["wh"], t_s3.meta["tpm_id"])
    assert where.startswith("s3://")
    fs, key = pafs.FileSystem.from_uri(where)
    assert fs.get_file_info(key).type == pafs.FileType.File  # in the bucket, beside the tables
    again = get_or_build_tpm(both["s3"]["wh"], "urban")
    assert again.meta["reused"]
    np.testing.assert_array_equal(load_tpm(both["s3"]["wh"], t_s3.meta["tpm_id"]).counts, t_local.counts)


@pytest.mark.slow
def test_a_dask_ingest_and_tpm_count_into_s3_equal_the_one_process_local_ones(both, s3):
    """Two worker processes (they inherit the moto endpoint and credentials) read the files and, for
    the TPM, the samples from the bucket; the driver commits to the bucket."""
    import hashlib

    from distributed import LocalCluster

    from tasks.categorise import compute_drive_stats
    from tasks.categorise.tpm_store import get_or_build_tpm
    from tasks.ingest.export import export_drive
    from tasks.ingest.step import ingest
    from tasks.ingest.warehouse import Warehouse

    root = f"{s3}/dask"
    local = both["local"]
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        res = ingest(FLEET, PROFILE, root, progress=False, dask=cluster.scheduler_address)
        wh = Warehouse(root)
        assert res.drive_ids == local["ingest"].drive_ids and res.table_version == 0
        drop = ["ingested_at", "ingest_id", "source_file"]
        assert wh.drives().drop_columns(drop).equals(local["wh"].drives().drop_columns(drop))
        assert wh.samples().drop_columns(["ingest_id"]).equals(local["wh"].samples().drop_columns(["ingest_id"]))
        compute_drive_stats(wh, "paper-d")
        t_dask = get_or_build_tpm(wh, "mixed", dask=cluster.scheduler_address)
    t_local = get_or_build_tpm(local["wh"], "mixed")
    t_dask.meta.pop("reused"), t_local.meta.pop("reused")
    assert t_dask.equals(t_local, meta=True)
    for d in res.drive_ids[::100]:
        a, _ = export_drive(d, Path(str(both["local"]["wh"].root) + "-x") / f"{d}.csv", local["wh"])
        b, _ = export_drive(d, Path(str(both["local"]["wh"].root) + "-y") / f"{d}.csv", wh)
        assert hashlib.sha256(a.read_bytes()).digest() == hashlib.sha256(b.read_bytes()).digest()


@pytest.mark.slow
def test_the_example_order_on_the_s3_warehouse_delivers_the_same_cycles_as_on_the_local_one(both, prefect_harness,
                                                                                           tmp_path):
    from equicycle.paths import DATA_DIR
    from flows.order import cycle_order

    order = json.loads((DATA_DIR / "orders" / "example-urban-nedc.json").read_text()) | {"dataset_version": 0}
    sha = {}
    for kind in ("s3", "local"):
        res = cycle_order(order, warehouse=both[kind]["wh"].root, out=str(tmp_path / kind))
        assert res["passed"] is True and len(res["cycles"]) == 3
        files = sorted(Path(res["out_dir"], "cycles").glob("*.parquet"))
        sha[kind] = [__import__("hashlib").sha256(f.read_bytes()).hexdigest() for f in files]
    assert sha["s3"] == sha["local"] and sha["s3"]


@pytest.mark.slow
def test_a_refresh_into_an_s3_warehouse_equals_the_local_ingest_and_a_second_one_adds_nothing(both, s3,
                                                                                             prefect_harness,
                                                                                             tmp_path):
    from flows.refresh import refresh_fleet_db
    from tasks.ingest.warehouse import Warehouse

    sources = [{"profile": str(PROFILE), "paths": [str(p) for p in FLEET]}]
    root = f"{s3}/refreshed"
    first = refresh_fleet_db(sources=sources, warehouse=root, report_dir=str(tmp_path / "r1"))
    assert first["version_before"] is None and first["version_after"] == 0
    assert {t["category"] for t in first["tpms"] if t["action"] == "built"} >= {"urban"}
    ids = sorted(Warehouse(root).drives(columns=["drive_id"])["drive_id"].to_pylist())
    assert ids == sorted(both["local"]["ingest"].drive_ids)
    second = refresh_fleet_db(sources=sources, warehouse=root, report_dir=f"{root}/reports")  # in the bucket too
    assert second["n_new"] == 0 and second["version_after"] == 0 and not second["new_version"]
    import pyarrow.fs as pafs

    fs, key = pafs.FileSystem.from_uri(second["report"]["markdown"])
    with fs.open_input_stream(key) as f:
        assert f.read().decode().startswith("# Fleet DB refresh")


_INGEST = """
import json, os, sys, time
from pathlib import Path
sys.path.insert(0, {root!r})
from tasks.ingest import warehouse
real = warehouse.Warehouse._append_samples
def append_samples(self, samples, meta):  # every writer reaches its dataset commit at the same moment
    out = real(self, samples, meta)
    barrier = Path({barrier!r})
    (barrier / str(os.getpid())).touch()
    deadline = time.monotonic() + 60
    while len(list(barrier.iterdir())) < {writers} and time.monotonic() < deadline:
        time.sleep(0.01)
    return out
warehouse.Warehouse._append_samples = append_samples
from tasks.ingest.step import ingest
r = ingest(sys.argv[2:], {profile!r}, sys.argv[1], progress=False)
print(json.dumps({{"ingested": [x["sha256"] for x in r.ingested], "taken": [d["sha256"] for d in r.duplicates],
                  "version": r.table_version}}))
"""


def _concurrent_ingests(root: str, batches: list[list[str]], tmp: Path) -> list[dict]:
    import json
    import subprocess
    import sys

    script = tmp / "ingest.py"
    barrier = tmp / f"barrier-{abs(hash(root))}"
    barrier.mkdir()
    script.write_text(_INGEST.format(root=str(Path(__file__).resolve().parents[1]), profile=str(PROFILE),
                                     barrier=str(barrier), writers=len(batches)))
    procs = [subprocess.Popen([sys.executable, str(script), root, *b], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True) for b in batches]
    out = []
    for p in procs:
        so, se = p.communicate(timeout=300)
        assert p.returncode == 0, se[-2000:]
        out.append(json.loads(so.strip().splitlines()[-1]))
    return out


@pytest.mark.slow
@pytest.mark.parametrize("writers,trials", [(2, 5), (4, 1)])
def test_concurrent_overlapping_ingests_into_s3_record_each_file_once(s3, writers, trials, tmp_path):
    """Every writer ingests an overlapping set of day files, and all reach their dataset commit at the
    same moment (a barrier after their samples commit, past every pre-commit check): only Delta's own
    conflict detection stands between them and duplicates. Each file ends up exactly once — its
    drives once, its samples readable once — and a losing writer reports what was already taken."""
    from tasks.ingest.warehouse import Warehouse

    days = sorted(str(p) for v in FLEET[:2] for p in sorted(v.glob("2007-*.csv.zst")))  # two vehicles: quick
    for trial in range(trials):
        root = f"{s3}/concurrent-{writers}-{trial}"
        batches = [days[i::2] + days[:2] for i in range(writers)]  # the first two days in every batch
        reports = _concurrent_ingests(root, [sorted(set(b)) for b in batches], tmp_path)
        wh = Warehouse(root)
        d = wh.drives(columns=["drive_id", "source_sha256"])
        ids = d["drive_id"].to_pylist()
        assert len(ids) == len(set(ids)), f"trial {trial}: a drive committed twice"
        shas = [r for rep in reports for r in rep["ingested"]]
        assert len(shas) == len(set(shas)), f"trial {trial}: a file reported ingested by two writers"
        files = wh.files()["sha256"].to_pylist()
        assert len(files) == len(set(files)) and set(files) == set(d["source_sha256"].to_pylist()) | set(shas)
        speeds = dict(wh.iter_drive_speeds())
        assert set(speeds) == set(ids)  # every drive's samples once (the losers' samples are orphans)
        assert sum(len(rep["taken"]) for rep in reports) >= writers - 1  # the shared days: taken by the losers
