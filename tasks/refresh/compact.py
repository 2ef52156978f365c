"""Compaction of the warehouse's Delta tables: many small files (one or more per nightly append) into few.

Every ingest appends a few files to ``samples``, ``files`` and ``quarantine``, and every refresh
appends to ``drive_stats``, ``categories`` and ``tpm_index``; a year of nights is hundreds of files
per table, and a read opens each. :func:`compact_warehouse` runs Delta's ``OPTIMIZE`` (deltalake
``optimize.compact()``, bin-packing files below ``target_size`` into files of about that size;
``optimize.z_order(["drive_id"])`` for ``samples`` with ``z_order=True``, which sorts the rows by
drive across files so that a read of some drives skips the files whose drive-id range misses
them) on every table but ``drives``.

What it never does
------------------
* **It never compacts ``drives``**: that table's version *is* the dataset version
  (:mod:`tasks.ingest.warehouse`), so a compaction commit there would be a new dataset version
  with the same drives, and every TPM id (keyed by the dataset version) would change.
* **It never VACUUMs.** An ``OPTIMIZE`` commit only *marks* the small files as removed (data
  change false: the same rows); the files stay on disk, so every earlier version stays readable
  — in particular every dataset version an order's manifest pins (``warehouse.dataset_version``
  and ``table_versions`` in ``manifest.json``, :mod:`tasks.order.manifest`), which reads
  ``samples`` at the version recorded in its drives commit. The cost is disk: the compacted rows
  are on disk twice until an operator vacuums with a retention older than every pinned version.
* It holds the warehouse's commit lock (a local warehouse), so it never interleaves with an
  ingest's commits.

The latest dataset version reads ``samples`` at its recorded version *or a later one reached by
compaction commits only* (:meth:`tasks.ingest.warehouse.Warehouse.samples_version_of`), so the
compacted files are what the current dataset reads.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from typing import Any

from deltalake import CommitProperties, DeltaTable
from deltalake.exceptions import DeltaError

from equicycle.errors import WarehouseError
from equicycle.jsonable import jsonable
from tasks.ingest.warehouse import open_warehouse

#: tables compaction leaves alone (``drives``: its version is the dataset version)
NEVER_COMPACTED = frozenset({"drives"})
#: the commit metadata key that marks equicycle's compaction commits
COMPACTION_KEY = "equicycle.compaction"
#: a table with fewer active files than this is left as it is
MIN_FILES = 8


@dataclass
class TableCompaction:
    """One table's compaction: versions, active files before and after, rewritten files, time [s]."""

    table: str
    version_before: int
    version_after: int
    files_before: int
    files_after: int
    files_removed: int = 0
    files_added: int = 0
    z_order: bool = False
    seconds: float = 0.0
    skipped: str | None = None

    def to_dict(self) -> dict[str, Any]:
        return jsonable({k: v for k, v in asdict(self).items() if v is not None})


def warehouse_tables(wh: Any) -> list[str]:
    """Names of the Delta tables directly under a local warehouse root (sorted)."""
    from pathlib import Path

    root = Path(wh.root)
    if "://" in str(wh.root) or not root.is_dir():
        from tasks.order.manifest import KNOWN_TABLES

        return [t for t in KNOWN_TABLES if DeltaTable.is_deltatable(wh.table_path(t), storage_options=wh.storage_options)]
    return sorted(p.name for p in root.iterdir() if (p / "_delta_log").is_dir())


def compact_table(wh: Any, name: str, min_files: int = MIN_FILES, z_order: bool = False,
                  target_size: int | None = None) -> TableCompaction:
    """Compact table ``name`` (see the module docstring); a table with fewer than ``min_files``
    active files, or one of :data:`NEVER_COMPACTED`, is skipped (reported, not an error)."""
    dt = DeltaTable(wh.table_path(name), storage_options=wh.storage_options)
    v0, n0 = int(dt.version()), len(dt.file_uris())
    out = TableCompaction(name, v0, v0, n0, n0, z_order=z_order)
    if name in NEVER_COMPACTED:
        out.skipped = "its version is the dataset version: compacting it would make a new dataset version"
        return out
    if n0 < min_files and not z_order:
        out.skipped = f"{n0} active files (fewer than {min_files})"
        return out
    t = time.perf_counter()
    props = CommitProperties(custom_metadata={COMPACTION_KEY: "z_order" if z_order else "compact"})
    try:
        if z_order:
            m = dt.optimize.z_order(["drive_id"], target_size=target_size, commit_properties=props)
        else:
            m = dt.optimize.compact(target_size=target_size, commit_properties=props)
    except (DeltaError, OSError) as e:
        raise WarehouseError(f"warehouse {wh.root}: cannot compact table {name}: {e}", table=name) from None
    dt = DeltaTable(wh.table_path(name), storage_options=wh.storage_options)
    out.version_after, out.files_after = int(dt.version()), len(dt.file_uris())
    out.files_removed, out.files_added = int(m.get("numFilesRemoved", 0)), int(m.get("numFilesAdded", 0))
    out.seconds = time.perf_counter() - t
    return out


def compact_warehouse(warehouse: Any, min_files: int = MIN_FILES, z_order_samples: bool = False,
                      target_size: int | None = None) -> dict[str, Any]:
    """Compact every table of the warehouse but ``drives``, under its commit lock.

    Returns ``{"warehouse", "dataset_version" (unchanged), "tables": [TableCompaction.to_dict()],
    "files_before", "files_after", "seconds"}``.
    """
    wh = open_warehouse(warehouse)
    t = time.perf_counter()
    dv = wh.version()
    with wh.commit_lock():
        rows = [compact_table(wh, name, min_files, z_order_samples and name == "samples", target_size)
                for name in warehouse_tables(wh)]
    return jsonable({"warehouse": wh.root, "dataset_version": dv, "tables": [r.to_dict() for r in rows],
                     "files_before": sum(r.files_before for r in rows), "files_after": sum(r.files_after for r in rows),
                     "seconds": time.perf_counter() - t})
