"""Prefect task wrappers of the refresh steps (:mod:`tasks.refresh.step`): thin, typed results.

The TPMs are staged by the categorise stage's own task (:func:`tasks.categorise.prefect_tasks.stage_tpm_task`).
Retries only errors on the allow-list of :func:`equicycle.errors.is_transient`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from prefect import task

from equicycle.errors import retry_if_transient
from tasks.categorise.step import StagedTPM
from tasks.ingest.step import IngestResult
from tasks.refresh import step
from tasks.refresh.step import RefreshPlan, RefreshReport, TPMAction


@task(name="plan-refresh")
def plan_refresh_task(warehouse: str | None, landing: str | None, sources: list[dict[str, Any]] | None,
                      vehicle: Any = "paper-d", rules: Any = None, report_dir: str = "out/refresh") -> RefreshPlan:
    return step.plan_refresh(warehouse, landing, sources, vehicle, rules, report_dir)


@task(name="update-categories", retries=1, retry_delay_seconds=5, retry_condition_fn=retry_if_transient)
def update_categories_task(plan: RefreshPlan) -> dict[str, Any]:
    return step.update_categories(plan.warehouse, plan.vehicle, plan.rules)


@task(name="find-changed-tpms", retries=1, retry_delay_seconds=5, retry_condition_fn=retry_if_transient)
def changed_tpms_task(plan: RefreshPlan) -> list[TPMAction]:
    return step.changed_tpms(plan.warehouse, plan.rules, plan.vehicle)


@task(name="write-refresh-report")
def refresh_report_task(plan: RefreshPlan, ingests: Sequence[IngestResult], categories: dict[str, Any],
                        tpms: Sequence[TPMAction], staged: Sequence[StagedTPM]) -> RefreshReport:
    """The refresh report, written beside the others and published as the ``fleet-db-refresh`` artifact."""
    from prefect.artifacts import create_markdown_artifact

    report = step.refresh_report(plan, ingests, categories, tpms, staged)
    report.files = step.write_refresh_report(plan.report_dir, report.to_dict())
    create_markdown_artifact(key="fleet-db-refresh", markdown=step.refresh_markdown(report.to_dict()),
                             description="latest fleet database refresh")
    return report


@task(name="compact-warehouse", retries=1, retry_delay_seconds=30, retry_condition_fn=retry_if_transient)
def compact_task(warehouse: str | None, min_files: int = 8, z_order_samples: bool = False) -> dict[str, Any]:
    """Compact the warehouse's small Delta files (:func:`tasks.refresh.compact.compact_warehouse`; never VACUUM)."""
    from tasks.refresh.compact import compact_warehouse

    return compact_warehouse(warehouse, min_files, z_order_samples)
