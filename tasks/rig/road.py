"""The road a rig run drives: the cycle's grade or the rig file's, and its lookup by distance.

Which road (:func:`resolve_road`, called by :func:`tasks.rig.base.drive`, so by ``equicycle rig
run``, the stage's Prefect task and the order flow alike):

=====================================  =====================================  ===================
cycle                                  rig file ``road``                      the run drives
=====================================  =====================================  ===================
flat (no ``grade_frac``, or all zero)  anything                               the rig file's road
                                                                              (as before: flat by
                                                                              default)
with a grade                           flat (``grade: 0``, no profile)        the cycle's road
                                                                              profile
with a grade                           the same profile as the cycle's        the cycle's road
                                                                              profile
with a grade                           a constant grade ≠ 0 or another        **error** (which
                                       profile                                road?), nothing run
with a grade, ``cycle_grade=False``    anything                               the rig file's road
(``rig run --no-cycle-grade``)
=====================================  =====================================  ===================

A conflict is an error rather than a silent precedence: a test engineer who loads a hilly
cycle *and* a rig file with a road means one of them, and driving the other would give a
plausible but wrong fuel figure.

The cycle's road is :meth:`tasks.cycles.Cycle.road_profile`: the grade of every sample at the
reference's travelled distance at the end of that sample (x_k = Σ_{j≤k} v_j Δt), whether the
cycle's grade is by time or by distance; the rig runs it in **road-profile mode** (paper A's
chassis dyno takes its grade from an elevation map by distance): at every step it applies the
grade at the distance *it* has travelled, linear between the profile's points and held beyond
its ends, as a dyno's road-profile table. (The transformation's :func:`tasks.grade.road_function`
is a smooth cubic B-spline through the same points, needed by its NLP; it departs from the
straight lines only near the profile's corners.) Samples at the same distance (standing still)
give one point, the first. A vehicle that falls behind the reference meets the hill later, as
on the road.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from equicycle.errors import InputError
from tasks.cycles import Cycle
from tasks.grade import is_flat, sin_theta
from tasks.rig.params import RigParams


@dataclass(frozen=True)
class Road:
    """What a run drives: ``mode`` ``flat`` / ``constant`` / ``profile``, ``source`` ``cycle`` /
    ``rig`` (the rig file) / None (flat), and the number of profile points."""

    mode: str
    source: str | None
    points: int = 0

    def to_dict(self) -> dict[str, Any]:
        return {"mode": self.mode, "source": self.source, "points": self.points}


def road_of(params: RigParams, source: str | None = "rig") -> Road:
    """The road ``params.road`` describes."""
    r = params.road
    if r.grade_profile is not None:
        return Road("profile", source, len(r.grade_profile))
    if r.grade != 0.0:
        return Road("constant", source)
    return Road("flat", None)


def cycle_road_profile(cycle: Cycle) -> tuple[list[float], list[float]]:
    """The cycle's road profile with strictly increasing distances (the first of equal ones). [m], [-]"""
    d, g = cycle.road_profile()
    keep = np.concatenate([[True], np.diff(d) > 0.0])
    return d[keep].tolist(), np.asarray(g, dtype=float)[keep].tolist()


def resolve_road(cycle: Cycle, params: RigParams, cycle_grade: bool = True) -> tuple[RigParams, Road]:
    """The rig parameters to run ``cycle`` with (its road profile in ``road``) and the :class:`Road`.

    See the module docstring for the rules; a conflict is an :class:`~equicycle.errors.InputError`."""
    if not cycle_grade or is_flat(cycle.grade_frac):
        return params, road_of(params)
    d, g = cycle_road_profile(cycle)
    r = params.road
    explicit = r.grade_profile is not None or r.grade != 0.0
    if explicit:
        same = (r.grade == 0.0 and r.grade_profile is not None and list(r.grade_profile_distance_m) == d
                and list(r.grade_profile) == g)
        if not same:
            given = (f"a road profile of {len(r.grade_profile)} points" if r.grade_profile is not None
                     else f"a constant grade of {r.grade:g}")
            raise InputError(f"{cycle.name}: the cycle carries a road grade and the rig parameters give {given} "
                             f"(road.grade / road.grade_profile): which road? Drive the cycle's grade with a rig "
                             f"file without a road (road.grade 0, no grade_profile), or the rig file's road "
                             f"without the cycle's grade (--no-cycle-grade)", where=cycle.name)
    return (params.with_(road={"grade": 0.0, "grade_profile_distance_m": d, "grade_profile": g}),
            Road("profile", "cycle", len(d)))


def grade_along(params: RigParams, x_m: Any) -> np.ndarray:
    """The grade ``params.road`` puts under distances ``x_m`` (what the simulated rig applies). [-]"""
    r = params.road
    x = np.asarray(x_m, dtype=float)
    if r.grade_profile is None:
        return np.full(x.shape, float(r.grade))
    return np.interp(x, np.asarray(r.grade_profile_distance_m, dtype=float), np.asarray(r.grade_profile, dtype=float))


def feed_forward_grade_n(params: RigParams, mass_kg: float, g_mps2: float, ref_mps: Any, h_s: float) -> list[float]:
    """m g sin θ at the reference's position at every control step (the driver's feed-forward). [N]

    The reference position advances as the rig integrates its own: x_0 = 0, x_{k+1} = x_k + v_ref,k+1 h."""
    v = np.asarray(ref_mps, dtype=float)
    x = np.concatenate([[0.0], np.cumsum(v[1:] * h_s)])
    return (mass_kg * g_mps2 * sin_theta(grade_along(params, x))).tolist()


def elevation_from_trace(distance_m: Any, grade: Any) -> np.ndarray:
    """Elevation of every stored sample relative to the start, Σ Δx (sin θ_{i−1} + sin θ_i)/2. [m]"""
    x = np.asarray(distance_m, dtype=float)
    s = sin_theta(np.asarray(grade, dtype=float))
    if x.size == 0:
        return np.zeros(0)
    dz = np.diff(x) * 0.5 * (s[1:] + s[:-1])
    return np.concatenate([[0.0], np.cumsum(dz)])


def road_statistics(distance_m: Any, grade: Any) -> dict[str, float | None]:
    """Elevation gain and loss [m], final elevation [m], max/min grade [-] of a driven trace."""
    z = elevation_from_trace(distance_m, grade)
    g = np.asarray(grade, dtype=float)
    if z.size == 0:
        return {"elevation_gain_m": 0.0, "elevation_loss_m": 0.0, "elevation_end_m": 0.0, "max_grade": None,
                "min_grade": None}
    dz = np.diff(z)
    return {"elevation_gain_m": float(np.maximum(dz, 0.0).sum()), "elevation_loss_m": float(np.maximum(-dz, 0.0).sum()),
            "elevation_end_m": float(z[-1]), "max_grade": float(g.max()), "min_grade": float(g.min())}


__all__ = ["Road", "cycle_road_profile", "elevation_from_trace", "feed_forward_grade_n", "grade_along", "resolve_road",
           "road_of", "road_statistics"]
