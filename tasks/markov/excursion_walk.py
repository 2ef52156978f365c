"""The excursion walk of the conditioned sampler: every sampler run's own fresh excursions.

Part of :mod:`tasks.markov.conditioned` (its docstring has the argument). :func:`walk_runs` steps
:data:`RUN_LANES` lanes per run from the idle state through the excursion kernels of
:mod:`tasks.markov.excursions` (q₀ and the h-transforms that reach a speed), each lane until a fixed
number of arrivals (:func:`lane_targets`, never "until a sample budget", which would favour short
excursions); run r's excursions are a pure function of its seed, whichever runs share the walk.
:func:`build_runs` measures them for a vehicle into an :class:`ExcursionPool`: per excursion its
length, its integer sums of the additive measures, its standstill positions with the prefix sums
there (so the stop rule is one ``searchsorted``) and its mixture weight w = q₀/q.
"""

from __future__ import annotations

import json
import math
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from equicycle.errors import GenerationError
from tasks.markov.excursions import build_kernels, lane_kinds, mixture_weights, pair_table
from tasks.vehicle import Vehicle

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

#: samples a pool holds, approximately (sizing only; the count per lane is fixed)
POOL_SAMPLES = 1 << 22
#: a pool whose excursions turn out this much longer than the TPM's estimate is refused (never cut short)
POOL_SAMPLES_LIMIT = 8 * POOL_SAMPLES
#: lanes stepped together while drawing a pool (part of the reproducibility contract)
POOL_LANES = 1024
#: spawn-key tags of the pool's and the candidates' streams
POOL_KEY = 0x706F6F6C
#: lanes of one sampler run, and excursions per q₀ lane (a level lane draws one): 2048 + 512 excursions per run
RUN_LANES = 1024
RUN_PER_LANE = 4
#: spawn-key tag of the runs' pools
RUN_POOL_KEY = 0x72756E70
#: steps per block of uniforms of a run's lanes (part of the reproducibility contract)
_UNIFORM_BLOCK = 32
# sums columns
_A, _B, _G, _X, _Z = range(5)

@dataclass(frozen=True, eq=False)
class ExcursionPool:
    """Excursions of a compiled chain (module docstring), with their sums for one vehicle.

    states, offsets : CSR of the excursions' state ids (excursion e is states[offsets[e]:offsets[e+1]]).
    length : L_e, samples of each excursion (its last is the arrival in the idle state).
    sums : (M, 5) sums of the rows [T v³, T v, T Δ(v²)/2, v, 1{v=0}] over each excursion, as exact
        integers in units of ``scale`` (:func:`tasks.markov.excursions.pair_table`).
    ss_key, ss_pos, ss_prefix : every standstill sample of every excursion, sorted by
        ``e · stride + local position`` (positions 1-based), with the prefix sums up to it.
    overlong : excursions cut at the cap (closed by a marker arrival at position cap + 1).
    """

    states: npt.NDArray[np.int32]
    offsets: IntArray
    length: IntArray
    sums: FloatArray
    ss_key: IntArray
    ss_pos: IntArray
    ss_prefix: FloatArray
    stride: int
    overlong: npt.NDArray[np.bool_]
    scale: FloatArray
    w: FloatArray
    cum_w: FloatArray
    vmax: IntArray
    info: dict[str, Any] = field(default_factory=dict)
    run_of: IntArray | None = None           # the sampler run (of the walk) each excursion belongs to
    members: IntArray | None = None          # the excursions a run may use (None: all)

    def subset(self, members: IntArray) -> ExcursionPool:
        """The same arrays, restricted to ``members`` for drawing and proposing (one run's own pool)."""
        from dataclasses import replace

        return replace(self, members=members, cum_w=np.cumsum(self.w[members]))

    @property
    def n_members(self) -> int:
        return self.size if self.members is None else int(self.members.size)

    def _map(self, idx: IntArray) -> IntArray:
        return idx if self.members is None else self.members[idx]

    def draw(self, rng: np.random.Generator, size: Any) -> IntArray:
        """Pool indices drawn from the weighted pool law (∝ w: the chain's excursion law, estimated)."""
        u = rng.random(size) * self.cum_w[-1]
        return self._map(np.minimum(np.searchsorted(self.cum_w, u, side="right"), self.n_members - 1))

    def uniform(self, u: FloatArray) -> IntArray:
        """Pool indices, uniformly over the members, from uniforms ``u`` (the MCMC proposal)."""
        return self._map(np.minimum((u * self.n_members).astype(np.int64), self.n_members - 1))

    @property
    def size(self) -> int:
        return int(self.length.size)

    def trace_states(self, excursions: IntArray, stop_pos: int, start: int) -> npt.NDArray[np.int32]:
        """The state sequence x_0 … x_n of excursions E_1 … E_j cut at local position ``stop_pos`` of E_j."""
        ex = np.asarray(excursions, dtype=np.int64)
        parts = [np.array([start], dtype=np.int32)]
        parts += [self.states[self.offsets[e]:self.offsets[e + 1]] for e in ex[:-1].tolist()]
        last = int(ex[-1])
        parts.append(self.states[self.offsets[last]:self.offsets[last] + int(stop_pos)])
        return np.concatenate(parts)


