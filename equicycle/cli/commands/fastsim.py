"""``equicycle rig run --rig fastsim``, ``equicycle rig vehicles`` and ``equicycle study recuperation``.

The FASTSim back-end's commands live here so that the rig CLI (:mod:`equicycle.cli.commands.rig`)
prints a FASTSim run with :func:`print_fastsim_run`; ``vehicles`` and ``recuperation`` are added to the
``rig`` and ``study`` groups (:mod:`equicycle.cli.commands.groups`), so this module does not import the rig CLI.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer
from rich.markup import escape

from equicycle.cli.commands.groups import rig_app, study_app
from equicycle.cli.output import console, emit_json, err_console, table
from equicycle.cli.phases import print_phase_table

JSON = typer.Option(False, "--json", help="machine-readable output on stdout")


def _fmt(x: Any, scale: float = 1.0, nd: int = 3) -> Any:
    return None if x is None else round(float(x) * scale, nd)


def print_fastsim_run(cycle: Any, done: Any, store: bool) -> None:
    """``rig run CYCLE --rig fastsim --vehicle NAME``'s text: energy, battery, trace miss, J2951, band."""
    res = done.to_dict()
    m = done.metrics
    run = done.run
    status = "[green]completed[/]" if run.completed else f"[bold red]INCOMPLETE[/]: {escape(str(run.reason))}"
    console.print(escape(f"{cycle.name} on FASTSim with {run.vehicle} ({m['powertrain']}): ") + status)
    if m["valid"]:
        e, tm = m["energy"], m["trace_miss"]
        b = e.get("battery") or {}
        rows = [{"metric": "distance [km]", "value": _fmt(e["distance_m"], 1e-3)}]
        if e.get("fuel_j") is not None:
            rows += [{"metric": "fuel [MJ]", "value": _fmt(e["fuel_mj"])},
                     {"metric": "fuel [l/100 km]", "value": _fmt(e["fuel_l_per_100km"])}]
        if e.get("fuel_corrected_j") is not None:
            cc = e["charge_correction"]
            rows += [{"metric": "fuel, charge-corrected [MJ]", "value": _fmt(e["fuel_corrected_mj"])},
                     {"metric": "fuel, charge-corrected [l/100 km]", "value": _fmt(e["fuel_corrected_l_per_100km"])},
                     {"metric": "charge-sustaining fuel E_0 (J1711) [MJ]", "value": _fmt(cc["fuel_cs_j"], 1e-6)},
                     {"metric": "J1711 slope [J fuel / J battery]", "value": _fmt(cc["slope_j_per_j"])}]
        if b:
            rows += [{"metric": "battery [kWh/100 km]", "value": _fmt(b["kwh_per_100km"])},
                     {"metric": "ΔSOC [%]", "value": _fmt(b["delta_soc"], 100)},
                     {"metric": "SOC swing (max − min) [%]", "value": _fmt(b["soc_swing"], 100)},
                     {"metric": "battery out / in [MJ]", "value": f"{b['energy_out_j'] / 1e6:.3f} / "
                                                                   f"{b['energy_in_j'] / 1e6:.3f}"}]
        if e.get("regen_j") is not None:
            rows.append({"metric": "regenerated [MJ]", "value": _fmt(e["regen_j"], 1e-6)})
        rows += [{"metric": "braking energy at the wheels [MJ]", "value": _fmt(e["braking_energy_j"], 1e-6)},
                 {"metric": "trace miss: distance [m]", "value": _fmt(tm["distance_m"])},
                 {"metric": "trace miss: max speed [km/h]", "value": _fmt(tm["max_speed_miss_kmh"])},
                 {"metric": "trace miss: samples below", "value": tm["missed_samples"]},
                 *({"metric": f"{k.upper()} [%]" if k != "rmsse_kmh" else "RMSSE [km/h]", "value": v}
                   for k, v in (m["j2951"] or {}).items()),
                 {"metric": f"band excursions ({m['tolerance_band_label']})", "value": m["tolerance_violations"]}]
        console.print(table(rows, title="FASTSim run"))
        print_phase_table(m)  # equicycle/cli/phases.py
        if m.get("ambient_c") is not None:
            console.print(escape(f"ambient {m['ambient_c']:g} °C, the vehicle soaked at it"))
        if m.get("ambient_note"):
            err_console.print(escape(f"note: {m['ambient_note']}"), style="yellow", soft_wrap=True)
        if m.get("soc_balance_note"):
            err_console.print(escape(f"note: {m['soc_balance_note']}"), style="yellow", soft_wrap=True)
        if tm["flagged"]:
            err_console.print(escape(f"TRACE MISS: the vehicle fell short of the reference in {tm['missed_samples']} "
                                     f"samples (first at t={tm['first_miss_t_s']:.0f} s, up to "
                                     f"{tm['max_speed_miss_kmh']:.2f} km/h, distance {tm['distance_m']:+.1f} m)"
                                     + ("; beyond FASTSim's own tolerance" if tm["beyond_fastsim_tolerance"] else "")),
                              style="bold yellow", soft_wrap=True)
    console.print(escape(f"trace: {done.trace}") + (f"; stored as rig_runs version {res['stored']['version']}"
                                                    if store and res.get("stored") else ""))


