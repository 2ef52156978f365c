"""TPM construction (tasks.markov.tpm): hand-worked counts, drive boundaries, binning, playback, I/O, errors."""

from __future__ import annotations

import pickle

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose, assert_array_equal

from equicycle.errors import CycleError, InputError
from tasks.markov.tpm import DEAD_END_POLICY, TransitionMatrix, build_tpm, drive_states, forward_accel

KMH = 1 / 3.6


def _rows_sum_to_one(tpm: TransitionMatrix) -> None:
    p = tpm.probs()
    live = np.diff(tpm.indptr) > 0
    sums = np.add.reduceat(p, tpm.indptr[:-1][live])
    assert_allclose(sums, 1.0, rtol=0, atol=1e-12)


def test_hand_worked_counts_with_1_mps_and_1_mps2_bins():
    # speeds 0,1,2,2,0 m/s → forward accels 1,1,0,-2,0 → states (0,1) (1,1) (2,0) (2,-2) (0,0)
    tpm = build_tpm([np.array([0.0, 1.0, 2.0, 2.0, 0.0])], speed_bin_kmh=3.6, accel_bin_mps2=1.0)
    assert (tpm.n_speed, tpm.n_accel) == (3, 4)  # speed bins 0..2, accel -2..1
    assert tpm.accel_min_mps2 == -2.5
    s = lambda v, a: int(tpm.state_of(v, a))  # noqa: E731
    expected = {(s(0, 1), s(1, 1)): 1, (s(1, 1), s(2, 0)): 1, (s(2, 0), s(2, -2)): 1, (s(2, -2), s(0, 0)): 1}
    coo = tpm.to_scipy().tocoo()
    assert dict(zip(zip(coo.row.tolist(), coo.col.tolist()), coo.data.tolist())) == expected
    assert tpm.meta["n_transitions"] == 4 and tpm.meta["n_drives"] == 1 and tpm.meta["n_samples"] == 5
    assert tpm.dead_ends().tolist() == [s(0, 0)]  # the last sample has no successor
    assert tpm.meta["n_states"] == 5


def test_transitions_never_cross_drive_boundaries():
    # drive A ends at 9 m/s, drive B starts at 0: a crossing would be (9,0) → (0,·)
    a = np.array([7.0, 8.0, 9.0])
    b = np.array([0.0, 0.0, 1.0])
    tpm = build_tpm([a, b], speed_bin_kmh=3.6, accel_bin_mps2=1.0)
    assert tpm.meta["n_transitions"] == (3 - 1) + (3 - 1)
    last_a = int(tpm.state_of(9.0, 0.0))
    assert tpm.indptr[last_a + 1] == tpm.indptr[last_a]  # no row out of drive A's last state
    both = build_tpm([np.concatenate([a, b])], speed_bin_kmh=3.6, accel_bin_mps2=1.0)
    assert both.meta["n_transitions"] == 5

    def speed_jumps(t):
        coo = t.to_scipy().tocoo()
        return set(zip(t.speed_bin_of(coo.row).tolist(), t.speed_bin_of(coo.col).tolist()))

    assert (9, 0) in speed_jumps(both) and (9, 0) not in speed_jumps(tpm)


def test_binning_rounds_to_bin_centres_and_bin_zero_is_standstill():
    tpm = build_tpm([np.array([0.0, 0.1, 0.2, 5.0, 5.0, 0.0])])
    assert tpm.speed_of(tpm.state_of(0.1, 0.0)) == 0.0  # 0.36 km/h rounds to standstill
    assert_allclose(tpm.speed_of(tpm.state_of(5.0, 0.0)), 18 * KMH)  # 18 km/h bin centre
    assert tpm.speed_of(tpm.idle_state) == 0.0 and tpm.accel_of(tpm.idle_state) == 0.0
    assert_allclose(tpm.accel_of(tpm.state_of(0.0, 0.29)), 0.2)
    assert_allclose(tpm.accel_of(tpm.state_of(0.0, 0.31)), 0.4)
    assert_allclose(tpm.accel_of(tpm.state_of(0.0, -5.0)), -5.0)
    assert_allclose(tpm.accel_min_mps2, -5.1)


