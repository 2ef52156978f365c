"""CAN-log reader: python-can reads the frames, cantools decodes the speed signal.

Formats (python-can readers, chosen by suffix):

=========  =====================  ==================================================
suffix     format                 reader
=========  =====================  ==================================================
``.log``   candump ``-L`` text    :class:`can.CanutilsLogReader`
``.asc``   Vector ASC             :class:`can.ASCReader` (absolute time from its ``date`` header)
``.blf``   Vector BLF             :class:`can.BLFReader`
``.trc``   PCAN-View TRC          :class:`can.TRCReader`
``.csv``   libpanda CSV export    ``Time,Bus,MessageID,Message,MessageLength`` (read here; see below)
=========  =====================  ==================================================

A ``.csv`` file reaches this reader only when the profile says ``format: can`` (``auto`` sends
``.csv`` to the CSV-trace reader); its header must be the libpanda one. libpanda CSVs that went
through a spreadsheet are repaired: payloads that lost leading zeros are left-padded to
``2 × MessageLength`` hex digits, payloads that are not hex (``5.90E+90``) are dropped, and both
are counted in the notes.

Decoding: only frames whose arbitration id is the configured message's (or an extra signal's)
are kept while python-can iterates; cantools then decodes those payloads
(``decode_choices=False``). The speed unit comes from the DBC signal's unit (kph, km/h, mph,
m/s), unless the profile's ``speed.unit`` overrides it; ``speed.scale`` multiplies after that.

Timestamps are the log's: epoch seconds for candump, BLF, TRC (python-can reads the TRC's
``$STARTTIME``, which PCAN-View writes in local time: taken as UTC) and ASC with a ``date``
header; otherwise relative seconds. A start before 1990 or in the future is treated as relative.

Strict by default: a zero-length, binary-garbage, truncated (cut inside a record) or damaged
file, a DBC without the signal, or a log without a frame of the message is a
:class:`~tasks.ingest.readers.base.ReaderError` saying what and where. ``allow_truncated=True``
(profile key ``speed.allow_truncated`` if the profile schema has it) keeps the frames before the
damage instead and says so in the notes.
"""

from __future__ import annotations

import csv
import io
import logging
import re
import threading
import time
from collections import Counter
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from types import MappingProxyType
from typing import TYPE_CHECKING

import can
import numpy as np
import numpy.typing as npt

from equicycle.units import CHANNEL_UNITS as _EXTRA_UNITS
from tasks.ingest.dbc import MessageRef, find_signal, load_dbc, parse_message_ref, speed_unit_factor
from tasks.ingest.readers.base import EXTRA_KEYS, RawTrace, ReaderError, interp_onto, median_rate_hz

if TYPE_CHECKING:
    from cantools.database.can import Message as DbcMessage

    from tasks.ingest.profile import SignalSpec, SourceProfile

#: CAN log format → python-can reader class (``libpanda_csv`` is read by :func:`_iter_libpanda_csv`)
CAN_READERS: Mapping[str, type] = MappingProxyType({
    "candump": can.CanutilsLogReader,
    "asc": can.ASCReader,
    "blf": can.BLFReader,
    "trc": can.TRCReader,
})
#: lower-case suffix → CAN log format
CAN_SUFFIXES: Mapping[str, str] = MappingProxyType({
    ".log": "candump", ".asc": "asc", ".blf": "blf", ".trc": "trc", ".csv": "libpanda_csv",
})
CAN_FORMATS: tuple[str, ...] = (*CAN_READERS, "libpanda_csv")

LIBPANDA_HEADER = ("Time", "Bus", "MessageID", "Message", "MessageLength")


_EPOCH_MIN = 631152000.0  # 1990-01-01 UTC


@dataclass
class FrameScan:
    """Frames of the selected ids, collected in one pass over a log.

    ``t_s[id]`` are the frame times [s], ``data[id]`` the payloads; ``n_frames`` counts every
    data frame in the file; ``ids`` counts frames per arbitration id (for error messages).
    """

    t_s: dict[int, list[float]]
    data: dict[int, list[bytes]]
    n_frames: int = 0
    ids: Counter = field(default_factory=Counter)
    channels: dict[int, set] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)


