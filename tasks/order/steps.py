"""The steps of an order as plain functions on files (no Prefect here; the refresh's are in :mod:`tasks.refresh.steps`).

Each step reads its inputs from paths, calls the stage that does the work, writes its output
file and returns a small JSON-able dict (paths, versions, statistics) — exactly what a Prefect
task should carry between processes. :mod:`tasks.order.prefect_tasks` wraps them as tasks and
the flows in ``flows/`` only compose them.

Delivery layout of an order (``<out>/<order_id>/``)::

    cycles/<order_id>-NN.parquet (+ .csv)      equivalent cycles (the deliverable)
    candidates/<order_id>-NN.parquet (+ .csv)   the Markov candidates they were made from
    rig/<order_id>-NN.json                      rig metrics per cycle
    tpm.parquet                                 the category TPM used (pinned dataset version)
    report.html, report.json                    validation report
    manifest.json                               lineage (tasks.order.manifest)

Everything is first written to a staging folder ``<out>/.staging/<order_id>-<token>`` and
moved into place by :func:`deliver` at the end, so a failed order never leaves a half-written
delivery in ``<out>/<order_id>``.
"""

from __future__ import annotations

import json
import os
import shutil
import time
import uuid
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from equicycle.errors import EquicycleError, WarehouseError
from equicycle.jsonable import jsonable
from tasks.cycles import Cycle, read_cycle, resolve_cycle, write_cycle_files
from tasks.ingest.warehouse import open_warehouse
from tasks.order.manifest import table_versions
from tasks.vehicle import load_vehicle

CYCLES_DIR = "cycles"
CANDIDATES_DIR = "candidates"
RIG_DIR = "rig"
TPM_FILE = "tpm.parquet"


# ---------------------------------------------------------------------------------------
# small helpers
# ---------------------------------------------------------------------------------------
#: candidates tried per ordered cycle before it is reported as failed
TRANSFORM_ATTEMPTS = 3


def transformed_ok(equivalent: dict[str, Any]) -> bool:
    """Whether a transformation step delivered an equivalent cycle."""
    return equivalent.get("status") == "solved" and bool(equivalent.get("paths"))


def cycle_name(order_id: str, i: int) -> str:
    return f"{order_id}-{i + 1:02d}"


def read_delivered_cycle(paths: Sequence[str], name: str | None = None) -> Cycle:
    """The cycle of a delivery entry (Parquet preferred, CSV otherwise)."""
    pq_paths = [p for p in paths if p.endswith(".parquet")]
    return read_cycle(pq_paths[0] if pq_paths else paths[0], name=name)


# ---------------------------------------------------------------------------------------
# order steps
# ---------------------------------------------------------------------------------------
def new_staging_dir(out_root: str | Path, order_id: str) -> str:
    """A fresh staging folder under ``<out_root>/.staging`` (absolute, so that paths derived
    from it stay valid whatever the working directory of a task is)."""
    d = Path(out_root).resolve() / ".staging" / f"{order_id}-{uuid.uuid4().hex[:10]}"
    d.mkdir(parents=True, exist_ok=False)
    return str(d)


def pin_dataset(warehouse: str | None, dataset_version: int | None = None) -> dict[str, Any]:
    """Fix the dataset version the order reads (the order's, or the current one)."""
    wh = open_warehouse(warehouse)
    cur = wh.version()
    if cur is None:
        raise WarehouseError(f"the warehouse {wh.root} holds no drives yet; run `equicycle refresh --landing DIR` "
                             "(or `equicycle ingest`) first", warehouse=wh.root)
    v = cur if dataset_version is None else int(dataset_version)
    if v > cur or v < 0:
        raise WarehouseError(f"dataset version {v} does not exist in {wh.root} (current version {cur})",
                             warehouse=wh.root, version=v)
    samples_v = None
    if hasattr(wh, "samples_version_of"):
        samples_v = wh.samples_version_of(v)
    n_drives = wh.drives(version=v, columns=["drive_id"]).num_rows
    return {"warehouse": wh.root, "dataset_version": v, "current_version": cur, "samples_version": samples_v,
            "n_drives": n_drives, "table_versions": table_versions(wh.root)}


def prepare_tpm(warehouse: str | None, category: str | None, filters: dict[str, Any] | None,
                dataset_version: int, work_dir: str | Path) -> dict[str, Any]:
    """Get (or build) the category's TPM at the pinned version and save it as ``tpm.parquet``."""
    from tasks.categorise import get_or_build_tpm

    wh = open_warehouse(warehouse)
    tpm = get_or_build_tpm(wh, category or "custom", version=dataset_version, rules=filters)
    path = tpm.save(Path(work_dir) / TPM_FILE)
    meta = dict(tpm.meta)
    return jsonable({"path": str(path), "tpm_id": meta.get("tpm_id"), "category": meta.get("category", category),
                     "dataset_version": meta.get("dataset_version", dataset_version),
                     "n_drives": meta.get("n_drives"), "n_transitions": meta.get("n_transitions"),
                     "n_states": int(tpm.n_states), "live_states": int(tpm.live_states().size),
                     "speed_bin_mps": tpm.speed_bin_mps, "accel_bin_mps2": tpm.accel_bin_mps2,
                     "dead_end_policy": meta.get("dead_end_policy")})


