"""Rig sessions on the UDP link (issue 27): one test at a time, never taken over; commands only
from the session's own address and id; the end of a session logged; the optional pre-shared key."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from equicycle.errors import InputError, RigError
from tasks.cycles import cycle_from_arrays, library_cycle
from tasks.rig.params import RigParams
from tasks.rig.runner import run_on_rig
from tasks.rig.udp import COMMAND, COMMAND_PAYLOAD, ERROR, HELLO, RigServer, UdpRig, free_udp_port, pack, parse
from tasks.rig.wire import check_rig_target, rig_lane
from tasks.vehicle import load_vehicle

VEH = load_vehicle("paper-d")
ROBUST = RigParams().with_(link={"reply_timeout_s": 0.25, "silent_s": 3.0, "max_rtt_s": 2.0})
KEY = b"0123456789abcdef0123456789abcdef"


def _ece(n: int = 195):
    c = library_cycle("nedc")
    return cycle_from_arrays("ece", c.t_s[:n], c.speed_mps[:n])


class _Log(list):
    def __call__(self, msg: str) -> None:
        self.append(msg)


def test_a_second_hello_while_a_test_runs_is_refused_busy_and_the_first_test_goes_on():
    log = _Log()
    with RigServer(log=log) as srv:
        a, b = UdpRig(srv.host, srv.port), UdpRig(srv.host, srv.port)
        a.open(VEH, ROBUST)
        for _ in range(50):
            a.step(0.3, 0.0)
        with pytest.raises(RigError) as ei:
            b.open(VEH, ROBUST)
        msg = str(ei.value)
        # an unkeyed rig says "busy" and nothing else: no peer address, port, pid or step count
        assert "rig busy: another test is running on this rig" in msg, msg
        assert "127.0.0.1:" not in msg.split("refused the run:")[1] and str(a.sock.getsockname()[1]) not in msg
        assert "steps" not in msg and "pid" not in msg and "session 1" not in msg
        state = a.step(0.3, 0.0)  # the first test is untouched: step 51, same session
        assert state[0] == pytest.approx(0.51) and srv.session.id == 1 and srv.session.applied == 51
        stats = a.close()
        b.close()
    assert stats["stop_acknowledged"] and stats["session"] == 1 and stats["invalid"] == 0
    assert srv.sessions == 1 and srv.refused_busy >= 1 and srv.ended == [(1, "stop")]
    assert any("session 1 from" in m and "ended by STOP after 51 steps" in m for m in log), log


def test_a_busy_rig_can_be_waited_for_with_busy_wait_s():
    with RigServer() as srv:
        a = UdpRig(srv.host, srv.port)
        a.open(VEH, ROBUST)
        threading.Timer(0.6, a.close).start()  # the first test ends while the second waits
        run = run_on_rig(_ece(40), VEH, rig=srv.url, rig_params=ROBUST.with_(link={"busy_wait_s": 30.0}))
    assert run.completed, run.reason
    assert run.link["session"] == 2 and srv.ended == [(1, "stop"), (2, "stop")]
    np.testing.assert_array_equal(run.speed_mps, run_on_rig(_ece(40), VEH).speed_mps)


def test_a_silent_session_ends_after_the_stated_silence_and_the_log_says_so():
    log = _Log()
    with RigServer(client_timeout_s=0.3, log=log) as srv:
        a = UdpRig(srv.host, srv.port)
        a.open(VEH, ROBUST)
        a.step(0.2, 0.0)
        deadline = time.monotonic() + 10
        while srv.session_active and time.monotonic() < deadline:
            time.sleep(0.05)
        assert srv.ended == [(1, "silence")] and srv.safe_stops == 1
        run = run_on_rig(_ece(30), VEH, rig=srv.url, rig_params=ROBUST)  # the rig is free again
        a.sock.close()
    assert run.completed and run.link["session"] == 2
    assert any("session 1 from" in m and "ended by silent for 0.3 s: safe stop" in m for m in log), log


def test_commands_are_taken_only_from_the_sessions_own_address_and_id():
    with RigServer() as srv:
        a = UdpRig(srv.host, srv.port)
        a.open(VEH, ROBUST)
        a.step(0.3, 0.0)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as other:
            other.settimeout(5.0)
            other.connect((srv.host, srv.port))
            # another host with the right session id and the next command number: refused, not stepped
            other.send(pack(COMMAND, 2, 0, 0, COMMAND_PAYLOAD.pack(1.0, 0.0, -1), session=1))
            p = parse(other.recv(4096))
            assert p.type == ERROR and p.payload.endswith(b"rig busy") and b"127.0.0.1" not in p.payload
        # the session's own address with another session id: dropped and counted
        a.sock.send(pack(COMMAND, 2, 0, 0, COMMAND_PAYLOAD.pack(1.0, 0.0, -1), session=7))
        state = a.step(0.3, 0.0)
        assert srv.session.applied == 2 and srv.session.invalid == 1 and state[0] == pytest.approx(0.02)
        a.close()


def _keyfile(tmp_path: Path, key: bytes = KEY) -> Path:
    f = tmp_path / "rig.key"
    f.write_bytes(key + b"\n")
    return f


def test_with_a_key_a_client_without_it_or_with_another_is_refused(tmp_path):
    with RigServer(key=KEY) as srv:
        with pytest.raises(RigError, match="this rig needs a key"):
            UdpRig(srv.host, srv.port).open(VEH, ROBUST)
        with pytest.raises(RigError, match="no valid tag for this client's key"):
            UdpRig(srv.host, srv.port, key=b"another key of 32 bytes, not it!").open(VEH, ROBUST.with_(
                link={"silent_s": 0.5}))
        run = run_on_rig(_ece(60), VEH, rig=f"{srv.url}?key-file={_keyfile(tmp_path)}", rig_params=ROBUST)
    assert run.completed and run.link["authenticated"] and run.link["rig_invalid"] == 0
    assert srv.sessions == 1 and srv.invalid >= 2
    with RigServer() as plain:  # a keyed client never trusts a rig that answers without the key
        with pytest.raises(RigError, match="no valid tag"):
            UdpRig(plain.host, plain.port, key=KEY).open(VEH, ROBUST.with_(link={"silent_s": 0.5}))


def test_a_keyed_rig_names_its_session_only_to_a_client_holding_the_key():
    with RigServer(key=KEY) as srv:
        a, b = UdpRig(srv.host, srv.port, key=KEY), UdpRig(srv.host, srv.port, key=KEY)
        a.open(VEH, ROBUST)
        for _ in range(50):
            a.step(0.3, 0.0)
        with pytest.raises(RigError) as ei:
            b.open(VEH, ROBUST)
        msg = str(ei.value)
        assert "rig busy: session 1 from 127.0.0.1:" in msg and "since" in msg and "UTC" in msg, msg
        assert f"pid {os.getpid()}" in msg and "50 steps so far" in msg
        a.close()
        b.close()


def _forgeries(n: int, session: int, seed: int = 0) -> list[bytes]:
    """Forged packets of every kind an attacker without the key can make: commands with the
    session's id and plausible numbers, untagged or with random tags; STOPs; HELLOs; garbage."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        kind = i % 5
        seq = int(rng.integers(1, 20000))
        body = COMMAND_PAYLOAD.pack(1.0, 0.0, -1)
        if kind == 0:
            out.append(pack(COMMAND, seq, 0, 0, body, session=session))
        elif kind == 1:
            d = pack(COMMAND, seq, 0, 0, body, session=session, key=rng.bytes(32))
            out.append(d)
        elif kind == 2:
            out.append(pack(5, seq, 0, 0, b"", session=session, key=rng.bytes(32)))  # STOP
        elif kind == 3:
            out.append(pack(HELLO, 0, 0, 0, b"{}", key=rng.bytes(32)))
        else:
            out.append(rng.bytes(int(rng.integers(1, 80))))
    return out


