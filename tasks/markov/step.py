"""Generate candidate driving cycles from a category's Markov chain and select them (METHOD §5–6, paper C §5.2–5.3).

The step of the stage: :func:`generate_and_write` (→ :class:`GeneratedCandidates`), which draws the
candidates with :func:`generate_candidates` and writes their files. :func:`generate_candidates`
compiles the TPM (:mod:`tasks.markov.chain`) and draws candidates from the compiled chain's stopped
trace, kept when it lies in the selection window, by one of two methods:

* ``rejection``: step whole chains (:mod:`tasks.markov.stream`) and keep those inside — the law;
* ``conditioned`` (default, :mod:`tasks.markov.conditioned`): a probe of plain chains picks plain
  rejection where it is fast; elsewhere each sampler run conditions its own fresh excursions on
  the window (exact given them; the module states what is approximate and its measured size).

Judging
-------
Both methods judge a trace first on additive sums (the rejection method's :class:`Screen`, the
conditioned sampler's excursion sums) and then on the played-back trace with
:func:`tasks.markov.select.evaluate_batch`, the decision of record (ψ and every further
criterion); accepted candidates are re-measured with :func:`tasks.measures.measure`.

Candidate k of seed s is a pure function of (TPM, limit, Δt, N, cap, s, k) (and, for the
conditioned method, of the pool seed and size), and the selected set is the n smallest accepted
k, so neither the batch size nor the number of workers changes the result.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from equicycle.errors import GenerationError, InputError
from equicycle.jsonable import jsonable
from equicycle.units import KMH_PER_MPS
from tasks.cycle_export import write_cycle_files
from tasks.cycles import Cycle
from tasks.markov.chain import Chain, compile_chain, resolve_a_max
from tasks.markov.select import (
    Criteria,
    Targets,
    evaluate_batch,
    pad_traces,
    parse_psi,
    targets_from,
)
from tasks.markov.stream import (
    DEFAULT_BATCH,
    DEFAULT_CAP_FACTOR,
    ChainStream,
    Screen,
    _Timeout,
    candidate_rng,
    generate_states,
    trace_lengths,
)
from tasks.markov.tpm import TransitionMatrix
from tasks.measures import measure
from tasks.vehicle import Vehicle, load_vehicle

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

#: default bound on the number of candidates tried before giving up
DEFAULT_MAX_TRIES = 200_000
#: stop early when the first this many candidates all failed to return to standstill
STALL_TRIES = 500

# outcome codes of one candidate
REJECTED, ACCEPTED, CAPPED = 0, 1, 2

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
    pool_seed: int | None = None       # conditioned: seed of the runs' excursion lanes (run k's are its own)

    @property
    def file_name(self) -> str:
        return f"cand_s{self.seed}_k{self.k:05d}.parquet"

    def summary(self) -> dict[str, Any]:
        m = self.measures
        out = {"k": self.k, "alpha": m["alpha"], "beta": m["beta"], "gamma": m["gamma"], "rel_dev": self.rel_dev,
               "duration_s": m["duration_s"], "distance_m": m["distance_m"],
               "mean_pos_speed_kmh": m["mean_pos_speed_mps"] * KMH_PER_MPS, "idle_share": m["idle_share"],
               "sa_distance": self.sa_distance, "how": self.how}
        if self.pool_seed is not None:
            out["pool_seed"] = self.pool_seed
        if "delta" in m:  # on a road
            out.update({k: m[k] for k in ("delta", "mtf_grade_n", "elevation_gain_m_per_100km", "max_grade")})
        return out


@dataclass
class SamplerStats:
    """The conditioned sampler's statistics of one request (:func:`tasks.markov.conditioned.sample_candidates`).

    runs : sampler runs (candidate indices k) made; by_rejection, by_mcmc : how the selected ones were
    found; failed_runs, record_rejected, overlap_rejected : runs that gave no candidate and why;
    trials, proposals, moves : excursion-level trials, MCMC proposals and accepted moves;
    burn_in_incomplete : MCMC runs stopped before their burn-in ended; max_share : the overlap bound,
    share_max, share_mean : the largest and mean share of samples two candidates take from the same
    excursions; capped_trials : trials longer than the cap; seconds, pool_seconds : wall-clock time of
    the request and of drawing the pool [s]; pool : the pool's size and seed (excursions, samples, ...).
    """

    runs: int = 0
    by_rejection: int = 0
    by_mcmc: int = 0
    failed_runs: int = 0
    trials: int = 0
    proposals: int = 0
    moves: int = 0
    burn_in_incomplete: int = 0
    record_rejected: int = 0
    overlap_rejected: int = 0
    max_share: float = 0.0
    share_max: float = 0.0
    share_mean: float = 0.0
    capped_trials: int = 0
    seconds: float = 0.0
    pool_seconds: float = 0.0
    pool: dict[str, Any] = field(default_factory=dict)
    path: str = "pool"                                   # "rejection" when the probe chose plain rejection
    probe: dict[str, Any] = field(default_factory=dict)  # the probe's chains, accepted, acceptance, seconds
    identical_run_share: float = 0.0                     # candidates with a ≥ 60 s run identical to another's
    pool_samples: int = 0                                # chain samples drawn for the runs' excursions
    pool_excursions: int = 0
    walk_seconds: float = 0.0                            # summed over batches (and workers): walking the
    rejection_seconds: float = 0.0                       # runs' excursions, excursion-level rejection,
    mcmc_seconds: float = 0.0                            # and the MCMC chains [s]
    pool_seed: int = 0
    workers: int = 1
    kernels: dict[str, Any] = field(default_factory=dict)  # the excursion kernels' levels, P_l and shares
    run_pool: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def from_stats(cls, stats: Mapping[str, Any]) -> SamplerStats:
        """From the sampler's running statistics (the keys it has; the others stay 0)."""
        return cls(**{f.name: stats[f.name] for f in fields(cls) if f.name in stats})

    def to_dict(self) -> dict[str, Any]:
        return jsonable(asdict(self))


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
                "targets": self.targets.as_dict(), "psi": list(self.psi), **self.meta,
                **({"sampler": self.meta["sampler"].to_dict()} if "sampler" in self.meta else {})}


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
        judge = _Judging(self, k0, k1)
        stream = ChainStream(self.chain, self.seed, k0, k1, self.n_min, self.cap, self.batch, deadline)
        frontier = k0  # every k < frontier is judged
        judged_since = 0
        timed_out = False
        try:
            for k, st in stream:
                judge.add(k, st)
                judged_since += 1
                if len(judge.raw_k) >= eval_every:
                    judge.flush()
                if want is not None and judged_since >= 64:
                    judged_since = 0
                    judge.flush()
                    while frontier < k1 and judge.codes[frontier - k0] >= 0:
                        frontier += 1
                    acc_k = sorted(judge.accepted)
                    if progress is not None:
                        progress(frontier, sum(1 for a in acc_k if a < frontier))
                    if len(acc_k) >= want:
                        kn = acc_k[want - 1]
                        stream.limit = min(stream.limit, kn + 1)
                        if frontier > kn:
                            break
                    if k0 == 0 and frontier >= STALL_TRIES and np.all(judge.codes[:STALL_TRIES] == CAPPED):
                        break  # no chain comes back to standstill: reported by the caller
        except _Timeout:
            timed_out = True
        judge.flush()
        last = k1
        if want is not None:
            acc_k = sorted(judge.accepted)
            if len(acc_k) >= want:
                last = acc_k[want - 1] + 1
        return _ChunkResult(k0, k1, judge.codes, judge.accepted, judge.best, stream.states_generated,
                            truncated_at=last if last < k1 else None, timed_out=timed_out)


