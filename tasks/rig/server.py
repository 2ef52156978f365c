"""The UDP rig server, :class:`RigServer` (``equicycle rig serve``): the simulated rig behind the
rig protocol (``docs/rig_protocol.md``; wire format :mod:`tasks.rig.wire`).

**One test at a time.** Each HELLO opens a :class:`Session` of its own, with an id carried in
every later packet. While a session is open, a HELLO from anyone else gets BUSY, "rig busy:
session N from HOST since T": a running test is never taken over. A session accepts commands only
from its own address with its own id (and, with a key, only with a valid tag under its session
key). It ends on STOP, or after ``session_timeout_s`` without a valid packet from its client (the
rig then releases the pedals: a safe stop); the log says which.

**Authentication** (optional, protocol version 3): with a pre-shared key, a packet without a
valid HMAC-SHA256 tag is dropped and counted, per session (:attr:`Session.invalid`, reported in
the log and in STOPPED) and in all (:attr:`RigServer.invalid`). A HELLO without a valid tag gets
an untagged ERROR saying the rig needs a key (the key signs nothing an unauthenticated request
asked for). Version 3: a whole HELLO is answered by a challenge (the rig's fresh nonce), and only
the client's echo of it opens the session, so a recorded HELLO opens nothing, even after a
restart; every answer to a HELLO starts with its client nonce. Commands of a session are
numbered: an old number with a valid tag is a replay (dropped, counted), the last number is a
retransmission (the same state again, no second step).

**Under a flood** (:meth:`RigServer.handle`): a source other than the session's client that
sent too many packets failing a check is dropped unread (:class:`FailLimiter`); a keyed rig
checks the fixed-size header before any HMAC; datagrams are read in batches and the session's
own are handled first.

:class:`Faults` injects drops, delays, reordering and death for tests.
"""

from __future__ import annotations

import collections
import datetime as _dt
import hmac
import json
import select
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from equicycle.errors import InputError, RigError
from tasks.rig.params import load_rig_params
from tasks.rig.simulated import SimulatedRig
from tasks.rig.wire import (
    BUSY,
    COMMAND,
    COMMAND_PAYLOAD,
    ERROR,
    FLAG_AUTH,
    FLAG_CHALLENGE,
    FRAGMENT,
    HEADER_V3,
    HEADERS,
    HELLO,
    HELLO_ACK,
    MAGIC,
    MAX_DATAGRAM,
    NONCE_BYTES,
    READY,
    STATE,
    STOP,
    STOPPED,
    STOPPED_TAIL,
    VERSIONS,
    Packet,
    keyed_header_ok,
    new_nonce,
    pack,
    pack_state,
    parse,
    session_key,
    verify,
)
from tasks.vehicle import Vehicle, vehicle_from_dict

#: a HELLO may come in at most this many fragments (64 MB of JSON)
MAX_FRAGMENTS = 2048
#: HELLOs being reassembled at once (one per client address; the oldest is dropped)
MAX_ASSEMBLIES = 8
#: client nonces remembered against replayed HELLOs
NONCE_MEMORY = 4096
#: refusals (ERROR / BUSY) sent to one address at most this often [s]
REFUSAL_INTERVAL_S = 0.05
#: a source (other than the session's client) may send this many packets that fail the header
#: check or the HMAC in a burst, then FAIL_RATE_HZ; beyond that its packets are dropped unread
FAIL_BURST = 32
FAIL_RATE_HZ = 20.0
#: sources tracked by the rate limit (the least recently failing is forgotten first)
FAIL_SOURCES = 4096
#: datagrams read from the socket at once; the session's own are handled first
BATCH = 256
#: the receive buffer asked of the kernel (capped by net.core.rmem_max) [bytes]
RCVBUF_BYTES = 4 * 1024 * 1024


