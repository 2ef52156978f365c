"""ROS 1 / ROS 2 / MCAP readers end to end on the real files in ../shared/data/ros (checks: SOURCES.md)."""

from __future__ import annotations

import json
import pickle
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from equicycle.errors import IngestError, ProfileError
from tasks.ingest.profile import profile_from_dict
from tasks.ingest.readers import read_source
from tasks.ingest.readers.base import RawTrace, ReaderError
from tasks.ingest.readers.ros import list_topics, read_mcap, read_rosbag1, read_rosbag2

ROS = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "ros"
pytestmark = pytest.mark.skipif(not ROS.is_dir(), reason="../shared/data/ros is not available")

HUSKY = ROS / "robot_localization_test1_husky.bag"
HUSKY_MCAP = ROS / "derived" / "robot_localization_test1_husky_odom_fix.mcap"
AUTOWARE = ROS / "autoware_bag_ego_trajectory.db3"
GHOST_LOW = ROS / "can_to_ros_low_speed_test.bag"        # NO LICENCE: read from ../shared only
GHOST_MED = ROS / "can_to_ros_medium_speed_test.bag"     # NO LICENCE: read from ../shared only
ODOM = {"topic": "/husky_velocity_controller/odom", "field": "twist.twist.linear.x"}
FIX = {"topic": "/fix", "kind": "navsatfix"}
KINEMATIC = {"topic": "/localization/kinematic_state", "field": "twist.twist.linear.x"}
GHOST = {"topic": "/ghost/vehicle/vel", "field": "twist.linear.x"}


def prof(speed: dict, fmt: str = "auto", **kw):
    return profile_from_dict({"format": fmt, "speed": speed, **kw})


def sorted_trace(tr: RawTrace) -> tuple[np.ndarray, np.ndarray]:
    o = np.argsort(tr.t_s, kind="stable")
    return tr.t_s[o], tr.speed_mps[o]


def distance_m(tr: RawTrace) -> float:
    t, v = sorted_trace(tr)
    return float(np.trapezoid(v, t))


@pytest.fixture(scope="module")
def husky_odom() -> RawTrace:
    return read_source(HUSKY, prof(ODOM))[1]


@pytest.fixture(scope="module")
def husky_mcap_odom() -> RawTrace:
    return read_source(HUSKY_MCAP, prof(ODOM))[1]


# ---------------------------------------------------------------------------- ROS 1


def test_husky_bag_odometry_speed_matches_sources(husky_odom):
    tr = husky_odom
    t, v = sorted_trace(tr)
    assert len(tr) == 3952
    assert t[-1] - t[0] == pytest.approx(395.3, abs=0.1)
    assert np.nanmax(v) == pytest.approx(1.017, abs=1e-3)
    assert distance_m(tr) == pytest.approx(359.0, abs=1.0)
    assert tr.raw_rate_hz == pytest.approx(10.0, rel=0.02)
    assert tr.epoch and tr.start_time is not None
    assert tr.start_time.date() == datetime(2015, 5, 21, tzinfo=UTC).date()
    assert t[0] == pytest.approx(tr.start_time.timestamp(), abs=1e-6)


def test_husky_bag_navsatfix_speed_gives_the_gps_path_length():
    tr = read_rosbag1(HUSKY, prof(FIX, "rosbag1"))
    assert distance_m(tr) == pytest.approx(395.0, abs=2.0)
    assert set(tr.extras) == {"lat_deg", "lon_deg", "elevation_m"}
    assert np.all((tr.extras["lat_deg"] > 42.37) & (tr.extras["lat_deg"] < 42.38))
    assert np.all((tr.extras["lon_deg"] > -71.15) & (tr.extras["lon_deg"] < -71.14))
    assert tr.raw_rate_hz == pytest.approx(2.5, rel=0.02)
    assert any("successive fixes" in n for n in tr.notes)
    enu = read_rosbag1(HUSKY, prof({**FIX, "distance": "enu"}, "rosbag1"))
    assert distance_m(enu) == pytest.approx(distance_m(tr), rel=5e-3)


def test_header_and_receive_time_both_span_the_bag(husky_odom):
    log = read_rosbag1(HUSKY, prof({**ODOM, "time_source": "log"}))
    assert_allclose(log.speed_mps, husky_odom.speed_mps)
    assert np.max(np.abs(log.t_s - husky_odom.t_s)) < 0.1  # receive time lags the stamp slightly
    assert not np.array_equal(log.t_s, husky_odom.t_s)


