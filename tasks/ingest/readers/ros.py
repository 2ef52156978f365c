"""ROS 1 bags, ROS 2 bags (sqlite3 / mcap storage, bare ``.db3``) and MCAP files → :class:`RawTrace`.

Readers (see :mod:`tasks.ingest.readers` for the registry):

* :func:`read_rosbag1` — ROS 1 ``.bag`` (v2.0, uncompressed, bz2 or lz4 chunks) through
  ``rosbags.rosbag1.Reader``; message types from the definitions stored in the bag.
* :func:`read_rosbag2` — a ROS 2 bag folder (``metadata.yaml`` + sqlite3 or mcap storage) through
  ``rosbags.rosbag2.Reader``, or a bare ``.db3`` without ``metadata.yaml`` (rosbags reads the db3's ``topics``
  table; the message definitions come from the rosbags typestore of the ``ros_distro`` written in
  the db3's ``schema`` table, default Humble). If rosbags cannot open a bare db3, the messages are
  read with ``sqlite3`` and deserialised by rosbags' CDR deserialiser; a note says so.
* :func:`read_mcap` — an MCAP file through the ``mcap`` reader: ``cdr`` channels with ``ros2msg`` /
  ``ros2idl`` schemas and ``ros1`` channels with ``ros1msg`` schemas are deserialised with a rosbags
  typestore built from the file's own schemas; ``json`` channels are parsed with :mod:`json`.

This is what ``rosbags.highlevel.AnyReader`` does, except that only the definitions of the topics
the profile names are parsed, and the resulting typestores are cached across files (keyed by the
definition texts and checked against the stored hashes), so a fleet of bags with the same types
pays rosbags' parsing and code generation once. Only the topics the profile names are collected
(the containers filter by topic before any deserialisation), and numeric fields are read with
:func:`tasks.ingest.readers.fields.extract_fields` (vectorised, cross-checked against rosbags).

Profile keys used (``profile.speed``, and each of ``profile.extras``):

* ``topic`` and ``field`` (dotted path, e.g. ``twist.twist.linear.x``), or ``kind: navsatfix`` for
  speed from successive ``sensor_msgs/NavSatFix`` fixes (then ``lat_deg``, ``lon_deg`` and
  ``elevation_m`` — the fix altitude, above the WGS 84 ellipsoid — become extras).
* ``time_source``: ``header`` (``header.stamp``), ``log`` (the bag/MCAP receive time) or ``auto``
  (header, unless the type has no header or any stamp is 0: then the receive time, with a note).
* ``unit`` (``mps`` default, ``kmh``, ``mph``) and ``scale`` for the decoded value.
* optional, when the profile schema has them: ``abs: true`` (speed = |value|), ``norm: [paths]``
  (speed = Euclidean norm of several fields), ``distance: haversine|enu`` for ``navsatfix``.

Times are absolute epoch seconds when they look like wall-clock time (after 2000-01-01), else
relative (simulation time); ``RawTrace.epoch`` says which.
"""

from __future__ import annotations

import json
import sqlite3
import struct
from collections.abc import Iterable
from dataclasses import dataclass, field
from datetime import UTC, datetime
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from equicycle.units import CHANNEL_UNITS as EXTRA_UNITS
from equicycle.units import SPEED_UNITS
from tasks.ingest.readers.base import RawTrace, ReaderError, interp_onto, median_rate_hz
from tasks.ingest.readers.fields import (
    extract_fields,
    get_path,
    has_path,
    parse_path,
    resolve_path,
    speed_from_fixes,
)

if TYPE_CHECKING:
    from tasks.ingest.profile import SignalSpec, SourceProfile

#: epoch seconds of 2000-01-01; later stamps are taken as wall-clock time
EPOCH_MIN_S = 946_684_800.0
NAVSATFIX_FIELDS = ("latitude", "longitude", "altitude", "status.status")
DEFAULT_ROS2_DISTRO = "humble"


@dataclass
class TopicMessages:
    """The raw messages of one topic, as collected from a container."""

    topic: str
    msgtype: str
    encoding: str                      # "cdr", "ros1" or "json"
    typestore: Any = None              # rosbags typestore (None for json)
    log_ns: list[int] = field(default_factory=list)
    raws: list[bytes] = field(default_factory=list)


# --------------------------------------------------------------------------------------------
# public readers
# --------------------------------------------------------------------------------------------

