"""A category's TPM updated from its stored transition counts equals the one rebuilt from every sample."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_array_equal

from equicycle.paths import SAMPLE_DIR
from tasks.categorise import categorise, get_or_build_tpm
from tasks.categorise.tpm_counts import counts_path, load_counts, save_counts
from tasks.categorise.tpm_store import tpm_path
from tasks.ingest.step import ingest
from tasks.ingest.warehouse import Warehouse
from tasks.markov.tpm import build_tpm
from tasks.markov.tpm_counts import count_transitions

PROFILE = SAMPLE_DIR / "profiles" / "cmap.yaml"
COUNT_META = ("n_drives", "n_samples", "n_transitions", "n_states", "n_states_visited", "n_states_live")


def _same(a, b) -> None:
    """Exactly the same TPM: grid, counts, probabilities and the counted sizes."""
    assert (a.n_speed, a.n_accel, a.accel_min_mps2, a.speed_bin_mps) == (b.n_speed, b.n_accel, b.accel_min_mps2,
                                                                         b.speed_bin_mps)
    assert_array_equal(a.indptr, b.indptr)
    assert_array_equal(a.indices, b.indices)
    assert_array_equal(a.counts, b.counts)
    assert_array_equal(a.probs(), b.probs())
    assert {k: a.meta[k] for k in COUNT_META} == {k: b.meta[k] for k in COUNT_META}


def test_hand_worked_counts_on_the_absolute_grid_add_up_and_survive_their_file(tmp_path):
    # drive A 0,1,1 m/s (1 m/s and 1 m/s² bins): states (0,1) (1,0) (1,0); drive B 3,1: (3,-2) (1,0)
    a = count_transitions([np.array([0.0, 1.0, 1.0])], speed_bin_kmh=3.6, accel_bin_mps2=1.0)
    b = count_transitions([np.array([3.0, 1.0])], speed_bin_kmh=3.6, accel_bin_mps2=1.0)
    both = a + b
    pairs = {tuple(int(x) for x in p): int(c) for p, c in zip(both.pairs, both.counts)}
    assert pairs == {(0, 1, 1, 0): 1, (1, 0, 1, 0): 1, (3, -2, 1, 0): 1}
    assert (both.n_drives, both.n_samples, both.n_transitions) == (2, 5, 3)
    tpm = both.to_tpm()
    assert (tpm.n_speed, tpm.n_accel, tpm.accel_min_mps2) == (4, 4, -2.5)  # accel bins -2 … 1
    _same(tpm, build_tpm([np.array([0.0, 1.0, 1.0]), np.array([3.0, 1.0])], speed_bin_kmh=3.6, accel_bin_mps2=1.0))
    # the stored file gives back the same counts (a one-sample drive's state included: it sets the grid)
    lone = both + count_transitions([np.array([9.0])], speed_bin_kmh=3.6, accel_bin_mps2=1.0)
    back, hdr = load_counts(save_counts(tmp_path / "c.counts.parquet", lone, {"tpm_id": "x"}))
    assert back.equals(lone) and hdr["tpm_id"] == "x"
    _same(back.to_tpm(), build_tpm([np.array([0.0, 1.0, 1.0]), np.array([3.0, 1.0]), np.array([9.0])],
                                   speed_bin_kmh=3.6, accel_bin_mps2=1.0))


@settings(max_examples=40, deadline=None)
@given(st.lists(st.lists(st.floats(0, 40, allow_nan=False), min_size=1, max_size=30), min_size=2, max_size=12),
       st.integers(1, 11))
def test_counts_of_two_sets_of_drives_add_up_to_the_counts_of_all(drives, cut):
    drives = [np.asarray(d) for d in drives]
    cut = min(cut, len(drives) - 1)
    first, second = count_transitions(drives[:cut]), count_transitions(drives[cut:])
    both = first + second
    assert (both.n_drives, both.n_samples) == (len(drives), sum(d.size for d in drives))
    _same(both.to_tpm(), build_tpm(drives))


@pytest.fixture(scope="module")
def two_nights(tmp_path_factory):
    """A warehouse after night 1 (half the sample fleet's day files) with its TPMs built, then night 2."""
    days = sorted((SAMPLE_DIR / "cmap").glob("*/2007-*.csv.zst"))
    wh = Warehouse(tmp_path_factory.mktemp("wh"))
    ingest(days[::2], PROFILE, wh.root, progress=False)
    v1 = wh.version()
    first = {c: get_or_build_tpm(wh, c) for c in ("urban", "short")}
    ingest(days[1::2], PROFILE, wh.root, progress=False)
    return wh, v1, first


@pytest.mark.parametrize("category", ["urban", "short"])
def test_a_tpm_updated_from_counts_over_two_nights_equals_the_rebuilt_one(two_nights, category):
    wh, v1, first = two_nights
    v2 = wh.version()
    assert v2 > v1
    updated = get_or_build_tpm(wh, category)
    _, hdr = load_counts(counts_path(tpm_path(wh, updated.meta["tpm_id"])))
    assert hdr["base_tpm_id"] == first[category].meta["tpm_id"]  # it was updated, not rebuilt
    members = categorise(wh, None, v2, categories=[category])[category]
    old = set(categorise(wh, None, v1, categories=[category])[category])
    assert old < set(members)  # night 2 brought the category new drives
    rebuilt = build_tpm([v for _, v in wh.iter_drive_speeds(v2, drive_ids=members)])
    _same(updated, rebuilt)
    assert updated.meta["n_drives"] == len(members)
