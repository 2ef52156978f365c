"""The ingest loop: files in, one atomic warehouse commit out.

For each file (folders are expanded; a folder with ``metadata.yaml`` is one ROS 2 bag):

1. hash it (sha256; a ROS 2 bag folder hashes its file names and contents in name order);
2. skip it as a *duplicate* if that sha256 is already in the warehouse or earlier in the batch;
3. read it with the profile's reader, normalise it to 1 Hz drives (:mod:`.normalise`);
4. on *any* exception from 1–3, *quarantine* it with the reason and go on with the next file.

Then everything is committed at once (:meth:`Warehouse.commit`): samples, then drives
(= the new dataset version), then quarantine and file records. A large batch stages its samples
in chunks of :data:`SAMPLES_CHUNK_ROWS` ahead of the commit (:meth:`Warehouse.stage_samples`):
they stay invisible until the drives commit names them, so memory is bounded and the commit is
still one. The commit holds the warehouse's
commit lock and re-checks the sha256s first, so a file another ingest committed while this one was
reading is reported as a duplicate (``committed_meanwhile: true``), not committed twice.

With ``dask=`` (``"local"``, a scheduler address or a client) steps 1 and 3 run on a Dask cluster's
workers, a batch of consecutive files per task (:func:`_ingest_on_dask`); their results are taken
in file order by the same code (:meth:`_Run.take`), so steps 2 and 4 and the commit, and with them
the drive ids, samples, duplicates and quarantine, are those of a one-process run.

Example
-------
>>> from tasks.ingest.step import ingest
>>> res = ingest(["data/sample/cmap"], "data/sample/profiles/cmap.yaml", "data/warehouse")
>>> res.table_version, len(res.ingested), len(res.quarantined)
"""

from __future__ import annotations

import fnmatch
import hashlib
import math
import uuid
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, TypedDict

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from equicycle.cluster import check_spec, dask_client, gather_in_order, n_workers
from equicycle.errors import EquicycleError, IngestError, WarehouseError
from schemas.warehouse import (
    DERIVED_COLUMNS,
    DRIVES_SCHEMA,
    EXTRA_COLUMNS,
    FILES_SCHEMA,
    QUARANTINE_SCHEMA,
    SAMPLES_SCHEMA,
)
from tasks.ingest.grade import GRADE_SOURCES
from tasks.ingest.normalise import Drive, normalise
from tasks.ingest.profile import SourceProfile, load_profile
from tasks.ingest.readers import FORMATS, SUFFIXES, detect_format, effective_suffix, read_source
from tasks.ingest.warehouse import Warehouse, json_str, utcnow

_CHUNK = 1 << 20
#: samples kept in memory before they are staged to the warehouse ahead of the commit (≈ 150 MB)
SAMPLES_CHUNK_ROWS = 2_000_000


class IngestedFile(TypedDict):
    """A file that went in: its drives, samples, notes, and drives per grade source (``measured``, ``altitude``, ``none``)."""

    file: str
    sha256: str
    format: str
    drive_ids: list[str]
    samples: int
    notes: list[str]
    grade_sources: dict[str, int]


class Quarantined(TypedDict, total=False):
    """A file (or, with ``drive_id``, one drive of it) that was refused: the error class and the reason."""

    file: str
    sha256: str | None
    error: str
    reason: str
    drive_id: str


@dataclass
class IngestResult:
    """What an ingest run did; ``to_dict()`` is the CLI's ``--json`` output."""

    ingest_id: str
    warehouse: str
    table_version: int | None
    ingested: list[IngestedFile] = field(default_factory=list)
    duplicates: list[dict[str, Any]] = field(default_factory=list)   # file, sha256, reason (, duplicate_of,
    #                                                                   committed_meanwhile)
    quarantined: list[Quarantined] = field(default_factory=list)
    #: drives left out because a stored drive (or an earlier one of this run) has the same content:
    #: file, drive_id, duplicate_of (drive id), duplicate_of_file, reason
    duplicate_drives: list[dict[str, Any]] = field(default_factory=list)
    #: files whose drives an interrupted earlier run had committed (this run recorded them): file, sha256
    recovered: list[dict[str, Any]] = field(default_factory=list)
    #: what this run repaired first: files_repaired (files-table rows recorded from the drives table after
    #: an interrupted commit), orphan_samples_removed (samples rows of runs that never committed)
    repairs: dict[str, int] = field(default_factory=dict)

    @property
    def drive_ids(self) -> list[str]:
        return [d for r in self.ingested for d in r["drive_ids"]]

    @property
    def n_samples(self) -> int:
        return int(sum(r["samples"] for r in self.ingested))

    @property
    def grade_sources(self) -> dict[str, int]:
        """Drives committed by this run per grade source: ``measured``, ``altitude``, ``none`` (flat)."""
        out = {s: 0 for s in GRADE_SOURCES}
        for r in self.ingested:
            for s, n in (r.get("grade_sources") or {}).items():
                out[s] = out.get(s, 0) + n
        return out

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["grade_sources"] = self.grade_sources
        return d


