"""Regulation rules on cycles and vehicles: phases' results, WLTC class, GTR 15 downscaling and the capped speed.

Sources (UN GTR No. 15, ECE/TRANS/180/Add.15 and its amendments, Annex 1; the numbers cross-checked
against JRC's implementation ``JRCSTU/wltp``, ``wltp/cycles/class*.py`` and ``wltp/downscale.py``):

**Class** (Annex 1 §2): the power-to-mass ratio PMR = P_rated / m [W/kg]. Class 1: PMR ≤ 22;
class 2: 22 < PMR ≤ 34; class 3: PMR > 34, split by the vehicle's maximum speed v_max into 3a
(v_max < 120 km/h) and 3b (v_max ≥ 120 km/h). Vehicles tested under Annex 8 (electrified: HEV,
PHEV, BEV) are class 3. m here is the vehicle model's mass (the test mass of the presets; the GTR
names the mass in running order — a difference of the driver and payload, stated in the output).

**Downscaling** (Annex 1 §8): for the class's critical second t_p (class 1: 764 s, 61.4 km/h,
0.22 m/s²; class 2: 1574 s, 109.9 km/h, 0.36 m/s²; class 3: 1566 s, 111.9 km/h, 0.50 m/s², from
the catalogue's ``downscale.p_max_values``)::

    P_req = (F_road(v) + 1.03 m a) v           [W]   (GTR: ((f0 v + f1 v² + f2 v³) + 1.03 TM v a)/3600 kW)
    r_max = P_req / P_rated                    [-]
    f_dsc = a1 r_max + b1   if r_max ≥ r0, else 0; rounded to 3 decimals; no downscaling if f_dsc ≤ 0.010

with (r0, a1, b1) of :data:`DOWNSCALE_COEFFS`. Over the class's downscaling period
(t_start, t_mid, t_end) (catalogue ``downscale.phases``: class 1 651/848/906 s, class 2
1520/1725/1742 s, class 3 1533/1724/1762 s) the acceleration part is reduced from its start and
the deceleration part scaled so that the trace rejoins the original at t_end (the recovery)::

    v_dsc(t_start) = v(t_start)
    v_dsc(i+1) = v_dsc(i) + (v(i+1) − v(i)) (1 − f_dsc)            t_start ≤ i < t_mid
    f_corr = (v_dsc(t_mid) − v(t_end)) / (v(t_mid) − v(t_end))
    v_dsc(i) = v_dsc(i−1) + (v(i) − v(i−1)) f_corr                   t_mid < i ≤ t_end

speeds in km/h, the result rounded to 0.1 km/h (the tables' precision).

**Capped speed** (Annex 1 §9): a vehicle whose v_max is below the cycle's maximum drives the cycle
with every speed above v_cap = v_max set to v_cap, and each phase is lengthened by
Δt_i = round((d_i − d_cap,i) / v_cap) seconds at v_cap, inserted where the phase first reaches
the cap, so that every phase keeps its distance (within half a second at v_cap).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from equicycle.errors import InputError, VehicleError
from equicycle.units import KMH
from tasks.cycles import Cycle, catalog, cycle_phases, library_cycle
from tasks.vehicle import Vehicle, resistance_n

#: GTR 15 Annex 1 §2 class limits on PMR [W/kg] (upper bounds, inclusive) and the 3a/3b split [km/h]
PMR_CLASS_1_MAX = 22.0
PMR_CLASS_2_MAX = 34.0
V_MAX_3B_KMH = 120.0
#: GTR 15 Annex 1 §8 (r0, a1, b1) per class (as in JRCSTU/wltp's cycles/class1.py, class2.py, class3.py)
DOWNSCALE_COEFFS = {"1": (0.978, 0.680, -0.665), "2": (0.866, 0.606, -0.525), "3": (0.867, 0.588, -0.510)}
#: GTR 15 Annex 1 §8: f_dsc rounded to this many decimals, and not applied at or below the threshold
F_DSC_DECIMALS = 3
F_DSC_THRESHOLD = 0.010
#: the factor on the inertial term of P_req (GTR 15 Annex 1 §8: 1.03 TM)
F_INERTIAL = 1.03


def phase_summary(cycle: Cycle) -> list[dict[str, Any]]:
    """Name, [start, end) [s], duration [s], distance Σ v Δt [m] and maximum speed [km/h] of every phase."""
    out = []
    for p in cycle_phases(cycle):
        v = cycle.speed_mps[p["first"]:p["end"]]
        out.append({"name": p["name"], "start_s": p["start_s"], "end_s": p["end_s"],
                    "duration_s": (p["end"] - p["first"]) * cycle.dt_s, "distance_m": float(v.sum() * cycle.dt_s),
                    "max_speed_kmh": float(v.max() / KMH)})
    return out


# ---------------------------------------------------------------------------------------
# rated power and class
# ---------------------------------------------------------------------------------------
#: rated power of the presets [W] and where it comes from
PRESET_RATED_POWER = {
    "paper-d": (194e3, "paper C's HIL engine rig: 2.0 l turbo gasoline, about 194 kW / 350 Nm (METHOD.md §1)"),
    "passat-2009": (110e3, "paper B: VW Passat Ecofuel DSG, 110 kW (METHOD.md §1)"),
}


@dataclass(frozen=True)
class RatedPower:
    """A vehicle's rated power [W] and maximum speed [m/s], each with where it comes from."""

    power_w: float
    source: str
    v_max_mps: float
    v_max_source: str
    electrified: bool = False


