"""Thin Prefect tasks over the categorise stage (results are versions, ids and small dicts, not frames)."""

from __future__ import annotations

from typing import Any

from prefect import task

from tasks.categorise.categories import categorise_and_store
from tasks.categorise.stats import compute_drive_stats
from tasks.categorise.tpm_store import get_or_build_tpm, summary


def _wh(warehouse: Any):
    from tasks.ingest.warehouse import Warehouse

    return warehouse if hasattr(warehouse, "table_path") else Warehouse(warehouse)


@task(name="drive statistics", task_run_name="drive stats ({vehicle})")
def drive_stats_task(warehouse: Any = None, vehicle: str = "paper-d", version: int | None = None) -> dict[str, Any]:
    """Incrementally compute the drive_stats table; returns {version, n_new, dataset_version, ...}."""
    return compute_drive_stats(_wh(warehouse), vehicle, version)


@task(name="categorise")
def categorise_task(warehouse: Any = None, rules: str | None = None, version: int | None = None,
                    vehicle: str = "paper-d") -> dict[str, Any]:
    """Categorise a dataset version and record the memberships; returns counts per category and versions."""
    return categorise_and_store(_wh(warehouse), rules, version, vehicle)


@task(name="tpm", task_run_name="tpm {category}")
def tpm_task(category: str, warehouse: Any = None, version: int | None = None, rules: str | None = None,
             speed_bin_kmh: float = 1.0, accel_bin_mps2: float = 0.2, vehicle: str = "paper-d") -> dict[str, Any]:
    """Build or reuse the TPM of ``category``; returns its summary (tpm_id, dataset_version, counts...)."""
    tpm = get_or_build_tpm(_wh(warehouse), category, version, rules, speed_bin_kmh, accel_bin_mps2, vehicle)
    return summary(tpm)
