"""Every bad input of the corpus (:mod:`tests.bad_inputs`) gets its specific, clear answer.

Each case runs through the CLI's ``main`` in this process and must give its exit code and a
message naming the problem (never a traceback); an ingest case must quarantine or flag what it
says and store the drives it says, and the warehouse's earlier version must be unchanged — same
drives, same samples — whatever the case did to the newer ones.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from bad_inputs import CASES, ISSUE27_ITEMS, ISSUE39_ITEMS, WH, trip_kmh, write_csv, write_profile  # noqa: E402

from equicycle.cli.app import main  # noqa: E402
from tasks.ingest.warehouse import Warehouse  # noqa: E402


@pytest.fixture(scope="module")
def base_warehouse(tmp_path_factory):
    """A warehouse at version 0 with one good drive, and a snapshot of that version."""
    root = tmp_path_factory.mktemp("base")
    f = write_csv(root / "good.csv", np.arange(300.0), trip_kmh(peak=47.0))  # no case's drive: not a duplicate
    wh = root / "wh"
    assert main(["ingest", str(f), "--profile", str(write_profile(root)), "--warehouse", str(wh), "--json"]) == 0
    return wh, _snapshot(wh, 0)


def _snapshot(wh: Path, version: int) -> tuple[list[dict], int, float]:
    w = Warehouse(wh)
    drives = sorted(w.drives(version=version).to_pylist(), key=lambda r: r["drive_id"])
    speeds = [sp for _, sp in w.iter_drive_speeds(version)]
    return drives, sum(s.size for s in speeds), float(sum(s.sum() for s in speeds))


def test_the_corpus_is_large_and_covers_every_class():
    assert len(CASES) >= 150
    assert {c.cls for c in CASES} == {"implausible", "truncated", "garbage", "paths", "cycle", "target", "vehicle",
                                      "order"}


def test_the_corpus_counts_every_case_of_issue_27():
    mine = [c for c in CASES if "issue27" in c.tags]
    assert {c.tags["issue27"] for c in mine} == ISSUE27_ITEMS
    assert len(mine) == 15


def test_the_corpus_counts_every_case_of_issue_39():
    mine = [c for c in CASES if "issue39" in c.tags]
    assert {c.tags["issue39"] for c in mine} == ISSUE39_ITEMS


#: the cases of issue 39 that used to hang or exhaust memory: run as their own process, bounded
_BOUNDED = [c for c in CASES if c.tags.get("issue39") in {"key-file-device", "key-file-fifo", "ingest-device",
                                                          "ingest-fifo", "mdf-dg-loop", "mdf-cycle-count",
                                                          "speed-bin-tiny", "inf-timeout", "measures-1e7",
                                                          "generate-huge"}]


@pytest.mark.parametrize("case", _BOUNDED, ids=[c.id for c in _BOUNDED])
def test_a_case_that_used_to_hang_ends_on_its_own_with_a_bounded_footprint(case, base_warehouse, tmp_path):
    """A separate process (its own peak memory, os.wait4): the message comes, the process ends
    by itself (a hang meets the 120 s guard, never reached), its peak RSS stays under 1 GiB."""
    base, _snap = base_warehouse
    wh = tmp_path / "wh"
    shutil.copytree(base, wh)
    folder = tmp_path / "case"
    folder.mkdir()
    argv = [str(wh) if a == WH else a for a in case.make(folder)]
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    p = subprocess.Popen([sys.executable, "-m", "equicycle", *argv], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                         env=env, cwd=tmp_path)
    t0 = time.monotonic()
    while (res := os.wait4(p.pid, os.WNOHANG))[0] == 0:
        if time.monotonic() - t0 > 120:
            p.kill()
            pytest.fail(f"{case.id}: still running after 120 s")
        time.sleep(0.05)
    _pid, status, usage = res
    text = p.stdout.read().decode(errors="replace")  # type: ignore[union-attr]
    p.returncode = os.waitstatus_to_exitcode(status)
    assert "Traceback" not in text, text
    assert p.returncode == case.exit, text[-2000:]
    assert re.search(case.match, " ".join(text.split())), text[-2000:]
    assert usage.ru_maxrss * 1024 < 2 ** 30, f"peak RSS {usage.ru_maxrss / 1024:.0f} MiB"


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_bad_input(case, base_warehouse, tmp_path, capsys):
    base, snap = base_warehouse
    wh = tmp_path / "wh"
    shutil.copytree(base, wh)
    folder = tmp_path / "case"
    folder.mkdir()
    argv = [str(wh) if a == WH else a for a in case.make(folder)]
    code = main(argv)
    out = capsys.readouterr()
    text = out.out + out.err
    assert "Traceback" not in text, text
    assert code == case.exit, f"exit {code}, expected {case.exit}: {text[-2000:]}"
    assert re.search(case.match, " ".join(text.split())), f"{case.match!r} not in: {text[-2000:]}"
    if not case.ingest:
        assert _snapshot(wh, 0) == snap
        return
    res_json = main(["warehouse", "versions", "--warehouse", str(wh), "--json"])
    assert res_json == 0
    hist = json.loads(capsys.readouterr().out)
    newest = hist[0]
    if case.quarantined is not None:
        reasons = Warehouse(wh).quarantine()["reason"].to_pylist()
        assert any(re.search(case.quarantined, r) for r in reasons), reasons
    if case.drives is not None:
        n_new = newest["n_drives"] if newest["version"] > 0 else 0
        assert n_new == case.drives, newest
    if case.check is not None:
        w = Warehouse(wh)
        rows = w.drives().to_pylist()
        new = [json.loads(r["quality"]) for r in rows if r["drive_id"] not in {d["drive_id"] for d in snap[0]}]
        assert case.check(new), new
    assert _snapshot(wh, 0) == snap  # the earlier version is untouched


def test_an_order_that_fails_fast_prints_no_server_traceback_and_its_error_last(tmp_path):
    """An order on an empty warehouse fails in its flow's first task while the temporary Prefect
    server has events to record; the server's shutdown output (task_run_recorder's "Error flushing"
    tracebacks) goes to its log file, not the terminal: the command's own one-line error is last."""
    order = tmp_path / "order.json"
    order.write_text(json.dumps({"order_id": "empty", "category": "urban", "vehicle": "paper-d",
                                 "targets": {"reference": "nedc-1220"}, "n_cycles": 1, "duration_s": 600, "seed": 1}))
    (tmp_path / "wh").mkdir()
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    env.pop("PREFECT_API_URL", None)
    p = subprocess.run([sys.executable, "-m", "equicycle", "order", str(order), "--warehouse", str(tmp_path / "wh"),
                        "--out", str(tmp_path / "out")], capture_output=True, text=True, env=env, timeout=600,
                       cwd=tmp_path)
    text = p.stdout + p.stderr
    assert p.returncode != 0
    assert "Traceback" not in text and "Error flushing" not in text, text[-3000:]
    assert p.stderr.strip().splitlines()[-1].startswith("error: the warehouse"), p.stderr[-2000:]
