"""CSV speed traces with column and unit mapping (pyarrow.csv).

Handles the layouts found in real files: the CMAP GPS day files
(``timestamp,cycle_sec,timestep,speed_mph,...``, datetime stamps), EPA drive schedules (two title
lines, then ``t,mph`` rows: ``skip_rows: 2, header: false``), FASTSim cycles (UTF-8 BOM, CRLF),
``;``-separated wide tables with padded empty cells, and scan-tool exports with ``mm:ss.f``
stamps (Techstream). Compressed files (``.csv.gz``, ``.csv.bz2``, ``.csv.zst``) are read as is. Profile keys (``speed`` block): ``time_column``, ``time_unit``
(s, ms, us, ns, min, h, datetime/iso, mm:ss), ``time_format``, ``timezone``, ``speed_column``,
``speed_unit`` (mps, kmh, mph), ``delimiter`` (default: sniffed from the first line among
``, ; tab |``), ``skip_rows``, ``header``. Columns are names (matched exactly, then ignoring case and
surrounding blanks) or 0-based indices. Extras name a ``column`` and optional ``unit``/``scale``.

Rows whose time or speed does not parse are dropped and counted in the notes; a file with no
usable row, or without the named columns, raises :class:`ReaderError`. Truncation: a file that
ends inside a row (no final newline, fewer fields than the header) raises :class:`ReaderError`
unless ``speed.allow_truncated`` (then the partial row is dropped with a note); a file without a
final newline whose last row has every field keeps it, with a note (its last field could be cut
short, which cannot be told from a complete value; many tools write no final newline).
"""

from __future__ import annotations

import csv as _csv
from datetime import UTC, datetime, timedelta
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.csv as pacsv

from equicycle.units import CHANNEL_UNITS
from tasks.cycles import speed_factor, time_factor
from tasks.ingest.readers.base import RawTrace, ReaderError, median_rate_hz

if TYPE_CHECKING:
    from tasks.ingest.profile import SignalSpec, SourceProfile


_DELIMS = (",", ";", "\t", "|")


def _sniff_delimiter(head: bytes) -> str:
    line = head.split(b"\n", 1)[0].decode("utf-8", "replace")
    counts = {d: line.count(d) for d in _DELIMS}
    best = max(counts, key=counts.get)
    return best if counts[best] else ","


def _resolve_column(names: list[str], col: str | int, what: str, path: Path) -> str:
    if isinstance(col, int):
        if 0 <= col < len(names):
            return names[col]
        raise ReaderError(f"{path}: {what} index {col} is out of range; the file has {len(names)} columns",
                          file=str(path), column=col)
    if col in names:
        return col
    low = {n.strip().lower(): n for n in names}
    hit = low.get(str(col).strip().lower())
    if hit is not None:
        return hit
    shown = names if len(names) <= 20 else names[:20] + ["..."]
    raise ReaderError(f"{path}: {what} {col!r} is not a column of this file (columns: {shown}); fix the "
                      f"profile's speed/extras block", file=str(path), column=str(col))


def _text(col: pa.ChunkedArray, path: Path | None = None, name: str | None = None) -> pa.ChunkedArray:
    """A column as UTF-8 strings; a cell that is not UTF-8 is a :class:`ReaderError` naming the file,
    the data row and the column (pyarrow reads such a column as binary)."""
    if pa.types.is_binary(col.type) or pa.types.is_large_binary(col.type):
        for i, b in enumerate(col.to_pylist()):
            if b is None:
                continue
            try:
                b.decode("utf-8")
            except UnicodeDecodeError:
                raise ReaderError(f"{path}: data row {i + 1}, column {name!r}: the cell {b[:24]!r} is not UTF-8 text; "
                                  f"re-export the file as UTF-8 (or fix that cell)", file=str(path), row=i + 1,
                                  column=str(name)) from None
    return col.cast(pa.string())


_DECIMAL_COMMA = r"^[+-]?\d+,\d+([eE][+-]?\d+)?$"


