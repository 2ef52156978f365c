"""``--out`` writes the format its suffix names or refuses it with the list (one helper,
:mod:`equicycle.cli.outfile`, for transform, generate, rig run, cycles plot and drives export); the
CLI's tables read at 80 columns without a TTY (no cut header, whole file names)."""

from __future__ import annotations

import io
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from rich.console import Console

from equicycle.cli.app import main
from equicycle.cli.output import table

REPO = Path(__file__).resolve().parents[1]


def _json(capsys) -> dict:
    return json.loads(capsys.readouterr().out)


def test_transform_to_csv_writes_a_csv_that_measures_back_to_the_same_alpha_beta_gamma(tmp_path, capsys):
    out = tmp_path / "x.csv"
    assert main(["transform", "nedc-1220", "--alpha", "330", "--out", str(out), "--json"]) == 0
    doc = _json(capsys)
    assert out.read_text().startswith("t_s,speed_mps\n")  # text, not Parquet bytes ("PAR1")
    assert main(["measures", str(out), "--json"]) == 0
    m = _json(capsys)
    for k in ("alpha", "beta", "gamma"):
        assert m[k] == pytest.approx(doc["achieved"][k], rel=1e-12), k
    assert m["alpha"] == pytest.approx(330.0, rel=1e-9)


def test_transform_to_parquet_still_writes_parquet(tmp_path, capsys):
    out = tmp_path / "x.parquet"
    assert main(["transform", "nedc-1220", "--alpha", "330", "--out", str(out), "--json"]) == 0
    assert out.read_bytes()[:4] == b"PAR1"


@pytest.mark.parametrize("argv, listed", [
    (["transform", "nedc-1220", "--alpha", "330", "--out", "{d}/x.txt"], ".parquet, .csv"),
    (["transform", "nedc-1220", "--alpha", "330", "--out", "{d}/x"], ".parquet, .csv"),
    (["rig", "run", "nedc", "--no-store", "--out", "{d}/r.txt"], ".parquet, .csv"),
    (["drives", "export", "some-drive", "--out", "{d}/d.txt"], ".parquet, .csv"),
    (["generate", "--category", "urban", "--target", "nedc-1220", "--out", "{d}/cands.csv"], "folder"),
    (["cycles", "plot", "nedc", "--out", "{d}/p.txt"], ".png or .svg"),
])
def test_an_out_suffix_we_do_not_write_is_refused_before_any_work(tmp_path, capsys, argv, listed):
    code = main([a.replace("{d}", str(tmp_path)) for a in argv])
    err = capsys.readouterr().err
    assert code == 2, err
    assert listed in err and "--out" in err or "plot file" in err
    assert list(tmp_path.iterdir()) == []  # nothing written


def test_rig_run_writes_its_trace_as_csv_when_asked(tmp_path, capsys):
    out = tmp_path / "trace.csv"
    assert main(["rig", "run", "nedc", "--no-store", "--out", str(out), "--json"]) == 0
    doc = _json(capsys)
    assert doc["trace"] == str(out) and doc["completed"]
    assert doc["j2951_units"] == {"er": "%", "dr": "%", "eer": "%", "ascr": "%", "iwr": "%", "rmsse_kmh": "km/h"}
    head = out.read_text().splitlines()[0]
    assert '"t_s"' in head and '"ref_speed_mps"' in head and '"speed_mps"' in head
    assert [p.name for p in tmp_path.iterdir()] == ["trace.csv"]  # no Parquet left beside it


def _render(renderable, width: int = 80) -> str:
    buf = io.StringIO()
    Console(file=buf, width=width, soft_wrap=True, force_terminal=False, color_system=None).print(renderable)
    return buf.getvalue()


def test_a_wide_table_at_80_columns_cuts_no_header_and_prints_whole_paths():
    rows = [{"path": f"out/candidates-of-a-long-folder-name/cand_s1_k{k:05d}.parquet", "alpha": 330.7 + k,
             "beta": 0.8267, "gamma": 0.1223, "dα %": 4.28, "dβ %": -3.96, "dγ %": 9.96, "duration_s": 1417.0,
             "distance_km": 13.51, "fuel_l_per_100km": 7.453} for k in range(3)]
    text = _render(table(rows, title="candidates"))
    assert "…" not in text
    for r in rows:
        assert any(line.strip().endswith(r["path"]) for line in text.splitlines()), text
    for v in ("330.7", "1417", "7.453"):  # numbers are never broken across lines
        assert v in text


def test_a_single_wide_row_is_shown_as_field_and_value():
    row = {f"rtt_{k}_ms": 0.036 + k for k in range(10)}
    text = _render(table([row], title="link"))
    assert "…" not in text and "rtt_9_ms" in text and "9.036" in text