def read_rosbag1(path: str | Path, profile: SourceProfile) -> RawTrace:
    """Read the profile's speed (and extras) from a ROS 1 ``.bag``."""
    p = _check_file(Path(path), "rosbag1")
    data, available, notes = _collect_rosbags(p, "rosbag1", _wanted_topics(profile))
    return _build_trace(p, profile, data, available, notes)


def read_rosbag2(path: str | Path, profile: SourceProfile) -> RawTrace:
    """Read the profile's speed (and extras) from a ROS 2 bag folder or a bare ``.db3``."""
    p = Path(path)
    if p.is_file() and p.suffix.lower() == ".mcap":
        return read_mcap(p, profile)
    if p.is_dir():
        if not (p / "metadata.yaml").is_file():
            raise ReaderError(f"{p}: a ROS 2 bag folder needs metadata.yaml; pass the .db3 file itself "
                              f"for a bare sqlite3 bag", file=str(p))
    else:
        _check_file(p, "rosbag2")
    data, available, notes = _collect_rosbags(p, "rosbag2", _wanted_topics(profile))
    return _build_trace(p, profile, data, available, notes)


def read_mcap(path: str | Path, profile: SourceProfile) -> RawTrace:
    """Read the profile's speed (and extras) from an MCAP file (CDR, ROS 1 or JSON channels)."""
    p = Path(path)
    if p.is_dir():
        return read_rosbag2(p, profile)
    _check_file(p, "mcap")
    data, available, notes = _collect_mcap(p, _wanted_topics(profile))
    return _build_trace(p, profile, data, available, notes)


def list_topics(path: str | Path) -> dict[str, str]:
    """Topic → message type of a bag, bag folder, bare ``.db3`` or MCAP file (no messages read)."""
    p = Path(path)
    if p.suffix.lower() == ".mcap" and p.is_file():
        _check_file(p, "mcap")
        return _collect_mcap(p, set())[1]
    fmt = "rosbag1" if p.suffix.lower() == ".bag" else "rosbag2"
    if p.is_file():
        _check_file(p, fmt)
    return _collect_rosbags(p, fmt, set())[1]


# --------------------------------------------------------------------------------------------
# containers
# --------------------------------------------------------------------------------------------

def _check_file(p: Path, fmt: str) -> Path:
    if not p.exists():
        raise ReaderError(f"{p}: no such file", file=str(p), format=fmt)
    if p.is_file() and p.stat().st_size == 0:
        raise ReaderError(f"{p}: the file is empty (0 bytes); it is not a valid {fmt} log — re-copy it "
                          f"from the recorder", file=str(p), format=fmt)
    return p


def _backend_errors() -> tuple[type[BaseException], ...]:
    from mcap.exceptions import McapError
    from rosbags.highlevel import AnyReaderError
    from rosbags.rosbag1 import ReaderError as Bag1Error
    from rosbags.rosbag2 import ReaderError as Bag2Error
    from rosbags.serde import SerdeError
    from rosbags.typesys import TypesysError
    return (AnyReaderError, Bag1Error, Bag2Error, SerdeError, TypesysError, McapError, sqlite3.Error,
            struct.error, EOFError, OSError, ValueError, KeyError, IndexError, AssertionError,
            UnicodeDecodeError, OverflowError, MemoryError)


def _corrupt(p: Path, fmt: str, err: BaseException) -> ReaderError:
    what = {"rosbag1": "a ROS 1 bag", "rosbag2": "a ROS 2 bag", "mcap": "an MCAP file"}[fmt]
    detail = str(err) or type(err).__name__
    if fmt == "rosbag1" and "index" in detail.lower():
        detail += "; a bag from an interrupted recording needs `rosbag reindex` first"
    return ReaderError(f"{p}: cannot read it as {what} ({type(err).__name__}: {detail}); the file is "
                       f"truncated, corrupt or not {what} — check the format in the profile or re-copy "
                       f"the file", file=str(p), format=fmt, cause=type(err).__name__)


@lru_cache(maxsize=8)
def _ros2_typestore(distro: str | None) -> Any:
    """The rosbags typestore of a ROS 2 distro (cached: its generated code is reused across files)."""
    from rosbags.typesys import Stores, get_typestore
    name = f"ROS2_{(distro or DEFAULT_ROS2_DISTRO).upper()}"
    return get_typestore(getattr(Stores, name, Stores.ROS2_HUMBLE))


#: (msgtype, definition format, definition text, digest) of each wanted connection
_DefKey = tuple[tuple[str, int, str, str], ...]


