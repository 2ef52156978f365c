"""``equicycle generate``: Markov candidates from a category's TPM, selected by MTF components."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from equicycle.cli.output import console, emit_json, progress, table
from equicycle.errors import GenerationError, InputError
from equicycle.units import KMH

JSON = typer.Option(False, "--json", help="machine-readable output on stdout")


def _window(text: Optional[str], name: str, scale: float = 1.0) -> tuple[float | None, float | None] | None:
    """"LO,HI" (either side may be empty) → (lo·scale, hi·scale)."""
    if text is None:
        return None
    parts = text.split(",")
    if len(parts) != 2:
        raise InputError(f"--{name} {text!r}: expected LOW,HIGH (either may be empty, e.g. '0.1,' )", where=name)
    try:
        return tuple(None if not p.strip() else float(p) * scale for p in parts)  # type: ignore[return-value]
    except ValueError:
        raise InputError(f"--{name} {text!r}: LOW and HIGH must be numbers", where=name) from None


def _a_max(text: Optional[str]):
    if text is None or text == "paper":
        return None
    if text.lower() in ("none", "off", "inf"):
        return "none"
    try:
        return float(text)
    except ValueError:
        raise InputError(f"--a-max {text!r}: use 'paper', 'none' or a constant in m/s²", where="a_max") from None


#: --method and --max-share (their help is long)
METHOD = typer.Option("conditioned", "--method", help="conditioned (default: a probe of plain chains picks plain "
                                                      "rejection where it is fast, else runs on fresh excursions; "
                                                      "--json 'path' says which) or rejection (step whole chains, "
                                                      "keep those inside)")
MAX_SHARE = typer.Option(None, "--max-share", help="conditioned: largest share of samples two candidates may have in "
                                                   "identical ≥ 60 s moving runs (default 1 = off: the law's own "
                                                   "diversity)")


def generate_cmd(
    category: Optional[str] = typer.Option(None, "--category", help="category name (urban, mixed, highway, short, "
                                                                     "medium, long, or one of --rules)"),
    tpm_id: Optional[str] = typer.Option(None, "--tpm", help="a stored TPM id (`equicycle tpm list`)"),
    target: Optional[str] = typer.Option(None, "--target", help="target cycle: library name or CSV/Parquet file"),
    alpha: Optional[float] = typer.Option(None, "--alpha", help="target α [m²/s²]"),
    beta: Optional[float] = typer.Option(None, "--beta", help="target β [-]"),
    gamma: Optional[float] = typer.Option(None, "--gamma", help="target γ [m/s²]"),
    vehicle: str = typer.Option("paper-d", "--vehicle", help="preset name or YAML/JSON vehicle file"),
    psi: str = typer.Option("0.06,0.04,0.24", "--psi", help="ψ_α,ψ_β,ψ_γ: accept when |1 − θ/θ′| ≤ ψ"),
    duration: float = typer.Option(1220.0, "--duration", help="target duration [s]; chains stop at the next "
                                                              "standstill after it"),
    n: int = typer.Option(10, "--n", help="number of candidates"),
    seed: int = typer.Option(0, "--seed", help="root seed (candidate k of seed s is always the same)"),
    out: Path = typer.Option(..., "--out", help="output folder for the candidate cycle files (NAME.parquet)"),
    warehouse: Optional[str] = typer.Option(None, "--warehouse", help="warehouse folder (default: "
                                                                       "$EQUICYCLE_WAREHOUSE or data/warehouse)"),
    dataset_version: Optional[int] = typer.Option(None, "--dataset-version", help="with --category: pin a dataset "
                                                                                   "version"),
    rules: Optional[Path] = typer.Option(None, "--rules", help="with --category: YAML file of user categories"),
    workers: int = typer.Option(1, "--workers", help="processes: rejection spreads chains, conditioned spreads its "
                                                           "batches of runs over them; the files do not depend on it"),
    batch: int = typer.Option(2048, "--batch", help="chains advanced together per process (no effect on the "
                                                    "result)"),
    max_tries: int = typer.Option(200_000, "--max-tries", help="give up after judging this many candidates"),
    time_budget: Optional[float] = typer.Option(None, "--time-budget", help="give up after this many seconds"),
    cap_factor: float = typer.Option(3.0, "--cap-factor", help="discard chains still moving after this × "
                                                               "duration"),
    a_max: Optional[str] = typer.Option(None, "--a-max", help="acceleration limit: paper (default), none, or a "
                                                              "constant [m/s²]"),
    duration_window: Optional[str] = typer.Option(None, "--duration-window", help="accept durations LO,HI [s]"),
    idle_share: Optional[str] = typer.Option(None, "--idle-share", help="accept idle shares LO,HI [-]"),
    distance_km: Optional[str] = typer.Option(None, "--distance-km", help="accept distances LO,HI [km]"),
    mean_pos_speed_kmh: Optional[str] = typer.Option(None, "--mean-pos-speed-kmh",
                                                     help="accept mean positive speeds LO,HI [km/h]"),
    sa_max_distance: Optional[float] = typer.Option(None, "--sa-max-distance",
                                                    help="accept when the speed–acceleration distribution is "
                                                         "within this total-variation distance of the category's"),
    partial: bool = typer.Option(False, "--partial", help="write what was found instead of failing when fewer "
                                                          "than N candidates are found"),
    method: str = METHOD,
    pool_seed: Optional[int] = typer.Option(None, "--pool-seed", help="conditioned: seed of the runs' excursion "
                                                                       "lanes (default: --seed)"),
    max_share: Optional[float] = MAX_SHARE,
    roads: bool = typer.Option(False, "--roads", help="with --category: put the candidates on roads generated from "
                                                       "the category's grade chain (its drives with a grade)"),
    delta: Optional[str] = typer.Option(None, "--delta", help="with --roads: accept grade components δ LO,HI "
                                                              "[m/s²] (F̄_grade = m δ)"),
    elevation_gain: Optional[str] = typer.Option(None, "--elevation-gain", help="with --roads: accept elevation "
                                                                                "gains LO,HI [m/100 km] (RDE: < 1200)"),
    json_out: bool = JSON,
) -> None:
    """Generate candidate cycles from a category's Markov chain and keep those meeting ψ."""
    from equicycle.cli.outfile import folder_out
    from tasks.markov.step import generate_and_write

    folder_out(out, what="candidate cycle files")  # a file name such as x.csv is refused before any work

    targets, veh = _parse_request(method, category, tpm_id, target, alpha, beta, gamma, vehicle)
    windows = _road_windows(roads, delta, elevation_gain)
    tpm, chain = _stage_tpm(warehouse, category, tpm_id, dataset_version, rules, veh, roads)
    crit = _criteria(tpm, duration_window, idle_share, distance_km, mean_pos_speed_kmh, sa_max_distance)
    with progress(enabled=not json_out) as bar:
        task = bar.add_task("candidates (tried 0)", total=n)

        def on_progress(tried: int, accepted: int) -> None:
            bar.update(task, completed=min(accepted, n), description=f"candidates (tried {tried})")

        gen = generate_and_write(tpm, targets, veh, out, criteria=crit, psi=psi, duration_s=duration, n=n, seed=seed,
                                 workers=workers, batch=batch, max_tries=max_tries, a_max=_a_max(a_max),
                                 cap_factor=cap_factor, time_budget_s=time_budget, partial_ok=partial,
                                 progress=on_progress, method=method, pool_seed=pool_seed, max_share=max_share,
                                 roads=chain, road_windows=windows)
        bar.update(task, completed=gen.result.accepted, description=f"candidates (tried {gen.result.tried})")
    if json_out:
        emit_json(gen.to_dict())
    else:
        _print_candidates(gen)


