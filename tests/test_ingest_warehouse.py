"""Warehouse contract: versions, visibility of committed samples only, pinning, history."""

from __future__ import annotations

import pickle

import numpy as np
import pyarrow as pa
import pytest

from equicycle.errors import WarehouseError
from tasks.ingest.warehouse import Warehouse, utcnow


def _batch(drive_ids: list[str], ingest_id: str, n: int = 5, v0: float = 0.0) -> tuple[pa.Table, pa.Table]:
    now = utcnow()
    m = len(drive_ids)
    samples = pa.table({
        "drive_id": [d for d in drive_ids for _ in range(n)],
        "ingest_id": [ingest_id] * (n * m),
        "k": pa.array(list(range(n)) * m, pa.int32()),
        "t_s": np.tile(np.arange(n, dtype=float), m),
        "speed_mps": np.tile(v0 + np.arange(n, dtype=float), m),
    })
    drives = pa.table({
        "drive_id": drive_ids, "vehicle_id": ["veh"] * m, "source_file": ["f.csv"] * m,
        "source_sha256": [d.split("-")[0] for d in drive_ids], "source_format": ["csv"] * m,
        "duration_s": [n - 1.0] * m, "distance_m": [10.0] * m, "max_speed_mps": [n - 1.0] * m,
        "mean_pos_speed_mps": [2.5] * m, "n_samples": [n] * m, "ingest_id": [ingest_id] * m,
        "ingested_at": pa.array([now] * m, pa.timestamp("us", tz="UTC")),
    })
    return samples, drives


def test_empty_warehouse_has_no_version_and_empty_tables(tmp_path):
    wh = Warehouse(tmp_path / "wh")
    assert wh.version() is None
    assert wh.drives().num_rows == 0
    assert wh.samples().num_rows == 0
    assert list(wh.iter_drive_speeds()) == []
    assert wh.history() == []
    with pytest.raises(WarehouseError, match="no dataset version 3"):
        wh.drives(version=3)


def test_orphan_samples_are_invisible_and_pinned_versions_return_older_data(tmp_path):
    wh = Warehouse(tmp_path / "wh")
    s, d = _batch(["aaa-0000", "aaa-0001"], "i1")
    assert wh.commit_ingest(s, d, meta={"ingest_id": "i1"}) == 0
    # samples appended, then "killed" before the drives commit
    s2, _ = _batch(["bbb-0000"], "i2", v0=100.0)
    wh._append_samples(s2, {})
    assert wh.version() == 0
    assert wh.samples().num_rows == 10
    # the same drive re-ingested by a later run: only the committed ingest's samples are seen
    s3, d3 = _batch(["bbb-0000"], "i3", v0=1.0)
    assert wh.commit_ingest(s3, d3, meta={"ingest_id": "i3"}) == 1
    speeds = dict(wh.iter_drive_speeds())
    assert sorted(speeds) == ["aaa-0000", "aaa-0001", "bbb-0000"]
    np.testing.assert_array_equal(speeds["bbb-0000"], [1.0, 2.0, 3.0, 4.0, 5.0])
    assert wh.samples(version=0).num_rows == 10
    assert wh.drives(version=0)["drive_id"].to_pylist() == ["aaa-0000", "aaa-0001"]
    assert wh.samples(drive_ids=["aaa-0001"], columns=["speed_mps"]).column_names == ["drive_id", "k", "speed_mps"]
    h = wh.history()
    assert [e["version"] for e in h] == [1, 0]
    assert h[0]["ingest_id"] == "i3" and h[0]["samples_version"] == 2
    assert wh.known_sha256() == {"aaa", "bbb"}


def test_warehouse_is_picklable_and_table_path_stays_under_root(tmp_path):
    wh = Warehouse(tmp_path / "wh")
    assert pickle.loads(pickle.dumps(wh)).root == wh.root
    assert wh.table_path("drive_stats") == f"{wh.root}/drive_stats"
    with pytest.raises(WarehouseError):
        wh.table_path("../x")


def test_default_warehouse_comes_from_the_environment(tmp_path, monkeypatch):
    monkeypatch.setenv("EQUICYCLE_WAREHOUSE", str(tmp_path / "envwh"))
    assert Warehouse().root == str((tmp_path / "envwh").resolve())
