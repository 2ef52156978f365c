"""ASAM MDF ingest (issue 24): both sample kinds give the candump drive; channels, groups, units,
several groups and files of one drive, streaming by fragment.

The samples in ``data/sample/mdf`` are written by ``data/sample/mdf/make_mdf.py`` from the derived
candump log; the test files here are written the same way (asammdf) into ``tmp_path``.
"""

from __future__ import annotations

import sys
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pytest
from asammdf import MDF, Signal

from equicycle.errors import IngestError
from tasks.ingest.normalise import normalise
from tasks.ingest.profile import load_profile, profile_from_dict
from tasks.ingest.readers import detect_format, read_source
from tasks.ingest.readers import mdf as mdf_reader
from tasks.ingest.step import ingest
from tasks.ingest.warehouse import Warehouse

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "data" / "sample"
STEM = "cmap_4033363_3_2007-08-22_prius"
LOG = SAMPLE / "can" / f"{STEM}.log"
BLF = SAMPLE / "can" / f"{STEM}.blf"
BUS = SAMPLE / "mdf" / f"{STEM}_can.mf4"
SIGNALS = SAMPLE / "mdf" / f"{STEM}_signals.mf4"
DBC = SAMPLE / "can" / "opendbc_toyota_prius_2010_pt.dbc"
MDF_PROFILE = SAMPLE / "profiles" / "mdf_prius.yaml"
CAN_PROFILE = SAMPLE / "profiles" / "can_prius.yaml"

sys.path.insert(0, str(SAMPLE / "mdf"))
import make_mdf  # noqa: E402  the samples' writer


def _prof(speed: dict, extras: dict | None = None, fmt: str = "mdf", **kw):
    d = {"format": fmt, "speed": speed, **kw}
    if extras:
        d["extras"] = extras
    return profile_from_dict(d)


def _signals_profile(**mdf) -> object:
    return _prof({"mdf": {"channel": "VehicleSpeed", **mdf}})


def _bus_profile(**extra) -> object:
    return _prof({"dbc": str(DBC), "message": "SPEED", "signal": "SPEED", **extra})


def _frames():
    msgs = make_mdf.log_frames()
    return msgs, np.array([m.timestamp for m in msgs]), make_mdf.can_records(msgs)


def _one_hz(path: Path, prof) -> tuple[np.ndarray, np.ndarray]:
    """The drive's 1-Hz samples on absolute time [epoch s], speed [km/h]."""
    _, trace = read_source(path, prof)
    norm = normalise(trace, prof.segmentation, prof.limits)
    assert len(norm.drives) == 1, norm.notes
    d = norm.drives[0]
    t0 = d.start_time.timestamp()
    return t0 + np.arange(d.n_samples, dtype=float), d.speed_mps * 3.6


# --------------------------------------------------------------------------- the acceptance: same drive

def test_suffixes_select_the_mdf_reader():
    assert detect_format("a/b/00000001.MF4") == "mdf"
    assert detect_format("x.mdf") == "mdf"
    assert detect_format(BUS) == "mdf"


def test_both_mdf_samples_decode_to_the_candump_frames_exactly():
    _, ref = read_source(LOG, load_profile(CAN_PROFILE))
    prof = load_profile(MDF_PROFILE)
    for f, tol in ((BUS, 0.0), (SIGNALS, 1e-12)):
        fmt, tr = read_source(f, prof)
        assert fmt == "mdf"
        assert tr.epoch and tr.start_time == ref.start_time
        np.testing.assert_array_equal(tr.t_s, ref.t_s)  # master + header start = the candump stamps
        np.testing.assert_allclose(tr.speed_mps, ref.speed_mps, rtol=0, atol=tol)
        assert not tr.notes, tr.notes


def test_candump_blf_and_both_mdf_kinds_give_the_same_drive_after_resampling():
    can_prof, mdf_prof = load_profile(CAN_PROFILE), load_profile(MDF_PROFILE)
    t_ref, v_ref = _one_hz(LOG, can_prof)
    assert v_ref.max() > 100  # the trip reaches 66.8 mph: a real drive, not zeros
    for f, prof in ((BLF, can_prof), (BUS, mdf_prof), (SIGNALS, mdf_prof)):
        t, v = _one_hz(f, prof)
        np.testing.assert_array_equal(t, t_ref)
        rmse = float(np.sqrt(np.mean((v - v_ref) ** 2)))
        assert rmse <= 0.01, (f.name, rmse)


