"""Paper B's rows: a 200 Hz UDP echo of paper B's packet between two processes on loopback (with what each
tail fix bought), the rig's own lock-step link, and the paper's Table 4, §3.1 and §4 beside them."""

from __future__ import annotations

from typing import Any

import numpy as np

import tasks.reproduce.figures as F
import tasks.reproduce.quotes as Q
from tasks.reproduce.row import OURS, PAPER_D_VEHICLE, Context, Row, _num

#: paper B Table 4 and §3.1 as printed
PAPER_B = {"min_ms": "0.20", "median_ms": "0.22", "p999_ms": "0.27", "max_ms": "2.17", "spikes": "18",
           "drops": "0 (none)", "reorders": "0"}
#: paper B §3.1: "a complete simulation loop is 5 ms" [ms]
LOOP_MS = 5.0
KEYS = (("min_ms", "min [ms]"), ("median_ms", "median [ms]"), ("p999_ms", "99.9 % [ms]"), ("max_ms", "max [ms]"),
        ("spikes", "spikes > 0.5 ms"), ("drops", "drops"), ("reorders", "reorders"))


def paper_b(quick: bool, ctx: Context) -> list[Row]:
    """The echo's rows, what each change bought, the loop-time verdict, the lock-step link's rows, Fig. 8."""
    from tasks.reproduce.echo import PACKET_BYTES, echo_study

    n_each, n_final = (300, 1200) if quick else (2000, 10000)
    variants, rtts = echo_study(n_each, n_final, blocks=3 if quick else 5)
    final = variants[-1]
    fd = final.to_dict()
    where = (f"two processes on loopback of a shared 2-core machine, {PACKET_BYTES}-byte packets as paper B's "
             f"Table 3 (paper: 10⁶ packets over the lab's fibre); {final.variant}")
    rows = [_stat_row(f"UDP echo at 200 Hz ({final.packets} packets)", k, label, fd[k], final.packets, where)
            for k, label in KEYS]
    rows += [_packet_row(PACKET_BYTES), _loop_row(final.max_ms, final.packets, "the echo"), _tail_row(quick, variants)]
    ctx.notes["echo"] = [v.to_dict() for v in variants]
    series = [(rtts, "echo 200 Hz")]
    lock = _lockstep(quick)
    if lock is not None:
        a, drops, reordered = lock
        rows += _lockstep_rows(a, drops, reordered)
        series.append((a, "rig lock-step"))
    ctx.figures["B8"] = (F.png(F.rtt_series, series), "Paper B Fig. 8: the round-trip time of every packet on "
                         "loopback, the 200 Hz echo and the rig's lock-step link (dashed: 0.5 ms).")
    return rows


def _stat_row(item: str, key: str, label: str, ours: Any, n: int, why: str) -> Row:
    """One statistic beside paper B's Table 4 (spikes also per 10⁶ packets, the paper's count)."""
    if key.endswith("_ms"):
        txt = _num(ours)
    elif key == "spikes":
        txt = f"{ours} of {n} ({ours / max(n, 1) * 1e6:,.0f} per 10⁶)"
    else:
        txt = f"{ours} of {n}"
    return Row("B", item, label, PAPER_B[key] + (" of 10⁶" if key == "spikes" else ""), str(Q.B_TABLE4[key]), txt,
               "—", "measured", why, "measured")


def _packet_row(n_bytes: int) -> Row:
    return Row("B", "Table 3 packet", "bytes per packet", "320 (2 time_t, 2 suseconds_t, a long, float data[70])",
               str(Q.B_PACKET), n_bytes, "—", "measured", "ours sends the paper's size: a sequence number and the "
               "send time in the first 16 bytes, zeros after (the size is what loads the link)", "measured")


def _loop_row(max_ms: float, n: int, what: str) -> Row:
    """Paper B §4's verdict, judged on this machine: the largest round trip under the 5-ms simulation loop."""
    return Row("B", f"§4 conclusion, {what}", "max round trip < simulation loop (5 ms)", "holds (2.17 < 5 ms)",
               Q.B_LOOP.plus(f'{Q.B_LOOP_MS}'), f"{max_ms:.2f} ms over {n} packets", "< 5 ms", "qualitative",
               "a shared 2-core machine: another process can hold the CPU for longer than one loop, which a "
               "dedicated fibre link with prioritised programs did not see", "holds" if max_ms < LOOP_MS else
               "does not hold")


def _tail_row(quick: bool, variants: list[Any]) -> Row:
    gain = "; ".join(f"{v.variant}: median {v.median_ms:.3f}, 99.9 % {v.p999_ms:.3f}, max {v.max_ms:.2f} ms, "
                     f"{v.spikes} spikes of {v.packets}" for v in variants)
    return Row("B", "UDP echo: the Python tail", "what each change bought", "—", OURS, gain, "—", "measured",
               "each variant adds one change to the one before (gc off during the run; preallocated buffers and "
               "recv_into; 1 ns timer slack); each has its own server process and the variants run interleaved "
               f"in {3 if quick else 5} rounds so the shared machine's load falls on all alike (see the page's "
               "load line); the differences are within what the load moves from run to run unless they repeat",
               "measured")


def _lockstep_rows(a: np.ndarray, drops: int, reordered: int) -> list[Row]:
    from tasks.reproduce.echo import stats

    st = stats(a)
    why = ("the rig's own lock-step exchange (tasks.rig.udp client/server) driving NEDC at 100 Hz on loopback: each "
           "step waits for the reply, so it is not the paper's free-running echo")
    rows = [_stat_row(f"rig lock-step link ({a.size} packets)", k, label,
                      st.get(k, {"drops": drops, "reorders": reordered}.get(k)), a.size, why) for k, label in KEYS]
    return rows + [_loop_row(st["max_ms"], a.size, "the rig's lock-step link")]


def _lockstep(quick: bool) -> tuple[np.ndarray, int, int] | None:
    from tasks.cycles import Cycle, library_cycle
    from tasks.rig.base import drive
    from tasks.rig.params import RigParams
    from tasks.rig.udp import RigServer, UdpRig
    from tasks.vehicle import load_vehicle

    want = 2_000 if quick else 30_000
    rtts: list[float] = []
    drops = reordered = 0
    params = RigParams().with_(link={"max_rtt_s": 1.0, "silent_s": 3.0, "reply_timeout_s": 0.25})
    cycle, veh = library_cycle("nedc-1220"), load_vehicle(PAPER_D_VEHICLE)
    cycle = Cycle("nedc-1220-first-20-s" if quick else "nedc-1220-first-300-s",
                  cycle.speed_mps[:20 if quick else 300], cycle.dt_s)
    with RigServer() as srv:
        while len(rtts) < want:
            link = UdpRig(srv.host, srv.port)
            run = drive(link, cycle, veh, params)
            rtts += (np.asarray(link.rtt, dtype=float) / 1e6).tolist()  # ns → ms
            drops += int((run.link or {}).get("drops") or 0)
            reordered += int((run.link or {}).get("reordered") or 0)
            if not run.completed:
                break
    a = np.asarray(rtts)
    return (a, drops, reordered) if a.size else None
