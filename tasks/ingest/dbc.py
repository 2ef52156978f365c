"""Tolerant DBC loading for real-world CAN databases (cantools does all parsing and decoding).

Real DBC files are messy, and cantools 45 rejects many of them even with ``strict=False``:

* unused ``VAL_`` tables (value descriptions of a signal that is not defined: strym Toyota),
* opendbc's non-standard comments ``CM_ SG_ 304 "…";`` / ``CM_ 145 "…";`` (Honda, Hyundai),
* a standard (11-bit) frame id above 0x7FF (Honda ``LKAS_HUD_A``, id 13274).

:func:`load_dbc` loads a DBC in up to five steps and records every tolerance in its notes:

1. cantools as is (``strict=True``);
2. cantools with ``strict=False`` (signal overlap and bounds checks relaxed);
3. a sanitised text: statements that reference a message or signal the file does not define
   (``VAL_``, ``CM_``, ``BA_``, ``SIG_VALTYPE_``, ...) and non-standard ``CM_`` lines are dropped,
   and a message with an 11-bit id above 0x7FF is dropped (or, if it is one of the needed
   ``messages``, read as an extended id);
4. the same, then one statement at a time dropped where cantools reports a syntax error
   (never a ``BO_``/``SG_`` definition);
5. if ``messages`` are given: only the ``BO_`` blocks of those messages (plus their ``VAL_``,
   ``BA_`` and ``SIG_VALTYPE_`` lines and the attribute definitions).

The text is only cut into statements and filtered; cantools parses what is left, and cantools
decodes the frames (:mod:`tasks.ingest.readers.can`). Loaded databases are cached by
(path, mtime, size, messages).

>>> db, notes = load_dbc("opendbc_honda_civic_hatchback_ex_2017_can_generated.dbc", ["ENGINE_DATA"])
"""

from __future__ import annotations

import difflib
import re
import threading
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import cantools
from cantools.database.can import Database, Message, Signal

from equicycle.errors import UnitError
from tasks.cycles import speed_factor
from tasks.ingest.readers.base import ReaderError

#: keywords of DBC statements that end with ';' (and may span lines)
_SEMI_KEYWORDS = frozenset({
    "CM_", "VAL_", "VAL_TABLE_", "BA_", "BA_DEF_", "BA_DEF_DEF_", "BA_DEF_SGTYPE_", "BA_SGTYPE_",
    "BA_REL_", "BA_DEF_REL_", "BA_DEF_DEF_REL_", "SIG_VALTYPE_", "SIGTYPE_VALTYPE_", "BO_TX_BU_",
    "SIG_GROUP_", "EV_", "ENVVAR_DATA_", "SG_MUL_VAL_", "SIG_TYPE_REF_", "SGTYPE_", "SGTYPE_VAL_",
    "CAT_DEF_", "CAT_", "FILTER", "BU_SG_REL_", "BU_EV_REL_", "BU_BO_REL_",
})
#: statements that define the database; never dropped by the syntax-error repair
_ESSENTIAL = frozenset({"BO_", "VERSION", "NS_", "BS_", "BU_"})