def sha256_of(path: str | Path) -> str:
    """sha256 (hex) of a file, or of a ROS 2 bag folder (file names and contents, in name order)."""
    p = Path(path)
    h = hashlib.sha256()
    if p.is_dir():
        for f in sorted(q for q in p.rglob("*") if q.is_file()):
            h.update(str(f.relative_to(p)).encode() + b"\0")
            _feed(h, f)
        return h.hexdigest()
    _feed(h, p)
    return h.hexdigest()


def _feed(h: hashlib._Hash, f: Path) -> None:
    with open(f, "rb") as fh:
        while chunk := fh.read(_CHUNK):
            h.update(chunk)


def _suffixes_of(fmt: str) -> set[str]:
    if fmt == "auto":
        return set(SUFFIXES)
    return {s for s, f in SUFFIXES.items() if f == fmt}


def expand_paths(paths: Iterable[str | Path], profile: SourceProfile,
                 refused: dict[Path, str] | None = None) -> list[Path]:
    """Files to ingest: files as given; folders searched recursively for the profile's formats.

    A folder holding ``metadata.yaml`` is one ROS 2 bag. In folders, ``profile.include`` globs
    (default: the format's suffixes) select files and ``profile.exclude`` globs drop them.
    Paths that do not exist are kept (and later quarantined as missing). A symbolic link in a
    folder is followed only when its target is inside that folder: one out of it (``/``,
    ``/dev/zero``, another user's files) or a loop is kept with its reason in ``refused``
    (quarantined), never read.
    """
    out: list[Path] = []
    suffixes = _suffixes_of(profile.format)
    for raw in paths:
        p = Path(raw)
        if not p.is_dir() or (p / "metadata.yaml").is_file():
            out.append(p)
            continue
        bag_dirs = sorted(m.parent for m in p.rglob("metadata.yaml")) if profile.format in ("auto", "rosbag2") else []
        for f in sorted(p.rglob("*")):
            if any(b == f or b in f.parents for b in bag_dirs):
                continue
            if f.is_symlink():
                why = _link_outside(f, p)
                if why is not None:
                    if refused is not None:
                        refused[f] = why
                        out.append(f)
                    continue
            if not f.is_file():
                if refused is not None and f.exists() and not f.is_dir() and _claimed(f, profile, suffixes):
                    refused[f] = (f"{f}: not a regular file (a FIFO, socket or device); ingest reads regular files "
                                  f"only, and did not open it")
                    out.append(f)
                continue
            if _claimed(f, profile, suffixes):
                out.append(f)
        out.extend(bag_dirs)
    # keep order, drop repeats of the same path
    seen: set[Path] = set()
    uniq = []
    for p in out:
        key = p.resolve() if p.exists() else p
        if key not in seen:
            seen.add(key)
            uniq.append(p)
    return uniq


def _claimed(f: Path, profile: SourceProfile, suffixes: set[str]) -> bool:
    """Whether the folder entry ``f`` is one the profile's include/exclude globs and formats select."""
    if profile.include:
        if not any(fnmatch.fnmatch(f.name, g) for g in profile.include):
            return False
    elif effective_suffix(f) not in suffixes:
        return False
    return not any(fnmatch.fnmatch(f.name, g) for g in profile.exclude)


def _link_outside(f: Path, root: Path) -> str | None:
    """Why the symbolic link ``f`` in the folder ``root`` is not followed (None: its target is inside)."""
    try:
        target = f.resolve(strict=True)
        inside = target.is_relative_to(root.resolve(strict=True))
    except (OSError, RuntimeError):  # a loop, or a link to nothing
        return f"{f}: a symbolic link that leads nowhere (a loop or a missing target); not read"
    if inside:
        return None
    return (f"{f}: a symbolic link to {target}, outside the folder {root}; ingest follows no link out of the "
            f"folder it was given (copy the file in, or give it by name)")