class _Judging:
    """The judging of one chunk [k0, k1) of the rejection method: traces are screened on their additive
    sums in batches (:class:`Screen`), those that pass are played back and judged for the record
    (:func:`evaluate_batch`); ``codes``, ``accepted`` and the closest candidate ``best`` collect the outcome."""

    def __init__(self, job: _Job, k0: int, k1: int) -> None:
        self.job, self.k0 = job, k0
        self.codes = np.full(k1 - k0, -1, dtype=np.int8)
        self.accepted: dict[int, tuple[FloatArray, float | None]] = {}
        self.best: tuple[float, int, list[float]] | None = None
        self.screen = Screen(job.chain, job.vehicle, job.targets, job.psi)
        self.psi_arr = np.asarray(job.psi)
        self.pend_k: list[int] = []
        self.pend_v: list[FloatArray] = []
        self.raw_k: list[int] = []
        self.raw_s: list[npt.NDArray[np.int32]] = []

    def add(self, k: int, states: npt.NDArray[np.int32] | None) -> None:
        """Candidate k's states (None: it never returned to standstill within the cap)."""
        if states is None:
            self.codes[k - self.k0] = CAPPED
        else:
            self.raw_k.append(k)
            self.raw_s.append(states)

    def _closer(self, score: FloatArray, ks: list[int], rel: FloatArray) -> None:
        j = int(np.argmin(score))
        if math.isfinite(score[j]) and (self.best is None or (float(score[j]), ks[j]) < (self.best[0], self.best[1])):
            self.best = (float(score[j]), ks[j], rel[j].tolist())

    def screen_raw(self) -> None:
        """Screen the traces added since the last call; those that pass wait for the judging of record."""
        if not self.raw_k:
            return
        rel, ok = self.screen.judge_many(self.raw_s)
        sc = np.max(np.abs(rel) / self.psi_arr[None, :], axis=1)
        self._closer(np.where(np.isfinite(sc), sc, np.inf), self.raw_k, rel)
        for i, k in enumerate(self.raw_k):
            if ok[i]:
                self.pend_k.append(k)
                self.pend_v.append(self.job.chain.speed_mps[self.raw_s[i]])
            else:
                self.codes[k - self.k0] = REJECTED
        self.raw_k.clear()
        self.raw_s.clear()

    def flush(self) -> None:
        """Screen what is new, then judge every waiting trace on its played-back speeds."""
        self.screen_raw()
        if not self.pend_k:
            return
        job = self.job
        ok, rel, sad = evaluate_batch(job.vehicle, self.pend_v, job.chain.dt_s, job.targets, job.psi, job.criteria,
                                      job.tpm_grid)
        for i, k in enumerate(self.pend_k):
            self.codes[k - self.k0] = ACCEPTED if ok[i] else REJECTED
            if ok[i]:
                self.accepted[k] = (self.pend_v[i], None if sad is None else float(sad[i]))
        score = np.max(np.abs(rel) / self.psi_arr, axis=1)
        self._closer(np.where(np.isfinite(score), score, np.inf), self.pend_k, rel)
        self.pend_k.clear()
        self.pend_v.clear()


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
    workers : processes (1 = in this process): chunks of chains (rejection) or batches of sampler
        runs (conditioned) are spread over them. The result does not depend on it.
    batch : chains advanced together per vectorised step (per process). Not in the result.
    max_tries : give up after judging this many candidates.
    a_max : acceleration limit (:func:`resolve_a_max`); default the vehicle's or the fleet's.
    cap_factor : discard chains still moving after cap_factor · N samples.
    time_budget_s : give up after this wall-clock time. [s]
    partial_ok : return fewer than ``n`` candidates instead of raising when max_tries runs out.
    progress : callback(tried, accepted) called now and then.
    method : ``"conditioned"`` (default: a probe of :data:`PROBE_CHAINS` plain chains sends the
        request down plain rejection when :data:`PROBE_ACCEPT` of them land inside, else the
        excursion path of :mod:`tasks.markov.conditioned`; ``meta["sampler"].path`` says
        which) or ``"rejection"`` (step whole chains, keep those inside).
    pool_seed : conditioned: seed of the sampler runs' excursion lanes (default ``seed``).
    max_share : conditioned: the largest share of samples two candidates may have in identical
        ≥ 60 s moving runs (default 1 = off; below 1 the excursion path is always taken).

    Returns the ``n`` accepted candidates with the smallest k, with ``tried`` = k_n + 1
    (every k ≤ k_n judged), so the result is the same for any ``workers``/``batch``. With the
    conditioned method k numbers sampler runs, and ``meta["sampler"]`` holds its :class:`SamplerStats`.
    Raises :class:`GenerationError` on ψ = 0, an empty TPM, chains that never return to
    standstill, or fewer than ``n`` candidates within max_tries / the time budget.
    """
    t0 = time.perf_counter()
    veh = load_vehicle(vehicle)
    tg = targets_from(targets, veh)
    ps = parse_psi(psi)
    _check_counts(n=n, max_tries=max_tries, workers=workers)
    chain = compile_chain(tpm, a_max=a_max, vehicle=veh)
    n_min, cap = trace_lengths(duration_s, chain.dt_s, cap_factor)
    crit, grid = _on_the_grid(tpm, criteria)
    deadline = None if time_budget_s is None else time.monotonic() + float(time_budget_s)
    n, max_tries = int(n), int(max_tries)
    probe = probed = None
    if method == "conditioned":
        probed, probe = _run_probe(chain, veh, tg, ps, crit, grid, int(seed), n_min, cap, int(batch), deadline,
                                   time_budget_s, max_share)
        if probe["path"] == "pool":
            return _generate_conditioned(tpm, chain, veh, tg, ps, crit, grid, n_min, cap, int(seed), n,
                                         int(seed if pool_seed is None else pool_seed), max_share, max_tries,
                                         deadline, partial_ok, progress, t0, float(duration_s), time_budget_s,
                                         cap_factor, int(workers), probe)
    elif method != "rejection":
        raise InputError(f"method={method!r}: use 'conditioned' or 'rejection'", where="method")
    job = _Job(chain, veh, tg, ps, crit, int(seed), n_min, cap, int(batch), grid)
    chunks, timed_out = _rejection_chunks(job, probed, n, max_tries, int(workers), int(chunk or max(256, int(batch))),
                                          deadline, progress)
    codes, accepted, best, states = _merge(chunks, max_tries)
    elapsed = time.perf_counter() - t0
    why = (f"the time budget of {time_budget_s:g} s ran out" if timed_out
           else f"max_tries={max_tries} candidates were judged")
    tried, sel = _select_lowest(codes, accepted, best, n, ps, cap, n_min, cap_factor, partial_ok, why,
                                _tpm_label(tpm, "?"))
    cands = [_candidate(tpm, chain, veh, tg, accepted[k][0], k, int(seed), accepted[k][1],
                        source=f"markov {_tpm_label(tpm)} seed {int(seed)} k {k}") for k in sel]
    meta = {"method": method, **_request_meta(tpm, chain, veh, n_min, cap, workers, crit, batch=int(batch))}
    if probe is not None:   # a conditioned request that the probe sent down the plain-rejection path
        meta["sampler"] = SamplerStats(runs=tried, seconds=elapsed, path="rejection", probe=probe, workers=int(workers))
    return GenerationResult(cands, tried, len(cands), int((codes[:tried] == CAPPED).sum()), elapsed, states, tg, ps,
                            int(seed), float(duration_s), meta)


#: chains of the probe that decides the path of a conditioned request (the first k of the seed)
PROBE_CHAINS = 1024
#: plain rejection is used when at least this many of the probe's chains land in the window
PROBE_ACCEPT = 3


def _probe(chain: Chain, veh: Vehicle, tg: Targets, ps: tuple[float, float, float], crit: Criteria | None,
           grid: Any, seed: int, n_min: int, cap: int, batch: int, deadline: float | None = None,
           budget_s: float | None = None) -> _ChunkResult:
    """Plain chains k = 0 … PROBE_CHAINS − 1 judged: the same runs a rejection request starts with (and reuses)."""
    r = _Job(chain, veh, tg, ps, crit, seed, n_min, cap, batch, grid).run(0, PROBE_CHAINS, deadline=deadline)
    if r.timed_out:
        raise GenerationError(f"the time budget of {budget_s:g} s ran out during the probe of plain chains that "
                              f"picks the conditioned request's path ({int(np.count_nonzero(r.codes >= 0))} of {PROBE_CHAINS} judged); "
                              "raise the time budget", where="generate", method="conditioned")
    return r


def _run_probe(chain: Chain, veh: Vehicle, tg: Targets, ps: tuple[float, float, float], crit: Criteria | None,
               grid: Any, seed: int, n_min: int, cap: int, batch: int, deadline: float | None,
               budget_s: float | None, max_share: float | None) -> tuple[_ChunkResult, dict[str, Any]]:
    """The probe's chains judged, and what it decided: its chains, accepted, acceptance, seconds and ``path``
    (``"rejection"`` when at least :data:`PROBE_ACCEPT` landed inside and ``max_share`` is off, else ``"pool"``)."""
    t_probe = time.perf_counter()
    probed = _probe(chain, veh, tg, ps, crit, grid, seed, n_min, cap, batch, deadline, budget_s)
    acc, judged = len(probed.accepted), int(np.count_nonzero(probed.codes >= 0))
    return probed, {"chains": judged, "accepted": acc, "acceptance": acc / max(1, judged),
                    "seconds": time.perf_counter() - t_probe, "threshold": PROBE_ACCEPT,
                    "path": "rejection" if acc >= PROBE_ACCEPT and (max_share is None or max_share >= 1.0) else "pool"}


def _rejection_chunks(job: _Job, probed: _ChunkResult | None, n: int, max_tries: int, workers: int, chunk: int,
                      deadline: float | None, progress: Callable[[int, int], None] | None,
                      ) -> tuple[list[_ChunkResult], bool]:
    """The rejection path's judged chunks, after the probe's (``probed``: it judged k = 0 … PROBE_CHAINS − 1
    exactly as rejection does, so the request goes on from there), and whether time ran out."""
    if probed is not None and max_tries > PROBE_CHAINS:
        rest = n - len(probed.accepted)
        chunks, timed_out = ([probed], False) if rest <= 0 else _run_rejection(
            job, rest, max_tries, workers, chunk, deadline, progress, k_start=PROBE_CHAINS)
        if rest > 0:
            chunks = [probed] + chunks
        return chunks, timed_out
    return _run_rejection(job, n, max_tries, workers, chunk, deadline, progress)


def _request_meta(tpm: TransitionMatrix, chain: Chain, veh: Vehicle, n_min: int, cap: int, workers: int,
                  crit: Criteria | None, batch: int | None = None) -> dict[str, Any]:
    """The part of a result's ``meta`` both methods share (in this key order; ``batch`` after ``workers``)."""
    return {"tpm_id": tpm.meta.get("tpm_id"), "category": tpm.meta.get("category"),
            "dataset_version": tpm.meta.get("dataset_version"), "vehicle": veh.name, "n_min_samples": n_min,
            "cap_samples": cap, "workers": int(workers), **({} if batch is None else {"batch": batch}),
            "chain": chain.info, "criteria": crit.describe() if crit is not None else {}}


