"""Benchmark: vectorised batch measures vs a per-cycle, per-sample Python loop (same process).

Prints cycles/s of both and the speed-up ratio. Usage: python bench/measures.py [n_cycles]
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tasks.cycles import library_cycle  # noqa: E402
from tasks.measures import mtf  # noqa: E402
from tasks.vehicle import IDLE_SPEED_MPS, MODE_TOL_MPS, PRESETS  # noqa: E402


def loop_abg(veh, v, dt=1.0):
    """The straightforward per-sample loop a user would write first (baseline)."""
    k1, k2 = veh.k1, veh.k2
    x = a = b = g = 0.0
    prev = v[0]
    for vi in v:
        x += vi * dt
        arg = math.atan(k1 / k2 * prev) - k1 * k2 * dt
        vc = k2 / k1 * math.tan(max(arg, 0.0))
        if vi >= IDLE_SPEED_MPS and vi > vc + MODE_TOL_MPS:
            a += vi**3 * dt
            b += vi * dt
            g += 0.5 * (vi * vi - prev * prev)
        prev = vi
    return a / x, b / x, g / x


def main(n: int = 2000) -> None:
    veh = PRESETS["paper-d"]
    base = library_cycle("nedc-1220").speed_mps
    rng = np.random.default_rng(0)
    batch = np.clip(base[None, :] * rng.uniform(0.8, 1.2, (n, 1)), 0, None)
    t0 = time.perf_counter()
    res = mtf(veh, batch)
    t_vec = time.perf_counter() - t0
    m = min(n, 200)
    t0 = time.perf_counter()
    ref = [loop_abg(veh, batch[i]) for i in range(m)]
    t_loop = (time.perf_counter() - t0) * n / m
    assert np.allclose([r[0] for r in ref], res["alpha"][:m])
    print(f"measures of {n} NEDC-length cycles: vectorised {n / t_vec:,.0f} cycles/s, "
          f"python loop {n / t_loop:,.0f} cycles/s, ratio {t_loop / t_vec:.1f}x")


if __name__ == "__main__":
    from _record import recorded  # noqa: E402  (bench/results/<bench>.json)

    with recorded(__file__):
        main(int(sys.argv[1]) if len(sys.argv) > 1 else 2000)
