"""``equicycle demo``: the main job on the embedded data, end to end.

1. refresh the fleet database from ``data/sample`` (ingest the sample fleet — the CMAP day files
   and one MDF4 bus-logging file, ``flows.ci_sample.DEMO_SOURCES`` — drive statistics,
   categories, TPMs) into the warehouse (default ``data/warehouse``);
2. run the example order ``data/orders/example-urban-nedc.json``: 3 urban cycles equivalent
   to NEDC-1220 for ``paper-d`` (fixed seed), transformed and driven on the simulated rig;
3. print where the validation report is.

``--library-only`` keeps the foundation's quick demo (measure and plot every library cycle).
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from equicycle.cli.output import console, emit_json, err_console, table
from equicycle.paths import DATA_DIR, SAMPLE_DIR

EXAMPLE_ORDER = DATA_DIR / "orders" / "example-urban-nedc.json"


def _library_demo(out: Path, vehicle: str, json_out: bool) -> None:
    from tasks.cycles import catalog, library_cycle
    from tasks.measures import measure
    from tasks.plots import plot_cycle
    from tasks.vehicle import load_vehicle

    veh = load_vehicle(vehicle)
    out = Path(out) / "demo"
    rows = []
    for name in catalog():
        c = library_cycle(name)
        m = measure(veh, c.speed_mps, c.dt_s, where=name)
        plot_cycle(c.t_s, c.speed_mps, veh, out / f"{name}.png", title=name, dt_s=c.dt_s, phases=c.phases)
        rows.append({"cycle": name, **m})
    if json_out:
        emit_json({"out_dir": str(out), "measures": rows})
        return
    cols = ["cycle", "distance_m", "duration_s", "alpha", "beta", "gamma", "mtf_air_n", "mtf_roll_n", "mtf_m_n"]
    console.print(table(rows, cols, title=f"library cycle measures, vehicle {veh.name}",
                        fmt={"distance_m": ".0f", "alpha": ".1f", "beta": ".3f", "gamma": ".4f",
                             "mtf_air_n": ".1f", "mtf_roll_n": ".1f", "mtf_m_n": ".1f"}))
    console.print(f"plots: {out.resolve()}")


def demo(out: Path = typer.Option(Path("out"), "--out", help="output root"),
         order: Path = typer.Option(EXAMPLE_ORDER, "--order", help="order to run"),
         landing: Optional[Path] = typer.Option(None, "--landing",
                                                help="landing folder to ingest (default: the CMAP sample fleet)"),
         warehouse: Optional[str] = typer.Option(None, "--warehouse", help="warehouse (default data/warehouse)"),
         dask_address: Optional[str] = typer.Option(None, "--dask-address", help="'local' or tcp://host:port"),
         vehicle: str = typer.Option("paper-d", "--vehicle", help="vehicle of the library-only demo"),
         library_only: bool = typer.Option(False, "--library-only", help="only measure/plot the library cycles"),
         json_out: bool = typer.Option(False, "--json", help="machine-readable output")) -> None:
    """Ingest the sample fleet, categorise, run the example order with rig runs, print the report path."""
    if library_only:
        _library_demo(out, vehicle, json_out)
        return
    from equicycle.cli.commands.order import prefect_session
    from tasks.order.model import validate_order

    o = validate_order(order)
    from flows.ci_sample import DEMO_SOURCES
    from flows.order import cycle_order
    from flows.refresh import refresh_fleet_db

    with prefect_session(json_out):
        if not json_out:
            err_console.print(f"[bold]1/2[/] refreshing the fleet database from "
                              f"{landing or (str(SAMPLE_DIR / 'cmap') + ' and one MDF4 file in ' + str(SAMPLE_DIR / 'mdf'))}")
        ref = refresh_fleet_db(landing=str(landing) if landing else None, sources=None if landing else DEMO_SOURCES,
                               warehouse=warehouse, report_dir=str(Path(out) / "refresh"))
        if not json_out:
            err_console.print(f"[bold]2/2[/] running order {o.order_id} on dataset version {ref['version_after']}")
        res = cycle_order(order=o.model_dump(mode="json"), warehouse=warehouse, out=str(out), dask=dask_address)
    if json_out:
        emit_json({"refresh": {k: ref.get(k) for k in ("warehouse", "version_before", "version_after", "n_new")},
                   **res})
        return
    rows = [{"cycle": c["name"], "status": c.get("status"), "fuel_l_per_100km": c.get("fuel_l_per_100km"),
             "path": c.get("path")} for c in res["cycles"]]
    console.print(table(rows, title=f"order {res['order_id']}", fmt={"fuel_l_per_100km": ".2f"}))
    console.print(f"checks {'passed' if res['passed'] else 'FAILED'}; manifest: {res['manifest']}")
    console.print(f"report: {Path(res['report_html']).resolve()}")


def register(app: typer.Typer) -> None:
    app.command("demo")(demo)
