"""Generate candidate driving cycles from a category's Markov chain (METHOD §5, paper C §5.2).

Chain compilation (:func:`compile_chain`, once per TPM × acceleration limit × Δt)
-------------------------------------------------------------------------------
Starting from the TPM's counts (:class:`tasks.markov.tpm.TransitionMatrix`):

1. **Dead ends** (states with no outgoing transitions) follow the TPM's policy
   ``reroute-same-speed``: every transition *into* a dead end j is redirected to
   ``tpm.reroute(j)`` (the live state of the same speed bin with the nearest acceleration),
   so the chain continues from there. Because the speed bin is kept, the played-back trace is
   the same as if the chain had stopped in j; in the rare case the speed bin has no live state
   the trace takes the rerouted state's speed, and step 2 then checks that speed.
2. **Acceleration limit** a_max(v): a transition i → j is masked when the speed step it plays
   back exceeds the limit at the speed it starts from,
   ``(v_j − v_i)/Δt > a_max(v_i)`` (the constraint form of METHOD §7,
   v_{i+1} − v_i ≤ a_max(v_i) Δt), with v = ``tpm.speed_of``. The limit is
   :func:`tasks.vehicle.a_max_mps2` by default, or the vehicle's own curve (a callable, a
   constant, or a table of (speed [m/s], a_max [m/s²]) points interpolated linearly).
3. **Return to standstill**: transitions into states that, after masking, have no way back to a
   standstill state (speed bin 0), or no outgoing transition at all, are removed, repeatedly,
   until every state the chain can reach has a path back to standstill.
4. Rows are renormalised (probabilities ∝ the remaining counts).

The result is a compact CSR (:class:`Chain`) with, per row, Walker/Vose **alias tables**
(threshold q and alias next-state per entry): with one uniform u, x = u·m, i = ⌊x⌋, the next
state is entry i if x − i < q_i, else its alias — O(1) per draw, so many chains advance together
in a handful of numpy gathers per step. (The row-shifted cumulative array ``cum``, r + P_r(≤ j),
is kept for reference and for baselines that use ``searchsorted``.)

Playback (states → speed trace)
-------------------------------
As in :meth:`TransitionMatrix.trace`: a state sequence s_0, s_1, … is the trace
``v_n = speed_of(s_n)`` (speed bin centres, bin 0 = exactly 0 m/s), one sample per Δt. The
acceleration component of a state is the chain's memory; by step 2 every played-back step obeys
v_{n+1} − v_n ≤ a_max(v_n) Δt. The acceleration of the trace is measured with
:func:`tasks.vehicle.acceleration`, as everywhere else.

Stopping
--------
Every chain starts in the idle state (0, 0) (``tpm.idle_state``; sample 0 of the trace is 0 m/s)
and stops at the first sample n ≥ N − 1 (N = duration_s / Δt samples) whose speed bin is 0, so a
trace has at least N samples and starts and ends at standstill. A chain that has not stopped
after ``cap_factor · N`` samples is **discarded** (counted as ``capped``).

Reproducibility
---------------
Candidate k of seed s draws its uniforms from its own generator
``np.random.Generator(np.random.PCG64(np.random.SeedSequence(s, spawn_key=(k,))))`` — the k-th
child of ``SeedSequence(s).spawn(...)`` — in blocks of :data:`UNIFORM_BLOCK`, and uses its n-th
uniform for its n-th step. Which chains share a vectorised step, how many there are (the
stream ramps up from :data:`RAMP_FROM` chains to ``batch``), and which process runs them
therefore do not change candidate k: the outcome of every k is a pure function of (TPM, limit,
Δt, N, cap, s, k), and the selected set is the n smallest accepted k.

Judging
-------
A finished chain is first *screened*: its α, β, γ are summed from per-(speed bin, speed bin)
tables built once with :func:`tasks.vehicle.modes` (:class:`Screen`; equal to
:func:`tasks.measures.abg` up to summation order); only chains within ψ (plus 10⁻⁹ relative
slack) are judged on their trace by :func:`tasks.markov.select.evaluate_batch`, which is the
decision of record (ψ and every further criterion), and accepted candidates are re-measured with
:func:`tasks.measures.measure`.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from equicycle.errors import GenerationError, InputError
from equicycle.units import KMH_PER_MPS
from tasks.cycles import Cycle, write_cycle
from tasks.markov.select import (
    Criteria,
    Targets,
    evaluate_batch,
    parse_psi,
    pad_traces,
    targets_from,
)
from tasks.markov.tpm import TransitionMatrix
from tasks.measures import measure
from tasks.vehicle import Vehicle, a_max_mps2, load_vehicle

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

#: uniforms drawn per refill of one chain's stream (part of the reproducibility contract)
UNIFORM_BLOCK = 1024
#: default number of chains advanced together in one vectorised step
DEFAULT_BATCH = 2048
#: refills of the uniform blocks and the cap are checked every this many steps
CHECK_EVERY = 16
#: chains running at the start of a stream (doubling every N/2 steps up to the batch size)
RAMP_FROM = 128
#: a chain still moving after cap_factor · N samples is discarded
DEFAULT_CAP_FACTOR = 3.0
#: default bound on the number of candidates tried before giving up
DEFAULT_MAX_TRIES = 200_000
#: stop early when the first this many candidates all failed to return to standstill
STALL_TRIES = 500
#: tolerance of the a_max mask [m/s²] (the mask keeps (v_j − v_i)/Δt ≤ a_max(v_i) + this)
A_MAX_TOL_MPS2 = 1e-9

# outcome codes of one candidate
REJECTED, ACCEPTED, CAPPED = 0, 1, 2

# ---------------------------------------------------------------------------------------
# acceleration limit
# ---------------------------------------------------------------------------------------
def resolve_a_max(a_max: Any = None, vehicle: Vehicle | None = None) -> tuple[Callable[[FloatArray], FloatArray], str]:
    """The acceleration limit as a vectorised function of speed [m/s] → [m/s²], and a label.

    ``a_max`` may be None (the vehicle's ``extra["a_max"]`` if it has one, else the fleet limit
    :func:`tasks.vehicle.a_max_mps2`), ``"none"``/``inf`` (no limit), a positive number
    (constant), a callable, or a table: ``(speeds_mps, limits_mps2)`` or a mapping with keys
    ``v_mps`` and ``a_mps2`` (linear interpolation, constant beyond the ends).
    """
    if a_max is None and vehicle is not None and vehicle.extra.get("a_max") is not None:
        a_max = vehicle.extra["a_max"]
    if a_max is None or (isinstance(a_max, str) and a_max == "paper"):
        return (lambda v: np.asarray(a_max_mps2(v), dtype=float)), "paper-c"
    if isinstance(a_max, str) and a_max.lower() in ("none", "inf", "off"):
        return (lambda v: np.full(np.shape(v), np.inf)), "none"
    if callable(a_max):
        return (lambda v: np.broadcast_to(np.asarray(a_max(np.asarray(v, dtype=float)), dtype=float),
                                          np.shape(v))), getattr(a_max, "__name__", "callable")
    if isinstance(a_max, (int, float)) and not isinstance(a_max, bool):
        c = float(a_max)
        if not (c > 0):
            raise InputError(f"a_max={a_max!r} m/s² must be positive (or 'none' for no limit)", where="a_max")
        return (lambda v: np.full(np.shape(v), c)), f"const {c:g}"
    if isinstance(a_max, Mapping):
        try:
            a_max = (a_max["v_mps"], a_max["a_mps2"])
        except KeyError:
            raise InputError(f"a_max table needs keys 'v_mps' and 'a_mps2', got {sorted(a_max)}",
                             where="a_max") from None
    try:
        vs = np.asarray(a_max[0], dtype=float)
        as_ = np.asarray(a_max[1], dtype=float)
    except (TypeError, IndexError, ValueError):
        raise InputError(f"a_max {a_max!r}: expected None, a number, a callable or a (v_mps, a_mps2) table",
                         where="a_max") from None
    if vs.ndim != 1 or vs.shape != as_.shape or vs.size < 1 or np.any(np.diff(vs) <= 0) \
            or not np.all(np.isfinite(as_)) or np.any(as_ <= 0):
        raise InputError("a_max table: speeds must be strictly increasing and limits positive and finite, "
                         "both 1-D of the same length", where="a_max")
    return (lambda v: np.interp(np.asarray(v, dtype=float), vs, as_)), f"table({vs.size} points)"


# ---------------------------------------------------------------------------------------
# compiled chain
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Chain:
    """A TPM compiled for generation: masked, pruned, renormalised, with row-shifted cumulatives.

    indptr, indices : CSR of the remaining transitions (rows = source states).
    cum : row-shifted cumulative probabilities aligned with ``indices`` (module docstring).
    speed_mps : played-back speed of every state. [m/s]
    standstill : True for states of speed bin 0.
    start : the idle state (0, 0).
    info : counts of rerouted, masked and pruned transitions, the a_max label, Δt.
    """

    indptr: IntArray
    indices: IntArray
    cum: FloatArray
    speed_mps: FloatArray
    standstill: npt.NDArray[np.bool_]
    start: int
    dt_s: float
    alias_q: FloatArray
    alias_next: IntArray
    speed_bin: IntArray
    bin_speed_mps: FloatArray
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def n_states(self) -> int:
        return int(self.speed_mps.size)

    def probs(self) -> FloatArray:
        """Renormalised probabilities aligned with ``indices``."""
        rows = np.repeat(np.arange(self.n_states), np.diff(self.indptr))
        c = self.cum - rows
        prev = np.concatenate([[0.0], c[:-1]])
        first = np.zeros(c.size, dtype=bool)
        first[self.indptr[:-1][np.diff(self.indptr) > 0]] = True
        prev[first] = 0.0
        return c - prev


def _csr(rows: IntArray, cols: IntArray, w: npt.NDArray, n: int) -> tuple[IntArray, IntArray, npt.NDArray]:
    """Sorted CSR (duplicates summed) of the triplets (rows, cols, w)."""
    key = rows.astype(np.int64) * n + cols.astype(np.int64)
    uk, inv = np.unique(key, return_inverse=True)
    ww = np.bincount(inv, weights=w, minlength=uk.size)
    r = uk // n
    indptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(np.bincount(r, minlength=n), out=indptr[1:])
    return indptr, (uk % n).astype(np.int64), ww


def _can_reach(targets: npt.NDArray[np.bool_], rows: IntArray, cols: IntArray, n: int) -> npt.NDArray[np.bool_]:
    """States from which some ``targets`` state is reachable along (rows → cols) edges."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import breadth_first_order

    # reversed graph plus a super source (node n) linked to every target
    src = np.concatenate([cols, np.full(int(targets.sum()), n)])
    dst = np.concatenate([rows, np.flatnonzero(targets)])
    g = coo_matrix((np.ones(src.size), (src, dst)), shape=(n + 1, n + 1)).tocsr()
    order = breadth_first_order(g, n, directed=True, return_predecessors=False)
    out = np.zeros(n + 1, dtype=bool)
    out[order] = True
    return out[:n]


