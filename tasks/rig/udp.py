"""The UDP rig link's client, :class:`UdpRig` (the server is :mod:`tasks.rig.server`).

The protocol is documented in ``docs/rig_protocol.md`` and its wire format lives in
:mod:`tasks.rig.wire`; in short: little-endian struct-packed datagrams, a 36-byte header
(magic ``EQRG``, version, message type, flags, sequence number, acknowledged peer sequence
number, send time and echo of the peer's send time, both in ns of the sender's monotonic clock,
and the session id) and a fixed payload per message type. The client (the flow, with the driver
model) sends HELLO with the vehicle and rig parameters (the road included: a constant grade or
the road profile by distance) after its nonce; the rig answers a challenge (its own nonce), the
client echoes it, and only then the rig opens a **session** of its own (its id is in every later
packet) and answers READY, or BUSY when another session holds it: a rig drives one
test at a time and is never taken over. Then the client sends one COMMAND (pedals) per control
step; the rig answers each with a STATE (wheel speed and torque, engine speed and torque, fuel,
the grade it applied). The loop is **lock-step**: the rig advances one step (1/step_hz, 100 Hz by
default) per COMMAND, so a run is as fast as the link allows and gives the same numbers as the
embedded rig; with ``link.realtime`` the client paces the steps to wall-clock time.

With a pre-shared key (``udp://HOST:PORT?key-file=F``, ``UdpRig(key=...)``) every packet carries
an HMAC-SHA256 tag, under a key of the session derived from both sides' nonces; a reply without
a valid tag is dropped and counted (``link.invalid``), never acted on.

Faults the client detects (each stops the run safely — STOP is sent, pedals released — and the
run is returned as incomplete with the reason): a command not answered within
``reply_timeout_s`` of its first send (packet loss; it is retransmitted every ``retransmit_s``,
default ``reply_timeout_s / 4``, meanwhile; at most ``max_drops`` losses are tolerated), a gap in the rig's sequence
numbers (loss), replies out of order (``max_reordered``), a round trip over ``max_rtt_s``
(excessive delay) and no reply at all for ``silent_s`` (silent rig). Round-trip statistics as in
paper B (min, median, max, 99.9 %, drops, reordering) come back in ``RigRun.link``.

Versions: 3 (sessions, BUSY, authentication) is what the client writes; ``link.protocol_version``
1 or 2 talks to an older rig (no session ids, no key). The server speaks all three, each session
in the version of its HELLO.
"""

from __future__ import annotations

import json
import os
import socket
import time
from array import array
from collections.abc import Callable

from equicycle.errors import InputError, RigError
from tasks.rig.params import RigParams, load_rig_params
from tasks.rig.wire import (
    BUSY,
    COMMAND,
    COMMAND_PAYLOAD,
    ERROR,
    FLAG_CHALLENGE,
    FLAG_FRAGMENT,
    FRAGMENT,
    GEAR_AUTO,
    HEADER,
    HEADER_V1,
    HELLO,
    HELLO_ACK,
    HELLO_FRAGMENT_BYTES,
    MAGIC,
    MAX_DATAGRAM,
    NONCE_BYTES,
    READY,
    STATE,
    STATE_PAYLOAD,
    STATE_PAYLOAD_V1,
    STATE_PAYLOADS,
    STOP,
    STOPPED,
    STOPPED_TAIL,
    TYPE_NAMES,
    VERSION,
    VERSIONS,
    Packet,
    RigTarget,
    check_rig_target,
    hello_datagrams,
    new_nonce,
    pack,
    pack_state,
    parse,
    parse_rig_target,
    parse_rig_url,
    read_key_file,
    resolve_host,
    round_trip_stats,
    session_key,
    unpack,
    unpack_state,
)
from tasks.vehicle import Vehicle

_now_ns = time.perf_counter_ns
#: while a busy rig is waited for (``link.busy_wait_s``), HELLO is sent again this often [s]
BUSY_RETRY_S = 0.25


class _Busy(Exception):
    """The rig answered BUSY (another session holds it)."""


