"""Cycle quality: drivability, change against an input, and realism against a fleet (issue 33).

Equivalence (α, β, γ, …) says a cycle excites the vehicle like another; it does not say the cycle
is worth driving. These figures say that, the same way for every cycle the product writes (order
reports, ``transform --json``, the reproduce page, ``measures --quality``). One module, used
everywhere; each figure is pinned by a hand-worked test (``tests/test_quality.py``).

With samples v_k [m/s] at Δt, x_tot = Σ v_k Δt [m], the backward acceleration
a_k = (v_k − v_{k−1})/Δt (a_0 = 0) and the jerk j_k = (v_{k+1} − 2 v_k + v_{k−1})/Δt²::

    Drivability
      jerk_sq_per_km      Σ_k (Δ²v_k)² / (x_tot / 1000 m)      [(m/s)²/km]   (‖Δ²v‖² per km; paper D's cost)
      jerk_rms_mps3       sqrt(mean_k j_k²)                        [m/s³]
      jerk_peak_mps3      max_k |j_k|                              [m/s³]
      accel_peak_mps2     max_k a_k                                [m/s²]
      decel_peak_mps2     −min_k a_k                               [m/s²]
      amax_share          #{k ≥ 1: a_k ≥ a_max(v_{k−1}) − 0.01 m/s²} / (n − 1)   [-]  (METHOD §5's a_max)
      sign_changes_per_km #{sign flips of a, deadband |a| ≤ 0.1 m/s²} / (x_tot / 1000 m)   [1/km]
      rpa_mps2            Σ_k v_k a_k⁺ Δt / x_tot                   [m/s²]   (relative positive acceleration, RDE)
    Change (a cycle ṽ against its input v, same grid)
      dv_rms_kmh, dv_max_kmh   sqrt(mean (ṽ − v)²), max |ṽ − v|   [km/h]
      raised / lowered         samples with ṽ − v > +0.01 km/h / < −0.01 km/h, per mode of the input
      braking_dv_max_kmh       max |ṽ − v| over the input's braking samples   [km/h]
      dx_tot_km, dmean_pos_speed_kmh, jerk_ratio (‖Δ²ṽ‖² / ‖Δ²v‖², < 1 is smoother)
    Realism (against a category's chain, :class:`FleetReference`; states on the chain's speed grid)
      unseen_state_share       share of the cycle's states (speed bin, next speed bin) = (v, a) the fleet never visited
      unseen_transition_share  share of its state-to-state transitions (speed-bin triples) the chain never made
      safd_hellinger           H(p, q) = sqrt(1 − Σ_b sqrt(p_b q_b)) of the speed–acceleration frequency
                               distributions on 5 km/h × 0.5 m/s² bins   [-, 0 = same, 1 = disjoint]
      peak_speed_kmh vs fleet_p99_speed_kmh   the cycle's top speed against the fleet's 99th percentile

A cycle generated from the chain is 100 % in support by construction; what a transformation does
to that is what these figures show.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from equicycle.units import KMH_PER_MPS
from tasks.vehicle import BRAKING, COASTING, IDLE, MODE_NAMES, TRACTION, Vehicle, a_max_mps2, modes

FloatArray = npt.NDArray[np.float64]

#: a step is "at a_max" within this of it [m/s²]
AMAX_TOL_MPS2 = 0.01
#: |a| at or below this has no sign in the sign-change count [m/s²]
SIGN_DEADBAND_MPS2 = 0.1
#: a sample counts as raised / lowered beyond this change [km/h]
CHANGE_TOL_KMH = 0.01
#: SAFD bins: speed [km/h] and acceleration [m/s²]
SAFD_SPEED_BIN_KMH = 5.0
SAFD_ACCEL_BIN_MPS2 = 0.5
#: the figures, in the order every table prints them: key → (label, unit, digits)
DRIVABILITY = {"jerk_sq_per_km": ("‖Δ²v‖² per km", "(m/s)²/km", 2), "jerk_rms_mps3": ("RMS jerk", "m/s³", 3),
               "jerk_peak_mps3": ("peak |jerk|", "m/s³", 2), "accel_peak_mps2": ("peak acceleration", "m/s²", 2),
               "decel_peak_mps2": ("peak deceleration", "m/s²", 2), "amax_share": ("share at a_max", "%", 1),
               "sign_changes_per_km": ("accel. sign changes per km", "1/km", 2), "rpa_mps2": ("RPA", "m/s²", 3),
               "peak_speed_kmh": ("peak speed", "km/h", 1), "distance_km": ("distance", "km", 3),
               "mean_pos_speed_kmh": ("mean positive speed", "km/h", 2)}
REALISM = {"unseen_state_share": ("states the fleet never visited", "%", 1),
           "unseen_transition_share": ("transitions the fleet never made", "%", 1),
           "safd_hellinger": ("SAFD Hellinger distance to the fleet", "-", 3),
           "fleet_p99_speed_kmh": ("fleet's 99th-percentile speed", "km/h", 1)}


def _accel(v: FloatArray, dt: float) -> FloatArray:
    a = np.zeros_like(v)
    a[1:] = np.diff(v) / dt
    return a


def sign_changes(a: FloatArray, deadband: float = SIGN_DEADBAND_MPS2) -> int:
    """Flips between accelerating (a > deadband) and decelerating (a < −deadband); cruising in between is skipped."""
    s = np.where(a > deadband, 1, np.where(a < -deadband, -1, 0))
    s = s[s != 0]
    return int(np.count_nonzero(s[1:] != s[:-1])) if s.size > 1 else 0


def drivability(v: npt.ArrayLike, dt: float = 1.0) -> dict[str, float]:
    """The drivability figures of one trace (module docstring); SI except where the key says km/h or km."""
    v = np.asarray(v, dtype=float)
    x_km = float(v.sum() * dt / 1000.0)
    a = _accel(v, dt)
    d2 = v[2:] - 2 * v[1:-1] + v[:-2]
    j = d2 / dt**2
    at_max = a[1:] >= a_max_mps2(v[:-1]) - AMAX_TOL_MPS2
    moving = v > 0
    per_km = (lambda x: x / x_km) if x_km > 0 else (lambda x: float("nan"))
    return {"jerk_sq_per_km": per_km(float(d2 @ d2)), "jerk_rms_mps3": float(np.sqrt(np.mean(j**2))) if j.size else 0.0,
            "jerk_peak_mps3": float(np.abs(j).max()) if j.size else 0.0, "accel_peak_mps2": float(a.max()),
            "decel_peak_mps2": float(-a.min()), "amax_share": float(at_max.mean()) if at_max.size else 0.0,
            "sign_changes_per_km": per_km(float(sign_changes(a))),
            "rpa_mps2": float(np.sum(v * np.maximum(a, 0.0)) * dt / (x_km * 1000.0)) if x_km > 0 else float("nan"),
            "peak_speed_kmh": float(v.max() * KMH_PER_MPS), "distance_km": x_km,
            "mean_pos_speed_kmh": float(v[moving].mean() * KMH_PER_MPS) if moving.any() else 0.0}


def change(veh: Vehicle, v_in: npt.ArrayLike, v_out: npt.ArrayLike, dt: float = 1.0,
           grade: Any = None) -> dict[str, Any]:
    """How ``v_out`` differs from its input ``v_in`` (same grid); counts per mode of the input."""
    v0, v1 = np.asarray(v_in, dtype=float), np.asarray(v_out, dtype=float)
    if v0.shape != v1.shape:
        return {"comparable": False, "why": f"{v0.size} input samples, {v1.size} output samples"}
    d_kmh = (v1 - v0) * KMH_PER_MPS
    md = modes(veh, v0, dt, grade=grade)
    per_mode = {}
    for code in (TRACTION, COASTING, BRAKING, IDLE):
        sel = md == code
        per_mode[MODE_NAMES[code]] = {"samples": int(sel.sum()), "raised": int((d_kmh[sel] > CHANGE_TOL_KMH).sum()),
                                      "lowered": int((d_kmh[sel] < -CHANGE_TOL_KMH).sum()),
                                      "mean_change_kmh": float(d_kmh[sel].mean()) if sel.any() else 0.0}
    q0, q1 = drivability(v0, dt), drivability(v1, dt)
    brk = md == BRAKING
    j0 = q0["jerk_sq_per_km"] * q0["distance_km"]
    return {"comparable": True, "dv_rms_kmh": float(np.sqrt(np.mean(d_kmh**2))),
            "dv_max_kmh": float(np.abs(d_kmh).max()), "per_mode": per_mode,
            "braking_dv_max_kmh": float(np.abs(d_kmh[brk]).max()) if brk.any() else 0.0,
            "dx_tot_km": q1["distance_km"] - q0["distance_km"],
            "dmean_pos_speed_kmh": q1["mean_pos_speed_kmh"] - q0["mean_pos_speed_kmh"],
            "jerk_ratio": (q1["jerk_sq_per_km"] * q1["distance_km"]) / j0 if j0 > 0 else float("nan")}


def weighted_percentile(x: npt.ArrayLike, w: npt.ArrayLike, q: float) -> float:
    """The smallest x whose cumulative weight reaches q (0 < q < 1) of the total."""
    x, w = np.asarray(x, dtype=float), np.asarray(w, dtype=float)
    order = np.argsort(x, kind="stable")
    c = np.cumsum(w[order])
    k = int(np.searchsorted(c, q * c[-1], side="left"))
    return float(x[order][min(k, x.size - 1)])


def fleet_drivability(drives: Iterable[npt.ArrayLike], dt: float = 1.0) -> dict[str, float] | None:
    """The fleet column of the drivability figures: per figure, the distance-weighted median over the
    drives (each drive weighs its kilometres, so a fleet of many short hops and a few long drives is
    compared with a cycle by where its kilometres are driven, not by its count of hops); ``drives`` and
    ``total_distance_km`` give how many drives and kilometres it stands on. None without a moving drive."""
    figs = [drivability(d, dt) for d in drives if np.asarray(d).size > 2 and np.asarray(d).sum() > 0]
    if not figs:
        return None
    w = np.array([f["distance_km"] for f in figs])
    med = {k: weighted_percentile([f[k] for f in figs], w, 0.5) for k in figs[0]}
    med["drives"] = float(len(figs))
    med["total_distance_km"] = float(w.sum())
    return med


@dataclass(frozen=True)
class FleetReference:
    """What a category's fleet did, on its chain's speed grid (built from a TPM by
    :func:`tasks.markov.quality_ref.fleet_reference`).

    A sample's *state* is its speed bin and the next sample's, (i_k, i_{k+1}) with i = ⌊v / w + ½⌋: the
    speed and the acceleration (i_{k+1} − i_k) w / Δt on the chain's speed grid. A *transition* is two
    consecutive states, the speed-bin triple (i_{k−1}, i_k, i_{k+1}). The fleet's states are the speed
    pairs of the chain's observed transitions, its transitions the triples of the chain's two-step paths,
    so a cycle played back from the chain is 100 % in support by construction.

    Parameters
    ----------
    name : the category (or chain) it stands for.
    speed_bin_mps : the chain's speed bin w. [m/s]
    n_speed : speed bins of the grid.
    pairs : sorted codes i · n_speed + i′ of the fleet's states.
    triples : sorted codes (i · n_speed + i′) · n_speed + i″ of its transitions.
    safd : the fleet's SAFD on the coarse bins, as {(speed bin, accel bin): share}.
    p99_speed_mps : the 99th percentile of the fleet's sample speeds. [m/s]
    drivability : the category's drives' drivability figures (:func:`fleet_drivability`), when known.
    """

    name: str
    speed_bin_mps: float
    n_speed: int
    pairs: npt.NDArray[np.int64]
    triples: npt.NDArray[np.int64]
    safd: dict[tuple[int, int], float]
    p99_speed_mps: float
    drivability: dict[str, float] | None = None

    def speed_bins(self, v: npt.ArrayLike) -> npt.NDArray[np.int64]:
        """Speed bins of a trace on the chain's grid; −1 above it."""
        i = np.floor(np.asarray(v, dtype=float) / self.speed_bin_mps + 0.5).astype(np.int64)
        return np.where((i >= 0) & (i < self.n_speed), i, -1)