def _reason(e: BaseException) -> str:
    if isinstance(e, EquicycleError):
        return e.message
    msg = str(e).strip().splitlines()[0] if str(e).strip() else ""
    return f"{type(e).__name__}: {msg}"[:500] if msg else type(e).__name__


def _check_file(p: Path, refused: str | None = None) -> None:
    if refused is not None:
        raise IngestError(refused, file=str(p))
    if p.is_symlink() and not p.exists():
        raise IngestError(f"{p}: a symbolic link that leads nowhere (a loop or a missing target)", file=str(p))
    if p.exists() and not (p.is_file() or p.is_dir()):
        raise IngestError(f"{p}: not a regular file (a FIFO, socket or device such as /dev/zero); ingest reads "
                          f"regular files and folders only", file=str(p))
    if not p.exists():
        raise IngestError(f"{p}: no such file or folder", file=str(p))
    if p.is_file() and p.stat().st_size == 0:
        raise IngestError(f"{p}: zero-length file (nothing to read); re-copy it from the logger", file=str(p))


def _vehicle_id(p: Path, profile: SourceProfile) -> str:
    if profile.vehicle_id:
        return profile.vehicle_id
    parent = p.parent.name if p.is_file() or not p.exists() else p.parent.name
    return parent or p.stem


def drive_id_of(sha256: str, index: int) -> str:
    """Deterministic drive id: first 16 hex digits of the source sha256, then the segment index."""
    return f"{sha256[:16]}-{index:04d}"


def ingest(paths: Sequence[str | Path], profile: str | Path | dict | SourceProfile,
           warehouse: str | Path | Warehouse | None = None,
           progress: Callable[[int, int], None] | bool | None = None,
           on_file: Callable[[Path], None] | None = None, dask: Any = None) -> IngestResult:
    """Ingest files or folders into the warehouse as one atomic commit.

    Parameters
    ----------
    paths : files or folders (folders are searched, see :func:`expand_paths`).
    profile : a :class:`SourceProfile`, a profile file (YAML/JSON) or a dict.
    warehouse : a :class:`Warehouse` or its path/URI (default: ``$EQUICYCLE_WAREHOUSE``).
    progress : called as ``progress(files_done, files_total)`` before the first file and after
        each one (the CLI draws its progress bar from it); None or False: no calls.
    on_file : called with each file before it is read (for callers' own progress; with ``dask``,
        before its result is taken in).
    dask : None (read in this process), ``"local"``, a scheduler address or a ``distributed.Client``:
        hash, read and normalise the files on the cluster's workers (:func:`_ingest_on_dask`);
        the results are taken in file order and committed here, so the warehouse gets the same
        content (drive ids, samples, duplicates, quarantine) as without.

    Returns
    -------
    IngestResult with ``ingested`` (file, drive_ids, samples), ``duplicates``, ``quarantined``
    (file, reason) and ``table_version`` (the dataset version after the run).
    """
    check_spec(dask)
    prof = load_profile(profile)
    wh = warehouse if isinstance(warehouse, Warehouse) else Warehouse(warehouse)
    refused: dict[Path, str] = {}
    files = expand_paths(paths, prof, refused)
    ingest_id = uuid.uuid4().hex[:16]
    with wh.running(ingest_id):  # a repair by another process leaves the samples this run stages alone
        if dask is not None:
            return _ingest_on_dask(files, prof, wh, ingest_id, progress, on_file, refused, dask)
        return _ingest(files, prof, wh, ingest_id, progress, on_file, refused)


def _ingest(files: list[Path], prof: SourceProfile, wh: Warehouse, ingest_id: str,
            progress: Callable[[int, int], None] | bool | None, on_file: Callable[[Path], None] | None,
            refused: dict[Path, str] | None = None) -> IngestResult:
    run = _Run(wh, prof, ingest_id)
    report = progress if callable(progress) else None
    if report is not None:
        report(0, len(files))
    for i_file, p in enumerate(files):
        if report is not None and i_file:
            report(i_file, len(files))
        if on_file is not None:
            on_file(p)
        hashed = hash_file(p, (refused or {}).get(p))
        run.take(p, hashed, lambda p=p, h=hashed: read_file(p, prof, h.sha, run.context()), i_file, len(files))
    if report is not None:
        report(len(files), len(files))
    return run.commit(len(files))


