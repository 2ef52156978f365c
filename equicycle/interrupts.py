"""Ctrl-C and the processes the product starts: the parent handles it, the children never see it.

A terminal's Ctrl-C goes to the whole process group. A spawned child that is still importing when it
arrives would print a traceback of its own before the parent says "aborted". :func:`sigint_ignored`
starts children with SIGINT ignored from their first instruction (a spawned Python keeps an ignored
SIGINT ignored), and the parent, which handles the interrupt, stops them.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager


@contextmanager
def sigint_ignored() -> Iterator[None]:
    """Within the block SIGINT is ignored (processes started here inherit that); restored after.
    Off the main thread (where signals cannot be set) the block runs unchanged."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


__all__ = ["sigint_ignored"]
