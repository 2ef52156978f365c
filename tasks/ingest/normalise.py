"""Normalisation: from a raw decoded trace to clean 1 Hz drives.

Steps (all in SI units), applied to a :class:`~tasks.ingest.readers.base.RawTrace`:

1. **Valid samples.** Samples with a non-finite time or speed are dropped (``dropped_samples``).
2. **Monotonic time.** Samples are sorted by time (stable; ``out_of_order`` counts the backward
   steps); samples sharing one time stamp are merged into their mean (``duplicate_stamps``
   counts the merged extras; e.g. the Techstream export stamps ~15 Hz at 0.1 s resolution).
3. **Pieces.** The trace is cut wherever no sample arrives for more than ``gap_s`` (default 30 s).
4. **1 Hz resampling**, on a grid of whole seconds (whole epoch seconds for wall-clock sources):

   * sources at ≤ 1.5 Hz (median step ≥ 2/3 s): *linear interpolation* of speed at each grid
     time ``ceil(t_first) … floor(t_last)``; for 1 Hz sources on whole seconds this is the identity.
   * faster sources: *mean over 1-s bins* ``[k − 0.5, k + 0.5)`` around each grid time
     ``round(t_first) … round(t_last)``; each bin mean is placed at the mean time of its samples
     (so a half-open bin does not shift the trace by half a sample) and the grid values are
     linearly interpolated between them, which also fills empty bins.

   Grid points with no raw sample within 0.5 s are *filled* (``filled_samples``; ``gaps_filled``
   counts the runs). Extras are resampled the same way, ignoring their NaNs.
5. **Standstill.** ``|v| < standstill_mps`` (default 0.01 m/s) is snapped to 0; negative speeds
   are taken as their magnitude and counted per drive (``negative_samples``): a violation unless
   the profile says the signal is a signed reversing speed (``limits.signed_speed``).
6. **Drives.** A piece is split where the vehicle stands still for longer than
   ``standstill_split_s`` (default 300 s): the standstill is cut out, and each side keeps one
   zero sample at the cut. Pieces that never move are dropped, and so are drives shorter than
   ``min_drive_s`` or ``min_distance_m``.
7. **Quality flags** per drive: ``implausible_accel`` (count of 1-s steps with
   ``|Δv/Δt| > implausible_accel_mps2``, default 6 m/s²; flagged, not altered),
   ``max_abs_accel_mps2``, and the counts above.
8. **Grade** per drive (:mod:`tasks.ingest.grade`): ``grade_frac`` from a measured ``grade``
   extra, else from ``elevation_m`` along the travelled distance, else none (``grade_frac`` is
   None: the drive is flat); ``quality["grade"]`` says which and how.

Before all this, the profile's plausibility limits (:class:`~tasks.ingest.profile.Limits`): time
stamps beyond ``max_abs_time_s`` are dropped, a median sample period outside ``sample_period_s``
(a wrong time unit) raises :class:`~equicycle.errors.IngestError`, and time going back by more than
``max_time_back_s`` is a clock reset that cuts the trace (instead of sorting two runs into one).
After it, drives faster than ``max_speed_mps`` or with unexplained negative speeds are left out
(``rejected``) or flagged (``violations``), as ``on_violation`` says.

Duration is n · 1 s and distance Σ v · 1 s over the n samples (the convention of
:mod:`tasks.measures`: every sample stands for one interval).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from datetime import UTC, datetime, timedelta
from typing import Any

import numpy as np
import numpy.typing as npt

from equicycle.errors import IngestError
from equicycle.units import KMH_PER_MPS
from tasks.ingest.grade import drive_grade, raw_present
from tasks.ingest.profile import Limits, Segmentation
from tasks.ingest.readers.base import RawTrace, median_rate_hz

FloatArray = npt.NDArray[np.float64]

#: sources slower than this are interpolated, faster ones are bin-averaged [Hz]
INTERP_MAX_RATE_HZ = 1.5


@dataclass
class Drive:
    """One 1 Hz drive cut from a trace.

    Parameters
    ----------
    index : segment index within the source file (0, 1, ...); part of the drive_id.
    t0_s : time of the first sample on the source's clock (epoch or relative). [s]
    speed_mps : speed at t0_s + k·1 s. [m/s]
    extras : extra channels on the same grid (NaN where unknown).
    start_time : wall-clock time of the first sample (UTC), if known.
    quality : flags and counts (JSON-able).
    grade_frac : road grade p = tan θ under every sample (:mod:`tasks.ingest.grade`), or None:
        no grade known, the drive is flat (``quality["grade"]`` says why). [-]
    """

    index: int
    t0_s: float
    speed_mps: FloatArray
    extras: dict[str, FloatArray] = field(default_factory=dict)
    start_time: datetime | None = None
    quality: dict[str, Any] = field(default_factory=dict)
    grade_frac: FloatArray | None = None

    @property
    def n_samples(self) -> int:
        return int(self.speed_mps.size)

    @property
    def duration_s(self) -> float:
        """n · 1 s: every sample stands for one interval (the convention of tasks.measures). [s]"""
        return float(self.n_samples)

    @property
    def distance_m(self) -> float:
        return float(self.speed_mps.sum())

    @property
    def max_speed_mps(self) -> float:
        return float(self.speed_mps.max()) if self.n_samples else 0.0

    @property
    def mean_pos_speed_mps(self) -> float:
        pos = self.speed_mps[self.speed_mps > 0]
        return float(pos.mean()) if pos.size else 0.0


@dataclass
class Normalised:
    """The drives of one trace, the file-level counts, and the drives left out as implausible
    (``index``, ``t0_s``, ``n_samples``, ``reason``)."""

    drives: list[Drive]
    stats: dict[str, Any]
    notes: list[str]
    rejected: list[dict[str, Any]] = field(default_factory=list)


def monotonic(t: FloatArray, v: FloatArray, extras: dict[str, FloatArray]
              ) -> tuple[FloatArray, FloatArray, dict[str, FloatArray], dict[str, int]]:
    """Drop non-finite samples, sort by time, merge equal stamps into their mean."""
    return _monotonic(t, v, extras)[:4]


def _monotonic(t: FloatArray, v: FloatArray, extras: dict[str, FloatArray]
               ) -> tuple[FloatArray, FloatArray, dict[str, FloatArray], dict[str, int], FloatArray | None]:
    """:func:`monotonic`, also returning the time steps of the result when it computed them anyway."""
    t = np.asarray(t, dtype=float)
    v = np.asarray(v, dtype=float)
    ok = np.isfinite(t) & np.isfinite(v)
    dropped = int(ok.size - np.count_nonzero(ok))
    if dropped:
        t, v = t[ok], v[ok]
        extras = {k: x[ok] for k, x in extras.items()}
    d = (t[1:] - t[:-1])
    if d.size == 0 or d.min() > 0:  # the usual case: strictly increasing already
        return t, v, extras, {"dropped_samples": dropped, "out_of_order": 0, "duplicate_stamps": 0}, d
    out_of_order = int(np.count_nonzero(d < 0))
    if out_of_order:
        order = np.argsort(t, kind="stable")
        t, v = t[order], v[order]
        extras = {k: x[order] for k, x in extras.items()}
        d = (t[1:] - t[:-1])
    dup = 0
    if t.size > 1:
        step = d > 0
        dup = int(step.size - np.count_nonzero(step))
        if dup:
            new = np.concatenate(([True], step))
            starts = _nz(new)
            counts = np.diff(np.r_[starts, t.size])
            v = np.add.reduceat(v, starts) / counts
            merged = {}
            for k, x in extras.items():
                fin = np.isfinite(x)
                s = np.add.reduceat(np.where(fin, x, 0.0), starts)
                c = np.add.reduceat(fin.astype(float), starts)
                with np.errstate(invalid="ignore", divide="ignore"):
                    merged[k] = np.where(c > 0, s / np.maximum(c, 1), np.nan)
            extras = merged
            t = t[starts]
            d = None
    return t, v, extras, {"dropped_samples": dropped, "out_of_order": out_of_order, "duplicate_stamps": dup}, d


def _nz(mask: npt.NDArray[np.bool_]) -> npt.NDArray[np.int64]:
    """Indices of the True entries of a 1-D mask (np.flatnonzero without its wrapper overhead)."""
    return mask.nonzero()[0]


def split_at_gaps(t: FloatArray, gap_s: float, d: FloatArray | None = None) -> list[slice]:
    """Slices of ``t`` (sorted) between steps longer than ``gap_s`` (``d``: the steps, if known)."""
    if t.size == 0:
        return []
    cuts = _nz((t[1:] - t[:-1] if d is None else d) > gap_s) + 1
    bounds = np.concatenate(([0], cuts, [t.size]))
    return [slice(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:])]


def _interp_finite(grid: FloatArray, t: FloatArray, x: FloatArray) -> FloatArray:
    fin = np.isfinite(x)
    if not fin.any():
        return np.full(grid.size, np.nan)
    return np.interp(grid, t[fin], x[fin])


def _bin_index(t: FloatArray, g0: float, n: int) -> npt.NDArray[np.int64]:
    """The 1-Hz bin of every sample: the grid point within half a second, clipped to 0 … n − 1."""
    idx = np.floor(t - g0 + 0.5).astype(np.int64)
    np.clip(idx, 0, n - 1, out=idx)
    return idx


def _binned(grid: FloatArray, t: FloatArray, x: FloatArray, g0: float, n: int,
            idx: npt.NDArray[np.int64] | None = None) -> FloatArray:
    """Bin means of x, placed at the mean time of their samples, interpolated onto the grid (``idx``:
    the samples' bins, :func:`_bin_index`, shared by the channels of one time base)."""
    fin = np.isfinite(x)
    if not fin.any():
        return np.full(n, np.nan)
    if idx is None:
        idx = _bin_index(t, g0, n)
    if not fin.all():
        idx, t, x = idx[fin], t[fin], x[fin]
    c = np.bincount(idx, minlength=n)
    st = np.bincount(idx, weights=t, minlength=n)
    sx = np.bincount(idx, weights=x, minlength=n)
    have = c > 0
    cc = c[have]
    return np.interp(grid, st[have] / cc, sx[have] / cc)


def resample_1hz(t: FloatArray, v: FloatArray, extras: dict[str, FloatArray], rate_hz: float | None
                 ) -> tuple[float, FloatArray, dict[str, FloatArray], dict[str, Any]]:
    """Resample one gap-free piece to 1 Hz (see the module docstring). Returns t0, v, extras, flags."""
    if rate_hz is None or rate_hz <= INTERP_MAX_RATE_HZ:
        method = "interp"
        g0, g1 = np.ceil(t[0] - 1e-9), np.floor(t[-1] + 1e-9)
        if g1 < g0:  # a piece shorter than one whole second
            g0 = g1 = np.round(t[0])
        grid = np.arange(g0, g1 + 0.5, 1.0)
        vv = np.interp(grid, t, v)
        ex = {k: _interp_finite(grid, t, x) for k, x in extras.items()}
    else:
        method = "bin_mean"
        g0, g1 = np.round(t[0]), np.round(t[-1])
        n = int(g1 - g0) + 1
        grid = g0 + np.arange(n, dtype=float)
        idx = _bin_index(t, g0, n)
        vv = _binned(grid, t, v, g0, n, idx)
        ex = {k: _binned(grid, t, x, g0, n, idx) for k, x in extras.items()}
    # grid points with no raw sample within 0.5 s were filled
    d = np.diff(t)
    if method == "interp" and np.array_equal(t, np.floor(t)):
        big = d[d > 1.0]  # whole-second stamps: a step of k s leaves k - 1 grid points to fill
        n_filled, runs = int((big - 1.0).sum()), int(big.size)
    else:
        j = np.searchsorted(t, grid)
        last = t.size - 1
        left = np.abs(grid - t[np.maximum(j - 1, 0)])
        right = np.abs(t[np.minimum(j, last)] - grid)
        filled = np.minimum(left, right) > 0.5 + 1e-9
        n_filled = int(filled.sum())
        runs = int(np.count_nonzero(filled[1:] & ~filled[:-1]) + (1 if filled.size and filled[0] else 0))
    return float(g0), vv, ex, {"resample": method, "filled_samples": n_filled, "gaps_filled": runs}


def split_standstills(v: FloatArray, max_standstill_s: float | None) -> list[slice]:
    """Slices of a 1 Hz trace between standstills (v == 0) longer than ``max_standstill_s``.

    Each side keeps one zero sample at the cut; leading/trailing long standstills are trimmed
    to one zero sample. Slices without any motion are not returned.
    """
    n = v.size
    if n == 0:
        return []
    moving = v > 0
    if not moving.any():
        return []
    if max_standstill_s is None:
        return [slice(0, n)]
    # runs of standstill [zs, ze)
    d = np.diff(np.concatenate(([0], (~moving).astype(np.int8), [0])))
    zs, ze = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    out: list[slice] = []
    start, end = 0, n
    for a, b in zip(zs, ze):
        if b - a <= max_standstill_s:
            continue
        if a == 0:            # leading long standstill: keep its last zero
            start = b - 1
        elif b == n:          # trailing: keep its first zero
            end = a + 1
        else:                 # inside: cut it out, one zero on each side
            out.append(slice(start, a + 1))
            start = b - 1
    out.append(slice(start, end))
    return [s for s in out if moving[s].any()]


def _resample_pieces(t: FloatArray, v: FloatArray, extras: dict[str, FloatArray], pieces: list[slice],
                     rate: float | None) -> tuple[str, FloatArray, FloatArray, dict[str, FloatArray], npt.NDArray[np.int64],
                                                  npt.NDArray[np.int64]]:
    """Resample all pieces at once: method, grid times, speed, extras, grid offset and length per piece."""
    method = "interp" if rate is None or rate <= INTERP_MAX_RATE_HZ else "bin_mean"
    first = np.array([p.start for p in pieces])
    last = np.array([p.stop - 1 for p in pieces])
    if method == "interp":
        g0, g1 = np.ceil(t[first] - 1e-9), np.floor(t[last] + 1e-9)
        short = g1 < g0  # pieces shorter than one whole second: one sample at the nearest second
        g0[short] = g1[short] = np.round(t[first][short])
        lengths = (g1 - g0).astype(np.int64) + 1
        off = np.concatenate(([0], np.cumsum(lengths)[:-1]))
        grid = np.repeat(g0 - off, lengths) + np.arange(lengths.sum(), dtype=float)
        vv = np.interp(grid, t, v)  # every grid point lies inside its own piece's time span
        if short.any():
            for i in _nz(short):
                vv[off[i]] = v[pieces[i]].mean()
        ex = {}
        for k, x in extras.items():  # per piece, so NaN stretches are never bridged across a gap
            ex[k] = np.concatenate([_interp_finite(grid[o:o + n], t[p], x[p]) for p, o, n in zip(pieces, off, lengths)])
        return method, grid, vv, ex, off, lengths
    parts = [resample_1hz(t[p], v[p], {k: x[p] for k, x in extras.items()}, rate) for p in pieces]
    lengths = np.array([r[1].size for r in parts], dtype=np.int64)
    off = np.concatenate(([0], np.cumsum(lengths)[:-1]))
    grid = np.concatenate([r[0] + np.arange(r[1].size, dtype=float) for r in parts])
    vv = np.concatenate([r[1] for r in parts])
    ex = {k: np.concatenate([r[2][k] for r in parts]) for k in extras}
    return method, grid, vv, ex, off, lengths


def _segments(vv: FloatArray, off: npt.NDArray[np.int64], lengths: npt.NDArray[np.int64],
              max_standstill_s: float | None) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64], int]:
    """Drive [start, stop) indices on the concatenated grid: pieces cut at long standstills (as
    :func:`split_standstills`, vectorised over pieces); segments without motion are dropped."""
    total = vv.size
    mov = vv.nonzero()[0]  # moving samples (vv >= 0 here)
    starts = off.copy()
    ends = off + lengths
    cuts: dict[int, list[tuple[int, int]]] = {}
    if max_standstill_s is not None and _has_long_standstill(mov, total, max_standstill_s):
        # standstill runs [rs, re) within pieces (a run that spans a piece boundary is two runs)
        z = vv == 0
        pstart = np.zeros(total, bool)
        pstart[off] = True
        pend = np.zeros(total, bool)
        pend[off + lengths - 1] = True
        prev_z = np.concatenate(([False], z[:-1]))
        next_z = np.concatenate((z[1:], [False]))
        rs = _nz(z & (pstart | ~prev_z))
        re = _nz(z & (pend | ~next_z)) + 1
        long = (re - rs) > max_standstill_s
        pid_of = off.searchsorted(rs[long], side="right") - 1
        for p, a, b in zip(pid_of.tolist(), rs[long].tolist(), re[long].tolist()):
            if a == off[p]:
                starts[p] = b - 1
            elif b == off[p] + lengths[p]:
                ends[p] = a + 1
            else:
                cuts.setdefault(p, []).append((a, b))
    if cuts:
        S, E = [], []
        for p in range(len(off)):
            cur = int(starts[p])
            for a, b in cuts.get(p, ()):
                S.append(cur)
                E.append(a + 1)
                cur = b - 1
            S.append(cur)
            E.append(int(ends[p]))
        S_arr, E_arr = np.array(S, dtype=np.int64), np.array(E, dtype=np.int64)
    else:
        S_arr, E_arr = starts.astype(np.int64, copy=False), ends.astype(np.int64, copy=False)
    moving = _count_in(mov, S_arr, E_arr) > 0
    pid = off.searchsorted(S_arr[moving], side="right")  # sorted: S_arr is increasing
    pieces_with_motion = int(np.count_nonzero(pid[1:] - pid[:-1])) + 1 if pid.size else 0
    pieces_still = int(len(off) - pieces_with_motion)
    return S_arr[moving], E_arr[moving], pieces_still


