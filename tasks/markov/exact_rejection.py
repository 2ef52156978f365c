"""Exact excursion-level rejection: the selection window on excursion sums, trials cut by the stop rule.

Part of :mod:`tasks.markov.conditioned` (its docstring has the argument). A trial is a sequence of
excursions drawn from run k's weighted pool (:meth:`ExcursionPool.draw`), cut at the first standstill
at or after N − 1 samples (:func:`evaluate_sequences`); :class:`Window` scores it against ψ and the
criteria's windows from its integer sums alone. The first trial inside the window in stream order is
an exact draw from the run's target (:meth:`RejectionSampler.reject`; :func:`reject_runs` evaluates the
trials of many runs together, with every run's result the same as alone). A run that finds none
hands its closest trial to the MCMC (:mod:`tasks.markov.mcmc`).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from tasks.markov.excursion_walk import _A, _B, _G, _X, _Z, ExcursionPool, FloatArray, IntArray
from tasks.markov.select import Criteria, Targets

COND_KEY = 0x636F6E64
#: trials evaluated per vectorised block of one candidate
TRIAL_BLOCK = 8192
#: exact excursion-level rejection trials per candidate before it falls back to MCMC
REJECTION_TRIALS = 8192
#: rows of excursion-level trials evaluated together across the runs of a batch
_EVAL_ROWS = 16384

class Window:
    """The selection window on the excursion sums: ψ on α, β, γ plus :class:`Criteria` windows.

    :meth:`score` is 0 … 1 inside (the largest |θ/θ′ − 1|/ψ) and > 1 outside, growing with the
    distance to the window, so a chain outside can descend towards it.
    """

    def __init__(self, targets: Targets, psi: tuple[float, float, float], criteria: Criteria | None, dt: float,
                 cap: int, scale: FloatArray) -> None:
        self.scale = np.asarray(scale, dtype=float)
        self.target = np.asarray(targets.as_tuple(), dtype=float)
        self.psi = np.asarray(psi, dtype=float)
        self.limit = self.psi * (1 + 1e-9) + 1e-12   # as Screen: the trace check decides the edge
        self.dt = float(dt)
        self.cap = int(cap)
        self.windows: list[tuple[str, float | None, float | None]] = []
        c = criteria
        if c is not None:
            for name in ("duration_s", "idle_share", "distance_m", "mean_pos_speed_mps"):
                w = getattr(c, name)
                if w is not None:
                    self.windows.append((name, w[0], w[1]))

    def rel(self, tot: FloatArray) -> FloatArray:
        with np.errstate(invalid="ignore", divide="ignore"):
            th = np.stack([tot[..., _A] / tot[..., _X], tot[..., _B] / tot[..., _X],
                           tot[..., _G] / (tot[..., _X] * self.dt)], axis=-1)
            return th / self.target - 1.0

    def score(self, n: IntArray, tot_int: IntArray) -> tuple[FloatArray, FloatArray]:
        """(score, rel) of traces of ``n`` samples whose integer sums are ``tot_int`` (units of ``scale``)."""
        tot = tot_int * self.scale
        rel = self.rel(tot)
        sc = np.max(np.abs(rel) / self.limit, axis=-1)
        sc = np.where(np.isfinite(sc) & (tot[..., _X] > 0), sc, np.inf)
        if self.windows:
            length = n.astype(float)
            extra = np.zeros(sc.shape)
            for name, lo, hi in self.windows:
                with np.errstate(invalid="ignore", divide="ignore"):
                    if name == "duration_s":
                        q = length * self.dt
                    elif name == "idle_share":
                        q = (tot[..., _Z] + 1.0) / length
                    elif name == "distance_m":
                        q = tot[..., _X] * self.dt
                    else:
                        q = np.nan_to_num(tot[..., _X] / (length - 1.0 - tot[..., _Z]))
                scale = max(abs(lo or 0.0), abs(hi or 0.0), 1e-9)
                if lo is not None:
                    extra += np.maximum(lo - q, 0.0) / scale
                if hi is not None:
                    extra += np.maximum(q - hi, 0.0) / scale
            sc = np.where(extra > 0, np.maximum(sc, 1.0) + 1.0 + extra, sc)
        sc = np.where(n > self.cap, np.inf, sc)
        return sc, rel


@dataclass
class Sample:
    """One conditioned draw: candidate k's excursion sequence, its stop and how it was found."""

    k: int
    excursions: IntArray            # E_1 … E_j (pool indices)
    stop_pos: int                   # local stop position in E_j
    length: int                     # samples of the trace
    score: float                    # ≤ 1 inside the window
    rel: FloatArray
    how: str                        # "rejection" or "mcmc"
    trials: int = 0
    proposals: int = 0
    moves: int = 0
    burn_in_complete: bool = True

    def usage(self, pool: ExcursionPool) -> dict[int, int]:
        """Samples this trace takes from each pool excursion."""
        out: dict[int, int] = {}
        ex = self.excursions.tolist()
        for i, e in enumerate(ex):
            out[e] = out.get(e, 0) + (int(pool.length[e]) if i < len(ex) - 1 else int(self.stop_pos))
        return out


