"""ASAM MDF reader (``.mf4``, ``.mdf``; MDF 4 and 3), read with asammdf.

Two kinds of MDF, one reader; which one a file is comes from the file and the profile:

* **Decoded signals** (calibration and test-bench tools: CANape, INCA, PUMA, …): the profile's
  ``speed.mdf.channel`` names the channel, or a list of names of which the first one found in the
  file wins (``speed.mdf.group`` pins a data group: its 0-based index, or its acquisition or
  source name). The unit is the file's (the channel's conversion or unit field, as asammdf reports
  it), read by :func:`equicycle.units.parse_speed_unit` (``km/h``, ``[km/h]``, ``km h-1``, ``kph``,
  ``m s-1``, ``mph`` ...); ``speed.unit``, if given, wins over it, with a note naming both when they
  disagree; a channel without a unit needs ``speed.unit``. Samples flagged invalid by the file's
  invalidation bits are dropped with a note.
* **Bus logging** (CANedge, Vector GL, IPEtronik… loggers): the raw CAN / CAN FD frames of the
  ``CAN_DataFrame`` channel groups are decoded with the profile's DBC through the same keys as a
  candump / ASC / BLF log (``speed.dbc``, ``message``/``frame_id``, ``signal``, ``unit``,
  ``scale``; extras by ``message``/``signal``). The frames are read one data fragment at a time
  (``asammdf.MDF.iter_get`` on the ``CAN_DataFrame`` structure, :data:`FRAGMENT_BYTES` per
  fragment), only the frames of the wanted ids are kept, and their payloads are decoded by the
  CAN reader's cantools decoder (:func:`tasks.ingest.readers.can._decode_frames`) once per
  distinct payload — so the same frames give the same samples as from candump, and memory holds
  one fragment plus the wanted frames, not the file.

A file holding both (raw frames and decoded channels) is read as decoded signals when one of the
named channels is in it, else as bus logging.

Time is the master channel of each group [s] plus the header's start time (``HD`` block, UTC;
a header flagged local time, or an MDF 3 header, is taken as UTC with a note). A start before 1990
(a logger without a real-time clock) leaves the times relative to the start, with a note.

Several data groups: a decoded channel found in several groups (a logger that opened a new data
group after a restart, or the same name on two rasters) is joined in time order when the groups'
time spans do not overlap, and is an error asking for ``speed.mdf.group`` when they do; the frames
of every ``CAN_DataFrame`` group (one per bus, or CAN and CAN FD apart) are merged in time order, as
python-can's MF4Reader does. Several files of one drive (a logger that starts a new file every N
minutes): each file is a source of its own, so a drive split over files becomes one drive per file;
join the files first (:func:`concatenate`, asammdf's ``MDF.concatenate``) to ingest them as one.

Bad files are :class:`~tasks.ingest.readers.base.ReaderError` saying what and where: zero length;
not MDF (no ``MDF``/``UnFinMF`` identification, e.g. a CSV named ``.mf4``); truncated (a block
beyond the end of the file, or asammdf failing on a damaged block); a channel that is not there
(the message lists the channels present); a unit that is not a speed; frames that the DBC does
not decode. An *unfinalised* file (``UnFinMF``: the logger lost power before closing it) is
finalised by asammdf on a temporary copy where it can (cycle counters and the last data block's
length are recomputed from the data present), and the recovered samples are used with a note.
"""

from __future__ import annotations

import contextlib
import gc
import io
import logging
import struct
import sys
import time
from collections import Counter
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from equicycle.units import CHANNEL_UNITS, parse_speed_unit
from tasks.ingest.dbc import find_signal, load_dbc, parse_message_ref, speed_unit_factor
from tasks.ingest.readers.base import EXTRA_KEYS, RawTrace, ReaderError, interp_onto, median_rate_hz
from tasks.ingest.readers.mdf_guard import check_block_graph

if TYPE_CHECKING:
    from asammdf import MDF

    from tasks.ingest.profile import SignalSpec, SourceProfile

#: bytes of records asammdf reads per fragment (bounded memory on large bus-logging files)
FRAGMENT_BYTES = 16 * 1024 * 1024
#: files up to this size are memory-mapped by asammdf; larger ones are read through a file object
MMAP_MAX_BYTES = 64 * 1024 * 1024
_EPOCH_MIN = 631152000.0  # 1990-01-01 UTC
_MAGICS = (b"MDF     ", b"UnFinMF ")
_DF = "CAN_DataFrame"


