"""The step of the reproduce stage: compute every row and figure, write ``reproduce.html``,
``reproduce.json`` and the cycles the rows are about (``data/*.csv`` and ``data/*.parquet``).

Covered: paper D (NEDC's and FTP-75's measures, NEDC's power figures, P1–P3 with residuals, Fig. 5,
NEDC → FTP-75 with the speed bounded, solve times), paper C (the fleet's categories, Figs. 1–2, a TPM,
candidates of the paper's lengths and their equivalents by the NLP, by paper C's three-step method
and by our three-step-shape, Table 4 like for like, the fuel study with Figs. 6–8), paper B (a 200 Hz
echo and the rig's lock-step link), papers A and B (the hub dyno's envelope). The sample fleet's warehouse is
built in a temporary folder and removed at the end.
"""

from __future__ import annotations

import base64
import html
import json
import multiprocessing as mp
import os
import shutil
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from equicycle.interrupts import sigint_ignored
from equicycle.jsonable import jsonable
from tasks.reproduce.rows import QUIET_SECTIONS, SECTIONS, TITLE_LINK, Context, Row, _fleet
from tasks.studies.link import reproduce_study


@dataclass
class ReproduceResult:
    """Every row, the figures' and data files and the verdict: no tight row fails."""

    rows: list[Row]
    html: str
    json: str
    figures: list[str] = field(default_factory=list)
    seconds: float = 0.0
    #: CPU seconds of the run: this process's and its children's (the link study's lane, the echo servers)
    cpu_seconds: dict[str, float] = field(default_factory=dict)
    data: dict[str, Any] = field(default_factory=dict)
    tables: dict[str, Any] = field(default_factory=dict)
    notes: dict[str, Any] = field(default_factory=dict)

    @property
    def tight_failures(self) -> list[Row]:
        return [r for r in self.rows if r.kind == "tight" and r.verdict != "pass"]

    def to_dict(self) -> dict[str, Any]:
        counts: dict[str, int] = {}
        for r in self.rows:
            counts[r.verdict] = counts.get(r.verdict, 0) + 1
        n_tight = sum(r.kind == "tight" for r in self.rows)
        return jsonable({"html": self.html, "json": self.json, "seconds": self.seconds, "cpu_seconds": self.cpu_seconds,
                         "n_rows": len(self.rows), "tight": {"rows": n_tight, "pass": n_tight - len(self.tight_failures)},
                         "verdicts": counts, "tight_failures": [r.to_dict() for r in self.tight_failures],
                         "rows": [r.to_dict() for r in self.rows], "tables": self.tables, "data": self.data,
                         "figures": self.figures, "notes": self.notes})


def _load() -> str:
    try:
        la = os.getloadavg()
        return f"load average {la[0]:.2f} / {la[1]:.2f} / {la[2]:.2f} on {os.cpu_count()} cores"
    except OSError:
        return "load average unknown"


#: the CPU budgets of issue 34's acceptance [s]: --quick and the full run
CPU_BUDGET_S = {"quick": 60.0, "full": 300.0}


def _cpu_now() -> tuple[float, float]:
    """(this process's, its waited-for children's) user + system CPU seconds so far."""
    import resource

    me, ch = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime, ch.ru_utime + ch.ru_stime


def _cpu_since(start: tuple[float, float], quick: bool) -> dict[str, float]:
    now = _cpu_now()
    me, ch = now[0] - start[0], now[1] - start[1]
    return {"this_process": round(me, 2), "children": round(ch, 2), "total": round(me + ch, 2),
            "budget": CPU_BUDGET_S["quick" if quick else "full"]}


def _lane_main(conn: Any, fn: Callable[..., Any], args: tuple[Any, ...]) -> None:
    """A lane's process: ``fn(*args)``, its result (or its error, as text) back through ``conn``. Ctrl-C
    is the parent's to handle (it stops the lane): ignored here, so a terminal's interrupt leaves no
    second traceback."""
    import signal
    import traceback

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        conn.send(("ok", fn(*args)))
    except BaseException as exc:  # the parent raises it, with this traceback
        conn.send(("error", f"{type(exc).__name__}: {exc}\n{traceback.format_exc()}"))
    finally:
        conn.close()


class Lane:
    """``fn(*args)`` in a process of its own (spawned), started now; :meth:`get` waits for its result,
    :meth:`stop` ends the process (``finished``: it has been read; else it is terminated at once)."""

    def __init__(self, fn: Callable[..., Any], *args: Any) -> None:
        ctx = mp.get_context("spawn")
        self._conn, child = ctx.Pipe(duplex=False)
        self.proc = ctx.Process(target=_lane_main, args=(child, fn, args), daemon=True)
        with sigint_ignored():  # a Ctrl-C while the child imports is the parent's, not a child's traceback
            self.proc.start()
        child.close()

    def get(self) -> Any:
        try:
            kind, value = self._conn.recv()
        except EOFError:
            raise RuntimeError(f"the reproduce lane's process died (exit code {self.proc.exitcode})") from None
        if kind == "error":
            raise RuntimeError(f"in the reproduce lane's process: {value}")
        return value

    def stop(self, finished: bool) -> None:
        if not finished and self.proc.is_alive():
            self.proc.terminate()
        self.proc.join(10)
        if self.proc.is_alive():
            self.proc.kill()
            self.proc.join()
        self._conn.close()