def _cut(pool: ExcursionPool, e_stop: IntArray, c_prev: IntArray, n_min: int) -> tuple[IntArray, IntArray, FloatArray]:
    """Stop in excursion ``e_stop`` entered after ``c_prev`` samples: (local stop p, trace length, partial sums)."""
    r = (n_min - 1) - c_prev
    at = np.searchsorted(pool.ss_key, e_stop * pool.stride + r, side="left")
    p = pool.ss_pos[at]
    return p, c_prev + p + 1, pool.ss_prefix[at]


def evaluate_sequences(pool: ExcursionPool, idx: IntArray, n_min: int) -> tuple[IntArray, IntArray, IntArray, FloatArray]:
    """Stop rule on rows of pool indices (T, K), each long enough (C_K ≥ N − 1).

    Returns (j: index of the stopping excursion, p: its local stop, trace length n, integer sums (T, 5)).
    """
    L = pool.length[idx]
    C = np.cumsum(L, axis=1)
    t = np.arange(idx.shape[0])
    j = np.argmax(C >= n_min - 1, axis=1)
    c_prev = np.where(j > 0, C[t, np.maximum(j - 1, 0)], 0)
    K = int(j.max()) if j.size else 0                 # columns before the latest stop: the rest never count
    S = pool.sums[idx[:, :K]]                         # (T, K, 5)
    before = np.where((np.arange(K)[None, :] < j[:, None])[:, :, None], S, 0).sum(axis=1)
    p, n, part = _cut(pool, idx[t, j], c_prev, n_min)
    return j, p, n, before + part


def _draw_sequences(rng: np.random.Generator, pool: ExcursionPool, rows: int, width: int, n_min: int) -> IntArray:
    """``rows`` sequences of pool indices, each extended until it covers N − 1 samples."""
    idx = pool.draw(rng, (rows, width))
    while True:
        short = np.flatnonzero(pool.length[idx].sum(axis=1) < n_min - 1)
        if short.size == 0:
            return idx
        more = pool.draw(rng, (short.size, width))
        pad = np.full((rows, width), -1, dtype=np.int64)
        pad[short] = more
        idx = np.concatenate([idx, pad], axis=1)
        # rows that were long enough keep -1 tails: point them at an excursion (never reached)
        idx[idx < 0] = 0


class RejectionSampler:
    """Candidate k of one run by exact excursion-level rejection (the MCMC's start when none is inside)."""

    def __init__(self, chain: Any, pool: ExcursionPool, window: Window, n_min: int, seed: int,
                 rejection_trials: int = REJECTION_TRIALS) -> None:
        self.chain, self.pool, self.window, self.n_min, self.seed = chain, pool, window, int(n_min), int(seed)
        self.rejection_trials = int(rejection_trials)
        self.capped_trials = 0
        own = pool.length if pool.members is None else pool.length[pool.members]
        mean = float(own.mean())                  # of the run's own excursions: never its neighbours'
        self.width = int(math.ceil(1.5 * (n_min - 1) / mean)) + 8

    def _rng(self, k: int, sub: int | None = None) -> np.random.Generator:
        key = (COND_KEY, int(k)) if sub is None else (COND_KEY, int(k), int(sub))
        return np.random.Generator(np.random.PCG64(np.random.SeedSequence(self.seed, spawn_key=key)))

    # -- exact rejection ------------------------------------------------------------------
    def reject(self, k: int, deadline: float | None = None) -> tuple[Sample | None, Sample | None]:
        """(inside sample or None, closest trial) of candidate k's first ``rejection_trials`` trials.

        Trials are evaluated in blocks of 64, 256, … up to :data:`TRIAL_BLOCK` (the first inside
        trial in stream order is the same whatever the blocks). With ``rejection_trials = 0`` one
        trial is drawn as the MCMC start and never accepted here.
        """
        rng = self._rng(k)
        best: Sample | None = None
        done = 0
        block = 64
        budget = max(1, self.rejection_trials)
        while done < budget:
            T = min(block, TRIAL_BLOCK, budget - done)
            block *= 4
            idx = _draw_sequences(rng, self.pool, T, self.width, self.n_min)
            j, p, n, tot = evaluate_sequences(self.pool, idx, self.n_min)
            sc, rel = self.window.score(n, tot)
            self.capped_trials += int(np.count_nonzero(n > self.window.cap))
            inside = np.flatnonzero(sc <= 1.0) if self.rejection_trials > 0 else np.empty(0, dtype=np.int64)
            if inside.size:
                t = int(inside[0])
                return (Sample(k, idx[t, :j[t] + 1].copy(), int(p[t]), int(n[t]), float(sc[t]), rel[t], "rejection",
                               trials=done + t + 1), None)
            t = int(np.argmin(sc))
            if best is None or sc[t] < best.score:
                best = Sample(k, idx[t, :j[t] + 1].copy(), int(p[t]), int(n[t]), float(sc[t]), rel[t], "closest")
            done += T
            if deadline is not None and time.monotonic() > deadline:
                break
        if best is not None:
            best.trials = done
        return None, best