def test_ingest_stores_mdf_drives_with_format_mdf(tmp_path):
    res = ingest([SAMPLE / "mdf"], MDF_PROFILE, tmp_path / "wh")
    assert not res.quarantined, res.quarantined
    assert sorted(Path(r["file"]).name for r in res.ingested) == sorted([BUS.name, SIGNALS.name])
    assert {r["format"] for r in res.ingested} == {"mdf"}
    drives = Warehouse(tmp_path / "wh").drives().to_pylist()
    assert len(drives) == 2
    d0, d1 = drives
    assert d0["distance_m"] == pytest.approx(d1["distance_m"], rel=1e-9)
    assert d0["distance_m"] == pytest.approx(4440, rel=0.01)  # the trip: 4.44 km (can/README.md)


# --------------------------------------------------------------------------- decoded signals

def test_first_listed_channel_found_wins():
    prof = _prof({"mdf": {"channel": ["VehSpd", "vehiclespeed", "WheelSpeed_FL"]}})
    _, tr = read_source(SIGNALS, prof)
    assert len(tr) == 9751  # VehicleSpeed (50 Hz, matched ignoring case), not the 10-Hz wheel speed
    assert any("'VehicleSpeed' used" in n for n in tr.notes)


def test_group_by_index_and_by_acquisition_name():
    _, tr = read_source(SIGNALS, _prof({"mdf": {"channel": ["VehicleSpeed", "WheelSpeed_FL"], "group": 1}}))
    assert len(tr) == 1951  # group 1 holds only the wheel speed
    _, tr2 = read_source(SIGNALS, _prof({"mdf": {"channel": "WheelSpeed_FL", "group": "WHEEL_10Hz"}}))
    np.testing.assert_array_equal(tr.speed_mps, tr2.speed_mps)
    with pytest.raises(IngestError, match=r"not .*in this MDF in group 'SPEED_50Hz'|none of the speed channels"):
        read_source(SIGNALS, _prof({"mdf": {"channel": "WheelSpeed_FL", "group": "SPEED_50Hz"}}))


def _write_signals(path: Path, parts, start=1187801504.0, unit="km/h", extra=()):
    """parts: [(t_rel, v, name, unit)] each appended as its own data group."""
    m = MDF(version="4.11")
    m.header.start_time = datetime.fromtimestamp(start, tz=UTC)
    for t, v, name, u in parts:
        m.append(Signal(np.asarray(v, float), np.asarray(t, float), name=name, unit=u))
    m.save(path, overwrite=True)
    m.close()
    return path


def test_a_channel_split_over_data_groups_is_joined_in_time_order(tmp_path):
    t = np.arange(0, 200, 0.1)
    v = 40 * (1 - np.cos(2 * np.pi * t / 100))
    whole = _write_signals(tmp_path / "whole.mf4", [(t, v, "VehicleSpeed", "km/h")])
    # the second part first in the file: joined by time, not by group order
    split = _write_signals(tmp_path / "split.mf4", [(t[1000:], v[1000:], "VehicleSpeed", "km/h"),
                                                    (t[:1000], v[:1000], "VehicleSpeed", "km/h")])
    _, a = read_source(whole, _signals_profile())
    _, b = read_source(split, _signals_profile())
    np.testing.assert_array_equal(a.t_s, b.t_s)
    np.testing.assert_array_equal(a.speed_mps, b.speed_mps)
    assert any("spread over data groups [1, 0]" in n for n in b.notes)


def test_a_channel_in_overlapping_groups_needs_a_group(tmp_path):
    t = np.arange(0, 100, 0.1)
    f = _write_signals(tmp_path / "two.mf4", [(t, 0 * t + 30, "VehicleSpeed", "km/h"),
                                              (t[::10], 0 * t[::10] + 31, "VehicleSpeed", "km/h")])
    with pytest.raises(IngestError, match=r"several data groups whose times overlap .*set speed.mdf.group"):
        read_source(f, _signals_profile())
    _, tr = read_source(f, _signals_profile(group=1))
    assert len(tr) == 100 and tr.speed_mps[0] == pytest.approx(31 / 3.6)


