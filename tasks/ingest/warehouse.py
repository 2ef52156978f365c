"""The drive warehouse: versioned Delta Lake tables of 1 Hz drives.

Layout under the warehouse root (a folder or a ``deltalake`` URI such as ``s3://bucket/wh``)::

    <root>/samples     one row per 1 Hz sample  (schemas.warehouse.SAMPLES_SCHEMA)
    <root>/drives      one row per drive        (schemas.warehouse.DRIVES_SCHEMA)
    <root>/quarantine  one row per rejected file per ingest run (QUARANTINE_SCHEMA)
    <root>/files       one row per ingested file, also those that gave no drive (FILES_SCHEMA)
    <root>/<name>      other stages' own tables, via :meth:`Warehouse.table_path`

Versioning contract
-------------------
* **The drives table's version IS the dataset version.** ``wh.version()`` returns it.
* An ingest run appends its samples first (one commit), then its drives rows (one commit, which
  records the samples-table version in its commit metadata), then quarantine and files rows.
* A sample is visible only if its ``(drive_id, ingest_id)`` pair is in ``drives@version``. So a
  process killed between the samples commit and the drives commit leaves orphan samples that no
  reader sees: the previous dataset is intact, and re-ingesting the files creates no duplicates
  (a file counts as ingested once its sha256 is in the drives table or the files table).
* Reading an older version (``version=3``) reads the drives table at 3 and the samples table at
  the version recorded in drives@3's commit, so pinned reads are reproducible.

Concurrent ingests
------------------
Delta appends are blind (two appends never conflict), so optimistic concurrency alone cannot stop
two runs that started from the same snapshot from both committing the same file. For a local
warehouse, a commit therefore holds an exclusive ``fcntl.flock`` on ``<root>/.commit.lock`` (only
around the re-check and the commits, not while files are read; the kernel drops it if the process
dies). Under the lock :meth:`Warehouse.commit` re-reads the latest drives and files tables and
drops every file whose sha256 another run committed meanwhile (reported as duplicates). On a URI
(object store) there is no lock: the re-check is repeated immediately before the drives commit
(a narrower window, not a guarantee; files dropped then leave orphan samples). Transient
``CommitFailedError`` from ``deltalake`` is retried a bounded number of times.

Orphans and cleanup
-------------------
:meth:`Warehouse.orphan_samples` counts samples rows whose ``(drive_id, ingest_id)`` is not in the
latest drives table; :meth:`Warehouse.cleanup_orphans` deletes them (a Delta ``DELETE``, under the
commit lock): it adds a samples-table version but no dataset version, and every pinned dataset
version still reads the same samples (its recorded samples version is untouched). VACUUM is never
run, so time travel keeps working.

Example
-------
>>> wh = Warehouse("data/warehouse")
>>> v = wh.version()
>>> drives = wh.drives(version=v)          # pyarrow.Table
>>> for drive_id, v_mps in wh.iter_drive_speeds(version=v):
...     pass                               # 1 Hz speed of each drive [m/s]
>>> for drive_id, v_mps, grade in wh.iter_drive_grades(version=v):
...     pass                               # and its road grade (None: flat)

Schema evolution
----------------
An append to a table written before a nullable column was added to its schema (``samples.grade_frac``)
adds the column (``schema_mode="merge"``, in the same commit); reads of such a table or of a pinned
version from before it give nulls for the column.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import time
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
from deltalake import CommitProperties, DeltaTable, write_deltalake
from deltalake.exceptions import CommitFailedError, DeltaError, TableNotFoundError

from equicycle.errors import InputError, WarehouseError
from equicycle.paths import default_warehouse
from equicycle.rustpanics import quiet_rust_panics, take_last_panic
from schemas.warehouse import DRIVES_SCHEMA, FILES_SCHEMA, QUARANTINE_SCHEMA, SAMPLES_SCHEMA

#: the ingest stage's own tables
TABLES = {"samples": SAMPLES_SCHEMA, "drives": DRIVES_SCHEMA, "quarantine": QUARANTINE_SCHEMA,
          "files": FILES_SCHEMA}

#: commit-metadata key in a drives commit that records the samples-table version it commits
SAMPLES_VERSION_KEY = "equicycle.samples_version"


#: lock file under a local warehouse root, held around the duplicate re-check and the commits
LOCK_NAME = ".commit.lock"

#: folder under a local warehouse root with one locked marker file per running ingest
RUNNING_DIR = ".running"

#: commit-metadata key of an orphan cleanup: the ingest ids whose orphan samples it deleted
CLEANED_KEY = "equicycle.cleaned_ingest_ids"

#: attempts of one Delta commit on CommitFailedError (concurrent writers)
COMMIT_ATTEMPTS = 5


def _is_uri(path: str) -> bool:
    return "://" in path


@dataclass
class CommitOutcome:
    """What :meth:`Warehouse.commit` did: the dataset version and the files it dropped as duplicates."""

    version: int | None
    dropped_sha256: set[str] = field(default_factory=set)
    dropped_drive_ids: list[str] = field(default_factory=list)
    samples_version: int | None = None
    #: files recorded from the drives table, left unrecorded by an earlier interrupted run
    files_repaired: int = 0


class Warehouse:
    """The drive database at ``path`` (default: ``$EQUICYCLE_WAREHOUSE`` or ``data/warehouse``).

    Parameters
    ----------
    path : a local folder or a URI that ``deltalake`` supports.
    storage_options : passed to ``deltalake`` for object stores (credentials come from the
        environment otherwise).
    """

    def __init__(self, path: str | Path | None = None, storage_options: dict[str, str] | None = None) -> None:
        root = str(path) if path is not None else default_warehouse()
        if not _is_uri(root):
            root = str(Path(root).expanduser().resolve())
        elif root.startswith(("s3://", "s3a://")) and not (os.environ.get("AWS_CONDITIONAL_PUT")
                                                           or os.environ.get("AWS_S3_LOCKING_PROVIDER")):
            # delta-rs's safe commits on S3 (and S3-compatible stores): a conditional PUT of each log
            # entry; without it (or a locking provider) two writers could both commit one version
            os.environ["AWS_CONDITIONAL_PUT"] = "etag"
        self.root = root.rstrip("/") or "/"
        self.storage_options = storage_options

    def __repr__(self) -> str:
        return f"Warehouse({self.root!r})"

    def require_existing(self) -> Warehouse:
        """This warehouse, after checking that it is one: a read command on a mistyped path, a
        regular file or a folder without the drives table says which of the three it is."""
        if not _is_uri(self.root):
            p = Path(self.root)
            if not p.exists():
                raise WarehouseError(f"no warehouse at {self.root}: no such folder (check --warehouse or "
                                     f"$EQUICYCLE_WAREHOUSE; `equicycle ingest` creates one)", warehouse=self.root)
            if not p.is_dir():
                raise WarehouseError(f"{self.root} is a regular file, not a warehouse folder (check --warehouse)",
                                     warehouse=self.root)
        if self._table("drives") is None:
            raise WarehouseError(f"{self.root} is not an equicycle warehouse: it has no drives table (check "
                                 f"--warehouse, or ingest into it first)", warehouse=self.root)
        return self

    def check_writable(self) -> Warehouse:
        """This warehouse, after checking that a local root is a folder (or can become one) that can
        be written: not a regular file, not on read-only storage or a full disk (a probe file is
        written and removed, :func:`equicycle.storage.check_writable_dir`)."""
        if not _is_uri(self.root):
            from equicycle.storage import check_writable_dir

            p = Path(self.root)
            bad = next((q for q in (p, *p.parents) if q.exists() and not q.is_dir()), None)
            if bad is not None:
                raise WarehouseError(f"cannot use {self.root} as a warehouse: {bad} is a regular file, not a folder "
                                     f"(check --warehouse)", warehouse=self.root)
            check_writable_dir(p, "the warehouse", "--warehouse", error=WarehouseError)
        return self

    def __reduce__(self):  # picklable for Prefect / Dask
        return (Warehouse, (self.root, self.storage_options))

    # ------------------------------------------------------------------ paths and tables
    def table_path(self, name: str) -> str:
        """Path/URI of the Delta table ``name`` under the warehouse root (for any stage's own table)."""
        if not name or "/" in name or name.startswith("."):
            raise WarehouseError(f"bad table name {name!r}: use a plain name such as 'drive_stats'", name=name)
        return f"{self.root}/{name}"

    def _table(self, name: str, version: int | None = None) -> DeltaTable | None:
        uri = self.table_path(name)
        check_version(version)
        try:
            if not DeltaTable.is_deltatable(uri, storage_options=self.storage_options):
                return None
            return DeltaTable(uri, version=version, storage_options=self.storage_options)
        except TableNotFoundError:
            return None
        except (DeltaError, OSError) as e:
            if version is not None:
                raise WarehouseError(f"warehouse {self.root}: table {name} has no version {version} ({e}); "
                                     f"see `equicycle warehouse versions`", table=name, version=version) from None
            raise WarehouseError(f"warehouse {self.root}: cannot open table {name}: {e}", table=name) from None

    def exists(self) -> bool:
        """True once the first drives commit exists."""
        return self._table("drives") is not None

    # ------------------------------------------------------------------ read API
    def version(self) -> int | None:
        """The current dataset version (= drives-table version), or None if nothing was ingested."""
        dt = self._table("drives")
        return None if dt is None else int(dt.version())

    def _drives_dt(self, version: int | None) -> DeltaTable | None:
        dt = self._table("drives", version)
        if dt is None and version is not None:
            raise WarehouseError(f"warehouse {self.root} is empty: there is no dataset version {version}; "
                                 f"run `equicycle ingest` first", version=version)
        return dt

    def drives(self, version: int | None = None, columns: Sequence[str] | None = None) -> pa.Table:
        """The drives table at ``version`` (default: current); empty with the schema if none."""
        dt = self._drives_dt(version)
        if dt is None:
            tab = DRIVES_SCHEMA.empty_table()
        elif columns:  # only those columns read (a fleet's profile and tags JSON are most of the table)
            cols = list(dict.fromkeys(["drive_id", *columns]))
            have = {f.name for f in dt.schema().fields}
            tab = _conform(_read(dt, [c for c in cols if c in have]), pa.schema([DRIVES_SCHEMA.field(c) for c in cols]))
        else:
            tab = _conform(_read(dt), DRIVES_SCHEMA)
        tab = tab.sort_by([("drive_id", "ascending")])
        return tab.select(list(columns)) if columns else tab

    def samples_version_of(self, version: int | None = None) -> int | None:
        """The samples-table version that drives@``version`` commits (None: use the latest)."""
        if version is None:
            return None
        for entry in self._history_raw("drives"):
            if int(entry.get("version", -1)) == version:
                sv = entry.get(SAMPLES_VERSION_KEY)
                return None if sv in (None, "", "none") else self._after_compactions("samples", int(sv))
        return None

    def _after_compactions(self, name: str, version: int) -> int:
        """The latest version of table ``name`` reached from ``version`` by compaction commits only
        (``OPTIMIZE``, data change false: the same rows in fewer files, :mod:`tasks.refresh.compact`)."""
        dt = self._table(name)
        if dt is None or int(dt.version()) <= version:
            return version
        later = sorted((e for e in dt.history(limit=int(dt.version()) - version) if int(e.get("version", -1)) > version),
                       key=lambda e: int(e["version"]))
        for e in later:
            if e.get("operation") != "OPTIMIZE" or int(e["version"]) != version + 1:
                break
            version += 1
        return version

    def samples(self, version: int | None = None, drive_ids: Iterable[str] | None = None,
                columns: Sequence[str] | None = None) -> pa.Table:
        """Committed samples at dataset ``version``, sorted by drive_id, k.

        Only samples whose (drive_id, ingest_id) pair is in drives@version are returned.
        ``columns`` selects columns (``drive_id`` and ``k`` are always included).
        """
        drives = self.drives(version, columns=["drive_id", "ingest_id"])
        if drive_ids is not None:
            wanted = pa.array(sorted(set(drive_ids)), pa.string())
            drives = drives.filter(pc.is_in(drives["drive_id"], value_set=wanted))
        cols = list(SAMPLES_SCHEMA.names) if columns is None else \
            ["drive_id", "k"] + [c for c in columns if c not in ("drive_id", "k")]
        unknown = [c for c in cols if c not in SAMPLES_SCHEMA.names]
        if unknown:
            raise WarehouseError(f"unknown samples columns {unknown}; the table has {SAMPLES_SCHEMA.names}",
                                 columns=unknown)
        st = self._table("samples", self.samples_version_of(version)) if drives.num_rows else None
        if st is None:
            return SAMPLES_SCHEMA.empty_table().select(cols)
        have = {f.name for f in st.schema().fields}  # a version written before a column was added lacks it
        read_cols = [c for c in dict.fromkeys(cols + ["ingest_id"]) if c in have]
        # with drive ids, their ingests too: each ingest's samples are in its own files, so the files of
        # other ingests are skipped by their statistics (a night's new drives read a night's files)
        flt = [("drive_id", "in", drives["drive_id"].to_pylist()),
               ("ingest_id", "in", sorted(set(drives["ingest_id"].to_pylist())))] if drive_ids is not None else None
        raw = _read(st, read_cols, flt)
        # keep only committed (drive_id, ingest_id) pairs
        key = pc.binary_join_element_wise(raw["drive_id"], raw["ingest_id"], "\x1f")
        ok = pc.binary_join_element_wise(drives["drive_id"], drives["ingest_id"], "\x1f")
        raw = raw.filter(pc.is_in(key, value_set=ok))
        raw = raw.sort_by([("drive_id", "ascending"), ("k", "ascending")])
        return _conform(raw, pa.schema([SAMPLES_SCHEMA.field(c) for c in cols]))  # missing nullable columns: null

    def iter_drive_speeds(self, version: int | None = None, drive_ids: Iterable[str] | None = None
                          ) -> Iterator[tuple[str, npt.NDArray[np.float64]]]:
        """(drive_id, speed_mps at 1 Hz [m/s]) for every committed drive, in drive_id order."""
        tab = self.samples(version, drive_ids, columns=["speed_mps"])
        if tab.num_rows == 0:
            return
        ids = tab["drive_id"].combine_chunks()
        v = tab["speed_mps"].to_numpy()
        # run boundaries of the sorted drive_id column
        starts = np.flatnonzero(np.r_[True, pc.not_equal(ids[1:], ids[:-1]).to_numpy(zero_copy_only=False)])
        ends = np.r_[starts[1:], len(v)]
        for s, e in zip(starts, ends):
            yield ids[int(s)].as_py(), v[s:e].copy()

    def stream_drives(self, version: int | None = None, drive_ids: Iterable[str] | None = None,
                      columns: Sequence[str] = ("speed_mps",)) -> Iterator[tuple[str, dict[str, npt.NDArray[Any]]]]:
        """(drive_id, {column: values in k order}) of every committed drive (or of ``drive_ids``) at dataset
        ``version``, read **one row group of one data file at a time** (memory bounded by a row group,
        whatever the file sizes compaction made): its rows of the wanted (drive_id, ingest_id) pairs are
        kept, and a drive is yielded as soon as all its ``n_samples`` rows are in (a drive split over
        row groups or files waits for the rest). One pass over the
        samples instead of one filtered scan per batch of drive ids (drive ids are hashes: a batch's
        rows are in every file). Files whose ``ingest_id`` range holds none of the wanted ingests are
        skipped unread. Drives come in file order, not sorted; a caller that needs an order sorts.
        Object-store warehouses are read through :meth:`samples` in batches of 5,000 drives."""
        drives = self.drives(version, columns=["drive_id", "ingest_id", "n_samples"])
        if drive_ids is not None:
            drives = drives.filter(pc.is_in(drives["drive_id"], value_set=pa.array(sorted(set(drive_ids)), pa.string())))
        if drives.num_rows == 0:
            return
        cols = list(columns)
        if _is_uri(self.root):
            ids = drives["drive_id"].to_pylist()
            for k in range(0, len(ids), 5000):
                tab = self.samples(version, ids[k:k + 5000], columns=cols)
                if tab.num_rows == 0:
                    continue
                dids = tab["drive_id"].combine_chunks()
                starts = np.flatnonzero(np.r_[True, pc.not_equal(dids[1:], dids[:-1]).to_numpy(zero_copy_only=False)])
                ends = np.r_[starts[1:], tab.num_rows]
                arrays = [tab[c].to_numpy(zero_copy_only=False).astype(np.float64) for c in cols]
                for a, b in zip(starts, ends):
                    yield dids[int(a)].as_py(), {c: x[a:b] for c, x in zip(cols, arrays)}
            return
        st = self._table("samples", self.samples_version_of(version))
        if st is None:
            return
        want = {(d, i): int(n) for d, i, n in zip(drives["drive_id"].to_pylist(), drives["ingest_id"].to_pylist(),
                                                   drives["n_samples"].to_pylist())}
        id_set = pa.array(sorted({d for d, _ in want}), pa.string())
        ingests = {i for _, i in want}
        have = {f.name for f in st.schema().fields}
        partial: dict[str, list[tuple[npt.NDArray[Any], ...]]] = {}
        read = [c for c in dict.fromkeys(["drive_id", "ingest_id", "k", *cols]) if c in have]
        for uri, group in _row_groups(_files_of_ingests(st, ingests)):
            tab = _plain_strings(pq.ParquetFile(uri).read_row_group(group, columns=read))
            tab = tab.filter(pc.is_in(tab["drive_id"], value_set=id_set))
            if tab.num_rows == 0:
                continue
            did, ing = tab["drive_id"].combine_chunks(), tab["ingest_id"].combine_chunks()
            change = pc.or_(pc.not_equal(did[1:], did[:-1]), pc.not_equal(ing[1:], ing[:-1]))
            starts = np.flatnonzero(np.r_[True, change.to_numpy(zero_copy_only=False)])
            ends = np.r_[starts[1:], tab.num_rows]
            k = tab["k"].to_numpy()
            unordered = np.cumsum(np.r_[0, np.diff(k) <= 0])  # a drive's rows are in k order where this is flat
            arrays = [k] + [tab[c].to_numpy(zero_copy_only=False).astype(np.float64) if c in have
                            else np.full(tab.num_rows, np.nan) for c in cols]
            idx = pa.array(starts)
            for d, i, a, b in zip(did.take(idx).to_pylist(), ing.take(idx).to_pylist(), starts, ends):
                n = want.get((d, i))
                if n is None:  # an orphan or another ingest's rows of this drive id
                    continue
                piece = tuple(x[a:b] for x in arrays)
                if d not in partial and b - a == n and unordered[b - 1] == unordered[a]:
                    yield d, dict(zip(cols, piece[1:]))
                    continue
                partial.setdefault(d, []).append(tuple(x.copy() for x in piece))  # not a view: the group goes
                if sum(p[0].size for p in partial[d]) >= n:
                    yield d, _joined(partial.pop(d), cols)
        for d, pieces in sorted(partial.items()):  # n_samples disagreed with the rows: yield what there is
            yield d, _joined(pieces, cols)

    def iter_drive_grades(self, version: int | None = None, drive_ids: Iterable[str] | None = None
                          ) -> Iterator[tuple[str, npt.NDArray[np.float64], npt.NDArray[np.float64] | None]]:
        """(drive_id, speed_mps [m/s], grade_frac [-] or None) for every committed drive, in drive_id
        order: None for a flat drive (no grade known, or samples written before the column existed)."""
        tab = self.samples(version, drive_ids, columns=["speed_mps", "grade_frac"])
        if tab.num_rows == 0:
            return
        ids = tab["drive_id"].combine_chunks()
        v = tab["speed_mps"].to_numpy()
        g = tab["grade_frac"].to_numpy(zero_copy_only=False).astype(np.float64)  # null → NaN
        starts = np.flatnonzero(np.r_[True, pc.not_equal(ids[1:], ids[:-1]).to_numpy(zero_copy_only=False)])
        ends = np.r_[starts[1:], len(v)]
        for s, e in zip(starts, ends):
            gd = g[s:e]
            yield ids[int(s)].as_py(), v[s:e].copy(), (gd.copy() if np.isfinite(gd).all() else None)

    def quarantine(self) -> pa.Table:
        """All quarantine records (latest version)."""
        dt = self._table("quarantine")
        return QUARANTINE_SCHEMA.empty_table() if dt is None else \
            _conform(_read(dt), QUARANTINE_SCHEMA)

    def files(self) -> pa.Table:
        """All ingested-file records (latest version)."""
        dt = self._table("files")
        return FILES_SCHEMA.empty_table() if dt is None else _conform(_read(dt), FILES_SCHEMA)

    def known_sha256(self) -> set[str]:
        """sha256 of every file already ingested (in the current drives table or the files table)."""
        known: set[str] = set()
        d = self.drives(columns=["source_sha256"])
        known.update(d["source_sha256"].to_pylist())
        f = self._table("files")
        if f is not None:
            known.update(_read(f, ["sha256"])["sha256"].to_pylist())
        return known

    def known_drive_contents(self) -> dict[str, tuple[str, str]]:
        """content_sha256 → (drive_id, source_file) of every drive in the latest drives table that has
        one (drives ingested before the column existed have none)."""
        d = self.drives(columns=["content_sha256", "drive_id", "source_file"])
        return {h: (i, f) for h, i, f in zip(d["content_sha256"].to_pylist(), d["drive_id"].to_pylist(),
                                            d["source_file"].to_pylist()) if h}

    def _history_raw(self, name: str) -> list[dict[str, Any]]:
        dt = self._table(name)
        return [] if dt is None else list(dt.history())

    def history(self) -> list[dict[str, Any]]:
        """Dataset versions, newest first: version, timestamp (ISO UTC), operation, and the ingest's
        metadata (ingest_id, n_files, n_drives, n_samples, n_quarantined, samples_version)."""
        out = []
        for e in self._history_raw("drives"):
            ts = e.get("timestamp")
            row = {"version": int(e.get("version", -1)),
                   "timestamp": datetime.fromtimestamp(ts / 1000, tz=UTC).isoformat() if ts else None,
                   "operation": e.get("operation")}
            for k, val in e.items():
                if k.startswith("equicycle."):
                    name = k.removeprefix("equicycle.")
                    row[name] = int(val) if isinstance(val, str) and val.isdigit() else val
            metrics = e.get("operationMetrics") or {}
            if "num_added_rows" in metrics:
                row["rows_added"] = int(metrics["num_added_rows"])
            out.append(row)
        return sorted(out, key=lambda r: r["version"], reverse=True)

    # ------------------------------------------------------------------ write API (ingest stage)
    @contextlib.contextmanager
    def commit_lock(self) -> Iterator[bool]:
        """Exclusive lock for commits to a local warehouse (yields True); a no-op on URIs (yields False).

        ``fcntl.flock`` on ``<root>/.commit.lock``: works between processes and between threads (each
        call opens its own file description) and is released by the kernel if the holder dies.
        """
        if _is_uri(self.root):
            yield False
            return
        Path(self.root).mkdir(parents=True, exist_ok=True)
        with open(Path(self.root) / LOCK_NAME, "a+b") as fh:
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX)
            try:
                yield True
            finally:
                fcntl.flock(fh.fileno(), fcntl.LOCK_UN)

    @contextlib.contextmanager
    def running(self, ingest_id: str) -> Iterator[None]:
        """Mark ingest ``ingest_id`` as running for the block (a local warehouse): an exclusive
        ``flock`` on ``<root>/.running/<ingest_id>.lock``, which the kernel drops if the process dies.
        The orphan cleanup leaves the samples of a running ingest alone (it may still commit them)."""
        if _is_uri(self.root):
            yield
            return
        d = Path(self.root) / RUNNING_DIR
        d.mkdir(parents=True, exist_ok=True)
        f = d / f"{ingest_id}.lock"
        while True:
            fh = open(f, "a+b")
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX)
            try:  # a cleanup may have removed a stale-looking file between open and flock: lock a new one
                if os.fstat(fh.fileno()).st_ino == os.stat(f).st_ino:
                    break
            except FileNotFoundError:
                pass
            fh.close()
        try:
            yield
        finally:
            with contextlib.suppress(OSError):
                f.unlink()
            fh.close()

    def running_ingests(self) -> set[str]:
        """Ids of the ingests running now on this (local) warehouse; removes the markers of dead ones."""
        if _is_uri(self.root):
            return set()
        d = Path(self.root) / RUNNING_DIR
        alive: set[str] = set()
        for f in sorted(d.glob("*.lock")) if d.is_dir() else []:
            try:
                with open(f, "a+b") as fh:
                    try:
                        fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
                    except BlockingIOError:
                        alive.add(f.stem)
                        continue
                    with contextlib.suppress(OSError):
                        f.unlink()  # its process is gone
                    fcntl.flock(fh.fileno(), fcntl.LOCK_UN)
            except OSError:
                continue
        return alive

    def _append(self, name: str, tab: pa.Table, meta: dict[str, str] | None = None) -> int:
        schema = TABLES[name]
        tab = _conform(tab, schema)
        if not _is_uri(self.root):
            Path(self.root).mkdir(parents=True, exist_ok=True)
        for attempt in range(COMMIT_ATTEMPTS):
            try:
                with quiet_rust_panics():
                    write_deltalake(self.table_path(name), tab, mode="append", storage_options=self.storage_options,
                                    schema_mode=self._schema_mode(name, tab.schema),
                                    commit_properties=CommitProperties(custom_metadata=meta or {}))
                break
            except CommitFailedError as e:  # a concurrent writer won the race: appends are safe to retry
                if attempt == COMMIT_ATTEMPTS - 1:
                    raise WarehouseError(f"warehouse {self.root}: append to table {name} kept conflicting with "
                                         f"concurrent writers ({e}); the previous dataset version is unchanged, "
                                         f"ingest again", table=name) from None
                time.sleep(0.05 * 2 ** attempt)
            except (DeltaError, OSError) as e:
                raise WarehouseError(f"warehouse {self.root}: cannot append to table {name}: {storage_reason(e)}",
                                     table=name, rows=tab.num_rows) from None
        dt = self._table(name)
        assert dt is not None
        return int(dt.version())

    def _schema_mode(self, name: str, schema: pa.Schema) -> str | None:
        """``"merge"`` when the table ``name`` exists without some of ``schema``'s columns (a table
        written before a nullable column was added, e.g. ``samples.grade_frac``): the append adds them
        (Delta schema evolution; the older rows read as null). None otherwise (a plain append)."""
        dt = self._table(name)
        if dt is None:
            return None
        have = {f.name for f in dt.schema().fields}
        return "merge" if any(n not in have for n in schema.names) else None

    def _append_samples(self, samples: pa.Table, meta: dict[str, str]) -> int | None:
        return self._append("samples", samples, meta) if samples.num_rows else None

    def stage_samples(self, samples: pa.Table, meta: dict[str, Any] | None = None) -> int | None:
        """Append a chunk of a running ingest's samples ahead of its commit; returns the samples-table
        version. Invisible to every reader until the :meth:`commit` of their drives (samples are read
        through the drives rows that name them); a run that never commits leaves them as orphans for
        :meth:`cleanup_orphans`. Lets an ingest of any size keep only one chunk in memory."""
        m = {f"equicycle.{k}": str(v) for k, v in (meta or {}).items()}
        return self._append_samples(samples, m)

    def _append_drives(self, drives: pa.Table, meta: dict[str, str]) -> int:
        return self._append("drives", drives, meta)

    def commit_ingest(self, samples: pa.Table, drives: pa.Table, quarantine: pa.Table | None = None,
                      files: pa.Table | None = None, meta: dict[str, Any] | None = None) -> int | None:
        """Commit one ingest run: samples, then drives (the dataset commit), then quarantine and files.

        Returns the new dataset version (or the unchanged one if there were no drives).
        ``meta`` (str-able values) goes into the commit metadata under ``equicycle.<key>``.
        No duplicate check (see :meth:`commit` for the guarded form the ingest loop uses).
        """
        return self.commit(samples, drives, quarantine, files, meta, dedupe=False).version

    def commit(self, samples: pa.Table, drives: pa.Table, quarantine: pa.Table | None = None,
               files: pa.Table | None = None, meta: dict[str, Any] | None = None,
               dedupe: bool = True, staged_samples_version: int | None = None) -> CommitOutcome:
        """Commit one ingest run under the commit lock, dropping files committed meanwhile by another run.

        With ``dedupe``, the latest drives and files tables are re-read under the lock and every
        drives/samples/files row of a file whose sha256 is already there is dropped from this commit
        (``CommitOutcome.dropped_sha256``). Counts in ``meta`` (``n_drives``, ``n_samples``,
        ``n_ingested``, ``n_duplicates``) are corrected for what was dropped.
        ``staged_samples_version``: the version of the last chunk :meth:`stage_samples` wrote for
        this run (``samples`` then holds only the rest).
        """
        meta = dict(meta or {})
        out = CommitOutcome(version=None)
        log = _CommitLog(self.root, staged=staged_samples_version is not None)
        try:
            with self.commit_lock() as locked:
                self._commit_locked(samples, drives, quarantine, files, meta, dedupe, staged_samples_version,
                                    out, log, locked)
        except WarehouseError as e:
            raise WarehouseError(log.message(e.message), **{**e.context, **log.context()}) from None
        return out

    def _commit_locked(self, samples: pa.Table, drives: pa.Table, quarantine: pa.Table | None,
                       files: pa.Table | None, meta: dict[str, Any], dedupe: bool,
                       staged_samples_version: int | None, out: CommitOutcome, log: _CommitLog,
                       locked: bool) -> None:
        """The body of :meth:`commit`, under the lock; ``log`` records each table as it commits."""
        if locked:  # an earlier run killed between its drives and files commits (not one running now)
            log.start("files", "the repair of an interrupted earlier commit")
            out.files_repaired = len(self._repair_files())
            log.done(f"files (recorded {out.files_repaired} files of an interrupted earlier commit)"
                     if out.files_repaired else None)
        if dedupe:
            samples, drives, files = self._drop_known(samples, drives, files, out)
        m = self._meta(meta, samples, drives, out)
        out.version = self.version()
        log.dataset_before = out.version
        log.plan(samples=samples.num_rows if drives.num_rows else 0, drives=drives.num_rows,
                 n_files_of_drives=len(set(drives["source_sha256"].to_pylist())),
                 quarantine=quarantine.num_rows if quarantine is not None else 0,
                 files=files.num_rows if files is not None else 0)
        if drives.num_rows:
            log.start("samples")
            sv = self._append_samples(samples, m)
            log.done(f"samples ({samples.num_rows} rows, samples-table version {sv})" if sv is not None else None)
            if sv is None:
                sv = staged_samples_version
            out.samples_version = sv
            if dedupe and not locked:  # no lock on object stores: re-check right before the dataset commit
                n_before = len(out.dropped_sha256)
                _, drives, files = self._drop_known(samples.slice(0, 0), drives, files, out)
                if len(out.dropped_sha256) != n_before:
                    m = self._meta(meta, samples.filter(pc.is_in(samples["drive_id"], value_set=pa.array(
                        drives["drive_id"].to_pylist(), pa.string()))), drives, out)
            if drives.num_rows:
                dm = dict(m)
                dm[SAMPLES_VERSION_KEY] = "none" if sv is None else str(sv)
                log.start("drives")
                if locked or not dedupe:
                    out.version = self._append_drives(drives, dm)
                else:  # no lock: Delta's conflict detection decides which writer records a file
                    out.version, taken = self._merge_new(
                        "drives", drives, "t.source_sha256 = s.source_sha256 AND t.drive_id = s.drive_id",
                        "source_sha256", dm)
                    if taken:
                        out.dropped_sha256 |= taken
                        gone = pc.is_in(drives["source_sha256"], value_set=pa.array(sorted(taken), pa.string()))
                        out.dropped_drive_ids.extend(drives.filter(gone)["drive_id"].to_pylist())
                        if files is not None and files.num_rows:
                            files = files.filter(pc.invert(pc.is_in(files["sha256"], value_set=pa.array(
                                sorted(taken), pa.string()))))
                log.drives_committed(out.version, drives.num_rows, len(set(drives["source_sha256"].to_pylist())))
        if quarantine is not None and quarantine.num_rows:
            log.start("quarantine")
            self._append("quarantine", quarantine, m)
            log.done(f"quarantine ({quarantine.num_rows} rows)")
        if files is not None and files.num_rows:
            log.start("files")
            if locked or not dedupe:
                self._append("files", files, m)
            else:
                _, taken = self._merge_new("files", files, "t.sha256 = s.sha256", "sha256", m)
                out.dropped_sha256 |= taken
            log.done(f"files ({files.num_rows} rows)")

    def _merge_new(self, name: str, rows: pa.Table, predicate: str, key: str, meta: dict[str, str]
                   ) -> tuple[int, set[str]]:
        """Insert the rows whose ``key`` the table does not hold yet, by a Delta MERGE: a concurrent
        writer that commits rows in between makes this commit fail (delta-rs's conflict detection),
        and it is re-read and retried. Returns the table version and the keys another writer had
        already committed (their rows are not inserted)."""
        rows = _conform(rows, TABLES[name])
        mine = set(rows[key].to_pylist())
        for attempt in range(COMMIT_ATTEMPTS):
            dt = self._table(name)
            if dt is None:  # the first commit creates the table with the rows, and must be version 0: with
                # retries, delta-rs would re-base it onto a concurrent creator's commit as a plain append,
                # which no conflict check stops; without them the loser fails, re-reads and MERGEs
                try:
                    with quiet_rust_panics():
                        write_deltalake(self.table_path(name), rows, mode="error", storage_options=self.storage_options,
                                        commit_properties=CommitProperties(custom_metadata=meta, max_commit_retries=0))
                    return int(self._table(name).version()), set()
                except (CommitFailedError, DeltaError, FileExistsError):
                    time.sleep(0.05 * 2 ** attempt)
                except OSError as e:
                    raise WarehouseError(f"warehouse {self.root}: cannot create table {name}: {storage_reason(e)}",
                                         table=name, rows=rows.num_rows) from None
                continue
            present = set(_read(dt, [key])[key].to_pylist()) & mine
            todo = rows.filter(pc.invert(pc.is_in(rows[key], value_set=pa.array(sorted(present), pa.string())))) \
                if present else rows
            if not todo.num_rows:
                return int(dt.version()), present
            try:
                with quiet_rust_panics():
                    (dt.merge(todo, predicate=predicate, source_alias="s", target_alias="t",
                              commit_properties=CommitProperties(custom_metadata=meta))
                     .when_not_matched_insert_all().execute())
                return int(self._table(name).version()), present
            except CommitFailedError:  # another writer committed meanwhile: re-read what it took
                time.sleep(0.05 * 2 ** attempt)
            except (DeltaError, OSError) as e:
                raise WarehouseError(f"warehouse {self.root}: cannot append to table {name}: {storage_reason(e)}",
                                     table=name, rows=todo.num_rows) from None
        raise WarehouseError(f"warehouse {self.root}: the commit to table {name} kept conflicting with concurrent "
                             f"writers; the previous dataset version is unchanged, ingest again", table=name)

    @staticmethod
    def _meta(meta: dict[str, Any], samples: pa.Table, drives: pa.Table, out: CommitOutcome) -> dict[str, str]:
        m = dict(meta)
        if out.dropped_sha256:
            if "n_drives" in m:
                m["n_drives"] = drives.num_rows
            if "n_samples" in m:  # of the drives committed (their samples may have been staged in chunks)
                m["n_samples"] = int(pc.sum(drives["n_samples"]).as_py() or 0) if drives.num_rows else 0
            if "n_ingested" in m:
                m["n_ingested"] = int(m["n_ingested"]) - len(out.dropped_sha256)
            if "n_duplicates" in m:
                m["n_duplicates"] = int(m["n_duplicates"]) + len(out.dropped_sha256)
        return {f"equicycle.{k}": str(v) for k, v in m.items()}

    def _drop_known(self, samples: pa.Table, drives: pa.Table, files: pa.Table | None, out: CommitOutcome
                    ) -> tuple[pa.Table, pa.Table, pa.Table | None]:
        """Drop rows of files whose sha256 is already in the latest drives/files tables."""
        mine = set(drives["source_sha256"].to_pylist())
        if files is not None:
            mine.update(files["sha256"].to_pylist())
        if not mine:
            return samples, drives, files
        dup = mine & self.known_sha256()
        if not dup:
            return samples, drives, files
        out.dropped_sha256 |= dup
        dup_arr = pa.array(sorted(dup), pa.string())
        gone = pc.is_in(drives["source_sha256"], value_set=dup_arr)
        gone_ids = drives.filter(gone)["drive_id"]
        out.dropped_drive_ids.extend(gone_ids.to_pylist())
        drives = drives.filter(pc.invert(gone))
        if samples.num_rows:
            samples = samples.filter(pc.invert(pc.is_in(samples["drive_id"],
                                                        value_set=pa.array(gone_ids.to_pylist(), pa.string()))))
        if files is not None and files.num_rows:
            files = files.filter(pc.invert(pc.is_in(files["sha256"], value_set=dup_arr)))
        return samples, drives, files

    # ------------------------------------------------------------------ repairs
    def _repair_files(self) -> list[str]:
        """Record in the files table every source file the drives table has but the files table lacks
        (a run killed after its drives commit and before its files commit). Its reader notes are lost
        and said to be. Call under the commit lock; returns the sha256 of the files recorded."""
        d = self._table("drives")
        if d is None:
            return []
        drives = _read(d, ["source_sha256", "source_file", "source_format", "n_samples", "ingest_id", "ingested_at"])
        f = self._table("files")
        have = set(_read(f, ["sha256"])["sha256"].to_pylist()) if f is not None else set()
        if have:  # only the drives of files the files table lacks become Python rows (none, nearly always)
            drives = drives.filter(pc.invert(pc.is_in(drives["source_sha256"], value_set=pa.array(sorted(have)))))
        rows: dict[str, dict[str, Any]] = {}
        for r in drives.to_pylist():
            if r["source_sha256"] in have:
                continue
            e = rows.setdefault(r["source_sha256"], {
                "sha256": r["source_sha256"], "file": r["source_file"], "format": r["source_format"], "n_drives": 0,
                "n_samples": 0, "notes": json_str(["recorded from the drives table after an interrupted commit; the "
                                                   "reader's notes of this file were lost"]),
                "ingest_id": r["ingest_id"], "time": r["ingested_at"]})
            e["n_drives"] += 1
            e["n_samples"] += int(r["n_samples"])
        if rows:
            self._append("files", pa.Table.from_pylist(list(rows.values()), schema=FILES_SCHEMA),
                         {"equicycle.operation": "repair_files"})
        return sorted(rows)

    def repair(self, auto: bool = False) -> dict[str, Any]:
        """Repair what interrupted ingests left: files missing from the files table, orphan samples.

        ``auto`` (the start of an ingest or refresh): only on a local warehouse (with its commit lock
        and running-ingest markers; on an object store a running ingest looks the same, so only an
        explicit ``warehouse cleanup`` repairs there), and the samples table is scanned only when its
        history holds samples of an ingest that never committed (:meth:`_may_have_orphans`)."""
        if auto and (_is_uri(self.root) or not Path(self.root).is_dir()):
            return {"files_repaired": 0, "files_repaired_sha256": [], "rows_removed": 0, "drives_removed": 0}
        with self.commit_lock() as locked:  # without a lock (object stores) a running ingest looks the same
            shas = self._repair_files() if locked else []
        out: dict[str, Any] = {"files_repaired": len(shas), "files_repaired_sha256": shas}
        if auto and not self._may_have_orphans():
            return {**out, "rows_removed": 0, "drives_removed": 0}
        return {**out, **self.cleanup_orphans()}

    def _may_have_orphans(self) -> bool:
        """False when the samples-table history shows no orphan can exist: every ingest id that wrote
        samples committed drives, or had its orphans cleaned. True otherwise (or when unsure)."""
        wrote: set[str] = set()
        cleaned: set[str] = set()
        for e in self._history_raw("samples"):
            op = str(e.get("operation", "")).upper()
            if op == "DELETE":
                cleaned.update(x for x in str(e.get(CLEANED_KEY, "")).split(",") if x)
                continue
            if op == "OPTIMIZE":  # a compaction (tasks.refresh.compact): the same rows in fewer files
                continue
            iid = e.get("equicycle.ingest_id")
            if iid is None:
                return True  # written without its ingest id: scan to be sure
            wrote.add(str(iid))
        committed = {str(e.get("equicycle.ingest_id")) for e in self._history_raw("drives")}
        return bool(wrote - committed - cleaned)

    # ------------------------------------------------------------------ orphans
    def _orphan_pairs(self) -> tuple[DeltaTable | None, pa.Table]:
        """The latest samples table and its orphan (drive_id, ingest_id, n) groups."""
        st = self._table("samples")
        empty = pa.table({"drive_id": pa.array([], pa.string()), "ingest_id": pa.array([], pa.string()),
                          "n": pa.array([], pa.int64())})
        if st is None:
            return None, empty
        pairs = _read(st, ["drive_id", "ingest_id"]).group_by(["drive_id", "ingest_id"]).aggregate(
            [([], "count_all")]).rename_columns(["drive_id", "ingest_id", "n"])
        d = self.drives(columns=["drive_id", "ingest_id"])
        key = pc.binary_join_element_wise(pairs["drive_id"], pairs["ingest_id"], "\x1f")
        ok = pc.binary_join_element_wise(d["drive_id"], d["ingest_id"], "\x1f")
        orphans = pairs.filter(pc.invert(pc.is_in(key, value_set=ok)))
        return st, orphans.sort_by([("drive_id", "ascending"), ("ingest_id", "ascending")])

    def orphan_samples(self) -> int:
        """Number of samples rows (latest samples version) that no drives row commits: left by killed runs."""
        _, orphans = self._orphan_pairs()
        return int(pc.sum(orphans["n"]).as_py() or 0)

    def cleanup_orphans(self) -> dict[str, Any]:
        """Delete orphan samples rows (a Delta DELETE on the samples table, under the commit lock).

        Adds a samples-table version, not a dataset version; pinned dataset versions read the samples
        version recorded at their commit, so they are unchanged. Never VACUUMs (that would break
        time travel). Returns rows_removed, drives_removed (orphan (drive_id, ingest_id) groups),
        samples_version_before / samples_version and dataset_version.
        """
        with self.commit_lock():
            for attempt in range(COMMIT_ATTEMPTS):
                st, orphans = self._orphan_pairs()
                before = None if st is None else int(st.version())
                res: dict[str, Any] = {"warehouse": self.root, "rows_removed": 0, "drives_removed": 0,
                                       "samples_version_before": before, "samples_version": before,
                                       "dataset_version": self.version()}
                if st is None or orphans.num_rows == 0:
                    return res
                running = self.running_ingests()
                if running:  # a running ingest's staged samples are not orphans yet
                    keep = pc.is_in(orphans["ingest_id"], value_set=pa.array(sorted(running), pa.string()))
                    res["running_ingests_skipped"] = sorted(set(orphans.filter(keep)["ingest_id"].to_pylist()))
                    orphans = orphans.filter(pc.invert(keep))
                    if orphans.num_rows == 0:
                        return res
                by_ingest: dict[str, list[str]] = {}
                for did, iid in zip(orphans["drive_id"].to_pylist(), orphans["ingest_id"].to_pylist()):
                    by_ingest.setdefault(iid, []).append(did)
                pred = " OR ".join(f"(ingest_id = {_sql_str(iid)} AND drive_id IN "
                                   f"({', '.join(_sql_str(d) for d in dids)}))" for iid, dids in by_ingest.items())
                try:
                    with quiet_rust_panics():
                        metrics = st.delete(pred, commit_properties=CommitProperties(
                            custom_metadata={"equicycle.operation": "cleanup_orphans",
                                             CLEANED_KEY: ",".join(sorted(by_ingest))}))
                except CommitFailedError as e:
                    if attempt == COMMIT_ATTEMPTS - 1:
                        raise WarehouseError(f"warehouse {self.root}: orphan cleanup kept conflicting with "
                                             f"concurrent writers ({e}); nothing was deleted, run it again",
                                             table="samples") from None
                    time.sleep(0.05 * 2 ** attempt)
                    continue
                except (DeltaError, OSError) as e:
                    raise WarehouseError(f"warehouse {self.root}: cannot delete orphan samples: {storage_reason(e)}; "
                                         f"nothing was deleted", table="samples") from None
                st2 = self._table("samples")
                res.update(rows_removed=int(metrics.get("num_deleted_rows", pc.sum(orphans["n"]).as_py())),
                           drives_removed=orphans.num_rows, samples_version=int(st2.version()) if st2 else None)
                return res
        raise AssertionError("unreachable")


