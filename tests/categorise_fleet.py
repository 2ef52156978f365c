"""The CMAP sample fleet as drives, for the categorise/TPM tests (no ingest stage needed).

Day files ``cmap_subset/<household>_<vehicle>/<date>.csv`` (``timestamp,cycle_sec,timestep,
speed_mph,accel_meters_ps``, 1 Hz with gaps) are split into drives at every ``timestep > 1`` gap
and committed to a real :class:`tasks.ingest.warehouse.Warehouse` with ``commit_ingest``.
The files are Apache-2.0 but are read from ``../shared/data`` in place (never copied).
"""

from __future__ import annotations

import hashlib
from datetime import date
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa

MPH = 0.44704
SHARED = Path(__file__).resolve().parents[1].parent / "shared"
CMAP = SHARED / "data" / "real_world" / "cmap_subset"


def cmap_day_files() -> list[Path]:
    return sorted(CMAP.glob("*/*-*-*.csv"))


def split_day(path: Path) -> list[np.ndarray]:
    """Speed traces [m/s] of one day file, split at ``timestep > 1`` gaps (drives of ≥ 2 samples)."""
    df = pd.read_csv(path)
    v = np.clip(df["speed_mph"].to_numpy(dtype=float) * MPH, 0.0, None)
    gap = df["timestep"].to_numpy() > 1
    starts = np.flatnonzero(np.r_[True, gap[1:]])
    ends = np.r_[starts[1:], len(v)]
    return [v[s:e] for s, e in zip(starts, ends) if e - s >= 2]


def cmap_drives(files: list[Path] | None = None) -> list[tuple[str, str, np.ndarray, dict]]:
    """(drive_id, vehicle_id, speed_mps, tags) for every drive of ``files`` (default: all)."""
    out = []
    for f in files or cmap_day_files():
        sha = hashlib.sha256(f.read_bytes()).hexdigest()
        weekday = date.fromisoformat(f.stem).strftime("%a").lower()
        for n, v in enumerate(split_day(f)):
            out.append((f"{sha[:16]}-{n:04d}", f.parent.name, v, {"region": "chicago", "weekday": weekday,
                                                                  "household": f.parent.name.split("_")[0]}))
    return out


def commit_drives(wh, drives, ingest_id: str) -> int:
    """Commit ``drives`` (from :func:`cmap_drives`) as one ingest run; returns the dataset version."""
    import json

    from tasks.ingest.warehouse import utcnow

    now = utcnow()
    ids, vids, vs, tags = zip(*drives)
    n = np.array([len(v) for v in vs])
    samples = pa.table({
        "drive_id": np.repeat(np.array(ids, dtype=object), n).tolist(),
        "ingest_id": [ingest_id] * int(n.sum()),
        "k": pa.array(np.concatenate([np.arange(k) for k in n]).astype(np.int32)),
        "t_s": np.concatenate([np.arange(k, dtype=float) for k in n]),
        "speed_mps": np.concatenate(vs),
    })
    dr = pa.table({
        "drive_id": list(ids), "vehicle_id": list(vids), "source_file": [f"cmap/{i}" for i in ids],
        "source_sha256": [i.split("-")[0] for i in ids], "source_format": ["csv"] * len(ids),
        "duration_s": (n - 1).astype(float), "distance_m": [float(v.sum()) for v in vs],
        "max_speed_mps": [float(v.max()) for v in vs],
        "mean_pos_speed_mps": [float(v[v > 0].mean()) if (v > 0).any() else 0.0 for v in vs],
        "n_samples": n.astype(np.int64), "tags": [json.dumps(t, sort_keys=True) for t in tags],
        "ingest_id": [ingest_id] * len(ids),
        "ingested_at": pa.array([now] * len(ids), pa.timestamp("us", tz="UTC")),
    })
    return wh.commit_ingest(samples, dr, meta={"ingest_id": ingest_id})
