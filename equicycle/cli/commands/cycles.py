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
        shown = [{**r, "phases": ", ".join(p["name"] for p in r["phases"])} for r in rows]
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
    p = plot_cycle(c.t_s, c.speed_mps, veh, out, title=c.name, dt_s=c.dt_s, grade=c.grade_frac, phases=c.phases)
    if json_out:
        emit_json({"cycle": c.name, "out": str(p)})
    else:
        console.print(f"wrote {p}")


@cycles_app.command("export")
def cycles_export(cycle: str = typer.Argument(..., help="library name or CSV/Parquet file"),
                  out: Path = typer.Option(..., "--out", help="output file"),
                  fmt: str = typer.Option("csv-kmh", "--format", help="csv-kmh, csv-mph or mdf4"),
                  rate: float = typer.Option(10.0, "--rate", help="samples per second of the file [Hz]"),
                  dt: Optional[float] = DT, resample: bool = RESAMPLE, strict: bool = STRICT,
                  json_out: bool = JSON) -> None:
    """Write a cycle for a test bench: km/h or mph CSV or MDF4, at --rate Hz, with a phase column where it has phases."""
    from tasks.cycle_export import export_cycle

    c = read_cycle_arg(cycle, dt, resample, strict)
    p = export_cycle(c, out, fmt, rate)
    doc = {"cycle": c.name, "format": fmt, "rate_hz": rate, "out": str(p), "phases": [q["name"] for q in c.phases]}
    if json_out:
        emit_json(doc)
    else:
        console.print(f"wrote {p} ({fmt}, {rate:g} Hz{', phases ' + ' / '.join(doc['phases']) if doc['phases'] else ''})")


@cycles_app.command("downscale")
def cycles_downscale(cycle: str = typer.Argument("wltc", help="'wltc' (the vehicle's class) or wltc-1/2/3a/3b"),
                     vehicle: str = VEHICLE,
                     rated_power_kw: Optional[float] = typer.Option(None, "--rated-power-kw",
                                                                    help="rated power [kW] (else the vehicle's)"),
                     max_speed_kmh: Optional[float] = typer.Option(None, "--max-speed-kmh",
                                                                   help="v_max [km/h] (else the vehicle's or estimated)"),
                     no_cap: bool = typer.Option(False, "--no-cap", help="leave out the capped-speed rule (GTR 15 §9)"),
                     out: Optional[Path] = typer.Option(None, "--out", help="write the downscaled cycle (.csv/.parquet)"),
                     json_out: bool = JSON) -> None:
    """GTR 15 §8 downscaling (and §9's capped speed) of the WLTC for a vehicle: class, factor, phases."""
    from tasks.cycles import write_cycle_files
    from tasks.regulation import downscale_wltc, rated_power, wltc_class

    veh = load_vehicle(vehicle)
    rated = rated_power(veh, rated_power_kw, max_speed_kmh)
    res = downscale_wltc(veh, rated, cycle, cap=not no_cap)
    doc = {"vehicle": veh.name, "mass_kg": veh.mass_kg, "class": wltc_class(veh, rated), **res.as_dict()}
    if out is not None:
        fmt = "parquet" if out.suffix == ".parquet" else "csv"
        doc["out"] = write_cycle_files(res.cycle, out.with_suffix(""), [fmt], {"f_dsc": res.f_dsc})
    if json_out:
        emit_json(doc)
        return
    k = doc["class"]
    console.print(f"{veh.name}: {rated.power_w / 1e3:.1f} kW ({rated.source}), {veh.mass_kg:.0f} kg → PMR "
                  f"{k['pmr_w_per_kg']:.1f} W/kg, v_max {doc['v_max_kmh']:.0f} km/h ({rated.v_max_source}) → class "
                  f"{k['class']} ({k['reason']})")
    console.print(f"{res.wltc_class and 'wltc-' + res.wltc_class}: P_req {doc['p_req_kw']:.2f} kW, r_max "
                  f"{res.r_max:.4f}, f_dsc = {res.f_dsc_raw:.4f} → {res.f_dsc:.3f}"
                  + ("" if res.f_dsc else " (no downscaling)")
                  + (f"; capped at {res.capped['v_cap_kmh']:.1f} km/h, +{sum(res.capped['added_s'].values())} s"
                     if res.capped else ""))
    for n in res.notes:
        console.print(f"note: {n}")
    console.print(table(doc["phases"], ["name", "start_s", "end_s", "distance_m", "max_speed_kmh"],
                        title=res.cycle.name, fmt={"distance_m": ".1f", "max_speed_kmh": ".1f"}))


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
        from tasks.markov.quality_ref import load_fleet_reference

        ref = load_fleet_reference(tpm)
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
