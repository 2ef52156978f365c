"""``equicycle study link``: the outlook's delay and packet-loss study on the rig link (tasks/studies/link.py)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer
from rich.markup import escape

from equicycle.cli.commands.groups import study_app
from equicycle.cli.commands.rig import JSON
from equicycle.cli.output import console, emit_json, table


def _floats(text: str | None, opt: str, unit: str) -> list[float] | None:
    from equicycle.errors import InputError

    if text is None:
        return None
    try:
        vals = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise InputError(f"{opt} {text!r}: give comma-separated numbers in {unit}, e.g. 0,10,50", where=opt) from None
    if not vals:
        raise InputError(f"{opt} {text!r}: give at least one value in {unit}", where=opt)
    return vals


def study_link(cycles: Optional[str] = typer.Option(None, "--cycles", help="comma-separated cycles (library names or "
                                                    "files); default nedc-1220,nedc-1220-urban-eq"),
               delays: Optional[str] = typer.Option(None, "--delays", help="one-way delays [ms], comma-separated "
                                                    "(default 0,1,2,5,10,20,50,100,200)"),
               losses: Optional[str] = typer.Option(None, "--losses", help="loss rates [%], comma-separated "
                                                    "(default 0,0.1,1,5,10)"),
               seeds: Optional[str] = typer.Option(None, "--seeds", help="seeds, comma-separated (default 0,1,2)"),
               drivers: str = typer.Option("none,smith", "--drivers", help="none (PI as tuned), smith (Smith "
                                           "predictor + look-ahead), or both"),
               jitter_frac: float = typer.Option(0.0, "--jitter-frac", help="normal jitter as a fraction of the "
                                                 "delay (default 0: none)"),
               quick: bool = typer.Option(False, "--quick", help="fewer points: NEDC-1220, delays 0,10,50,100,200 ms, "
                                          "loss 0 and 5 %, one seed"),
               workers: Optional[int] = typer.Option(None, "--workers", help="worker processes (default: the cores)"),
               vehicle: str = typer.Option("paper-d", "--vehicle", help="preset or vehicle file"),
               out: Path = typer.Option(Path("out/study-link"), "--out", help="output folder"),
               json_out: bool = JSON) -> None:
    """What delay and loss can a rig link take (dissertation outlook §1.5)? Drives the cycles on the
    simulated rig behind a seeded impairment on the simulated clock, with the PI driver and a
    delay-compensating one: RMSSE, J2951, trace-band excursions, fuel, completion per point; the largest
    acceptable delay per loss rate against the trace band and the WLTP drive-trace limits."""
    from equicycle.cli.output import progress_callback
    from equicycle.errors import InputError
    from tasks.studies.link import CYCLES, DELAYS_MS, LOSSES_PCT, SEEDS, link_study, summary_sentences

    cyc = [c.strip() for c in cycles.split(",") if c.strip()] if cycles else list(CYCLES)
    dl = _floats(delays, "--delays", "ms") or list(DELAYS_MS)
    lo = _floats(losses, "--losses", "%") or list(LOSSES_PCT)
    sd_f = _floats(seeds, "--seeds", "integers")
    if sd_f is not None and any(s != int(s) for s in sd_f):
        raise InputError(f"--seeds {seeds!r}: seeds are whole numbers", where="--seeds")
    sd = [int(s) for s in sd_f] if sd_f is not None else list(SEEDS)
    drv = [d.strip() for d in drivers.split(",") if d.strip()]
    if workers is not None and not 1 <= workers <= 64:
        raise InputError(f"--workers {workers}: 1 to 64", where="--workers")
    with progress_callback("link study runs", enabled=not json_out) as cb:
        res = link_study(cyc, dl, lo, sd, drv, quick=quick, vehicle=vehicle, jitter_frac=jitter_frac,
                         workers=workers, out_dir=out, on_progress=cb)
    d = res.to_dict()
    if json_out:
        emit_json(d)
        return
    console.print(table([{"cycle": r["cycle"], "driver": r["driver"], "ms": r["delay_ms"], "RMSSE": r["rmsse_kmh"],
                          "RMSSE 0 ms": r["rmsse_kmh_unimpaired"], "IWR": r["iwr"], "IWR 0 ms": r["iwr_unimpaired"],
                          "equal": r["equal_within_noise"]} for r in d["paper_b"]],
                        title="paper B's regime (0.22 ms, no loss) beside the unimpaired link"))
    console.print(table([{"cycle": r["cycle"], "driver": r["driver"], "loss %": r["loss_pct"],
                          "acceptable": r["acceptable_delay"], "fails at ms": r["first_failing_delay_ms"],
                          "fails on": r["fails_on"]} for r in d["acceptable"]],
                        title=f"acceptable one-way delay ({d['limits']['trace_band']['label']}, WLTP IWR and RMSSE)"))
    for s in summary_sentences(d):
        console.print(escape(s), soft_wrap=True)
    console.print(escape(f"{len(res.rows)} runs, {res.wall_s:.1f} s wall, {res.cpu_s:.1f} s CPU on {res.workers} "
                         f"worker(s); plot: {res.plot}; table: {res.table_csv}; page: {Path(res.plot or '').with_suffix('.html')}"))


def register(app: typer.Typer) -> None:  # on the study group, after fuel-mtf and recuperation
    study_app.command("link")(study_link)
