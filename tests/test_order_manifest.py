"""Lineage manifest helpers: seeds, hashes, code version, Delta table versions."""

from __future__ import annotations

import pyarrow as pa
from deltalake import write_deltalake

from tasks.order.manifest import (
    build_manifest,
    code_version,
    derive_seeds,
    file_entries,
    read_manifest,
    sha256_file,
    table_versions,
    verify_files,
    write_manifest,
)


def test_derived_seeds_are_reproducible_distinct_and_prefix_stable():
    a, b = derive_seeds(7, 5), derive_seeds(7, 5)
    assert a == b and len(set(a)) == 5
    assert derive_seeds(7, 3) == a[:3]
    assert derive_seeds(8, 3) != a[:3]
    assert all(0 <= s < 2**63 for s in a)


def test_code_version_names_the_package_and_commit():
    cv = code_version()
    assert cv["package"] == "equicycle" and cv["version"]
    assert cv["git_commit"] is None or len(cv["git_commit"]) == 40


def test_table_versions_reads_delta_tables_and_skips_missing(tmp_path):
    root = tmp_path / "wh"
    write_deltalake(str(root / "drives"), pa.table({"x": [1]}))
    write_deltalake(str(root / "drives"), pa.table({"x": [2]}), mode="append")
    assert table_versions(str(root)) == {"drives": 1}


def test_manifest_round_trip_and_tamper_detection(tmp_path):
    (tmp_path / "cycles").mkdir()
    f = tmp_path / "cycles" / "a.csv"
    f.write_text("t_s,speed_mps\n0,0\n")
    files = file_entries(tmp_path, [f])
    assert files == [{"path": "cycles/a.csv", "bytes": f.stat().st_size, "sha256": sha256_file(f)}]
    m = build_manifest(order={"order_id": "o"}, warehouse="wh", dataset_version=3, tables={"drives": 3},
                       tpm={"tpm_id": "abc"}, seeds={"order_seed": 1}, generation={}, cycles=[], files=files)
    write_manifest(tmp_path, m)
    back = read_manifest(tmp_path)
    assert back["warehouse"]["dataset_version"] == 3 and back["tpm"]["tpm_id"] == "abc"
    assert verify_files(tmp_path) == []
    f.write_text("t_s,speed_mps\n0,1\n")
    assert verify_files(tmp_path) == ["cycles/a.csv"]
