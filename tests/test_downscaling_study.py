"""The downscaling-vs-P3 study (tasks/studies/downscaling.py) and its reproduce section."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from tasks.studies.downscaling import run, section_html

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def study():
    return run(rig=False)


def test_p3_keeps_the_excitation_at_the_downscaled_power_limit(study):
    o, d, p = study.rows
    assert (o["kind"], d["kind"], p["kind"]) == ("original", "downscaled", "p3")
    assert study.f_dsc == 0.154 and study.cycle == "wltc-2"
    for k in ("alpha", "beta", "gamma"):
        assert p[k] == pytest.approx(o[k], rel=1e-6)
    assert p["p_max_w"] <= d["p_max_w"] * (1 + 1e-6) < o["p_max_w"]
    # the regulation's formula lowers the excitation and shortens the cycle; P3 keeps its length
    assert d["alpha"] < 0.95 * o["alpha"] and d["distance_km"] < o["distance_km"]
    assert p["distance_km"] == pytest.approx(o["distance_km"], rel=1e-3)
    assert "P3 keeps α, β, γ" in study.conclusion


def test_the_section_html_has_the_table_and_the_conclusion(study):
    h = section_html(study)
    assert h.count("<tr>") == 4 and "f_dsc = 0.154" in h and "P3 keeps" in h


def test_reproduce_rows(tmp_path):
    from tasks.reproduce.downscaling import TITLE_DOWNSCALING, downscaling_rows
    from tasks.reproduce.rows import SECTIONS, Context

    ctx = Context(tmp_path)
    rows = downscaling_rows(True, ctx)
    assert rows[0].ours == 0.154 and all(r.verdict == "measured" for r in rows)
    assert TITLE_DOWNSCALING in ctx.section_html and (tmp_path / "downscaling" / "downscaling.json").is_file()
    assert SECTIONS[-1][0] == TITLE_DOWNSCALING


def test_cli_study_downscaling_json():
    r = subprocess.run([sys.executable, "-m", "equicycle", "study", "downscaling", "--no-rig", "--json"],
                       capture_output=True, text=True, cwd=REPO, timeout=300)
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["f_dsc"] == 0.154 and [x["kind"] for x in doc["rows"]] == ["original", "downscaled", "p3"]