@lru_cache(maxsize=64)
def _store_for(defs: _DefKey, ros1: bool) -> Any:
    """A rosbags typestore holding the types of the given message definitions, checked by digest.

    Cached on the definition texts, so a fleet of bags with the same types parses them (and
    rosbags generates the (de)serialisers) once.
    """
    from rosbags.interfaces import MessageDefinitionFormat as Fmt
    from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg

    typs: dict[str, Any] = {}
    for msgtype, fmt, data, _ in defs:
        if fmt == Fmt.MSG.value:
            typs.update(get_types_from_msg(data, msgtype))
        else:  # IDL, possibly several concatenated with "IDL: " headers
            sep = "=" * 80 + "\n"
            parts = [x.split("\n", 1)[1] for x in data.split(sep)[1:]] if data.startswith(f"{sep}IDL: ") else [data]
            for part in parts:
                typs.update(get_types_from_idl(part))
    from rosbags.typesys import get_typestore
    store = get_typestore(Stores.EMPTY)
    store.register(typs)
    for msgtype, _, _, digest in defs:
        if digest:
            have = store.generate_msgdef(msgtype)[1] if ros1 else store.hash_rihs01(msgtype)
            if have != digest:
                raise ReaderError(f"message type {msgtype}: the definition stored in the bag does not match "
                                  f"its hash ({have} != {digest}); the bag is corrupt", msgtype=msgtype)
    return store


def _db3_distro(p: Path) -> str | None:
    try:
        con = sqlite3.connect(f"file:{p}?mode=ro", uri=True)
        try:
            row = con.execute("SELECT ros_distro FROM schema").fetchone()
        finally:
            con.close()
        return str(row[0]) if row and row[0] else None
    except sqlite3.Error:
        return None


def _typestores(p: Path, reader: Any, conns: list[Any], ros1: bool, bare_db3: bool, notes: list[str]
                ) -> tuple[Any, Any]:
    """The typestores of the wanted connections: the bag's own definitions (cached across files), and for
    connections without one the rosbags ROS 2 typestore of the bag's distro (with a note); None where unused."""
    from rosbags.interfaces import MessageDefinitionFormat as Fmt

    with_defs = [c for c in conns if c.msgdef.format != Fmt.NONE]
    distro = None if ros1 else (getattr(reader, "ros_distro", None) or (_db3_distro(p) if bare_db3 else None))
    if with_defs:
        key = tuple(sorted({(c.msgtype, c.msgdef.format.value, c.msgdef.data, c.digest or "")
                            for c in with_defs}))
        try:
            store = _store_for(key, ros1)
        except ReaderError as e:
            raise ReaderError(f"{p}: {e.message}", file=str(p), **e.context) from None
    else:
        store = None
    default = None
    if len(with_defs) < len(conns):
        default = _ros2_typestore(distro)
        for c in conns:
            if c.msgdef.format == Fmt.NONE and c.msgtype not in default.fielddefs:
                raise ReaderError(f"{p}: topic {c.topic} has type {c.msgtype}, which the bag does not "
                                  f"define and the rosbags ROS 2 {distro or DEFAULT_ROS2_DISTRO} "
                                  f"typestore does not know; record the bag with type definitions",
                                  file=str(p), topic=c.topic)
        notes.append(("bare .db3 without metadata.yaml: read with rosbags (sqlite3 storage), types "
                      "from the db3 topics table" if bare_db3 else
                      "the bag stores no message definitions for " +
                      ", ".join(sorted({c.topic for c in conns if c.msgdef.format == Fmt.NONE}))) +
                     f"; definitions from the rosbags ROS 2 {distro or DEFAULT_ROS2_DISTRO} typestore")
    return store, default