@pytest.mark.parametrize("unit,profile_unit,factor", [("km/h", None, 1 / 3.6), ("mph", None, 0.44704),
                                                      ("m/s", "mps", 1.0), ("", "kmh", 1 / 3.6),
                                                      ("kph", "km/h", 1 / 3.6)])
def test_the_unit_comes_from_the_file_checked_against_the_profile(tmp_path, unit, profile_unit, factor):
    t = np.arange(0, 60, 0.5)
    f = _write_signals(tmp_path / "u.mf4", [(t, 0 * t + 50, "Speed", unit)])
    speed = {"mdf": {"channel": "Speed"}, **({"unit": profile_unit} if profile_unit else {})}
    _, tr = read_source(f, _prof(speed))
    assert tr.speed_mps[0] == pytest.approx(50 * factor)


@pytest.mark.parametrize("unit,factor", [("km h-1", 1 / 3.6), ("[km/h]", 1 / 3.6), ("kph", 1 / 3.6),
                                         ("m s-1", 1.0), ("[mph]", 0.44704), ("km/hr", 1 / 3.6)])
def test_a_speed_channel_in_a_logger_spelling_of_its_unit_is_read(tmp_path, unit, factor):
    t = np.arange(0, 60, 0.5)
    f = _write_signals(tmp_path / "u.mf4", [(t, 0 * t + 50, "Speed", unit)])
    _, tr = read_source(f, _prof({"mdf": {"channel": "Speed"}}))
    assert tr.speed_mps[0] == pytest.approx(50 * factor)
    assert not any("speed.unit says" in n for n in tr.notes)


@pytest.mark.parametrize("unit", ["mph", "m/s", "counts"])
def test_the_profile_unit_wins_over_the_file_unit_with_a_note(tmp_path, unit):
    t = np.arange(0, 60, 0.5)
    f = _write_signals(tmp_path / "u.mf4", [(t, 0 * t + 50, "Speed", unit)])
    _, tr = read_source(f, _prof({"mdf": {"channel": "Speed"}, "unit": "kmh"}))
    assert tr.speed_mps[0] == pytest.approx(50 / 3.6)
    assert any(f"the file says {unit!r}, speed.unit says 'kmh'; the profile's unit is used" in n for n in tr.notes)


def test_a_channel_whose_unit_is_no_speed_is_refused_without_speed_unit(tmp_path):
    t = np.arange(0, 60, 0.5)
    f = _write_signals(tmp_path / "u.mf4", [(t, 0 * t + 50, "Speed", "rpm")])
    with pytest.raises(IngestError, match=r"unit 'rpm', which is not a speed .*or set speed.unit"):
        read_source(f, _prof({"mdf": {"channel": "Speed"}}))


def test_a_channel_without_unit_needs_speed_unit(tmp_path):
    t = np.arange(0, 60, 0.5)
    f = _write_signals(tmp_path / "u.mf4", [(t, 0 * t + 50, "Speed", "")])
    with pytest.raises(IngestError, match=r"carries no unit in the file; set speed.unit"):
        read_source(f, _prof({"mdf": {"channel": "Speed"}}))


def test_extras_altitude_and_grade_from_channels_with_units(tmp_path):
    t = np.arange(0, 100, 0.1)
    alt_t = np.arange(0, 100, 1.0)
    f = _write_signals(tmp_path / "x.mf4", [(t, 0 * t + 36, "VehicleSpeed", "km/h"),
                                            (alt_t, 1000 + alt_t, "GPS_Altitude", "ft"),
                                            (alt_t, 0 * alt_t + 2.0, "RoadGrade", "%")])
    prof = _prof({"mdf": {"channel": "VehicleSpeed"}},
                 extras={"elevation_m": {"mdf": {"channel": "GPS_Altitude"}},
                         "grade": {"mdf": {"channel": "RoadGrade"}}})
    _, tr = read_source(f, prof)
    k = 105  # t = 10.5 s: between altitude samples
    assert tr.extras["elevation_m"][k] == pytest.approx((1000 + 10.5) * 0.3048)
    assert tr.extras["grade"][k] == pytest.approx(0.02)
    assert np.isnan(tr.extras["elevation_m"][-1])  # past the last altitude sample: not extrapolated