_CHAIN_CACHE: dict[tuple, Chain] = {}


def compile_chain(tpm: TransitionMatrix, a_max: Any = None, vehicle: Vehicle | None = None,
                  dt_s: float | None = None) -> Chain:
    """Compile ``tpm`` for generation under an acceleration limit (module docstring, steps 1–4).

    Cached per (TPM contents, limit values at the TPM's speeds, Δt), so repeated calls are free.
    Raises :class:`GenerationError` if the TPM has no transitions or the idle state cannot start
    a chain that returns to standstill.
    """
    dt = float(dt_s if dt_s is not None else tpm.meta.get("dt_s", 1.0))
    fn, label = resolve_a_max(a_max, vehicle)
    n = tpm.n_states
    speed = np.asarray(tpm.speed_of(np.arange(n)), dtype=float)
    amax_state = np.asarray(fn(speed), dtype=float)
    key = (hash(np.asarray(tpm.indptr).tobytes()), hash(np.asarray(tpm.indices).tobytes()),
           hash(np.asarray(tpm.counts).tobytes()), tpm.speed_bin_mps, tpm.n_accel, dt, hash(amax_state.tobytes()))
    hit = _CHAIN_CACHE.get(key)
    if hit is not None:
        return hit
    where = f"TPM {tpm.meta.get('tpm_id', tpm.meta.get('category', '?'))}"
    if tpm.counts.size == 0 or tpm.counts.sum() == 0:
        raise GenerationError(f"{where} has no transitions (a category with no drives?); "
                              "ingest drives for the category or choose another one", where=where)
    rows = np.repeat(np.arange(n, dtype=np.int64), np.diff(tpm.indptr))
    cols = np.asarray(tpm.indices, dtype=np.int64)
    w = np.asarray(tpm.counts, dtype=float)
    # 1. dead ends → reroute
    live = np.diff(tpm.indptr) > 0
    dead_into = ~live[cols]
    n_rerouted = int(dead_into.sum())
    if n_rerouted:
        uniq = np.unique(cols[dead_into])
        lut = dict(zip(uniq.tolist(), np.atleast_1d(tpm.reroute(uniq)).tolist()))
        cols = cols.copy()
        cols[dead_into] = [lut[c] for c in cols[dead_into].tolist()]
    # 2. a_max mask on the played-back step
    ok = (speed[cols] - speed[rows]) / dt <= amax_state[rows] + A_MAX_TOL_MPS2
    n_masked = int((~ok).sum())
    rows, cols, w = rows[ok], cols[ok], w[ok]
    # 3. prune until every remaining state continues and can return to standstill
    standstill = np.asarray(tpm.speed_bin_of(np.arange(n)) == 0)
    n_before = rows.size
    while True:
        has_out = np.bincount(rows, minlength=n) > 0
        good = has_out & _can_reach(standstill & has_out, rows, cols, n)
        keep = good[rows] & good[cols]
        if keep.all():
            break
        rows, cols, w = rows[keep], cols[keep], w[keep]
    n_pruned = n_before - rows.size
    try:
        start = int(tpm.idle_state)
    except InputError:
        raise GenerationError(f"{where}: the idle state (v, a) = (0, 0) is outside the TPM grid; "
                              "the drives never stand still", where=where) from None
    if rows.size == 0 or not np.any(rows == start):
        raise GenerationError(
            f"{where}: no chain can start from standstill (0, 0) and return to it under the acceleration "
            f"limit {label} (all {n_masked} masked / {n_pruned} pruned transitions considered); "
            "use drives that start and stop, or a weaker limit", where=where, a_max=label)
    # 4. renormalise → row-shifted cumulative
    indptr, indices, ww = _csr(rows, cols, w, n)
    cs = np.cumsum(ww)
    rowsum = np.add.reduceat(ww, indptr[:-1][np.diff(indptr) > 0]) if ww.size else ww
    r_of = np.repeat(np.arange(n, dtype=np.int64), np.diff(indptr))
    base = np.concatenate([[0.0], cs])[indptr[:-1]]
    tot = np.zeros(n)
    tot[np.diff(indptr) > 0] = rowsum
    within = (cs - base[r_of]) / tot[r_of]
    last = indptr[1:][np.diff(indptr) > 0] - 1
    within[last] = 1.0
    cum = r_of + within
    p = within - np.concatenate([[0.0], within[:-1]])
    first = indptr[:-1][np.diff(indptr) > 0]
    p[first] = within[first]
    q, alias_next = _alias_tables(indptr, indices, p)
    chain = Chain(indptr=indptr, indices=indices, cum=cum, speed_mps=speed, standstill=standstill,
                  start=start, dt_s=dt, alias_q=q, alias_next=alias_next,
                  speed_bin=np.asarray(tpm.speed_bin_of(np.arange(n)), dtype=np.int64),
                  bin_speed_mps=np.asarray(tpm.speed_of(np.arange(tpm.n_speed) * tpm.n_accel), dtype=float),
                  info={"a_max": label, "dt_s": dt, "n_transitions_in": int(tpm.indices.size),
                        "n_rerouted": n_rerouted, "n_masked": n_masked, "n_pruned": n_pruned,
                        "n_transitions": int(indices.size),
                        "n_states_live": int(np.count_nonzero(np.diff(indptr))),
                        "dead_end_policy": tpm.meta.get("dead_end_policy", "reroute-same-speed")})
    if len(_CHAIN_CACHE) > 16:
        _CHAIN_CACHE.clear()
    _CHAIN_CACHE[key] = chain
    return chain


