"""CSV reader: column/unit mapping, real layouts (CMAP, EPA, FASTSim, carculator, Techstream), bad files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from equicycle.errors import IngestError, ProfileError
from tasks.ingest.profile import load_profile
from tasks.ingest.readers import detect_format, read_source
from tasks.ingest.readers.base import ReaderError

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "data"
SAMPLE = ROOT / "data" / "sample"
needs_shared = pytest.mark.skipif(not SHARED.is_dir(), reason="../shared/data is not available")


def _csv(**speed):
    return load_profile({"format": "csv", "speed": speed})


def _read(path, **speed):
    return read_source(path, _csv(**speed))[1]


def test_compressed_cmap_day_file_reads_with_chicago_time():
    tr = _read(SAMPLE / "cmap" / "4033363_3" / "2007-08-20.csv.zst", time_column="timestamp", time_unit="datetime",
               timezone="America/Chicago", speed_column="speed_mph", speed_unit="mph")
    assert len(tr) == 2686 and tr.epoch and tr.raw_rate_hz == pytest.approx(1.0)
    assert tr.start_time.isoformat() == "2007-08-20T11:52:28+00:00"  # 06:52:28 CDT
    assert tr.speed_mps.max() * 3.6 == pytest.approx(111.7, abs=0.05)
    assert tr.notes == []


@needs_shared
@pytest.mark.parametrize("name, speed, n, max_kmh, km", [
    ("cycles/epa_ftpcol.csv", dict(time_column=0, time_unit="s", speed_column=1, speed_unit="mph", skip_rows=2,
                                   header=False), 1875, 91.25, 17.769),
    ("cycles/epa_us06col.csv", dict(time_column="seconds", time_unit="s", speed_column="mph", speed_unit="mph",
                                    skip_rows=1), 601, 129.2, 12.888),
    ("cycles/fastsim_wltc_3b.csv", dict(time_column="cycSecs", time_unit="s", speed_column="cycMps",
                                        speed_unit="mps"), 1801, 131.3, 23.266),  # UTF-8 BOM + CRLF
    ("cycles/carculator_car_cycles.csv", dict(time_column="Time (s)", time_unit="s", speed_column="CADC Urban",
                                              speed_unit="kmh"), 994, 57.7, 4.870),  # ';' + padded cells
    ("cycles/jrc_wltc_class3-1-Low.csv", dict(time_column=0, time_unit="s", speed_column=1, speed_unit="kmh",
                                              header=False), 590, 56.5, 3.095),
    ("real_world/fastsim_TSDC_tripno_42648_cycle.csv", dict(time_column="time_s", time_unit="s",
                                                            speed_column="mps", speed_unit="mps"), 301, 70.4, 3.415),
])
def test_real_csv_layouts_match_the_shared_sources_checks(name, speed, n, max_kmh, km):
    tr = _read(SHARED / name, **speed)
    assert len(tr) == n
    assert tr.speed_mps.max() * 3.6 == pytest.approx(max_kmh, abs=0.06)
    dist = np.trapezoid(tr.speed_mps, tr.t_s) if "JRC" not in name.upper() else tr.speed_mps.sum()
    assert dist / 1000 == pytest.approx(km, rel=0.01)


@needs_shared
def test_techstream_mmss_stamps_with_duplicates():
    """RAV4 Techstream export (NO LICENCE: read from ../shared only): mm:ss.f at 0.1 s resolution."""
    tr = _read(SHARED / "real_world/jmscslgroup_rav4_2020-08-20-Drive4_techstream.csv", time_column="Sample Time",
               time_unit="mm:ss", speed_column="Vehicle Speed", speed_unit="kmh")
    assert len(tr) == 2286
    assert tr.t_s.max() - tr.t_s.min() == pytest.approx(153.5)
    assert tr.speed_mps.max() * 3.6 == pytest.approx(76.0)
    assert len(np.unique(tr.t_s)) < len(tr.t_s)  # duplicates are left to normalise()


def test_unparsable_rows_are_dropped_and_counted(tmp_path):
    f = tmp_path / "x.csv"
    f.write_text("t;v\n0;0\n1;3.6\nbad;7\n3;n/a\n4;7.2\n")
    tr = _read(f, time_column="T", time_unit="s", speed_column=" v ", speed_unit="kmh")  # case/blank-insensitive
    assert_allclose(tr.t_s, [0, 1, 4])
    assert_allclose(tr.speed_mps, [0, 1, 2])
    assert tr.notes == ["dropped 2 of 5 rows with unparsable time or speed"]


def test_a_file_cut_inside_its_last_row_is_refused_or_dropped_with_a_note(tmp_path):
    f = tmp_path / "cut.csv"
    f.write_text("t,v,x\n0,1,2\n1,2,3\n2,3")
    with pytest.raises(ReaderError, match=r"ends inside a row \('2,3' has 2 of 3 fields.*allow_truncated"):
        _read(f, time_column="t", time_unit="s", speed_column="v", speed_unit="mps")
    tr = _read(f, time_column="t", time_unit="s", speed_column="v", speed_unit="mps", allow_truncated=True)
    assert len(tr) == 2 and "truncated" in tr.notes[0]


def test_a_last_row_without_a_newline_but_with_every_field_is_kept_with_a_note(tmp_path):
    f = tmp_path / "no_newline.csv"
    f.write_text("t,v\n0,1\n1,2\n2,3")
    tr = _read(f, time_column="t", time_unit="s", speed_column="v", speed_unit="mps")
    assert len(tr) == 3 and "does not end with a newline" in tr.notes[0]


@pytest.mark.parametrize("content, match", [
    (b"", "empty"),
    (b"\x00\x01\x02garbage\xff" * 50, "NUL"),
    (b"lorem ipsum dolor\nsit amet\n", "not a column"),
    (b"t,v\n", "no data rows"),
    (b"t,v\nx,y\nz,w\n", "no row has both"),
])
def test_bad_csv_files_raise_clear_reader_errors(tmp_path, content, match):
    f = tmp_path / "bad.csv"
    f.write_bytes(content)
    with pytest.raises(ReaderError, match=match) as ei:
        _read(f, time_column="t", time_unit="s", speed_column="v", speed_unit="mps")
    assert isinstance(ei.value, IngestError) and str(f) in str(ei.value)


def test_truncated_zstd_csv_is_a_reader_error(tmp_path):
    src = (SAMPLE / "cmap" / "4033363_3" / "2007-08-20.csv.zst").read_bytes()
    f = tmp_path / "t.csv.zst"
    f.write_bytes(src[: len(src) // 2])
    with pytest.raises(ReaderError):
        _read(f, time_column="timestamp", time_unit="datetime", speed_column="speed_mph", speed_unit="mph")


def test_profile_errors_list_every_problem(tmp_path):
    with pytest.raises(ProfileError) as ei:
        load_profile({"format": "csv", "speed": {"speed_unit": "knots"}, "colour": 1})
    msg = str(ei.value)
    assert "colour" in msg and "knots" in msg
    with pytest.raises(ProfileError, match="speed.time_column is required"):
        load_profile({"format": "csv", "speed": {"speed_column": "v", "speed_unit": "mps"}})
    with pytest.raises(ProfileError, match="does not exist"):
        load_profile(tmp_path / "nope.yaml")
    p = tmp_path / "p.yaml"
    p.write_text("format: can\nspeed: {dbc: sub/x.dbc, message: SPEED, signal: SPEED}\n")
    prof = load_profile(p)
    assert prof.resolve(prof.speed.dbc) == tmp_path / "sub" / "x.dbc"


def test_format_detection_by_suffix(tmp_path):
    assert detect_format("a.LOG") == "can" and detect_format("a.trc") == "can" and detect_format("a.blf") == "can"
    assert detect_format("a.mcap") == "mcap" and detect_format("a.bag") == "rosbag1"
    assert detect_format("a.db3") == "rosbag2" and detect_format("x.csv.zst") == "csv"
    (tmp_path / "bag").mkdir()
    (tmp_path / "bag" / "metadata.yaml").write_text("rosbag2_bagfile_information: {}\n")
    assert detect_format(tmp_path / "bag") == "rosbag2"
    with pytest.raises(ReaderError, match="cannot tell the format"):
        detect_format("a.xyz")


def _assume_tz_reference(stamps: list[str], tz: str) -> np.ndarray:
    """Epoch seconds of naive local stamps by pyarrow's assume_timezone on every stamp (the reference)."""
    import pyarrow as pa
    import pyarrow.compute as pc

    loc = pc.assume_timezone(pa.array(stamps).cast(pa.timestamp("s")), timezone=tz, ambiguous="earliest",
                             nonexistent="earliest")
    return loc.cast(pa.int64()).to_numpy().astype(np.float64)


