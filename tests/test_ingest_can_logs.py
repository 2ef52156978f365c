"""CAN-log reader (tasks.ingest.readers.can) on the real logs of ../shared/data/can and on damaged files.

The expected values are the independent checks in ../shared/data/SOURCES.md.
"""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import pytest

from equicycle.errors import IngestError
from tasks.ingest.profile import profile_from_dict
from tasks.ingest.readers import read_source
from tasks.ingest.readers.base import ReaderError
from tasks.ingest.readers.can import CAN_READERS, can_format_of, decode_log, iter_frames, read, scan_frames

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
CAN = SHARED / "data" / "can"
LOGS, DBC, FIX = CAN / "logs", CAN / "dbc", CAN / "format_fixtures"
needs_shared = pytest.mark.skipif(not CAN.is_dir(), reason="../shared/data/can is not present")
SAMPLE = Path(__file__).resolve().parents[1] / "data" / "sample" / "can"
PRIUS = SAMPLE / "opendbc_toyota_prius_2010_pt.dbc"
KMH = 3.6


def _kmh(tr):
    return tr.speed_mps * KMH


def _peak_1s_mean(tr):
    """Peak of 1-s bin means (how SOURCES.md states the 1 km/h-resolution Genesis check)."""
    t = tr.t_s - tr.t_s.min()
    b = np.floor(t).astype(int)
    return float(np.max(np.bincount(b, weights=_kmh(tr)) / np.maximum(np.bincount(b), 1)))


@needs_shared
def test_genesis_candump_peak_62_8_kmh():
    tr = decode_log(LOGS / "eldominio_genesis_mphloggenesis.log", DBC / "opendbc_hyundai_kia_generic.dbc", "EMS11", "VS")
    assert tr.epoch and tr.start_time.year == 2020
    assert tr.t_s.max() - tr.t_s.min() == pytest.approx(51.4, abs=0.1)
    assert len(tr) / 51.4 == pytest.approx(20, rel=0.05)
    assert _peak_1s_mean(tr) == pytest.approx(62.8, abs=0.1)
    v = _kmh(tr)
    assert v[0] == 0 and v[-1] == pytest.approx(6, abs=0.5)
    assert any("non-standard CM_" in n for n in tr.notes)


@needs_shared
def test_gt350_trc_two_speed_signals_agree_and_peak_49_3_kmh():
    path, dbc = LOGS / "eldominio_gt350_vsslog.trc", DBC / "opendbc_ford_lincoln_base_pt.dbc"
    brk = decode_log(path, dbc, 0x415, "Veh_V_ActlBrk")
    eng = decode_log(path, dbc, "EngVehicleSpThrottle2", "Veh_V_ActlEng")
    for tr in (brk, eng):
        assert tr.raw_rate_hz == pytest.approx(50, rel=0.02)
        assert tr.t_s.max() - tr.t_s.min() == pytest.approx(33.2, abs=0.1)
        assert _kmh(tr).max() == pytest.approx(49.3, abs=0.1)
    assert _kmh(brk)[0] == 0
    v_eng_at_brk = np.interp(brk.t_s, eng.t_s, _kmh(eng))
    # the two signals are sampled 10 ms apart; compare where both are steady (SOURCES: within 0.02 km/h)
    steady = np.abs(np.gradient(_kmh(brk), brk.t_s)) < 0.5
    assert steady.sum() > 100
    assert np.median(np.abs(v_eng_at_brk - _kmh(brk))[steady]) <= 0.02


@needs_shared
def test_civic8th_trc_xmission_speed_peak_71_3_kmh():
    tr = decode_log(LOGS / "eldominio_civic8th_40mph.trc",
                    DBC / "opendbc_honda_civic_hatchback_ex_2017_can_generated.dbc", 0x158, "XMISSION_SPEED")
    v = _kmh(tr)
    assert tr.raw_rate_hz == pytest.approx(100, rel=0.02)
    assert tr.t_s.max() - tr.t_s.min() == pytest.approx(20.6, abs=0.1)
    assert v.max() == pytest.approx(71.3, abs=0.1)
    assert v[0] == 0 and v[-1] == pytest.approx(15, abs=2)
    assert any("above 0x7FF" in n for n in tr.notes)


@needs_shared
def test_civic_type_r_candump_max_8_9_kmh_and_wheel_speeds_agree():
    path, dbc = LOGS / "eldominio_civic2019typer_turnonanddrive.log", DBC / "opendbc_honda_civic_hatchback_ex_2017_can_generated.dbc"
    tr = decode_log(path, dbc, 0x158, "XMISSION_SPEED")
    assert _kmh(tr).max() == pytest.approx(8.9, abs=0.1)
    assert tr.t_s.max() - tr.t_s.min() == pytest.approx(65, abs=1)
    wheels = [decode_log(path, dbc, "WHEEL_SPEEDS", f"WHEEL_SPEED_{k}") for k in ("FL", "FR", "RL", "RR")]
    mean_wheel = np.mean([np.interp(tr.t_s, w.t_s, w.speed_mps) for w in wheels], axis=0)
    # SOURCES: XMISSION_SPEED (26 Hz) and WHEEL_SPEEDS (12 Hz) agree; typical difference 0.15 km/h
    assert np.median(np.abs(mean_wheel - tr.speed_mps)) * KMH < 0.3
    assert len(wheels[0]) / (wheels[0].t_s.max() - wheels[0].t_s.min()) == pytest.approx(12, rel=0.1)


