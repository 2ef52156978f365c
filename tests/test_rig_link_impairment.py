"""The impaired rig link on the simulated clock (issue 26): what it measures, what the rig and the
client do with late and lost packets, that the UDP link gives the in-process numbers, and the study."""

from __future__ import annotations

import json

import numpy as np
import pyarrow.parquet as pq
import pytest

from equicycle.cli.app import main
from equicycle.errors import InputError
from tasks.cycles import Cycle, library_cycle, write_cycle
from tasks.rig.impair import (
    BurstLoss,
    DirectionImpairment,
    ImpairedLink,
    LinkImpairment,
    Schedule,
    impairment_from_options,
    parse_fraction,
    parse_time_s,
    symmetric,
)
from tasks.rig.params import RigParams
from tasks.rig.runner import rig_metrics, run_on_rig
from tasks.rig.simulated import SimulatedRig
from tasks.vehicle import load_vehicle

VEH = load_vehicle("paper-d")
NEDC = library_cycle("nedc-1220")


def _first(seconds: int) -> Cycle:
    return Cycle(f"nedc-1220-first-{seconds}-s", NEDC.speed_mps[:seconds], 1.0)


def _params(imp: LinkImpairment | None = None, driver: str = "none", **link) -> RigParams:
    link = dict(link)
    if imp is not None:
        link["impairment"] = imp.model_dump(mode="json")
    return RigParams().with_(link=link, driver={"delay_compensation": driver})


def _same(a, b) -> bool:
    return all(np.array_equal(a.trace[k], b.trace[k]) for k in a.trace)


# ------------------------------------------------------------------------------------------- options
def test_times_and_fractions_read_with_their_units():
    assert parse_time_s("20ms", "--x") == pytest.approx(0.02)
    assert parse_time_s("0.5s", "--x") == 0.5 and parse_time_s("250us", "--x") == pytest.approx(250e-6)
    assert parse_time_s("0.02", "--x") == 0.02  # no unit: seconds
    assert parse_fraction("1%", "--x") == pytest.approx(0.01) and parse_fraction("0.05", "--x") == 0.05
    for bad in ("20 parsecs", "-1ms", ""):
        with pytest.raises(InputError):
            parse_time_s(bad, "--x")


def test_link_options_set_each_direction():
    imp = impairment_from_options(delay="up=20ms,down=5ms", jitter="2ms", loss="1%", burst="1%:25%", seed=7,
                                  late_command="drop:100ms")
    assert imp.up.delay_s == pytest.approx(0.02) and imp.down.delay_s == pytest.approx(0.005)
    assert imp.up.jitter_s == imp.down.jitter_s == pytest.approx(0.002)
    assert imp.up.burst == BurstLoss(p=0.01, r=0.25) and imp.seed == 7
    assert imp.late_command == "drop" and imp.max_command_age_s == pytest.approx(0.1)
    assert impairment_from_options() is None


# ------------------------------------------------------------------------------------------- the draws
def test_gilbert_elliott_loss_has_its_stationary_rate_and_mean_burst_length():
    n = 200_000
    d = DirectionImpairment(burst=BurstLoss(p=0.01, r=0.2))
    s = Schedule(d, np.arange(n, dtype=np.int64) * 10_000_000, 10_000_000, np.random.default_rng(5))
    lost = s.first < 0
    assert lost.mean() == pytest.approx(0.01 / 0.21, abs=0.005)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], lost.astype(np.int8), [0]])))
    bursts = edges[1::2] - edges[::2]
    assert bursts.mean() == pytest.approx(1 / 0.2, rel=0.1)  # mean burst 1/r packets
    b = DirectionImpairment(loss=0.047)  # Bernoulli: bursts of mean 1/(1 − p)
    s2 = Schedule(b, np.arange(n, dtype=np.int64) * 10_000_000, 10_000_000, np.random.default_rng(5))
    assert (s2.first < 0).mean() == pytest.approx(0.047, abs=0.003)


