"""``equicycle reproduce --quick``: the page and reproduce.json are written, and every tight row passes
except the three-step method's, which issue 15 leaves open (it must still be reported, with its residual)."""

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
    failing = [(r["item"], r["quantity"]) for r in on_disk["tight_failures"]]
    assert all(item.startswith("§5.4 three-step") for item, _ in failing), failing
    assert code == (3 if failing else 0)  # a failing tight row is never a success
    for r in on_disk["rows"]:
        if r["kind"] == "qualitative":
            assert r["verdict"] in ("holds", "does not hold") and r["why"]
