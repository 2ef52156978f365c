"""``equicycle rig run|check|serve`` and ``equicycle study fuel-mtf``."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Optional

import typer
from rich.markup import escape

from equicycle.cli.commands.groups import rig_app, study_app
from equicycle.cli.options import DT, RESAMPLE, STRICT, read_cycle_arg
from equicycle.cli.output import console, emit_json, err_console, progress, table
from equicycle.cli.phases import print_phase_table

JSON = typer.Option(False, "--json", help="machine-readable output on stdout")
VEHICLE = typer.Option("paper-d", "--vehicle", help="preset name (paper-d, passat-2009) or a YAML/JSON file")
RIG_FILE = typer.Option(None, "--rig-file", help="rig parameter YAML (default data/rigs/default.yaml)")



@rig_app.command("run")
def rig_run(cycle: str = typer.Argument(..., help="library name or CSV/Parquet cycle file"),
            rig: str = typer.Option("simulated", "--rig", help="'simulated', udp://HOST:PORT (with ?key-file=F for a "
                                    "rig that needs a key) or 'fastsim' (FASTSim 3 powertrains: --vehicle NAME "
                                    "from `equicycle rig vehicles`)"),
            vehicle: str = VEHICLE, rig_file: Optional[Path] = RIG_FILE,
            store: bool = typer.Option(True, "--store/--no-store", help="store the run in the warehouse (rig_runs)"),
            warehouse: Optional[str] = typer.Option(None, "--warehouse", help="warehouse root (default "
                                                    "$EQUICYCLE_WAREHOUSE or data/warehouse)"),
            out: Path = typer.Option(Path("out/rig"), "--out", help="folder of the Parquet trace "
                                     "(CYCLE_RUNID.parquet), or the trace file itself: .parquet or .csv"),
            realtime: bool = typer.Option(False, "--realtime", help="UDP: pace the lock-step loop to wall-clock "
                                          "time (default: as fast as the link allows)"),
            cycle_grade: bool = typer.Option(True, "--cycle-grade/--no-cycle-grade",
                                             help="drive a cycle's road grade in road-profile mode (default), or "
                                                  "ignore it and drive the rig file's road (flat by default); a rig "
                                                  "file with another road than the cycle's is an error"),
            wait_busy: float = typer.Option(0.0, "--wait-busy", help="UDP: wait up to this long for a rig busy "
                                            "with another session (default: refused at once) [s]"),
            soc_initial: Optional[float] = typer.Option(None, "--soc-initial", help="FASTSim: one pass from this "
                                                        "initial SOC [0..1] instead of FASTSim's own run (HEV SOC balanced)"),
            ambient_c: Optional[float] = typer.Option(None, "--ambient-c", help="FASTSim: the test cell's air "
                                                      "temperature [°C], the vehicle soaked at it (default 22 °C)"),
            link_delay: Optional[str] = typer.Option(None, "--link-delay", help="link impairment (simulated clock, "
                                                     "tasks/rig/impair.py): one-way delay, e.g. 20ms, or "
                                                     "up=20ms,down=5ms per direction"),
            link_jitter: Optional[str] = typer.Option(None, "--link-jitter", help="... jitter (std. dev.), e.g. 5ms"),
            link_jitter_dist: Optional[str] = typer.Option(None, "--link-jitter-dist", help="... jitter distribution: "
                                                           "normal (default) or uniform"),
            link_loss: Optional[str] = typer.Option(None, "--link-loss", help="... Bernoulli loss, e.g. 1%"),
            link_burst: Optional[str] = typer.Option(None, "--link-burst", help="... Gilbert–Elliott burst loss "
                                                     "P:R[:LOSS_BAD[:LOSS_GOOD]], e.g. 1%:25%"),
            link_reorder: Optional[str] = typer.Option(None, "--link-reorder", help="... share of packets held back "
                                                       "two steps, e.g. 1%"),
            link_duplicate: Optional[str] = typer.Option(None, "--link-duplicate", help="... share sent twice, e.g. 1%"),
            link_outage: Optional[str] = typer.Option(None, "--link-outage", help="... every packet lost from AT for "
                                                      "DURATION, e.g. 10s+1s"),
            link_seed: Optional[int] = typer.Option(None, "--link-seed", help="... seed of its draws (default 0)"),
            link_late_command: Optional[str] = typer.Option(None, "--link-late-command", help="... a late command: "
                                                            "apply (on arrival, default) or drop:AGE, e.g. drop:100ms"),
            delay_compensation: Optional[str] = typer.Option(None, "--delay-compensation", help="the driver: none (PI "
                                                             "as tuned) or smith (Smith predictor + look-ahead by the "
                                                             "measured delay)"),
            dt: Optional[float] = DT, resample: bool = RESAMPLE, strict: bool = STRICT,
            json_out: bool = JSON) -> None:
    """Drive CYCLE on the rig: completion, fuel, SAE J2951 metrics and tolerance-band violations.

    ``--rig fastsim`` drives it on a FASTSim 3 vehicle instead (BEV, HEV, conventional): kWh/100 km,
    ΔSOC, regen, charge-corrected HEV fuel and the trace miss (tasks/rig/fastsim_backend.py).

    A cycle with a grade (``grade_frac`` column) is driven on its road profile by distance; the
    result's ``road`` and ``elevation_gain_m`` say what was driven. Exit code 4 when the run did
    not complete (the JSON still carries ``reason``)."""
    from equicycle.cli.outfile import data_file_or_folder_out
    from tasks.rig.impair import impairment_from_options
    from tasks.rig.step import drive_to_out

    out, out_format = data_file_or_folder_out(out, what="rig trace")  # before the run: x.txt is refused now
    impairment = impairment_from_options(link_delay, link_jitter, link_loss, link_burst, link_reorder, link_duplicate,
                                         link_jitter_dist, link_seed, link_late_command, link_outage)
    _check_run_options(rig, vehicle, impairment, delay_compensation, wait_busy, ambient_c)
    c = read_cycle_arg(cycle, dt, resample, strict)
    params = None if rig == "fastsim" else _rig_params(rig_file, realtime, impairment, delay_compensation, wait_busy)
    with progress(enabled=not json_out) as p:
        task = p.add_task(f"{c.name} on {rig if rig != 'fastsim' else f'FASTSim ({vehicle})'}", total=1.0)
        done = drive_to_out(c, vehicle, rig, params, out=out, out_format=out_format, store=store, warehouse=warehouse,
                            on_progress=lambda f: p.update(task, completed=f), cycle_grade=cycle_grade,
                            soc_initial=soc_initial, ambient_c=ambient_c)
    if json_out:
        emit_json(done.to_dict())
    elif rig == "fastsim":
        from equicycle.cli.commands.fastsim import print_fastsim_run

        print_fastsim_run(c, done, store)
    else:
        _print_rig_run(c, rig, done, store)
    if not done.run.completed:
        raise SystemExit(4)  # RigError's exit code; the result (with reason) is already printed


def _check_run_options(rig: str, vehicle: str, impairment: Any, delay_compensation: str | None,
                       wait_busy: float, ambient_c: float | None = None) -> None:
    """``rig run``'s options that are wrong together: an error before any work."""
    from equicycle.errors import InputError

    if ambient_c is not None and rig != "fastsim":
        raise InputError("--ambient-c: only FASTSim's thermal vehicles model the ambient; use --rig fastsim", where="--rig")
    if delay_compensation is not None and delay_compensation not in ("none", "smith"):
        raise InputError(f"--delay-compensation {delay_compensation!r}: 'none' (the PI driver as tuned) or 'smith'",
                         where="--delay-compensation")
    if wait_busy and not 0 < wait_busy <= 86400:
        raise InputError(f"--wait-busy {wait_busy:g}: give a time in seconds, 0 to 86400", where="--wait-busy")
    if rig == "fastsim":
        from tasks.vehicle_fastsim import is_fastsim_spec

        if impairment is not None or delay_compensation is not None:
            raise InputError("--link-* and --delay-compensation: FASTSim runs have no rig link; use --rig simulated "
                             "or udp://HOST:PORT", where="--rig")
        if vehicle in (None, "paper-d", "passat-2009") or not is_fastsim_spec(vehicle):
            raise InputError(f"--rig fastsim drives FASTSim's vehicles: --vehicle {vehicle!r} is not one; give a name "
                             f"from `equicycle rig vehicles` (e.g. \"2022 Tesla Model 3 RWD\") or a FASTSim vehicle "
                             f"file", where="--vehicle")
        return
    from tasks.vehicle import load_vehicle

    load_vehicle(vehicle)  # a bad --vehicle before any work
    if rig != "simulated":  # a bad --rig (scheme, port, key file, host name) is an error before any work
        from tasks.rig.wire import check_rig_target

        check_rig_target(rig, where="--rig")