def _has_long_standstill(mov: npt.NDArray[np.int64], n: int, max_len: float) -> bool:
    """Whether a trace of ``n`` samples, moving at the indices ``mov``, stands still for more than
    ``max_len`` samples in a row (ignoring piece boundaries, which only cut runs shorter: without
    such a run no piece has a long standstill)."""
    if mov.size == 0:
        return n > max_len
    if mov[0] > max_len or n - 1 - mov[-1] > max_len:
        return True
    return mov.size > 1 and int((mov[1:] - mov[:-1]).max()) - 1 > max_len


def _count_in(idx: npt.NDArray[np.int64], S: npt.NDArray[np.int64], E: npt.NDArray[np.int64]
              ) -> npt.NDArray[np.int64]:
    """How many of the sorted indices ``idx`` fall in each [S, E) (cheaper than a cumsum of a mask)."""
    return idx.searchsorted(E) - idx.searchsorted(S)


def _filled(t: FloatArray, grid: FloatArray, pieces: list[slice], off: npt.NDArray[np.int64],
            lengths: npt.NDArray[np.int64], per_grid: bool | None = None) -> npt.NDArray[np.bool_]:
    """The grid points with no raw sample of their own piece within 0.5 s (a sample half-way between two
    grid points, to 1e-9 s, counts for both): the resampling filled them. Two ways to the same answer, the
    cheaper one for the data: per raw sample (its nearest grid point) when the raw rate is near 1 Hz, per
    grid point (a search of the raw times) when there are many more raw samples than grid points
    (``per_grid`` forces one: the tests check that both agree)."""
    if per_grid if per_grid is not None else t.size > 2 * grid.size:
        lo = t.searchsorted(grid - (0.5 + 1e-9))
        hi = t.searchsorted(grid + (0.5 + 1e-9), side="right")
        if len(pieces) > 1:
            gp = np.repeat(np.arange(len(pieces)), lengths)
            np.maximum(lo, np.fromiter((p.start for p in pieces), np.int64, len(pieces))[gp], out=lo)
            np.minimum(hi, np.fromiter((p.stop for p in pieces), np.int64, len(pieces))[gp], out=hi)
        return hi <= lo
    pid = np.repeat(np.arange(len(pieces)), [p.stop - p.start for p in pieces])
    g0 = grid[off]
    x = t - g0[pid]
    k = np.rint(x).astype(np.int64)
    ok = (k >= 0) & (k < lengths[pid])
    present = np.zeros(grid.size, bool)
    if ok.all():
        present[off[pid] + k] = True
    else:
        present[off[pid[ok]] + k[ok]] = True
    # a sample exactly half-way between two grid points is within 0.5 s of both (rint keeps one)
    tie = np.flatnonzero(np.abs(np.abs(x - k) - 0.5) <= 1e-9)
    if tie.size:
        k2 = 2 * np.floor(x[tie]).astype(np.int64) + 1 - k[tie]  # the other neighbour
        ok2 = (k2 >= 0) & (k2 < lengths[pid[tie]])
        present[off[pid[tie][ok2]] + k2[ok2]] = True
    return ~present


