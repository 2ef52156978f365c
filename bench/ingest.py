"""Ingest throughput per format, beside the bare library read of the same file in the same run.

For each file: ``bare`` is the library alone iterating every record without decoding
(pyarrow.csv.read_csv; python-can's reader; rosbags' rosbag1 / rosbag2 Reader.messages(), also
plain sqlite3 over the db3 messages table as a second, harder baseline; mcap's iter_messages(); for MDF,
asammdf reading *and decoding* the file: ``MDF(f).extract_bus_logging`` with the same DBC then
``get("SPEED")`` for bus logging, ``MDF(f).get("VehicleSpeed")`` for decoded signals); ``reader`` is our reader (decode the speed
signal into a RawTrace); ``reader+norm`` adds normalisation to 1 Hz drives. Each is timed best of
``--repeat`` runs, the three interleaved round by round so that a burst of load on a shared machine
hits all of them alike (warm caches: DBC parse and rosbags type generation are cached across files,
as in a fleet ingest). Both sides read the same bytes: for ``.csv.zst`` files pyarrow.csv
decompresses on both sides (it detects the suffix), so decompression is counted on both. The ratio is bare time / our time (≥ 0.5 is the goal). A full ``ingest()``
into a fresh warehouse (sha256 + read + normalise + Delta commits) is timed once per format.

    .venv/bin/python bench/ingest.py            # ~30 s on a loaded 2-core box
    .venv/bin/python bench/ingest.py --quick    # one repeat
    .venv/bin/python bench/ingest.py --only csv # rows whose name contains "csv"
    .venv/bin/python bench/ingest.py --only mdf --mdf-big-mb 1024   # + peak RSS on a generated 1-GB MF4

MDF memory (``--mdf-big-mb N``, not part of the default run: writing 1 GB takes about a minute and
2 GB of temporary disk): a bus-logging MF4 of N MB is generated (uncompressed ``CAN_DataFrame``
records as a CANedge writes them: Prius ``SPEED`` at 50 Hz among 40 other ids at 50 Hz, the sample
trip repeated with 60-s stops), then read + normalised in a child process whose peak RSS
(``VmHWM``) is printed beside the file size (goal: ≤ 1.5 GB for 1 GB), and the same for a full
``ingest()`` into a fresh warehouse; both against a bare child that only imports the reader.
"""

from __future__ import annotations

import argparse
import sqlite3
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from datetime import UTC

from tasks.ingest.normalise import normalise  # noqa: E402
from tasks.ingest.profile import load_profile  # noqa: E402
from tasks.ingest.readers import read_source  # noqa: E402
from tasks.ingest.step import ingest  # noqa: E402

SHARED = ROOT.parent / "shared" / "data"
SAMPLE = ROOT / "data" / "sample"
PROFILES = SAMPLE / "profiles"
TPROFILES = ROOT / "tests" / "profiles"


def bare_csv(p: Path) -> None:
    import pyarrow.csv as pacsv

    pacsv.read_csv(str(p))


def bare_can(p: Path) -> None:
    import can

    for _ in can.LogReader(str(p)):
        pass


def bare_rosbag1(p: Path) -> None:
    from rosbags.rosbag1 import Reader

    with Reader(p) as r:
        for _ in r.messages():
            pass


def bare_db3(p: Path) -> None:
    """rosbags' rosbag2 Reader over the bare .db3 (the library our reader uses), all messages raw."""
    from rosbags.rosbag2 import Reader

    with Reader(p) as r:
        for _ in r.messages():
            pass


def bare_db3_sqlite(p: Path) -> None:
    con = sqlite3.connect(f"file:{p}?mode=ro", uri=True)
    try:
        for _ in con.execute("SELECT topic_id, timestamp, data FROM messages"):
            pass
    finally:
        con.close()


def bare_mcap(p: Path) -> None:
    from mcap.reader import make_reader

    with open(p, "rb") as fh:
        for _ in make_reader(fh).iter_messages():
            pass


DBC = SAMPLE / "can" / "opendbc_toyota_prius_2010_pt.dbc"


def bare_mdf_bus(p: Path) -> None:
    """asammdf alone: read the frames and decode them with the DBC (every message of it), take SPEED."""
    from asammdf import MDF

    with MDF(p) as m:
        out = m.extract_bus_logging({"CAN": [(str(DBC), 0)]})
        out.get("SPEED", raw=False).samples.sum()
        out.close()


def bare_mdf_signal(p: Path) -> None:
    from asammdf import MDF

    with MDF(p) as m:
        m.get("VehicleSpeed").samples.sum()


