"""``equicycle reproduce``: the dissertation's tables and figures regenerated beside the paper's numbers.

Step: :func:`tasks.reproduce.step.reproduce` → :class:`~tasks.reproduce.step.ReproduceResult` (no Prefect
task: ``equicycle reproduce`` runs it). The names are imported on first use, so that a process that needs
only :mod:`tasks.reproduce.echo` (paper B's echo server, started with ``spawn``) starts in a fraction of
a second.
"""

from __future__ import annotations

from typing import Any

__all__ = ["ReproduceResult", "reproduce"]


def __getattr__(name: str) -> Any:
    if name in __all__:
        import tasks.reproduce.step as step

        return getattr(step, name)
    raise AttributeError(f"module 'tasks.reproduce' has no attribute {name!r}")
