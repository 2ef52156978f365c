"""Normalisation: monotonic time, 1 Hz resampling, drive splitting, quality flags."""

from __future__ import annotations

from datetime import UTC, datetime

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from tasks.ingest.normalise import monotonic, normalise, resample_1hz, split_at_gaps, split_standstills
from tasks.ingest.profile import Limits, Segmentation
from tasks.ingest.readers.base import RawTrace, ReaderError


def test_monotonic_sorts_merges_duplicate_stamps_and_drops_nan():
    t = np.array([2.0, 0.0, 1.0, 1.0, np.nan, 3.0])
    v = np.array([2.0, 0.0, 1.0, 3.0, 5.0, np.nan])
    tt, vv, ex, c = monotonic(t, v, {"grade": np.array([0.1, 0.0, np.nan, 0.3, 0.0, 0.0])})
    assert_allclose(tt, [0.0, 1.0, 2.0])
    assert_allclose(vv, [0.0, 2.0, 2.0])          # the two samples at t=1 merged into their mean
    assert_allclose(ex["grade"], [0.0, 0.3, 0.1])  # NaN ignored in the merge
    assert c == {"dropped_samples": 2, "out_of_order": 1, "duplicate_stamps": 1}


def test_1hz_source_on_whole_seconds_is_passed_through_unchanged():
    t = np.arange(10.0) + 1000.0
    v = np.linspace(0, 9, 10)
    t0, vv, _, q = resample_1hz(t, v, {}, 1.0)
    assert t0 == 1000.0 and q["resample"] == "interp" and q["filled_samples"] == 0
    assert_allclose(vv, v)


def test_10hz_source_is_averaged_over_centred_1s_bins():
    t = np.arange(0, 5.0001, 0.1)
    v = t.copy()                                   # v = t: the bin mean equals the bin centre
    t0, vv, _, q = resample_1hz(t, v, {}, 10.0)
    assert q["resample"] == "bin_mean" and t0 == 0.0
    assert_allclose(vv[1:-1], [1, 2, 3, 4], atol=1e-9)


def test_gap_inside_a_piece_is_filled_and_counted():
    t = np.r_[np.arange(0, 10.0), np.arange(20, 30.0)]
    v = np.ones_like(t) * 5.0
    tr = RawTrace(t_s=t, speed_mps=v, raw_rate_hz=1.0)
    (d,) = normalise(tr, Segmentation(gap_s=30)).drives
    assert d.n_samples == 30 and d.quality["gaps_filled"] == 1 and d.quality["filled_samples"] == 10
    assert_allclose(d.speed_mps, 5.0)


def test_gap_longer_than_gap_s_splits_into_two_drives():
    t = np.r_[np.arange(0, 10.0), np.arange(100, 110.0)]
    tr = RawTrace(t_s=t, speed_mps=np.ones_like(t), raw_rate_hz=1.0)
    res = normalise(tr, Segmentation(gap_s=30))
    assert [d.index for d in res.drives] == [0, 1]
    assert [d.t0_s for d in res.drives] == [0.0, 100.0]
    assert split_at_gaps(t, 30.0) == [slice(0, 10), slice(10, 20)]


def test_long_standstill_is_cut_out_keeping_one_zero_each_side():
    v = np.r_[np.zeros(400), np.ones(10), np.zeros(5), np.ones(3), np.zeros(400), np.ones(4), np.zeros(301)]
    parts = split_standstills(v, 300)
    assert [(s.start, s.stop) for s in parts] == [(399, 419), (817, 823)]
    for s in parts:
        assert v[s][0] == 0 and v[s][-1] == 0
    assert split_standstills(np.zeros(10), 300) == []
    assert split_standstills(np.r_[0.0, 1.0, 0.0], None) == [slice(0, 3)]


def test_snap_negative_and_implausible_acceleration_flags():
    v = np.r_[0.0, 0.005, -2.0, 10.0, 10.0, 0.0]
    tr = RawTrace(t_s=np.arange(6.0), speed_mps=v, raw_rate_hz=1.0)
    (d,) = normalise(tr, Segmentation(standstill_split_s=None), Limits(signed_speed=True)).drives
    assert_allclose(d.speed_mps, [0.0, 0.0, 2.0, 10.0, 10.0, 0.0])
    assert d.quality["negative_speed"] == 1 and d.quality["negative_samples"] == 1 and "violations" not in d.quality
    res = normalise(tr, Segmentation(standstill_split_s=None))  # unsigned by default: a violation, left out
    assert res.drives == [] and "negative speed" in res.rejected[0]["reason"]
    assert d.quality["implausible_accel"] == 2          # +8 m/s² and −10 m/s²
    assert d.quality["max_abs_accel_mps2"] == pytest.approx(10.0)


