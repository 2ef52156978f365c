"""``equicycle categorise`` and ``equicycle tpm build|show|list``."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from equicycle.cli.options import DASK
from equicycle.cli.output import console, emit_json, progress_callback, table
from equicycle.errors import InputError
from equicycle.paths import default_warehouse

JSON = typer.Option(False, "--json", help="machine-readable output on stdout")
WAREHOUSE = typer.Option(None, "--warehouse", help="warehouse folder or URI (default: $EQUICYCLE_WAREHOUSE "
                                                   "or data/warehouse)")
RULES = typer.Option(None, "--rules", help="YAML file of user categories (schemas/category_rules.json)")
VEHICLE = typer.Option("paper-d", "--vehicle", help="reference vehicle of the drive statistics (preset or file)")

tpm_app = typer.Typer(help="Transition probability matrices per category.", no_args_is_help=True, rich_markup_mode=None)


def _wh(path: Optional[str]):
    from tasks.ingest.warehouse import Warehouse

    return Warehouse(path or default_warehouse()).require_existing()  # a mistyped path is said, not read as empty


def categorise_cmd(rules: Optional[Path] = RULES, dataset_version: Optional[int] = typer.Option(
                       None, "--dataset-version", help="categorise an older dataset version"),
                   vehicle: str = VEHICLE, warehouse: Optional[str] = WAREHOUSE, json_out: bool = JSON) -> None:
    """Compute missing drive statistics, categorise every drive, print the counts per category."""
    from tasks.categorise.categories import categorise_and_store

    wh = _wh(warehouse)
    with progress_callback("drive statistics", enabled=not json_out) as bar:
        res = categorise_and_store(wh, rules, dataset_version, vehicle, progress=bar)
    if json_out:
        emit_json(res)
        return
    console.print(table(res["categories"], ["category", "n_drives", "builtin", "rules_hash", "description"],
                        title=f"categories of dataset version {res['dataset_version']} ({res['n_drives']} drives)"))
    console.print(f"categories table version {res['categories_table_version']}, "
                  f"drive_stats table version {res['drive_stats_table_version']}")


@tpm_app.command("build")
def tpm_build(category: str = typer.Option(..., "--category", help="built-in (urban, mixed, highway, short, "
                                                                   "medium, long) or a category of --rules"),
              dataset_version: Optional[int] = typer.Option(None, "--dataset-version",
                                                            help="build from an older dataset version"),
              speed_bin_kmh: float = typer.Option(1.0, "--speed-bin-kmh", help="speed bin width [km/h]"),
              accel_bin: float = typer.Option(0.2, "--accel-bin", help="acceleration bin width [m/s²]"),
              rules: Optional[Path] = RULES, vehicle: str = VEHICLE, warehouse: Optional[str] = WAREHOUSE,
              dask: Optional[str] = DASK, json_out: bool = JSON) -> None:
    """Build (or reuse) the TPM of a category at a dataset version (``--dask``: counted on a cluster)."""
    from equicycle.cluster import check_spec
    from tasks.categorise.step import stage_tpm

    check_spec(dask)
    s = stage_tpm(_wh(warehouse), category, dataset_version, rules, vehicle, speed_bin_kmh=speed_bin_kmh,
                  accel_bin_mps2=accel_bin, dask=dask).to_dict()
    if json_out:
        emit_json(s)
    else:
        console.print(table([{"field": k, "value": v} for k, v in s.items()],
                            title=f"TPM {s['tpm_id']} ({'reused' if s['reused'] else 'built'})"))


@tpm_app.command("show")
def tpm_show(tpm_id: Optional[str] = typer.Argument(None, help="TPM id from `equicycle tpm build` / `tpm list`"),
             category: Optional[str] = typer.Option(None, "--category", help="instead of TPM_ID: the newest TPM "
                                                    "built for this category (highest dataset version, then latest built)"),
             out: Optional[Path] = typer.Option(None, "--out", help="write a heat map of the state occupancy "
                                                                  "(.png/.svg)"),
             warehouse: Optional[str] = WAREHOUSE, json_out: bool = JSON) -> None:
    """Metadata of a stored TPM and (with --out) a heat map of its state occupancy."""
    from tasks.categorise.plots import plot_occupancy
    from tasks.categorise.tpm_store import load_tpm, summary, tpm_index

    if (tpm_id is None) == (category is None):
        raise InputError("give exactly one of TPM_ID or --category NAME (e.g. `equicycle tpm show --category urban`)",
                         where="tpm show")
    if out is not None:
        from tasks.plots import check_image_path

        check_image_path(out)
    wh = _wh(warehouse)
    if category is not None:
        rows = [r for r in tpm_index(wh).select(["tpm_id", "category", "dataset_version", "built_at"]).to_pylist()
                if r["category"] == category]
        if not rows:
            raise InputError(f"no TPM of category {category!r} in the warehouse; build one with "
                             f"`equicycle tpm build --category {category}` (`equicycle tpm list` shows those built)",
                             where="tpm show")
        tpm_id = max(rows, key=lambda r: (r["dataset_version"], r["built_at"]))["tpm_id"]
    tpm = load_tpm(wh, tpm_id)
    s = summary(tpm)
    s.pop("reused", None)
    s["definition"] = tpm.meta.get("definition")
    if out is not None:
        s["out"] = str(plot_occupancy(tpm, out))
    if json_out:
        emit_json(s)
    else:
        console.print(table([{"field": k, "value": v} for k, v in s.items()], title=f"TPM {tpm_id}"))


@tpm_app.command("list")
def tpm_list(warehouse: Optional[str] = WAREHOUSE, json_out: bool = JSON) -> None:
    """Every TPM built in the warehouse (the tpm_index table)."""
    from tasks.categorise.tpm_store import tpm_index

    rows = tpm_index(_wh(warehouse)).drop_columns(["definition", "path"]).to_pylist()
    for r in rows:
        r["built_at"] = r["built_at"].isoformat()
    if json_out:
        emit_json(rows)
    else:
        console.print(table(rows, ["tpm_id", "category", "dataset_version", "speed_bin_kmh", "accel_bin_mps2",
                                   "n_drives", "n_transitions", "n_states"], title="TPMs"))


def register(app: typer.Typer) -> None:
    app.command("categorise")(categorise_cmd)
    app.add_typer(tpm_app, name="tpm")