def _run_rejection(job: _Job, n: int, max_tries: int, workers: int, chunk: int, deadline: float | None,
                   progress: Callable[[int, int], None] | None, k_start: int = 0) -> tuple[list[_ChunkResult], bool]:
    """The rejection method's judged chunks from ``k_start`` on (in this process, or in ``workers`` processes)
    and whether time ran out."""
    if workers == 1:
        one = job.run(k_start, max_tries, want=n, deadline=deadline, progress=progress)
        return [one], one.timed_out
    return _run_parallel(job, n, max_tries, workers, chunk, deadline, progress, k_start)


#: the most candidates one request writes (each is a file) and the most it may judge
MAX_CANDIDATES = 100_000
MAX_TRIES = 100_000_000
_COUNT_MAX = {"n": MAX_CANDIDATES, "max_tries": MAX_TRIES}


def _check_counts(**counts: Any) -> None:
    """Each of ``counts`` (n, max_tries, workers) must be a positive integer (n and max_tries bounded)."""
    for name, value in counts.items():
        what = ": the number of candidates" if name == "n" else ""
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
            raise InputError(f"{name}={value!r}{what} must be a positive integer", where="generate")
        top = _COUNT_MAX.get(name)
        if top is not None and value > top:
            raise InputError(f"{name}={value:,}{what} is above the {top:,} one request may ask for; split it into "
                             f"several requests (other seeds)", where="generate")