# ---------------------------------------------------------------------------------------
# vectorised generation
# ---------------------------------------------------------------------------------------
def candidate_rng(seed: int, k: int) -> np.random.Generator:
    """The generator of candidate k of seed s (the k-th child of ``SeedSequence(s)``)."""
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(int(seed), spawn_key=(int(k),))))


def _alias_tables(indptr: IntArray, indices: IntArray, probs: FloatArray) -> tuple[FloatArray, IntArray]:
    """Walker/Vose alias tables per row: (threshold q, alias next-state) aligned with ``indices``.

    Drawing from row r with m entries at offset o and one uniform u ∈ [0, 1): x = u m,
    i = ⌊x⌋, next = indices[o+i] if x − i < q[o+i] else alias[o+i]. Exact for the row's
    probabilities (up to rounding), O(1) per draw.
    """
    q = np.ones(indices.size)
    alias = indices.copy()
    deg = np.diff(indptr)
    for r in np.flatnonzero(deg > 1).tolist():
        lo, hi = int(indptr[r]), int(indptr[r + 1])
        m = hi - lo
        sc = (probs[lo:hi] * m).tolist()
        small = [i for i in range(m) if sc[i] < 1.0]
        large = [i for i in range(m) if sc[i] >= 1.0]
        qq = [1.0] * m
        al = list(range(m))
        while small and large:
            sm, lg = small.pop(), large[-1]
            qq[sm] = sc[sm]
            al[sm] = lg
            sc[lg] -= 1.0 - sc[sm]
            if sc[lg] < 1.0:
                large.pop()
                small.append(lg)
        q[lo:hi] = qq
        alias[lo:hi] = indices[lo:hi][al]
    return q, alias


class Screen:
    """Running α, β, γ sums during generation, to judge most chains without their trace.

    Every step n ≥ 1 of a finished chain's played-back trace contributes, for the speed-bin pair (v_{n−1}, v_n), the
    row ``[T·v_n³, T·v_n, T·(v_n² − v_{n−1}²)/2, v_n]`` of a table built once per vehicle with
    :func:`tasks.vehicle.modes` (T = 1 when that function calls sample n traction), so the sums
    give α = Σ₀/Σ₃, β = Σ₁/Σ₃, γ = Σ₂/(Σ₃ Δt) exactly as :func:`tasks.measures.abg` (up to the
    order of summation). The screen passes chains within ψ·(1 + 10⁻⁹) + 10⁻¹²; those are then
    judged on their trace by :func:`tasks.markov.select.evaluate_batch` (the decision of record).
    """

    def __init__(self, chain: Chain, vehicle: Vehicle, targets: Targets, psi: tuple[float, float, float]) -> None:
        from tasks.vehicle import TRACTION, modes

        v = chain.bin_speed_mps
        self.n_speed = int(v.size)
        vi = np.repeat(v, v.size)
        vj = np.tile(v, v.size)
        trac = (modes(vehicle, np.stack([vi, vj], axis=1), chain.dt_s)[:, 1] == TRACTION).astype(float)
        self.weights = np.stack([trac * vj**3, trac * vj, trac * 0.5 * (vj**2 - vi**2), vj], axis=1)
        self.columns = [np.ascontiguousarray(c) for c in self.weights.T]
        self.speed_bin = chain.speed_bin
        self.dt = chain.dt_s
        self.target = np.asarray(targets.as_tuple())
        self.limit = np.asarray(psi) * (1 + 1e-9) + 1e-12

    def __call__(self, acc: FloatArray) -> tuple[FloatArray, npt.NDArray[np.bool_]]:
        """(θ/θ′ − 1 as (m, 3), passes) from summed table rows (m, 4)."""
        with np.errstate(invalid="ignore", divide="ignore"):
            th = np.stack([acc[:, 0] / acc[:, 3], acc[:, 1] / acc[:, 3], acc[:, 2] / (acc[:, 3] * self.dt)], axis=1)
            rel = th / self.target[None, :] - 1.0
        ok = np.all(np.abs(rel) <= self.limit[None, :], axis=1) & (acc[:, 3] > 0)
        return rel, ok

    def judge_many(self, seqs: Sequence[npt.ArrayLike]) -> tuple[FloatArray, npt.NDArray[np.bool_]]:
        """(θ/θ′ − 1 as (m, 3), passes) of m state sequences, in one vectorised pass."""
        lengths = np.array([len(q) - 1 for q in seqs], dtype=np.int64)
        sbs = [self.speed_bin[q] for q in seqs]
        idx = np.concatenate([b[:-1] * self.n_speed + b[1:] for b in sbs])
        starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
        acc = np.stack([np.add.reduceat(c[idx], starts) for c in self.columns], axis=1)
        acc[lengths == 0] = 0.0
        return self(acc)


