"""The UDP rig link on loopback: same results as the embedded rig, and every fault detected."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from tasks.cycles import cycle_from_arrays, library_cycle
from tasks.rig.params import RigParams
from tasks.rig.runner import rig_metrics, run_on_rig
from tasks.rig.udp import Faults, RigServer, free_udp_port

REPO = Path(__file__).resolve().parents[1]
#: generous link limits for the tests that are not about delay (CI machines are shared)
ROBUST = RigParams().with_(link={"reply_timeout_s": 0.25, "silent_s": 3.0, "max_rtt_s": 2.0})


def _ece() -> object:
    c = library_cycle("nedc")
    return cycle_from_arrays("ece", c.t_s[:195], c.speed_mps[:195])


def test_ece_over_udp_gives_the_same_run_as_the_embedded_rig():
    direct = run_on_rig(_ece())
    with RigServer() as srv:
        run = run_on_rig(_ece(), rig=srv.url, rig_params=ROBUST)
    assert run.completed, run.reason
    for k in ("speed_mps", "fuel_g", "gear", "engine_torque_nm"):  # lock-step: identical numbers
        np.testing.assert_array_equal(run.trace[k], direct.trace[k])
    assert run.link["packets"] == 19400 and run.link["drops"] == 0


@pytest.mark.slow
def test_nedc_over_udp_matches_the_embedded_rig():
    direct = rig_metrics(run_on_rig("nedc-1220"))
    with RigServer() as srv:
        run = run_on_rig("nedc-1220", rig=srv.url, rig_params=ROBUST)
    udp = rig_metrics(run)
    assert run.completed, run.reason
    assert udp["valid"] and udp["tolerance_violations"] == 0
    assert udp["fuel_g"] == pytest.approx(direct["fuel_g"], rel=0.02)
    assert udp["fuel_l_per_100km"] == pytest.approx(direct["fuel_l_per_100km"], rel=0.02)
    for k in ("er", "dr", "eer", "ascr", "iwr"):
        assert udp["j2951"][k] == pytest.approx(direct["j2951"][k], abs=0.02 * max(1.0, abs(direct["j2951"][k])))
    assert udp["j2951"]["rmsse_kmh"] < 1.0
    link = run.link
    assert link["packets"] == 121900 and link["drops"] == 0 and link["reordered"] == 0
    assert 0 < link["rtt_min_ms"] <= link["rtt_median_ms"] <= link["rtt_p999_ms"] <= link["rtt_max_ms"]
    assert link["stop_acknowledged"]


def test_killing_the_server_mid_run_gives_an_incomplete_run_with_reason():
    port = free_udp_port()
    proc = subprocess.Popen([sys.executable, "-m", "equicycle", "rig", "serve", "--port", str(port)], cwd=REPO,
                            stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)
    try:
        assert "listening" in proc.stderr.readline()
        progress: list[float] = []
        killer = threading.Thread(target=lambda: (_wait_for(progress, 0.02), proc.kill()), daemon=True)
        killer.start()
        run = run_on_rig("nedc", rig=f"udp://127.0.0.1:{port}", rig_params=RigParams().with_(
            link={"silent_s": 1.0, "max_rtt_s": 1.0}), on_progress=progress.append)
    finally:
        proc.kill()
        proc.wait()
    assert not run.completed
    assert "silent" in run.reason or "unreachable" in run.reason
    assert 0 < run.t_s[-1] < 1179
    m = rig_metrics(run)
    assert not m["valid"] and m["fuel_g"] is None and m["j2951"] is None


def _wait_for(progress: list[float], fraction: float, timeout: float = 60.0) -> None:
    t0 = time.monotonic()
    while (not progress or progress[-1] < fraction) and time.monotonic() - t0 < timeout:
        time.sleep(0.01)


def test_lossy_link_is_detected_and_the_run_stops():
    # retransmit_s = reply_timeout_s: a lost reply is replaced only after the timeout, so it is a loss
    with RigServer(faults=Faults(drop_every=400)) as srv:
        run = run_on_rig(_ece(), rig=srv.url, rig_params=ROBUST.with_(link={"retransmit_s": 0.25}))
    assert not run.completed and "packet loss" in run.reason
    assert run.link["drops"] == 1 and run.link["fault"] == run.reason
    assert 3.5 < run.t_s[-1] <= 4.0  # stopped at the 400th command
    assert run.link["stop_acknowledged"]  # the rig was told to stop (pedals released)


def test_tolerated_losses_are_retransmitted_and_counted():
    params = ROBUST.with_(link={"max_drops": 100, "reply_timeout_s": 0.05, "retransmit_s": 0.05})
    with RigServer(faults=Faults(drop_every=500)) as srv:
        run = run_on_rig(_ece(), rig=srv.url, rig_params=params)
    direct = run_on_rig(_ece())
    assert run.completed, run.reason
    assert run.link["drops"] == pytest.approx(19400 // 500, abs=2)
    # retransmission is idempotent: the rig never steps twice for one command
    assert rig_metrics(run)["fuel_g"] == pytest.approx(rig_metrics(direct)["fuel_g"], rel=1e-12)


def test_a_reply_lost_and_replaced_within_the_reply_timeout_is_late_not_lost():
    """The default retransmission (every reply_timeout_s / 4) replaces a lost datagram before the
    timeout: the run completes with max_drops 0; each replaced reply is counted late."""
    params = ROBUST.with_(link={"reply_timeout_s": 0.2})
    with RigServer(faults=Faults(drop_every=500)) as srv:
        run = run_on_rig(_ece(), rig=srv.url, rig_params=params)
    assert run.completed, run.reason
    assert run.link["drops"] == 0 and run.link["late"] == pytest.approx(19400 // 500, abs=2)


def test_reordered_packets_are_detected():
    with RigServer(faults=Faults(reorder_every=300)) as srv:
        run = run_on_rig(_ece(), rig=srv.url, rig_params=ROBUST)
    assert not run.completed and "reordering" in run.reason and run.link["reordered"] == 1


def test_excessive_delay_is_detected():
    params = RigParams().with_(link={"reply_timeout_s": 0.5, "silent_s": 3.0, "max_rtt_s": 0.3})
    with RigServer(faults=Faults(delay_every=300, delay_s=0.8)) as srv:
        run = run_on_rig(_ece(), rig=srv.url, rig_params=params)
    assert not run.completed and "excessive delay" in run.reason


def test_a_silent_rig_stops_the_run():
    with RigServer(faults=Faults(die_after=200)) as srv:
        t0 = time.monotonic()
        run = run_on_rig(_ece(), rig=srv.url, rig_params=RigParams().with_(link={"silent_s": 0.5, "max_rtt_s": 2.0,
                                                                                  "reply_timeout_s": 0.1}))
        assert time.monotonic() - t0 < 10
    assert not run.completed and "silent" in run.reason
    assert run.t_s[-1] == pytest.approx(2.0)


def test_no_rig_listening_is_reported_not_raised():
    run = run_on_rig(_ece(), rig=f"udp://127.0.0.1:{free_udp_port()}",
                     rig_params=RigParams().with_(link={"silent_s": 0.3}))
    assert not run.completed and ("silent" in run.reason or "unreachable" in run.reason)
    assert len(run) == 0 or np.all(run.speed_mps == 0)


def test_realtime_pacing_follows_the_wall_clock():
    v = np.concatenate([np.zeros(2), np.linspace(0, 5, 6)])  # 7 s of cycle... keep 2 s of it
    c = cycle_from_arrays("short", np.arange(3.0), v[:3])
    with RigServer() as srv:
        t0 = time.monotonic()
        run = run_on_rig(c, rig=srv.url, rig_params=ROBUST.with_(link={"realtime": True}))
        wall = time.monotonic() - t0
    assert run.completed and run.link["lock_step"] is False
    assert wall >= 2.0


def test_cli_rig_run_against_no_rig_exits_4_with_reason(tmp_path, capsys):
    import json

    from equicycle.cli import main

    code = main(["rig", "run", "nedc", "--rig", f"udp://127.0.0.1:{free_udp_port()}", "--json", "--no-store",
                 "--out", str(tmp_path)])
    out = json.loads(capsys.readouterr().out)
    assert code == 4 and out["completed"] is False and out["reason"]
    assert out["fuel_l_per_100km"] is None and out["j2951"] is None


def test_server_stops_safely_when_the_client_goes_silent():
    from tasks.rig.udp import UdpRig
    from tasks.vehicle import PRESETS

    with RigServer(client_timeout_s=0.3) as srv:
        client = UdpRig(srv.host, srv.port)
        client.open(PRESETS["paper-d"], ROBUST)
        for _ in range(50):
            client.step(0.5, 0.0)
        assert srv.session_active
        time.sleep(1.0)  # the client vanishes without STOP
        assert not srv.session_active and srv.safe_stops == 1
        client.sock.close()


def test_prefect_task_runs_and_stores(tmp_path):
    from tasks.rig.prefect_tasks import rig_run_task

    res = rig_run_task.fn("nedc", "paper-d", warehouse=str(tmp_path / "wh"), trace=str(tmp_path / "tr" / "nedc.parquet"),
                          metrics_json=str(tmp_path / "tr" / "nedc.json"), store=True)
    out = res.to_dict()
    assert res.completed and out["completed"] and out["valid"] and out["stored"]["version"] == 0
    assert Path(out["trace"]).is_file() and 6 < out["fuel_l_per_100km"] < 8
    on_disk = json.loads(Path(out["path"]).read_text())
    assert on_disk["fuel_g"] == out["fuel_g"] and on_disk["trace"] == out["trace"]


def test_a_retransmitted_hello_gets_the_same_challenge_then_the_same_ready_and_no_new_session():
    import json

    from tasks.rig.udp import HELLO, HELLO_ACK, READY, pack, parse
    from tasks.rig.wire import FLAG_CHALLENGE
    from tasks.vehicle import PRESETS

    nonce = bytes(range(16))
    body = json.dumps({"vehicle": PRESETS["paper-d"].to_dict(), "params": RigParams().model_dump(mode="json")}).encode()
    with RigServer() as srv:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.settimeout(5.0)
        s.connect((srv.host, srv.port))
        s.send(pack(HELLO, 0, 0, 0, nonce + body))
        s.send(pack(HELLO, 0, 0, 0, nonce + body))
        c1, c2 = parse(s.recv(4096)), parse(s.recv(4096))
        assert c1.type == c2.type == HELLO_ACK and c1.flags & FLAG_CHALLENGE and c1.payload == c2.payload
        assert c1.payload[:16] == nonce and srv.sessions == 0  # nothing opens before the echo
        echo = pack(HELLO, 0, 0, 0, c1.payload, flags=FLAG_CHALLENGE)
        s.send(echo)
        s.send(echo)
        r1, r2 = parse(s.recv(4096)), parse(s.recv(4096))
        s.close()
        assert r1.type == r2.type == READY and r1.seq == r2.seq and r1.payload[-16:] == c1.payload[16:]
        assert srv.sessions == 1