def _drive_counts(vv: FloatArray, S: np.ndarray, E: np.ndarray, neg_idx: np.ndarray, filled: Any, t: FloatArray,
                  grid: FloatArray, implausible_accel_mps2: float) -> tuple[Any, list[int], Any, Any, Any, Any, Any]:
    """Per drive [S, E) of the concatenated 1-Hz grid ``vv``: implausible accelerations, negative samples (a list),
    the largest |Δv|, filled samples, filled runs, and the first and past-the-last raw sample of ``t`` it covers."""
    nd = max(vv.size - 1, 0)
    a_pad = np.zeros(nd + 2)  # |Δv| per step, padded with two zeros for reduceat
    a_abs = a_pad[:nd]
    np.subtract(vv[1:], vv[:-1], out=a_abs)
    np.abs(a_abs, out=a_abs)
    n_bad = _count_in(_nz(a_abs > implausible_accel_mps2), S, np.maximum(E - 1, S))
    n_neg_l = _count_in(neg_idx, S, E).tolist()
    inter_a = np.empty(2 * S.size, dtype=np.int64)
    inter_a[0::2], inter_a[1::2] = S, np.maximum(E - 1, S + 1)
    amax = np.where(E - S >= 2, np.maximum.reduceat(a_pad, inter_a)[0::2], 0.0)
    f_idx = _nz(filled)  # filled grid points are few: count them by index
    fs_idx = f_idx[np.concatenate(([True], (f_idx[1:] - f_idx[:-1]) > 1))] if f_idx.size else f_idx  # run starts
    n_filled = _count_in(f_idx, S, E)
    n_runs = _count_in(fs_idx, np.minimum(S + 1, E), E) + filled[S]
    raw_lo = t.searchsorted(grid[S] - 0.5)
    raw_hi = t.searchsorted(grid[E - 1] + 0.5, side="right")
    return n_bad, n_neg_l, amax, n_filled, n_runs, raw_lo, raw_hi