def _numeric(col: pa.ChunkedArray, path: Path | None = None, name: str | None = None,
             decimal: str = ".") -> npt.NDArray[np.float64]:
    """Column → float64 with NaN where a cell does not parse (empty, text, '5.90E+90' stays a number).

    ``decimal=","``: '12,5' is 12.5. With the default '.', a cell such as '12,5' is a
    :class:`ReaderError` naming the column and the fix (``speed.decimal: ','``), not a silent NaN."""
    if pa.types.is_floating(col.type) or pa.types.is_integer(col.type):
        return col.cast(pa.float64()).to_numpy(zero_copy_only=False).astype(np.float64, copy=False)
    if pa.types.is_null(col.type):
        return np.full(len(col), np.nan)
    s = pc.utf8_trim_whitespace(_text(col, path, name))
    if decimal == ",":
        s = pc.replace_substring(s, ",", ".")
    else:
        comma = pc.fill_null(pc.match_substring_regex(s, _DECIMAL_COMMA), False)
        if pc.any(comma).as_py():
            i = int(pc.index(comma, True).as_py())
            raise ReaderError(f"{path}: column {name!r} holds numbers with a decimal comma ({s[i].as_py()!r} in data "
                              f"row {i + 1}); set speed.decimal: ',' in the profile", file=str(path),
                              column=str(name), row=i + 1)
    ok = pc.match_substring_regex(s, r"^[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?$")
    s = pc.if_else(ok, s, pa.scalar(None, pa.string()))
    return s.cast(pa.float64()).to_numpy(zero_copy_only=False).astype(np.float64, copy=False)


def _clock_seconds(col: pa.ChunkedArray) -> npt.NDArray[np.float64]:
    """'mm:ss.f' or 'h:mm:ss.f' → seconds (NaN where it does not parse)."""
    s = pc.utf8_trim_whitespace(col.cast(pa.string()))
    parts = pc.split_pattern(s, ":")
    n = pc.list_value_length(parts).to_numpy(zero_copy_only=False)
    out = np.full(len(s), np.nan)
    flat = parts.combine_chunks()
    for m in (2, 3):
        rows = np.flatnonzero(n == m)
        if rows.size == 0:
            continue
        sub = flat.take(pa.array(rows))
        total = np.zeros(rows.size)
        for j, mult in enumerate((3600.0, 60.0, 1.0)[3 - m:]):
            comp = _numeric(pa.chunked_array([pc.list_element(sub, j)]))
            total += comp * mult
        out[rows] = total
    return out


def _parse_datetimes(col: pa.ChunkedArray, fmt: str | None) -> pa.ChunkedArray:
    """Strings → Arrow timestamps (null where a cell does not parse); vectorised in pyarrow."""
    s = pc.utf8_trim_whitespace(col.cast(pa.string()))
    if fmt:
        return pc.strptime(s, format=fmt, unit="us", error_is_null=True)
    try:
        return s.cast(pa.timestamp("us"))  # ISO 8601 without a zone
    except (pa.ArrowInvalid, pa.ArrowNotImplementedError):
        import pandas as pd  # mixed or zoned stamps: pandas parses them, bad cells become NaT

        ser = pd.to_datetime(s.to_pandas(), errors="coerce", utc=True, format="mixed")
        return pa.chunked_array([pa.array(ser, pa.timestamp("us", tz="UTC"))])


def _datetime_epoch(col: pa.ChunkedArray, fmt: str | None, tz: str | None, path: Path,
                    notes: list[str] | None = None) -> npt.NDArray[np.float64]:
    """Datetime column → epoch seconds (UTC); naive stamps are in ``tz`` (default UTC).

    Non-existent local times (the spring-forward gap) take the earlier instant. Ambiguous ones (the
    hour a fall-back repeats) are resolved by their order (:func:`_fall_back`), with a note.
    """
    if not pa.types.is_timestamp(col.type):
        col = _parse_datetimes(col, fmt)
    n_null = col.null_count
    scale = _US_PER_UNIT.get(col.type.unit)
    if n_null == 0 and scale is not None:  # the plain case in numpy (exact, no Arrow casts)
        us = None
        raw = col.to_numpy().view(np.int64) * scale
    else:
        us = col.cast(pa.timestamp("us", tz=col.type.tz)).cast(pa.int64())
        raw = (us.fill_null(0) if n_null else us).to_numpy()
    if col.type.tz is None and tz and tz.upper() != "UTC":
        off = _constant_offset_us(raw, us, tz, path) if n_null < len(raw) else 0
        if off is None:  # a DST change inside the span: the per-stamp conversion
            try:
                loc = pc.assume_timezone(col, timezone=tz, ambiguous="earliest", nonexistent="earliest")
                late = pc.assume_timezone(col, timezone=tz, ambiguous="latest", nonexistent="earliest")
            except (pa.ArrowInvalid, pa.ArrowNotImplementedError, pa.ArrowKeyError):
                raise _bad_timezone(path, tz) from None
            early_us = loc.cast(pa.timestamp("us", tz=tz)).cast(pa.int64()).fill_null(0).to_numpy()
            late_us = late.cast(pa.timestamp("us", tz=tz)).cast(pa.int64()).fill_null(0).to_numpy()
            raw = _fall_back(raw, early_us, late_us, tz, notes)
        elif off:
            raw = raw - off
    out = raw.astype(np.float64) / 1e6
    if n_null:
        out[col.is_null().to_numpy(zero_copy_only=False)] = np.nan
    return out