def _parse_request(method: str, category: Optional[str], tpm_id: Optional[str], target: Optional[str],
                   alpha: Optional[float], beta: Optional[float], gamma: Optional[float], vehicle: str):
    """The request's targets (a cycle name or file, or α, β, γ) and vehicle; every conflict is an InputError."""
    from tasks.markov.select import Targets
    from tasks.vehicle import load_vehicle

    if method not in ("conditioned", "rejection"):
        raise InputError(f"--method {method!r}: use conditioned or rejection", where="method")
    if (category is None) == (tpm_id is None):
        raise InputError("give exactly one of --category NAME or --tpm TPM_ID", where="generate")
    explicit = [alpha, beta, gamma]
    if target is not None and any(x is not None for x in explicit):
        raise InputError("give either --target CYCLE or --alpha/--beta/--gamma, not both", where="generate")
    if target is None and not all(x is not None for x in explicit):
        raise InputError("give --target CYCLE or all three of --alpha, --beta, --gamma", where="generate")
    veh = load_vehicle(vehicle)
    return (target if target is not None else Targets(alpha, beta, gamma)), veh  # type: ignore[arg-type]


def _road_windows(roads: bool, delta: Optional[str], elevation_gain: Optional[str]):
    """The windows on the candidates' roads (None without --roads, where giving one is an error)."""
    from tasks.markov.road import RoadWindows

    if not roads:
        if delta is not None or elevation_gain is not None:
            raise InputError("--delta and --elevation-gain are windows on the road: give --roads too", where="roads")
        return None
    return RoadWindows(_window(delta, "delta"), _window(elevation_gain, "elevation-gain"))


