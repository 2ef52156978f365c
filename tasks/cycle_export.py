"""Cycles in the files test benches load: km/h or mph CSV, or ASAM MDF4, at a chosen rate, with a phase column.

A bench's driver's aid reads the reference speed at its own rate (10 Hz, 1 Hz) and unit. The
cycle is resampled by linear interpolation onto t = t0 + k / rate for every k with t ≤ the last
sample's time (the regulation tables are piecewise linear between their seconds), and every new
sample takes the phase whose [start, end) holds its time.

Formats:

* ``csv-kmh`` / ``csv-mph``: ``t_s,speed_kmh[,phase]`` (or ``speed_mph``), speeds to 4 decimals
  (0.0001 km/h), time to 6;
* ``mdf4``: an MDF 4.11 file written with asammdf: a float64 channel ``VehicleSpeed`` [km/h] on the
  time master [s], and, with phases, a string channel ``Phase``; the header start time is fixed
  (2020-01-01 00:00 UTC) so the same cycle gives the same file, and the header comment names the
  cycle and its source. The product's own MDF reader ingests it with ``speed.mdf.channel:
  VehicleSpeed`` (``tests/test_cycle_export.py`` reads one back to ≤ 0.01 km/h).
"""

from __future__ import annotations

from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import numpy.typing as npt

from equicycle.errors import InputError
from equicycle.units import KMH, MPH
from tasks.cycles import BENCH_RATE_HZ, BENCH_SUFFIXES, Cycle, cycle_phases, with_ext
from tasks.cycles import write_cycle_files as write_si_files

FORMATS = ("csv-kmh", "csv-mph", "mdf4")
#: the MDF4 speed channel's name and the fixed header start time
MDF_SPEED_CHANNEL = "VehicleSpeed"
MDF_START = datetime(2020, 1, 1, tzinfo=UTC)


def resample(cycle: Cycle, rate_hz: float) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], list[str] | None]:
    """(time [s], speed [m/s], phase per sample or None) of the cycle at ``rate_hz``."""
    if not (np.isfinite(rate_hz) and rate_hz > 0):
        raise InputError(f"--rate {rate_hz!r}: the export rate must be a positive number of Hz")
    t_src = cycle.t_s
    n = int(np.floor((t_src[-1] - t_src[0]) * rate_hz + 1e-9)) + 1
    t = t_src[0] + np.arange(n) / rate_hz
    v = np.interp(t, t_src, cycle.speed_mps)
    phases = cycle_phases(cycle)
    if not phases:
        return t, v, None
    starts = np.array([p["start_s"] for p in phases])
    k = np.clip(np.searchsorted(starts, t + 1e-9, side="right") - 1, 0, len(phases) - 1)
    return t, v, [phases[i]["name"] for i in k]


def export_cycle(cycle: Cycle, path: str | Path, fmt: str, rate_hz: float = 10.0) -> Path:
    """Write the cycle for a bench (see the module docstring); returns the path."""
    if fmt not in FORMATS:
        raise InputError(f"--format {fmt!r}: use one of {', '.join(FORMATS)}")
    t, v, labels = resample(cycle, rate_hz)
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    if fmt == "mdf4":
        return _write_mdf4(cycle, p, t, v, labels)
    unit, factor = ("kmh", KMH) if fmt == "csv-kmh" else ("mph", MPH)
    head = f"t_s,speed_{unit}" + (",phase" if labels else "")
    lines = [head]
    for k in range(t.size):
        row = f"{t[k]:.6f},{v[k] / factor:.4f}"
        lines.append(row + (f",{_csv_text(labels[k])}" if labels else ""))
    p.write_text("\n".join(lines) + "\n")
    return p


def _csv_text(s: str) -> str:
    return f'"{s}"' if ("," in s or '"' in s) else s


def _write_mdf4(cycle: Cycle, p: Path, t: np.ndarray, v: np.ndarray, labels: list[str] | None) -> Path:
    from asammdf import MDF, Signal

    m = MDF(version="4.11")
    m.header.start_time = MDF_START
    m.header.comment = f"equicycle cycle {cycle.name}; source: {cycle.source}"
    sigs = [Signal(v / KMH, t, name=MDF_SPEED_CHANNEL, unit="km/h", comment="reference speed")]
    if labels:
        width = max(1, max(len(s.encode()) for s in labels))
        sigs.append(Signal(np.array([s.encode() for s in labels], dtype=f"S{width}"), t, name="Phase", encoding="utf-8",
                           comment="cycle phase"))
    m.append(sigs, comment=f"cycle {cycle.name}")
    m.save(p, overwrite=True)
    m.close()
    return p


def write_cycle_files(cycle: Cycle, stem: Path, formats: list[str] | tuple[str, ...],
                      metadata: dict) -> list[str]:
    """The SI files (:func:`tasks.cycles.write_cycle_files`) and then every bench format of
    :data:`tasks.cycles.BENCH_SUFFIXES` at :data:`tasks.cycles.BENCH_RATE_HZ` (after the SI files, so the first
    path is always one the product reads back)."""
    bench = [f for f in formats if f in BENCH_SUFFIXES]
    paths = write_si_files(cycle, stem, [f for f in formats if f not in BENCH_SUFFIXES], metadata)
    return paths + [str(export_cycle(cycle, with_ext(stem, BENCH_SUFFIXES[f]), f, BENCH_RATE_HZ)) for f in bench]
