"""Prefect task wrappers of the rig stage (thin; plain functions in :mod:`tasks.rig`).

Each task calls the plain function. A link fault does not raise: it gives an incomplete run,
stored as such and reported with its reason (``completed=False``); rerunning it is a decision for
the flow. Only errors on the transient allow-list (:func:`equicycle.errors.is_transient`) are retried.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from prefect import task

from equicycle.errors import retry_if_transient
from equicycle.jsonable import jsonable
from tasks.cycles import Cycle, resolve_cycle
from tasks.rig.step import RigResult, drive_and_record


@task(name="rig-run", task_run_name="rig run {trace}", retries=1, retry_delay_seconds=5,
      retry_condition_fn=retry_if_transient)
def rig_run_task(cycle: "str | Path | Cycle", vehicle: Any = None, rig: str = "simulated", rig_params: Any = None,
                 trace: str = "out/rig/trace.parquet", metrics_json: str | None = None, store: bool = False,
                 warehouse: str | None = None, relative_to: str | None = None) -> RigResult:
    """Drive one cycle (library name, file or Cycle) on the rig: :func:`tasks.rig.step.drive_and_record`."""
    return drive_and_record(resolve_cycle(cycle), vehicle, rig, rig_params, trace=trace, metrics_json=metrics_json,
                            store=store, warehouse=warehouse, relative_to=relative_to)


def fuel_study_from(cycles_dir: str | None = None, generate: int | None = None, seed: int = 0, vehicle: Any = None,
                    rig_params: Any = None, out_dir: str = "out/study", duration_s: float = 600.0) -> dict[str, Any]:
    """Plain function behind :func:`fuel_study_task`."""
    from tasks.rig.fuel_study import fuel_study, generate_study_cycles, read_cycles_dir

    if cycles_dir is not None:
        cycles, source = read_cycles_dir(cycles_dir), {"source": "cycles", "folder": cycles_dir}
    else:
        cycles, source = generate_study_cycles(int(generate or 100), seed=seed, vehicle=vehicle, duration_s=duration_s)
    res = fuel_study(cycles, vehicle, rig_params, seed=seed, out_dir=out_dir)
    return jsonable({**res.summary, "cycles_source": source, "dropped": res.dropped})


@task(name="fuel-mtf-study", task_run_name="fuel vs MTF study")
def fuel_study_task(cycles_dir: str | None = None, generate: int | None = None, seed: int = 0, vehicle: Any = None,
                    rig_params: Any = None, out_dir: str = "out/study", duration_s: float = 600.0) -> dict[str, Any]:
    """Paper C §4 fuel study; r², MAPE, n_fit, n_validate and the plot path."""
    return fuel_study_from(cycles_dir, generate, seed, vehicle, rig_params, out_dir, duration_s)
