"""Paper B's echo (tasks/reproduce/echo.py): a real server process on loopback, every packet accounted for."""

from __future__ import annotations

import numpy as np

from tasks.reproduce.echo import SPIKE_MS, VARIANTS, echo, echo_study, stats


def test_echo_round_trips_are_measured_and_counted():
    res, rtt = echo(60, rate_hz=1000.0)
    assert res.packets == 60 and res.drops == 0 and res.reorders == 0
    assert rtt.size == 60 and np.all(rtt > 0)
    assert res.min_ms <= res.median_ms <= res.p999_ms <= res.max_ms
    assert res.spikes == int((rtt > SPIKE_MS).sum())


def test_the_study_runs_every_variant_interleaved():
    out, final = echo_study(20, 40, blocks=2, rate_hz=1000.0)
    assert [(r.gc_off, r.prealloc, r.slack) for r in out] == list(VARIANTS)
    assert [r.packets for r in out] == [20, 20, 20, 40] and final.size == 40
    assert all(r.drops == 0 for r in out)
    s = stats(np.array([0.1, 0.2, 0.6, 0.3]))
    assert s["spikes"] == 1 and s["max_ms"] == 0.6 and s["packets"] == 4


def test_the_packet_is_paper_bs_table_3():
    """Paper B Table 3: two time_t, two suseconds_t, a long and float data[70] — 320 bytes on 64-bit Linux."""
    import ctypes

    from tasks.reproduce.echo import PACKET_BYTES

    assert PACKET_BYTES == 320 == 4 * ctypes.sizeof(ctypes.c_long) + ctypes.sizeof(ctypes.c_long) + 70 * 4
