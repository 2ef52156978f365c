"""Benchmark: the rig link's authentication, its cost and how it holds under a flood.

Part 1, cost: two ``equicycle rig serve`` processes on loopback, one without a key and one with
``--key-file``; the client drives the first ``--seconds`` of NEDC-1220 (100 Hz lock-step, one
round trip per step) on each, alternating plain / keyed ``--rounds`` times so that the machine's
load falls on both alike. Printed side by side: paper B's statistics (min, median, 99.9 %, max,
mean) of every round trip, and the ratio keyed / plain. Paper B's link (two PCs, C): median
0.22 ms, 99.9 % < 0.27 ms. The per-packet HMAC cost is also timed alone (sign + verify).

Part 2, flood (issue 39): a keyed run of the whole NEDC-1220 (122,000 round trips, max_drops 0),
without and with a flood of ``--flood`` forged packets (every kind an attacker without the key can
make, the session's id known; ``tests/rig_attack.py``) at ``--pps`` from eight source ports of a
third process, alternating ``--flood-rounds`` times. Printed side by side: the round trip's tail
(median, 99 %, 99.9 %, 99.99 %, max) of the unflooded run, of the flooded run, and of the flooded
run's steps while the flood ran; drops, late replies, the flood's packets and rate, the forgeries
the rig dropped in the session. Loopback (127.0.0.1) only; the flood is bounded in count and time.

Usage: ``python bench/rig_auth.py [--seconds S] [--rounds N] [--flood N] [--pps R] [--flood-rounds N]
[--no-cost]``
"""

from __future__ import annotations

import argparse
import hmac
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tasks.cycles import Cycle, library_cycle  # noqa: E402
from tasks.rig.base import drive  # noqa: E402
from tasks.rig.params import RigParams  # noqa: E402
from tasks.rig.udp import UdpRig, free_udp_port  # noqa: E402
from tasks.vehicle import load_vehicle  # noqa: E402

PARAMS = RigParams().with_(link={"reply_timeout_s": 0.25, "silent_s": 3.0, "max_rtt_s": 2.0})
ENV = {**os.environ, "PYTHONPATH": str(ROOT)}


def serve(port: int, key_file: str | None) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "equicycle", "rig", "serve", "--port", str(port), "--host", "127.0.0.1"]
    if key_file:
        cmd += ["--key-file", key_file]
    p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=ENV)
    assert "listening on" in p.stderr.readline()
    return p


def stats(ms: np.ndarray) -> dict[str, float]:
    return {"packets": float(ms.size), "min": ms.min(), "median": float(np.median(ms)),
            "p99.9": float(np.percentile(ms, 99.9)), "max": ms.max(), "mean": ms.mean()}


def hmac_cost_us(n: int = 200_000) -> float:
    key, data = os.urandom(32), os.urandom(36 + 24)
    t = time.perf_counter()
    for _ in range(n):
        tag = hmac.digest(key, data, "sha256")
        hmac.compare_digest(tag, hmac.digest(key, data, "sha256"))
    return (time.perf_counter() - t) / n * 1e6


class TimedRig(UdpRig):
    """A UDP rig client that notes when each step's reply came (``time.monotonic``)."""

    def open(self, *a, **k):  # type: ignore[no-untyped-def]
        self.done: list[float] = []
        return super().open(*a, **k)

    def step(self, accel: float, brake: float) -> tuple:
        state = super().step(accel, brake)
        self.done.append(time.monotonic())
        return state


def cost(a: argparse.Namespace, key_file: Path) -> None:
    nedc = library_cycle("nedc-1220")
    n = int(a.seconds / nedc.dt_s)
    cycle = Cycle("nedc-1220-head", nedc.speed_mps[:n], nedc.dt_s)
    veh = load_vehicle("paper-d")
    ports = {"plain": free_udp_port(), "keyed": free_udp_port()}
    servers = {"plain": serve(ports["plain"], None), "keyed": serve(ports["keyed"], str(key_file))}
    rtt: dict[str, list[float]] = {"plain": [], "keyed": []}
    try:
        for _ in range(a.rounds):
            for mode in ("plain", "keyed"):
                link = UdpRig("127.0.0.1", ports[mode], key_file=str(key_file) if mode == "keyed" else None)
                run = drive(link, cycle, veh, PARAMS)
                assert run.completed, run.reason
                assert run.link["authenticated"] == (mode == "keyed")
                rtt[mode] += (np.asarray(link.rtt, dtype=float) / 1e6).tolist()
    finally:
        for p in servers.values():
            p.terminate()
            p.wait(timeout=20)
    s = {m: stats(np.asarray(v)) for m, v in rtt.items()}
    print(f"round trips on loopback, {a.rounds} runs of {n} s of NEDC (100 Hz) per mode, alternating (ms)")
    print(f"{'':10s}{'packets':>10s}{'min':>9s}{'median':>9s}{'p99.9':>9s}{'max':>9s}{'mean':>9s}")
    for m in ("plain", "keyed"):
        r = s[m]
        print(f"{m:10s}{int(r['packets']):>10d}{r['min']:>9.3f}{r['median']:>9.3f}{r['p99.9']:>9.3f}"
              f"{r['max']:>9.3f}{r['mean']:>9.3f}")
    print(f"{'ratio':10s}{'':>10s}" + "".join(f"{s['keyed'][k] / s['plain'][k]:>9.2f}"
                                           for k in ("min", "median", "p99.9", "max", "mean")))
    print("paper B (two PCs): median 0.22, 99.9 % < 0.27")
    print(f"HMAC-SHA256 sign + verify of one header+payload: {hmac_cost_us():.2f} µs (x2 per round trip)\n")