# --------------------------------------------------------------------------- entry point

def read(path: Path, profile: SourceProfile) -> RawTrace:
    """Read a CAN log with the profile's ``speed`` block (``dbc``, ``message``/``frame_id``, ``signal``)."""
    spec = profile.speed
    if not spec.dbc:
        raise ReaderError("the profile names no DBC: set speed.dbc (relative to the profile file)",
                          file=str(path))
    extras = {k: v for k, v in (profile.extras or {}).items()}
    return decode_log(
        Path(path), profile.resolve(spec.dbc), parse_message_ref(spec.message, spec.frame_id), spec.signal or "",
        unit=spec.unit, scale=spec.scale, extras=extras,
        dbc_resolver=profile.resolve,
        can_format=getattr(spec, "can_format", None),
        allow_truncated=bool(getattr(spec, "allow_truncated", False)),
    )


def _check_scan(p: Path, fmt: str, scan: FrameScan, msg: DbcMessage) -> None:
    """A :class:`ReaderError` when the log has no data frame, or none of the speed message ``msg``."""
    if scan.n_frames == 0:
        raise ReaderError(f"{p}: no CAN data frames in this {fmt} file (it is empty or holds only "
                          f"error/status records)", file=str(p), format=fmt)
    if not scan.t_s.get(msg.frame_id):
        common = ", ".join(f"0x{i:X}" for i, _ in scan.ids.most_common(12))
        raise ReaderError(f"{p}: no frame of message {msg.name} (id 0x{msg.frame_id:X}) among its "
                          f"{scan.n_frames} frames; ids present include {common} — check speed.message and the "
                          f"DBC for this vehicle", file=str(p), can_message=msg.name, frame_id=msg.frame_id)