@pytest.mark.parametrize("dist", ["normal", "uniform"])
def test_jitter_has_the_stated_distribution_and_standard_deviation(dist):
    n = 100_000
    d = DirectionImpairment(delay_s=0.05, jitter_s=0.005, jitter_dist=dist)
    s = Schedule(d, np.zeros(n, dtype=np.int64), 10_000_000, np.random.default_rng(1))
    x = s.first / 1e6  # ms
    assert x.mean() == pytest.approx(50.0, abs=0.1) and x.std() == pytest.approx(5.0, rel=0.03)
    if dist == "uniform":  # bounded at ±√3 σ
        assert x.min() >= 50 - 5 * np.sqrt(3) - 1e-6 and x.max() <= 50 + 5 * np.sqrt(3) + 1e-6
    else:
        assert x.min() < 50 - 5 * 3.5  # the normal's tails


# ------------------------------------------------------------------------------------------- the runs
def test_a_zero_impairment_and_the_smith_driver_without_delay_give_the_unimpaired_run_bit_for_bit():
    c = _first(120)
    base = run_on_rig(c, VEH, rig_params=RigParams())
    assert _same(base, run_on_rig(c, VEH, rig_params=_params(symmetric(0.0))))
    assert _same(base, run_on_rig(c, VEH, rig_params=_params(None, "smith")))
    assert _same(base, run_on_rig(c, VEH, rig_params=_params(symmetric(0.0), "smith")))


def test_50_ms_and_5_pct_loss_completes_and_measures_its_delay_and_loss_per_packet():
    """Issue 26 acceptance: ≥ 10⁴ packets; measured delay within 1 ms of the set one, loss within ±1 pp,
    from the packets' own time stamps (the per-packet table), with jitter as well."""
    c = _first(300)  # 29,900 packets each way
    for imp in (symmetric(0.05, 0.05, seed=3), symmetric(0.05, 0.05, jitter_s=0.005, seed=4)):
        run = run_on_rig(c, VEH, rig_params=_params(imp))
        assert run.completed, run.reason
        li = run.link["impairment"]
        pk = run.packets()
        for direction, key in ((0, "up"), (1, "down")):
            m = li[key]
            assert m["packets"] >= 10_000
            assert abs(m["delay_mean_ms"] - 50.0) <= 1.0 and abs(100 * m["loss_measured"] - 5.0) <= 1.0
            sel = (pk["direction"] == direction) & (pk["copy"] == 0)
            delays = pk["delay_ms"][sel]
            arrived = ~np.isnan(delays)
            assert np.nanmean(delays) == pytest.approx(m["delay_mean_ms"], abs=1e-6)
            lost = np.count_nonzero(pk["fate"][sel] == "lost")
            assert lost == m["lost"] and arrived.sum() + lost + m["in_flight_at_end"] == sel.sum()
        assert li["settings"]["up"]["delay_s"] == 0.05  # the run records what it ran under
        assert rig_metrics(run)["valid"]


def test_the_udp_link_gives_the_in_process_run_with_the_same_impairment():
    """The impairment acts on the simulated clock: over the real socket to a rig server the trace is the
    embedded rig's, bit for bit, and the transport itself saw no fault."""
    from tasks.rig.udp import RigServer

    c = _first(60)
    p = _params(symmetric(0.02, 0.05, jitter_s=0.004, seed=9, reorder=0.01, duplicate=0.01), "smith",
                max_rtt_s=2.0, silent_s=3.0, reply_timeout_s=0.25)
    with RigServer() as srv:
        udp = run_on_rig(c, VEH, rig=srv.url, rig_params=p)
    sim = run_on_rig(c, VEH, rig_params=p)
    assert udp.completed and sim.completed and _same(udp, sim)
    assert udp.link["packets"] == 5900 + 2 and udp.link["drops"] == 0  # the rig runs its lead (20 ms: 2 steps) ahead
    assert udp.link["drops"] == 0 and udp.link["fault"] is None
    assert udp.link["impairment"]["up"] == sim.link["impairment"]["up"]


