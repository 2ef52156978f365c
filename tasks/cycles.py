"""Driving cycles: the in-memory type, the standard cycle library, and cycle file I/O.

A cycle is a uniformly sampled speed trace: ``speed_mps`` [m/s] at t = t0 + k Δt.
Files: CSV or Parquet with columns ``t_s`` and ``speed_mps``; a speed column named
``speed_kmh`` or ``speed_mph`` is converted, or the unit is given explicitly with
``speed_unit``. Written files are Parquet with :data:`schemas.cycle.CYCLE_SCHEMA`.

Checked on reading, each problem a :class:`~equicycle.errors.CycleError` that names it: at least
2 samples; a time column (or an explicit ``dt_s``); uniform steps (or an explicit ``resample``,
which interpolates onto the median step and records ``resampled=True``); time that increases;
one speed column (several that disagree are an error naming them); no negative or non-finite
speed. Speeds above :data:`PLAUSIBLE_MAX_SPEED_MPS` are a warning in ``meta["warnings"]`` (the
CLI prints it; ``--strict`` makes it an error).

Grade (:mod:`tasks.grade`): a ``grade_frac`` column (or FASTSim's ``grade``) gives the grade
p = tan θ under every sample. With a ``distance_m`` column as well the grade belongs to the road
(by distance, ``grade_by="distance"``): a transformed trace meets the grade of the place it has
reached. Without one it belongs to the samples (``grade_by="time"``). A cycle without a grade
column is flat (``grade_frac is None``) and says so.

Phases (:func:`cycle_phases`): a cycle may carry named phases — WLTC's Low / Medium / High /
Extra-high, FTP-75's bags, NEDC's ECE-15 and EUDC — as ``meta["phases"]``, a list of
``{"name", "start_s", "end_s"}`` half-open time intervals [start, end) that tile the cycle in
order. A library cycle takes them from its catalogue entry; a file with a ``phase`` column (one
label per sample) gets them from the runs of equal labels. Every sample belongs to one phase, so
per-phase sums (distance Σ v Δt, fuel) add up to the cycle's exactly.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pyarrow as pa
import pyarrow.parquet as pq

from equicycle.errors import CycleError, InputError, UnitError, UnknownCycleError
from equicycle.paths import CYCLES_DIR
from equicycle.units import SPEED_UNITS, TIME_UNITS, parse_speed_unit
from schemas.cycle import CYCLE_GRADE_FIELDS, CYCLE_SCHEMA

CATALOG_FILE = "catalog.json"
#: compressed CSV cycle files read as they are
COMPRESSED_CSV = (".csv.gz", ".csv.bz2", ".csv.zst")
#: speeds above this in a cycle are implausible for a road vehicle (a warning, an error under --strict) [m/s]
PLAUSIBLE_MAX_SPEED_MPS = 70.0
#: speed columns of the same trace in two units may differ by this much (rounding in the files) [m/s]
SPEED_COLUMNS_TOL_MPS = 0.25  # whole-km/h or whole-mph rounding (≤ 0.14, 0.22 m/s) passes, a wrong unit does not


def speed_factor(unit: str) -> float:
    """Factor that converts a speed in ``unit`` to m/s."""
    f = parse_speed_unit(unit)  # km/h, [km/h], km h-1, kph, mph, m s-1, ... (equicycle.units)
    if f is None:
        raise UnitError(f"unknown speed unit {unit!r}; use one of {sorted(SPEED_UNITS)} (or a spelling such as "
                        f"'km h-1', '[km/h]', 'm s-1')", unit=unit)
    return f


def time_factor(unit: str) -> float:
    """Factor that converts a time in ``unit`` to s."""
    try:
        return TIME_UNITS[unit.strip().lower()]
    except KeyError:
        raise UnitError(f"unknown time unit {unit!r}; use one of {sorted(TIME_UNITS)}", unit=unit) from None


@dataclass
class Cycle:
    """A uniformly sampled speed trace.

    Parameters
    ----------
    name : library name or file stem.
    speed_mps : speed at every sample. [m/s]
    dt_s : sample time Δt. [s]
    t0_s : time of the first sample. [s]
    source : provenance (repository, file, licence) or file path.
    grade_frac : grade p = tan θ under every sample, or ``None`` (flat). [-]
    grade_by : ``time`` (the grade belongs to the samples) or ``distance`` (to the road: see
        :meth:`road_profile` and :meth:`with_speed`).
    """

    name: str
    speed_mps: npt.NDArray[np.float64]
    dt_s: float = 1.0
    t0_s: float = 0.0
    source: str = ""
    meta: dict[str, Any] = field(default_factory=dict)
    grade_frac: npt.NDArray[np.float64] | None = None
    grade_by: str = "time"

    def __post_init__(self) -> None:
        from tasks.grade import MAX_PLAUSIBLE_GRADE
        from tasks.measures import check_speed

        self.speed_mps = check_speed(np.asarray(self.speed_mps, dtype=float).reshape(-1), self.dt_s, self.name)
        if self.grade_by not in ("time", "distance"):
            raise CycleError(f"{self.name}: grade_by must be 'time' or 'distance', not {self.grade_by!r}")
        if self.grade_frac is not None:
            g = np.asarray(self.grade_frac, dtype=float).reshape(-1)
            if g.size != self.speed_mps.size:
                raise CycleError(f"{self.name}: {g.size} grades for {self.speed_mps.size} speeds")
            bad = ~np.isfinite(g) | (np.abs(g) > MAX_PLAUSIBLE_GRADE)
            if bad.any():
                k = int(np.flatnonzero(bad)[0])
                raise CycleError(f"{self.name}: grade {g[k]!r} at sample {k} is not a road grade (|p| ≤ "
                                 f"{MAX_PLAUSIBLE_GRADE}, rise over run: is it in %?)", sample=k)
            self.grade_frac = g

    def road_profile(self) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """(distance at the end of every sample [m], grade there [-]): the road this cycle drives."""
        from tasks.grade import distance_m

        if self.grade_frac is None:
            raise CycleError(f"{self.name}: the cycle is flat; it has no road profile")
        return distance_m(self.speed_mps, self.dt_s), self.grade_frac

    def with_speed(self, speed_mps: npt.ArrayLike, name: str | None = None, **kw: Any) -> Cycle:
        """A cycle with new speeds and this one's grade: the same grade per sample (by time) or the
        grade of the road at the new trace's travelled distance (by distance)."""
        from tasks.grade import distance_m, grade_at_distance

        v = np.asarray(speed_mps, dtype=float)
        g = self.grade_frac
        if g is not None and self.grade_by == "distance":
            g = grade_at_distance(*self.road_profile(), distance_m(v, self.dt_s))
        return Cycle(name or self.name, v, self.dt_s, kw.pop("t0_s", self.t0_s), kw.pop("source", self.source),
                     kw.pop("meta", dict(self.meta)), grade_frac=None if g is None else np.array(g),
                     grade_by=self.grade_by)

    @property
    def t_s(self) -> npt.NDArray[np.float64]:
        return self.t0_s + self.dt_s * np.arange(self.speed_mps.size)

    @property
    def duration_s(self) -> float:
        """n Δt: every sample stands for one interval (the convention of the measures). [s]"""
        return self.speed_mps.size * self.dt_s

    @property
    def distance_m(self) -> float:
        return float(self.speed_mps.sum() * self.dt_s)

    def __len__(self) -> int:
        return int(self.speed_mps.size)

    @property
    def phases(self) -> list[dict[str, Any]]:
        """The cycle's named phases (:func:`cycle_phases`); [] when it has none."""
        return cycle_phases(self)


