"""Prefect task wrappers of the rig stage (thin; plain functions in :mod:`tasks.rig`).

Each task calls the plain function and returns small JSON-able dicts (metrics, paths,
warehouse versions), never traces. A rig run is not retried: a link fault gives an incomplete
run, which is stored as such and reported with its reason (``completed=False``) — rerunning is a
decision for the flow, not a transparent retry.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from prefect import task

from equicycle.jsonable import jsonable


def run_and_store(cycle: str, vehicle: Any = None, rig: str = "simulated", rig_params: Any = None,
                  warehouse: str | None = None, trace_dir: str | None = None, store: bool = True) -> dict[str, Any]:
    """Plain function behind :func:`rig_run_task`: run, write the trace, store, summarise."""
    from tasks.rig.runner import rig_metrics, run_on_rig
    from tasks.rig.store import store_run

    run = run_on_rig(cycle, vehicle, rig, rig_params)
    m = rig_metrics(run)
    out: dict[str, Any] = {k: v for k, v in m.items() if k != "j2951_parts"}
    if trace_dir is not None:
        out["trace"] = str(run.write_trace(Path(trace_dir) / f"{run.cycle_name}_{run.run_id[:12]}.parquet"))
    if store:
        out["stored"] = store_run(run, warehouse, m)
    return jsonable(out)


@task(name="rig-run", task_run_name="rig run {cycle}")
def rig_run_task(cycle: str, vehicle: Any = None, rig: str = "simulated", rig_params: Any = None,
                 warehouse: str | None = None, trace_dir: str | None = None, store: bool = True) -> dict[str, Any]:
    """Drive one cycle (library name or file path) on the rig; metrics, trace path, rig_runs version."""
    return run_and_store(cycle, vehicle, rig, rig_params, warehouse, trace_dir, store)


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
