"""Output for the CLI: JSON for machines (``--json``), rich tables and progress bars for people.

The JSON normaliser itself is :func:`equicycle.jsonable.jsonable` (the core; re-exported here).
"""

from __future__ import annotations

import json
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

from rich.console import Console, Group
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table
from rich.text import Text

from equicycle.jsonable import jsonable

#: human output goes to stderr when --json is on, so stdout stays pure JSON. ``soft_wrap``: a printed
#: line (a path, a message) is never cut nor broken by rich at the console width (80 columns in a
#: pipe or CI); the terminal wraps it, and a pipe gets it whole. Tables still fit the width.
console = Console(stderr=False, soft_wrap=True)
err_console = Console(stderr=True)

#: columns holding file paths: never squeezed into a table cell (where 80 columns cut them to
#: "cand_…"), printed whole on their own lines below the table instead
PATH_COLUMNS = ("path", "file", "trace", "out", "plot", "report", "manifest")
#: columns holding ids and names that the user copies into the next command (with every ``*_id``): never
#: broken inside themselves ("cadc-motorway-13" / "0"); where the table cannot hold them whole, printed
#: whole on their own lines below it, as the paths are
ID_COLUMNS = ("name", "cycle", "vehicle", "drive", "run", "tpm", "category")


def emit_json(obj: Any) -> None:
    sys.stdout.write(json.dumps(jsonable(obj), indent=2) + "\n")
    sys.stdout.flush()


def _is_path_column(c: str) -> bool:
    return c in PATH_COLUMNS or c.endswith(("_path", "_file"))


class _Fit:
    """The first of ``candidates`` (a table and the lines printed below it) whose table fits the console,
    else one field / value block per row (a table wider than the terminal would lose its last columns)."""

    def __init__(self, candidates: list[tuple[Table, list[Text]]], fallback: list[Any]) -> None:
        self.candidates, self.fallback = candidates, fallback

    def __rich_console__(self, console: Console, options: Any) -> Iterator[Any]:
        # rendered at this width, a table that does not fit is cropped: it loses its right border
        import io

        for table, lines in self.candidates:
            probe = Console(width=options.max_width, file=io.StringIO(), color_system=None, force_terminal=False)
            probe.print(table)
            top = next((ln for ln in probe.file.getvalue().splitlines()  # type: ignore[attr-defined]
                        if ln.lstrip().startswith(("┏", "┌", "╔", "+"))), "")
            if top.rstrip().endswith(("┓", "┐", "╗", "+")):
                yield table
                yield from lines
                return
        yield from self.fallback


def _key(r: dict[str, Any], columns: list[str], numbered: bool) -> str:
    return f"#{r['#']}" if numbered else (str(r.get(columns[0])) if columns else "")


def _vertical(r: dict[str, Any], columns: list[str], fmt: dict[str, str], title: str | None) -> Table:
    """One row as a field / value table."""
    vert = Table(title=title or None, show_lines=False)
    vert.add_column(Text("field", overflow="fold"), overflow="fold")
    vert.add_column(Text("value", overflow="fold"), justify="right", overflow="fold")
    for c in columns:
        v = r.get(c)
        vert.add_row(Text(c), Text(format(v, fmt.get(c, ".4g")) if isinstance(v, float) else
                                   ("" if v is None else str(v))))
    return vert


def _is_id_column(c: str, rows: list[dict[str, Any]]) -> bool:
    """A column of ids or names the user copies into the next command (never wrapped inside itself)."""
    return (c.endswith("_id") or c in ID_COLUMNS) and bool(rows) and all(
        isinstance(r.get(c), str) or r.get(c) is None for r in rows)


def _grid(rows: list[dict[str, Any]], columns: list[str], title: str | None, fmt: dict[str, str]) -> Table:
    """The rich table: ids and numbers keep their width (their cells never break), headers and text wrap."""
    t = Table(title=title, show_lines=False)
    keep = set()
    for c in columns:
        numeric = bool(rows) and all(isinstance(r.get(c), (int, float)) or r.get(c) is None for r in rows)
        whole = [str(r[c]) for r in rows if r.get(c) is not None] if _is_id_column(c, rows) else []
        if numeric and not whole:
            whole = [format(r[c], fmt.get(c, ".4g")) if isinstance(r[c], float) else str(r[c])
                     for r in rows if r.get(c) is not None]
        if numeric or _is_id_column(c, rows):
            keep.add(c)
        # an id column is never the one rich narrows (its cells would be cropped): text columns wrap instead
        t.add_column(Text(c, overflow="fold"),
                     justify="right" if rows and isinstance(rows[0].get(c), (int, float)) else "left",
                     min_width=max(map(len, whole)) if whole else None, overflow="fold",
                     no_wrap=_is_id_column(c, rows))
    for r in rows:
        cells = []
        for c in columns:
            v = r.get(c)
            # the column's min_width holds an id or a number whole; its header may still wrap ("distance_k" / "m")
            if isinstance(v, float):
                cells.append(Text(format(v, fmt.get(c, ".4g")), no_wrap=c in keep))
            else:  # Text: a value is never read as rich markup ("[g]", "[l/100 km]", "[a, b]" stay visible)
                cells.append(Text("" if v is None else str(v), no_wrap=c in keep))
        t.add_row(*cells)
    return t


