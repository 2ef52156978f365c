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
    """List the library cycles with duration, distance and source."""
    rows = []
    for name, entry in catalog().items():
        c = library_cycle(name)
        rows.append({"name": name, "duration_s": c.duration_s, "samples": len(c), "distance_m": c.distance_m,
                     "max_speed_kmh": float(c.speed_mps.max() * KMH_PER_MPS), "source": entry["source"],
                     "licence": entry["licence"]})
    if json_out:
        emit_json(rows)
    else:
        console.print(table(rows, ["name", "duration_s", "distance_m", "max_speed_kmh", "licence"],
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
                 quality: bool = typer.Option(False, "--quality", help="also the cycle-quality figures "
                                              "(drivability; with --against, the change; with --tpm, realism)"),
                 against: Optional[str] = typer.Option(None, "--against", help="--quality: the cycle's input "
                                                       "(library name or file on the same time grid)"),
                 tpm: Optional[str] = typer.Option(None, "--tpm", help="--quality: a category's TPM file (the "
                                                   "fleet for the realism figures)"),
                 json_out: bool = JSON) -> None:
    """Measures of a cycle: α [m²/s²], β [-], γ [m/s²], MTF components [N], power [W], E_recup [J], statistics.

    A cycle with a grade (a grade_frac column) is measured on its slope, with its grade component
    δ [m/s²] (F̄_grade = m δ [N]) and elevation statistics; a flat one says so (grade: flat). With
    --quality, the cycle-quality section every delivered cycle carries (tasks.quality)."""
    c = read_cycle_arg(cycle, dt, resample, strict, speed_unit=speed_unit)
    veh = load_vehicle(vehicle)
    m = {"cycle": c.name, "vehicle": veh.name,
         "grade": "flat" if c.grade_frac is None else f"by {c.grade_by}",
         **measure(veh, c.speed_mps, c.dt_s, where=c.name, grade=c.grade_frac)}
    q = _quality(veh, c, against, tpm, dt, resample, strict) if quality else None
    if json_out:
        emit_json({**m, **({"quality": q} if q is not None else {})})
        return
    rows = [{"measure": k, "value": v} for k, v in m.items() if k not in ("cycle", "vehicle", "grade")]
    console.print(table(rows, title=f"{c.name} with {veh.name} (grade: {m['grade']})"))
    if q is not None:
        from tasks.quality import change_summary, quality_rows

        cols = ["figure", "unit", "cycle"] + (["input"] if against else []) + (["fleet"] if tpm else [])
        console.print(table([{k: r[k] for k in cols} for r in quality_rows(q)], title=f"{c.name}: cycle quality"))
        if against:
            console.print(change_summary(q), soft_wrap=True)


def _quality(veh, c, against, tpm, dt, resample, strict) -> dict:
    """The quality section of ``c``, against its input and a TPM's fleet when given."""
    from equicycle.errors import InputError
    from tasks.quality import quality

    ref = None
    if tpm is not None:
        from tasks.markov.quality_ref import fleet_reference
        from tasks.markov.tpm import TransitionMatrix

        ref = fleet_reference(TransitionMatrix.load(tpm))
    v_in = None
    if against is not None:
        inp = read_cycle_arg(against, dt, resample, strict)
        if len(inp) != len(c) or inp.dt_s != c.dt_s:
            raise InputError(f"--against {against}: {len(inp)} samples at {inp.dt_s} s, but {c.name} has {len(c)} "
                             f"at {c.dt_s} s; the change figures need the same time grid")
        v_in = inp.speed_mps
    return quality(veh, c.speed_mps, c.dt_s, v_input=v_in, ref=ref, grade=c.grade_frac)


def register(app: typer.Typer) -> None:
    app.add_typer(cycles_app, name="cycles")
    app.command("measures")(measures_cmd)