_US_PER_UNIT = {"s": 1_000_000, "ms": 1_000, "us": 1}


def _fall_back(local_us: npt.NDArray[np.int64], early_us: npt.NDArray[np.int64], late_us: npt.NDArray[np.int64],
               tz: str, notes: list[str] | None) -> npt.NDArray[np.int64]:
    """UTC stamps [us] of local ones across a DST fall-back: a stamp of the repeated hour is its first
    pass (the earlier instant) until the local clock goes back within that hour, and its second
    pass (the later instant) after; noted, so the repeated hour is never taken in silence."""
    amb = early_us != late_us
    if not amb.any():
        return early_us
    idx = np.flatnonzero(amb)
    back = np.flatnonzero(np.diff(local_us[idx]) < 0)
    out = early_us.copy()
    if back.size:
        second = idx[back[0] + 1:]
        out[second] = late_us[second]
        what = (f"{idx.size} stamps fall in the hour the DST fall-back of {tz} repeats; the {second.size} after the "
                f"local clock went back are read as its second pass (one hour later in UTC)")
    else:
        what = (f"{idx.size} stamps fall in the hour the DST fall-back of {tz} repeats and the clock never goes "
                f"back within it: read as its first pass (ambiguous; give UTC stamps to be sure)")
    if notes is not None:
        notes.append(what)
    return out


def _bad_timezone(path: Path, tz: str) -> ReaderError:
    return ReaderError(f"{path}: unknown timezone {tz!r} in the profile; use an IANA name such as "
                       f"America/Chicago", file=str(path), timezone=tz)


_HOUR_US = 3600 * 1_000_000


@lru_cache(maxsize=64)
def _hourly_offsets(tz: str, year: int) -> tuple[int, npt.NDArray[np.int64]] | None:
    """UTC offsets [us] of ``tz`` at every whole local hour of ``year`` (± 2 days), from
    ``pc.assume_timezone`` (the rules, not any file's data, are cached); None for an unknown zone.

    Returns the local time of the first probe [us since the epoch] and the offsets.
    """
    start = int((datetime(year, 1, 1) - datetime(1970, 1, 1)).total_seconds()) * 1_000_000 - 2 * 24 * _HOUR_US
    probes = start + _HOUR_US * np.arange((366 + 4) * 24, dtype=np.int64)
    try:
        utc = pc.assume_timezone(pa.array(probes, pa.timestamp("us")), timezone=tz, ambiguous="earliest",
                                 nonexistent="earliest")
    except (pa.ArrowInvalid, pa.ArrowNotImplementedError, pa.ArrowKeyError):
        return None
    return start, probes - utc.cast(pa.int64()).to_numpy()