def cases() -> list[tuple[str, list[Path], Path, object]]:
    out = []
    cmap_shared = sorted((SHARED / "real_world" / "cmap_subset").glob("*/2*.csv"))
    if cmap_shared:
        out.append(("csv (CMAP day files)", cmap_shared, PROFILES / "cmap.yaml", bare_csv))
    out.append(("csv.zst (CMAP sample, zstd)", sorted((SAMPLE / "cmap").glob("*/2*.csv.zst")),
                PROFILES / "cmap.yaml", bare_csv))
    gt = SHARED / "can" / "logs" / "eldominio_gt350_vsslog.trc"
    if gt.is_file():
        out.append(("can trc (GT350, 50 Hz of 1 id)", [gt], TPROFILES / "gt350_trc.yaml", bare_can))
    out.append(("can candump (derived)", [SAMPLE / "can" / "cmap_4033363_3_2007-08-22_prius.log"],
                PROFILES / "can_prius.yaml", bare_can))
    out.append(("can blf (derived)", [SAMPLE / "can" / "cmap_4033363_3_2007-08-22_prius.blf"],
                PROFILES / "can_prius.yaml", bare_can))
    out.append(("rosbag1 bz2 (Husky)", [SAMPLE / "ros" / "robot_localization_test1_husky.bag"],
                PROFILES / "husky_bag_odom.yaml", bare_rosbag1))
    out.append(("rosbag2 db3 (Autoware)", [SAMPLE / "ros" / "autoware_bag_ego_trajectory.db3"],
                PROFILES / "autoware_db3.yaml", bare_db3))
    out.append(("rosbag2 db3 vs raw sqlite3", [SAMPLE / "ros" / "autoware_bag_ego_trajectory.db3"],
                PROFILES / "autoware_db3.yaml", bare_db3_sqlite))
    mc = SHARED / "ros" / "derived" / "robot_localization_test1_husky_odom_fix.mcap"
    if mc.is_file():
        out.append(("mcap uncompressed (Husky)", [mc], PROFILES / "husky_mcap_odom.yaml", bare_mcap))
    out.append(("mcap zstd (Husky)", [SAMPLE / "ros" / "robot_localization_test1_husky_odom_fix.zstd.mcap"],
                PROFILES / "husky_mcap_odom.yaml", bare_mcap))
    mdf = SAMPLE / "mdf"
    out.append(("mdf bus logging (derived)", [mdf / "cmap_4033363_3_2007-08-22_prius_can.mf4"],
                PROFILES / "mdf_prius.yaml", bare_mdf_bus))
    out.append(("mdf decoded signals (derived)", [mdf / "cmap_4033363_3_2007-08-22_prius_signals.mf4"],
                PROFILES / "mdf_prius.yaml", bare_mdf_signal))
    out.append(("mdf bus logging (generated 20 MB)", [_generated("bus")], PROFILES / "mdf_prius.yaml", bare_mdf_bus))
    out.append(("mdf decoded signals (gen. 2 h x 20 ch)", [_generated("signals")], PROFILES / "mdf_prius.yaml",
                bare_mdf_signal))
    return out


_GEN: dict[str, Path] = {}


def _generated(kind: str) -> Path:
    """Bench-sized MF4 files, written once per run into a temp folder: a 20-MB bus-logging file
    (:func:`write_big_mdf`), and a test-bench style decoded-signal file (2 h at 50 Hz, 20 channels
    in one group: ``VehicleSpeed`` raw uint16 with a linear conversion to km/h, 19 float channels)."""
    if kind in _GEN:
        return _GEN[kind]
    import atexit
    import shutil
    from datetime import datetime

    import numpy as np
    from asammdf import MDF, Signal

    d = Path(tempfile.mkdtemp(prefix="equicycle-bench-mdf-"))
    atexit.register(shutil.rmtree, d, True)
    f = d / f"{kind}.mf4"
    if kind == "bus":
        write_big_mdf(f, 20)
    else:
        t = np.arange(0, 7200, 0.02)
        v = 50 * (1 - np.cos(2 * np.pi * t / 300)) * (np.mod(t, 900) < 840)
        rng = np.random.default_rng(24)
        m = MDF(version="4.11")
        m.header.start_time = datetime.fromtimestamp(1187801504, tz=UTC)
        sigs = [Signal(np.round(v / 0.01).astype(np.uint16), t, name="VehicleSpeed", unit="km/h",
                       conversion={"a": 0.01, "b": 0.0})]
        sigs += [Signal(rng.normal(size=t.size), t, name=f"Channel_{k:02d}", unit="V") for k in range(19)]
        m.append(sigs, acq_name="bench_50Hz", common_timebase=True)
        m.save(f, overwrite=True, compression=0)
        m.close()
    _GEN[kind] = f
    return f