# ---------------------------------------------------------------------------------------
# phases
# ---------------------------------------------------------------------------------------
def phase_bounds(phases: Sequence[dict[str, Any]], n: int, dt_s: float, t0_s: float = 0.0,
                 where: str = "cycle") -> list[tuple[str, int, int]]:
    """(name, first sample, end sample exclusive) of every phase of an ``n``-sample trace at ``dt_s``.

    The phases must tile the trace in order: the first starts at ``t0_s``, each starts where the
    previous ends, the last ends at t0 + n Δt; anything else is a CycleError naming the phase."""
    out: list[tuple[str, int, int]] = []
    k_prev = 0
    for i, ph in enumerate(phases):
        try:
            name, a, b = str(ph["name"]), float(ph["start_s"]), float(ph["end_s"])
        except (KeyError, TypeError, ValueError):
            raise CycleError(f"{where}: phase {i} is not {{name, start_s, end_s}}: {ph!r}") from None
        ka, kb = round((a - t0_s) / dt_s), round((b - t0_s) / dt_s)
        if ka != k_prev or kb <= ka or kb > n:
            raise CycleError(f"{where}: phase {name!r} [{a:g}, {b:g}) s does not follow on the previous phase "
                             f"(which ends at {t0_s + k_prev * dt_s:g} s) within the cycle's {n * dt_s:g} s",
                             phase=name)
        out.append((name, ka, kb))
        k_prev = kb
    if out and k_prev != n:
        raise CycleError(f"{where}: the phases end at {t0_s + k_prev * dt_s:g} s, the cycle at {t0_s + n * dt_s:g} s")
    return out


