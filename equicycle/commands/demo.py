"""``equicycle demo``: the main job on the embedded default data."""

from __future__ import annotations

from pathlib import Path

import typer

from equicycle.output import console, emit_json, table
from tasks.cycles import catalog, library_cycle
from tasks.measures import measure
from tasks.plots import plot_cycle
from tasks.vehicle import load_vehicle


def demo(out: Path = typer.Option(Path("out"), "--out", help="output folder"),
         vehicle: str = typer.Option("paper-d", "--vehicle"),
         json_out: bool = typer.Option(False, "--json", help="machine-readable output")) -> None:
    """Measure every library cycle, plot them, and print where the results are."""
    veh = load_vehicle(vehicle)
    out = Path(out) / "demo"
    rows = []
    for name in catalog():
        c = library_cycle(name)
        m = measure(veh, c.speed_mps, c.dt_s, where=name)
        plot_cycle(c.t_s, c.speed_mps, veh, out / f"{name}.png", title=name, dt_s=c.dt_s)
        rows.append({"cycle": name, **m})
    if json_out:
        emit_json({"out_dir": str(out), "measures": rows})
        return
    cols = ["cycle", "distance_m", "duration_s", "alpha", "beta", "gamma", "mtf_air_n", "mtf_roll_n", "mtf_m_n",
            "p_avg_w", "e_recup_j", "idle_share"]
    console.print(table(rows, cols, title=f"library cycle measures, vehicle {veh.name}",
                        fmt={"distance_m": ".0f", "alpha": ".1f", "beta": ".3f", "gamma": ".4f",
                             "mtf_air_n": ".1f", "mtf_roll_n": ".1f", "mtf_m_n": ".1f", "p_avg_w": ".0f",
                             "e_recup_j": ".3e", "idle_share": ".3f"}))
    console.print(f"plots: {out.resolve()}")


def register(app: typer.Typer) -> None:
    app.command("demo")(demo)
