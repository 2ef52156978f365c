"""Task runners for the flows' fan-out: threads by default, a Dask cluster on request.

``dask`` is ``None`` (threads in the flow's process), ``"local"`` (a local two-worker,
one-thread-per-worker process cluster through prefect-dask) or a scheduler address
(``tcp://host:8786``).
"""

from __future__ import annotations

from equicycle.errors import InputError

LOCAL_CLUSTER = {"n_workers": 2, "threads_per_worker": 1, "processes": True, "dashboard_address": None}


def task_runner(dask: str | None = None, max_workers: int = 2):
    if dask in (None, "", "none", "threads"):
        from prefect.task_runners import ThreadPoolTaskRunner

        return ThreadPoolTaskRunner(max_workers=max_workers)
    from prefect_dask import DaskTaskRunner

    if dask == "local":
        return DaskTaskRunner(cluster_kwargs=dict(LOCAL_CLUSTER))
    if "://" in dask:
        return DaskTaskRunner(address=dask)
    raise InputError(f"dask={dask!r}: use 'local', a scheduler address like tcp://host:8786, or leave it unset",
                     where="dask")
