"""Benchmark: paper B's 200 Hz UDP echo on loopback, each Python tail fix beside the baseline, in one process.

The four variants of :mod:`tasks.reproduce.echo` (baseline; gc off; + preallocated buffers and
``recv_into``; + 1 ns timer slack), each with its own echo server process, run interleaved in rounds
so a shared machine's load falls on all alike. Printed per variant: median, 99.9 %, max [ms], spikes
above 0.5 ms, drops, reorders, and the ratio of its median and 99.9 % to the baseline's. The load
average is printed before and after: on a loaded 2-core machine the tail is the machine's, and a
ratio is worth believing only if it repeats.

Usage: ``python bench/echo.py [--packets 2000] [--rounds 5]``
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tasks.reproduce.echo import echo_study  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--packets", type=int, default=2000, help="packets per variant")
    ap.add_argument("--rounds", type=int, default=5)
    a = ap.parse_args()
    print("load average before:", " / ".join(f"{x:.2f}" for x in os.getloadavg()))
    out, _ = echo_study(a.packets, a.packets, blocks=a.rounds)
    base = out[0]
    print(f"{'variant':48s} {'median':>8s} {'99.9 %':>8s} {'max':>8s} {'spikes':>7s} {'drops':>6s} {'reord':>6s}"
          f" {'median/base':>12s} {'99.9/base':>10s}")
    for r in out:
        print(f"{r.variant:48s} {r.median_ms:8.3f} {r.p999_ms:8.3f} {r.max_ms:8.2f} {r.spikes:7d} {r.drops:6d} "
              f"{r.reorders:6d} {r.median_ms / base.median_ms:12.2f} {r.p999_ms / base.p999_ms:10.2f}")
    print("load average after:", " / ".join(f"{x:.2f}" for x in os.getloadavg()))


if __name__ == "__main__":
    from _record import recorded  # noqa: E402  (bench/results/<bench>.json)

    with recorded(__file__):
        main()