_RE_BO = re.compile(r"^BO_\s+(\d+)\s+(\w+)\s*:")
_RE_SG = re.compile(r"^\s*SG_\s+(\w+)")
# (regex, groups) for statements that reference a message id and maybe a signal
_REFS = (
    ("CM_", re.compile(r"^CM_\s+SG_\s+(\d+)\s+(\w+)\s*\"")),
    ("CM_", re.compile(r"^CM_\s+BO_\s+(\d+)\s*\"")),
    ("VAL_", re.compile(r"^VAL_\s+(\d+)\s+(\w+)")),
    ("BA_", re.compile(r"^BA_\s+\"\w+\"\s+SG_\s+(\d+)\s+(\w+)")),
    ("BA_", re.compile(r"^BA_\s+\"\w+\"\s+BO_\s+(\d+)")),
    ("SIG_VALTYPE_", re.compile(r"^SIG_VALTYPE_\s+(\d+)\s+(\w+)")),
    ("SG_MUL_VAL_", re.compile(r"^SG_MUL_VAL_\s+(\d+)\s+(\w+)")),
    ("BO_TX_BU_", re.compile(r"^BO_TX_BU_\s+(\d+)")),
    ("SIG_GROUP_", re.compile(r"^SIG_GROUP_\s+(\d+)")),
)
# opendbc's non-standard comments: CM_ SG_ <id> "…" (no signal) and CM_ <id> "…" (no object type)
_RE_CM_NONSTD = re.compile(r"^CM_\s+(?:SG_\s+\d+\s*\"|\d+\s*\")")
_RE_SYNTAX_LINE = re.compile(r"Invalid syntax at line (\d+)")
_RE_BAD_STD_ID = re.compile(r"Standard frame id 0x([0-9a-fA-F]+) is more than 11 bits in message (\w+)")

_EXT_FLAG = 0x80000000
_STD_MAX = 0x7FF

#: DBC unit spellings of speed → the unit names of :func:`tasks.cycles.speed_factor`
_SPEED_UNIT_ALIASES = {
    "kph": "kph", "km/h": "km/h", "kmh": "kmh", "kmph": "kph", "km/hr": "kph", "kmh.": "kph",
    "mph": "mph", "mi/h": "mph", "m/s": "m/s", "mps": "mps", "m/sec": "m/s",
}

MessageRef = int | str


@dataclass
class _Stmt:
    """One DBC statement: its keyword, first/last line (1-based) and text (a BO_ keeps its SG_s)."""

    kind: str
    first: int
    last: int
    text: str
    ref_id: int | None = None      # message id (raw, as written) the statement defines/references
    ref_signal: str | None = None  # signal it references (VAL_, CM_ SG_, BA_ SG_, ...)
    name: str | None = None        # BO_: message name
    signals: tuple[str, ...] = ()  # BO_: its signal names


# --------------------------------------------------------------------------- public API

def parse_message_ref(message: MessageRef | None, frame_id: int | None = None) -> MessageRef:
    """A profile's ``message``/``frame_id`` as a frame id (int) or a message name (str).

    ``frame_id`` wins; ``"0x415"`` and ``"1045"`` are frame ids, anything else is a name.
    """
    if frame_id is not None:
        return int(frame_id)
    if message is None:
        raise ReaderError("the profile names no CAN message: set speed.message (name or frame id) "
                          "or speed.frame_id")
    if isinstance(message, bool):
        raise ReaderError(f"CAN message {message!r} is neither a name nor a frame id")
    if isinstance(message, int):
        return message
    s = str(message).strip()
    if re.fullmatch(r"0[xX][0-9a-fA-F]+", s):
        return int(s, 16)
    if s.isdigit():
        return int(s)
    return s


def load_dbc(path: str | Path, messages: Iterable[MessageRef] | None = None) -> tuple[Database, list[str]]:
    """Load a DBC with cantools, tolerating what real DBC files get wrong.

    Parameters
    ----------
    path : the DBC file.
    messages : names or frame ids of the messages the caller needs (optional). They make the
        last-resort step possible (keep only their ``BO_`` blocks) and protect them from repairs.

    Returns
    -------
    (database, notes) : the cantools database (shared through a cache: do not modify it) and one
        sentence per tolerance applied (empty if cantools loaded the file as is).

    Raises
    ------
    ReaderError : the file is missing, empty, or cannot be loaded even after the repairs.
    """
    p = Path(path)
    try:
        st = p.stat()
    except OSError as e:
        raise ReaderError(f"DBC file {p} cannot be opened ({e.strerror or e}); check speed.dbc in the "
                          f"profile (relative paths resolve against the profile file)", file=str(p)) from None
    if not p.is_file():
        raise ReaderError(f"DBC path {p} is not a file; point speed.dbc at a .dbc file", file=str(p))
    need = None if messages is None else tuple(sorted({_ref_key(m) for m in messages},
                                                      key=lambda m: (isinstance(m, str), str(m))))
    file_key = (str(p.resolve()), st.st_mtime_ns, st.st_size)
    with _CACHE_LOCK:
        # a file that cantools loads as is (steps 1-2) does not depend on `messages`
        hit = _CACHE.get((*file_key, "any")) or _CACHE.get((*file_key, need))
    if hit is None:
        db, notes, independent = _load_uncached(p, need)
        hit = (db, notes)
        with _CACHE_LOCK:
            while len(_CACHE) >= _CACHE_SIZE:
                _CACHE.pop(next(iter(_CACHE)))
            _CACHE[(*file_key, "any" if independent else need)] = hit
    db, notes = hit
    return db, list(notes)


