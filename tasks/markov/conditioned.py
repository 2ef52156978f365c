"""Conditioned Markov generation: the category's chain conditioned on the selection window.

:func:`tasks.markov.step.generate_candidates` with ``method="rejection"`` steps whole chains
and keeps those that land in the window W; on a category far from the target (urban drives
against NEDC) only about 1 chain in 10⁴–10⁵ does. ``method="conditioned"`` aims at the same law —
the compiled chain's stopped trace conditioned on W — faster. What is exact and what is not is
stated below; issue 28 found that the previous version (one fixed pool per request, d958070)
was not the chain's law, and ``tests/test_generate_law.py`` checks this one against plain chains.

Paths
-----
**Probe.** A request first steps the seed's plain chains k = 0 … :data:`PROBE_CHAINS` − 1 (in
:mod:`tasks.markov.step`). If at least :data:`PROBE_ACCEPT` land in W, plain rejection is
fast there and *is* the chain's law: the request is then exactly the ``method="rejection"``
request of the same seed (``sampler.path = "rejection"``). Otherwise it takes the excursion path
below (``sampler.path = "pool"``).

The argument (excursion path)
-----------------------------
**Regeneration.** Let ι be the idle state (v, a) = (0, 0), x_0 = ι. Call t an *arrival* when
x_t = ι and x_{t−1} ≠ ι. Arrivals are stopping times in ι, so by the strong Markov property the
pieces between consecutive arrivals (*excursions* E_1, E_2, …: a dwell in ι, moving samples, the
arrival) are iid with the chain's excursion law q₀.

**Additive measures and the stop rule.** Each sample's contribution to the measures depends only
on its own and its predecessor's speed bin (the rows of :func:`tasks.markov.excursions.pair_table`,
built with :func:`tasks.vehicle.modes`, as :class:`tasks.markov.stream.Screen` does), and every
excursion starts after an idle sample, so a trace's α, β, γ, distance, idle share and mean
positive speed are sums over its excursions. The plain generator stops at the first standstill
sample at index ≥ N − 1; with C_i = L_1 + … + L_i the trace is E_1 … E_{j−1} and E_j cut at its
first standstill position p ≥ N − 1 − C_{j−1}. Each excursion keeps its standstill positions and
prefix sums there (:class:`ExcursionPool`), so the stop is one ``searchsorted``. Excursions still
moving after ``cap`` samples are stored cut there with a marker arrival; a trace that needs one
further is longer than the cap and is discarded, as in the plain generator.

**Fresh excursions, also where they are rare** (:mod:`tasks.markov.excursions`). Besides q₀ the
sampler steps kernels q_l: the excursion law conditioned on reaching speed v_l (30 … 110 km/h,
those with 10⁻⁷ < P_l < 0.5), an exact Doob h-transform of the chain (one sparse solve for
g_l(x) = P_x(reach v_l before ι)). For every excursion, q_l(E)/q₀(E) = r_l(E)/P_l with
r_l ∈ {0, 1} (or g_l(last state) for one cut at the cap), so for the mixture q = Σ c_k q_k of the
lanes' actual shares the weight w(E) = q₀(E)/q(E) is exact. Every sampler run k draws its own
lanes fresh from the chain (:func:`walk_runs`; :data:`RUN_LANES` lanes, one generator seeded by
``SeedSequence(pool_seed, spawn_key=(RUN_POOL_KEY, seed, k))``); each lane contributes a fixed
number of excursions (never "until a sample budget", which would favour short ones). So **run k
has its own excursions**, an iid sample P_k of q, shared with no other run: candidates of one
request are independent, and no excursion appears in two of them. Runs are walked together in
batches (one vectorised step for every lane of every run of the batch, O(1) alias draws), but
run k's lanes use only run k's generator, so P_k does not depend on the batch.

**Run k** targets π̂_k, the chain whose excursion law is P_k weighted by w (ŵ_k ∝ Σ_{e∈P_k} w_e δ_e,
a self-normalised importance estimate of q₀ that holds ~ 10² times more of the rare fast
excursions than a plain pool of the same size), conditioned on W and on no excursion of P_k
appearing twice in the trace. First **excursion-level rejection**: trials are excursion
sequences drawn from ŵ_k, cut by the stop rule; the first of :data:`REJECTION_TRIALS` inside W is
an exact draw from π̂_k. Failing that, a **Metropolis–Hastings** chain on x = (E_1, E_2, …) from the
closest trial: with m(x) = j(x) the excursions the trace touches, a move picks i ~ U{1 … m(x)} and
proposes E' uniformly from P_k, accepted with probability 1_W(x') · 1[no repeat] ·
min(1, m(x)/m(x') · w(E')/w(E_i)) — detailed balance for π̂_k (the uniform proposal is
symmetric, the weights and the m-ratio correct the target and the state-dependent choice of i).
Excursions beyond the stop are ŵ_k draws carried along. The state is taken at a fixed proposal
count (:data:`BURN_SWEEPS` expected accepted moves per excursion after a calibration, never
"after so many accepted moves", which samples the jump chain; the calibrated acceptance is
floored at :data:`ACC_FLOOR`, so the burn-in is fixed in advance and bounded). The chains of a
batch's runs are stepped together (vectorised), each with its own streams and excursions.

**Why the result is the chain's law, and what is approximate.** Conditionally on P_k, candidate k
is an exact (rejection) or MCMC draw from π̂_k; over the randomness of P_k its law is E[π̂_k].
π̂_k is a ratio of importance estimates, so E[π̂_k] differs from π (the chain conditioned on W) by
the ratio-estimator bias, O(1/ESS_W) where ESS_W is the effective number of run-k excursions able
to carry W's rare part (a few hundred fast excursions per run with the defaults). Two things are
therefore approximate: that bias, and the MCMC's finite burn-in. Their joint size is what
``tests/test_generate_law.py`` measures against plain chains: urban → NEDC-1220 on the sample
fleet at ψ = (0.1, 0.06, 0.3), one request of n = 300 (seed 5) against 300 plain-chain draws
(1.12·10⁶ chains): with the per-run walks of this version, 263 candidates by excursion-level
rejection and 40 by MCMC, KS p-values 0.29 (γ) to 1 over nine statistics, 2.6 after Bonferroni
(0.21, 1.9 at twice the burn-in); 0 of 300 candidates share a ≥ 60 s moving run. (The wave
version before it: 0.066 to 1, 0.59.) The MCMC alone, at the paper's ψ where 97 % of candidates
come from it: n = 200 against n = 200 at four times the burn-in, smallest KS p 0.052 (idle share),
0.47 after Bonferroni. The previous fixed-pool sampler gave p = 2.6·10⁻⁵ (max speed) and 98 %
sharing on the same request. A difference smaller than these 200–300-draw tests resolve (≈ 0.1
in a CDF) is not excluded.

**Not done** (issue 28): several chains per run with a split-R̂ check and burn-in extended until it
passes — the excursion path reports proposals, moves and ``burn_in_incomplete``, not R̂.

**Diversity.** Candidates share nothing by construction, so long identical runs appear only as
often as the law makes them (reported as ``identical_run_share``: candidates with a ≥ 60 s moving
run identical to another's). ``max_share`` < 1 additionally skips a candidate whose samples in
such identical runs exceed that share of the shorter trace (off by default).

**Reproducibility.** Run k's outcome is a pure function of (TPM, limit, Δt, N, cap, pool seed,
seed, k, window), whichever batch or process computes it (batches are sized from the runs still
wanted; ``--workers`` spreads them over processes), and the selected set is the n smallest k that
succeed, so ``workers`` changes the time, not the files.

Every accepted candidate is then materialised and judged on its trace by
:func:`tasks.markov.select.evaluate_batch`, the decision of record, like the plain generator's.

Modules
-------
This module is the request (:func:`sample_candidates`); its parts live beside it, by what they are:
the probe that picks the path is in :mod:`tasks.markov.step`; :mod:`tasks.markov.excursion_walk` walks
each run's fresh excursions (:class:`ExcursionPool`); :mod:`tasks.markov.exact_rejection` holds the
window and the excursion-level rejection; :mod:`tasks.markov.mcmc` the Metropolis–Hastings chains
(:class:`ConditionedSampler`); :mod:`tasks.markov.sampler_runs` computes batches of runs, here and in
worker processes; :mod:`tasks.markov.diagnostics` the shares and summaries. The names are re-exported
here.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np

from tasks.markov.diagnostics import (  # noqa: F401  (re-exported)
    LONG_RUN_S,
    _ShareIndex,
    identical_run_share,
    long_runs,
    share,
    summary_for_json,
    title_for,
)
from tasks.markov.exact_rejection import (  # noqa: F401  (re-exported)
    COND_KEY,
    REJECTION_TRIALS,
    TRIAL_BLOCK,
    RejectionSampler,
    Sample,
    Window,
    _cut,
    _draw_sequences,
    evaluate_sequences,
    reject_runs,
)
from tasks.markov.excursion_walk import (  # noqa: F401  (re-exported)
    _POOL_LOCK,
    _POOL_STATES,
    LEVEL_DIVISOR,
    POOL_KEY,
    POOL_LANES,
    POOL_SAMPLES,
    POOL_SAMPLES_LIMIT,
    RUN_LANES,
    RUN_PER_LANE,
    RUN_POOL_KEY,
    ExcursionPool,
    FloatArray,
    IntArray,
    build_pool,
    build_runs,
    lane_targets,
    pool_size_for,
    seed_int,
    walk_runs,
)
from tasks.markov.excursions import build_kernels
from tasks.markov.mcmc import (  # noqa: F401  (re-exported)
    ACC_FLOOR,
    BURN_SWEEPS,
    CALIBRATION_PROPOSALS,
    MCMC_MAX_PROPOSALS,
    PROPOSALS_MIN,
    PROPOSALS_PER_ROUND,
    STALL_ROUNDS,
    TAIL_BLOCK,
    ConditionedSampler,
    Phase,
)
from tasks.markov.sampler_runs import (  # noqa: F401
    FAIL_RUNS,
    MAX_BATCH_RUNS,
    BatchOutcome,
    Drawn,
    RequestContext,
    _Batches,
    run_batch,
)
from tasks.markov.select import Criteria, Targets
from tasks.vehicle import Vehicle

#: a request stops when this many runs in a row added no candidate (failed or overlapping)
STALE_RUNS = 64
#: default bound on the share of samples two candidates of one request take from the same excursions
MAX_SHARE = 1.0


def _new_stats(chain: Any, max_share: float, workers: int, pool_seed: int, lanes: int, per_lane: int,
               ) -> dict[str, Any]:
    """The request's statistics before its first run (the counts :func:`run_batch` adds to at zero)."""
    return {"method": "conditioned", "path": "pool", "runs": 0, "by_rejection": 0, "by_mcmc": 0,
            "failed_runs": 0, "trials": 0, "proposals": 0, "moves": 0, "burn_in_incomplete": 0,
            "record_rejected": 0, "overlap_rejected": 0, "capped_trials": 0, "pool_samples": 0,
            "pool_excursions": 0, "walk_seconds": 0.0, "rejection_seconds": 0.0,
            "mcmc_seconds": 0.0,
            "max_share": max_share, "workers": int(workers),
            "pool_seed": int(pool_seed), "run_pool": {"lanes": int(lanes), "per_lane": int(per_lane)},
            "kernels": build_kernels(chain).describe()}


