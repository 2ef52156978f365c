"""Benchmark: the round-trip cost of the rig link's authentication (HMAC-SHA256 per packet).

Two ``equicycle rig serve`` processes on loopback, one without a key and one with
``--key-file``; the client drives the first ``--seconds`` of NEDC-1220 (100 Hz lock-step, one
round trip per step) on each, alternating plain / keyed ``--rounds`` times so that the machine's
load falls on both alike. Printed side by side: paper B's statistics (min, median, 99.9 %, max,
mean) of every round trip, and the ratio keyed / plain. Paper B's link (two PCs, C): median
0.22 ms, 99.9 % < 0.27 ms. The per-packet HMAC cost is also timed alone (sign + verify).

Usage: ``python bench/rig_auth.py [--seconds S] [--rounds N]``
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


def serve(port: int, key_file: str | None) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "equicycle", "rig", "serve", "--port", str(port)]
    if key_file:
        cmd += ["--key-file", key_file]
    p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                         env={**os.environ, "PYTHONPATH": str(ROOT)})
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=300.0, help="cycle seconds per run (100 round trips each)")
    ap.add_argument("--rounds", type=int, default=4, help="plain/keyed alternations")
    a = ap.parse_args()
    nedc = library_cycle("nedc-1220")
    n = int(a.seconds / nedc.dt_s)
    cycle = Cycle("nedc-1220-head", nedc.speed_mps[:n], nedc.dt_s)
    veh = load_vehicle("paper-d")
    with tempfile.TemporaryDirectory() as tmp:
        key_file = Path(tmp) / "rig.key"
        key_file.write_bytes(os.urandom(32).hex().encode())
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
    print(f"HMAC-SHA256 sign + verify of one header+payload: {hmac_cost_us():.2f} µs (x2 per round trip)")


if __name__ == "__main__":
    from _record import recorded  # noqa: E402  (bench/results/<bench>.json)

    with recorded(__file__):
        main()