def walk_runs(chain: Any, seeds: list[int], lanes: int, per_lane: int,
              cap: int) -> tuple[npt.NDArray[np.int32], npt.NDArray[np.bool_], IntArray]:
    """Step ``lanes`` lanes for each sampler run (one seed each) from the idle state, every lane
    until its fixed number of arrivals (:func:`lane_targets`).

    Returns the samples x_1 … of every lane (x_0 = idle implied), concatenated run by run and lane
    by lane, a flag on every sample that ends an excursion, and the run (index into ``seeds``) of
    every excursion. An excursion with ``cap`` samples and no arrival gets a marker arrival (an
    idle sample) at position cap + 1.

    **Run r's excursions are a pure function of seeds[r]**, whichever runs share the walk: all
    lanes advance one sample per step, so at step s every unfinished lane of run r uses its s-th
    uniform; every :data:`_UNIFORM_BLOCK` steps run r draws one (unfinished lanes of r, block)
    array from its own generator, rows in lane order. A lane that has finished keeps stepping
    until the next block (cheaper than compacting every step) and those samples are dropped.
    """
    kern = build_kernels(chain)
    B = _UNIFORM_BLOCK
    kinds = lane_kinds(kern, lanes)
    R = len(seeds)
    n_lanes = R * lanes
    run_of = np.repeat(np.arange(R, dtype=np.int64), lanes)
    start_node = np.tile(kern.start[kinds], R)
    target = np.tile(lane_targets(kinds, per_lane), R)
    gens = [np.random.Generator(np.random.PCG64(int(s))) for s in seeds]
    idle = int(chain.start)
    off, deg, q, pair, node_state = kern.off, kern.deg, kern.alias_q, kern.pair, kern.node_state
    row = np.arange(n_lanes, dtype=np.int64)        # unfinished lanes (ids ascending: runs, then lanes)
    node = start_node.copy()                        # the lane's node (kernel block · n + state)
    local = np.zeros(n_lanes, dtype=np.int64)       # samples of the current excursion
    moved = np.zeros(n_lanes, dtype=bool)
    done = np.zeros(n_lanes, dtype=np.int64)
    finish = np.full(n_lanes, -1, dtype=np.int64)   # step of each lane's last arrival
    limit = POOL_SAMPLES_LIMIT // 8 * R
    rec_rows: list[IntArray] = []
    rec_states: list[npt.NDArray[np.int32]] = []
    rec_ends: list[npt.NDArray[np.bool_]] = []
    recorded = 0
    U = np.empty((0, B))
    step = 0
    while True:
        col = step % B
        if col == 0:
            keep = finish[row] < 0
            if not keep.all():
                row, node, local, moved, done = row[keep], node[keep], local[keep], moved[keep], done[keep]
            if row.size == 0:
                break
            if recorded > limit:
                raise GenerationError(
                    f"the chain's excursions (standstill to standstill) are far longer than its TPM suggests: "
                    f"{R} sampler runs of {lanes} lanes passed {limit} samples; use method 'rejection' for this "
                    "category", where="conditioned", lanes=lanes, per_lane=per_lane)
            counts = np.bincount(run_of[row], minlength=R)
            U = np.concatenate([gens[r].random((int(counts[r]), B)) for r in np.flatnonzero(counts).tolist()])
        x = U[:, col] * deg[node]
        i = x.astype(np.int64)
        e = off[node] + i
        nxt = pair[2 * e + (x - i >= q[e])]
        st = np.where(local >= cap, idle, node_state[nxt])   # marker arrival after cap samples without one
        local += 1
        arrival = (st == idle) & (moved | (local > cap))
        moved = (moved | (st != idle)) & ~arrival
        local[arrival] = 0
        done += arrival
        node = np.where(arrival, start_node[row], nxt)
        rec_rows.append(row)
        rec_states.append(st.astype(np.int32))
        rec_ends.append(arrival)
        recorded += row.size
        last = arrival & (done == target[row])
        if last.any():
            finish[row[last]] = step
        step += 1
    flat, ends = _lane_samples(rec_rows, rec_states, rec_ends, finish)
    return flat, ends, np.repeat(run_of, target)