def rig_vehicles(json_out: bool = JSON) -> None:
    """List what can be driven: the simulated rig's presets and FASTSim's shipped vehicles (--rig fastsim)."""
    from tasks.regulation import rated_power, wltc_class
    from tasks.vehicle import PRESETS, load_vehicle
    from tasks.vehicle_fastsim import vehicles_table

    def gtr15(spec: str) -> dict:  # rated power, its source and the WLTC class (GTR 15 Annex 1 §2; issue 37)
        veh = load_vehicle(spec)
        r = rated_power(veh)
        return {"rated_power_kw": r.power_w / 1e3, "rated_power_source": r.source, "wltc_class": wltc_class(veh, r)["class"]}

    presets = [{"name": k, "rig": "simulated, udp", "powertrain": "conventional (our engine map)", "mass_kg": v.mass_kg,
                "cd": v.cd, "frontal_area_m2": v.frontal_area_m2, "cr": v.cr, **gtr15(k)} for k, v in PRESETS.items()]
    fsv = [{**r, "rig": "fastsim", **gtr15(r["resource"])} for r in vehicles_table()]
    if json_out:
        emit_json({"presets": presets, "fastsim": fsv})
        return
    console.print(table(presets, ["name", "rig", "powertrain", "mass_kg", "cd", "frontal_area_m2", "cr", "rated_power_kw",
                                  "wltc_class"], title="simulated rig (--rig simulated | udp://HOST:PORT)"))
    console.print(table(fsv, ["name", "powertrain", "mass_kg", "cd", "frontal_area_m2", "cr", "battery_kwh",
                              "rated_power_kw", "wltc_class"],
                        title="FASTSim 3 (--rig fastsim --vehicle NAME; or a FASTSim vehicle file)"))


def register(app: typer.Typer) -> None:
    """Add ``rig vehicles`` and ``study recuperation`` to their groups (after the rig module's own commands:
    the CLI imports every command module before it registers any)."""
    rig_app.command("vehicles")(rig_vehicles)
    study_app.command("recuperation")(study_recuperation)


