"""The rig protocol's wire format: header, payloads, fragments, authentication, rig addresses.

Shared by the client (:mod:`tasks.rig.udp`) and the server (:mod:`tasks.rig.server`); the
protocol is documented in ``docs/rig_protocol.md``. Little-endian, ``struct`` notation:

* header, versions 1 and 2 (32 bytes, ``<4sBBHIIqq``): magic ``EQRG``, version, message type,
  flags, sequence number, acknowledged peer sequence number, send time and echo of the peer's
  send time (ns of the sender's monotonic clock);
* header, version 3 (36 bytes, ``<4sBBHIIqqI``): the same and the **session id** (0 in a HELLO
  and in a refusal; the id the rig gave in READY in every later packet of the session);
* flag ``AUTH`` (version 3): a 32-byte HMAC-SHA256 tag follows the payload. It covers every byte
  before it (header and payload). HELLO, HELLO_ACK and refusals of an authenticated HELLO are
  tagged with the pre-shared key (a reply to a request without a valid tag is never tagged); READY
  and every later packet with the session key
  ``HMAC-SHA256(key, "EQRG3 session" | client nonce | rig nonce | session id)`` (:func:`session_key`),
  so a packet of one session is worthless in another;
* version 3: every HELLO payload starts with the client's 16-byte nonce, and so does every
  answer to it (HELLO_ACK, ERROR, BUSY): a reply is bound to the request it answers. After the
  whole document the rig answers a **challenge** (HELLO_ACK, flag ``CHALLENGE``: client nonce |
  rig nonce), which the client echoes (HELLO, flag ``CHALLENGE``, the same 32 bytes) before READY:
  a recorded HELLO cannot open a session, not even after the rig restarts.
"""

from __future__ import annotations

import hashlib
import hmac
import os
import socket
import stat
import struct
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import parse_qs

import numpy as np

from equicycle.errors import InputError, RigError

MAGIC = b"EQRG"
#: the protocol version the client writes by default; the server reads and serves every one of VERSIONS
VERSION = 3
VERSIONS = (1, 2, 3)
HEADER_V1 = struct.Struct("<4sBBHIIqq")  # magic, version, type, flags, seq, ack, t_send_ns, t_echo_ns
HEADER_V3 = struct.Struct("<4sBBHIIqqI")  # ... and the session id
HEADERS = {1: HEADER_V1, 2: HEADER_V1, 3: HEADER_V3}
#: the current header (version 3)
HEADER = HEADER_V3
HELLO, READY, COMMAND, STATE, STOP, STOPPED, ERROR, HELLO_ACK, BUSY = 1, 2, 3, 4, 5, 6, 7, 8, 9
TYPE_NAMES = {HELLO: "HELLO", READY: "READY", COMMAND: "COMMAND", STATE: "STATE", STOP: "STOP",
              STOPPED: "STOPPED", ERROR: "ERROR", HELLO_ACK: "HELLO_ACK", BUSY: "BUSY"}
COMMAND_PAYLOAD = struct.Struct("<ddb7x")  # accelerator 0..1, brake 0..1, gear request (-1 = automatic)
#: versions 2, 3: t_s, speed, wheel torque, engine rpm, engine Nm, fuel g/s, fuel g, distance m, gear, grade applied
STATE_PAYLOAD = struct.Struct("<8db7xd")
STATE_PAYLOAD_V1 = struct.Struct("<8db7x")  # version 1: the same without the grade
STATE_PAYLOADS = {1: STATE_PAYLOAD_V1, 2: STATE_PAYLOAD, 3: STATE_PAYLOAD}
#: version 3: READY carries the rig's session nonce after the state
NONCE_BYTES = 16
#: version 3: STOPPED carries, after the state, the session's invalid packets dropped by the rig
STOPPED_TAIL = struct.Struct("<I")
#: header flag of a HELLO fragment (versions 2, 3): the payload is FRAGMENT then a piece of the JSON document
FLAG_FRAGMENT = 0x0001
#: header flag (version 3): a 32-byte HMAC-SHA256 tag follows the payload
FLAG_AUTH = 0x0002
#: header flag (version 3) of HELLO_ACK (the rig's challenge) and of HELLO (the client's echo):
#: the payload is client nonce | rig nonce
FLAG_CHALLENGE = 0x0004
TAG_BYTES = 32
FRAGMENT = struct.Struct("<HH")  # fragment index (0-based), fragment count
#: the JSON document's bytes per HELLO fragment
HELLO_FRAGMENT_BYTES = 32000
GEAR_AUTO = -1
MAX_DATAGRAM = 65507
#: a key file must hold at least this many bytes (after stripping white space)
MIN_KEY_BYTES = 16
#: ... and at most this many (a key file is a small regular file; /dev/urandom is not one)
MAX_KEY_FILE_BYTES = 4096
#: the message types a version-3 datagram may carry
_TYPES = frozenset(TYPE_NAMES)

