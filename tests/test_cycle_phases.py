"""Phases as data, and the WLTC classes against GTR 15's numbers and JRC's tables."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from equicycle.errors import CycleError
from tasks.cycles import Cycle, catalog, cycle_phases, library_cycle, phase_bounds, phase_labels, read_cycle

# GTR 15 (ECE/TRANS/180/Add.15) Annex 1, the time-speed tables A1/1–A1/12 at 1 Hz. Distance = Σ v · 1 s of a table;
# JRC's wltp package (wltp/cycles/class*.py, 'checksum') records the sum of each class's tabulated speeds [km/h]
# as its check of the transcription: 29151.2 (class 1, Low1 + Medium1), 81536.9 (class 2), 83496.9 (class 3a),
# 83758.6 (class 3b). Class 1's cycle is Low1 + Medium1 + Low1 (Annex 1 §3.1.1).
# Published phase maxima [km/h]: class 1 Low1 49.1, Medium1 64.4; class 2 51.4 / 74.7 / 85.2 / 123.1;
# class 3 56.5 / 76.6 / 97.4 / 131.3 (the DHC technical report GRPE-68-03, Tutuianu et al. 2013, §4.7–4.8).
GTR15 = {
    "wltc-1": {"checksum_kmh": 29151.2, "distance_km": 11.428, "phase_max_kmh": [49.1, 64.4, 49.1], "duration_s": 1611},
    "wltc-2": {"checksum_kmh": 81536.9, "distance_km": 22.649, "phase_max_kmh": [51.4, 74.7, 85.2, 123.1],
               "duration_s": 1800},
    "wltc-3a": {"checksum_kmh": 83496.9, "distance_km": 23.194, "phase_max_kmh": [56.5, 76.6, 97.4, 131.3],
                "duration_s": 1800},
    "wltc-3b": {"checksum_kmh": 83758.6, "distance_km": 23.266, "phase_max_kmh": [56.5, 76.6, 97.4, 131.3],
                "duration_s": 1800},
}


@pytest.mark.parametrize("name", sorted(GTR15))
def test_wltc_class_distance_and_maxima_are_gtr15s(name):
    c, ref = library_cycle(name), GTR15[name]
    ph = cycle_phases(c)
    assert len(c) - 1 == ref["duration_s"]  # t = 0 … duration at 1 Hz
    assert round(c.distance_m / 1000, 3) == ref["distance_km"]
    kmh = c.speed_mps * 3.6
    first_two = kmh[:1023] if name == "wltc-1" else kmh
    assert round(float(first_two.sum()), 1) == pytest.approx(ref["checksum_kmh"], abs=0.05)
    assert [round(float(kmh[p["first"]:p["end"]].max()), 1) for p in ph] == ref["phase_max_kmh"]
    assert catalog()[name]["phases_source"].startswith("JRCSTU/wltp")


def test_every_wltc_class_lists_its_gtr15_phases():
    names = {n: [p["name"] for p in library_cycle(n).phases] for n in GTR15}
    assert names == {"wltc-1": ["Low1", "Medium1", "Low1"], "wltc-2": ["Low2", "Medium2", "High2", "Extra High2"],
                     "wltc-3a": ["Low3", "Medium3-1", "High3-1", "Extra High3"],
                     "wltc-3b": ["Low3", "Medium3-2", "High3-2", "Extra High3"]}
    assert [(p["start_s"], p["end_s"]) for p in library_cycle("wltc-3b").phases] == [
        (0, 590), (590, 1023), (1023, 1478), (1478, 1801)]


@pytest.mark.parametrize("cls,files", [
    ("3b", ["1-Low", "2b-Medium", "3b-High", "4-ExtraHigh"]), ("3a", ["1-Low", "2a-Medium", "3a-High", "4-ExtraHigh"])])
def test_class3_equals_jrcs_phase_tables(shared_data, cls, files):
    c = library_cycle(f"wltc-{cls}")
    for ph, f in zip(c.phases, files):
        t_kmh = np.loadtxt(shared_data / "cycles" / f"jrc_wltc_class3-{f}.csv", delimiter=",")
        assert_allclose(t_kmh[:, 0], c.t_s[ph["first"]:ph["end"]])
        assert_allclose(t_kmh[:, 1] / 3.6, c.speed_mps[ph["first"]:ph["end"]], atol=5e-7)  # FASTSim's m/s rounding


def test_phase_distances_add_up_to_the_cycles():
    for name in ("wltc-1", "wltc-2", "wltc-3a", "wltc-3b", "nedc", "nedc-1220", "ftp75"):
        c = library_cycle(name)
        parts = [float(c.speed_mps[p["first"]:p["end"]].sum() * c.dt_s) for p in c.phases]
        assert sum(parts) == pytest.approx(c.distance_m, rel=1e-12)


def test_nedc_is_four_ece15_and_the_eudc_and_ftp75_its_three_bags():
    n = library_cycle("nedc")
    ph = n.phases
    assert [p["name"] for p in ph] == ["ECE-15 #1", "ECE-15 #2", "ECE-15 #3", "ECE-15 #4", "EUDC"]
    ece = [n.speed_mps[p["first"]:p["end"]] for p in ph[:4]]
    assert all(np.array_equal(e, ece[0]) for e in ece) and ece[0].size == 195
    assert round(float(n.speed_mps[ph[4]["first"]:].max() * 3.6), 4) == 120.0
    f = library_cycle("ftp75")
    b1, b2, b3 = f.phases
    assert (b1["end"] - b1["first"], b2["end"] - b2["first"]) == (505, 864)
    # bag 3 is bag 1 driven again after the soak (40 CFR 86.115: the first 505 s of the UDDS)
    assert_allclose(f.speed_mps[b3["first"]:b3["first"] + 505], f.speed_mps[:505])
    # EPA: bag 1 3.59 mi, the FTP-75 11.04 mi (17.77 km)
    assert round(float(f.speed_mps[:505].sum()) / 1609.344, 2) == 3.59
    assert round(f.distance_m / 1000, 2) == 17.77


def test_phase_bounds_refuse_gaps_overlaps_and_short_tiles():
    with pytest.raises(CycleError, match="does not follow"):
        phase_bounds([{"name": "a", "start_s": 0, "end_s": 3}, {"name": "b", "start_s": 4, "end_s": 10}], 10, 1.0)
    with pytest.raises(CycleError, match="end at 8 s, the cycle at 10 s"):
        phase_bounds([{"name": "a", "start_s": 0, "end_s": 8}], 10, 1.0)
    with pytest.raises(CycleError, match="is not"):
        phase_bounds([{"name": "a"}], 10, 1.0)
    assert phase_bounds([{"name": "a", "start_s": 0, "end_s": 0.3}, {"name": "b", "start_s": 0.3, "end_s": 1.0}],
                        10, 0.1) == [("a", 0, 3), ("b", 3, 10)]


def test_a_phase_column_round_trips_through_a_csv(tmp_path):
    c = Cycle("x", np.array([0, 1, 2, 2, 1, 0.0]), meta={"phases": [{"name": "up", "start_s": 0, "end_s": 3},
                                                                   {"name": "down", "start_s": 3, "end_s": 6}]})
    assert phase_labels(c) == ["up"] * 3 + ["down"] * 3
    p = tmp_path / "x.csv"
    p.write_text("t_s,speed_mps,phase\n" + "".join(f"{k},{v},{lab}\n" for k, (v, lab) in
                                                   enumerate(zip(c.speed_mps, phase_labels(c)))))
    back = read_cycle(p)
    assert [(q["name"], q["first"], q["end"]) for q in back.phases] == [("up", 0, 3), ("down", 3, 6)]


def test_cycles_list_shows_the_wltc_classes_with_phases():
    import json
    import subprocess
    import sys
    from pathlib import Path

    r = subprocess.run([sys.executable, "-m", "equicycle", "cycles", "list", "--json"], capture_output=True, text=True,
                       cwd=Path(__file__).resolve().parents[1], timeout=120)
    assert r.returncode == 0, r.stderr
    rows = {x["name"]: x for x in json.loads(r.stdout)}
    for n, cls in (("wltc-1", "1"), ("wltc-2", "2"), ("wltc-3a", "3a"), ("wltc-3b", "3b")):
        assert rows[n]["wltc_class"] == cls and len(rows[n]["phases"]) in (3, 4)
        assert sum(p["distance_m"] for p in rows[n]["phases"]) == pytest.approx(rows[n]["distance_m"])
    assert [p["name"] for p in rows["ftp75"]["phases"]][0] == "bag 1 (cold transient)"


@settings(max_examples=80, deadline=None)
@given(st.lists(st.floats(0, 40), min_size=2, max_size=60), st.lists(st.integers(1, 15), min_size=1, max_size=6),
       st.sampled_from([0.1, 0.5, 1.0, 2.0]))
def test_any_tiling_splits_the_distance_exactly(speeds, widths, dt):
    n = len(speeds)
    cuts = np.minimum(np.cumsum(widths), n)
    cuts = sorted(set(int(k) for k in cuts if k < n)) + [n]
    starts = [0] + cuts[:-1]
    ph = [{"name": f"p{i}", "start_s": a * dt, "end_s": b * dt} for i, (a, b) in enumerate(zip(starts, cuts))]
    c = Cycle("x", np.asarray(speeds), dt_s=dt, meta={"phases": ph})
    parts = [float(c.speed_mps[p["first"]:p["end"]].sum() * dt) for p in c.phases]
    assert sum(parts) == pytest.approx(c.distance_m, rel=1e-12, abs=1e-12)
    assert phase_labels(c) == [p["name"] for p in c.phases for _ in range(p["end"] - p["first"])]