def cycle_phases(cycle: Cycle) -> list[dict[str, Any]]:
    """The cycle's phases as ``{name, start_s, end_s, first, end}`` (sample indices, end exclusive), checked
    to tile the cycle; [] for a cycle without phases."""
    ph = cycle.meta.get("phases") or []
    bounds = phase_bounds(ph, len(cycle), cycle.dt_s, cycle.t0_s, cycle.name)
    return [{"name": n, "start_s": cycle.t0_s + a * cycle.dt_s, "end_s": cycle.t0_s + b * cycle.dt_s,
             "first": a, "end": b} for n, a, b in bounds]


def phases_from_labels(labels: Sequence[Any], t_s: npt.ArrayLike) -> list[dict[str, Any]]:
    """Phases from one label per sample (a ``phase`` column): one phase per run of equal labels."""
    t = np.asarray(t_s, dtype=float)
    dt = float(np.median(np.diff(t))) if t.size > 1 else 1.0
    out: list[dict[str, Any]] = []
    for k, lab in enumerate(labels):
        name = "" if lab is None else str(lab)
        if out and out[-1]["name"] == name:
            continue
        if out:
            out[-1]["end_s"] = float(t[k])
        out.append({"name": name, "start_s": float(t[k]), "end_s": None})
    if out:
        out[-1]["end_s"] = float(t[-1] + dt)
    return out


def phase_labels(cycle: Cycle) -> list[str]:
    """One phase name per sample ("" everywhere for a cycle without phases)."""
    labels = [""] * len(cycle)
    for ph in cycle_phases(cycle):
        labels[ph["first"]:ph["end"]] = [ph["name"]] * (ph["end"] - ph["first"])
    return labels


# ---------------------------------------------------------------------------------------
# library
# ---------------------------------------------------------------------------------------
@lru_cache(maxsize=1)
def catalog(cycles_dir: str | None = None) -> dict[str, dict[str, Any]]:
    """The library's catalogue: name → {file, source, licence, notes}."""
    d = Path(cycles_dir) if cycles_dir else CYCLES_DIR
    return json.loads((d / CATALOG_FILE).read_text())


def library_names() -> list[str]:
    return list(catalog())