class UdpRig:
    """The rig interface over UDP: pedals out, state back, lock-step, with fault detection.

    host, port : the rig's address; key : the pre-shared key (bytes), or key_file : the file
    holding it. Without a key the link is not authenticated (a rig that needs one refuses it).
    """

    def __init__(self, host: str = "127.0.0.1", port: int = 47000, key: bytes | None = None,
                 key_file: str | None = None) -> None:
        self.host, self.port = host, int(port)
        self.name = f"udp://{host}:{port}"
        self.key = key if key is not None else (read_key_file(key_file, where=f"rig {self.name}")
                                                if key_file else None)
        self.sock: socket.socket | None = None
        self.fault: str | None = None
        self.ver = VERSION
        self.session = 0
        #: replies dropped because their tag (or session id) was not valid
        self.invalid = 0
        #: the grade the rig applied over the last step (versions 2, 3; 0 in version 1) [-]
        self.last_grade = 0.0

    @classmethod
    def from_url(cls, url: str) -> UdpRig:
        """``udp://HOST:PORT[?key-file=F]``."""
        t = parse_rig_target(url)
        return cls(t.host, t.port, key_file=t.key_file)

    # -- rig interface ------------------------------------------------------------------
    def open(self, vehicle: Vehicle, params: RigParams | dict | None = None) -> tuple:
        params = load_rig_params(params)
        lp = self.lp = params.link
        self.h = 1.0 / params.rig.step_hz
        self.rtt = array("q")
        self.drops = self.reordered = self.duplicates = self.late = self.invalid = 0
        self.seq = self.peer_seq = self.session = 0
        self.fault, self.started, self.skey, self.rig_invalid = None, False, None, None
        self.ver = lp.protocol_version or VERSION
        if self.key is not None and self.ver < 3:
            raise InputError(f"rig {self.name}: a key needs protocol version 3 (link.protocol_version is {self.ver})")
        road = params.road
        if self.ver == 1 and (road.grade_profile is not None or road.grade != 0.0):
            raise InputError(f"rig {self.name}: a run with a road grade needs protocol version 2 or later "
                             f"(link.protocol_version is 1)")
        self.nonce = new_nonce()
        self._rig_nonce = b""
        self._connect()
        doc = {"vehicle": vehicle.to_dict() | {"extra": {}}, "params": params.model_dump(mode="json")}
        if self.ver >= 3:
            doc["client"] = {"host": socket.gethostname(), "pid": os.getpid()}
        ready = self._handshake(hello_datagrams(json.dumps(doc).encode(), self.ver, self.nonce))
        self.peer_seq = ready.seq
        self.started = True
        self.t_start = time.perf_counter()
        self.last_reply = time.monotonic()
        self._state_size = STATE_PAYLOADS[self.ver].size
        state, self.last_grade = unpack_state(ready.payload[:self._state_size], self.ver)
        return state

    def _connect(self) -> None:
        ip = resolve_host(self.host, self.port, where="rig")  # InputError: the name does not resolve
        try:
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.sock.connect((ip, self.port))
        except OSError as exc:
            raise RigError(f"rig {self.name}: cannot open the UDP socket: {exc}") from None
        self.sock.settimeout(self._retransmit_s())

    def _retransmit_s(self) -> float:
        """How often an unanswered command (or HELLO) is sent again [s]."""
        lp = self.lp
        return min(lp.retransmit_s or lp.reply_timeout_s / 4, lp.reply_timeout_s)

    def _handshake(self, datagrams: list[tuple[bytes, int]]) -> Packet:
        """Send the HELLO (each fragment until answered) and return READY; a busy rig is waited
        for up to ``link.busy_wait_s``, then refused."""
        busy_until = time.monotonic() + self.lp.busy_wait_s
        while True:
            try:
                return self._send_hello(datagrams)
            except _Busy as busy:
                if time.monotonic() + BUSY_RETRY_S > busy_until:
                    waited = f" (waited {self.lp.busy_wait_s:g} s)" if self.lp.busy_wait_s else ""
                    self._fail(f"rig {self.name} refused the run: {busy}{waited}; run it when that session "
                               f"ends, or wait for it with link.busy_wait_s (`rig run --wait-busy S`)")
                time.sleep(BUSY_RETRY_S)

    def _send_hello(self, datagrams: list[tuple[bytes, int]]) -> Packet:
        n = len(datagrams)
        for i, (payload, flags) in enumerate(datagrams):
            last = i == n - 1
            p = self._exchange(HELLO, payload, flags, f" (fragment {i + 1} of {n})" if n > 1 else "",
                               lambda p, i=i, last=last: self._answers_fragment(p, i, n, last))
        if self.ver < 3:
            return p
        rig_nonce = p.payload[NONCE_BYTES:]  # the challenge: echoed, then READY
        self._rig_nonce = rig_nonce
        return self._exchange(HELLO, self.nonce + rig_nonce, FLAG_CHALLENGE, " (the echo of the rig's challenge)",
                              self._answers_echo)

    def _answers_fragment(self, p: Packet, i: int, n: int, last: bool) -> bool:
        if not last:
            return p.type == HELLO_ACK and not p.flags & FLAG_CHALLENGE and p.payload == self._bound(FRAGMENT.pack(i, n))
        if self.ver >= 3:
            return (p.type == HELLO_ACK and bool(p.flags & FLAG_CHALLENGE)
                    and len(p.payload) == 2 * NONCE_BYTES and p.payload[:NONCE_BYTES] == self.nonce)
        return p.type == READY and p.ack == 0

    def _answers_echo(self, p: Packet) -> bool:
        return (p.type == READY and p.ack == 0 and len(p.payload) == STATE_PAYLOAD.size + NONCE_BYTES
                and p.payload[-NONCE_BYTES:] == self._rig_nonce)

    def _bound(self, payload: bytes) -> bytes:
        """A handshake reply's payload as this client expects it: its nonce first (version 3)."""
        return self.nonce + payload if self.ver >= 3 else payload

    def _exchange(self, mtype: int, payload: bytes, flags: int, what: str, answers: Callable[[Packet], bool]) -> Packet:
        """Send one handshake datagram until a valid answer (``answers``) comes; sent again every
        retransmission interval, for up to ``link.silent_s``. A refusal bound to this request ends it."""
        deadline = time.monotonic() + self.lp.silent_s
        untrusted = ""
        resend_at = 0.0
        while True:
            now = time.monotonic()
            if now > deadline:
                self._fail(f"rig {self.name} is silent: no valid answer to HELLO{what} within "
                           f"{self.lp.silent_s:g} s" + (untrusted or f" (is `equicycle rig serve --port "
                                                                   f"{self.port}` running?)"))
            if now >= resend_at:
                self._send(mtype, 0, payload, flags)
                resend_at = now + self._retransmit_s()
            try:
                p = self._hello_reply()
            except TimeoutError:
                continue
            if isinstance(p, str):  # a reply without a valid tag or of another request: never acted on
                untrusted = p
                continue
            if p.type in (BUSY, ERROR):
                text = self._refusal_text(p)
                if text is None:  # not bound to this HELLO (a replay): ignored
                    self.invalid += 1
                    continue
                if p.type == BUSY:
                    raise _Busy(text)
                self._refused(text)
            if answers(p):
                return p

    def _refusal_text(self, p: Packet) -> str | None:
        """The text of a refusal that answers this client's HELLO; None when it is bound to another nonce."""
        if p.version < 3:
            return p.payload.decode(errors="replace")
        if p.payload[:NONCE_BYTES] != self.nonce:
            return None
        return p.payload[NONCE_BYTES:].decode(errors="replace")

    def _hello_reply(self) -> Packet | str:
        """The next answer to a HELLO (fragment), verified; a string saying why when its tag is not valid."""
        data = self._recv_raw()
        try:
            p = parse(data, self.key)
        except RigError as exc:
            self.invalid += 1
            return f"; the only answers were not rig datagrams ({exc})"
        if p.type == READY and self.ver >= 3:
            if len(p.payload) != STATE_PAYLOAD.size + NONCE_BYTES:
                self.invalid += 1
                return f"; the rig answered with a READY of {len(p.payload)} bytes"
            if self.key is not None:
                skey = session_key(self.key, self.nonce, p.payload[-NONCE_BYTES:], p.session)
                p = parse(data, skey)
                if p.tag_ok:
                    self.skey = skey
            self.session = p.session
        if self.key is not None and not p.tag_ok:
            self.invalid += 1
            text = p.payload[NONCE_BYTES if p.version >= 3 else 0:].decode(errors="replace") if p.type in (
                ERROR, BUSY) else TYPE_NAMES.get(p.type, "?")
            return (f"; the only answers had no valid tag for this client's key (the last: {text!r}): "
                    f"was the rig started with the same --key-file?")
        if self.key is None and p.type in (ERROR, BUSY) and self._refusal_text(p) is None:
            self.invalid += 1
            return f"; the only answers were refusals of another request (the last: {p.payload[NONCE_BYTES:]!r})"
        return p

    def _refused(self, text: str) -> None:
        hint = ""
        if "key" in text and self.key is None:
            hint = " (give the key: --rig 'udp://HOST:PORT?key-file=F', or key_file in the order's rig block)"
        elif "version" in text and self.ver >= 2:
            hint = (" (is the rig older? link.protocol_version: 2 talks to a version-2 rig, 1 to a version-1 rig "
                    "for a run without grade)")
        self._fail(f"rig {self.name} refused the run: {text}{hint}")

    def step(self, accel: float, brake: float) -> tuple:
        lp = self.lp
        self.seq += 1
        seq = self.seq
        if lp.realtime:
            wait = self.t_start + seq * self.h - time.perf_counter()
            if wait > 0:
                time.sleep(wait)
        payload = COMMAND_PAYLOAD.pack(accel, brake, GEAR_AUTO)
        first_ns = self._send(COMMAND, seq, payload)
        retransmits = 0
        while True:
            p = self._next_state(seq, payload)
            if p is None:  # a timeout: the command was sent again
                retransmits += 1
                continue
            if p.ack != seq:
                self.late += 1
                continue
            if p.seq > self.peer_seq + 1:
                lost = p.seq - self.peer_seq - 1
                self.drops += lost
                if self.drops > lp.max_drops:
                    self._fail(f"packet loss on the rig link: {lost} state(s) missing before state {p.seq} "
                               f"(sequence gap at t={seq * self.h:.2f} s)")
            self.peer_seq = p.seq
            self.last_reply = time.monotonic()
            self._check_round_trip(seq, p, first_ns, retransmits)
            if len(p.payload) != self._state_size or p.version != self.ver:
                self._fail(f"rig {self.name} answered command {seq} with a state of {len(p.payload)} bytes in "
                           f"protocol version {p.version}; this session speaks version {self.ver}")
            state, self.last_grade = unpack_state(p.payload, self.ver)
            return state

    def _next_state(self, seq: int, payload: bytes) -> Packet | None:
        """The next valid STATE of this session (not yet taken, not out of order); None when the
        retransmission interval passed without one (the command is sent again: the rig answers a
        repeated seq without a second step). Datagrams that are not it do not hold the clock back."""
        resend_at = time.monotonic() + self._retransmit_s()
        while True:
            try:
                data = self.sock.recv(2048)  # type: ignore[union-attr]
            except TimeoutError:
                data = None
            except OSError as exc:  # e.g. ICMP port unreachable: nobody listens any more
                self._fail(f"rig {self.name} is unreachable at command {seq} (t={seq * self.h:.2f} s): {exc}")
            p = self._accept(data) if data is not None else None
            if p is not None and self._is_next_state(p, seq):
                return p
            now = time.monotonic()
            if now >= resend_at:
                silent_for = now - self.last_reply
                if silent_for >= self.lp.silent_s:
                    self._fail(f"rig {self.name} went silent: no reply for {silent_for:.2f} s "
                               f"(at command {seq}, t={seq * self.h:.2f} s)")
                self._send(COMMAND, seq, payload)
                return None

    def _is_next_state(self, p: Packet, seq: int) -> bool:
        """Whether an accepted datagram is a new STATE (an ERROR ends the run; copies, old states are counted)."""
        lp = self.lp
        if p.type == ERROR:
            self._fail(f"rig {self.name} reported an error at command {seq}: {p.payload.decode(errors='replace')}")
        if p.type != STATE:
            return False
        if p.seq == self.peer_seq:  # a second copy of a state already taken (after a retransmission)
            self.duplicates += 1
            return False
        if p.seq < self.peer_seq:
            self.reordered += 1
            if self.reordered > lp.max_reordered:
                self._fail(f"reordering on the rig link: state {p.seq} arrived after state {self.peer_seq} "
                           f"(command {seq}, t={seq * self.h:.2f} s; {self.reordered} out of order, "
                           f"{lp.max_reordered} tolerated)")
            return False
        return True

    def _accept(self, data: bytes) -> Packet | None:
        """A datagram of this session with a valid tag (when keyed); None (counted) otherwise."""
        try:
            p = parse(data, self.skey)
        except RigError:
            self.invalid += 1
            return None
        if (self.skey is not None and not p.tag_ok) or (self.ver >= 3 and p.session != self.session):
            self.invalid += 1
            return None
        return p

    def _check_round_trip(self, seq: int, p: Packet, first_ns: int, retransmits: int) -> None:
        """The command's round trip (first send to its STATE): a loss when it is above
        ``reply_timeout_s`` (whichever copy was answered), excessive above ``max_rtt_s``; answered
        only after a retransmission within the timeout, it is ``late``."""
        lp = self.lp
        rtt = _now_ns() - first_ns
        self.rtt.append(rtt)
        if rtt > lp.reply_timeout_s * 1e9 and p.t_echo_ns != first_ns:  # only a later copy was answered
            self.drops += 1
            if self.drops > lp.max_drops:
                self._fail(f"packet loss on the rig link: no reply to command {seq} within "
                           f"{lp.reply_timeout_s * 1e3:.0f} ms, only its retransmission was answered "
                           f"(t={seq * self.h:.2f} s; {self.drops} lost, {lp.max_drops} tolerated)")
        elif rtt > lp.max_rtt_s * 1e9:
            self._fail(f"excessive delay on the rig link: round trip {rtt / 1e6:.1f} ms > "
                       f"{lp.max_rtt_s * 1e3:.0f} ms at command {seq} (t={seq * self.h:.2f} s)")
        elif retransmits:
            self.late += 1

    def close(self, completed: bool = True) -> dict | None:
        """Send STOP (pedals released; best effort) and return the link statistics."""
        if self.sock is None:
            return None
        stats = round_trip_stats(self.rtt, self.drops, self.reordered, self.duplicates, self.late)
        stats.update({"host": self.host, "port": self.port, "lock_step": not self.lp.realtime,
                      "step_hz": 1.0 / self.h, "fault": self.fault, "protocol_version": self.ver,
                      "session": self.session if self.ver >= 3 else None, "authenticated": self.skey is not None})
        stats["stop_acknowledged"] = self.started and self._stop()
        stats["invalid"] = self.invalid
        stats["rig_invalid"] = self.rig_invalid  # invalid packets the rig dropped in this session (version 3)
        self.sock.close()
        self.sock = None
        return stats

    def _stop(self) -> bool:
        try:
            self.sock.settimeout(self.lp.reply_timeout_s)  # type: ignore[union-attr]
            for _ in range(3):
                self._send(STOP, self.seq + 1, b"")
                try:
                    while True:
                        p = self._accept(self.sock.recv(2048))  # type: ignore[union-attr]
                        if p is not None and p.type == STOPPED:
                            if self.ver >= 3 and len(p.payload) == STATE_PAYLOAD.size + STOPPED_TAIL.size:
                                self.rig_invalid = STOPPED_TAIL.unpack(p.payload[-STOPPED_TAIL.size:])[0]
                            return True
                except (TimeoutError, OSError, RigError):
                    pass
        except (OSError, RigError):
            pass
        return False

    # -- helpers ------------------------------------------------------------------------
    def _send(self, mtype: int, seq: int, payload: bytes, flags: int = 0) -> int:
        """Send one message; its send time [ns] (the rig echoes it)."""
        key = self.skey if self.skey is not None else self.key
        data = pack(mtype, seq, self.peer_seq, 0, payload, flags, self.ver, self.session, key)
        try:
            self.sock.send(data)  # type: ignore[union-attr]
        except OSError as exc:
            self._fail(f"rig {self.name}: cannot send ({exc})")
        return (HEADER if self.ver >= 3 else HEADER_V1).unpack_from(data)[6]

    def _recv_raw(self) -> bytes:
        try:
            return self.sock.recv(MAX_DATAGRAM)  # type: ignore[union-attr]
        except TimeoutError:
            raise
        except OSError as exc:
            self._fail(f"rig {self.name} is unreachable: {exc}")
        raise AssertionError("unreachable")  # pragma: no cover

    def _fail(self, reason: str) -> None:
        self.fault = reason
        raise RigError(reason, rig=self.name)


# the server and the names tests and tools import from here
from tasks.rig.server import Faults, RigServer, free_udp_port  # noqa: E402

__all__ = ["BUSY", "COMMAND", "COMMAND_PAYLOAD", "ERROR", "FLAG_FRAGMENT", "FRAGMENT", "Faults", "HEADER",
           "HELLO", "HELLO_ACK", "HELLO_FRAGMENT_BYTES", "MAGIC", "READY", "RigServer", "RigTarget", "STATE",
           "STATE_PAYLOAD", "STATE_PAYLOAD_V1", "STOP", "STOPPED", "UdpRig", "VERSION", "VERSIONS",
           "check_rig_target", "free_udp_port", "pack", "pack_state", "parse", "parse_rig_target", "parse_rig_url",
           "round_trip_stats", "unpack", "unpack_state"]
