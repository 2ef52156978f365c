"""Sampler runs in batches: run k walks its own excursions, tries exact rejection, then MCMC.

Part of :mod:`tasks.markov.conditioned` (its docstring has the argument). :func:`run_batch` computes
runs k0 … k1 − 1 of one request (:class:`RequestContext`): their excursions walked together, their
rejection trials evaluated together, the runs that found nothing stepped as MCMC chains together, every
candidate judged on its trace by :func:`tasks.markov.select.evaluate_batch`; each run's outcome is a
pure function of k. :class:`_Batches` sizes the batches from the runs still wanted and spreads them
over ``workers`` processes; their sizes change the time, never a run.
"""

from __future__ import annotations

import math
import time
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from tasks.markov.exact_rejection import REJECTION_TRIALS, Sample, Window, reject_runs
from tasks.markov.excursion_walk import RUN_LANES, RUN_PER_LANE, RUN_POOL_KEY, ExcursionPool, build_runs, seed_int
from tasks.markov.mcmc import BURN_SWEEPS, ConditionedSampler
from tasks.markov.select import Criteria, Targets, evaluate_batch
from tasks.vehicle import Vehicle

#: most sampler runs walked and sampled together in one batch (memory: ≈ 15 MB per run)
MAX_BATCH_RUNS = 16
#: a request stops when this many runs in a row found nothing and none has succeeded
FAIL_RUNS = 8

@dataclass
class Drawn:
    """A selected candidate: its sample, state sequence and speed–acceleration distance."""

    sample: Sample
    states: npt.NDArray[np.int32]
    sa_distance: float | None


@dataclass
class RequestContext:
    """What every batch of runs of one request needs (pickled once per worker process)."""

    chain: Any
    vehicle: Vehicle
    targets: Targets
    psi: tuple[float, float, float]
    criteria: Criteria | None
    grid: Any
    n_min: int
    cap: int
    seed: int
    pool_seed: int
    per_lane: int = RUN_PER_LANE
    lanes: int = RUN_LANES
    rejection_trials: int = REJECTION_TRIALS
    burn_sweeps: int = BURN_SWEEPS

    def run_seed(self, k: int) -> int:
        """The seed of run k's lanes: a pure function of (pool seed, seed, k)."""
        return seed_int(self.pool_seed, RUN_POOL_KEY, self.seed, k)

    def run_pool(self, ks: list[int]) -> ExcursionPool:
        """Fresh excursions of runs ``ks``, walked together; run ks[i]'s are those with ``run_of == i``."""
        return build_runs(self.chain, self.vehicle, [self.run_seed(k) for k in ks], self.per_lane, self.cap,
                          self.lanes, cache=False, pool_seed=self.pool_seed)

    def sampler(self, i: int, pool: ExcursionPool) -> ConditionedSampler:
        """The sampler of the walk's i-th run, over its own excursions only."""
        assert pool.run_of is not None
        lo, hi = np.searchsorted(pool.run_of, [i, i + 1])            # run_of is ascending
        own = pool.subset(np.arange(lo, hi, dtype=np.int64))
        win = Window(self.targets, self.psi, self.criteria, self.chain.dt_s, self.cap, own.scale)
        return ConditionedSampler(self.chain, own, win, self.n_min, self.seed,
                                  rejection_trials=self.rejection_trials, burn_sweeps=self.burn_sweeps)

    def judge(self, s: Sample, pool: ExcursionPool) -> Drawn | None:
        """The trace of record of sample ``s``, or None when :func:`evaluate_batch` refuses it."""
        st = pool.trace_states(s.excursions, s.stop_pos, self.chain.start)
        v = self.chain.speed_mps[st]
        ok, _, sad = evaluate_batch(self.vehicle, [v], self.chain.dt_s, self.targets, self.psi, self.criteria,
                                    self.grid)
        return Drawn(s, st, None if sad is None else float(sad[0])) if ok[0] else None


@dataclass
class BatchOutcome:
    """Runs k0 … k1 − 1 of a request: the candidates found, the work done and the closest failure."""

    k0: int
    k1: int
    found: dict[int, Drawn]
    counts: dict[str, int]
    closest: tuple[float, int, list[float]] | None
    timed_out: bool