@dataclass
class _Frames:
    """Frames of one arbitration id gathered over fragments: times [s, relative to the header start],
    payload lengths and payload bytes (rows padded with zeros)."""

    t: list[npt.NDArray[np.float64]] = field(default_factory=list)
    n: list[npt.NDArray[np.uint8]] = field(default_factory=list)
    data: list[npt.NDArray[np.uint8]] = field(default_factory=list)
    buses: set[int] = field(default_factory=set)

    def arrays(self) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.uint8], npt.NDArray[np.uint8]]:
        if not self.t:
            return np.empty(0), np.empty(0, np.uint8), np.empty((0, 8), np.uint8)
        width = max(d.shape[1] for d in self.data)
        data = np.concatenate([np.pad(d, ((0, 0), (0, width - d.shape[1]))) for d in self.data])
        t = np.concatenate(self.t)
        n = np.concatenate(self.n)
        if t.size < 2 or bool(np.all(t[1:] >= t[:-1])):
            return t, n, data
        order = np.argsort(t, kind="stable")  # groups are merged in time order
        return t[order], n[order], data[order]


# --------------------------------------------------------------------------- entry point

def read(path: Path, profile: SourceProfile) -> RawTrace:
    """Read an MDF file with the profile's ``speed`` block (``mdf: {channel, group}`` or ``dbc``/``message``/``signal``)."""
    p = Path(path)
    spec = profile.speed
    notes: list[str] = []
    unfinalised = _check_file(p, notes)
    check_block_graph(p)  # loops, links outside the file, impossible record counts: before asammdf follows them
    mdf, fh = _open(p, unfinalised)
    try:
        names = _channel_names(spec)
        bus_groups = _can_groups(mdf)
        found = _find_channel(mdf, names, spec, p) if names else None
        if found is not None:
            return _read_decoded(p, mdf, found, spec, profile, notes)
        if bus_groups and spec.dbc:
            return _read_bus(p, mdf, bus_groups, spec, profile, notes)
        present = _present_channels(mdf)
        if bus_groups:
            raise ReaderError(f"{p}: a bus-logging MDF ({len(bus_groups)} CAN_DataFrame group(s)) but the profile names "
                              f"no DBC: set speed.dbc, speed.message and speed.signal to decode its frames"
                              + (f" (none of the channels {names} is in the file)" if names else ""),
                              file=str(p), format="mdf")
        if names:
            where = f" in group {spec.mdf.group!r}" if spec.mdf is not None and spec.mdf.group is not None else ""
            raise ReaderError(f"{p}: none of the speed channels {names} is in this MDF{where}; channels present: "
                              f"{present} — fix speed.mdf.channel in the profile", file=str(p), format="mdf",
                              channels=names)
        raise ReaderError(f"{p}: the profile names no MDF channel (speed.mdf.channel) and the file holds no CAN "
                          f"bus-logging frames; channels present: {present}", file=str(p), format="mdf")
    finally:
        mdf.close()
        if fh is not None:
            fh.close()


# --------------------------------------------------------------------------- opening

def _check_file(p: Path, notes: list[str]) -> bool:
    """Zero length, not MDF, too short; True (with a note) for an unfinalised file."""
    try:
        size = p.stat().st_size
        with p.open("rb") as fh:
            head = fh.read(64)
    except OSError as e:
        raise ReaderError(f"{p}: cannot open the MDF file ({e.strerror or e})", file=str(p)) from None
    if size == 0:
        raise ReaderError(f"{p}: the file is empty (0 bytes); nothing to read — re-copy it from the logger",
                          file=str(p), format="mdf")
    if head[:8] not in _MAGICS:
        shown = head[:16].decode("latin-1").encode("unicode_escape").decode()[:40]
        raise ReaderError(f"{p}: not an MDF file: it starts with {shown!r}, not the MDF identification 'MDF     ' "
                          f"(or 'UnFinMF ') — check the suffix and the profile's format", file=str(p), format="mdf")
    if len(head) < 64 or size < 64 + 104:
        raise ReaderError(f"{p}: the MDF file is truncated: {size} bytes, too short for its identification and "
                          f"header blocks — re-copy it from the logger", file=str(p), format="mdf")
    if head[:8] == b"UnFinMF ":
        std, custom = struct.unpack_from("<HH", head, 60)
        notes.append(f"unfinalised MDF (the logger did not close it: flags 0x{std:X}/0x{custom:X}); asammdf "
                     f"finalised a temporary copy and the samples it recovered are used")
        return True
    return False