@dataclass
class FileRead:
    """What hashing (``sha``) and then reading one file (``fmt``, ``norm``, ``drives``) gave, or the
    error (class name, reason) that quarantines it; picklable (a Dask worker makes it)."""

    sha: str | None = None
    fmt: str | None = None
    error: tuple[str, str] | None = None
    norm: Any = None
    #: per drive of ``norm.drives``: (drive id, content sha256, drives-table row); its samples are
    #: ``norm``'s arrays, shaped into the table's columns where they are committed
    drives: list[tuple[str, str, dict[str, Any]]] = field(default_factory=list)


@dataclass(frozen=True)
class ReadContext:
    """What a drive row needs beyond the file and the profile: the run's ingest id and time, the profile's JSON."""

    ingest_id: str
    now: Any
    profile_json: str
    tags_json: str


def hash_file(p: Path, refused: str | None = None) -> FileRead:
    """The file's checks and sha256 (:class:`FileRead` with ``sha``), or the error that quarantines it."""
    try:
        _check_file(p, refused)
        return FileRead(sha=sha256_of(p))
    except (KeyboardInterrupt, SystemExit):
        raise
    except BaseException as e:  # noqa: BLE001 - any failure quarantines the file
        return FileRead(error=(type(e).__name__, _reason(e)))


def read_file(p: Path, prof: SourceProfile, sha: str, ctx: ReadContext) -> FileRead:
    """Read and normalise a hashed file, and prepare each drive's id, content hash and row; any
    exception is the error that quarantines it."""
    fmt: str | None = None
    try:
        fmt = prof.format if prof.format != "auto" else detect_format(p)
        fmt, trace = read_source(p, prof.model_copy(update={"format": fmt}))
        norm = normalise(trace, prof.segmentation, prof.limits)
    except (KeyboardInterrupt, SystemExit):
        raise
    except BaseException as e:  # noqa: BLE001 - any reader failure quarantines the file
        return FileRead(sha=sha, fmt=fmt, error=(type(e).__name__, _reason(e)))
    vid = _vehicle_id(p, prof)
    drives = []
    for d in norm.drives:
        did = drive_id_of(sha, d.index)
        drives.append((did, drive_content_sha256(d),
                       _drive_row(did, vid, p, sha, fmt, ctx.profile_json, ctx.tags_json, d, ctx.ingest_id, ctx.now)))
    return FileRead(sha=sha, fmt=fmt, norm=norm, drives=drives)


#: most files in one worker task (fewer when that leaves a worker idle)
BATCH_FILES = 16


def read_batch(batch: list[tuple[str, str | None]], prof: SourceProfile, ctx: ReadContext,
               known: frozenset[str]) -> list[tuple[FileRead, FileRead | None]]:
    """On a worker: (hashed, read) per file of ``batch`` ((path, refusal reason) pairs); ``read`` is
    None when hashing failed or the sha256 is in ``known`` (the driver leaves those out unread)."""
    out: list[tuple[FileRead, FileRead | None]] = []
    for path, refused in batch:
        p = Path(path)
        hashed = hash_file(p, refused)
        skip = hashed.error is not None or hashed.sha in known
        out.append((hashed, None if skip else read_file(p, prof, hashed.sha, ctx)))
    return out


def batches(files: list[Path], workers: int) -> list[list[Path]]:
    """Consecutive runs of ``files``: ≤ :data:`BATCH_FILES` each, and ≥ 4 per worker when there are enough files."""
    size = max(1, min(BATCH_FILES, math.ceil(len(files) / (4 * workers))))
    return [files[k:k + size] for k in range(0, len(files), size)]


