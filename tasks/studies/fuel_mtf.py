"""The fuel study of paper C §4: does fuel follow the MTF components or the total MTF?

Every cycle is driven on the simulated rig; per cycle, the fuel per distance over the
non-idling samples (fuel burnt while the car moves, divided by the distance) is regressed
linearly (with intercept) on

* the three MTF components (F̄_air, F̄_roll, F̄_m) of the reference cycle, and
* the total MTF F̄_trac,

regressors and fuel normalised by their maxima; half of the cycles (a seeded shuffle) fit the
coefficients, the other half validate: r² = 1 − SS_res/SS_tot and MAPE = mean |y − ŷ| / y on
the validation half. Runs that did not complete or left the ±2 mph / ±1 s band are dropped
and listed (paper C dropped one cycle that exceeded the engine's power).

Cycles for ``--generate N --seed K`` (:func:`generate_study_cycles`): Markov chains
(:mod:`tasks.markov`) from a TPM built on a real fleet — the CMAP 2007 Chicago GPS survey
shipped in FASTSim (Apache-2.0), read from ``data/sample/cmap`` or ``../shared/data/real_world/
cmap_subset`` — played back without selection (no ψ criterion), so the cycles vary as paper C's
100 generated cycles of category Short did. If the Markov stage is unavailable, the fallback
is random concatenations of the fleet's real micro-trips (stop-to-stop segments).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from equicycle.errors import InputError
from equicycle.paths import ROOT, SAMPLE_DIR
from equicycle.units import MPH
from tasks.cycles import Cycle, cycle_from_arrays
from tasks.measures import mtf
from tasks.rig.batch import drive_many
from tasks.rig.params import RigParams, load_rig_params
from tasks.rig.runner import rig_metrics
from tasks.vehicle import IDLE_SPEED_MPS, Vehicle, load_vehicle

FloatArray = npt.NDArray[np.float64]
COMPONENTS = ("mtf_air_n", "mtf_roll_n", "mtf_m_n")


# ---------------------------------------------------------------------------------------
# fleet and generated cycles
# ---------------------------------------------------------------------------------------
def default_fleet_dir() -> Path | None:
    """``data/sample/cmap`` if present, else ``../shared/data/real_world/cmap_subset``, else None (day files
    plain or compressed: :data:`DAY_FILE_PATTERNS`)."""
    for p in (SAMPLE_DIR / "cmap", ROOT.parent / "shared" / "data" / "real_world" / "cmap_subset"):
        if p.is_dir() and _day_files(p):
            return p
    return None


#: CMAP day files: plain CSV or compressed as the sample ships them (pyarrow decompresses by suffix)
DAY_FILE_PATTERNS = ("*.csv", "*.csv.gz", "*.csv.bz2", "*.csv.zst")


def _day_files(folder: Path) -> list[Path]:
    """Every day file under ``folder`` (trip tables excluded), sorted."""
    out = {p for pat in DAY_FILE_PATTERNS for p in folder.rglob(pat)}
    return sorted(p for p in out if not p.name.split(".")[0].endswith("trips"))


def fleet_drives(folder: str | Path, min_samples: int = 60) -> list[FloatArray]:
    """1-Hz speed traces [m/s] of the CMAP day files under ``folder`` (split at time gaps)."""
    import pyarrow.csv as pacsv

    folder = Path(folder)
    files = _day_files(folder)
    drives: list[FloatArray] = []
    for p in files:
        try:
            tab = pacsv.read_csv(p)
        except Exception:  # noqa: BLE001 - a non-day CSV in the folder is skipped
            continue
        if not {"speed_mph", "timestep"} <= set(tab.column_names):
            continue
        v = np.asarray(tab.column("speed_mph").to_numpy(zero_copy_only=False), dtype=float) * MPH
        step = np.asarray(tab.column("timestep").to_numpy(zero_copy_only=False), dtype=float)
        cuts = np.flatnonzero(step != 1)
        for seg in np.split(v, cuts):
            seg = np.nan_to_num(np.clip(seg, 0.0, None))
            if seg.size >= min_samples and seg.max() > 1.0:
                drives.append(seg)
    if not drives:
        raise InputError(f"no CMAP day files (timestamp,cycle_sec,timestep,speed_mph,...) with drives under "
                         f"{folder}; give --cycles DIR instead", where=str(folder))
    return drives


def micro_trips(drives: Sequence[FloatArray]) -> list[FloatArray]:
    """Stop-to-stop segments (each starting and ending at standstill) of the drives."""
    out = []
    for v in drives:
        moving = v > IDLE_SPEED_MPS
        edges = np.flatnonzero(np.diff(np.concatenate([[0], moving.astype(np.int8), [0]])))
        for s, e in zip(edges[::2], edges[1::2]):
            if e - s >= 10 and s > 0 and e < v.size:
                out.append(v[s - 1:e + 1])
    return out


def markov_study_cycles(tpm: Any, n: int, seed: int, vehicle: Any, duration_s: float) -> tuple[list[Cycle], int]:
    """``n`` raw chains of ``tpm`` (stopped at the first standstill after ``duration_s``) and how
    many were capped (never back at standstill) and skipped."""
    from tasks.markov.step import compile_chain, generate_states

    chain = compile_chain(tpm, vehicle=load_vehicle(vehicle))
    cycles: list[Cycle] = []
    k0, capped = 0, 0
    label = tpm.meta.get("category") or "fleet"
    while len(cycles) < n:  # chains that never return to standstill (capped) are skipped
        if k0 > 20 * n:
            raise InputError(f"--generate {n}: only {len(cycles)} of {k0} Markov chains returned to "
                             f"standstill; use a longer --duration or --cycles DIR")
        batch = range(k0, k0 + (n - len(cycles)) + 8)
        states = generate_states(chain, seed, batch, duration_s)
        for k in batch:
            st = states.get(k)
            if st is None:
                capped += 1
                continue
            if len(cycles) < n:
                v = np.asarray(tpm.trace(st), dtype=float)
                cycles.append(cycle_from_arrays(f"gen_s{seed}_k{k:04d}", np.arange(v.size, dtype=float), v,
                                                source=f"markov chain {k} of seed {seed}, TPM of {label}"))
        k0 = batch.stop
    return cycles, capped


def generate_study_cycles(n: int, seed: int = 0, vehicle: Any = None, duration_s: float = 600.0,
                          fleet_dir: str | Path | None = None, method: str = "auto") -> tuple[list[Cycle], dict[str, Any]]:
    """``n`` cycles for the study and a description of how they were made (``source``).

    method : ``"markov"`` (TPM of the fleet, raw chains), ``"microtrips"`` (random
    concatenations of real micro-trips with 5–30 s idle between, until ``duration_s``), or
    ``"auto"`` (Markov if the stage is importable).
    """
    if not isinstance(n, int) or n < 4:
        raise InputError(f"--generate {n!r}: the study needs at least 4 cycles (2 to fit, 2 to validate)")
    folder = Path(fleet_dir) if fleet_dir is not None else default_fleet_dir()
    if folder is None:
        raise InputError("no fleet data for --generate: put the CMAP day files in data/sample/cmap (or "
                         "../shared/data/real_world/cmap_subset), or give --cycles DIR")
    drives = fleet_drives(folder)
    veh = load_vehicle(vehicle)
    if method in ("auto", "markov"):
        try:
            from tasks.markov.tpm import build_tpm
        except ImportError:
            if method == "markov":
                raise InputError("the Markov stage (tasks.markov) is not available; use method='microtrips'") from None
        else:
            tpm = build_tpm(drives, dt_s=1.0, category="fleet", source=str(folder))
            cycles, capped = markov_study_cycles(tpm, n, seed, veh, duration_s)
            return cycles, {"source": "markov", "fleet": str(folder), "n_drives": len(drives),
                            "tpm_states": int(tpm.meta.get("n_states", 0)), "duration_s": duration_s, "seed": seed,
                            "chains_capped": capped}
    if method not in ("auto", "microtrips", "markov"):
        raise InputError(f"method {method!r}: expected auto, markov or microtrips")
    trips = micro_trips(drives)
    rng = np.random.default_rng(seed)
    cycles = []
    for k in range(n):
        parts: list[FloatArray] = [np.zeros(int(rng.integers(5, 31)))]
        total = parts[0].size
        while total < duration_s:
            trip = trips[int(rng.integers(len(trips)))]
            gap = np.zeros(int(rng.integers(5, 31)))
            parts += [trip, gap]
            total += trip.size + gap.size
        v = np.concatenate(parts)
        cycles.append(cycle_from_arrays(f"mt_s{seed}_k{k:04d}", np.arange(v.size, dtype=float), v,
                                        source=f"micro-trip concatenation {k} of seed {seed} from {folder.name}"))
    return cycles, {"source": "microtrips", "fleet": str(folder), "n_trips": len(trips), "duration_s": duration_s,
                    "seed": seed}


def read_cycles_dir(folder: str | Path) -> list[Cycle]:
    """Every cycle file (``*.parquet``, ``*.csv`` and compressed ``*.csv.gz|bz2|zst``) in a folder, sorted by name."""
    from tasks.cycles import COMPRESSED_CSV, read_cycle

    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"--cycles {folder}: not a folder of cycle files", where=str(folder))
    files = sorted([*folder.glob("*.parquet"), *folder.glob("*.csv"), *(f for c in COMPRESSED_CSV
                                                                         for f in folder.glob(f"*{c}"))])
    if not files:
        raise InputError(f"--cycles {folder}: no .parquet, .csv or .csv.gz/.bz2/.zst cycle files", where=str(folder))
    by_stem: dict[str, Path] = {}
    for f in files:  # a cycle delivered as both .parquet and .csv counts once (Parquet first)
        by_stem.setdefault(f.name.split(".")[0], f)
    files = sorted(by_stem.values())
    return [read_cycle(p) for p in files]


# ---------------------------------------------------------------------------------------
# regression
# ---------------------------------------------------------------------------------------
def _fit(x: FloatArray, y: FloatArray) -> FloatArray:
    a = np.column_stack([np.ones(len(x)), x])
    coef, *_ = np.linalg.lstsq(a, y, rcond=None)
    return coef


def _predict(coef: FloatArray, x: FloatArray) -> FloatArray:
    return coef[0] + x @ coef[1:]


def r2_score(y: FloatArray, yhat: FloatArray) -> float:
    ss_tot = float(np.sum((y - y.mean()) ** 2))
    return 1.0 - float(np.sum((y - yhat) ** 2)) / ss_tot if ss_tot > 0 else float("nan")


def mape(y: FloatArray, yhat: FloatArray) -> float:
    return float(np.mean(np.abs(y - yhat) / np.abs(y)))


def regress(components: FloatArray, total: FloatArray, fuel: FloatArray, seed: int = 0) -> dict[str, Any]:
    """Fit on one half, validate on the other: r² and MAPE for components vs total MTF.

    components : (n, 3) F̄_air, F̄_roll, F̄_m [N]; total : (n,) F̄_trac [N]; fuel : (n,) [g/m].
    Everything is normalised by its maximum first (paper C §4).
    """
    n = len(fuel)
    if n < 4:
        raise InputError(f"fuel study: {n} usable runs; at least 4 are needed (2 to fit, 2 to validate)")
    xc = components / components.max(axis=0)
    xt = (total / total.max())[:, None]
    y = fuel / fuel.max()
    order = np.random.default_rng(seed).permutation(n)
    n_fit = (n + 1) // 2
    fit, val = order[:n_fit], order[n_fit:]
    cc = _fit(xc[fit], y[fit])
    ct = _fit(xt[fit], y[fit])
    pc, pt = _predict(cc, xc), _predict(ct, xt)
    return {"r2_components": r2_score(y[val], pc[val]), "r2_total": r2_score(y[val], pt[val]),
            "mape_components": mape(y[val], pc[val]), "mape_total": mape(y[val], pt[val]),
            "r2_fit_components": r2_score(y[fit], pc[fit]), "r2_fit_total": r2_score(y[fit], pt[fit]),
            "n_fit": int(len(fit)), "n_validate": int(len(val)),
            "coef_components": cc.tolist(), "coef_total": ct.tolist(),
            "fit_index": fit.tolist(), "validate_index": val.tolist(),
            "y_norm": y.tolist(), "pred_components_norm": pc.tolist(), "pred_total_norm": pt.tolist()}


def fuel_per_distance_moving(run: Any) -> tuple[float, float]:
    """(fuel burnt while moving [g], driven distance [m]) of a rig run (10-Hz trace)."""
    v = run.trace["speed_mps"]
    f = run.trace["fuel_g"]
    df = np.diff(f)
    moving = (v[1:] > IDLE_SPEED_MPS) | (v[:-1] > IDLE_SPEED_MPS)
    return float(df[moving].sum()), run.distance_total_m


@dataclass
class FuelStudyResult:
    summary: dict[str, Any]
    rows: list[dict[str, Any]] = field(default_factory=list)
    dropped: list[dict[str, Any]] = field(default_factory=list)


def _regressor_trace(cycle: Cycle, run: Any, regressors: str) -> tuple[FloatArray, float]:
    """The speed trace whose MTF is regressed: the reference cycle, or (``driven``, as paper C §4.1: "the
    resulting speed profiles") the rig's driven trace taken at 1 Hz."""
    if regressors == "reference":
        return cycle.speed_mps, cycle.dt_s
    k = max(1, int(round(1.0 / run.dt_s)))
    return np.asarray(run.speed_mps, dtype=float)[::k], run.dt_s * k


def _study_row(c: Cycle, run: Any, veh: Vehicle, regressors: str) -> tuple[str, dict[str, Any]]:
    """A run's row, or why it is dropped (incomplete, or outside the trace band): ``("row", …)`` / ``("dropped", …)``."""
    met = rig_metrics(run, veh)
    if not met["valid"] or met["tolerance_violations"]:
        why = run.reason if not run.completed else f"{met['tolerance_violations']} tolerance-band violation(s)"
        return "dropped", {"cycle": c.name, "reason": why}
    fuel_moving, dist = fuel_per_distance_moving(run)
    m = mtf(veh, *_regressor_trace(c, run, regressors))
    return "row", {"cycle": c.name, "distance_m": dist, "fuel_g": met["fuel_g"], "fuel_moving_g": fuel_moving,
                   "mtf_total_ref_n": float(mtf(veh, c.speed_mps, c.dt_s)["mtf_total_n"]),
                   "fuel_g_per_km": fuel_moving / dist * 1e3, "fuel_l_per_100km": met["fuel_l_per_100km"],
                   **{k: float(m[k]) for k in (*COMPONENTS, "mtf_total_n")}, "rmsse_kmh": met["j2951"]["rmsse_kmh"]}


def fuel_study(cycles: Sequence[Cycle], vehicle: Vehicle | str | None = None,
               rig_params: RigParams | dict | str | None = None, seed: int = 0, out_dir: str | Path | None = None,
               on_progress: Callable[[int, int], None] | None = None, regressors: str = "reference") -> FuelStudyResult:
    """Run every cycle on the simulated rig and regress fuel on the MTF components and total.

    ``regressors``: ``reference`` (the MTF of each reference cycle) or ``driven`` (of the driven trace at
    1 Hz, as paper C §4.1 does); each row keeps the reference cycle's total MTF as ``mtf_total_ref_n``.

    Returns r² and MAPE (validation half) for both regressor sets, n_fit, n_validate, the
    per-cycle rows and the dropped runs; with ``out_dir`` also the scatter plot
    (``fuel_mtf_scatter.png``) and the rows as ``fuel_mtf_rows.csv``.
    """
    if regressors not in ("reference", "driven"):
        raise InputError(f"fuel study: regressors must be 'reference' or 'driven', not {regressors!r}")
    veh = load_vehicle(vehicle)
    params = load_rig_params(rig_params)
    made: list[tuple[str, dict[str, Any]] | None] = [None] * len(cycles)

    def keep(i: int, run: Any) -> None:  # the runs, all at once on the simulated rig (tasks/rig/batch.py)
        made[i] = _study_row(cycles[i], run, veh, regressors)
        if on_progress is not None:
            on_progress(sum(m is not None for m in made), len(cycles))

    drive_many(list(cycles), veh, [params] * len(cycles), on_run=keep)
    rows = [m[1] for m in made if m is not None and m[0] == "row"]
    dropped = [m[1] for m in made if m is not None and m[0] == "dropped"]
    if len(rows) < 4:
        raise InputError(f"fuel study: only {len(rows)} of {len(cycles)} runs are usable "
                         f"(dropped: {dropped[:3]}...); at least 4 are needed")
    comp = np.array([[r[k] for k in COMPONENTS] for r in rows])
    total = np.array([r["mtf_total_n"] for r in rows])
    fuel = np.array([r["fuel_g_per_km"] for r in rows]) / 1e3
    reg = regress(comp, total, fuel, seed)
    summary = {k: reg[k] for k in ("r2_components", "r2_total", "mape_components", "mape_total", "n_fit",
                                   "n_validate", "r2_fit_components", "r2_fit_total", "coef_components",
                                   "coef_total")}
    summary.update({"n_cycles": len(cycles), "n_used": len(rows), "n_dropped": len(dropped), "seed": seed,
                    "regressors": regressors,
                    "vehicle": veh.name, "plot": None, "rows_csv": None})
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        summary["plot"] = str(plot_study(reg, out / "fuel_mtf_scatter.png"))
        summary["rows_csv"] = str(_write_rows(rows, out / "fuel_mtf_rows.csv"))
    return FuelStudyResult(summary=summary, rows=rows, dropped=dropped)


def _write_rows(rows: list[dict[str, Any]], path: Path) -> Path:
    import csv

    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    return path


def plot_study(reg: dict[str, Any], path: str | Path) -> Path:
    """Predicted vs measured normalised fuel, for components and total MTF (paper C Fig. 3 style)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    y = np.asarray(reg["y_norm"])
    fit, val = np.asarray(reg["fit_index"]), np.asarray(reg["validate_index"])
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.5), sharex=True, sharey=True)
    for ax, key, title, r2, mp in ((axes[0], "pred_components_norm", "MTF components", reg["r2_components"],
                                    reg["mape_components"]),
                                   (axes[1], "pred_total_norm", "total MTF", reg["r2_total"], reg["mape_total"])):
        p = np.asarray(reg[key])
        ax.scatter(y[fit], p[fit], s=18, marker="o", facecolors="none", edgecolors="tab:blue", label="fit")
        ax.scatter(y[val], p[val], s=18, marker="x", color="tab:red", label="validation")
        lo, hi = float(min(y.min(), p.min())), float(max(y.max(), p.max()))
        ax.plot([lo, hi], [lo, hi], "k--", lw=0.8)
        ax.set_title(f"{title}: r² = {r2:.2f}, MAPE = {mp:.3f} (validation)")
        ax.set_xlabel("measured fuel per distance / max [-]")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("predicted / max [-]")
    axes[0].legend()
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


#: the study's step, by the name every study's step has: :func:`fuel_study` → :class:`FuelStudyResult`
run = fuel_study
