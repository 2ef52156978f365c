"""The Prefect task of the transformation stage: a thin wrapper of :func:`tasks.transform.step.transform_and_write`.

Returns the :class:`~tasks.transform.step.TransformedCycle` (file paths and the solver's
summary; its ``to_dict`` is the JSON form). Not retried: an infeasible target or a solver
failure fails the same way every time.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from prefect import task

from tasks.cycles import Cycle, resolve_cycle
from tasks.transform.step import TransformedCycle, transform_and_write


@task(name="transform-cycle", task_run_name="transform {out}")
def transform_cycle_task(cycle: str | Path | Cycle, targets: Mapping[str, float], out: str, vehicle: Any = "paper-d",
                         inserts: Sequence[tuple[Sequence[float], float]] = (), method: str = "nlp",
                         options: Mapping[str, Any] | None = None, formats: Sequence[str] | None = None,
                         name: str | None = None, source: str | None = None, kind: str = "transformed",
                         metadata: Mapping[str, Any] | None = None, keep_going: bool = False,
                         tpm_path: str | None = None, quality_bounds: Mapping[str, Any] | None = None
                         ) -> TransformedCycle:
    """Transform the cycle (library name, file or Cycle) to ``targets`` and write it to ``out``; with
    ``tpm_path`` the quality section measures realism against that chain, and ``quality_bounds`` are checked."""
    ref = None
    if tpm_path is not None:
        from tasks.markov.quality_ref import load_fleet_reference

        ref = load_fleet_reference(tpm_path)
    return transform_and_write(resolve_cycle(cycle), targets, vehicle, out, formats=formats, name=name, source=source,
                               kind=kind, metadata=metadata, inserts=inserts, method=method, options=options,
                               keep_going=keep_going, fleet_ref=ref, quality_bounds=quality_bounds)
