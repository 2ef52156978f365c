"""GTR 15's downscaling beside paper D's P3: two ways to bring the WLTC within a low-power vehicle's reach.

The regulation meets the power limit by a fixed formula (:mod:`tasks.regulation`, Annex 1 §8: the
class's extra-high/high hill scaled down by f_dsc); paper D's P3 meets it by equivalence (the same
α, β, γ with P_max bounded, :func:`tasks.transform.core.transform`). For a vehicle whose rated power
calls for downscaling, :func:`run` makes

1. ``original``: the vehicle's WLTC class cycle;
2. ``downscaled``: GTR 15 §8 (and §9's cap if its v_max asks for it);
3. ``p3``: the original transformed by P3 at the original's α, β, γ with P_max ≤ the downscaled
   cycle's P_max (the same power limit, measured with the same vehicle model);

measures each (α [m²/s²], β [-], γ [m/s²], P_avg [kW], P_max [kW], E_recup [kJ], distance [km],
a_max / a_min [m/s²], RMS jerk [m/s³]) and drives each on the simulated rig with the vehicle (fuel
[l/100 km] and CO₂ [g/km]; drive quality: J2951 RMSSE [km/h], IWR [%], tolerance-band violations,
full-load time [s]). The rig's engine is its parameter file's (paper C's 2.0 l turbo gasoline), not
the low-power vehicle's: fuel compares the three cycles' demands on one engine, not the vehicle's
own consumption. ``conclusion`` states which cycle keeps the excitation and at what cost.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from equicycle.units import KMH, KMH_PER_MPS
from tasks.cycles import Cycle, library_cycle, write_cycle
from tasks.measures import measure
from tasks.regulation import Downscaled, downscale_wltc, rated_power
from tasks.vehicle import Vehicle, load_vehicle

#: the study's default vehicle: GTR 15 class 2, PMR 22.4 W/kg, downscaled by f_dsc = 0.154 on wltc-2
DEFAULT_VEHICLE = "data/vehicles/wltc-class2-example.yaml"
REPO = Path(__file__).resolve().parents[2]
#: the measures compared (key, label, scale)
MEASURES = (("alpha", "α [m²/s²]", 1.0), ("beta", "β [-]", 1.0), ("gamma", "γ [m/s²]", 1.0),
            ("p_avg_w", "P_avg [kW]", 1e-3), ("p_max_w", "P_max [kW]", 1e-3), ("e_recup_j", "E_recup [kJ]", 1e-3))


@dataclass
class DownscalingStudy:
    """The study's result: one row per cycle (original, downscaled, p3), the factor, the conclusion."""

    vehicle: str
    cycle: str
    f_dsc: float
    r_max: float
    rated_power_kw: float
    rows: list[dict[str, Any]]
    conclusion: str
    wall_s: float = 0.0
    files: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _cycle_row(kind: str, c: Cycle, veh: Vehicle, base: Cycle) -> dict[str, Any]:
    m = measure(veh, c.speed_mps, c.dt_s, where=c.name)
    a = np.diff(c.speed_mps) / c.dt_s
    jerk = np.diff(a) / c.dt_s
    row: dict[str, Any] = {"kind": kind, "cycle": c.name, "distance_km": c.distance_m / 1e3,
                           "a_max_mps2": float(a.max()), "a_min_mps2": float(a.min()),
                           "jerk_rms_mps3": float(np.sqrt(np.mean(jerk ** 2)))}
    if len(c) == len(base):  # how far the trace moved from the original's (none when capped: other length)
        dv = np.abs(c.speed_mps - base.speed_mps)
        row.update({"max_dv_kmh": float(dv.max() * KMH_PER_MPS), "moved_samples": int(np.count_nonzero(dv > 0.05 * KMH))})
    row.update({k: float(m[k]) * s for k, _, s in MEASURES})
    return row


def _rig_row(c: Cycle, veh: Vehicle) -> dict[str, Any]:
    from tasks.regulation import CO2_G_PER_L
    from tasks.rig.runner import rig_metrics, run_on_rig

    m = rig_metrics(run_on_rig(c, veh), veh)
    j = m.get("j2951") or {}
    fuel = m.get("fuel_l_per_100km")
    return {"rig_completed": m["completed"], "fuel_l_per_100km": fuel,
            "co2_g_per_km": None if fuel is None else fuel / 100 * CO2_G_PER_L["gasoline"],
            "rmsse_kmh": j.get("rmsse_kmh"), "iwr_pct": j.get("iwr"), "violations": m.get("tolerance_violations"),
            "full_load_s": m.get("full_load_s")}