def test_state_of_outside_the_grid_raises_unless_clipped():
    tpm = build_tpm([np.array([0.0, 1.0, 2.0, 1.0, 0.0])])
    with pytest.raises(InputError, match="outside the TPM grid"):
        tpm.state_of(50.0, 0.0)
    s = tpm.state_of(50.0, 9.0, clip=True)
    assert tpm.speed_bin_of(s) == tpm.n_speed - 1 and tpm.accel_bin_of(s) == tpm.n_accel - 1


drive_lists = st.lists(
    st.lists(st.floats(0.0, 40.0, allow_nan=False), min_size=1, max_size=60).map(np.array), min_size=1, max_size=8)


@settings(max_examples=60, deadline=None)
@given(drive_lists, st.sampled_from([0.5, 1.0, 2.0]), st.sampled_from([0.1, 0.2, 0.5]))
def test_properties_counts_rows_and_transitions(drives, wk, b):
    tpm = build_tpm(drives, speed_bin_kmh=wk, accel_bin_mps2=b)
    n = sum(len(d) for d in drives)
    assert tpm.meta["n_transitions"] == n - len(drives) == int(tpm.counts.sum())
    if tpm.counts.size:
        _rows_sum_to_one(tpm)
    src = np.repeat(np.arange(tpm.n_states), np.diff(tpm.indptr))
    assert np.all(np.diff(src * tpm.n_states + tpm.indices) > 0)  # rows sorted, next states unique
    # a drive's own states reproduce it to within half a speed bin, and the next speed follows v + a·Δt
    for d in drives:
        s = drive_states(tpm, d)
        assert np.max(np.abs(tpm.trace(s) - d)) <= tpm.speed_bin_mps / 2 + 1e-9
        if d.size > 1:
            step = tpm.speed_of(s[1:]) - tpm.speed_of(s[:-1]) - tpm.accel_of(s[:-1]) * 1.0
            assert np.max(np.abs(step)) <= tpm.speed_bin_mps + tpm.accel_bin_mps2 / 2 + 1e-9


@settings(max_examples=30, deadline=None)
@given(drive_lists)
def test_dense_and_sort_counting_paths_agree(drives):
    import tasks.markov.tpm as mod

    dense = build_tpm(drives)
    old = mod._DENSE_MAX
    mod._DENSE_MAX = 0
    try:
        sort = build_tpm(drives)
    finally:
        mod._DENSE_MAX = old
    assert dense.equals(sort, meta=True)


def test_forward_acceleration_is_the_step_about_to_be_applied():
    assert_array_equal(forward_accel([0.0, 2.0, 3.0], dt_s=0.5), [4.0, 2.0, 0.0])


def test_reroute_keeps_the_speed_bin_and_picks_the_nearest_live_acceleration():
    # drive 1 ends at 10 m/s: (10, a_last=0) is a dead end; the same speed bin is live with
    # a = 0.4 (drive 2: 10 → 10.4 → 10.8) and a = 2 m/s² (drive 3)
    d1 = np.array([8.0, 10.0])
    d2 = np.array([10.0, 10.4, 10.8])
    d3 = np.array([10.0, 12.0, 12.0])
    tpm = build_tpm([d1, d2, d3], speed_bin_kmh=3.6, accel_bin_mps2=0.2)
    dead = int(tpm.state_of(10.0, 0.0))
    assert dead in tpm.dead_ends().tolist()
    to = int(tpm.reroute(dead))
    assert tpm.speed_bin_of(to) == tpm.speed_bin_of(dead)
    assert_allclose(tpm.accel_of(to), 0.4)
    live = tpm.live_states()
    assert_array_equal(tpm.reroute(live), live)
    assert tpm.meta["dead_end_policy"] == DEAD_END_POLICY


def test_reroute_falls_back_to_the_nearest_live_speed_bin():
    tpm = build_tpm([np.array([0.0, 1.0, 2.0, 3.0])], speed_bin_kmh=3.6, accel_bin_mps2=1.0)
    dead = int(tpm.state_of(3.0, 0.0))  # speed bin 3 has no live state at all
    to = int(tpm.reroute(dead))
    assert tpm.speed_bin_of(to) == 2 and tpm.accel_of(to) == 1.0