def _on_the_grid(tpm: TransitionMatrix, criteria: Criteria | None) -> tuple[Criteria | None, Any]:
    """The criteria with their speed–acceleration distribution normalised on the TPM's grid, and that grid
    (None without a distribution criterion)."""
    if criteria is None or criteria.sa_hist is None:
        return criteria, None
    grid = {"speed_bin_mps": tpm.speed_bin_mps, "accel_bin_mps2": tpm.accel_bin_mps2,
            "n_speed": tpm.n_speed, "n_accel": tpm.n_accel, "accel_offset": tpm.accel_offset}
    return criteria.normalised(tpm.n_speed, tpm.n_accel), grid


def _tpm_label(tpm: TransitionMatrix, default: str = "") -> str:
    return str(tpm.meta.get("tpm_id", tpm.meta.get("category", default)))


def _select_lowest(codes: IntArray, accepted: dict[int, Any], best: Any, n: int, ps: tuple[float, float, float],
                   cap: int, n_min: int, cap_factor: float, partial_ok: bool, why: str,
                   label: str) -> tuple[int, list[int]]:
    """(tried, the selected k): the ``n`` lowest accepted k of the judged prefix, or what a partial result
    keeps; a :class:`GenerationError` saying what was found and how close when there are too few."""
    where = f"TPM {label}"
    acc_sorted = sorted(accepted)
    judged = int(np.argmax(codes < 0)) if (codes < 0).any() else codes.size  # contiguous judged prefix
    if len(acc_sorted) >= n and acc_sorted[n - 1] < judged:
        return acc_sorted[n - 1] + 1, acc_sorted[:n]
    tried = judged
    sel = [k for k in acc_sorted if k < judged]
    cap_n = int((codes[:tried] == CAPPED).sum())
    near = ""
    if best is not None and math.isfinite(best[0]):
        rd = ", ".join(f"{name} {100 * d:+.1f} %" for name, d in zip(("α", "β", "γ"), best[2]))
        near = f"; the closest candidate (k={best[1]}) deviates {rd} (ψ = {', '.join(f'{p:g}' for p in ps)})"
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
    return tried, sel


