"""The hub-dyno envelope (issue 29): rig file, clipping, per-run counts, pre-check, order refusal, figure."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from deltalake import write_deltalake

from equicycle.cli import main
from equicycle.errors import InputError, OrderError
from schemas.rig import RIG_RUNS_SCHEMA, RIG_TRACE_SCHEMA
from tasks.cycles import cycle_from_arrays, library_cycle
from tasks.rig.envelope import DynoGuard, Envelope, check_cycle, exceeded_limits
from tasks.rig.params import RigParams, load_rig_params
from tasks.rig.runner import rig_metrics, run_on_rig
from tasks.rig.store import read_runs, read_trace, run_row, store_run, table_uri
from tasks.vehicle import load_vehicle, power_w

VEH = load_vehicle("paper-d")


def p500_speeds() -> list[float]:
    """5 s idle, 0 → 40 m/s at 10 m/s² (> 500 kW at the wheels for paper-d), 20 s at 40 m/s, −1 m/s² to 0."""
    return [0.0] * 5 + [10.0, 20.0, 30.0, 40.0] + [40.0] * 20 + list(np.arange(39.0, 0.0, -1.0)) + [0.0] * 5


@pytest.fixture(scope="module")
def p500():
    v = p500_speeds()
    return cycle_from_arrays("p500", np.arange(len(v)), v)


def write_csv(cycle, path):
    path.write_text("t_s,speed_mps\n" + "\n".join(f"{t:g},{v:g}" for t, v in zip(cycle.t_s, cycle.speed_mps)))
    return path


# -- the rig file ----------------------------------------------------------------------------------
def test_defaults_are_paper_b_and_4wd_doubles_them():
    d = load_rig_params().dyno  # data/rigs/default.yaml
    assert (d.continuous_torque_nm, d.momentary_torque_nm, d.continuous_power_kw, d.momentary_power_kw,
            d.base_rpm, d.max_rpm, d.driven_axles) == (1180.0, 2200.0, 124.0, 230.0, 1000.0, 2100.0, 1)
    assert d == RigParams().dyno  # the YAML and the code defaults agree
    env = Envelope(d)
    assert env.limits_nm(500.0) == (1180.0, 2200.0)
    tc, tm = env.limits_nm(2000.0)
    assert tc == pytest.approx(124e3 / (2000 * math.pi / 30)) and tm == pytest.approx(230e3 / (2000 * math.pi / 30))
    assert Envelope(RigParams().with_(dyno={"driven_axles": 2}).dyno).describe()["continuous_total_kw"] == 248.0


@pytest.mark.parametrize("bad, words", [
    ({"momentary_torque_nm": 1000.0}, "momentary_torque_nm"),
    ({"base_rpm": 3000.0}, "base_rpm"),
    ({"continuous_power_kw": 200.0, "momentary_power_kw": 300.0}, "continuous_power_kw"),
    ({"driven_axles": 3}, "driven_axles"),
    ({"momentary_max_s": 0}, "momentary_max_s"),
    ({"torque": 1}, "dyno.torque"),
])
def test_bad_envelope_is_a_clear_error_naming_the_file_and_field(tmp_path, bad, words):
    import yaml

    f = tmp_path / "rig.yaml"
    f.write_text(yaml.safe_dump({"dyno": bad}))
    with pytest.raises(InputError) as e:
        load_rig_params(f)
    assert str(f) in str(e.value) and words in str(e.value)


def test_duty_rule_momentary_band_then_derate_to_continuous():
    g = DynoGuard(Envelope(RigParams().dyno), 0.1)
    zones = [g.apply(1500.0, 500.0)[1] for _ in range(100)]  # 10 s in the band: allowed
    assert set(zones) == {1} and g.first_beyond is None and g.longest_band_s == pytest.approx(10.0)
    t, z = g.apply(1500.0, 500.0)  # one step more: derated to the continuous limit
    assert (t, z) == (1180.0, 2) and g.first_beyond.why == "duty"
    assert g.apply(1000.0, 500.0) == (1000.0, 0)  # back inside: the band is free again
    assert g.apply(1500.0, 500.0) == (1500.0, 1)
    assert g.apply(-3000.0, 500.0) == (-2200.0, 2)  # motoring against the brakes is clipped too


# -- acceptance: the standard cycles fit, the 500 kW cycle does not ---------------------------------
@pytest.mark.parametrize("vehicle", ["paper-d", "passat-2009"])
@pytest.mark.parametrize("cycle", ["nedc", "ftp75", "wltc-3b"])
def test_standard_cycles_fit_the_continuous_envelope(cycle, vehicle):
    chk = check_cycle(library_cycle(cycle), load_vehicle(vehicle))
    assert chk.fits_continuous and chk.fits and chk.counts["outside_continuous_samples"] == 0
    # the road load needs at most ~75 % of the continuous torque, ~40 % of the continuous power
    assert 400.0 < chk.peaks["peak_axle_torque_nm"] < 900.0 and 30.0 < chk.peaks["peak_axle_power_kw"] < 50.0
    assert chk.peaks["min_axle_torque_nm"] > -1180.0


def test_the_500_kw_cycle_is_refused_by_rig_check_naming_the_first_sample(tmp_path, capsys, p500):
    assert power_w(VEH, p500.speed_mps, p500.dt_s).max() > 500e3
    chk = check_cycle(p500, VEH)
    assert not chk.fits and chk.beyond_samples == [5, 6, 7, 8]
    fb = chk.first_beyond
    assert fb["index"] == 5 and fb["t_s"] == 5.0 and fb["limit_nm"] == 2200.0
    assert fb["axle_torque_nm"] == pytest.approx((1600 * 10.0 + VEH.f_roll_n + VEH.k_air * 100.0) * 0.30)
    excess = f"{fb['excess_nm']:.0f} N m"
    code = main(["rig", "check", str(write_csv(p500, tmp_path / "p500.csv")), "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code == 4 and out["verdict"] == "does not fit" and out["first_beyond"]["index"] == 5
    assert "sample 5" in out["message"] and excess in out["message"]
    # a 4WD bench takes twice the torque and power: closer, but 500 kW still does not fit
    f4 = tmp_path / "4wd.yaml"
    f4.write_text("dyno:\n  driven_axles: 2\n")
    assert main(["rig", "check", str(tmp_path / "p500.csv"), "--rig-params", str(f4), "--json"]) == 4
    assert json.loads(capsys.readouterr().out)["first_beyond"]["excess_nm"] < fb["excess_nm"]
    assert main(["rig", "check", "nedc", "--vehicle", "passat-2009", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["verdict"] == "fits the continuous envelope"


def test_every_limit_exceeded_is_named_worst_first_with_its_figure_and_limit():
    """Hand-worked on paper B's envelope: 1000 N m at 1500 rpm is 157.1 kW, 2000 N m there 314.2 kW."""
    env = Envelope(load_rig_params(None).dyno)
    ex = exceeded_limits([1000.0, 1000.0, 2000.0], [500.0, 1500.0, 1500.0], env, dt_s=1.0)
    p_kw = 2000.0 * 1500.0 * math.pi / 30.0 / 1e3
    assert [e["limit"] for e in ex] == ["momentary power", "continuous power", "continuous torque"]
    assert [e["refuses"] for e in ex] == [True, False, False]
    assert ex[0]["figure"] == pytest.approx(p_kw) and ex[0]["limit_value"] == 230.0 and ex[0]["t_s"] == 2.0
    assert ex[1]["ratio"] == pytest.approx(p_kw / 124.0) and ex[2]["ratio"] == pytest.approx(2000.0 / 1180.0)
    assert ex[0]["sentence"] == "momentary power: 314 kW vs 230 kW per axle at t=2.0 s"
    # 11 s above the continuous envelope in a row: the duty rule (10 s), named as the assumption it is
    duty = exceeded_limits([1500.0] * 11, [500.0] * 11, env, dt_s=1.0)
    assert [e["limit"] for e in duty][0].startswith("duty rule") and duty[0]["figure"] == 11.0
    assert "ASSUMPTION" in duty[0]["sentence"] and duty[0]["limit_value"] == env.max_s