class _CommitLog:
    """What one :meth:`Warehouse.commit` has committed so far, for an honest failure message: which
    tables committed (with their versions and rows), which did not, and what repairs the rest."""

    def __init__(self, root: str, staged: bool = False) -> None:
        self.root = root
        self.staged = staged
        self.committed: list[str] = []
        self.current: str | None = None
        self.current_what: str | None = None
        self.dataset_before: int | None = None
        self.dataset_after: int | None = None
        self.rows: dict[str, int] = {}
        self.n_files_of_drives = 0
        self.samples_done = False

    def plan(self, samples: int, drives: int, n_files_of_drives: int, quarantine: int, files: int) -> None:
        self.rows = {"samples": samples, "drives": drives, "quarantine": quarantine, "files": files}
        self.n_files_of_drives = n_files_of_drives

    def start(self, table: str, what: str | None = None) -> None:
        self.current, self.current_what = table, what

    def done(self, text: str | None) -> None:
        if self.current == "samples":
            self.samples_done = True
        if text:
            self.committed.append(text)
        if self.current and self.current_what is None:
            self.rows.pop(self.current, None)
        self.current, self.current_what = None, None

    def drives_committed(self, version: int | None, n_drives: int, n_files: int) -> None:
        self.dataset_after = version
        self.committed.append(f"drives (dataset version {version}: {n_drives} drives of {n_files} files)")
        self.rows.pop("drives", None)
        self.current = None

    def context(self) -> dict[str, Any]:
        return {"committed": list(self.committed), "failed_table": self.current,
                "not_committed": [t for t, n in self.rows.items() if n],
                "dataset_version": self.dataset_after if self.dataset_after is not None else self.dataset_before}

    def message(self, error: str) -> str:
        """``error`` (the failed write, naming its table and cause) and the state the commit left."""
        cleanup = f"`equicycle warehouse cleanup --warehouse {self.root}`"
        parts = [error.rstrip(". ") + "."]
        if self.current_what:  # the repair before this run's own commit
            parts.append(f"It failed during {self.current_what}, before this run committed anything: nothing of "
                         f"this run was committed and the dataset version is unchanged.")
            if self.staged:
                parts.append(f"The samples this run staged ahead of its commit are orphans no reader sees: "
                             f"{cleanup} (or the next ingest or refresh) removes them.")
            parts.append("Fix the cause, then run the ingest again.")
            return " ".join(parts)
        parts.append("Committed: " + ("; ".join(self.committed) if self.committed else "nothing") + ".")
        left = [f"{t} ({n} rows)" for t, n in self.rows.items() if n]
        if left:
            parts.append("Not committed: " + "; ".join(left) + ".")
        fix = "free space on the warehouse's disk, then " if "disk is full" in error else "fix the cause, then "
        if self.dataset_after is None:
            parts.append(f"The dataset version is unchanged ({self.dataset_before})." if self.dataset_before
                         is not None else "The warehouse still has no dataset version.")
            if self.samples_done or self.staged:
                parts.append(f"This run's samples are orphans no reader sees: {cleanup} (or the next ingest or "
                             f"refresh) removes them.")
            parts.append(fix[0].upper() + fix[1:] + "run the ingest again (its files are not recorded yet).")
        else:
            parts.append(f"The new dataset version {self.dataset_after} holds this run's drives and samples.")
            if self.rows.get("files"):
                parts.append(f"To record the {self.n_files_of_drives} files of those drives in the files table: "
                             f"{fix}{cleanup} (or the next ingest or refresh) does it from the drives table.")
            if self.rows.get("quarantine"):
                parts.append(f"The {self.rows['quarantine']} quarantine records are lost: the next ingest reads "
                             f"those files again and says why it refuses them.")
        return " ".join(parts)


