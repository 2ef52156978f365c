"""The ``equicycle`` command line.

Every command lives in a module of :mod:`equicycle.commands` that defines
``register(app: typer.Typer) -> None``; this file only discovers and registers them, so a
stage adds its commands without touching the others'. Every command takes ``--json``.
Errors of the product (:class:`~equicycle.errors.EquicycleError`) end the process with their
``exit_code`` and a one-line message (as JSON with ``--json``).
"""

from __future__ import annotations

import importlib
import pkgutil
import sys

import typer

import equicycle.commands as _commands
from equicycle import __version__
from equicycle.errors import EquicycleError
from equicycle.output import emit_json, err_console

app = typer.Typer(name="equicycle", help="Design equivalent driving cycles from real fleet data.",
                  no_args_is_help=True, add_completion=False, pretty_exceptions_enable=False)


def _register_all() -> None:
    for mod in sorted(pkgutil.iter_modules(_commands.__path__), key=lambda m: m.name):
        module = importlib.import_module(f"{_commands.__name__}.{mod.name}")
        register = getattr(module, "register", None)
        if register is not None:
            register(app)


@app.command("version")
def version(json_out: bool = typer.Option(False, "--json", help="machine-readable output")) -> None:
    """Print the equicycle version."""
    if json_out:
        emit_json({"version": __version__})
    else:
        print(__version__)


_register_all()


def main(argv: list[str] | None = None) -> int:
    json_mode = "--json" in (argv if argv is not None else sys.argv[1:])
    try:
        app(args=argv, standalone_mode=False)
    except EquicycleError as exc:
        if json_mode:
            emit_json({"ok": False, **exc.to_dict()})
        else:
            err_console.print(f"[bold red]error[/]: {exc}")
        return exc.exit_code
    except (typer.Exit, SystemExit) as exc:  # typer.Exit carries exit_code
        return int(getattr(exc, "exit_code", getattr(exc, "code", 0)) or 0)
    except typer.Abort:
        err_console.print("aborted")
        return 130
    except Exception as exc:  # click usage errors
        import click

        if isinstance(exc, click.exceptions.ClickException):
            exc.show()
            return exc.exit_code
        raise
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
