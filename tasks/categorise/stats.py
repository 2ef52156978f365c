"""Drive statistics table: every statistic and measure of every drive, for a reference vehicle.

The Delta table ``wh.table_path("drive_stats")`` (schema :data:`schemas.stats.DRIVE_STATS_SCHEMA`)
has one row per (drive_id, ingest_id, vehicle_hash). Keying on the ingest as well as the drive
means a drive re-ingested with other samples gets fresh statistics, and a pinned older dataset
version finds exactly the rows of the samples it sees.

:func:`compute_drive_stats` is incremental: it computes only drives of the dataset version whose
(drive_id, ingest_id) has no row yet for that vehicle, and a run with nothing new writes no new
table version.

A drive that never moves (distance 0) has its descriptive statistics filled and the MTF/power
measures set to NaN with ``measures_ok = false`` (α, β, γ are undefined for x_tot = 0).
"""

from __future__ import annotations

import hashlib
import json
from datetime import datetime, timezone
from typing import Any, Callable, Iterable, Iterator

import numpy as np
import numpy.typing as npt
import pyarrow as pa
import pyarrow.compute as pc

from equicycle.errors import CycleError, WarehouseError
from schemas.stats import DRIVE_STATS_SCHEMA, STAT_COLUMNS
from tasks.categorise.store import append_table, read_table, table_version
from tasks.measures import measure, statistics
from tasks.vehicle import Vehicle, load_vehicle

TABLE = "drive_stats"

#: drive_stats columns that depend on the vehicle parameters (the rest depend on the speed trace only)
VEHICLE_DEPENDENT = frozenset(STAT_COLUMNS[k][0] for k in (
    "alpha", "beta", "gamma", "mtf_air_n", "mtf_roll_n", "mtf_m_n", "mtf_total_n", "p_avg_w", "p_max_w",
    "e_recup_j", "traction_share", "idle_samples"))


def vehicle_hash(veh: Vehicle) -> str:
    """sha256[:16] of the vehicle's parameters (its name excluded)."""
    d = {k: v for k, v in veh.to_dict().items() if k != "name"}
    return hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()[:16]


def drive_stat_values(veh: Vehicle, v: npt.ArrayLike, dt_s: float = 1.0, where: str = "drive") -> dict[str, Any]:
    """Every measure and statistic of one drive [m/s], keyed by drive_stats column name.

    Adds ``n_samples`` and ``measures_ok``. Raises :class:`CycleError` on NaN/negative speeds.
    """
    v = np.asarray(v, dtype=float)
    try:
        m = measure(veh, v, dt_s, where=where)
        ok = True
    except CycleError:
        if v.size == 0 or not np.all(np.isfinite(v)) or np.any(v < 0):
            raise
        m = {k: float("nan") for k in STAT_COLUMNS}  # never moves: MTF undefined
        m.update({k: val.item() if hasattr(val, "item") else val for k, val in statistics(v, dt_s).items()})
        m["traction_share"] = 0.0
        m["idle_samples"] = int(v.size)
        ok = False
    out: dict[str, Any] = {col: m[key] for key, (col, _, _, _) in STAT_COLUMNS.items()}
    out["stops"] = int(out["stops"])
    out["idle_samples"] = int(out["idle_samples"])
    out["n_samples"] = int(v.size)
    out["measures_ok"] = ok
    return out


def stats_rows(veh: Vehicle, drives: Iterable[tuple[str, str, np.ndarray]], dataset_version: int,
               dt_s: float = 1.0) -> pa.Table:
    """drive_stats rows for ``(drive_id, ingest_id, speed_mps)`` triples (pure; no I/O)."""
    now = datetime.now(timezone.utc)
    vh = vehicle_hash(veh)
    rows = []
    for drive_id, ingest_id, v in drives:
        r = drive_stat_values(veh, v, dt_s, where=f"drive {drive_id}")
        r.update(drive_id=drive_id, ingest_id=ingest_id, vehicle=veh.name, vehicle_hash=vh,
                 dataset_version=int(dataset_version), computed_at=now)
        rows.append(r)
    return pa.Table.from_pylist(rows, schema=DRIVE_STATS_SCHEMA)