def test_100000_forged_packets_from_the_sessions_own_address_change_nothing_in_a_running_test(tmp_path):
    """The server is driven in this thread (serve_once), the client in another; after every real
    datagram, forged ones claiming the client's address are handed to the server as if they came
    from it (a spoofed source). The run is the embedded rig's, to the bit."""
    srv = RigServer(key=KEY, client_timeout_s=30.0)
    result: dict = {}
    cycle = _ece(100)

    def client() -> None:
        result["run"] = run_on_rig(cycle, VEH, rig=f"{srv.url}?key-file={_keyfile(tmp_path)}", rig_params=ROBUST)

    forged = _forgeries(100_000, 1)  # the first session's id is 1: the forger knows it
    t = threading.Thread(target=client)
    t.start()
    sent = 0
    srv.sock.settimeout(0.1)
    while t.is_alive() or sent == 0:
        srv.serve_once()
        s = srv.session
        if s is not None and sent < len(forged):
            for d in forged[sent:sent + 12]:
                srv.handle(d, s.addr)
            sent = min(sent + 12, len(forged))
        if not t.is_alive():
            break
    while sent < len(forged):  # the rest after the run (the run is ~10,000 steps)
        srv.handle(forged[sent], ("127.0.0.1", 9))
        sent += 1
    t.join()
    srv.sock.close()
    run = result["run"]
    assert run.completed, run.reason
    direct = run_on_rig(cycle, VEH)
    for k in ("speed_mps", "fuel_g", "gear", "engine_torque_nm"):
        np.testing.assert_array_equal(run.trace[k], direct.trace[k], err_msg=k)
    assert srv.sessions == 1 and srv.ended == [(1, "stop")]
    # every forgery arrived during the run (12 after each real datagram) and was dropped and counted
    assert run.link["rig_invalid"] == 100_000 and srv.invalid == 100_000 and run.link["drops"] == 0
    # the forged HELLOs' refusals went to the spoofed address, the client's; it dropped them (rate-limited: few)
    assert run.link["invalid"] < 2_000


