"""The trace tolerance band: one setting, one counter, one name beside every count.

A driven speed trace v_d(t) stays inside the band of its reference v_t(t) when, at every sample,

.. math::

    \\min_{|τ - t| ≤ Δt_{tol}} v_t(τ) - Δv_{tol} \\;≤\\; v_d(t) \\;≤\\; \\max_{|τ - t| ≤ Δt_{tol}} v_t(τ) + Δv_{tol}

with the speed tolerance Δv_tol [m/s] and the time tolerance Δt_tol [s] of the band (the envelope of the
reference shifted by ±Δt_tol, widened by ±Δv_tol). The lower limit is clipped at 0 m/s. Each contiguous
stretch of samples outside the band is **one excursion**; the count of a run is the number of excursions.

Two bands (:data:`BANDS`), each with its source:

``unece``  ±2 km/h within ±1 s, UN ECE Regulation No. 83 (type I test, NEDC) — the default;
``epa``    ±2 mph within ±1 s, US 40 CFR 86.115-78(b)(1).

**One setting:** ``$EQUICYCLE_TRACE_TOLERANCE`` (``unece`` or ``epa``; unset: ``unece``), read by
:func:`trace_band`. ``rig run`` (text and ``--json``), the ``rig_runs`` column ``tolerance_violations``
(with ``tolerance_band`` beside it), the order report's rig section, the link study and the recuperation
study all count with :func:`excursions` in the band :func:`trace_band` returns, and print the band's
label (:attr:`TraceBand.label`) beside the count. docs/tolerance-band.md has the worked example.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy.ndimage import maximum_filter1d, minimum_filter1d

from equicycle.errors import InputError
from equicycle.units import KMH, KMH_PER_MPS, MPH

#: the environment variable that chooses the band everywhere
ENV = "EQUICYCLE_TRACE_TOLERANCE"
DEFAULT = "unece"


@dataclass(frozen=True)
class TraceBand:
    """A trace tolerance band.

    key : ``unece`` or ``epa``
    label : what is printed beside every count, e.g. ``UNECE ±2 km/h within ±1 s``
    speed_tol_mps : speed tolerance Δv_tol. [m/s]
    time_tol_s : time tolerance Δt_tol. [s]
    source : the regulation that gives it
    """

    key: str
    label: str
    speed_tol_mps: float
    time_tol_s: float
    source: str

    def limits(self, t_s: npt.ArrayLike, ref_mps: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) limit of the driven speed at each sample [m/s]; the lower one clipped at 0."""
        t = np.asarray(t_s, dtype=float)
        ref = np.asarray(ref_mps, dtype=float)
        dt = float(np.median(np.diff(t))) if t.size > 1 else 1.0
        w = int(round(self.time_tol_s / dt))
        upper = maximum_filter1d(ref, size=2 * w + 1, mode="nearest") + self.speed_tol_mps
        lower = minimum_filter1d(ref, size=2 * w + 1, mode="nearest") - self.speed_tol_mps
        return np.maximum(lower, 0.0), upper

    def excursions(self, t_s: npt.ArrayLike, ref_mps: npt.ArrayLike,
                   driven_mps: npt.ArrayLike) -> list[dict[str, Any]]:
        """The excursions outside the band, in time order: ``t_start_s``, ``t_end_s``, ``side``
        (above/below) and the largest excess ``max_excess_kmh`` [km/h]."""
        t = np.asarray(t_s, dtype=float)
        vd = np.asarray(driven_mps, dtype=float)
        if t.size < 2:
            return []
        lower, upper = self.limits(t, ref_mps)
        out: list[dict[str, Any]] = []
        for side, exc in (("above", vd - upper), ("below", lower - vd)):
            mask = exc > 1e-9
            if not mask.any():
                continue
            edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(np.int8), [0]])))
            for s, e in zip(edges[::2], edges[1::2]):
                out.append({"t_start_s": float(t[s]), "t_end_s": float(t[e - 1]), "side": side,
                            "max_excess_kmh": float(exc[s:e].max() * KMH_PER_MPS)})
        out.sort(key=lambda d: d["t_start_s"])
        return out

    def count(self, t_s: npt.ArrayLike, ref_mps: npt.ArrayLike, driven_mps: npt.ArrayLike) -> int:
        """The number of excursions (:meth:`excursions`)."""
        return len(self.excursions(t_s, ref_mps, driven_mps))

    def describe(self, n: int | None) -> str:
        """A count with the band's name beside it: ``3 excursions outside UNECE ±2 km/h within ±1 s``."""
        if n is None:
            return f"— (no valid run; band {self.label})"
        return f"{n} excursion{'' if n == 1 else 's'} outside {self.label}"

    def to_dict(self) -> dict[str, Any]:
        return {"key": self.key, "label": self.label, "speed_tol_mps": self.speed_tol_mps,
                "time_tol_s": self.time_tol_s, "source": self.source}


#: the bands, by key
BANDS: dict[str, TraceBand] = {
    "unece": TraceBand("unece", "UNECE ±2 km/h within ±1 s", 2.0 * KMH, 1.0,
                       "UN ECE Regulation No. 83 (type I test, NEDC): speed tolerance ±2 km/h, time tolerance ±1 s, "
                       "combined as the envelope of the reference"),
    "epa": TraceBand("epa", "EPA ±2 mph within ±1 s", 2.0 * MPH, 1.0,
                     "US 40 CFR 86.115-78(b)(1): upper limit 2 mph above the highest point of the trace within 1 s "
                     "of the given time, lower limit 2 mph below the lowest point within 1 s"),
}


def trace_band(name: str | TraceBand | None = None) -> TraceBand:
    """The band called ``name``; None: ``$EQUICYCLE_TRACE_TOLERANCE``, else :data:`DEFAULT` (``unece``)."""
    if isinstance(name, TraceBand):
        return name
    raw = name if name else (os.environ.get(ENV) or DEFAULT)
    key = raw.strip().lower()
    if key not in BANDS:
        where = "trace band" if name else f"${ENV}"
        raise InputError(f"{where} {raw!r}: unknown trace tolerance band; use one of {', '.join(BANDS)} "
                         f"({'; '.join(b.label for b in BANDS.values())})", where=where)
    return BANDS[key]


__all__ = ["BANDS", "DEFAULT", "ENV", "TraceBand", "trace_band"]