def _constant_offset_us(local_us: npt.NDArray[np.int64], us: pa.ChunkedArray | None, tz: str, path: Path
                        ) -> int | None:
    """The UTC offset of ``tz`` [us] if it is the same over the whole span of the naive local stamps
    (and for two hours either side), else None.

    A day file never crosses a DST change, so one subtraction replaces ``assume_timezone`` on every
    stamp: the zone's offsets at every whole local hour (from ``pc.assume_timezone``, cached per
    zone and year) are looked up over the span; if they all agree there is no transition in it (no
    zone changes its offset twice within an hour), no stamp is ambiguous or non-existent, and
    ``local - offset`` is exactly what ``assume_timezone`` gives each stamp.
    """
    if us is not None and us.null_count:
        mm = pc.min_max(us)
        lo, hi = mm["min"].as_py(), mm["max"].as_py()
    else:
        lo, hi = int(local_us.min()), int(local_us.max())
    try:
        year = (datetime(1970, 1, 1) + timedelta(microseconds=lo)).year
    except OverflowError:
        return None
    table = _hourly_offsets(tz, year)
    if table is None:
        raise _bad_timezone(path, tz)
    start, offs = table
    i0, i1 = (lo - start) // _HOUR_US - 2, (hi - start) // _HOUR_US + 3
    if i0 < 0 or i1 > offs.size:  # the span leaves the cached year: decide per stamp
        return None
    window = offs[i0:i1]
    o = int(window[0])
    return o if int(window.min()) == o == int(window.max()) else None


def _open_head(path: Path) -> tuple[str | pa.BufferReader, bytes, pa.Buffer | None, bool]:
    """(what pyarrow.csv parses, the first 64 KiB decompressed, the whole decompressed buffer or None, whether the
    file is read whole): a file up to :data:`_IN_MEMORY_MAX` is decompressed once, the head and the table from the
    same buffer; .csv.gz/.bz2/.zst are decompressed."""
    source: str | pa.BufferReader = str(path)
    whole = _file_size(path) <= _IN_MEMORY_MAX
    data = None
    try:
        with pa.input_stream(str(path), compression="detect") as fh:
            if whole:
                data = fh.read_buffer()
                head = data[:65536].to_pybytes()
                source = pa.BufferReader(data)
            else:
                head = fh.read(65536)
    except (OSError, pa.ArrowException) as e:
        try:  # the start decompresses, the rest does not: a truncated or corrupt compressed stream
            with pa.input_stream(str(path), compression="detect") as fh:
                fh.read(65536)
        except (OSError, pa.ArrowException):
            raise ReaderError(f"{path}: cannot open or decompress: {_short(e)}", file=str(path)) from None
        raise ReaderError(f"{path}: cannot read ({_short(e)}); the file may be truncated", file=str(path)) from None
    return source, head, data, whole


