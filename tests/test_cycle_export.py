"""Bench exports: km/h / mph CSV and MDF4 at a rate, with phases; MDF4 back through the product's MDF ingest."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from equicycle.errors import InputError
from tasks.cycle_export import MDF_SPEED_CHANNEL, export_cycle, resample
from tasks.cycles import Cycle, library_cycle, read_cycle
from tasks.ingest.profile import profile_from_dict
from tasks.ingest.readers import read_source

REPO = Path(__file__).resolve().parents[1]


def test_resampling_interpolates_and_labels_phases():
    c = Cycle("x", np.array([0.0, 1.0, 3.0]), meta={"phases": [{"name": "a", "start_s": 0, "end_s": 1},
                                                             {"name": "b", "start_s": 1, "end_s": 3}]})
    t, v, lab = resample(c, 2.0)
    assert t.tolist() == [0, 0.5, 1, 1.5, 2] and v.tolist() == [0, 0.5, 1, 2, 3]
    assert lab == ["a", "a", "b", "b", "b"]
    with pytest.raises(InputError, match="positive"):
        resample(c, 0)


@pytest.mark.parametrize("fmt,col,factor", [("csv-kmh", "speed_kmh", 3.6), ("csv-mph", "speed_mph", 1 / 0.44704)])
def test_csv_exports_read_back_as_cycles_with_their_phases(tmp_path, fmt, col, factor):
    c = library_cycle("wltc-3b")
    p = export_cycle(c, tmp_path / "w.csv", fmt, rate_hz=1.0)
    assert p.read_text().splitlines()[0] == f"t_s,{col},phase"
    back = read_cycle(p)
    # 4 decimals in the file's unit: within half of 1e-4 of it
    assert np.max(np.abs(back.speed_mps - c.speed_mps)) * factor <= 0.5e-4 + 1e-9
    assert [(q["name"], q["first"], q["end"]) for q in back.phases] == [(q["name"], q["first"], q["end"]) for q in c.phases]


def test_a_10hz_export_has_ten_times_the_samples():
    c = library_cycle("ftp75")
    t, _, lab = resample(c, 10.0)
    assert t.size == 10 * (len(c) - 1) + 1 and lab[-1] == "bag 3 (hot transient)"


def test_mdf4_ingests_back_to_the_same_speeds(tmp_path):
    c = library_cycle("wltc-2")
    p = export_cycle(c, tmp_path / "w.mf4", "mdf4", rate_hz=10.0)
    prof = profile_from_dict({"format": "mdf", "speed": {"mdf": {"channel": MDF_SPEED_CHANNEL}}})
    _, tr = read_source(p, prof)
    t_ref, v_ref, _ = resample(c, 10.0)
    t_back = np.asarray(tr.t_s, dtype=float)
    assert len(tr.speed_mps) == t_ref.size
    assert np.max(np.abs((t_back - t_back[0]) - t_ref)) < 1e-6  # epoch seconds from the fixed header start
    assert np.max(np.abs(np.asarray(tr.speed_mps) - v_ref)) * 3.6 <= 0.01


def test_mdf4_holds_the_phase_channel(tmp_path):
    from asammdf import MDF

    p = export_cycle(library_cycle("nedc"), tmp_path / "n.mf4", "mdf4", rate_hz=1.0)
    with MDF(p) as m:
        ph = m.get("Phase").samples
    assert ph[0] == b"ECE-15 #1" and ph[-1] == b"EUDC"


def test_cli_export(tmp_path):
    out = tmp_path / "x.csv"
    r = subprocess.run([sys.executable, "-m", "equicycle", "cycles", "export", "wltc-1", "--format", "csv-kmh",
                        "--rate", "10", "--out", str(out), "--json"], capture_output=True, text=True, cwd=REPO,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["phases"] == ["Low1", "Medium1", "Low1"]
    assert len(out.read_text().splitlines()) == 1 + 16111
    bad = subprocess.run([sys.executable, "-m", "equicycle", "cycles", "export", "wltc-1", "--format", "xls",
                          "--out", str(out)], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert bad.returncode != 0 and "csv-kmh" in bad.stderr and "Traceback" not in bad.stderr


def test_deliveries_add_bench_formats_after_the_si_files(tmp_path):
    from tasks.cycle_export import write_cycle_files

    c = library_cycle("nedc")
    paths = write_cycle_files(c, tmp_path / "o-01", ["mdf4", "parquet", "csv-kmh"], {"x": 1})
    assert [Path(p).name for p in paths] == ["o-01.parquet", "o-01.mf4", "o-01.kmh.csv"]
    back = read_cycle(paths[2])
    assert len(back) == 10 * (len(c) - 1) + 1 and [p["name"] for p in back.phases][-1] == "EUDC"


def test_an_order_with_only_bench_formats_is_refused():
    import json as _json

    from equicycle.errors import OrderError
    from tasks.order.model import validate_order

    base = _json.loads((REPO / "data" / "orders" / "example-urban-nedc.json").read_text())
    with pytest.raises(OrderError, match="bench formats"):
        validate_order({**base, "outputs": {"formats": ["mdf4"]}})
    assert validate_order({**base, "outputs": {"formats": ["parquet", "mdf4", "csv-mph"]}}).outputs.formats[1] == "mdf4"


def test_the_si_writer_refuses_bench_formats_instead_of_dropping_them(tmp_path):
    from equicycle.errors import InputError
    from tasks.cycles import write_cycle_files

    with pytest.raises(InputError, match="bench format"):
        write_cycle_files(library_cycle("nedc"), tmp_path / "o", ["parquet", "mdf4"], {})