def test_forged_packets_over_the_network_during_a_keyed_run_change_nothing(tmp_path):
    """10^5 forgeries sent over loopback as fast as Python can while a keyed run goes on. A flood
    can overflow the socket buffer, so the run tolerates lost packets (retransmitted: lock-step
    makes that idempotent); its trace is still the embedded rig's, to the bit."""
    stop = threading.Event()
    sent = [0]
    forged = _forgeries(100_000, 1, seed=1)
    with RigServer(key=KEY) as srv:
        def flood() -> None:
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                for d in forged:
                    if stop.is_set():
                        return
                    s.sendto(d, (srv.host, srv.port))
                    sent[0] += 1
        t = threading.Thread(target=flood)
        t.start()
        try:
            run = run_on_rig(_ece(100), VEH, rig=f"{srv.url}?key-file={_keyfile(tmp_path)}",
                             rig_params=ROBUST.with_(link={"max_drops": 10_000}))
        finally:
            stop.set()
            t.join()
    assert run.completed, run.reason
    direct = run_on_rig(_ece(100), VEH)
    for k in ("speed_mps", "fuel_g", "gear", "engine_torque_nm"):
        np.testing.assert_array_equal(run.trace[k], direct.trace[k], err_msg=k)
    assert run.link["rig_invalid"] > 0 and srv.sessions == 1 and sent[0] > 0


def test_rig_addresses_are_checked_before_any_work(tmp_path):
    with pytest.raises(InputError, match="does not resolve"):
        check_rig_target("udp://no-such-rig.invalid:47000")
    with pytest.raises(InputError, match="port '0' is not a UDP port"):
        check_rig_target("udp://127.0.0.1:0")
    with pytest.raises(InputError, match="scheme tcp:// is not supported"):
        check_rig_target("tcp://127.0.0.1:47000")
    with pytest.raises(InputError, match="key file .* does not exist"):
        check_rig_target(f"udp://127.0.0.1:47000?key-file={tmp_path / 'none.key'}")
    short = tmp_path / "short.key"
    short.write_text("abc")
    with pytest.raises(InputError, match="at least 16"):
        check_rig_target(f"udp://127.0.0.1:47000?key-file={short}")
    assert check_rig_target("udp://localhost:47000").port == 47000
    assert rig_lane("udp://localhost:5") == rig_lane("udp://127.0.0.1:5?key-file=x") == "udp://127.0.0.1:5"
    assert rig_lane("simulated") is None


