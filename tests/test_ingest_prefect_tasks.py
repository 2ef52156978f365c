"""The ingest Prefect tasks return small dicts / versions / paths (called through .fn, no server)."""

from __future__ import annotations

import json
from pathlib import Path

from tasks.ingest.prefect_tasks import dataset_version_task, export_drive_task, ingest_task

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "data" / "sample"


def test_ingest_task_returns_ids_counts_and_version(tmp_path):
    wh = str(tmp_path / "wh")
    out = ingest_task.fn([str(SAMPLE / "ros" / "robot_localization_test1_husky.bag")],
                         str(SAMPLE / "profiles" / "husky_bag_odom.yaml"), wh)
    json.dumps(out, default=str)  # small and serialisable
    assert out["table_version"] == 0 and out["n_drives"] == 1 and out["n_samples"] > 300
    assert dataset_version_task.fn(wh) == 0
    did = out["ingested"][0]["drive_ids"][0]
    p = export_drive_task.fn(did, str(tmp_path / "d.parquet"), wh)
    assert Path(p).is_file()