def top_speed_mps(veh: Vehicle, power_w: float) -> float:
    """The flat-road speed at which the road load takes ``power_w`` (F_road(v) v = P) [m/s], by bisection."""
    lo, hi = 0.0, 150.0
    if float(resistance_n(veh, hi)) * hi < power_w:
        return hi
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if float(resistance_n(veh, mid)) * mid < power_w else (lo, mid)
    return 0.5 * (lo + hi)


def _fastsim_rated(veh: Vehicle) -> tuple[float, str, bool] | None:
    fsx = veh.extra.get("fastsim") if veh.extra else None
    if not fsx or not fsx.get("source"):
        return None
    from tasks.vehicle_fastsim import load_fastsim_vehicle

    d = load_fastsim_vehicle(fsx["source"]).to_dict()
    kind, pt = next(iter(d["pt_type"].items()))
    fc, em = (pt.get("fc") or {}), (pt.get("em") or {})
    if fc.get("pwr_out_max_watts"):
        return float(fc["pwr_out_max_watts"]), f"FASTSim {fsx['source']}: fc.pwr_out_max_watts ({kind})", kind != "Conv"
    return float(em["pwr_out_max_watts"]), f"FASTSim {fsx['source']}: em.pwr_out_max_watts ({kind})", True


def rated_power(veh: Vehicle, power_kw: float | None = None, v_max_kmh: float | None = None) -> RatedPower:
    """The vehicle's rated power and v_max: given here, else from the vehicle file (``rated_power_kw``,
    ``rated_power_source``, ``max_speed_kmh``), the FASTSim vehicle (its engine's, else its motor's
    maximum output) or the preset table; v_max, when nobody gives it, is estimated as the flat-road
    speed at which the road load takes the rated power (said so in ``v_max_source``)."""
    rated = (veh.extra or {}).get("rated") or {}
    electrified = False
    if power_kw is not None:
        p, src = float(power_kw) * 1e3, "given (--rated-power-kw)"
    elif rated.get("rated_power_kw") is not None:
        p, src = float(rated["rated_power_kw"]) * 1e3, rated.get("rated_power_source") or "the vehicle file"
    elif (fs := _fastsim_rated(veh)) is not None:
        p, src, electrified = fs
    elif veh.name in PRESET_RATED_POWER:
        p, src = PRESET_RATED_POWER[veh.name]
    else:
        raise VehicleError(f"vehicle {veh.name!r} has no rated power: add 'rated_power_kw' (and "
                           "'rated_power_source') to its file, or give --rated-power-kw", vehicle=veh.name)
    if not (math.isfinite(p) and p > 0):
        raise VehicleError(f"vehicle {veh.name!r}: rated power {p / 1e3!r} kW must be a positive number")
    vmax = v_max_kmh if v_max_kmh is not None else rated.get("max_speed_kmh")
    if vmax is not None:
        return RatedPower(p, src, float(vmax) * KMH, "given" if v_max_kmh is not None else "the vehicle file",
                          electrified)
    return RatedPower(p, src, top_speed_mps(veh, p), "estimated: the flat-road speed where the road load takes "
                      "the rated power", electrified)