def safd(v_mps: FloatArray, a_mps2: FloatArray, weights: FloatArray | None = None) -> dict[tuple[int, int], float]:
    """Speed–acceleration frequency distribution on 5 km/h × 0.5 m/s² bins (nearest-bin rounding), as shares."""
    i = np.floor(np.asarray(v_mps) * KMH_PER_MPS / SAFD_SPEED_BIN_KMH + 0.5).astype(np.int64)
    j = np.floor(np.asarray(a_mps2) / SAFD_ACCEL_BIN_MPS2 + 0.5).astype(np.int64)
    w = np.ones(i.size) if weights is None else np.asarray(weights, dtype=float)
    keys, inv = np.unique(np.stack([i, j], axis=1), axis=0, return_inverse=True)
    tot = np.bincount(inv.reshape(-1), weights=w, minlength=len(keys))
    s = tot.sum()
    return {(int(k[0]), int(k[1])): float(t / s) for k, t in zip(keys, tot) if t > 0}


def hellinger_histograms(p: npt.ArrayLike, q: npt.ArrayLike) -> float:
    """Hellinger distance sqrt(½ Σ_b (√p_b − √q_b)²) between two normalised histograms on the same bins
    (0 equal, 1 disjoint); for normalised p, q it is sqrt(1 − Σ_b sqrt(p_b q_b)). [-]"""
    p, q = np.asarray(p, dtype=float), np.asarray(q, dtype=float)
    return float(np.sqrt(0.5 * np.sum((np.sqrt(p) - np.sqrt(q)) ** 2)))