def _rig_params(rig_file: Optional[Path], realtime: bool, impairment: Any, delay_compensation: str | None,
                wait_busy: float) -> Any:
    """The rig file's parameters with ``rig run``'s options applied."""
    from tasks.rig.params import load_rig_params

    params = load_rig_params(str(rig_file) if rig_file else None)
    if realtime:
        params = params.with_(link={"realtime": True})
    if impairment is not None:
        params = params.with_(link={"impairment": impairment.model_dump(mode="json")})
    if delay_compensation is not None:
        params = params.with_(driver={"delay_compensation": delay_compensation})
    if wait_busy:
        params = params.with_(link={"busy_wait_s": wait_busy})
    return params


def _print_rig_run(c: Any, rig: str, done: Any, store: bool) -> None:
    """``rig run``'s text: completion, road, dyno envelope, the metrics table, the link, the files."""
    run, m, res = done.run, done.metrics, done.to_dict()
    status = "[green]completed[/]" if run.completed else f"[bold red]INCOMPLETE[/]: {escape(str(run.reason))}"
    console.print(f"{escape(c.name)} on {escape(run.rig)} with {escape(run.vehicle)}: {status}")
    road = m.get("road") or {}
    if road.get("mode", "flat") != "flat":
        src = "the cycle's" if road.get("source") == "cycle" else "the rig file's"
        what = (f"{src} road profile ({road.get('points')} points)" if road["mode"] == "profile"
                else f"{src} constant grade")
        console.print(escape(f"road: {what}; grade {road['min_grade'] * 100:+.1f} … {road['max_grade'] * 100:+.1f} %, "
                             f"elevation gain {road['elevation_gain_m']:.1f} m, loss {road['elevation_loss_m']:.1f} m"
                             if road.get("max_grade") is not None else f"road: {what}"))
    dy = m.get("dyno")
    if dy:
        console.print(escape(f"dyno envelope: {dy['outside_continuous_samples']} samples outside the continuous, "
                             f"{dy['momentary_samples']} in the momentary band ({dy.get('momentary_braking_samples', 0)} "
                             f"of them braking; longest {dy['momentary_longest_s']:.1f} s), "
                             f"{dy['beyond_momentary_samples']} beyond the momentary; peak axle torque "
                             f"{dy['peak_axle_torque_nm']:.0f} N m, power {dy['peak_axle_power_kw']:.1f} kW"))
    if m["valid"]:
        rows = [{"metric": "fuel [l/100 km]", "value": m["fuel_l_per_100km"]},
                {"metric": "fuel [g]", "value": m["fuel_g"]},
                *({"metric": f"{k.upper()} [%]" if k != "rmsse_kmh" else "RMSSE [km/h]", "value": v}
                  for k, v in m["j2951"].items()),
                {"metric": f"band excursions ({m['tolerance_band_label']})", "value": m["tolerance_violations"]}]
        console.print(table(rows, title="rig run"))
        print_phase_table(m)  # equicycle/cli/phases.py
    _print_link(run, res)
    console.print(escape(f"trace: {done.trace}") + (f"; stored as rig_runs version {res['stored']['version']}"
                                                    if store and res.get("stored") else ""))
    if not run.completed and run.link is not None and not run.link.get("packets") and \
            "refused the run" not in str(run.reason):
        err_console.print(f"no reply from {escape(rig)}: is the rig (or `equicycle rig serve --port PORT`) "
                          f"running there, and is the port right?")


