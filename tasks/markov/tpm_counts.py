"""Transition counts that add up: the TPM of many drives as a sum of the counts of its drive chunks.

:func:`count_transitions` counts the within-drive transitions of some drives (the same states as
:func:`tasks.markov.tpm.build_tpm`: speed bin i = floor(v/w + ½), acceleration bin
m = floor(a/b + ½) of the forward difference, the last sample of a drive accelerating 0) on the
*unbounded* grid (i, m): no grid offset or size is fixed yet, so counts of disjoint drive sets add
(``a + b``, :func:`sum_counts`) in any order and grouping to the counts of their union, and
:meth:`TransitionCounts.to_tpm` puts them on the smallest grid covering every visited state, which
is :func:`build_tpm`'s grid. So for drives split into chunks in any way (a drive never split)::

    sum_counts(count_transitions(c) for c in chunks).to_tpm(**meta) == build_tpm(all drives, **meta)

— grid, counts and metadata (tested). :func:`count_on_dask` runs the counting of each chunk on a
Dask worker (each loads its own chunk: a warehouse read there) and sums in the driver; a counts
store can keep :class:`TransitionCounts` per category and add a night's counts to them.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from equicycle.errors import InputError
from equicycle.units import KMH
from tasks.markov.tpm import (
    DEAD_END_POLICY,
    IntArray,
    TransitionMatrix,
    _concat,
    _count_transitions,
    _sample_states,
    check_grid_size,
)


@dataclass(frozen=True, eq=False)
class TransitionCounts:
    """Counts of (i, m) → (i', m') transitions and the visited states of some drives (module docstring).

    speed_bin_kmh, accel_bin_mps2, dt_s : the binning. [km/h], [m/s²], [s]
    pairs : int64 (n, 4): i_from, m_from, i_to, m_to, sorted, unique.
    counts : int64 (n,): transitions of each pair.
    visited : int64 (k, 2): every (i, m) some sample is in (a drive's last sample and a one-sample
        drive included), sorted, unique.
    n_drives, n_samples, n_transitions : totals (n_transitions = n_samples − n_drives).
    """

    speed_bin_kmh: float
    accel_bin_mps2: float
    dt_s: float
    pairs: IntArray
    counts: IntArray
    visited: IntArray
    n_drives: int
    n_samples: int
    n_transitions: int

    def binning(self) -> tuple[float, float, float]:
        return (float(self.speed_bin_kmh), float(self.accel_bin_mps2), float(self.dt_s))

    def __add__(self, other: TransitionCounts) -> TransitionCounts:
        return sum_counts([self, other])

    def equals(self, other: TransitionCounts) -> bool:
        return (self.binning() == other.binning() and np.array_equal(self.pairs, other.pairs)
                and np.array_equal(self.counts, other.counts) and np.array_equal(self.visited, other.visited)
                and (self.n_drives, self.n_samples, self.n_transitions)
                == (other.n_drives, other.n_samples, other.n_transitions))

    def to_tpm(self, **meta: Any) -> TransitionMatrix:
        """The :class:`TransitionMatrix` of these counts on the smallest covering grid, with
        :func:`build_tpm`'s metadata (``meta`` first, then n_drives, n_samples, … as it adds them)."""
        if not self.n_samples:
            raise InputError("build_tpm: no drives (or only empty ones) to build a TPM from; check the category and "
                             "dataset version", where="build_tpm")
        m0 = int(self.visited[:, 1].min())
        n_speed = int(self.visited[:, 0].max()) + 1
        n_accel = int(self.visited[:, 1].max()) - m0 + 1
        n_states = check_grid_size(n_speed, n_accel, self.speed_bin_kmh, self.accel_bin_mps2)
        rows = self.pairs[:, 0] * n_accel + (self.pairs[:, 1] - m0)
        cols = self.pairs[:, 2] * n_accel + (self.pairs[:, 3] - m0)
        order = np.lexsort((cols, rows))
        rows, cols, cnt = rows[order], cols[order], self.counts[order]
        indptr = np.zeros(n_states + 1, dtype=np.int64)
        np.cumsum(np.bincount(rows, minlength=n_states), out=indptr[1:])
        info = dict(meta)
        info.update({
            "n_drives": int(self.n_drives), "n_samples": int(self.n_samples), "n_transitions": int(self.n_transitions),
            "n_states": int(len(self.visited)), "n_states_visited": int(len(self.visited)),
            "n_states_live": int(np.count_nonzero(np.diff(indptr))),
            "speed_bin_kmh": float(self.speed_bin_kmh), "accel_bin_mps2": float(self.accel_bin_mps2),
            "dt_s": float(self.dt_s), "dead_end_policy": DEAD_END_POLICY,
            "accel_definition": "forward difference, last sample 0",
            "binning": "round to nearest: speed i*w, accel (m0+j)*b; speed bin 0 = standstill",
        })
        b = float(self.accel_bin_mps2)
        return TransitionMatrix(speed_bin_mps=float(self.speed_bin_kmh * KMH), accel_bin_mps2=b, n_speed=n_speed,
                                accel_min_mps2=float((m0 - 0.5) * b), n_accel=n_accel, indptr=indptr,
                                indices=cols.astype(np.int64), counts=cnt.astype(np.int64), meta=info)


def empty_counts(dt_s: float = 1.0, speed_bin_kmh: float = 1.0, accel_bin_mps2: float = 0.2) -> TransitionCounts:
    """No drives: the zero of :func:`sum_counts`."""
    z = np.zeros(0, dtype=np.int64)
    return TransitionCounts(float(speed_bin_kmh), float(accel_bin_mps2), float(dt_s), z.reshape(0, 4), z,
                            z.reshape(0, 2), 0, 0, 0)


