"""The order report's cycle-quality section (issue 33): every delivered cycle's drivability beside its
candidate's and the category's drives', its change, its realism against the category's chain, the
order's quality bounds, and the candidates replaced and why. The figures are :mod:`tasks.quality`'s."""

from __future__ import annotations

import html
from typing import Any

from tasks.quality import change_summary, quality_rows

INTRO = ("Drivability, change and realism of each equivalent (EqDC), beside its candidate (CDC) and the "
         "category's drives (per figure the median over the drives weighted by their distance, so the column "
         "stands for where the fleet's kilometres are driven, not for its many short hops). ‖Δ²v‖² is paper D's cost (second differences at Δt = 1 s) per km; jerk "
         "j<sub>k</sub> = (v<sub>k+1</sub> − 2v<sub>k</sub> + v<sub>k−1</sub>)/Δt²; RPA = Σ v a⁺ Δt / x<sub>tot</sub>; "
         "sign changes count flips between a &gt; 0.1 and a &lt; −0.1 m/s². Realism uses the category's chain: "
         "the share of the cycle's (v, a) states and transitions the fleet never visited or made (a candidate is "
         "0 % by construction), and the Hellinger distance of the speed–acceleration frequency distributions on "
         "5 km/h × 0.5 m/s² bins (0 = the same, 1 = disjoint). Definitions: the docs' quality page.")


def _table(rows: list[dict[str, str]]) -> str:
    e = html.escape
    head = "<tr><th>figure</th><th>unit</th><th>EqDC</th><th>CDC</th><th>category's drives</th></tr>"
    body = "".join(f"<tr><td>{e(r['figure'])}</td><td>{e(r['unit'])}</td><td>{e(r['cycle'])}</td>"
                   f"<td>{e(r['input'])}</td><td>{e(r['fleet'])}</td></tr>" for r in rows)
    return f"<div class='tw'><table>{head}{body}</table></div>"


def _guards(g: dict[str, Any] | None) -> str:
    if not g:
        return ""
    tol = g.get("braking_tol_kmh")
    bits = [f"braking samples within ±{tol:g} km/h of the candidate: {g.get('braking')}" if tol is not None else "",
            f"no sample above the candidate's peak {g.get('peak_cap_kmh', 0):.1f} km/h: {g.get('peak')}"]
    return "<p>Objective's guards: " + html.escape("; ".join(b for b in bits if b)) + ".</p>"


def _bounds(q: dict[str, Any]) -> str:
    b = q.get("bounds")
    if not b:
        return ""
    return "<p>Order's quality bounds: " + html.escape("; ".join(
        f"{x['bound']}: {'held' if x['held'] else 'NOT held'} ({x['why']})" for x in b)) + ".</p>"


def _replaced(attempts: list[dict[str, Any]] | None) -> str:
    failed = [a for a in (attempts or [])[:-1] if a.get("error")]
    if not failed:
        return ""
    return (f"<p>{len(failed)} candidate(s) replaced before this one: " + html.escape(
        "; ".join(f"seed {a.get('seed')}: {a.get('error')}" for a in failed)) + ".</p>")


def _above_fleet(q: dict[str, Any]) -> str:
    r = q.get("realism") or {}
    if not r.get("above_fleet_p99"):
        return ""
    return (f"<p class='bad'>Peak speed {r['peak_speed_kmh']:.1f} km/h is above the category's 99th-percentile speed "
            f"{r['fleet_p99_speed_kmh']:.1f} km/h: the equivalent drives faster than 99 % of the fleet's samples "
            "(set <code>quality.max_peak_speed_kmh: fleet-p99</code> in the order to replace such cycles).</p>")


def quality_html(doc: dict[str, Any]) -> str:
    """The section's HTML; empty when no cycle carries a quality section."""
    cycles = [c for c in doc.get("cycles") or [] if c.get("quality")]
    if not cycles:
        return ""
    bounds = (doc.get("meta") or {}).get("quality_bounds") or {}
    n_rep = sum(max(0, len(c.get("attempts") or []) - 1) for c in doc.get("cycles") or [])
    head = (f"<p>Quality bounds of the order: {html.escape(', '.join(f'{k} = {v}' for k, v in bounds.items()))}; "
            f"{n_rep} candidate(s) replaced in all (a transformation that failed, or an equivalent that broke a "
            "bound).</p>" if bounds else f"<p>The order sets no quality bounds; {n_rep} candidate(s) replaced after "
            "a failed transformation.</p>")
    parts = ["<h2>6a. Cycle quality: drivability, change and realism</h2>", f"<p>{INTRO}</p>", head]
    for c in cycles:
        q = c["quality"]
        parts += [f"<h3>{html.escape(c['name'])}</h3>", _table(quality_rows(q)),
                  f"<p>{html.escape(change_summary(q))}</p>", _above_fleet(q), _guards(c.get("guards")), _bounds(q),
                  _replaced(c.get("attempts"))]
    return "".join(parts)
