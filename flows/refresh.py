"""Flow ``refresh-fleet-db``: ingest what is new, update statistics and categories, rebuild the
TPMs whose inputs changed, write a refresh report.

Incremental: files are recognised by sha256, so with nothing new no ingest runs, the
statistics and category steps find nothing to add and no table gets a new version. A refresh
killed mid-way leaves the previous dataset intact (the warehouse commits samples before the
drives rows that make them visible); re-running it ingests what is still missing and nothing
twice. Ingests run one after the other: the warehouse has a single writer per table. With
``dask`` (``"local"`` or a scheduler address) one cluster is opened for the run: the ingests read
their files on its workers and the stale TPMs are counted there (:mod:`equicycle.cluster`); the
commits stay in this process, and the result is the same as without.
"""

from __future__ import annotations

from typing import Any

from prefect import flow, get_run_logger

from equicycle.cluster import dask_session
from tasks.categorise.prefect_tasks import stage_tpm_task
from tasks.ingest.prefect_tasks import ingest_task
from tasks.refresh.prefect_tasks import (
    changed_tpms_task,
    plan_refresh_task,
    refresh_report_task,
    update_categories_task,
)


@flow(name="refresh-fleet-db", log_prints=True)
def refresh_fleet_db(landing: str | None = None, sources: list[dict[str, Any]] | None = None,
                     warehouse: str | None = None, vehicle: str = "paper-d", rules: str | None = None,
                     report_dir: str = "out/refresh", dask: str | None = None) -> dict[str, Any]:
    """Refresh the fleet database from ``landing`` (see :func:`tasks.refresh.step.discover_sources`)
    and/or ``sources`` (``[{"profile": PATH, "paths": [FILE, ...]}]``); ``dask``: None (one process),
    ``"local"`` or a scheduler address for the ingests' reading and the TPMs' counting.

    Returns the refresh report (versions before/after, ingests, categories, TPMs, report paths).
    """
    plan = plan_refresh_task(warehouse, landing, sources, vehicle, rules, report_dir)
    with dask_session(dask):  # opened on the first use: a refresh with nothing new starts no cluster
        ingests = [ingest_task(g["paths"], g["profile"], plan.warehouse, dask=dask) for g in plan.fresh]
        categories = update_categories_task(plan)
        tpms = changed_tpms_task(plan)
        staged = [stage_tpm_task(plan.warehouse, t.category, t.tpm_dataset_version, plan.rules, plan.vehicle,
                                 dask=dask) for t in tpms if t.action == "stale"]
    report = refresh_report_task(plan, ingests, categories, tpms, staged)
    get_run_logger().info("refresh: dataset version %s → %s, %s new file(s)", plan.version_before,
                          report.version_after, plan.n_new)
    return report.to_dict()
