"""The keyed rig link under attack (issue 39): a recorded HELLO replayed after the rig restarts
opens nothing; a recorded refusal replayed to another client is ignored; a refusal of an
unauthenticated HELLO carries no tag; a keyed run completes under a flood of forged packets.
Loopback only; every flood is bounded in count and time (:mod:`tests.rig_attack`)."""

from __future__ import annotations

import socket
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from rig_attack import Relay, flood, forgeries  # noqa: E402

from tasks.cycles import cycle_from_arrays, library_cycle  # noqa: E402
from tasks.rig.params import RigParams  # noqa: E402
from tasks.rig.runner import run_on_rig  # noqa: E402
from tasks.rig.udp import BUSY, ERROR, HELLO, HELLO_ACK, RigServer, UdpRig, free_udp_port, pack, parse  # noqa: E402
from tasks.rig.wire import FLAG_AUTH, FLAG_CHALLENGE  # noqa: E402
from tasks.vehicle import load_vehicle  # noqa: E402

VEH = load_vehicle("paper-d")
ROBUST = RigParams().with_(link={"reply_timeout_s": 0.25, "silent_s": 3.0, "max_rtt_s": 2.0})
KEY = b"0123456789abcdef0123456789abcdef"


def _ece(n: int = 60):
    c = library_cycle("nedc")
    return cycle_from_arrays("ece", c.t_s[:n], c.speed_mps[:n])


def test_a_hello_recorded_and_replayed_after_the_rig_restarts_opens_nothing():
    port = free_udp_port()
    srv = RigServer(port=port, key=KEY).start()
    try:
        with Relay(port) as relay:
            run = run_on_rig(_ece(), VEH, rig=UdpRig("127.0.0.1", relay.port, key=KEY), rig_params=ROBUST)
            assert run.completed, run.reason
            recorded = list(relay.to_rig)
            kinds = [parse(d) for d in recorded]
            assert [p.flags & FLAG_CHALLENGE for p in kinds if p.type == HELLO][-1]  # the echo was recorded too
            srv.shutdown()
            srv = RigServer(port=port, key=KEY).start()  # the rig restarts: its memory of nonces is gone
            n_before = len(relay.to_client)
            for _ in range(3):  # the whole recorded session, from the address it came from, three times
                relay.replay_to_rig(recorded, port)
            time.sleep(0.5)
            assert srv.sessions == 0 and srv.session is None and srv.invalid >= 3
            # the attacker's copy got at most a fresh challenge it cannot answer without the key
            replies = [parse(d) for d in relay.to_client[n_before:]]
            assert replies and all(p.type == HELLO_ACK and p.flags & FLAG_CHALLENGE for p in replies)
        run2 = run_on_rig(_ece(), VEH, rig=UdpRig("127.0.0.1", port, key=KEY), rig_params=ROBUST)
        assert run2.completed and run2.link["session"] == 1  # the real client is not refused as busy
    finally:
        srv.shutdown()


def test_a_refusal_recorded_and_replayed_to_a_keyed_client_is_ignored():
    with RigServer(key=KEY) as srv:
        holder = UdpRig(srv.host, srv.port, key=KEY)
        holder.open(VEH, ROBUST)
        with Relay(srv.port) as relay:  # a second keyed client is refused busy, through the attacker
            with pytest.raises(Exception, match="rig busy"):
                UdpRig("127.0.0.1", relay.port, key=KEY).open(VEH, ROBUST.with_(link={"silent_s": 1.0}))
            busy = [d for d in relay.to_client if parse(d).type == BUSY]
        holder.close()
        assert busy and parse(busy[0], KEY).tag_ok  # a valid tag: the HELLO it answers was authenticated
        with Relay(srv.port) as relay:
            relay.on_first_from_client = busy * 3  # replayed at the next client's first HELLO
            run = run_on_rig(_ece(), VEH, rig=UdpRig("127.0.0.1", relay.port, key=KEY), rig_params=ROBUST)
    assert run.completed, run.reason
    assert run.link["invalid"] >= 1 and run.link["session"] == 2


