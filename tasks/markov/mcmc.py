"""The Metropolis–Hastings chains of the conditioned sampler, where exact rejection is too rare.

Part of :mod:`tasks.markov.conditioned` (its docstring has the argument). A chain on x = (E_1, E_2, …)
starts from the run's closest rejection trial; a move picks i ~ U{1 … m(x)} and proposes E' uniformly
from the run's own excursions, accepted with probability 1_W(x') · 1[no repeat] · min(1, m(x)/m(x') ·
w(E')/w(E_i)) — detailed balance for the run's target. Outside the window a chain descends (a move is
taken when it does not raise the score); inside it calibrates its acceptance over
:data:`CALIBRATION_PROPOSALS` proposals, then runs a burn-in fixed in advance (:data:`BURN_SWEEPS`
expected accepted moves per excursion, the acceptance floored at :data:`ACC_FLOOR`), and its state at
that proposal count is the candidate. The chains of a batch's runs are stepped together
(:class:`_Chains`, vectorised), each with its own streams and excursions.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from enum import IntEnum
from typing import Any

import numpy as np

from tasks.markov.exact_rejection import REJECTION_TRIALS, RejectionSampler, Sample, Window, _cut
from tasks.markov.excursion_walk import ExcursionPool, FloatArray, IntArray

#: tail excursions drawn per call for one MCMC chain (part of the reproducibility contract)
TAIL_BLOCK = 64
#: MCMC proposals evaluated per round against the current state: at most, and at least (a chain's own
#: acceptance so far picks a power of two between, ≈ 4 / acceptance)
PROPOSALS_PER_ROUND = 128
PROPOSALS_MIN = 16
#: MCMC proposals per candidate before it gives up
MCMC_MAX_PROPOSALS = 1 << 20
#: proposals inside the window that measure a chain's acceptance before its burn-in is fixed
CALIBRATION_PROPOSALS = 2048
#: floor of the calibrated acceptance (a chain stuck while calibrating would otherwise get a burn-in of
#: ~10⁵ proposals, and once unstuck spend as many rounds moving: one such chain was 90 % of a request)
ACC_FLOOR = 1.0 / 32
#: rounds without an accepted move after which a chain still outside the window gives up
STALL_ROUNDS = 200
#: burn-in inside the window: proposals for this many expected accepted moves per excursion of the trace
BURN_SWEEPS = 10


class Phase(IntEnum):
    """Where one MCMC chain of :meth:`ConditionedSampler.mcmc` is."""

    DESCEND = 0      # outside the window, moving towards it
    CALIBRATE = 1    # inside, measuring its acceptance
    BURN_IN = 2      # inside, running its fixed number of proposals
    DONE = 3         # its state is the candidate
    GAVE_UP = 4      # no candidate (stalled outside, or out of proposals)


# the phases as plain ints in the vectorised loop
_DESCEND, _CALIBRATE, _BURN_IN, _DONE, _GAVE_UP = (int(x) for x in Phase)


class ConditionedSampler(RejectionSampler):
    """Candidates of one request: rejection at the excursion level, MCMC where that is too rare."""

    def __init__(self, chain: Any, pool: ExcursionPool, window: Window, n_min: int, seed: int,
                 rejection_trials: int = REJECTION_TRIALS, max_proposals: int = MCMC_MAX_PROPOSALS,
                 burn_sweeps: int = BURN_SWEEPS) -> None:
        super().__init__(chain, pool, window, n_min, seed, rejection_trials)
        self.max_proposals = int(max_proposals)
        self.burn_sweeps = int(burn_sweeps)

    def mcmc(self, starts: list[Sample], accept: Callable[[Sample], bool] | None = None,
             deadline: float | None = None, pools: list[ExcursionPool] | None = None) -> list[Sample]:
        """Run one MH chain per start (vectorised across chains) from the start's excursions E_1 … E_j.

        Chain c's excursions beyond its start come from its tail stream in blocks of
        :data:`TAIL_BLOCK` (one draw call each), so the value at every position is the same
        whatever the other chains of the batch need: candidate k never depends on its neighbours.
        """
        if not starts:
            return []
        return _Chains(self, starts, pools).run(accept, deadline)


@dataclass
class _Round:
    """One round's proposals of the active chains ``act`` (rows of every array), evaluated."""

    act: IntArray
    i: IntArray           # the replaced position of each proposal
    e: IntArray           # the proposed excursion
    xi: IntArray          # the excursion it replaces
    delta: IntArray       # its change of length
    jn: IntArray          # the new stop
    pp: IntArray          # the new local stop position
    nn: IntArray          # the new trace length
    totn: IntArray        # the new integer sums
    scn: FloatArray       # the new score
    reln: FloatArray      # the new relative deviations
    ok: Any               # accepted (bool, per proposal)
    limit: IntArray       # proposals the round may use per chain