def test_an_extra_with_a_unit_that_does_not_fit_is_refused(tmp_path):
    t = np.arange(0, 10, 0.1)
    f = _write_signals(tmp_path / "x.mf4", [(t, 0 * t + 36, "VehicleSpeed", "km/h"), (t, t, "Alt", "km/h")])
    prof = _prof({"mdf": {"channel": "VehicleSpeed"}}, extras={"elevation_m": {"mdf": {"channel": "Alt"}}})
    with pytest.raises(IngestError, match=r"Alt has unit 'km/h', which cannot be converted to m"):
        read_source(f, prof)


def test_a_header_without_a_clock_leaves_relative_times(tmp_path):
    t = np.arange(0, 60, 0.5)
    f = _write_signals(tmp_path / "r.mf4", [(t, 0 * t + 50, "VehicleSpeed", "km/h")], start=0.0)
    _, tr = read_source(f, _signals_profile())
    assert not tr.epoch and tr.start_time is None
    np.testing.assert_array_equal(tr.t_s, t)
    assert any("not a plausible clock time" in n for n in tr.notes)


# --------------------------------------------------------------------------- bus logging

def test_bus_logging_read_fragment_by_fragment_gives_the_same_samples(monkeypatch):
    _, whole = read_source(BUS, _bus_profile())
    monkeypatch.setattr(mdf_reader, "FRAGMENT_BYTES", 4096)  # ≈ 48 records per fragment: 240+ fragments
    seen = []
    real = mdf_reader.iter_frame_blocks

    def spy(mdf, groups):
        for item in real(mdf, groups):
            seen.append(item[2].size)
            yield item
    monkeypatch.setattr(mdf_reader, "iter_frame_blocks", spy)
    _, parts = read_source(BUS, _bus_profile())
    assert len(seen) > 200 and max(seen) < 100 and sum(seen) == 11702
    np.testing.assert_array_equal(parts.t_s, whole.t_s)
    np.testing.assert_array_equal(parts.speed_mps, whole.speed_mps)


def test_frames_of_two_buses_in_two_groups_are_merged_in_time_order(tmp_path):
    msgs, t, rec = _frames()
    start = float(np.floor(t[0]))
    m = MDF(version="4.11")
    m.header.start_time = datetime.fromtimestamp(start, tz=UTC)
    for bus, sel in ((1, slice(0, None, 2)), (2, slice(1, None, 2))):
        r = rec[sel].copy()
        r["CAN_DataFrame.BusChannel"] = bus
        src = make_mdf.bus_source(f"CAN{bus}")
        m.append(Signal(name="CAN_DataFrame", samples=r, timestamps=t[sel] - start, source=src),
                 acq_name=f"CAN{bus}", acq_source=src)
    f = tmp_path / "two_buses.mf4"
    m.save(f, overwrite=True)
    m.close()
    _, ref = read_source(BUS, _bus_profile())
    _, tr = read_source(f, _bus_profile())
    np.testing.assert_array_equal(tr.t_s, ref.t_s)
    np.testing.assert_array_equal(tr.speed_mps, ref.speed_mps)
    assert any("bus channels [1, 2]" in n for n in tr.notes)
    assert any("2 data groups" in n for n in tr.notes)


def test_bus_logging_extras_by_dbc_signal():
    prof = _prof({"dbc": str(DBC), "message": "SPEED", "signal": "SPEED"},
                 extras={"fuel_rate_gps": {"message": "WHEEL_SPEEDS", "signal": "WHEEL_SPEED_FL", "unit": "g/s"}})
    _, tr = read_source(BUS, prof)
    _, ref = read_source(LOG, _prof({"dbc": str(DBC), "message": "SPEED", "signal": "SPEED"}, fmt="can",
                                    extras={"fuel_rate_gps": {"message": "WHEEL_SPEEDS", "signal": "WHEEL_SPEED_FL",
                                                              "unit": "g/s"}}))
    np.testing.assert_array_equal(tr.extras["fuel_rate_gps"], ref.extras["fuel_rate_gps"])
    assert np.isfinite(tr.extras["fuel_rate_gps"]).sum() > 9000