_now_ns = time.perf_counter_ns


@dataclass(frozen=True)
class Packet:
    """One parsed datagram. ``tag_ok``: None when it carries no tag, else whether the tag is valid."""

    version: int
    type: int
    flags: int
    seq: int
    ack: int
    t_send_ns: int
    t_echo_ns: int
    session: int
    payload: bytes
    tag_ok: bool | None = None

    @property
    def fragment(self) -> bool:
        return bool(self.flags & FLAG_FRAGMENT)


def pack(msg_type: int, seq: int, ack: int, t_echo_ns: int, payload: bytes = b"", flags: int = 0,
         version: int = VERSION, session: int = 0, key: bytes | None = None) -> bytes:
    """One datagram: header + payload (+ the HMAC-SHA256 tag with ``key``, version 3 only)."""
    t = _now_ns()
    if version >= 3:
        flags = flags | FLAG_AUTH if key is not None else flags & ~FLAG_AUTH
        head = HEADER_V3.pack(MAGIC, version, msg_type, flags, seq & 0xFFFFFFFF, ack & 0xFFFFFFFF, t, t_echo_ns,
                              session & 0xFFFFFFFF)
    else:
        head = HEADER_V1.pack(MAGIC, version, msg_type, flags, seq & 0xFFFFFFFF, ack & 0xFFFFFFFF, t, t_echo_ns)
    data = head + payload
    return data + tag(key, data) if key is not None and version >= 3 else data


def tag(key: bytes, data: bytes) -> bytes:
    """The HMAC-SHA256 tag of ``data`` (header and payload) under ``key``."""
    return hmac.digest(key, data, "sha256")  # the one-shot C path: a few µs


def parse(data: bytes, key: bytes | None = None) -> Packet:
    """The :class:`Packet` of a datagram (its tag checked against ``key`` when both are there);
    RigError on a malformed one."""
    if len(data) < HEADER_V1.size:
        raise RigError(f"rig link: datagram of {len(data)} bytes is shorter than the {HEADER_V1.size}-byte header")
    if data[:4] != MAGIC:
        raise RigError(f"rig link: bad magic {data[:4]!r} (expected {MAGIC!r}); is the peer an equicycle rig?")
    ver = data[4]
    if ver not in VERSIONS:
        raise RigError(f"rig link: protocol version {ver}, this side speaks versions "
                       f"{', '.join(map(str, VERSIONS))}")
    head = HEADERS[ver]
    if len(data) < head.size:
        raise RigError(f"rig link: datagram of {len(data)} bytes is shorter than the {head.size}-byte header "
                       f"of protocol version {ver}")
    fields = head.unpack_from(data)
    _m, _v, mtype, flags, seq, ack, t_send, t_echo = fields[:8]
    session = fields[8] if ver >= 3 else 0
    end, tag_ok = len(data), None
    if ver >= 3 and flags & FLAG_AUTH:
        if len(data) < head.size + TAG_BYTES:
            raise RigError("rig link: an authenticated datagram too short for its tag")
        end -= TAG_BYTES
        tag_ok = key is not None and hmac.compare_digest(tag(key, data[:end]), data[end:])
    return Packet(ver, mtype, flags, seq, ack, t_send, t_echo, session, data[head.size:end], tag_ok)


def unpack(data: bytes) -> tuple[int, int, int, int, int, bytes]:
    """(type, seq, ack, t_send_ns, t_echo_ns, payload) of a datagram, any version (a tag is cut
    off, not checked); RigError on a malformed datagram."""
    p = parse(data)
    return p.type, p.seq, p.ack, p.t_send_ns, p.t_echo_ns, p.payload


def session_key(key: bytes, client_nonce: bytes, rig_nonce: bytes, session: int) -> bytes:
    """The key that tags READY and every later packet of one session."""
    return hmac.new(key, b"EQRG3 session" + client_nonce + rig_nonce + struct.pack("<I", session),
                    hashlib.sha256).digest()


def new_nonce() -> bytes:
    return os.urandom(NONCE_BYTES)


