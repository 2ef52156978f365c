"""``equicycle study downscaling``: GTR 15's downscaling beside paper D's P3 (tasks/studies/downscaling.py)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer
from rich.markup import escape

from equicycle.cli.commands.rig import JSON, study_app
from equicycle.cli.output import console, emit_json, table


@study_app.command("downscaling")
def study_downscaling(vehicle: str = typer.Option("data/vehicles/wltc-class2-example.yaml", "--vehicle",
                                                  help="a vehicle with a rated power (file, preset or FASTSim name)"),
                      no_rig: bool = typer.Option(False, "--no-rig", help="measures only: no simulated-rig runs"),
                      out: Optional[Path] = typer.Option(None, "--out", help="folder for the three cycles and "
                                                         "downscaling.json"),
                      json_out: bool = JSON) -> None:
    """The downscaled WLTC next to P3 at the same P_max: α, β, γ, P_avg, E_recup, fuel, drive quality."""
    from tasks.studies.downscaling import COLUMNS, run

    s = run(vehicle, rig=not no_rig, out_dir=out)
    if json_out:
        emit_json(s.to_dict())
        return
    kinds = [r["kind"] for r in s.rows]
    rows = [{"measure": h, **{r["kind"]: ("–" if r.get(k) is None else format(r[k], f)) for r in s.rows}}
            for k, h, f in COLUMNS[1:] if any(r.get(k) is not None for r in s.rows)]
    console.print(table(rows, ["measure", *kinds], title=f"{s.vehicle} on {s.cycle}: f_dsc = {s.f_dsc:.3f}"))
    console.print(escape(s.conclusion))
    if s.files:
        console.print(escape("files: " + ", ".join(s.files)))