def sample_candidates(chain: Any, vehicle: Vehicle, targets: Targets, psi: tuple[float, float, float],
                      criteria: Criteria | None, grid: Any, n_min: int, cap: int, seed: int, n: int,
                      pool_seed: int, per_lane: int = 0, max_share: float = MAX_SHARE, max_runs: int = 10**6,
                      deadline: float | None = None, progress: Callable[[int, int], None] | None = None,
                      lanes: int = 0, rejection_trials: int = REJECTION_TRIALS,
                      burn_sweeps: int = BURN_SWEEPS, workers: int = 1,
                      ) -> tuple[list[Drawn], dict[str, Any], tuple[float, int, list[float]] | None, str | None]:
    """The ``n`` lowest candidates k that succeed (module docstring), in batches of runs.

    Returns (selected, sampler statistics, closest failed run as (score, k, rel), why it stopped
    short or None).
    """
    t0 = time.perf_counter()
    per_lane, lanes = per_lane or RUN_PER_LANE, lanes or RUN_LANES
    stats = _new_stats(chain, max_share, workers, pool_seed, lanes, per_lane)
    if not np.any(chain.speed_mps[chain.indices] > 0):
        return [], stats, None, "no excursion of the chain ever leaves standstill (the drives never move)"
    ctx = RequestContext(chain, vehicle, targets, psi, criteria, grid, n_min, cap, seed, pool_seed, per_lane, lanes,
                         rejection_trials, burn_sweeps)
    selected: list[Drawn] = []
    overlap = _ShareIndex(chain.dt_s)
    closest: tuple[float, int, list[float]] | None = None
    fails_in_row = since_last = 0
    why: str | None = None
    with _Batches(ctx, workers, max_runs, deadline) as batches:
        while len(selected) < n:
            if batches.next_k >= max_runs and not batches.inflight:
                why = f"max_tries={max_runs} sampler runs were made"
                break
            if deadline is not None and time.monotonic() > deadline:
                why = "the time budget ran out"
                break
            w = batches.next(n - len(selected))
            for key, val in w.counts.items():
                stats[key] += val
            stats["runs"] = w.k1
            if w.closest is not None and (closest is None or w.closest[:2] < closest[:2]):
                closest = w.closest
            for k in range(w.k0, w.k1):
                d = w.found.get(k)
                since_last += 1
                if d is None:
                    stats["failed_runs"] += 1
                    fails_in_row += 1
                    continue
                fails_in_row = 0
                runs = long_runs(chain.speed_mps[d.states], chain.dt_s)
                worst = overlap.largest(runs, d.sample.length)
                if worst > max_share:
                    stats["overlap_rejected"] += 1
                    continue
                since_last = 0
                selected.append(d)
                overlap.add(runs, d.sample.length, worst)
                if len(selected) == n:
                    stats["runs"] = k + 1
                    break
            if progress is not None:
                progress(stats["runs"], len(selected))
            if w.timed_out and len(selected) < n:
                why = "the time budget ran out"
                break
            if not selected and fails_in_row >= FAIL_RUNS:
                why = f"{fails_in_row} sampler runs in a row found no trace inside the window"
                break
            if since_last >= STALE_RUNS:
                why = (f"{since_last} sampler runs in a row added no candidate ({stats['failed_runs']} runs found no "
                       f"trace inside the window, {stats['overlap_rejected']} shared more than max_share = "
                       f"{max_share:g} of their samples with an earlier candidate)")
                break
    stats["share_max"] = overlap.max_share
    stats["identical_run_share"] = identical_run_share([chain.speed_mps[d.states] for d in selected], chain.dt_s)
    stats["seconds"] = time.perf_counter() - t0
    return selected, stats, closest, why if len(selected) < n else None


__all__ = ["BURN_SWEEPS", "ConditionedSampler", "Drawn", "ExcursionPool", "MAX_SHARE", "Sample", "Window",
           "build_pool", "evaluate_sequences", "pool_size_for", "sample_candidates", "share"]