def _open(p: Path, unfinalised: bool = False) -> tuple[MDF, Any]:
    """asammdf's MDF of ``p`` and the open file it reads (None when asammdf opens the path itself).
    A file over :data:`MMAP_MAX_BYTES` is passed as a plain file object: given a path, asammdf
    memory-maps the file, and every page it reads stays in the process's resident set (a 1-GB log
    would make a 1-GB process); through a file object only the fragment in hand is resident.
    Smaller files are memory-mapped (faster to open). An unfinalised file is always given by path:
    asammdf finalises a temporary copy of it."""
    from asammdf import MDF

    log = logging.getLogger("asammdf")
    log.addFilter(_QUIET)  # asammdf logs its own warnings; ours are the notes and errors
    cause: str | None = None
    hook = sys.unraisablehook
    sys.unraisablehook = _quiet_asammdf_del(hook)
    try:
        # asammdf prints a traceback to stdout when it fails to finalise an unfinalised file
        with contextlib.redirect_stdout(io.StringIO()) if unfinalised else _null():
            fh = None if unfinalised or p.stat().st_size <= MMAP_MAX_BYTES else p.open("rb")
            try:
                # process_bus_logging=False: asammdf would read every frame id at open to map the buses
                mdf = MDF(p if fh is None else fh, raise_on_multiple_occurrences=False, process_bus_logging=False)
            except Exception as e:  # MdfException, struct.error, ValueError, IndexError... on damaged blocks
                cause = _cause(e)
                if fh is not None:
                    fh.close()
        if cause is not None:
            gc.collect()  # the half-built asammdf object fails in its __del__: let it go while the hook is quiet
    finally:
        sys.unraisablehook = hook
        log.removeFilter(_QUIET)
    if cause is not None:
        size = p.stat().st_size
        if "seek out of range" in cause or "beyond" in cause or "file_limit" in cause or "unpack" in cause:
            what = f"truncated: a block it links to lies past the end of its {size} bytes"
        else:
            what = "damaged or truncated"
        raise ReaderError(f"{p}: the MDF file is {what} (asammdf: {cause}) — re-copy it from the logger",
                          file=str(p), format="mdf")
    try:
        mdf.configure(read_fragment_size=FRAGMENT_BYTES)
        _check_blocks(p, mdf)
    except BaseException:
        mdf.close()
        if fh is not None:
            fh.close()
        raise
    return mdf, fh


_QUIET = logging.Filter("nothing-passes")  # a filter whose name matches no logger: drops every record


@contextlib.contextmanager
def _null() -> Iterator[None]:
    yield


def _quiet_asammdf_del(hook):
    """An unraisable hook that drops asammdf's failing ``__del__`` of an object it could not build."""
    def quiet(u) -> None:
        if str(getattr(u.object, "__module__", "") or "").startswith("asammdf"):  # MDF4.__del__
            return
        hook(u)
    return quiet


def _check_blocks(p: Path, mdf: MDF) -> None:
    """A data block that reaches past the end of the file: the file was cut (copy aborted, disk full)."""
    size = p.stat().st_size
    for i, grp in enumerate(mdf.groups):
        for blk in getattr(grp, "data_blocks", ()) or ():
            end = int(getattr(blk, "address", 0)) + int(getattr(blk, "compressed_size", 0) or 0)
            if end > size:
                raise ReaderError(f"{p}: the MDF file is truncated: data group {i}'s data block ends at byte {end} but "
                                  f"the file has {size} bytes — re-copy it from the logger", file=str(p), format="mdf",
                                  group=i)


def _cause(e: BaseException) -> str:
    s = " ".join(str(e).split()) or type(e).__name__
    return f"{type(e).__name__}: {s[:160]}"


def _start_epoch(mdf: MDF, notes: list[str]) -> float | None:
    """Epoch seconds (UTC) of the header's start time, or None when it is not a plausible clock time."""
    hd = mdf.header
    abs_ns = getattr(hd, "abs_time", None)
    try:
        if isinstance(abs_ns, int) and abs_ns:  # MDF 4 and 3.2+: ns since 1970 in UTC (MDF 4: local if flagged)
            t0 = abs_ns / 1e9
            local = bool(int(getattr(hd, "time_flags", 0)) & 1)
        elif hasattr(hd, "date") and hasattr(hd, "time"):  # older MDF 3: a local date and time of day
            stamp = f"{hd.date.decode('ascii')} {hd.time.decode('ascii')}"
            t0 = datetime.strptime(stamp, "%d:%m:%Y %H:%M:%S").replace(tzinfo=UTC).timestamp()
            local = True
        else:
            st = hd.start_time
            local = st.tzinfo is None
            t0 = (st.replace(tzinfo=UTC) if local else st).timestamp()
    except Exception:
        return None
    if not _EPOCH_MIN < t0 < time.time() + 366 * 86400:
        notes.append(f"the MDF header's start time ({datetime.fromtimestamp(max(t0, 0), tz=UTC).isoformat()}) "
                     f"is not a plausible clock time; times are relative to the start of the file")
        return None
    if local:
        notes.append("the MDF header's start time is local time without a zone; taken as UTC")
    return t0