def _normalise_one(trace: RawTrace, seg: Segmentation, lim: Limits) -> Normalised:
    """:func:`normalise` of a trace without clock resets.

    Vectorised over the pieces of the trace (a day of GPS data has dozens); the per-drive work
    is only building the :class:`Drive` objects.
    """
    n_raw = len(trace)
    t, v, extras, counts, d = _monotonic(trace.t_s, trace.speed_mps, trace.extras)
    rate = trace.raw_rate_hz or median_rate_hz(t)
    neg = int(np.count_nonzero(v < 0)) if v.size and v.min() < 0 else 0
    notes = list(trace.notes)
    if counts["duplicate_stamps"]:
        notes.append(f"merged {counts['duplicate_stamps']} samples with repeated time stamps (mean)")
    if counts["out_of_order"]:
        notes.append(f"sorted {counts['out_of_order']} out-of-order time stamps")
    if neg and lim.signed_speed:
        notes.append(f"took |v| of {neg} negative speed samples (reversing; limits.signed_speed)")
    drive_notes = list(notes)
    pieces = split_at_gaps(t, seg.gap_s, d)
    drives: list[Drive] = []
    dropped_short = dropped_still = 0
    if pieces:
        method, grid, vv, ex, off, lengths = _resample_pieces(t, v, extras, pieces, rate)
        neg_idx = _nz(vv < -lim.negative_tolerance_mps) if neg else np.zeros(0, np.int64)
        np.abs(vv, out=vv)  # vv is a fresh array
        vv[vv < seg.standstill_mps] = 0.0
        filled = _filled(t, grid, pieces, off, lengths)
        S, E, dropped_still = _segments(vv, off, lengths, seg.standstill_split_s)
        # per-drive statistics by cumulative sums over the concatenated grid
        c_v = np.cumsum(vv)  # Σ vv[:j] is c_v[j - 1] (0 for j = 0)
        dist = c_v[E - 1] - np.where(S > 0, c_v[np.maximum(S - 1, 0)], 0.0)
        keep = ((E - S) >= seg.min_drive_s) & (dist >= seg.min_distance_m)
        dropped_short = int((~keep).sum())
        S, E, dist = S[keep], E[keep], dist[keep]
        if S.size:
            n_bad, n_neg_l, amax, n_filled, n_runs, raw_lo, raw_hi = _drive_counts(vv, S, E, neg_idx, filled, t, grid,
                                                                                  seg.implausible_accel_mps2)
            rate_q = None if rate is None else round(float(rate), 4)
            n_raw_l = (raw_hi - raw_lo).tolist()
            n_runs_l, n_filled_l, n_bad_l, amax_l = n_runs.tolist(), n_filled.tolist(), n_bad.tolist(), amax.tolist()
            t0_l = grid[S].tolist()
            utc = UTC
            for i, (s0, e0) in enumerate(zip(S.tolist(), E.tolist())):
                t0 = t0_l[i]
                if trace.epoch:
                    start = datetime.fromtimestamp(t0, tz=utc)
                elif trace.start_time is not None:
                    start = trace.start_time + timedelta(seconds=t0)
                else:
                    start = None
                q: dict[str, Any] = {
                    "resample": method, "raw_rate_hz": rate_q, "raw_samples": n_raw_l[i],
                    "gaps_filled": n_runs_l[i], "filled_samples": n_filled_l[i],
                    "implausible_accel": n_bad_l[i], "max_abs_accel_mps2": amax_l[i],
                    "dropped_samples": counts["dropped_samples"], "duplicate_stamps": counts["duplicate_stamps"],
                    "out_of_order": counts["out_of_order"], "negative_speed": neg,
                    "negative_samples": n_neg_l[i],
                }
                if drive_notes:
                    q["notes"] = drive_notes
                drives.append(Drive(index=i, t0_s=t0, speed_mps=vv[s0:e0].copy(),
                                    extras={kk: x[s0:e0].copy() for kk, x in ex.items()} if ex else {},
                                    start_time=start,
                                    quality=q))
    for d in drives:  # after the 1 Hz resampling: the drive's grade and its provenance
        _add_grade(d, t, extras)
    if dropped_still:
        notes.append(f"dropped {dropped_still} pieces without motion")
    if dropped_short:
        notes.append(f"dropped {dropped_short} drives shorter than min_drive_s/min_distance_m")
    stats = {"raw_samples": n_raw, "raw_rate_hz": rate, **counts, "negative_speed": neg,
             "pieces_without_motion": dropped_still, "drives_too_short": dropped_short}
    return Normalised(drives=drives, stats=stats, notes=notes)