def test_a_silence_beyond_silent_s_aborts_the_run_as_incomplete_at_both_ends():
    c = _first(60)
    up_out = LinkImpairment(up=DirectionImpairment(outage_at_s=20.0, outage_s=1.0))
    run = run_on_rig(c, VEH, rig_params=_params(up_out))
    assert not run.completed and "the rig received no command" in run.reason
    assert 20.4 <= run.t_s[-1] <= 20.6  # aborted at the stated silence (0.5 s), not later, no hang
    down_out = LinkImpairment(down=DirectionImpairment(outage_at_s=20.0, outage_s=1.0))
    run = run_on_rig(c, VEH, rig_params=_params(down_out))
    assert not run.completed and "the client received no state" in run.reason
    assert not rig_metrics(run)["valid"]


def test_a_short_outage_is_ridden_through_with_the_last_command_and_state_held():
    c = _first(60)
    imp = LinkImpairment(up=DirectionImpairment(outage_at_s=20.0, outage_s=0.3),
                         down=DirectionImpairment(outage_at_s=30.0, outage_s=0.3))
    run = run_on_rig(c, VEH, rig_params=_params(imp))
    assert run.completed, run.reason
    held = (run.t_s > 20.0) & (run.t_s <= 20.3)  # no command arrived: the rig held the last one
    assert np.unique(run.trace["accel_pedal"][held]).size == 1
    assert np.unique(run.trace["brake_pedal"][held]).size == 1
    li = run.link["impairment"]
    assert li["held_ticks"] == 30  # 0.3 s of states lost: the driver held the last one 30 ticks
    assert li["up"]["lost"] == 30 and li["down"]["lost"] == 30


def test_a_late_command_is_applied_on_arrival_or_dropped_by_the_stated_policy_and_a_stale_one_is_dropped():
    c = _first(60)
    base = dict(delay_s=0.03, reorder=0.1, reorder_hold_s=0.04)
    apply = run_on_rig(c, VEH, rig_params=_params(LinkImpairment(seed=2, up=DirectionImpairment(**base))))
    up = apply.link["impairment"]["up"]
    assert apply.completed and up["stale_dropped"] > 0 and up["late_dropped"] == 0
    pk = apply.packets()
    fates = pk["fate"][(pk["direction"] == 0) & (pk["copy"] == 0)]
    assert {"applied", "stale"} <= set(fates)
    drop = run_on_rig(c, VEH, rig_params=_params(LinkImpairment(seed=2, up=DirectionImpairment(**base),
                                                                late_command="drop", max_command_age_s=0.05)))
    up = drop.link["impairment"]["up"]
    assert drop.completed and up["late_dropped"] > 0
    pk = drop.packets()
    sel = (pk["direction"] == 0) & (pk["fate"] == "late-dropped")
    assert (pk["delay_ms"][sel] > 50.0).all()  # only commands older than the age limit are dropped


def test_duplicates_and_reordered_states_are_counted_and_never_used_twice():
    c = _first(60)
    imp = LinkImpairment(seed=4, down=DirectionImpairment(delay_s=0.02, jitter_s=0.012, duplicate=0.05))
    run = run_on_rig(c, VEH, rig_params=_params(imp))
    dn = run.link["impairment"]["down"]
    assert run.completed and dn["duplicates_sent"] > 200 and dn["duplicates_dropped"] > 0
    assert dn["reordered_dropped"] > 0 and dn["arrived_out_of_order"] > 0