def study_recuperation(cycle: str = typer.Argument("nedc-1220", help="reference: library name or cycle file "
                                                   "(e.g. an order's delivered equivalent)"),
                       vehicle: str = typer.Option("paper-d", "--vehicle", help="vehicle of the measures and of P3 "
                                                   "(preset, file, or a FASTSim vehicle name)"),
                       bev: str = typer.Option("2022 Tesla Model 3 RWD", "--bev", help="FASTSim BEV"),
                       hev: str = typer.Option("2016 Toyota Prius Two", "--hev", help="FASTSim HEV"),
                       conventional: str = typer.Option("2012 Ford Fusion", "--conventional",
                                                        help="FASTSim conventional car"),
                       points: int = typer.Option(7, "--points", help="E_recup points of the sweep (≥ 2)"),
                       span: float = typer.Option(0.4, "--span", help="sweep from −SPAN to +SPAN of the reference's "
                                                  "E_recup (0.4: ±40 %)"),
                       out: Path = typer.Option(Path("out/study-recuperation"), "--out", help="output folder"),
                       json_out: bool = JSON) -> None:
    """The outlook's recuperation study: P3 moves CYCLE's E_recup at its own α, β, γ; each point is
    driven on a BEV, an HEV and a conventional car (FASTSim 3). Table and plot against E_recup."""
    from equicycle.errors import InputError
    from tasks.studies.recuperation import recuperation_study, table_rows
    from tasks.vehicle_fastsim import is_fastsim_spec

    for opt, spec in (("--bev", bev), ("--hev", hev), ("--conventional", conventional)):
        if not is_fastsim_spec(spec):
            raise InputError(f"{opt} {spec!r} is not a FASTSim vehicle; see `equicycle rig vehicles`")
    from equicycle.cli.options import read_cycle_arg

    ref = read_cycle_arg(cycle)
    from equicycle.cli.output import progress_callback

    with progress_callback("P3 sweep × 3 vehicles", enabled=not json_out) as cb:
        res = recuperation_study(ref, vehicle, bev, hev, conventional, points=points, span=span, out_dir=out,
                                 on_progress=cb)
    d = res.to_dict()
    if json_out:
        emit_json(d)
        return
    rows = table_rows(res)
    short = {"fraction": "ΔE_recup %", "e_recup_j": "E′_recup MJ", "distance_km": "km",
             "hev_fuel_corrected_l_per_100km": "HEV l/100km*", "hev_fuel_corrected_mj": "HEV MJ*",
             "bev_kwh_per_100km": "BEV kWh/100km", "conventional_fuel_l_per_100km": "conv l/100km",
             "trace_miss": "trace miss", "bev_throughput_mj": "BEV thr MJ", "hev_throughput_mj": "HEV thr MJ",
             "bev_soc_swing_pct": "BEV swing %", "hev_soc_swing_pct": "HEV swing %", "bev_regen_mj": "BEV regen MJ",
             "hev_regen_mj": "HEV regen MJ", "traction_mj": "E_trac MJ", "hev_fuel_per_traction": "HEV MJ/MJ*",
             "conventional_fuel_per_traction": "conv MJ/MJ", "bev_battery_per_traction": "BEV MJ/MJ",
             "band_excursions": "excursions B/H/C"}
    for cols, title in ((["fraction", "e_recup_j", "distance_km", "hev_fuel_corrected_l_per_100km",
                          "hev_fuel_corrected_mj", "bev_kwh_per_100km", "conventional_fuel_l_per_100km", "trace_miss"],
                         f"{res.reference}: E_recup sweep at its own α, β, γ ({res.measures_vehicle}); * charge-corrected"),
                        (["fraction", "bev_throughput_mj", "hev_throughput_mj", "bev_soc_swing_pct",
                          "hev_soc_swing_pct", "bev_regen_mj", "hev_regen_mj"], "energy buffer"),
                        (["fraction", "distance_km", "traction_mj", "hev_fuel_per_traction",
                          "conventional_fuel_per_traction", "bev_battery_per_traction", "band_excursions"],
                         f"per MJ of traction energy (the cycle's length divided out); band excursions BEV / HEV / "
                         f"conventional in {d['trace_band']['label']}")):
        console.print(table([{short[k]: r.get(k) for k in cols} for r in rows], [short[k] for k in cols], title=title))
    for r in d["infeasible"]:
        err_console.print(escape(f"infeasible: E_recup {r['fraction'] * 100:+.0f} % ({r['e_recup_j'] / 1e6:.3f} MJ): "
                                 f"{r['reason']}"), style="yellow", soft_wrap=True)
    if d["trace_misses"]:
        err_console.print(escape("trace misses: " + ", ".join(f"{m['vehicle']} at {m['fraction'] * 100:+.0f} %"
                                                              for m in d["trace_misses"])), style="bold yellow",
                          soft_wrap=True)
    console.print(escape(f"plot: {res.plot}; table: {res.table_csv}; page: {Path(res.plot).with_suffix('.html')}; "
                         f"{res.wall_s:.1f} s"))