#: the extras a drive's grade comes from (tasks.ingest.grade)
GRADE_EXTRAS = ("grade", "elevation_m")


def _add_grade(d: Drive, t: FloatArray, extras: dict[str, FloatArray]) -> None:
    """Set ``d.grade_frac`` and ``d.quality["grade"]``: from its grade extras, NaN on the grid points the
    resampling filled without a raw value within 0.5 s (``t``, ``extras``: the sorted raw trace)."""
    src = {}
    for k in GRADE_EXTRAS:
        x = d.extras.get(k)
        if x is not None and k in extras:
            grid = d.t0_s + np.arange(d.n_samples, dtype=float)
            src[k] = np.where(raw_present(grid, t, extras[k]), x, np.nan)
    dg = drive_grade(d.speed_mps, src)
    d.grade_frac = dg.grade_frac
    d.quality["grade"] = dg.quality


def _fmt_s(x: float) -> str:
    return f"{x:.6g}"


def _check_times(trace: RawTrace, lim: Limits) -> tuple[RawTrace, list[str]]:
    """Refuse a clock in the wrong unit, drop a few absurd time stamps.

    A median sample period (of the positive steps, in file order) outside ``sample_period_s``, or
    more than a few stamps beyond ``max_abs_time_s`` (epoch ms read as s), raises
    :class:`IngestError` with the likely unit; a few such stamps (≤ 10, or ≤ 1 %) are dropped
    with a note.
    """
    t = trace.t_s
    fin = np.isfinite(t)
    far = fin & (np.abs(t) > lim.max_abs_time_s)
    n_far, n_fin = int(far.sum()), int(fin.sum())
    if n_far > max(10, 0.01 * n_fin):
        raise IngestError(f"{n_far} of {n_fin} time stamps are beyond ±{lim.max_abs_time_s:g} s (first "
                          f"{_fmt_s(float(t[far][0]))}; limits.max_abs_time_s): is the time in ms, us or ns since "
                          f"the epoch? (CSV: speed.time_unit)", n_far=n_far)
    notes: list[str] = []
    if n_far:
        notes.append(f"dropped {n_far} samples with implausible time stamps (|t| > {lim.max_abs_time_s:g} s, first "
                     f"{_fmt_s(float(t[far][0]))} s; limits.max_abs_time_s)")
        keep = ~far
        trace = replace(trace, t_s=t[keep], speed_mps=trace.speed_mps[keep],
                        extras={k: x[keep] for k, x in trace.extras.items()})
    if trace.raw_rate_hz:
        period = 1.0 / trace.raw_rate_hz
    else:
        tt = trace.t_s[np.isfinite(trace.t_s)]
        steps = np.abs(np.diff(tt))
        steps = steps[steps > 0]
        period = float(np.median(steps)) if steps.size else None
    if period:
        lo, hi = lim.sample_period_s
        if not lo <= period <= hi:
            hint = ""
            cands = (("ms", 1e-3), ("us", 1e-6), ("ns", 1e-9)) if period > hi else (("min", 60.0), ("h", 3600.0))
            for unit, f in cands:
                if lo <= period * f <= hi:
                    hint = f"; is the time in {unit}? (CSV: speed.time_unit: {unit})"
                    break
            raise IngestError(f"median sample period {_fmt_s(period)} s is outside the plausible "
                              f"[{lo:g}, {hi:g}] s (limits.sample_period_s){hint}", period_s=period)
    return trace, notes


