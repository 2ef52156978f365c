"""``equicycle order``, ``equicycle refresh`` and ``equicycle serve``: the orchestration commands.

``order`` validates the order first (every problem listed at once, before any work), then runs
the ``cycle-order`` flow; ``refresh`` runs ``refresh-fleet-db``; ``serve`` serves the
deployments of ``prefect.yaml`` (nightly refresh + on-demand orders) until interrupted.
Without a Prefect API configured (``PREFECT_API_URL``) the flows run against Prefect's
temporary local server.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from equicycle.output import console, emit_json, err_console, table

JSON = typer.Option(False, "--json", help="machine-readable output on stdout")
WAREHOUSE = typer.Option(None, "--warehouse", help="warehouse folder or URI (default $EQUICYCLE_WAREHOUSE or data/warehouse)")


def _quiet_prefect(json_out: bool) -> None:
    """Under --json keep stdout pure JSON: Prefect's console logs go to stderr only, warnings up."""
    import logging
    import os

    if json_out:
        os.environ.setdefault("PREFECT_LOGGING_LEVEL", "WARNING")
        logging.getLogger("prefect").setLevel(logging.WARNING)


def order_cmd(order: Path = typer.Argument(..., help="order JSON file (schema: schemas/order.json)"),
              out: Path = typer.Option(Path("out"), "--out", help="output root; delivery goes to OUT/<order_id>/"),
              warehouse: Optional[str] = WAREHOUSE,
              dask_address: Optional[str] = typer.Option(None, "--dask-address",
                                                         help="'local' (2-worker local cluster) or tcp://host:port"),
              json_out: bool = JSON) -> None:
    """Run a cycle order: generate, transform, drive on the rig, report, deliver with a manifest."""
    from tasks.order.model import validate_order
    from tasks.order.steps import open_warehouse

    o = validate_order(order, warehouse=open_warehouse(warehouse))  # all problems at once, before any work
    _quiet_prefect(json_out)
    from flows.order import cycle_order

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


def refresh_cmd(landing: Optional[Path] = typer.Option(None, "--landing",
                                                       help="landing folder (sub-folders with profile.yaml, or sources.yaml)"),
                warehouse: Optional[str] = WAREHOUSE,
                report_dir: Path = typer.Option(Path("out/refresh"), "--report-dir", help="where refresh reports go"),
                vehicle: str = typer.Option("paper-d", "--vehicle", help="reference vehicle of the statistics"),
                rules: Optional[str] = typer.Option(None, "--rules", help="category rules file (YAML)"),
                json_out: bool = JSON) -> None:
    """Ingest what is new in the landing folder, update statistics, categories and TPMs."""
    from equicycle.paths import DATA_DIR

    _quiet_prefect(json_out)
    from flows.refresh import refresh_fleet_db

    land = landing if landing is not None else DATA_DIR / "landing"
    res = refresh_fleet_db(landing=str(land), warehouse=warehouse, vehicle=vehicle, rules=rules,
                           report_dir=str(report_dir))
    if json_out:
        emit_json(res)
        return
    console.print(f"dataset version {res['version_before']} → {res['version_after']}: "
                  f"{res['n_new']} new of {res['n_files']} source files")
    for t in res.get("tpms") or []:
        console.print(f"  TPM {t['category']}: {t['action']} {t.get('tpm_id', '')}")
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
    serve(config, cron=cron, timezone=timezone, parameters=params, limit=limit)


def register(app: typer.Typer) -> None:
    app.command("order")(order_cmd)
    app.command("refresh")(refresh_cmd)
    app.command("serve")(serve_cmd)