def _collect_rosbags(p: Path, fmt: str, wanted: set[str]
                     ) -> tuple[dict[str, TopicMessages], dict[str, str], list[str]]:
    """Collect raw messages of ``wanted`` topics with rosbags' rosbag1 / rosbag2 readers.

    Like ``rosbags.highlevel.AnyReader``, but only the definitions of the wanted connections are
    parsed (and cached across files); ROS 2 connections without stored definitions (a bare .db3,
    old bags) use the rosbags typestore of the bag's ``ros_distro`` (default Humble).
    """
    from rosbags.interfaces import MessageDefinitionFormat as Fmt
    from rosbags.rosbag1 import Reader as Reader1
    from rosbags.rosbag2 import Reader as Reader2

    notes: list[str] = []
    bare_db3 = p.is_file() and p.suffix.lower() == ".db3"
    if fmt == "rosbag1" and p.suffix.lower() != ".bag":
        raise ReaderError(f"{p}: rosbags reads ROS 1 bags only with the .bag suffix; rename the file",
                          file=str(p))
    if fmt == "rosbag2" and p.suffix.lower() == ".bag":
        raise ReaderError(f"{p}: a .bag file is a ROS 1 bag; use format rosbag1 (or auto)", file=str(p))
    ros1 = fmt == "rosbag1"
    errors = _backend_errors()
    try:
        with (Reader1(p) if ros1 else Reader2(p)) as reader:
            conns_all = list(reader.connections)
            available = {c.topic: c.msgtype for c in conns_all}
            conns = [c for c in conns_all if c.topic in wanted]
            _check_types(p, conns)
            store, default = _typestores(p, reader, conns, ros1, bare_db3, notes)
            enc = "ros1" if ros1 else "cdr"
            data: dict[str, TopicMessages] = {}
            for c in conns:
                ts_ = store if c.msgdef.format != Fmt.NONE else default
                data.setdefault(c.topic, TopicMessages(c.topic, c.msgtype, enc, ts_))
            if conns:
                for conn, ts, raw in reader.messages(connections=conns):
                    tm = data[conn.topic]
                    tm.log_ns.append(ts)
                    tm.raws.append(raw)
            if ros1:
                order_by_time(data)
            return data, available, notes
    except ReaderError:
        raise
    except errors as e:
        if bare_db3 and not isinstance(e, (struct.error, MemoryError)):
            distro = _db3_distro(p)
            try:
                data, available = _collect_db3_sqlite(p, wanted, distro)
            except ReaderError:
                raise
            except errors:
                raise _corrupt(p, fmt, e) from None
            notes.append(f"bare .db3: rosbags could not open it ({type(e).__name__}); read the messages "
                         f"with sqlite3 and deserialised them with rosbags' CDR deserialiser, types from "
                         f"the db3 topics table, definitions from the ROS 2 "
                         f"{distro or DEFAULT_ROS2_DISTRO} typestore")
            return data, available, notes
        raise _corrupt(p, fmt, e) from None


def order_by_time(data: dict[str, TopicMessages]) -> None:
    """Sort each topic's messages by log time (a ROS 1 bag with several connections on one topic
    yields them connection by connection within a chunk)."""
    for tm in data.values():
        ns = np.asarray(tm.log_ns, dtype=np.int64)
        if ns.size > 1 and np.any(np.diff(ns) < 0):
            order = np.argsort(ns, kind="stable")
            tm.log_ns = [tm.log_ns[i] for i in order]
            tm.raws = [tm.raws[i] for i in order]


def _collect_db3_sqlite(p: Path, wanted: set[str], distro: str | None
                        ) -> tuple[dict[str, TopicMessages], dict[str, str]]:
    """Read a bare rosbag2 sqlite3 file with sqlite3 (fallback when rosbags cannot open it)."""
    typestore = _ros2_typestore(distro)
    con = sqlite3.connect(f"file:{p}?mode=ro", uri=True)
    try:
        topics = con.execute("SELECT id, name, type, serialization_format FROM topics").fetchall()
        available = {name: typ for _, name, typ, _ in topics}
        data: dict[str, TopicMessages] = {}
        ids: dict[int, str] = {}
        for tid, name, typ, ser in topics:
            if name not in wanted:
                continue
            if ser != "cdr":
                raise ReaderError(f"{p}: topic {name} is serialised as {ser!r}, only cdr is supported",
                                  file=str(p), topic=name)
            if typ not in typestore.fielddefs:
                raise ReaderError(f"{p}: topic {name} has type {typ}, which the rosbags ROS 2 "
                                  f"{distro or DEFAULT_ROS2_DISTRO} typestore does not know; record the bag "
                                  f"with metadata.yaml (type definitions) or convert it", file=str(p), topic=name)
            data[name] = TopicMessages(name, typ, "cdr", typestore)
            ids[int(tid)] = name
        if ids:
            marks = ",".join("?" * len(ids))
            cur = con.execute(f"SELECT topic_id, timestamp, data FROM messages WHERE topic_id IN ({marks}) "
                              f"ORDER BY timestamp", list(ids))
            for tid, ts, raw in cur:
                tm = data[ids[tid]]
                tm.log_ns.append(int(ts))
                tm.raws.append(raw)
        return data, available
    finally:
        con.close()


