"""The ``equicycle`` command line.

Every command lives in a module of :mod:`equicycle.cli.commands` that defines
``register(app: typer.Typer) -> None``; this file only discovers and registers them, so a
stage adds its commands without touching the others'. Every command takes ``--json``.
Errors of the product (:class:`~equicycle.errors.EquicycleError`) end the process with their
``exit_code`` and a one-line message (as JSON with ``--json``).
"""

from __future__ import annotations

import importlib
import os
import pkgutil
import sys

import typer
from rich.markup import escape

import equicycle.cli.commands as _commands
from equicycle import __version__
from equicycle.cli.output import emit_json, err_console
from equicycle.errors import EquicycleError

try:  # typer ≥ 0.25 vendors click as typer._click; its usage errors are not click's classes
    from typer._click.exceptions import ClickException as _TyperClickException
except ImportError:  # pragma: no cover - older typer uses click itself
    _TyperClickException = None
import click as _click

_CLICK_ERRORS = tuple(c for c in (_TyperClickException, _click.exceptions.ClickException) if c is not None)

app = typer.Typer(name="equicycle", help="Design equivalent driving cycles from real fleet data.",
                  no_args_is_help=True, add_completion=False, pretty_exceptions_enable=False,
                  rich_markup_mode=None)  # help texts are plain: units such as [m²/s²] stay visible


def _register_all() -> None:
    # every module first (their decorated commands join their groups), then every ``register`` (which may add
    # commands to another module's group after that module's own), both in the modules' name order
    modules = [importlib.import_module(f"{_commands.__name__}.{mod.name}")
               for mod in sorted(pkgutil.iter_modules(_commands.__path__), key=lambda m: m.name)]
    for module in modules:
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
    from equicycle import logs

    logs.install()  # expected errors log one line (EQUICYCLE_DEBUG=1 keeps the tracebacks)
    json_mode = "--json" in (argv if argv is not None else sys.argv[1:])
    try:
        rv = app(args=argv, standalone_mode=False)
        # typer (0.29) turns a Ctrl-C into Exit(130) and, without standalone mode, returns that code
        # instead of raising it: a returned int is the command's exit code
        if isinstance(rv, int) and not isinstance(rv, bool) and rv:
            if rv == 130:
                err_console.print("aborted")
            return rv
    except EquicycleError as exc:
        if json_mode:
            emit_json({"ok": False, **exc.to_dict()})
        else:
            err_console.print(f"[bold red]error[/]: {escape(str(exc))}", soft_wrap=True)  # never wrapped
        return exc.exit_code
    except (typer.Exit, SystemExit) as exc:  # typer.Exit carries exit_code
        return int(getattr(exc, "exit_code", getattr(exc, "code", 0)) or 0)
    except (typer.Abort, KeyboardInterrupt):
        err_console.print("aborted")
        return 130
    except _CLICK_ERRORS as exc:  # usage errors: unknown option, missing argument, bad value
        if json_mode:
            emit_json({"ok": False, "error": type(exc).__name__, "message": exc.format_message()})
        else:
            exc.show()
        return exc.exit_code
    except RuntimeError as exc:  # pathlib's resolve() of a symbolic link loop (a --out, a warehouse)
        if not str(exc).startswith("Symlink loop"):
            raise
        where = str(exc).removeprefix("Symlink loop from ").strip("'")
        msg = f"{where}: a loop of symbolic links (it leads back to itself); give a real folder"
        if json_mode:
            emit_json({"ok": False, "error": "SymlinkLoop", "message": msg, "file": where})
        else:
            err_console.print(f"[bold red]error[/]: {escape(msg)}", soft_wrap=True)
        return 2
    except OSError as exc:  # a file that cannot be read or written: one line, not a traceback
        msg = f"{exc.filename}: {exc.strerror}" if exc.filename and exc.strerror else str(exc)
        name = exc.filename if isinstance(exc.filename, str) else None
        if name and os.path.islink(name) and not os.path.exists(name):  # e.g. mkdir on a symlink loop: "File exists"
            msg = f"{name}: a symbolic link that leads nowhere (a loop of links, or a missing target); give a real folder"
        else:
            msg += " (check the path and its permissions)"
        if json_mode:
            emit_json({"ok": False, "error": type(exc).__name__, "message": msg, "file": exc.filename})
        else:
            err_console.print(f"[bold red]error[/]: {escape(msg)}", soft_wrap=True)
        return 2
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