def reproduce(out_dir: str | Path, quick: bool = False,
              progress: Callable[[int, int, str], None] | None = None) -> ReproduceResult:
    """Regenerate the rows of every section into ``out_dir`` (``--quick``: smaller runs)."""
    import time

    t0 = time.perf_counter()
    cpu0 = _cpu_now()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if (out / "data").exists():
        shutil.rmtree(out / "data")
    ctx = Context(out)
    rows: list[Row] = []
    sections: list[tuple[str, list[Row]]] = []
    load_start = _load()
    tmp = Path(tempfile.mkdtemp(prefix="equicycle-reproduce-"))
    section_seconds: dict[str, float] = {}
    # two lanes on the machine's cores: the link study (hundreds of rig runs, independent of the rest) in a
    # process of its own from the start, the other sections here; the sections that time the machine itself
    # (paper B's echo) run last, alone; the page keeps the papers' order
    lane = Lane(reproduce_study, quick, str(out / "link"), 1)
    order = sorted(range(len(SECTIONS)), key=lambda i: SECTIONS[i][0] in QUIET_SECTIONS)
    got_by: dict[str, list[Row]] = {}
    finished = False
    try:
        ctx.pending[TITLE_LINK] = lane
        ts = time.perf_counter()
        ctx.notes["fleet"], ctx.notes["categories"] = _fleet(tmp)
        section_seconds["the sample fleet's warehouse"] = round(time.perf_counter() - ts, 2)
        for n_done, i in enumerate(order):
            title, fn = SECTIONS[i]
            if progress is not None:
                progress(n_done, len(SECTIONS), title)
            ts = time.perf_counter()
            got_by[title] = fn(quick, ctx)
            # (the link study's own time, in its lane, is in notes["link_study"]; this is the wait for it)
            section_seconds[title] = round(time.perf_counter() - ts, 2)
        finished = True
    finally:
        ctx.pending.clear()
        lane.stop(finished)
        ctx.notes.pop("fleet", None)
        ctx.notes.pop("categories", None)
        ctx.notes.pop("p2_ftp75_to_nedc", None)
        shutil.rmtree(tmp, ignore_errors=True)
    for title, _ in SECTIONS:
        sections.append((title, got_by[title]))
        rows += got_by[title]
    if progress is not None:
        progress(len(SECTIONS), len(SECTIONS), "done")
    files = []
    for name, (png, _) in ctx.figures.items():
        p = out / f"fig-{name}.png"
        p.write_bytes(png)
        files.append(p.name)
    ctx.notes["load"] = {"start": load_start, "end": _load()}
    ctx.notes["section_seconds"] = section_seconds
    res = ReproduceResult(rows, str(out / "reproduce.html"), str(out / "reproduce.json"), files,
                          time.perf_counter() - t0, cpu_seconds=_cpu_since(cpu0, quick), data=ctx.data.files,
                          tables={k: v[0] for k, v in ctx.tables.items()}, notes=ctx.notes)
    Path(res.json).write_text(json.dumps(res.to_dict(), indent=2) + "\n")
    Path(res.html).write_text(_page(sections, ctx, quick, res))
    return res


_CSS = ("body{font-family:sans-serif;max-width:1300px;margin:2em auto;padding:0 2em;color:#222} td,th{border:1px "
        "solid #ccc;padding:3px 7px;vertical-align:top;font-size:0.85em} table{border-collapse:collapse;margin:0.6em 0}"
        " .pass,.holds{color:#176d2c;font-weight:bold} .fails,.does{color:#b3261e;font-weight:bold}"
        " .differs{color:#8a5a00;font-weight:bold} .measured{color:#2a4d8f}"
        " td.quote{font-style:italic;min-width:14em;max-width:30em} td.ref{font-style:normal;color:#555}"
        " summary{cursor:pointer} figure{margin:1em 0} figcaption{font-size:0.85em;color:#555}")
# a wide table scrolls in its own box, long tokens wrap: the page never grows wider than the screen
# (tests/test_report_browser.py checks it in Chromium at 1280 px)
_CSS += " table{display:block;max-width:100%;overflow-x:auto} td{overflow-wrap:break-word} img{max-width:100%;height:auto}"
KEYS = ("item", "quantity", "paper_value", "quote", "ours", "tolerance", "kind", "verdict", "why", "files")


def _cell(v: Any) -> str:
    return f"{v:.6g}" if isinstance(v, float) else ("—" if v is None else str(v))