def hellinger(p: dict[Any, float], q: dict[Any, float]) -> float:
    """:func:`hellinger_histograms` of two distributions given as {bin: share}, on the union of their bins. [-]"""
    keys = list(p.keys() | q.keys())
    return hellinger_histograms([p.get(k, 0.0) for k in keys], [q.get(k, 0.0) for k in keys])


def safd_hellinger(ref: FleetReference, traces: Sequence[npt.ArrayLike], dt: float = 1.0) -> float:
    """Hellinger distance of the SAFD of ``traces`` (speed [m/s], pooled sample by sample) to the fleet's:
    each sample's acceleration is the forward difference to the next, the last sample's 0. The one
    definition of the figure: a cycle's realism and the order report's pooled distances both use it. [-]"""
    vs, as_ = [], []
    for v in traces:
        v = np.asarray(v, dtype=float)
        a = np.zeros_like(v)
        a[:-1] = np.diff(v) / dt
        vs.append(v)
        as_.append(a)
    if not vs or not sum(x.size for x in vs):
        return float("nan")
    return hellinger(safd(np.concatenate(vs), np.concatenate(as_)), ref.safd)


def realism(ref: FleetReference, v: npt.ArrayLike, dt: float = 1.0) -> dict[str, float]:
    """The realism figures of one trace against a fleet (module docstring, :class:`FleetReference`)."""
    v = np.asarray(v, dtype=float)
    i = ref.speed_bins(v)
    n = ref.n_speed
    ok = i >= 0
    pair_ok = ok[:-1] & ok[1:]
    pairs = i[:-1] * n + i[1:]
    seen = pair_ok & np.isin(pairs, ref.pairs)
    tri_ok = pair_ok[:-1] & ok[2:]
    tri = (i[:-2] * n + i[1:-1]) * n + i[2:]
    tseen = tri_ok & np.isin(tri, ref.triples)
    return {"unseen_state_share": float(1.0 - seen.mean()) if seen.size else 0.0,
            "unseen_transition_share": float(1.0 - tseen.mean()) if tseen.size else 0.0,
            "safd_hellinger": safd_hellinger(ref, [v], dt),
            "peak_speed_kmh": float(v.max() * KMH_PER_MPS), "fleet_p99_speed_kmh": float(ref.p99_speed_mps * KMH_PER_MPS),
            "above_fleet_p99": bool(v.max() > ref.p99_speed_mps)}