def storage_reason(e: BaseException) -> str:
    """A Delta/object-store write error as a user reads it: a full disk and read-only storage named
    first, the library's text after it (one line, shortened). Forgets a panic it caused."""
    take_last_panic()
    text = " ".join(str(e).split())
    low = text.lower()
    if "no space left" in low or "os error 28" in low:
        kind = "the disk is full (No space left on device)"
    elif "read-only file system" in low or "os error 30" in low:
        kind = "the storage is read-only (Read-only file system)"
    elif "permission denied" in low or "os error 13" in low:
        kind = "permission denied"
    else:
        return text[:400] or type(e).__name__
    return kind


def _sql_str(s: str) -> str:
    return "'" + str(s).replace("'", "''") + "'"


def _read(dt: DeltaTable, columns: Sequence[str] | None = None, filters: Any = None) -> pa.Table:
    """Read a Delta table snapshot with the datafusion engine.

    (Not ``to_pyarrow_dataset()``: with deltalake 1.7 and pyarrow 21 its scanner threads can outlive
    the interpreter and abort the process at exit, "terminate called without an active exception",
    delta-io/delta-rs#2184.)
    """
    tab = dt.to_pyarrow_table(columns=list(columns) if columns else None, filters=filters, engine="datafusion")
    return _plain_strings(tab)