def _stage_tpm(warehouse: Optional[str], category: Optional[str], tpm_id: Optional[str],
               dataset_version: Optional[int], rules: Optional[Path], veh, roads: bool):
    """(TPM, grade chain or None): the category's, staged for ``veh`` (:func:`tasks.categorise.step.stage_tpm`),
    or the stored TPM ``tpm_id``."""
    from equicycle.errors import EmptyCategoryError
    from equicycle.paths import default_warehouse
    from tasks.categorise.step import stage_tpm
    from tasks.categorise.tpm_store import load_tpm
    from tasks.ingest.warehouse import Warehouse

    wh = Warehouse(warehouse or default_warehouse()).require_existing()
    if category is None:
        if roads:
            raise InputError("--roads needs --category: the roads are learnt from the category's drives", where="roads")
        return load_tpm(wh, tpm_id), None  # type: ignore[arg-type]
    try:
        staged = stage_tpm(wh, category, dataset_version, rules, veh, roads=roads)
    except EmptyCategoryError as exc:
        raise GenerationError(f"cannot generate for category {category!r}: {exc}", where="generate",
                              category=category) from None
    return staged.tpm, staged.grade_chain


def _criteria(tpm, duration_window: Optional[str], idle_share: Optional[str], distance_km: Optional[str],
              mean_pos_speed_kmh: Optional[str], sa_max_distance: Optional[float]):
    """The selection windows beyond ψ (None when there are none)."""
    from tasks.markov.select import Criteria, category_sa_histogram

    crit = Criteria(duration_s=_window(duration_window, "duration-window"),
                    idle_share=_window(idle_share, "idle-share"),
                    distance_m=_window(distance_km, "distance-km", 1000.0),
                    mean_pos_speed_mps=_window(mean_pos_speed_kmh, "mean-pos-speed-kmh", KMH),
                    sa_hist=category_sa_histogram(tpm) if sa_max_distance is not None else None,
                    sa_max_distance=sa_max_distance)
    return crit if crit.describe() else None


def _print_candidates(gen) -> None:
    """The candidates as a table, titled with how they were found."""
    res = gen.result
    rows = [{"path": c["path"], "alpha": c["alpha"], "beta": c["beta"], "gamma": c["gamma"],
             "dα %": 100 * c["rel_dev"]["alpha"], "dβ %": 100 * c["rel_dev"]["beta"],
             "dγ %": 100 * c["rel_dev"]["gamma"], "duration_s": c["duration_s"],
             "distance_km": c["distance_m"] / 1000.0,
             **({"gain m/100km": c["elevation_gain_m_per_100km"], "F̄_grade N": c["mtf_grade_n"]} if "delta" in c
                else {})} for c in gen.candidate_entries()]
    if res.meta.get("method") == "conditioned":
        from tasks.markov.conditioned import title_for

        title = title_for(res.meta["sampler"].to_dict(), res.accepted, res.seconds)
    else:
        title = (f"{res.accepted} candidates of {res.tried} tried ({100 * res.acceptance_rate:.2f} %) "
                 f"in {res.seconds:.2f} s")
    console.print(table(rows, title=title,
                        fmt={"dα %": "+.2f", "dβ %": "+.2f", "dγ %": "+.2f", "distance_km": ".2f", "gain m/100km": ".0f",
                             "F̄_grade N": ".1f"}))


def register(app: typer.Typer) -> None:
    app.command("generate")(generate_cmd)