class FailLimiter:
    """A token bucket per source address of the packets that failed a check: ``FAIL_BURST`` at
    once, then ``FAIL_RATE_HZ``. :meth:`blocked` costs one dict look-up (no hashing of the packet)."""

    def __init__(self, burst: int = FAIL_BURST, rate_hz: float = FAIL_RATE_HZ, sources: int = FAIL_SOURCES) -> None:
        self.burst, self.rate_hz, self.sources = float(burst), float(rate_hz), sources
        self._tokens: collections.OrderedDict[tuple, tuple[float, float]] = collections.OrderedDict()

    def _level(self, addr: tuple, now: float) -> float:
        tokens, t = self._tokens.get(addr, (self.burst, now))
        return min(self.burst, tokens + (now - t) * self.rate_hz)

    def blocked(self, addr: tuple) -> bool:
        """Whether ``addr`` has used up its failures (its packets are then dropped unread)."""
        if addr not in self._tokens:
            return False
        return self._level(addr, time.monotonic()) < 1.0

    def fail(self, addr: tuple) -> None:
        now = time.monotonic()
        self._tokens[addr] = (self._level(addr, now) - 1.0, now)
        self._tokens.move_to_end(addr)
        while len(self._tokens) > self.sources:
            self._tokens.popitem(last=False)


@dataclass(frozen=True)
class _Hello:
    """A HELLO being answered: the packet, its source, its nonce (version 3), whether its tag was valid."""

    p: Packet
    addr: tuple
    nonce: bytes
    authenticated: bool


@dataclass
class Faults:
    """Fault injection for tests: every n-th reply dropped/delayed/re-sent out of order, or death."""

    drop_every: int = 0
    delay_every: int = 0
    delay_s: float = 0.0
    reorder_every: int = 0
    die_after: int = 0  # stop answering for good after this many commands

    def any(self) -> bool:
        return bool(self.drop_every or self.delay_every or self.reorder_every or self.die_after)


class Assembly:
    """A fragmented HELLO being put together (one client address)."""

    def __init__(self, count: int, first: bytes) -> None:
        self.count, self.parts = count, [first]

    def add(self, i: int, n: int, piece: bytes) -> str:
        """``"more"``, ``"done"`` (the document is :meth:`document`) or ``"bad"`` (out of order)."""
        parts = self.parts
        if n != self.count:
            return "bad"
        if i < len(parts):  # a retransmitted fragment: answered again, not appended twice
            return ("done" if i == n - 1 else "more") if parts[i] == piece else "bad"
        if i != len(parts):
            return "bad"
        parts.append(piece)
        return "done" if len(parts) == n else "more"

    def document(self) -> bytes:
        return b"".join(self.parts)


def vehicle_of_hello(d: dict[str, Any]) -> Vehicle:
    """The vehicle of a HELLO's ``vehicle`` mapping."""
    veh = dict(d)
    veh.pop("extra", None)
    return vehicle_from_dict(veh, name=str(veh.get("name", "custom")))


def _utc(t: float) -> str:
    return _dt.datetime.fromtimestamp(t, _dt.UTC).strftime("%H:%M:%S UTC")


