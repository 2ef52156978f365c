"""Road grade: its force, the elevation statistics, road profiles by distance, grade from altitude.

Convention (used everywhere in equicycle)::

    grade_frac p = tan θ        rise over horizontal run; "6 %" is 0.06, downhill negative
    sin θ = p / √(1 + p²)
    F_grade = m g sin θ         joins the road load (tasks.vehicle.resistance_n)

``grade_frac[k]`` is the grade under sample k and acts on the step k−1 → k, as the mode and the
acceleration of sample k do. Over that step the car travels v_k Δt along the road and climbs
Δz_k = v_k Δt sin θ_k. Rolling resistance stays m g c_r (cos θ ≥ 0.998 for |p| ≤ 6 %: neglected, as in
the paper's road-load model), so with θ ≡ 0 every number is the flat one, bit for bit.

A grade is *by time* when it belongs to the samples (it moves with them when a cycle is changed) or
*by distance* when it belongs to the road (a profile p(x) over the travelled distance x, the
chassis dyno's road-profile mode, paper A): a changed trace then meets the grade of the place it has
reached, :func:`grade_at_distance` — a cubic B-spline through the profile's points, smooth so that
the transformation NLP can move the trace along it.

Altitude from GPS is noisy (σ of several metres, with jumps): :func:`grade_from_altitude` derives a
grade from it by distance, not by time, so standing still adds no slope.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

#: steeper than this is not a road (the steepest public streets reach ~0.35 over a few metres) [-]
MAX_PLAUSIBLE_GRADE = 0.30
#: RDE (EU 2017/1151 Annex IIIA, 4.5): a trip's cumulative positive elevation gain below this [m/100 km]
RDE_ELEVATION_GAIN_M_PER_100KM = 1200.0
#: the altitude → grade filter: bin width and slope window along the road [m]
ALTITUDE_BIN_M = 10.0
ALTITUDE_WINDOW_M = 200.0
#: a road profile of a single point is made a flat stretch of this length (tasks.grade.road_function) [m]
ROAD_KNOT_M = 10.0
#: trips shorter than this get no grade from altitude (a slope over less is noise) [m]
ALTITUDE_MIN_DISTANCE_M = 100.0


def is_symbolic(x: Any) -> bool:
    """True for a CasADi expression (a grade that the transformation NLP solves for)."""
    return hasattr(x, "sparsity")


def is_flat(grade: Any) -> bool:
    """True for no grade (``None``) or a numeric grade that is zero everywhere."""
    if is_symbolic(grade):
        return False
    return grade is None or not np.any(np.asarray(grade, dtype=float))


def sin_theta(grade: Any) -> Any:
    """sin θ of a grade p = tan θ (numbers, or a CasADi expression). [-]"""
    g = grade if is_symbolic(grade) else np.asarray(grade, dtype=float)
    return g / (1.0 + g * g) ** 0.5


def grade_force_n(mass_kg: float, g_mps2: float, grade: Any) -> Any:
    """F_grade = m g sin θ. [N]"""
    return mass_kg * g_mps2 * sin_theta(grade)


def elevation_m(v: npt.ArrayLike, dt: float, grade: npt.ArrayLike) -> FloatArray:
    """Elevation of every sample relative to the start, z_k = Σ_{j≤k} v_j Δt sin θ_j. [m]"""
    v = np.asarray(v, dtype=float)
    return np.cumsum(v * dt * sin_theta(grade), axis=-1)


def grade_statistics(v: npt.ArrayLike, dt: float, grade: npt.ArrayLike) -> dict[str, Any]:
    """Elevation gain and loss [m], gain per 100 km [m/100 km], distance-weighted mean, max and min grade.

    The gain is Σ max(Δz_k, 0) with Δz_k = v_k Δt sin θ_k (the RDE quantity, summed per step).
    """
    v = np.asarray(v, dtype=float)
    g = np.asarray(grade, dtype=float)
    dx = v * dt
    dz = dx * sin_theta(g)
    x = dx.sum(axis=-1)
    gain = np.where(dz > 0, dz, 0.0).sum(axis=-1)
    loss = -np.where(dz < 0, dz, 0.0).sum(axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        per100 = np.where(x > 0, gain / x * 1e5, 0.0)
        mean = np.where(x > 0, (g * dx).sum(axis=-1) / x, 0.0)
    return {"elevation_gain_m": gain, "elevation_loss_m": loss, "elevation_gain_m_per_100km": per100,
            "mean_grade": mean, "max_grade": g.max(axis=-1), "min_grade": g.min(axis=-1)}


def distance_m(v: npt.ArrayLike, dt: float) -> FloatArray:
    """Travelled distance at the end of every sample, x_k = Σ_{j≤k} v_j Δt. [m]"""
    return np.cumsum(np.asarray(v, dtype=float) * dt, axis=-1)


def road_function(profile_distance_m: npt.ArrayLike, profile_grade: npt.ArrayLike) -> Any:
    """The road's grade p(x) as a smooth function: the cubic B-spline (CasADi ``bspline``
    interpolant) through the profile's points, constant past its ends. Points at the same distance
    (a car standing still) count once, the first. One definition for the numbers
    (:func:`grade_at_distance`) and for the transformation NLP, which needs p(x) twice
    differentiable: with a piecewise-linear p(x) IPOPT stalls (1000 iterations, 10⁻⁴ residuals on a
    hilly NEDC), with this it converges in ~40. It passes through every point (to ~10⁻¹⁵), so a
    cycle's own ``grade_frac`` is its road's grade at its samples: measuring the samples and
    measuring on the road agree. Between points it may overshoot where the grade jumps (a ±4 %
    square wave reaches −7 %); real roads and the generated ones (:mod:`tasks.markov.road`) change
    grade gradually. Evaluate it with :func:`eval_road`.
    """
    import casadi as ca

    d = np.asarray(profile_distance_m, dtype=float)
    g = np.asarray(profile_grade, dtype=float)
    if d.size == 0 or d.shape != g.shape or np.any(np.diff(d) < 0):
        raise ValueError("a road profile needs as many grades as distances, the distances non-decreasing")
    keep = np.r_[True, np.diff(d) > 0]
    d, g = d[keep], g[keep]
    if d.size < 2:  # one place: a constant grade
        d, g = np.r_[d[0], d[0] + ROAD_KNOT_M], np.r_[g[0], g[0]]
    f = ca.interpolant("road", "bspline", [d.tolist()], g.tolist())
    return f, (float(d[0]), float(d[-1]))


def eval_road(road: Any, x: Any) -> Any:
    """p(x) of a :func:`road_function` at distances ``x`` (numbers, or a CasADi column), clamped to its range."""
    f, (lo, hi) = road
    if is_symbolic(x):
        import casadi as ca

        xc = ca.fmin(ca.fmax(x, lo), hi)
        return f.map(int(x.shape[0]))(xc.T).T
    xs = np.clip(np.asarray(x, dtype=float), lo, hi)
    flat = xs.reshape(-1)
    out = np.asarray(f.map(flat.size)(flat.reshape(1, -1))).reshape(-1) if flat.size else flat
    return out.reshape(xs.shape)


def grade_at_distance(profile_distance_m: npt.ArrayLike, profile_grade: npt.ArrayLike, x: npt.ArrayLike) -> FloatArray:
    """The road profile's grade at distances ``x`` (see :func:`road_function`). [-]"""
    return eval_road(road_function(profile_distance_m, profile_grade), x)


