"""Plots of a transformation: original vs transformed speed, traction of the result shaded (paper D Figs. 2–6)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tasks.cycles import Cycle
from tasks.plots import plot_cycle
from tasks.vehicle import Vehicle


def plot_transform(original: Cycle, transformed: Cycle, veh: Vehicle, out: str | Path, title: str = "",
                   segments: list[tuple[int, int]] | None = None) -> Path:
    """Transformed trace (black, traction/braking shaded) with the original overlaid. Writes ``out``."""
    overlays = [("original", original.t_s, original.speed_mps)]
    for k0, k1 in segments or []:
        t = transformed.t_s[k0:k1 + 1]
        overlays.append((f"inserted {t[0]:g}–{t[-1]:g} s", t, transformed.speed_mps[k0:k1 + 1]))
    return plot_cycle(transformed.t_s, np.asarray(transformed.speed_mps), veh, out,
                      title=title or f"{original.name}: transformed", dt_s=transformed.dt_s, overlays=overlays)
