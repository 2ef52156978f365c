"""``equicycle reproduce --quick``: the page, reproduce.json and the delivered cycles.

One quick run (module fixture) is checked as a reviewer would: every row has a place and a source;
tight rows are judged at half a unit of the paper's last digit; the paper's three-step rows report
braking samples moved = 0 and fail visibly when the residuals miss; Table 4 is 7 × 7; and every
delivered cycle file, read back with pyarrow/csv and measured here from first principles (not with
tasks.measures), gives what its row says.
"""

from __future__ import annotations

import csv
import html
import math
import re

import numpy as np
import pyarrow.parquet as pq
import pytest

from tasks.reproduce.rows import half_unit, tight


def test_half_unit_is_half_the_last_printed_digit():
    assert half_unit("41.8") == pytest.approx(0.05) and half_unit("1.33") == pytest.approx(0.005)
    assert half_unit("333") == 0.5 and half_unit("4.000") == pytest.approx(0.0005)
    assert tight("D", "x", "q", "1.33", 1.3349, "q").verdict == "pass"
    assert tight("D", "x", "q", "1.33", 1.3360, "q").verdict == "fails"
    assert tight("D", "x", "q", "870", 870, "q", exact=True).verdict == "pass"


@pytest.fixture(scope="module")
def run(reproduce_quick):
    """The session's quick run (tests/conftest.py; the browser test renders the same page)."""
    return reproduce_quick


def _rows(doc):
    return {(r["item"], r["quantity"]): r for r in doc["rows"]}


@pytest.mark.slow
def test_every_row_has_a_place_a_source_and_an_honest_verdict(run):
    out, code, doc, _ = run
    assert (out / "reproduce.html").stat().st_size > 50_000  # the figures are inlined
    allowed = {"tight": {"pass", "fails"}, "differs": {"differs"}, "qualitative": {"holds", "does not hold"},
               "measured": {"measured"}}
    for r in doc["rows"]:
        assert r["item"] and r["quote"] and r["why"], r
        assert r["verdict"] in allowed[r["kind"]], r
    # a tight failure is on the page and in the exit code
    assert (code == 3) == bool(doc["tight_failures"])
    rows = _rows(doc)
    assert rows[("§6.1 NEDC-1220", "α [m²/s²]")]["verdict"] == "pass"
    assert rows[("§6.1 P1 (Fig. 2)", "free variables")]["ours"] == 870
    p = rows[("§6.3 NEDC-1220 power", "P_max [kW]")]
    assert p["paper_value"] == "41.8" and "41.8 kW" in p["quote"] and p["verdict"] == "pass"
    e = rows[("§6.3 NEDC-1220 power", "E_recup [MJ]")]
    assert e["verdict"] == "fails" and abs(e["ours"] - 1.33) > 0.005  # visible, not hidden behind "info"


@pytest.mark.slow
def test_three_step_rows_report_braking_moved_zero_and_the_papers_residuals(run):
    _, _, doc, _ = run
    rows = _rows(doc)
    paper = {"mixed": "0.06, 0.003, 0.001", "urban": "0.03, 0.002, 0.001", "short": "0.008, 0.001, 0.001"}
    for cat, pv in paper.items():
        moved = rows[(f"§5.4 three-step (paper's) on CDC {cat}", "braking samples moved")]
        assert moved["ours"] == 0 and moved["verdict"] == "pass"
        res = rows[(f"§5.4 three-step (paper's) on CDC {cat}", "|residual| α, β, γ [%]")]
        assert res["paper_value"] == pv and res["kind"] == "tight"
        ours = [float(x) for x in res["ours"].split(", ")]
        meets = all(o <= float(p) for o, p in zip(ours, pv.split(", ")))
        assert (res["verdict"] == "pass") == meets
        if not meets:
            assert "stalls" in res["why"]


@pytest.mark.slow
def test_table4_is_seven_by_seven_with_the_papers_values(run):
    _, _, doc, _ = run
    t = doc["tables"]["Table 4"]
    assert len(t) == 7 and all(len(r) == 8 for r in t)  # the row label + 7 columns
    assert "(paper 11.01)" in t[0]["NEDC"] and "(paper 3.77)" in t[0]["CDC short"]
    short_km = float(t[0]["CDC short"].split()[0])
    assert 0 < short_km <= 14.0
    # every one of the 49 cells has the paper's beside ours, in the paper's column order (issue 34)
    assert list(t[0])[1:] == ["NEDC", "EqDC mixed", "CDC mixed", "EqDC urban", "CDC urban", "EqDC short", "CDC short"]
    assert all("(paper " in r[c] for r in t for c in list(r)[1:])
    assert "(paper 10.52)" in t[0]["EqDC mixed"] and "(paper 183,173,210)" in t[6]["CDC mixed"]
    assert "(paper 27)" in t[5]["NEDC"]