def _candidate(tpm: TransitionMatrix, chain: Chain, veh: Vehicle, tg: Targets, v: FloatArray, k: int, seed: int,
               sa_distance: float | None, source: str, how: str = "rejection") -> Candidate:
    """Candidate k of seed ``seed``: its cycle, re-measured, with its signed deviations θ/θ′ − 1."""
    cyc = Cycle(f"cand_s{seed}_k{k:05d}", v, chain.dt_s, 0.0, source=source)
    m = measure(veh, v, chain.dt_s, where=cyc.name)
    rd = {"alpha": m["alpha"] / tg.alpha - 1.0, "beta": m["beta"] / tg.beta - 1.0, "gamma": m["gamma"] / tg.gamma - 1.0}
    return Candidate(k, seed, cyc, m, rd, sa_distance, how=how)


def _generate_conditioned(tpm: TransitionMatrix, chain: Chain, veh: Vehicle, tg: Targets,
                          ps: tuple[float, float, float], crit: Criteria | None, grid: Any, n_min: int, cap: int,
                          seed: int, n: int, pool_seed: int, max_share: float | None, max_runs: int,
                          deadline: float | None, partial_ok: bool, progress: Callable[[int, int], None] | None,
                          t0: float, duration_s: float, time_budget_s: float | None,
                          cap_factor: float, workers: int = 1, probe: dict[str, Any] | None = None) -> GenerationResult:
    """:func:`generate_candidates` with ``method="conditioned"`` (:mod:`tasks.markov.conditioned`).

    A probe of :data:`PROBE_CHAINS` plain chains decides the path: when at least
    :data:`PROBE_ACCEPT` of them land in the window, plain rejection is faster and exact, and the
    request is exactly a ``method="rejection"`` request (``meta["sampler"].path == "rejection"``).
    """
    from tasks.markov import conditioned as cond

    share_cap = cond.MAX_SHARE if max_share is None else float(max_share)
    if not (0.0 <= share_cap <= 1.0):
        raise InputError(f"max_share={max_share!r} must be in [0, 1]", where="max_share")
    where = f"TPM {tpm.meta.get('tpm_id', tpm.meta.get('category', '?'))}"
    sel, stats, closest, why = cond.sample_candidates(
        chain, veh, tg, ps, crit, grid, n_min, cap, seed, n, pool_seed, max_share=share_cap, max_runs=max_runs, deadline=deadline, progress=progress, workers=workers)
    stats["probe"] = probe
    if why is not None and why.startswith("no excursion"):
        raise GenerationError(f"{where}: the chain never leaves standstill ({why}); choose a category whose drives "
                              "move", where=where, method="conditioned")
    if why is not None and (not partial_ok or not sel):
        near = ""
        if closest is not None:
            sc, kc, rel = closest
            rd = ", ".join(f"{name} {100 * d:+.1f} %" for name, d in zip(("α", "β", "γ"), rel))
            near = (f"; the closest trace (run k={kc}) deviates {rd} (ψ = {', '.join(f'{p:g}' for p in ps)}"
                    + (", and misses a window" if sc > 1 and np.all(np.abs(rel) <= ps) else "") + ")")
        if "time budget" in why:
            why = f"the time budget of {time_budget_s:g} s ran out"
        if stats.get("trials") and stats.get("capped_trials", 0) >= 0.99 * stats["trials"]:
            back = stats["trials"] - stats["capped_trials"]
            raise GenerationError(
                f"{where}: {'none' if back == 0 else f'only {back}'} of {stats['trials']} excursion-level trials "
                f"returned to standstill within the cap of {cap} samples ({cap_factor:g} × {n_min}); use a longer "
                "cap_factor or duration, or drives that stop", where=where, tried=stats["trials"],
                capped=stats["capped_trials"], method="conditioned")
        hint = ("raise the time budget, loosen ψ or the windows" if "time budget" in why
                else "loosen ψ or the windows, or use a category whose drives resemble the target")
        raise GenerationError(
            f"{where}: found {len(sel)} of {n} candidates after {stats['runs']} sampler runs ({why}; "
            f"{stats['trials']} excursion-level trials, {stats['proposals']} MCMC proposals){near}. {hint[0].upper()}"
            f"{hint[1:]}", where=where, tried=stats["runs"], accepted=len(sel), wanted=n, method="conditioned")
    cands = [_candidate(tpm, chain, veh, tg, chain.speed_mps[d.states], d.sample.k, seed, d.sa_distance,
                        source=f"markov-conditioned {_tpm_label(tpm)} seed {seed} k {d.sample.k} pool {pool_seed}",
                        how=d.sample.how) for d in sel]
    for c in cands:
        c.pool_seed = pool_seed
    tried = (sel[-1].sample.k + 1) if len(sel) == n else stats["runs"]
    meta = {"method": "conditioned", **_request_meta(tpm, chain, veh, n_min, cap, workers, crit),
            "pool_seed": pool_seed, "sampler": SamplerStats.from_stats(stats)}
    return GenerationResult(cands, tried, len(cands), int(stats.get("capped_trials", 0)), time.perf_counter() - t0,
                            int(stats["pool_samples"]),
                            tg, ps, seed, duration_s, meta)