def _below(rows: list[dict[str, Any]], columns: list[str], moved: list[str], numbered: bool) -> list[Text]:
    """The ``moved`` columns' values, whole, below the table: the ids of a row on one line
    (``#3 drive_id: …; vehicle: …``), each path on a line of its own (``KEY COLUMN: PATH``)."""
    lines: list[Text] = []
    paths = [c for c in moved if _is_path_column(c)]
    ids = [c for c in moved if c not in paths]
    for r in rows:
        key = _key(r, columns, numbered)
        got = [f"{c}: {r[c]}" for c in ids if r.get(c) not in (None, "")]
        if got:
            lines.append(Text(f"{key} " + "; ".join(got), no_wrap=True, overflow="ignore"))
        for c in paths:
            if r.get(c) not in (None, ""):
                label = f"{key} {c}" if len(paths) > 1 or ids else key
                lines.append(Text(f"{label}: {r[c]}" if label else str(r[c]), no_wrap=True, overflow="ignore"))
    return lines


def table(rows: list[dict[str, Any]], columns: list[str] | None = None, title: str | None = None,
          fmt: dict[str, str] | None = None) -> Any:
    """A rich table of ``rows`` that reads at any width: cells and headers wrap (never "vers…"); ids and
    names (:data:`ID_COLUMNS`, ``*_id``) and numbers never break inside themselves; path columns
    (:data:`PATH_COLUMNS`) are printed whole on their own lines below it, and so are the ids where the
    table cannot hold them whole (the rows are numbered then)."""
    columns = columns or (list(rows[0]) if rows else [])
    fmt = fmt or {}
    if columns == ["field", "value"]:  # a field / value listing: a path goes below, whole
        moved = [r for r in rows if _is_path_column(str(r.get("field"))) and r.get("value") not in (None, "")]
        if moved:
            return Group(table([r for r in rows if r not in moved], columns, title, fmt),
                         *(Text(f"{r['field']}: {r['value']}", no_wrap=True, overflow="ignore") for r in moved))
    if len(rows) == 1 and len(columns) > 4:  # one wide row reads better as field / value (and fits 80 columns)
        r = rows[0]
        vert = _vertical(r, [c for c in columns if not _is_path_column(c)], fmt, title)
        lines = [Text(f"{c}: {r[c]}", no_wrap=True, overflow="ignore") for c in columns
                 if _is_path_column(c) and r.get(c) not in (None, "")]
        return Group(vert, *lines) if lines else vert
    paths = [c for c in columns if _is_path_column(c)]
    columns = [c for c in columns if c not in paths]
    numbered = bool(paths) and not (columns and all(isinstance(r.get(columns[0]), str) for r in rows))
    shown = [{"#": i + 1, **r} for i, r in enumerate(rows)] if numbered else rows
    cols = ["#", *columns] if numbered else columns
    candidates = [(_grid(shown, cols, title, fmt), _below(shown, cols, paths, numbered))]
    ids = [c for c in columns if _is_id_column(c, rows)]
    if ids:  # narrower: the ids on their own lines below, the rows numbered
        rest = [c for c in columns if c not in ids]
        num = [{"#": i + 1, **r} for i, r in enumerate(rows)]
        candidates.append((_grid(num, ["#", *rest], title, fmt), _below(num, ["#", *rest], [*ids, *paths], True)))
    fallback = [_vertical(r, cols, fmt, f"{title + ' ' if title else ''}{_key(r, cols, numbered)}") for r in shown]
    return _Fit(candidates, [*fallback, *_below(shown, cols, paths, numbered)])


@contextmanager
def progress(enabled: bool = True) -> Iterator[Progress]:
    """A rich progress bar on stderr (silent when ``enabled`` is False, e.g. under ``--json``)."""
    p = Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                 TimeElapsedColumn(), TimeRemainingColumn(), console=err_console, disable=not enabled,
                 transient=False)
    with p:
        yield p


@contextmanager
def progress_callback(description: str, enabled: bool = True) -> Iterator[Callable[[int, int], None]]:
    """A ``callback(done, total)`` for the domain code's ``progress`` parameter, drawn as a rich bar on stderr."""
    with progress(enabled) as p:
        task: list[Any] = []          # added on the first call: no bar for work that never starts

        def update(done: int, total: int) -> None:
            if not task:
                task.append(p.add_task(description, total=total))
            p.update(task[0], completed=done, total=total)

        yield update
