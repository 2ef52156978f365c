"""Regenerate the derived CAN sample in this folder (deterministic; run from the repo root).

    .venv/bin/python data/sample/can/generate.py [--cmap ../shared/data/real_world/cmap_subset]

Source: one real CMAP trip (Chicago 2007 travel-tracker GPS survey, Apache-2.0 as shipped in
NREL/fastsim): vehicle 4033363_3, day 2007-08-22, the 12th gap-separated segment (196 s,
0 → 66.8 mph → 0). Its 1 Hz speed is interpolated linearly to 50 Hz and encoded with cantools
into the MIT-licensed ``opendbc_toyota_prius_2010_pt.dbc`` (copied here): ``SPEED`` (0xB4,
0.0062 mph/bit) at 50 Hz and ``WHEEL_SPEEDS`` (0xAA, all four wheels = vehicle speed) at 10 Hz;
other signals (ENCODER, CHECKSUM) are 0. python-can writes the frames as candump -L (.log) and
Vector BLF (.blf); to keep the sample small, the Vector ASC (.asc) and PCAN TRC v2.1 (.trc)
copies hold ``SPEED`` only, at 20 Hz. Times are the CMAP timestamps
read as UTC. A sidecar ``cmap_trip.csv`` holds the 1 Hz source trip (t_s, speed_mps) for tests.
"""

from __future__ import annotations

import argparse
import os
import re
import time
from pathlib import Path

import can
import cantools
import numpy as np
import pandas as pd

HERE = Path(__file__).resolve().parent
DEFAULT_CMAP = HERE.parents[3] / "shared" / "data" / "real_world" / "cmap_subset"
DAY = Path("4033363_3") / "2007-08-22.csv"
SEGMENT = 12
MPH = 0.44704
SPEED_HZ, WHEEL_HZ = 50, 10
SMALL_SPEED_HZ = 20  # .asc / .trc
STEM = "cmap_4033363_3_2007-08-22_prius"


def cmap_trip(cmap: Path) -> tuple[np.ndarray, np.ndarray]:
    """(epoch t_s, speed_mps) of the chosen 1 Hz trip."""
    d = pd.read_csv(cmap / DAY)
    seg = np.cumsum(d["timestep"].to_numpy() > 1)
    x = d[seg == SEGMENT]
    t = pd.to_datetime(x["timestamp"]).astype("int64").to_numpy() / 1e9  # naive → read as UTC
    return t.astype(float), x["speed_mph"].to_numpy(dtype=float) * MPH


def frames(t1: np.ndarray, v1: np.ndarray, speed_hz: int = SPEED_HZ, wheel_hz: int | None = WHEEL_HZ
           ) -> list[can.Message]:
    db = cantools.database.load_file(HERE / "opendbc_toyota_prius_2010_pt.dbc")
    speed, wheels = db.get_message_by_name("SPEED"), db.get_message_by_name("WHEEL_SPEEDS")
    out: list[tuple[float, int, can.Message]] = []
    for hz, msg, order in ((speed_hz, speed, 0), (wheel_hz, wheels, 1)):
        if hz is None:
            continue
        t = t1[0] + np.arange(int(round((t1[-1] - t1[0]) * hz)) + 1) / hz
        v_mph = np.interp(t, t1, v1) / MPH
        for ti, vi in zip(t, v_mph):
            if msg is speed:
                data = msg.encode({"SPEED": round(vi / 0.0062) * 0.0062, "ENCODER": 0, "CHECKSUM": 0})
            else:
                w = round((vi + 67.67) / 0.0062) * 0.0062 - 67.67
                data = msg.encode({f"WHEEL_SPEED_{k}": w for k in ("FR", "FL", "RR", "RL")})
            m = can.Message(timestamp=round(float(ti), 6), arbitration_id=msg.frame_id, is_extended_id=False,
                            data=data, channel=0)
            out.append((m.timestamp, order, m))
    out.sort(key=lambda x: (x[0], x[1]))
    return [m for _, _, m in out]


def write_all(full: list[can.Message], small: list[can.Message], folder: Path) -> list[Path]:
    os.environ["TZ"] = "UTC"  # python-can's ASC/TRC writers format local time
    time.tzset()
    paths = []
    for suffix, writer, msgs in ((".log", can.CanutilsLogWriter, full), (".blf", can.BLFWriter, full),
                                 (".asc", can.ASCWriter, small), (".trc", can.TRCWriter, small)):
        p = folder / f"{STEM}{suffix}"
        kw = {"channel": "can0"} if suffix == ".log" else {}
        with writer(p, **kw) as w:
            for m in msgs:
                w.on_message_received(m)
        paths.append(p)
    asc = folder / f"{STEM}.asc"  # the ASC writer stamps `date` with the wall clock: use the log's start
    text = asc.read_text()
    begin = re.search(r"^Begin Triggerblock (.+)$", text, re.M).group(1)
    asc.write_text(re.sub(r"^date .+$", f"date {begin}", text, count=1, flags=re.M))
    trc = folder / f"{STEM}.trc"  # the TRC writer puts the absolute output path in a comment
    trc.write_text(trc.read_text().replace(str(trc), trc.name))
    return paths


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cmap", type=Path, default=DEFAULT_CMAP)
    args = ap.parse_args()
    t1, v1 = cmap_trip(args.cmap)
    pd.DataFrame({"t_s": t1 - t1[0], "speed_mps": v1}).to_csv(HERE / "cmap_trip.csv", index=False,
                                                               float_format="%.6f")
    for p in write_all(frames(t1, v1), frames(t1, v1, SMALL_SPEED_HZ, None), HERE):
        print(f"{p.name}: {p.stat().st_size} bytes")


if __name__ == "__main__":
    main()