def test_cli_at_80_columns_through_a_pipe_shows_whole_names(tmp_path):
    out = tmp_path / "a-rather-long-folder-name-for-the-output" / "nedc-transformed-to-330.parquet"
    env = {**os.environ, "COLUMNS": "80", "PYTHONPATH": str(REPO), "MPLBACKEND": "Agg"}
    proc = subprocess.run([sys.executable, "-m", "equicycle", "transform", "nedc-1220", "--alpha", "330",
                           "--out", str(out)], capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert str(out) in proc.stdout  # the whole path on one line, even past 80 columns
    assert "…" not in proc.stdout


def test_a_narrow_table_wraps_its_headers_and_never_cuts_a_number_or_an_id():
    """Narrow, the numeric columns' headers wrap ("distance_" / "km"), never cut to "distance_k"; where the
    columns cannot fit at all, each row is printed as a field / value block instead of losing columns."""
    from rich.console import Console

    from equicycle.cli.output import table

    rows = [{"#": 1, "alpha": 325.2, "beta": 0.8376, "gamma": 0.1258, "dα %": 2.54,
             "dβ %": -2.69, "duration_s": 1502, "distance_km": 18.61},
            {"#": 2, "alpha": 326.5, "beta": 0.84, "gamma": 0.1163, "dα %": 2.95,
             "dβ %": -2.42, "duration_s": 1243, "distance_km": 17.34}]

    def shown(width):
        con = Console(width=width, force_terminal=False, color_system=None)
        with con.capture() as cap:
            con.print(table(rows))
        return cap.get().splitlines()

    lines = shown(70)
    assert lines[0].endswith("┓") and sum(x.startswith("┏") for x in lines) == 1  # one table, whole
    head = lines[1:lines.index(next(x for x in lines if x.startswith("┡")))]
    assert len(head) >= 2  # some header wrapped
    cols = [[cell.strip() for cell in h.split("┃")[1:-1]] for h in head]
    assert ["".join(parts) for parts in zip(*cols)] == list(rows[0])
    for width in (70, 30):
        body = "\n".join(shown(width))
        assert all(len(x) <= width for x in shown(width))
        for r in rows:
            for k, v in r.items():
                assert (format(v, ".4g") if isinstance(v, float) else str(v)) in body
                assert width > 40 or k in body  # the field / value blocks name every field


def test_transform_keeps_an_upper_case_csv_name_and_leaves_the_lower_case_file_alone(tmp_path, capsys):
    other = tmp_path / "eq.csv"
    other.write_text("not to be touched\n")
    out = tmp_path / "eq.CSV"
    assert main(["transform", "nedc-1220", "--alpha", "330", "--out", str(out), "--json"]) == 0
    doc = _json(capsys)
    assert doc["paths"] == [str(out)]
    assert other.read_text() == "not to be touched\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["eq.CSV", "eq.csv"]
    assert out.read_text().startswith("t_s,speed_mps\n")


@pytest.mark.parametrize("name", ["fs.csv", "fs.parquet"])
def test_rig_run_on_fastsim_writes_the_trace_file_it_is_given(tmp_path, capsys, name):
    out = tmp_path / "out" / name
    assert main(["rig", "run", "nedc", "--rig", "fastsim", "--vehicle", "2012 Ford Fusion", "--no-store",
                 "--out", str(out), "--json"]) == 0
    doc = _json(capsys)
    assert doc["trace"] == str(out) and out.is_file()  # a file, not a folder named fs.csv
    head = out.read_bytes()[:40]
    assert (b'"t_s"' in head) if name.endswith(".csv") else head[:4] == b"PAR1"
    assert [p.name for p in out.parent.iterdir()] == [name]


def test_at_80_columns_an_id_never_breaks_inside_itself_it_goes_below_the_table():
    """`cycles list` at 80 columns cut "cadc-motorway-130" into "cadc-motorway-13" / "0" (issue 36)."""
    from tasks.cycles import catalog

    rows = [{"name": k, "duration_s": 1068, "distance_m": 28736, "max_speed_kmh": 131.8,
             "licence": "generated (same licence as the repository)"} for k in catalog()]
    for width in (80, 120):
        text = _render(table(rows, title="cycle library"), width)
        lines = text.splitlines()
        assert all(len(x) <= width for x in lines if x.startswith(("┃", "│", "┏", "└")))
        for r in rows:  # each name whole on one line: in its cell, or below the table
            assert any(r["name"] in x for x in lines), (r["name"], text)
    narrow = _render(table(rows, title="cycle library"), 80)
    assert "#11 name: cadc-motorway-130" in narrow or "│ cadc-motorway-130" in narrow


def test_a_field_value_listing_prints_its_path_whole_below():
    path = "/a/rather/long/warehouse/folder/tpm/urban/fb8245d1c0e2-0123456789abcdef.parquet"
    text = _render(table([{"field": "tpm_id", "value": "fb8245d1c0e2"}, {"field": "path", "value": path},
                          {"field": "n_states", "value": 1200}]), 80)
    assert f"path: {path}" in text.splitlines()
    assert "fb8245d1c0e2" in text and "n_states" in text
