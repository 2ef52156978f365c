"""The outlook's link study (dissertation §1.5): what delay and packet loss can a rig link take?

"An interesting continuation would be to conduct studies for examining the effect of delays and
lost packages on the driving experience. For example, what is an acceptable delay, both for the
driver and the system, in such a setup can be a research question." Paper B's fibre link measured a
median round trip of 0.22 ms, 99.9 % under 0.27 ms, no drops.

:func:`link_study` drives each cycle (NEDC-1220 and the library's generated urban equivalent
``nedc-1220-urban-eq`` by default) on the simulated rig behind a seeded impairment
(:mod:`tasks.rig.impair`, the simulated clock) of one-way delay d (both directions) and Bernoulli
loss l (both directions), for

* d ∈ {0, 1, 2, 5, 10, 20, 50, 100, 200} ms × l ∈ {0, 0.1, 1, 5, 10} %, each point with 3 seeds
  (a point without a random element — no loss, no jitter — gives the same run for every seed, by
  construction; it is run once and counted for all);
* paper B's regime first: d = 0.22 ms, no loss, beside the unimpaired run (d = 0);
* two drivers: the PI driver as tuned (``none``) and the delay-compensating one (``smith``:
  :class:`tasks.rig.driver.SmithDriver`, Smith predictor and look-ahead by the measured delay).

Each run reports RMSSE, SAE J2951's ER, DR, EER, ASCR, IWR, the excursions outside the trace band, fuel
[l/100 km] and the driven cycle energy [MJ] (J2951's CE of the driven trace), whether it completed,
and the delay and loss the link measured per packet.

**Acceptable** (a point passes when every seed does): the run completed; no excursion outside the
trace tolerance band (:mod:`tasks.rig.trace_band`, the one setting: UNECE R83 ±2 km/h within ±1 s by
default);
and the WLTP drive-trace indices (UN GTR No. 15 Amendment 4; Regulation (EU) 2017/1151 Annex XXI
Sub-Annex 6 as amended by (EU) 2018/1832): −2 % ≤ IWR ≤ +4 % and RMSSE < 1.3 km/h
(:data:`tasks.report.rig.J2951_LIMITS`). SAE J2951 itself sets no limits; ER, DR, EER and ASCR are
reported without a verdict. The **acceptable delay** at a loss rate is the largest swept delay up to
which every point passes (the limit lies between it and the next swept delay).

The impaired link's own limits: the transport guards (``max_rtt_s``, ``max_drops``) stay on the real
socket, which the impairment does not touch (it acts on the simulated clock); the impaired link's
delay and loss are the experiment, so they are measured, not limited, and its abort rule is
``link.silent_s`` (0.5 s of simulated silence: the run stops incomplete).

Runs are independent and seeded: the table is the same for the same seed, on any number of worker
processes.
"""

from __future__ import annotations

import base64
import html
import io
import json
import os
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from equicycle.errors import InputError
from equicycle.jsonable import jsonable
from tasks.rig.tables import write_rows_csv

DELAYS_MS = (0.0, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0, 200.0)
LOSSES_PCT = (0.0, 0.1, 1.0, 5.0, 10.0)
SEEDS = (0, 1, 2)
CYCLES = ("nedc-1220", "nedc-1220-urban-eq")
DRIVERS = ("none", "smith")
#: paper B's regime: median round trip 0.22 ms (paper B, as restated in METHOD.md §9), no loss
PAPER_B_DELAY_MS = 0.22
#: the quick variant (``--quick``, ``reproduce --quick``): NEDC-1220, fewer points, one seed
QUICK = {"cycles": ("nedc-1220",), "delays_ms": (0.0, 50.0, 100.0, 200.0), "losses_pct": (0.0, 5.0),
         "seeds": (0,)}
#: ``equicycle reproduce``'s variant (the full run): both cycles, the delays that decide the answer, three loss
#: rates, one seed, so that the whole reproduction stays within its 5 minutes; ``equicycle study link`` runs
#: the full grid (DELAYS_MS × LOSSES_PCT × SEEDS), the README gives its answer
REPRODUCE = {"cycles": CYCLES, "delays_ms": (0.0, 10.0, 50.0, 100.0, 200.0), "losses_pct": (0.0, 5.0, 10.0),
             "seeds": (0,)}
METRICS = ("rmsse_kmh", "er", "dr", "eer", "ascr", "iwr")