def _check_types(p: Path, conns: Iterable[Any]) -> None:
    types: dict[str, set[str]] = {}
    for c in conns:
        types.setdefault(c.topic, set()).add(c.msgtype)
    for topic, ts in types.items():
        if len(ts) > 1:
            raise ReaderError(f"{p}: topic {topic} carries several message types {sorted(ts)}; cannot "
                              f"read one speed field from it", file=str(p), topic=topic)


def _ros_name(name: str) -> str:
    return name if "/msg/" in name else name.replace("/", "/msg/", 1)


@lru_cache(maxsize=64)
def _mcap_store(defs: tuple[tuple[str, str, str], ...]) -> Any:
    """A rosbags typestore of MCAP schemas ``(name, encoding, text)`` (cached across files)."""
    from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore
    store = get_typestore(Stores.EMPTY)
    for name, encoding, text in defs:
        if encoding in ("ros2msg", "ros1msg"):
            store.register(get_types_from_msg(text, _ros_name(name)))
        else:  # ros2idl
            sep = "=" * 80 + "\n"
            parts = [x.split("\n", 1)[1] for x in text.split(sep)[1:]] if text.startswith(f"{sep}IDL: ") else [text]
            for part in parts:
                store.register(get_types_from_idl(part))
    return store


def _mcap_typestore(schemas: Iterable[Any]) -> tuple[Any, dict[int, str]]:
    """A rosbags typestore holding the types of the MCAP schemas; schema id → type name."""
    usable = [sc for sc in schemas if sc.encoding in ("ros2msg", "ros1msg", "ros2idl")]
    key = tuple(sorted({(sc.name, sc.encoding, sc.data.decode("utf-8")) for sc in usable}))
    return _mcap_store(key), {sc.id: _ros_name(sc.name) for sc in usable}


def _collect_mcap(p: Path, wanted: set[str]) -> tuple[dict[str, TopicMessages], dict[str, str], list[str]]:
    """Collect raw messages of ``wanted`` topics with the mcap reader."""
    from mcap.reader import make_reader

    notes: list[str] = []
    errors = _backend_errors()
    try:
        with open(p, "rb") as fh:
            reader = make_reader(fh)
            summary = reader.get_summary()
            if summary is not None and summary.channels:
                channels = dict(summary.channels)
                schemas = dict(summary.schemas)
            else:  # no summary section: one linear pass to find channels
                notes.append("MCAP has no summary section; scanned the whole file for channels")
                channels, schemas = {}, {}
                for sc, ch, _ in reader.iter_messages(log_time_order=False):
                    channels.setdefault(ch.id, ch)
                    if sc is not None:
                        schemas.setdefault(sc.id, sc)
                fh.seek(0)
                reader = make_reader(fh)
            available = {ch.topic: _mcap_type_name(schemas.get(ch.schema_id), ch) for ch in channels.values()}
            sel = [ch for ch in channels.values() if ch.topic in wanted]
            data: dict[str, TopicMessages] = {}
            by_channel: dict[int, TopicMessages] = {}
            need_store = [schemas[ch.schema_id] for ch in sel
                          if ch.message_encoding in ("cdr", "ros1") and ch.schema_id in schemas]
            store, names = _mcap_typestore(need_store) if need_store else (None, {})
            for ch in sel:
                enc = ch.message_encoding
                if enc not in ("cdr", "ros1", "json"):
                    raise ReaderError(f"{p}: topic {ch.topic} uses message encoding {enc!r}; supported are "
                                      f"cdr (ROS 2), ros1 and json", file=str(p), topic=ch.topic)
                msgtype = names.get(ch.schema_id) if enc != "json" else available[ch.topic]
                if enc != "json" and msgtype is None:
                    raise ReaderError(f"{p}: topic {ch.topic} ({enc}) has no ros2msg/ros2idl/ros1msg schema, "
                                      f"so its messages cannot be decoded", file=str(p), topic=ch.topic)
                tm = data.get(ch.topic)
                if tm is None:
                    tm = data[ch.topic] = TopicMessages(ch.topic, msgtype, enc, store)
                elif tm.msgtype != msgtype or tm.encoding != enc:
                    raise ReaderError(f"{p}: topic {ch.topic} carries several message types; cannot read "
                                      f"one speed field from it", file=str(p), topic=ch.topic)
                by_channel[ch.id] = tm
            if sel:
                for _, ch, msg in reader.iter_messages(topics=sorted({c.topic for c in sel}),
                                                       log_time_order=False):
                    tm = by_channel[ch.id]
                    tm.log_ns.append(msg.log_time)
                    tm.raws.append(msg.data)
            return data, available, notes
    except ReaderError:
        raise
    except errors as e:
        raise _corrupt(p, "mcap", e) from None


