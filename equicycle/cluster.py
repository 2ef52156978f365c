"""A Dask cluster for the stages' own fan-out (ingest's reading, TPM counting): ``dask`` is
``"local"`` (a local cluster like the orders' one, :data:`LOCAL_CLUSTER`), a scheduler address
(``tcp://host:8786``) or an open ``distributed.Client``.

The stages send plain functions (no Prefect task runs) to the workers and gather their results in
the driver, which alone writes the warehouse. One :func:`dask_client` context opened around a whole
flow (:func:`dask_session`) serves every stage inside it, so a refresh starts its local cluster once.
Workers of an external cluster need this repository importable and the warehouse's storage reachable
(for S3: the same ``AWS_*`` environment); a local cluster's workers inherit both from the driver.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

from equicycle.errors import InputError

#: the local cluster of ``dask="local"`` (orders' fan-out and stages alike): two single-threaded worker processes
LOCAL_CLUSTER = {"n_workers": 2, "threads_per_worker": 1, "processes": True, "dashboard_address": None}

_OPEN: dict[str, list[Any]] = {}  # spec → [client, cluster] of an enclosing dask_session ([] until first used)


def check_spec(dask: Any) -> None:
    """InputError for a ``dask`` value that is neither None, ``"local"``, an address nor a client."""
    if dask is None or not isinstance(dask, str) or dask == "local" or "://" in dask:
        return
    raise InputError(f"dask={dask!r}: use 'local', a scheduler address like tcp://host:8786, or leave it unset",
                     where="dask")


def _open(dask: str) -> list[Any]:
    """[client, cluster or None] for a spec; InputError naming the address when it cannot be reached."""
    from distributed import Client, LocalCluster

    if dask == "local":
        cluster = LocalCluster(**LOCAL_CLUSTER)
        return [Client(cluster), cluster]
    try:
        client = Client(dask, timeout=30)
    except (OSError, TimeoutError) as exc:
        raise InputError(f"dask={dask}: cannot reach the Dask scheduler ({exc})", where="dask") from None
    if not client.scheduler_info().get("workers"):
        client.close()
        raise InputError(f"dask={dask}: the cluster has no workers", where="dask")
    return [client, None]


def _close(opened: list[Any]) -> None:
    for x in opened:
        if x is not None:
            x.close()


@contextmanager
def dask_client(dask: Any) -> Iterator[Any]:
    """The ``distributed.Client`` of ``dask`` (see the module docstring) for the ``with`` block: the
    client given, the one of an enclosing :func:`dask_session` of the same spec (opened on its first
    use), or a new one (closed at the end, with its local cluster)."""
    check_spec(dask)
    if dask is None:
        raise InputError("dask_client: no cluster asked for (dask is None)", where="dask")
    if not isinstance(dask, str):
        yield dask
        return
    if dask in _OPEN:
        if not _OPEN[dask]:
            _OPEN[dask][:] = _open(dask)
        yield _OPEN[dask][0]
        return
    opened = _open(dask)
    try:
        yield opened[0]
    finally:
        _close(opened)


@contextmanager
def dask_session(dask: Any) -> Iterator[None]:
    """One cluster of ``dask`` for a whole flow: every :func:`dask_client` of the same spec inside the
    block uses it. It is opened on the first use (a flow with nothing to do starts none) and closed at
    the end. ``dask`` None or a client: nothing to open."""
    check_spec(dask)
    if not isinstance(dask, str) or dask in _OPEN:
        yield
        return
    _OPEN[dask] = []
    try:
        yield
    finally:
        _close(_OPEN.pop(dask))


def n_workers(client: Any) -> int:
    """Workers of the cluster (at least 1)."""
    return max(1, len(client.scheduler_info().get("workers") or {}))


def gather_in_order(client: Any, fn: Any, items: list[Any], *args: Any, window: int = 0) -> Iterator[Any]:
    """``fn(item, *args)`` for each item on the cluster, yielded in the order of ``items``, with at most
    ``window`` (default 2 per worker) submitted and not yet consumed (bounded memory in the driver). A
    worker's exception is raised here, at its item."""
    window = window or 2 * n_workers(client)
    pending: list[Any] = []
    it = iter(items)
    for item in it:
        pending.append(client.submit(fn, item, *args, pure=False))
        if len(pending) >= window:
            break
    while pending:
        fut = pending.pop(0)
        nxt = next(it, _END)
        if nxt is not _END:
            pending.append(client.submit(fn, nxt, *args, pure=False))
        res = fut.result()
        fut.release()
        yield res


_END = object()