def test_epoch_traces_get_a_utc_start_time_and_relative_ones_inherit_it():
    t0 = datetime(2007, 8, 20, 11, 52, 28, tzinfo=UTC).timestamp()
    tr = RawTrace(t_s=t0 + np.arange(5.0), speed_mps=np.ones(5), epoch=True)
    (d,) = normalise(tr).drives
    assert d.start_time == datetime(2007, 8, 20, 11, 52, 28, tzinfo=UTC)
    start = datetime(2020, 1, 1, tzinfo=UTC)
    tr2 = RawTrace(t_s=10 + np.arange(5.0), speed_mps=np.ones(5), start_time=start)
    assert normalise(tr2).drives[0].start_time == datetime(2020, 1, 1, 0, 0, 10, tzinfo=UTC)


def test_min_drive_filters_and_the_rawtrace_checks_lengths():
    tr = RawTrace(t_s=np.arange(5.0), speed_mps=np.ones(5))
    res = normalise(tr, Segmentation(min_drive_s=10))
    assert res.drives == [] and res.stats["drives_too_short"] == 1
    with pytest.raises(ReaderError, match="t_s has 3 samples"):
        RawTrace(t_s=np.arange(3.0), speed_mps=np.ones(4))
    with pytest.raises(ReaderError, match="unknown extra"):
        RawTrace(t_s=np.arange(3.0), speed_mps=np.ones(3), extras={"rpm": np.ones(3)})


@settings(max_examples=60, deadline=None)
@given(rate=st.sampled_from([0.5, 1.0, 2.0, 10.0, 50.0]),
       n=st.integers(min_value=2, max_value=400),
       seed=st.integers(min_value=0, max_value=2**31 - 1))
def test_drives_are_1hz_nonnegative_and_keep_distance(rate, n, seed):
    """Property: output is 1 Hz, ≥ 0, and ∫v dt is kept to within one sample's worth per drive."""
    rng = np.random.default_rng(seed)
    t = np.sort(rng.uniform(0, n / rate, n)) if rate < 1 else np.arange(n) / rate
    v = np.abs(np.cumsum(rng.normal(0, 0.3, n))) + 0.5
    tr = RawTrace(t_s=t, speed_mps=v, raw_rate_hz=rate)
    res = normalise(tr, Segmentation(gap_s=1e9, standstill_split_s=None))
    assert len(res.drives) <= 1
    for d in res.drives:
        assert np.all(d.speed_mps >= 0) and np.all(np.isfinite(d.speed_mps))
        assert d.n_samples >= 1
        exact = np.trapezoid(v, t)
        assert abs(d.distance_m - exact) <= 2.0 * v.max() + 1e-9


def _reference_drives(tr: RawTrace, seg: Segmentation) -> list[np.ndarray]:
    """Per-piece reference built from the public helpers (what normalise() vectorises)."""
    t, v, ex, _ = monotonic(tr.t_s, tr.speed_mps, tr.extras)
    out = []
    for piece in split_at_gaps(t, seg.gap_s):
        _, vv, _, _ = resample_1hz(t[piece], v[piece], {}, tr.raw_rate_hz)
        vv = np.abs(vv)
        vv[vv < seg.standstill_mps] = 0.0
        out += [vv[s] for s in split_standstills(vv, seg.standstill_split_s)]
    return [d for d in out if d.size >= seg.min_drive_s and d.sum() >= seg.min_distance_m]


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(min_value=0, max_value=2**31 - 1), rate=st.sampled_from([1.0, 10.0]))
def test_vectorised_normalise_equals_the_per_piece_reference(seed, rate):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(50, 3000))
    steps = np.where(rng.random(n) < 0.02, rng.uniform(2, 80, n), 1.0 / rate)  # some gaps, some > gap_s
    t = np.cumsum(steps)
    v = np.where(rng.random(n) < 0.3, 0.0, np.abs(rng.normal(8, 5, n)))
    v[int(n * 0.3):int(n * 0.3) + int(rng.integers(0, 400))] = 0.0  # a standstill, sometimes long
    tr = RawTrace(t_s=t, speed_mps=v, raw_rate_hz=rate)
    seg = Segmentation(gap_s=30, standstill_split_s=120)
    got = [d.speed_mps for d in normalise(tr, seg).drives]
    ref = _reference_drives(tr, seg)
    assert len(got) == len(ref)
    for a, b in zip(got, ref):
        assert_allclose(a, b)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(min_value=0, max_value=2**31 - 1), rate=st.sampled_from([1.0, 10.0]),
       whole_seconds=st.booleans())
