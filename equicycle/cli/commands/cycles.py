"""``equicycle cycles list|plot|show`` and ``equicycle measures``."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from equicycle.cli.options import DT, RESAMPLE, STRICT, read_cycle_arg
from equicycle.cli.output import console, emit_json, table
from equicycle.units import KMH_PER_MPS
from tasks.cycles import catalog, library_cycle
from tasks.measures import measure
from tasks.vehicle import load_vehicle

JSON = typer.Option(False, "--json", help="machine-readable output on stdout")
VEHICLE = typer.Option("paper-d", "--vehicle", help="preset name (paper-d, passat-2009) or a YAML/JSON file")

cycles_app = typer.Typer(help="The standard cycle library.", no_args_is_help=True, rich_markup_mode=None)


@cycles_app.command("list")
def cycles_list(json_out: bool = JSON) -> None:
    """List the library cycles with duration, distance, phases and source."""
    from tasks.regulation import phase_summary

    rows = []
    for name, entry in catalog().items():
        c = library_cycle(name)
        rows.append({"name": name, "duration_s": c.duration_s, "samples": len(c), "distance_m": c.distance_m,
                     "max_speed_kmh": float(c.speed_mps.max() * KMH_PER_MPS), "source": entry["source"],
                     "licence": entry["licence"], "wltc_class": entry.get("wltc_class"), "phases": phase_summary(c)})
    if json_out:
        emit_json(rows)
    else:
        shown = [{**r, "phases": " / ".join(f"{p['name']} {p['distance_m'] / 1000:.3f} km" for p in r["phases"])}
                 for r in rows]
        console.print(table(shown, ["name", "duration_s", "distance_m", "max_speed_kmh", "phases", "licence"],
                            title="cycle library", fmt={"distance_m": ".0f", "max_speed_kmh": ".1f"}))


@cycles_app.command("plot")
def cycles_plot(cycle: str = typer.Argument(..., help="library name or CSV/Parquet file"),
                out: Path = typer.Option(..., "--out", help="output image (.png or .svg)"),
                vehicle: str = VEHICLE, dt: Optional[float] = DT, resample: bool = RESAMPLE, strict: bool = STRICT,
                json_out: bool = JSON) -> None:
    """Plot speed over time with the traction regions marked."""
    from tasks.plots import check_image_path, plot_cycle  # matplotlib only when plotting (CLI start-up)

    check_image_path(out)  # an image suffix (.png, .svg, …) or a refusal with the list, before any work
    c = read_cycle_arg(cycle, dt, resample, strict)
    veh = load_vehicle(vehicle)
    p = plot_cycle(c.t_s, c.speed_mps, veh, out, title=c.name, dt_s=c.dt_s, grade=c.grade_frac)
    if json_out:
        emit_json({"cycle": c.name, "out": str(p)})
    else:
        console.print(f"wrote {p}")


def measures_cmd(cycle: str = typer.Argument(..., help="library name or CSV/Parquet file"),
                 vehicle: str = VEHICLE,
                 speed_unit: Optional[str] = typer.Option(None, "--speed-unit",
                                                          help="unit of a file's speed column (mps, kmh, mph)"),
                 dt: Optional[float] = DT, resample: bool = RESAMPLE, strict: bool = STRICT,
                 json_out: bool = JSON) -> None:
    """Measures of a cycle: α [m²/s²], β [-], γ [m/s²], MTF components [N], power [W], E_recup [J], statistics.

    A cycle with a grade (a grade_frac column) is measured on its slope, with its grade component
    δ [m/s²] (F̄_grade = m δ [N]) and elevation statistics; a flat one says so (grade: flat)."""
    c = read_cycle_arg(cycle, dt, resample, strict, speed_unit=speed_unit)
    veh = load_vehicle(vehicle)
    m = {"cycle": c.name, "vehicle": veh.name,
         "grade": "flat" if c.grade_frac is None else f"by {c.grade_by}",
         **measure(veh, c.speed_mps, c.dt_s, where=c.name, grade=c.grade_frac)}
    if json_out:
        emit_json(m)
    else:
        rows = [{"measure": k, "value": v} for k, v in m.items() if k not in ("cycle", "vehicle", "grade")]
        console.print(table(rows, title=f"{c.name} with {veh.name} (grade: {m['grade']})"))


def register(app: typer.Typer) -> None:
    app.add_typer(cycles_app, name="cycles")
    app.command("measures")(measures_cmd)
