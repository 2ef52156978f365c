"""Flow ``compact-warehouse``: Delta's OPTIMIZE on every warehouse table but ``drives``, on a schedule.

The nightly refresh appends a few small files to most tables every night; this flow (the
``compact`` deployment of ``prefect.yaml``, weekly) bin-packs them (:mod:`tasks.refresh.compact`).
It never VACUUMs, so every dataset version an order pinned stays readable, and it never writes
``drives``, so the dataset version is unchanged.
"""

from __future__ import annotations

from typing import Any

from prefect import flow, get_run_logger

from tasks.refresh.prefect_tasks import compact_task


@flow(name="compact-warehouse", log_prints=True)
def compact_warehouse_flow(warehouse: str | None = None, min_files: int = 8,
                           z_order_samples: bool = False) -> dict[str, Any]:
    """Compact ``warehouse`` (default ``$EQUICYCLE_WAREHOUSE`` or data/warehouse); returns the per-table report."""
    report = compact_task(warehouse, min_files, z_order_samples)
    get_run_logger().info("compaction: %s → %s active files in %.1f s", report["files_before"], report["files_after"],
                          report["seconds"])
    return report
