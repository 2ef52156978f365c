"""A category's chain as the fleet reference of the cycle-quality figures (:mod:`tasks.quality`).

The chain's counts are what the fleet did: a state is *visited* when some transition leaves or
enters it, a transition is *seen* when its count is > 0, the SAFD is the occupancy of the states
(samples with a successor) summed onto the coarse SAFD bins at the states' centres, and the 99th
percentile speed is read off the same occupancy (weighted by samples, speed-bin centres).
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from tasks.markov.tpm import TransitionMatrix
from tasks.quality import FleetReference, drivability, safd


def weighted_percentile(x: np.ndarray, w: np.ndarray, q: float) -> float:
    """The smallest x whose cumulative weight reaches q (0 < q < 1) of the total."""
    order = np.argsort(x, kind="stable")
    c = np.cumsum(w[order])
    k = int(np.searchsorted(c, q * c[-1], side="left"))
    return float(x[order][min(k, x.size - 1)])


def fleet_reference(tpm: TransitionMatrix, name: str | None = None,
                    drives: Iterable[np.ndarray] | None = None, dt_s: float = 1.0) -> FleetReference:
    """The :class:`~tasks.quality.FleetReference` of a chain; with ``drives`` (speed traces [m/s]) also
    the median of their drivability figures."""
    rows = np.repeat(np.arange(tpm.n_states, dtype=np.int64), np.diff(tpm.indptr))
    visited = np.union1d(np.unique(rows), np.unique(tpm.indices)).astype(np.int64)
    transitions = np.unique(rows * tpm.n_states + tpm.indices.astype(np.int64))
    occ = tpm.occupancy().astype(float)
    live = np.flatnonzero(occ > 0)
    v, a, w = tpm.speed_of(live), tpm.accel_of(live), occ[live]
    med = None
    if drives is not None:
        figs = [drivability(d, dt_s) for d in drives if np.asarray(d).size > 2 and np.asarray(d).sum() > 0]
        if figs:
            med = {k: float(np.median([f[k] for f in figs])) for k in figs[0]}
            med["drives"] = float(len(figs))
    return FleetReference(name=name or str(tpm.meta.get("category", "fleet")), speed_bin_mps=tpm.speed_bin_mps,
                          accel_bin_mps2=tpm.accel_bin_mps2, accel_offset=tpm.accel_offset, n_speed=tpm.n_speed,
                          n_accel=tpm.n_accel, visited=visited, transitions=transitions, safd=safd(v, a, w),
                          p99_speed_mps=weighted_percentile(v, w, 0.99), drivability=med)