# --------------------------------------------------------------------------- channels

def _channel_names(spec: SignalSpec | Any) -> list[str]:
    m = getattr(spec, "mdf", None)
    if m is None:
        return []
    return [m.channel] if isinstance(m.channel, str) else list(m.channel)


def _group_label(mdf: MDF, gi: int) -> str:
    cg = mdf.groups[gi].channel_group
    name = getattr(cg, "acq_name", "") or ""
    src = getattr(cg, "acq_source", None)
    sname = getattr(src, "name", "") if src is not None else ""
    return name or sname or ""


def _group_matches(mdf: MDF, gi: int, group: int | str | None) -> bool:
    if group is None:
        return True
    if isinstance(group, int):
        return gi == group
    cg = mdf.groups[gi].channel_group
    src = getattr(cg, "acq_source", None)
    labels = {getattr(cg, "acq_name", "") or "", getattr(src, "name", "") if src is not None else "",
              getattr(cg, "comment", "") or ""}
    return str(group) in labels


def _is_master(mdf: MDF, gi: int, ci: int) -> bool:
    ch = mdf.groups[gi].channels[ci]
    return int(getattr(ch, "channel_type", 0)) in (2, 3)  # master, virtual master


def _find_channel(mdf: MDF, names: Sequence[str], spec: SignalSpec, p: Path
                  ) -> tuple[str, list[tuple[int, int]]] | None:
    """The first of ``names`` in the file (exact, then ignoring case): its name and (group, index) places."""
    group = spec.mdf.group if spec.mdf is not None else None
    db = mdf.channels_db
    lower: dict[str, str] = {}
    for k in db:
        lower.setdefault(k.strip().lower(), k)
    for name in names:
        key = name if name in db else lower.get(name.strip().lower())
        if key is None:
            continue
        places = [(g, i) for g, i in db[key] if _group_matches(mdf, g, group) and not _is_master(mdf, g, i)]
        if places:
            return key, places
    return None


def _present_channels(mdf: MDF, limit: int = 40) -> list[str]:
    names = []
    for gi, grp in enumerate(mdf.groups):
        for ci, ch in enumerate(grp.channels):
            if _is_master(mdf, gi, ci) or ch.name.startswith(f"{_DF}."):
                continue
            names.append(ch.name if len(mdf.groups) == 1 else f"{ch.name} (group {gi})")
    names = list(dict.fromkeys(names))
    return names if len(names) <= limit else names[:limit] + [f"... {len(names) - limit} more"]


def _master_is_time(mdf: MDF, gi: int) -> bool:
    for ch in mdf.groups[gi].channels:
        if int(getattr(ch, "channel_type", 0)) in (2, 3):
            return int(getattr(ch, "sync_type", 1)) in (0, 1)  # none (MDF 3) or time
    return True


def _get_channel(mdf: MDF, name: str, places: list[tuple[int, int]], p: Path, what: str, notes: list[str]
                 ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], str]:
    """Times [s from the header start], values and unit of a channel; groups joined in time order."""
    parts = []
    for gi, ci in places:
        if not _master_is_time(mdf, gi):
            raise ReaderError(f"{p}: the master channel of data group {gi} (holding {name}) is not a time (angle or "
                              f"distance raster); {what} needs a time master", file=str(p), group=gi)
        try:
            sig = mdf.get(name, group=gi, index=ci)
        except Exception as e:
            raise ReaderError(f"{p}: asammdf cannot read channel {name} of data group {gi} ({_cause(e)}); the file is "
                              f"truncated or damaged", file=str(p), channel=name, group=gi) from None
        v = sig.samples
        if v.dtype.kind not in "biuf":
            raise ReaderError(f"{p}: channel {name} (group {gi}) holds {v.dtype} values, not numbers (a text or "
                              f"structure channel); name the numeric {what} channel", file=str(p), channel=name)
        v = np.asarray(v, dtype=np.float64).reshape(-1)
        t = np.asarray(sig.timestamps, dtype=np.float64).reshape(-1)
        inval = getattr(sig, "invalidation_bits", None)
        if inval is not None and np.any(inval):
            bad = np.asarray(inval, dtype=bool).reshape(-1)
            notes.append(f"dropped {int(bad.sum())} samples of {name} (group {gi}) flagged invalid in the file")
            v, t = v[~bad], t[~bad]
        parts.append((gi, t, v, str(sig.unit or "").strip()))
    parts.sort(key=lambda x: (x[1][0] if x[1].size else np.inf))
    units = {u for _, _, _, u in parts}
    if len(units) > 1:
        raise ReaderError(f"{p}: channel {name} has different units in data groups "
                          f"{[(g, u) for g, _, _, u in parts]}; set speed.mdf.group to one of them", file=str(p))
    if len(parts) > 1:
        spans = [(t.min(), t.max()) for _, t, _, _ in parts if t.size]
        if any(b[0] <= a[1] for a, b in zip(spans, spans[1:])):
            groups = ", ".join(f"{g} ({_group_label(mdf, g) or 'unnamed'}: {t.min():.6g}–{t.max():.6g} s)"
                               for g, t, _, _ in parts if t.size)
            raise ReaderError(f"{p}: channel {name} is in several data groups whose times overlap ({groups}): it is "
                              f"not one recording split in parts — set speed.mdf.group to the one to use",
                              file=str(p), channel=name)
        notes.append(f"{name} is spread over data groups {[g for g, *_ in parts]} (one after the other in time): "
                     f"joined in time order")
    t = np.concatenate([x[1] for x in parts])
    v = np.concatenate([x[2] for x in parts])
    return t, v, parts[0][3]


