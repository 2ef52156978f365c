"""Run the tutorial's walk-through as a user pastes it: the ```bash block under "A walk through the
pipeline", read from the docs' tutorial page docs/tutorial.md (never a copy of it), in a fresh folder that looks like a fresh clone
(``data/`` without a warehouse) and a fresh warehouse. Shared by the walk-through test and the
browser test (which renders the order's report it delivers), so CI runs the walk-through once.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
TUTORIAL = REPO / "docs" / "tutorial.md"
SECTION = "## A walk through the pipeline"


def walkthrough_block(page: Path = TUTORIAL) -> str:
    """The first ```bash block of the tutorial's walk-through section."""
    text = page.read_text()
    if SECTION not in text:
        raise AssertionError(f"{page}: no section {SECTION!r}")
    rest = text[text.index(SECTION):]
    m = re.search(r"```bash\n(.*?)```", rest, flags=re.S)
    if m is None:
        raise AssertionError(f"{page}: the section {SECTION!r} has no ```bash block")
    return m.group(1)


@dataclass
class Walkthrough:
    cwd: Path          # the fresh "clone": data/ (symlinked, no warehouse) and what the walk-through wrote
    warehouse: Path
    stdout: str
    stderr: str
    returncode: int
    script: str


def run_walkthrough(root: Path, timeout_s: float = 900.0) -> Walkthrough:
    """Run the walk-through in ``root/clone`` with ``equicycle`` on PATH running this tree's code."""
    cwd = root / "clone"
    (cwd / "data").mkdir(parents=True)
    for p in (REPO / "data").iterdir():  # the repository's data, read-only, without its warehouse
        if p.name != "warehouse":
            (cwd / "data" / p.name).symlink_to(p)
    bin_dir = root / "bin"
    bin_dir.mkdir()
    exe = bin_dir / "equicycle"
    exe.write_text(f'#!/bin/sh\nexec "{sys.executable}" -m equicycle "$@"\n')
    exe.chmod(0o755)
    warehouse = root / "warehouse"
    env = {**os.environ, "PATH": f"{bin_dir}{os.pathsep}{os.environ.get('PATH', '')}",
           "PYTHONPATH": str(REPO) + (os.pathsep + os.environ["PYTHONPATH"] if os.environ.get("PYTHONPATH") else ""),
           "EQUICYCLE_WAREHOUSE": str(warehouse), "MPLBACKEND": "Agg", "COLUMNS": "80"}
    env.pop("PREFECT_API_URL", None)  # `equicycle order` starts its own temporary server, as on a fresh machine
    # as pasted into an interactive shell, but stopping at the first failing command; a background job
    # (rig serve) is ended on the way out whatever happens
    script = "set -eu\ntrap 'kill $(jobs -p) 2>/dev/null || true' EXIT\n" + walkthrough_block()
    proc = subprocess.run(["bash", "-c", script], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout_s)
    return Walkthrough(cwd, warehouse, proc.stdout, proc.stderr, proc.returncode, script)


_RUNS: dict[str, Walkthrough] = {}


def shared_walkthrough(tmp_path_factory) -> Walkthrough:
    """The walk-through, run once per test session (the walk-through test and the browser test share it)."""
    if "run" not in _RUNS:
        _RUNS["run"] = run_walkthrough(tmp_path_factory.mktemp("readme-walkthrough"))
    return _RUNS["run"]