def test_save_load_roundtrip_is_exact(tmp_path):
    rng = np.random.default_rng(1)
    drives = [np.clip(np.cumsum(rng.normal(0, 0.6, 300)) + 8, 0, None) for _ in range(5)]
    tpm = build_tpm(drives, category="synthetic", dataset_version=3)
    back = TransitionMatrix.load(tpm.save(tmp_path / "t.parquet"))
    assert back.equals(tpm, meta=True)
    assert back.meta["category"] == "synthetic" and back.meta["dataset_version"] == 3


def test_probs_match_a_pandas_groupby_on_real_cmap_drives(shared_data):
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from categorise_fleet import cmap_day_files, split_day

    drives = [d for f in cmap_day_files()[:6] for d in split_day(f)]
    tpm = build_tpm(drives)
    rows = []
    for d in drives:
        s = drive_states(tpm, d)
        rows.append(pd.DataFrame({"src": s[:-1], "dst": s[1:]}))
    df = pd.concat(rows)
    counts = df.groupby(["src", "dst"]).size()
    p = counts / counts.groupby(level=0).transform("sum")
    coo = tpm.to_scipy().tocoo()
    ours = pd.Series(tpm.probs(), index=pd.MultiIndex.from_arrays(
        [np.repeat(np.arange(tpm.n_states), np.diff(tpm.indptr)), tpm.indices], names=["src", "dst"]))
    assert len(coo.data) == len(counts)
    assert_allclose(ours.sort_index().to_numpy(), p.sort_index().to_numpy(), rtol=1e-12)
    assert tpm.meta["n_transitions"] == sum(len(d) for d in drives) - len(drives)


@pytest.mark.parametrize("drives, kw, match", [
    ([], {}, "no drives"),
    ([np.array([])], {}, "no drives"),
    ([np.array([1.0, np.nan])], {}, "NaN"),
    ([np.array([1.0, -0.5])], {}, "negative"),
    ([np.array([1.0, 2.0])], {"speed_bin_kmh": 0.0}, "bin widths must be positive"),
    ([np.array([1.0, 2.0])], {"dt_s": -1.0}, "sample time"),
])
def test_bad_input_raises_a_clear_picklable_error(drives, kw, match):
    with pytest.raises((InputError, CycleError), match=match) as ei:
        build_tpm(drives, **kw)
    again = pickle.loads(pickle.dumps(ei.value))
    assert type(again) is type(ei.value) and str(again) == str(ei.value)


def test_load_of_a_non_tpm_file_raises(tmp_path):
    import pyarrow as pa
    import pyarrow.parquet as pq

    pq.write_table(pa.table({"x": [1]}), tmp_path / "x.parquet")
    with pytest.raises(InputError, match="not an equicycle TPM"):
        TransitionMatrix.load(tmp_path / "x.parquet")
    with pytest.raises(InputError, match="does not exist"):
        TransitionMatrix.load(tmp_path / "missing.parquet")


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), chunk=st.integers(1, 7))
def test_a_tpm_counted_chunk_by_chunk_equals_the_one_shot_build(seed, chunk, tmp_path_factory):
    """Chunks of drives on their own grids, moved onto the common grid and added: the same counts,
    grid, metadata and file bytes as build_tpm of all drives (one-sample drives included)."""
    from tasks.markov.tpm import build_tpm_chunked

    rng = np.random.default_rng(seed)
    drives = []
    for _ in range(int(rng.integers(1, 12))):
        n = int(rng.choice([1, 2, int(rng.integers(3, 200))]))
        drives.append(np.abs(np.cumsum(rng.normal(0, 1.5, n))) * rng.uniform(0.2, 3.0))
    whole = build_tpm(drives, tpm_id="x", category="c")
    parts = build_tpm_chunked((drives[k:k + chunk] for k in range(0, len(drives), chunk)), tpm_id="x", category="c")
    assert (parts.n_speed, parts.n_accel, parts.accel_min_mps2) == (whole.n_speed, whole.n_accel, whole.accel_min_mps2)
    assert_array_equal(parts.indptr, whole.indptr)
    assert_array_equal(parts.indices, whole.indices)
    assert_array_equal(parts.counts, whole.counts)
    assert parts.meta == whole.meta
    d = tmp_path_factory.mktemp("tpm")
    assert open(parts.save(d / "a.parquet"), "rb").read() == open(whole.save(d / "b.parquet"), "rb").read()
