"""The reproduce page's figures (PNG bytes): traces, traction regions shaded, the fuel scatter, round trips, a
transition probability matrix. Legends sit outside the axes, right of the plot, so that they never cover data."""

from __future__ import annotations

import io
from collections.abc import Callable
from typing import Any

import numpy as np

from equicycle.units import KMH_PER_MPS


def png(fig_fn: Callable[..., Any], *args: Any, **kw: Any) -> bytes:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig = fig_fn(*args, **kw)
    fig.savefig(buf, format="png", dpi=90, bbox_inches="tight")
    plt.close(fig)
    return buf.getvalue()


def trace(before: Any, after: Any, title: str, segment: tuple[int, int] | None = None, also: Any = None,
          labels: tuple[str, str] = ("transformed", ""), extra: tuple[Any, str] | None = None):
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 2.8))
    ax.plot(before.t_s, before.speed_mps * KMH_PER_MPS, color="0.55", lw=0.9, label=before.name)
    ax.plot(after.t_s, after.speed_mps * KMH_PER_MPS, color="C3", lw=0.9, label=labels[0])
    if also is not None:
        ax.plot(also.t_s, also.speed_mps * KMH_PER_MPS, color="C0", lw=0.8, ls="--", label=labels[1])
    if extra is not None:
        ax.plot(extra[0].t_s, extra[0].speed_mps * KMH_PER_MPS, color="C2", lw=0.8, ls=":", label=extra[1])
    if segment is not None:
        ax.axvspan(*segment, color="C2", alpha=0.2, label="inserted segment")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("speed [km/h]")
    ax.set_title(title, fontsize=10)
    _legend_outside(ax)
    ax.grid(alpha=0.3)
    return fig


def _legend_outside(ax: Any) -> None:
    """The legend right of the axes, top-aligned: off the data whatever the trace does."""
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, frameon=False)


def traction_regions(cycle: Any, veh: Any, title: str):
    """Speed with the traction samples shaded (paper C Figs. 1–2)."""
    import matplotlib.pyplot as plt

    from tasks.vehicle import TRACTION, modes

    v = cycle.speed_mps
    md = modes(veh, v, cycle.dt_s)
    fig, ax = plt.subplots(figsize=(9, 2.6))
    t = cycle.t_s
    ax.fill_between(t, 0, v * KMH_PER_MPS, where=md == TRACTION, step="pre", color="C1", alpha=0.35,
                    label="traction")
    ax.plot(t, v * KMH_PER_MPS, color="k", lw=0.8, label=cycle.name)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("speed [km/h]")
    ax.set_title(title, fontsize=10)
    _legend_outside(ax)
    ax.grid(alpha=0.3)
    return fig


def fuel_vs_total(rows: list[dict[str, Any]]):
    """Fuel per distance against the total MTF, each normalised by its maximum (paper C Fig. 7)."""
    import matplotlib.pyplot as plt

    x = np.asarray([r["mtf_total_n"] for r in rows], dtype=float)
    y = np.asarray([r["fuel_g_per_km"] for r in rows], dtype=float)
    fig, ax = plt.subplots(figsize=(5, 3.6))
    ax.scatter(x / x.max(), y / y.max(), s=14, color="C0")
    r = float(np.corrcoef(x, y)[0, 1]) if x.size > 1 else float("nan")
    ax.set_xlabel("total MTF / max [-]")
    ax.set_ylabel("fuel per distance / max [-]")
    ax.set_title(f"fuel against the total MTF ({x.size} cycles, r = {r:.2f})", fontsize=10)
    ax.grid(alpha=0.3)
    return fig


def boxplot(rows: list[dict[str, Any]]):
    import matplotlib.pyplot as plt

    keys = [("mtf_air_n", "F̄_air"), ("mtf_roll_n", "F̄_roll"), ("mtf_m_n", "F̄_m"), ("mtf_total_n", "MTF"),
            ("fuel_g_per_km", "fuel/km")]
    data, labels = [], []
    for k, label in keys:
        x = np.asarray([r[k] for r in rows if r.get(k) is not None], dtype=float)
        if x.size:
            data.append(x / x.max())
            labels.append(label)
    fig, ax = plt.subplots(figsize=(6, 3))
    ax.boxplot(data)
    ax.set_xticks(range(1, len(labels) + 1), labels)
    ax.set_ylabel("normalised by the maximum")
    ax.grid(alpha=0.3)
    return fig


def hist(series: list[tuple[np.ndarray, str]]):
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 2.8))
    for a, label in series:
        ax.hist(a, bins=100, log=True, histtype="step", label=f"{label} ({a.size})")
    ax.axvline(0.5, color="k", lw=0.7, ls="--")
    ax.set_xlabel("round trip [ms]")
    ax.set_ylabel("packets")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    return fig


def rtt_series(series: list[tuple[np.ndarray, str]]):
    """The round trip of every packet against its number (paper B Fig. 8), one panel per series."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(series), 1, figsize=(9, 2.2 * len(series)), squeeze=False)
    for ax, (a, label) in zip(axes[:, 0], series):
        ax.plot(np.arange(a.size), a, ".", ms=1.5, color="C0")
        ax.axhline(0.5, color="k", lw=0.7, ls="--")
        ax.set_yscale("log")
        ax.set_ylabel("round trip [ms]")
        ax.set_title(f"{label}: {a.size} packets", fontsize=9)
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("packet")
    fig.tight_layout()
    return fig


def tpm_probabilities(tpm: Any, v_max_kmh: float = 12.0, title: str = ""):
    """The transition probabilities p_ij of the states up to ``v_max_kmh`` (paper C Fig. 10): row i the state
    now, column j the next, both ordered by speed and then acceleration; a grid line between speed bins, so
    each block is the sub-matrix from one speed to another."""
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm

    n = int(np.searchsorted(np.arange(tpm.n_speed) * tpm.speed_bin_mps * KMH_PER_MPS, v_max_kmh, side="right"))
    keep = np.arange(n * tpm.n_accel)
    sub = tpm.to_scipy()[keep][:, keep].toarray().astype(float)
    rs = np.asarray(tpm.row_sums(), dtype=float)[keep]
    with np.errstate(invalid="ignore", divide="ignore"):
        p = sub / rs[:, None]
    used = np.flatnonzero((sub.sum(axis=0) + sub.sum(axis=1)) > 0)
    p = p[np.ix_(used, used)]
    p[p == 0] = np.nan
    fig, ax = plt.subplots(figsize=(6.4, 5.6))
    mesh = ax.imshow(p, norm=LogNorm(vmin=max(np.nanmin(p), 1e-4), vmax=1.0), cmap="viridis", interpolation="nearest")
    fig.colorbar(mesh, ax=ax, label="p_ij")
    bins = tpm.speed_bin_of(keep[used])
    for k in np.flatnonzero(np.diff(bins)) + 0.5:
        ax.axhline(k, color="0.8", lw=0.4)
        ax.axvline(k, color="0.8", lw=0.4)
    ax.set_xlabel("next state j (speed, then acceleration)")
    ax.set_ylabel("state i (speed, then acceleration)")
    ax.set_title(title or f"transition probabilities, states up to {v_max_kmh:g} km/h", fontsize=10)
    return fig