def clear_dbc_cache() -> None:
    """Forget every cached database (tests; a long-running process after editing DBCs in place)."""
    with _CACHE_LOCK:
        _CACHE.clear()


def find_message(db: Database, message: MessageRef, where: str = "") -> Message:
    """The message ``message`` (name or frame id) of ``db``, or a ReaderError that suggests names."""
    try:
        if isinstance(message, int):
            return db.get_message_by_frame_id(message)
        return db.get_message_by_name(message)
    except KeyError:
        pass
    if isinstance(message, int):
        near = sorted(m.frame_id for m in db.messages if abs(m.frame_id - message) <= 16)
        hint = f"; ids nearby: {', '.join(hex(i) for i in near)}" if near else ""
        what = f"frame id {message} (0x{message:X})"
    else:
        near = difflib.get_close_matches(message, [m.name for m in db.messages], n=5, cutoff=0.5)
        hint = f"; did you mean {', '.join(near)}?" if near else ""
        what = f"message {message!r}"
    raise ReaderError(f"the DBC {where or ''} defines no {what}{hint} — fix speed.message / speed.frame_id "
                      f"in the profile", can_message=str(message), dbc=where)


def find_signal(db: Database, message: MessageRef, signal: str, where: str = "") -> tuple[Message, Signal]:
    """The (message, signal) pair named by the profile, or a ReaderError that suggests names."""
    msg = find_message(db, message, where)
    for s in msg.signals:
        if s.name == signal:
            return msg, s
    names = [s.name for s in msg.signals]
    near = difflib.get_close_matches(signal, names, n=5, cutoff=0.4)
    hint = f"did you mean {', '.join(near)}?" if near else f"its signals are {', '.join(names[:20])}"
    raise ReaderError(f"message {msg.name} (0x{msg.frame_id:X}) of the DBC {where} has no signal {signal!r}; "
                      f"{hint} — fix speed.signal in the profile", can_message=msg.name, signal=signal, dbc=where)


def speed_unit_factor(dbc_unit: str | None, override: str | None = None, what: str = "speed") -> tuple[float, str]:
    """Factor from a decoded speed signal to m/s, and the unit it assumed.

    ``override`` (the profile's ``unit``: mps, kmh, mph, ...) wins over the DBC's unit string
    (``kph``, ``km/h``, ``mph``, ``m/s``...). An empty or unknown DBC unit without an override is
    a ReaderError: guessing the unit of a speed would silently scale every drive.
    """
    unit = override if override else (dbc_unit or "")
    u = unit.strip().lower()
    u = _SPEED_UNIT_ALIASES.get(u, u)
    if not u:
        raise ReaderError(f"the DBC gives no unit for the {what} signal; set speed.unit in the profile "
                          f"(mps, kmh or mph)", signal=what)
    try:
        return speed_factor(u), unit
    except UnitError:
        src = "speed.unit in the profile" if override else "the DBC"
        raise ReaderError(f"unit {unit!r} of the {what} signal (from {src}) is not a speed unit; set speed.unit "
                          f"in the profile to mps, kmh or mph", unit=unit, signal=what) from None


