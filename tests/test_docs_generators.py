"""The generated documentation pages: the CLI reference lists every command the typer app has, with its
options; the benchmarks page shows what a bench wrote (its rows, machine and load) and the recorded table."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import typer

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
import bench_page  # noqa: E402
import cli_reference  # noqa: E402


def test_the_cli_reference_has_every_command_and_its_options():
    from equicycle.cli.app import app

    root = typer.main.get_command(app)
    ctx = root.context_class(root, info_name="equicycle")
    page = cli_reference.render()
    for name in root.list_commands(ctx):
        assert f"`equicycle {name}`" in page, name
    for sub in ("equicycle rig run", "equicycle rig vehicles", "equicycle study link", "equicycle study recuperation"):
        assert f"`{sub}`" in page, sub
    assert "| `--out` | option, required |" in page  # transform's --out, required
    assert "| `--json` | option | off |" in page


def test_the_benchmarks_page_shows_a_bench_json_and_the_recorded_table(tmp_path, monkeypatch):
    doc = {"bench": "demo_bench", "command": "python bench/demo_bench.py --quick", "date": "2026-12-25 10:00 UTC",
           "wall_s": 1.5, "machine": {"host": "h", "cpu": "CPU X", "cpus": 2, "python": "3.11"},
           "load_before": [1.0, 2.0, 3.0], "load_after": [1.5, 2.0, 3.0], "rows": ["ours 2.0 s, baseline 6.0 s, ratio 3.0x"]}
    (tmp_path / "demo_bench.json").write_text(json.dumps(doc))
    (tmp_path / "recorded-abc1234.md").write_text("| stage | result |\n|---|---|\n| tpm | fast **Time** 1 s |\n")
    monkeypatch.setattr(bench_page, "RESULTS", tmp_path)
    page = bench_page.render()
    assert "### `demo_bench`" in page and "ours 2.0 s, baseline 6.0 s, ratio 3.0x" in page
    assert "load average 1, 2, 3 → 1.5, 2, 3" in page and "2 × CPU X" in page
    assert "README at abc1234" in page and "### tpm" in page and "**Time** 1 s" in page