@dataclass
class Session:
    """One client's test on the rig, from HELLO to STOP (or silence)."""

    id: int
    addr: tuple
    version: int
    rig: SimulatedRig
    vehicle: str
    hello: bytes
    nonce: bytes = b""
    key: bytes | None = None  # the session key (with a pre-shared key)
    client: dict[str, Any] = field(default_factory=dict)
    rig_nonce: bytes = b""
    started_wall: float = field(default_factory=time.time)
    last_seen: float = field(default_factory=time.monotonic)
    applied: int = 0
    out_seq: int = 0
    invalid: int = 0
    replays: int = 0
    last_payload: bytes = b""
    last_reply: bytes = b""
    prev_reply: bytes = b""
    ended: str | None = None

    def packet(self, mtype: int, ack: int, t_echo: int, payload: bytes = b"", seq: int | None = None) -> bytes:
        """A datagram of this session (its version, id and key)."""
        return pack(mtype, self.out_seq if seq is None else seq, ack, t_echo, payload, version=self.version,
                    session=self.id, key=self.key)

    def ready(self, t_echo: int, rig_nonce: bytes) -> bytes:
        self.out_seq += 1
        payload = pack_state(self.rig.last, self.rig.last_grade, self.version)
        self.last_reply = self.packet(READY, 0, t_echo, payload + rig_nonce if self.version >= 3 else payload)
        return self.last_reply

    def describe(self) -> str:
        who = f"{self.addr[0]}:{self.addr[1]}"
        if self.client.get("host"):
            who += f" (host {self.client['host']}, pid {self.client.get('pid', '?')})"
        return f"session {self.id} from {who} since {_utc(self.started_wall)}"

    def on_command(self, p: Packet) -> tuple[bytes | None, bool]:
        """(the reply, whether the rig stepped); a replayed old command has no reply."""
        if p.seq == self.applied and self.applied > 0:  # retransmission: the same state again, no second step
            return self.packet(STATE, p.seq, p.t_send_ns, self.last_payload), False
        if p.seq < self.applied:
            self.replays += 1
            return None, False
        if p.seq != self.applied + 1:
            return self.packet(ERROR, p.seq, p.t_send_ns, f"sequence gap: command {p.seq} after {self.applied}"
                               .encode()), False
        accel, brake, _gear = COMMAND_PAYLOAD.unpack(p.payload[:COMMAND_PAYLOAD.size])
        try:
            state = self.rig.step(accel, brake)
        except InputError as exc:
            return self.packet(ERROR, p.seq, p.t_send_ns, str(exc).encode()), False
        self.applied = p.seq
        self.out_seq += 1
        self.prev_reply = self.last_reply
        self.last_payload = pack_state(state, self.rig.last_grade, self.version)
        self.last_reply = self.packet(STATE, p.seq, p.t_send_ns, self.last_payload)
        return self.last_reply, True

    def on_stop(self, p: Packet) -> bytes:
        """Pedals released, full brake; the STOPPED reply (repeated STOPs get it again)."""
        if self.ended is None:
            self.safe_stop()
            self.out_seq += 1
        payload = pack_state(self.rig.last, self.rig.last_grade, self.version)
        if self.version >= 3:
            payload += STOPPED_TAIL.pack(min(self.invalid, 0xFFFFFFFF))
        return self.packet(STOPPED, p.seq, p.t_send_ns, payload)

    def safe_stop(self) -> None:
        """Pedals released, full brake: one step (the simulated car then stands or slows down)."""
        self.rig.step(0.0, 1.0)

    def summary(self) -> str:
        inv = f"; {self.invalid} invalid packet(s) dropped" if self.invalid else ""
        rep = f"; {self.replays} replayed command(s) dropped" if self.replays else ""
        return f"{self.applied} steps{inv}{rep}"


