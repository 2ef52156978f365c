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
