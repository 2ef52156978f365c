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

Grade (issue 16): a drive with a road grade (samples ``grade_frac``, :mod:`tasks.ingest.grade`)
is measured on its slope (``measure(..., grade=)``: the traction set sees the grade, the MTF gains
its grade part ``mtf_grade_n`` = m δ, included in ``mtf_total_n``) and gets the grade columns of
:data:`schemas.stats.GRADE_STAT_COLUMNS` (elevation gain and loss, gain per 100 km, mean / max /
min grade, δ). A flat drive's row is the flat one, number for number, with those columns null. A
``drive_stats`` table written before the grade columns existed gains them (Delta ``ADD COLUMNS``)
at its next append; its older rows read as null (their drives were flat: their samples had no
grade).
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Iterable, Iterator
from datetime import UTC, datetime
from typing import Any

import numpy as np
import numpy.typing as npt
import pyarrow as pa
import pyarrow.compute as pc

from equicycle.errors import CycleError, WarehouseError
from schemas.stats import DRIVE_STATS_SCHEMA, GRADE_STAT_COLUMNS, STAT_COLUMNS
from tasks.categorise.store import append_table, open_table, read_table, table_version
from tasks.grade import grade_statistics
from tasks.measures import measure, statistics
from tasks.vehicle import Vehicle, load_vehicle

TABLE = "drive_stats"

#: drive_stats columns that depend on the vehicle parameters (the rest depend on the speed trace only)
VEHICLE_DEPENDENT = frozenset(STAT_COLUMNS[k][0] for k in (
    "alpha", "beta", "gamma", "mtf_air_n", "mtf_roll_n", "mtf_m_n", "mtf_total_n", "p_avg_w", "p_max_w",
    "e_recup_j", "traction_share", "idle_samples", "delta", "mtf_grade_n"))


def vehicle_hash(veh: Vehicle) -> str:
    """sha256[:16] of the vehicle's parameters (its name excluded)."""
    d = {k: v for k, v in veh.to_dict().items() if k != "name"}
    return hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()[:16]


def drive_stat_values(veh: Vehicle, v: npt.ArrayLike, dt_s: float = 1.0, where: str = "drive",
                      grade: npt.ArrayLike | None = None) -> dict[str, Any]:
    """Every measure and statistic of one drive [m/s], keyed by drive_stats column name.

    ``grade``: the drive's road grade per sample [-], or None (flat: the grade columns are None).
    Adds ``n_samples`` and ``measures_ok``. Raises :class:`CycleError` on NaN/negative speeds.
    """
    v = np.asarray(v, dtype=float)
    g = None if grade is None else np.asarray(grade, dtype=float)
    try:
        m = measure(veh, v, dt_s, where=where) if g is None else measure(veh, v, dt_s, where=where, grade=g)
        ok = True
    except CycleError:
        if v.size == 0 or not np.all(np.isfinite(v)) or np.any(v < 0):
            raise
        m = {k: float("nan") for k in STAT_COLUMNS if k not in GRADE_STAT_COLUMNS}  # never moves: MTF undefined
        m.update({k: val.item() if hasattr(val, "item") else val for k, val in statistics(v, dt_s).items()})
        m["traction_share"] = 0.0
        m["idle_samples"] = int(v.size)
        if g is not None:  # standing on a slope: no elevation change; δ undefined as the MTF
            m.update({k: float(np.asarray(x)) for k, x in grade_statistics(v, dt_s, g).items()})
            m.update(delta=float("nan"), mtf_grade_n=float("nan"))
        ok = False
    # a flat drive has no grade measures: those columns are None (null)
    out: dict[str, Any] = {col: m.get(key) for key, (col, _, _, _) in STAT_COLUMNS.items()}
    out["stops"] = int(out["stops"])
    out["idle_samples"] = int(out["idle_samples"])
    out["n_samples"] = int(v.size)
    out["measures_ok"] = ok
    return out


