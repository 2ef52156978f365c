"""The report's rig section (:mod:`tasks.report.rig`): the tolerance band and its excursions per
standard, the figure per run, J2951 with units and the regulations' limits, fuel."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from equicycle.errors import InputError
from tasks.report.rig import TRACE_TOLERANCES, band_of, fig_rig_speed, rig_section, trace_tolerance, violations


def _trace(lag_s: float = 0.0, offset_kmh: float = 0.0):
    t = np.arange(0.0, 120.0, 0.1)
    ref = np.clip(np.interp(t, [0, 10, 40, 60, 90, 110, 120], [0, 0, 15, 15, 0, 0, 0]), 0, None)  # m/s
    drv = np.clip(np.interp(t - lag_s, t, ref) + offset_kmh / 3.6 * (ref > 1), 0, None)
    return {"t_s": t, "ref_speed_mps": ref, "speed_mps": drv}


def test_the_band_is_the_envelope_of_the_reference_within_the_time_tolerance():
    tr = _trace()
    lo, hi = band_of(tr["t_s"], tr["ref_speed_mps"], trace_tolerance("unece"))
    k = 250  # t = 25 s, on the ramp of 0.5 m/s²: ±1 s moves the reference by ±0.5 m/s
    assert hi[k] == pytest.approx(tr["ref_speed_mps"][k + 10] + 2 / 3.6)
    assert lo[k] == pytest.approx(tr["ref_speed_mps"][k - 10] - 2 / 3.6)


def test_excursions_differ_by_standard_and_a_perfect_run_has_none():
    assert violations(_trace(), trace_tolerance("unece")) == []
    off = _trace(offset_kmh=2.5)  # 2.5 km/h fast while moving: outside ±2 km/h, inside ±2 mph (3.2 km/h)
    unece, epa = violations(off, trace_tolerance("unece")), violations(off, trace_tolerance("epa"))
    assert unece and not epa
    assert all(v["side"] == "above" for v in unece)


def test_an_unknown_band_is_refused_with_the_choices():
    with pytest.raises(InputError, match="unece, epa"):
        trace_tolerance("iso")
    assert set(TRACE_TOLERANCES) == {"unece", "epa"} and all(v["source"] for v in TRACE_TOLERANCES.values())


def test_the_rig_section_reads_each_trace_draws_it_and_judges_j2951_only_where_a_limit_exists(tmp_path):
    (tmp_path / "rig").mkdir()
    tr = _trace(lag_s=3.0)
    pq.write_table(pa.table(tr), tmp_path / "rig" / "c-01.parquet")
    cycles = [{"name": "c-01", "rig": {"trace": "rig/c-01.parquet", "completed": True, "rig": "simulated",
                                       "fuel_g": 50.0, "fuel_l_per_100km": 7.0, "distance_m": 1000.0,
                                       "j2951": {"er": 0.2, "dr": 0.0, "eer": 0.2, "ascr": 0.7, "iwr": 5.0,
                                                 "rmsse_kmh": 0.9}}},
              {"name": "c-02", "rig": {"skipped": True}}]
    sec = rig_section(tmp_path, cycles, trace_tolerance("unece"))
    (run,) = sec["runs"]
    assert run["band_violations"] > 0  # 3 s late on the 0.5 m/s² ramps: 1.5 m/s off, the band allows 0.5 m/s + 2 km/h
    assert run["j2951_within_limits"] == {"iwr": False, "rmsse_kmh": True}  # IWR 5 % > +4 %; RMSSE < 1.3 km/h
    assert run["distance_km"] == 1.0 and run["fuel_l_per_100km"] == 7.0
    assert [(name, fig) for name, fig, _ in sec["figures"]] == [("c-01", "speed and tolerance band"),
                                                                 ("c-01", "the worst 60 s, zoomed")]
    assert all(png[:8] == b"\x89PNG\r\n\x1a\n" for _, _, png in sec["figures"])


def test_no_figure_without_a_trace():
    assert fig_rig_speed(None, {}, trace_tolerance(None)) is None


def test_every_run_of_a_cycle_driven_by_several_vehicles_gets_its_row_and_figure(tmp_path):
    (tmp_path / "rig").mkdir()
    for v in ("bev", "hev"):
        pq.write_table(pa.table(_trace()), tmp_path / "rig" / f"c-01-{v}.parquet")
    runs = [{"vehicle": v, "trace": f"rig/c-01-{v}.parquet", "completed": True, "rig": "fastsim"} for v in ("bev", "hev")]
    sec = rig_section(tmp_path, [{"name": "c-01", "rig": runs[0], "rigs": runs}], trace_tolerance("epa"))
    assert [r["cycle"] for r in sec["runs"]] == ["c-01 · bev", "c-01 · hev"]
    assert [f[0] for f in sec["figures"]] == ["c-01 · bev"] * 2 + ["c-01 · hev"] * 2  # the run and its worst 60 s
    assert all(r["band_violations"] == 0 and r["band"] == "epa" for r in sec["runs"])


def test_the_worst_60_s_are_where_the_run_leaves_the_band_and_are_drawn_zoomed():
    from tasks.report.rig import fig_rig_worst_window, worst_window

    tr = _trace()
    t = tr["t_s"]
    off = dict(tr)
    off["speed_mps"] = tr["speed_mps"] + 2.0 * ((t >= 100.0) & (t < 105.0))  # 7.2 km/h fast for 5 s, at rest
    a, b = worst_window(t, off["ref_speed_mps"], off["speed_mps"], trace_tolerance("unece"))
    assert b - a == pytest.approx(60.0, abs=0.2) and a <= 100.0 and b >= 104.9
    png = fig_rig_worst_window(off, {"name": "c"}, trace_tolerance("unece"))
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    assert fig_rig_worst_window(None, {}, trace_tolerance(None)) is None


def test_the_dyno_note_says_how_many_momentary_samples_are_braking():
    from tasks.report.rig import dyno_note

    d = {"outside_continuous_samples": 39, "momentary_samples": 39, "momentary_braking_samples": 26,
         "momentary_min_torque_nm": -1326.4, "beyond_momentary_samples": 0}
    assert dyno_note("run 02", d) == ("run 02: 39 samples outside the continuous envelope, 39 in the momentary band "
                                      "(26 of them braking, down to -1326 N m; 13 driving), 0 beyond the momentary")


def test_table_4_prints_one_precision_per_quantity():
    from tasks.report.tables import decimals_for, one_precision_per_column

    rows = [{"label": "ref", "mean_pos_speed_kmh": 31.0, "beta": 0.8376, "duration_s": 1220.0},
            {"label": "eq", "mean_pos_speed_kmh": 29.77, "beta": 0.84, "duration_s": 1220.0}]
    out = one_precision_per_column(rows, ["mean_pos_speed_kmh", "beta", "duration_s"])
    assert [r["mean_pos_speed_kmh"] for r in out] == ["31.00", "29.77"]
    assert [r["beta"] for r in out] == ["0.8376", "0.8400"] and out[0]["duration_s"] == "1220"
    assert rows[0]["mean_pos_speed_kmh"] == 31.0  # the JSON keeps the numbers
    assert decimals_for([0.0]) == 3 and decimals_for([123.4]) == 1