def decode_log(path: str | Path, dbc: str | Path, message: MessageRef, signal: str, *,
               unit: str | None = None, scale: float | None = None,
               extras: Mapping[str, SignalSpec] | None = None, dbc_resolver=None,
               can_format: str | None = None, allow_truncated: bool = False) -> RawTrace:
    """Decode one speed signal (and optional extras) from a CAN log.

    Parameters
    ----------
    path : the CAN log (.log candump -L, .asc, .blf, .trc, or a libpanda .csv).
    dbc : the DBC file; loaded with :func:`tasks.ingest.dbc.load_dbc` (tolerant, cached).
    message : message name or frame id of the speed signal.
    signal : name of the speed signal in that message.
    unit : override of the DBC signal's unit (mps, kmh, mph, ...).
    scale : multiply the speed by this after the unit conversion. [1]
    extras : extra channels (keys of :data:`~tasks.ingest.readers.base.EXTRA_KEYS`), each a spec
        with ``message``/``frame_id``, ``signal`` and optional ``dbc``, ``unit``, ``scale``; they
        are interpolated linearly onto the speed frames' times (NaN outside their span).
    dbc_resolver : resolves an extra's relative ``dbc`` path (the profile's ``resolve``).
    can_format : force a format (one of :data:`CAN_FORMATS`) instead of the suffix.
    allow_truncated : keep the frames before a truncated or damaged record instead of failing.

    Returns
    -------
    RawTrace with ``t_s`` [s] and ``speed_mps`` [m/s], one sample per decoded frame, in log order.
    """
    p = Path(path)
    fmt = can_format_of(p, can_format)
    db, dbc_notes = load_dbc(dbc, [message])
    where = Path(dbc).name
    msg, sig = find_signal(db, message, signal, where)
    factor, unit_used = speed_unit_factor(sig.unit, unit, f"{msg.name}.{sig.name}")
    wanted: dict[int, list[tuple[str, DbcMessage, str, float]]] = {msg.frame_id: [("speed", msg, sig.name, 1.0)]}

    notes = [f"DBC {where}: {n}" for n in dbc_notes]
    for key, spec in (extras or {}).items():
        emsg, ename, efactor, enotes = _extra_target(key, spec, dbc, dbc_resolver)
        wanted.setdefault(emsg.frame_id, []).append((key, emsg, ename, efactor))
        notes.extend(enotes)

    scan = scan_frames(p, wanted.keys(), can_format=fmt, allow_truncated=allow_truncated)
    notes.extend(scan.notes)
    _check_scan(p, fmt, scan, msg)

    decoded = {fid: _decode_frames(scan, fid, [(k, m, s) for k, m, s, _ in targets], p)
               for fid, targets in wanted.items()}
    t_speed, values, dnotes = decoded[msg.frame_id]
    notes.extend(dnotes)
    v = values["speed"]
    ok = np.isfinite(v)
    if not ok.any():
        raise ReaderError(f"{p}: none of the {v.size} frames of {msg.name} (0x{msg.frame_id:X}) decodes to a "
                          f"{sig.name} value (payloads shorter than the DBC's {msg.length} bytes, or the signal "
                          f"is multiplexed out) — check the DBC", file=str(p), can_message=msg.name)
    speed = v * factor * (1.0 if scale is None else float(scale))
    if len(scan.channels.get(msg.frame_id, ())) > 1:
        notes.append(f"frames of 0x{msg.frame_id:X} come from channels {sorted(map(str, scan.channels[msg.frame_id]))}; "
                     f"all were used")

    extra_arrays: dict[str, npt.NDArray[np.float64]] = {}
    for fid, targets in wanted.items():
        te, vals, enotes = decoded[fid]
        if fid != msg.frame_id:
            notes.extend(enotes)
        for key, _m, _s, efactor in targets:
            if key != "speed":
                extra_arrays[key] = interp_onto(t_speed, te, vals[key] * efactor)

    t = t_speed
    epoch, start_time = _epoch_of(t)
    if not epoch and t.size and t.min() > _EPOCH_MIN:
        notes.append("timestamps are not a plausible wall-clock time; used as relative seconds")
        t = t - t.min()
    if unit and sig.unit and unit.strip().lower() != str(sig.unit).strip().lower():
        notes.append(f"speed unit {unit!r} from the profile overrides the DBC's {sig.unit!r}")
    if fmt == "trc" and epoch:
        notes.append("TRC start time carries no time zone (PCAN-View writes local time); taken as UTC")
    return RawTrace(t_s=t, speed_mps=speed, extras=extra_arrays, start_time=start_time, notes=notes,
                    raw_rate_hz=median_rate_hz(t), epoch=epoch)


# --------------------------------------------------------------------------- frame iteration

def can_format_of(path: str | Path, can_format: str | None = None) -> str:
    """The CAN log format of ``path``: ``can_format`` if given, else from the suffix."""
    if can_format:
        if can_format not in CAN_FORMATS:
            raise ReaderError(f"unknown CAN log format {can_format!r}; use one of {list(CAN_FORMATS)}",
                              can_format=can_format)
        return can_format
    suffix = Path(path).suffix.lower()
    fmt = CAN_SUFFIXES.get(suffix)
    if fmt is None:
        raise ReaderError(f"{path}: cannot tell the CAN log format from the suffix {suffix!r}; known suffixes "
                          f"are {sorted(CAN_SUFFIXES)} (.log candump -L, .asc, .blf, .trc, .csv libpanda)",
                          file=str(path), suffix=suffix)
    return fmt


def iter_frames(path: str | Path, can_format: str | None = None) -> Iterator[can.Message]:
    """Every record python-can reads from a CAN log (data, remote and error frames), in file order.

    Raises ReaderError for a file that is empty, binary garbage, or that python-can cannot read.
    """
    p = Path(path)
    fmt = can_format_of(p, can_format)
    _check_file(p, fmt)
    yield from _guarded(p, fmt, _open_reader(p, fmt), allow_truncated=False, notes=[])