def _dataset_version(wh: Any, version: int | None) -> int:
    dv = wh.version() if version is None else int(version)
    if dv is None:
        raise WarehouseError(f"warehouse {wh.root} is empty: there are no drives to compute statistics for; "
                             "run `equicycle ingest` first", where=str(wh.root))
    return dv


def _existing_keys(wh: Any, vh: str) -> set[tuple[str, str]]:
    tab = read_table(wh, TABLE, DRIVE_STATS_SCHEMA, columns=["drive_id", "ingest_id", "vehicle_hash"])
    tab = tab.filter(pc.equal(tab["vehicle_hash"], vh))
    return set(zip(tab["drive_id"].to_pylist(), tab["ingest_id"].to_pylist()))


def compute_drive_stats(wh: Any, vehicle: str | Vehicle = "paper-d", version: int | None = None,
                        progress: Callable[[int, int], None] | None = None) -> dict[str, Any]:
    """Compute statistics of the drives of dataset ``version`` (default: current) that have none yet.

    Returns ``{"version": drive_stats table version, "n_new": drives computed now,
    "dataset_version", "n_drives", "vehicle", "vehicle_hash"}``. A run with nothing new
    writes nothing (the table version is unchanged).
    """
    veh = load_vehicle(vehicle)
    vh = vehicle_hash(veh)
    dv = _dataset_version(wh, version)
    drives = wh.drives(dv, columns=["drive_id", "ingest_id"])
    have = _existing_keys(wh, vh)
    pairs = list(zip(drives["drive_id"].to_pylist(), drives["ingest_id"].to_pylist()))
    todo = {d: i for d, i in pairs if (d, i) not in have}
    out = {"dataset_version": dv, "n_drives": len(pairs), "vehicle": veh.name, "vehicle_hash": vh}
    if not todo:
        return {"version": table_version(wh, TABLE), "n_new": 0, **out}
    speeds = wh.iter_drive_speeds(dv, drive_ids=sorted(todo))
    if progress is not None:
        speeds = _reporting(speeds, len(todo), progress)
    tab = stats_rows(veh, ((d, todo[d], v) for d, v in speeds), dv)
    ver = append_table(wh, TABLE, tab, DRIVE_STATS_SCHEMA,
                       meta={"equicycle.dataset_version": str(dv), "equicycle.vehicle_hash": vh})
    return {"version": ver, "n_new": tab.num_rows, **out}


def _reporting(items: Iterable[Any], total: int, progress: Callable[[int, int], None]) -> Iterator[Any]:
    """Yield ``items``, calling ``progress(done, total)`` before the first and after each."""
    progress(0, total)
    for i, x in enumerate(items, 1):
        yield x
        progress(i, total)


def drive_stats_table(wh: Any, version: int | None = None, vehicle: str | Vehicle = "paper-d",
                      compute_missing: bool = True, progress: Callable[[int, int], None] | None = None) -> pa.Table:
    """drive_stats rows of exactly the drives of dataset ``version`` (matching drive_id and ingest_id).

    With ``compute_missing`` the missing rows are computed first (incrementally).
    """
    veh = load_vehicle(vehicle)
    vh = vehicle_hash(veh)
    dv = _dataset_version(wh, version)
    if compute_missing:
        compute_drive_stats(wh, veh, dv, progress=progress)
    drives = wh.drives(dv, columns=["drive_id", "ingest_id"])
    tab = read_table(wh, TABLE, DRIVE_STATS_SCHEMA)
    tab = tab.filter(pc.equal(tab["vehicle_hash"], vh))
    key = pc.binary_join_element_wise(tab["drive_id"], tab["ingest_id"], "\x1f")
    want = pc.binary_join_element_wise(drives["drive_id"], drives["ingest_id"], "\x1f")
    tab = tab.filter(pc.is_in(key, value_set=want))
    # one row per drive (a concurrent double computation could append twice; rows are identical)
    tab = tab.sort_by([("drive_id", "ascending"), ("computed_at", "ascending")])
    ids = tab["drive_id"].to_numpy(zero_copy_only=False)
    if ids.size:
        first = np.r_[True, ids[1:] != ids[:-1]]
        tab = tab.filter(pa.array(first))
    return tab
