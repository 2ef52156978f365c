"""The ``equicycle`` command line: the typer app (:mod:`.app`), rich output (:mod:`.output`), commands.

The only part of the product that imports typer or rich; the domain code (``tasks``) and the
flows report progress through callbacks and never import this package.
"""

from equicycle.cli.app import app, main

__all__ = ["app", "main"]