def wltc_class(veh: Vehicle, rated: RatedPower) -> dict[str, Any]:
    """GTR 15 Annex 1 §2: the WLTC class from PMR = P_rated / m and v_max (electrified vehicles: class 3)."""
    pmr = rated.power_w / veh.mass_kg
    if rated.electrified or pmr > PMR_CLASS_2_MAX:
        cls = "3b" if rated.v_max_mps / KMH >= V_MAX_3B_KMH else "3a"
        why = "electrified (Annex 8): class 3" if rated.electrified and pmr <= PMR_CLASS_2_MAX else \
            f"PMR {pmr:.1f} W/kg > {PMR_CLASS_2_MAX:g}"
        why += f"; v_max {rated.v_max_mps / KMH:.0f} km/h {'≥' if cls == '3b' else '<'} {V_MAX_3B_KMH:g}"
    elif pmr > PMR_CLASS_1_MAX:
        cls, why = "2", f"{PMR_CLASS_1_MAX:g} < PMR {pmr:.1f} W/kg ≤ {PMR_CLASS_2_MAX:g}"
    else:
        cls, why = "1", f"PMR {pmr:.1f} W/kg ≤ {PMR_CLASS_1_MAX:g}"
    return {"class": cls, "cycle": f"wltc-{cls}", "pmr_w_per_kg": pmr, "reason": why}


# ---------------------------------------------------------------------------------------
# downscaling and capped speed
# ---------------------------------------------------------------------------------------
@dataclass
class Downscaled:
    """A downscaled (and possibly capped) WLTC and how it was made."""

    cycle: Cycle
    wltc_class: str
    f_dsc_raw: float
    f_dsc: float
    r_max: float
    p_req_w: float
    rated: RatedPower
    capped: dict[str, Any] | None = None
    notes: list[str] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        c = self.cycle
        return {"cycle": c.name, "wltc_class": self.wltc_class, "f_dsc_raw": self.f_dsc_raw, "f_dsc": self.f_dsc,
                "r_max": self.r_max, "p_req_kw": self.p_req_w / 1e3, "rated_power_kw": self.rated.power_w / 1e3,
                "rated_power_source": self.rated.source, "v_max_kmh": self.rated.v_max_mps / KMH,
                "v_max_source": self.rated.v_max_source, "capped": self.capped, "distance_m": c.distance_m,
                "duration_s": c.duration_s, "max_speed_kmh": float(c.speed_mps.max() / KMH),
                "phases": phase_summary(c), "notes": self.notes}


def downscale_factor(veh: Vehicle, rated: RatedPower, cls: str, p_max_values: dict | list) -> tuple[float, float, float, float]:
    """(f_dsc_raw, f_dsc, r_max, P_req [W]) of GTR 15 Annex 1 §8 at the class's critical point
    (``p_max_values``: [t s, v km/h, a m/s²] or {time, v, a})."""
    if isinstance(p_max_values, dict):
        p_max_values = [p_max_values["time"], p_max_values["v"], p_max_values["a"]]
    _, v_kmh, a = p_max_values
    v = float(v_kmh) * KMH
    p_req = (float(resistance_n(veh, v)) + F_INERTIAL * veh.mass_kg * float(a)) * v
    r_max = p_req / rated.power_w
    r0, a1, b1 = DOWNSCALE_COEFFS[cls[0]]
    raw = a1 * r_max + b1 if r_max >= r0 else 0.0
    f = round(raw, F_DSC_DECIMALS)
    return raw, (f if f > F_DSC_THRESHOLD else 0.0), r_max, p_req


def downscale_trace_kmh(v_kmh: np.ndarray, f_dsc: float, period: tuple[int, int, int]) -> np.ndarray:
    """The GTR 15 §8 recursion on a 1 Hz trace [km/h] over (t_start, t_mid, t_end) [s], rounded to 0.1 km/h."""
    t0, t1, t2 = (int(x) for x in period)
    v = np.asarray(v_kmh, dtype=float)
    out = v.copy()
    if f_dsc <= 0:
        return out
    for i in range(t0, t1):
        out[i + 1] = out[i] + (v[i + 1] - v[i]) * (1.0 - f_dsc)
    f_corr = (out[t1] - v[t2]) / (v[t1] - v[t2])
    for i in range(t1 + 1, t2 + 1):
        out[i] = out[i - 1] + (v[i] - v[i - 1]) * f_corr
    out[t0:t2 + 1] = np.round(out[t0:t2 + 1], 1)
    return out