@pytest.mark.slow
def test_the_issue_34_corrections_are_on_the_page(run):
    """Idle at the paper's "27"; the envelope is paper A's; paper B's Table 1 without ρ_a and g; the paper's
    residual triples; Figs. 1 and 2 in the paper's order; stalled three-step traces not called EqDC."""
    out, _, doc, _ = run
    rows = _rows(doc)
    idle = rows[("Table 4 NEDC", "Idle [%]")]
    assert idle["paper_value"] == "27" and idle["tolerance"] == "±0.5" and idle["verdict"] == "pass"
    assert rows[("§4.2 the laboratory's dynamometers", "4WD continuous power [kW]")]["paper"] == "A"
    assert rows[("Table 1 (passat-2009)", "m_v, c_d, A_f, c_r, r_w")]["paper_value"] == "1401, 0.32, 2, 0.01, 0.3"
    triples = {"§6.2 P2 (Fig. 3) ftp75 → nedc-1220": "3.5e-05, 2.8e-05, 0.0054",
               "§6.2 P2 (Fig. 4) nedc-1220 → ftp75": "0.00016, 0.00013, 0.00028",
               "§6.2 Fig. 5 → NEDC": "0.00022, 0.01, 0.009"}
    for item, pv in triples.items():
        assert rows[(item, "|residual| α, β, γ [%]")]["paper_value"] == pv
    far = [r for r in doc["rows"] if r["item"].startswith("§5.4 three-step on FTP-75")][0]
    assert "replaced" not in far["paper_value"] and "Problems P1 and P2 are the same" in far["quote"]
    page = (out / "reproduce.html").read_text()
    assert "a urban" not in page and "an urban candidate" in page
    assert page.index("Paper C Fig. 1: a real-world drive") < page.index("Paper C Fig. 2: NEDC")
    assert [page.index(f"alt='D{i}'") for i in (2, 3, 4, 5, 6)] == sorted(page.index(f"alt='D{i}'") for i in (2, 3, 4, 5,
                                                                                                            6))
    cols = list(doc["tables"]["Table 4b"][0])[1:]
    for cat in ("mixed", "urban", "short"):
        col = [c for c in cols if c.endswith(f"({cat})")][0]
        missed = rows[(f"§5.4 three-step (paper's) on CDC {cat}", "|residual| α, β, γ [%]")]["verdict"] == "fails"
        if missed:  # a stalled trace is named by its F̄_m, never "EqDC"
            assert col.startswith("three-step (stalled), F̄_m = ") and "EqDC" not in col


@pytest.mark.slow
def test_the_tight_count_follows_from_the_rows_and_cpu_is_reported(run):
    out, _, doc, _ = run
    tight_rows = [r for r in doc["rows"] if r["kind"] == "tight"]
    n_pass = sum(r["verdict"] == "pass" for r in tight_rows)
    assert doc["tight"] == {"rows": len(tight_rows), "pass": n_pass}
    assert f"{n_pass} of {len(tight_rows)} pass" in (out / "reproduce.html").read_text()
    cpu = doc["cpu_seconds"]
    assert cpu["total"] == pytest.approx(cpu["this_process"] + cpu["children"], abs=0.02) and cpu["budget"] == 60.0
    assert cpu["this_process"] > 0


@pytest.mark.slow
def test_a_quotation_is_printed_once_and_referred_back_to(run):
    out, _, doc, _ = run
    page = (out / "reproduce.html").read_text()
    ids = re.findall(r"<td class='quote' id='q(\d+)'>", page)
    assert ids == [str(i) for i in range(1, len(ids) + 1)]
    distinct = {r["quote"] for r in doc["rows"]}
    assert len(ids) == len(distinct) < len(doc["rows"])
    for ref in set(re.findall(r"href='#q(\d+)'", page)):
        assert ref in ids


def _measure(v, dt=1.0):
    """α, β, γ, distance from first principles (paper-d preset written out, METHOD §1–3)."""
    m, cd, af, cr, rho, g = 1600.0, 0.40, 2.15, 0.013, 1.29, 9.81
    k1, k2 = math.sqrt(rho * cd * af / (2 * m)), math.sqrt(cr * g)
    vp = np.r_[v[0], v[:-1]]
    vc = (k2 / k1) * np.tan(np.maximum(np.arctan(k1 / k2 * vp) - k1 * k2 * dt, 0.0))
    trac = (v > vc + 1e-6) & (v >= 1e-2)
    x = v.sum() * dt
    return {"alpha": (v[trac] ** 3).sum() * dt / x, "beta": v[trac].sum() * dt / x,
            "gamma": (0.5 * (v[trac] ** 2 - vp[trac] ** 2)).sum() / x, "distance_km": x / 1e3}