def _lane_samples(rec_rows: list[IntArray], rec_states: list[npt.NDArray[np.int32]],
                  rec_ends: list[npt.NDArray[np.bool_]], finish: IntArray,
                  ) -> tuple[npt.NDArray[np.int32], npt.NDArray[np.bool_]]:
    """The samples recorded step by step (the unfinished lanes' rows at each step), lane by lane up to
    each lane's last arrival ``finish``: (states, arrival flags)."""
    sizes = np.fromiter((r.size for r in rec_rows), dtype=np.int64, count=len(rec_rows))
    rows = np.concatenate(rec_rows)
    steps = np.repeat(np.arange(sizes.size, dtype=np.int64), sizes)
    keep = steps <= finish[rows]
    rows, steps = rows[keep], steps[keep]
    lane_start = np.r_[0, np.cumsum(finish + 1)[:-1]]
    dest = lane_start[rows] + steps
    total = int((finish + 1).sum())
    flat = np.empty(total, dtype=np.int32)
    ends = np.zeros(total, dtype=bool)
    flat[dest] = np.concatenate(rec_states)[keep]
    ends[dest] = np.concatenate(rec_ends)[keep]
    return flat, ends


#: a level lane draws this many times fewer excursions than a q₀ lane (its excursions are long)
LEVEL_DIVISOR = 4