def quality(veh: Vehicle, v: npt.ArrayLike, dt: float = 1.0, v_input: npt.ArrayLike | None = None,
            ref: FleetReference | None = None, grade: Any = None) -> dict[str, Any]:
    """The quality section of one cycle: its drivability, its input's and the fleet's beside it,
    its change against the input, and its realism (and the input's) against the fleet."""
    out: dict[str, Any] = {"drivability": drivability(v, dt)}
    if v_input is not None:
        out["input_drivability"] = drivability(v_input, dt)
        out["change"] = change(veh, v_input, v, dt, grade=grade)
    if ref is not None:
        out["fleet"] = ref.name
        out["fleet_drivability"] = ref.drivability
        out["realism"] = realism(ref, v, dt)
        if v_input is not None:
            out["input_realism"] = realism(ref, v_input, dt)
    return out


def _fmt(x: Any, unit: str, digits: int) -> str:
    if x is None or (isinstance(x, float) and not np.isfinite(x)):
        return "—"
    return f"{100 * x:.{digits}f}" if unit == "%" else f"{x:.{digits}f}"


def quality_rows(q: dict[str, Any]) -> list[dict[str, str]]:
    """The quality section as table rows (figure, unit, this cycle, its input, the fleet): the one
    layout the CLI, the order report and the reproduce page print."""
    d, d_in, d_fl = q["drivability"], q.get("input_drivability") or {}, q.get("fleet_drivability") or {}
    rows = [{"figure": label, "unit": unit, "cycle": _fmt(d.get(k), unit, dg), "input": _fmt(d_in.get(k), unit, dg),
             "fleet": _fmt(d_fl.get(k), unit, dg)} for k, (label, unit, dg) in DRIVABILITY.items()]
    r, r_in = q.get("realism"), q.get("input_realism") or {}
    if r:
        for k, (label, unit, dg) in REALISM.items():
            if k == "fleet_p99_speed_kmh":
                rows.append({"figure": label, "unit": unit, "cycle": "", "input": "", "fleet": _fmt(r[k], unit, dg)})
            else:
                rows.append({"figure": label, "unit": unit, "cycle": _fmt(r[k], unit, dg),
                             "input": _fmt(r_in.get(k), unit, dg), "fleet": "0.0" if unit == "%" else "0.000"})
    return rows