def best(fns, repeat: int) -> list[float]:
    """Best time of each function over ``repeat`` rounds; every round runs each function once."""
    ts = [float("inf")] * len(fns)
    for _ in range(repeat):
        for i, fn in enumerate(fns):
            t0 = time.perf_counter()
            fn()
            ts[i] = min(ts[i], time.perf_counter() - t0)
    return ts


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5, help="rounds; the best of each is kept (default 5)")
    ap.add_argument("--quick", action="store_true", help="one repeat")
    ap.add_argument("--only", default=None, help="run only the rows whose name contains this text")
    ap.add_argument("--mdf-big-mb", type=float, default=None,
                    help="also generate a bus-logging MF4 of this many MB and print the reader's peak RSS")
    ap.add_argument("--mdf-big-dir", type=Path, default=None,
                    help="folder for that file (default: a temp folder); a big_<N>MB.mf4 already there is reused")
    ap.add_argument("--mdf-big-keep", action="store_true", help="keep the generated file")
    args = ap.parse_args()
    repeat = 1 if args.quick else args.repeat
    print(f"{'format':34s} {'MB':>6s} {'bare MB/s':>10s} {'reader MB/s':>12s} {'ratio':>6s} "
          f"{'+norm MB/s':>11s} {'ratio':>6s} {'ingest MB/s':>12s}")
    worst = None
    for name, files, prof_path, bare in cases():
        if args.only and args.only not in name:
            continue
        prof = load_profile(prof_path)
        mb = sum(f.stat().st_size for f in files) / 1e6
        for f in files:  # warm-up: DBC parse, type generation, OS cache
            read_source(f, prof)
        t_bare, t_read, t_norm = best([lambda: [bare(f) for f in files],
                                       lambda: [read_source(f, prof) for f in files],
                                       lambda: [normalise(read_source(f, prof)[1], prof.segmentation) for f in files]],
                                      repeat)
        with tempfile.TemporaryDirectory() as d:
            t0 = time.perf_counter()
            res = ingest(files, prof, d, progress=False)
            t_ing = time.perf_counter() - t0
            assert not res.quarantined, res.quarantined
        r1, r2 = t_bare / t_read, t_bare / t_norm
        if bare is not bare_db3_sqlite:  # the raw-sqlite3 row is an extra, stricter reference
            worst = r2 if worst is None else min(worst, r2)
        print(f"{name:34s} {mb:6.2f} {mb / t_bare:10.1f} {mb / t_read:12.1f} {r1:6.2f} {mb / t_norm:11.1f} "
              f"{r2:6.2f} {mb / t_ing:12.1f}")
    if worst is not None:
        print(f"worst reader+norm / bare-library ratio: {worst:.2f} (goal ≥ 0.50; the raw-sqlite3 row, which skips "
              f"rosbags entirely, is shown for reference)")
    if args.mdf_big_mb:
        mdf_memory(args.mdf_big_mb, args.mdf_big_dir, args.mdf_big_keep)


# --------------------------------------------------------------------------- MDF memory on a big file

def write_big_mdf(path: Path, mb: float, chunk_s: float = 600.0) -> tuple[int, int]:
    """A bus-logging MF4 of about ``mb`` MB, written chunk by chunk (bounded memory); (frames, SPEED frames)."""
    from datetime import datetime

    import numpy as np
    import pandas as pd
    from asammdf import MDF, Signal

    sys.path.insert(0, str(SAMPLE / "mdf"))
    import make_mdf

    trip = pd.read_csv(SAMPLE / "can" / "cmap_trip.csv")
    t_trip, v_trip = trip["t_s"].to_numpy(), trip["speed_mps"].to_numpy()
    period = t_trip[-1] + 60.0  # the trip, then a 60-s stop
    others = np.array([0x100 + 7 * k for k in range(40)], dtype=np.uint32)
    rec_bytes = make_mdf.CAN_DATAFRAME.itemsize + 8  # + the master
    n_total = int(mb * 1e6 / rec_bytes)
    start = 1187801504.0
    rng = np.random.default_rng(24)
    m = MDF(version="4.11")
    m.header.start_time = datetime.fromtimestamp(start, tz=UTC)
    src = make_mdf.bus_source("CAN1")
    written = n_speed = 0
    first = True
    t_next = 0.0
    while written < n_total:
        n_ticks = int(min(chunk_s * 50, (n_total - written) / (1 + others.size))) or 1
        ticks = t_next + np.arange(n_ticks) / 50.0
        t_next = ticks[-1] + 1 / 50.0
        ids = np.concatenate([np.full(n_ticks, 0xB4, np.uint32), np.repeat(others, n_ticks)])
        t = np.concatenate([ticks] + [ticks + 1e-4 * (k + 1) for k in range(others.size)])
        order = np.argsort(t, kind="stable")
        t, ids = t[order], ids[order]
        rec = np.zeros(t.size, dtype=make_mdf.CAN_DATAFRAME)
        rec["CAN_DataFrame.BusChannel"] = 1
        rec["CAN_DataFrame.ID"] = ids
        rec["CAN_DataFrame.DLC"] = 8
        rec["CAN_DataFrame.DataLength"] = 8
        data = rec["CAN_DataFrame.DataBytes"]
        data[:, :8] = rng.integers(0, 256, size=(t.size, 8), dtype=np.uint8)
        sp = ids == 0xB4
        v_mph = np.interp(np.mod(t[sp], period), t_trip, v_trip, right=0.0) / 0.44704
        raw = np.round(v_mph / 0.0062).astype(np.uint16)
        data[sp, :8] = 0
        data[sp, 5] = raw >> 8   # SPEED: 47|16@0+ (Motorola): MSB in byte 5, LSB in byte 6
        data[sp, 6] = raw & 0xFF
        if first:
            m.append(Signal(name="CAN_DataFrame", samples=rec, timestamps=t, source=src), acq_name="CAN1",
                     acq_source=src)
            first = False
        else:
            m.extend(0, [(t, None), (rec, None)])
        written += t.size
        n_speed += int(sp.sum())
        del rec, data, t, ids
    m.save(path, overwrite=True, compression=0)
    m.close()
    return written, n_speed