def _run_parallel(job: _Job, n: int, max_tries: int, workers: int, chunk: int, deadline: float | None,
                  progress: Callable[[int, int], None] | None, k_start: int = 0) -> tuple[list[_ChunkResult], bool]:
    """Chunks [k0, k0+chunk) from ``k_start`` judged in worker processes, in order, until the n lowest are known."""
    results: dict[int, _ChunkResult] = {}
    timed_out = False
    next_k0 = k_start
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
            judged = k_start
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
def candidate_metadata(result: GenerationResult, c: Candidate) -> dict[str, Any]:
    """Schema metadata of a candidate file: seed, k, TPM, method, α β γ, targets, ψ (nothing time-dependent)."""
    md = {"equicycle.kind": "candidate", "equicycle.seed": c.seed, "equicycle.k": c.k,
          "equicycle.tpm_id": result.meta.get("tpm_id") or "", "equicycle.category": result.meta.get("category") or "",
          "equicycle.alpha": repr(float(c.measures["alpha"])), "equicycle.beta": repr(float(c.measures["beta"])),
          "equicycle.gamma": repr(float(c.measures["gamma"])),
          "equicycle.targets": repr(result.targets.as_dict()), "equicycle.psi": repr(list(result.psi)),
          "equicycle.method": result.meta.get("method", "rejection")}
    if result.meta.get("pool_seed") is not None:
        md["equicycle.pool_seed"] = int(result.meta["pool_seed"])
    return md


