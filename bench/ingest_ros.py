"""Throughput of the ROS / MCAP readers beside the bare library read of the same file, same run.

For every format the bench times, on the same file and interleaved (best of ``--repeat`` runs):

* **bare**: the container library iterating every message, no deserialisation
  (``rosbags.rosbag1.Reader.messages()``, ``rosbags.rosbag2.Reader.messages()``,
  ``mcap.reader.make_reader(f).iter_messages()``);
* **reader**: the equicycle reader returning a full :class:`RawTrace` (open, filter by topic,
  extract the speed field vectorised, times, notes);
* **reader, no vectorisation**: the same reader with every message deserialised by rosbags, to
  show what the vectorised field extraction buys.

MB/s is file size / wall time; ``ratio`` = reader MB/s / bare MB/s (aim: >= 0.5).

    .venv/bin/python bench/ingest_ros.py            # ~25 s on an idle 2-core machine
    .venv/bin/python bench/ingest_ros.py --quick    # one run each
"""

from __future__ import annotations

import argparse
import functools
import json
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tasks.ingest.profile import profile_from_dict  # noqa: E402
from tasks.ingest.readers import ros  # noqa: E402
from tasks.ingest.readers.fields import extract_fields  # noqa: E402

DATA = ROOT.parent / "shared" / "data" / "ros"
ODOM = {"topic": "/husky_velocity_controller/odom", "field": "twist.twist.linear.x"}


def bare_rosbag1(path: Path) -> int:
    from rosbags.rosbag1 import Reader
    n = 0
    with Reader(path) as r:
        for _ in r.messages():
            n += 1
    return n


def bare_rosbag2(path: Path) -> int:
    from rosbags.rosbag2 import Reader
    n = 0
    with Reader(path) as r:
        for _ in r.messages():
            n += 1
    return n


def bare_mcap(path: Path) -> int:
    from mcap.reader import make_reader
    n = 0
    with open(path, "rb") as fh:
        for _ in make_reader(fh).iter_messages():
            n += 1
    return n


def husky_rosbag2(dst: Path, storage: str) -> Path:
    """The Husky odom + fix topics as a ROS 2 bag folder (rosbags Writer)."""
    from rosbags.highlevel import AnyReader
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ros2 = get_typestore(Stores.ROS2_HUMBLE)
    header = ros2.types["std_msgs/msg/Header"]
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    with AnyReader([DATA / "robot_localization_test1_husky.bag"]) as r, \
            Writer(dst, version=9, storage_plugin=plugin) as w:
        conns = {c.id: (w.add_connection(c.topic, c.msgtype, typestore=ros2), c.msgtype)
                 for c in r.connections if c.topic in (ODOM["topic"], "/fix", "/imu/data")}
        for c, ts, raw in r.messages(connections=[c for c in r.connections if c.id in conns]):
            m = r.deserialize(raw, c.msgtype)
            m.header = header(stamp=m.header.stamp, frame_id=m.header.frame_id)
            conn, typ = conns[c.id]
            w.write(conn, ts, ros2.serialize_cdr(m, typ))
    return dst