def scan_frames(path: str | Path, ids, can_format: str | None = None, allow_truncated: bool = False) -> FrameScan:
    """Collect the times and payloads of data frames whose arbitration id is in ``ids`` (one pass)."""
    p = Path(path)
    fmt = can_format_of(p, can_format)
    _check_file(p, fmt)
    want = frozenset(int(i) for i in ids)
    t_s: dict[int, list[float]] = {i: [] for i in want}
    data: dict[int, list[bytes]] = {i: [] for i in want}
    channels: dict[int, set] = {i: set() for i in want}
    last_channel: dict[int, object] = {}
    counts: Counter = Counter()
    notes: list[str] = []
    n = 0
    for m in _guarded(p, fmt, _open_reader(p, fmt, notes), allow_truncated=allow_truncated, notes=notes):
        if m.is_error_frame or m.is_remote_frame:
            continue
        n += 1
        aid = m.arbitration_id
        if aid in want:
            t_s[aid].append(m.timestamp)
            data[aid].append(bytes(m.data))
            ch = m.channel
            if last_channel.get(aid, _NONE) != ch:
                last_channel[aid] = ch
                channels[aid].add(ch)
        elif len(counts) < 4096:
            counts[aid] += 1  # other ids, for the "no frame of id X" message
    for aid in want:
        if t_s[aid]:
            counts[aid] = len(t_s[aid])
    if fmt == "asc":
        _asc_local_to_utc(t_s, notes)
    return FrameScan(t_s=t_s, data=data, n_frames=n, ids=counts, channels=channels, notes=notes)


_NONE = object()


def _asc_local_to_utc(t_s: dict[int, list[float]], notes: list[str]) -> None:
    """python-can turns the ASC header date into epoch seconds in the *reader's* local time zone;
    re-read it as UTC so that the same file gives the same times on every machine."""
    firsts = [v[0] for v in t_s.values() if v]
    if not firsts:
        return
    t0 = min(firsts)
    if not _EPOCH_MIN < t0 < time.time() + 366 * 86400:
        return
    offset = datetime.fromtimestamp(t0).astimezone().utcoffset()
    shift = offset.total_seconds() if offset else 0.0
    if shift:
        for v in t_s.values():
            v[:] = [x + shift for x in v]
    notes.append("ASC header date carries no time zone; taken as UTC")


def _check_file(p: Path, fmt: str) -> None:
    try:
        size = p.stat().st_size
    except OSError as e:
        raise ReaderError(f"{p}: cannot open the CAN log ({e.strerror or e})", file=str(p)) from None
    if size == 0:
        raise ReaderError(f"{p}: the file is empty (0 bytes); nothing to decode", file=str(p), format=fmt)
    if fmt != "blf":
        with p.open("rb") as fh:
            head = fh.read(4096)
        ctrl = sum(1 for b in head if b < 9 or 13 < b < 32)
        if b"\x00" in head or ctrl > len(head) // 100:
            raise ReaderError(f"{p}: binary data in this {fmt} file, which should be text — the file is garbage or "
                              f"mislabelled (check its suffix)", file=str(p), format=fmt)


def _open_reader(p: Path, fmt: str, notes: list[str] | None = None):
    """An iterable of python-can messages (the reader owns the open file; closed by _guarded)."""
    if fmt == "libpanda_csv":
        return _iter_libpanda_csv(p, notes if notes is not None else [])
    cls = CAN_READERS[fmt]
    try:
        if fmt == "blf":
            return cls(str(p))
        fh = p.open("r", encoding="utf-8", errors="replace", newline=None)
        if fmt == "asc":
            return cls(fh, relative_timestamp=False)
        return cls(fh)
    except Exception as e:  # python-can raises struct.error, BLFParseError, ValueError... on bad headers
        raise ReaderError(f"{p}: python-can's {cls.__name__} cannot read this {fmt} file ({_cause(e)}); it is "
                          f"truncated, damaged or not a {fmt} file", file=str(p), format=fmt) from None


