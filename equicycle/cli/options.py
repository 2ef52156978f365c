"""Options shared by the commands that read a cycle, and the one way they read it.

A cycle file is checked on reading (:func:`tasks.cycles.read_cycle`); what the user may relax is
explicit: ``--dt`` for a file without a time column, ``--resample`` for non-uniform steps.
Plausibility warnings (a speed no road vehicle reaches) are printed, and are errors under ``--strict``.
"""

from __future__ import annotations

from typing import Optional

import typer
from rich.markup import escape

from equicycle.cli.output import err_console
from equicycle.errors import CycleError

DT = typer.Option(None, "--dt", help="sample step [s] of a cycle file without a t_s column")
RESAMPLE = typer.Option(False, "--resample", help="interpolate a cycle file with non-uniform time steps onto "
                        "its median step [s] (without it, non-uniform steps are an error)")
DASK = typer.Option(None, "--dask", "--dask-address",
                    help="read and count on a Dask cluster: 'local' (2 local worker processes) or a scheduler "
                         "address tcp://host:8786 (the commit stays in this process; same result)")
STRICT = typer.Option(False, "--strict", help="make plausibility warnings (e.g. speeds above 252 km/h) errors")


def read_cycle_arg(spec: str, dt: Optional[float] = None, resample: bool = False, strict: bool = False,
                   speed_unit: Optional[str] = None, quiet: bool = False):
    """The cycle named on the command line (library name or file), checked; warnings printed to
    stderr (unless ``quiet``), or raised as a :class:`CycleError` under ``strict``."""
    from tasks.cycles import resolve_cycle

    c = resolve_cycle(spec, speed_unit=speed_unit, dt_s=dt, resample=resample)
    warnings = list(c.meta.get("warnings") or [])
    if warnings and strict:
        raise CycleError(warnings[0] + " (--strict)", cycle=c.name)
    if not quiet:
        for w in warnings:
            err_console.print(f"[yellow]warning[/]: {escape(w)}", soft_wrap=True)
        if c.meta.get("resampled"):
            err_console.print(f"[yellow]note[/]: {escape(c.name)} resampled onto its median step "
                              f"{c.dt_s:g} s (--resample)", soft_wrap=True)
    return c