def count_transitions(drives: Iterable[np.ndarray], dt_s: float = 1.0, speed_bin_kmh: float = 1.0,
                      accel_bin_mps2: float = 0.2) -> TransitionCounts:
    """The :class:`TransitionCounts` of the speed traces ``drives`` [m/s, one array per drive]; no
    drives (or only empty ones): :func:`empty_counts`. Bad bins, Δt or speeds raise as in build_tpm."""
    if not (np.isfinite(speed_bin_kmh) and speed_bin_kmh > 0 and np.isfinite(accel_bin_mps2) and accel_bin_mps2 > 0):
        raise InputError(f"build_tpm: bin widths must be positive (speed {speed_bin_kmh!r} km/h, "
                         f"accel {accel_bin_mps2!r} m/s²)", where="build_tpm")
    if not (np.isfinite(dt_s) and dt_s > 0):
        raise InputError(f"build_tpm: sample time dt_s={dt_s!r} s must be positive", where="build_tpm")
    drives = [d for d in (np.asarray(x, dtype=float).reshape(-1) for x in drives) if d.size]
    if not drives:
        return empty_counts(dt_s, speed_bin_kmh, accel_bin_mps2)
    v, lengths = _concat(drives, "build_tpm")
    ends = np.cumsum(lengths) - 1
    s, n_speed, n_accel, m0 = _sample_states(v, ends, dt_s, speed_bin_kmh * KMH, accel_bin_mps2)
    n_states = check_grid_size(n_speed, n_accel, speed_bin_kmh, accel_bin_mps2)
    visited, rows, cols, cnt = _count_transitions(s, n_states, ends[:-1])
    del s

    def unbounded(ids: IntArray) -> IntArray:
        i, j = np.divmod(np.asarray(ids, dtype=np.int64), n_accel)
        return np.stack([i, j + m0], axis=1)

    return TransitionCounts(float(speed_bin_kmh), float(accel_bin_mps2), float(dt_s),
                            np.concatenate([unbounded(rows), unbounded(cols)], axis=1),
                            np.asarray(cnt, dtype=np.int64), unbounded(visited),
                            int(lengths.size), int(v.size), int(v.size - lengths.size))


def _unique_rows(x: IntArray, weights: IntArray | None = None) -> tuple[IntArray, IntArray | None]:
    """The unique rows of an int64 matrix (sorted), with the sum of ``weights`` per row."""
    if not len(x):
        return x, (weights if weights is not None else None)
    lo, hi = x.min(axis=0), x.max(axis=0)
    span = hi - lo + 1
    if float(np.prod(span.astype(np.float64))) >= 2.0 ** 62:  # no int64 key: sort the rows themselves
        uniq, inv = np.unique(x, axis=0, return_inverse=True)
        inv = inv.reshape(-1)
        return uniq, (None if weights is None else
                      np.bincount(inv, weights=weights.astype(np.float64), minlength=len(uniq)).astype(np.int64))
    key = np.zeros(len(x), dtype=np.int64)
    for c in range(x.shape[1]):  # mixed radix over the columns' ranges: an order-keeping int64 key
        key = key * span[c] + (x[:, c] - lo[c])
    uniq, first, inv = np.unique(key, return_index=True, return_inverse=True)
    if weights is None:
        return x[first], None
    return x[first], np.bincount(inv, weights=weights.astype(np.float64), minlength=uniq.size).astype(np.int64)


def sum_counts(parts: Iterable[TransitionCounts]) -> TransitionCounts:
    """The counts of the union of disjoint drive sets (one binning). Exact: the int64 counts of the
    same pair are added (as float64 sums, exact below 2⁵³ transitions)."""
    parts = list(parts)
    if not parts:
        raise InputError("sum_counts: nothing to add (no counts given)", where="sum_counts")
    if len({p.binning() for p in parts}) > 1:
        raise InputError(f"sum_counts: counts of different binnings cannot be added "
                         f"({sorted({p.binning() for p in parts})}: speed bin km/h, accel bin m/s², Δt s)",
                         where="sum_counts")
    pairs, counts = _unique_rows(np.concatenate([p.pairs for p in parts]), np.concatenate([p.counts for p in parts]))
    visited, _ = _unique_rows(np.concatenate([p.visited for p in parts]))
    a = parts[0]
    return TransitionCounts(a.speed_bin_kmh, a.accel_bin_mps2, a.dt_s, pairs, counts, visited,
                            sum(p.n_drives for p in parts), sum(p.n_samples for p in parts),
                            sum(p.n_transitions for p in parts))


def count_chunk(load: Callable[[], Sequence[np.ndarray]], dt_s: float, speed_bin_kmh: float,
                accel_bin_mps2: float) -> TransitionCounts:
    """On a worker: load one chunk of drives (``load()``, e.g. a warehouse read) and count it."""
    return count_transitions(load(), dt_s=dt_s, speed_bin_kmh=speed_bin_kmh, accel_bin_mps2=accel_bin_mps2)


def count_on_dask(loads: Sequence[Callable[[], Sequence[np.ndarray]]], dask: Any, dt_s: float = 1.0,
                  speed_bin_kmh: float = 1.0, accel_bin_mps2: float = 0.2) -> TransitionCounts:
    """The summed counts of the drive chunks that ``loads`` (picklable callables, one per chunk) load,
    each loaded and counted on a worker of ``dask`` (``"local"``, an address or a client), summed in
    chunk order here (the sum does not depend on the order)."""
    from equicycle.cluster import dask_client, gather_in_order

    with dask_client(dask) as client:
        parts = list(gather_in_order(client, count_chunk, list(loads), dt_s, speed_bin_kmh, accel_bin_mps2))
    return sum_counts(parts) if parts else empty_counts(dt_s, speed_bin_kmh, accel_bin_mps2)