def _unit_factor(file_unit: str, profile_unit: str | None, name: str, p: Path, notes: list[str]) -> float:
    """Factor to m/s for a speed channel.

    The profile's ``speed.unit`` wins over the file's unit, with a note when they disagree (or when the
    file's unit is not one :func:`equicycle.units.parse_speed_unit` reads); without ``speed.unit`` the
    file's unit is used (``km/h``, ``[km/h]``, ``km h-1``, ``kph``, ``m s-1``, ``mph`` ...), and a unit that
    is not a speed means this is not the speed channel.
    """
    f_file = parse_speed_unit(file_unit) if file_unit else None
    if profile_unit:
        f_prof, _ = speed_unit_factor(None, profile_unit, "speed")
        if file_unit and (f_file is None or not np.isclose(f_prof, f_file, rtol=1e-9)):
            notes.append(f"channel {name}: the file says {file_unit!r}, speed.unit says {profile_unit!r}; "
                         f"the profile's unit is used")
        return f_prof
    if f_file is not None:
        return f_file
    if file_unit:
        raise ReaderError(f"{p}: channel {name} has unit {file_unit!r}, which is not a speed (km/h, mph or m/s): "
                          f"this is not a speed channel — name the speed channel in speed.mdf.channel, or set "
                          f"speed.unit in the profile if it is one", file=str(p), channel=name, unit=file_unit)
    raise ReaderError(f"{p}: channel {name} carries no unit in the file; set speed.unit in the profile (mps, kmh or "
                      f"mph)", file=str(p), channel=name)


def _extra_factor(key: str, file_unit: str, profile_unit: str | None, name: str, p: Path, notes: list[str]) -> float:
    table = CHANNEL_UNITS[key]
    u_file = file_unit.strip().lower()
    u_prof = (profile_unit or "").strip().lower()
    if u_file and u_file not in table:
        raise ReaderError(f"{p}: channel {name} has unit {file_unit!r}, which cannot be converted to {EXTRA_KEYS[key]} "
                          f"for {key} (known: {sorted(k for k in table if k)})", file=str(p), channel=name, key=key)
    if u_prof and u_prof not in table:
        raise ReaderError(f"extras.{key}.unit {profile_unit!r} cannot be converted to {EXTRA_KEYS[key]} (known: "
                          f"{sorted(k for k in table if k)})", key=key)
    if u_file and u_prof and not np.isclose(table[u_file], table[u_prof]):
        raise ReaderError(f"{p}: channel {name} is in {file_unit!r} according to the file but extras.{key}.unit says "
                          f"{profile_unit!r}; drop extras.{key}.unit to use the file's unit", file=str(p), key=key)
    u = u_file or u_prof
    if not u:
        if "" in table:
            return table[""]
        notes.append(f"channel {name} carries no unit; taken as {EXTRA_KEYS[key]}")
        return 1.0
    return table[u]


# --------------------------------------------------------------------------- decoded signals