def reject_runs(runs: list[tuple[int, RejectionSampler]], deadline: float | None = None,
                ) -> list[tuple[Sample | None, Sample | None]]:
    """:meth:`RejectionSampler.reject` of every (k, sampler), the runs' trials evaluated together.

    Each run draws its blocks from its own stream in the same order as ``reject`` alone (blocks
    of 64, 256, … up to :data:`TRIAL_BLOCK`), so every run's result is the same as alone; the
    samplers must share one walk's arrays (:meth:`tasks.markov.sampler_runs.RequestContext.sampler`).
    """
    m = len(runs)
    rngs = [smp._rng(k) for k, smp in runs]
    found: list[Sample | None] = [None] * m
    best: list[Sample | None] = [None] * m
    done = [0] * m
    active = list(range(m))
    block = 64
    while active:
        parts = []
        for a in active:
            k, smp = runs[a]
            T = min(block, TRIAL_BLOCK, max(1, smp.rejection_trials) - done[a])
            parts.append(_draw_sequences(rngs[a], smp.pool, T, smp.width, smp.n_min))
        block *= 4
        width = max(p.shape[1] for p in parts)
        idx = np.zeros((sum(p.shape[0] for p in parts), width), dtype=np.int64)
        bounds = np.r_[0, np.cumsum([p.shape[0] for p in parts])]
        for p, lo in zip(parts, bounds[:-1].tolist()):
            idx[lo:lo + p.shape[0], :p.shape[1]] = p      # columns past a row's cover are never reached
        pool0, win0, n_min = runs[active[0]][1].pool, runs[active[0]][1].window, runs[active[0]][1].n_min
        j = np.empty(idx.shape[0], dtype=np.int64)
        pp, nn = np.empty_like(j), np.empty_like(j)
        sc, rel = np.empty(idx.shape[0]), np.empty((idx.shape[0], 3))
        for lo in range(0, idx.shape[0], _EVAL_ROWS):
            sl = slice(lo, lo + _EVAL_ROWS)
            j[sl], pp[sl], nn[sl], tot = evaluate_sequences(pool0, idx[sl], n_min)
            sc[sl], rel[sl] = win0.score(nn[sl], tot)
        still = []
        for a, lo, hi in zip(active, bounds[:-1].tolist(), bounds[1:].tolist()):
            k, smp = runs[a]
            T = hi - lo
            smp.capped_trials += int(np.count_nonzero(nn[lo:hi] > smp.window.cap))
            inside = np.flatnonzero(sc[lo:hi] <= 1.0) if smp.rejection_trials > 0 else np.empty(0, dtype=np.int64)
            if inside.size:
                t = lo + int(inside[0])
                found[a] = Sample(k, idx[t, :j[t] + 1].copy(), int(pp[t]), int(nn[t]), float(sc[t]), rel[t],
                                  "rejection", trials=done[a] + t - lo + 1)
                continue
            t = lo + int(np.argmin(sc[lo:hi]))
            if best[a] is None or sc[t] < best[a].score:
                best[a] = Sample(k, idx[t, :j[t] + 1].copy(), int(pp[t]), int(nn[t]), float(sc[t]), rel[t], "closest")
            done[a] += T
            if done[a] < max(1, smp.rejection_trials):
                still.append(a)
        active = still
        if deadline is not None and time.monotonic() > deadline:
            break
    out: list[tuple[Sample | None, Sample | None]] = []
    for a in range(m):
        if found[a] is not None:
            out.append((found[a], None))
        else:
            if best[a] is not None:
                best[a].trials = done[a]
            out.append((None, best[a]))
    return out


__all__ = ["COND_KEY", "REJECTION_TRIALS", "TRIAL_BLOCK", "RejectionSampler", "Sample", "Window", "evaluate_sequences", "reject_runs"]