def _ingest_on_dask(files: list[Path], prof: SourceProfile, wh: Warehouse, ingest_id: str,
                    progress: Callable[[int, int], None] | bool | None, on_file: Callable[[Path], None] | None,
                    refused: dict[Path, str] | None, dask: Any) -> IngestResult:
    """:func:`_ingest` with the hashing, reading and normalising on the workers of the cluster ``dask``:
    batches of consecutive files (:func:`read_batch`, :func:`batches`), taken in file order a few
    batches ahead at most (:func:`equicycle.cluster.gather_in_order`) by the same :meth:`_Run.take`;
    duplicates, quarantine, staging and the one commit stay here, so the warehouse gets the same
    content as in one process. A lost worker or an interrupt fails the run before its commit."""
    run = _Run(wh, prof, ingest_id)
    report = progress if callable(progress) else None
    if report is not None:
        report(0, len(files))
    refused = refused or {}
    with dask_client(dask) as client:
        known = client.scatter([frozenset(run.known)], broadcast=True)[0]  # one object, not its items
        groups = batches(files, n_workers(client))
        items = [[(str(p), refused.get(p)) for p in g] for g in groups]
        i_file = 0
        for group, results in zip(groups, gather_in_order(client, read_batch, items, prof, run.context(), known)):
            for p, (hashed, got) in zip(group, results):
                if report is not None and i_file:
                    report(i_file, len(files))
                if on_file is not None:
                    on_file(p)
                run.take(p, hashed, lambda p=p, h=hashed, g=got: g if g is not None else
                         read_file(p, prof, h.sha, run.context()), i_file, len(files))
                i_file += 1
    if report is not None:
        report(len(files), len(files))
    return run.commit(len(files))


