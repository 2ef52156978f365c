"""Compaction (tasks.refresh.compact): fewer files, the same rows, the dataset version and every pinned version intact."""

from __future__ import annotations

import hashlib

import pyarrow as pa
import pytest
from deltalake import DeltaTable

from equicycle.paths import SAMPLE_DIR
from tasks.categorise import compute_drive_stats
from tasks.ingest.step import ingest
from tasks.ingest.warehouse import Warehouse
from tasks.refresh.compact import compact_warehouse

PROFILE = SAMPLE_DIR / "profiles" / "cmap.yaml"


def _digest(tab: pa.Table) -> str:
    """sha256 of a table's rows (sorted as the warehouse returns them), column by column."""
    h = hashlib.sha256()
    for name in tab.column_names:
        h.update(name.encode())
        h.update(repr(tab[name].to_pylist()).encode())
    return h.hexdigest()


@pytest.fixture(scope="module")
def nights(tmp_path_factory):
    """Seven nightly ingests of the sample fleet's day files (small files in every table), stats computed each night."""
    days = sorted((SAMPLE_DIR / "cmap").glob("*/2007-*.csv.zst"))
    wh = Warehouse(tmp_path_factory.mktemp("wh"))
    for k in range(7):
        ingest(days[k::8], PROFILE, wh.root, progress=False)
        compute_drive_stats(wh)
    return wh


def test_compaction_keeps_every_row_the_dataset_version_and_pinned_versions(nights):
    wh = nights
    from schemas.stats import DRIVE_STATS_SCHEMA
    from tasks.categorise.store import read_table

    stats_before = _digest(read_table(wh, "drive_stats", DRIVE_STATS_SCHEMA).sort_by("drive_id"))
    dv, pinned = wh.version(), wh.version() - 4  # an order's manifest pins dataset version `pinned`
    before = {v: _digest(wh.samples(v)) for v in (dv, pinned)}
    drives_before = {v: _digest(wh.drives(v)) for v in (dv, pinned)}
    n_samples_files = len(DeltaTable(wh.table_path("samples")).file_uris())
    assert n_samples_files >= 7
    rep = compact_warehouse(wh.root, min_files=4)
    tables = {t["table"]: t for t in rep["tables"]}
    assert tables["drives"]["skipped"] and tables["drives"]["version_after"] == tables["drives"]["version_before"]
    assert tables["samples"]["files_after"] < n_samples_files and tables["drive_stats"]["files_after"] < 7
    assert wh.version() == dv == rep["dataset_version"]  # compaction makes no dataset version
    assert not wh._may_have_orphans()  # a compaction commit is no ingest's: no scan of every sample for orphans
    assert wh.samples_version_of(dv) == tables["samples"]["version_after"]  # the current dataset reads the new files
    assert wh.samples_version_of(pinned) < tables["samples"]["version_before"]  # the pinned one its own
    assert {v: _digest(wh.samples(v)) for v in (dv, pinned)} == before
    assert {v: _digest(wh.drives(v)) for v in (dv, pinned)} == drives_before
    after = read_table(wh, "drive_stats", DRIVE_STATS_SCHEMA)  # the rewritten files read as the schema's strings
    assert after.schema.field("drive_id").type == "string" and _digest(after.sort_by("drive_id")) == stats_before
    for path in DeltaTable(wh.table_path("samples"), version=tables["samples"]["version_before"]).file_uris():
        assert path.startswith("/") and __import__("os").path.isfile(path)  # no VACUUM: the small files remain


def test_a_second_compaction_has_nothing_to_do_and_the_next_night_commits_after_it(nights):
    wh = nights
    again = compact_warehouse(wh.root, min_files=4)
    assert all(t.get("skipped") for t in again["tables"] if t["table"] != "drives")
    compacted = DeltaTable(wh.table_path("samples")).version()
    n_before = wh.samples().num_rows
    r = ingest(sorted((SAMPLE_DIR / "cmap").glob("*/2007-*.csv.zst"))[7::8], PROFILE, wh.root, progress=False)
    assert r.n_samples > 0
    assert wh.samples_version_of(wh.version()) > compacted
    assert wh.samples().num_rows == n_before + r.n_samples


def test_streamed_drives_equal_the_filtered_read_and_skip_the_files_of_other_ingests(nights):
    import numpy as np
    import pyarrow.compute as pc

    from tasks.ingest.warehouse import _files_of_ingests

    wh = nights
    drives = wh.drives(columns=["drive_id", "ingest_id"])
    one = drives["ingest_id"][0].as_py()
    ids = drives.filter(pc.equal(drives["ingest_id"], one))["drive_id"].to_pylist()
    st = DeltaTable(wh.table_path("samples"), version=wh.samples_version_of(wh.version()))
    assert 0 < len(_files_of_ingests(st, {one})) < len(st.file_uris())
    streamed = {d: c for d, c in wh.stream_drives(None, ids, columns=("speed_mps", "grade_frac"))}
    read = {d: (v, g) for d, v, g in wh.iter_drive_grades(None, ids)}
    assert sorted(streamed) == sorted(read) == sorted(ids)
    for d, (v, g) in read.items():
        np.testing.assert_array_equal(streamed[d]["speed_mps"], v)
        assert (g is None) == (not np.isfinite(streamed[d]["grade_frac"]).all())
    every = dict(wh.stream_drives())
    assert len(every) == drives.num_rows and sum(c["speed_mps"].size for c in every.values()) == wh.samples().num_rows


def test_warehouse_compact_on_the_command_line_reports_every_table_as_json(nights, capsys, tmp_path):
    import json

    from equicycle.cli.app import main

    capsys.readouterr()
    assert main(["warehouse", "compact", "--warehouse", nights.root, "--min-files", "2", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["dataset_version"] == nights.version()
    assert {t["table"] for t in doc["tables"]} >= {"samples", "drives", "files", "drive_stats"}
    assert main(["warehouse", "compact", "--warehouse", str(tmp_path / "none"), "--json"]) != 0  # no warehouse: an error