class RigServer:
    """A UDP rig wrapping :class:`SimulatedRig`: one session (test) at a time, never taken over.

    host, port : where to listen (port 0 picks a free one); faults : fault injection (tests);
    session_timeout_s : a session whose client sent nothing valid for this long ends with a safe
    stop [s]; key : the pre-shared key (bytes; None: no authentication); log : a callable of one
    line.
    """

    def __init__(self, host: str = "127.0.0.1", port: int = 0, faults: Faults | None = None,
                 client_timeout_s: float = 2.0, log: Callable[[str], Any] | None = None,
                 key: bytes | None = None) -> None:
        if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
            raise InputError(f"rig server: port {port!r} is not a UDP port (0 to 65535; 0 picks a free one)",
                             port=str(port))
        if not client_timeout_s > 0:
            raise InputError(f"rig server: the session timeout must be > 0 s (got {client_timeout_s!r})")
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind((host, port))
        except (OSError, OverflowError) as exc:
            self.sock.close()
            raise RigError(f"rig server: cannot listen on udp://{host}:{port}: {exc}") from None
        self.host, self.port = self.sock.getsockname()[:2]
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF_BYTES)  # a flood queues, not drops
        except OSError:
            pass
        self.faults = faults or Faults()
        self.client_timeout_s = float(client_timeout_s)
        self.key = key
        self.log = log if log is not None else (lambda msg: None)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.session: Session | None = None
        self._ended: Session | None = None  # the last session, for its repeated STOPs
        self._assemblies: collections.OrderedDict[tuple, Assembly] = collections.OrderedDict()
        #: version 3: challenges sent, (address, client nonce) → (rig nonce, document, when)
        self._pending: collections.OrderedDict[tuple, tuple[bytes, bytes, float]] = collections.OrderedDict()
        self._limiter = FailLimiter()
        #: packets dropped unread because their source was over its rate of failed packets
        self.rate_limited = 0
        self._nonces: collections.OrderedDict[bytes, None] = collections.OrderedDict()
        self._refused_at: dict[tuple, float] = {}
        self.sessions = self.commands = self.replies = 0
        self.refused_busy = 0
        #: packets dropped for a missing or invalid tag, a foreign session id or a replayed HELLO (all sessions)
        self.invalid = 0
        self.dead = False
        self.safe_stops = 0
        #: how each session ended: (session id, "stop" | "silence" | "shutdown")
        self.ended: list[tuple[int, str]] = []

    @property
    def url(self) -> str:
        return f"udp://{self.host}:{self.port}"

    @property
    def session_active(self) -> bool:
        """A client session is open (HELLO seen, no STOP / silence since)."""
        return self.session is not None

    def start(self) -> RigServer:
        """Serve in a background thread (tests); :meth:`shutdown` ends it."""
        self._thread = threading.Thread(target=self.serve_forever, name=f"rig-server-{self.port}", daemon=True)
        self._thread.start()
        return self

    def shutdown(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self.sock.close()

    def __enter__(self) -> RigServer:
        return self.start()

    def __exit__(self, *exc: Any) -> None:
        self.shutdown()

    # -- the loop ---------------------------------------------------------------------
    def serve_forever(self) -> None:
        self.sock.setblocking(False)
        while not self._stop.is_set():
            if not self.serve_once():
                break
        if self.session is not None:
            self._end("shutdown", "the server stopped")
        self.log("rig server stopped")

    def serve_once(self) -> bool:
        """Handle the datagrams waiting (up to BATCH, the session's own first), or make a silence
        check after 0.1 s without one; False once the socket is closed."""
        if self.sock.gettimeout() != 0.0:
            self.sock.setblocking(False)
        try:
            ready = select.select([self.sock], [], [], 0.1)[0]
        except (OSError, ValueError):
            return False
        if not ready:
            self.check_silence()
            return True
        batch: list[tuple[bytes, tuple]] = []
        for _ in range(BATCH):
            try:
                batch.append(self.sock.recvfrom(MAX_DATAGRAM))
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                if not batch:
                    return False
                break
        if len(batch) > 1 and self.session is not None:
            mine = self.session.addr
            batch.sort(key=lambda d: d[1] != mine)  # stable: the session's own first, each in arrival order
        for data, addr in batch:
            if not self.dead:
                self.handle(data, addr)
        self.check_silence()
        return True

    def check_silence(self, now: float | None = None) -> None:
        s = self.session
        now = time.monotonic() if now is None else now
        if s is not None and now - s.last_seen > self.client_timeout_s:
            self._end("silence", f"silent for {self.client_timeout_s:g} s: safe stop (pedals released)")

    def handle(self, data: bytes, addr: tuple) -> None:
        """One datagram from ``addr``. Cheap checks first: a source over its rate of failed packets
        is dropped unread; a keyed rig drops (unanswered) what fails the fixed-size header check;
        only then the HMAC. A HELLO opens a session (or is refused), anything else goes to its session."""
        own = self._own(addr)
        if not own and self._limiter.blocked(addr):
            self._count_invalid()
            self.rate_limited += 1
            return
        if self.key is not None and not keyed_header_ok(data):
            self._failed(addr, own)
            if data[:4] == MAGIC and len(data) >= HEADER_V3.size and data[5] == HELLO and data[4] in VERSIONS:
                self._refuse_unauthenticated(data, addr)
            return
        try:
            p = parse(data)
        except RigError as exc:
            self._failed(addr, own)
            self._refuse(addr, ERROR, str(exc), min(VERSIONS))
            return
        if p.type == HELLO:
            self.on_hello(p, data, addr)
            return
        s = self._session_of(p, data, addr)
        if s is None:
            return
        s.last_seen = time.monotonic()
        if p.type == STOP:
            self.on_stop(s, p)
        elif p.type == COMMAND and s.ended is None:
            self.on_command(s, p)

    def _own(self, addr: tuple) -> bool:
        """``addr`` is the running (or last) session's client: never rate-limited, served first."""
        return any(s is not None and s.addr == addr for s in (self.session, self._ended))

    def _failed(self, addr: tuple, own: bool) -> None:
        self._count_invalid()
        if not own:
            self._limiter.fail(addr)

    def _session_of(self, p: Packet, data: bytes, addr: tuple) -> Session | None:
        """The session a non-HELLO packet belongs to, authenticated; None (dropped and counted, or refused)."""
        for s in (self.session, self._ended):
            if s is None or s.addr != addr or (s.version >= 3 and p.session != s.id):
                continue
            if s.key is not None and not (p.flags & FLAG_AUTH and verify(data, s.key)):
                break  # a forgery, or a replay from another session: dropped, counted
            if s.ended is not None and p.type != STOP:
                return None
            return s
        else:
            if self.key is None and (self.session is None or self.session.addr != addr):
                # no key: a plain refusal, which names nothing an injection could use
                text = "rig busy" if self.session is not None else "no session: send HELLO first"
                self._refuse(addr, ERROR, text, p.version, ack=p.seq, t_echo=p.t_send_ns)
                return None
        self._failed(addr, self._own(addr))
        return None

    def _count_invalid(self) -> None:
        self.invalid += 1
        if self.session is not None:
            self.session.invalid += 1

    # -- HELLO ------------------------------------------------------------------------
    def on_hello(self, p: Packet, data: bytes, addr: tuple) -> None:
        """A HELLO (a fragment, or the echo of a challenge): authenticated, refused while busy,
        reassembled, challenged (version 3), then a new session."""
        if self.key is not None and not self._hello_authentic(p, data, addr):
            return
        nonce, payload = (p.payload[:NONCE_BYTES], p.payload[NONCE_BYTES:]) if p.version >= 3 else (b"", p.payload)
        if p.version >= 3 and len(nonce) < NONCE_BYTES:
            self._refuse(addr, ERROR, "bad HELLO: version 3 starts the payload with the client's 16-byte nonce",
                         p.version, ack=p.seq, t_echo=p.t_send_ns)
            return
        hello = _Hello(p, addr, nonce, self.key is not None)
        if p.version >= 3 and p.flags & FLAG_CHALLENGE:
            self._on_echo(hello, payload)
            return
        s = self.session
        if s is not None and (s.addr != addr or (p.version >= 3 and nonce != s.nonce)):
            self.refused_busy += 1
            self._refuse_busy(hello, s)
            return
        body = self._reassemble(hello, payload)
        if body is None:
            return
        if s is not None:  # the session's own client
            if s.applied == 0 and body == s.hello and p.version < 3:  # a retransmitted HELLO: the same READY
                self.sock.sendto(s.last_reply, addr)
            elif body != s.hello:  # another document from the session's own address: no takeover either
                self.refused_busy += 1
                self._refuse_busy(hello, s)
            return
        if p.version < 3:
            self._open(hello, body)
        elif nonce in self._nonces:  # a replayed HELLO (its nonce opened a session before): no work, no answer
            self._count_invalid()
        else:
            self._challenge(hello, body)

    def _hello_authentic(self, p: Packet, data: bytes, addr: tuple) -> bool:
        if p.version < 3 or not p.flags & FLAG_AUTH:
            self._failed(addr, self._own(addr))
            self._refuse_unauthenticated(data, addr)
            return False
        if not verify(data, self.key):  # type: ignore[arg-type]
            self._failed(addr, self._own(addr))
            self._refuse_unauthenticated(data, addr, "the HELLO's tag is not valid for this rig's key: is the "
                                         "client's key file the rig's?")
            return False
        return True

    def _refuse_unauthenticated(self, data: bytes, addr: tuple, text: str | None = None) -> None:
        """The refusal of a HELLO without a valid tag: never tagged (the key signs nothing an
        unauthenticated request asked for), bound to the nonce the HELLO claims (version 3)."""
        version = data[4] if data[4] in VERSIONS else min(VERSIONS)
        head = HEADERS[version]
        if len(data) < head.size:
            return
        nonce = data[head.size:head.size + NONCE_BYTES] if version >= 3 else b""
        t_send = head.unpack_from(data)[6]
        text = text or ("this rig needs a key: start the client with the rig's key file "
                        "(--rig 'udp://HOST:PORT?key-file=F', protocol version 3)")
        self._refuse(addr, ERROR, text, version, t_echo=t_send, nonce=nonce.ljust(NONCE_BYTES, b"\0"), signed=False)

    def _refuse_busy(self, h: _Hello, s: Session) -> None:
        # a keyed rig tells a client holding the key who has it; an unkeyed one says "busy" and nothing else
        text = self._busy_text(s) if h.authenticated else "rig busy: another test is running on this rig"
        self._refuse(h.addr, BUSY, text, h.p.version, ack=h.p.seq, t_echo=h.p.t_send_ns, nonce=h.nonce,
                     signed=h.authenticated)

    def _reassemble(self, h: _Hello, payload: bytes) -> bytes | None:
        """The whole HELLO document, or None (a fragment acknowledged, or refused)."""
        p, addr = h.p, h.addr
        if not p.fragment:
            return payload
        if p.version < 2 or len(payload) < FRAGMENT.size:
            self._refuse_hello(h, "bad HELLO: a fragment needs protocol version 2 and its fragment header")
            return None
        i, n = FRAGMENT.unpack_from(payload)
        piece = payload[FRAGMENT.size:]
        if n > MAX_FRAGMENTS:
            self._refuse_hello(h, f"bad HELLO: {n} fragments, at most {MAX_FRAGMENTS}")
            return None
        key = (addr, h.nonce)
        asm = self._assemblies.get(key)
        status = asm.add(i, n, piece) if asm is not None else "bad"
        if i == 0 and not (status in ("more", "done") and asm is not None and len(asm.parts) < n):
            asm = self._assemblies[key] = Assembly(n, piece)  # a new document
            self._assemblies.move_to_end(key)
            while len(self._assemblies) > MAX_ASSEMBLIES:
                self._assemblies.popitem(last=False)
            status = "done" if n == 1 else "more"
        if status == "bad":
            self._refuse_hello(h, f"bad HELLO: fragment {i + 1} of {n} out of order")
            return None
        if status == "more":  # more to come (or a retransmitted fragment): acknowledge it
            self.sock.sendto(pack(HELLO_ACK, 0, p.seq, p.t_send_ns, h.nonce + FRAGMENT.pack(i, n), version=p.version,
                                  key=self.key), addr)
            return None
        return asm.document()  # type: ignore[union-attr]

    def _challenge(self, h: _Hello, body: bytes) -> None:
        """Version 3: the whole document is here; answer the rig's fresh nonce, which the client
        must echo before anything opens (the same challenge again to a repeated HELLO)."""
        key = (h.addr, h.nonce)
        pend = self._pending.get(key)
        if pend is None or pend[1] != body:
            pend = self._pending[key] = (new_nonce(), body, time.monotonic())
            while len(self._pending) > MAX_ASSEMBLIES:
                self._pending.popitem(last=False)
        self.sock.sendto(pack(HELLO_ACK, 0, h.p.seq, h.p.t_send_ns, h.nonce + pend[0], flags=FLAG_CHALLENGE,
                              version=h.p.version, key=self.key), h.addr)

    def _on_echo(self, h: _Hello, rig_nonce: bytes) -> None:
        """The client's echo of a challenge: the session opens (or its READY is sent again)."""
        s = self.session
        if s is not None and s.addr == h.addr and s.nonce == h.nonce and s.rig_nonce == rig_nonce:
            if s.applied == 0:
                self.sock.sendto(s.last_reply, h.addr)  # READY lost: the same READY again
            return
        pend = self._pending.get((h.addr, h.nonce))
        if (pend is None or len(rig_nonce) != NONCE_BYTES or not hmac.compare_digest(pend[0], rig_nonce)
                or time.monotonic() - pend[2] > max(self.client_timeout_s, 10.0)):
            self._count_invalid()  # an echo of no challenge of ours (a replay): dropped, no answer
            return
        if s is not None:
            self.refused_busy += 1
            self._refuse_busy(h, s)
            return
        del self._pending[(h.addr, h.nonce)]
        self._open(h, pend[1], rig_nonce)

    def _refuse_hello(self, h: _Hello, text: str, force: bool = False) -> None:
        self._refuse(h.addr, ERROR, text, h.p.version, ack=h.p.seq, t_echo=h.p.t_send_ns, nonce=h.nonce,
                     signed=h.authenticated, force=force)

    def _open(self, h: _Hello, body: bytes, rig_nonce: bytes = b"") -> None:
        p, addr, nonce = h.p, h.addr, h.nonce
        try:
            cfg = json.loads(body.decode())
            client = dict(cfg.get("client") or {}) if p.version >= 3 else {}
            vehicle = vehicle_of_hello(cfg["vehicle"])
            rig = SimulatedRig()
            rig.open(vehicle, load_rig_params(cfg["params"]))
        except Exception as exc:  # noqa: BLE001 - any bad HELLO is refused with the reason
            self._refuse_hello(h, f"bad HELLO: {exc}", force=True)
            return
        self.sessions += 1
        key = session_key(self.key, nonce, rig_nonce, self.sessions) if self.key is not None else None
        s = Session(self.sessions, addr, p.version, rig, vehicle.name, body, nonce, key, client, rig_nonce=rig_nonce)
        if nonce:
            self._nonces[nonce] = None
            while len(self._nonces) > NONCE_MEMORY:
                self._nonces.popitem(last=False)
        self.session, self._ended = s, None
        self.sock.sendto(s.ready(p.t_send_ns, rig_nonce), addr)
        auth = ", authenticated" if key is not None else ""
        self.log(f"{s.describe()}: opened (vehicle {vehicle.name}, protocol version {p.version}{auth})")

    def _busy_text(self, s: Session) -> str:
        return (f"rig busy: {s.describe()} ({time.time() - s.started_wall:.1f} s, {s.applied} steps so far); "
                f"a session ends on STOP or after {self.client_timeout_s:g} s of silence")

    def _refuse(self, addr: tuple, mtype: int, text: str, version: int, ack: int = 0, t_echo: int = 0,
                force: bool = False, nonce: bytes = b"", signed: bool = False) -> None:
        """An ERROR (or BUSY) to ``addr``, at most every REFUSAL_INTERVAL_S per address (a flood gets
        few). Version 3: the payload is the request's nonce (zeros when it had none) and the text;
        tagged with the key only when ``signed`` (the request was authenticated)."""
        now = time.monotonic()
        if not force and now - self._refused_at.get(addr, -1e9) < REFUSAL_INTERVAL_S:
            return
        if len(self._refused_at) > 1024:
            self._refused_at.clear()
        self._refused_at[addr] = now
        if mtype == BUSY and version < 3:
            mtype = ERROR  # versions 1 and 2 know no BUSY
        body = text.encode()
        if version >= 3:
            body = nonce.ljust(NONCE_BYTES, b"\0")[:NONCE_BYTES] + body
        key = self.key if version >= 3 and signed else None
        self.sock.sendto(pack(mtype, 0, ack, t_echo, body, version=version, key=key), addr)

    # -- a session's commands -----------------------------------------------------------
    def on_command(self, s: Session, p: Packet) -> None:
        f = self.faults
        self.commands += 1
        if f.die_after and self.commands > f.die_after:
            self.dead = True
            self.log(f"fault injection: dead after {f.die_after} commands")
            return
        reply, stepped = s.on_command(p)
        if reply is None:
            return
        self.replies += 1
        if f.drop_every and self.replies % f.drop_every == 0:
            return
        if f.delay_every and self.replies % f.delay_every == 0:
            time.sleep(f.delay_s)
        self.sock.sendto(reply, s.addr)
        if stepped and f.reorder_every and self.replies % f.reorder_every == 0 and s.prev_reply:
            self.sock.sendto(s.prev_reply, s.addr)

    def on_stop(self, s: Session, p: Packet) -> None:
        self.sock.sendto(s.on_stop(p), s.addr)
        if s.ended is None:
            self._end("stop", "STOP")

    def _end(self, how: str, why: str) -> None:
        s = self.session
        if s is None:
            return
        if how != "stop":
            s.safe_stop()
            self.safe_stops += 1
        s.ended = how
        self.ended.append((s.id, how))
        self.log(f"{s.describe()}: ended by {why} after {s.summary()}")
        self.session, self._ended = None, s


def free_udp_port(host: str = "127.0.0.1") -> int:
    """A UDP port on ``host`` that is free right now (for a loopback rig server in tests/benches)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])
