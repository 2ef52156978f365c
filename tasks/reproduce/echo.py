"""Paper B's link test: a UDP echo at 200 Hz between two processes on loopback.

The client sends a numbered, time-stamped packet of paper B's size (Table 3: two ``time_t``, two
``suseconds_t``, a ``long`` counter and ``float data[70]``, :data:`PACKET_BYTES` = 320 bytes on 64-bit
Linux; ours carries the sequence number and send time in its first 16) every 5 ms (paper B's 200 Hz loop) to an echo
server in its own process and measures each round trip with ``time.perf_counter_ns``. Every
packet is waited for (up to ``timeout_s``, 100 ms by default); one not back by then is counted a
drop (it may still arrive later: it is then also counted a reorder, as a reply with another number
than the one in flight).

The Python causes of a long tail, each switchable so a run can show what it buys:

- ``gc_off``: the cyclic garbage collector disabled during the run (both processes).
- ``prealloc``: ``struct.pack_into`` / ``recv_into`` on buffers allocated once, no bytes object per
  packet; the round trips go into a preallocated array.
- ``slack``: the processes' timer slack set to 1 ns (Linux ``prctl``; the
  default 50 µs lets the kernel defer a sleeping process's wake-up). An earlier version also spun
  the last millisecond before each send; on this shared 2-core machine the spinning client took
  the CPU from the echo server and raised the median, so it is not done.

This is a measurement on a shared 2-core machine, not a fibre link: it says what this software
does, not what the paper's network did.
"""

from __future__ import annotations

import ctypes
import gc
import multiprocessing as mp
import socket
import struct
import time
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from equicycle.interrupts import sigint_ignored

#: paper B's loop rate [Hz]
RATE_HZ = 200.0
#: a round trip above this is a spike (paper B counts them above 0.5 ms) [ms]
SPIKE_MS = 0.5
_FMT = struct.Struct("<QQ")  # sequence number, send time [ns]
#: paper B Table 3's packet: 2 × 8 (time_t) + 2 × 8 (suseconds_t) + 8 (long) + 70 × 4 (float) bytes
PACKET_BYTES = 4 * 8 + 8 + 70 * 4
_PAD = bytes(PACKET_BYTES - _FMT.size)
_RECV = 2048
_STOP = b"stop"


def _server(conn: Any, gc_off: bool, prealloc: bool, slack: bool) -> None:
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the client's: it stops the servers
    if gc_off:
        gc.disable()
    _set_slack(slack)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    conn.send(s.getsockname()[1])
    conn.close()
    buf = bytearray(_RECV)
    view = memoryview(buf)
    while True:
        if prealloc:
            n, addr = s.recvfrom_into(buf)
            data = view[:n]
        else:
            data, addr = s.recvfrom(_RECV)
            n = len(data)
        if n == 4 and bytes(data[:4]) == _STOP:
            break
        s.sendto(data, addr)
    s.close()


@dataclass
class EchoResult:
    variant: str
    packets: int
    rate_hz: float
    min_ms: float
    median_ms: float
    p999_ms: float
    max_ms: float
    spikes: int
    drops: int
    reorders: int
    seconds: float
    gc_off: bool
    prealloc: bool
    slack: bool

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _set_slack(on: bool) -> bool:
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(29, 1 if on else 0, 0, 0, 0) == 0  # PR_SET_TIMERSLACK; 0 = the default again
    except (OSError, AttributeError):
        return False