def test_a_refusal_of_an_unauthenticated_hello_carries_no_tag_and_the_hellos_nonce():
    nonce = bytes(range(16))
    with RigServer(key=KEY) as srv, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.settimeout(5.0)
        s.connect((srv.host, srv.port))
        s.send(pack(HELLO, 0, 0, 0, nonce + b"{}"))  # no tag
        p = parse(s.recv(4096), KEY)
        assert p.type == ERROR and not p.flags & FLAG_AUTH and p.tag_ok is None
        assert p.payload[:16] == nonce and b"this rig needs a key" in p.payload
        time.sleep(0.06)
        s.send(pack(HELLO, 0, 0, 0, nonce + b"{}", key=b"not the rig's key, 32 bytes long"))  # a wrong tag
        p = parse(s.recv(4096), KEY)
        assert p.type == ERROR and not p.flags & FLAG_AUTH and b"not valid for this rig's key" in p.payload
    assert srv.sessions == 0


def test_an_unkeyed_rigs_busy_names_no_peer_port_or_step_count():
    with RigServer() as srv:
        a = UdpRig(srv.host, srv.port)
        a.open(VEH, ROBUST)
        for _ in range(30):
            a.step(0.2, 0.0)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.settimeout(5.0)
            s.connect((srv.host, srv.port))
            s.send(pack(HELLO, 0, 0, 0, bytes(16) + b"{}"))
            p = parse(s.recv(4096))
        a.close()
    text = p.payload[16:].decode()
    assert p.type == BUSY and text == "rig busy: another test is running on this rig"
    port = str(a.__dict__.get("port"))
    assert "127.0.0.1" not in text and port not in text and "30" not in text


def test_a_keyed_run_completes_under_a_flood_of_forged_packets():
    """20,000 forgeries (every kind, the session's id known) at 10,000 per second from eight
    source ports, during a keyed run with max_drops 0: the run completes, its trace is the
    embedded rig's to the bit, every forgery is dropped (HMAC-checked or rate-limited)."""
    stop = threading.Event()
    result: dict = {}
    with RigServer(key=KEY) as srv:
        def attack() -> None:
            while srv.session is None and not stop.is_set():
                time.sleep(0.001)
            result["flood"] = flood(srv.port, forgeries(20_000, 1, seed=3), 10_000, max_s=10.0, stop=stop)
        t = threading.Thread(target=attack)
        t.start()
        try:
            run = run_on_rig(_ece(195), VEH, rig=UdpRig(srv.host, srv.port, key=KEY), rig_params=ROBUST)
        finally:
            stop.set()
            t.join()
    assert run.completed, run.reason
    assert run.link["drops"] == 0 and run.link["authenticated"]
    direct = run_on_rig(_ece(195), VEH)
    for k in ("speed_mps", "fuel_g", "gear"):
        np.testing.assert_array_equal(run.trace[k], direct.trace[k], err_msg=k)
    sent, _took = result["flood"]
    assert sent > 0 and srv.invalid > 0 and srv.sessions == 1
    assert srv.rate_limited > 0  # most forgeries were dropped unread, before any HMAC


def test_a_rig_that_goes_silent_during_a_flood_still_stops_the_run():
    """Retransmission within the reply timeout does not let a silent rig pass: the rig stops
    answering after 200 commands while forgeries keep coming; the run stops, "went silent"."""
    from tasks.rig.udp import Faults

    stop = threading.Event()
    with RigServer(key=KEY, faults=Faults(die_after=200)) as srv:
        t = threading.Thread(target=lambda: flood(srv.port, forgeries(20_000, 1, seed=4), 10_000, max_s=10.0,
                                                  stop=stop))
        t.start()
        try:
            run = run_on_rig(_ece(195), VEH, rig=UdpRig(srv.host, srv.port, key=KEY),
                             rig_params=ROBUST.with_(link={"silent_s": 0.5}))
        finally:
            stop.set()
            t.join()
    assert not run.completed and "went silent" in run.reason
    assert run.t_s[-1] == pytest.approx(2.0)