class _WarnCapture(logging.Handler):
    """Collects python-can's own warnings ('Failed to parse message ...') of the current thread."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.thread = threading.get_ident()
        self.records: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        if record.thread == self.thread:
            self.records.append(record.getMessage())


def _guarded(p: Path, fmt: str, reader, allow_truncated: bool, notes: list[str]) -> Iterator[can.Message]:
    """Iterate a python-can reader, turning its failures into ReaderErrors (or notes when tolerated)."""
    logger = logging.getLogger("can.io.trc") if fmt == "trc" else None
    cap = _WarnCapture()
    if logger is not None:
        logger.addHandler(cap)
    n = 0
    prev: can.Message | None = None  # held back one record: the last one may be cut off
    try:
        try:
            for m in reader:
                n += 1
                if prev is not None:
                    yield prev
                prev = m
        except ReaderError:
            raise
        except Exception as e:
            tail = _tail_incomplete(p) if fmt != "blf" else True
            what = "truncated (it ends inside a record)" if tail else "damaged"
            if allow_truncated and n > 0:
                notes.append(f"python-can stopped after {n} records ({_cause(e)}): the file looks {what}; "
                             f"kept the frames before")
                if prev is not None:
                    yield prev
                return
            raise ReaderError(f"{p}: python-can could not read record {n + 1} of this {fmt} file ({_cause(e)}): the "
                              f"file looks {what} — re-export it, or allow truncated files in the profile",
                              file=str(p), format=fmt, records_read=n) from None
    finally:
        if logger is not None:
            logger.removeHandler(cap)
        closer = getattr(reader, "stop", None)
        if closer is not None:
            try:
                closer()
            except Exception:  # closing a half-read file must not hide the real error
                pass
    if fmt == "blf":
        declared, actual = int(getattr(reader, "file_size", 0) or 0), p.stat().st_size
        if declared > actual:
            if not allow_truncated:
                raise ReaderError(f"{p}: the BLF header declares {declared} bytes but the file has {actual}: the "
                                  f"file is truncated ({n} records readable) — re-export it, or allow truncated "
                                  f"files in the profile", file=str(p), format=fmt, records_read=n)
            notes.append(f"BLF truncated: {actual} of the {declared} bytes its header declares; kept {n} records")
    bad = [r for r in cap.records if "Failed to parse" in r]
    tail_cut = fmt != "blf" and _tail_incomplete(p)
    last_line = _last_line(p) if tail_cut else ""
    last_failed = bool(bad and last_line and last_line.strip() in bad[-1])
    short = (prev is not None and not prev.is_error_frame and not prev.is_remote_frame
             and len(prev.data) < prev.dlc)
    # How each text format shows a cut: candump writes a newline after every frame, so a missing
    # final newline is a cut; TRC/ASC/libpanda records carry their length, so an unterminated last
    # record is cut when it has fewer data bytes than its DLC (or does not parse); an ASC log also
    # ends with "End TriggerBlock" when the logger closed it.
    why = None
    if tail_cut and (fmt == "candump" or short or last_failed):
        why = f"the file ends inside its last record ({last_line.strip()[:60]!r}, no final newline)"
    elif fmt == "asc" and n > 0 and not _has_asc_end(p):
        why = "the ASC log has no closing 'End TriggerBlock'"
    last_failed = last_failed and why is not None
    if why is not None and not allow_truncated:
        raise ReaderError(f"{p}: {why}: the file looks truncated ({n} records read) — re-export it, or allow "
                          f"truncated files in the profile (speed.allow_truncated: true drops the partial last "
                          f"record)", file=str(p), format=fmt, records_read=n)
    if prev is not None:
        if why is not None and not last_failed and (fmt == "candump" or short or tail_cut or fmt == "asc"):
            notes.append(f"truncated file: {why}; dropped the last record, kept {n - 1}")
        else:
            yield prev
    if last_failed:
        notes.append(f"truncated file: {why}; dropped the unparseable last record")
        bad = bad[:-1]
    if bad:
        notes.append(f"python-can skipped {len(bad)} unparseable {fmt} records "
                     f"(first: {bad[0].split(chr(39))[1][:60] if chr(39) in bad[0] else bad[0][:60]!r})")


def _has_asc_end(p: Path) -> bool:
    """Whether an ASC log closes with ``End TriggerBlock`` (in its last 4 kB)."""
    with p.open("rb") as fh:
        fh.seek(0, io.SEEK_END)
        fh.seek(max(0, fh.tell() - 4096))
        return b"End TriggerBlock" in fh.read()


def _tail_incomplete(p: Path) -> bool:
    """True if the file does not end with a newline (the last text record may be cut off)."""
    with p.open("rb") as fh:
        fh.seek(0, io.SEEK_END)
        if fh.tell() == 0:
            return False
        fh.seek(-1, io.SEEK_END)
        return fh.read(1) not in (b"\n", b"\r")


def _last_line(p: Path) -> str:
    with p.open("rb") as fh:
        fh.seek(0, io.SEEK_END)
        size = fh.tell()
        fh.seek(max(0, size - 4096))
        tail = fh.read().decode("utf-8", errors="replace")
    return tail.rstrip("\r\n").rsplit("\n", 1)[-1]


def _cause(e: BaseException) -> str:
    s = " ".join(str(e).split()) or type(e).__name__
    return f"{type(e).__name__}: {s[:160]}"


# --------------------------------------------------------------------------- libpanda CSV

_HEX = re.compile(r"[0-9a-fA-F]*")


def _iter_libpanda_csv(p: Path, notes: list[str]) -> Iterator[can.Message]:
    """Frames of a libpanda ``Time,Bus,MessageID,Message,MessageLength`` CSV, with spreadsheet repairs."""
    with p.open("r", encoding="utf-8-sig", errors="replace", newline="") as fh:
        rows = csv.reader(fh)
        header = next(rows, None)
        if header is None or tuple(h.strip() for h in header) != LIBPANDA_HEADER:
            raise ReaderError(f"{p}: not a libpanda CAN CSV: the header is {header!r}, expected "
                              f"{','.join(LIBPANDA_HEADER)} (for a speed-trace CSV use format: csv)", file=str(p))
        padded = dropped = 0
        bad_rows: list[int] = []
        int_times = True
        last: list[str] | None = None
        lineno = 1
        pending: list[can.Message] = []
        for row in rows:
            lineno += 1
            if not row or not any(c.strip() for c in row):
                continue
            last = row
            try:
                t = float(row[0])
                bus = int(row[1])
                aid = int(row[2])
                payload = row[3].strip()
                dlc = int(row[4])
            except (ValueError, IndexError):
                bad_rows.append(lineno)
                continue
            if not (0 <= dlc <= 64) or not _HEX.fullmatch(payload) or len(payload) > 2 * dlc:
                dropped += 1
                continue
            if len(payload) < 2 * dlc:
                payload = payload.rjust(2 * dlc, "0")
                padded += 1
            if int_times and t != int(t):
                int_times = False
            pending.append(can.Message(timestamp=t, arbitration_id=aid, data=bytes.fromhex(payload),
                                       is_extended_id=aid > 0x7FF, channel=bus, dlc=dlc))
    if bad_rows:
        if last is not None and bad_rows[-1] == lineno and _tail_incomplete(p) and len(bad_rows) == 1:
            raise ReaderError(f"{p}: the last row ({','.join(last)[:60]!r}) is cut off: the file looks truncated — "
                              f"re-export it", file=str(p), records_read=len(pending))
        raise ReaderError(f"{p}: {len(bad_rows)} rows of the libpanda CSV cannot be parsed (first at line "
                          f"{bad_rows[0]}); expected Time,Bus,MessageID,Message,MessageLength", file=str(p))
    if padded:
        notes.append(f"left-padded {padded} payloads that had lost leading zeros (spreadsheet damage) to "
                     f"2×MessageLength hex digits")
    if dropped:
        notes.append(f"dropped {dropped} rows whose payload is not hex of MessageLength bytes (e.g. 5.90E+90: "
                     f"spreadsheet damage)")
    if pending and int_times:
        notes.append("timestamps are whole seconds (spreadsheet rounding): frames share time stamps")
    yield from pending


# --------------------------------------------------------------------------- decoding

def _decode_frames(scan: FrameScan, fid: int, targets: list[tuple[str, DbcMessage, str]], p: Path
                   ) -> tuple[npt.NDArray[np.float64], dict[str, npt.NDArray[np.float64]], list[str]]:
    """cantools-decode the payloads of frame id ``fid``; NaN where a frame does not decode."""
    ts = np.asarray(scan.t_s.get(fid, ()), dtype=np.float64)
    payloads = scan.data.get(fid, [])
    out = {key: np.full(ts.size, np.nan) for key, _, _ in targets}
    msg = targets[0][1]
    n_short = n_err = 0
    decode = msg.decode_simple
    names = [(key, name) for key, _, name in targets]
    cols = [out[key] for key, _ in names]
    memo: dict[bytes, tuple[float, ...] | None] = {}  # real logs repeat payloads a lot
    nan = float("nan")
    for i, d in enumerate(payloads):
        row = memo.get(d, _NONE)
        if row is _NONE:
            try:
                vals = decode(d, decode_choices=False, scaling=True, allow_truncated=False)
                row = tuple(float(vals.get(name, nan)) for _, name in names)
            except Exception:  # cantools DecodeError / struct errors for short or odd payloads
                row = None
            if len(memo) < 65536:
                memo[d] = row
        if row is None:
            if len(d) < msg.length:
                n_short += 1
            else:
                n_err += 1
            continue
        for col, v in zip(cols, row):
            col[i] = v
    notes = []
    if n_short:
        notes.append(f"dropped {n_short} frames of {msg.name} shorter than the DBC's {msg.length} bytes")
    if n_err:
        notes.append(f"dropped {n_err} frames of {msg.name} that cantools cannot decode")
    return ts, out, notes


def _extra_target(key: str, spec: SignalSpec, speed_dbc: str | Path, resolver) -> tuple[DbcMessage, str, float, list[str]]:
    if key not in EXTRA_KEYS:
        raise ReaderError(f"unknown extra channel {key!r}; use one of {sorted(EXTRA_KEYS)}", key=key)
    dbc = speed_dbc if not spec.dbc else (resolver(spec.dbc) if resolver else Path(spec.dbc))
    ref = parse_message_ref(spec.message, spec.frame_id)
    db, dnotes = load_dbc(dbc, [ref])
    msg, sig = find_signal(db, ref, spec.signal or "", Path(dbc).name)
    table = _EXTRA_UNITS[key]
    notes = [f"DBC {Path(dbc).name}: {n}" for n in dnotes] if dbc != speed_dbc else []
    unit = spec.unit if spec.unit is not None else (sig.unit or "")
    u = unit.strip().lower()
    if u in table:
        factor = table[u]
    elif not u:
        factor = 1.0
        notes.append(f"the DBC gives no unit for {msg.name}.{sig.name}; taken as {EXTRA_KEYS[key]}")
    else:
        raise ReaderError(f"unit {unit!r} of {msg.name}.{sig.name} cannot be converted to {EXTRA_KEYS[key]} for "
                          f"{key}; set extras.{key}.unit and extras.{key}.scale in the profile", key=key, unit=unit)
    return msg, sig.name, factor * (1.0 if spec.scale is None else float(spec.scale)), notes




def _epoch_of(t: npt.NDArray[np.float64]) -> tuple[bool, datetime | None]:
    if t.size == 0:
        return False, None
    t0 = float(np.nanmin(t))
    if _EPOCH_MIN < t0 < time.time() + 366 * 86400:
        return True, datetime.fromtimestamp(t0, tz=UTC)
    return False, None


__all__ = ["CAN_FORMATS", "CAN_READERS", "CAN_SUFFIXES", "FrameScan", "LIBPANDA_HEADER", "can_format_of",
           "decode_log", "iter_frames", "read", "scan_frames"]
