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
usable row, or without the named columns, raises :class:`ReaderError`.
"""

from __future__ import annotations

import csv as _csv
from datetime import datetime, timezone
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.csv as pacsv

from tasks.cycles import speed_factor, time_factor
from tasks.ingest.readers.base import RawTrace, ReaderError, median_rate_hz

if TYPE_CHECKING:
    from tasks.ingest.profile import SignalSpec, SourceProfile

#: unit → factor for extra channels (to their SI column unit)
EXTRA_UNITS = {"m": 1.0, "ft": 0.3048, "km": 1000.0, "deg": 1.0, "1": 1.0, "%": 0.01, "g/s": 1.0,
               "kg/s": 1000.0, "g/h": 1.0 / 3600.0, "kg/h": 1.0 / 3.6}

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


def _numeric(col: pa.ChunkedArray) -> npt.NDArray[np.float64]:
    """Column → float64 with NaN where a cell does not parse (empty, text, '5.90E+90' stays a number)."""
    if pa.types.is_floating(col.type) or pa.types.is_integer(col.type):
        return col.cast(pa.float64()).to_numpy(zero_copy_only=False).astype(np.float64, copy=False)
    if pa.types.is_null(col.type):
        return np.full(len(col), np.nan)
    s = pc.utf8_trim_whitespace(col.cast(pa.string()))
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


def _datetime_epoch(col: pa.ChunkedArray, fmt: str | None, tz: str | None, path: Path
                    ) -> npt.NDArray[np.float64]:
    """Datetime column → epoch seconds (UTC); naive stamps are in ``tz`` (default UTC).

    Ambiguous or non-existent local times (DST changes) take the earlier instant.
    """
    if not pa.types.is_timestamp(col.type):
        col = _parse_datetimes(col, fmt)
    if col.type.tz is None and tz and tz.upper() != "UTC":
        try:
            col = pc.assume_timezone(col, timezone=tz, ambiguous="earliest", nonexistent="earliest")
        except (pa.ArrowInvalid, pa.ArrowNotImplementedError, pa.ArrowKeyError):
            raise ReaderError(f"{path}: unknown timezone {tz!r} in the profile; use an IANA name such as "
                              f"America/Chicago", file=str(path), timezone=tz) from None
    us = col.cast(pa.timestamp("us", tz=col.type.tz)).cast(pa.int64())
    out = us.fill_null(0).to_numpy().astype(np.float64) / 1e6
    if us.null_count:
        out[us.is_null().to_numpy(zero_copy_only=False)] = np.nan
    return out


def read_table(path: Path, spec: "SignalSpec", columns: list[str | int], notes: list[str] | None = None
               ) -> tuple[pa.Table, dict[str | int, str]]:
    """Read the named columns of a CSV as an Arrow table; returns it and the column-name mapping.

    Rows with the wrong number of fields are skipped and counted in ``notes`` (a file cut in the
    middle of its last line shows up here).
    """
    try:
        with pa.input_stream(str(path), compression="detect") as fh:  # .csv.gz/.bz2/.zst are decompressed
            head = fh.read(65536)
    except (OSError, pa.ArrowException) as e:
        raise ReaderError(f"{path}: cannot open or decompress: {_short(e)}", file=str(path)) from None
    if not head.strip():
        raise ReaderError(f"{path}: the file is empty", file=str(path))
    if b"\x00" in head:
        raise ReaderError(f"{path}: this is not a text CSV (it holds NUL bytes); check the file or the "
                          f"profile's format", file=str(path))
    if head.startswith(b"\xef\xbb\xbf"):
        head = head[3:]
    lines = head.split(b"\n")
    delim = spec.delimiter or _sniff_delimiter(b"\n".join(lines[spec.skip_rows:spec.skip_rows + 1]) or head)
    ropts = pacsv.ReadOptions(skip_rows=spec.skip_rows, autogenerate_column_names=not spec.header,
                              block_size=1 << 22)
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
        tab = pacsv.read_csv(str(path), read_options=ropts, parse_options=popts, convert_options=copts)
    except (pa.ArrowInvalid, pa.ArrowTypeError):  # a later block does not fit the inferred type
        bad_rows.clear()
        copts = pacsv.ConvertOptions(include_columns=wanted, column_types={c: pa.string() for c in wanted},
                                     strings_can_be_null=True)
        try:
            tab = pacsv.read_csv(str(path), read_options=ropts, parse_options=popts, convert_options=copts)
        except (pa.ArrowInvalid, pa.ArrowTypeError, UnicodeDecodeError, OSError) as e:
            raise ReaderError(f"{path}: CSV parse error ({_short(e)})", file=str(path)) from None
    except OSError as e:  # truncated or corrupt compressed stream, I/O error
        raise ReaderError(f"{path}: cannot read ({_short(e)}); the file may be truncated", file=str(path)) from None
    except UnicodeDecodeError as e:
        raise ReaderError(f"{path}: CSV is not UTF-8 text ({_short(e)})", file=str(path)) from None
    if notes is not None and bad_rows:
        n = len(bad_rows)
        notes.append(f"skipped {n} malformed rows (wrong number of fields; a cut last line means the file is "
                     f"truncated)")
    return tab, mapping


def _short(e: Exception) -> str:
    s = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
    return s[:200]


def read(path: Path, profile: "SourceProfile") -> RawTrace:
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
    tu = (spec.time_unit or "s").lower()
    tcol = tab[mapping[spec.time_column]]
    epoch = False
    start_time = None
    if tu in ("datetime", "iso"):
        t = _datetime_epoch(tcol, spec.time_format, spec.timezone, path)
        epoch = True
        if not spec.timezone:
            notes.append("naive datetime stamps taken as UTC (set speed.timezone to change)")
    elif tu == "mm:ss":
        t = _clock_seconds(tcol)
    else:
        t = _numeric(tcol) * time_factor(tu)
    v = _numeric(tab[mapping[spec.speed_column]]) * speed_factor(spec.speed_unit)
    if spec.scale is not None:
        v = v * spec.scale
    extras: dict[str, np.ndarray] = {}
    for key, col in extra_cols.items():
        es = profile.extras[key]
        x = _numeric(tab[mapping[col]])
        if es.unit:
            try:
                x = x * EXTRA_UNITS[es.unit]
            except KeyError:
                raise ReaderError(f"{path}: unknown unit {es.unit!r} for extra {key}; use one of "
                                  f"{sorted(EXTRA_UNITS)}", file=str(path), unit=es.unit) from None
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
        start_time = datetime.fromtimestamp(float(np.min(t)), tz=timezone.utc)
    return RawTrace(t_s=t, speed_mps=v, extras=extras, start_time=start_time, notes=notes,
                    raw_rate_hz=median_rate_hz(t), epoch=epoch)