def limits() -> dict[str, Any]:
    """The limits a point is judged by, with their sources."""
    from tasks.report.rig import J2951_LIMITS
    from tasks.rig.trace_band import trace_band

    band = trace_band()  # the one band setting ($EQUICYCLE_TRACE_TOLERANCE; UNECE by default)
    return {"trace_band": {"key": band.key, "label": band.label, "source": band.source},
            "iwr_pct": {"low": J2951_LIMITS["iwr"][0], "high": J2951_LIMITS["iwr"][1], "source": J2951_LIMITS["iwr"][2]},
            "rmsse_kmh": {"high": J2951_LIMITS["rmsse_kmh"][1], "source": J2951_LIMITS["rmsse_kmh"][2]},
            "note": "SAE J2951 sets no limits itself; ER, DR, EER and ASCR are reported without a verdict. The WLTP "
                    "indices are for type approval on the WLTC; on NEDC and its equivalent they are used as the usual "
                    "yardstick."}


@dataclass
class LinkStudy:
    """The study's result: one row per run, the aggregate per point, the acceptable delays."""

    rows: list[dict[str, Any]]
    points: list[dict[str, Any]]
    acceptable: list[dict[str, Any]]
    paper_b: list[dict[str, Any]]
    settings: dict[str, Any]
    plot: str | None = None
    table_csv: str | None = None
    wall_s: float = 0.0
    cpu_s: float = 0.0
    workers: int = 1
    files: list[str] = field(default_factory=list)

    def summary(self) -> dict[str, Any]:
        """The answer in numbers: per driver the acceptable one-way delay at each loss rate (the worst cycle),
        and what compensation buys."""
        out: dict[str, Any] = {}
        for drv in self.settings["drivers"]:
            per_loss = {}
            for loss in self.settings["losses_pct"]:
                vals = [a["acceptable_delay_ms"] for a in self.acceptable if a["driver"] == drv and a["loss_pct"] == loss]
                nxt = [a["first_failing_delay_ms"] for a in self.acceptable if a["driver"] == drv
                       and a["loss_pct"] == loss]
                per_loss[f"{loss:g}"] = {"acceptable_delay_ms": _min_or_none(vals),
                                         "first_failing_delay_ms": _min_or_none([x for x in nxt if x is not None])}
            out[drv] = per_loss
        return out

    def to_dict(self) -> dict[str, Any]:
        return jsonable({"settings": self.settings, "limits": limits(), "paper_b": self.paper_b,
                         "acceptable": self.acceptable, "summary": self.summary(), "points": self.points,
                         "rows": self.rows, "plot": self.plot, "table_csv": self.table_csv, "wall_s": self.wall_s,
                         "cpu_s": self.cpu_s, "workers": self.workers, "files": self.files})


def _min_or_none(vals: Sequence[Any]) -> Any:
    """The smallest of the values; None when one is None (no delay passes) or there are none."""
    if not vals or any(v is None for v in vals):
        return None
    return min(vals)


def plan(cycles: Sequence[str], delays_ms: Sequence[float], losses_pct: Sequence[float], seeds: Sequence[int],
         drivers: Sequence[str], jitter_frac: float = 0.0) -> list[dict[str, Any]]:
    """Every run of the study: paper B's point first, then the sweep; a point without a random
    element runs once (``seed`` None: the same for every seed)."""
    runs = []
    for cyc in cycles:
        for drv in drivers:
            pts = [(PAPER_B_DELAY_MS, 0.0, "paper-b")] + [(d, lo, "sweep") for d in delays_ms for lo in losses_pct]
            for d, lo, kind in pts:
                random = lo > 0 or (jitter_frac > 0 and d > 0)
                for s in (seeds if random else (None,)):
                    runs.append({"cycle": cyc, "driver": drv, "delay_ms": float(d), "loss_pct": float(lo),
                                 "seed": s, "kind": kind, "jitter_ms": float(d) * jitter_frac, "probe": False})
    return runs


#: beyond the sweep: the largest swept delay times these, where a driver passes every swept delay
PROBE_FACTORS = (2, 4, 8)


def probe_plan(points: list[dict[str, Any]], delays_ms: Sequence[float], losses_pct: Sequence[float],
               seeds: Sequence[int], jitter_frac: float = 0.0) -> list[dict[str, Any]]:
    """The runs beyond the sweep: for each cycle and driver that passes every swept delay at no loss and at
    the largest loss rate, those loss rates at the largest swept delay × :data:`PROBE_FACTORS`."""
    top = max(delays_ms)
    if top <= 0:
        return []
    los = sorted({min(losses_pct), max(losses_pct)})
    runs = []
    for cyc, drv in sorted({(p["cycle"], p["driver"]) for p in points}):
        sweep = [p for p in points if p["kind"] == "sweep" and p["cycle"] == cyc and p["driver"] == drv
                 and p["loss_pct"] in los]
        if not sweep or not all(p["acceptable"] for p in sweep):
            continue
        for f in PROBE_FACTORS:
            for lo in los:
                random = lo > 0 or jitter_frac > 0
                for s in (seeds if random else (None,)):
                    runs.append({"cycle": cyc, "driver": drv, "delay_ms": float(top * f), "loss_pct": float(lo),
                                 "seed": s, "kind": "sweep", "jitter_ms": float(top * f) * jitter_frac,
                                 "probe": True})
    return runs