def test_norm_abs_and_unit_options(husky_odom):
    norm = read_rosbag1(HUSKY, prof({"topic": ODOM["topic"],
                                     "norm": ["twist.twist.linear.x", "twist.twist.linear.y"]}))
    assert np.all(norm.speed_mps >= np.abs(husky_odom.speed_mps) - 1e-12)
    assert_allclose(norm.speed_mps, np.abs(husky_odom.speed_mps), atol=0.05)
    absolute = read_rosbag1(HUSKY, prof({**ODOM, "abs": True}))
    assert_allclose(absolute.speed_mps, np.abs(husky_odom.speed_mps))
    kmh = read_rosbag1(HUSKY, prof({**ODOM, "unit": "kmh", "scale": 2.0}))
    assert_allclose(kmh.speed_mps, husky_odom.speed_mps * 2.0 / 3.6)


def test_extras_from_a_second_topic_are_interpolated_onto_the_speed_times(husky_odom):
    tr = read_rosbag1(HUSKY, prof(ODOM, extras={"lat_deg": FIX, "elevation_m": {"topic": "/fix", "field": "altitude"}}))
    assert len(tr) == len(husky_odom)
    lat = tr.extras["lat_deg"]
    assert np.isfinite(lat).mean() > 0.99  # NaN only before the first / after the last fix
    assert np.nanmin(lat) > 42.37 and np.nanmax(lat) < 42.38
    assert np.isfinite(tr.extras["elevation_m"]).mean() > 0.99


def test_ghost_bags_use_receive_time_because_header_stamps_are_zero():
    # SOURCES: 47.6 s / 63.3 s are the bag spans (including /rosout); the speed topic spans a bit less
    for path, span, vmax in ((GHOST_LOW, 47.6, 8.75), (GHOST_MED, 63.3, 17.65)):
        tr = read_source(path, prof(GHOST))[1]
        t, v = sorted_trace(tr)
        assert span - 1.5 < t[-1] - t[0] <= span
        assert np.nanmax(v) == pytest.approx(vmax, abs=0.01)
        assert tr.epoch and tr.start_time.year == 2021
        assert any("header.stamp is 0" in n for n in tr.notes)
        assert tr.raw_rate_hz == pytest.approx(28, rel=0.05)
    with pytest.raises(ReaderError, match="time_source: log"):
        read_rosbag1(GHOST_LOW, prof({**GHOST, "time_source": "header"}))


# ---------------------------------------------------------------------------- MCAP


def test_derived_mcap_gives_the_same_values_as_the_bag(husky_odom, husky_mcap_odom):
    assert len(husky_mcap_odom) == 3952
    assert_allclose(husky_mcap_odom.speed_mps, husky_odom.speed_mps, rtol=0, atol=0)
    assert_allclose(husky_mcap_odom.t_s, husky_odom.t_s, rtol=0, atol=1e-6)
    fix = read_mcap(HUSKY_MCAP, prof(FIX, "mcap"))
    assert distance_m(fix) == pytest.approx(395.0, abs=2.0)


