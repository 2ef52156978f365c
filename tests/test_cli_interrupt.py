"""Ctrl-C: a command interrupted says so and exits 130, never 0, never "did not converge"; the
processes it started end with it.

Found by interrupting ``equicycle reproduce --quick``: typer (0.29) returns Exit(130) from a
non-standalone call instead of raising it, and the CLI exited 0 after "aborting"; an interrupt during
an IPOPT solve came back as the status NonIpopt_Exception_Thrown, which read as a transformation
that did not converge (exit 3).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.test_cli_processes import _alive, _descendants


def test_an_interrupted_command_exits_130_and_says_aborted(monkeypatch, tmp_path, capsys):
    import tasks.reproduce.step as step
    from equicycle.cli.app import main

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(step, "reproduce", interrupted)
    assert main(["reproduce", "--quick", "--out", str(tmp_path)]) == 130
    assert "aborted" in capsys.readouterr().err


def test_an_interrupt_during_a_solve_waits_for_it_then_stops_the_run():
    from tasks.transform.nlp import interrupt_after

    after = []
    with pytest.raises(KeyboardInterrupt):
        with interrupt_after():
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.05)
            after.append("the block ran to its end")
    assert after == ["the block ran to its end"]
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    with interrupt_after():  # no interrupt: nothing raised
        pass


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc").is_dir(), reason="reads /proc")
# counted from the moment the run has begun (its output folder exists: the imports are done): during paper
# D's solves, and later, while the link study's lane runs beside paper C
@pytest.mark.parametrize("after_s", [2.5, 8.0])
def test_ctrl_c_on_reproduce_exits_130_with_no_traceback_and_leaves_no_process(tmp_path, after_s):
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "COLUMNS": "200"}
    env.pop("PREFECT_API_URL", None)
    p = subprocess.Popen([sys.executable, "-m", "equicycle", "reproduce", "--quick", "--out", str(tmp_path / "r")],
                         cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                         start_new_session=True)
    deadline = time.time() + 120
    while not (tmp_path / "r").is_dir() and p.poll() is None and time.time() < deadline:
        time.sleep(0.1)
    assert p.poll() is None, p.communicate()[1][-2000:]
    time.sleep(after_s)
    kids = _descendants(p.pid)
    os.killpg(p.pid, signal.SIGINT)  # as a terminal's Ctrl-C: the whole process group
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130, err[-2000:]
    assert "aborted" in err and "Traceback" not in err, err[-2000:]
    assert "did not converge" not in err
    deadline = time.time() + 10
    while any(_alive(k) for k in kids) and time.time() < deadline:
        time.sleep(0.2)
    assert not [k for k in kids if _alive(k)]


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="reads /proc")
# counted from the process's start (issue 36): while Python and the commands import (0.3 s, 1 s) and while
# the reproduce lanes' spawned processes import (3 s); each of these printed a traceback before
@pytest.mark.parametrize("after_s", [0.3, 1.0, 3.0])
def test_ctrl_c_at_any_moment_of_reproduce_gives_no_traceback(tmp_path, after_s):
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "COLUMNS": "200"}
    env.pop("PREFECT_API_URL", None)
    p = subprocess.Popen([sys.executable, "-m", "equicycle", "reproduce", "--quick", "--out", str(tmp_path / "r")],
                         cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                         start_new_session=True)
    time.sleep(after_s)
    kids = _descendants(p.pid)
    os.killpg(p.pid, signal.SIGINT)  # as a terminal's Ctrl-C: the whole process group
    _, err = p.communicate(timeout=120)
    assert "Traceback" not in err, err[-3000:]
    # 130 and "aborted"; a Ctrl-C before Python installs its handler ends the process by the signal (-2)
    assert p.returncode == 130 and "aborted" in err or p.returncode == -signal.SIGINT, (p.returncode, err[-2000:])
    deadline = time.time() + 10
    while any(_alive(k) for k in kids) and time.time() < deadline:
        time.sleep(0.2)
    assert not [k for k in kids if _alive(k)]