def _read_decoded(p: Path, mdf: MDF, found: tuple[str, list[tuple[int, int]]], spec: SignalSpec,
                  profile: SourceProfile, notes: list[str]) -> RawTrace:
    name, places = found
    names = _channel_names(spec)
    if name != names[0] and names[0] not in mdf.channels_db:
        notes.append(f"speed channel {name!r} used (the first of {names} found in the file)")
    t, v, unit = _get_channel(mdf, name, places, p, "speed", notes)
    if t.size == 0:
        unfin = any("unfinalised" in n for n in notes)
        raise ReaderError(f"{p}: channel {name} has no samples"
                          + ("; the file is unfinalised and asammdf could not recover them" if unfin else ""),
                          file=str(p), channel=name)
    factor = _unit_factor(unit, spec.unit, name, p, notes)
    speed = v * factor * (1.0 if spec.scale is None else float(spec.scale))
    extras: dict[str, npt.NDArray[np.float64]] = {}
    for key, espec in (profile.extras or {}).items():
        enames = _channel_names(espec)
        if not enames:
            notes.append(f"extras.{key} names no MDF channel (extras.{key}.mdf.channel); not read from this file")
            continue
        efound = _find_channel(mdf, enames, espec, p)
        if efound is None:
            raise ReaderError(f"{p}: none of the channels {enames} of extras.{key} is in this MDF; channels present: "
                              f"{_present_channels(mdf)}", file=str(p), key=key, channels=enames)
        te, ve, eunit = _get_channel(mdf, efound[0], efound[1], p, key, notes)
        ef = _extra_factor(key, eunit, espec.unit, efound[0], p, notes)
        extras[key] = interp_onto(t, te, ve * ef * (1.0 if espec.scale is None else float(espec.scale)))
    return _trace(t, speed, extras, mdf, notes)


def _trace(t_rel: npt.NDArray[np.float64], speed: npt.NDArray[np.float64], extras: dict[str, npt.NDArray[np.float64]],
           mdf: MDF, notes: list[str]) -> RawTrace:
    t0 = _start_epoch(mdf, notes)
    if t0 is None:
        t = t_rel
        start = None
    else:
        t = t_rel + t0
        start = datetime.fromtimestamp(float(np.nanmin(t)), tz=UTC) if t.size else None
    return RawTrace(t_s=t, speed_mps=speed, extras=extras, start_time=start, notes=notes,
                    raw_rate_hz=median_rate_hz(t), epoch=t0 is not None)


# --------------------------------------------------------------------------- bus logging

def _can_groups(mdf: MDF) -> list[int]:
    """Indices of the groups holding CAN data frames (the ASAM bus-logging ``CAN_DataFrame`` structure)."""
    out = []
    for gi, grp in enumerate(mdf.groups):
        names = {ch.name for ch in grp.channels}
        if _DF in names and f"{_DF}.ID" in names and f"{_DF}.DataBytes" in names:
            out.append(gi)
    return out


def iter_frame_blocks(mdf: MDF, groups: Sequence[int]) -> Iterator[tuple[int, npt.NDArray[np.float64], np.ndarray]]:
    """(group, times [s from the header start], ``CAN_DataFrame`` records) one data fragment at a time."""
    for gi in groups:
        for sig in mdf.iter_get(_DF, group=gi):
            yield gi, np.asarray(sig.timestamps, dtype=np.float64), sig.samples


def scan_bus(mdf: MDF, groups: Sequence[int], ids: Sequence[int]) -> tuple[dict[int, _Frames], int, Counter]:
    """The frames of ``ids`` in the CAN groups (one pass, fragment by fragment), the number of data
    frames and a count of frames per id (for the "no frame of id X" message)."""
    want = np.array(sorted(set(int(i) for i in ids)), dtype=np.uint32)
    out = {int(i): _Frames() for i in want}
    counts: Counter = Counter()
    n = 0
    for _gi, t, rec in iter_frame_blocks(mdf, groups):
        if rec.size == 0:
            continue
        names = rec.dtype.names or ()
        fid = np.asarray(rec[f"{_DF}.ID"], dtype=np.uint32) & np.uint32(0x1FFFFFFF)
        n += fid.size
        u, c = np.unique(fid, return_counts=True)
        for k, v in zip(u.tolist(), c.tolist()):
            counts[k] += v
        sel = np.isin(fid, want)
        if not sel.any():
            continue
        idx = np.flatnonzero(sel)
        fsel = fid[idx]
        if f"{_DF}.DataLength" in names:
            lens = np.asarray(rec[f"{_DF}.DataLength"][idx], dtype=np.uint8)
        else:
            lens = _dlc_to_len(np.asarray(rec[f"{_DF}.DLC"][idx], dtype=np.uint8))
        payload = rec[f"{_DF}.DataBytes"][idx]
        bus = np.asarray(rec[f"{_DF}.BusChannel"][idx], dtype=np.int64) if f"{_DF}.BusChannel" in names else None
        for i in np.unique(fsel).tolist():
            m = fsel == i
            ln = lens[m]
            width = int(ln.max()) if ln.size else 0
            fr = out[int(i)]
            fr.t.append(t[idx[m]])
            fr.n.append(ln)
            fr.data.append(np.ascontiguousarray(payload[m][:, :max(width, 1)], dtype=np.uint8))
            if bus is not None:
                fr.buses.update(np.unique(bus[m]).tolist())
    return out, n, counts


_FD_LEN = np.array([0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64], dtype=np.uint8)


def _dlc_to_len(dlc: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint8]:
    return _FD_LEN[np.minimum(dlc, 15)]


