"""``equicycle generate`` end to end: CMAP sample fleet → warehouse → category TPM → candidates.

The CMAP day files (Apache-2.0) are read in place from ``../shared/data`` and committed to a real
warehouse in a temporary folder (tests/categorise_fleet.py); skipped when the folder is absent.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from equicycle.cli import main
from tasks.cycles import read_cycle
from tasks.measures import measure
from tasks.vehicle import PRESETS, a_max_mps2, acceleration

VEH = PRESETS["paper-d"]


@pytest.fixture(scope="module")
def fleet_wh(tmp_path_factory):
    from categorise_fleet import CMAP, cmap_drives, commit_drives

    if not CMAP.is_dir():
        pytest.skip("shared CMAP data not available")
    from tasks.ingest.warehouse import Warehouse

    root = tmp_path_factory.mktemp("wh")
    wh = Warehouse(str(root))
    commit_drives(wh, cmap_drives(), "cmap-sample")
    return str(root)


def _run(capsys, *args: str) -> tuple[int, dict]:
    code = main(["generate", *args, "--json"])
    out = capsys.readouterr().out
    return code, json.loads(out) if out.strip() else {}


def test_generate_from_a_category_writes_reproducible_candidates_that_meet_psi(fleet_wh, tmp_path, capsys):
    args = ["--category", "mixed", "--target", "nedc-1220", "--vehicle", "paper-d", "--psi", "0.06,0.04,0.24",
            "--duration", "1220", "--n", "3", "--seed", "4", "--warehouse", fleet_wh]
    code, doc = _run(capsys, *args, "--out", str(tmp_path / "a"))
    assert code == 0, doc
    assert doc["accepted"] == 3 and doc["tried"] >= 3 and doc["seconds"] > 0
    assert doc["acceptance_rate"] == pytest.approx(3 / doc["tried"])
    tg = doc["targets"]
    for c in doc["candidates"]:
        assert set(c) >= {"path", "alpha", "beta", "gamma", "rel_dev", "duration_s", "distance_m"}
        cyc = read_cycle(c["path"])
        v = cyc.speed_mps
        assert v[0] == 0 and v[-1] == 0 and cyc.duration_s >= 1220
        assert np.all(acceleration(v)[1:] <= a_max_mps2(v[:-1]) + 1e-9)
        m = measure(VEH, v)
        for key, psi in zip(("alpha", "beta", "gamma"), (0.06, 0.04, 0.24)):
            assert abs(1 - m[key] / tg[key]) <= psi
            assert m[key] == pytest.approx(c[key])
        assert c["distance_m"] == pytest.approx(m["distance_m"])
    # same seed → identical files; the stored TPM id gives the same result
    code, doc2 = _run(capsys, *args, "--out", str(tmp_path / "b"))
    assert code == 0
    code, doc3 = _run(capsys, "--tpm", doc["tpm_id"], "--target", "nedc-1220", "--n", "3", "--seed", "4",
                      "--warehouse", fleet_wh, "--out", str(tmp_path / "c"))
    assert code == 0
    for a, b, c in zip(doc["candidates"], doc2["candidates"], doc3["candidates"]):
        assert open(a["path"], "rb").read() == open(b["path"], "rb").read() == open(c["path"], "rb").read()


def test_infeasible_requests_end_with_a_clear_message(fleet_wh, tmp_path, capsys):
    base = ["--warehouse", fleet_wh, "--out", str(tmp_path), "--duration", "600"]
    code, doc = _run(capsys, "--category", "mixed", "--target", "nedc-1220", "--psi", "0,0.04,0.24", *base)
    assert code == 3 and doc["error"] == "GenerationError" and "exactly" in doc["message"]
    code, doc = _run(capsys, "--category", "mixed", "--alpha", "3000", "--beta", "0.86", "--gamma", "0.11",
                     "--max-tries", "300", "--n", "2", "--method", "rejection", *base)
    assert code == 3 and "found 0 of 2 candidates after 300 tries" in doc["message"]
    code, doc = _run(capsys, "--category", "mixed", "--alpha", "3000", "--beta", "0.86", "--gamma", "0.11",
                     "--n", "2", *base)
    assert code == 3 and "found 0 of 2 candidates after" in doc["message"] and "closest trace" in doc["message"]
    assert doc["method"] == "conditioned"
    code, doc = _run(capsys, "--category", "mixed", "--target", "nedc-1220", "--method", "gibbs", *base)
    assert code == 2 and "--method 'gibbs'" in doc["message"]
    rules = tmp_path / "rules.yaml"
    rules.write_text("version: 1\ncategories:\n  nothing:\n    description: no drive is this fast\n"
                     "    where: {stat: max_speed_kmh, min: 1000}\n")
    code, doc = _run(capsys, "--category", "nothing", "--rules", str(rules), "--target", "nedc-1220", *base)
    assert code == 3 and doc["error"] == "GenerationError" and "no drives" in doc["message"]
    code, doc = _run(capsys, "--category", "mixed", "--tpm", "abc", "--target", "nedc-1220", *base)
    assert code == 2 and "exactly one of --category" in doc["message"]


def test_urban_nedc_candidate_is_the_same_for_any_workers_and_batch(fleet_wh, tmp_path, capsys):
    """Acceptance slice: category urban, NEDC-1220 targets, paper ψ (10 candidates take ~10⁶ tries; see report)."""
    args = ["--category", "urban", "--target", "nedc-1220", "--n", "1", "--seed", "1", "--warehouse", fleet_wh]
    code, a = _run(capsys, *args, "--out", str(tmp_path / "a"))
    assert code == 0, a
    code, b = _run(capsys, *args, "--out", str(tmp_path / "b"), "--workers", "2", "--batch", "300")
    assert code == 0, b
    assert a["tried"] == b["tried"] and a["candidates"][0]["k"] == b["candidates"][0]["k"]
    assert a["method"] == "conditioned" and a["sampler"]["runs"] >= 1 and 0 <= a["sampler"]["share_max"] <= 0.2
    pa_, pb = a["candidates"][0]["path"], b["candidates"][0]["path"]
    assert open(pa_, "rb").read() == open(pb, "rb").read()
    v = read_cycle(pa_).speed_mps
    m = measure(VEH, v)
    assert v[0] == 0 and v[-1] == 0 and np.all(acceleration(v)[1:] <= a_max_mps2(v[:-1]) + 1e-9)
    for key, psi in zip(("alpha", "beta", "gamma"), (0.06, 0.04, 0.24)):
        assert abs(1 - m[key] / a["targets"][key]) <= psi
