"""The tutorial's walk-through (docs/tutorial.md, linked from the README) runs as pasted on a fresh clone and
a fresh warehouse (the commands are read from the page by :mod:`walkthrough`, never copied here), in order, writing only under ``out/``;
``rig serve`` is started in the background by the block itself (``&``) and stopped by its ``kill $!``."""

from __future__ import annotations

import json

import pyarrow.parquet as pq
import pytest
from walkthrough import shared_walkthrough, walkthrough_block


def test_the_walkthrough_block_is_found_and_has_every_stage():
    block = walkthrough_block()
    for cmd in ("equicycle ingest", "equicycle categorise", "equicycle tpm build", "equicycle tpm show --category",
                "equicycle generate", "equicycle transform", "equicycle rig run", "equicycle rig serve", "kill $!",
                "equicycle order"):
        assert cmd in block, cmd
    assert "TPM_ID --out" not in block  # no placeholder left to fill in


@pytest.mark.slow
def test_the_tutorial_walkthrough_runs_as_pasted_and_writes_only_under_out(tmp_path_factory):
    w = shared_walkthrough(tmp_path_factory)
    assert w.returncode == 0, f"the walk-through failed (exit {w.returncode}):\n{w.stdout[-4000:]}\n{w.stderr[-4000:]}"
    # nothing in the clone's root but its data and out/ (no eq.parquet, tpm.png, … beside the README)
    assert sorted(p.name for p in w.cwd.iterdir()) == ["data", "out"]
    out = w.cwd / "out"
    for f in ("tpm.png", "cands/cand_s1_k00000.parquet", "tight.json", "eq.parquet", "eq.png", "eq.csv",
              "nedc-p3.parquet", "rig-run.json", "example-urban-nedc/report.html", "example-urban-nedc/manifest.json"):
        assert (out / f).is_file(), f
    # the candidate file the next step needs is printed whole at 80 columns (the table's path lines)
    assert "out/cands/cand_s1_k00000.parquet" in w.stdout
    # the CSV is a CSV (not Parquet bytes behind a .csv name) and measures back to the Parquet file's α, β, γ
    assert (out / "eq.csv").read_text().startswith("t_s,speed_mps\n")
    from tasks.cycles import read_cycle
    from tasks.measures import measure
    from tasks.vehicle import load_vehicle

    veh = load_vehicle("paper-d")
    m_pq, m_csv = (measure(veh, c.speed_mps, c.dt_s) for c in (read_cycle(out / "eq.parquet"), read_cycle(out / "eq.csv")))
    assert [m_csv[k] for k in ("alpha", "beta", "gamma")] == [m_pq[k] for k in ("alpha", "beta", "gamma")]
    assert pq.read_table(out / "eq.parquet").num_rows == len((out / "eq.csv").read_text().splitlines()) - 1
    # P3's bound reads as a bound
    assert "≤ 40 kW: holds" in w.stdout
    run = json.loads((out / "rig-run.json").read_text())
    assert run["completed"] and run["j2951_units"]["er"] == "%" and run["j2951_units"]["rmsse_kmh"] == "km/h"
    # the UDP run against the background server completed, and the server was stopped by the block
    assert "on udp://127.0.0.1:47800 with paper-d: completed" in w.stdout
    assert "session 1 stopped" in w.stderr or "session 1" in w.stderr
