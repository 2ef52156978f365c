"""Benchmark: Markov generation throughput and time to the first NEDC-equivalent candidate.

Runs, in one process and on the same compiled chain (a TPM built with the real ``build_tpm``
from the CMAP sample fleet in ``../shared/data``, categorised by mean positive speed as in
METHOD §4):

1. **vectorised** — :class:`tasks.markov.generate.ChainStream` (alias tables, one PCG64 stream
   per candidate, many chains per numpy step);
2. **baseline** — a straightforward per-step Python loop: for each candidate, for each step,
   take the row of the current state, draw ``rng.random()`` from the same per-candidate
   generator and pick the next state with ``np.searchsorted`` on that row's cumulative
   probabilities.

Both report Markov states per second on one core; the ratio is printed. Then the median
wall-clock time of ``generate_candidates(..., n=1)`` over several seeds with NEDC-1220 targets
(preset paper-d, ψ = 0.06, 0.04, 0.24) is measured, with the acceptance rate.

Usage: ``python bench/generate.py [--category all|urban|mixed|highway] [--quick]``
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tasks.markov.generate import ChainStream, candidate_rng, compile_chain, generate_candidates  # noqa: E402
from tasks.markov.select import targets_from  # noqa: E402
from tasks.markov.tpm import build_tpm  # noqa: E402
from tasks.vehicle import PRESETS  # noqa: E402

CMAP = ROOT.parent / "shared" / "data" / "real_world" / "cmap_subset"
LIMITS_KMH = {"urban": (0.0, 40.0), "mixed": (40.0, 72.0), "highway": (72.0, np.inf), "all": (0.0, np.inf)}


def cmap_drives(category: str) -> list[np.ndarray]:
    import pandas as pd

    if not CMAP.is_dir():
        sys.exit(f"CMAP sample fleet not found at {CMAP}")
    lo, hi = LIMITS_KMH[category]
    out = []
    for f in sorted(CMAP.glob("*/*-*-*.csv")):
        df = pd.read_csv(f)
        v = np.clip(df["speed_mph"].to_numpy(float) * 0.44704, 0, None)
        for seg in np.split(v, np.flatnonzero(df["timestep"].to_numpy() > 1)):
            if seg.size >= 2 and (seg > 0).any() and lo < seg[seg > 0].mean() * 3.6 <= hi:
                out.append(seg)
    return out


def baseline_loop(tpm, ch, seed: int, ks: range, n_min: int, cap: int) -> int:
    """Per-step Python loop over the same masked chain; returns the number of states generated."""
    probs = ch.probs()
    rows = {}
    total = 0
    for k in ks:
        rng = candidate_rng(seed, k)
        s = ch.start
        n = 1
        while True:
            if s not in rows:
                lo, hi = ch.indptr[s], ch.indptr[s + 1]
                rows[s] = (ch.indices[lo:hi], np.cumsum(probs[lo:hi]))
            nxt, cum = rows[s]
            s = int(nxt[min(int(np.searchsorted(cum, rng.random(), side="right")), nxt.size - 1)])
            n += 1
            if (n >= n_min and ch.standstill[s]) or n >= cap:
                break
        total += n - 1
    return total


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--category", default="all", choices=sorted(LIMITS_KMH))
    ap.add_argument("--quick", action="store_true", help="fewer candidates and seeds (≈ 15 s)")
    ap.add_argument("--duration", type=float, default=1220.0)
    ap.add_argument("--batch", type=int, default=2048)
    ap.add_argument("--max-tries", type=int, default=50_000, help="per seed, for the time to the first candidate")
    args = ap.parse_args()
    n_vec, n_base, n_seeds = (2000, 20, 5) if args.quick else (8000, 60, 11)

    t0 = time.perf_counter()
    drives = cmap_drives(args.category)
    tpm = build_tpm(drives, category=args.category)
    t1 = time.perf_counter()
    ch = compile_chain(tpm)
    t2 = time.perf_counter()
    print(f"category {args.category}: {len(drives)} drives, {tpm.meta['n_transitions']} transitions, "
          f"{ch.info['n_transitions']} kept after a_max mask / pruning; build {t1 - t0:.2f} s, compile {t2 - t1:.3f} s")
    n_min = int(round(args.duration))
    cap = int(np.ceil(3 * n_min))

    # 1. vectorised
    stream = ChainStream(ch, 1, 0, n_vec, n_min, cap, slots=args.batch)
    t, c = time.perf_counter(), time.process_time()
    done = sum(1 for _ in stream)
    vec_s, vec_cpu = time.perf_counter() - t, time.process_time() - c
    vec_rate = stream.states_generated / vec_s
    # 2. baseline, same chain, same streams
    t, c = time.perf_counter(), time.process_time()
    states = baseline_loop(tpm, ch, 1, range(n_base), n_min, cap)
    base_s, base_cpu = time.perf_counter() - t, time.process_time() - c
    base_rate = states / base_s
    print(f"vectorised : {stream.states_generated:>10d} states ({done} chains) in {vec_s:6.2f} s = "
          f"{vec_rate / 1e6:6.2f} M states/s wall, {stream.states_generated / vec_cpu / 1e6:6.2f} M states/CPU-s")
    print(f"python loop: {states:>10d} states ({n_base} chains) in {base_s:6.2f} s = {base_rate / 1e6:6.3f} M states/s "
          f"wall, {states / base_cpu / 1e6:6.3f} M states/CPU-s")
    print(f"ratio vectorised / loop: {vec_rate / base_rate:.1f} x   (goal ≥ 5 M states/s per core)")

    # 3. generation + selection end to end (screened α, β, γ sums; exact check of the survivors)
    veh = PRESETS["paper-d"]
    tg = targets_from("nedc-1220", veh)
    c = time.process_time()
    r = generate_candidates(tpm, tg, veh, psi=(0.06, 0.04, 0.24), duration_s=args.duration, n=10**9, seed=2,
                            batch=args.batch, max_tries=n_vec, partial_ok=True)
    cpu = time.process_time() - c
    print(f"generate+select: {r.tried} candidates judged, {r.accepted} accepted ({100 * r.acceptance_rate:.4f} %) "
          f"in {r.seconds:.2f} s = {r.states_generated / r.seconds / 1e6:.2f} M states/s wall, "
          f"{r.states_generated / cpu / 1e6:.2f} M states/CPU-s")

    # 4. time to the first NEDC-equivalent candidate
    times, tried, acc = [], 0, 0
    for seed in range(n_seeds):
        t = time.perf_counter()
        try:
            r = generate_candidates(tpm, tg, veh, psi=(0.06, 0.04, 0.24), duration_s=args.duration, n=1, seed=seed,
                                    batch=args.batch, max_tries=args.max_tries, time_budget_s=60)
        except Exception as exc:  # noqa: BLE001 - report and continue
            print(f"  seed {seed}: {type(exc).__name__}: {str(exc)[:160]}")
            times.append(time.perf_counter() - t)
            continue
        times.append(time.perf_counter() - t)
        tried += r.tried
        acc += r.accepted
    print(f"first NEDC-equivalent candidate (ψ 0.06/0.04/0.24, {args.duration:g} s): median {np.median(times):.3f} s "
          f"over {n_seeds} seeds (min {min(times):.3f}, max {max(times):.3f}); acceptance "
          f"{acc}/{tried} = {100 * acc / max(tried, 1):.3f} %   (goal ≤ 1 s)")


if __name__ == "__main__":
    main()