def test_rig_check_names_the_power_limit_not_only_the_duty_rule(tmp_path, capsys):
    """A cycle that needs ≈ 330 kW per axle: rig check says 330 kW vs 230 kW, then the duty rule."""
    t = np.arange(0.0, 60.0)
    v = np.interp(t, [0, 2, 14, 40, 50, 59], [0, 0, 45, 45, 0, 0])
    path = write_csv(cycle_from_arrays("hard", t, v), tmp_path / "hard.csv")
    assert main(["rig", "check", str(path), "--json"]) == 4
    out = json.loads(capsys.readouterr().out)
    first = out["exceeded"][0]
    assert first["limit"] == "momentary power" and first["limit_value"] == 230.0 and first["figure"] > 300.0
    assert f"momentary power: {first['figure']:.0f} kW vs 230 kW per axle" in out["message"]
    assert "duty rule" in out["message"] and out["message"].index("momentary power") < out["message"].index("duty")


def test_an_order_refuses_the_500_kw_reference_and_insert_at_validation(tmp_path, p500):
    from tasks.order.model import validate_order

    order = json.loads(open("data/orders/example-urban-nedc.json").read())
    validate_order(order)  # the example fits
    order["targets"]["reference"] = str(write_csv(p500, tmp_path / "p500.csv"))
    order["inserts"] = [{"t_start_s": 100, "speed_mps": p500_speeds()[:12]}]
    with pytest.raises(OrderError) as e:
        validate_order(order)
    probs = e.value.context["problems"]
    ref = next(p for p in probs if p.startswith("targets.reference"))
    excess = f"{check_cycle(p500, VEH).first_beyond['excess_nm']:.0f} N m"
    assert "samples 5, 6, 7, 8" in ref and "sample 5 at t=5 s" in ref and excess in ref
    assert any(p.startswith("inserts.0") and "samples 5, 6, 7, 8" in p for p in probs)
    validate_order({**order, "rig": {"target": "none"}})  # not driven: nothing to refuse
    with pytest.raises(OrderError, match="rig.params: dyno"):
        validate_order({**order, "rig": {"target": "simulated", "params": {"dyno": {"max_rpm": 10}}}})