def test_mcap_values_agree_with_the_independent_mcap_ros2_decoder(husky_mcap_odom):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with open(HUSKY_MCAP, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        ref = [(m.twist.twist.linear.x, m.header.stamp.sec + m.header.stamp.nanosec * 1e-9)
               for _, _, _, m in reader.iter_decoded_messages(topics=[ODOM["topic"]], log_time_order=False)]
    ref_v, ref_t = np.array(ref).T
    assert_allclose(husky_mcap_odom.speed_mps, ref_v, rtol=0, atol=0)
    assert_allclose(husky_mcap_odom.t_s, ref_t, rtol=0, atol=1e-6)


def _write_json_mcap(path: Path, n: int = 50, field_name: str = "linear") -> None:
    from mcap.writer import Writer

    schema = {"type": "object", "properties": {"header": {"type": "object"}, "twist": {"type": "object"}}}
    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start(profile="", library="equicycle-test")
        sid = w.register_schema("geometry_msgs/TwistStamped", "jsonschema", json.dumps(schema).encode())
        cid = w.register_channel("/vehicle/twist", "json", sid)
        other = w.register_channel("/chatter", "json", 0)
        w.register_channel("/silent", "json", sid)
        t0 = 1_700_000_000
        for i in range(n):
            sec, nsec = t0 + i // 10, (i % 10) * 100_000_000
            msg = {"header": {"stamp": {"sec": sec, "nsec": nsec}, "frame_id": "base"},
                   "twist": {field_name: {"x": 0.5 * i, "y": 0.0, "z": 0.0}}}
            ns = sec * 1_000_000_000 + nsec
            w.add_message(cid, log_time=ns + 5_000_000, data=json.dumps(msg).encode(), publish_time=ns)
            w.add_message(other, log_time=ns, data=b'{"data": "hi"}', publish_time=ns)
        w.finish()


def test_json_encoded_mcap_channel(tmp_path):
    path = tmp_path / "json.mcap"
    _write_json_mcap(path)
    tr = read_source(path, prof({"topic": "/vehicle/twist", "field": "twist.linear.x"}))[1]
    t, v = sorted_trace(tr)
    assert len(tr) == 50
    assert_allclose(v, 0.5 * np.arange(50))
    assert_allclose(t - 1_700_000_000, 0.1 * np.arange(50), atol=1e-6)  # header stamps, not log time
    assert tr.raw_rate_hz == pytest.approx(10.0)
    log = read_mcap(path, prof({"topic": "/vehicle/twist", "field": "twist.linear.x", "time_source": "log"}))
    assert_allclose(log.t_s - tr.t_s, 0.005, atol=1e-6)
    with pytest.raises(ReaderError, match="not in the JSON messages"):
        read_mcap(path, prof({"topic": "/vehicle/twist", "field": "twist.angular.x"}))
    assert list_topics(path) == {"/vehicle/twist": "geometry_msgs/TwistStamped", "/chatter": "(json, no schema)",
                                 "/silent": "geometry_msgs/TwistStamped"}
    with pytest.raises(ReaderError, match="has no messages"):
        read_mcap(path, prof({"topic": "/silent", "field": "twist.linear.x"}))


def test_mcap_with_ros1_encoded_channels_from_the_husky_bag(tmp_path, husky_odom):
    from mcap.writer import Writer
    from rosbags.rosbag1 import Reader

    path = tmp_path / "ros1.mcap"
    with Reader(HUSKY) as r, open(path, "wb") as fh:
        w = Writer(fh)
        w.start(profile="ros1", library="equicycle-test")
        conns = {c.id: c for c in r.connections if c.topic == ODOM["topic"]}
        chan = {}
        for c in conns.values():
            sid = w.register_schema(c.msgtype.replace("/msg/", "/"), "ros1msg", c.msgdef.data.encode())
            chan[c.id] = w.register_channel(c.topic, "ros1", sid)
        for c, ts, raw in r.messages(connections=list(conns.values())):
            w.add_message(chan[c.id], log_time=ts, data=bytes(raw), publish_time=ts)
        w.finish()
    tr = read_mcap(path, prof(ODOM, "mcap"))
    assert_allclose(tr.speed_mps, husky_odom.speed_mps, rtol=0, atol=0)
    assert_allclose(tr.t_s, husky_odom.t_s, rtol=0, atol=0)


# ---------------------------------------------------------------------------- ROS 2


def test_bare_autoware_db3_without_metadata_yaml():
    tr = read_source(AUTOWARE, prof(KINEMATIC))[1]
    t, v = sorted_trace(tr)
    assert len(tr) == 2130
    assert t[-1] - t[0] == pytest.approx(53.2, abs=0.05)
    assert distance_m(tr) == pytest.approx(167.0, abs=0.3)
    assert np.nanmin(v) == pytest.approx(1.03, abs=0.01) and np.nanmax(v) == pytest.approx(4.18, abs=0.01)
    assert tr.raw_rate_hz == pytest.approx(40.0, rel=0.01)
    assert any("bare .db3" in n and "humble" in n for n in tr.notes)


def test_bare_db3_sqlite_fallback_when_rosbags_cannot_open_it(monkeypatch):
    import rosbags.rosbag2

    ref = read_rosbag2(AUTOWARE, prof(KINEMATIC))

    class Refusing(rosbags.rosbag2.Reader):
        def __init__(self, *a, **kw):
            raise rosbags.rosbag2.ReaderError("simulated: this rosbags cannot read bare db3 files")

    monkeypatch.setattr(rosbags.rosbag2, "Reader", Refusing)
    tr = read_rosbag2(AUTOWARE, prof(KINEMATIC))
    assert_allclose(tr.speed_mps, ref.speed_mps, rtol=0, atol=0)
    assert_allclose(tr.t_s, ref.t_s, rtol=0, atol=0)
    assert any("sqlite3" in n and "ReaderError" in n for n in tr.notes)


def _husky_to_rosbag2(dst: Path, storage: str) -> None:
    """Write the Husky odom + fix messages as a ROS 2 bag with rosbags' Writer."""
    from rosbags.highlevel import AnyReader
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ros2 = get_typestore(Stores.ROS2_HUMBLE)
    Header = ros2.types["std_msgs/msg/Header"]
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    with AnyReader([HUSKY]) as r, Writer(dst, version=9, storage_plugin=plugin) as w:
        conns = {}
        for c in r.connections:
            if c.topic in (ODOM["topic"], FIX["topic"]):
                conns[c.id] = (w.add_connection(c.topic, c.msgtype, typestore=ros2), c.msgtype)
        for c, ts, raw in r.messages(connections=[c for c in r.connections if c.id in conns]):
            m = r.deserialize(raw, c.msgtype)
            m.header = Header(stamp=m.header.stamp, frame_id=m.header.frame_id)  # ROS 2 header: no seq
            conn, typ = conns[c.id]
            w.write(conn, ts, ros2.serialize_cdr(m, typ))


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_rosbag2_folder_written_from_the_husky_bag(tmp_path, storage, husky_odom):
    bag = tmp_path / f"husky_{storage}"
    _husky_to_rosbag2(bag, storage)
    assert (bag / "metadata.yaml").is_file()
    tr = read_source(bag, prof(ODOM))[1]  # format auto: a folder with metadata.yaml is rosbag2
    assert_allclose(tr.speed_mps, husky_odom.speed_mps, rtol=0, atol=0)
    assert_allclose(tr.t_s, husky_odom.t_s, rtol=0, atol=1e-6)
    assert distance_m(tr) == pytest.approx(359.0, abs=1.0)
    fix = read_rosbag2(bag, prof(FIX, "rosbag2"))
    assert distance_m(fix) == pytest.approx(395.0, abs=2.0)
    assert list_topics(bag) == {ODOM["topic"]: "nav_msgs/msg/Odometry", "/fix": "sensor_msgs/msg/NavSatFix"}


# ---------------------------------------------------------------------------- errors


def test_missing_topic_lists_the_topics_that_exist():
    with pytest.raises(ReaderError) as e:
        read_rosbag1(HUSKY, prof({"topic": "/odom", "field": "twist.twist.linear.x"}))
    msg = str(e.value)
    assert "'/odom'" in msg and "/husky_velocity_controller/odom (nav_msgs/msg/Odometry)" in msg
    assert "/fix" in msg and "/imu/data" in msg
    assert isinstance(e.value, IngestError)
    again = pickle.loads(pickle.dumps(e.value))
    assert type(again) is ReaderError and str(again) == msg and again.context["topic"] == "/odom"
    with pytest.raises(ReaderError, match="/localization/kinematic_state"):
        read_rosbag2(AUTOWARE, prof({"topic": "/odom", "field": "x"}))
    with pytest.raises(ReaderError, match="/fix"):
        read_mcap(HUSKY_MCAP, prof({"topic": "/odom", "field": "x"}))


def test_field_path_that_does_not_exist_on_the_type():
    with pytest.raises(ReaderError) as e:
        read_rosbag1(HUSKY, prof({"topic": ODOM["topic"], "field": "twist.twist.speed"}))
    assert "twist.twist.speed" in str(e.value) and "linear" in str(e.value)
    with pytest.raises(ReaderError, match="not a number"):
        read_mcap(HUSKY_MCAP, prof({"topic": ODOM["topic"], "field": "header.frame_id"}))


def test_profile_without_field_or_kind_is_a_profile_error():
    with pytest.raises(ProfileError, match="speed.field"):
        prof({"topic": "/fix"}, "mcap")


@pytest.mark.parametrize("src,suffix,speed", [(HUSKY, ".bag", ODOM), (HUSKY_MCAP, ".mcap", ODOM),
                                              (AUTOWARE, ".db3", KINEMATIC)])
@pytest.mark.parametrize("damage", ["empty", "truncated", "garbage", "header-only"])
def test_damaged_files_raise_a_reader_error(tmp_path, src, suffix, speed, damage):
    data = src.read_bytes()
    rng = np.random.default_rng(3)
    bad = {"empty": b"", "truncated": data[: len(data) // 2], "header-only": data[:100],
           "garbage": rng.integers(0, 256, 20_000, dtype=np.uint8).tobytes()}[damage]
    path = tmp_path / f"{damage}{suffix}"
    path.write_bytes(bad)
    with pytest.raises(ReaderError) as e:
        read_source(path, prof(speed))
    msg = str(e.value)
    assert str(path) in msg
    assert ("empty" in msg) if damage == "empty" else ("truncated, corrupt" in msg)


def test_broken_rosbag2_folder(tmp_path):
    bag = tmp_path / "broken"
    bag.mkdir()
    (bag / "metadata.yaml").write_text("rosbag2_bagfile_information: [this is not: a bag\n")
    with pytest.raises(ReaderError, match="ROS 2 bag"):
        read_source(bag, prof(ODOM))
    empty = tmp_path / "nometa"
    empty.mkdir()
    with pytest.raises(ReaderError, match="metadata.yaml"):
        read_rosbag2(empty, prof(ODOM))