def test_a_rig_host_that_does_not_resolve_says_so_not_no_reply(tmp_path):
    r = subprocess.run([sys.executable, "-m", "equicycle", "rig", "run", "nedc", "--rig",
                        "udp://no-such-rig.invalid:47000", "--no-store", "--json"],
                       capture_output=True, text=True, cwd=tmp_path, timeout=120)
    doc = json.loads(r.stdout)
    assert r.returncode == 2 and "does not resolve" in doc["message"] and "is the rig" not in doc["message"]


def _serve(port: int, *extra: str) -> subprocess.Popen:
    p = subprocess.Popen([sys.executable, "-m", "equicycle", "rig", "serve", "--port", str(port), *extra],
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                         env={**os.environ, "PYTHONUNBUFFERED": "1", "COLUMNS": "200"})
    line = p.stderr.readline()
    assert "listening on" in line, line
    return p


def _stop(p: subprocess.Popen) -> str:
    p.terminate()
    try:
        return p.communicate(timeout=20)[1]
    except subprocess.TimeoutExpired:  # pragma: no cover
        p.kill()
        return p.communicate()[1]


@pytest.mark.slow
def test_four_concurrent_rig_run_clients_each_complete_or_are_refused_busy_at_hello(tmp_path):
    """Issue 27 acceptance: four `rig run` processes at once against one `rig serve`: each completes,
    or is refused "rig busy" at HELLO (no packet exchanged); none is cut off mid-run. Two of them
    wait for the rig (--wait-busy), so at least two sessions run, one after another."""
    c = _ece(120)
    csv = tmp_path / "ece.csv"
    csv.write_text("t_s,speed_mps\n" + "".join(f"{t:g},{float(v)!r}\n" for t, v in zip(c.t_s, c.speed_mps)))
    rig = tmp_path / "rig.yaml"
    rig.write_text("link: {reply_timeout_s: 0.25, silent_s: 3.0, max_rtt_s: 2.0}\n")
    port = free_udp_port()
    srv = _serve(port)
    try:
        cmd = [sys.executable, "-m", "equicycle", "rig", "run", str(csv), "--rig", f"udp://127.0.0.1:{port}",
               "--rig-file", str(rig), "--no-store", "--out", str(tmp_path / "out"), "--json"]
        procs = [subprocess.Popen(cmd + (["--wait-busy", "300"] if i < 2 else []), stdout=subprocess.PIPE,
                                  stderr=subprocess.PIPE, text=True, cwd=tmp_path) for i in range(4)]
        results = [(p.wait(timeout=600), p.communicate()) for p in procs]
    finally:
        log = _stop(srv)
    completed = 0
    for code, (out, err) in results:
        doc = json.loads(out)
        if code == 0:
            assert doc["completed"] and doc["link"]["packets"] == 11900 and doc["link"]["stop_acknowledged"]
            completed += 1
        else:
            assert code == 4 and "rig busy: another test" in doc.get("reason", ""), (code, doc, err[-2000:])
            assert doc["link"]["packets"] == 0  # refused at HELLO, not cut off mid-run
    assert completed >= 2, results  # the two that wait always get their turn (a third if it came first)
    assert log.count("ended by STOP after 11900 steps") == completed and "silent for" not in log, log


def test_an_orders_rig_block_lists_its_rigs_with_the_key_file_and_spreads_the_cycles(tmp_path):
    from tasks.order.model import RigSpec, validate_order

    key = _keyfile(tmp_path)
    spec = RigSpec(target=["udp://127.0.0.1:47001", "simulated", "udp://127.0.0.1:47002?key-file=own.key"],
                   key_file=str(key))
    assert spec.targets() == [f"udp://127.0.0.1:47001?key-file={key}", "simulated",
                              "udp://127.0.0.1:47002?key-file=own.key"]
    assert RigSpec(target="none").targets() == [] and RigSpec().targets() == ["simulated"]
    base = {"order_id": "o", "category": "urban", "targets": {"reference": "nedc-1220"}}
    o = validate_order(base | {"rig": {"target": ["udp://localhost:47001", "simulated"], "key_file": str(key)}})
    assert [t.split("?")[0] for t in o.rig.targets()] == ["udp://localhost:47001", "simulated"]
    with pytest.raises(Exception, match="does not resolve"):
        validate_order(base | {"rig": {"target": "udp://no-such-rig.invalid:47001"}})