def test_the_rig_and_the_client_share_one_clock_and_do_not_drift():
    rig = SimulatedRig()
    link = ImpairedLink(rig, symmetric(0.05, 0.01, jitter_s=0.01, seed=1), silent_s=0.5)
    p = _params(symmetric(0.05, 0.01, jitter_s=0.01, seed=1))
    n = 5900
    link.open(VEH, p, n)
    for _ in range(n):
        link.step(0.0, 0.3)
    assert link.k == n and link.rig_k == n + link.lead and link.lead == 5
    assert rig.last[0] == pytest.approx((n + link.lead) / 100.0, abs=1e-9)  # the rig's own clock
    assert link.rig_state[0] == pytest.approx(n / 100.0, abs=1e-9)  # the driver's tick
    assert link.state_age >= 0 and link.states[link.seen_seq[n]][0] <= link.rig_state[0] + link.lead / 100.0


def test_the_smith_driver_buys_delay_where_the_pi_driver_fails():
    c = _first(400)
    pi = rig_metrics(run_on_rig(c, VEH, rig_params=_params(symmetric(0.1))))
    sm = rig_metrics(run_on_rig(c, VEH, rig_params=_params(symmetric(0.1), "smith")))
    assert pi["valid"] and sm["valid"]
    assert sm["j2951"]["iwr"] < pi["j2951"]["iwr"] / 2 and sm["j2951"]["rmsse_kmh"] < pi["j2951"]["rmsse_kmh"]


def test_the_same_seed_gives_the_same_run_and_another_seed_another():
    c = _first(60)
    a = run_on_rig(c, VEH, rig_params=_params(symmetric(0.02, 0.05, seed=11)))
    b = run_on_rig(c, VEH, rig_params=_params(symmetric(0.02, 0.05, seed=11)))
    d = run_on_rig(c, VEH, rig_params=_params(symmetric(0.02, 0.05, seed=12)))
    assert _same(a, b) and not _same(a, d)
    assert a.link["impairment"] == b.link["impairment"]


