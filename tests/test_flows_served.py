"""A real Prefect server on loopback, ``equicycle serve`` serving the deployments, an order
triggered through the client and followed to completion.

Bounded everywhere: the server and the serve process are started in their own process groups
and always killed at the end.
"""

from __future__ import annotations

import asyncio
import json
import os
import signal
import socket
import subprocess
import sys
import urllib.request
from pathlib import Path

import pytest

from equicycle.paths import SAMPLE_DIR
from tests.loadwait import wait_until

pytestmark = [pytest.mark.slow, pytest.mark.e2e, pytest.mark.skipif(not (SAMPLE_DIR / "cmap").is_dir(),
                                                   reason="data/sample/cmap is absent")]

REPO = Path(__file__).resolve().parents[1]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait(pred, base_s: float, what: str, procs=()):
    """:func:`tests.loadwait.wait_until`: ``base_s`` on a quiet machine, longer under load, with backoff."""
    return wait_until(pred, base_s, what, procs)


def _kill(p: subprocess.Popen | None) -> None:
    if p is None or p.poll() is not None:
        return
    try:
        os.killpg(p.pid, signal.SIGTERM)
        p.wait(15)
    except (ProcessLookupError, subprocess.TimeoutExpired):
        try:
            os.killpg(p.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        p.wait(10)


def test_served_order_deployment_runs_an_order_triggered_through_the_client(tmp_path):
    from tasks.ingest.step import ingest

    vehicles = sorted((SAMPLE_DIR / "cmap").iterdir())
    wh = str(tmp_path / "wh")
    ingest(vehicles, SAMPLE_DIR / "profiles" / "cmap.yaml", wh, progress=False)

    port = _free_port()
    api = f"http://127.0.0.1:{port}/api"
    home = tmp_path / "prefect-home"
    env = dict(os.environ, PREFECT_HOME=str(home), PREFECT_API_URL=api, PREFECT_SERVER_ANALYTICS_ENABLED="false",
               PREFECT_SERVER_DATABASE_CONNECTION_URL=f"sqlite+aiosqlite:///{tmp_path / 'prefect.db'}",
               PREFECT_UI_ENABLED="false", PYTHONPATH=str(REPO))
    env.pop("PREFECT_SERVER_API_HOST", None)
    server = serve = None
    logs = tmp_path / "logs"
    logs.mkdir()
    try:
        server = subprocess.Popen([str(Path(sys.executable).with_name("prefect")), "server", "start", "--host",
                                   "127.0.0.1", "--port", str(port)],
                                  cwd=tmp_path, env=env, start_new_session=True,
                                  stdout=open(logs / "server.out", "w"), stderr=subprocess.STDOUT)
        _wait(lambda: urllib.request.urlopen(f"{api}/health", timeout=2).status == 200, 180, "the Prefect server",
              [server])
        serve = subprocess.Popen([sys.executable, "-m", "equicycle", "serve", "--warehouse", wh], cwd=REPO, env=env,
                                 start_new_session=True, stdout=open(logs / "serve.out", "w"),
                                 stderr=subprocess.STDOUT)

        async def deployments():
            from prefect.client.orchestration import get_client

            async with get_client() as c:
                return {f"{(await c.read_flow(d.flow_id)).name}/{d.name}": d for d in await c.read_deployments()}

        from prefect.settings import PREFECT_API_URL, temporary_settings

        with temporary_settings(updates={PREFECT_API_URL: api}):
            found: dict = {}

            def served():
                found.update(asyncio.run(deployments()))
                return {"cycle-order/order", "refresh-fleet-db/nightly"} <= set(found)

            _wait(served, 120, "the served deployments", [serve])
            nightly = found["refresh-fleet-db/nightly"]
            crons = [s.schedule.cron for s in nightly.schedules]
            assert crons == ["0 2 * * *"]

            from prefect.deployments import run_deployment

            from flows.ci_sample import CI_ORDER

            order = CI_ORDER | {"order_id": "served", "n_cycles": 1}
            run = run_deployment("cycle-order/order", parameters={"order": order, "out": str(tmp_path / "out")},
                                 timeout=420, poll_interval=2)
            assert run.state is not None and run.state.is_completed(), (
                run.state, (logs / "serve.out").read_text()[-3000:])
        manifest = json.loads((tmp_path / "out" / "served" / "manifest.json").read_text())
        assert manifest["order_id"] == "served" and manifest["report_passed"] is True
    finally:
        _kill(serve)
        _kill(server)