def library_cycle(name: str) -> Cycle:
    """A standard cycle by its library name (``nedc``, ``nedc-1220``, ``ftp75``, ...)."""
    cat = catalog()
    if name not in cat:
        raise UnknownCycleError(f"unknown cycle {name!r}; library cycles: {', '.join(cat)}", cycle=name)
    entry = cat[name]
    c = read_cycle(CYCLES_DIR / entry["file"], name=name)
    c.source = entry["source"]
    c.meta.update({k: v for k, v in entry.items() if k not in ("file", "source")})
    return c


def resolve_cycle(spec: str | Path | Cycle, speed_unit: str | None = None, dt_s: float | None = None,
                  resample: bool = False) -> Cycle:
    """A library name or a CSV/Parquet file path → Cycle (``dt_s``, ``resample``: see :func:`read_cycle`)."""
    if isinstance(spec, Cycle):
        return spec
    s = str(spec)
    if s in catalog():
        return library_cycle(s)
    p = Path(s)
    if p.is_file():
        return read_cycle(p, speed_unit=speed_unit, dt_s=dt_s, resample=resample)
    raise UnknownCycleError(f"cycle {s!r} is neither a library cycle ({', '.join(catalog())}) nor an existing file",
                            cycle=s)


# ---------------------------------------------------------------------------------------
# file I/O
# ---------------------------------------------------------------------------------------
_UNIT_COLUMNS = (("speed_mps", "mps"), ("speed_kmh", "kmh"), ("speed_mph", "mph"))
#: grade columns of a cycle file (rise over run), in order of preference
GRADE_COLUMNS = ("grade_frac", "grade")


def _speed_column(columns: list[str], speed_column: str | None, speed_unit: str | None) -> tuple[str, float]:
    if speed_column is not None:
        if speed_column not in columns:
            raise CycleError(f"speed column {speed_column!r} not found; columns: {columns}")
        return speed_column, speed_factor(speed_unit or "mps")
    for col, unit in _UNIT_COLUMNS:
        if col in columns:
            return col, speed_factor(speed_unit or unit)
    if "speed" in columns and speed_unit:
        return "speed", speed_factor(speed_unit)
    raise CycleError(f"no speed column: expected 'speed_mps', 'speed_kmh' or 'speed_mph' "
                     f"(or a column 'speed' and its unit, e.g. --speed-unit kmh); columns: {columns}")


def _check_speed_columns(tab: Any, chosen: str, v_mps: np.ndarray, p: Path) -> None:
    """Other unit columns of the same speed must agree with the chosen one (else which one is right?)."""
    for col, unit in _UNIT_COLUMNS:
        if col == chosen or col not in tab.column_names:
            continue
        other = _float_column(tab, col, p) * speed_factor(unit)
        diff = np.abs(other - v_mps)
        if np.nanmax(diff, initial=0.0) > SPEED_COLUMNS_TOL_MPS:
            k = int(np.nanargmax(diff))
            raise CycleError(f"{p}: the speed columns {chosen!r} and {col!r} disagree (by {diff[k]:.3g} m/s at data "
                             f"row {k + 1}); keep one of them, or name it with --speed-column", where=str(p),
                             columns=[chosen, col], sample=k)


#: a file's distance_m may differ from Σ v Δt by this much before it is refused [m, share]
DISTANCE_COLUMN_TOL = (1.0, 0.005)


def _check_distance_column(d: np.ndarray, v: np.ndarray, t: np.ndarray, p: Path) -> None:
    """A ``distance_m`` column places the grade on the road: it must be the distance the speeds travel
    (x_k = Σ_{j≤k} v_j Δt, the convention of the measures), else the grade would be put in the wrong place."""
    if d.size < 2 or t.size != d.size:
        return
    x = np.cumsum(v * np.median(np.diff(t)))
    x = x - x[0] + d[0]
    err = np.abs(d - x)
    lim = DISTANCE_COLUMN_TOL[0] + DISTANCE_COLUMN_TOL[1] * np.abs(x)
    if np.any(err > lim):
        k = int(np.argmax(err - lim))
        raise CycleError(f"{p}: the distance_m column ({d[k]:.1f} m at data row {k + 1}) is not the distance the "
                         f"speeds travel ({x[k]:.1f} m, Σ v Δt); the grade by distance would be put in the wrong place "
                         "— drop the column (grade by time) or fix it", where=str(p), sample=k)