def _summary(quick: bool, res: ReproduceResult) -> str:
    e = html.escape
    n_tight = sum(r.kind == "tight" for r in res.rows)
    counts = res.to_dict()["verdicts"]
    cpu = res.cpu_seconds
    return (f"<p>{len(res.rows)} rows{' (--quick: smaller runs)' if quick else ''}, {res.seconds:.0f} s wall, "
            f"{cpu.get('total', 0):.0f} s CPU (budget {cpu.get('budget', 0):.0f} s; "
            f"{e(res.notes['load']['start'])} at the start, {e(res.notes['load']['end'])} at the end). "
            f"Tight rows (the paper's own data, vehicle and definition; within half a unit of the paper's last "
            f"printed digit): <b>{n_tight - len(res.tight_failures)} of {n_tight} pass</b>"
            + (", failing: " + e("; ".join(f"{r.item} {r.quantity}" for r in res.tight_failures))
               if res.tight_failures else "") +
            ". Verdicts: " + e(", ".join(f"{k} {v}" for k, v in sorted(counts.items()))) +
            ". Each row names its place in the dissertation and quotes the sentence or table cell it stands beside "
            "(place: \"words\"); a quotation is printed once, later rows refer back to it (q1, q2, …).</p>")


#: a ``why`` longer than this [characters] shows its first clause, the rest folded (``<details>``)
WHY_SHORT = 240


def _split_why(why: str) -> tuple[str, str]:
    """The first clause of a long ``why`` (up to its first "; " or ". " within :data:`WHY_SHORT`) and the rest."""
    cut = max(why.rfind("; ", 0, WHY_SHORT), why.rfind(". ", 0, WHY_SHORT))
    cut = cut if cut > 40 else why.rfind(" ", 0, WHY_SHORT)
    return why[:cut + 1].rstrip(" ;."), why[cut + 1:].lstrip()


def _row_html(r: Row, quotes: dict[str, int]) -> str:
    """One row; a quotation already on the page is a link back to it."""
    e = html.escape
    d = r.to_dict()
    cells = []
    for k in KEYS:
        v = d[k]
        if k == "files":
            cells.append("<td>" + " ".join(f"<a href='{e(f)}'>{e(Path(f).suffix[1:] or f)}</a>" for f in v) + "</td>")
        elif k == "quote" and v in quotes:
            cells.append(f"<td class='quote ref'><a href='#q{quotes[v]}'>as q{quotes[v]} above</a></td>")
        elif k == "quote":
            quotes[v] = len(quotes) + 1
            cells.append(f"<td class='quote' id='q{quotes[v]}'>q{quotes[v]}: {e(_cell(v))}</td>")
        elif k == "why" and len(str(v)) > WHY_SHORT:  # the rest one click away: the page stays short
            head, rest = _split_why(str(v))
            cells.append(f"<td><details><summary>{e(head)} …</summary>{e(rest)}</details></td>")
        else:
            cls = f" class='{e(str(v).split()[0])}'" if k == "verdict" else ""
            cells.append(f"<td{cls}>{e(_cell(v))}</td>")
    return f"<tr>{''.join(cells)}</tr>"


def _section_extras(title: str, ctx: Context) -> list[str]:
    """The section's tables, own HTML and figures (a paper's section: those whose caption names the paper)."""
    e = html.escape
    letter = title.split()[1]
    parts = []
    for tab, caption in ctx.tables.values():
        if letter != "the" and caption.startswith(f"Paper {letter}") and tab:
            cols = list(tab[0])
            parts.append(f"<p><b>{e(caption)}</b></p><table><tr>{''.join(f'<th>{e(c)}</th>' for c in cols)}</tr>")
            parts += ["<tr>" + "".join(f"<td>{e(_cell(r[c]))}</td>" for c in cols) + "</tr>" for r in tab]
            parts.append("</table>")
    if title in ctx.section_html:
        parts.append(ctx.section_html[title])
    for name, (png, caption) in ctx.figures.items():
        if letter != "the" and caption.startswith(f"Paper {letter}"):
            parts.append(f"<figure><img alt='{e(name)}' src='data:image/png;base64,"
                         f"{base64.b64encode(png).decode()}'/><figcaption>{e(caption)}</figcaption></figure>")
    return parts


def _page(sections: list[tuple[str, list[Row]]], ctx: Context, quick: bool, res: ReproduceResult) -> str:
    e = html.escape
    parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>equicycle reproduce</title><style>{_CSS}"
             "</style></head><body><h1>The dissertation, reproduced</h1>", _summary(quick, res),
             "<p>Data: " + " ".join(f"<a href='{e(f)}'>{e(f)}</a>" for d in res.data.values() for f in d["files"])
             + "</p>"]
    quotes: dict[str, int] = {}
    for title, rows in sections:
        parts.append(f"<h2>{e(title)}</h2><table><tr>{''.join(f'<th>{k}</th>' for k in KEYS)}</tr>")
        parts += [_row_html(r, quotes) for r in rows]
        parts.append("</table>")
        parts += _section_extras(title, ctx)
    parts.append("</body></html>\n")
    return "".join(parts)