def test_can_fd_frames_with_extended_flags_decode(tmp_path):
    msgs, t, rec = _frames()
    rec = rec.copy()
    rec["CAN_DataFrame.EDL"] = 1  # CAN FD frames of 8 bytes (DLC 8 → 8 bytes)
    rec["CAN_DataFrame.BRS"] = 1
    f = make_mdf.write_bus_logging(tmp_path / "fd.mf4", t, rec)
    _, ref = read_source(BUS, _bus_profile())
    _, tr = read_source(f, _bus_profile())
    np.testing.assert_array_equal(tr.speed_mps, ref.speed_mps)


# --------------------------------------------------------------------------- several files of one drive

def test_a_drive_split_over_files_is_one_drive_per_file_unless_concatenated(tmp_path):
    msgs, t, rec = _frames()
    cut = int(np.searchsorted(t, t[0] + 100.0))  # mid-drive, at 100 s
    (tmp_path / "split").mkdir()
    a = make_mdf.write_bus_logging(tmp_path / "split" / "00000001.mf4", t[:cut], rec[:cut])
    b = make_mdf.write_bus_logging(tmp_path / "split" / "00000002.mf4", t[cut:], rec[cut:])
    res = ingest([tmp_path / "split"], _bus_profile(), tmp_path / "wh1")
    assert not res.quarantined and len(res.ingested) == 2
    assert [len(r["drive_ids"]) for r in res.ingested] == [1, 1]  # each file is a source of its own
    prof = _bus_profile()
    t_ref, v_ref = _one_hz(BUS, prof)
    ta, va = _one_hz(a, prof)
    tb, vb = _one_hz(b, prof)
    assert ta[0] == t_ref[0] and tb[-1] == t_ref[-1] and ta[-1] <= tb[0]
    joined = mdf_reader.concatenate([a, b], tmp_path / "joined.mf4")
    res2 = ingest([joined], prof, tmp_path / "wh2")
    assert len(res2.drive_ids) == 1
    tj, vj = _one_hz(joined, prof)
    np.testing.assert_array_equal(tj, t_ref)
    assert float(np.sqrt(np.mean((vj - v_ref) ** 2))) <= 0.01


def test_profile_format_mdf_needs_a_channel_or_the_dbc_keys():
    with pytest.raises(Exception, match=r"format mdf needs speed.mdf.channel"):
        profile_from_dict({"format": "mdf", "speed": {"unit": "kmh"}})
    with pytest.raises(Exception, match=r"invalid"):
        profile_from_dict({"format": "mdf", "speed": {"mdf": {"channel": []}}})


def _dbcs():
    shared = ROOT.parent / "shared" / "data" / "can" / "dbc"
    return [DBC] + sorted(shared.glob("*.dbc"))[:3] if shared.is_dir() else [DBC]


@pytest.mark.parametrize("dbc", _dbcs(), ids=lambda p: p.name)
def test_numpy_decoding_equals_cantools_bit_for_bit(dbc):
    """Every signal numpy decodes (classic frames, integer signals, both byte orders, signed or not)
    equals cantools' decode_simple on random payloads, short payloads included (NaN)."""
    from tasks.ingest.dbc import load_dbc

    db, _ = load_dbc(dbc)
    rng = np.random.default_rng(7)
    checked = 0
    for msg in db.messages:
        n = 60
        data = rng.integers(0, 256, size=(n, max(msg.length, 1)), dtype=np.uint8)
        lens = np.full(n, msg.length, dtype=np.uint8)
        lens[:5] = max(msg.length - 1, 0)  # too short: cantools refuses, numpy gives NaN
        ref = []
        for row, ln in zip(data, lens):
            try:
                ref.append(msg.decode_simple(bytes(row[:ln]), decode_choices=False, scaling=True,
                                             allow_truncated=False))
            except Exception:
                ref.append({})
        for sig in msg.signals:
            v = mdf_reader.vector_decode(msg, sig.name, lens, data)
            if v is None:
                continue
            want = np.array([float(r.get(sig.name, np.nan)) for r in ref])
            np.testing.assert_array_equal(v, want, err_msg=f"{msg.name}.{sig.name}")
            checked += 1
    assert checked >= 10