# ------------------------------------------------------------------------------------------- rig run
def test_rig_run_with_link_options_records_the_impairment_and_every_packet(tmp_path, capsys):
    c = write_cycle(_first(120), tmp_path / "short.parquet")
    code = main(["rig", "run", str(c), "--no-store", "--out", str(tmp_path / "rig"), "--link-delay", "50ms",
                 "--link-loss", "5%", "--link-jitter", "5ms", "--link-seed", "3", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code in (0, None) and out["completed"]
    imp = out["link"]["impairment"]
    assert imp["settings"]["up"]["delay_s"] == 0.05 and imp["settings"]["seed"] == 3
    t = pq.read_table(out["packets"])
    assert t.num_rows >= 2 * 11_900 and set(t.column("direction").to_pylist()) == {0, 1}
    assert {"t_send_s", "t_arrive_s", "delay_ms", "fate"} <= set(t.column_names)


# ------------------------------------------------------------------------------------------- the study
def _tiny(tmp_path):
    return [str(write_cycle(_first(90), tmp_path / "a.parquet"))]


def test_the_study_table_is_the_same_for_the_same_seed_on_any_number_of_workers(tmp_path):
    from tasks.studies.link import link_study

    kw = dict(cycles=_tiny(tmp_path), delays_ms=(0.0, 20.0), losses_pct=(0.0, 5.0), seeds=(0, 1),
              drivers=("none", "smith"))
    a = link_study(**kw, workers=1)
    b = link_study(**kw, workers=2)

    def strip(rows):
        return [{k: v for k, v in r.items() if k not in ("wall_s", "cpu_s")} for r in rows]

    assert strip(a.rows) == strip(b.rows) and a.points == b.points and a.acceptable == b.acceptable
    # a point without a random element runs once for all seeds; with loss, once per seed
    assert len([r for r in a.rows if not r["probe"]]) == 2 * (1 + 2 * 1 + 2 * 2)
    pb = a.paper_b
    assert len(pb) == 2 and all(r["equal_within_noise"] for r in pb)  # paper B's regime = unimpaired


def test_study_link_json_gives_the_table(tmp_path, capsys):
    code = main(["study", "link", "--cycles", _tiny(tmp_path)[0], "--delays", "0,100", "--losses", "0,5",
                 "--seeds", "0", "--drivers", "none", "--workers", "1", "--out", str(tmp_path / "s"), "--json"])
    d = json.loads(capsys.readouterr().out)
    assert code in (0, None)
    assert {"points", "acceptable", "paper_b", "summary", "limits", "rows"} <= set(d)
    assert len([p for p in d["points"] if not p["probe"]]) == 1 + 2 * 2 and d["paper_b"][0]["delay_ms"] == 0.22
    p = d["points"][1]
    assert {"rmsse_kmh", "er", "dr", "eer", "ascr", "iwr", "tolerance_violations", "fuel_l_per_100km", "energy_mj",
            "completed", "acceptable"} <= set(p)
    assert "ECE Regulation No. 83" in d["limits"]["trace_band"]["source"] and "2017/1151" in d["limits"]["iwr_pct"]["source"]
    assert (tmp_path / "s" / "link.png").is_file() and (tmp_path / "s" / "link.html").is_file()


# ------------------------------------------------------------------------------------------- orders
def test_an_orders_impairment_reaches_the_rig_parameters_of_its_runs():
    from tasks.order.model import validate_order

    order = {"order_id": "imp", "category": "urban", "targets": {"reference": "nedc-1220"}, "n_cycles": 1,
             "duration_s": 600,
             "rig": {"target": "simulated", "params": {"link": {"silent_s": 0.8}},
                     "impairment": {"seed": 5, "up": {"delay_s": 0.05, "loss": 0.05}}}}
    o = validate_order(order)
    p = RigParams.model_validate(o.rig.rig_params())
    assert p.link.silent_s == 0.8 and p.link.impairment.seed == 5 and p.link.impairment.up.loss == 0.05
    assert p.link.impairment.down.delay_s == 0.0


def test_a_long_delay_is_not_taken_for_silence():
    """Each end's silence clock starts when its first packet is due: 400 ms each way (an 800 ms round trip,
    above link.silent_s = 0.5 s) completes."""
    run = run_on_rig(_first(30), VEH, rig_params=_params(symmetric(0.4)))
    assert run.completed, run.reason
    assert run.link["impairment"]["up"]["delay_mean_ms"] == pytest.approx(400.0)


def test_the_rig_steps_result_of_an_impaired_run_is_picklable_with_its_packets_on_disk(tmp_path):
    """Prefect and Dask move the rig task's result between processes."""
    import pickle

    from tasks.rig.step import drive_and_record

    res = drive_and_record(_first(30), VEH, "simulated", _params(symmetric(0.02, 0.05, seed=1)),
                           trace=tmp_path / "t.parquet")
    back = pickle.loads(pickle.dumps(res))
    assert back.metrics["link"]["impairment"]["up"]["packets"] == 2900
    assert pq.read_table(res.metrics["packets"]).num_rows >= 2 * 2900 * 0.9


def test_a_delay_never_probed_beyond_reads_at_least_not_at():
    """`study link --quick`: Smith at 5 % loss showed "200 ms" with "fails at" blank (issue 36)."""
    from tasks.studies.link import delay_text, summary_sentences

    assert delay_text(200.0, None) == "≥ 200 ms (largest tried)"
    assert delay_text(50.0, 100.0) == "50 ms" and delay_text(None, 0.0) == "none (fails at 0 ms)"
    d = {"summary": {"smith": {"0": {"acceptable_delay_ms": 800.0, "first_failing_delay_ms": 1600.0},
                               "5": {"acceptable_delay_ms": 200.0, "first_failing_delay_ms": None}}}}
    (s,) = summary_sentences(d)
    assert s == ("the Smith-predictor driver: acceptable one-way delay loss 0 %: 800 ms (fails at 1600 ms); "
                 "loss 5 %: ≥ 200 ms (largest tried)")