def change_summary(q: dict[str, Any]) -> str:
    """One line on the change against the input: RMS/max, raised/lowered per mode, distance, smoothness."""
    c = q.get("change")
    if not c or not c.get("comparable"):
        return ""
    pm = c["per_mode"]
    modes_txt = "; ".join(f"{m}: {pm[m]['raised']} raised, {pm[m]['lowered']} lowered of {pm[m]['samples']}"
                          for m in ("traction", "coasting", "braking") if pm[m]["samples"])
    return (f"change: RMS {c['dv_rms_kmh']:.2f} km/h, max {c['dv_max_kmh']:.2f} km/h; {modes_txt}; braking max "
            f"{c['braking_dv_max_kmh']:.2f} km/h; distance {c['dx_tot_km']:+.3f} km; mean positive speed "
            f"{c['dmean_pos_speed_kmh']:+.2f} km/h; ‖Δ²v‖² × {c['jerk_ratio']:.2f} of the input's")


#: the order's quality bounds: key → (figure path in the quality section, how it reads)
BOUNDS = {"max_unseen_transition_share": (("realism", "unseen_transition_share"),
                                          "share of transitions the fleet never made"),
          "max_peak_speed_kmh": (("drivability", "peak_speed_kmh"), "peak speed [km/h]"),
          "max_jerk_ratio": (("change", "jerk_ratio"), "‖Δ²v‖² over the candidate's")}


def check_bounds(q: dict[str, Any], bounds: dict[str, Any]) -> list[dict[str, Any]]:
    """Each set bound against the cycle's quality section: its limit, the value, and whether it held.

    ``max_peak_speed_kmh`` may be ``"fleet-p99"``: the fleet's 99th-percentile speed (needs the realism part)."""
    out = []
    for key, limit in bounds.items():
        if limit is None:
            continue
        if key not in BOUNDS:
            raise ValueError(f"unknown quality bound {key!r}; known: {sorted(BOUNDS)}")
        (part, fig), what = BOUNDS[key]
        if limit == "fleet-p99":
            limit = (q.get("realism") or {}).get("fleet_p99_speed_kmh")
        value = (q.get(part) or {}).get(fig)
        if value is None or limit is None:
            out.append({"bound": key, "what": what, "limit": limit, "value": value, "held": False,
                        "why": f"{what}: not measured (no {'fleet' if part == 'realism' or limit is None else part})"})
            continue
        held = bool(value <= float(limit) * (1 + 1e-9))
        out.append({"bound": key, "what": what, "limit": float(limit), "value": float(value), "held": held,
                    "why": f"{what} {value:.4g} {'≤' if held else '>'} {float(limit):.4g}"})
    return out