def write_candidates(result: GenerationResult, out_dir: str | Path, names: Sequence[str] | None = None) -> list[Path]:
    """Write every candidate as a Parquet cycle file ``<out_dir>/<name>.parquet``; returns the paths."""
    return [Path(ps[0]) for ps in write_candidate_files(result, out_dir, names, ("parquet",))]


def write_candidate_files(result: GenerationResult, out_dir: str | Path, names: Sequence[str] | None = None,
                          formats: Sequence[str] = ("parquet",)) -> list[list[str]]:
    """Write every candidate as ``<out_dir>/<name>.parquet`` (and ``.csv`` when asked), one list of paths each.

    ``names`` default to ``cand_s{seed}_k{k:05d}``. The files carry :func:`candidate_metadata`
    and nothing time-dependent, so re-running with the same seed writes identical bytes.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    names = list(names) if names is not None else [Path(c.file_name).stem for c in result.candidates]
    if len(names) < len(result.candidates):
        raise InputError(f"{len(result.candidates)} candidates but only {len(names)} names", where="generate")
    paths = []
    for c, name in zip(result.candidates, names):
        cyc = Cycle(name, c.cycle.speed_mps, c.cycle.dt_s, 0.0, source=c.cycle.source, grade_frac=c.cycle.grade_frac,
                    grade_by=c.cycle.grade_by)
        paths.append(write_cycle_files(cyc, out / name, formats, candidate_metadata(result, c)))
    return paths


@dataclass
class GeneratedCandidates:
    """What :func:`generate_and_write` made: the generation result and every candidate's files."""

    result: GenerationResult
    names: list[str]
    paths: list[list[str]]

    def candidate_entries(self) -> list[dict[str, Any]]:
        """One JSON-able entry per candidate: name, paths (``path`` = the first), seed, method and its summary."""
        meta = self.result.meta
        out = []
        for c, name, paths in zip(self.result.candidates, self.names, self.paths):
            e = {"name": name, "path": paths[0] if paths else None, "paths": paths, "seed": c.seed,
                 "method": meta.get("method"), "samples": len(c.cycle), "rel_dev": c.rel_dev, **c.summary()}
            if meta.get("pool_seed") is not None:
                e["pool_seed"] = int(meta["pool_seed"])
            out.append(e)
        return out

    def to_dict(self) -> dict[str, Any]:
        """The request's summary (tries, sampler statistics, seconds, targets, ψ) and its candidates, JSON-able."""
        return jsonable({**self.result.summary(), "candidates": self.candidate_entries()})