# --------------------------------------------------------------------------- loading steps

_CACHE: dict[tuple, tuple[Database, tuple[str, ...]]] = {}
_CACHE_SIZE = 32
_CACHE_LOCK = threading.Lock()


def _ref_key(m: MessageRef) -> MessageRef:
    return parse_message_ref(m)


def _load_string(text: str, strict: bool) -> Database:
    return cantools.database.load_string(text, database_format="dbc", strict=strict)


def _short(e: BaseException) -> str:
    s = " ".join(str(e).split())
    return s if len(s) <= 200 else s[:197] + "..."


def _load_uncached(p: Path, need: tuple[MessageRef, ...] | None) -> tuple[Database, tuple[str, ...], bool]:
    """(database, notes, True if the result does not depend on ``need``)."""
    raw = p.read_bytes()
    if not raw.strip():
        raise ReaderError(f"DBC file {p} is empty; point speed.dbc at a real DBC", file=str(p))
    if b"\x00" in raw[:4096]:
        raise ReaderError(f"DBC file {p} is binary, not DBC text; point speed.dbc at a .dbc file", file=str(p))
    try:
        text = raw.decode("utf-8")
        notes: list[str] = []
    except UnicodeDecodeError:
        text = raw.decode("cp1252", errors="replace")
        notes = ["DBC is not UTF-8; read as cp1252"]
    text = text.replace("\r\n", "\n").replace("\r", "\n")

    # 1. as is, strict; 2. strict=False
    try:
        return _load_string(text, strict=True), tuple(notes), True
    except Exception as e:  # cantools raises several types (ParseError, UnsupportedDatabaseFormatError...)
        first_err = e
    try:
        db = _load_string(text, strict=False)
        return db, tuple(notes + [f"loaded with strict=False ({_short(first_err)})"]), True
    except Exception as e:
        last_err = e

    stmts = _split(text)
    if not any(s.kind == "BO_" for s in stmts):
        raise ReaderError(f"DBC file {p} defines no message (no BO_ line): it is not a DBC or it is damaged "
                          f"({_short(first_err)})", file=str(p))
    need_ids, need_names = _need_sets(need)

    # 3. sanitise, then 4. drop statements where cantools reports a syntax error
    stmts3, notes3 = _sanitise(stmts, need_ids, need_names)
    tried = notes + notes3
    for _ in range(40):
        text3 = _join(stmts3)
        try:
            db = _load_string(text3, strict=True)
            return db, tuple(tried), False
        except Exception as e:
            last_err = e
        try:
            db = _load_string(text3, strict=False)
            return db, tuple(tried + [f"loaded with strict=False ({_short(first_err)})"]), False
        except Exception as e:
            last_err = e
        fix = _repair_from_error(stmts3, last_err, text3, need_ids, need_names)
        if fix is None:
            break
        stmts3, note = fix
        tried.append(note)

    # 5. only the needed messages
    if need:
        stmts5, notes5 = _only_messages(stmts, need_ids, need_names)
        if not any(s.kind == "BO_" for s in stmts5):
            raise ReaderError(f"DBC file {p} does not load in cantools ({_short(last_err)}) and defines none of "
                              f"the needed messages {list(need)}", file=str(p))
        try:
            db = _load_string(_join(stmts5), strict=False)
            return db, tuple(notes + notes5 + [f"the full DBC does not load in cantools ({_short(last_err)})"]), False
        except Exception as e:
            last_err = e
    raise ReaderError(f"DBC file {p} cannot be loaded by cantools even after tolerant repairs: {_short(last_err)} "
                      f"— fix the DBC, or name the message in the profile so that only its BO_ block is used",
                      file=str(p))


