"""The step of the rig stage: drive one cycle on a rig and record the run.

:func:`drive_and_record` is the one implementation behind ``equicycle rig run``, the stage's
Prefect task (:func:`tasks.rig.prefect_tasks.rig_run_task`) and the order flow. It returns a
:class:`RigResult` whose :meth:`~RigResult.to_dict` is the JSON the CLI prints and the order records.
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from equicycle.errors import InputError
from equicycle.jsonable import jsonable
from tasks.cycles import Cycle
from tasks.rig.base import Rig
from tasks.rig.params import RigParams
from tasks.rig.result import RigResult, rig_failure  # noqa: F401  (re-exported: the stage's result type)
from tasks.rig.runner import rig_metrics, run_on_rig
from tasks.vehicle import Vehicle, load_vehicle


def drive_and_record(cycle: Cycle, vehicle: Vehicle | str | None, rig: str | Rig = "simulated",
                     rig_params: RigParams | dict | str | None = None, *, trace: str | Path,
                     metrics_json: str | Path | None = None, store: bool = False, warehouse: str | None = None,
                     on_progress: Callable[[float], Any] | None = None,
                     relative_to: str | Path | None = None, cycle_grade: bool = True,
                     ambient_c: float | None = None, soc_initial: float | None = None) -> RigResult:
    """Drive ``cycle`` on ``rig`` (:func:`~tasks.rig.runner.run_on_rig`) and record the run.

    trace : the Parquet file of the run's trace; ``{run_id}`` in it becomes the run id's first 12 characters.
    metrics_json : also write the metrics (with ``wall_s`` and ``trace``) to this JSON file.
    relative_to : the JSON file names the trace relative to this folder (a delivery that is moved
        as a whole keeps valid references).
    store : store the run in the warehouse's ``rig_runs`` / ``rig_traces`` tables.
    cycle_grade : a cycle with a grade runs on its road profile (road-profile mode); False drives it
        on the rig file's road instead (flat by default). A rig file with another road than the
        cycle's is an :class:`~equicycle.errors.InputError` (:func:`tasks.rig.road.resolve_road`).
        The metrics carry ``road`` (mode, source, elevation gain/loss, grade range) and
        ``elevation_gain_m``; the trace ``grade_frac`` and ``elevation_m`` per sample.
    ambient_c : FASTSim only: the test cell's air temperature [°C] (:func:`tasks.rig.fastsim_backend.run_fastsim`).
    soc_initial : FASTSim only: one pass from this initial SOC [0..1] instead of FASTSim's own run.
    A link fault does not raise: the result has ``completed`` False and the metrics carry ``reason``.
    """
    if ambient_c is not None and rig != "fastsim":
        raise InputError("ambient_c: only FASTSim's thermal vehicles model the ambient; drive on rig 'fastsim'")
    if rig == "fastsim":  # FASTSim 3 powertrains: tasks/rig/fastsim_backend.py
        from tasks.rig.fastsim_backend import drive_and_record_fastsim

        c = cycle if cycle_grade or cycle.grade_frac is None else dataclasses.replace(cycle, grade_frac=None)
        return drive_and_record_fastsim(c, vehicle, trace=trace, metrics_json=metrics_json, store=store,
                                        warehouse=warehouse, relative_to=relative_to, on_progress=on_progress,
                                        ambient_c=ambient_c, soc_initial=soc_initial)
    veh = load_vehicle(vehicle)
    t0 = time.perf_counter()
    run = run_on_rig(cycle, veh, rig=rig, rig_params=rig_params or None, on_progress=on_progress,
                     cycle_grade=cycle_grade)
    metrics = jsonable(rig_metrics(run, veh))
    wall_s = time.perf_counter() - t0
    trace_path = str(run.write_trace(Path(str(trace).replace("{run_id}", run.run_id[:12]))))
    packets_path = None
    table = run.packet_table()
    if table is not None:  # every packet of the impaired link, beside the trace
        import pyarrow.parquet as pq

        packets_path = str(Path(trace_path).with_suffix(".packets.parquet"))
        pq.write_table(table, packets_path)
        metrics["packets"] = (Path(packets_path).relative_to(relative_to).as_posix() if relative_to is not None
                              else packets_path)
        run.packets = None  # written: the result stays small and picklable (Prefect and Dask move it)
    out = RigResult(run, metrics, trace_path, wall_s=wall_s)
    if metrics_json is not None:
        p = Path(metrics_json)
        p.parent.mkdir(parents=True, exist_ok=True)
        shown = Path(trace_path).relative_to(relative_to).as_posix() if relative_to is not None else trace_path
        p.write_text(json.dumps({**metrics, "wall_s": wall_s, "trace": shown}, indent=2, sort_keys=True) + "\n")
        out.metrics_path = str(p)
    if store:
        from tasks.rig.store import store_run

        out.stored = store_run(run, warehouse, metrics)
    return out


def drive_to_out(cycle: Cycle, vehicle: Vehicle | str | None, rig: str = "simulated",
                 rig_params: RigParams | dict | str | None = None, *, out: str | Path, out_format: str | None,
                 store: bool = False, warehouse: str | None = None, on_progress: Callable[[float], Any] | None = None,
                 cycle_grade: bool = True, soc_initial: float | None = None,
                 ambient_c: float | None = None) -> RigResult:
    """``rig run``'s step, on every rig (simulated, UDP, FASTSim): :func:`drive_and_record` with the trace
    where ``--out`` names it.

    out_format : None: ``out`` is a folder and the trace is ``out/CYCLE_RUNID.parquet``; ``parquet``: the
        trace is the file ``out``; ``csv``: the file ``out`` as CSV (the same columns, units in the header
        names), with the impaired link's packets beside it as ``out`` with the suffix ``.packets.parquet``.
    """
    import tempfile

    with tempfile.TemporaryDirectory(prefix="equicycle-rig-") as tmp:
        trace = (Path(out) / f"{cycle.name}_{{run_id}}.parquet" if out_format is None else
                 Path(out) if out_format == "parquet" else Path(tmp) / "trace.parquet")
        done = drive_and_record(cycle, vehicle, rig, rig_params, trace=trace, store=store, warehouse=warehouse,
                                on_progress=on_progress, cycle_grade=cycle_grade, soc_initial=soc_initial,
                                ambient_c=ambient_c)
        if out_format == "csv":
            import shutil

            import pyarrow.csv as pacsv
            import pyarrow.parquet as pq

            Path(out).parent.mkdir(parents=True, exist_ok=True)
            pacsv.write_csv(pq.read_table(done.trace), out)
            done.trace = str(out)
            if done.metrics.get("packets"):  # the packets were written beside the temporary trace
                to = Path(out).with_suffix(".packets.parquet")
                shutil.move(done.metrics["packets"], to)
                done.metrics["packets"] = str(to)
    return done


__all__ = ["RigResult", "drive_and_record", "drive_to_out", "rig_failure"]
