"""The rig stage's result type, :class:`RigResult`, in a module of its own.

Both rig back-ends make one: the closed-loop rigs through :func:`tasks.rig.step.drive_and_record`
and FASTSim through :func:`tasks.rig.fastsim_backend.drive_and_record_fastsim` (to which the step
dispatches ``rig="fastsim"``); neither back-end imports the step.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from equicycle.jsonable import jsonable
from tasks.rig.base import RigRun


@dataclass
class RigResult:
    """What :func:`drive_and_record` made.

    run : the :class:`~tasks.rig.base.RigRun` (complete or not; never serialised).
    metrics : :func:`~tasks.rig.runner.rig_metrics` of the run (fuel, J2951, violations).
    trace : the Parquet trace written.
    metrics_path : the metrics JSON written (when asked for).
    stored : the ``rig_runs`` version the run was stored as (when stored).
    wall_s : wall time of the run and its metrics. [s]
    """

    run: RigRun
    metrics: dict[str, Any]
    trace: str
    metrics_path: str | None = None
    stored: dict[str, Any] | None = None
    wall_s: float = 0.0

    @property
    def completed(self) -> bool:
        return bool(self.run.completed)

    @property
    def failure(self) -> str | None:
        """Why the run does not count (None: it does); see :func:`rig_failure`."""
        return rig_failure(self.metrics)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: completion and its reason, fuel, J2951, violations, link statistics, files."""
        return jsonable({"name": self.run.cycle_name, "path": self.metrics_path, **self.metrics,
                         "wall_s": self.wall_s, "trace": self.trace, "stored": self.stored})


def rig_failure(metrics: dict[str, Any]) -> str | None:
    """Why a run's metrics do not count as a driven cycle: it did not complete (the reason), or it
    completed without valid metrics (too short to measure). None when it counts."""
    if not metrics.get("completed"):
        return f"the rig run did not complete: {metrics.get('reason') or 'no reason given'}"
    if not metrics.get("valid", True):
        return "the rig run completed but gave no valid metrics (fewer than 10 samples driven)"
    return None


__all__ = ["RigResult", "rig_failure"]