@needs_shared
def test_scion_xb_candump_peak_11_5_mph():
    tr = decode_log(LOGS / "eldominio_scionxb_mphlog.log", DBC / "opendbc_toyota_prius_2010_pt.dbc", 0xB4, "SPEED")
    mph = tr.speed_mps / 0.44704
    assert mph.max() == pytest.approx(11.5, abs=0.05)
    assert mph[0] == 0 and mph[-1] == 0
    assert len(tr) / (tr.t_s.max() - tr.t_s.min()) == pytest.approx(83, rel=0.05)
    assert tr.notes == []


@needs_shared
def test_rav4_libpanda_csv_is_repaired_and_decodes_947_frames():
    tr = decode_log(LOGS / "can_to_ros_rav4_CAN_Message_.csv", DBC / "strym_toyota_rav4_2019.dbc", 180, "SPEED")
    v = _kmh(tr)
    assert len(tr) == 947
    assert tr.t_s.max() - tr.t_s.min() == pytest.approx(63, abs=1)
    assert v.max() == pytest.approx(15.7, abs=0.1) and v[-1] == 0
    notes = " | ".join(tr.notes)
    assert "left-padded 16 payloads" in notes and "dropped 1 rows" in notes and "whole seconds" in notes


@needs_shared
def test_rav4_csv_through_the_profile_and_registry(tmp_path):
    prof = profile_from_dict({"format": "can", "speed": {"dbc": str(DBC / "strym_toyota_rav4_2019.dbc"),
                                                         "message": "0xB4", "signal": "SPEED"}})
    fmt, tr = read_source(LOGS / "can_to_ros_rav4_CAN_Message_.csv", prof)
    assert fmt == "can" and len(tr) == 947


def test_profile_relative_dbc_and_unit_override(tmp_path):
    prof = profile_from_dict({"format": "auto", "speed": {"dbc": PRIUS.name, "message": "SPEED", "signal": "SPEED",
                                                          "unit": "kmh", "scale": 2.0}}, base_dir=SAMPLE)
    log = SAMPLE / "cmap_4033363_3_2007-08-22_prius.log"
    fmt, tr = read_source(log, prof)
    ref = decode_log(log, PRIUS, "SPEED", "SPEED")
    assert fmt == "can"
    np.testing.assert_allclose(tr.speed_mps, ref.speed_mps / 0.44704 / 3.6 * 2.0)
    assert any("overrides the DBC's 'mph'" in n for n in tr.notes)


# --------------------------------------------------------------------------- python-can format fixtures

@needs_shared
@pytest.mark.parametrize("name, fmt, n_data", [
    ("python-can_logfile.asc", "asc", 12), ("python-can_issue_1256.asc", "asc", 1457),
    ("python-can_test_CanMessage.blf", "blf", 2), ("python-can_test_CanFdMessage.blf", "blf", 2),
    ("python-can_test_CanMessage_V1_1.trc", "trc", 10), ("python-can_test_CanMessage_V2_1.trc", "trc", 10)])
def test_format_fixtures_are_read_by_the_right_python_can_reader(name, fmt, n_data):
    path = FIX / name
    assert can_format_of(path) == fmt
    if name == "python-can_issue_1256.asc":  # an excerpt without its closing "End TriggerBlock": truncated
        with pytest.raises(ReaderError, match="no closing 'End TriggerBlock'.*allow_truncated"):
            list(iter_frames(path))
        ids = set(range(0x800))
        scan = scan_frames(path, ids, allow_truncated=True)
        assert scan.n_frames == n_data - 1 and any("dropped the last record" in n for n in scan.notes)
        return
    msgs = list(iter_frames(path))
    assert sum(not (m.is_error_frame or m.is_remote_frame) for m in msgs) == n_data
    ids = {m.arbitration_id for m in msgs if not m.is_error_frame}
    scan = scan_frames(path, ids)
    assert scan.n_frames == n_data
    with pytest.raises(ReaderError, match=r"no frame of message SPEED \(id 0xB4\)") as ei:
        decode_log(path, PRIUS, "SPEED", "SPEED")
    assert "ids present include" in str(ei.value)


def test_unknown_suffix_is_a_clear_error(tmp_path):
    p = tmp_path / "x.mf4"
    p.write_text("x")
    with pytest.raises(ReaderError, match=r"suffix '.mf4'.*\.blf"):
        decode_log(p, PRIUS, "SPEED", "SPEED")
    with pytest.raises(ReaderError, match="unknown CAN log format"):
        can_format_of(p, "mf4")