# -- a run on the simulated rig ----------------------------------------------------------------------
@pytest.fixture(scope="module")
def p500_runs(p500):
    return run_on_rig(p500, VEH), run_on_rig(p500, VEH, rig_params={"dyno": {"enabled": False}})


def test_a_run_beyond_the_momentary_envelope_is_clipped_and_not_completed(p500_runs):
    run, free = p500_runs
    assert not run.completed and run.reason.startswith("the dyno left its momentary envelope")
    assert "t=5.29 s" in run.reason and "momentary limit 2200 N m" in run.reason
    assert np.abs(run.axle_torque_nm).max() == pytest.approx(2200.0)
    assert np.abs(free.axle_torque_nm).max() > 2200.0  # without the envelope the engine gives more
    beyond = run.dyno_zone == 2
    assert beyond.any()
    # where the envelope clips, the driven speed falls below the reference, and below the unclipped run's
    assert np.all(run.speed_mps[beyond] < run.ref_speed_mps[beyond])
    after = run.t_s > run.t_s[np.flatnonzero(beyond)[0]]
    n = min(len(run), len(free))
    assert np.all(run.speed_mps[:n][after[:n]] <= free.speed_mps[:n][after[:n]] + 1e-12)
    assert (run.speed_mps[:n][after[:n]] < free.speed_mps[:n][after[:n]] - 0.05).any()
    m = rig_metrics(run)["dyno"]
    assert m["beyond_momentary_samples"] == int(beyond.sum()) and not m["fits"]
    assert m["first_beyond"]["t_s"] == pytest.approx(5.29) and m["momentary_samples"] > 0
    assert m["momentary_longest_s"] > 0.5 and m["outside_continuous_samples"] >= m["beyond_momentary_samples"]
    assert not rig_metrics(run)["valid"]


def test_a_normal_run_is_unchanged_by_the_envelope():
    c = library_cycle("wltc-3b")
    c = cycle_from_arrays("wltc-3b-head", c.t_s[:300], c.speed_mps[:300])
    on, off = run_on_rig(c, VEH), run_on_rig(c, VEH, rig_params={"dyno": {"enabled": False}})
    assert on.completed and on.reason is None and set(np.unique(on.dyno_zone)) == {0}
    for name in ("ref_speed_mps", "speed_mps", "wheel_torque_nm", "accel_pedal", "brake_pedal", "gear",
                 "engine_speed_rpm", "engine_torque_nm", "fuel_rate_gps", "fuel_g", "distance_m"):
        np.testing.assert_array_equal(on.trace[name], off.trace[name])
    np.testing.assert_allclose(on.axle_torque_nm, on.wheel_torque_nm)  # one axle on hub dynos
    np.testing.assert_allclose(on.axle_speed_rpm, on.speed_mps / VEH.wheel_radius_m * 30 / math.pi)
    m = rig_metrics(on)["dyno"]
    assert m["fits_continuous"] and m["beyond_momentary_samples"] == 0


