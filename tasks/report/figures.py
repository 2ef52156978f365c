"""Figures of the validation report (matplotlib, Agg), returned as PNG bytes.

- :func:`fig_traces` — reference vs candidate vs equivalent speed traces (paper C Figs 12–14);
- :func:`fig_speed_accel` — speed–acceleration points of the cycles against a_max(v)
  (paper C Fig 11);
- :func:`fig_sa_distributions` — speed–acceleration frequency distributions of the category
  and of the generated cycles (same bins, log colour scale).

**One difference scheme** for every speed–acceleration figure (:func:`sa_pairs`): the pair of
sample k is (v_k, (v_{k+1} − v_k)/Δt), the speed and the acceleration *out of* it — the TPM's
state (speed, acceleration to the next sample) and the form of the transformation's limit
v_{k+1} − v_k ≤ a_max(v_k) Δt. It is the measures' backward difference a_{k+1} = (v_{k+1} − v_k)/Δt
put at the speed it starts from.

Legends are drawn outside the axes (:func:`legend_outside`), so that they hide no data.
Speeds are drawn in km/h (edge of the product), computed in m/s.
"""

from __future__ import annotations

import io
from collections.abc import Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.colors import LogNorm  # noqa: E402

from equicycle.units import KMH_PER_MPS
from tasks.vehicle import a_max_mps2  # noqa: E402

#: bins of the speed–acceleration distributions: 2 km/h × 1 km/h/s. The acceleration bins are
#: centred on multiples of 1 km/h/s (= 1/3.6 m/s²) so that Markov traces, whose speeds lie on the
#: TPM's 1 km/h grid, do not alias into empty bins.
SA_SPEED_EDGES_KMH = np.arange(0.0, 162.0, 2.0)
SA_ACCEL_EDGES_MPS2 = (np.arange(-15, 16) - 0.5) / KMH_PER_MPS

COLORS = {"reference": "0.45", "candidate": "tab:blue", "equivalent": "tab:red"}


def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return buf.getvalue()


def legend_outside(ax, **kw) -> None:
    """The axes' legend to the right of it, outside the data area (never over a trace)."""
    handles, labels = ax.get_legend_handles_labels()
    if handles:
        ax.legend(handles, labels, loc="upper left", bbox_to_anchor=(1.005, 1.0), borderaxespad=0.0,
                  fontsize=8, frameon=False, **kw)


def fig_traces(rows: Sequence[dict], reference: tuple[str, np.ndarray, np.ndarray] | None = None) -> bytes:
    """One panel per delivered cycle: reference (grey), candidate (blue), equivalent (red).

    ``rows``: ``{"name", "candidate": (t_s, v_mps) | None, "equivalent": (t_s, v_mps) | None}``.
    """
    n = max(len(rows), 1)
    fig, axes = plt.subplots(n, 1, figsize=(11, 2.6 * n + 0.4), dpi=100, squeeze=False, sharex=True)
    for ax, row in zip(axes[:, 0], rows):
        if reference is not None:
            ax.plot(reference[1], reference[2] * KMH_PER_MPS, color=COLORS["reference"], lw=0.9, label=reference[0])
        if row.get("candidate") is not None:
            t, v = row["candidate"]
            ax.plot(t, v * KMH_PER_MPS, color=COLORS["candidate"], lw=0.9, label="candidate (CDC)")
        if row.get("equivalent") is not None:
            t, v = row["equivalent"]
            ax.plot(t, v * KMH_PER_MPS, color=COLORS["equivalent"], lw=0.9, ls="--", label="equivalent (EqDC)")
        ax.set_ylabel("speed [km/h]")
        ax.set_title(row["name"], fontsize=10, loc="left")
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3)
        legend_outside(ax)
    axes[-1, 0].set_xlabel("time [s]")
    fig.tight_layout()
    return _png(fig)


def fig_roads(rows: Sequence[dict], bound_m_per_100km: float) -> bytes:
    """One panel per graded cycle: elevation over travelled distance of the candidate (blue) and the
    equivalent (red, dashed), the elevation gain per 100 km of each against the RDE-style bound.

    ``rows``: ``{"name", "candidate": (x_m, z_m, gain) | None, "equivalent": (x_m, z_m, gain) | None}``.
    """
    n = max(len(rows), 1)
    fig, axes = plt.subplots(n, 1, figsize=(11, 2.2 * n + 0.4), dpi=100, squeeze=False)
    for ax, row in zip(axes[:, 0], rows):
        for kind, ls in (("candidate", "-"), ("equivalent", "--")):
            if row.get(kind) is not None:
                x, z, gain = row[kind]
                flag = "above" if gain > bound_m_per_100km else "within"
                ax.plot(x / 1000.0, z, color=COLORS[kind], lw=1.0, ls=ls,
                        label=f"{kind}: gain {gain:.0f} m/100 km ({flag} {bound_m_per_100km:.0f})")
        ax.set_ylabel("elevation [m]")
        ax.set_title(row["name"], fontsize=10, loc="left")
        ax.grid(alpha=0.3)
        legend_outside(ax)
    axes[-1, 0].set_xlabel("travelled distance [km]")
    fig.tight_layout()
    return _png(fig)


