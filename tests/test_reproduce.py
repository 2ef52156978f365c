"""``equicycle reproduce --quick``: the page and reproduce.json are written, and every tight row passes,
the three-step method's on the three candidates included."""

from __future__ import annotations

import json

import pytest

from equicycle.cli.app import main


@pytest.mark.slow
def test_reproduce_quick_writes_the_page_and_the_tight_rows_pass(tmp_path, capsys):
    code = main(["reproduce", "--quick", "--out", str(tmp_path), "--json"])
    doc = json.loads(capsys.readouterr().out)
    assert (tmp_path / "reproduce.html").stat().st_size > 50_000  # the figures are inlined
    on_disk = json.loads((tmp_path / "reproduce.json").read_text())
    assert on_disk["n_rows"] == doc["n_rows"] >= 25
    rows = {(r["item"], r["quantity"]): r for r in on_disk["rows"]}
    assert rows[("§6 NEDC-1220", "α [m²/s²]")]["verdict"] == "pass"
    assert rows[("P1 (Fig. 2)", "free variables")]["ours"] == 870
    assert rows[("Table 4 NEDC", "F̄_m [J/m]")]["verdict"] == "pass"
    assert on_disk["tight_failures"] == [] and code == 0, on_disk["tight_failures"]
    three = [r for r in on_disk["rows"] if r["item"].startswith("§5.4 three-step on the")]
    assert len(three) == 3 and all(r["kind"] == "tight" and r["verdict"] == "pass" for r in three)
    for r in on_disk["rows"]:
        if r["kind"] == "qualitative":
            assert r["verdict"] in ("holds", "does not hold") and r["why"]
