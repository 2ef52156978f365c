"""The Prefect task of the rig stage: a thin wrapper of :func:`tasks.rig.step.drive_and_record` (the fuel study runs from the CLI).

Each task calls the plain function. A link fault does not raise: it gives an incomplete run,
stored as such and reported with its reason (``completed=False``); rerunning it is a decision for
the flow. Only errors on the transient allow-list (:func:`equicycle.errors.is_transient`) are retried.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from prefect import task

from equicycle.errors import retry_if_transient
from tasks.cycles import Cycle, resolve_cycle
from tasks.rig.step import RigResult, drive_and_record


@task(name="rig-run", task_run_name="rig run {trace}", retries=1, retry_delay_seconds=5,
      retry_condition_fn=retry_if_transient)
def rig_run_task(cycle: str | Path | Cycle, vehicle: Any = None, rig: str = "simulated", rig_params: Any = None,
                 trace: str = "out/rig/trace.parquet", metrics_json: str | None = None, store: bool = False,
                 warehouse: str | None = None, relative_to: str | None = None, cycle_grade: bool = True,
                 ambient_c: float | None = None) -> RigResult:
    """Drive one cycle (library name, file or Cycle) on the rig: :func:`tasks.rig.step.drive_and_record`."""
    return drive_and_record(resolve_cycle(cycle), vehicle, rig, rig_params, trace=trace, metrics_json=metrics_json,
                            store=store, warehouse=warehouse, relative_to=relative_to, cycle_grade=cycle_grade,
                            ambient_c=ambient_c)
