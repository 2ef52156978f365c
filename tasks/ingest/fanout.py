"""Ingest on a Dask cluster: the workers hash, read and normalise the files, the driver commits.

The files are cut into batches in their order; each worker task hashes the files of one batch
(:func:`tasks.ingest.step.hash_file`) and reads and normalises those not already in the
warehouse (:func:`tasks.ingest.step.read_file`: drive ids, content hashes, sample columns and
drive rows), returning them. The driver takes the results in file order, a few batches ahead at
most (:func:`equicycle.cluster.gather_in_order`), through the same :meth:`_Run.take` as a
one-process ingest: duplicates by file and by drive content, quarantine, staging of samples ahead
and the one atomic commit are the driver's, so the warehouse gets the same drive ids, samples,
quarantine and versions whatever the cluster. A worker's failure to read a file quarantines it
as in one process; a lost worker or an interrupt fails the run before its commit (the last good
version stays).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

from equicycle.cluster import dask_client, gather_in_order, n_workers
from tasks.ingest.profile import SourceProfile
from tasks.ingest.step import FileRead, IngestResult, ReadContext, _Run, hash_file, read_file
from tasks.ingest.warehouse import Warehouse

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


def ingest_on_dask(files: list[Path], prof: SourceProfile, wh: Warehouse, ingest_id: str,
                   progress: Callable[[int, int], None] | bool | None, on_file: Callable[[Path], None] | None,
                   refused: dict[Path, str] | None, dask: Any) -> IngestResult:
    """:func:`tasks.ingest.step._ingest` with the reading on the cluster ``dask`` (see the module docstring)."""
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
