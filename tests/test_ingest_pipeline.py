"""End to end on the sample fleet: CMAP distance and trips, dedupe, quarantine, crash safety, pinning, CLI."""

from __future__ import annotations

import io
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from equicycle.cli import main
from tasks.ingest.profile import load_profile
from tasks.ingest.step import ingest
from tasks.ingest.warehouse import Warehouse

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "data" / "sample"
PROFILES = SAMPLE / "profiles"
CMAP = SAMPLE / "cmap"


@pytest.fixture(scope="module")
def cmap_wh(tmp_path_factory):
    root = tmp_path_factory.mktemp("wh_cmap")
    res = ingest([CMAP], PROFILES / "cmap.yaml", root, progress=False)
    return Warehouse(root), res


def _trips() -> pd.DataFrame:
    out = []
    for f in sorted(CMAP.glob("*/trips.csv.zst")):
        with pa.input_stream(str(f), compression="detect") as s:
            df = pd.read_csv(io.BytesIO(s.read()), usecols=["start_ts", "end_ts", "distance_total"])
        df["vehicle_id"] = f.parent.name
        out.append(df)
    t = pd.concat(out, ignore_index=True)
    for c in ("start_ts", "end_ts"):  # the survey logged Chicago local time
        t[c] = pd.to_datetime(t[c]).dt.tz_localize("America/Chicago").dt.tz_convert("UTC")
    t["distance_m"] = t["distance_total"] * 1609.344
    return t