@example(seed=21669025, rate=10.0, whole_seconds=True)  # a 10 Hz sample exactly half-way between grid points
def test_per_drive_quality_counts_equal_a_direct_count_on_each_drive(seed, rate, whole_seconds):
    """The vectorised flags (filled samples and their runs, implausible steps, max |a|, raw samples)
    equal the same quantities counted directly on each drive's own 1 Hz grid."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(20, 2000))
    steps = np.where(rng.random(n) < 0.05, rng.uniform(1.5, 60, n), 1.0 / rate)
    if whole_seconds and rate == 1.0:
        steps = np.ceil(steps)
    t = 1.2e9 + np.cumsum(steps) + (0.0 if whole_seconds else rng.uniform(0.01, 0.99))
    v = np.where(rng.random(n) < 0.2, 0.0, np.abs(rng.normal(8, 6, n)))
    v[int(n * 0.5):int(n * 0.5) + int(rng.integers(0, 500))] = 0.0
    tr = RawTrace(t_s=t, speed_mps=v, raw_rate_hz=rate, epoch=True)
    seg = Segmentation(gap_s=30, standstill_split_s=120, implausible_accel_mps2=3.0)
    for d in normalise(tr, seg).drives:
        grid = d.t0_s + np.arange(d.n_samples)
        near = np.abs(grid[:, None] - t[None, :]).min(axis=1)
        filled = near > 0.5 + 1e-9
        q = d.quality
        assert q["filled_samples"] == int(filled.sum())
        assert q["gaps_filled"] == int(np.count_nonzero(filled & ~np.r_[False, filled[:-1]]))
        a = np.abs(np.diff(d.speed_mps))
        assert q["implausible_accel"] == int((a > 3.0).sum())
        assert q["max_abs_accel_mps2"] == (float(a.max()) if a.size else 0.0)
        assert q["raw_samples"] == int(((t >= grid[0] - 0.5) & (t <= grid[-1] + 0.5)).sum())
        assert d.start_time == datetime.fromtimestamp(d.t0_s, tz=UTC)


@given(seed=st.integers(min_value=0, max_value=2**31 - 1), rate=st.sampled_from([0.5, 1.0, 2.0, 10.0, 50.0]),
       base=st.sampled_from([0.0, 0.25, 1.2e9]), halves=st.booleans())
@settings(max_examples=60, deadline=None)
@example(seed=0, rate=2.0, base=1.2e9, halves=True)  # stamps on the half second: ties count for both
def test_the_filled_grid_points_are_the_same_found_per_raw_sample_or_per_grid_point(seed, rate, base, halves):
    """normalise finds the filled grid points per raw sample near 1 Hz and per grid point above it (cheaper
    there); both ways give the same points, gaps, half-second ties and epoch times included."""
    from tasks.ingest.normalise import _filled, _resample_pieces

    rng = np.random.default_rng(seed)
    n = int(rng.integers(5, 600))
    t = base + np.sort(np.arange(n) / rate + rng.normal(0, 0.3 / rate, n) * rng.integers(0, 2))
    for _ in range(int(rng.integers(0, 3))):
        t[int(rng.integers(1, n)):] += float(rng.choice([0.5, 1.5, 3.0, 40.0]))
    if halves:
        t = np.round(t * 2) / 2
    t = np.unique(t)
    pieces = split_at_gaps(t, float(rng.choice([0.6, 2.0, 30.0])))
    _, grid, _, _, off, lengths = _resample_pieces(t, np.ones(t.size), {}, pieces, rate)
    a = _filled(t, grid, pieces, off, lengths, per_grid=False)
    b = _filled(t, grid, pieces, off, lengths, per_grid=True)
    assert np.array_equal(a, b)
    # and by definition: no raw sample of the grid point's own piece within 0.5 s (+ 1e-9)
    gp = np.repeat(np.arange(len(pieces)), lengths)
    want = np.array([not np.any(np.abs(t[pieces[p]] - g) <= 0.5 + 1e-9) for g, p in zip(grid, gp)])
    assert np.array_equal(a, want)
