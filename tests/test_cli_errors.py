"""The CLI on bad input: one-line errors (JSON on stdout with --json), non-zero exit codes, no tracebacks."""

from __future__ import annotations

import io
import json
from pathlib import Path

import pytest
from rich.console import Console

from equicycle.cli import main
from equicycle.cli.output import table

ROOT = Path(__file__).resolve().parents[1]
CAN = ROOT / "data" / "sample" / "can"


def _json(capsys) -> dict:
    out = capsys.readouterr().out
    return json.loads(out)  # stdout is exactly one JSON document


def test_usage_error_is_one_line_not_a_traceback(capsys):
    assert main(["transform", "nedc-1220", "--bogus"]) == 2
    err = capsys.readouterr().err
    assert "No such option: --bogus" in err and "Traceback" not in err


def test_usage_error_with_json_is_json(capsys):
    assert main(["generate", "--category", "mixed", "--psi", "0", "0", "0", "--target", "nedc-1220",
                 "--out", "x", "--json"]) == 2
    d = _json(capsys)
    assert d["ok"] is False and "unexpected extra argument" in d["message"]


def test_missing_argument_with_json_is_json(capsys):
    assert main(["drives", "export", "--json"]) == 2
    d = _json(capsys)
    assert d["error"] == "MissingParameter"


def test_unwritable_output_is_one_line(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")  # a file where a folder should be: mkdir fails with an OSError
    assert main(["cycles", "plot", "nedc", "--out", str(blocker / "sub" / "p.png"), "--json"]) == 2
    d = _json(capsys)
    assert d["ok"] is False and str(blocker) in d["message"]


def test_error_message_brackets_are_not_eaten_as_markup(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("t_s,speed_kmh\n0,0\n1,abc\n")
    assert main(["measures", str(bad)]) == 2
    err = " ".join(capsys.readouterr().err.split())
    assert "Traceback" not in err
    assert "'speed_kmh'" in err and "'abc'" in err and "row 2" in err


def test_non_numeric_cycle_column_is_a_cycle_error(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("t_s,speed_kmh\n0,0\n1,abc\n2,0\n")
    assert main(["measures", str(bad), "--json"]) == 2
    d = _json(capsys)
    assert d["error"] == "CycleError" and d["column"] == "speed_kmh" and d["sample"] == 1
    assert str(bad) in d["message"]


def test_no_speed_column_names_the_file(tmp_path, capsys):
    bad = tmp_path / "furlong.csv"
    bad.write_text("t_s,speed_furlong\n0,0\n1,2\n")
    assert main(["measures", str(bad), "--json"]) == 2
    d = _json(capsys)
    assert str(bad) in d["message"] and "--speed-unit" in d["message"]


def test_table_cells_are_literal_and_ids_are_not_cut():
    rows = [{"tpm_id": "fb824524961107f4", "metric": "fuel [l/100 km]", "unit": "[g]", "a": 1.0, "b": 2.0,
             "c": 3.0, "d": 4.0, "e": 5.0, "f": 6.0, "g": 7.0, "h": 8.0, "i": 9.0}]
    buf = io.StringIO()
    Console(file=buf, width=80).print(table(rows))
    text = buf.getvalue()
    assert "fb824524961107f4" in text
    assert "[l/100" in text and "[g]" in text


def test_bad_plot_suffix_fails_before_the_solve(tmp_path, capsys):
    out = tmp_path / "eq.parquet"
    assert main(["transform", "nedc-1220", "--out", str(out), "--plot", str(tmp_path / "eq.xyz"), "--json"]) == 2
    d = _json(capsys)
    assert d["error"] == "InputError" and ".png" in d["message"]
    assert not out.exists()


def test_ingest_missing_path_is_an_error_and_writes_nothing(tmp_path, capsys):
    wh = tmp_path / "wh"
    assert main(["ingest", str(tmp_path / "nope"), "--profile", str(ROOT / "data/sample/profiles/cmap.yaml"),
                 "-w", str(wh), "--json"]) == 2
    d = _json(capsys)
    assert d["paths"] == [str(tmp_path / "nope")]
    assert not wh.exists()


def test_ingest_all_quarantined_exits_non_zero_with_the_reasons(tmp_path, capsys):
    prof = tmp_path / "p.yaml"
    prof.write_text(f"name: x\nformat: can\nspeed: {{dbc: {CAN / 'opendbc_toyota_prius_2010_pt.dbc'}, "
                    f"message: SPEED, signal: SPEEDO}}\n")
    log = CAN / "cmap_4033363_3_2007-08-22_prius.log"
    assert main(["ingest", str(log), "--profile", str(prof), "-w", str(tmp_path / "wh"), "--json"]) == 2
    d = _json(capsys)
    assert not d["ingested"] and len(d["quarantined"]) == 1
    assert "SPEEDO" in d["quarantined"][0]["reason"]


def test_rig_bad_url_is_an_input_error(capsys):
    assert main(["rig", "run", "nedc-1220", "--rig", "tcp://x:1", "--no-store", "--json"]) == 2
    d = _json(capsys)
    assert d["error"] == "InputError" and "udp://HOST:PORT" in d["message"]


@pytest.mark.parametrize("json_out", [True, False])
def test_rig_without_server_is_incomplete_with_a_hint(tmp_path, capsys, json_out):
    import socket

    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()  # nobody listens on this port now
    args = ["rig", "run", "nedc-1220", "--rig", f"udp://127.0.0.1:{port}", "--no-store", "--out", str(tmp_path)]
    assert main(args + (["--json"] if json_out else [])) == 4
    cap = capsys.readouterr()
    if json_out:
        d = json.loads(cap.out)
        assert d["completed"] is False and "unreachable" in d["reason"]
    else:
        assert "INCOMPLETE" in cap.out and "rig serve" in cap.err


def test_a_negative_dataset_version_is_an_input_error(capsys, tmp_path):
    assert main(["drives", "list", "--version", "-1", "--json"]) == 2
    d = _json(capsys)
    assert d["error"] == "InputError" and "whole numbers ≥ 0" in d["message"]


def test_an_order_file_that_is_not_utf8_is_an_order_error(capsys, tmp_path):
    bad = tmp_path / "order.json"
    bad.write_bytes(b"\xe9t\xe9")
    assert main(["order", str(bad), "--out", str(tmp_path / "o"), "--json"]) == 2
    d = _json(capsys)
    assert d["error"] == "OrderError" and "not UTF-8" in d["message"]