def _decode(fr: _Frames, targets: list[tuple[str, Any, str]], p: Path
            ) -> tuple[npt.NDArray[np.float64], dict[str, npt.NDArray[np.float64]], list[str]]:
    """Decode the frames of one id: plain integer signals of classic frames with numpy
    (:func:`vector_decode`, checked bit for bit against cantools in the tests), the rest with the
    CAN reader's cantools decoder once per distinct payload."""
    t, lens, data = fr.arrays()
    msg = targets[0][1]
    if t.size == 0:
        return t, {k: np.empty(0) for k, _, _ in targets}, []
    out: dict[str, npt.NDArray[np.float64]] = {}
    rest = []
    for key, m, name in targets:
        v = vector_decode(m, name, lens, data)
        if v is None:
            rest.append((key, m, name))
        else:
            out[key] = v
    if rest:
        out.update(_decode_unique(lens, data, rest, p))
    notes = []
    bad = ~np.isfinite(out[targets[0][0]])
    if bad.any():
        short = bad & (lens < msg.length)
        if short.any():
            notes.append(f"dropped {int(short.sum())} frames of {msg.name} shorter than the DBC's {msg.length} bytes")
        other = bad & ~short
        if other.any():
            notes.append(f"dropped {int(other.sum())} frames of {msg.name} that cantools cannot decode")
    return t, out, notes