def stats_rows(veh: Vehicle, drives: Iterable[tuple[Any, ...]], dataset_version: int,
               dt_s: float = 1.0) -> pa.Table:
    """drive_stats rows for ``(drive_id, ingest_id, speed_mps[, grade_frac or None])`` tuples (pure; no I/O)."""
    now = datetime.now(UTC)
    vh = vehicle_hash(veh)
    rows = []
    for drive_id, ingest_id, v, *rest in drives:
        grade = rest[0] if rest else None
        r = drive_stat_values(veh, v, dt_s, where=f"drive {drive_id}", grade=grade)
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
    traces = _traces(wh, dv, sorted(todo))
    if progress is not None:
        traces = _reporting(traces, len(todo), progress)
    tab = stats_rows(veh, ((d, todo[d], v, g) for d, v, g in traces), dv)
    _add_missing_columns(wh)
    ver = append_table(wh, TABLE, tab, DRIVE_STATS_SCHEMA,
                       meta={"equicycle.dataset_version": str(dv), "equicycle.vehicle_hash": vh})
    return {"version": ver, "n_new": tab.num_rows, **out}


#: drives whose samples are read at a time when their statistics are computed (bounded memory)
DRIVES_PER_READ = 5000


def _traces(wh: Any, dv: int, ids: list[str]) -> Iterator[tuple[str, Any, Any]]:
    """(drive_id, speed_mps, grade_frac or None) of ``ids`` at dataset version ``dv``, read
    :data:`DRIVES_PER_READ` drives at a time (a fleet's first refresh holds one read in memory, not all)."""
    if hasattr(wh, "stream_drives"):  # one pass over the samples, a file at a time
        for d, c in wh.stream_drives(dv, ids, columns=("speed_mps", "grade_frac")):
            g = c["grade_frac"]
            yield d, c["speed_mps"], (g if np.isfinite(g).all() else None)
        return
    for k in range(0, len(ids), DRIVES_PER_READ):
        part = ids[k:k + DRIVES_PER_READ]
        if hasattr(wh, "iter_drive_grades"):
            yield from wh.iter_drive_grades(dv, drive_ids=part)
        else:  # a warehouse without grades: every drive is flat
            yield from ((d, v, None) for d, v in wh.iter_drive_speeds(dv, drive_ids=part))


def _add_missing_columns(wh: Any) -> None:
    """Give a drive_stats table written before some columns existed (the grade's) those columns, as
    nullable, by a Delta ``ADD COLUMNS`` commit: the append that follows then matches its schema.
    Rows written before read as null there."""
    dt = open_table(wh, TABLE)
    if dt is None:
        return
    from deltalake import CommitProperties, Field

    have = {f.name for f in dt.schema().fields}
    missing = [Field.from_arrow(f) for f in DRIVE_STATS_SCHEMA if f.name not in have]
    if missing:
        try:
            dt.alter.add_columns(missing, commit_properties=CommitProperties(
                custom_metadata={"equicycle.operation": "add_columns"}))
        except Exception as e:  # noqa: BLE001 - a concurrent run added them first: fine if they are there now
            dt2 = open_table(wh, TABLE)
            if dt2 is None or any(f.name not in {x.name for x in dt2.schema().fields} for f in missing):
                raise WarehouseError(f"warehouse {wh.root}: cannot add the columns "
                                     f"{[f.name for f in missing]} to table {TABLE}: {e}", table=TABLE) from None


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
    tab = _with_all_columns(read_table(wh, TABLE, DRIVE_STATS_SCHEMA))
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


def _with_all_columns(tab: pa.Table) -> pa.Table:
    """``tab`` in the column order of DRIVE_STATS_SCHEMA, with null columns for those an older table
    lacks (the grade columns of rows written before them)."""
    if all(n in tab.column_names for n in DRIVE_STATS_SCHEMA.names):
        return tab
    cols = [tab[f.name] if f.name in tab.column_names else pa.nulls(tab.num_rows, f.type) for f in DRIVE_STATS_SCHEMA]
    return pa.Table.from_arrays(cols, names=DRIVE_STATS_SCHEMA.names)
