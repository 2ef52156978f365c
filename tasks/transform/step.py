"""The step of the transformation stage: transform one cycle and write the result.

:func:`transform_and_write` is the one implementation behind ``equicycle transform``, the stage's
Prefect task (:func:`tasks.transform.prefect_tasks.transform_cycle_task`) and the order flow.
It returns a :class:`TransformedCycle` whose :meth:`~TransformedCycle.to_dict` is the JSON the
CLI prints and the order records.
"""

from __future__ import annotations

import json
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from equicycle.errors import EquicycleError, QualityBoundError
from equicycle.jsonable import jsonable
from tasks.cycle_export import write_cycle_files
from tasks.cycles import Cycle, write_cycle, write_cycle_csv
from tasks.quality import FleetReference, check_bounds, quality
from tasks.transform.core import TransformResult, transform
from tasks.transform.problem import TransformOptions
from tasks.vehicle import Vehicle, load_vehicle


@dataclass
class TransformedCycle:
    """What :func:`transform_and_write` made.

    name : name of the written cycle.
    input : name of the cycle that was transformed.
    paths : the files written (empty when the transformation failed).
    result : the solver's :class:`~tasks.transform.core.TransformResult` (None on failure).
    error, error_type : the message and class of the typed error of a failed transformation
        (only with ``keep_going``; otherwise the error is raised).
    seconds : wall time of the transformation. [s]
    """

    name: str
    input: str
    vehicle: str
    method: str
    paths: list[str] = field(default_factory=list)
    result: TransformResult | None = None
    error: str | None = None
    error_type: str | None = None
    seconds: float = 0.0
    quality: dict[str, Any] | None = None

    @property
    def ok(self) -> bool:
        """An equivalent cycle was delivered: solved, re-measured within tolerance, written."""
        return self.result is not None and self.result.ok and bool(self.paths)

    @property
    def status(self) -> str:
        """The solver's status, or the class of the error that kept the cycle from delivery."""
        if self.error_type is not None or self.result is None:
            return str(self.error_type)
        return self.result.status

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: the solver summary (targets, achieved, deviations, flags) and the files."""
        doc: dict[str, Any] = {"name": self.name, "cycle": self.input, "vehicle": self.vehicle,
                               "method": self.method, "status": self.status, "error": self.error,
                               "solve_s": self.seconds}
        if self.result is not None:
            doc.update(self.result.to_dict())
            doc["objective"] = self.result.extra.get("objective")
            doc["guards"] = self.result.extra.get("guards")
        if self.quality is not None:
            doc["quality"] = self.quality
        doc.update({"paths": list(self.paths), "out": self.paths[0] if self.paths else None})
        return jsonable(doc)


def transform_and_write(cycle: Cycle, targets: Mapping[str, float], vehicle: Vehicle | str | None, out: str | Path,
                        *, formats: Sequence[str] | None = None, name: str | None = None, source: str | None = None,
                        kind: str = "transformed", metadata: Mapping[str, Any] | None = None,
                        inserts: Sequence[tuple[Any, float]] = (), method: str = "nlp",
                        options: TransformOptions | Mapping[str, Any] | None = None,
                        keep_going: bool = False, fleet_ref: FleetReference | None = None,
                        quality_bounds: Mapping[str, Any] | None = None) -> TransformedCycle:
    """Transform ``cycle`` to ``targets`` (:func:`tasks.transform.transform`) and write it.

    out : with ``formats`` None, the file to write, exactly as named: CSV when its suffix is ``.csv`` in any
        case, else Parquet; otherwise a stem, written as
        ``stem.parquet`` and/or ``stem.csv`` per ``formats``.
    name, source : name and provenance of the written cycle (default ``<input>-transformed``,
        ``transformed from <input> (<method>)``).
    kind, metadata : the file's ``equicycle.kind`` and further ``equicycle.*`` metadata; the
        method is always recorded (``equicycle.method``).
    keep_going : record a typed failure (infeasible target, solver failure) in the result instead
        of raising it — an order replaces the candidate and goes on.
    fleet_ref : the category's fleet, for the realism figures of the quality section.
    quality_bounds : an order's bounds (:data:`tasks.quality.BOUNDS`); a cycle that breaks one is not
        delivered: its files are removed and :class:`~equicycle.errors.QualityBoundError` is raised (or,
        with ``keep_going``, recorded).

    The result carries the cycle-quality section (:func:`tasks.quality.quality`: its drivability
    beside the input's, the change, and with ``fleet_ref`` its realism).
    """
    veh = load_vehicle(vehicle)
    t0 = time.perf_counter()
    try:
        res = transform(cycle, dict(targets), veh, inserts=inserts, method=method, options=options)
    except EquicycleError as exc:
        if not keep_going:
            raise
        return TransformedCycle(name or f"{cycle.name}-transformed", cycle.name, veh.name, method,
                                error=str(exc), error_type=type(exc).__name__, seconds=time.perf_counter() - t0)
    seconds = time.perf_counter() - t0
    out_cycle = Cycle(name or res.cycle.name, res.cycle.speed_mps, res.cycle.dt_s, res.cycle.t0_s,
                      source=source or res.cycle.source, meta=res.cycle.meta, grade_frac=res.cycle.grade_frac,
                      grade_by=res.cycle.grade_by)
    md = {"equicycle.kind": kind, **(metadata or {}), "equicycle.method": method}
    if formats is None and Path(out).suffix.lower() == ".csv":  # the name as given (eq.CSV stays eq.CSV)
        paths = [str(write_cycle_csv(out_cycle, Path(out)))]
    elif formats is None:
        paths = [str(write_cycle(out_cycle, Path(out), metadata={k: str(v) for k, v in md.items()}))]
    else:
        paths = write_cycle_files(out_cycle, Path(out), formats, md)
    q = quality(veh, out_cycle.speed_mps, out_cycle.dt_s, v_input=cycle.speed_mps, ref=fleet_ref,
                grade=cycle.grade_frac)
    done = TransformedCycle(out_cycle.name, cycle.name, veh.name, method, paths, res, seconds=seconds, quality=q)
    if quality_bounds:
        q["bounds"] = check_bounds(q, dict(quality_bounds))
        broken = [b for b in q["bounds"] if not b["held"]]
        if broken:
            for f in paths:
                Path(f).unlink(missing_ok=True)
            done.paths = []
            done.error = (f"{out_cycle.name}: quality bound(s) not met: " + "; ".join(b["why"] for b in broken))
            done.error_type = "QualityBoundError"
            if not keep_going:
                raise QualityBoundError(done.error, bounds=[b["bound"] for b in broken])
    return done


def targets_metadata(targets: Mapping[str, float]) -> str:
    """The targets as the canonical JSON string stored in a cycle file's ``equicycle.targets``."""
    return json.dumps(jsonable(dict(targets)), sort_keys=True)


__all__ = ["TransformedCycle", "targets_metadata", "transform_and_write"]
