"""Waits in the tests that follow the machine's load: a suite must not depend on the machine being quiet.

A wait of ``base_s`` on a quiet machine becomes ``base_s × max(1, L)``, L the 1-minute load average per
core (load 12 on 2 cores: six times as long), at most :data:`CAP_S`; :func:`wait_until` re-reads the
load at every poll, so a wait that began on a quiet machine grows when the machine gets busy, and polls
with backoff (0.1 s, ×1.5, at most 5 s) instead of at a fixed rate.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence
from typing import Any

#: the longest any scaled wait becomes [s]
CAP_S = 1800.0


def load_per_core() -> float:
    """The 1-minute load average per core (1.0 where it cannot be read)."""
    try:
        return os.getloadavg()[0] / (os.cpu_count() or 1)
    except OSError:
        return 1.0


def scaled_s(base_s: float, cap_s: float = CAP_S) -> float:
    """``base_s`` on a quiet machine, stretched by the load per core above 1, at most ``cap_s`` [s]."""
    return min(cap_s, base_s * max(1.0, load_per_core()))


def wait_until(pred: Callable[[], Any], base_s: float, what: str, procs: Sequence[Any] = (),
               first_poll_s: float = 0.1, max_poll_s: float = 5.0) -> Any:
    """Poll ``pred`` (an exception counts as not yet) until it returns something true, with backoff, for
    :func:`scaled_s` ``(base_s)`` re-read at each poll; an ``AssertionError`` naming ``what`` when a
    process of ``procs`` exits first or the time runs out."""
    start = time.monotonic()
    limit = scaled_s(base_s)
    poll = first_poll_s
    while True:
        for p in procs:
            if p.poll() is not None:
                raise AssertionError(f"{what}: process exited early with {p.returncode}")
        try:
            got = pred()
        except Exception:  # noqa: BLE001 - not up yet
            got = None
        if got:
            return got
        limit = max(limit, scaled_s(base_s))  # the machine got busier: the wait grows with it
        waited = time.monotonic() - start
        if waited >= limit:
            raise AssertionError(f"timed out after {waited:.0f} s (load {load_per_core():.1f} per core) "
                                 f"waiting for {what}")
        time.sleep(min(poll, limit - waited))
        poll = min(max_poll_s, poll * 1.5)


__all__ = ["CAP_S", "load_per_core", "scaled_s", "wait_until"]
