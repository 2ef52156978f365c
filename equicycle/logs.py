"""One line per expected error in the logs: no traceback reaches a user unless they ask for it.

Prefect logs every failed task and flow run with its traceback (``exc_info``), and so do its
server and uvicorn for their own hiccups. For an error of this product
(:class:`~equicycle.errors.EquicycleError`: a bad order, an infeasible target, a quarantined
file...) the traceback says nothing the message does not, and the CLI prints that message once
more at the end. :func:`install` wraps the logging record factory so that such records, and every
record of Prefect's or uvicorn's own loggers, keep one line (``Type: message``) and lose the
traceback. ``EQUICYCLE_DEBUG=1`` keeps every traceback.
"""

from __future__ import annotations

import logging
import os
from typing import Any

from equicycle.errors import EquicycleError

#: loggers whose tracebacks are internal noise to a user of the CLI (kept under EQUICYCLE_DEBUG)
INTERNAL_LOGGERS = ("prefect", "uvicorn", "sqlalchemy", "httpx", "distributed")

_installed = False


def debug_enabled() -> bool:
    """``EQUICYCLE_DEBUG`` set to anything but ''/0/false: full tracebacks in the logs."""
    return os.environ.get("EQUICYCLE_DEBUG", "").strip().lower() not in ("", "0", "false", "no")


def _expected(exc: BaseException | None) -> bool:
    seen = 0
    while exc is not None and seen < 10:
        if isinstance(exc, EquicycleError):
            return True
        exc = exc.__cause__ or exc.__context__
        seen += 1
    return False


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def shorten(record: logging.LogRecord) -> logging.LogRecord:
    """Drop the traceback of a record for an expected error or from an internal logger (one line)."""
    if not record.exc_info or debug_enabled():
        return record
    exc = record.exc_info[1]
    internal = record.name.split(".", 1)[0] in INTERNAL_LOGGERS
    if exc is None or not (internal or _expected(exc)):
        return record
    msg = " ".join(record.getMessage().split())
    summary = _one_line(exc)
    record.msg = msg if " ".join(str(exc).split()) in msg else f"{msg} ({summary})"
    record.args = ()
    record.exc_info = None
    record.exc_text = None
    record.stack_info = None
    return record


def install() -> None:
    """Wrap the log record factory with :func:`shorten` (idempotent)."""
    global _installed
    if _installed:
        return
    base = logging.getLogRecordFactory()

    def factory(*args: Any, **kwargs: Any) -> logging.LogRecord:
        return shorten(base(*args, **kwargs))

    logging.setLogRecordFactory(factory)
    _installed = True


__all__ = ["INTERNAL_LOGGERS", "debug_enabled", "install", "shorten"]