def read_table(path: Path, spec: SignalSpec, columns: list[str | int], notes: list[str] | None = None
               ) -> tuple[pa.Table, dict[str | int, str]]:
    """Read the named columns of a CSV as an Arrow table; returns it and the column-name mapping.

    Rows with the wrong number of fields are skipped and counted in ``notes`` (a file cut in the
    middle of its last line shows up here).
    """
    source, head, data, whole = _open_head(path)
    if not head.strip():
        raise ReaderError(f"{path}: the file is empty", file=str(path))
    if b"\x00" in head:
        raise ReaderError(f"{path}: this is not a text CSV (it holds NUL bytes); check the file or the "
                          f"profile's format", file=str(path))
    if head.startswith(b"\xef\xbb\xbf"):
        head = head[3:]
    lines = head.split(b"\n", spec.skip_rows + 1)  # only the header line (and those before it) are used
    delim = spec.delimiter or _sniff_delimiter(b"\n".join(lines[spec.skip_rows:spec.skip_rows + 1]) or head)
    ropts = pacsv.ReadOptions(skip_rows=spec.skip_rows, autogenerate_column_names=not spec.header,
                              block_size=_block_size(path, data.size if whole else None))
    bad_rows: list[int] = []

    def _skip(row: pacsv.InvalidRow) -> str:
        bad_rows.append(row.number if row.number is not None else -1)
        return "skip"

    popts = pacsv.ParseOptions(delimiter=delim, invalid_row_handler=_skip)
    if len(lines) <= spec.skip_rows or not lines[spec.skip_rows].strip():
        raise ReaderError(f"{path}: no header line after skipping {spec.skip_rows} lines; check skip_rows/header "
                          f"in the profile", file=str(path))
    try:
        first = next(_csv.reader([lines[spec.skip_rows].rstrip(b"\r").decode("utf-8")], delimiter=delim))
    except (UnicodeDecodeError, _csv.Error) as e:
        raise ReaderError(f"{path}: not a readable CSV header ({_short(e)}); check the file, its encoding (UTF-8) "
                          f"and the profile's delimiter/skip_rows/header", file=str(path)) from None
    header_names = first if spec.header else [f"f{i}" for i in range(len(first))]
    names = [n.lstrip("\ufeff") for n in header_names]
    mapping = {c: header_names[names.index(_resolve_column(names, c, "column", path))] for c in columns}
    # try numbers first (fast path); fall back to strings for columns that need parsing
    wanted = list(dict.fromkeys(mapping.values()))
    try:
        copts = pacsv.ConvertOptions(include_columns=wanted, strings_can_be_null=True)
        tab = pacsv.read_csv(_rewind(source), read_options=ropts, parse_options=popts, convert_options=copts)
    except (pa.ArrowInvalid, pa.ArrowTypeError):  # a later block does not fit the inferred type
        bad_rows.clear()
        copts = pacsv.ConvertOptions(include_columns=wanted, column_types={c: pa.string() for c in wanted},
                                     strings_can_be_null=True)
        try:
            tab = pacsv.read_csv(_rewind(source), read_options=ropts, parse_options=popts, convert_options=copts)
        except (pa.ArrowInvalid, pa.ArrowTypeError, UnicodeDecodeError, OSError) as e:
            raise ReaderError(f"{path}: CSV parse error ({_short(e)})", file=str(path)) from None
    except OSError as e:  # truncated or corrupt compressed stream, I/O error
        raise ReaderError(f"{path}: cannot read ({_short(e)}); the file may be truncated", file=str(path)) from None
    except UnicodeDecodeError as e:
        raise ReaderError(f"{path}: CSV is not UTF-8 text ({_short(e)})", file=str(path)) from None
    last = _last_line(data if whole else None)
    cut_row = last is not None and last.strip() and _fields(last, delim) < len(header_names)
    if cut_row:  # the file ends inside a row: truncated
        if not spec.allow_truncated:
            raise ReaderError(f"{path}: the file ends inside a row ({last.strip()[:60]!r} has {_fields(last, delim)} "
                              f"of {len(header_names)} fields, no final newline): it looks truncated — re-export "
                              f"it, or allow truncated files in the profile (speed.allow_truncated: true drops the "
                              f"partial row)", file=str(path))
        bad_rows = bad_rows[:-1]
        if notes is not None:
            notes.append("truncated file: it ends inside a row; dropped the partial last row")
    elif last is not None and last.strip() and notes is not None:  # every field: complete, or cut in its last
        notes.append("the file does not end with a newline: its last row has every field and is kept, but its "
                     "last field could be cut short")
    if notes is not None and bad_rows:
        n = len(bad_rows)
        notes.append(f"skipped {n} malformed rows (wrong number of fields)")
    return tab, mapping


def _last_line(data: pa.Buffer | None) -> str | None:
    """The text after the last newline of the (decompressed) file: None when it ends with a newline
    (or is not in memory), else the unterminated last line."""
    if data is None or data.size == 0:
        return None
    tail = data[max(0, data.size - 65536):].to_pybytes()
    if tail.endswith((b"\n", b"\r")):
        return None
    return tail.rsplit(b"\n", 1)[-1].decode("utf-8", "replace")


def _fields(line: str, delim: str) -> int:
    """Fields of one CSV line (quotes respected)."""
    try:
        return len(next(_csv.reader([line.rstrip("\r")], delimiter=delim)))
    except (_csv.Error, StopIteration):
        return 0


#: pyarrow.csv parses blocks in parallel: a few blocks per file keep both cores busy on a day file
#: (~250 kB), while blocks of 1 MB keep the per-block overhead low on big files
_BLOCK_MIN, _BLOCK_MAX = 1 << 16, 1 << 20
#: rough expansion of a compressed CSV, to size the blocks of .gz/.bz2/.zst files
_COMPRESSED_RATIO = 4
#: files up to this size (on disk) are decompressed once into memory and parsed from there [bytes]
_IN_MEMORY_MAX = 256 << 20


def _file_size(path: Path) -> int:
    try:
        return path.stat().st_size
    except OSError:
        return 0


def _rewind(source: str | pa.BufferReader) -> str | pa.BufferReader:
    if not isinstance(source, str):
        source.seek(0)
    return source