def test_registry_suffixes_match_the_python_can_readers():
    assert set(CAN_READERS) == {"candump", "asc", "blf", "trc"}


# --------------------------------------------------------------------------- damaged files

def _cut_inside_a_record(data: bytes, frac: float, into: int) -> bytes:
    i = data.index(b"\n", int(len(data) * frac))
    return data[: i + 1 + into]


SOURCES_FOR_DAMAGE = {
    ".log": (SAMPLE / "cmap_4033363_3_2007-08-22_prius.log", 5),     # cut inside the timestamp
    ".asc": (SAMPLE / "cmap_4033363_3_2007-08-22_prius.asc", 40),    # cut inside the data bytes
    ".trc": (SAMPLE / "cmap_4033363_3_2007-08-22_prius.trc", 30),    # cut before the data bytes
}


@pytest.mark.parametrize("suffix", sorted(SOURCES_FOR_DAMAGE))
def test_truncated_text_logs_raise_unless_allowed(tmp_path, suffix):
    src, into = SOURCES_FOR_DAMAGE[suffix]
    p = tmp_path / f"cut{suffix}"
    p.write_bytes(_cut_inside_a_record(src.read_bytes(), 0.5, into))
    with pytest.raises(ReaderError, match="truncated") as ei:
        decode_log(p, PRIUS, "SPEED", "SPEED")
    assert str(p) in str(ei.value)
    tr = decode_log(p, PRIUS, "SPEED", "SPEED", allow_truncated=True)
    assert len(tr) > 100 and any("truncated" in n or "cut off" in n for n in tr.notes)


def test_truncated_blf_raises_unless_allowed(tmp_path):
    data = (SAMPLE / "cmap_4033363_3_2007-08-22_prius.blf").read_bytes()
    p = tmp_path / "cut.blf"
    p.write_bytes(data[: len(data) // 2])
    with pytest.raises(ReaderError, match="truncated"):
        decode_log(p, PRIUS, "SPEED", "SPEED")
    tr = decode_log(p, PRIUS, "SPEED", "SPEED", allow_truncated=True)
    assert 100 < len(tr) < 9751


@needs_shared
def test_truncated_libpanda_csv_raises(tmp_path):
    data = (LOGS / "can_to_ros_rav4_CAN_Message_.csv").read_bytes()
    p = tmp_path / "cut.csv"
    p.write_bytes(_cut_inside_a_record(data, 0.5, 12))
    with pytest.raises(ReaderError, match="truncated"):
        decode_log(p, PRIUS, "SPEED", "SPEED")


@pytest.mark.parametrize("suffix", [".log", ".asc", ".blf", ".trc", ".csv"])
def test_zero_length_files_raise(tmp_path, suffix):
    p = tmp_path / f"empty{suffix}"
    p.write_bytes(b"")
    with pytest.raises(ReaderError, match="empty"):
        decode_log(p, PRIUS, "SPEED", "SPEED")


@pytest.mark.parametrize("suffix", [".log", ".asc", ".blf", ".trc", ".csv"])
def test_garbage_files_raise(tmp_path, suffix):
    rng = np.random.default_rng(7)
    p = tmp_path / f"garbage{suffix}"
    p.write_bytes(rng.integers(0, 256, 5000, dtype=np.uint8).tobytes())
    with pytest.raises(ReaderError) as ei:
        decode_log(p, PRIUS, "SPEED", "SPEED")
    assert str(p) in str(ei.value)
    assert isinstance(pickle.loads(pickle.dumps(ei.value)), IngestError)


@pytest.mark.parametrize("suffix, match", [(".log", "could not read record 1"), (".trc", "could not read record 1"),
                                           (".asc", "no CAN data frames"), (".blf", "cannot read this blf"),
                                           (".csv", "not a libpanda CAN CSV")])
def test_text_that_is_not_a_can_log_raises(tmp_path, suffix, match):
    p = tmp_path / f"words{suffix}"
    p.write_text("hello world\nthis is not a CAN log\n")
    with pytest.raises(ReaderError, match=match):
        decode_log(p, PRIUS, "SPEED", "SPEED")


def test_dbc_without_the_signal_raises(tmp_path):
    log = SAMPLE / "cmap_4033363_3_2007-08-22_prius.log"
    dbc = tmp_path / "nospeed.dbc"
    text = PRIUS.read_text().replace(' SG_ SPEED : 47|16@0+ (0.0062,0) [0|115] "mph" XXX\n', "")
    dbc.write_text(text)
    with pytest.raises(ReaderError, match="has no signal 'SPEED'"):
        decode_log(log, dbc, "SPEED", "SPEED")
    prof = profile_from_dict({"format": "can", "speed": {"dbc": str(dbc), "frame_id": 0xB4, "signal": "SPEED"}})
    with pytest.raises(IngestError, match="fix speed.signal"):
        read(log, prof)