def _float_column(tab: Any, col: str, p: Path) -> np.ndarray:
    """A column as float; a non-numeric cell is a CycleError naming the file, column and row."""
    raw = tab.column(col).to_numpy(zero_copy_only=False)
    try:
        return np.asarray(raw, dtype=float)
    except (TypeError, ValueError):
        for i, x in enumerate(raw):
            try:
                float(x)
            except (TypeError, ValueError):
                raise CycleError(f"{p}: column {col!r} holds {x!r} at data row {i + 1}, not a number; "
                                 f"fix or remove that row", where=str(p), column=col, sample=i) from None
        raise


def cycle_from_arrays(name: str, t_s: npt.ArrayLike, speed_mps: npt.ArrayLike, source: str = "",
                      resample: bool = False, grade_frac: npt.ArrayLike | None = None,
                      grade_by: str = "time") -> Cycle:
    """Build a Cycle from time [s] and speed [m/s] arrays, checking time and speed (see the module
    docstring); non-uniform steps are an error unless ``resample`` (then interpolated onto the median step)."""
    t = np.asarray(t_s, dtype=float)
    v = np.asarray(speed_mps, dtype=float)
    if v.size == 0:
        raise CycleError(f"{name}: the speed trace is empty")
    if t.shape != v.shape:
        raise CycleError(f"{name}: {t.size} time stamps but {v.size} speeds")
    if v.size < 2:
        raise CycleError(f"{name}: a cycle needs at least 2 samples, this one has {v.size}", samples=int(v.size))
    if not np.all(np.isfinite(t)):
        raise CycleError(f"{name}: time is NaN or infinite at sample {int(np.flatnonzero(~np.isfinite(t))[0])}")
    if not np.all(np.isfinite(v)):
        k = int(np.flatnonzero(~np.isfinite(v))[0])
        raise CycleError(f"{name}: speed is NaN or infinite at sample {k}", sample=k)
    if v.min() < 0:
        k = int(np.argmin(v))
        raise CycleError(f"{name}: negative speed {v[k]:.6g} m/s at sample {k}: a cycle's speed is ≥ 0", sample=k)
    dts = np.diff(t)
    if np.any(dts <= 0):
        k = int(np.flatnonzero(dts <= 0)[0])
        raise CycleError(f"{name}: time is not strictly increasing at sample {k + 1} "
                         f"(t={t[k]:.6g} s then t={t[k + 1]:.6g} s)", sample=k + 1)
    dt = float(np.median(dts))
    meta: dict[str, Any] = {}
    if np.max(np.abs(dts - dt)) > 1e-6 * max(dt, 1.0):
        if not resample:
            k = int(np.argmax(np.abs(dts - dt)))
            raise CycleError(f"{name}: the time steps are not uniform (Δt = {dts[k]:.6g} s at sample {k + 1}, the "
                             f"median is {dt:.6g} s); resample it explicitly (--resample interpolates onto the "
                             f"median step)", sample=k + 1, dt_s=dt)
        tn = t[0] + dt * np.arange(int(np.floor((t[-1] - t[0]) / dt + 1e-9)) + 1)
        v = np.interp(tn, t, v)
        if grade_frac is not None:
            grade_frac = np.interp(tn, t, np.asarray(grade_frac, dtype=float))
        meta["resampled"] = True
    if v.max() > PLAUSIBLE_MAX_SPEED_MPS:
        meta["warnings"] = [f"{name}: speeds up to {v.max() * 3.6:.1f} km/h, above the plausible "
                            f"{PLAUSIBLE_MAX_SPEED_MPS * 3.6:.0f} km/h for a road vehicle (a wrong unit?)"]
    return Cycle(name, v, round(dt, 9), float(t[0]), source, meta, grade_frac=grade_frac, grade_by=grade_by)


