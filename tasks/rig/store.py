"""Rig runs in the warehouse: versioned Delta tables ``rig_runs`` and ``rig_traces``.

Both live under the warehouse root (:meth:`tasks.ingest.warehouse.Warehouse.table_path`):

``rig_traces``  one row per stored sample of every run (:data:`schemas.rig.RIG_TRACE_SCHEMA`)
``rig_runs``    one row per run (:data:`schemas.rig.RIG_RUNS_SCHEMA`), linked to the cycle it ran
                by ``cycle_name`` and ``cycle_sha256`` (sha256 of the speed array and Δt)

The trace is appended first, then the run row; the ``rig_runs`` version is the version of the
rig-run record, and a trace whose run_id is not in ``rig_runs`` is an orphan no reader uses
(a process killed between the two commits leaves the table consistent). Incomplete runs are
stored too, with ``completed=False``, their ``reason`` and ``valid=False`` (fuel, J2951 null).

The road: every trace row has the grade the rig applied (``grade_frac``) and the elevation from
the start (``elevation_m``); every run row the road driven (``road``, JSON) and its
``elevation_gain_m``. Tables written before these columns existed gain them on the next append
(Delta schema merge; their older rows read null), so an existing warehouse keeps working.
The dyno envelope (:mod:`tasks.rig.envelope`) came the same way: trace rows gain ``axle_torque_nm``,
``axle_speed_rpm`` and ``dyno_zone``, run rows ``dyno`` (JSON); older rows read null. So did
``tolerance_band`` (the band ``tolerance_violations`` counts in, :mod:`tasks.rig.trace_band`); older rows
read null and counted in ±2 mph.
"""

from __future__ import annotations

import datetime as _dt
import json
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.compute as pc
from deltalake import DeltaTable, write_deltalake
from deltalake.exceptions import DeltaError, TableNotFoundError

from equicycle.errors import WarehouseError
from equicycle.paths import default_warehouse
from schemas.rig import RIG_RUNS_SCHEMA, RIG_TRACE_SCHEMA
from tasks.rig.base import RigRun

RUNS_TABLE = "rig_runs"
TRACES_TABLE = "rig_traces"


def _root(warehouse: Any) -> Any:
    """A Warehouse object (the ingest stage's), or a plain root path."""
    if warehouse is not None and hasattr(warehouse, "table_path"):
        return warehouse
    try:
        from tasks.ingest.warehouse import Warehouse

        return Warehouse(warehouse)
    except ImportError:  # pragma: no cover - the ingest stage is part of the product
        return str(warehouse or default_warehouse())


def table_uri(warehouse: Any, name: str) -> str:
    wh = _root(warehouse)
    if isinstance(wh, str):
        return f"{wh.rstrip('/')}/{name}"
    return wh.table_path(name)


def _storage_options(warehouse: Any) -> dict | None:
    return getattr(_root(warehouse), "storage_options", None)


def run_row(run: RigRun, metrics: dict[str, Any]) -> pa.Table:
    """The one-row ``rig_runs`` table of a run and its :func:`~tasks.rig.runner.rig_metrics`."""
    started = _dt.datetime.fromisoformat(run.started_at)
    valid = bool(metrics.get("valid"))
    row = {
        "run_id": run.run_id, "cycle_name": run.cycle_name, "cycle_sha256": run.cycle_sha256,
        "vehicle": run.vehicle, "vehicle_params": json.dumps(run.vehicle_params, sort_keys=True, default=str),
        "rig": run.rig, "rig_params": run.params_json(), "completed": run.completed, "reason": run.reason,
        "valid": valid, "dt_s": run.dt_s, "n_samples": len(run),
        "duration_driven_s": float(run.t_s[-1]) if len(run) else 0.0,
        "distance_m": metrics.get("distance_m") if valid else None,
        "fuel_g": metrics.get("fuel_g") if valid else None,
        "fuel_l_per_100km": metrics.get("fuel_l_per_100km") if valid else None,
        "j2951": json.dumps(metrics["j2951"]) if valid else None,
        "tolerance_violations": metrics.get("tolerance_violations") if valid else None,
        "tolerance_band": metrics.get("tolerance_band"),
        "link": json.dumps(run.link, default=str) if run.link is not None else None,
        "started_at": started, "wall_time_s": run.wall_time_s,
        "road": json.dumps(metrics["road"], sort_keys=True) if metrics.get("road") is not None else None,
        "elevation_gain_m": metrics.get("elevation_gain_m"),
        "dyno": json.dumps(metrics["dyno"], sort_keys=True, default=str) if metrics.get("dyno") is not None else None,
    }
    return pa.Table.from_pylist([row], schema=RIG_RUNS_SCHEMA)