class ChainStream:
    """Advance many chains at once; candidates k_start… are loaded into free slots as others end.

    Iterate to get ``(k, states)`` as chains end (``states`` is None for a capped chain), in
    completion order. Lower :attr:`limit` to stop loading candidates ≥ limit (chains already
    running with k ≥ limit are dropped). ``states`` are int32 state ids. Each step takes every active chain's next uniform from
    its own stream (:func:`candidate_rng`, drawn in blocks of :data:`UNIFORM_BLOCK`) and its next
    state from the alias tables.
    """

    def __init__(self, chain: Chain, seed: int, k_start: int, k_stop: int, n_min: int, cap: int,
                 slots: int = DEFAULT_BATCH, deadline: float | None = None) -> None:
        self.chain, self.seed, self.n_min, self.cap = chain, int(seed), int(n_min), int(cap)
        self.next_k, self.limit = int(k_start), int(k_stop)
        self.slots = max(1, min(int(slots), max(1, self.limit - self.next_k)))
        self.deadline = deadline
        self.states_generated = 0

    def __iter__(self) -> Iterator[tuple[int, npt.NDArray[np.int32] | None]]:
        ch, B, S, cap, E = self.chain, UNIFORM_BLOCK, self.slots, self.cap, CHECK_EVERY
        off, deg, q = ch.indptr[:-1], np.diff(ch.indptr), ch.alias_q
        degf = deg.astype(float)
        # next state of alias entry e: pair[2e] if the draw is below q[e], else pair[2e + 1]
        pair = np.stack([ch.indices, ch.alias_next], axis=1).reshape(-1)
        standstill = ch.standstill
        # Buffer row r holds a chain's trace ([r·C, (r+1)·C)) and the next BP values of its
        # uniform stream ([r·BP, (r+1)·BP)). Refills and the cap are checked every E steps only,
        # so rows have E spare entries; a refill moves the unused values to the front and appends
        # fresh draws, keeping the stream order.
        C, BP = cap + E, B + E
        buf = np.empty(S * C, dtype=np.int32)
        U = np.empty(S * BP)
        bgs: list[Any] = [None] * S
        cand_of_row = np.full(S, -1, dtype=np.int64)
        free = list(range(S - 1, -1, -1))            # unused buffer rows
        n_min = self.n_min

        def start(r: int) -> bool:
            """Load the next candidate into buffer row r (False when there is none)."""
            if self.next_k >= self.limit:
                return False
            k = self.next_k
            self.next_k += 1
            cand_of_row[r] = k
            bgs[r] = candidate_rng(self.seed, k)
            bgs[r].random(out=U[r * BP:(r + 1) * BP])
            buf[r * C] = ch.start
            return True

        def grow(count: int) -> IntArray:
            new = []
            while free and len(new) < count and start(free[-1]):
                new.append(free.pop())
            return np.asarray(new, dtype=np.int64)

        # per active chain, compact arrays in the same order: buffer row, state, the flat index of
        # the next trace sample (bp) and of the next uniform (up). The number of active chains
        # ramps up from RAMP_FROM, doubling every n_min/2 steps, so a small request ends early.
        row = grow(min(S, RAMP_FROM))
        state = np.full(row.size, ch.start, dtype=np.int64)
        bp = row * C + 1
        up = row * BP
        bmin = row * C + n_min
        half = max(1, n_min // 2)
        step = 0
        while row.size:
            x = U[up] * degf[state]
            i = x.astype(np.int64)
            e = off[state] + i
            nxt = pair[2 * e + (x - i >= q[e])]
            buf[bp] = nxt
            bp += 1
            up += 1
            state = nxt
            self.states_generated += row.size
            step += 1
            fin = standstill[nxt] & (bp >= bmin)
            check = step % E == 0
            if check:
                fin |= bp - row * C >= cap
                used = up - row * BP
                for j in np.flatnonzero(used >= B).tolist():
                    r, o = int(row[j]), int(used[j])
                    seg = U[r * BP:(r + 1) * BP]
                    seg[:BP - o] = seg[o:]
                    bgs[r].random(out=seg[BP - o:])
                    up[j] = r * BP
            changed = False
            if fin.any():
                keep = np.ones(row.size, dtype=bool)
                for j in np.flatnonzero(fin).tolist():
                    r = int(row[j])
                    k = int(cand_of_row[r])
                    n = int(bp[j]) - r * C
                    if k < self.limit:
                        # stopped at its first standstill after N samples, unless that came after the cap
                        yield k, (buf[r * C:r * C + n].copy() if n <= cap and standstill[state[j]] else None)
                    if start(r):
                        state[j], bp[j], up[j] = ch.start, r * C + 1, r * BP
                    else:
                        keep[j] = False
                        free.append(r)
                if self.limit < self.next_k:
                    keep &= cand_of_row[row] < self.limit
                if not keep.all():
                    row, state, bp, up = row[keep], state[keep], bp[keep], up[keep]
                    changed = True
            if check and free and self.next_k < self.limit:
                want = min(S, int(RAMP_FROM * 2.0 ** (step / half)))
                if want > row.size:
                    new = grow(want - row.size)
                    if new.size:
                        row = np.concatenate([row, new])
                        state = np.concatenate([state, np.full(new.size, ch.start, dtype=np.int64)])
                        bp = np.concatenate([bp, new * C + 1])
                        up = np.concatenate([up, new * BP])
                        changed = True
            if changed:
                bmin = row * C + n_min
            if self.deadline is not None and step % 64 == 0 and time.monotonic() > self.deadline:
                raise _Timeout()


class _Timeout(Exception):
    pass


def generate_states(chain: Chain, seed: int, ks: Sequence[int] | range, duration_s: float,
                    cap_factor: float = DEFAULT_CAP_FACTOR, batch: int = DEFAULT_BATCH) -> dict[int, IntArray | None]:
    """State sequences of candidates ``ks`` (a contiguous range) → {k: states or None if capped}."""
    ks = range(ks.start, ks.stop) if isinstance(ks, range) else ks
    ks = list(ks)
    if not ks:
        return {}
    n_min, cap = _lengths(duration_s, chain.dt_s, cap_factor)
    out: dict[int, IntArray | None] = {}
    lo, hi = min(ks), max(ks) + 1
    want = set(ks)
    for k, st in ChainStream(chain, seed, lo, hi, n_min, cap, batch):
        if k in want:
            out[k] = st
    return out


def _lengths(duration_s: float, dt: float, cap_factor: float) -> tuple[int, int]:
    if not (math.isfinite(duration_s) and duration_s > 0):
        raise InputError(f"duration_s={duration_s!r} s must be positive", where="generate")
    if not (math.isfinite(cap_factor) and cap_factor >= 1.0):
        raise InputError(f"cap_factor={cap_factor!r} must be ≥ 1", where="generate")
    n = max(2, int(round(duration_s / dt)))
    return n, max(n + 1, int(math.ceil(cap_factor * n)))


# ---------------------------------------------------------------------------------------
# generate + select
# ---------------------------------------------------------------------------------------
@dataclass
class Candidate:
    """One selected cycle: candidate index k of seed ``seed``, its cycle and its measures."""

    k: int
    seed: int
    cycle: Cycle
    measures: dict[str, Any]
    rel_dev: dict[str, float]          # θ/θ′ − 1 for alpha, beta, gamma (signed)
    sa_distance: float | None = None
    how: str = "rejection"             # rejection (chains or excursions) or mcmc

    @property
    def file_name(self) -> str:
        return f"cand_s{self.seed}_k{self.k:05d}.parquet"

    def summary(self) -> dict[str, Any]:
        m = self.measures
        return {"k": self.k, "alpha": m["alpha"], "beta": m["beta"], "gamma": m["gamma"], "rel_dev": self.rel_dev,
                "duration_s": m["duration_s"], "distance_m": m["distance_m"],
                "mean_pos_speed_kmh": m["mean_pos_speed_mps"] * KMH_PER_MPS, "idle_share": m["idle_share"],
                "sa_distance": self.sa_distance, "how": self.how}


@dataclass
class GenerationResult:
    """Outcome of :func:`generate_candidates`.

    tried : candidates k = 0 … tried−1 were generated and judged (all of them, deterministically).
    accepted : how many of those met every criterion (= len(candidates) unless partial).
    capped : how many never returned to standstill within the cap (discarded); with the
        conditioned method, how many excursion-level trials were longer than the cap.
    seconds : wall-clock time. [s]
    """

    candidates: list[Candidate]
    tried: int
    accepted: int
    capped: int
    seconds: float
    states_generated: int
    targets: Targets
    psi: tuple[float, float, float]
    seed: int
    duration_s: float
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def acceptance_rate(self) -> float:
        return self.accepted / self.tried if self.tried else 0.0

    def summary(self) -> dict[str, Any]:
        return {"tried": self.tried, "accepted": self.accepted, "capped": self.capped,
                "acceptance_rate": self.acceptance_rate, "seconds": self.seconds,
                "states_generated": self.states_generated, "seed": self.seed, "duration_s": self.duration_s,
                "targets": self.targets.as_dict(), "psi": list(self.psi), **self.meta}


@dataclass
class _ChunkResult:
    k0: int
    k1: int
    codes: npt.NDArray[np.int8]                      # outcome of every k in [k0, k1)
    accepted: dict[int, tuple[FloatArray, float | None]]  # k → (speed trace, sa distance)
    best: tuple[float, int, list[float]] | None       # (max |rel dev|/ψ, k, rel devs) of the closest
    states: int
    truncated_at: int | None = None                   # set when the chunk stopped early (enough found)
    timed_out: bool = False


class _Job:
    """Everything a worker needs to judge candidates (pickled once per worker process)."""

    def __init__(self, chain: Chain, vehicle: Vehicle, targets: Targets, psi: tuple[float, float, float],
                 criteria: Criteria | None, seed: int, n_min: int, cap: int, batch: int,
                 tpm_grid: dict[str, Any] | None) -> None:
        self.chain, self.vehicle, self.targets, self.psi = chain, vehicle, targets, psi
        self.criteria, self.seed, self.n_min, self.cap, self.batch = criteria, seed, n_min, cap, batch
        self.tpm_grid = tpm_grid

    def run(self, k0: int, k1: int, want: int | None = None, deadline: float | None = None,
            progress: Callable[[int, int], None] | None = None, eval_every: int = 256) -> _ChunkResult:
        """Judge candidates [k0, k1); with ``want``, stop once the ``want`` lowest accepted k are known."""
        codes = np.full(k1 - k0, -1, dtype=np.int8)
        accepted: dict[int, tuple[FloatArray, float | None]] = {}
        best: tuple[float, int, list[float]] | None = None
        screen = Screen(self.chain, self.vehicle, self.targets, self.psi)
        stream = ChainStream(self.chain, self.seed, k0, k1, self.n_min, self.cap, self.batch, deadline)
        psi_arr = np.asarray(self.psi)
        pend_k: list[int] = []
        pend_v: list[FloatArray] = []
        raw_k: list[int] = []
        raw_s: list[npt.NDArray[np.int32]] = []

        def screen_raw() -> None:
            nonlocal best
            if not raw_k:
                return
            rel, ok = screen.judge_many(raw_s)
            sc = np.max(np.abs(rel) / psi_arr[None, :], axis=1)
            sc = np.where(np.isfinite(sc), sc, np.inf)
            j = int(np.argmin(sc))
            if math.isfinite(sc[j]) and (best is None or (float(sc[j]), raw_k[j]) < (best[0], best[1])):
                best = (float(sc[j]), raw_k[j], rel[j].tolist())
            for i, k in enumerate(raw_k):
                if ok[i]:
                    pend_k.append(k)
                    pend_v.append(self.chain.speed_mps[raw_s[i]])
                else:
                    codes[k - k0] = REJECTED
            raw_k.clear()
            raw_s.clear()
        frontier = k0  # every k < frontier is judged

        def flush() -> None:
            nonlocal best
            screen_raw()
            if not pend_k:
                return
            ok, rel, sad = evaluate_batch(self.vehicle, pend_v, self.chain.dt_s, self.targets, self.psi,
                                          self.criteria, self.tpm_grid)
            for i, k in enumerate(pend_k):
                codes[k - k0] = ACCEPTED if ok[i] else REJECTED
                if ok[i]:
                    accepted[k] = (pend_v[i], None if sad is None else float(sad[i]))
            score = np.max(np.abs(rel) / np.asarray(self.psi), axis=1)
            score = np.where(np.isfinite(score), score, np.inf)
            j = int(np.argmin(score))
            if best is None or (score[j], pend_k[j]) < (best[0], best[1]):
                best = (float(score[j]), pend_k[j], rel[j].tolist())
            pend_k.clear()
            pend_v.clear()

        judged_since = 0
        timed_out = False
        try:
            for k, st in stream:
                if st is None:
                    codes[k - k0] = CAPPED
                else:
                    raw_k.append(k)
                    raw_s.append(st)
                judged_since += 1
                if len(raw_k) >= eval_every:
                    flush()
                if want is not None and judged_since >= 64:
                    judged_since = 0
                    flush()
                    while frontier < k1 and codes[frontier - k0] >= 0:
                        frontier += 1
                    acc_k = sorted(accepted)
                    if progress is not None:
                        progress(frontier, sum(1 for a in acc_k if a < frontier))
                    if len(acc_k) >= want:
                        kn = acc_k[want - 1]
                        stream.limit = min(stream.limit, kn + 1)
                        if frontier > kn:
                            break
                    if k0 == 0 and frontier >= STALL_TRIES and np.all(codes[:STALL_TRIES] == CAPPED):
                        break  # no chain comes back to standstill: reported by the caller
        except _Timeout:
            timed_out = True
        flush()
        last = k1
        if want is not None:
            acc_k = sorted(accepted)
            if len(acc_k) >= want:
                last = acc_k[want - 1] + 1
        return _ChunkResult(k0, k1, codes, accepted, best, stream.states_generated,
                            truncated_at=last if last < k1 else None, timed_out=timed_out)


_WORKER_JOB: _Job | None = None


def _worker_init(job: _Job) -> None:
    global _WORKER_JOB
    _WORKER_JOB = job


def _worker_run(k0: int, k1: int, want: int, deadline_s: float | None) -> _ChunkResult:
    assert _WORKER_JOB is not None
    deadline = None if deadline_s is None else time.monotonic() + deadline_s
    return _WORKER_JOB.run(k0, k1, want=want, deadline=deadline)


def generate_candidates(tpm: TransitionMatrix, targets: Any, vehicle: Any = None,
                        psi: Any = (0.06, 0.04, 0.24), duration_s: float = 1220.0, n: int = 10, seed: int = 0,
                        criteria: Criteria | None = None, workers: int = 1, batch: int = DEFAULT_BATCH,
                        max_tries: int = DEFAULT_MAX_TRIES, a_max: Any = None,
                        cap_factor: float = DEFAULT_CAP_FACTOR, time_budget_s: float | None = None,
                        partial_ok: bool = False, chunk: int | None = None,
                        progress: Callable[[int, int], None] | None = None, method: str = "conditioned",
                        pool_seed: int | None = None, max_share: float | None = None) -> GenerationResult:
    """Generate Markov cycles from ``tpm`` and keep the first ``n`` that meet the criteria.

    tpm : the category's transition matrix.
    targets : α′, β′, γ′ — a :class:`Targets`, a mapping, a 3-tuple, a Cycle, a library cycle
        name or a cycle file (measured with ``vehicle``).
    vehicle : parameter set Ω (preset name, file, Vehicle; default ``paper-d``).
    psi : (ψ_α, ψ_β, ψ_γ) or "0.06,0.04,0.24": accept when |1 − θ/θ′| ≤ ψ. [-]
    duration_s : target duration; a chain stops at the first standstill after it. [s]
    n : number of candidates wanted.
    seed : root seed s; candidate k uses :func:`candidate_rng` (s, k).
    criteria : further windows (duration, idle share, distance, mean positive speed) and the
        speed–acceleration distribution distance (:class:`tasks.markov.select.Criteria`).
    workers : processes (1 = in this process). The result does not depend on it.
    batch : chains advanced together per vectorised step (per process). Not in the result.
    max_tries : give up after judging this many candidates.
    a_max : acceleration limit (:func:`resolve_a_max`); default the vehicle's or the fleet's.
    cap_factor : discard chains still moving after cap_factor · N samples.
    time_budget_s : give up after this wall-clock time. [s]
    partial_ok : return fewer than ``n`` candidates instead of raising when max_tries runs out.
    progress : callback(tried, accepted) called now and then.
    method : ``"conditioned"`` (default: the chain conditioned on the window, sampled at the
        excursion level, :mod:`tasks.markov.conditioned`) or ``"rejection"`` (step whole chains,
        keep those inside). Both sample the same law; conditioned is orders of magnitude faster
        where the window is far from the category.
    pool_seed : conditioned: seed of the excursion pool (default ``seed``). Orders pass their
        root seed, so the cycles of one order share one pool.
    max_share : conditioned: the largest share of samples two candidates may take from the same
        pool excursions (default :data:`tasks.markov.conditioned.MAX_SHARE`).

    Returns the ``n`` accepted candidates with the smallest k, with ``tried`` = k_n + 1
    (every k ≤ k_n judged), so the result is the same for any ``workers``/``batch``. With the
    conditioned method k numbers sampler runs, and ``meta["sampler"]`` holds its statistics.
    Raises :class:`GenerationError` on ψ = 0, an empty TPM, chains that never return to
    standstill, or fewer than ``n`` candidates within max_tries / the time budget.
    """
    t0 = time.perf_counter()
    veh = load_vehicle(vehicle)
    tg = targets_from(targets, veh)
    ps = parse_psi(psi)
    if not isinstance(n, (int, np.integer)) or n < 1:
        raise InputError(f"n={n!r}: the number of candidates must be a positive integer", where="generate")
    if not isinstance(max_tries, (int, np.integer)) or max_tries < 1:
        raise InputError(f"max_tries={max_tries!r} must be a positive integer", where="generate")
    if not isinstance(workers, (int, np.integer)) or workers < 1:
        raise InputError(f"workers={workers!r} must be a positive integer", where="generate")
    chain = compile_chain(tpm, a_max=a_max, vehicle=veh)
    n_min, cap = _lengths(duration_s, chain.dt_s, cap_factor)
    crit = criteria
    grid = None
    if crit is not None and crit.sa_hist is not None:
        grid = {"speed_bin_mps": tpm.speed_bin_mps, "accel_bin_mps2": tpm.accel_bin_mps2,
                "n_speed": tpm.n_speed, "n_accel": tpm.n_accel, "accel_offset": tpm.accel_offset}
        crit = crit.normalised(tpm.n_speed, tpm.n_accel)
    deadline = None if time_budget_s is None else time.monotonic() + float(time_budget_s)
    n = int(n)
    max_tries = int(max_tries)
    if method == "conditioned":
        return _generate_conditioned(tpm, chain, veh, tg, ps, crit, grid, n_min, cap, int(seed), n,
                                     int(seed if pool_seed is None else pool_seed), max_share, max_tries, deadline,
                                     partial_ok, progress, t0, float(duration_s), time_budget_s, cap_factor)
    if method != "rejection":
        raise InputError(f"method={method!r}: use 'conditioned' or 'rejection'", where="method")
    job = _Job(chain, veh, tg, ps, crit, int(seed), n_min, cap, int(batch), grid)

    chunks: list[_ChunkResult] = []
    timed_out = False
    if workers == 1:
        chunks.append(job.run(0, max_tries, want=n, deadline=deadline, progress=progress))
        timed_out = chunks[0].timed_out
    else:
        chunk = int(chunk or max(256, int(batch)))
        chunks, timed_out = _run_parallel(job, n, max_tries, int(workers), chunk, deadline, progress)

    codes, accepted, best, states = _merge(chunks, max_tries)
    elapsed = time.perf_counter() - t0
    where = f"TPM {tpm.meta.get('tpm_id', tpm.meta.get('category', '?'))}"
    acc_sorted = sorted(accepted)
    judged = int(np.argmax(codes < 0)) if (codes < 0).any() else codes.size  # contiguous judged prefix
    if len(acc_sorted) >= n and acc_sorted[n - 1] < judged:
        tried = acc_sorted[n - 1] + 1
        sel = acc_sorted[:n]
    else:
        tried = judged
        sel = [k for k in acc_sorted if k < judged]
        cap_n = int((codes[:tried] == CAPPED).sum())
        near = ""
        if best is not None and math.isfinite(best[0]):
            rd = ", ".join(f"{name} {100 * d:+.1f} %" for name, d in zip(("α", "β", "γ"), best[2]))
            near = f"; the closest candidate (k={best[1]}) deviates {rd} (ψ = {', '.join(f'{p:g}' for p in ps)})"
        why = (f"the time budget of {time_budget_s:g} s ran out" if timed_out
               else f"max_tries={max_tries} candidates were judged")
        if tried >= STALL_TRIES and np.all(codes[:STALL_TRIES] == CAPPED):
            tried, cap_n = STALL_TRIES, STALL_TRIES
        if tried and cap_n == tried:
            raise GenerationError(
                f"{where}: none of {tried} chains returned to standstill within the cap of {cap} samples "
                f"({cap_factor:g} × {n_min}); use a longer cap_factor or duration, or drives that stop",
                where=where, tried=tried, capped=cap_n)
        if not partial_ok or not sel:
            raise GenerationError(
                f"{where}: found {len(sel)} of {n} candidates after {tried} tries ({why}; {cap_n} chains did not "
                f"return to standstill within {cap} samples){near}. Loosen ψ or the windows, raise max_tries "
                "or the time budget, or use a category whose drives resemble the target",
                where=where, tried=tried, accepted=len(sel), capped=cap_n, wanted=n)
    cands = []
    for k in sel:
        v, sad = accepted[k]
        cyc = Cycle(f"cand_s{int(seed)}_k{k:05d}", v, chain.dt_s, 0.0,
                    source=f"markov {tpm.meta.get('tpm_id', tpm.meta.get('category', ''))} seed {int(seed)} k {k}")
        m = measure(veh, v, chain.dt_s, where=cyc.name)
        rd = {"alpha": m["alpha"] / tg.alpha - 1.0, "beta": m["beta"] / tg.beta - 1.0,
              "gamma": m["gamma"] / tg.gamma - 1.0}
        cands.append(Candidate(k, int(seed), cyc, m, rd, sad))
    capped = int((codes[:tried] == CAPPED).sum())
    meta = {"method": "rejection", "tpm_id": tpm.meta.get("tpm_id"), "category": tpm.meta.get("category"),
            "dataset_version": tpm.meta.get("dataset_version"), "vehicle": veh.name, "n_min_samples": n_min,
            "cap_samples": cap, "workers": int(workers), "batch": int(batch), "chain": chain.info,
            "criteria": crit.describe() if crit is not None else {}}
    return GenerationResult(cands, tried, len(cands), capped, elapsed, states, tg, ps, int(seed), float(duration_s),
                            meta)


def _generate_conditioned(tpm: TransitionMatrix, chain: Chain, veh: Vehicle, tg: Targets,
                          ps: tuple[float, float, float], crit: Criteria | None, grid: Any, n_min: int, cap: int,
                          seed: int, n: int, pool_seed: int, max_share: float | None, max_runs: int,
                          deadline: float | None, partial_ok: bool, progress: Callable[[int, int], None] | None,
                          t0: float, duration_s: float, time_budget_s: float | None,
                          cap_factor: float) -> GenerationResult:
    """:func:`generate_candidates` with ``method="conditioned"`` (:mod:`tasks.markov.conditioned`)."""
    from tasks.markov import conditioned as cond

    share_cap = cond.MAX_SHARE if max_share is None else float(max_share)
    if not (0.0 <= share_cap <= 1.0):
        raise InputError(f"max_share={max_share!r} must be in [0, 1]", where="max_share")
    where = f"TPM {tpm.meta.get('tpm_id', tpm.meta.get('category', '?'))}"
    sel, stats, closest, why = cond.sample_candidates(
        chain, veh, tg, ps, crit, grid, n_min, cap, seed, n, pool_seed, cond.pool_size_for(tpm, cap),
        max_share=share_cap, max_runs=max_runs, deadline=deadline, progress=progress)
    if why is not None and why.startswith("no excursion"):
        raise GenerationError(f"{where}: the chain never leaves standstill ({why}); choose a category whose drives "
                              "move", where=where, method="conditioned")
    if why is not None and (not partial_ok or not sel):
        near = ""
        if closest is not None and math.isfinite(closest.score):
            rd = ", ".join(f"{name} {100 * d:+.1f} %" for name, d in zip(("α", "β", "γ"), closest.rel))
            near = (f"; the closest trace (run k={closest.k}) deviates {rd} (ψ = {', '.join(f'{p:g}' for p in ps)}"
                    + (", and misses a window" if closest.score > 1 and np.all(np.abs(closest.rel) <= ps) else "")
                    + ")")
        if "time budget" in why:
            why = f"the time budget of {time_budget_s:g} s ran out"
        if stats.get("trials") and stats.get("capped_trials") == stats["trials"]:
            raise GenerationError(
                f"{where}: none of {stats['trials']} excursion-level trials returned to standstill within the cap of "
                f"{cap} samples ({cap_factor:g} × {n_min}); use a longer cap_factor or duration, or drives that stop",
                where=where, tried=stats["trials"], capped=stats["trials"], method="conditioned")
        raise GenerationError(
            f"{where}: found {len(sel)} of {n} candidates after {stats['runs']} sampler runs ({why}; "
            f"{stats['trials']} excursion-level trials, {stats['proposals']} MCMC proposals){near}. Loosen ψ or the "
            "windows, or use a category whose drives resemble the target", where=where, tried=stats["runs"],
            accepted=len(sel), wanted=n, method="conditioned")
    cands = []
    for d in sel:
        k = d.sample.k
        v = chain.speed_mps[d.states]
        cyc = Cycle(f"cand_s{seed}_k{k:05d}", v, chain.dt_s, 0.0,
                    source=f"markov-conditioned {tpm.meta.get('tpm_id', tpm.meta.get('category', ''))} seed {seed} "
                           f"k {k} pool {pool_seed}")
        m = measure(veh, v, chain.dt_s, where=cyc.name)
        rd = {"alpha": m["alpha"] / tg.alpha - 1.0, "beta": m["beta"] / tg.beta - 1.0,
              "gamma": m["gamma"] / tg.gamma - 1.0}
        cands.append(Candidate(k, seed, cyc, m, rd, d.sa_distance, how=d.sample.how))
    tried = (sel[-1].sample.k + 1) if len(sel) == n else stats["runs"]
    meta = {"method": "conditioned", "tpm_id": tpm.meta.get("tpm_id"), "category": tpm.meta.get("category"),
            "dataset_version": tpm.meta.get("dataset_version"), "vehicle": veh.name, "n_min_samples": n_min,
            "cap_samples": cap, "workers": 1, "chain": chain.info,
            "criteria": crit.describe() if crit is not None else {}, "pool_seed": pool_seed, "sampler": stats}
    return GenerationResult(cands, tried, len(cands), int(stats.get("capped_trials", 0)), time.perf_counter() - t0,
                            int(stats["pool"]["samples"]),
                            tg, ps, seed, duration_s, meta)


def _run_parallel(job: _Job, n: int, max_tries: int, workers: int, chunk: int, deadline: float | None,
                  progress: Callable[[int, int], None] | None) -> tuple[list[_ChunkResult], bool]:
    """Chunks [k0, k0+chunk) judged in worker processes, in order, until the n lowest are known."""
    results: dict[int, _ChunkResult] = {}
    timed_out = False
    next_k0 = 0
    inflight: dict[Future, int] = {}
    with ProcessPoolExecutor(max_workers=workers, initializer=_worker_init, initargs=(job,)) as ex:
        def submit() -> None:
            nonlocal next_k0
            k0 = next_k0
            k1 = min(max_tries, k0 + chunk)
            rem = None if deadline is None else max(0.0, deadline - time.monotonic())
            inflight[ex.submit(_worker_run, k0, k1, n, rem)] = k0
            next_k0 = k1

        while next_k0 < max_tries and len(inflight) < 2 * workers:
            submit()
        done_enough = False
        while inflight:
            fin, _ = wait(list(inflight), return_when=FIRST_COMPLETED)
            for f in fin:
                k0 = inflight.pop(f)
                r = f.result()
                results[k0] = r
                timed_out = timed_out or r.timed_out
            # contiguous prefix of finished chunks
            acc = 0
            judged = 0
            for k0 in sorted(results):
                if k0 != judged:
                    break
                r = results[k0]
                acc += len(r.accepted)
                judged = r.k1
                if (r.codes < 0).any():
                    break
            if progress is not None:
                progress(judged, acc)
            if acc >= n or timed_out:
                done_enough = True
            if deadline is not None and time.monotonic() > deadline:
                timed_out = True
                done_enough = True
            if done_enough:
                for f in inflight:
                    f.cancel()
                break
            while next_k0 < max_tries and len(inflight) < 2 * workers:
                submit()
        # let cancelled/running futures finish quietly
    return [results[k] for k in sorted(results)], timed_out


def _merge(chunks: list[_ChunkResult], max_tries: int):
    codes = np.full(max_tries, -1, dtype=np.int8)
    accepted: dict[int, tuple[FloatArray, float | None]] = {}
    best = None
    states = 0
    for r in chunks:
        codes[r.k0:r.k1] = r.codes
        accepted.update(r.accepted)
        states += r.states
        if r.best is not None and (best is None or (r.best[0], r.best[1]) < (best[0], best[1])):
            best = r.best
    return codes, accepted, best, states


# ---------------------------------------------------------------------------------------
# output
# ---------------------------------------------------------------------------------------
def write_candidates(result: GenerationResult, out_dir: str | Path) -> list[Path]:
    """Write every candidate as a Parquet cycle file ``cand_s{seed}_k{k:05d}.parquet``.

    The files carry the seed, k, TPM id and α, β, γ in their schema metadata and nothing
    time-dependent, so re-running with the same seed writes identical bytes.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for c in result.candidates:
        md = {"equicycle.kind": "candidate", "equicycle.seed": c.seed, "equicycle.k": c.k,
              "equicycle.tpm_id": result.meta.get("tpm_id") or "", "equicycle.category": result.meta.get("category") or "",
              "equicycle.alpha": repr(float(c.measures["alpha"])), "equicycle.beta": repr(float(c.measures["beta"])),
              "equicycle.gamma": repr(float(c.measures["gamma"])),
              "equicycle.targets": repr(result.targets.as_dict()), "equicycle.psi": repr(list(result.psi))}
        paths.append(write_cycle(c.cycle, out / c.file_name, metadata=md))
    return paths


def default_workers() -> int:
    """Processes to use by default: the CPUs this process may run on."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


__all__ = ["Candidate", "Chain", "ChainStream", "GenerationResult", "candidate_rng", "compile_chain",
           "default_workers", "generate_candidates", "generate_states", "resolve_a_max", "write_candidates",
           "Criteria", "Targets", "pad_traces"]