class _Run:
    """One ingest run's state: what it has read so far (rows for each table, samples staged ahead) and its result."""

    def __init__(self, wh: Warehouse, prof: SourceProfile, ingest_id: str) -> None:
        self.wh, self.prof = wh, prof
        self.ingest_id = ingest_id
        self.now = utcnow()
        fixed = wh.repair(auto=True)  # what killed runs left: files rows of an interrupted commit, orphan samples
        self.repaired_sha = set(fixed.get("files_repaired_sha256") or [])
        self.known = wh.known_sha256()
        self.res = IngestResult(ingest_id=self.ingest_id, warehouse=wh.root, table_version=wh.version(),
                                repairs={"files_repaired": int(fixed.get("files_repaired", 0)),
                                         "orphan_samples_removed": int(fixed.get("rows_removed", 0))})
        self.first_of: dict[str, str] = {}  # sha256 → the file of this run that had it first
        self.contents = wh.known_drive_contents()  # content_sha256 → (drive_id, file): the same drive again
        self.profile_json, self.tags_json = prof.to_json(), json_str(prof.tags)
        self.sample_parts: list[dict[str, np.ndarray]] = []
        self.staged_rows, self.staged_version = 0, None
        self.drive_rows: list[dict[str, Any]] = []
        self.q_rows: list[dict[str, Any]] = []
        self.f_rows: list[dict[str, Any]] = []

    def quarantine(self, p: Path, sha: str | None, fmt: str | None, error: str, reason: str,
                   drive_id: str | None = None) -> None:
        """Record a refused file (or one drive of it) once: in the result and as a quarantine row."""
        q = Quarantined(file=str(p), sha256=sha, error=error, reason=reason)
        if drive_id is not None:
            q["drive_id"] = drive_id
        self.res.quarantined.append(q)
        self.q_rows.append({"file": q["file"], "sha256": sha, "format": fmt, "error": error, "reason": reason,
                            "ingest_id": self.ingest_id, "time": self.now})

    def context(self) -> ReadContext:
        return ReadContext(self.ingest_id, self.now, self.profile_json, self.tags_json)

    def take(self, p: Path, hashed: FileRead, read: Callable[[], FileRead], i_file: int = 0, n_files: int = 1) -> None:
        """One file in the batch's order: quarantined if hashing failed, left out if seen before, else
        ``read()`` (called only then) is quarantined or added."""
        if hashed.error is not None:
            self.quarantine(p, None, None, *hashed.error)
            return
        if self.seen_before(p, hashed.sha):
            return
        got = read()
        if got.error is not None:
            self.quarantine(p, got.sha, got.fmt, *got.error)
            return
        self.add_file(p, got.sha, got.fmt, got.norm, i_file, n_files, got.drives)

    def seen_before(self, p: Path, sha: str) -> bool:
        """True for a file already in the warehouse or earlier in this run (recorded as a duplicate, or
        as recovered when an interrupted earlier run had committed its drives)."""
        if sha in self.repaired_sha:
            self.repaired_sha.discard(sha)
            self.res.recovered.append({"file": str(p), "sha256": sha})
            self.first_of[sha] = str(p)
            return True
        if sha in self.known:
            dup = {"file": str(p), "sha256": sha, "reason": "same content (sha256) as a file already in the warehouse"}
            if sha in self.first_of:
                dup.update(reason=f"same content (sha256) as {self.first_of[sha]} in this run",
                           duplicate_of=self.first_of[sha])
            self.res.duplicates.append(dup)
            return True
        self.first_of[sha] = str(p)
        return False

    def add_file(self, p: Path, sha: str, fmt: str, norm: Any, i_file: int = 0, n_files: int = 1,
                 prepared: list[tuple[str, str, dict[str, Any]]] | None = None) -> None:
        """A file that was read: its drives' samples and rows (``prepared`` by :func:`read_file`, else made
        here), its rejected drives quarantined, its drives that repeat a stored one (or one of this run)
        left out as duplicates by content."""
        self.known.add(sha)
        vid = _vehicle_id(p, self.prof)
        ids = []
        n_samp = 0
        by_source: dict[str, int] = {}
        for i_drive, d in enumerate(norm.drives):
            if prepared:
                did, csha, row = prepared[i_drive]
            else:
                did = drive_id_of(sha, d.index)
                csha, row = drive_content_sha256(d), None
            if csha in self.contents:  # the same drive (speeds and start) again: from this file or another one
                of_id, of_file = self.contents[csha]
                where = "earlier in this file" if of_file == str(p) else f"from {of_file}"
                norm.notes.append(f"drive {did} ({d.n_samples} s) has the same content as drive {of_id} {where}; "
                                  f"not stored again (a duplicate by content)")
                self.res.duplicate_drives.append({"file": str(p), "drive_id": did, "duplicate_of": of_id,
                                                  "duplicate_of_file": of_file,
                                                  "reason": f"same content as drive {of_id} {where}"})
                continue
            self.contents[csha] = (did, str(p))
            ids.append(did)
            n_samp += d.n_samples
            src = d.quality.get("grade", {}).get("source", "none")
            by_source[src] = by_source.get(src, 0) + 1
            self.sample_parts.append(_sample_columns(did, self.ingest_id, d))
            self.staged_rows += d.n_samples
            if row is None:
                row = _drive_row(did, vid, p, sha, fmt, self.profile_json, self.tags_json, d, self.ingest_id, self.now)
            self.drive_rows.append(row | {"content_sha256": csha})
        if self.staged_rows >= SAMPLES_CHUNK_ROWS:  # bounded memory: the samples go ahead, the commit stays one
            try:
                self.staged_version = self.wh.stage_samples(_samples_table(self.sample_parts),
                                                            {"ingest_id": self.ingest_id,
                                                             "operation": "stage_samples"})
            except WarehouseError as e:
                earlier = (" The samples it staged before are orphans no reader sees: `equicycle warehouse cleanup "
                           f"--warehouse {self.wh.root}` (or the next ingest or refresh) removes them."
                           if self.staged_version is not None else "")
                raise WarehouseError(f"{e.message.rstrip('.')} (staging this run's samples ahead of its commit, "
                                     f"after {i_file + 1} of {n_files} files). Committed: nothing of this run; "
                                     f"the dataset version is unchanged.{earlier} Fix the cause, then run the ingest "
                                     f"again.", **e.context) from None
            self.sample_parts.clear()
            self.staged_rows = 0
        for r in norm.rejected:  # implausible drives left out: quarantined with the reason, the rest goes on
            did = drive_id_of(sha, r["index"])
            self.quarantine(p, sha, fmt, "ImplausibleDrive",
                            f"drive {did} (from t = {r['t0_s']:.6g} s, {r['n_samples']} s): {r['reason']}", did)
        if norm.rejected and not ids:  # nothing of it went in: not recorded, so a fixed profile can ingest it
            self.known.discard(sha)
            return
        self.f_rows.append({"sha256": sha, "file": str(p), "format": fmt, "n_drives": len(ids), "n_samples": n_samp,
                            "notes": json_str(norm.notes), "ingest_id": self.ingest_id, "time": self.now})
        self.res.ingested.append(IngestedFile(file=str(p), sha256=sha, format=fmt, drive_ids=ids, samples=n_samp,
                                              notes=norm.notes, grade_sources=by_source))

    def commit(self, n_files: int) -> IngestResult:
        """Commit everything at once; files another run committed meanwhile are reported as duplicates."""
        res = self.res
        drives = pa.Table.from_pylist(self.drive_rows, schema=DRIVES_SCHEMA)
        meta = {"ingest_id": self.ingest_id, "n_files": n_files, "n_ingested": len(res.ingested),
                "n_duplicates": len(res.duplicates), "n_quarantined": len(res.quarantined),
                "n_drives": drives.num_rows, "n_samples": int(pc.sum(drives["n_samples"]).as_py() or 0)}
        # guarded commit: files another run committed since `known` was read are dropped, reported as duplicates
        out = self.wh.commit(_samples_table(self.sample_parts), drives,
                             pa.Table.from_pylist(self.q_rows, schema=QUARANTINE_SCHEMA),
                             pa.Table.from_pylist(self.f_rows, schema=FILES_SCHEMA), meta=meta,
                             staged_samples_version=self.staged_version)
        res.table_version = out.version
        if out.dropped_sha256:
            kept = []
            for r in res.ingested:
                if r["sha256"] in out.dropped_sha256:
                    res.duplicates.append({"file": r["file"], "sha256": r["sha256"], "committed_meanwhile": True})
                else:
                    kept.append(r)
            res.ingested = kept
        return res