def _run_all(specs: list[dict[str, Any]], vehicle: str, rig_file: str | None, workers: int,
             tick: Callable[[int], None]) -> list[dict[str, Any]]:
    """Every run of ``specs`` (rows in that order) on the simulated rig's compiled loop
    (:func:`tasks.rig.batch.drive_many`), in ``workers`` processes: the plan in contiguous shares (four per
    worker, so that the workers stay busy to the end; a run's row does not depend on which process drives it)."""
    n = len(specs)
    chunks = 1 if workers == 1 else min(n, 4 * workers)
    parts = [list(range(n * w // chunks, n * (w + 1) // chunks)) for w in range(chunks)]
    parts = [p for p in parts if p]
    rows: list[dict[str, Any] | None] = [None] * n
    if len(parts) == 1:
        for i, row in zip(parts[0], run_points([specs[i] for i in parts[0]], vehicle, rig_file,
                                               on_row=lambda: tick(1))):
            rows[i] = row
    else:
        from concurrent.futures import as_completed

        with ProcessPoolExecutor(max_workers=min(workers, len(parts))) as ex:
            futs = {ex.submit(run_points, [specs[i] for i in p], vehicle, rig_file): p for p in parts}
            for f in as_completed(futs):
                for i, row in zip(futs[f], f.result()):
                    rows[i] = row
                tick(len(futs[f]))
    return [r for r in rows if r is not None]


def run_points(specs: list[dict[str, Any]], vehicle: str = "paper-d", rig_file: str | None = None,
               on_row: Callable[[], None] | None = None) -> list[dict[str, Any]]:
    """The study's runs (a worker process calls it): their rows, in order (``on_row`` called after each, in this
    process). Each row's ``wall_s`` and ``cpu_s`` are its share of the call's (the cycles resolved once, the rig's
    constants built once)."""
    from tasks.cycles import resolve_cycle
    from tasks.rig.batch import drive_many
    from tasks.rig.impair import symmetric
    from tasks.rig.params import load_rig_params
    from tasks.vehicle import load_vehicle

    t0, c0 = time.perf_counter(), time.process_time()
    veh = load_vehicle(vehicle)
    cycles = {name: resolve_cycle(name) for name in dict.fromkeys(s["cycle"] for s in specs)}
    base = load_rig_params(rig_file)
    params = []
    for spec in specs:
        imp = symmetric(spec["delay_ms"] / 1e3, spec["loss_pct"] / 100.0, spec["jitter_ms"] / 1e3,
                        seed=spec["seed"] if spec["seed"] is not None else 0)
        params.append(base.with_(link={"impairment": imp.model_dump(mode="json")},
                                 driver={"delay_compensation": spec["driver"]}))
    rows: list[dict[str, Any] | None] = [None] * len(specs)

    def keep(i: int, run: Any) -> None:
        rows[i] = _row(specs[i], run, veh)
        if on_row is not None:
            on_row()

    drive_many([cycles[s["cycle"]] for s in specs], veh, params, on_run=keep)
    wall, cpu = (time.perf_counter() - t0) / len(specs), (time.process_time() - c0) / len(specs)
    return [{**r, "wall_s": wall, "cpu_s": cpu} for r in rows if r is not None]


def run_point(spec: dict[str, Any], vehicle: str = "paper-d", rig_file: str | None = None) -> dict[str, Any]:
    """One run of the study: its row."""
    return run_points([spec], vehicle, rig_file)[0]


def _row(spec: dict[str, Any], run: Any, veh: Any) -> dict[str, Any]:
    """A run's row: the spec, completion, the metrics and what the link measured."""
    from tasks.rig.runner import rig_metrics

    m = rig_metrics(run, veh)
    li = (run.link or {}).get("impairment") or {}
    row: dict[str, Any] = {**spec, "completed": bool(run.completed), "reason": run.reason, "valid": m["valid"],
                           "tolerance_violations": m["tolerance_violations"], "tolerance_band": m["tolerance_band"],
                           "fuel_l_per_100km": m["fuel_l_per_100km"],
                           "fuel_g": m["fuel_g"],
                           "energy_mj": (m["j2951_parts"]["ce_d_j"] / 1e6) if m["valid"] else None,
                           "driven_s": float(run.t_s[-1]) if len(run) else 0.0}
    for k in METRICS:
        row[k] = m["j2951"][k] if m["valid"] else None
    for d in ("up", "down"):
        dd = li.get(d) or {}
        row[f"{d}_packets"] = dd.get("packets")
        row[f"{d}_delay_mean_ms"] = dd.get("delay_mean_ms")
        row[f"{d}_loss_measured_pct"] = None if dd.get("loss_measured") is None else 100.0 * dd["loss_measured"]
    row["held_ticks"] = li.get("held_ticks")
    row["loop_delay_steps"] = li.get("loop_delay_steps")
    row["rtt_echo_median_ms"] = li.get("rtt_echo_median_ms")
    row["acceptable"] = acceptable(row)
    return row


def acceptable(row: dict[str, Any]) -> bool:
    """Completed, inside the trace band, −2 ≤ IWR ≤ 4 %, RMSSE < 1.3 km/h (:func:`limits`)."""
    lim = limits()
    if not row.get("completed") or not row.get("valid"):
        return False
    return (row["tolerance_violations"] == 0 and lim["iwr_pct"]["low"] <= row["iwr"] <= lim["iwr_pct"]["high"]
            and row["rmsse_kmh"] < lim["rmsse_kmh"]["high"])


def _aggregate(rows: list[dict[str, Any]], seeds: Sequence[int]) -> list[dict[str, Any]]:
    """Per (cycle, driver, delay, loss, kind): mean and worst over the seeds; passes when every seed does."""
    groups: dict[tuple, list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault((r["cycle"], r["driver"], r["kind"], r["delay_ms"], r["loss_pct"]), []).append(r)
    out = []
    for (cyc, drv, kind, d, lo), rs in groups.items():
        p: dict[str, Any] = {"cycle": cyc, "driver": drv, "kind": kind, "delay_ms": d, "loss_pct": lo,
                             "probe": bool(rs[0].get("probe")), "runs": len(rs), "seeds": len(seeds) if rs[0]["seed"] is None else len(rs),
                             "deterministic": rs[0]["seed"] is None,
                             "completed": sum(bool(r["completed"]) for r in rs), "acceptable": all(r["acceptable"]
                                                                                                   for r in rs)}
        for k in (*METRICS, "tolerance_violations", "fuel_l_per_100km", "energy_mj", "up_delay_mean_ms",
                  "up_loss_measured_pct", "down_delay_mean_ms", "down_loss_measured_pct"):
            vals = [r[k] for r in rs if r.get(k) is not None]
            p[k] = float(np.mean(vals)) if vals else None
            if k in METRICS or k == "tolerance_violations":
                p[f"{k}_worst"] = (float(max(vals, key=abs)) if k != "tolerance_violations" else float(max(vals))) \
                    if vals else None
        p["reason"] = next((r["reason"] for r in rs if r["reason"]), None)
        out.append(p)
    return out


def _acceptable_delays(points: list[dict[str, Any]], delays: Sequence[float]) -> list[dict[str, Any]]:
    out = []
    keys = sorted({(p["cycle"], p["driver"], p["loss_pct"]) for p in points if p["kind"] == "sweep"},
                  key=lambda x: (x[0], x[1], x[2]))
    for cyc, drv, lo in keys:
        by_d = {p["delay_ms"]: p for p in points if p["kind"] == "sweep" and (p["cycle"], p["driver"], p["loss_pct"])
                == (cyc, drv, lo)}
        best, first_fail, why = None, None, None
        for d in sorted(delays):
            p = by_d.get(d)
            if p is None:
                continue
            if p["acceptable"]:
                best = d
            else:
                first_fail = d
                why = _why(p)
                break
        out.append({"cycle": cyc, "driver": drv, "loss_pct": lo, "acceptable_delay_ms": best,
                    "first_failing_delay_ms": first_fail, "acceptable_delay": delay_text(best, first_fail),
                    "fails_on": why if first_fail is not None else "— (no larger delay tried)"})
    return out


def delay_text(acceptable_ms: float | None, first_failing_ms: float | None) -> str:
    """The acceptable delay as read: ``50 ms``; ``≥ 200 ms (largest tried)`` where no larger delay was
    tried (the limit is above it, not at it); ``none (fails at 0 ms)``."""
    if acceptable_ms is None:
        return "none" + (f" (fails at {first_failing_ms:g} ms)" if first_failing_ms is not None else "")
    if first_failing_ms is None:
        return f"≥ {acceptable_ms:g} ms (largest tried)"
    return f"{acceptable_ms:g} ms"


def _why(p: dict[str, Any]) -> str:
    lim = limits()
    bits = []
    if p["completed"] < p["runs"]:
        bits.append(f"incomplete ({p['reason']})")
    if (p.get("tolerance_violations_worst") or 0) > 0:
        bits.append(f"{p['tolerance_violations_worst']:.0f} excursion(s) outside {lim['trace_band']['label']}")
    iw = p.get("iwr_worst")
    if iw is not None and not lim["iwr_pct"]["low"] <= iw <= lim["iwr_pct"]["high"]:
        bits.append(f"IWR {iw:+.2f} %")
    rm = p.get("rmsse_kmh_worst")
    if rm is not None and rm >= lim["rmsse_kmh"]["high"]:
        bits.append(f"RMSSE {rm:.2f} km/h")
    return "; ".join(bits) or "—"


def link_study(cycles: Sequence[str] = CYCLES, delays_ms: Sequence[float] = DELAYS_MS,
               losses_pct: Sequence[float] = LOSSES_PCT, seeds: Sequence[int] = SEEDS,
               drivers: Sequence[str] = DRIVERS, quick: bool = False, vehicle: str = "paper-d",
               rig_file: str | None = None, jitter_frac: float = 0.0, workers: int | None = None,
               out_dir: str | Path | None = None,
               on_progress: Callable[[int, int], Any] | None = None) -> LinkStudy:
    """Run the study (module docstring); ``quick``: :data:`QUICK`'s points. With ``out_dir`` write
    ``link.json``, ``link.csv``, ``link.png`` and ``link.html`` there."""
    if quick:
        cycles, delays_ms, losses_pct, seeds = (QUICK["cycles"], QUICK["delays_ms"], QUICK["losses_pct"],
                                                QUICK["seeds"])
    _check(cycles, delays_ms, losses_pct, seeds, drivers, jitter_frac)
    from tasks.cycles import resolve_cycle

    for c in cycles:  # a bad cycle is an error before any run
        resolve_cycle(c)
    t0, c0, ch0 = time.perf_counter(), time.process_time(), _children_cpu()
    specs = plan(cycles, delays_ms, losses_pct, seeds, drivers, jitter_frac)
    n_total = len(specs)
    workers = max(1, min(workers or (os.cpu_count() or 1), n_total))
    progress = {"done": 0, "total": n_total}

    def tick(runs: int = 1) -> None:
        progress["done"] += runs
        if on_progress is not None:
            on_progress(progress["done"], progress["total"])

    table = _run_all(specs, vehicle, rig_file, workers, tick)
    points = _aggregate(table, seeds)
    # beyond the sweep: where a driver passes every swept delay, the delay is doubled (PROBE_FACTORS) at no
    # loss and at the largest loss rate (quick: at no loss only), to find where it fails
    probes = probe_plan(points, delays_ms, (min(losses_pct),) if quick else losses_pct, seeds, jitter_frac)
    if probes:
        progress["total"] += len(probes)
        table += _run_all(probes, vehicle, rig_file, workers, tick)
        points = _aggregate(table, seeds)
    acc = _acceptable_delays(points, sorted({*delays_ms, *(p["delay_ms"] for p in probes)}))
    paper_b = _paper_b_rows(points)
    settings = {"cycles": list(cycles), "delays_ms": [float(d) for d in delays_ms],
                "losses_pct": [float(x) for x in losses_pct], "seeds": list(seeds), "drivers": list(drivers),
                "quick": quick, "vehicle": vehicle, "jitter_frac": jitter_frac, "paper_b_delay_ms": PAPER_B_DELAY_MS,
                "impairment": "symmetric: the same one-way delay and Bernoulli loss in both directions; "
                              + ("no jitter" if not jitter_frac else f"normal jitter of {jitter_frac:g} × the delay"),
                "clock": "simulated (tasks/rig/impair.py)", "runs": len(table), "probe_factors": list(PROBE_FACTORS)}
    cpu_children = _children_cpu() - ch0
    study = LinkStudy(table, points, acc, paper_b, settings, workers=workers)
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        study.plot = str(out / "link.png")
        (out / "link.png").write_bytes(fig_link(study))
        study.table_csv = str(out / "link.csv")
        write_rows_csv(table, out / "link.csv")
        study.files = [study.plot, study.table_csv, str(out / "link.json"), str(out / "link.html")]
    study.wall_s = time.perf_counter() - t0
    study.cpu_s = time.process_time() - c0 + cpu_children
    if out_dir is not None:
        out = Path(out_dir)
        (out / "link.json").write_text(json.dumps(study.to_dict(), indent=2, sort_keys=True) + "\n")
        (out / "link.html").write_text(
            "<!DOCTYPE html><html><head><meta charset='utf-8'><title>link study</title><style>body{font-family:"
            "sans-serif;margin:2em} table{border-collapse:collapse;font-size:0.85em} td,th{border:1px solid #ccc;"
            "padding:3px 7px;text-align:right} .bad{color:#b00;font-weight:bold} img{max-width:100%}</style></head>"
            "<body>" + link_section_html(study, heading="Link study (outlook §1.5)") + "</body></html>\n")
    return study


def _children_cpu() -> float:
    """CPU time of the finished worker processes [s] (user + system)."""
    t = os.times()
    return float(t.children_user + t.children_system)


def _check(cycles: Sequence[str], delays: Sequence[float], losses: Sequence[float], seeds: Sequence[int],
           drivers: Sequence[str], jitter_frac: float) -> None:
    if not cycles:
        raise InputError("link study: give at least one cycle")
    if not delays or any(not 0 <= d <= 5000 for d in delays):
        raise InputError(f"link study: delays must be 0 … 5000 ms (got {list(delays)})")
    if not losses or any(not 0 <= x < 100 for x in losses):
        raise InputError(f"link study: loss rates must be from 0 to below 100 % (got {list(losses)})")
    if not seeds or any(int(s) < 0 for s in seeds):
        raise InputError(f"link study: seeds must be 0 or more (got {list(seeds)})")
    bad = [d for d in drivers if d not in DRIVERS]
    if bad or not drivers:
        raise InputError(f"link study: drivers are {', '.join(DRIVERS)} (got {list(drivers)})")
    if not 0 <= jitter_frac <= 1:
        raise InputError(f"link study: jitter fraction must be 0 … 1 (got {jitter_frac})")


def _paper_b_rows(points: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Paper B's regime (0.22 ms, no loss) beside the unimpaired run (0 ms), per cycle and driver."""
    out = []
    for p in points:
        if p["kind"] != "paper-b":
            continue
        base = next((q for q in points if q["kind"] == "sweep" and q["cycle"] == p["cycle"]
                     and q["driver"] == p["driver"] and q["delay_ms"] == 0.0 and q["loss_pct"] == 0.0), None)
        row = {"cycle": p["cycle"], "driver": p["driver"], "delay_ms": p["delay_ms"], "completed": p["completed"] ==
               p["runs"], "acceptable": p["acceptable"]}
        for k in (*METRICS, "fuel_l_per_100km", "tolerance_violations"):
            row[k] = p[k]
            row[f"{k}_unimpaired"] = base[k] if base else None
        row["max_abs_diff"] = {k: (abs(p[k] - base[k]) if base and p[k] is not None and base[k] is not None else None)
                               for k in (*METRICS, "fuel_l_per_100km")}
        row["equal_within_noise"] = bool(base) and _within_noise(p, base)
        out.append(row)
    return out


#: paper B's row equals the unimpaired run "within noise": RMSSE within 0.01 km/h, the J2951 ratings within
#: 0.05 percentage points, fuel within 0.01 l/100 km, the same number of band violations (the noise floor of
#: a 0.44 ms round trip against the 10 ms step: a 4 % weight on the old command in one step per command change)
NOISE = {"rmsse_kmh": 0.01, "er": 0.05, "dr": 0.05, "eer": 0.05, "ascr": 0.05, "iwr": 0.05, "fuel_l_per_100km": 0.01}


def _within_noise(p: dict[str, Any], base: dict[str, Any]) -> bool:
    if p["tolerance_violations"] != base["tolerance_violations"]:
        return False
    return all(p[k] is not None and base[k] is not None and abs(p[k] - base[k]) <= tol for k, tol in NOISE.items())


#: the plotted metrics: (key, label, limits to draw)
PANELS = (("rmsse_kmh", "RMSSE [km/h]", ("rmsse",)), ("iwr", "IWR [%]", ("iwr",)), ("er", "ER [%]", ()),
          ("eer", "EER [%]", ()), ("ascr", "ASCR [%]", ()), ("tolerance_violations", "band violations [-]", ("band",)),
          ("fuel_l_per_100km", "fuel [l/100 km]", ()), ("dr", "DR [%]", ()))


def fig_link(study: LinkStudy | dict[str, Any]) -> bytes:
    """Delay against each metric, one line per loss rate (solid: PI driver, dashed: Smith predictor), one column
    per cycle, the limits drawn; an incomplete or unacceptable point is ringed red."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    points = study.points if isinstance(study, LinkStudy) else study["points"]
    settings = study.settings if isinstance(study, LinkStudy) else study["settings"]
    lim = study["limits"] if isinstance(study, dict) and "limits" in study else limits()
    band_label = lim["trace_band"]["label"]
    cycles, losses = settings["cycles"], settings["losses_pct"]
    rows_n = (len(PANELS) + 1) // 2
    fig, axs = plt.subplots(rows_n, 2 * len(cycles), figsize=(4.6 * 2 * len(cycles), 2.9 * rows_n), dpi=90,
                            squeeze=False, constrained_layout=True)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    handles: dict[str, Any] = {}
    for j, cyc in enumerate(cycles):
        for i, (key, label, lims) in enumerate(PANELS):
            ax = axs[i // 2][2 * j + i % 2]
            for li, lo in enumerate(losses):
                for drv, ls in (("none", "-"), ("smith", "--")):
                    pts = sorted((p for p in points if p["kind"] == "sweep" and p["cycle"] == cyc and p["driver"] == drv
                                  and p["loss_pct"] == lo), key=lambda p: p["delay_ms"])
                    if not pts:
                        continue
                    x = np.array([p["delay_ms"] for p in pts])
                    y = np.array([np.nan if p[key] is None else p[key] for p in pts], dtype=float)
                    lbl = f"loss {lo:g} %, {'PI driver' if drv == 'none' else 'Smith predictor'}"
                    (ln,) = ax.plot(x, y, ls, marker="o", ms=3, color=colours[li % len(colours)], label=lbl)
                    handles.setdefault(lbl, ln)
                    bad = np.array([not p["acceptable"] for p in pts])
                    if bad.any():
                        (rr,) = ax.plot(x[bad], np.nan_to_num(y[bad]), "o", ms=8, mfc="none", mec="red")
                        handles.setdefault("not acceptable (any limit, any seed)", rr)
            if "rmsse" in lims:
                handles.setdefault(f"limit: WLTP RMSSE < 1.3 km/h; −2 ≤ IWR ≤ +4 %; no excursion outside {band_label}",
                                   ax.axhline(lim["rmsse_kmh"]["high"], color="red", lw=1, ls=":"))
            if "iwr" in lims:
                ax.axhline(lim["iwr_pct"]["high"], color="red", lw=1, ls=":")
                ax.axhline(lim["iwr_pct"]["low"], color="red", lw=1, ls=":")
            if "band" in lims:
                ax.axhline(0, color="red", lw=1, ls=":")
            ax.set_xscale("symlog", linthresh=1.0)
            ax.set_xlim(left=0)
            ax.set_xlabel("one-way delay, both ways [ms]")
            ax.set_ylabel(label if key != "tolerance_violations" else f"excursions, {band_label}"
                          .replace(" within", "\nwithin"))
            ax.grid(alpha=0.3)
            ax.set_title(cyc, fontsize=9)
    fig.legend(list(handles.values()), list(handles), loc="outside lower center", ncol=3, fontsize=8)
    fig.suptitle("The rig link's delay and loss on the simulated clock: solid PI driver, dashed Smith predictor")
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return buf.getvalue()


def _fmt(v: Any) -> str:
    if v is None:
        return "—"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def summary_sentences(study: LinkStudy | dict[str, Any]) -> list[str]:
    """The answer, one sentence per driver (the worst cycle), for the page and the README."""
    d = study.to_dict() if isinstance(study, LinkStudy) else study
    out = []
    names = {"none": "the PI driver as tuned", "smith": "the Smith-predictor driver"}
    for drv, per_loss in d["summary"].items():
        bits = []
        for lo, v in per_loss.items():
            a, f = v["acceptable_delay_ms"], v["first_failing_delay_ms"]
            txt = delay_text(a, f) + (f" (fails at {f:g} ms)" if a is not None and f is not None else "")
            bits.append(f"loss {lo} %: {txt}")
        out.append(f"{names.get(drv, drv)}: acceptable one-way delay " + "; ".join(bits))
    return out


def link_section_html(study: LinkStudy | dict[str, Any], heading: str = "Beyond the papers: what delay can a rig "
                      "link take? (outlook §1.5)") -> str:
    """An HTML section (heading, text, paper B's row, the acceptable delays, the points, the figure)."""
    d = study.to_dict() if isinstance(study, LinkStudy) else study
    e = html.escape
    lim = d["limits"]
    parts = [f"<h2>{e(heading)}</h2>" if heading else "",
             f"<p>{e(', '.join(d['settings']['cycles']))} on the simulated rig behind a seeded link impairment on the "
             f"simulated clock ({e(d['settings']['impairment'])}); one-way delays "
             f"{e(', '.join(f'{x:g}' for x in d['settings']['delays_ms']))} ms × loss "
             f"{e(', '.join(f'{x:g}' for x in d['settings']['losses_pct']))} %, seeds "
             f"{e(', '.join(map(str, d['settings']['seeds'])))}; the PI driver as tuned and a Smith-predictor driver "
             f"with look-ahead by the measured delay. A point is acceptable when every run completed, stayed inside "
             f"the trace band ({e(lim['trace_band']['label'])}; {e(lim['trace_band']['source'])}) and met "
             f"{e(lim['iwr_pct']['source'])} and RMSSE &lt; {lim['rmsse_kmh']['high']:g} km/h. {e(lim['note'])} "
             f"{d['settings']['runs']} runs, {d['wall_s']:.0f} s wall, {d['cpu_s']:.0f} s CPU on {d['workers']} "
             f"worker(s).</p>", "<ul>" + "".join(f"<li>{e(s)}</li>" for s in summary_sentences(d)) + "</ul>"]
    pb_cols = ["cycle", "driver", "delay_ms", "rmsse_kmh", "rmsse_kmh_unimpaired", "iwr", "iwr_unimpaired",
               "fuel_l_per_100km", "fuel_l_per_100km_unimpaired", "tolerance_violations", "equal_within_noise"]
    parts.append("<p><b>Paper B's regime (0.22 ms one way, no loss) beside the unimpaired link</b></p><table><tr>"
                 + "".join(f"<th>{e(c)}</th>" for c in pb_cols) + "</tr>")
    for r in d["paper_b"]:
        parts.append("<tr>" + "".join(f"<td>{e(_fmt(r.get(c)))}</td>" for c in pb_cols) + "</tr>")
    parts.append("</table>")
    acc_cols = ["cycle", "driver", "loss_pct", "acceptable_delay", "first_failing_delay_ms", "fails_on"]
    parts.append("<p><b>Acceptable one-way delay per loss rate</b></p><table><tr>"
                 + "".join(f"<th>{e(c)}</th>" for c in acc_cols) + "</tr>")
    for r in d["acceptable"]:
        parts.append("<tr>" + "".join(f"<td>{e(_fmt(r.get(c)))}</td>" for c in acc_cols) + "</tr>")
    parts.append("</table>")
    pt_cols = ["cycle", "driver", "delay_ms", "loss_pct", "seeds", "completed", "rmsse_kmh", "er", "dr", "eer", "ascr",
               "iwr", "tolerance_violations", "fuel_l_per_100km", "energy_mj", "up_delay_mean_ms",
               "up_loss_measured_pct", "acceptable"]
    parts.append("<p><b>Every point (mean over its seeds)</b></p><table><tr>"
                 + "".join(f"<th>{e(c)}</th>" for c in pt_cols) + "</tr>")
    for p in d["points"]:
        cls = "" if p["acceptable"] else " class='bad'"
        parts.append(f"<tr{cls}>" + "".join(f"<td>{e(_fmt(p.get(c)))}</td>" for c in pt_cols) + "</tr>")
    parts.append("</table>")
    img = base64.b64encode(fig_link(d)).decode()
    parts.append(f"<img alt='link study' src='data:image/png;base64,{img}'>")
    return "".join(parts)


__all__ = ["CYCLES", "DELAYS_MS", "DRIVERS", "LOSSES_PCT", "LinkStudy", "PAPER_B_DELAY_MS", "QUICK", "SEEDS",
           "REPRODUCE", "acceptable", "delay_text", "fig_link", "limits", "link_section_html", "link_study", "plan",
           "reproduce_study", "run", "run_point",
           "summary_sentences"]


def reproduce_study(quick: bool, out_dir: str | Path, workers: int | None = None) -> LinkStudy:
    """The study as ``equicycle reproduce`` runs it: :data:`QUICK` with ``--quick``, else :data:`REPRODUCE`
    (reproduce runs it in a process of its own beside the other sections, on one worker)."""
    if quick:  # (link_study's own quick variant)
        return link_study(quick=True, workers=workers, out_dir=out_dir)
    return link_study(REPRODUCE["cycles"], REPRODUCE["delays_ms"], REPRODUCE["losses_pct"], REPRODUCE["seeds"],
                      workers=workers, out_dir=out_dir)


#: the study's step, by the name every study's step has
run = link_study
