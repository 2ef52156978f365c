"""What every reader returns (:class:`RawTrace`) and the error it raises (:class:`ReaderError`).

A reader is a plain function ``read(path: Path, profile: SourceProfile) -> RawTrace``. It decodes
the speed signal named in ``profile.speed`` (and, if it can, the ``profile.extras``) and returns
the samples as recorded: no resampling, no sorting, no splitting; :mod:`tasks.ingest.normalise`
does that. Readers raise :class:`ReaderError` (or another :class:`equicycle.errors.IngestError`)
with a message that says what was wrong, in which file, and what to do; the ingest loop
quarantines the file with that message. Anything a reader *tolerated* (skipped frames, DBC lines
it had to drop, bad rows) goes in ``RawTrace.notes``, one short sentence each.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from datetime import datetime

import numpy as np
import numpy.typing as npt

from equicycle.errors import IngestError

#: extra channels a reader may deliver, with their units
EXTRA_KEYS: dict[str, str] = {
    "elevation_m": "m",
    "grade": "1",  # rise/run, dimensionless
    "lat_deg": "deg",
    "lon_deg": "deg",
    "fuel_rate_gps": "g/s",
}


class ReaderError(IngestError):
    """A file that a reader cannot read or decode (truncated, garbage, signal or topic missing)."""


@dataclass
class RawTrace:
    """A decoded speed trace as recorded.

    Parameters
    ----------
    t_s : sample times; absolute epoch seconds (UTC) when the source has wall-clock time,
        else seconds relative to the start of the log. Need not be sorted or unique. [s]
    speed_mps : speed at ``t_s``; may contain NaN for samples that could not be decoded. [m/s]
    extras : extra channels, each the same length as ``t_s`` (NaN where missing); keys among
        :data:`EXTRA_KEYS` (``elevation_m`` [m], ``grade`` [1], ``lat_deg``/``lon_deg`` [deg],
        ``fuel_rate_gps`` [g/s]).
    start_time : wall-clock time of ``t_s == 0`` if ``t_s`` is relative and the source knows it,
        or of the first sample if ``t_s`` is epoch seconds; ``None`` if unknown. Timezone-aware (UTC).
    notes : what the reader tolerated, one sentence each (goes to the drive's quality record).
    raw_rate_hz : the nominal or median sample rate of the speed signal. [Hz]
    epoch : True if ``t_s`` holds absolute epoch seconds.
    """

    t_s: npt.NDArray[np.float64]
    speed_mps: npt.NDArray[np.float64]
    extras: dict[str, npt.NDArray[np.float64]] = field(default_factory=dict)
    start_time: datetime | None = None
    notes: list[str] = field(default_factory=list)
    raw_rate_hz: float | None = None
    epoch: bool = False

    def __post_init__(self) -> None:
        self.t_s = np.asarray(self.t_s, dtype=np.float64).reshape(-1)
        self.speed_mps = np.asarray(self.speed_mps, dtype=np.float64).reshape(-1)
        if self.t_s.shape != self.speed_mps.shape:
            raise ReaderError(f"reader bug: t_s has {self.t_s.size} samples but speed_mps has "
                              f"{self.speed_mps.size}", n_t=int(self.t_s.size), n_v=int(self.speed_mps.size))
        clean: dict[str, npt.NDArray[np.float64]] = {}
        for k, v in self.extras.items():
            if k not in EXTRA_KEYS:
                raise ReaderError(f"reader bug: unknown extra channel {k!r}; use one of {sorted(EXTRA_KEYS)}",
                                  key=k)
            arr = np.asarray(v, dtype=np.float64).reshape(-1)
            if arr.shape != self.t_s.shape:
                raise ReaderError(f"reader bug: extra {k!r} has {arr.size} samples, t_s has {self.t_s.size}",
                                  key=k)
            clean[k] = arr
        self.extras = clean

    def __len__(self) -> int:
        return int(self.t_s.size)


def median_rate_hz(t_s: npt.ArrayLike) -> float | None:
    """Median sample rate of a time vector (ignoring repeated stamps). [Hz]

    The value of ``1 / np.median(np.diff(np.sort(t))[> 0])``, computed without the sort when the
    stamps are in order (the usual case) and without ``np.median``'s generic overhead: when most
    steps are the nominal one, the middle order statistic is found by counting; else by one
    partition."""
    t = np.asarray(t_s, dtype=float)
    d = np.diff(t)
    if not (d >= 0).all():
        d = np.diff(np.sort(t))
    d = d[d > 0]
    if d.size == 0:
        return None
    n, k = d.size, d.size // 2
    m = d[k]  # the usual case: most steps are one nominal step, and the median is that step
    below, equal = np.count_nonzero(d < m), np.count_nonzero(d == m)
    if below <= (k if n % 2 else k - 1) and k < below + equal:  # the middle order statistic(s) == m
        return float(1.0 / m)
    if n % 2:  # else np.median by partition (same value)
        med = np.partition(d, k)[k]
    else:
        part = np.partition(d, (k - 1, k))
        med = np.mean(part[k - 1:k + 1])
    return float(1.0 / med)


def interp_onto(t_dst: npt.NDArray[np.float64], t_src: npt.NDArray[np.float64],
                v_src: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """Linear interpolation of an extra signal (t_src, v_src) onto the speed times ``t_dst``.

    Non-finite samples are ignored, the source is sorted by time, and times outside the source's
    span get NaN (no extrapolation).
    """
    ok = np.isfinite(t_src) & np.isfinite(v_src)
    if not ok.any():
        return np.full(np.shape(t_dst), np.nan)
    order = np.argsort(t_src[ok], kind="stable")
    ts, vs = t_src[ok][order], v_src[ok][order]
    return np.interp(t_dst, ts, vs, left=np.nan, right=np.nan)