@pytest.mark.slow
def test_delivered_cycles_remeasure_to_what_their_rows_say(run):
    out, _, doc, _ = run
    nedc = _measure(_nedc())
    listed = [f for d in doc["data"].values() for f in d["files"]]
    assert {"data/cdc-mixed.csv", "data/eqdc-urban-nlp.parquet", "data/eqdc-short-three-step.csv",
            "data/fig5-generated.parquet"} <= set(listed)
    for f in listed:
        assert (out / f).exists(), f
    t4 = doc["tables"]["Table 4"]
    rows = _rows(doc)
    for cat in ("mixed", "urban", "short"):
        # the candidate's distance, as Table 4 prints it
        with (out / f"data/cdc-{cat}.csv").open() as fh:
            v = np.asarray([float(r["speed_mps"]) for r in csv.DictReader(fh)])
        assert f"{_measure(v)['distance_km']:.2f}" == t4[0][f"CDC {cat}"].split()[0]
        # the NLP equivalent meets NEDC's α, β, γ as its row says
        v = pq.read_table(out / f"data/eqdc-{cat}-nlp.parquet")["speed_mps"].to_numpy()
        got = _measure(v)
        for k in ("alpha", "beta", "gamma"):
            assert abs(got[k] / nedc[k] - 1) < 1e-6, (cat, k)
        # the paper's three-step equivalent: its residuals as printed in its row, braking untouched
        v3 = pq.read_table(out / f"data/eqdc-{cat}-three-step.parquet")["speed_mps"].to_numpy()
        vc = pq.read_table(out / f"data/cdc-{cat}.parquet")["speed_mps"].to_numpy()
        got3 = _measure(v3)
        printed = [float(x) for x in rows[(f"§5.4 three-step (paper's) on CDC {cat}", "|residual| α, β, γ [%]")]
                   ["ours"].split(", ")]
        for k, p in zip(("alpha", "beta", "gamma"), printed):
            dev = abs(got3[k] / nedc[k] - 1) * 100
            assert dev == pytest.approx(p, rel=0.06, abs=1e-9), (cat, k, dev, p)
        brk = ~(_trac(vc)) & (vc >= 1e-2)
        assert np.array_equal(v3[brk], vc[brk])


def _trac(v, dt=1.0):
    m, cd, af, cr, rho, g = 1600.0, 0.40, 2.15, 0.013, 1.29, 9.81
    k1, k2 = math.sqrt(rho * cd * af / (2 * m)), math.sqrt(cr * g)
    vp = np.r_[v[0], v[:-1]]
    vc = (k2 / k1) * np.tan(np.maximum(np.arctan(k1 / k2 * vp) - k1 * k2 * dt, 0.0))
    return v > vc + 1e-6


def _nedc():
    from tasks.cycles import library_cycle

    return library_cycle("nedc-1220").speed_mps


@pytest.mark.slow
def test_no_warehouse_is_left_behind(run):
    *_, tmp = run
    left = [p for p in tmp.iterdir() if p.name.startswith("equicycle-reproduce-")]
    assert not left, left


@pytest.mark.slow
def test_the_recuperation_study_is_a_beyond_the_papers_section_with_its_table(run):
    """Issue 22: the outlook's recuperation study on the page (its table, figure and CSV), as
    measurements: the outlook asks a question and prints no number to pass or fail."""
    out, _, doc, _ = run
    rows = [r for r in doc["rows"] if r["item"] == "§1.5 recuperation study"]
    assert rows and all(r["kind"] == "measured" and r["verdict"] == "measured" for r in rows)
    assert rows[0]["ours"] == "3 of 3"  # --quick: −40 %, 0, +40 %, each feasible at NEDC's α, β, γ
    for r in rows:
        assert all((out / f).is_file() for f in r["files"]), r
    page = (out / "reproduce.html").read_text()
    assert "Beyond the papers — recuperation energy" in page and "alt='recuperation study'" in page
    import csv

    table = list(csv.DictReader((out / "recuperation" / "recuperation.csv").open()))
    assert len(table) == 3 and all(float(t["bev_kwh_per_100km"]) > 0 for t in table)


@pytest.mark.slow
def test_the_page_keeps_the_papers_order_while_the_link_study_runs_in_its_own_lane(run):
    """The link study runs in a process of its own beside the other sections and paper B's echo runs
    last, alone (it times the machine); the page and reproduce.json keep the papers' order, and every
    section's time is in the notes."""
    from tasks.reproduce.rows import QUIET_SECTIONS, SECTIONS, TITLE_LINK

    out, _, doc, _ = run
    titles = [t for t, _ in SECTIONS]
    page = (out / "reproduce.html").read_text()
    assert [html.unescape(h) for h in re.findall(r"<h2>(.*?)</h2>", page)] == titles
    seconds = doc["notes"]["section_seconds"]
    assert set(titles) <= set(seconds) and all(v >= 0 for v in seconds.values())
    # executed in this order: the quiet sections last
    assert list(seconds)[-len(QUIET_SECTIONS):] == list(QUIET_SECTIONS)
    link = doc["notes"]["link_study"]
    assert link["workers"] == 1 and link["quick"] and link["runs"] >= 18
    # the rows of the link section come after the recuperation section's, as on the page
    items = [r["item"] for r in doc["rows"]]
    assert items.index("§1.5 the outlook's question") > items.index("§1.5 recuperation study")
    assert (out / "link" / "link.csv").is_file() and TITLE_LINK in page
