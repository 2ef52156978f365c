"""The ``rig`` and ``study`` command groups, in a module of their own.

Several command modules add to them (:mod:`~equicycle.cli.commands.rig`,
:mod:`~equicycle.cli.commands.fastsim`, :mod:`~equicycle.cli.commands.link`); none of those imports
another for its group, so the rig CLI and the FASTSim CLI do not import each other.
"""

from __future__ import annotations

import typer

rig_app = typer.Typer(help="Run cycles on the (simulated or UDP) lab rig.", no_args_is_help=True, rich_markup_mode=None)
study_app = typer.Typer(help="Studies on rig runs.", no_args_is_help=True, rich_markup_mode=None)

__all__ = ["rig_app", "study_app"]
