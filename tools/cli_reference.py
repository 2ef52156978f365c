"""Write the CLI reference page (``docs/cli.md``) from the typer app itself: every command and group, its
help text, its usage and its options with their defaults, in the order ``equicycle --help`` lists them.

Run by ``make docs`` before ``mkdocs build``; ``python tools/cli_reference.py [OUT]``.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import typer

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from equicycle.cli.app import app  # noqa: E402


def _default(p: Any) -> str:
    if getattr(p, "is_flag", False):
        return "off" if not p.default else "on"
    d = p.default
    if d is None or d == () or d == []:
        return ""
    if callable(d):
        return ""
    return f"`{d}`"


def _param_rows(cmd: Any, ctx: Any) -> list[str]:
    rows = []
    for p in cmd.get_params(ctx):
        if p.name == "help":
            continue
        if p.param_type_name == "argument":
            name = f"`{(p.metavar or p.name or '').upper()}`"
            kind = "argument" + ("" if p.required else ", optional")
            text = getattr(p, "help", None) or ""
        else:
            name = ", ".join(f"`{o}`" for o in (*p.opts, *p.secondary_opts))
            kind = "option" + (", required" if p.required else "")
            text = p.help or ""
        text = " ".join(text.split()).replace("|", "\\|")
        rows.append(f"| {name} | {kind} | {_default(p)} | {text} |")
    return rows


def _command(cmd: Any, path: list[str], parent: Any, out: list[str]) -> None:
    ctx = cmd.context_class(cmd, info_name=path[-1], parent=parent)
    level = min(len(path) + 1, 6)
    out.append(f"{'#' * level} `{' '.join(path)}`\n")
    help_text = (cmd.help or "").strip()
    if help_text:
        out.append(help_text.replace("\b\n", "") + "\n")
    usage = cmd.get_usage(ctx).strip()
    usage = usage[len("Usage:"):].strip() if usage.startswith("Usage:") else usage
    out.append("```text\n" + " ".join(usage.split()) + "\n```\n")
    rows = _param_rows(cmd, ctx)
    if rows:
        out.append("| parameter | kind | default | help |\n|---|---|---|---|\n" + "\n".join(rows) + "\n")
    if hasattr(cmd, "list_commands"):  # a group (typer may vendor click: no isinstance)
        for name in cmd.list_commands(ctx):
            sub = cmd.get_command(ctx, name)
            if sub is not None and not getattr(sub, "hidden", False):
                _command(sub, [*path, name], ctx, out)


def render() -> str:
    root = typer.main.get_command(app)
    out = ["# CLI reference\n",
           "Generated from the typer app by `tools/cli_reference.py` (run by `make docs`); every command also "
           "prints this with `--help`, and takes `--json` for machines.\n"]
    _command(root, ["equicycle"], None, out)
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    target = Path(args[0]) if args else ROOT / "docs" / "cli.md"
    target.write_text(render())
    print(f"wrote {target}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