def _clock_resets(t: FloatArray, lim: Limits) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """Clock resets: indices i where time goes back by more than ``max_time_back_s`` and stays back
    (the next stamp is also before the one before the step; a single late sample is not a reset).
    Returns (i, index of the last finite stamp before i); NaN stamps are skipped."""
    fin = _nz(np.isfinite(t))
    if fin.size < 3:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    tf = t[fin]
    back = _nz((tf[1:] - tf[:-1]) < -lim.max_time_back_s) + 1
    if not back.size:
        return back, back
    nxt = np.where(back + 1 < tf.size, tf[np.minimum(back + 1, tf.size - 1)], np.inf)
    back = back[nxt < tf[back - 1]]
    return fin[back], fin[back - 1]


def _newest_first(t: FloatArray) -> bool:
    """Time stamps that mostly decrease: an export written newest first."""
    tf = t[np.isfinite(t)]
    d = tf[1:] - tf[:-1]
    return bool(d.size) and int(np.count_nonzero(d < 0)) > int(np.count_nonzero(d > 0))


def _violations(d: Drive, lim: Limits) -> list[str]:
    """Why a drive breaks the profile's drive-level limits (empty: it does not)."""
    out = []
    if d.max_speed_mps > lim.max_speed_mps:
        n = int(np.count_nonzero(d.speed_mps > lim.max_speed_mps))
        out.append(f"speed up to {d.max_speed_mps * KMH_PER_MPS:.1f} km/h in {n} samples, above the limit "
                   f"{lim.max_speed_mps * KMH_PER_MPS:.1f} km/h (limits.max_speed_mps {lim.max_speed_mps:g} m/s)")
    neg = int(d.quality.get("negative_samples") or 0)
    if neg and not lim.signed_speed:
        out.append(f"{neg} samples of negative speed (a wrong sign or offset?); set limits.signed_speed: true if "
                   "the signal is a signed reversing speed")
    return out


