"""Prefect task wrappers of Markov generation and selection (:mod:`tasks.markov.generate`).

Thin: each task loads the stored TPM by path, calls the plain function and returns paths and a
small summary dict (never frames or arrays). Generation is deterministic per (seed, k), so a
flow may fan out over seeds (one task per seed) or over candidate ranges and get the same cycles
whatever the split. Nothing here is retried: an infeasible request fails the same way every time.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

from prefect import task

from equicycle.jsonable import jsonable


def generate_and_write(tpm_path: str, targets: Any, vehicle: Any, psi: Sequence[float] | str, duration_s: float,
                       n: int, seed: int, out_dir: str, max_tries: int | None = None, workers: int = 1,
                       criteria: dict[str, Any] | None = None, time_budget_s: float | None = None) -> dict[str, Any]:
    """Plain function behind :func:`generate_candidates_task`: generate, write, summarise.

    ``criteria`` is a JSON-able mapping of :class:`tasks.markov.select.Criteria` windows
    (``duration_s``, ``idle_share``, ``distance_m``, ``mean_pos_speed_mps``, each [low, high]) plus
    optionally ``sa_max_distance`` (the category histogram is then the TPM's own occupancy).
    """
    from tasks.markov.generate import DEFAULT_MAX_TRIES, generate_candidates, write_candidates
    from tasks.markov.select import Criteria, category_sa_histogram
    from tasks.markov.tpm import TransitionMatrix

    tpm = TransitionMatrix.load(tpm_path)
    crit = None
    if criteria:
        c = dict(criteria)
        sa = c.pop("sa_max_distance", None)
        crit = Criteria(**c, sa_hist=category_sa_histogram(tpm) if sa is not None else None, sa_max_distance=sa)
    res = generate_candidates(tpm, targets, vehicle, psi=psi, duration_s=float(duration_s), n=int(n), seed=int(seed),
                              criteria=crit, workers=int(workers), max_tries=int(max_tries or DEFAULT_MAX_TRIES),
                              time_budget_s=time_budget_s)
    paths = write_candidates(res, Path(out_dir))
    return jsonable({**res.summary(),
                     "candidates": [{"path": str(p), **c.summary()} for p, c in zip(paths, res.candidates)]})


@task(name="generate-candidates", task_run_name="generate seed {seed} ({n} candidates)")
def generate_candidates_task(tpm_path: str, targets: Any, vehicle: Any, psi: Sequence[float] | str,
                             duration_s: float, n: int, seed: int, out_dir: str, max_tries: int | None = None,
                             workers: int = 1, criteria: dict[str, Any] | None = None,
                             time_budget_s: float | None = None) -> dict[str, Any]:
    """Generate ``n`` candidates of seed ``seed`` from the TPM file and write them to ``out_dir``."""
    return generate_and_write(tpm_path, targets, vehicle, psi, duration_s, n, seed, out_dir, max_tries, workers,
                              criteria, time_budget_s)