def _block_size(path: Path, nbytes: int | None = None) -> int:
    """Block size for pyarrow.csv: about a quarter of the (decompressed) file, within 64 kB … 1 MB.

    The block size only changes how the parse is split across threads; pyarrow infers each column's
    type over all blocks (and re-converts earlier blocks if a later one needs a wider type), so the
    table is the same for any block size.
    """
    if nbytes is not None:
        size = nbytes
    else:
        try:
            size = path.stat().st_size
        except OSError:
            return _BLOCK_MAX
        if path.suffix.lower() in (".gz", ".bz2", ".zst", ".lz4", ".zstd"):
            size *= _COMPRESSED_RATIO
    return int(min(max(size // 4, _BLOCK_MIN), _BLOCK_MAX))


def _short(e: Exception) -> str:
    s = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
    return s[:200]


def read(path: Path, profile: SourceProfile) -> RawTrace:
    """Read a CSV speed trace as the profile's ``speed`` block describes (see the module docstring)."""
    spec = profile.speed
    path = Path(path)
    if spec.speed_column is None or spec.time_column is None or spec.speed_unit is None:
        raise ReaderError(f"{path}: a CSV profile needs speed.time_column, speed.speed_column and "
                          f"speed.speed_unit", file=str(path))
    extra_cols = {k: s.column for k, s in profile.extras.items() if s.column is not None}
    cols: list[str | int] = [spec.time_column, spec.speed_column, *extra_cols.values()]
    notes: list[str] = []
    tab, mapping = read_table(path, spec, cols, notes)
    if tab.num_rows == 0:
        raise ReaderError(f"{path}: the CSV has a header but no data rows", file=str(path))
    for name in dict.fromkeys(mapping.values()):  # a cell that is not UTF-8: named by file, row and column
        col = tab[name]
        if pa.types.is_binary(col.type) or pa.types.is_large_binary(col.type):  # (pyarrow read it as bytes)
            _text(col, path, name)
    tu = (spec.time_unit or "s").lower()
    tcol = tab[mapping[spec.time_column]]
    epoch = False
    start_time = None
    if tu in ("datetime", "iso"):
        t = _datetime_epoch(tcol, spec.time_format, spec.timezone, path, notes)
        epoch = True
        if not spec.timezone:
            notes.append("naive datetime stamps taken as UTC (set speed.timezone to change)")
    elif tu == "mm:ss":
        t = _clock_seconds(tcol)
    else:
        t = _numeric(tcol, path, mapping[spec.time_column], spec.decimal) * time_factor(tu)
    v = _numeric(tab[mapping[spec.speed_column]], path, mapping[spec.speed_column], spec.decimal) * \
        speed_factor(spec.speed_unit)
    if spec.scale is not None:
        v = v * spec.scale
    extras: dict[str, np.ndarray] = {}
    for key, col in extra_cols.items():
        es = profile.extras[key]
        x = _numeric(tab[mapping[col]], path, mapping[col], spec.decimal)
        if es.unit:
            units = CHANNEL_UNITS.get(key, {})
            try:
                x = x * units[es.unit]
            except KeyError:
                raise ReaderError(f"{path}: unknown unit {es.unit!r} for extra {key}; use one of "
                                  f"{sorted(units)}", file=str(path), unit=es.unit) from None
        if es.scale is not None:
            x = x * es.scale
        extras[key] = x
    bad = ~(np.isfinite(t) & np.isfinite(v))
    n_bad = int(bad.sum())
    if n_bad == len(t):
        raise ReaderError(f"{path}: no row has both a valid time ({spec.time_column!r}, {tu}) and a valid speed "
                          f"({spec.speed_column!r}); check the profile's columns and units", file=str(path))
    if n_bad:
        notes.append(f"dropped {n_bad} of {len(t)} rows with unparsable time or speed")
        keep = ~bad
        t, v = t[keep], v[keep]
        extras = {k: x[keep] for k, x in extras.items()}
    if epoch:
        start_time = datetime.fromtimestamp(float(np.min(t)), tz=UTC)
    return RawTrace(t_s=t, speed_mps=v, extras=extras, start_time=start_time, notes=notes,
                    raw_rate_hz=median_rate_hz(t), epoch=epoch)