def _print_link(run: Any, res: dict[str, Any]) -> None:
    """The link's statistics and the impairment's per-packet measurement, when there are any."""
    if run.link and run.link.get("packets") is not None:
        console.print(table([{k: v for k, v in run.link.items() if k.startswith("rtt") or k in
                              ("packets", "drops", "reordered", "duplicates", "late")}], title="link"))
    imp = (run.link or {}).get("impairment")
    if imp:
        console.print(escape(f"impairment (simulated clock): {imp['describe']}"))
        heads = {"packets": "packets", "lost": "lost", "loss_measured": "loss", "delay_mean_ms": "mean ms",
                 "delay_median_ms": "median ms", "delay_p99_ms": "p99 ms", "arrived_out_of_order": "reordered"}
        console.print(table([{"dir": d, **{h: imp[d].get(k) for k, h in heads.items()}} for d in ("up", "down")],
                            ["dir", *heads.values()], title="impaired link, measured per packet"))
        if res.get("packets"):
            console.print(escape(f"packets: {res['packets']}"))


@rig_app.command("check")
def rig_check(cycle: str = typer.Argument(..., help="library name or CSV/Parquet cycle file"),
              vehicle: str = VEHICLE,
              rig_file: Optional[Path] = typer.Option(None, "--rig-params", "--rig-file",
                                                      help="rig parameter YAML with the dyno envelope "
                                                           "(default data/rigs/default.yaml)"),
              dt: Optional[float] = DT, resample: bool = RESAMPLE, strict: bool = STRICT,
              json_out: bool = JSON) -> None:
    """Predict from the road load alone (no simulation) whether CYCLE fits the rig's dyno envelope.

    Per axle: samples outside the continuous envelope, in the momentary band (and its longest
    stretch), beyond the momentary envelope (the first one: time, axle torque and speed, limit,
    excess); peak axle torque and power; every limit exceeded, worst first, with its figure and
    limit (e.g. momentary power 307 kW vs 230 kW per axle). Exit code 4 when the cycle does not fit (beyond the
    momentary envelope); the JSON is printed first."""
    from tasks.rig.envelope import check_cycle
    from tasks.rig.params import load_rig_params
    from tasks.vehicle import load_vehicle

    c = read_cycle_arg(cycle, dt, resample, strict, quiet=json_out)
    veh = load_vehicle(vehicle)
    res = check_cycle(c, veh, load_rig_params(str(rig_file) if rig_file else None))
    if json_out:
        emit_json(res.to_dict())
    else:
        colour = "green" if res.fits_continuous else ("yellow" if res.fits else "bold red")
        console.print(f"[{colour}]{escape(res.sentence())}[/]")
        n = res.counts
        console.print(table([{"samples": n["samples"], "outside continuous": n["outside_continuous_samples"],
                              "momentary band": n["momentary_samples"],
                              "longest momentary [s]": n["momentary_longest_s"],
                              "beyond momentary": n["beyond_momentary_samples"]}], title="dyno envelope (per axle)"))
        if res.exceeded:
            console.print(table([{"limit": e["limit"], "figure": round(e["figure"], 1), "limit per axle":
                                  e["limit_value"], "unit": e["unit"], "refuses": "yes" if e["refuses"] else "no",
                                  "t [s]": round(e["t_s"], 1)} for e in res.exceeded],
                                title="limits exceeded, worst first"))
        if res.beyond_samples:
            console.print(f"samples beyond the momentary envelope (first {len(res.beyond_samples)}): "
                          f"{', '.join(map(str, res.beyond_samples))}")
    if not res.fits:
        raise SystemExit(4)


