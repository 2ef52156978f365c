"""``equicycle transform``: transform a cycle to equivalence targets (paper D)."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Optional

import typer

from equicycle.cli.options import DT, RESAMPLE, STRICT, read_cycle_arg
from equicycle.cli.output import console, emit_json, err_console, table
from equicycle.errors import InputError
from tasks.cycles import read_cycle
from tasks.vehicle import KMH, load_vehicle

#: how the measures are shown: key → (name, unit, factor from SI)
_SHOWN = {"alpha": ("α", "m²/s²", 1.0), "beta": ("β", "-", 1.0), "gamma": ("γ", "m/s²", 1.0),
          "delta": ("δ", "m/s²", 1.0), "p_avg_w": ("P_avg", "kW", 1e-3), "e_recup_j": ("E_recup", "MJ", 1e-6),
          "p_max_w": ("P_max", "kW", 1e-3)}
#: targets that are upper bounds
_BOUNDS = ("p_max_w",)


def _target_rows(res: Any) -> list[dict[str, Any]]:
    """The table of targets against what the transformed cycle achieved (a bound as "≤ 40 kW: holds")."""
    rows = []
    for k in res.target:
        name, unit, f = _SHOWN.get(k, (k, "", 1.0))
        t, a = res.target[k] * f, res.achieved[k] * f
        if k in _BOUNDS:  # a bound holds or not: "≤ 40 kW: holds", never a negative "rel_dev" that reads as a miss
            ok = res.achieved[k] <= res.target[k] * (1 + 1e-6)
            check = f"≤ {t:.6g} {unit}: {'holds' if ok else 'VIOLATED'}"
            t_shown: object = f"≤ {t:.6g}"
        else:
            check, t_shown = f"rel. dev. {res.rel_dev[k]:+.2e}", t
        rows.append({"measure": f"{name} [{unit}]" if unit else name, "target": t_shown, "achieved": a, "check": check})
    return rows


def transform_cmd(
    cycle: str = typer.Argument(..., help="cycle to transform: library name or CSV/Parquet file"),
    out: Path = typer.Option(..., "--out", help="output cycle file: .parquet or .csv (the suffix names the format)"),
    target: Optional[str] = typer.Option(None, "--target", help="take α, β, γ from this cycle (name or file)"),
    alpha: Optional[float] = typer.Option(None, "--alpha", help="α′ [m²/s²]"),
    beta: Optional[float] = typer.Option(None, "--beta", help="β′ [-]"),
    gamma: Optional[float] = typer.Option(None, "--gamma", help="γ′ [m/s²]"),
    p_avg: Optional[float] = typer.Option(None, "--p-avg", help="P′_avg over the whole cycle [W]"),
    e_recup: Optional[float] = typer.Option(None, "--e-recup", help="E′_recup, energy lost in braking [J]"),
    p_max: Optional[float] = typer.Option(None, "--p-max", help="upper bound P′_max on the power [W]"),
    delta: Optional[float] = typer.Option(None, "--delta", help="δ′, the grade component [m/s²] (F̄_grade = m δ; "
                                                                "CYCLE needs a grade_frac column)"),
    insert: list[Path] = typer.Option([], "--insert", help="speed segment file (t_s, speed_*) to fix; repeatable"),
    at: list[float] = typer.Option([], "--at", help="start time [s] of each --insert, in order"),
    vehicle: str = typer.Option("paper-d", "--vehicle", help="preset name (paper-d, passat-2009) or a YAML/JSON file"),
    method: str = typer.Option("nlp", "--method", help="nlp (CasADi + IPOPT), three-step (paper C §5.4 as written: only traction speeds move) or three-step-shape (ours, mode-keeping; both α, β, γ only)"),
    v_max_kmh: float = typer.Option(180.0, "--v-max-kmh", help="speed bound of the free samples [km/h]"),
    decel_max: Optional[float] = typer.Option(None, "--decel-max", help="optional deceleration limit [m/s²]"),
    cost: str = typer.Option("smooth", "--objective", "--cost",
                             help="smooth (default), near, change, paper-d or paper-d-budget: see `equicycle "
                                  "transform --help` and the docs' quality page for what each trades"),
    deviation_weight: Optional[float] = typer.Option(None, "--deviation-weight",
                                                     help="λ of Σ(v − v_start)² in the objective [1/s⁴] "
                                                          "(default: the objective's own)"),
    braking_tol_kmh: Optional[float] = typer.Option(None, "--braking-tol-kmh",
                                                    help="smooth/near: hold the braking samples within this "
                                                         "of the input unless the targets cannot be met so "
                                                         "[km/h] (default: not held, weighted ×10)"),
    braking_weight: float = typer.Option(10.0, "--braking-weight",
                                         help="smooth/near: weight of a braking sample's change against a "
                                              "traction sample's"),
    peak_cap: bool = typer.Option(True, "--peak-cap/--no-peak-cap",
                                  help="smooth/near: no sample above the input's peak unless the targets "
                                       "cannot be met so"),
    plot: Optional[Path] = typer.Option(None, "--plot", help="write original vs transformed as PNG/SVG"),
    dt: Optional[float] = DT, resample: bool = RESAMPLE, strict: bool = STRICT,
    json_out: bool = typer.Option(False, "--json", help="machine-readable output on stdout"),
) -> None:
    """Transform CYCLE so that α, β, γ (and optionally P_avg, E_recup, P_max) equal the targets.

    Every sample keeps its operating mode, idle and inserted segments stay fixed, a_max(v) holds.
    α, β, γ not given (and no --target) default to CYCLE's own values. A CYCLE with a grade is
    transformed on it: by time (the grade stays with the samples) or, with a distance_m column,
    by distance (the road stays where it is and the trace moves along it). An infeasible target
    exits non-zero without writing the output file.
    """
    from equicycle.cli.outfile import data_file_out
    from tasks.transform import targets_from_cycle  # scipy.optimize, CasADi: only when
    from tasks.transform.plots import plot_transform  # transforming (CLI start-up)
    from tasks.transform.step import transform_and_write

    out, _ = data_file_out(out, what="transformed cycle file")  # before the solve: x.txt is refused now
    veh = load_vehicle(vehicle)
    c = read_cycle_arg(cycle, dt, resample, strict)
    if plot is not None:  # a bad plot name fails now, not after the solve and the output file
        from tasks.plots import check_image_path

        check_image_path(plot)
    if len(insert) != len(at):
        raise InputError(f"{len(insert)} --insert file(s) but {len(at)} --at time(s); give one --at per --insert")
    targets = targets_from_cycle(read_cycle_arg(target, dt, resample, strict) if target else c, veh)
    targets.update({k: float(val) for k, val in (("alpha", alpha), ("beta", beta), ("gamma", gamma), ("p_avg_w", p_avg),
                    ("e_recup_j", e_recup), ("p_max_w", p_max), ("delta", delta)) if val is not None})
    inserts = [(read_cycle(f).speed_mps, float(t)) for f, t in zip(insert, at)]
    opts = _options(v_max_kmh, decel_max, cost, deviation_weight, peak_cap, braking_weight, braking_tol_kmh)
    # the file as named, in the format its suffix names in any case (x.CSV: CSV, the name kept)
    done = transform_and_write(c, targets, veh, out, inserts=inserts, method=method, options=opts)
    res, p = done.result, done.paths[0]
    doc = {**done.to_dict(), "warnings": res.extra.get("warnings", [])}
    for w in doc["warnings"]:
        err_console.print(f"warning: {w}", soft_wrap=True)
    if plot is not None:
        doc["plot"] = str(plot_transform(c, res.cycle, veh, plot, segments=res.extra.get("segments")))
    if json_out:
        emit_json(doc)
        return
    console.print(table(_target_rows(res), title=f"{c.name} → {res.status} ({method}, {res.iterations} it, {res.solve_s:.2f} s)",
                        fmt={"target": ".6g", "achieved": ".6g"}))
    console.print(f"modes kept: {res.modes_kept}; a_max respected: {res.a_max_ok}; wrote {p}")
    _print_quality(done)


def _options(v_max_kmh: float, decel_max: Optional[float], cost: str, deviation_weight: Optional[float],
             peak_cap: bool, braking_weight: float, braking_tol_kmh: Optional[float]) -> object:
    """The transformation's options from the command line (km/h at the edge, SI inside)."""
    from tasks.transform import TransformOptions

    return TransformOptions(v_max_mps=v_max_kmh * KMH, decel_max_mps2=decel_max, cost=cost,
                            deviation_weight=deviation_weight, peak_cap=peak_cap, braking_weight=braking_weight,
                            braking_tol_mps=None if braking_tol_kmh is None else braking_tol_kmh * KMH)


def _print_quality(done: object) -> None:
    """The cycle-quality section (tasks.quality) and what the objective's guards did."""
    from tasks.quality import change_summary, quality_rows

    q = getattr(done, "quality", None)
    if not q:
        return
    console.print(table([{k: r[k] for k in ("figure", "unit", "cycle", "input")} for r in quality_rows(q)],
                        title="cycle quality (tasks.quality): the transformed cycle beside its input"))
    console.print(change_summary(q), soft_wrap=True)
    g = done.result.extra.get("guards") or {}
    for key, what in (("braking", f"braking samples within ±{g.get('braking_tol_kmh') or 0:g} km/h"),
                      ("peak", f"no sample above the input's peak {g.get('peak_cap_kmh', 0):.1f} km/h")):
        if key in g and not (key == "braking" and g.get("braking_tol_kmh") is None):
            console.print(f"{what}: {g[key]}", soft_wrap=True)


def register(app: typer.Typer) -> None:
    app.command("transform")(transform_cmd)