def _decode_unique(lens: npt.NDArray[np.uint8], data: npt.NDArray[np.uint8], targets: list[tuple[str, Any, str]],
                   p: Path) -> dict[str, npt.NDArray[np.float64]]:
    """cantools (the CAN reader's :func:`~tasks.ingest.readers.can._decode_frames`) once per distinct payload."""
    from tasks.ingest.readers.can import FrameScan, _decode_frames

    key = np.concatenate([lens[:, None], data], axis=1)
    uniq, inverse = np.unique(key, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    payloads = [bytes(row[1:1 + int(row[0])]) for row in uniq]
    fid = int(targets[0][1].frame_id)
    scan = FrameScan(t_s={fid: [0.0] * len(payloads)}, data={fid: payloads})
    _, vals, _ = _decode_frames(scan, fid, targets, p)
    return {k: v[inverse] for k, v in vals.items()}


def vector_decode(msg: Any, name: str, lens: npt.NDArray[np.uint8], data: npt.NDArray[np.uint8]
                  ) -> npt.NDArray[np.float64] | None:
    """Signal ``name`` of cantools message ``msg`` from payload rows ``data`` (lengths ``lens``) with numpy,
    as cantools' ``decode_simple(decode_choices=False, scaling=True, allow_truncated=False)`` gives it
    (NaN for a payload shorter than the message); None where numpy does not apply (CAN FD messages
    over 8 bytes, float or multiplexed signals, containers: the caller uses cantools)."""
    try:
        sig = msg.get_signal_by_name(name)
    except KeyError:
        return None
    conv = sig.conversion
    scale, offset = getattr(conv, "scale", None), getattr(conv, "offset", None)
    if (msg.length > 8 or msg.length < 1 or getattr(msg, "is_container", False) or conv.is_float
            or sig.multiplexer_ids or msg.is_multiplexed() or scale is None or offset is None or sig.length > 63):
        return None
    n, width = data.shape
    length = int(msg.length)
    b = np.zeros((n, 8), dtype=np.uint8)
    w = min(width, length)
    if sig.byte_order == "little_endian":
        b[:, :w] = data[:, :w]
        word = b.view("<u8").reshape(-1)
        shift = int(sig.start)
    else:
        b[:, 8 - length:8 - length + w] = data[:, :w]
        word = b.view(">u8").reshape(-1)
        msb = 8 * (length - 1 - int(sig.start) // 8) + int(sig.start) % 8
        shift = msb - int(sig.length) + 1
    if shift < 0 or shift + sig.length > 8 * length:
        return None
    raw = (word >> np.uint64(shift)) & np.uint64((1 << int(sig.length)) - 1)
    if sig.is_signed:
        r = raw.astype(np.int64)
        r = np.where(r >= (1 << (int(sig.length) - 1)), r - (1 << int(sig.length)), r)
        val = r.astype(np.float64)
    else:
        val = raw.astype(np.float64)
    val = val * float(scale) + float(offset)
    val[lens < length] = np.nan
    return val


def _read_bus(p: Path, mdf: MDF, groups: list[int], spec: SignalSpec, profile: SourceProfile,
              notes: list[str]) -> RawTrace:
    from tasks.ingest.readers.can import _extra_target

    dbc = profile.resolve(spec.dbc)
    message = parse_message_ref(spec.message, spec.frame_id)
    db, dbc_notes = load_dbc(dbc, [message])
    where = Path(dbc).name
    msg, sig = find_signal(db, message, spec.signal or "", where)
    factor, _ = speed_unit_factor(sig.unit, spec.unit, f"{msg.name}.{sig.name}")
    notes.extend(f"DBC {where}: {n}" for n in dbc_notes)
    wanted: dict[int, list[tuple[str, Any, str, float]]] = {msg.frame_id: [("speed", msg, sig.name, 1.0)]}
    for key, espec in (profile.extras or {}).items():
        if not espec.signal:
            notes.append(f"extras.{key} names no CAN signal (extras.{key}.message/signal); not read from this "
                         f"bus-logging file")
            continue
        emsg, ename, efactor, enotes = _extra_target(key, espec, dbc, profile.resolve)
        wanted.setdefault(emsg.frame_id, []).append((key, emsg, ename, efactor))
        notes.extend(enotes)

    try:
        frames, n_frames, counts = scan_bus(mdf, groups, list(wanted))
    except ReaderError:
        raise
    except Exception as e:
        raise ReaderError(f"{p}: asammdf cannot read the CAN frames of this MDF ({_cause(e)}); the file is truncated or "
                          f"damaged — re-copy it from the logger", file=str(p), format="mdf") from None
    if n_frames == 0:
        unfin = any("unfinalised" in n for n in notes)
        raise ReaderError(f"{p}: no CAN data frames in this bus-logging MDF"
                          + ("; it is unfinalised and asammdf could not recover its frames — re-copy it from the "
                             "logger, or finalise it with the logger vendor's tool" if unfin else ""),
                          file=str(p), format="mdf")
    if frames[msg.frame_id].t == []:
        common = ", ".join(f"0x{i:X}" for i, _ in counts.most_common(12))
        raise ReaderError(f"{p}: no frame of message {msg.name} (id 0x{msg.frame_id:X}) among its {n_frames} CAN frames; "
                          f"ids present include {common} — the frames do not match the DBC: check speed.dbc and "
                          f"speed.message for this vehicle", file=str(p), can_message=msg.name, frame_id=msg.frame_id)
    decoded = {fid: _decode(frames[fid], [(k, m, s) for k, m, s, _ in targets], p) for fid, targets in wanted.items()}
    t_speed, values, dnotes = decoded[msg.frame_id]
    notes.extend(dnotes)
    v = values["speed"]
    if not np.isfinite(v).any():
        raise ReaderError(f"{p}: none of the {v.size} frames of {msg.name} (0x{msg.frame_id:X}) decodes to a {sig.name} "
                          f"value (payloads shorter than the DBC's {msg.length} bytes, or the signal is multiplexed "
                          f"out) — the frames do not match the DBC; check it", file=str(p), can_message=msg.name)
    speed = v * factor * (1.0 if spec.scale is None else float(spec.scale))
    buses = frames[msg.frame_id].buses
    if len(buses) > 1:
        notes.append(f"frames of 0x{msg.frame_id:X} come from bus channels {sorted(buses)}; all were used")
    if len(groups) > 1:
        shown = f" ({groups})" if len(groups) <= 8 else ""
        notes.append(f"CAN frames of {len(groups)} data groups{shown} merged in time order")
    extras: dict[str, npt.NDArray[np.float64]] = {}
    for fid, targets in wanted.items():
        te, vals, enotes = decoded[fid]
        if fid != msg.frame_id:
            notes.extend(enotes)
        for key, _m, _s, efactor in targets:
            if key != "speed":
                extras[key] = interp_onto(t_speed, te, vals[key] * efactor)
    if spec.unit and sig.unit and spec.unit.strip().lower() != str(sig.unit).strip().lower():
        notes.append(f"speed unit {spec.unit!r} from the profile overrides the DBC's {sig.unit!r}")
    return _trace(t_speed, speed, extras, mdf, notes)


# --------------------------------------------------------------------------- several files

def concatenate(files: Sequence[str | Path], out: str | Path) -> Path:
    """Join the MDF files of one drive (a logger's consecutive split files) into one, in the given
    order, with asammdf's ``MDF.concatenate`` (times kept relative to each file's start, so the gap
    between files stays). Ingest the result to get the drive as one."""
    from asammdf import MDF

    if len(files) < 2:
        raise ReaderError("concatenate needs at least two MDF files", files=[str(f) for f in files])
    merged = MDF.concatenate([str(f) for f in files], sync=True)
    try:
        merged.save(out, overwrite=True)
    finally:
        merged.close()
    return Path(out)


__all__ = ["FRAGMENT_BYTES", "concatenate", "iter_frame_blocks", "read", "scan_bus"]