def json_mcap(dst: Path, n: int = 20_000) -> Path:
    """A JSON-encoded MCAP with a 50 Hz twist topic and a chatter topic."""
    from mcap.writer import Writer
    with open(dst, "wb") as fh:
        w = Writer(fh)
        w.start()
        sid = w.register_schema("geometry_msgs/TwistStamped", "jsonschema", b'{"type": "object"}')
        cid = w.register_channel("/vehicle/twist", "json", sid)
        other = w.register_channel("/chatter", "json", 0)
        for i in range(n):
            ns = 1_700_000_000_000_000_000 + i * 20_000_000
            msg = {"header": {"stamp": {"sec": ns // 10**9, "nsec": ns % 10**9}, "frame_id": "base"},
                   "twist": {"linear": {"x": (i % 500) * 0.05, "y": 0.0, "z": 0.0},
                             "angular": {"x": 0.0, "y": 0.0, "z": 0.0}}}
            w.add_message(cid, log_time=ns, data=json.dumps(msg).encode(), publish_time=ns)
            w.add_message(other, log_time=ns, data=b'{"data": "hello world"}', publish_time=ns)
        w.finish()
    return dst


def best_of(fn: Callable[[], object], repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3, help="runs per measurement; the best counts")
    ap.add_argument("--quick", action="store_true", help="one run each")
    args = ap.parse_args(argv)
    repeat = 1 if args.quick else args.repeat
    if not DATA.is_dir():
        print(f"skip: {DATA} not found", file=sys.stderr)
        return 0
    tmp = Path(tempfile.mkdtemp(prefix="equicycle-bench-ros-"))
    cases = [
        ("rosbag1 bz2", DATA / "robot_localization_test1_husky.bag", "rosbag1", ODOM, bare_rosbag1),
        ("rosbag1", DATA / "can_to_ros_medium_speed_test.bag", "rosbag1",
         {"topic": "/ghost/vehicle/vel", "field": "twist.linear.x"}, bare_rosbag1),
        ("rosbag2 .db3", DATA / "autoware_bag_ego_trajectory.db3", "rosbag2",
         {"topic": "/localization/kinematic_state", "field": "twist.twist.linear.x"}, bare_rosbag2),
        ("rosbag2 sqlite3", husky_rosbag2(tmp / "husky_sqlite3", "sqlite3"), "rosbag2", ODOM, bare_rosbag2),
        ("rosbag2 mcap", husky_rosbag2(tmp / "husky_mcap", "mcap"), "rosbag2", ODOM, bare_rosbag2),
        ("mcap cdr", DATA / "derived" / "robot_localization_test1_husky_odom_fix.mcap", "mcap", ODOM, bare_mcap),
        ("mcap navsatfix", DATA / "derived" / "robot_localization_test1_husky_odom_fix.mcap", "mcap",
         {"topic": "/fix", "kind": "navsatfix"}, bare_mcap),
        ("mcap json", json_mcap(tmp / "json.mcap"), "mcap",
         {"topic": "/vehicle/twist", "field": "twist.linear.x"}, bare_mcap),
    ]
    readers = {"rosbag1": ros.read_rosbag1, "rosbag2": ros.read_rosbag2, "mcap": ros.read_mcap}
    slow_extract = functools.partial(extract_fields, vectorised=False)
    print(f"{'format':16s} {'MB':>6s} {'msgs':>7s} {'bare MB/s':>10s} {'reader MB/s':>12s} {'ratio':>6s} "
          f"{'no-vec MB/s':>12s} {'no-vec ratio':>12s}")
    ratios = []
    for label, path, fmt, speed, bare in cases:
        size_mb = sum(f.stat().st_size for f in ([path] if path.is_file() else path.iterdir())) / 1e6
        profile = profile_from_dict({"format": fmt, "speed": speed})
        read = readers[fmt]
        n = bare(path)
        read(path, profile)  # warm-up: imports, type code generation
        t_bare = best_of(lambda: bare(path), repeat)
        t_read = best_of(lambda: read(path, profile), repeat)
        ros.extract_fields = slow_extract
        try:
            t_slow = best_of(lambda: read(path, profile), repeat)
        finally:
            ros.extract_fields = extract_fields
        r, rs = t_bare / t_read, t_bare / t_slow
        ratios.append(r)
        print(f"{label:16s} {size_mb:6.2f} {n:7d} {size_mb / t_bare:10.1f} {size_mb / t_read:12.1f} {r:6.2f} "
              f"{size_mb / t_slow:12.1f} {rs:12.2f}")
    print(f"min ratio {min(ratios):.2f} (target >= 0.50); repeat={repeat}")
    return 0


if __name__ == "__main__":
    from _record import recorded  # noqa: E402  (bench/results/<bench>.json)

    with recorded(__file__):
        raise SystemExit(main())