def drive_content_sha256(d: Drive) -> str:
    """sha256 of a drive's content: its 1 Hz speeds (float64, little-endian bytes) and its start — the
    wall-clock start time (ISO) when known, else the time of its first sample on the source's clock
    (so the two halves of a clock reset differ). Two drives with the same value are the same recording."""
    h = hashlib.sha256(np.ascontiguousarray(d.speed_mps, dtype="<f8").tobytes())
    start = d.start_time.isoformat() if d.start_time is not None else f"t0={float(d.t0_s)!r}"
    h.update(b"\0" + start.encode())
    return h.hexdigest()


def _sample_columns(drive_id: str, ingest_id: str, d: Drive) -> dict[str, np.ndarray]:
    n = d.n_samples
    cols: dict[str, Any] = {"drive_id": (drive_id, n), "ingest_id": (ingest_id, n),
                            "k": np.arange(n, dtype=np.int32), "t_s": np.arange(n, dtype=np.float64),
                            "speed_mps": d.speed_mps.astype(np.float64)}
    for c in EXTRA_COLUMNS:
        cols[c] = d.extras.get(c)
    cols["grade_frac"] = d.grade_frac  # None: flat (null)
    return cols


def _samples_table(parts: list[dict[str, Any]]) -> pa.Table:
    if not parts:
        return SAMPLES_SCHEMA.empty_table()
    arrays = []
    for f in SAMPLES_SCHEMA:
        if f.name in ("drive_id", "ingest_id"):
            vals = [p[f.name][0] for p in parts]
            counts = np.array([p[f.name][1] for p in parts])
            dict_arr = pa.DictionaryArray.from_arrays(pa.array(np.repeat(np.arange(len(parts)), counts), pa.int32()),
                                                      pa.array(vals, pa.string()))
            arrays.append(dict_arr.cast(pa.string()))
        elif f.name in EXTRA_COLUMNS or f.name in DERIVED_COLUMNS:
            chunks = [p[f.name] if p[f.name] is not None else np.full(p["k"].size, np.nan) for p in parts]
            x = np.concatenate(chunks)
            arrays.append(pa.array(x, pa.float64(), mask=~np.isfinite(x)))
        else:
            arrays.append(pa.array(np.concatenate([p[f.name] for p in parts]), f.type))
    return pa.Table.from_arrays(arrays, schema=SAMPLES_SCHEMA)


def _drive_row(did: str, vid: str, p: Path, sha: str, fmt: str, profile_json: str, tags_json: str, d: Drive,
               ingest_id: str, now: Any) -> dict[str, Any]:
    return {"drive_id": did, "vehicle_id": vid, "source_file": str(p), "source_sha256": sha, "source_format": fmt,
            "profile": profile_json, "start_time": d.start_time, "duration_s": d.duration_s,
            "distance_m": d.distance_m, "max_speed_mps": d.max_speed_mps, "mean_pos_speed_mps": d.mean_pos_speed_mps,
            "n_samples": d.n_samples, "tags": tags_json, "quality": json_str(d.quality), "ingest_id": ingest_id,
            "ingested_at": now}


__all__ = ["IngestResult", "IngestedFile", "Quarantined", "drive_id_of", "expand_paths", "ingest", "sha256_of", "FORMATS"]