#: a cycle file holds at most this many samples (23 days at 1 Hz, 2.3 days at 10 Hz): measuring,
#: transforming or driving one takes ~100 bytes of memory per sample, so 2·10⁶ is ~0.2 GB
MAX_CYCLE_SAMPLES = 2_000_000


def _check_cycle_samples(p: Path, n: int) -> None:
    if n > MAX_CYCLE_SAMPLES:
        raise CycleError(f"{p}: {n:,} samples, more than the {MAX_CYCLE_SAMPLES:,} a cycle file may hold (about "
                         f"100 bytes of memory each); a driving cycle is minutes to hours long: cut the file into "
                         f"cycles, or ingest it as fleet data")


def read_cycle(path: str | Path, name: str | None = None, speed_unit: str | None = None,
               speed_column: str | None = None, time_column: str = "t_s", time_unit: str = "s",
               dt_s: float | None = None, resample: bool = False) -> Cycle:
    """Read a cycle from CSV or Parquet (see the module docstring for the columns and the checks).

    dt_s : the sample step of a file without a time column (without it, such a file is an error).
    resample : interpolate non-uniform time steps onto the median step (without it, an error).
    """
    p = Path(path)
    name = name or p.stem
    if not p.is_file():
        raise CycleError(f"cycle file {p} does not exist")
    try:
        if p.suffix.lower() == ".parquet":
            _check_cycle_samples(p, pq.ParquetFile(p).metadata.num_rows)  # before the columns are read
            tab = pq.read_table(p)
        elif p.suffix.lower() in (".csv", ".txt") or "".join(p.suffixes[-2:]).lower() in COMPRESSED_CSV:
            import pyarrow.csv as pacsv

            tab = pacsv.read_csv(p)  # .csv.gz/.bz2/.zst are decompressed by pyarrow
        else:
            raise CycleError(f"{p}: unknown cycle file type {p.suffix!r}; use .csv (or .csv.gz/.bz2/.zst) or .parquet")
    except CycleError:
        raise
    except Exception as exc:  # noqa: BLE001 - any reader error becomes one clear message
        raise CycleError(f"{p}: cannot read cycle file: {exc}") from None
    _check_cycle_samples(p, tab.num_rows)
    cols = tab.column_names
    try:
        scol, sfac = _speed_column(cols, speed_column, speed_unit)
    except CycleError as exc:
        raise CycleError(f"{p}: {exc.message}", **exc.context) from None
    v = _float_column(tab, scol, p) * sfac
    if speed_column is None:
        _check_speed_columns(tab, scol, v, p)
    if time_column in cols:
        t = _float_column(tab, time_column, p) * time_factor(time_unit)
    elif dt_s is not None:
        if not (np.isfinite(dt_s) and dt_s > 0):
            raise CycleError(f"--dt {dt_s!r}: the sample step must be a positive number of seconds", dt_s=dt_s)
        t = float(dt_s) * np.arange(v.size, dtype=float)
    else:
        raise CycleError(f"{p}: no time column {time_column!r} (columns: {cols}); add one, or give the sample step "
                         f"explicitly (--dt SECONDS)", where=str(p), columns=cols)
    gcol = next((c for c in GRADE_COLUMNS if c in cols), None)
    grade = _float_column(tab, gcol, p) if gcol else None
    by = "distance" if grade is not None and "distance_m" in cols else "time"
    if by == "distance":
        _check_distance_column(_float_column(tab, "distance_m", p), v, t, p)
    try:
        c = cycle_from_arrays(name, t, v, source=str(p), resample=resample, grade_frac=grade, grade_by=by)
        if "phase" in cols and not c.meta.get("resampled"):
            c.meta["phases"] = phases_from_labels(tab.column("phase").to_pylist(), t)
            cycle_phases(c)
        return c
    except CycleError as exc:
        raise CycleError(exc.message if exc.message.startswith(str(p)) else f"{p}: {exc.message}",
                         **exc.context) from None


