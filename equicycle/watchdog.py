"""A watchdog that ends helper processes when the process that started it dies, even by SIGKILL.

``python -m equicycle.watchdog``, started by the CLI with a pipe on its stdin
(:func:`equicycle.cli.server.prefect_server`). Each line the CLI writes is the pid of a process
to guard (the temporary Prefect server). When the pipe closes — the CLI closed it, or the kernel
did because the CLI died, however it died — every guarded process gets SIGTERM, SIGKILL after
5 s, and the watchdog exits. The pipe is open from the watchdog's start, before the server
exists; the CLI reports the server's pid within 20 ms of its start. (A child the CLI forks without
exec, e.g. a fork-based process pool, holds the pipe open until it exits too.)
"""

from __future__ import annotations

import os
import signal
import sys
import time


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except (ProcessLookupError, PermissionError):
        return False
    return True


def end(pids: list[int], grace_s: float = 5.0) -> None:
    """SIGTERM every pid, then SIGKILL those still there after ``grace_s``."""
    for pid in pids:
        try:
            os.kill(pid, signal.SIGTERM)
        except (ProcessLookupError, PermissionError):
            pass
    deadline = time.monotonic() + grace_s
    while time.monotonic() < deadline and any(_alive(p) for p in pids):
        time.sleep(0.05)
    for pid in pids:
        if _alive(pid):
            try:
                os.kill(pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass


def watch(stream=None) -> None:
    """Guard the pids read from ``stream`` (default stdin) until it closes, then end them."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C goes to the CLI, which stops its server itself
    pids: list[int] = []
    for line in stream if stream is not None else sys.stdin:
        line = line.strip()
        if line.isdigit() and int(line) not in pids:
            pids.append(int(line))
    end(pids)


if __name__ == "__main__":  # pragma: no cover - run as a process
    watch()