def order_candidates(generated: dict[str, Any]) -> list[dict[str, Any]]:
    """The generation step's result (:meth:`tasks.markov.generate.GeneratedCandidates.to_dict`) as one
    entry per ordered cycle. The request's statistics (tries, sampler, seconds) are on the first
    entry only, so sums over entries count the work once."""
    out = []
    for i, c in enumerate(generated.get("candidates") or []):
        e = {k: c[k] for k in ("name", "paths", "seed", "k", "method", "how", "rel_dev", "samples", "pool_seed")
             if k in c}
        first = i == 0
        e.update({"tried": generated.get("tried") if first else 0, "accepted": generated.get("accepted") if first else 0,
                  "capped": generated.get("capped") if first else 0,
                  "seconds": generated.get("seconds") if first else 0.0})
        sampler = generated.get("sampler")
        if first and sampler:
            e["sampler"] = {k: sampler.get(k) for k in ("runs", "by_rejection", "by_mcmc", "trials", "proposals",
                                                        "share_max", "share_mean", "max_share", "pool_seconds",
                                                        "seconds")}
        out.append(e)
    return out


def transform_one(candidate: dict[str, Any], targets: dict[str, float], vehicle: Any,
                  inserts: Sequence[tuple[Sequence[float], float]], method: str, out_stem: str,
                  formats: Sequence[str] = ("parquet",)) -> dict[str, Any]:
    """Transform a candidate to the targets; an infeasible target is recorded, not raised."""
    from tasks.transform import transform

    name = Path(out_stem).name
    cand = read_delivered_cycle(candidate["paths"], name=candidate["name"])
    veh = load_vehicle(vehicle)
    ins = [(np.asarray(v, float), float(t0)) for v, t0 in inserts]
    t0 = time.perf_counter()
    try:
        res = transform(cand, dict(targets), veh, inserts=ins, method=method)
    except EquicycleError as exc:  # infeasible target / solver failure: report it, keep the others
        return {"name": name, "paths": [], "status": type(exc).__name__, "error": str(exc),
                "solve_s": time.perf_counter() - t0, "candidate": candidate["name"]}
    eq = Cycle(name, res.cycle.speed_mps, res.cycle.dt_s, 0.0, source=f"equivalent of {candidate['name']}")
    md = {"equicycle.kind": "equivalent", "equicycle.candidate": candidate["name"],
          "equicycle.targets": json.dumps(jsonable(targets), sort_keys=True), "equicycle.method": method}
    paths = write_cycle_files(eq, Path(out_stem), formats, md)
    summary = {k: getattr(res, k, None) for k in ("status", "target", "achieved", "rel_dev", "modes_kept",
                                                   "a_max_ok", "solve_s", "iterations", "solver_status", "build_s",
                                                   "n_free", "n_fixed")}
    return jsonable({"name": name, "paths": paths, "candidate": candidate["name"], **summary, "method": method})


def rig_one(equivalent: dict[str, Any], vehicle: Any, rig: str, rig_params: dict[str, Any] | None,
            out_json: str) -> dict[str, Any]:
    """Drive an equivalent cycle on the rig and write its metrics JSON."""
    if not equivalent.get("paths"):
        return {"name": equivalent["name"], "skipped": True, "reason": "no equivalent cycle"}
    from tasks.rig import rig_metrics, run_on_rig

    cyc = read_delivered_cycle(equivalent["paths"], name=equivalent["name"])
    t0 = time.perf_counter()
    run = run_on_rig(cyc, load_vehicle(vehicle), rig=rig, rig_params=rig_params or None)
    metrics = jsonable(rig_metrics(run))
    metrics["wall_s"] = time.perf_counter() - t0
    p = Path(out_json)
    p.parent.mkdir(parents=True, exist_ok=True)
    trace = run.write_trace(p.with_suffix(".parquet"))
    metrics["trace"] = str(trace)
    p.write_text(json.dumps(metrics, indent=2, sort_keys=True) + "\n")
    return {"name": equivalent["name"], "path": str(p), **metrics}


