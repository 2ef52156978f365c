"""``equicycle order``, ``equicycle refresh`` and ``equicycle serve``: the orchestration commands.

``order`` validates the order first (every problem listed at once, before any work), then runs
the ``cycle-order`` flow; ``refresh`` runs ``refresh-fleet-db``; ``serve`` serves the
deployments of ``prefect.yaml`` (nightly refresh + on-demand orders) until interrupted.
Without a Prefect API configured (``PREFECT_API_URL``) the flows run against Prefect's
temporary local server.
"""

from __future__ import annotations

from contextlib import contextmanager
from pathlib import Path
from typing import Optional

import typer

from equicycle.cli.options import DASK
from equicycle.cli.output import console, emit_json, err_console, table

JSON = typer.Option(False, "--json", help="machine-readable output on stdout")
WAREHOUSE = typer.Option(None, "--warehouse", help="warehouse folder or URI (default $EQUICYCLE_WAREHOUSE or data/warehouse)")


@contextmanager
def prefect_session(json_out: bool = False):
    """Settings for flows run from the CLI: a patient start of a temporary Prefect server (the
    machine may be busy) that dies with the CLI (:mod:`equicycle.cli.server`), unless a server is
    configured; under --json only warnings are logged."""
    import logging
    import os

    from prefect.settings import (
        PREFECT_SERVER_ANALYTICS_ENABLED,
        PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS,
        temporary_settings,
    )

    from equicycle.cli.server import prefect_server

    updates = {PREFECT_SERVER_ANALYTICS_ENABLED: False}
    if "PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS" not in os.environ:
        updates[PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS] = 180
    if json_out:
        logging.getLogger("prefect").setLevel(logging.WARNING)
    with temporary_settings(updates=updates), prefect_server():
        yield


def order_cmd(order: Path = typer.Argument(..., help="order JSON file (schema: schemas/order.json)"),
              out: Path = typer.Option(Path("out"), "--out", help="output root; delivery goes to OUT/<order_id>/"),
              warehouse: Optional[str] = WAREHOUSE,
              dask_address: Optional[str] = typer.Option(None, "--dask-address",
                                                         help="'local' (2-worker local cluster) or tcp://host:port"),
              json_out: bool = JSON) -> None:
    """Run a cycle order: generate, transform, drive on the rig, report, deliver with a manifest."""
    from tasks.order.model import validate_order
    from tasks.order.step import open_warehouse

    o = validate_order(order, warehouse=open_warehouse(warehouse))  # all problems at once, before any work
    from equicycle.storage import check_writable_dir

    check_writable_dir(out, "the order's output folder", "--out")  # a file, read-only or full: said before any work
    _check_warehouse_for(o, warehouse)
    from flows.order import cycle_order

    with prefect_session(json_out), _storage_errors_name(out, "the order's output folder", "--out"):
        res = cycle_order(order=o.model_dump(mode="json"), warehouse=warehouse, out=str(out), dask=dask_address)
    if json_out:
        emit_json(res)
        return
    rows = [{"cycle": c["name"], "status": c.get("status"), "path": c.get("path"),
             "fuel_l_per_100km": c.get("fuel_l_per_100km")} for c in res["cycles"]]
    console.print(table(rows, title=f"order {res['order_id']} (dataset version {res['dataset_version']})",
                        fmt={"fuel_l_per_100km": ".2f"}))
    console.print(f"report: {res['report_html']}  (checks {'passed' if res['passed'] else 'FAILED'})")
    console.print(f"manifest: {res['manifest']}")


@contextmanager
def _storage_errors_name(folder: Path | str, what: str, option: str):
    """A full disk or read-only storage met inside a flow (after the up-front check passed: the disk
    filled meanwhile) as one error naming the folder, not a bare errno."""
    import errno as _errno

    from equicycle.errors import EquicycleError
    from equicycle.storage import os_reason

    try:
        yield
    except OSError as e:
        if e.errno not in (_errno.ENOSPC, _errno.EROFS, _errno.EACCES, _errno.EDQUOT):
            raise
        at = f" ({e.filename})" if e.filename else ""
        raise EquicycleError(f"cannot write {what} {Path(folder).resolve()}{at}: {os_reason(e)}; nothing was "
                             f"delivered (the staging folder was removed); free space or fix {option}, then run "
                             f"it again", path=str(folder)) from None


def _check_warehouse_for(o, warehouse: Optional[str]) -> None:
    """Before any work: an order on a warehouse it cannot write must find its TPM already built there
    (building one writes the TPM and the drive statistics); otherwise the error says so now, naming
    the warehouse, instead of after the flow started."""
    from equicycle.errors import WarehouseError
    from tasks.categorise.tpm_store import stored_tpm_path
    from tasks.ingest.warehouse import Warehouse

    wh = Warehouse(warehouse)
    try:
        wh.check_writable()
    except WarehouseError as e:
        cat = o.category_name() or "custom"
        if stored_tpm_path(wh, cat, version=o.dataset_version, rules=o.filters, vehicle=o.vehicle_obj()) is not None:
            return  # it only reads
        head = e.message.replace(" (check --warehouse)", "")
        raise WarehouseError(f"{head}: this order must build the TPM of category {cat!r} at dataset version "
                             f"{o.dataset_version if o.dataset_version is not None else wh.version()} and store it "
                             f"there; make the warehouse writable, or build the TPM first (`equicycle tpm build "
                             f"--category {cat}`) where it can be written", **e.context) from None


