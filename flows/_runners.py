"""Task runners for the flows' fan-out: threads by default, a Dask cluster on request.

``dask`` is ``None`` (threads in the flow's process), ``"local"`` (a local two-worker,
one-thread-per-worker process cluster through prefect-dask) or a scheduler address
(``tcp://host:8786``).

Dask workers report their task runs to the flow's Prefect API. A worker without
``PREFECT_API_URL`` would start a temporary Prefect server of its own (and keep it), so the API in
use is exported to the environment the local cluster's workers inherit, and the workers of an
external cluster are asked for theirs before any task is sent: a cluster whose workers have none
is refused with the command that fixes it.
"""

from __future__ import annotations

import os

from equicycle.cluster import LOCAL_CLUSTER
from equicycle.errors import InputError


def _api_url() -> str:
    from prefect.settings import PREFECT_API_URL

    url = PREFECT_API_URL.value()
    if not url:
        raise InputError("a Dask fan-out needs a Prefect API its workers can reach: set PREFECT_API_URL (the CLI "
                         "sets it to its temporary server)", where="dask")
    return url


def check_workers(address: str, api_url: str, timeout_s: float = 30.0) -> int:
    """The number of workers of the cluster at ``address``, after checking that each has ``PREFECT_API_URL``."""
    from distributed import Client

    try:
        with Client(address, timeout=timeout_s) as client:
            urls = client.run(lambda: os.environ.get("PREFECT_API_URL"))
    except OSError as exc:
        raise InputError(f"dask={address}: cannot reach the Dask scheduler ({exc})", where="dask") from None
    if not urls:
        raise InputError(f"dask={address}: the cluster has no workers", where="dask")
    missing = sorted(w for w, u in urls.items() if not u)
    if missing:
        raise InputError(f"dask={address}: workers {', '.join(missing)} have no PREFECT_API_URL, so each would start "
                         f"its own temporary Prefect server; start them with PREFECT_API_URL={api_url} dask worker "
                         f"{address}", where="dask", workers=missing)
    return len(urls)


def task_runner(dask: str | None = None, max_workers: int = 2):
    if dask in (None, "", "none", "threads"):
        from prefect.task_runners import ThreadPoolTaskRunner

        return ThreadPoolTaskRunner(max_workers=max_workers)
    from prefect_dask import DaskTaskRunner

    if dask == "local":
        os.environ["PREFECT_API_URL"] = _api_url()  # inherited by the local cluster's worker processes
        return DaskTaskRunner(cluster_kwargs=dict(LOCAL_CLUSTER))
    if "://" in dask:
        check_workers(dask, _api_url())
        return DaskTaskRunner(address=dask)
    raise InputError(f"dask={dask!r}: use 'local', a scheduler address like tcp://host:8786, or leave it unset",
                     where="dask")