def _plain_strings(tab: pa.Table) -> pa.Table:
    """``tab`` with string_view columns as string."""
    # datafusion hands strings back as string_view; the rest of the code (and pyarrow compute) wants string
    fields = [pa.field(f.name, pa.string() if f.type == pa.string_view() else
                       pa.large_string() if f.type == pa.large_string() else f.type, f.nullable) for f in tab.schema]
    return tab.cast(pa.schema(fields)) if fields != list(tab.schema) else tab


def _files_of_ingests(dt: DeltaTable, ingests: set[str]) -> list[str]:
    """The data files of ``dt`` whose ``ingest_id`` range (the Delta log's file statistics) meets
    ``ingests``; every file when the statistics are missing."""
    uris = dt.file_uris()
    try:
        acts = pa.table(dt.get_add_actions(flatten=True)).to_pydict()
        lo, hi, paths = acts["min.ingest_id"], acts["max.ingest_id"], acts["path"]
    except (KeyError, DeltaError, pa.ArrowException):
        return uris
    by_name = {u.rsplit("/", 1)[-1]: u for u in uris}
    out = []
    for path, a, b in zip(paths, lo, hi):
        uri = by_name.get(str(path).rsplit("/", 1)[-1])
        if uri is not None and (a is None or b is None or any(a <= i <= b for i in ingests)):
            out.append(uri)
    return out