def _nonfinite_speed_note(v: np.ndarray) -> str | None:
    """A note on speed samples that are NaN or ±inf (they are dropped); IngestError when no sample is finite."""
    v = np.asarray(v, dtype=float)
    n_nan, n_inf = int(np.isnan(v).sum()), int(np.isinf(v).sum())
    if not n_nan and not n_inf:
        return None
    if n_nan + n_inf == v.size:
        raise IngestError(f"none of the {v.size} speed samples is a finite number ({n_nan} NaN, {n_inf} ±inf): "
                          f"the channel holds no speed (a sensor fault, or the wrong channel)")
    return (f"dropped {n_nan + n_inf} of {v.size} speed samples that are not finite numbers ({n_nan} NaN, "
            f"{n_inf} ±inf: a sensor fault or a logger's overflow)")


def normalise(trace: RawTrace, seg: Segmentation | None = None, limits: Limits | None = None) -> Normalised:
    """Cut a raw trace into clean 1 Hz drives with quality flags (see the module docstring).

    First the profile's :class:`~tasks.ingest.profile.Limits`: implausible time stamps are dropped,
    an implausible sample period raises :class:`IngestError` (the file is quarantined), and the
    trace is split at clock resets (each part becomes its own drives). Drives that break a
    drive-level limit are returned in ``rejected`` (``on_violation: quarantine``) or kept with
    ``violations`` in their quality record (``flag``).
    """
    seg = seg or Segmentation()
    lim = limits or Limits()
    bad_speed = _nonfinite_speed_note(trace.speed_mps)
    trace, notes = _check_times(trace, lim)
    notes = ([bad_speed] if bad_speed else []) + notes
    if _newest_first(trace.t_s):
        trace = replace(trace, t_s=trace.t_s[::-1].copy(), speed_mps=trace.speed_mps[::-1].copy(),
                        extras={k: x[::-1].copy() for k, x in trace.extras.items()})
        notes.append("the time stamps run backwards (an export written newest first): reversed them")
    resets, before = _clock_resets(trace.t_s, lim)
    if not resets.size:
        parts = [replace(trace, notes=list(trace.notes) + notes)]
    else:
        t = trace.t_s
        shown = ", ".join(f"{_fmt_s(float(t[j]))} → {_fmt_s(float(t[i]))} s"
                          for i, j in zip(resets[:3].tolist(), before[:3].tolist()))
        notes = notes + [f"time went back {resets.size} times (clock reset: {shown}"
                         f"{', …' if resets.size > 3 else ''}); split the trace there (limits.max_time_back_s)"]
        bounds = [0, *resets.tolist(), t.size]
        parts = [replace(trace, t_s=t[a:b], speed_mps=trace.speed_mps[a:b],
                         extras={k: x[a:b] for k, x in trace.extras.items()}, notes=list(trace.notes) + notes)
                 for a, b in zip(bounds[:-1], bounds[1:])]
    results = [_normalise_one(p, seg, lim) for p in parts]
    res = results[0] if len(results) == 1 else _merge(results)
    kept: list[Drive] = []
    for d in res.drives:
        why = _violations(d, lim)
        if not why:
            kept.append(d)
        elif lim.on_violation == "flag":
            d.quality["violations"] = why
            kept.append(d)
        else:
            res.rejected.append({"index": d.index, "t0_s": d.t0_s, "n_samples": d.n_samples,
                                 "reason": "; ".join(why)})
    if res.rejected:
        res.notes.append(f"left out {len(res.rejected)} implausible drives (quarantined; first: "
                         f"{res.rejected[0]['reason']})")
    flagged = sum(1 for d in kept if d.quality.get("violations"))
    if flagged:
        res.notes.append(f"kept {flagged} implausible drives with quality flags (limits.on_violation: flag)")
    res.drives = kept
    return res


def _merge(results: list[Normalised]) -> Normalised:
    """The parts of a trace cut at clock resets as one result: drives renumbered, counts summed."""
    drives = [replace(d, index=i) for i, d in enumerate(d for r in results for d in r.drives)]
    stats: dict[str, Any] = dict(results[0].stats)
    for r in results[1:]:
        for k, x in r.stats.items():
            if isinstance(x, (int, np.integer)) and not isinstance(x, bool) and k != "raw_rate_hz":
                stats[k] = stats.get(k, 0) + x
    notes = list(dict.fromkeys(n for r in results for n in r.notes))
    return Normalised(drives=drives, stats=stats, notes=notes)