def sa_pairs(v: np.ndarray, dt_s: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """(v_k [m/s], (v_{k+1} − v_k)/Δt [m/s²]) for k = 0..n−2: the report's one difference scheme."""
    v = np.asarray(v, dtype=float)
    return v[:-1], np.diff(v) / dt_s


#: the former name of :func:`sa_pairs` (the same pairs, indexed from the later sample)
backward_accel = sa_pairs


def fig_speed_accel(cycles: Sequence[tuple[str, str, np.ndarray, float]]) -> bytes:
    """Speed–acceleration scatter of ``(label, kind, v_mps, dt_s)`` cycles with a_max(v) drawn."""
    fig, ax = plt.subplots(figsize=(9.5, 5), dpi=100)
    seen: set[str] = set()
    for label, kind, v, dt in cycles:
        vp, a = sa_pairs(v, dt)
        moving = (vp > 0) | (a > 0)
        lab = {"candidate": "candidates (CDC)", "equivalent": "equivalents (EqDC)"}.get(kind, label)
        ax.scatter(vp[moving] * KMH_PER_MPS, a[moving], s=4 if kind != "reference" else 6, alpha=0.35,
                   color=COLORS.get(kind, "k"), label=None if lab in seen else lab, lw=0)
        seen.add(lab)
    vmax = max([float(np.max(c[2])) for c in cycles] + [60 / KMH_PER_MPS]) * KMH_PER_MPS
    vv = np.linspace(0.0, max(vmax * 1.05, 70.0), 400)
    ax.plot(vv, a_max_mps2(vv / KMH_PER_MPS), color="k", lw=1.5, label=r"$a_{max}(v)$")
    ax.axhline(0, color="0.6", lw=0.6)
    ax.set_xlabel(r"speed $v_k$ [km/h]")
    ax.set_ylabel(r"acceleration $(v_{k+1} - v_k)/\Delta t$ [m/s²]")
    ax.set_title("speed–acceleration against the acceleration limit (paper C Fig. 11)")
    ax.set_ylim(-4.0, 4.0)
    ax.set_xlim(left=0)
    ax.grid(alpha=0.3)
    legend_outside(ax, markerscale=3)
    fig.tight_layout()
    return _png(fig)


def sa_histogram(v_mps: np.ndarray, a_mps2: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """Normalised speed–acceleration frequency distribution on the report's fixed bins."""
    h, _, _ = np.histogram2d(np.asarray(v_mps) * KMH_PER_MPS, np.asarray(a_mps2),
                             bins=[SA_SPEED_EDGES_KMH, SA_ACCEL_EDGES_MPS2], weights=weights)
    s = h.sum()
    return h / s if s > 0 else h


def cycles_sa_points(speeds: Sequence[np.ndarray], dt_s: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """:func:`sa_pairs` of all samples of several cycles (the TPM's states' form)."""
    vs, as_ = [], []
    for v in speeds:
        v = np.asarray(v, dtype=float)
        if v.size < 2:
            continue
        vk, ak = sa_pairs(v, dt_s)
        vs.append(vk)
        as_.append(ak)
    if not vs:
        return np.zeros(0), np.zeros(0)
    return np.concatenate(vs), np.concatenate(as_)


def fig_sa_distributions(panels: Sequence[tuple[str, np.ndarray]]) -> bytes:
    """Side-by-side heatmaps of normalised speed–acceleration distributions ``(title, hist)``."""
    n = max(len(panels), 1)
    fig, axes = plt.subplots(1, n, figsize=(4.2 * n + 1.2, 4.0), dpi=100, squeeze=False, sharey=True,
                             layout="constrained")
    used_v = [np.flatnonzero(h.sum(axis=1) > 0) for _, h in panels]
    v_hi = max([SA_SPEED_EDGES_KMH[u[-1] + 1] for u in used_v if u.size] + [60.0]) + 5.0
    used_a = [np.flatnonzero(h.sum(axis=0) > 0) for _, h in panels]
    a_lo = min([SA_ACCEL_EDGES_MPS2[u[0]] for u in used_a if u.size] + [-2.0]) - 0.25
    a_hi = max([SA_ACCEL_EDGES_MPS2[u[-1] + 1] for u in used_a if u.size] + [2.0]) + 0.25
    positive = [h[h > 0].min() for _, h in panels if np.any(h > 0)]
    vmin = min(positive) if positive else 1e-6
    vmax = max([float(h.max()) for _, h in panels if h.size] + [vmin * 10])
    im = None
    for ax, (title, h) in zip(axes[0], panels):
        masked = np.ma.masked_less_equal(h.T, 0)
        im = ax.pcolormesh(SA_SPEED_EDGES_KMH, SA_ACCEL_EDGES_MPS2, masked, norm=LogNorm(vmin=vmin, vmax=vmax),
                           cmap="viridis", shading="flat")
        ax.set_title(title, fontsize=10)
        ax.set_xlim(0, v_hi)
        ax.set_ylim(a_lo, a_hi)
        ax.set_xlabel(r"speed $v_k$ [km/h]")
        ax.grid(alpha=0.2)
    axes[0, 0].set_ylabel(r"acceleration $(v_{k+1} - v_k)/\Delta t$ [m/s²]")
    if im is not None:
        fig.colorbar(im, ax=list(axes[0]), shrink=0.95, label="share of samples")
    return _png(fig)