def refresh_cmd(landing: Optional[Path] = typer.Option(None, "--landing",
                                                       help="landing folder (sub-folders with profile.yaml, or sources.yaml)"),
                warehouse: Optional[str] = WAREHOUSE,
                report_dir: str = typer.Option("out/refresh", "--report-dir",
                                               help="where refresh reports go (a folder or a URI: s3://bucket/reports)"),
                vehicle: str = typer.Option("paper-d", "--vehicle", help="reference vehicle of the statistics"),
                rules: Optional[str] = typer.Option(None, "--rules", help="category rules file (YAML)"),
                dask: Optional[str] = DASK, json_out: bool = JSON) -> None:
    """Ingest what is new in the landing folder, update statistics, categories and TPMs (``--dask``: the
    files read and the TPMs counted on a cluster's workers)."""
    from equicycle.cluster import check_spec
    from equicycle.paths import DATA_DIR

    check_spec(dask)
    from tasks.ingest.warehouse import Warehouse
    from tasks.refresh.step import discover_sources

    land = landing if landing is not None else DATA_DIR / "landing"
    discover_sources(land)  # a missing landing folder or a bad sources.yaml fails here, before Prefect starts
    Warehouse(warehouse).check_writable()
    if "://" not in str(report_dir):
        from equicycle.storage import check_writable_dir

        check_writable_dir(report_dir, "the refresh report folder", "--report-dir")
    from flows.refresh import refresh_fleet_db

    with prefect_session(json_out):
        res = refresh_fleet_db(landing=str(land), warehouse=warehouse, vehicle=vehicle, rules=rules,
                               report_dir=str(report_dir), dask=dask)
    if json_out:
        emit_json(res)
        return
    from tasks.refresh.step import repair_lines

    for line in repair_lines(res.get("repairs")) + [x for g in res.get("ingests") or []
                                                    for x in repair_lines(g.get("repairs"))]:
        console.print(line)
    console.print(f"dataset version {res['version_before']} → {res['version_after']}: "
                  f"{res['n_new']} new of {res['n_files']} source files")
    for g in res.get("ingests") or []:
        for d in g.get("duplicate_reasons") or []:
            drive = f" drive {d['drive_id']}" if d.get("drive_id") else ""
            console.print(f"  duplicate: {Path(str(d['file'])).name}{drive}: {d['reason']}", markup=False,
                          highlight=False)
    for t in res.get("tpms") or []:
        why = f" ({t['reason']})" if t.get("reason") else ""
        console.print(f"  TPM {t['category']}: {t['action']}{why} {t.get('tpm_id', '')}".rstrip())
    from equicycle.cli.commands.ingest import print_ingest_warnings

    print_ingest_warnings([{"file": n["file"], "notes": [n["note"]]} for g in res.get("ingests") or []
                           for n in g.get("notes") or []],
                          [q for g in res.get("ingests") or [] for q in g.get("quarantine_reasons") or []])
    console.print(f"report: {res['report']['markdown']}")


def serve_cmd(config: Optional[Path] = typer.Option(None, "--config", help="prefect.yaml to serve (default: the repo's)"),
              cron: Optional[str] = typer.Option(None, "--cron", help="refresh schedule (default from prefect.yaml, 0 2 * * *)"),
              timezone: Optional[str] = typer.Option(None, "--timezone", help="timezone of the cron schedule"),
              warehouse: Optional[str] = WAREHOUSE,
              landing: Optional[str] = typer.Option(None, "--landing", help="landing folder of the nightly refresh"),
              limit: Optional[int] = typer.Option(None, "--limit", help="max concurrent flow runs"),
              json_out: bool = JSON) -> None:
    """Serve the deployments (nightly refresh, on-demand order) until interrupted."""
    from flows.deployments import deployment_specs, serve

    params: dict[str, dict] = {}
    for spec in deployment_specs(config):
        p = {}
        if warehouse:
            p["warehouse"] = warehouse
        if landing and "refresh" in spec["entrypoint"]:
            p["landing"] = landing
        params[spec["name"]] = p
    if json_out:
        emit_json({"serving": [s["name"] for s in deployment_specs(config)], "cron": cron, "timezone": timezone})
    else:
        err_console.print("serving the equicycle deployments (Ctrl-C to stop)")
    with prefect_session(json_out):  # without PREFECT_API_URL: a temporary server that dies with this process
        serve(config, cron=cron, timezone=timezone, parameters=params, limit=limit)


def register(app: typer.Typer) -> None:
    app.command("order")(order_cmd)
    app.command("refresh")(refresh_cmd)
    app.command("serve")(serve_cmd)