def test_runs_store_axle_columns_and_old_tables_gain_them(tmp_path, p500_runs):
    run = p500_runs[0]
    wh = tmp_path / "wh"
    old = run_on_rig(cycle_from_arrays("short", np.arange(30), [0.0] * 5 + [2.0] * 20 + [0.0] * 5), VEH)
    keep = [f.name for f in RIG_TRACE_SCHEMA if f.name not in ("axle_torque_nm", "axle_speed_rpm", "dyno_zone")]
    write_deltalake(table_uri(wh, "rig_traces"), old.to_table().select(keep))
    write_deltalake(table_uri(wh, "rig_runs"), run_row(old, rig_metrics(old)).drop_columns(["dyno"]))
    assert store_run(run, wh)["version"] == 1
    rows = {r["run_id"]: r for r in read_runs(wh).to_pylist()}
    assert rows[old.run_id]["dyno"] is None
    d = json.loads(rows[run.run_id]["dyno"])
    assert d["first_beyond"]["why"] == "momentary" and d["beyond_momentary_samples"] > 0
    tr = read_trace(run.run_id, wh)
    np.testing.assert_array_equal(tr.column("axle_torque_nm").to_numpy(), run.axle_torque_nm)
    assert tr.schema.field("axle_torque_nm").metadata[b"unit"] == b"N m"
    assert read_trace(old.run_id, wh).column("dyno_zone").null_count == len(old)
    assert RIG_RUNS_SCHEMA.field("dyno").nullable


def test_the_envelope_figure(tmp_path, p500_runs, p500):
    from tasks.rig.envelope_plot import plot_envelope

    out = plot_envelope(tmp_path / "env.png", VEH, runs=[p500_runs[0]], cycles=[p500])
    assert out.stat().st_size > 20_000
    with pytest.raises(InputError, match="png"):
        plot_envelope(tmp_path / "env.txt", VEH)


def test_the_order_report_shows_the_runs_on_the_envelope(tmp_path):
    from tasks.report import build_report
    from tasks.rig.step import drive_and_record

    c = library_cycle("nedc")
    c = cycle_from_arrays("ece-head", c.t_s[:200], c.speed_mps[:200])
    done = drive_and_record(c, VEH, trace=tmp_path / "rig" / "ece.parquet")
    rig = done.to_dict()
    rig["trace"] = "rig/ece.parquet"  # the order's records are relative to the delivery
    assert rig["dyno"]["envelope"]["momentary_torque_nm"] == 2200.0 and rig["dyno"]["fits_continuous"]
    build_report(tmp_path, order_id="o1", vehicle=VEH, targets={}, items=[{"name": "o1-01", "candidate": c,
                                                                          "equivalent": c, "rig": rig}])
    html = (tmp_path / "report.html").read_text()
    assert "Hub-dyno envelope" in html and 'alt="dyno envelope"' in html
    assert "o1-01: 0 samples outside the continuous envelope, 0 in the momentary band, 0 beyond the momentary" in html


def test_reproduce_rows_and_paper_a_figure(tmp_path):
    """Paper A's envelope (§4.2, Fig. 6) and paper B's vehicle: Table 1's five values apart from §2.1's
    built-in ρ_air and g, which Table 1 does not print (issue 34)."""
    from tasks.reproduce.rows import Context, paper_a

    ctx = Context(tmp_path)
    rows = paper_a(True, ctx)
    assert [r.verdict for r in rows] == ["pass", "pass", "pass", "pass", "holds"] and all(r.quote for r in rows)
    assert [r.paper for r in rows] == ["A", "A", "B", "B", "A"]
    assert rows[0].ours == "1180 / 2200 / 124 / 230 / 1000 / 2100" and rows[1].ours == "248"
    assert rows[2].paper_value == "1401, 0.32, 2, 0.01, 0.3" and rows[3].paper_value == "1.202, 9.81"
    assert "A6" in ctx.figures and ctx.figures["A6"][0][:4] == b"\x89PNG"


def test_over_udp_the_server_clips_and_the_client_sees_the_run_leave_the_envelope(p500, p500_runs):
    from tasks.rig.udp import RigServer

    robust = RigParams().with_(link={"reply_timeout_s": 0.25, "silent_s": 3.0, "max_rtt_s": 2.0})
    with RigServer() as srv:
        run = run_on_rig(p500, VEH, rig=srv.url, rig_params=robust)
    direct = p500_runs[0]
    assert not run.completed and run.reason.startswith("the dyno left its momentary envelope")
    assert run.dyno["observed"] and run.dyno["first_beyond"]["axle_torque_nm"] == pytest.approx(2200.0)
    np.testing.assert_array_equal(run.speed_mps, direct.speed_mps)  # lock-step: the server's rig clipped
    np.testing.assert_array_equal(run.axle_torque_nm, direct.axle_torque_nm)
