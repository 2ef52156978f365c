"""The rig section of the validation report: what a test engineer looks at first.

Per rig run, from its delivered trace (``rig/<name>.parquet``, 10 Hz):

- driven against reference speed over time, with the **trace tolerance band** and the samples
  outside it marked (:data:`TRACE_TOLERANCES`: UNECE ±2 km/h within ±1 s or EPA ±2 mph within
  ±1 s, selectable, each with its source);
- the speed error (driven − reference) over time, with the band's allowed error around it;
- the SAE J2951 drive-quality metrics with their units (%, RMSSE in km/h), and acceptance limits
  only where a cited regulation gives them (:data:`J2951_LIMITS`);
- fuel per run.

Figures per rig backend: :data:`RIG_FIGURES` maps a figure name to a function ``(trace, rig, band)
→ PNG bytes | None``; every function is called for every run and draws what its backend records
(a backend that records energy or state of charge adds its figure here; a function returns None
for a trace without its columns).
"""

from __future__ import annotations

import io
from collections.abc import Callable
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from equicycle.units import KMH_PER_MPS  # noqa: E402
from tasks.rig.trace_band import BANDS, trace_band  # noqa: E402
from tasks.rig.trace_band import DEFAULT as DEFAULT_BAND  # noqa: E402

#: trace tolerance bands (the one definition: :data:`tasks.rig.trace_band.BANDS`), as dicts
TRACE_TOLERANCES: dict[str, dict[str, Any]] = {k: b.to_dict() for k, b in BANDS.items()}
DEFAULT_TRACE_TOLERANCE = DEFAULT_BAND

#: SAE J2951 metrics in the report: key → (name, unit)
J2951_COLUMNS: dict[str, tuple[str, str]] = {
    "er": ("ER, energy rating", "%"), "dr": ("DR, distance rating", "%"),
    "eer": ("EER, energy economy rating", "%"), "ascr": ("ASCR, absolute speed change rating", "%"),
    "iwr": ("IWR, inertial work rating", "%"), "rmsse_kmh": ("RMSSE, RMS speed error", "km/h"),
}
#: acceptance limits of J2951 metrics that a regulation gives (key → (low, high, source)); the other
#: metrics have none in a regulation and are shown without a verdict. SAE J2951 itself sets no limits.
J2951_LIMITS: dict[str, tuple[float | None, float | None, str]] = {
    "iwr": (-2.0, 4.0, "WLTP drive trace indices (UN GTR No. 15, Amendment 4; Regulation (EU) 2017/1151 "
                       "Annex XXI Sub-Annex 6 as amended by (EU) 2018/1832): −2.0 % ≤ IWR ≤ +4.0 %"),
    "rmsse_kmh": (None, 1.3, "WLTP drive trace indices (same source): RMSSE < 1.3 km/h"),
}
J2951_LIMITS_SCOPE = ("The WLTP limits apply to type-approval tests on the WLTC; on other cycles they are "
                      "shown for orientation only.")


def trace_tolerance(name: str | None) -> dict[str, Any]:
    """The band called ``name`` (``unece`` / ``epa``; None: the one setting, :func:`tasks.rig.trace_band.trace_band`)."""
    return trace_band(name).to_dict()


def read_rig_trace(out_dir: str | Path, rig: dict[str, Any]) -> dict[str, np.ndarray] | None:
    """The run's trace columns as arrays (``t_s``, ``ref_speed_mps``, ``speed_mps``, …) or None without one."""
    rel = rig.get("trace")
    if not rel:
        return None
    p = Path(rel) if Path(rel).is_absolute() else Path(out_dir) / rel
    if not p.is_file():
        return None
    import pyarrow.parquet as pq

    t = pq.read_table(p)
    return {c: t.column(c).to_numpy(zero_copy_only=False) for c in t.column_names if c != "run_id"}