def generate_and_write(tpm: TransitionMatrix | str | Path, targets: Any, vehicle: Any, out_dir: str | Path,
                       names: Sequence[str] | None = None, formats: Sequence[str] = ("parquet",),
                       criteria: Criteria | Mapping[str, Any] | None = None, roads: Any = None,
                       road_windows: Any = None, **options: Any) -> GeneratedCandidates:
    """The step of the generation stage: :func:`generate_candidates`, then :func:`write_candidates`.

    tpm : a :class:`TransitionMatrix` or the path of a saved one.
    criteria : a :class:`Criteria`, or a JSON-able mapping of its windows (``duration_s``,
        ``idle_share``, ``distance_m``, ``mean_pos_speed_mps``: [low, high]) plus optionally
        ``sa_max_distance`` (the category distribution is then the TPM's own occupancy).
    roads : a :class:`tasks.markov.road.GradeChain` (or its file): the candidates are put on generated roads
        (:func:`tasks.markov.road.put_on_roads`, windows ``road_windows``); 3n + 5 speed traces
        are generated (4× more at a time while roads admit fewer than ``n``, up to 48n + 5), and the
        first ``n`` that a road admits are kept.
    options : every other keyword of :func:`generate_candidates` (psi, duration_s, n, seed, method…).

    Called by ``equicycle generate``, by the stage's Prefect task and, through it, by the order flow.
    """
    from tasks.markov.select import category_sa_histogram

    t = tpm if isinstance(tpm, TransitionMatrix) else TransitionMatrix.load(tpm)
    crit = criteria
    if isinstance(criteria, Mapping):
        c = dict(criteria)
        sa = c.pop("sa_max_distance", None)
        crit = Criteria(**c, sa_hist=category_sa_histogram(t) if sa is not None else None, sa_max_distance=sa)
    if roads is None:
        res = generate_candidates(t, targets, vehicle, criteria=crit, **options)
    else:
        from tasks.markov.road import GradeChain, RoadWindows, put_on_roads

        if isinstance(roads, (str, Path)):
            roads = GradeChain.load(roads)
        if isinstance(road_windows, Mapping):
            road_windows = RoadWindows(**{k: (None if w is None else tuple(w)) for k, w in road_windows.items()})

        want = int(options.pop("n", 10))
        partial = bool(options.pop("partial_ok", False))
        veh = load_vehicle(vehicle)
        # the first speed candidates (k order: a prefix whatever n is) that a road admits; more are drawn
        # while too few are admitted, up to ROAD_MAX_OVERSAMPLE times the wanted number
        n_speed, cap = ROAD_OVERSAMPLE * want + 5, ROAD_MAX_OVERSAMPLE * want + 5
        while True:
            speed = generate_candidates(t, targets, vehicle, criteria=crit, n=n_speed, partial_ok=True, **options)
            res = put_on_roads(speed, roads, veh, road_windows)
            if len(res.candidates) >= want or len(speed.candidates) < n_speed or n_speed >= cap:
                break
            n_speed = min(cap, 4 * n_speed)
        got = len(res.candidates)
        if got < want and not partial:
            r = res.meta["roads"]
            short = (f"the generation stopped at {r['candidates_in']} speed candidates (raise max_tries or loosen ψ)"
                     if len(speed.candidates) < n_speed else f"{r['candidates_in']} speed candidates is the most drawn")
            raise GenerationError(f"roads admitted {got} of the {r['candidates_in']} speed candidates, {want} wanted "
                                  f"({r['tries']} roads drawn per candidate; a road must keep α, β, γ within ψ on "
                                  f"its slope and meet the δ and elevation-gain windows; {short}): loosen ψ or "
                                  "the road windows", where="roads", wanted=want, accepted=got)
        res.candidates = res.candidates[:want]
        res.accepted = len(res.candidates)
    names = list(names) if names is not None else [Path(c.file_name).stem for c in res.candidates]
    return GeneratedCandidates(res, names[:len(res.candidates)], write_candidate_files(res, out_dir, names, formats))


#: with roads, this many times the wanted number of speed candidates (plus 5) are generated first, and
#: up to ROAD_MAX_OVERSAMPLE times while roads admit too few of them
ROAD_OVERSAMPLE = 3
ROAD_MAX_OVERSAMPLE = 48


def default_workers() -> int:
    """Processes to use by default: the CPUs this process may run on."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


__all__ = ["Candidate", "Chain", "ChainStream", "GeneratedCandidates", "GenerationResult", "SamplerStats", "candidate_metadata",
           "candidate_rng", "compile_chain", "default_workers", "generate_and_write", "generate_candidates",
           "generate_states", "resolve_a_max", "write_candidate_files", "write_candidates",
           "Criteria", "Targets", "pad_traces"]
