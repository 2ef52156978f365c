"""Stepping many chains of a compiled TPM at once: the stream of candidate chains.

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

Screening
---------
A finished chain is first *screened*: its α, β, γ are summed from per-(speed bin, speed bin)
tables built once with :func:`tasks.vehicle.modes` (:class:`Screen`; equal to
:func:`tasks.measures.abg` up to summation order); only chains within ψ (plus 10⁻⁹ relative
slack) are judged on their trace by :func:`tasks.markov.select.evaluate_batch`, which is the
decision of record (ψ and every further criterion), and accepted candidates are re-measured with
:func:`tasks.measures.measure`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from equicycle.errors import InputError
from tasks.markov.chain import Chain
from tasks.markov.select import Targets
from tasks.vehicle import Vehicle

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


def candidate_rng(seed: int, k: int) -> np.random.Generator:
    """The generator of candidate k of seed s (the k-th child of ``SeedSequence(s)``)."""
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(int(seed), spawn_key=(int(k),))))


def refill_uniforms(uniforms: FloatArray, gens: Sequence[np.random.Generator], row: IntArray, up: IntArray,
                    block: int, u_len: int) -> None:
    """Keep each row's uniform stream ahead of its pointer, in stream order.

    Row r of ``uniforms`` holds the next ``u_len`` values of generator ``gens[r]`` and ``up`` the
    flat index of each active row's next value. A row that has used ``block`` or more moves its
    unused values to the front and appends fresh draws; ``up`` is reset to the row's start.
    """
    used = up - row * u_len
    for j in np.flatnonzero(used >= block).tolist():
        r, o = int(row[j]), int(used[j])
        seg = uniforms[r * u_len:(r + 1) * u_len]
        seg[:u_len - o] = seg[o:]
        gens[r].random(out=seg[u_len - o:])
        up[j] = r * u_len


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

    # Kept whole on purpose (over 80 lines): this is the rejection method's hot loop. Its arrays (buffer
    # rows, states, trace and uniform positions, the minimum ends) change together at every step of every
    # chain; split into methods they would travel back and forth or live on ``self``, and the attribute
    # look-ups per step would cost the 14–17 M states/s that bench/generate.py measures.
    def __iter__(self) -> Iterator[tuple[int, npt.NDArray[np.int32] | None]]:
        ch, block, n_slots, cap, every = self.chain, UNIFORM_BLOCK, self.slots, self.cap, CHECK_EVERY
        off, deg, q = ch.indptr[:-1], np.diff(ch.indptr), ch.alias_q
        degf = deg.astype(float)
        # next state of alias entry e: pair[2e] if the draw is below q[e], else pair[2e + 1]
        pair = np.stack([ch.indices, ch.alias_next], axis=1).reshape(-1)
        standstill = ch.standstill
        # Buffer row r holds a chain's trace ([r·row_len, (r+1)·row_len)) and the next u_len values
        # of its uniform stream ([r·u_len, (r+1)·u_len)). Refills and the cap are checked every
        # ``every`` steps only, so rows have that many spare entries; a refill moves the unused
        # values to the front and appends fresh draws, keeping the stream order.
        row_len, u_len = cap + every, block + every
        buf = np.empty(n_slots * row_len, dtype=np.int32)
        uniforms = np.empty(n_slots * u_len)
        gens: list[Any] = [None] * n_slots
        cand_of_row = np.full(n_slots, -1, dtype=np.int64)
        free = list(range(n_slots - 1, -1, -1))            # unused buffer rows
        n_min = self.n_min

        def start(r: int) -> bool:
            """Load the next candidate into buffer row r (False when there is none)."""
            if self.next_k >= self.limit:
                return False
            k = self.next_k
            self.next_k += 1
            cand_of_row[r] = k
            gens[r] = candidate_rng(self.seed, k)
            gens[r].random(out=uniforms[r * u_len:(r + 1) * u_len])
            buf[r * row_len] = ch.start
            return True

        def grow(count: int) -> IntArray:
            new = []
            while free and len(new) < count and start(free[-1]):
                new.append(free.pop())
            return np.asarray(new, dtype=np.int64)

        # per active chain, compact arrays in the same order: buffer row, state, the flat index of
        # the next trace sample (bp) and of the next uniform (up). The number of active chains
        # ramps up from RAMP_FROM, doubling every n_min/2 steps, so a small request ends early.
        row = grow(min(n_slots, RAMP_FROM))
        state = np.full(row.size, ch.start, dtype=np.int64)
        bp = row * row_len + 1
        up = row * u_len
        bmin = row * row_len + n_min
        half = max(1, n_min // 2)
        step = 0
        while row.size:
            x = uniforms[up] * degf[state]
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
            check = step % every == 0
            if check:
                fin |= bp - row * row_len >= cap
                refill_uniforms(uniforms, gens, row, up, block, u_len)
            changed = False
            if fin.any():
                keep = np.ones(row.size, dtype=bool)
                for j in np.flatnonzero(fin).tolist():
                    r = int(row[j])
                    k = int(cand_of_row[r])
                    n = int(bp[j]) - r * row_len
                    if k < self.limit:
                        # stopped at its first standstill after N samples, unless that came after the cap
                        yield k, (buf[r * row_len:r * row_len + n].copy() if n <= cap and standstill[state[j]] else None)
                    if start(r):
                        state[j], bp[j], up[j] = ch.start, r * row_len + 1, r * u_len
                    else:
                        keep[j] = False
                        free.append(r)
                if self.limit < self.next_k:
                    keep &= cand_of_row[row] < self.limit
                if not keep.all():
                    row, state, bp, up = row[keep], state[keep], bp[keep], up[keep]
                    changed = True
            if check and free and self.next_k < self.limit:
                want = min(n_slots, int(RAMP_FROM * 2.0 ** (step / half)))
                if want > row.size:
                    new = grow(want - row.size)
                    if new.size:
                        row = np.concatenate([row, new])
                        state = np.concatenate([state, np.full(new.size, ch.start, dtype=np.int64)])
                        bp = np.concatenate([bp, new * row_len + 1])
                        up = np.concatenate([up, new * u_len])
                        changed = True
            if changed:
                bmin = row * row_len + n_min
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
    n_min, cap = trace_lengths(duration_s, chain.dt_s, cap_factor)
    out: dict[int, IntArray | None] = {}
    lo, hi = min(ks), max(ks) + 1
    want = set(ks)
    for k, st in ChainStream(chain, seed, lo, hi, n_min, cap, batch):
        if k in want:
            out[k] = st
    return out


#: the longest cycle generated [s] (as an order's duration_s): its buffers are cap_factor · duration / dt
#: samples per chain
MAX_DURATION_S = 86_400.0


def trace_lengths(duration_s: float, dt: float, cap_factor: float) -> tuple[int, int]:
    """(N, cap): the fewest samples of a trace and the most before it is discarded (cap_factor · N)."""
    if not (math.isfinite(duration_s) and duration_s > 0):
        raise InputError(f"duration_s={duration_s!r} s must be positive", where="generate")
    if duration_s > MAX_DURATION_S:  # before any buffer of (cap_factor · duration / dt) samples per chain
        raise InputError(f"duration_s={duration_s:g} s is more than a day ({MAX_DURATION_S:,.0f} s), the longest "
                         f"cycle generated (an order's duration_s has the same bound)", where="generate")
    if not (math.isfinite(cap_factor) and cap_factor >= 1.0):
        raise InputError(f"cap_factor={cap_factor!r} must be ≥ 1", where="generate")
    n = max(2, int(round(duration_s / dt)))
    return n, max(n + 1, int(math.ceil(cap_factor * n)))


__all__ = ["CHECK_EVERY", "ChainStream", "DEFAULT_BATCH", "DEFAULT_CAP_FACTOR", "RAMP_FROM", "Screen", "UNIFORM_BLOCK",
           "candidate_rng", "generate_states", "refill_uniforms", "trace_lengths"]