def category_sa_points(warehouse: str | None, category: str, filters: dict[str, Any] | None,
                       dataset_version: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(v [m/s], forward acceleration [m/s²], weight 1) of every sample of the category's drives
    at the pinned version: the category's speed–acceleration distribution, unbinned."""
    from tasks.categorise import categorise
    from tasks.report.figures import cycles_sa_points

    wh = open_warehouse(warehouse)
    members = categorise(wh, filters, dataset_version, categories=[category])[category]
    v, a = cycles_sa_points([sp for _, sp in wh.iter_drive_speeds(dataset_version, drive_ids=members)])
    return v, a, np.ones_like(v)


def _generation_summary(method: str, candidates: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """How the candidates were drawn: method, per candidate how it was found, the sampler's overlap."""
    out: dict[str, Any] = {"method": method, "found_by": [c.get("how") for c in candidates]}
    sampler = next((c["sampler"] for c in candidates if c.get("sampler")), None)
    if sampler:
        out.update({"pool_seed": candidates[0].get("pool_seed"), "sampler_runs": sampler["runs"],
                    "largest_excursion_share": round(float(sampler["share_max"]), 4),
                    "max_share": sampler["max_share"], "seconds": round(float(sampler["seconds"]), 3)})
    return out


def write_order_report(stage_dir: str, order: dict[str, Any], targets: dict[str, float], tpm: dict[str, Any],
                       candidates: Sequence[dict[str, Any]], equivalents: Sequence[dict[str, Any]],
                       rig_runs: Sequence[dict[str, Any] | None], pinned: dict[str, Any],
                       warehouse: str | None = None) -> dict[str, Any]:
    """Build the validation report from the delivered files; returns a short summary."""
    from tasks.order.model import Order
    from tasks.report import build_report

    o = Order.model_validate(order)
    veh = o.vehicle_obj()
    ref = resolve_cycle(o.targets.reference) if o.targets.reference else None
    fixed = None
    items = []
    for cand, eq, rig in zip(candidates, equivalents, rig_runs):
        c = read_delivered_cycle(cand["paths"], name=cand["name"]) if cand.get("paths") else None
        e = read_delivered_cycle(eq["paths"], name=eq["name"]) if eq.get("paths") else None
        if c is not None and o.inserts:
            fixed = np.zeros(len(c), bool)
            for ins in o.inserts:
                k0 = int(round(ins.t_start_s / c.dt_s))
                fixed[k0:k0 + ins.speeds_mps().size] = True
        items.append({"name": eq["name"], "candidate": c, "equivalent": e, "fixed_mask": fixed,
                      "error": eq.get("error"),
                      "transform": {k: eq.get(k) for k in ("status", "iterations", "solve_s", "rel_dev",
                                                           "modes_kept", "a_max_ok", "method")},
                      "rig": None if not rig or rig.get("skipped") else rig})
    sa = category_sa_points(warehouse if warehouse is not None else pinned.get("warehouse"), o.category_name(),
                            o.filters, int(pinned["dataset_version"]))
    meta = {"dataset_version": pinned.get("dataset_version"), "tpm_id": tpm.get("tpm_id"),
            "seed": o.seed, "psi": o.psi.model_dump(), "reference": o.targets.reference,
            "generation": _generation_summary(o.generation_method, candidates)}
    doc = build_report(stage_dir, order_id=o.order_id, vehicle=veh, targets=targets, items=items, reference=ref,
                       category=o.category_label(), category_sa=sa, meta=meta)
    return {"report_html": str(Path(stage_dir) / "report.html"), "report_json": str(Path(stage_dir) / "report.json"),
            "passed": doc["passed"], "n_cycles": len(items),
            "n_passed": sum(bool(c["checks"].get("passed")) for c in doc["cycles"])}


def discard_staging(stage_dir: str) -> None:
    """Remove the staging folder of a failed order (the previous delivery stays untouched)."""
    shutil.rmtree(stage_dir, ignore_errors=True)


def deliver(stage_dir: str, out_root: str | Path, order_id: str) -> str:
    """Move the staging folder to ``<out_root>/<order_id>`` (replacing an older delivery)."""
    final = Path(out_root) / order_id
    shutil.rmtree(Path(stage_dir) / ".work", ignore_errors=True)
    old = None
    if final.exists():
        old = Path(out_root) / ".staging" / f"{order_id}-old-{uuid.uuid4().hex[:8]}"
        os.replace(final, old)
    os.replace(stage_dir, final)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
    return str(final)


def rebase_paths(obj: Any, old: str, new: str) -> Any:
    """Replace the staging prefix in every path string of a nested result."""
    if isinstance(obj, str):
        return new + obj[len(old):] if obj.startswith(old) else obj
    if isinstance(obj, list):
        return [rebase_paths(x, old, new) for x in obj]
    if isinstance(obj, dict):
        return {k: rebase_paths(v, old, new) for k, v in obj.items()}
    return obj
