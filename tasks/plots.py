"""Plots shared by the stages (matplotlib, Agg backend): speed traces with modes marked."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from equicycle.units import KMH_PER_MPS
from tasks.vehicle import BRAKING, TRACTION, Vehicle, modes  # noqa: E402


def check_image_path(out: str | Path) -> Path:
    """``out`` as a Path if matplotlib can write its suffix, else an InputError (call before long work)."""
    from equicycle.errors import InputError

    out = Path(out)
    formats = sorted(plt.figure().canvas.get_supported_filetypes())
    plt.close("all")
    suffix = out.suffix.lower().lstrip(".")
    if suffix not in formats:
        raise InputError(f"plot file {out}: cannot write a {out.suffix or 'suffix-less'!s} image; "
                         f"use a name ending in .png or .svg (or one of {', '.join(formats)})", where=str(out))
    return out


def _shade(ax, t, mask, color, label):
    """Shade the time spans where ``mask`` is true (one span per run)."""
    if not mask.any():
        return
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(int), [0]])))
    first = True
    dt = t[1] - t[0] if t.size > 1 else 1.0
    for s, e in zip(edges[::2], edges[1::2]):
        ax.axvspan(t[s] - dt, t[e - 1], color=color, alpha=0.25, lw=0, label=label if first else None)
        first = False


def plot_cycle(t_s: np.ndarray, speed_mps: np.ndarray, veh: Vehicle, out: str | Path, title: str = "",
               dt_s: float = 1.0, overlays: Sequence[tuple[str, np.ndarray, np.ndarray]] = (),
               grade: np.ndarray | None = None, phases: Sequence[dict] = ()) -> Path:
    """Speed [km/h] over time with traction (and braking) regions shaded, as in paper D's figures.

    ``overlays`` are extra (label, t_s, speed_mps) traces drawn on top (e.g. original vs
    transformed); ``phases`` (a cycle's ``{name, start_s, end_s}``) are marked by dotted lines
    at their boundaries and named at the top.
    """
    out = check_image_path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    m = modes(veh, speed_mps, dt_s, grade=grade)  # a graded cycle's modes are those on its slope
    fig, ax = plt.subplots(figsize=(11, 3.6), dpi=110)
    _shade(ax, t_s, m == TRACTION, "tab:green", "traction")
    _shade(ax, t_s, m == BRAKING, "tab:red", "braking")
    ax.plot(t_s, speed_mps * KMH_PER_MPS, color="black", lw=1.0, label=title or "speed")
    for label, t2, v2 in overlays:
        ax.plot(t2, np.asarray(v2) * KMH_PER_MPS, lw=1.0, label=label)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("speed [km/h]")
    ax.set_xlim(t_s[0], t_s[-1])
    ax.set_ylim(bottom=0)
    for k, ph in enumerate(phases):
        if k:
            ax.axvline(float(ph["start_s"]), color="0.4", ls=":", lw=0.9)
        ax.text(0.5 * (float(ph["start_s"]) + float(ph["end_s"])), 0.98, str(ph["name"]), ha="center", va="top",
                fontsize=7, color="0.3", transform=ax.get_xaxis_transform())
    if title:
        ax.set_title(title)
    # outside the axes, to the right: a legend over the trace hides data
    ax.legend(loc="upper left", bbox_to_anchor=(1.005, 1.0), borderaxespad=0.0, fontsize=8, frameon=False)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)
    return out