def _match_trips(drives: pd.DataFrame, trips: pd.DataFrame) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For each trip: how many drives overlap it, and their distance; which drives overlap no trip."""
    t0 = pd.to_datetime(drives["start_time"])
    t1 = t0 + pd.to_timedelta(drives["duration_s"], unit="s")
    slack = pd.Timedelta(seconds=5)
    per, dist = [], []
    used = np.zeros(len(drives), bool)
    for _, tr in trips.iterrows():
        m = ((drives["vehicle_id"] == tr.vehicle_id) & (t0 < tr.end_ts + slack) & (t1 > tr.start_ts - slack)).to_numpy()
        used |= m
        per.append(m.sum())
        dist.append(drives.loc[m, "distance_m"].sum())
    return np.array(per), np.array(dist), ~used


def test_cmap_fleet_ingests_to_3578_km(cmap_wh):
    wh, res = cmap_wh
    assert len(res.ingested) == 48 and res.quarantined == [] and res.duplicates == []
    assert res.table_version == 0 == wh.version()
    km = wh.drives()["distance_m"].to_numpy().sum() / 1000
    assert km == pytest.approx(3578, rel=0.02)
    assert wh.samples().num_rows == res.n_samples == wh.drives()["n_samples"].to_numpy().sum()
    vehicles = set(wh.drives()["vehicle_id"].to_pylist())
    assert len(vehicles) == 22 and "4033363_3" in vehicles


def test_cmap_drives_cover_the_survey_trips(cmap_wh):
    """Default gap_s = 30 s: 543 drives for the survey's 241 trips. Every trip is covered by the drives
    that overlap it, with its distance to within 2 %, and no drive falls outside a trip. The extra drives
    come from GPS dropouts of 30–296 s inside survey trips (trips.csv max_gap_between_samples_s), which
    the survey bridges and our 30-s gap rule splits (see the gap_s = 300 test)."""
    wh, _ = cmap_wh
    drives = wh.drives().to_pandas()
    trips = _trips()
    assert len(trips) == 241
    per, dist, orphan = _match_trips(drives, trips)
    assert (per >= 1).all()
    np.testing.assert_allclose(dist, trips["distance_m"], rtol=0.02)
    assert not orphan.any()
    assert len(drives) > len(trips)


@pytest.mark.slow
def test_cmap_with_a_300s_gap_rule_reproduces_the_survey_trips(tmp_path):
    """With gap_s = 300 s (the survey's longest in-trip gap is 296 s) drives and trips are ~1:1."""
    prof = load_profile(PROFILES / "cmap.yaml").model_copy(
        update={"segmentation": load_profile(PROFILES / "cmap.yaml").segmentation.model_copy(update={"gap_s": 300.0})})
    res = ingest([CMAP], prof, tmp_path / "wh", progress=False)
    drives = Warehouse(tmp_path / "wh").drives().to_pandas()
    trips = _trips()
    per, dist, orphan = _match_trips(drives, trips)
    assert len(res.drive_ids) == pytest.approx(241, rel=0.03)
    assert (per == 1).mean() > 0.97
    np.testing.assert_allclose(dist, trips["distance_m"], rtol=0.02)


def test_reingest_adds_nothing(cmap_wh):
    wh, first = cmap_wh
    again = ingest([CMAP / "4033363_3", CMAP / "4033363_1"], PROFILES / "cmap.yaml", wh, progress=False)
    assert again.ingested == [] and again.quarantined == []
    assert len(again.duplicates) == 5
    assert again.table_version == first.table_version == wh.version()


def _make_bad_batch(folder: Path, good: Path, suffix: str) -> dict[str, Path]:
    folder.mkdir(parents=True)
    g = folder / f"good{suffix}"
    shutil.copyfile(good, g)
    data = good.read_bytes()
    files = {"good": g, "zero": folder / f"zero{suffix}", "truncated": folder / f"truncated{suffix}",
             "garbage": folder / f"garbage{suffix}"}
    files["zero"].write_bytes(b"")
    files["truncated"].write_bytes(data[: len(data) // 2 + 7])  # not on a record boundary
    files["garbage"].write_bytes(np.random.default_rng(7).integers(0, 256, 4096, dtype=np.uint8).tobytes())
    return files


@pytest.mark.parametrize("fmt, good, profile", [
    ("csv", CMAP / "4033363_3" / "2007-08-20.csv.zst", "cmap.yaml"),
    ("rosbag1", SAMPLE / "ros" / "robot_localization_test1_husky.bag", "husky_bag_odom.yaml"),
    ("mcap", SAMPLE / "ros" / "robot_localization_test1_husky_odom_fix.zstd.mcap", "husky_mcap_odom.yaml"),
    ("rosbag2", SAMPLE / "ros" / "autoware_bag_ego_trajectory.db3", "autoware_db3.yaml"),
    ("can", SAMPLE / "can" / "cmap_4033363_3_2007-08-22_prius.log", "can_prius.yaml"),
    ("can", SAMPLE / "can" / "cmap_4033363_3_2007-08-22_prius.blf", "can_prius.yaml"),
])
def test_zero_length_truncated_and_garbage_files_are_quarantined_and_the_rest_goes_in(tmp_path, fmt, good, profile):
    suffix = "".join(good.suffixes[-2:]) if good.name.endswith(".csv.zst") else good.suffix
    files = _make_bad_batch(tmp_path / "batch", good, suffix)
    prof = load_profile(PROFILES / profile)
    res = ingest([files["good"], files["zero"], files["truncated"], files["garbage"]], prof, tmp_path / "wh",
                 progress=False)
    assert [r["file"] for r in res.ingested] == [str(files["good"])]
    assert len(res.ingested[0]["drive_ids"]) >= 1
    q = {Path(r["file"]).stem.split(".")[0]: r for r in res.quarantined}
    assert set(q) == {"zero", "truncated", "garbage"}, res.quarantined
    assert "zero-length" in q["zero"]["reason"]
    for r in q.values():
        assert r["reason"] and str(tmp_path) in r["reason"] or "zero-length" in r["reason"]
    wh = Warehouse(tmp_path / "wh")
    qt = wh.quarantine().to_pylist()
    assert sorted(Path(r["file"]).name for r in qt) == sorted(files[k].name for k in ("zero", "truncated", "garbage"))
    assert all(r["reason"] and r["error"] for r in qt)
    assert wh.version() == 0 and wh.drives().num_rows == len(res.ingested[0]["drive_ids"])


def test_dbc_without_the_signal_and_missing_topic_are_quarantined(tmp_path):
    can_prof = load_profile(PROFILES / "can_prius.yaml").model_dump(exclude={"base_dir", "source"})
    can_prof["speed"] = {"dbc": str(SAMPLE / "can" / "opendbc_toyota_prius_2010_pt.dbc"), "message": "SPEED",
                         "signal": "NO_SUCH_SIGNAL"}
    res = ingest([SAMPLE / "can" / "cmap_4033363_3_2007-08-22_prius.log"], {k: v for k, v in can_prof.items()
                                                                          if v not in (None, [], {})},
                 tmp_path / "wh", progress=False)
    assert res.ingested == [] and len(res.quarantined) == 1
    assert "NO_SUCH_SIGNAL" in res.quarantined[0]["reason"]
    ros = {"format": "rosbag1", "speed": {"topic": "/no/such/topic", "field": "twist.twist.linear.x"}}
    res2 = ingest([SAMPLE / "ros" / "robot_localization_test1_husky.bag"], ros, tmp_path / "wh", progress=False)
    assert len(res2.quarantined) == 1 and "/no/such/topic" in res2.quarantined[0]["reason"]
    assert "/husky_velocity_controller/odom" in res2.quarantined[0]["reason"]  # says what is there
    assert Warehouse(tmp_path / "wh").version() is None  # nothing committed


def test_missing_path_is_quarantined_not_fatal(tmp_path):
    res = ingest([tmp_path / "nope.csv", CMAP / "4033363_1"], PROFILES / "cmap.yaml", tmp_path / "wh", progress=False)
    assert len(res.ingested) == 1 and len(res.quarantined) == 1
    assert "no such file" in res.quarantined[0]["reason"]


_KILL_SCRIPT = """
import os, sys
sys.path.insert(0, {root!r})
from tasks.ingest import warehouse
def killed(self, drives, meta):
    os._exit(137)  # the process dies after the samples commit, before the drives commit
warehouse.Warehouse._append_drives = killed
from tasks.ingest.step import ingest
ingest(sys.argv[3:], sys.argv[1], sys.argv[2], progress=False)
"""


def test_kill_between_samples_and_drives_commit_leaves_previous_version_intact(tmp_path):
    root = tmp_path / "wh"
    first = ingest([CMAP / "4033363_1"], PROFILES / "cmap.yaml", root, progress=False)
    wh = Warehouse(root)
    before_drives = wh.drives()
    before_samples = wh.samples()
    script = tmp_path / "kill.py"
    script.write_text(_KILL_SCRIPT.format(root=str(ROOT)))
    batch = [str(CMAP / "4033363_3")]
    proc = subprocess.run([sys.executable, str(script), str(PROFILES / "cmap.yaml"), str(root), *batch],
                          capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert proc.returncode == 137, proc.stderr
    # orphan samples were written ...
    from deltalake import DeltaTable
    assert DeltaTable(wh.table_path("samples")).version() == 1
    # ... but the dataset is the previous one
    assert wh.version() == first.table_version == 0
    assert wh.drives().equals(before_drives)
    assert wh.samples().equals(before_samples)
    # re-ingest: everything goes in once, no duplicate samples from the orphans
    again = ingest(batch, PROFILES / "cmap.yaml", root, progress=False)
    assert again.table_version == 1 and len(again.ingested) == 4 and again.duplicates == []
    d = wh.drives()
    assert len(set(d["drive_id"].to_pylist())) == d.num_rows
    s = wh.samples(columns=["speed_mps"]).to_pandas()
    counts = s.groupby("drive_id").size()
    expected = d.to_pandas().set_index("drive_id")["n_samples"]
    pd.testing.assert_series_equal(counts.sort_index(), expected.sort_index(), check_names=False)
    # version pinning returns the older dataset
    assert wh.drives(version=0).equals(before_drives)
    assert wh.samples(version=0).equals(before_samples)
    assert [h["version"] for h in wh.history()] == [1, 0]


def test_cli_json_ingest_list_export_versions(tmp_path, capsys):
    w = str(tmp_path / "wh")
    assert main(["ingest", str(CMAP / "4033363_1"), "--profile", str(PROFILES / "cmap.yaml"), "-w", w, "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["table_version"] == 0 and len(out["ingested"]) == 1 and out["quarantined"] == []
    assert set(out["ingested"][0]) >= {"file", "drive_ids", "samples"}
    assert main(["drives", "list", "-w", w, "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert len(rows) == len(out["ingested"][0]["drive_ids"])
    assert set(rows[0]) >= {"drive_id", "vehicle_id", "source_file", "source_sha256", "source_format", "duration_s",
                            "distance_m", "max_speed_mps", "mean_pos_speed_mps", "tags"}
    assert rows[0]["tags"]["region"] == "chicago" and rows[0]["source_format"] == "csv"
    did = rows[0]["drive_id"]
    assert main(["drives", "export", did, "--out", str(tmp_path / "d.parquet"), "-w", w, "--json"]) == 0
    exp = json.loads(capsys.readouterr().out)
    tab = pq.read_table(tmp_path / "d.parquet")
    assert tab.column_names == ["t_s", "speed_mps"] and tab.num_rows == exp["samples"] == rows[0]["n_samples"]
    assert tab.schema.field("speed_mps").metadata[b"unit"] == b"m/s"
    assert np.sum(tab["speed_mps"].to_numpy()) == pytest.approx(rows[0]["distance_m"])
    assert main(["drives", "export", did, "--out", str(tmp_path / "d.csv"), "-w", w]) == 0
    assert (tmp_path / "d.csv").read_text().splitlines()[0] == '"t_s","speed_mps"'
    capsys.readouterr()
    assert main(["warehouse", "versions", "-w", w, "--json"]) == 0
    hist = json.loads(capsys.readouterr().out)
    assert hist[0]["version"] == 0 and hist[0]["n_ingested"] == 1
    assert main(["drives", "export", "nope-0000", "--out", str(tmp_path / "x.csv"), "-w", w, "--json"]) == 2
    err = json.loads(capsys.readouterr().out)
    assert err["ok"] is False and err["error"] == "WarehouseError"


def test_two_concurrent_ingests_of_overlapping_files_commit_each_file_once(tmp_path):
    import threading

    root = tmp_path / "wh"
    a = [CMAP / "4033363_1", CMAP / "4115766_2"]
    b = [CMAP / "4115766_2", CMAP / "4116361_1"]
    barrier = threading.Barrier(2, timeout=60)
    entered: set[int] = set()

    def first_file(_p):  # both runs have taken their duplicate snapshot before either commits
        if threading.get_ident() not in entered:
            entered.add(threading.get_ident())
            barrier.wait()

    results, errors = {}, []

    def run(name, paths):
        try:
            results[name] = ingest(paths, PROFILES / "cmap.yaml", root, progress=False, on_file=first_file)
        except BaseException as e:  # noqa: BLE001 - reported below
            errors.append(e)

    threads = [threading.Thread(target=run, args=(n, p)) for n, p in (("a", a), ("b", b))]
    for t in threads:
        t.start()
    for t in threads:
        t.join(120)
    assert not errors, errors
    ra, rb = results["a"], results["b"]
    wh = Warehouse(root)
    assert sorted([ra.table_version, rb.table_version]) == [0, 1]
    # the shared file went in once, through whichever run committed first; the other reports it
    shared = {r["sha256"] for r in ra.ingested} & {r["sha256"] for r in rb.ingested}
    assert shared == set()
    late = [d for r in (ra, rb) for d in r.duplicates]
    assert len(late) == 1 and late[0]["committed_meanwhile"] is True and "4115766_2" in late[0]["file"]
    files = wh.files()
    assert files.num_rows == len(set(files["sha256"].to_pylist())) == len(ra.ingested) + len(rb.ingested) == 3
    d = wh.drives()
    assert d.num_rows == len(set(d["drive_id"].to_pylist())) == len(ra.drive_ids) + len(rb.drive_ids)
    assert set(d["source_sha256"].to_pylist()) <= set(files["sha256"].to_pylist())
    assert wh.orphan_samples() == 0
    s = wh.samples(columns=["speed_mps"]).to_pandas()
    expected = d.to_pandas().set_index("drive_id")["n_samples"]
    pd.testing.assert_series_equal(s.groupby("drive_id").size().sort_index(), expected.sort_index(),
                                   check_names=False)
    h = {e["ingest_id"]: e for e in wh.history()}
    loser = ra if ra.duplicates else rb
    assert h[loser.ingest_id]["n_duplicates"] == 1 and h[loser.ingest_id]["n_drives"] == len(loser.drive_ids)


@pytest.mark.parametrize("repair_by", ["the next ingest", "warehouse cleanup"])
def test_orphans_of_a_killed_run_are_cleaned_up_and_pinned_versions_read_the_same(tmp_path, capsys, repair_by):
    from deltalake import DeltaTable

    root = tmp_path / "wh"
    ingest([CMAP / "4033363_1"], PROFILES / "cmap.yaml", root, progress=False)
    wh = Warehouse(root)
    pinned = {0: (wh.drives(version=0), wh.samples(version=0))}
    script = tmp_path / "kill.py"
    script.write_text(_KILL_SCRIPT.format(root=str(ROOT)))
    proc = subprocess.run([sys.executable, str(script), str(PROFILES / "cmap.yaml"), str(root),
                           str(CMAP / "4116361_1")], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert proc.returncode == 137, proc.stderr
    killed_rows = DeltaTable(wh.table_path("samples")).to_pyarrow_table(
        columns=["k"], engine="datafusion").num_rows - pinned[0][1].num_rows
    assert killed_rows > 0 and wh.orphan_samples() == killed_rows
    sv = DeltaTable(wh.table_path("samples")).version()
    if repair_by == "warehouse cleanup":
        assert main(["warehouse", "cleanup", "-w", str(root), "--json"]) == 0
        out = json.loads(capsys.readouterr().out)
        assert out["rows_removed"] == killed_rows and out["samples_version"] == sv + 1
        assert out["dataset_version"] == wh.version() == 0 and wh.orphan_samples() == 0
    res = ingest([CMAP / "4115766_2"], PROFILES / "cmap.yaml", root, progress=False)
    # the next ingest removes them first, and says so (not as duplicates)
    assert res.repairs["orphan_samples_removed"] == (killed_rows if repair_by == "the next ingest" else 0)
    assert res.duplicates == [] and wh.version() == 1 and wh.orphan_samples() == 0
    pinned[1] = (wh.drives(version=1), wh.samples(version=1))
    for v, (dv, sv_) in pinned.items():
        assert wh.drives(version=v).equals(dv) and wh.samples(version=v).equals(sv_)
    # the killed batch re-ingests cleanly afterwards
    again = ingest([CMAP / "4116361_1"], PROFILES / "cmap.yaml", root, progress=False)
    assert again.table_version == 2 and len(again.ingested) == 1 and wh.orphan_samples() == 0
    assert again.repairs == {"files_repaired": 0, "orphan_samples_removed": 0}
    assert wh.samples(version=0).equals(pinned[0][1]) and wh.samples(version=1).equals(pinned[1][1])
    assert main(["warehouse", "cleanup", "-w", str(root)]) == 0
    assert "0 orphan samples" in capsys.readouterr().out


_KILL_BEFORE_FILES = """
import os, sys
sys.path.insert(0, {root!r})
from tasks.ingest import warehouse
real = warehouse.Warehouse._append
def append(self, name, tab, meta=None):
    if name == "files":
        os._exit(137)  # the process dies after the drives commit (the new dataset version), before the files one
    return real(self, name, tab, meta)
warehouse.Warehouse._append = append
from tasks.ingest.step import ingest
ingest(sys.argv[3:], sys.argv[1], sys.argv[2], progress=False)
"""


@pytest.mark.parametrize("repair_by", ["the next ingest", "warehouse cleanup"])
def test_a_kill_between_the_drives_and_the_files_commit_is_repaired(tmp_path, repair_by, capsys):
    root = tmp_path / "wh"
    script = tmp_path / "kill.py"
    script.write_text(_KILL_BEFORE_FILES.format(root=str(ROOT)))
    proc = subprocess.run([sys.executable, str(script), str(PROFILES / "cmap.yaml"), str(root),
                           str(CMAP / "4033363_1")], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert proc.returncode == 137, proc.stderr
    wh = Warehouse(root)
    assert wh.version() == 0 and wh.files().num_rows == 0  # drives committed, the files table never written
    n_drives = wh.drives().num_rows
    if repair_by == "the next ingest":
        res = ingest([CMAP / "4033363_3", CMAP / "4033363_1"], PROFILES / "cmap.yaml", root, progress=False)
        assert res.table_version == 1 and res.repairs["files_repaired"] == 1
        assert res.duplicates == [] and len(res.recovered) == 1 and "4033363_1" in res.recovered[0]["file"]
    else:
        assert main(["warehouse", "cleanup", "--warehouse", str(root), "--json"]) == 0
        assert json.loads(capsys.readouterr().out)["files_repaired"] == 1
    files = wh.files().to_pylist()
    repaired = [f for f in files if f["file"].endswith("4033363_1") or "4033363_1/" in f["file"]]
    assert sum(f["n_drives"] for f in repaired) == n_drives and all("interrupted commit" in f["notes"] for f in repaired)
    assert ingest([CMAP / "4033363_1"], PROFILES / "cmap.yaml", root, progress=False).ingested == []  # not twice


def test_a_file_whose_drives_were_all_refused_is_ingested_again_with_a_fixed_profile(tmp_path):
    """The quarantine message says how to fix the profile; doing so must work, not say 'duplicate'."""
    t = np.arange(300.0)
    v = 45 * (1 - np.cos(2 * np.pi * t / 100)) / 2
    v[150:170] = -40.0
    f = tmp_path / "reversing.csv"
    f.write_text("t,v\n" + "".join(f"{a},{b}\n" for a, b in zip(t, v)))
    prof = {"format": "csv", "speed": {"time_column": "t", "time_unit": "s", "speed_column": "v", "speed_unit": "kmh"}}
    first = ingest([f], prof, tmp_path / "wh", progress=False)
    assert first.drive_ids == [] and "signed_speed" in first.quarantined[0]["reason"]
    again = ingest([f], prof | {"limits": {"signed_speed": True}}, tmp_path / "wh", progress=False)
    assert len(again.drive_ids) == 1 and again.duplicates == []


def test_a_batch_that_stages_its_samples_in_chunks_commits_the_same_dataset(tmp_path, monkeypatch):
    """With tiny chunks every few files' samples go ahead of the commit; the dataset (one version,
    its drives and every sample) equals the unchunked one, and the history counts all samples."""
    import tasks.ingest.step as ing

    batch = [CMAP / "4033363_1", CMAP / "4033363_3"]
    plain = ingest(batch, PROFILES / "cmap.yaml", tmp_path / "plain", progress=False)
    monkeypatch.setattr(ing, "SAMPLES_CHUNK_ROWS", 2000)
    chunked = ingest(batch, PROFILES / "cmap.yaml", tmp_path / "chunked", progress=False)
    assert chunked.table_version == plain.table_version == 0
    a, b = Warehouse(tmp_path / "plain"), Warehouse(tmp_path / "chunked")
    from deltalake import DeltaTable

    assert DeltaTable(b.table_path("samples")).version() > 1  # really staged in several appends
    cols = ["drive_id", "k", "t_s", "speed_mps"]
    assert a.samples(0, columns=cols).equals(b.samples(0, columns=cols))
    assert a.drives(columns=["drive_id", "n_samples"]).sort_by("drive_id").equals(
        b.drives(columns=["drive_id", "n_samples"]).sort_by("drive_id"))
    assert b.history()[0]["n_samples"] == chunked.n_samples == plain.n_samples


def test_four_concurrent_overlapping_ingests_into_a_local_warehouse_record_each_file_once(tmp_path):
    """Four runs take their duplicate snapshot together (a barrier at their first file), then race to
    commit under the warehouse's commit lock: every file's drives go in once, every run reports the rest."""
    import threading

    root = tmp_path / "wh"
    vehicles = [CMAP / v for v in ("4033363_1", "4115766_2", "4116361_1", "4105836_2")]
    batches = [[vehicles[i], vehicles[(i + 1) % 4]] for i in range(4)]  # every folder in two batches
    barrier = threading.Barrier(4, timeout=60)
    entered: set[int] = set()

    def first_file(_p):
        if threading.get_ident() not in entered:
            entered.add(threading.get_ident())
            barrier.wait()

    results = [None] * 4
    threads = [threading.Thread(target=lambda i=i: results.__setitem__(
        i, ingest(batches[i], PROFILES / "cmap.yaml", root, progress=False, on_file=first_file))) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(180)
    assert all(r is not None for r in results)
    wh = Warehouse(root)
    d = wh.drives(columns=["drive_id", "source_sha256"])
    assert len(d["drive_id"].to_pylist()) == len(set(d["drive_id"].to_pylist()))
    files = wh.files()["sha256"].to_pylist()
    assert len(files) == len(set(files))
    ingested = [r["sha256"] for res in results for r in res.ingested]
    assert len(ingested) == len(set(ingested)) and set(ingested) == set(files)
    assert sum(len(res.duplicates) for res in results) == len(ingested)  # each file also came in a second batch


def test_drives_list_prints_a_page_one_line_per_drive_with_the_count(tmp_path, capsys):
    """544 drives printed 7,072 lines (a 13-line block per drive at 80 columns, issue 36): now a page of
    one-line rows that fits 80 columns, the count, and how to get the next page."""
    w = str(tmp_path / "wh")
    assert main(["ingest", str(CMAP / "4107032_1"), "--profile", str(PROFILES / "cmap.yaml"), "-w", w, "--json"]) == 0
    n = sum(len(f["drive_ids"]) for f in json.loads(capsys.readouterr().out)["ingested"])
    assert n >= 4
    assert main(["drives", "list", "-w", w, "--json"]) == 0
    ids = [r["drive_id"] for r in json.loads(capsys.readouterr().out)]
    assert len(ids) == n  # --json: every drive, unless --limit is given
    assert main(["drives", "list", "-w", w, "--limit", "2", "--offset", "1"]) == 0
    text = capsys.readouterr().out
    body = [x for x in text.splitlines() if x.startswith("│")]
    assert len(body) == 2 and all(len(x) <= 80 for x in text.splitlines())
    assert ids[1] in body[0] and ids[2] in body[1]  # one line per drive, its id whole
    assert f"drives 2–3 of {n}" in text and ("next page: --offset 3" in text) == (n > 3)
    assert main(["drives", "list", "-w", w, "--limit", "2", "--offset", "1", "--json"]) == 0
    assert [r["drive_id"] for r in json.loads(capsys.readouterr().out)] == ids[1:3]


def test_ingesting_stored_files_again_says_they_are_stored_where_and_as_which_drives(tmp_path, capsys):
    """After `make demo`, walk-through step 1 was a bare "48 duplicates" (issue 36)."""
    w = tmp_path / "wh"
    args = ["ingest", str(CMAP / "4107032_1"), "--profile", str(PROFILES / "cmap.yaml"), "-w", str(w)]
    assert main([*args, "--json"]) == 0
    first = json.loads(capsys.readouterr().out)
    n_files = len(first["ingested"])
    one = first["ingested"][0]
    assert main(args) == 0
    text = " ".join(capsys.readouterr().out.split())  # the lines as read, whatever the width
    assert f"nothing new: all {n_files} files are already stored in the warehouse {w}" in text
    assert f"4107032_1/{Path(one['file']).name}" in text and one["drive_ids"][0] in text