def _tail(ms: np.ndarray) -> list[float]:
    if ms.size == 0:
        return [float("nan")] * 6
    return [float(ms.size), float(np.median(ms)), *(float(np.percentile(ms, q)) for q in (99, 99.9, 99.99)),
            float(ms.max())]


def _flooded_run(port: int, session: int, key_file: Path, a: argparse.Namespace) -> tuple:
    """One keyed NEDC run with a flood from a third process; (run, link, flood line)."""
    fl = subprocess.Popen([sys.executable, str(ROOT / "tests" / "rig_attack.py"), str(port), str(a.flood),
                           str(a.pps), str(session)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                          env=ENV)
    assert fl.stdout.readline().strip() == "ready"  # type: ignore[union-attr]
    link = TimedRig("127.0.0.1", port, key_file=str(key_file))
    fl.stdin.write("go\n")  # type: ignore[union-attr]
    fl.stdin.flush()  # type: ignore[union-attr]
    run = drive(link, library_cycle("nedc-1220"), load_vehicle("paper-d"), PARAMS)
    line = fl.stdout.readline().strip()  # type: ignore[union-attr]
    fl.wait(timeout=60)
    return run, link, line


def flood_bench(a: argparse.Namespace, key_file: Path) -> None:
    port = free_udp_port()
    srv = serve(port, str(key_file))
    cols: dict[str, list[np.ndarray]] = {"unflooded": [], "flooded": [], "during flood": []}
    notes = []
    session = 0
    try:
        for _ in range(a.flood_rounds):
            link = TimedRig("127.0.0.1", port, key_file=str(key_file))
            session += 1
            run = drive(link, library_cycle("nedc-1220"), load_vehicle("paper-d"), PARAMS)
            assert run.completed, run.reason
            cols["unflooded"].append(np.asarray(link.rtt, dtype=float) / 1e6)
            session += 1
            run, link, line = _flooded_run(port, session, key_file, a)
            words = line.split()
            sent, took, t0, t1 = int(words[1]), float(words[3]), float(words[6]), float(words[8])
            rtt = np.asarray(link.rtt, dtype=float) / 1e6
            done = np.asarray(link.done)[:rtt.size]
            cols["flooded"].append(rtt)
            cols["during flood"].append(rtt[(done >= t0) & (done <= t1)])
            notes.append(f"flooded run {'completed' if run.completed else 'FAILED: ' + str(run.reason)}: "
                         f"{sent} forged packets in {took:.2f} s ({sent / took:,.0f} per s), "
                         f"{int(((done >= t0) & (done <= t1)).sum())} steps of the run during the flood; "
                         f"drops {run.link['drops']}, late {run.link['late']}, the rig dropped "
                         f"{run.link['rig_invalid']} invalid packets in the session")
    finally:
        srv.terminate()
        srv.wait(timeout=20)
    print(f"keyed runs of NEDC-1220 (100 Hz lock-step, max_drops 0) without and with a flood of {a.flood:,} "
          f"forged packets at {a.pps:,.0f} per s, {a.flood_rounds} round(s), alternating (round trip, ms)")
    print(f"{'':14s}{'packets':>10s}{'median':>9s}{'p99':>9s}{'p99.9':>9s}{'p99.99':>9s}{'max':>9s}")
    for name, parts in cols.items():
        r = _tail(np.concatenate(parts) if parts else np.array([]))
        print(f"{name:14s}{int(r[0]):>10d}" + "".join(f"{x:>9.3f}" for x in r[1:]))
    base, fl = _tail(np.concatenate(cols["unflooded"])), _tail(np.concatenate(cols["during flood"]))
    print(f"{'ratio':14s}{'':>10s}" + "".join(f"{y / x:>9.2f}" for x, y in zip(base[1:], fl[1:])) +
          "   (during flood / unflooded)")
    for n in notes:
        print(n)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="cycle seconds per cost run (100 round trips each)")
    ap.add_argument("--rounds", type=int, default=2, help="plain/keyed alternations of the cost part")
    ap.add_argument("--flood", type=int, default=100_000, help="forged packets per flooded run (at most 10^6)")
    ap.add_argument("--pps", type=float, default=10_000.0, help="the flood's rate, packets per second")
    ap.add_argument("--flood-rounds", type=int, default=1, help="unflooded/flooded alternations")
    ap.add_argument("--no-cost", action="store_true", help="only the flood part")
    a = ap.parse_args()
    if not 0 < a.flood <= 1_000_000 or not 0 < a.pps <= 100_000:
        ap.error("--flood must be 1…10^6 and --pps 1…10^5 (a bounded flood)")
    with tempfile.TemporaryDirectory() as tmp:
        key_file = Path(tmp) / "rig.key"
        key_file.write_bytes(os.urandom(32).hex().encode())
        if not a.no_cost:
            cost(a, key_file)
        flood_bench(a, key_file)


if __name__ == "__main__":
    from _record import recorded  # noqa: E402  (bench/results/<bench>.json)

    with recorded(__file__):
        main()
