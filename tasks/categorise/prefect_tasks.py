"""The Prefect task of the categorise stage: a thin wrapper of :func:`tasks.categorise.step.stage_tpm`.

It returns the :class:`~tasks.categorise.step.StagedTPM` unchanged (its ``to_dict`` is the JSON
form). Only errors on the transient allow-list (:func:`equicycle.errors.is_transient`: I/O,
commit conflicts) are retried; an unknown or empty category fails the same way every time.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from prefect import task

from equicycle.errors import retry_if_transient
from tasks.categorise.categories import Rules
from tasks.categorise.step import StagedTPM, stage_tpm


@task(name="stage-tpm", task_run_name="tpm {category}", retries=2, retry_delay_seconds=[2, 5],
      retry_condition_fn=retry_if_transient)
def stage_tpm_task(warehouse: Any, category: str, version: int | None = None, rules: Rules = None,
                   vehicle: Any = "paper-d", out_dir: str | Path | None = None, roads: bool = False,
                   dask: str | None = None) -> StagedTPM:
    """The category's TPM (and with ``roads`` its grade chain) for ``vehicle``: :func:`tasks.categorise.step.stage_tpm`
    (counted on the Dask cluster ``dask`` when given)."""
    return stage_tpm(warehouse, category, version, rules, vehicle, out_dir, roads, dask=dask)
