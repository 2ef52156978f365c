"""The attack harness of the rig link (issue 39): forged packets, a flood paced in packets per
second, and a relay that records and injects (an attacker on the path). Used by
``tests/test_rig_attack.py`` and ``bench/rig_auth.py``; loopback (127.0.0.1) only, every flood
bounded in count and time.

``python tests/rig_attack.py PORT COUNT PPS [SESSION]`` makes COUNT forged packets, prints
``ready``, waits for a line on stdin, floods ``udp://127.0.0.1:PORT`` with them at PPS and prints
``sent N in S s from T0 to T1`` (``time.monotonic``, which every process of the machine shares).
"""

from __future__ import annotations

import select
import socket
import sys
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tasks.rig.wire import COMMAND, COMMAND_PAYLOAD, HELLO, STOP, pack  # noqa: E402

LOOPBACK = "127.0.0.1"


def forgeries(n: int, session: int, seed: int = 0) -> list[bytes]:
    """Forged packets of every kind an attacker without the key can make: commands with the
    session's id and plausible numbers, untagged or with random tags; STOPs; HELLOs; garbage."""
    rng = np.random.default_rng(seed)
    body = COMMAND_PAYLOAD.pack(1.0, 0.0, -1)
    out = []
    for i in range(n):
        kind, seq = i % 5, int(rng.integers(1, 20000))
        if kind == 0:
            out.append(pack(COMMAND, seq, 0, 0, body, session=session))
        elif kind == 1:
            out.append(pack(COMMAND, seq, 0, 0, body, session=session, key=rng.bytes(32)))
        elif kind == 2:
            out.append(pack(STOP, seq, 0, 0, b"", session=session, key=rng.bytes(32)))
        elif kind == 3:
            out.append(pack(HELLO, 0, 0, 0, rng.bytes(16) + b"{}", key=rng.bytes(32)))
        else:
            out.append(rng.bytes(int(rng.integers(1, 80))))
    return out


def flood(port: int, packets: list[bytes], pps: float, sources: int = 8, max_s: float = 60.0,
          stop: threading.Event | None = None) -> tuple[int, float]:
    """Send ``packets`` to 127.0.0.1:``port`` from ``sources`` source ports, paced at ``pps``
    (bursts of 50); at most ``max_s`` seconds. (packets sent, seconds taken)."""
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(sources)]
    try:
        for s in socks:
            s.bind((LOOPBACK, 0))
        t0 = time.perf_counter()
        sent = 0
        for i, d in enumerate(packets):
            if i % 50 == 0:
                if (stop is not None and stop.is_set()) or time.perf_counter() - t0 > max_s:
                    break
                wait = t0 + i / pps - time.perf_counter()
                if wait > 0:
                    time.sleep(wait)
            try:
                socks[i % sources].sendto(d, (LOOPBACK, port))
                sent += 1
            except BlockingIOError:  # pragma: no cover - the local send buffer is full: that packet is not sent
                pass
        return sent, time.perf_counter() - t0
    finally:
        for s in socks:
            s.close()


class Relay:
    """An attacker on the path between a client and a rig (both on loopback): every datagram is
    forwarded and recorded (``to_rig``, ``to_client``); :meth:`inject` sends one to the client as
    if from the rig, and ``on_first_from_client`` (datagrams) is sent to the client before the
    first datagram it sends is forwarded."""

    def __init__(self, rig_port: int) -> None:
        self.rig = (LOOPBACK, rig_port)
        self.front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.front.bind((LOOPBACK, 0))
        self.back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.back.bind((LOOPBACK, 0))
        self.port = self.front.getsockname()[1]
        self.client: tuple | None = None
        self.to_rig: list[bytes] = []
        self.to_client: list[bytes] = []
        self.on_first_from_client: list[bytes] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> Relay:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self.front.close()
        self.back.close()

    def _run(self) -> None:
        while not self._stop.is_set():
            ready = select.select([self.front, self.back], [], [], 0.05)[0]
            for s in ready:
                data, addr = s.recvfrom(65535)
                if s is self.front:
                    if self.client is None:
                        self.client = addr
                        for d in self.on_first_from_client:
                            self.front.sendto(d, addr)
                    self.to_rig.append(data)
                    self.back.sendto(data, self.rig)
                elif self.client is not None:
                    self.to_client.append(data)
                    self.front.sendto(data, self.client)

    def replay_to_rig(self, datagrams: list[bytes], rig_port: int) -> None:
        """Send recorded datagrams to a rig from the relay's own rig-side address (the address
        the rig saw them come from)."""
        for d in datagrams:
            self.back.sendto(d, (LOOPBACK, rig_port))


def main(argv: list[str]) -> int:  # pragma: no cover - a tool of the bench
    port, count, pps = int(argv[1]), int(argv[2]), float(argv[3])
    session = int(argv[4]) if len(argv) > 4 else 1
    packets = forgeries(count, session, seed=port)
    print("ready", flush=True)
    sys.stdin.readline()  # go
    t0 = time.monotonic()
    sent, took = flood(port, packets, pps, max_s=3.0 * count / pps + 5.0)
    print(f"sent {sent} in {took:.3f} s from {t0:.6f} to {time.monotonic():.6f}", flush=True)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main(sys.argv))