def run_batch(ctx: RequestContext, k0: int, k1: int, deadline: float | None = None) -> BatchOutcome:
    """Runs k0 … k1 − 1, each on its own fresh excursions (walked together, a pure function of k).

    Each run first tries excursion-level rejection on its own excursions (the runs' trials are
    evaluated together); the runs that found nothing then run their MCMC chains together
    (vectorised; chain k still uses only run k's excursions and streams).
    """
    counts = {"by_rejection": 0, "by_mcmc": 0, "trials": 0, "proposals": 0, "moves": 0, "burn_in_incomplete": 0,
              "record_rejected": 0, "capped_trials": 0, "pool_samples": 0, "pool_excursions": 0}
    ks = list(range(k0, k1))
    t0 = time.perf_counter()
    pool = ctx.run_pool(ks)
    counts["pool_samples"] += pool.info["samples"]
    counts["pool_excursions"] += pool.size
    samplers = [ctx.sampler(i, pool) for i in range(len(ks))]
    t1 = time.perf_counter()
    found: dict[int, Drawn] = {}
    starts: list[tuple[Sample, ConditionedSampler]] = []
    for k, smp, (s, best) in zip(ks, samplers, reject_runs(list(zip(ks, samplers)), deadline)):
        counts["trials"] += (s.trials if s is not None else (best.trials if best is not None else 0))
        counts["capped_trials"] += smp.capped_trials
        if s is not None:
            d = ctx.judge(s, smp.pool)
            counts["by_rejection" if d is not None else "record_rejected"] += 1
            if d is not None:
                found[k] = d
        elif best is not None:
            starts.append((best, smp))
    t2 = time.perf_counter()
    memo: dict[int, Drawn] = {}
    pool_of = {b.k: smp.pool for b, smp in starts}

    def accept(x: Sample) -> bool:
        d = ctx.judge(x, pool_of[x.k])
        if d is None:
            counts["record_rejected"] += 1
            return False
        memo[x.k] = d
        return True

    closest: tuple[float, int, list[float]] | None = None
    if starts:
        lead = starts[0][1]
        res = lead.mcmc([b for b, _ in starts], accept, deadline, pools=[smp.pool for _, smp in starts])
        for (b, _), r in zip(starts, res):
            counts["proposals"] += b.proposals
            if r is not None:
                found[b.k] = memo[b.k]
                counts["by_mcmc"] += 1
                counts["moves"] += r.moves
                counts["burn_in_incomplete"] += int(not r.burn_in_complete)
            elif math.isfinite(b.score) and (closest is None or (b.score, b.k) < closest[:2]):
                closest = (float(b.score), b.k, np.asarray(b.rel).tolist())
    counts["walk_seconds"] = t1 - t0
    counts["rejection_seconds"] = t2 - t1
    counts["mcmc_seconds"] = time.perf_counter() - t2
    timed_out = deadline is not None and time.monotonic() > deadline
    return BatchOutcome(k0, k1, found, counts, closest, timed_out)


_WORKER: RequestContext | None = None


def _worker_init(ctx: RequestContext) -> None:
    global _WORKER
    _WORKER = ctx


def _worker_batch(k0: int, k1: int, budget_s: float | None) -> BatchOutcome:
    assert _WORKER is not None
    return run_batch(_WORKER, k0, k1, None if budget_s is None else time.monotonic() + budget_s)


class _Batches:
    """Batch outcomes in k order, computed here and in ``workers − 1`` more processes (the outcome of run k never
    depends on it).

    Batches are sized from the runs still wanted and the success rate so far (at most
    :data:`MAX_BATCH_RUNS` runs, split over the workers); their sizes change the time, never a run.
    """

    def __init__(self, ctx: RequestContext, workers: int, max_runs: int, deadline: float | None) -> None:
        self.ctx, self.workers, self.max_runs, self.deadline = ctx, int(workers), int(max_runs), deadline
        self.ex: ProcessPoolExecutor | None = None
        self.inflight: list[Future] = []
        self.next_k = 0
        self.runs_done = 0
        self.runs_ok = 0

    def __enter__(self) -> _Batches:
        if self.workers > 1:   # this process computes one batch of every round: workers − 1 more processes
            self.ex = ProcessPoolExecutor(max_workers=self.workers - 1, initializer=_worker_init,
                                          initargs=(self.ctx,))
        return self

    def __exit__(self, *exc: Any) -> None:
        if self.ex is not None:
            self.ex.shutdown(wait=True, cancel_futures=True)

    def _budget(self) -> float | None:
        return None if self.deadline is None else max(0.0, self.deadline - time.monotonic())

    def _size(self, want: int, parts: int) -> int:
        rate = 1.0 if self.runs_done == 0 else max(0.05, self.runs_ok / self.runs_done)
        size = int(math.ceil(1.1 * want / rate / parts)) + (1 if parts == 1 else 0)
        if self.runs_done and not self.runs_ok:    # nothing found yet: the request stops after FAIL_RUNS failures
            size = min(size, max(1, int(math.ceil((FAIL_RUNS - self.runs_done) / parts))))
        return int(max(1, min(MAX_BATCH_RUNS, size, self.max_runs - self.next_k)))

    def _take(self, size: int) -> tuple[int, int]:
        k0 = self.next_k
        self.next_k += size
        return k0, self.next_k

    def next(self, want: int) -> BatchOutcome:
        """The next batch (runs from where the last ended), sized for ``want`` more candidates."""
        if self.ex is None:
            out = run_batch(self.ctx, *self._take(self._size(want, 1)), self.deadline)
        elif self.inflight:
            out = self.inflight.pop(0).result()
        else:
            # one round of ``workers`` batches: the lowest runs here, the others in the worker processes meanwhile
            chunks = [self._take(self._size(want, self.workers))]
            while len(chunks) < self.workers and self.next_k < self.max_runs:
                k0, k1 = self._take(self._size(want, self.workers))
                chunks.append((k0, k1))
                self.inflight.append(self.ex.submit(_worker_batch, k0, k1, self._budget()))
            out = run_batch(self.ctx, *chunks[0], self.deadline)
        self.runs_done += out.k1 - out.k0
        self.runs_ok += len(out.found)
        return out


__all__ = ["FAIL_RUNS", "MAX_BATCH_RUNS", "BatchOutcome", "Drawn", "RequestContext", "run_batch"]
