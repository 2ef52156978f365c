"""Prefect task wrappers of the order steps (:mod:`tasks.order.steps`; the refresh has :mod:`tasks.refresh.prefect_tasks`).

Thin by design: each task calls one plain function and returns paths, versions and small
dicts. Retries only errors on the allow-list of :func:`equicycle.errors.is_transient` (I/O,
commit conflicts, rig links); a bad order, an
infeasible target or a decode error fails the same way every time and is not retried.
"""

from __future__ import annotations

from typing import Any, Sequence

from prefect import task

from equicycle.errors import retry_if_transient
from tasks.order import steps
from tasks.order.model import resolve_targets, validate_order


@task(name="validate-order", task_run_name="validate {order_id}")
def validate_order_task(order: Any, warehouse: str | None = None, order_id: str = "order") -> dict[str, Any]:
    """Validate (every problem at once) and return the normalised order and its numeric targets."""
    wh = steps.open_warehouse(warehouse)
    o = validate_order(order, warehouse=wh)
    return {"order": o.model_dump(mode="json"), "targets": resolve_targets(o)}


@task(name="pin-dataset", retries=2, retry_delay_seconds=[2, 5], retry_condition_fn=retry_if_transient)
def pin_dataset_task(warehouse: str | None, dataset_version: int | None) -> dict[str, Any]:
    return steps.pin_dataset(warehouse, dataset_version)


@task(name="get-or-build-tpm", retries=2, retry_delay_seconds=[2, 5], retry_condition_fn=retry_if_transient)
def prepare_tpm_task(warehouse: str | None, category: str | None, filters: dict[str, Any] | None,
                     dataset_version: int, work_dir: str) -> dict[str, Any]:
    return steps.prepare_tpm(warehouse, category, filters, dataset_version, work_dir)


@task(name="transform-candidate", task_run_name="transform {out_stem}")
def transform_task(candidate: dict[str, Any], targets: dict[str, float], vehicle: Any,
                   inserts: Sequence[tuple[Sequence[float], Sequence[float]]], method: str, out_stem: str,
                   formats: Sequence[str]) -> dict[str, Any]:
    return steps.transform_one(candidate, targets, vehicle, inserts, method, out_stem, formats)


@task(name="rig-run", task_run_name="rig {out_json}", retries=1, retry_delay_seconds=5,
      retry_condition_fn=retry_if_transient)
def rig_task(equivalent: dict[str, Any], vehicle: Any, rig: str, rig_params: dict[str, Any] | None,
             out_json: str) -> dict[str, Any]:
    return steps.rig_one(equivalent, vehicle, rig, rig_params, out_json)


@task(name="write-report")
def report_task(stage_dir: str, order: dict[str, Any], targets: dict[str, float], tpm: dict[str, Any],
                candidates: list[dict[str, Any]], equivalents: list[dict[str, Any]],
                rig_runs: list[dict[str, Any] | None], pinned: dict[str, Any]) -> dict[str, Any]:
    return steps.write_order_report(stage_dir, order, targets, tpm, candidates, equivalents, rig_runs, pinned)
