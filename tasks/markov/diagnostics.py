"""Diagnostics of the conditioned sampler: how much candidates share, and one-line summaries.

Part of :mod:`tasks.markov.conditioned`. Candidates of one request share no excursion by construction,
so identical long moving runs appear only as often as the chain's law makes them:
:func:`identical_run_share` reports the share of candidates with a ≥ :data:`LONG_RUN_S` s moving run
identical to another's (``identical_run_share`` in ``--json``), and ``max_share`` < 1 bounds it per
candidate (:class:`_ShareIndex`). :func:`summary_for_json` and :func:`title_for` are what the CLI shows.
"""

from __future__ import annotations

import hashlib
from typing import Any

import numpy as np

from tasks.markov.excursion_walk import FloatArray


def share(a: dict[int, int], b: dict[int, int], len_a: int, len_b: int) -> float:
    """Samples two traces take from the same pool excursions, over the shorter trace's samples."""
    common = sum(min(n, b[e]) for e, n in a.items() if e in b)
    return common / max(1, min(len_a, len_b))


#: moving runs at least this long [s] count for the identical-run statistic
LONG_RUN_S = 60.0


def long_runs(v: FloatArray, dt: float, min_s: float = LONG_RUN_S) -> dict[bytes, int]:
    """Digest → samples of every moving run (maximal v > 0 stretch) of at least ``min_s`` seconds."""
    moving = np.r_[False, np.asarray(v) > 0, False]
    d = np.diff(moving.astype(np.int8))
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    out: dict[bytes, int] = {}
    for a, b in zip(starts.tolist(), ends.tolist()):
        if (b - a) * dt >= min_s:
            out[hashlib.blake2b(np.ascontiguousarray(v[a:b]).tobytes(), digest_size=16).digest()] = b - a
    return out


def identical_run_share(traces: list[FloatArray], dt: float, min_s: float = LONG_RUN_S) -> float:
    """Share of traces with a ≥ ``min_s`` moving run identical to one of another trace."""
    runs = [long_runs(v, dt, min_s) for v in traces]
    owner: dict[bytes, set[int]] = {}
    for t, r in enumerate(runs):
        for h in r:
            owner.setdefault(h, set()).add(t)
    hit = {t for s in owner.values() if len(s) > 1 for t in s}
    return len(hit) / len(traces) if traces else 0.0


class _ShareIndex:
    """Selected candidates' long runs, for the optional ``max_share`` bound."""

    def __init__(self, dt: float) -> None:
        self.dt = dt
        self.by_run: dict[bytes, list[int]] = {}
        self.lengths: list[int] = []
        self.max_share = 0.0

    def largest(self, runs: dict[bytes, int], length: int) -> float:
        common: dict[int, int] = {}
        for h, m in runs.items():
            for c in self.by_run.get(h, ()):
                common[c] = common.get(c, 0) + m
        return max((s / max(1, min(length, self.lengths[c])) for c, s in common.items()), default=0.0)

    def add(self, runs: dict[bytes, int], length: int, largest: float) -> None:
        c = len(self.lengths)
        self.lengths.append(int(length))
        for h in runs:
            self.by_run.setdefault(h, []).append(c)
        self.max_share = max(self.max_share, largest)


def summary_for_json(st: dict[str, Any]) -> dict[str, Any]:
    """The sampler's statistics for ``--json``: the path taken, the probe, runs, work done, shares, seconds."""
    return {k: v for k, v in st.items() if k not in ("pool",)}


def title_for(st: dict[str, Any], accepted: int, seconds: float) -> str:
    """One line for the CLI's table title: which path the request took and what it cost."""
    probe = st.get("probe") or {}
    head = (f"probe {probe.get('accepted', 0)} of {probe.get('chains', 0)} plain chains inside" if probe else "")
    if st.get("path") == "rejection":
        return f"{accepted} candidates by plain rejection ({head}: rejection is faster) in {seconds:.2f} s"
    return (f"{accepted} candidates (conditioned: {head}; {st['by_rejection']} by excursion-level rejection, "
            f"{st['by_mcmc']} by MCMC, of {st['runs']} runs, each on its own fresh excursions) in {seconds:.2f} s; "
            f"{100 * st.get('identical_run_share', 0.0):.1f} % share a ≥ {LONG_RUN_S:g} s moving run")


__all__ = ["LONG_RUN_S", "identical_run_share", "long_runs", "share", "summary_for_json", "title_for"]
