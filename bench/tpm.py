"""Benchmark: TPM build from 10⁷ transitions, ``build_tpm`` beside a pandas groupby baseline.

Both start from the same list of 1-Hz speed traces [m/s] and end with the same sparse counts
and row-normalised probabilities (checked equal):

1. **build_tpm** — :func:`tasks.markov.tpm.build_tpm` (one concatenation, vectorised binning,
   a sort-based ``np.unique`` over int64 transition keys, CSR) followed by ``probs()``;
2. **pandas baseline** — a long DataFrame (drive, speed), forward-difference acceleration by
   ``groupby(drive).shift(-1)``, the same binning, next state by ``groupby(drive).shift(-1)``,
   then ``groupby([src, dst]).size()`` and ``/ groupby(src).transform("sum")``.

The traces are seeded synthetic drives (a bounded random walk in acceleration with stops), or,
with ``--cmap``, the real CMAP sample fleet tiled until it has enough transitions. Times are
wall clock on one core (numpy/pandas here are single-threaded), best of ``--repeat`` runs.

Usage: ``python bench/tpm.py [--transitions 10000000] [--quick] [--cmap] [--repeat 1]``
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tasks.markov.tpm import KMH, build_tpm  # noqa: E402


def synthetic_drives(n_transitions: int, seed: int = 0, mean_len: int = 900) -> list[np.ndarray]:
    """Seeded drives with ≈ n_transitions transitions in total: speed from a clipped jerk-driven walk."""
    rng = np.random.default_rng(seed)
    drives, total = [], 0
    while total < n_transitions:
        n = int(rng.integers(mean_len // 2, 3 * mean_len // 2))
        n = min(n, n_transitions - total + 1)
        a = np.clip(np.cumsum(rng.normal(0.0, 0.25, n)), -3.0, 2.5)
        v = np.clip(np.cumsum(a), 0.0, 35.0)
        k = np.arange(n)
        v *= np.minimum(1.0, np.minimum(k, k[::-1]) / 30.0)  # ramp in and out of standstill over 30 s
        drives.append(v)
        total += n - 1
    return drives


def cmap_drives(n_transitions: int) -> list[np.ndarray]:
    sys.path.insert(0, str(ROOT / "tests"))
    from categorise_fleet import cmap_day_files, split_day

    base = [d for f in cmap_day_files() for d in split_day(f)]
    if not base:
        sys.exit("CMAP sample fleet not found in ../shared/data")
    out, total = [], 0
    while total < n_transitions:
        for d in base:
            out.append(d)
            total += len(d) - 1
            if total >= n_transitions:
                break
    return out


def pandas_tpm(drives: list[np.ndarray], speed_bin_kmh: float = 1.0, accel_bin: float = 0.2) -> pd.Series:
    """The baseline: counts and probabilities with pandas groupby (MultiIndex src, dst)."""
    df = pd.DataFrame({"drive": np.repeat(np.arange(len(drives)), [len(d) for d in drives]),
                       "v": np.concatenate(drives)})
    g = df.groupby("drive", sort=False)
    df["a"] = (g["v"].shift(-1) - df["v"]).fillna(0.0)
    df["i"] = np.floor(df["v"] / (speed_bin_kmh * KMH) + 0.5).astype(np.int64)
    jr = np.floor(df["a"] / accel_bin + 0.5).astype(np.int64)
    n_accel = int(jr.max() - jr.min()) + 1
    df["s"] = df["i"] * n_accel + (jr - jr.min())
    df["next"] = g["s"].shift(-1)
    tr = df.dropna(subset=["next"])
    counts = tr.groupby(["s", "next"]).size()
    return counts / counts.groupby(level=0).transform("sum")


def best(fn, repeat: int) -> tuple[float, object]:
    t_best, out = np.inf, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        t_best = min(t_best, time.perf_counter() - t0)
    return t_best, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--transitions", type=int, default=10_000_000)
    ap.add_argument("--quick", action="store_true", help="10⁶ transitions")
    ap.add_argument("--cmap", action="store_true", help="tile the real CMAP fleet instead of synthetic drives")
    ap.add_argument("--repeat", type=int, default=1)
    args = ap.parse_args()
    n = 1_000_000 if args.quick else args.transitions
    drives = cmap_drives(n) if args.cmap else synthetic_drives(n)
    n_tr = sum(len(d) for d in drives) - len(drives)
    print(f"{'CMAP (tiled)' if args.cmap else 'synthetic'} drives: {len(drives)}, transitions: {n_tr:,}")

    def ours():
        t = build_tpm(drives)
        return t, t.probs()

    t_ours, (tpm, p) = best(ours, args.repeat)
    t_pd, ps = best(lambda: pandas_tpm(drives), args.repeat)

    # same result: number of nonzero entries and probabilities, in (src, dst) order
    assert tpm.meta["n_transitions"] == n_tr
    assert len(ps) == len(p), (len(ps), len(p))
    np.testing.assert_allclose(ps.sort_index().to_numpy(), p, rtol=1e-12)
    print(f"states visited: {tpm.meta['n_states']:,} of a {tpm.n_speed}×{tpm.n_accel} grid; "
          f"nonzero transitions: {len(p):,}; results equal")
    print(f"build_tpm        {t_ours:7.2f} s   ({n_tr / t_ours / 1e6:5.1f} M transitions/s)")
    print(f"pandas groupby   {t_pd:7.2f} s   ({n_tr / t_pd / 1e6:5.1f} M transitions/s)")
    print(f"speed-up         {t_pd / t_ours:7.1f} ×   (target: build_tpm ≤ 5 s for 10⁷ transitions)")


if __name__ == "__main__":
    from _record import recorded  # noqa: E402  (bench/results/<bench>.json)

    with recorded(__file__):
        main()