class _Chains:
    """The MH chains of one batch (one per start), stepped together: :meth:`ConditionedSampler.mcmc`'s state.

    Phases (:class:`Phase`): descend, calibrate, burn in, done, gave up. Inside the window the state is
    taken at a fixed proposal count (a horizon fixed when the phase starts), never "after so many
    accepted moves": that would sample the jump chain, which under-weights states where most
    proposals are refused (the window's edges).
    """

    def __init__(self, smp: ConditionedSampler, starts: list[Sample], pools: list[ExcursionPool] | None) -> None:
        self.smp, self.starts, self.pools = smp, starts, pools
        self.pool, self.win, self.n_min = smp.pool, smp.window, smp.n_min
        C = self.C = len(starts)
        self.g_move = [smp._rng(s.k, 1) for s in starts]
        self.g_tail = [smp._rng(s.k, 2) for s in starts]
        self.tails: list[IntArray] = [np.empty(0, dtype=np.int64) for _ in starts]
        own = pools if pools else [self.pool] * C
        self.n_mem = np.array([p.n_members for p in own], dtype=np.int64)
        self.mem = np.zeros((C, int(self.n_mem.max())), dtype=np.int64)
        for c, p in enumerate(own):
            self.mem[c, :self.n_mem[c]] = p.members if p.members is not None else np.arange(p.size)
        self.W = max(int(max(s.excursions.size for s in starts)), smp.width)
        self.X = np.zeros((C, self.W), dtype=np.int64)
        for c, s in enumerate(starts):
            self.X[c, :s.excursions.size] = s.excursions
            self.X[c, s.excursions.size:] = self.tail(c, self.W - s.excursions.size)
        self.CL = np.zeros((C, self.W), dtype=np.int64)
        self.CS = np.zeros((C, self.W, 5), dtype=np.int64)
        self.rebuild(np.arange(C))
        self.ensure_tail()
        self.j, self.p, self.n, self.tot = self.state_of(np.arange(C))
        self.sc, self.rel = self.win.score(self.n, self.tot)
        self.phase = np.zeros(C, dtype=np.int64)
        self.horizon = np.zeros(C, dtype=np.int64)
        self.props = np.zeros(C, dtype=np.int64)
        self.moves = np.zeros(C, dtype=np.int64)          # accepted moves inside the window
        self.all_moves = np.zeros(C, dtype=np.int64)      # accepted moves, descent included (sizes the rounds)
        self.cal_moves = np.zeros(C, dtype=np.int64)
        self.idle_rounds = np.zeros(C, dtype=np.int64)
        self.out: list[Sample | None] = [None] * C
        self.enter(np.flatnonzero(self.sc <= 1.0))

    def tail(self, c: int, count: int) -> IntArray:
        """The first ``count`` tail excursions of chain c."""
        while self.tails[c].size < count:
            pool = self.pools[c] if self.pools else self.pool
            self.tails[c] = np.concatenate([self.tails[c], pool.draw(self.g_tail[c], TAIL_BLOCK)])
        return self.tails[c][:count]

    def rebuild(self, rows: IntArray) -> None:
        self.CL[rows] = np.cumsum(self.pool.length[self.X[rows]], axis=1)
        self.CS[rows] = np.cumsum(self.pool.sums[self.X[rows]], axis=1)

    def state_of(self, rows: IntArray) -> tuple[IntArray, IntArray, IntArray, FloatArray]:
        n_min, CL, CS = self.n_min, self.CL, self.CS
        j = np.argmax(CL[rows] >= n_min - 1, axis=1)
        c_prev = np.where(j > 0, CL[rows, np.maximum(j - 1, 0)], 0)
        before = np.where((j > 0)[:, None], CS[rows, np.maximum(j - 1, 0)], 0)
        p, n, part = _cut(self.pool, self.X[rows, j], c_prev, n_min)
        return j, p, n, before + part

    def ensure_tail(self) -> None:
        """Keep at least N − 1 samples of excursions beyond every chain's stop (a move can then
        never need a column that is not there); grows every row, each from its own tail."""
        C, n_min, starts = self.C, self.n_min, self.starts
        all_rows = np.arange(C)
        while True:
            j = np.argmax(self.CL >= n_min - 1, axis=1)
            if np.all(self.CL[all_rows, -1] - self.CL[all_rows, j] >= n_min - 1):
                return
            W, W2 = self.W, 2 * self.W
            more = np.stack([self.tail(c, W2 - starts[c].excursions.size)[W - starts[c].excursions.size:]
                             for c in range(C)])
            self.X = np.concatenate([self.X, more], axis=1)
            self.W = W2
            self.CL = np.zeros((C, W2), dtype=np.int64)
            self.CS = np.zeros((C, W2, 5), dtype=np.int64)
            self.rebuild(all_rows)

    def enter(self, rows: IntArray) -> None:
        """Chains ``rows`` are inside the window: they calibrate their acceptance first."""
        self.phase[rows] = _CALIBRATE
        self.horizon[rows] = self.props[rows] + CALIBRATION_PROPOSALS
        self.cal_moves[rows] = self.moves[rows]

    def run(self, accept: Callable[[Sample], bool] | None, deadline: float | None) -> list[Sample]:
        while True:
            act = np.flatnonzero(self.phase <= _BURN_IN)
            if act.size == 0:
                break
            if deadline is not None and time.monotonic() > deadline:
                break
            self.take(self.propose(act))
            self.advance(accept)
        # what a chain that found nothing came closest to (for the error message)
        for c in range(self.C):
            if self.out[c] is None and self.sc[c] < self.starts[c].score:
                self.starts[c].score, self.starts[c].rel = float(self.sc[c]), self.rel[c].copy()
            self.starts[c].proposals = int(self.props[c])
        return self.out  # type: ignore[return-value]

    def _uniforms(self, act: IntArray) -> tuple[IntArray, Any]:
        """Proposals per round, per chain from its own history (≈ 4 / its acceptance, 16 … P: a round ends at its
        first accepted proposal, so the rest are evaluated in vain), and their uniforms from each chain's stream."""
        ratio = (self.props[act] + 2) / (self.all_moves[act] + 1)
        Pc = np.clip(2 ** np.ceil(np.log2(4 * ratio)), PROPOSALS_MIN, PROPOSALS_PER_ROUND).astype(np.int64)
        u = np.zeros((act.size, int(Pc.max()), 3))
        for a, (c, pc) in enumerate(zip(act.tolist(), Pc.tolist())):
            u[a, :pc] = self.g_move[c].random((pc, 3))
        return Pc, u

    def propose(self, act: IntArray) -> _Round:
        """One round of proposals for the active chains, each evaluated against its chain's state."""
        X, CL, CS, W, n_min, pool = self.X, self.CL, self.CS, self.W, self.n_min, self.pool
        Lp, Sp, wp = pool.length, pool.sums, pool.w
        A = act.size
        Pc, u = self._uniforms(act)
        ja = self.j[act]
        i = np.minimum((u[:, :, 0] * (ja[:, None] + 1)).astype(np.int64), ja[:, None])   # 0 … j
        nma = self.n_mem[act][:, None]
        e = self.mem[act[:, None], np.minimum((u[:, :, 1] * nma).astype(np.int64), nma - 1)]   # as pool.uniform
        ra = act[:, None]
        xi = X[ra, i]
        delta = Lp[e] - Lp[xi]
        # new stop j' = first column ≥ i with CL ≥ N − 1 − Δ (columns before i are unchanged and < N − 1)
        big = int(CL[act, -1].max()) + 2 * (self.win.cap + 2) + 4
        shift = np.arange(A)[:, None]
        flat = (CL[act] + shift * big).ravel()
        jn = np.searchsorted(flat, (n_min - 1 - delta) + shift * big, side="left") - shift * W
        jn = np.maximum(jn, i)
        moved_before = i < jn
        jm1 = np.maximum(jn - 1, 0)
        c_prev = np.where(jn > 0, CL[ra, jm1] + np.where(moved_before, delta, 0), 0)
        before = np.where((jn > 0)[..., None], CS[ra, jm1], 0)
        before -= np.where(moved_before[..., None], Sp[xi] - Sp[e], 0)
        e_stop = np.where(jn == i, e, X[ra, jn])
        pp, nn, part = _cut(pool, e_stop, c_prev, n_min)
        totn = before + part
        scn, reln = self.win.score(nn, totn)
        inside_now = self.phase[act] >= _CALIBRATE
        top = int(jn.max()) + 1
        cols = np.arange(top)[None, None, :]
        dup = ((X[act][:, None, :top] == e[:, :, None]) & (cols <= jn[:, :, None])
               & (cols != i[:, :, None])).any(axis=2)
        ok_in = (scn <= 1.0) & (u[:, :, 2] * (jn + 1) * wp[xi] < (ja[:, None] + 1) * wp[e]) & ~dup
        ok_out = (scn <= self.sc[act][:, None]) & np.isfinite(scn)
        ok = np.where(inside_now[:, None], ok_in, ok_out)
        # inside, a round never runs past the chain's horizon
        limit = np.where(inside_now, np.minimum(Pc, self.horizon[act] - self.props[act]), Pc)
        ok &= np.arange(u.shape[1])[None, :] < limit[:, None]
        return _Round(act, i, e, xi, delta, jn, pp, nn, totn, scn, reln, ok, limit)

    def take(self, r: _Round) -> None:
        """Each chain takes its round's first accepted proposal (or counts the round as idle)."""
        act = r.act
        any_ok = r.ok.any(axis=1)
        first = np.argmax(r.ok, axis=1)
        self.props[act] += np.where(any_ok, first + 1, r.limit)
        self.idle_rounds[act] = np.where(any_ok, 0, self.idle_rounds[act] + 1)
        hit = np.flatnonzero(any_ok)
        if not hit.size:
            return
        rows, fh = act[hit], first[hit]
        at = r.i[hit, fh]
        self.X[rows, at] = r.e[hit, fh]
        # prefix sums from the replaced column on change by the move's difference (exact integers)
        later = np.arange(self.W)[None, :] >= at[:, None]
        self.CL[rows] += later * r.delta[hit, fh][:, None]
        Sp = self.pool.sums
        self.CS[rows] += later[:, :, None] * (Sp[r.e[hit, fh]] - Sp[r.xi[hit, fh]])[:, None, :]
        # the accepted proposal's stop, sums and score are the new state's (as state_of would give)
        self.j[rows], self.p[rows], self.n[rows] = r.jn[hit, fh], r.pp[hit, fh], r.nn[hit, fh]
        self.tot[rows] = r.totn[hit, fh]
        if np.any(self.CL[rows, -1] - self.CL[rows, self.j[rows]] < self.n_min - 1):
            self.ensure_tail()
        s2 = r.scn[hit, fh]
        self.sc[rows], self.rel[rows] = s2, r.reln[hit, fh]
        self.all_moves[rows] += 1
        self.moves[rows[self.phase[rows] >= _CALIBRATE]] += 1
        self.enter(rows[(self.phase[rows] == _DESCEND) & (s2 <= 1.0)])

    def _sample(self, c: int, complete: bool = True) -> Sample:
        s0 = self.starts[c]
        return Sample(s0.k, self.X[c, :self.j[c] + 1].copy(), int(self.p[c]), int(self.n[c]), float(self.sc[c]),
                      self.rel[c].copy(), "mcmc", trials=s0.trials, proposals=int(self.props[c]),
                      moves=int(self.moves[c]), burn_in_complete=complete)

    def advance(self, accept: Callable[[Sample], bool] | None) -> None:
        """Calibration over: the burn-in horizon from the acceptance seen inside the window; burn-in over: the
        state is the candidate (unless the trace check refuses it: a later state); out of proposals: give up."""
        phase, props, horizon = self.phase, self.props, self.horizon
        for c in np.flatnonzero((phase == _CALIBRATE) & (props >= horizon)).tolist():
            acc = max(int(self.moves[c] - self.cal_moves[c]) / CALIBRATION_PROPOSALS, ACC_FLOOR)
            phase[c] = _BURN_IN
            horizon[c] = props[c] + int(math.ceil(self.smp.burn_sweeps * (self.j[c] + 1) / acc))
        for c in np.flatnonzero((phase == _BURN_IN) & (props >= horizon)).tolist():
            s = self._sample(c)
            if accept is None or accept(s):
                self.out[c] = s
                phase[c] = _DONE
            else:
                horizon[c] = props[c] + CALIBRATION_PROPOSALS      # refused by the trace check: a later state
        gave_up = (((phase <= _BURN_IN) & (props >= self.smp.max_proposals))
                   | ((phase == _DESCEND) & (self.idle_rounds >= STALL_ROUNDS)))
        for c in np.flatnonzero(gave_up).tolist():
            if phase[c] >= _CALIBRATE:
                s = self._sample(c, complete=False)
                if accept is None or accept(s):
                    self.out[c] = s
            phase[c] = _GAVE_UP


__all__ = ["ACC_FLOOR", "BURN_SWEEPS", "CALIBRATION_PROPOSALS", "MCMC_MAX_PROPOSALS", "PROPOSALS_MIN",
           "PROPOSALS_PER_ROUND", "STALL_ROUNDS", "TAIL_BLOCK", "ConditionedSampler", "Phase"]