def _need_sets(need: Sequence[MessageRef] | None) -> tuple[set[int], set[str]]:
    ids = {m for m in need or () if isinstance(m, int)}
    names = {m for m in need or () if isinstance(m, str)}
    return ids, names


def _frame_id(raw_id: int) -> int:
    """The arbitration id of a DBC id as written (bit 31 marks an extended id)."""
    return raw_id & 0x1FFFFFFF if raw_id & _EXT_FLAG else raw_id


def _is_needed(s: _Stmt, need_ids: set[int], need_names: set[str]) -> bool:
    return s.ref_id is not None and (_frame_id(s.ref_id) in need_ids or s.name in need_names)


def _split(text: str) -> list[_Stmt]:
    """Cut DBC text into statements: ';'-terminated ones (possibly multi-line), BO_ blocks with their
    SG_ lines, the NS_ block, and single lines. Blank lines are kept (as kind '')."""
    out: list[_Stmt] = []
    lines = text.split("\n")
    i, n = 0, len(lines)
    while i < n:
        line = lines[i]
        stripped = line.strip()
        if not stripped:
            out.append(_Stmt("", i + 1, i + 1, line))
            i += 1
            continue
        kw = re.split(r"[\s:]", stripped, maxsplit=1)[0]
        indented = line[:1].isspace()
        prev_kind = out[-1].kind if out else None
        if (kw == "SG_" and prev_kind == "BO_") or (indented and prev_kind in ("BO_", "NS_")):
            prev = out[-1]
            prev.text += "\n" + line
            prev.last = i + 1
            m = _RE_SG.match(line)
            if m and prev.kind == "BO_":
                prev.signals = prev.signals + (m.group(1),)
            i += 1
            continue
        if kw in _SEMI_KEYWORDS and not indented:
            j = i
            buf = line
            while not _complete(buf) and j + 1 < n:
                j += 1
                buf += "\n" + lines[j]
            st = _Stmt(kw, i + 1, j + 1, buf)
            _annotate(st)
            out.append(st)
            i = j + 1
            continue
        st = _Stmt(kw, i + 1, i + 1, line)
        m = _RE_BO.match(stripped)
        if m and kw == "BO_":
            st.ref_id, st.name = int(m.group(1)), m.group(2)
        out.append(st)
        i += 1
    return out


def _complete(buf: str) -> bool:
    quotes = len(re.findall(r'(?<!\\)"', buf))
    return quotes % 2 == 0 and buf.rstrip().endswith(";")


def _annotate(st: _Stmt) -> None:
    for kind, rx in _REFS:
        if st.kind != kind:
            continue
        m = rx.match(st.text)
        if m:
            st.ref_id = int(m.group(1))
            st.ref_signal = m.group(2) if rx.groups >= 2 else None
            return


def _join(stmts: list[_Stmt]) -> str:
    return "\n".join(s.text for s in stmts) + "\n"


def _plural(n: int, word: str) -> str:
    return f"{n} {word}" + ("" if n == 1 else "s")


def _examples(items: list[str], k: int = 3) -> str:
    ex = [" ".join(x.split())[:60] for x in items[:k]]
    more = f", +{len(items) - k} more" if len(items) > k else ""
    return "; ".join(ex) + more