class _Link:
    """One echo server process (with its variant's settings) and the client's socket to it."""

    def __init__(self, gc_off: bool, prealloc: bool, slack: bool, timeout_s: float):
        self.gc_off, self.prealloc, self.slack = gc_off, prealloc, slack
        ctx = mp.get_context("spawn")
        parent, child = ctx.Pipe()
        self.proc = ctx.Process(target=_server, args=(child, gc_off, prealloc, slack), daemon=True)
        with sigint_ignored():  # a Ctrl-C while the server imports is the client's (equicycle.interrupts)
            self.proc.start()
        self._pipe = parent
        self.dest: tuple[str, int] | None = None
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.settimeout(timeout_s)
        self.seq = 0
        self.rtt: list[np.ndarray] = []
        self.drops = self.reorders = 0
        self.seconds = 0.0

    def ready(self) -> _Link:
        """Wait for the server's port (servers start in parallel: :meth:`ready` after every ``_Link()``)."""
        if self.dest is None:
            if not self._pipe.poll(30):
                self.proc.terminate()
                raise RuntimeError("the echo server did not start within 30 s")
            self.dest = ("127.0.0.1", self._pipe.recv())
        return self

    def block(self, n: int, rate_hz: float) -> None:
        """``n`` round trips at ``rate_hz`` with this variant's client settings."""
        self.ready()
        s, dest, prealloc = self.sock, self.dest, self.prealloc
        rtt = np.full(n, np.nan)
        out_buf, in_buf = bytearray(PACKET_BYTES), bytearray(_RECV)
        period_ns = int(1e9 / rate_hz)
        was = gc.isenabled()
        if self.gc_off:
            gc.disable()
        _set_slack(self.slack)
        t_start = time.perf_counter()
        t0 = time.perf_counter_ns() + 5_000_000
        first = self.seq
        try:
            for k in range(n):
                due = t0 + k * period_ns
                now = time.perf_counter_ns()
                if due > now:
                    time.sleep((due - now) / 1e9)
                seq_out = first + k
                sent = time.perf_counter_ns()
                if prealloc:
                    _FMT.pack_into(out_buf, 0, seq_out, sent)
                    s.sendto(out_buf, dest)
                else:
                    s.sendto(_FMT.pack(seq_out, sent) + _PAD, dest)
                while True:
                    try:
                        if prealloc:
                            s.recv_into(in_buf)
                            seq, t_sent = _FMT.unpack_from(in_buf, 0)
                        else:
                            seq, t_sent = _FMT.unpack(s.recv(_RECV)[:_FMT.size])
                    except TimeoutError:
                        self.drops += 1
                        break
                    back = time.perf_counter_ns()
                    if seq == seq_out:
                        rtt[k] = (back - t_sent) / 1e6
                        break
                    self.reorders += 1  # a late packet of an earlier number: keep waiting for ours
        finally:
            if was:
                gc.enable()
            _set_slack(False)
        self.seq += n
        self.seconds += time.perf_counter() - t_start
        self.rtt.append(rtt)

    def close(self) -> None:
        try:
            if self.dest is not None:
                self.sock.sendto(_STOP, self.dest)
            self.sock.close()
        finally:
            self.proc.join(5 if self.dest is not None else 0.5)  # (a server never reached got no stop)
            if self.proc.is_alive():
                self.proc.terminate()

    def result(self, rate_hz: float) -> tuple[EchoResult, np.ndarray]:
        allr = np.concatenate(self.rtt) if self.rtt else np.zeros(0)
        got = allr[np.isfinite(allr)]
        if not got.size:
            raise RuntimeError("no echo came back: every packet was dropped")
        res = EchoResult(_name(self.gc_off, self.prealloc, self.slack), int(allr.size), rate_hz, float(got.min()),
                         float(np.median(got)), float(np.percentile(got, 99.9)), float(got.max()),
                         int((got > SPIKE_MS).sum()), self.drops, self.reorders, self.seconds, self.gc_off,
                         self.prealloc, self.slack)
        return res, got


def echo(n_packets: int, gc_off: bool = True, prealloc: bool = True, slack: bool = True, rate_hz: float = RATE_HZ,
         timeout_s: float = 0.1) -> tuple[EchoResult, np.ndarray]:
    """Run ``n_packets`` round trips at ``rate_hz`` with one variant; the statistics and the round trips [ms]."""
    link = _Link(gc_off, prealloc, slack, timeout_s)
    try:
        link.block(n_packets, rate_hz)
    finally:
        link.close()
    return link.result(rate_hz)


def _name(gc_off: bool, prealloc: bool, slack: bool) -> str:
    parts = [p for p, on in (("gc off", gc_off), ("preallocated", prealloc), ("1 ns timer slack", slack)) if on]
    return " + ".join(parts) if parts else "baseline"


#: the variants, each adding one change to the one before
VARIANTS = ((False, False, False), (True, False, False), (True, True, False), (True, True, True))


def echo_study(n_each: int, n_final: int, blocks: int = 5, rate_hz: float = RATE_HZ
               ) -> tuple[list[EchoResult], np.ndarray]:
    """Every variant with ``n_each`` packets and the final one (all changes) with ``n_final``, interleaved in
    ``blocks`` rounds (each round runs every variant in turn) so that the machine's load, which changes
    from minute to minute on a shared machine, falls on every variant alike."""
    links = []
    try:
        for v in VARIANTS:  # the server processes start side by side
            links.append(_Link(*v, timeout_s=0.1))
        for link in links:
            link.ready()
        for b in range(blocks):
            for i, link in enumerate(links):
                n = n_final if i == len(links) - 1 else n_each
                share = n // blocks + (1 if b < n % blocks else 0)
                if share:
                    link.block(share, rate_hz)
    finally:
        for link in links:
            link.close()
    out = [link.result(rate_hz) for link in links]
    return [r for r, _ in out], out[-1][1]


def stats(rtt_ms: np.ndarray) -> dict[str, float]:
    """min, median, 99.9 %, max [ms] and spikes above :data:`SPIKE_MS` of round trips [ms]."""
    a = np.asarray(rtt_ms, dtype=float)
    return {"min_ms": float(a.min()), "median_ms": float(np.median(a)), "p999_ms": float(np.percentile(a, 99.9)),
            "max_ms": float(a.max()), "spikes": int((a > SPIKE_MS).sum()), "packets": int(a.size)}