def _mcap_type_name(schema: Any, channel: Any) -> str:
    if schema is None:
        return f"({channel.message_encoding}, no schema)"
    return schema.name or f"({channel.message_encoding})"


# --------------------------------------------------------------------------------------------
# profile → values
# --------------------------------------------------------------------------------------------

def _opt(spec: Any, name: str, default: Any = None) -> Any:
    """An optional signal key that older profile schemas may not have."""
    return getattr(spec, name, default) if not isinstance(spec, dict) else spec.get(name, default)


def _signals(profile: SourceProfile) -> dict[str, SignalSpec]:
    out = {"speed": profile.speed}
    for k, v in (getattr(profile, "extras", None) or {}).items():
        out[k] = v
    return out


def _wanted_topics(profile: SourceProfile) -> set[str]:
    return {t for s in _signals(profile).values() if (t := _opt(s, "topic"))}


def _is_navsatfix(spec: Any, msgtype: str | None) -> bool:
    kind = _opt(spec, "kind")
    if kind == "navsatfix":
        return True
    return kind is None and _opt(spec, "field") is None and bool(msgtype) and msgtype.endswith("NavSatFix")


def _topic_missing(p: Path, role: str, topic: str, available: dict[str, str]) -> ReaderError:
    have = ", ".join(f"{t} ({ty})" for t, ty in sorted(available.items())) or "none"
    return ReaderError(f"{p}: topic {topic!r} named by the profile ({role}) is not in the file; the "
                       f"topics are: {have}. Fix {role}.topic in the profile",
                       file=str(p), topic=topic, available=sorted(available))


def _field_values(p: Path, tm: TopicMessages, paths: list[str], notes: list[str]
                  ) -> dict[str, npt.NDArray[np.float64]]:
    """Values of ``paths`` on every message of ``tm`` (typed or JSON)."""
    where = f"{p}: topic {tm.topic}"
    if tm.encoding == "json":
        return _json_values(p, tm, paths, notes)
    try:
        for q in paths:
            resolve_path(tm.typestore, tm.msgtype, q, where)
        vals, extra_notes = extract_fields(tm.raws, tm.typestore, tm.msgtype, paths, tm.encoding)
    except ReaderError as e:
        msg = e.message if str(p) in e.message else f"{p}: topic {tm.topic}: {e.message}"
        raise ReaderError(msg, **{"file": str(p), "topic": tm.topic, **e.context}) from None
    notes.extend(f"{tm.topic}: {n}" for n in extra_notes)
    return vals


def _json_values(p: Path, tm: TopicMessages, paths: list[str], notes: list[str]
                 ) -> dict[str, npt.NDArray[np.float64]]:
    n = len(tm.raws)
    out = {q: np.full(n, np.nan) for q in paths}
    steps = {q: parse_path(q) for q in paths}
    missing = dict.fromkeys(paths, 0)
    bad = 0
    first: Any = None
    for i, raw in enumerate(tm.raws):
        try:
            obj = json.loads(raw)
        except (UnicodeDecodeError, json.JSONDecodeError):
            bad += 1
            continue
        if first is None:
            first = obj
        for q in paths:
            try:
                out[q][i] = get_path(obj, steps[q])
            except (KeyError, AttributeError, IndexError, TypeError, ValueError):
                missing[q] += 1
    for q, k in missing.items():
        if k and k + bad >= n:
            keys = sorted(first) if isinstance(first, dict) else type(first).__name__
            raise ReaderError(f"{p}: field {q!r} is not in the JSON messages of topic {tm.topic}; their "
                              f"top-level keys are {keys}. Fix the field in the profile",
                              file=str(p), topic=tm.topic, field=q)
        if k:
            notes.append(f"{tm.topic}: field {q} is missing in {k} of {n} JSON messages; NaN there")
    if bad == n:
        raise ReaderError(f"{p}: none of the {n} messages of topic {tm.topic} is valid JSON", file=str(p),
                          topic=tm.topic)
    if bad:
        notes.append(f"{tm.topic}: {bad} of {n} JSON messages could not be parsed; their values are NaN")
    return out


