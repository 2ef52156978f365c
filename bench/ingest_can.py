"""CAN reader throughput: tasks.ingest.readers.can.decode_log beside the bare python-can read.

For each CAN format, the same file is read (a) by the bare python-can reader, iterating the
messages only, and (b) by our reader (python-can iteration + id filter + cantools decoding of the
speed message + RawTrace), side by side in the same process, best of ``--repeat`` runs. The DBC
is loaded once before timing (it is cached by path and mtime in production too).

    .venv/bin/python bench/ingest_can.py [--quick] [--repeat N]

Prints MB/s of both and the ratio ours / bare (aim: >= 50 %).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tasks.ingest.dbc import load_dbc  # noqa: E402
from tasks.ingest.readers.can import CAN_READERS, can_format_of, decode_log  # noqa: E402

SAMPLE = ROOT / "data" / "sample" / "can"
SHARED = ROOT.parent / "shared" / "data" / "can"
PRIUS = SAMPLE / "opendbc_toyota_prius_2010_pt.dbc"
STEM = "cmap_4033363_3_2007-08-22_prius"

# (label, log, dbc, message, signal)
CASES = [
    ("candump (derived)", SAMPLE / f"{STEM}.log", PRIUS, "SPEED", "SPEED"),
    ("blf (derived)", SAMPLE / f"{STEM}.blf", PRIUS, "SPEED", "SPEED"),
    ("asc (derived)", SAMPLE / f"{STEM}.asc", PRIUS, "SPEED", "SPEED"),
    ("trc (derived)", SAMPLE / f"{STEM}.trc", PRIUS, "SPEED", "SPEED"),
    ("candump (Civic Type R)", SHARED / "logs" / "eldominio_civic2019typer_turnonanddrive.log",
     SHARED / "dbc" / "opendbc_honda_civic_hatchback_ex_2017_can_generated.dbc", 0x158, "XMISSION_SPEED"),
    ("trc (GT350)", SHARED / "logs" / "eldominio_gt350_vsslog.trc",
     SHARED / "dbc" / "opendbc_ford_lincoln_base_pt.dbc", 0x415, "Veh_V_ActlBrk"),
]


def bare(path: Path) -> int:
    cls = CAN_READERS[can_format_of(path)]
    n = 0
    with cls(str(path)) as reader:
        for _ in reader:
            n += 1
    return n


def ours(path: Path, dbc: Path, message, signal) -> int:
    return len(decode_log(path, dbc, message, signal))


def best(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="derived sample only, 2 repeats")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    repeat = 2 if args.quick else args.repeat
    cases = [c for c in CASES if c[1].is_file() and (not args.quick or "derived" in c[0])]
    print(f"{'format':<24} {'MB':>6} {'frames':>7} {'decoded':>7} {'bare MB/s':>10} {'ours MB/s':>10} {'ratio':>6}")
    for label, path, dbc, message, signal in cases:
        load_dbc(dbc, [message])  # warm the DBC cache, as a long ingest does after its first file
        mb = path.stat().st_size / 1e6
        n_frames = bare(path)
        n_dec = ours(path, dbc, message, signal)
        # interleave so that machine load affects both alike
        t_bare, t_ours = [], []
        for _ in range(repeat):
            t_bare.append(best(lambda: bare(path), 1))
            t_ours.append(best(lambda: ours(path, dbc, message, signal), 1))
        tb, to = min(t_bare), min(t_ours)
        print(f"{label:<24} {mb:6.2f} {n_frames:7d} {n_dec:7d} {mb / tb:10.2f} {mb / to:10.2f} {tb / to:6.0%}")


if __name__ == "__main__":
    from _record import recorded  # noqa: E402  (bench/results/<bench>.json)

    with recorded(__file__):
        main()