def _row_groups(uris: Sequence[str]) -> Iterator[tuple[str, int]]:
    """(file, row group) of every row group of the Parquet files ``uris``, in order."""
    for uri in uris:
        for g in range(pq.ParquetFile(uri).metadata.num_row_groups):
            yield uri, g


def _joined(pieces: list[tuple[npt.NDArray[Any], ...]], cols: Sequence[str]) -> dict[str, npt.NDArray[Any]]:
    """A drive's pieces from several files ((k, column, ...) arrays) as one, in k order."""
    k = np.concatenate([p[0] for p in pieces])
    order = np.argsort(k, kind="stable")
    return {c: np.concatenate([p[i + 1] for p in pieces])[order] for i, c in enumerate(cols)}


def _conform(tab: pa.Table, schema: pa.Schema) -> pa.Table:
    """Select and cast ``tab`` to ``schema`` (adds missing nullable columns as nulls)."""
    cols = []
    for f in schema:
        if f.name in tab.column_names:
            col = tab[f.name]
            if col.type != f.type:
                col = col.cast(f.type)
            cols.append(col)
        elif f.nullable:
            cols.append(pa.nulls(tab.num_rows, f.type))
        else:
            raise WarehouseError(f"table is missing the required column {f.name!r}", column=f.name)
    return pa.Table.from_arrays(cols, schema=schema)


def utcnow() -> datetime:
    """Current time, UTC, microsecond resolution."""
    return datetime.now(UTC)


def json_str(obj: Any) -> str:
    """Compact, key-sorted JSON (for the profile/tags/quality columns)."""
    from equicycle.jsonable import jsonable

    return json.dumps(jsonable(obj), sort_keys=True, separators=(",", ":"))


def check_version(version: Any) -> None:
    """A dataset version asked for is None (the current one) or a whole number ≥ 0."""
    if version is not None and (isinstance(version, bool) or not isinstance(version, int) or version < 0):
        raise InputError(f"dataset version {version!r}: versions are whole numbers ≥ 0 "
                         "(`equicycle warehouse versions` lists them)", where="version", version=str(version))


def open_warehouse(warehouse: str | Warehouse | None) -> Warehouse:
    """The warehouse at ``warehouse`` (a folder or URI; default ``$EQUICYCLE_WAREHOUSE`` or data/warehouse)."""
    return warehouse if isinstance(warehouse, Warehouse) else Warehouse(warehouse)


__all__ = ["check_version", "open_warehouse", "Warehouse", "CommitOutcome", "TABLES", "SAMPLES_VERSION_KEY", "LOCK_NAME", "utcnow", "json_str"]
