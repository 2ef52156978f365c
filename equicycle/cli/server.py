"""The Prefect API the CLI's flows talk to: the configured one, or a temporary local server that
never outlives the CLI.

Without ``PREFECT_API_URL``, Prefect would start its own temporary server on the first flow run
and stop it at exit, but a CLI killed by SIGKILL (or a plain SIGTERM, which skips ``atexit``)
leaves that uvicorn process running, adopted by init. :func:`prefect_server` starts the same
server (Prefect's own :class:`~prefect.server.api.server.SubprocessASGIServer`) up front and
points ``PREFECT_API_URL`` at it for this process and its children (Dask workers included).

Nothing can outlive the CLI, at any instant: the watchdog (:mod:`equicycle.watchdog`) starts
first, holding a pipe from the CLI, as the leader of a process group of its own; the server is
then forked **into that group** (``setpgid`` runs in the child before it execs, so there is no
moment at which the server exists outside it). When the CLI dies the pipe closes and the
watchdog ends its whole group. The server's pid is also reported over the pipe.
"""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import tempfile
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any


def _drain_prefect_workers(timeout_s: float = 10.0) -> None:
    from prefect.events.worker import EventsWorker
    from prefect.logging.handlers import APILogWorker

    for worker in (APILogWorker, EventsWorker):
        try:
            worker.drain_all(timeout=timeout_s, at_exit=False)
        except Exception:  # noqa: BLE001 - a log that cannot be sent must not fail the command
            pass


class _InGroup:
    """``subprocess`` as Prefect's server module sees it while :class:`WatchedServer` starts: every
    Popen joins process group ``pgid``, its output going to ``log`` (the server's own shutdown
    messages, e.g. task_run_recorder's "Error flushing 1 events" tracebacks when it is stopped
    mid-flush, are not the command's output)."""

    def __init__(self, pgid: int, log: Any = None) -> None:
        self.pgid, self.log = pgid, log

    def __getattr__(self, name: str) -> Any:
        return getattr(subprocess, name)

    def Popen(self, *args: Any, **kwargs: Any) -> subprocess.Popen:  # noqa: N802 - the name it replaces
        if self.log is not None:
            kwargs.setdefault("stdout", self.log)
            kwargs.setdefault("stderr", subprocess.STDOUT)
        return subprocess.Popen(*args, process_group=self.pgid, **kwargs)


def watched_server_class(pgid: int, log: Any = None) -> type:
    """Prefect's SubprocessASGIServer whose uvicorn process starts in process group ``pgid``
    (writing to the file ``log`` when given)."""
    import prefect.server.api.server as api_server

    class WatchedServer(api_server.SubprocessASGIServer):
        def _run_uvicorn_command(self) -> subprocess.Popen:
            with _PATCH_LOCK:
                saved = api_server.subprocess
                api_server.subprocess = _InGroup(pgid, log)  # type: ignore[assignment]
                try:
                    return super()._run_uvicorn_command()
                finally:
                    api_server.subprocess = saved

    return WatchedServer


_PATCH_LOCK = threading.Lock()


def _report_pids(srv: Any, dog: subprocess.Popen, done: threading.Event) -> None:
    """Send the watchdog every pid the server gets while it starts (Prefect retries on a taken port)."""
    sent: set[int] = set()
    while True:
        proc = srv.server_process
        if proc is not None and proc.pid not in sent:
            sent.add(proc.pid)
            try:
                dog.stdin.write(f"{proc.pid}\n")
                dog.stdin.flush()
            except (OSError, ValueError):
                import logging

                logging.getLogger("equicycle").warning(
                    "the watchdog of the temporary Prefect server is gone; if this process is killed, end the "
                    "server (pid %s) yourself", proc.pid)
                return
        if done.wait(0.02):
            if srv.server_process is None or srv.server_process.pid in sent:
                return


@contextmanager
def prefect_server(timeout_s: float | None = None) -> Iterator[str | None]:
    """The API URL in use: the configured server's (nothing started) or a watched temporary one."""
    from prefect.settings import PREFECT_API_URL, temporary_settings

    if PREFECT_API_URL.value():
        yield PREFECT_API_URL.value()
        return
    # the watchdog leads its own group (setpgid before exec: the group exists when Popen returns)
    dog = subprocess.Popen([sys.executable, "-m", "equicycle.watchdog"], stdin=subprocess.PIPE, text=True,
                           process_group=0)
    log = tempfile.NamedTemporaryFile(prefix="equicycle-prefect-server-", suffix=".log", delete=False)  # noqa: SIM115
    srv = watched_server_class(dog.pid, log)()
    started = threading.Event()
    reporter = threading.Thread(target=_report_pids, args=(srv, dog, started), daemon=True)
    reporter.start()
    old = os.environ.get("PREFECT_API_URL")
    try:
        try:
            srv.start(timeout=int(timeout_s) if timeout_s else None)
        except BaseException:
            log.close()
            sys.stderr.write(f"the temporary Prefect server's output is in {log.name}\n")
            log = None
            raise
        finally:
            started.set()
            reporter.join(timeout=5)
        os.environ["PREFECT_API_URL"] = srv.api_url
        with temporary_settings(updates={PREFECT_API_URL: srv.api_url}):
            yield srv.api_url
    finally:
        _drain_prefect_workers()  # logs and events still queued go to the server before it stops
        if old is None:
            os.environ.pop("PREFECT_API_URL", None)
        else:
            os.environ["PREFECT_API_URL"] = old
        srv.stop()
        if log is not None:  # a clean run: the server's own output (its shutdown) is not kept
            log.close()
            with contextlib.suppress(OSError):
                os.unlink(log.name)
        try:
            dog.stdin.close()  # the watchdog ends what is left and exits
            dog.wait(timeout=10)
        except (OSError, subprocess.TimeoutExpired):  # pragma: no cover
            dog.kill()