def _json_has(tm: TopicMessages, dotted: str) -> bool:
    for raw in tm.raws[:5]:
        try:
            get_path(json.loads(raw), parse_path(dotted))
            return True
        except Exception:  # noqa: BLE001
            continue
    return False


def _stamp_paths(tm: TopicMessages) -> tuple[str, str] | None:
    if tm.encoding == "json":
        for nsf in ("nanosec", "nsec"):
            if _json_has(tm, "header.stamp.sec") and _json_has(tm, f"header.stamp.{nsf}"):
                return "header.stamp.sec", f"header.stamp.{nsf}"
        return None
    if has_path(tm.typestore, tm.msgtype, "header.stamp.sec") and \
            has_path(tm.typestore, tm.msgtype, "header.stamp.nanosec"):
        return "header.stamp.sec", "header.stamp.nanosec"
    return None


def _times(p: Path, tm: TopicMessages, spec: Any, vals: dict[str, np.ndarray], stamp: tuple[str, str] | None,
           notes: list[str], role: str) -> npt.NDArray[np.float64]:
    """Sample times of ``tm`` as chosen by ``time_source``. [s]"""
    ns = np.asarray(tm.log_ns, dtype=np.int64)
    log_t = (ns // 1_000_000_000).astype(np.float64) + (ns % 1_000_000_000).astype(np.float64) * 1e-9
    source = _opt(spec, "time_source", "auto") or "auto"
    if source == "log":
        return log_t
    if stamp is None:
        if source == "header":
            raise ReaderError(f"{p}: {role}.time_source is header but {tm.msgtype} on {tm.topic} has no "
                              f"header.stamp; use time_source: log", file=str(p), topic=tm.topic)
        notes.append(f"{tm.topic}: {tm.msgtype} has no header; times are the log (receive) times")
        return log_t
    sec, nsec = vals[stamp[0]], vals[stamp[1]]
    hdr_t = sec + nsec * 1e-9
    zero = (sec == 0) & (nsec == 0)
    bad = zero | ~np.isfinite(hdr_t)
    if bad.any():
        if source == "header":
            raise ReaderError(f"{p}: {int(bad.sum())} of {bad.size} messages on {tm.topic} have header.stamp 0; "
                              f"use time_source: log (the receive time) or auto", file=str(p), topic=tm.topic)
        what = "all" if bad.all() else f"{int(bad.sum())} of {bad.size}"
        notes.append(f"{tm.topic}: header.stamp is 0 on {what} messages; times are the log (receive) times")
        return log_t
    return hdr_t


def _unit_factor(p: Path, spec: Any, role: str) -> float:
    unit = _opt(spec, "unit")
    table = SPEED_UNITS if role == "speed" else EXTRA_UNITS.get(role, {})
    if unit is None:
        f = 1.0
    elif unit in table:
        f = table[unit]
    else:
        raise ReaderError(f"{p}: unit {unit!r} of {role} is not known; use one of {sorted(table)}",
                          file=str(p), unit=unit)
    scale = _opt(spec, "scale")
    return f * (1.0 if scale is None else float(scale))


def _read_signal(p: Path, role: str, spec: Any, data: dict[str, TopicMessages], available: dict[str, str],
                 notes: list[str]) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray], str]:
    """(t_s, value, extras, description) of one profile signal."""
    topic = _opt(spec, "topic")
    if not topic:
        raise ReaderError(f"{p}: {role}.topic is required for ROS/MCAP sources", file=str(p))
    if topic not in available:
        raise _topic_missing(p, role, topic, available)
    tm = data.get(topic)
    if tm is None or not tm.raws:
        raise ReaderError(f"{p}: topic {topic!r} ({available[topic]}) has no messages; nothing to read for "
                          f"{role}", file=str(p), topic=topic)
    stamp = _stamp_paths(tm)
    stamp_paths = list(stamp) if stamp else []
    if _is_navsatfix(spec, tm.msgtype):
        vals = _field_values(p, tm, [*NAVSATFIX_FIELDS, *stamp_paths], notes)
        t = _times(p, tm, spec, vals, stamp, notes, role)
        t_mid, v, ext = _fix_speed(p, tm, t, vals, _opt(spec, "distance", "haversine") or "haversine", notes)
        return t_mid, v * _unit_factor(p, {"scale": _opt(spec, "scale")}, role), ext, \
            f"{topic} NavSatFix → speed"
    norm = _opt(spec, "norm")
    fld = _opt(spec, "field")
    paths = list(norm) if norm else ([fld] if fld else [])
    if not paths:
        raise ReaderError(f"{p}: {role} needs a field (dotted path) on topic {topic} or kind: navsatfix",
                          file=str(p), topic=topic)
    vals = _field_values(p, tm, [*dict.fromkeys(paths + stamp_paths)], notes)
    t = _times(p, tm, spec, vals, stamp, notes, role)
    if norm:
        v = np.sqrt(np.sum([vals[q] ** 2 for q in paths], axis=0))
    else:
        v = vals[paths[0]].copy()
        if _opt(spec, "abs", False):
            v = np.abs(v)
    return t, v * _unit_factor(p, spec, role), {}, f"{topic} {'|' + ','.join(paths) + '|' if norm else paths[0]}"


