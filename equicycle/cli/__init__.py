"""The ``equicycle`` command line: the typer app (:mod:`.app`), rich output (:mod:`.output`), commands.

The only part of the product that imports typer or rich; the domain code (``tasks``) and the
flows report progress through callbacks and never import this package.

:func:`main` imports the app when called, so that a Ctrl-C while the commands load (the first second
of any command) ends with "aborted" and exit code 130, like one later on, never with a traceback.
"""

from __future__ import annotations

import sys
from typing import Any


def main(argv: list[str] | None = None) -> int:
    """Run the command line (``argv``: None is ``sys.argv[1:]``); the exit code."""
    try:
        from equicycle.cli.app import main as app_main
    except KeyboardInterrupt:
        print("aborted", file=sys.stderr)
        return 130
    return app_main(argv)


def __getattr__(name: str) -> Any:  # ``from equicycle.cli import app``: the typer app, loaded on first use
    if name == "app":
        from equicycle.cli.app import app

        return app
    raise AttributeError(name)


__all__ = ["app", "main"]
