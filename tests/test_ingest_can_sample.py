"""The derived CAN sample (data/sample/can) round-trips to the CMAP trip it was encoded from,
and python-can-written logs of any speed trace decode back to it (hypothesis)."""

from __future__ import annotations

from pathlib import Path

import can
import cantools
import numpy as np
import pandas as pd
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tasks.ingest.profile import profile_from_dict
from tasks.ingest.readers import read_source
from tasks.ingest.readers.can import decode_log

SAMPLE = Path(__file__).resolve().parents[1] / "data" / "sample" / "can"
DBC = SAMPLE / "opendbc_toyota_prius_2010_pt.dbc"
STEM = "cmap_4033363_3_2007-08-22_prius"
HALF_BIT_MPS = 0.0062 * 0.44704 / 2


@pytest.mark.parametrize("suffix, hz", [(".log", 50), (".blf", 50), (".asc", 20), (".trc", 20)])
def test_derived_sample_round_trips_to_the_cmap_trip(suffix, hz):
    ref = pd.read_csv(SAMPLE / "cmap_trip.csv")
    prof = profile_from_dict({"format": "can", "speed": {"dbc": DBC.name, "message": "SPEED", "signal": "SPEED"}},
                             base_dir=SAMPLE)
    fmt, tr = read_source(SAMPLE / f"{STEM}{suffix}", prof)
    assert fmt == "can" and tr.epoch
    assert tr.start_time.isoformat() == "2007-08-22T16:51:44+00:00"
    assert tr.raw_rate_hz == pytest.approx(hz)
    t = tr.t_s - tr.t_s[0]
    assert t[-1] == pytest.approx(ref.t_s.iloc[-1])
    at_1hz = np.interp(ref.t_s, t, tr.speed_mps)
    np.testing.assert_allclose(at_1hz, ref.speed_mps, atol=HALF_BIT_MPS + 1e-9)
    assert ref.speed_mps.max() * 3.6 == pytest.approx(66.8 * 1.609344, abs=0.1)


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(v=st.lists(st.floats(0, 50, allow_nan=False), min_size=2, max_size=40),
       writer=st.sampled_from([(".log", can.CanutilsLogWriter), (".blf", can.BLFWriter), (".trc", can.TRCWriter),
                               (".asc", can.ASCWriter)]))
def test_any_speed_trace_written_by_python_can_decodes_back(tmp_path, v, writer):
    db = cantools.database.load_file(DBC)
    msg = db.get_message_by_name("SPEED")
    suffix, cls = writer
    p = tmp_path / f"trace{suffix}"
    t0 = 1.6e9
    with cls(p) as w:
        for i, vi in enumerate(v):
            w.on_message_received(can.Message(timestamp=t0 + 0.1 * i, arbitration_id=msg.frame_id, is_extended_id=False,
                                              data=msg.encode({"SPEED": vi / 0.44704, "ENCODER": 0, "CHECKSUM": 0})))
    tr = decode_log(p, DBC, 0xB4, "SPEED")
    assert len(tr) == len(v)
    np.testing.assert_allclose(tr.speed_mps, v, atol=HALF_BIT_MPS + 1e-9)
    np.testing.assert_allclose(tr.t_s - tr.t_s[0], 0.1 * np.arange(len(v)), atol=2e-3)


def test_sample_profile_file_reads_every_derived_log():
    from tasks.ingest.profile import load_profile

    prof = load_profile(SAMPLE / "profile.yaml")
    lengths = {s: len(read_source(SAMPLE / f"{STEM}{s}", prof)[1]) for s in (".log", ".blf", ".asc", ".trc")}
    assert lengths == {".log": 9751, ".blf": 9751, ".asc": 3901, ".trc": 3901}


@pytest.mark.parametrize("tz", ["America/Chicago", "Asia/Tokyo"])
def test_times_do_not_depend_on_the_readers_time_zone(monkeypatch, tz):
    import time

    ref = {s: decode_log(SAMPLE / f"{STEM}{s}", DBC, "SPEED", "SPEED").t_s[0] for s in (".asc", ".trc", ".blf")}
    monkeypatch.setenv("TZ", tz)
    time.tzset()
    try:
        for s, t0 in ref.items():
            assert decode_log(SAMPLE / f"{STEM}{s}", DBC, "SPEED", "SPEED").t_s[0] == t0 == 1187801504.0
    finally:
        monkeypatch.undo()
        time.tzset()


EXTRA_DBC = '''VERSION ""

NS_ :

BS_:

BU_: XXX

BO_ 180 SPEED: 8 XXX
 SG_ SPEED : 7|16@0+ (0.01,0) [0|300] "km/h" XXX

BO_ 800 ALTITUDE: 8 XXX
 SG_ ALT : 7|16@0+ (1,-500) [-500|9000] "ft" XXX
 SG_ FUEL : 23|16@0+ (0.01,0) [0|600] "kg/h" XXX
'''


def test_extra_channels_are_decoded_converted_and_put_on_the_speed_times(tmp_path):
    dbc = tmp_path / "extra.dbc"
    dbc.write_text(EXTRA_DBC)
    db = cantools.database.load_file(dbc)
    speed, alt = db.get_message_by_name("SPEED"), db.get_message_by_name("ALTITUDE")
    log = tmp_path / "x.log"
    with can.CanutilsLogWriter(log) as w:
        for i in range(101):  # speed at 10 Hz, altitude at 2 Hz rising 1 ft per 0.5 s
            t = 1.6e9 + 0.1 * i
            w.on_message_received(can.Message(timestamp=t, arbitration_id=180, is_extended_id=False,
                                              data=speed.encode({"SPEED": 36.0})))
            if i % 5 == 0:
                w.on_message_received(can.Message(timestamp=t, arbitration_id=800, is_extended_id=False,
                                                  data=alt.encode({"ALT": 100 + i // 5, "FUEL": 3.6})))
    prof = profile_from_dict({"format": "can", "speed": {"dbc": "extra.dbc", "message": "SPEED", "signal": "SPEED"},
                              "extras": {"elevation_m": {"message": "ALTITUDE", "signal": "ALT"},
                                         "fuel_rate_gps": {"message": 800, "signal": "FUEL"}}}, base_dir=tmp_path)
    _, tr = read_source(log, prof)
    np.testing.assert_allclose(tr.speed_mps, 10.0)
    t = tr.t_s - tr.t_s[0]
    np.testing.assert_allclose(tr.extras["elevation_m"], (100 + t / 0.5) * 0.3048, atol=1e-6)
    np.testing.assert_allclose(tr.extras["fuel_rate_gps"], 1.0)
    bad = profile_from_dict({"format": "can", "speed": {"dbc": "extra.dbc", "message": "SPEED", "signal": "SPEED"},
                             "extras": {"grade": {"message": "ALTITUDE", "signal": "ALT"}}}, base_dir=tmp_path)
    with pytest.raises(Exception, match="cannot be converted to 1 for grade"):
        read_source(log, bad)
