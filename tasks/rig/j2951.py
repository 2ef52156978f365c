"""Drive-quality metrics of a rig run: SAE J2951 and the trace tolerance band's excursions.

SAE J2951 (Drive Quality Evaluation for Chassis Dynamometer Testing), computed at 10 Hz from
the target (reference) speed v_t and the driven speed v_d, each smoothed by two passes of a
centred 5-point moving average and set to 0 at or below 0.03 m/s::

    a_i   = (v_{i+1} − v_{i−1}) / (2 Δt)           d_i = v_i Δt
    F_i   = F_res(v_i) + M_e a_i,   M_e = 1.015 m    (road load of the vehicle: physical or F0…F4)
    CE    = Σ max(F_i, 0) d_i                        cycle energy [J]
    ER    = (CE_d − CE_t)/CE_t · 100 %               DR = (D_d − D_t)/D_t · 100 %
    EER   = (1 − (D_d/CE_d)/(D_t/CE_t)) · 100 %
    ASC   = Σ |a_i| Δt;   ASCR = (ASC_d − ASC_t)/ASC_t · 100 %
    IW    = Σ_{M_e a_i > 0} M_e a_i d_i;   IWR = (IW_d − IW_t)/IW_t · 100 %
    RMSSE = sqrt(mean((v_d − v_t)²))   (reported in km/h; J2951 quotes mph)

Tolerance band: :mod:`tasks.rig.trace_band` (the one band setting and counter; UNECE ±2 km/h
within ±1 s by default, EPA ±2 mph within ±1 s); :func:`tolerance_violations` counts with it.

References: SAE J2951 (2011-11, rev. 2014-01); METHOD §9.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from equicycle.errors import InputError
from equicycle.units import KMH_PER_MPS, MPH  # noqa: F401  (MPH: re-exported for callers)
from tasks.rig.trace_band import TraceBand, trace_band
from tasks.vehicle import Vehicle, resistance_n

FloatArray = npt.NDArray[np.float64]
J2951_DT_S = 0.1
#: the unit of each J2951 metric as reported (``rig run --json`` prints it as ``j2951_units``)
J2951_UNITS = {"er": "%", "dr": "%", "eer": "%", "ascr": "%", "iwr": "%", "rmsse_kmh": "km/h"}
#: speeds at or below this are 0 in J2951 [m/s]
J2951_ZERO_MPS = 0.03


def _smooth(v: FloatArray) -> FloatArray:
    """Two passes of the centred 5-point moving average (edges, 2 samples each side, set to 0)."""
    out = v
    for _ in range(2):
        s = np.zeros_like(out)
        if out.size >= 5:
            s[2:-2] = np.convolve(out, np.full(5, 0.2), mode="valid")
        out = s
    return out


def _resample(t_s: FloatArray, v: FloatArray, dt: float) -> FloatArray:
    grid = np.arange(t_s[0], t_s[-1] + 1e-9, dt)
    return np.interp(grid, t_s, v)


def j2951(vehicle: Vehicle, t_s: npt.ArrayLike, target_mps: npt.ArrayLike, driven_mps: npt.ArrayLike,
          inertia_factor: float = 1.015) -> dict[str, float]:
    """SAE J2951 metrics of a driven vs target trace (any uniform rate; resampled to 10 Hz).

    Returns ``er``, ``dr``, ``eer``, ``ascr``, ``iwr`` [%], ``rmsse_kmh`` [km/h] and the parts
    (cycle energies [J], distances [m], ASC [m/s], inertial work [J]).
    """
    t = np.asarray(t_s, dtype=float)
    vt = np.asarray(target_mps, dtype=float)
    vd = np.asarray(driven_mps, dtype=float)
    if not (t.shape == vt.shape == vd.shape) or t.size < 10:
        raise InputError(f"J2951: time, target and driven speed need the same length ≥ 10 samples "
                         f"(got {t.size}, {vt.size}, {vd.size})")
    if abs(np.median(np.diff(t)) - J2951_DT_S) > 1e-9 or np.ptp(np.diff(t)) > 1e-9:
        vt, vd = _resample(t, vt, J2951_DT_S), _resample(t, vd, J2951_DT_S)
    dt = J2951_DT_S
    parts: dict[str, float] = {}
    for tag, v in (("t", vt), ("d", vd)):
        v = _smooth(v)
        v[v <= J2951_ZERO_MPS] = 0.0
        a = np.zeros_like(v)
        a[1:-1] = (v[2:] - v[:-2]) / (2 * dt)
        dist = v * dt
        dist[0] = 0.0
        f_i = inertia_factor * vehicle.mass_kg * a
        f_eng = np.maximum(resistance_n(vehicle, v) + f_i, 0.0)
        parts[f"ce_{tag}_j"] = float(np.sum(f_eng * dist))
        parts[f"dist_{tag}_m"] = float(dist.sum())
        parts[f"asc_{tag}_mps"] = float(np.abs(a).sum() * dt)
        parts[f"iw_{tag}_j"] = float(np.sum(np.where(f_i > 0, f_i * dist, 0.0)))
        parts[f"v_{tag}"] = v  # type: ignore[assignment]
    v_t, v_d = parts.pop("v_t"), parts.pop("v_d")  # type: ignore[misc]

    def rating(d: float, t_: float) -> float:
        return (d - t_) / t_ * 100.0 if t_ != 0 else float("nan")

    er = rating(parts["ce_d_j"], parts["ce_t_j"])
    dr = rating(parts["dist_d_m"], parts["dist_t_m"])
    eer = (1.0 - (1.0 + dr / 100.0) / (1.0 + er / 100.0)) * 100.0
    return {"er": er, "dr": dr, "eer": eer, "ascr": rating(parts["asc_d_mps"], parts["asc_t_mps"]),
            "iwr": rating(parts["iw_d_j"], parts["iw_t_j"]),
            "rmsse_kmh": float(np.sqrt(np.mean((v_d - v_t) ** 2)) * KMH_PER_MPS), **parts}


def tolerance_violations(t_s: npt.ArrayLike, target_mps: npt.ArrayLike, driven_mps: npt.ArrayLike,
                         band: str | TraceBand | None = None) -> list[dict[str, Any]]:
    """Excursions of the driven speed outside the trace tolerance band ``band``
    (:func:`tasks.rig.trace_band.trace_band`: None is the one setting, ``$EQUICYCLE_TRACE_TOLERANCE``
    or UNECE ±2 km/h within ±1 s); one entry per contiguous excursion (:meth:`TraceBand.excursions`)."""
    return trace_band(band).excursions(t_s, target_mps, driven_mps)