def _fix_speed(p: Path, tm: TopicMessages, t: np.ndarray, vals: dict[str, np.ndarray], method: str,
               notes: list[str]) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    lat, lon, alt, status = (vals[k] for k in NAVSATFIX_FIELDS)
    good = (np.isfinite(lat) & np.isfinite(lon) & (np.abs(lat) <= 90) & (np.abs(lon) <= 180)
            & (status >= 0) & np.isfinite(t) & ~((lat == 0) & (lon == 0)))
    if (~good).any():
        notes.append(f"{tm.topic}: dropped {int((~good).sum())} of {good.size} fixes without a valid "
                     f"position (status < 0, NaN or 0/0)")
    order = np.argsort(t[good], kind="stable")
    t, lat, lon, alt = (a[good][order] for a in (t, lat, lon, alt))
    keep = np.ones(t.size, dtype=bool)
    keep[1:] = np.diff(t) > 0
    if (~keep).any():
        notes.append(f"{tm.topic}: dropped {int((~keep).sum())} fixes with a repeated time stamp")
        t, lat, lon, alt = t[keep], lat[keep], lon[keep], alt[keep]
    if t.size < 2:
        raise ReaderError(f"{p}: topic {tm.topic} has {t.size} valid GNSS fix(es); speed needs at least two",
                          file=str(p), topic=tm.topic)
    t_mid, v, ext = speed_from_fixes(t, lat, lon, alt, method=method)
    notes.append(f"{tm.topic}: speed from successive fixes ({method} distance / Δt, at interval midpoints); "
                 f"elevation_m is the fix altitude above the WGS 84 ellipsoid")
    return t_mid, v, ext




def _build_trace(p: Path, profile: SourceProfile, data: dict[str, TopicMessages], available: dict[str, str],
                 notes: list[str]) -> RawTrace:
    t, v, extras, desc = _read_signal(p, "speed", profile.speed, data, available, notes)
    for key, spec in (getattr(profile, "extras", None) or {}).items():
        topic = _opt(spec, "topic")
        if topic and topic not in available:
            notes.append(f"extra {key}: topic {topic} is not in the file; skipped")
            continue
        if _is_navsatfix(spec, available.get(topic)) and key in ("lat_deg", "lon_deg", "elevation_m"):
            tm = data[topic]
            stamp = _stamp_paths(tm)
            vals = _field_values(p, tm, [*NAVSATFIX_FIELDS, *(stamp or ())], notes)
            te = _times(p, tm, spec, vals, stamp, notes, key)
            src = {"lat_deg": "latitude", "lon_deg": "longitude", "elevation_m": "altitude"}[key]
            ok = vals["status.status"] >= 0
            extras[key] = interp_onto(t, te[ok], vals[src][ok])
            continue
        te, ve, _, _ = _read_signal(p, key, spec, data, available, notes)
        extras[key] = interp_onto(t, te, ve)
    finite_t = t[np.isfinite(t)]
    epoch = bool(finite_t.size) and float(finite_t.min()) > EPOCH_MIN_S
    start = datetime.fromtimestamp(float(finite_t.min()), tz=UTC) if epoch else None
    neg = int(np.sum(v < -0.05))
    if neg:
        notes.append(f"speed: {neg} of {v.size} samples are negative (reversing or a signed axis); "
                     f"set abs: true (or norm) in the profile if speed should be unsigned")
    notes.insert(0, f"speed from {desc} ({len(t)} samples)")
    return RawTrace(t_s=t, speed_mps=v, extras=extras, start_time=start, notes=notes,
                    raw_rate_hz=median_rate_hz(t), epoch=epoch)


__all__ = ["TopicMessages", "list_topics", "read_mcap", "read_rosbag1", "read_rosbag2"]
