"""Prefect task wrapper of the transformation (thin: calls :func:`tasks.transform.transform`).

Returns the output path and a small JSON-ready summary, never frames. Not retried: an
infeasible target or a solver failure fails the same way every time.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping, Sequence

from prefect import task

from equicycle.jsonable import jsonable
from tasks.cycles import resolve_cycle, write_cycle
from tasks.transform.core import transform


@task(name="transform-cycle", task_run_name="transform {cycle} → {out}")
def transform_cycle_task(cycle: str, targets: Mapping[str, float], out: str, vehicle: Any = "paper-d",
                         inserts: Sequence[tuple[Sequence[float], float]] = (), method: str = "nlp",
                         options: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Transform the cycle (library name or file) to ``targets``; write Parquet to ``out``."""
    c = resolve_cycle(cycle)
    res = transform(c, dict(targets), vehicle, inserts=[(list(v), float(t)) for v, t in inserts], method=method,
                    options=options)
    p = write_cycle(res.cycle, Path(out), metadata={"equicycle.method": method})
    return jsonable({**res.to_dict(), "out": str(p)})