def lane_targets(kinds: IntArray, per_lane: int) -> IntArray:
    """Excursions each lane contributes: ``per_lane`` for q₀ lanes, fewer for level lanes (a fixed count)."""
    return np.where(kinds == 0, int(per_lane), max(1, int(per_lane) // LEVEL_DIVISOR)).astype(np.int64)


_POOL_STATES: dict[tuple, tuple[Any, dict[str, Any]]] = {}


_POOL_LOCK = threading.Lock()


def pool_size_for(tpm: Any, cap: int, lanes: int = POOL_LANES, samples: int = POOL_SAMPLES) -> int:
    """Excursions per lane: ≈ ``samples`` in all, from the TPM's mean excursion length.

    The mean is the observed samples per arrival in the idle state (transitions into (0, 0)
    from another state), at most cap + 1 (an excursion is cut there); a deterministic function
    of the TPM, so the pool is too.
    """
    idle = int(tpm.idle_state)
    rows = np.repeat(np.arange(tpm.n_states), np.diff(tpm.indptr))
    into = (np.asarray(tpm.indices) == idle) & (rows != idle)
    arrivals = float(np.asarray(tpm.counts)[into].sum())
    mean_len = float(np.asarray(tpm.counts).sum()) / arrivals if arrivals > 0 else cap + 1.0
    mean_len = min(max(mean_len, 2.0), cap + 1.0)
    return int(max(4, min(math.ceil(samples / (lanes * mean_len)), 4096)))


def seed_int(root: int, *key: int) -> int:
    """A 63-bit seed from ``SeedSequence(root, spawn_key=key)`` (one generator per sampler run)."""
    ss = np.random.SeedSequence(int(root), spawn_key=tuple(int(k) for k in key))
    return int(ss.generate_state(1, dtype=np.uint64)[0] >> np.uint64(1))


def build_pool(chain: Any, vehicle: Vehicle, pool_seed: int, per_lane: int, cap: int,
               lanes: int = POOL_LANES, cache: bool = True) -> ExcursionPool:
    """One run's excursions of ``chain`` for ``vehicle``, from ``pool_seed`` (cached per chain, seed, size and cap,
    unless not ``cache``)."""
    return build_runs(chain, vehicle, [seed_int(pool_seed, POOL_KEY)], per_lane, cap, lanes, cache=cache,
                      pool_seed=pool_seed)


def build_runs(chain: Any, vehicle: Vehicle, seeds: list[int], per_lane: int, cap: int, lanes: int,
               cache: bool = False, pool_seed: int = 0) -> ExcursionPool:
    """The excursions of sampler runs with ``seeds`` (one set each, :func:`walk_runs`), measured for ``vehicle``;
    ``pool.run_of`` says whose each excursion is."""
    key = (id(chain), tuple(seeds), int(lanes), int(per_lane), int(cap))
    if not cache:
        t0 = time.perf_counter()
        flat, is_end, run_of = walk_runs(chain, seeds, int(lanes), int(per_lane), int(cap))
        return _measure_pool(chain, vehicle, {"flat": flat, "ends": is_end, "run_of": run_of,
                                              "walk_seconds": time.perf_counter() - t0},
                             per_lane, cap, lanes, pool_seed)
    with _POOL_LOCK:  # order tasks run in threads: draw each pool once
        hit = _POOL_STATES.get(key)
        if hit is None or hit[0] is not chain:
            t0 = time.perf_counter()
            flat, is_end, run_of = walk_runs(chain, seeds, int(lanes), int(per_lane), int(cap))
            walk_s = time.perf_counter() - t0
            if len(_POOL_STATES) > 4:
                _POOL_STATES.clear()
            hit = (chain, {"flat": flat, "ends": is_end, "run_of": run_of, "walk_seconds": walk_s})
            _POOL_STATES[key] = hit
    measured = hit[1].setdefault("measured", {})
    vkey = (json.dumps(vehicle.to_dict(), sort_keys=True, default=str), float(chain.dt_s))
    if vkey in measured:                                  # the same pool measured for the same vehicle
        return measured[vkey]
    pool = _measure_pool(chain, vehicle, hit[1], per_lane, cap, lanes, pool_seed)
    with _POOL_LOCK:
        if len(measured) > 4:
            measured.clear()
        measured[vkey] = pool
    return pool


def _measure_pool(chain: Any, vehicle: Vehicle, hit: dict[str, Any], per_lane: int, cap: int, lanes: int,
                  pool_seed: int) -> ExcursionPool:
    """Sums, standstill prefixes and mixture weights of the walked lanes ``hit``."""
    flat = hit["flat"]
    t0 = time.perf_counter()
    idle = int(chain.start)
    prev = np.concatenate([[idle], flat[:-1]])
    ends = np.flatnonzero(hit["ends"])
    starts = np.concatenate([[0], ends[:-1] + 1])
    prev[starts] = idle                               # every excursion follows an idle sample
    length = ends - starts + 1
    m = length.size
    offsets = np.concatenate([[0], np.cumsum(length)]).astype(np.int64)
    sb = chain.speed_bin
    ns = int(chain.bin_speed_mps.size)
    pair_idx = sb[prev] * ns + sb[flat]
    table, scale = pair_table(chain, vehicle)
    exc_of = np.repeat(np.arange(m, dtype=np.int64), length)
    local = np.arange(flat.size, dtype=np.int64) - offsets[exc_of] + 1
    ss = np.flatnonzero(sb[flat] == 0)
    sums = np.empty((m, 5), dtype=np.int64)
    prefix = np.empty((ss.size, 5), dtype=np.int64)
    for c in range(5):
        w = np.ascontiguousarray(table[:, c])[pair_idx]
        cs = np.cumsum(w)
        base = np.concatenate([[0], cs])[offsets[:-1]]
        sums[:, c] = cs[ends] - base
        prefix[:, c] = cs[ss] - base[exc_of[ss]]
    stride = int(cap) + 2
    overlong = length > cap
    kern = build_kernels(chain)
    kinds = lane_kinds(kern, int(lanes))
    share = np.bincount(kinds, weights=lane_targets(kinds, per_lane), minlength=1 + kern.levels)
    share = share / share.sum()
    vmax = np.maximum.reduceat(sb[flat], offsets[:-1])
    last = flat[np.maximum(ends - 1, 0)]
    w = mixture_weights(kern, share, vmax, overlong, last)
    info = {"excursions": int(m), "samples": int(flat.size), "lanes": int(lanes), "per_lane": int(per_lane),
            "pool_seed": int(pool_seed), "mean_length": float(length.mean()), "overlong": int(overlong.sum()),
            "walk_seconds": hit["walk_seconds"], "sums_seconds": time.perf_counter() - t0,
            "kernel_shares": share.tolist(), **kern.describe(),
            "effective_size": float(w.sum() ** 2 / (w * w).sum())}
    return ExcursionPool(states=flat, offsets=offsets, length=length.astype(np.int64), sums=sums,
                         ss_key=exc_of[ss] * stride + local[ss], ss_pos=local[ss], ss_prefix=prefix,
                         stride=stride, overlong=overlong, scale=scale, w=w, cum_w=np.cumsum(w), vmax=vmax,
                         info=info, run_of=hit["run_of"])


__all__ = ["POOL_KEY", "POOL_LANES", "POOL_SAMPLES", "RUN_LANES", "RUN_PER_LANE", "RUN_POOL_KEY", "ExcursionPool", "build_pool", "build_runs", "lane_targets", "pool_size_for", "seed_int", "walk_runs"]