def _conclusion(rows: dict[str, dict[str, Any]], dsc: Downscaled) -> str:
    o, d, p = rows["original"], rows["downscaled"], rows["p3"]

    def dev(r: dict[str, Any], k: str) -> float:
        return (r[k] / o[k] - 1.0) * 100.0

    sym = {"alpha": "α", "beta": "β", "gamma": "γ"}
    worst_d = max(sym, key=lambda k: abs(dev(d, k)))
    worst_p = max(sym, key=lambda k: abs(dev(p, k)))
    fuel = ""
    if all(r.get("fuel_l_per_100km") is not None for r in (o, d, p)):
        fuel = (f" Fuel on the rig: original {o['fuel_l_per_100km']:.2f}, downscaled {d['fuel_l_per_100km']:.2f}, "
                f"P3 {p['fuel_l_per_100km']:.2f} l/100 km.")
    return (f"At the same P_max ({d['p_max_w']:.1f} kW, the original's {o['p_max_w']:.1f} kW), GTR 15's downscaling "
            f"(f_dsc = {dsc.f_dsc:.3f}) moves the excitation: {sym[worst_d]} by {dev(d, worst_d):+.2f} % (α "
            f"{dev(d, 'alpha'):+.2f} %, β {dev(d, 'beta'):+.2f} %, γ {dev(d, 'gamma'):+.2f} %), and shortens the "
            f"cycle by {(o['distance_km'] - d['distance_km']) * 1e3:.0f} m. P3 keeps α, β, γ (largest deviation "
            f"{sym[worst_p]} {dev(p, worst_p):+.1e} %) at the same length and power limit; its cost is a reshaped "
            f"trace: P_avg {dev(p, 'p_avg_w'):+.2f} % (downscaled {dev(d, 'p_avg_w'):+.2f} %), E_recup "
            f"{dev(p, 'e_recup_j'):+.2f} % (downscaled {dev(d, 'e_recup_j'):+.2f} %), RMS jerk "
            f"{p['jerk_rms_mps3']:.3f} against {o['jerk_rms_mps3']:.3f} m/s³ (downscaled {d['jerk_rms_mps3']:.3f}); "
            f"it moves {p.get('moved_samples')} samples by up to {p.get('max_dv_kmh', float('nan')):.2f} km/h across "
            f"the cycle (downscaling: {d.get('moved_samples')} samples in its one hill, up to "
            f"{d.get('max_dv_kmh', float('nan')):.2f} km/h), and it is a solve, not a formula: the trace is "
            f"reproduced only with the solver and its settings." + fuel)


def run(vehicle: str | Vehicle = DEFAULT_VEHICLE, rig: bool = True, out_dir: str | Path | None = None) -> DownscalingStudy:
    """The study for ``vehicle`` (module docstring); with ``out_dir`` the three cycles (Parquet) and the
    table (``downscaling.json``) are written there."""
    from tasks.transform.core import targets_from_cycle, transform

    t0 = time.perf_counter()
    spec = vehicle if isinstance(vehicle, Vehicle) or Path(str(vehicle)).is_absolute() else \
        (REPO / str(vehicle) if (REPO / str(vehicle)).is_file() else vehicle)
    veh = load_vehicle(spec)
    dsc = downscale_wltc(veh, rated_power(veh))
    base = library_cycle(dsc.cycle.name.split("-dsc")[0].split("-capped")[0])
    p_lim = float(measure(veh, dsc.cycle.speed_mps, dsc.cycle.dt_s)["p_max_w"])
    held = targets_from_cycle(base, veh, ("alpha", "beta", "gamma"))
    p3 = transform(base, {**held, "p_max_w": p_lim}, veh).cycle
    p3.name = f"{base.name}-p3-pmax{p_lim / 1e3:.1f}kw"
    cycles = {"original": base, "downscaled": dsc.cycle, "p3": p3}
    rows = {}
    for kind, c in cycles.items():
        rows[kind] = _cycle_row(kind, c, veh, base)
        if rig:
            rows[kind].update(_rig_row(c, veh))
    files = []
    if out_dir is not None:
        out = Path(out_dir)
        files = [str(write_cycle(c, out / f"{c.name}.parquet")) for c in cycles.values()]
    study = DownscalingStudy(veh.name, base.name, dsc.f_dsc, dsc.r_max, dsc.rated.power_w / 1e3, list(rows.values()),
                             _conclusion(rows, dsc), time.perf_counter() - t0, files)
    if out_dir is not None:
        import json

        (Path(out_dir) / "downscaling.json").write_text(json.dumps(study.to_dict(), indent=2, default=str) + "\n")
        study.files.append(str(Path(out_dir) / "downscaling.json"))
    return study


#: the columns of the study's table: (key, header, format)
COLUMNS = (("kind", "cycle", "s"), ("distance_km", "km", ".3f"), ("alpha", "α [m²/s²]", ".2f"),
           ("beta", "β [-]", ".4f"), ("gamma", "γ [m/s²]", ".4f"), ("p_avg_w", "P_avg [kW]", ".3f"),
           ("p_max_w", "P_max [kW]", ".2f"), ("e_recup_j", "E_recup [kJ]", ".1f"), ("a_max_mps2", "a_max [m/s²]", ".3f"),
           ("jerk_rms_mps3", "RMS jerk [m/s³]", ".3f"), ("max_dv_kmh", "max |Δv| [km/h]", ".2f"),
           ("moved_samples", "samples moved > 0.05 km/h", "d"), ("fuel_l_per_100km", "fuel [l/100 km]", ".3f"),
           ("co2_g_per_km", "CO₂ [g/km]", ".1f"), ("rmsse_kmh", "RMSSE [km/h]", ".3f"), ("iwr_pct", "IWR [%]", ".2f"),
           ("violations", "violations", "d"))


def section_html(study: DownscalingStudy) -> str:
    """The study's table and conclusion as HTML (for the reproduce page's "beyond the papers")."""
    import html

    def cell(v: Any, f: str) -> str:
        if v is None:
            return "–"
        return html.escape(format(v, f) if f != "s" else str(v))

    cols = [c for c in COLUMNS if any(r.get(c[0]) is not None for r in study.rows)]
    head = "".join(f"<th>{html.escape(h)}</th>" for _, h, _ in cols)
    body = "".join("<tr>" + "".join(f"<td>{cell(r.get(k), f)}</td>" for k, _, f in cols) + "</tr>" for r in study.rows)
    return (f"<p>{html.escape(study.vehicle)} ({study.rated_power_kw:.0f} kW): {html.escape(study.cycle)}, "
            f"r_max = {study.r_max:.4f}, f_dsc = {study.f_dsc:.3f} (GTR 15 Annex 1 §8; docs/regulation.md).</p>"
            f"<div class='tw'><table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table></div>"
            f"<p>{html.escape(study.conclusion)}</p>")


__all__ = ["DEFAULT_VEHICLE", "DownscalingStudy", "run", "section_html"]