@rig_app.command("serve")
def rig_serve(port: int = typer.Option(47000, "--port", help="UDP port"),
              host: str = typer.Option("127.0.0.1", "--host", help="address to listen on"),
              drop_every: int = typer.Option(0, "--drop-every", help="fault injection: drop every n-th reply"),
              delay_every: int = typer.Option(0, "--delay-every", help="fault injection: delay every n-th reply"),
              delay_s: float = typer.Option(0.0, "--delay-s", help="... by this long [s]"),
              reorder_every: int = typer.Option(0, "--reorder-every", help="fault injection: re-send an old state "
                                                "after every n-th reply"),
              die_after: int = typer.Option(0, "--die-after", help="fault injection: go silent after n commands"),
              key_file: Optional[Path] = typer.Option(None, "--key-file", help="pre-shared key: every packet must "
                                                      "carry its HMAC-SHA256 tag (clients: ?key-file=F)"),
              session_timeout: float = typer.Option(2.0, "--session-timeout", help="a session whose client is "
                                                    "silent this long ends with a safe stop [s]"),
              json_out: bool = JSON) -> None:
    """Serve the simulated rig over UDP (docs/rig_protocol.md) until interrupted: one session
    (test) at a time; a HELLO while one runs is refused "rig busy", never a takeover."""
    from tasks.rig.udp import Faults, RigServer
    from tasks.rig.wire import read_key_file

    faults = Faults(drop_every, delay_every, delay_s, reorder_every, die_after)
    key = read_key_file(key_file, where="--key-file") if key_file is not None else None
    if not 0 < session_timeout <= 3600:
        from equicycle.errors import InputError

        raise InputError(f"--session-timeout {session_timeout:g}: give a time in seconds, above 0 and at most 3600")
    srv = RigServer(host, port, faults=faults, client_timeout_s=session_timeout, key=key,
                    log=(lambda msg: err_console.print(escape(msg), soft_wrap=True)) if not json_out else _json_log)
    what = {"listening": srv.url, "faults": faults.__dict__, "authenticated": key is not None,
            "session_timeout_s": session_timeout}
    if json_out:
        emit_json(what)
    else:
        err_console.print(f"simulated rig listening on {srv.url}" + (f" with faults {faults}" if faults.any() else "")
                          + ("; packets must carry the key's tag" if key is not None else "; no key (any host may "
                             "start a session)") + f"; a session ends on STOP or after {session_timeout:g} s of silence")
    try:
        srv.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        srv.sock.close()


