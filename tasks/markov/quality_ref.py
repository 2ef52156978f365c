"""A category's chain as the fleet reference of the cycle-quality figures (:mod:`tasks.quality`).

The chain's counts are what the fleet did. On the chain's speed grid a state of a cycle is its speed
bin and the next one's: the fleet's states are the speed pairs (i(s), i(s′)) of the observed
transitions s → s′, and its transitions the speed triples (i(s), i(s′), i(s″)) of the chain's two-step
paths s → s′ → s″. The SAFD counts every observed transition at (v, a) = (speed(s), (speed(s′) −
speed(s)) / Δt) on the coarse SAFD bins, the way a cycle's samples are counted (a forward difference),
and the 99th percentile speed is read off the same counts.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import numpy as np

from tasks.markov.tpm import TransitionMatrix
from tasks.quality import FleetReference, fleet_drivability, safd, weighted_percentile


def fleet_reference(tpm: TransitionMatrix, name: str | None = None,
                    drives: Iterable[np.ndarray] | None = None, dt_s: float = 1.0) -> FleetReference:
    """The :class:`~tasks.quality.FleetReference` of a chain; with ``drives`` (speed traces [m/s]) also
    their drivability figures (:func:`tasks.quality.fleet_drivability`)."""
    rows = np.repeat(np.arange(tpm.n_states, dtype=np.int64), np.diff(tpm.indptr))
    cols = tpm.indices.astype(np.int64)
    n = int(tpm.n_speed)
    si, sj = tpm.speed_bin_of(rows), tpm.speed_bin_of(cols)
    pairs = np.unique(si * n + sj)
    triples = two_step_speed_triples(tpm, rows, cols, n)
    # the fleet's (v, a) samples as the cycles' are measured: speed on the grid, forward difference to the next
    v = tpm.speed_of(rows)
    a, w = (tpm.speed_of(cols) - v) / dt_s, tpm.counts.astype(float)
    med = fleet_drivability(drives, dt_s) if drives is not None else None
    return FleetReference(name=name or str(tpm.meta.get("category", "fleet")), speed_bin_mps=tpm.speed_bin_mps,
                          n_speed=n, pairs=pairs, triples=triples, safd=safd(v, a, w),
                          p99_speed_mps=weighted_percentile(v, w, 0.99), drivability=med)


def two_step_speed_triples(tpm: TransitionMatrix, rows: np.ndarray, cols: np.ndarray, n: int) -> np.ndarray:
    """Sorted codes (i(s) · n + i(s′)) · n + i(s″) of every two-step path s → s′ → s″ of the chain."""
    # per middle state s′: the distinct speed bins it is entered from and left to
    into = np.unique(cols * n + tpm.speed_bin_of(rows))  # (s′, i(s)) pairs
    out = np.unique(rows * n + tpm.speed_bin_of(cols))  # (s′, i(s″)) pairs
    mid_in, i_prev = into // n, into % n
    mid_out, i_next = out // n, out % n
    start = np.searchsorted(mid_out, mid_in, side="left")
    stop = np.searchsorted(mid_out, mid_in, side="right")
    reps = stop - start
    base = np.repeat((i_prev * n + tpm.speed_bin_of(mid_in)) * n, reps)
    idx = np.concatenate([np.arange(a, b) for a, b in zip(start, stop)]) if reps.sum() else np.zeros(0, np.int64)
    return np.unique(base + i_next[idx])


def load_fleet_reference(tpm_path: str | Path, name: str | None = None) -> FleetReference:
    """:func:`fleet_reference` of a stored TPM file (local or URI)."""
    return fleet_reference(TransitionMatrix.load(tpm_path), name)
