"""Cycle files: reading CSV/Parquet with units, writing Parquet with unit metadata, bad input."""

import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from numpy.testing import assert_allclose

from equicycle.errors import CycleError, UnitError, UnknownCycleError
from tasks.cycles import Cycle, catalog, library_cycle, read_cycle, resolve_cycle, write_cycle

EXPECTED_NAMES = ["nedc", "nedc-1220", "ftp75", "udds", "hwfet", "us06", "wltc-1", "wltc-2", "wltc-3a", "wltc-3b",
                  "cadc-urban", "cadc-rural", "cadc-motorway-130", "nedc-1220-urban-eq"]


def test_library_has_every_named_cycle_with_provenance():
    cat = catalog()
    assert list(cat) == EXPECTED_NAMES
    for name, entry in cat.items():
        assert entry["source"] and entry["licence"], name
        c = library_cycle(name)
        assert c.speed_mps[0] == 0 and c.dt_s == 1.0


def test_nedc_is_built_from_the_regulation_table():
    v = library_cycle("nedc").speed_mps * 3.6
    assert len(v) == 1180
    # first ECE ramp: 0 → 15 km/h in 4 s from t = 11 s, 15 km/h held to t = 23 s
    assert_allclose(v[11:16], [0, 3.75, 7.5, 11.25, 15], atol=1e-4)
    assert_allclose(v[15:24], 15, atol=1e-4)
    # EUDC top speed 120 km/h held for 10 s from t = 780 + 336
    assert_allclose(v[780 + 336:780 + 347], 120, atol=1e-4)
    nedc1220 = library_cycle("nedc-1220").speed_mps
    assert (nedc1220[:40] == 0).all()
    assert_allclose(nedc1220[40:], library_cycle("nedc").speed_mps)


def test_parquet_round_trip_keeps_units_in_metadata(tmp_path):
    c = library_cycle("udds")
    p = write_cycle(c, tmp_path / "udds.parquet")
    sch = pq.read_schema(p)
    assert sch.field("speed_mps").metadata[b"unit"] == b"m/s"
    assert sch.field("t_s").metadata[b"unit"] == b"s"
    back = read_cycle(p)
    assert_allclose(back.speed_mps, c.speed_mps)
    assert back.dt_s == 1.0


def test_csv_with_kmh_column_and_explicit_units(tmp_path):
    f = tmp_path / "c.csv"
    f.write_text("t_s,speed_kmh\n0,0\n1,36\n2,72\n")
    assert_allclose(read_cycle(f).speed_mps, [0, 10, 20])
    g = tmp_path / "d.csv"
    g.write_text("t_s,speed\n0,0\n1,10\n")
    assert_allclose(read_cycle(g, speed_unit="mph").speed_mps, [0, 4.4704])
    assert_allclose(resolve_cycle(str(g), speed_unit="kmh").speed_mps, [0, 10 / 3.6])


def test_non_uniform_time_is_resampled_to_the_median_step(tmp_path):
    f = tmp_path / "c.csv"
    f.write_text("t_s,speed_mps\n0,0\n1,1\n2,2\n4,4\n5,5\n")
    with pytest.raises(CycleError, match=r"not uniform \(Δt = 2 s at sample 3.*--resample"):
        read_cycle(f)  # never silently: the user asks for the resampling
    c = read_cycle(f, resample=True)
    assert c.dt_s == 1.0 and c.meta.get("resampled")
    assert_allclose(c.speed_mps, [0, 1, 2, 3, 4, 5])


@pytest.mark.parametrize("text,exc,fragment", [
    ("t_s,speed_mps\n", CycleError, "empty"),
    ("t_s,speed_mps\n0,0\n1,-2\n", CycleError, "negative"),
    ("t_s,speed_mps\n0,0\n1,nan\n", CycleError, "NaN"),
    ("t_s,speed_mps\n0,0\n2,1\n1,2\n", CycleError, "not strictly increasing"),
    ("t_s,speed_mps\n0,0\n1,1\n1,2\n", CycleError, "not strictly increasing"),
    ("t_s,velocity\n0,0\n", CycleError, "no speed column"),
])
def test_bad_cycle_files_name_the_problem(tmp_path, text, exc, fragment):
    f = tmp_path / "bad.csv"
    f.write_text(text)
    with pytest.raises(exc, match=fragment):
        read_cycle(f)


def test_unknown_unit_is_a_unit_error(tmp_path):
    f = tmp_path / "c.csv"
    f.write_text("t_s,speed\n0,0\n1,1\n")
    with pytest.raises(UnitError, match="furlong"):
        read_cycle(f, speed_unit="furlong/fortnight")


def test_unknown_cycle_name_lists_the_library():
    with pytest.raises(UnknownCycleError, match="nedc-1220"):
        resolve_cycle("jc08")


def test_cycle_rejects_bad_arrays():
    with pytest.raises(CycleError, match="negative"):
        Cycle("x", np.array([0.0, -1.0]))


def test_cli_lists_cycles_and_measures_as_json(capsys):
    from equicycle.cli import main

    assert main(["cycles", "list", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["name"] for r in rows] == EXPECTED_NAMES
    assert {"name", "duration_s", "distance_m", "source"} <= set(rows[0])
    assert main(["measures", "nedc-1220", "--json"]) == 0
    m = json.loads(capsys.readouterr().out)
    for k in ["alpha", "beta", "gamma", "mtf_air_n", "mtf_roll_n", "mtf_m_n", "mtf_total_n", "p_avg_w", "p_max_w",
              "e_recup_j", "distance_m", "duration_s", "mean_speed_mps", "mean_pos_speed_mps", "std_speed_mps",
              "mean_pos_accel_mps2", "std_accel_mps2", "idle_share", "max_speed_mps", "rpa_mps2"]:
        assert k in m, k
    assert abs(m["alpha"] - 317.1) < 1


def test_cli_error_is_json_with_nonzero_exit(capsys):
    from equicycle.cli import main

    assert main(["measures", "no-such-cycle", "--json"]) == 2
    err = json.loads(capsys.readouterr().out)
    assert err["ok"] is False and err["error"] == "UnknownCycleError"


def test_cli_plot_writes_an_image(tmp_path, capsys):
    from equicycle.cli import main

    out = tmp_path / "nedc.png"
    assert main(["cycles", "plot", "nedc-1220", "--out", str(out), "--json"]) == 0
    assert out.stat().st_size > 10_000 and out.read_bytes()[:4] == b"\x89PNG"


def test_cycle_files_of_a_name_with_a_dot_keep_the_whole_name(tmp_path):
    from tasks.cycles import Cycle, write_cycle_files

    c = Cycle("fleet.v2-01", np.r_[0.0, 1.0, 0.0])
    paths = write_cycle_files(c, tmp_path / "fleet.v2-01", ("parquet", "csv"), {})
    assert [Path(p).name for p in paths] == ["fleet.v2-01.parquet", "fleet.v2-01.csv"]