@dataclass
class AltitudeGrade:
    """Grade derived from altitude (:func:`grade_from_altitude`): per sample, with how it was made."""

    grade: FloatArray
    quality: dict[str, Any] = field(default_factory=dict)


def grade_from_altitude(x_m: npt.ArrayLike, altitude_m: npt.ArrayLike, window_m: float = ALTITUDE_WINDOW_M,
                        bin_m: float = ALTITUDE_BIN_M, max_grade: float = MAX_PLAUSIBLE_GRADE) -> AltitudeGrade:
    """Grade along the road from a noisy altitude trace, robust to GPS altitude noise.

    ``x_m`` is each sample's travelled distance (non-decreasing), ``altitude_m`` its altitude
    (NaN where unknown). The filter works on distance, not time:

    1. The altitudes are averaged in bins of ``bin_m`` of travelled distance (a car standing still
       puts all its samples in one bin: its noise averages out and adds no slope); empty bins are
       interpolated.
    2. A running median over 5 bins removes isolated jumps (GPS multipath).
    3. The grade of each bin is the least-squares slope of the altitude over ``window_m`` of road
       centred on it (shorter at the ends of the trip). Its noise is σ_b √(12 h / W³) for a bin
       noise σ_b, bin width h and window W: with one fix per 10 m bin and σ = 3 m, about 1.2 %. The
       slopes of neighbouring bins are correlated, but on gentle roads the noise still adds climbs
       that are not there: on the hilly sample fleet the derived elevation gain is 0.4–3.8 m/km
       above the noise-free one (tests/test_ingest_grade.py bounds it).
    4. Grades beyond ±``max_grade`` are clamped, and counted.

    The samples get the grade of their place by linear interpolation. Trips shorter than
    :data:`ALTITUDE_MIN_DISTANCE_M`, or with fewer than 2 known altitudes, get no grade (NaN): the
    caller stores them flat and says so.
    """
    x = np.asarray(x_m, dtype=float)
    z = np.asarray(altitude_m, dtype=float)
    known = np.isfinite(z) & np.isfinite(x)
    n = x.size
    quality: dict[str, Any] = {"source": "altitude", "window_m": window_m, "bin_m": bin_m}
    if known.sum() < 2 or (x[known].max() - x[known].min()) < ALTITUDE_MIN_DISTANCE_M:
        quality["reason"] = (f"fewer than 2 altitudes or under {ALTITUDE_MIN_DISTANCE_M:.0f} m of road with "
                             "altitude: no grade")
        return AltitudeGrade(np.full(n, np.nan), quality)
    xs, zs = x[known], z[known]
    edges0 = float(xs.min())
    nb = int(np.floor((xs.max() - edges0) / bin_m)) + 1
    b = np.minimum(((xs - edges0) / bin_m).astype(int), nb - 1)
    cnt = np.bincount(b, minlength=nb).astype(float)
    zsum = np.bincount(b, weights=zs, minlength=nb)
    centres = edges0 + (np.arange(nb) + 0.5) * bin_m
    have = cnt > 0
    zb = np.interp(centres, centres[have], zsum[have] / cnt[have])
    if nb >= 5:
        pad = np.pad(zb, 2, mode="edge")
        zb = np.median(np.lib.stride_tricks.sliding_window_view(pad, 5), axis=1)
    half = max(1, int(round(window_m / bin_m / 2)))
    slope = np.zeros(nb)
    for i in range(nb):
        lo, hi = max(0, i - half), min(nb, i + half + 1)
        xc = centres[lo:hi] - centres[lo:hi].mean()
        den = float((xc * xc).sum())
        slope[i] = float((xc * (zb[lo:hi] - zb[lo:hi].mean())).sum()) / den if den > 0 else 0.0
    # a slope dz/dx along the road is sin θ; the grade is tan θ
    s = np.clip(slope, -0.999, 0.999)
    g = s / np.sqrt(1.0 - s * s)
    clamped = np.abs(g) > max_grade
    g = np.clip(g, -max_grade, max_grade)
    resid = (zsum[have] / cnt[have]) - zb[have]
    quality.update({"clamped_share": float(clamped.mean()),
                    "altitude_noise_m": float(1.4826 * np.median(np.abs(resid - np.median(resid)))),
                    "altitude_known_share": float(known.mean())})
    return AltitudeGrade(np.interp(x, centres, g), quality)


__all__ = ["is_symbolic", "MAX_PLAUSIBLE_GRADE", "RDE_ELEVATION_GAIN_M_PER_100KM", "AltitudeGrade", "distance_m", "elevation_m",
           "eval_road", "grade_at_distance", "road_function", "ROAD_KNOT_M", "grade_force_n", "grade_from_altitude", "grade_statistics", "is_flat", "sin_theta"]