def test_large_files_read_through_a_file_object_give_the_same_samples(monkeypatch):
    """Files over MMAP_MAX_BYTES are not memory-mapped (bounded RSS): same samples either way."""
    prof = load_profile(MDF_PROFILE)
    import asammdf

    given = []
    real = asammdf.MDF

    def spy(name=None, *a, **k):
        given.append(type(name).__name__)
        return real(name, *a, **k)
    monkeypatch.setattr(asammdf, "MDF", spy)
    mapped = [read_source(f, prof)[1] for f in (BUS, SIGNALS)]
    assert given == ["PosixPath", "PosixPath"]  # small files: asammdf memory-maps the path
    monkeypatch.setattr(mdf_reader, "MMAP_MAX_BYTES", 0)
    streamed = [read_source(f, prof)[1] for f in (BUS, SIGNALS)]
    assert given[2:] == ["BufferedReader", "BufferedReader"]
    for a, b in zip(mapped, streamed):
        np.testing.assert_array_equal(a.t_s, b.t_s)
        np.testing.assert_array_equal(a.speed_mps, b.speed_mps)


def test_mdf3_decoded_signals_with_suffix_mdf(tmp_path):
    t = np.arange(0, 120, 0.1)
    v = 30 * (1 - np.cos(2 * np.pi * t / 60))
    m = MDF(version="3.30")
    m.header.start_time = datetime(2007, 8, 22, 16, 51, 44, tzinfo=UTC)
    m.append(Signal(v, t, name="VehicleSpeed", unit="km/h"))
    f = tmp_path / "bench.mdf"
    m.save(f, overwrite=True)
    m.close()
    fmt, tr = read_source(f, _prof({"mdf": {"channel": "VehicleSpeed"}}, fmt="auto"))
    assert fmt == "mdf" and tr.epoch
    assert tr.t_s[0] == pytest.approx(datetime(2007, 8, 22, 16, 51, 44, tzinfo=UTC).timestamp())
    np.testing.assert_allclose(tr.speed_mps, v / 3.6)
    assert not tr.notes, tr.notes


def test_the_reader_closes_the_files_it_opens(monkeypatch):
    import gc
    import warnings

    monkeypatch.setattr(mdf_reader, "MMAP_MAX_BYTES", 0)  # the file-object path
    prof = load_profile(MDF_PROFILE)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ResourceWarning)
        for f in (BUS, SIGNALS):
            read_source(f, prof)
        with pytest.raises(IngestError):
            read_source(SIGNALS, _prof({"mdf": {"channel": "Nope"}}))
        gc.collect()
    assert not [w for w in caught if issubclass(w.category, ResourceWarning)], [str(w.message) for w in caught]
    fds = Path("/proc/self/fd")
    if fds.is_dir():
        held = [p for p in fds.iterdir() if str(p.resolve()).endswith(".mf4")]
        assert not held, held


def test_an_unfinalised_file_is_recovered_whole_with_a_note(tmp_path):
    sys.path.insert(0, str(ROOT / "tests"))
    from bad_inputs import _mdf_unfinalised

    f = tmp_path / "unfinalised.mf4"
    _mdf_unfinalised(f)  # UnFinMF, cycle count 0, the data block's length that of an empty block
    assert f.read_bytes()[:8] == b"UnFinMF "
    _, ref = read_source(BUS, _bus_profile())
    _, tr = read_source(f, _bus_profile())
    np.testing.assert_array_equal(tr.t_s, ref.t_s)
    np.testing.assert_array_equal(tr.speed_mps, ref.speed_mps)
    assert any(n.startswith("unfinalised MDF") for n in tr.notes)
    assert f.read_bytes()[:8] == b"UnFinMF "  # asammdf finalised a copy, not the file