def write_cycle(cycle: Cycle, path: str | Path, metadata: dict[str, str] | None = None) -> Path:
    """Write a cycle as Parquet with the units in the schema's field metadata."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    md = dict(CYCLE_SCHEMA.metadata or {})
    md.update({b"equicycle.name": cycle.name.encode(), b"equicycle.dt_s": str(cycle.dt_s).encode(),
               b"equicycle.source": cycle.source.encode()})
    for k, v in (metadata or {}).items():
        md[k.encode()] = str(v).encode()
    cols, schema = _columns(cycle)
    pq.write_table(pa.table(cols, schema=schema.with_metadata(md)), p)
    return p


def _columns(cycle: Cycle) -> tuple[dict[str, Any], pa.Schema]:
    """The file's columns: t_s, speed_mps, and grade_frac (+ distance_m when by distance) if it has a grade."""
    cols: dict[str, Any] = {"t_s": cycle.t_s, "speed_mps": cycle.speed_mps}
    schema = CYCLE_SCHEMA
    if cycle.grade_frac is not None:
        cols["grade_frac"] = cycle.grade_frac
        schema = schema.append(CYCLE_GRADE_FIELDS["grade_frac"])
        if cycle.grade_by == "distance":
            cols["distance_m"] = cycle.road_profile()[0]
            schema = schema.append(CYCLE_GRADE_FIELDS["distance_m"])
    return cols, schema


def with_ext(stem: str | Path, ext: str) -> Path:
    """``stem`` + ``ext`` (a name such as ``fleet.v2-01`` keeps its dot: not ``Path.with_suffix``)."""
    stem = Path(stem)
    return stem.parent / f"{stem.name}{ext}"


#: bench formats a delivery may add (:mod:`tasks.cycle_export`, at :data:`BENCH_RATE_HZ`) and their file suffixes
BENCH_SUFFIXES = {"csv-kmh": ".kmh.csv", "csv-mph": ".mph.csv", "mdf4": ".mf4"}
BENCH_RATE_HZ = 10.0


def write_cycle_files(cycle: Cycle, stem: Path, formats: Sequence[str], metadata: dict[str, Any]) -> list[str]:
    """Write ``stem.parquet`` and/or ``stem.csv`` (``t_s,speed_mps`` [, ``grade_frac`` [, ``distance_m``]],
    exact ``repr`` floats). The bench formats of :data:`BENCH_SUFFIXES` are
    :func:`tasks.cycle_export.write_cycle_files`'s (it writes these, then those)."""
    paths = []
    stem.parent.mkdir(parents=True, exist_ok=True)
    if "parquet" in formats:
        paths.append(str(write_cycle(cycle, with_ext(stem, ".parquet"), metadata={k: str(v) for k, v in metadata.items()})))
    if "csv" in formats:
        paths.append(str(write_cycle_csv(cycle, with_ext(stem, ".csv"))))
    bench = [f for f in formats if f in BENCH_SUFFIXES]
    if bench:
        raise InputError(f"bench format(s) {bench}: write them with tasks.cycle_export.write_cycle_files")
    return paths


def write_cycle_csv(cycle: Cycle, path: str | Path) -> Path:
    """Write a cycle as CSV to ``path`` exactly as named (``t_s,speed_mps`` [, ``grade_frac`` [, ``distance_m``]],
    exact ``repr`` floats)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    cols, _ = _columns(cycle)
    lines = [",".join(cols)] + [",".join(repr(x) for x in row)
                                for row in zip(*(np.asarray(c).tolist() for c in cols.values()))]
    p.write_text("\n".join(lines) + "\n")
    return p