def band_of(t_s: np.ndarray, ref_mps: np.ndarray, band: dict[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """(lower, upper) limits of the driven speed [m/s] at each sample (:meth:`TraceBand.limits`)."""
    return trace_band(band["key"]).limits(t_s, ref_mps)


def violations(trace: dict[str, np.ndarray], band: dict[str, Any]) -> list[dict[str, Any]]:
    """The run's excursions outside ``band`` (:meth:`tasks.rig.trace_band.TraceBand.excursions`, the one counter)."""
    return trace_band(band["key"]).excursions(trace["t_s"], trace["ref_speed_mps"], trace["speed_mps"])


def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return buf.getvalue()


def fig_rig_speed(trace: dict[str, np.ndarray], rig: dict[str, Any], band: dict[str, Any]) -> bytes | None:
    """Driven against reference speed with the tolerance band (top) and the speed error (bottom)."""
    if trace is None or not {"t_s", "ref_speed_mps", "speed_mps"} <= set(trace) or len(trace["t_s"]) < 2:
        return None  # no trace to draw (a run that never started: its row gives the reason)
    t, ref, drv = (np.asarray(trace[k], float) for k in ("t_s", "ref_speed_mps", "speed_mps"))
    lo, hi = band_of(t, ref, band)
    out = (drv > hi + 1e-9) | (drv < lo - 1e-9)
    viol = violations(trace, band)
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(11, 5.4), dpi=100, sharex=True,
                                  gridspec_kw={"height_ratios": [3, 2]})
    ax.fill_between(t, lo * KMH_PER_MPS, hi * KMH_PER_MPS, color="0.8", lw=0, label=f"tolerance band ({band['label']})")
    ax.plot(t, ref * KMH_PER_MPS, color="0.35", lw=0.8, label="reference")
    ax.plot(t, drv * KMH_PER_MPS, color="tab:red", lw=0.8, ls="--", label="driven")
    ax.plot(t[out], drv[out] * KMH_PER_MPS, "o", color="crimson", ms=4, lw=0,
            label=f"outside the band ({len(viol)} excursion{'s' if len(viol) != 1 else ''})")
    ax.set_ylabel("speed [km/h]")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.set_title(f"{rig.get('name') or rig.get('cycle')}: {rig.get('rig', '')} rig", fontsize=10, loc="left")
    err = (drv - ref) * KMH_PER_MPS
    ax2.fill_between(t, (lo - ref) * KMH_PER_MPS, (hi - ref) * KMH_PER_MPS, color="0.85", lw=0,
                     label="allowed by the band")
    ax2.plot(t, err, color="tab:red", lw=0.7, label="driven − reference")
    ax2.plot(t[out], err[out], "o", color="crimson", ms=4, lw=0, label="outside the band")
    # the error's own scale: a few times the band's speed tolerance, wide enough for every excursion
    lim = max(2.5 * band["speed_tol_mps"] * KMH_PER_MPS, float(np.max(np.abs(err))) * 1.1 if err.size else 0.0)
    ax2.set_ylim(-lim, lim)
    ax2.axhline(0, color="0.5", lw=0.5)
    ax2.set_ylabel("speed error [km/h]")
    ax2.set_xlabel("time [s]")
    ax2.grid(alpha=0.3)
    for a in (ax, ax2):
        a.set_xlim(t[0], t[-1])
        h, lab = a.get_legend_handles_labels()
        a.legend(h, lab, loc="upper left", bbox_to_anchor=(1.005, 1.0), borderaxespad=0.0, fontsize=8, frameon=False)
    fig.tight_layout()
    return _png(fig)


#: per-backend rig figures: name → function (trace, rig metrics, band) → PNG or None (see the docstring)
#: the zoomed panel's window [s]
WORST_WINDOW_S = 60.0


def worst_window(t_s: np.ndarray, ref_mps: np.ndarray, driven_mps: np.ndarray, band: dict[str, Any],
                 window_s: float = WORST_WINDOW_S) -> tuple[float, float]:
    """(start, end) [s] of the ``window_s`` of the run where it is worst: the most excess outside the band
    (Σ of the distance outside it, m/s per sample), and where it never leaves the band the largest squared
    speed error Σ (v_d − v_t)²; of equal windows the middle one. The whole run when it is shorter than the
    window."""
    t = np.asarray(t_s, float)
    if t.size < 2 or t[-1] - t[0] <= window_s:
        return float(t[0]) if t.size else 0.0, float(t[-1]) if t.size else 0.0
    lo, hi = band_of(t, np.asarray(ref_mps, float), band)
    drv = np.asarray(driven_mps, float)
    excess = np.maximum(drv - hi, 0.0) + np.maximum(lo - drv, 0.0)
    score = excess if excess.any() else (drv - np.asarray(ref_mps, float)) ** 2
    dt = float(np.median(np.diff(t)))
    n = max(1, int(round(window_s / dt)))
    csum = np.concatenate([[0.0], np.cumsum(score)])
    win = csum[n:] - csum[:-n]
    best = np.flatnonzero(win >= win.max() * (1 - 1e-9))  # of the windows that hold it all, the middle one:
    i = int(best[len(best) // 2])                          # the worst stretch in the middle of the panel
    return float(t[i]), float(t[min(i + n, t.size - 1)])


def fig_rig_worst_window(trace: dict[str, np.ndarray], rig: dict[str, Any], band: dict[str, Any]) -> bytes | None:
    """The worst 60 s of the run (:func:`worst_window`) at a scale where the band and both traces read
    apart: reference, driven, the band, the samples outside it."""
    if trace is None or not {"t_s", "ref_speed_mps", "speed_mps"} <= set(trace) or len(trace["t_s"]) < 2:
        return None
    t, ref, drv = (np.asarray(trace[k], float) for k in ("t_s", "ref_speed_mps", "speed_mps"))
    a, b = worst_window(t, ref, drv, band)
    lo, hi = band_of(t, ref, band)
    m = (t >= a) & (t <= b)
    out = m & ((drv > hi + 1e-9) | (drv < lo - 1e-9))
    fig, ax = plt.subplots(figsize=(11, 3.6), dpi=100)
    ax.fill_between(t[m], lo[m] * KMH_PER_MPS, hi[m] * KMH_PER_MPS, color="0.82", lw=0,
                    label=f"tolerance band ({band['label']})")
    ax.plot(t[m], ref[m] * KMH_PER_MPS, color="0.3", lw=1.4, label="reference")
    ax.plot(t[m], drv[m] * KMH_PER_MPS, color="tab:red", lw=1.2, ls="--", label="driven")
    if out.any():
        ax.plot(t[out], drv[out] * KMH_PER_MPS, "o", color="crimson", ms=4, lw=0,
                label=f"outside the band ({int(out.sum())} samples here)")
    ax.set_xlim(a, b)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("speed [km/h]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    ax.set_title(f"{rig.get('name') or rig.get('cycle')}: the worst {b - a:.0f} s (t = {a:.0f} … {b:.0f} s: "
                 f"{'most excess outside the band' if out.any() else 'largest squared speed error; inside the band'})",
                 fontsize=10, loc="left")
    fig.tight_layout()
    return _png(fig)


def dyno_note(name: str, d: dict[str, Any]) -> str:
    """One run on the hub-dyno envelope in words: outside the continuous envelope, in the momentary band and
    how many of those samples are braking (the dyno motoring against the brakes, negative axle torque),
    beyond the momentary."""
    s = (f"{name}: {d.get('outside_continuous_samples', 0)} samples outside the continuous envelope, "
         f"{d.get('momentary_samples', 0)} in the momentary band")
    nb = d.get("momentary_braking_samples")
    if nb is not None and d.get("momentary_samples"):
        s += (f" ({nb} of them braking" + (f", down to {d['momentary_min_torque_nm']:.0f} N m" if nb else "")
              + f"; {d['momentary_samples'] - nb} driving)")
    return s + f", {d.get('beyond_momentary_samples', 0)} beyond the momentary"


RIG_FIGURES: dict[str, Callable[[dict[str, np.ndarray], dict[str, Any], dict[str, Any]], bytes | None]] = {
    "speed and tolerance band": fig_rig_speed,
    "the worst 60 s, zoomed": fig_rig_worst_window,
}


def rig_section(out_dir: str | Path, cycles: list[dict[str, Any]], band: dict[str, Any]) -> dict[str, Any]:
    """The rig section's numbers (JSON) and figures: ``{"runs": [...], "figures": {name: [(title, png)]}}``.

    Each run gets its violations under ``band`` (recomputed from its trace), J2951 with units and the
    verdict of each limit of :data:`J2951_LIMITS`, and fuel.
    """
    runs: list[dict[str, Any]] = []
    figures: list[tuple[str, str, bytes]] = []
    for c, rig in ((x, r) for x in cycles for r in (x.get("rigs") or [x.get("rig")])):  # every run (FASTSim: per vehicle)
        if not rig or rig.get("skipped"):
            continue
        label = f"{c['name']} · {rig.get('vehicle')}" if c.get("rigs") else c["name"]
        tr = read_rig_trace(out_dir, rig)
        j = rig.get("j2951") or {}
        limits = {}
        for k, (lo, hi, _src) in J2951_LIMITS.items():
            v = j.get(k)
            if v is None:
                continue
            limits[k] = bool((lo is None or v >= lo) and (hi is None or (v < hi if k == "rmsse_kmh" else v <= hi)))
        has_speeds = tr is not None and {"t_s", "ref_speed_mps", "speed_mps"} <= set(tr) and len(tr["t_s"]) > 1
        viol = violations(tr, band) if has_speeds else None
        dist = rig.get("distance_m")
        runs.append({"cycle": label, "vehicle": rig.get("vehicle"), "completed": rig.get("completed"),
                     "reason": rig.get("reason"),
                     "road": (rig.get("road") or {}).get("mode"), "trace": rig.get("trace"),
                     "band": band["key"], "band_violations": None if viol is None else len(viol),
                     "band_violations_list": viol, "j2951": {k: j.get(k) for k in J2951_COLUMNS if k in j},
                     "j2951_within_limits": limits, "fuel_g": rig.get("fuel_g"),
                     "fuel_l_per_100km": rig.get("fuel_l_per_100km"),
                     "distance_km": None if dist is None else dist / 1000.0,
                     "elevation_gain_m": rig.get("elevation_gain_m")})
        if tr is not None:
            for name, fn in RIG_FIGURES.items():
                png = fn(tr, {**rig, "name": label}, band)
                if png is not None:
                    figures.append((label, name, png))
    return {"runs": runs, "figures": figures}


__all__ = ["DEFAULT_TRACE_TOLERANCE", "J2951_COLUMNS", "J2951_LIMITS", "RIG_FIGURES", "TRACE_TOLERANCES",
           "WORST_WINDOW_S", "band_of", "dyno_note", "fig_rig_speed", "fig_rig_worst_window", "read_rig_trace",
           "rig_section", "trace_tolerance", "violations", "worst_window"]
