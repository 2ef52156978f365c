"""Shared pytest fixtures.

``prefect_harness`` — one session-wide :func:`prefect.testing.utilities.prefect_test_harness`
(a temporary Prefect API server on a throw-away SQLite database) per test process (per xdist worker),
reused by all its tests. It is **opt-in**: only tests that run flows or tasks with Prefect request it,
so the unit tests stay fast (starting the harness takes a few seconds on a quiet machine; its wait
follows the load, :mod:`tests.loadwait`, and a start that times out is retried).

Under ``CI`` the hypothesis profile ``ci`` (derandomised) is loaded.

``shared_data`` — the folder ``../shared/data`` beside the repository (test data under
licences that forbid copying it into the repo); tests that use it skip when it is absent.

At import, Prefect is pointed at a private ``PREFECT_HOME`` so the tests never touch the
user's profiles or a running server.
"""

from __future__ import annotations

import os
import tempfile
import time
from contextlib import ExitStack
from pathlib import Path

import pytest
from hypothesis import settings

from tests.loadwait import scaled_s

#: the Prefect test server's start on a quiet machine [s], stretched by the load (tests/loadwait.py)
PREFECT_STARTUP_S = 120.0
PREFECT_START_ATTEMPTS = 3

# CI runs the property tests with a fixed derandomised search (same examples every run, so a
# green CI is reproducible); locally they explore new random examples each run.
settings.register_profile("ci", derandomize=True, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"

# one PREFECT_HOME per test process: under pytest-xdist (``make test`` runs two workers) each worker has its
# own, so their Prefect profiles, results and servers never meet
_HOME_KEY = "EQUICYCLE_TEST_PREFECT_HOME_" + os.environ.get("PYTEST_XDIST_WORKER", "main")
if _HOME_KEY not in os.environ:
    _home = tempfile.mkdtemp(prefix="equicycle-prefect-home-")
    os.environ[_HOME_KEY] = _home
    os.environ["PREFECT_HOME"] = _home
    os.environ.pop("PREFECT_API_URL", None)
    os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")
    # an ephemeral server a CLI test starts in a subprocess gets the load-scaled wait too (tests/loadwait.py)
    os.environ.setdefault("PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS", str(int(scaled_s(PREFECT_STARTUP_S))))
    os.environ.setdefault("PREFECT_LOGGING_TO_API_WHEN_MISSING_FLOW", "ignore")


@pytest.fixture(scope="session")
def prefect_harness():
    """A temporary Prefect API for the whole session of this test process (opt-in; request it by name): one
    server per xdist worker, started once and reused by every test of the worker.

    Its start waits :func:`tests.loadwait.scaled_s` ``(120 s)`` (the load average per core stretches it: at
    load 12 on 2 cores, 720 s), and a start that times out is retried twice, each time 1.5 × longer after a
    pause of 5 s, then 10 s (the server's own subprocess of the failed start is stopped first)."""
    from prefect.testing.utilities import prefect_test_harness

    with ExitStack() as stack:
        for attempt in range(PREFECT_START_ATTEMPTS):
            timeout = scaled_s(PREFECT_STARTUP_S) * 1.5 ** attempt
            try:
                stack.enter_context(prefect_test_harness(server_startup_timeout=int(timeout)))
                break
            except RuntimeError as exc:
                if "Timed out" not in str(exc) or attempt == PREFECT_START_ATTEMPTS - 1:
                    raise
                _stop_unready_servers()
                time.sleep(5.0 * 2 ** attempt)
        yield


def _stop_unready_servers() -> None:
    """Stop the server subprocesses of a harness start that timed out (Prefect leaves them running)."""
    from prefect.server.api.server import SubprocessASGIServer

    for srv in list(SubprocessASGIServer._instances.values()):
        proc = getattr(srv, "server_process", None)
        if proc is not None and not srv.running and proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(30)
            except Exception:  # noqa: BLE001 - it must go: kill it
                proc.kill()


@pytest.fixture(scope="session")
def shared_data() -> Path:
    d = SHARED / "data"
    if not d.is_dir():
        pytest.skip(f"shared test data folder {d} is absent")
    return d


@pytest.fixture(scope="session")
def cmap_tpm(shared_data):
    """A TPM of the first 24 CMAP day files in ``../shared`` (drives split at GPS gaps), for generation tests."""
    import numpy as np
    import pandas as pd

    from equicycle.units import MPH
    from tasks.markov.tpm import build_tpm

    drives = []
    for f in sorted((shared_data / "real_world" / "cmap_subset").glob("*/*-*-*.csv"))[:24]:
        df = pd.read_csv(f)
        v = np.clip(df["speed_mph"].to_numpy(float) * MPH, 0, None)
        cut = np.flatnonzero(df["timestep"].to_numpy() > 1)
        drives += [s for s in np.split(v, cut) if s.size >= 2]
    if not drives:
        pytest.skip("shared CMAP day files not available")
    return build_tpm(drives, category="cmap-sample", tpm_id="cmap-sample")


@pytest.fixture(scope="session")
def reproduce_quick(tmp_path_factory):
    """One ``equicycle reproduce --quick --json`` for the whole test run (the reproduce tests and the
    browser test read the same page): ``(out, exit code, reproduce.json, the folder its temporary files
    went to)``. Under pytest-xdist the first worker to ask runs it, under a file lock in the run's
    shared temporary folder; the others wait for it and read its result."""
    import fcntl
    import io
    import json
    from contextlib import redirect_stdout

    from equicycle.cli.app import main

    shared = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        shared = shared.parent  # the folder every worker's basetemp sits in
    out, tmp, done = shared / "reproduce-quick", shared / "reproduce-quick-tmp", shared / "reproduce-quick.json"
    with open(shared / "reproduce-quick.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not done.exists():
            out.mkdir()
            tmp.mkdir()
            was, tempfile.tempdir = tempfile.tempdir, str(tmp)  # the run's temporary folders land here
            buf = io.StringIO()
            try:
                with redirect_stdout(buf):
                    try:
                        code = main(["reproduce", "--quick", "--out", str(out), "--json"])
                    except SystemExit as exc:  # tight failures exit 3, after writing everything
                        code = exc.code
            finally:
                tempfile.tempdir = was
            done.write_text(json.dumps({"code": code}))
        code = json.loads(done.read_text())["code"]
    return out, code, json.loads((out / "reproduce.json").read_text()), tmp