@pytest.mark.parametrize("tz, first, n, step_s", [
    ("America/Chicago", "2007-08-22 07:14:25", 3000, 1),     # no transition: the constant-offset path
    ("America/Chicago", "2007-03-11 00:30:00", 400, 30),     # spring forward (02:00-03:00 does not exist)
    ("America/Chicago", "2007-11-04 00:10:00", 300, 30),     # fall back (01:00-02:00 happens twice)
    ("America/Chicago", "2007-12-31 23:00:00", 200, 60),     # across the new year
    ("Australia/Lord_Howe", "2007-10-28 01:00:00", 200, 60),  # a 30-minute DST shift
    ("Asia/Kathmandu", "2007-06-01 00:00:00", 100, 900),      # a +05:45 zone
    ("Europe/Berlin", "2007-10-28 02:59:30", 3, 30),          # a file that starts inside the repeated hour
])
def test_local_time_zones_match_assume_timezone_on_every_stamp(tmp_path, tz, first, n, step_s):
    """The reader's one-offset shortcut for spans without a DST change gives exactly what
    pyarrow's assume_timezone gives stamp by stamp, and spans with a change still convert per stamp."""
    from datetime import datetime, timedelta

    t0 = datetime.fromisoformat(first)
    stamps = [(t0 + timedelta(seconds=i * step_s)).strftime("%Y-%m-%d %H:%M:%S") for i in range(n)]
    f = tmp_path / "day.csv"
    f.write_text("timestamp,speed_mph\n" + "".join(f"{s},{i % 40}\n" for i, s in enumerate(stamps)))
    tr = _read(f, time_column="timestamp", time_unit="datetime", timezone=tz, speed_column="speed_mph",
               speed_unit="mph")
    np.testing.assert_array_equal(tr.t_s, _assume_tz_reference(stamps, tz))