_CHILD = r"""
import resource, sys, time, json
sys.path.insert(0, {root!r})
mode, f, prof_path, wh = sys.argv[1:5]
from tasks.ingest.profile import load_profile
from tasks.ingest.readers import read_source
from tasks.ingest.normalise import normalise
from tasks.ingest.step import ingest
import asammdf  # imported by the reader too: counted in the baseline
prof = load_profile(prof_path)
t0 = time.perf_counter()
out = {{}}
if mode == "read":
    fmt, tr = read_source(f, prof)
    norm = normalise(tr, prof.segmentation, prof.limits)
    out = {{"samples": len(tr), "drives": len(norm.drives), "km": sum(d.distance_m for d in norm.drives) / 1e3}}
elif mode == "ingest":
    res = ingest([f], prof, wh, progress=False)
    assert not res.quarantined, res.quarantined
    out = {{"drives": len(res.drive_ids), "samples": res.n_samples}}
out["s"] = time.perf_counter() - t0
# VmHWM: this process's own peak (ru_maxrss would include the forking parent's, kept across exec)
out["maxrss_mb"] = [int(l.split()[1]) for l in open("/proc/self/status") if l.startswith("VmHWM")][0] / 1024
print(json.dumps(out))
"""


def mdf_memory(mb: float, folder: Path | None, keep: bool) -> None:
    import json
    import os
    import subprocess

    if folder is not None and (Path(folder) / f"big_{int(mb)}MB.mf4").is_file():  # kept from an earlier run
        tmp, keep = str(folder), True
        f = Path(folder) / f"big_{int(mb)}MB.mf4"
        print(f"reusing {f} : {f.stat().st_size / 1e6:.0f} MB")
    else:
        tmp = tempfile.mkdtemp(prefix="equicycle-mdf-big-", dir=folder)
        f = Path(tmp) / f"big_{int(mb)}MB.mf4"
        t0 = time.perf_counter()
        n, n_speed = write_big_mdf(f, mb)
        print(f"generated {f} : {f.stat().st_size / 1e6:.0f} MB, {n} frames ({n_speed} SPEED) in "
              f"{time.perf_counter() - t0:.0f} s")
    size = f.stat().st_size
    prof = PROFILES / "mdf_prius.yaml"
    code = _CHILD.format(root=str(ROOT))
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    try:
        for mode in ("bare", "read", "ingest"):
            wh = Path(tempfile.mkdtemp(prefix="wh-", dir=tmp))
            r = subprocess.run([sys.executable, "-c", code, mode, str(f), str(prof), str(wh)],
                               capture_output=True, text=True, env=env)
            if r.returncode:
                print(f"{mode}: failed: {r.stderr.strip().splitlines()[-1] if r.stderr.strip() else r.returncode}")
                continue
            res = json.loads(r.stdout.strip().splitlines()[-1])
            print(f"{mode:7s} peak RSS {res['maxrss_mb']:7.0f} MB  ({res['s']:.1f} s) {res}")
        print(f"goal: reader peak RSS ≤ 1.5 GB on a 1-GB file (here {size / 1e9:.2f} GB; "
              f"fragments of {__import__('tasks.ingest.readers.mdf', fromlist=['x']).FRAGMENT_BYTES >> 20} MB)")
    finally:
        if keep:
            print(f"kept {f}")
        else:
            import shutil

            shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    from _record import recorded  # noqa: E402  (bench/results/<bench>.json)

    with recorded(__file__):
        main()