def store_run(run: RigRun, warehouse: Any = None, metrics: dict[str, Any] | None = None) -> dict[str, Any]:
    """Append a run (trace, then its row) to the warehouse; ``{"run_id", "version", "table"}``."""
    from tasks.rig.runner import rig_metrics

    existing = read_runs(warehouse)
    if run.run_id in set(existing.column("run_id").to_pylist()):  # idempotent: a run is stored once
        uri = table_uri(warehouse, RUNS_TABLE)
        return {"run_id": run.run_id, "version": int(DeltaTable(uri, storage_options=_storage_options(warehouse)).version()),
                "table": uri, "already_stored": True}
    metrics = metrics if metrics is not None else rig_metrics(run)
    opts = _storage_options(warehouse)
    runs_uri = table_uri(warehouse, RUNS_TABLE)
    traces_uri = table_uri(warehouse, TRACES_TABLE)
    if "://" not in runs_uri:
        Path(runs_uri).parent.mkdir(parents=True, exist_ok=True)
    try:
        if len(run):
            write_deltalake(traces_uri, run.to_table().replace_schema_metadata(RIG_TRACE_SCHEMA.metadata),
                            mode="append", schema_mode="merge", storage_options=opts)
        write_deltalake(runs_uri, run_row(run, metrics), mode="append", schema_mode="merge", storage_options=opts)
        version = int(DeltaTable(runs_uri, storage_options=opts).version())
    except (DeltaError, OSError) as exc:
        raise WarehouseError(f"cannot store rig run {run.run_id} in {runs_uri}: {exc}; the previous rig_runs "
                             f"version is unchanged", table=RUNS_TABLE) from None
    return {"run_id": run.run_id, "version": version, "table": runs_uri}


def read_runs(warehouse: Any = None, version: int | None = None) -> pa.Table:
    """The ``rig_runs`` table (at ``version``); empty with the schema when nothing is stored."""
    uri = table_uri(warehouse, RUNS_TABLE)
    try:
        if not DeltaTable.is_deltatable(uri, storage_options=_storage_options(warehouse)):
            return RIG_RUNS_SCHEMA.empty_table()
        dt = DeltaTable(uri, version=version, storage_options=_storage_options(warehouse))
        return dt.to_pyarrow_dataset().to_table()
    except (DeltaError, TableNotFoundError, OSError) as exc:
        raise WarehouseError(f"cannot read {uri} (version {version}): {exc}", table=RUNS_TABLE) from None


def read_trace(run_id: str, warehouse: Any = None) -> pa.Table:
    """The stored trace of one run, sorted by time."""
    runs = read_runs(warehouse)
    if run_id not in set(runs.column("run_id").to_pylist()):
        raise WarehouseError(f"no rig run {run_id!r} in {table_uri(warehouse, RUNS_TABLE)}; "
                             f"list the runs with read_runs()", run_id=run_id)
    uri = table_uri(warehouse, TRACES_TABLE)
    dt = DeltaTable(uri, storage_options=_storage_options(warehouse))
    tab = dt.to_pyarrow_dataset().to_table(filter=pc.field("run_id") == run_id)
    return tab.sort_by("t_s")