def _json_log(msg: str) -> None:
    """Under --json the server's log lines go to stderr as JSON lines (stdout holds the one document)."""
    import json
    import sys

    print(json.dumps({"log": msg}), file=sys.stderr, flush=True)


@study_app.command("fuel-mtf")
def study_fuel_mtf(cycles: Optional[Path] = typer.Option(None, "--cycles", help="folder of cycle files"),
                   generate: Optional[int] = typer.Option(None, "--generate", help="generate N cycles"),
                   seed: int = typer.Option(0, "--seed", help="seed of the generation and of the fit/validate split"),
                   duration_s: float = typer.Option(600.0, "--duration", help="duration of generated cycles [s]"),
                   vehicle: str = VEHICLE, rig_file: Optional[Path] = RIG_FILE,
                   out: Path = typer.Option(Path("out/study"), "--out", help="output folder (plot, rows)"),
                   json_out: bool = JSON) -> None:
    """Paper C §4: regress fuel per distance on the MTF components and on the total MTF."""
    from equicycle.errors import InputError
    from tasks.studies.fuel_mtf import fuel_study, generate_study_cycles, read_cycles_dir

    if (cycles is None) == (generate is None):
        raise InputError("give exactly one of --cycles DIR or --generate N")
    source: dict = {"source": "cycles", "folder": str(cycles)}
    if cycles is not None:
        cyc = read_cycles_dir(cycles)
    else:
        cyc, source = generate_study_cycles(int(generate), seed=seed, vehicle=vehicle, duration_s=duration_s)
    with progress(enabled=not json_out) as p:
        task = p.add_task("driving the cycles", total=len(cyc))
        res = fuel_study(cyc, vehicle, str(rig_file) if rig_file else None, seed=seed, out_dir=out,
                         on_progress=lambda i, n: p.update(task, completed=i))
    s = {**res.summary, "cycles_source": source, "dropped": res.dropped}
    if json_out:
        emit_json(s)
    else:
        console.print(table([{"regressors": "MTF components", "r2": s["r2_components"], "mape": s["mape_components"]},
                             {"regressors": "total MTF", "r2": s["r2_total"], "mape": s["mape_total"]}],
                            title=f"fuel vs MTF ({s['n_fit']} fit, {s['n_validate']} validate, "
                                  f"{s['n_dropped']} dropped)"))
        console.print(f"plot: {s['plot']}")


def register(app: typer.Typer) -> None:
    app.add_typer(rig_app, name="rig")
    app.add_typer(study_app, name="study")
