"""Delta-table helpers for this stage's own tables under the warehouse root (drive_stats, categories, tpm_index)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq
from deltalake import CommitProperties, DeltaTable, write_deltalake
from deltalake.exceptions import DeltaError, TableNotFoundError

from equicycle.errors import WarehouseError


def open_table(wh: Any, name: str) -> DeltaTable | None:
    """The Delta table ``name`` of warehouse ``wh`` (latest version), or None if it does not exist yet."""
    uri = wh.table_path(name)
    opts = getattr(wh, "storage_options", None)
    try:
        if not DeltaTable.is_deltatable(uri, storage_options=opts):
            return None
        return DeltaTable(uri, storage_options=opts)
    except TableNotFoundError:
        return None
    except (DeltaError, OSError) as e:
        raise WarehouseError(f"warehouse {wh.root}: cannot open table {name}: {e}", table=name) from None


def read_table(wh: Any, name: str, schema: pa.Schema, columns: list[str] | None = None) -> pa.Table:
    """Latest contents of table ``name`` (empty with ``schema`` if it does not exist)."""
    dt = open_table(wh, name)
    if dt is None:
        tab = schema.empty_table()
        return tab.select(columns) if columns else tab
    return _scan(dt, wh.root, schema, columns)


def _scan(dt: DeltaTable, root: str, schema: pa.Schema, columns: list[str] | None) -> pa.Table:
    """Read the table's active files.

    Local tables are read file by file with ``pyarrow.parquet``: scanning a
    ``DeltaTable.to_pyarrow_dataset()`` leaves Arrow scanner threads behind that abort the
    interpreter at exit ("terminate called without an active exception", delta-rs #2184), which
    would turn a successful CLI command into exit code 134. Remote tables use the dataset scan.
    """
    if "://" in root:
        return dt.to_pyarrow_dataset().to_table(columns=columns)
    uris = dt.file_uris()
    if not uris:
        tab = schema.empty_table()
        return tab.select(columns) if columns else tab
    from tasks.ingest.warehouse import _plain_strings  # files compaction rewrote hold string_view columns

    tabs = [_plain_strings(pq.read_table(u, columns=columns)) for u in uris]
    return pa.concat_tables(tabs, promote_options="permissive")


def table_version(wh: Any, name: str) -> int | None:
    dt = open_table(wh, name)
    return None if dt is None else int(dt.version())


def append_table(wh: Any, name: str, tab: pa.Table, schema: pa.Schema, meta: dict[str, str] | None = None) -> int:
    """Append ``tab`` (cast to ``schema``) to table ``name``; returns the new table version."""
    tab = tab.select(schema.names).cast(schema)
    if "://" not in wh.root:
        Path(wh.root).mkdir(parents=True, exist_ok=True)
    from equicycle.rustpanics import quiet_rust_panics
    from tasks.ingest.warehouse import storage_reason

    try:
        with quiet_rust_panics():
            write_deltalake(wh.table_path(name), tab, mode="append", schema_mode=None,
                            storage_options=getattr(wh, "storage_options", None),
                            commit_properties=CommitProperties(custom_metadata=meta or {}))
    except (DeltaError, OSError) as e:
        raise WarehouseError(f"warehouse {wh.root}: cannot append to table {name}: {storage_reason(e)}",
                             table=name) from None
    v = table_version(wh, name)
    assert v is not None
    return v
