"""The Prefect task of the ingest stage: a thin wrapper of :func:`tasks.ingest.step.ingest`, returning its :class:`~tasks.ingest.step.IngestResult`.

Reading a corrupt file is not retried (it fails the same way every time; the file is
quarantined inside :func:`tasks.ingest.step.ingest`); only the warehouse commit, which is
I/O, is retried — re-running a whole ingest is safe because files already committed are
duplicates and orphan samples of a failed run stay invisible.
"""

from __future__ import annotations

from pathlib import Path

from prefect import task

from equicycle.errors import retry_if_transient
from tasks.ingest.step import IngestResult, ingest


@task(name="ingest-files", retries=2, retry_delay_seconds=[2, 10], task_run_name="ingest {profile}",
      retry_condition_fn=retry_if_transient)
def ingest_task(paths: list[str], profile: str, warehouse: str | None = None, dask: str | None = None) -> IngestResult:
    """Ingest files/folders with a profile: :func:`tasks.ingest.step.ingest`, without progress calls
    (the files read on the Dask cluster ``dask`` when given)."""
    return ingest([Path(p) for p in paths], profile, warehouse, progress=False, dask=dask)
