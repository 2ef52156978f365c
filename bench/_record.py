"""Every bench's output as JSON: ``bench/results/<bench>.json`` (machine, load, command, the printed rows).

A bench runs its ``main()`` inside :func:`recorded`; what it prints still goes to the terminal, and
each printed line becomes one row of the JSON (the bench's own ratio against its baseline, measured
in the same process). ``tools/bench_page.py`` renders ``docs/benchmarks.md`` from these files, so the
page shows what a bench printed, on which machine and at which load, never a number typed by hand.
``BENCH_RESULTS=DIR`` writes elsewhere; ``BENCH_RESULTS=-`` writes nothing.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import io
import json
import os
import platform
import sys
import time
from collections.abc import Iterator
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"


class _Tee(io.TextIOBase):
    def __init__(self, *streams: io.TextIOBase) -> None:
        self.streams = streams

    def write(self, s: str) -> int:
        for st in self.streams:
            st.write(s)
        return len(s)

    def flush(self) -> None:
        for st in self.streams:
            st.flush()


def machine() -> dict[str, object]:
    """What the numbers were measured on."""
    cpu = None
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    return {"host": platform.node(), "cpu": cpu, "cpus": os.cpu_count(), "python": platform.python_version(),
            "platform": platform.platform()}


def _load() -> list[float] | None:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return None


@contextlib.contextmanager
def recorded(bench_file: str) -> Iterator[None]:
    """Run the bench's main inside this: its printed lines are recorded (with a non-zero exit, nothing is written)."""
    name = Path(bench_file).stem
    buf = io.StringIO()
    load_before, t0 = _load(), time.perf_counter()
    started = _dt.datetime.now(_dt.UTC)
    out = sys.stdout
    sys.stdout = _Tee(out, buf)  # type: ignore[assignment]
    try:
        yield
    except SystemExit as exc:  # `sys.exit(main())`: a zero exit is a finished bench
        if exc.code not in (0, None):
            raise
    finally:
        sys.stdout = out
    target = os.environ.get("BENCH_RESULTS", str(RESULTS))
    if target == "-":
        return
    doc = {"bench": name, "command": " ".join(["python", f"bench/{name}.py", *sys.argv[1:]]),
           "date": started.strftime("%Y-%m-%d %H:%M UTC"), "wall_s": round(time.perf_counter() - t0, 1),
           "machine": machine(), "load_before": load_before, "load_after": _load(),
           "rows": [line for line in buf.getvalue().splitlines() if line.strip()]}
    Path(target).mkdir(parents=True, exist_ok=True)
    (Path(target) / f"{name}.json").write_text(json.dumps(doc, indent=2, ensure_ascii=False) + "\n")