def read_key_file(path: str | Path, where: str = "rig key") -> bytes:
    """The pre-shared key in a file (its bytes, surrounding white space stripped; ≥ 16 bytes).

    Only a regular file of at most :data:`MAX_KEY_FILE_BYTES` is read: a FIFO, a device
    (``/dev/urandom``) or a huge file is refused before a byte is read, and the open does not
    block (``O_NONBLOCK``)."""
    p = Path(path)
    try:
        fd = os.open(p, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except FileNotFoundError:
        raise InputError(f"{where}: the key file {p} does not exist; create one, e.g. "
                         f"`head -c 32 /dev/urandom | base64 > {p}`", where=str(p)) from None
    except IsADirectoryError:
        raise InputError(f"{where}: the key file {p} is a folder; give the file that holds the key",
                         where=str(p)) from None
    except OSError as exc:
        raise InputError(f"{where}: cannot read the key file {p}: {exc.strerror or exc}", where=str(p)) from None
    try:
        st = os.fstat(fd)
        if stat.S_ISDIR(st.st_mode):
            raise InputError(f"{where}: the key file {p} is a folder; give the file that holds the key", where=str(p))
        if not stat.S_ISREG(st.st_mode):
            raise InputError(f"{where}: the key file {p} is not a regular file (a FIFO, socket or device); "
                             f"give a file of at most {MAX_KEY_FILE_BYTES} bytes that holds the key", where=str(p))
        if st.st_size > MAX_KEY_FILE_BYTES:
            raise InputError(f"{where}: the key file {p} holds {st.st_size} bytes, more than a key file's "
                             f"{MAX_KEY_FILE_BYTES}; give the file that holds the key", where=str(p))
        key = os.read(fd, MAX_KEY_FILE_BYTES + 1).strip()
    except OSError as exc:
        raise InputError(f"{where}: cannot read the key file {p}: {exc.strerror or exc}", where=str(p)) from None
    finally:
        os.close(fd)
    if len(key) < MIN_KEY_BYTES:
        raise InputError(f"{where}: the key file {p} holds {len(key)} bytes; a key needs at least {MIN_KEY_BYTES} "
                         f"(e.g. `head -c 32 /dev/urandom | base64 > {p}`)", where=str(p))
    return key


def keyed_header_ok(data: bytes) -> bool:
    """The cheap check a rig with a key makes before any HMAC: long enough for a version-3 header
    and a tag, magic, version 3, flag AUTH, a known message type. No allocation, no hashing."""
    return (len(data) >= HEADER_V3.size + TAG_BYTES and data[:4] == MAGIC and data[4] == 3 and data[5] in _TYPES
            and bool(data[6] & FLAG_AUTH))


def pack_state(state: tuple, grade: float = 0.0, version: int = VERSION) -> bytes:
    """A STATE payload of a rig state tuple and the grade applied (version 1 has no grade)."""
    return STATE_PAYLOAD.pack(*state, grade) if version >= 2 else STATE_PAYLOAD_V1.pack(*state)


def unpack_state(body: bytes, version: int = VERSION) -> tuple[tuple, float]:
    """(rig state tuple, grade applied) of a STATE payload (version 1: no grade, flat, 0.0);
    RigError on a wrong size."""
    st = STATE_PAYLOADS.get(version, STATE_PAYLOAD)
    if len(body) != st.size:
        raise RigError(f"rig link: a state of {len(body)} bytes, protocol version {version} has {st.size}")
    vals = st.unpack(body)
    return (vals[:9], vals[9]) if version >= 2 else (vals, 0.0)


def hello_datagrams(document: bytes, version: int = VERSION, nonce: bytes = b"") -> list[tuple[bytes, int]]:
    """The HELLO payloads (and header flags) of a JSON document: one datagram if it fits, else
    fragments of :data:`HELLO_FRAGMENT_BYTES` (version 2 and later). Version 3: each payload
    starts with the client's ``nonce``."""
    prefix = nonce if version >= 3 else b""
    if len(prefix) + len(document) + HEADER.size + TAG_BYTES <= MAX_DATAGRAM:
        return [(prefix + document, 0)]
    if version < 2:
        raise InputError("rig link: the HELLO does not fit one datagram, and protocol version 1 has no fragments")
    pieces = [document[i:i + HELLO_FRAGMENT_BYTES] for i in range(0, len(document), HELLO_FRAGMENT_BYTES)]
    if len(pieces) > 0xFFFF:
        raise InputError(f"rig link: the HELLO ({len(document)} bytes) needs more than 65535 fragments")
    return [(prefix + FRAGMENT.pack(i, len(pieces)) + p, FLAG_FRAGMENT) for i, p in enumerate(pieces)]


def round_trip_stats(rtt_ns: Any, drops: int = 0, reordered: int = 0, duplicates: int = 0,
                     late: int = 0) -> dict[str, Any]:
    """Paper B's link statistics: RTT min, median, max, 99.9 % [ms] and fault counts."""
    a = np.asarray(rtt_ns, dtype=float) / 1e6
    base = {"packets": int(a.size), "drops": int(drops), "reordered": int(reordered), "duplicates": int(duplicates),
            "late": int(late)}
    if a.size == 0:
        return {**base, "rtt_min_ms": None, "rtt_median_ms": None, "rtt_max_ms": None, "rtt_p999_ms": None,
                "rtt_mean_ms": None}
    return {**base, "rtt_min_ms": float(a.min()), "rtt_median_ms": float(np.median(a)), "rtt_max_ms": float(a.max()),
            "rtt_p999_ms": float(np.percentile(a, 99.9)), "rtt_mean_ms": float(a.mean())}


# ---------------------------------------------------------------------------------------
# rig addresses
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RigTarget:
    """A parsed ``udp://HOST:PORT[?key-file=F]``."""

    host: str
    port: int
    key_file: str | None = None

    @property
    def url(self) -> str:
        """The address without its options (what runs and logs name)."""
        return f"udp://{self.host}:{self.port}"


_URL_HELP = "expected 'simulated' or 'udp://HOST:PORT' with a port 1…65535 (e.g. udp://127.0.0.1:47000)"


def parse_rig_target(url: str, where: str = "rig") -> RigTarget:
    """``udp://HOST:PORT[?key-file=F]`` → :class:`RigTarget`; InputError naming the problem."""
    if not isinstance(url, str) or not url.startswith("udp://"):
        scheme = url.split("://", 1)[0] + "://" if isinstance(url, str) and "://" in url else None
        what = f"the scheme {scheme} is not supported" if scheme else "not a rig address"
        raise InputError(f"{where} {url!r}: {what}; {_URL_HELP}", where=where)
    rest, _, query = url[len("udp://"):].partition("?")
    host, sep, port = rest.rpartition(":")
    host = host.strip("[]")
    if not sep or not host or "/" in rest:
        raise InputError(f"{where} {url!r}: no HOST:PORT; {_URL_HELP}", where=where)
    if not port.isdigit() or not 0 < int(port) < 65536:
        raise InputError(f"{where} {url!r}: port {port!r} is not a UDP port 1…65535; {_URL_HELP}", where=where)
    key_file = None
    if query:
        opts = parse_qs(query, keep_blank_values=True)
        unknown = sorted(set(opts) - {"key-file"})
        if unknown or len(opts.get("key-file", [])) > 1 or not (opts.get("key-file") or ["x"])[0]:
            raise InputError(f"{where} {url!r}: the only option is ?key-file=FILE (got {query!r})", where=where)
        key_file = opts["key-file"][0]
    return RigTarget(host, int(port), key_file)


def parse_rig_url(url: str) -> tuple[str, int]:
    """``udp://HOST:PORT`` → (host, port)."""
    t = parse_rig_target(url)
    return t.host, t.port


def resolve_host(host: str, port: int, where: str = "rig") -> str:
    """The IPv4 address of ``host``; InputError when the name does not resolve."""
    try:
        infos = socket.getaddrinfo(host, port, socket.AF_INET, socket.SOCK_DGRAM)
    except socket.gaierror as exc:
        raise InputError(f"{where} udp://{host}:{port}: the host name {host!r} does not resolve ({exc.strerror}); "
                         f"check the name, or give the rig's IP address", where=where) from None
    return str(infos[0][4][0])


def check_rig_target(url: str, where: str = "rig", resolve: bool = True) -> RigTarget:
    """A rig address checked before any work: scheme, port, key file readable, host resolvable."""
    t = parse_rig_target(url, where)
    if t.key_file is not None:
        read_key_file(t.key_file, where=f"{where} {t.url}")
    if resolve:
        resolve_host(t.host, t.port, where)
    return t


def verify(data: bytes, key: bytes) -> bool:
    """Whether the datagram ends with a valid tag under ``key`` (its AUTH flag is the caller's check)."""
    return len(data) > TAG_BYTES and hmac.compare_digest(tag(key, data[:-TAG_BYTES]), data[-TAG_BYTES:])


def rig_lane(rig: str) -> str | None:
    """The runs that must go one after another share a lane: one per UDP rig address
    (``udp://HOST:PORT``, its options aside); the simulated rig has none (its runs are independent)."""
    if not isinstance(rig, str) or not rig.startswith("udp://"):
        return None
    t = parse_rig_target(rig)
    try:
        return f"udp://{resolve_host(t.host, t.port)}:{t.port}"  # localhost and 127.0.0.1 are one rig
    except InputError:
        return t.url