def test_unknown_time_zone_is_a_reader_error(tmp_path):
    f = tmp_path / "day.csv"
    f.write_text("timestamp,speed_mph\n2007-08-22 07:14:25,1\n2007-08-22 07:14:26,2\n")
    with pytest.raises(ReaderError, match="unknown timezone"):
        _read(f, time_column="timestamp", time_unit="datetime", timezone="Mars/Olympus", speed_column="speed_mph",
              speed_unit="mph")


def test_block_size_does_not_change_the_table(tmp_path, monkeypatch):
    """Small blocks only split the parse across threads: a column whose type widens late (ints, then a
    float; numbers, then text) reads the same as with one block for the whole file."""
    import tasks.ingest.readers.csv as rc

    rows = [f"{i},{i % 50}" for i in range(30000)]
    f = tmp_path / "late.csv"
    f.write_text("t,v\n" + "\n".join(rows + ["30000,3.5", "30001,n/a", "30002,"]) + "\n")
    assert rc._block_size(f) < f.stat().st_size  # several blocks by default
    a = _read(f, time_column="t", time_unit="s", speed_column="v", speed_unit="mps")
    monkeypatch.setattr(rc, "_block_size", lambda path, nbytes=None: 1 << 24)
    b = _read(f, time_column="t", time_unit="s", speed_column="v", speed_unit="mps")
    np.testing.assert_array_equal(a.t_s, b.t_s)
    np.testing.assert_array_equal(a.speed_mps, b.speed_mps)
    assert a.notes == b.notes == ["dropped 2 of 30003 rows with unparsable time or speed"]


def test_the_repeated_hour_of_a_dst_fall_back_is_read_as_two_passes_with_a_note(tmp_path):
    """A logger writing local wall-clock time across the fall-back of America/Chicago (2007-11-04,
    02:00 CDT → 01:00 CST): 01:00–01:59 comes twice. Read back, the stamps are the true instants,
    every 60 s, and a note says how the repeated hour was read."""
    from datetime import UTC, datetime
    from zoneinfo import ZoneInfo

    utc0 = datetime(2007, 11, 4, 5, 30, tzinfo=UTC)  # 00:30 CDT
    epochs = utc0.timestamp() + 60.0 * np.arange(180)  # to 03:29 CST
    local = [datetime.fromtimestamp(e, ZoneInfo("America/Chicago")).strftime("%Y-%m-%d %H:%M:%S") for e in epochs]
    assert len(set(local)) == len(local) - 60  # the repeated hour
    f = tmp_path / "fall.csv"
    f.write_text("timestamp,speed_mph\n" + "".join(f"{s},{i % 40}\n" for i, s in enumerate(local)))
    tr = _read(f, time_column="timestamp", time_unit="datetime", timezone="America/Chicago",
               speed_column="speed_mph", speed_unit="mph")
    np.testing.assert_array_equal(tr.t_s, epochs)
    assert any("120 stamps fall in the hour the DST fall-back of America/Chicago repeats; the 60 after" in n
               for n in tr.notes), tr.notes