def cap_speed(cycle: Cycle, v_cap_mps: float) -> tuple[Cycle, dict[str, Any]]:
    """GTR 15 §9: speeds above ``v_cap`` set to it, each phase lengthened at v_cap to keep its distance."""
    ph = cycle_phases(cycle) or [{"name": cycle.name, "first": 0, "end": len(cycle)}]
    parts, phases, added, t = [], [], {}, 0
    for p in ph:
        v = cycle.speed_mps[p["first"]:p["end"]]
        capped = np.minimum(v, v_cap_mps)
        over = np.flatnonzero(v > v_cap_mps)
        n_add = int(math.floor((v.sum() - capped.sum()) / v_cap_mps + 0.5)) if over.size else 0
        if n_add:
            k = int(over[0])
            capped = np.concatenate([capped[:k], np.full(n_add, v_cap_mps), capped[k:]])
        added[p["name"]] = n_add
        parts.append(capped)
        phases.append({"name": p["name"], "start_s": t * cycle.dt_s, "end_s": (t + capped.size) * cycle.dt_s})
        t += capped.size
    meta = {**cycle.meta, "phases": phases}
    out = Cycle(f"{cycle.name}-capped{v_cap_mps / KMH:.0f}", np.concatenate(parts), cycle.dt_s, cycle.t0_s,
                cycle.source, meta)
    return out, {"v_cap_kmh": v_cap_mps / KMH, "added_s": added}


def downscale_wltc(veh: Vehicle, rated: RatedPower, cycle_name: str | None = None, cap: bool = True) -> Downscaled:
    """The WLTC for this vehicle (its class's, or ``cycle_name``), downscaled by GTR 15 §8 and capped (§9)."""
    cls_info = wltc_class(veh, rated)
    name = cycle_name if cycle_name not in (None, "wltc") else cls_info["cycle"]
    entry = catalog().get(name)
    if not entry or "downscale" not in entry:
        wltcs = [n for n, e in catalog().items() if "downscale" in e]
        raise InputError(f"cycle {name!r} has no downscaling data; use 'wltc' (the vehicle's class) or one of {wltcs}")
    cls = entry["wltc_class"]
    dsc = entry["downscale"]
    raw, f, r_max, p_req = downscale_factor(veh, rated, cls, dsc["p_max_values"])
    base = library_cycle(name)
    t0, _, t2 = (int(x) for x in dsc["phases"])
    v = base.speed_mps.copy()  # outside the period the samples stay the library's, bit for bit
    v[t0:t2 + 1] = np.maximum(downscale_trace_kmh(base.speed_mps / KMH, f, tuple(dsc["phases"]))[t0:t2 + 1], 0) * KMH
    c = base.with_speed(v, name=f"{name}-dsc{f:.3f}" if f else name)
    notes = [] if cls == cls_info["class"] else [f"the vehicle is class {cls_info['class']} "
                                                 f"({cls_info['reason']}), driven on class {cls}"]
    capped = None
    if cap and rated.v_max_mps < float(c.speed_mps.max()) - 1e-9:
        c, capped = cap_speed(c, rated.v_max_mps)
    return Downscaled(c, cls, raw, f, r_max, p_req, rated, capped, notes)


# ---------------------------------------------------------------------------------------
# CO₂ from fuel, BEV wall energy, FTP-75 bag weighting
# ---------------------------------------------------------------------------------------
#: CO₂ per litre of fuel burnt [g/l]: US EPA, "Greenhouse Gas Emissions from a Typical Passenger Vehicle"
#: (EPA-420-F-18-008, 2018): 8,887 g CO₂ per gallon of gasoline, 10,180 g per gallon of diesel; 3.785411784 l/gal
CO2_G_PER_L = {"gasoline": 8887.0 / 3.785411784, "diesel": 10180.0 / 3.785411784}
#: AC (wall) to battery efficiency of the charger [-]: an assumed, stated value (FASTSim 3's vehicles carry none);
#: the wall energy is the battery's net energy over the cycle divided by it
CHARGER_EFFICIENCY = 0.90
#: EPA FTP-75 weights of the cold-start (bags 1 + 2) and hot-start (bags 3 + 2) parts: 40 CFR 86.144-94(a)
FTP_WEIGHTS = (0.43, 0.57)


def ftp_weighted(ct: tuple[float, float], s: tuple[float, float], ht: tuple[float, float]) -> float | None:
    """The EPA bag-weighted figure per distance of (amount, distance) of bags 1, 2 and 3 (40 CFR 86.144-94(a))::

        Y_wm = 0.43 (Y_ct + Y_s) / (D_ct + D_s) + 0.57 (Y_ht + Y_s) / (D_ht + D_s)

    None when an amount is missing or a distance sum is zero. (On a rig driving the 1875 s trace
    straight through, bag 3 follows bag 2 without the regulation's 10-minute hot soak.)"""
    (y1, d1), (y2, d2), (y3, d3) = ct, s, ht
    if None in (y1, y2, y3) or d1 + d2 <= 0 or d3 + d2 <= 0:
        return None
    w_c, w_h = FTP_WEIGHTS
    return w_c * (y1 + y2) / (d1 + d2) + w_h * (y3 + y2) / (d3 + d2)