def _sanitise(stmts: list[_Stmt], need_ids: set[int], need_names: set[str]) -> tuple[list[_Stmt], list[str]]:
    notes: list[str] = []
    out = [replace(s) for s in stmts]

    # messages with a standard id above 0x7FF
    bad = [s for s in out if s.kind == "BO_" and s.ref_id is not None and not s.ref_id & _EXT_FLAG
           and s.ref_id > _STD_MAX]
    for b in bad:
        if _is_needed(b, need_ids, need_names):
            old_id = b.ref_id
            new_id = old_id | _EXT_FLAG
            for s in out:
                if s.ref_id == old_id:
                    s.text = re.sub(rf"\b{old_id}\b", str(new_id), s.text, count=1)
                    s.ref_id = new_id
            notes.append(f"read message {b.name} (id {old_id} = 0x{old_id:X}, above the 11-bit range) "
                         f"as an extended (29-bit) id")
        else:
            out = [s for s in out if s is not b]
            notes.append(f"dropped message {b.name} (id {b.ref_id} = 0x{b.ref_id:X}): a standard id above 0x7FF")

    defined: dict[int, set[str]] = {}
    for s in out:
        if s.kind == "BO_" and s.ref_id is not None:
            defined.setdefault(s.ref_id, set()).update(s.signals)

    nonstd: list[str] = []
    unknown: dict[str, list[str]] = {}
    kept: list[_Stmt] = []
    for s in out:
        if s.kind == "CM_" and _RE_CM_NONSTD.match(s.text):
            nonstd.append(s.text)
            continue
        if s.kind != "BO_" and s.ref_id is not None:
            sigs = defined.get(s.ref_id)
            if sigs is None or (s.ref_signal is not None and s.ref_signal not in sigs):
                unknown.setdefault(s.kind, []).append(s.text)
                continue
        kept.append(s)
    if nonstd:
        notes.append(f"dropped {_plural(len(nonstd), 'non-standard CM_ comment')} ({_examples(nonstd)})")
    for kind, items in unknown.items():
        notes.append(f"dropped {_plural(len(items), kind + ' line')} for unknown messages or signals "
                     f"({_examples(items)})")
    return kept, notes


def _repair_from_error(stmts: list[_Stmt], err: BaseException, text: str, need_ids: set[int],
                       need_names: set[str]) -> tuple[list[_Stmt], str] | None:
    msg = str(err)
    m = _RE_BAD_STD_ID.search(msg)
    if m:
        name = m.group(2)
        victims = [s for s in stmts if s.kind == "BO_" and s.name == name]
        if victims and not _is_needed(victims[0], need_ids, need_names):
            v = victims[0]
            rest = [s for s in stmts if s is not v and s.ref_id != v.ref_id]
            return rest, f"dropped message {name} (0x{m.group(1)}): cantools rejects its id"
        return None
    m = _RE_SYNTAX_LINE.search(msg)
    if m:
        line = int(m.group(1))
        # the statements were re-joined: find the statement covering `line` in the joined text
        pos = 1
        for k, s in enumerate(stmts):
            nlines = s.text.count("\n") + 1
            if pos <= line < pos + nlines:
                if s.kind in _ESSENTIAL or s.kind in ("", "SG_"):
                    return None
                return stmts[:k] + stmts[k + 1:], f"dropped a {s.kind or 'line'} statement cantools cannot parse " \
                                                  f"({_examples([s.text], 1)})"
            pos += nlines
    return None


def _only_messages(stmts: list[_Stmt], need_ids: set[int], need_names: set[str]) -> tuple[list[_Stmt], list[str]]:
    keep_ids = {s.ref_id for s in stmts if s.kind == "BO_" and _is_needed(s, need_ids, need_names)}
    head_kinds = {"VERSION", "NS_", "BS_", "BU_", "BA_DEF_", "BA_DEF_DEF_", "VAL_TABLE_", ""}
    out: list[_Stmt] = []
    for s in stmts:
        if s.kind in head_kinds and s.ref_id is None:
            out.append(s)
        elif s.ref_id in keep_ids and s.kind in ("BO_", "VAL_", "BA_", "SIG_VALTYPE_", "BO_TX_BU_", "SG_MUL_VAL_"):
            out.append(s)
    names = [s.name for s in out if s.kind == "BO_"]
    n_bo = sum(1 for s in stmts if s.kind == "BO_")
    return out, [f"kept only the BO_ block(s) of {', '.join(map(str, names))} ({len(names)} of {n_bo} messages)"]


__all__ = ["MessageRef", "clear_dbc_cache", "find_message", "find_signal", "load_dbc", "parse_message_ref",
           "speed_unit_factor"]
