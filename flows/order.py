"""Flow ``cycle-order``: validate an order, pin the data, build the TPM, generate, transform,
drive on the rig, report, deliver to ``<out>/<order_id>/`` with a lineage manifest.

Composition only: every step is a task of :mod:`tasks.order.prefect_tasks`. Generation,
transformation and rig runs fan out per delivered cycle in the sub-flow ``cycle-order-fanout``,
whose task runner is chosen by the ``dask`` parameter (threads, a local Dask cluster, or a
Dask scheduler address) — see :mod:`flows._runners`.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from prefect import flow, get_run_logger
from prefect.runtime import flow_run

from equicycle.errors import OrderFailedError
from flows._runners import task_runner
from tasks.order import steps
from tasks.order.manifest import (
    build_manifest,
    derive_seeds,
    file_entries,
    retry_seed,
    table_versions,
    write_manifest,
)
from tasks.order.model import Order, load_order_data
from tasks.markov.prefect_tasks import generate_candidates_task
from tasks.order.prefect_tasks import (
    pin_dataset_task,
    prepare_tpm_task,
    report_task,
    rig_task,
    transform_task,
    validate_order_task,
)
from tasks.report.prefect_tasks import publish_report_task


def _order_run_name() -> str:
    params = flow_run.parameters or {}
    try:
        oid = load_order_data(params.get("order")).get("order_id", "?")
    except Exception:  # noqa: BLE001 - a bad order still gets a run (that fails in validation)
        oid = "invalid"
    return f"order {oid}"


def validated_category(o: dict[str, Any]) -> str:
    return Order.model_validate(o).category_name()


@flow(name="cycle-order-fanout", flow_run_name="fan-out {order_id}")
def order_fanout(order_id: str, order: dict[str, Any], targets: dict[str, float], tpm_path: str, seeds: list[int],
                 stage_dir: str) -> dict[str, Any]:
    """Generate all cycles' candidates in one request, then per cycle transform → rig, as futures.

    A candidate whose transformation fails (an infeasible target for that candidate, or the
    solver giving up) is replaced by a fresh one, up to ``steps.TRANSFORM_ATTEMPTS`` candidates
    per cycle, with seeds ``retry_seed(seed_i, attempt)``; every attempt is recorded.
    """
    o = order
    formats = o["outputs"]["formats"]
    psi = (o["psi"]["alpha"], o["psi"]["beta"], o["psi"]["gamma"])
    inserts = Order.model_validate(o).inserts_arrays()
    rig = o["rig"]["target"]
    cand_dir = steps.CANDIDATES_DIR if o["outputs"]["candidates"] else ".work/candidates"
    names = [steps.cycle_name(order_id, i) for i in range(len(seeds))]

    method = o["generation_method"]
    cand_out = str(Path(stage_dir) / cand_dir)

    def transform(i: int, c: Any):
        return transform_task.submit(c, targets, o["vehicle"], inserts, o["transform_method"],
                                     str(Path(stage_dir) / steps.CYCLES_DIR / names[i]), formats)

    # one request for all cycles (seed = the order's), so the sampler keeps them apart
    first = steps.order_candidates(generate_candidates_task(
        tpm_path, targets, o["vehicle"], psi, o["duration_s"], len(names), o["seed"], cand_out, max_tries=o["max_tries"],
        names=names, formats=formats, method=method, pool_seed=o["seed"]))
    pending = [(c, transform(i, c)) for i, c in enumerate(first)]
    cands: list[dict[str, Any]] = []
    eqs: list[dict[str, Any]] = []
    for i, (c_res, e) in enumerate(pending):
        e_res = e.result()
        tries = [{"seed": c_res.get("seed"), "k": c_res.get("k"), "status": e_res.get("status"),
                  "error": e_res.get("error")}]
        n = 1
        while not steps.transformed_ok(e_res) and n < steps.TRANSFORM_ATTEMPTS:
            c2 = generate_candidates_task.submit(tpm_path, targets, o["vehicle"], psi, o["duration_s"], 1,
                                                 retry_seed(seeds[i], n), cand_out, max_tries=o["max_tries"],
                                                 names=[names[i]], formats=formats, method=method, pool_seed=o["seed"])
            c_res = steps.order_candidates(c2.result())[0]
            e_res = transform(i, c_res).result()
            tries.append({"seed": c_res.get("seed"), "k": c_res.get("k"), "status": e_res.get("status"),
                          "error": e_res.get("error")})
            n += 1
        e_res["attempts"] = tries
        cands.append(c_res)
        eqs.append(e_res)
    rig_f = [rig_task.submit(e, o["vehicle"], rig, o["rig"]["params"],
                             str(Path(stage_dir) / steps.RIG_DIR / f"{names[i]}.json"))
             for i, e in enumerate(eqs)] if rig != "none" else []
    return {"candidates": cands, "equivalents": eqs,
            "rig": [f.result() for f in rig_f] if rig_f else [None] * len(seeds)}


@flow(name="cycle-order", flow_run_name=_order_run_name, log_prints=True)
def cycle_order(order: dict[str, Any] | str, warehouse: str | None = None, out: str = "out",
                dask: str | None = None) -> dict[str, Any]:
    """Run one cycle order end to end; returns paths of the delivery (see ``equicycle order``).

    order : the order (a mapping, a JSON string, or a path to a JSON file).
    warehouse : warehouse location (folder or URI); default ``$EQUICYCLE_WAREHOUSE`` / data/warehouse.
    out : output root; the delivery is ``<out>/<order_id>/``.
    dask : None (threads), ``"local"`` (local 2-worker Dask cluster) or a scheduler address.
    """
    log = get_run_logger()
    t_start = time.perf_counter()
    timings: dict[str, float] = {}
    data = load_order_data(order)
    v = validate_order_task(data, warehouse, order_id=str(data.get("order_id", "order")))
    o, targets = v["order"], v["targets"]
    order_id = o["order_id"]
    pinned = pin_dataset_task(warehouse, o["dataset_version"])
    log.info("order %s: dataset version %s pinned (%s drives)", order_id, pinned["dataset_version"], pinned["n_drives"])
    stage = steps.new_staging_dir(out, order_id)
    try:
        t = time.perf_counter()
        tpm = prepare_tpm_task(warehouse, validated_category(o), o["filters"], pinned["dataset_version"], stage)
        timings["tpm"] = time.perf_counter() - t
        seeds = derive_seeds(o["seed"], o["n_cycles"])
        t = time.perf_counter()
        fan = order_fanout.with_options(task_runner=task_runner(dask, max_workers=min(4, max(2, o["n_cycles"]))))(
            order_id, o, targets, tpm["path"], seeds, stage)
        timings["fanout"] = time.perf_counter() - t
        t = time.perf_counter()
        rep = report_task(stage, o, targets, tpm, fan["candidates"], fan["equivalents"], fan["rig"], pinned) \
            if o["outputs"]["report"] else {"report_html": None, "passed": None}
        timings["report"] = time.perf_counter() - t
    except BaseException:
        steps.discard_staging(stage)
        raise
    final = str(Path(out) / order_id)
    delivered = [p for entry in fan["candidates"] + fan["equivalents"] for p in entry.get("paths", [])
                 if "/.work/" not in p]
    delivered += [r[k] for r in fan["rig"] if r for k in ("path", "trace") if r.get(k)]
    delivered += [tpm["path"]] + ([rep["report_html"], rep["report_json"]] if rep.get("report_html") else [])
    files = file_entries(stage, delivered)
    per_cycle = []
    for c, e, r in zip(fan["candidates"], fan["equivalents"], fan["rig"]):
        per_cycle.append({"name": e["name"], "candidate": {k: c.get(k) for k in ("seed", "k", "tried", "accepted",
                                                                                 "capped", "seconds", "rel_dev",
                                                                                 "method", "how", "pool_seed",
                                                                                 "sampler")},
                          "solver": {k: e.get(k) for k in ("status", "iterations", "solve_s", "rel_dev",
                                                           "modes_kept", "a_max_ok", "method", "error")},
                          "attempts": e.get("attempts"),
                          "rig": r})
    timings["total"] = time.perf_counter() - t_start
    manifest = build_manifest(
        order=o, warehouse=pinned["warehouse"], dataset_version=pinned["dataset_version"],
        tables={"at_pin": pinned["table_versions"], "at_delivery": table_versions(pinned["warehouse"]),
                "samples_version_of_dataset": pinned.get("samples_version")},
        tpm={k: v for k, v in tpm.items() if k != "path"} | {"file": "tpm.parquet"},
        seeds={"order_seed": o["seed"], "cycle_seeds": seeds, "derivation": "the candidates are the n lowest "
               "accepted k of one request with the order seed (conditioned: pool seed = order seed); a replacement "
               "candidate after a failed transformation uses SeedSequence([seed_i, attempt]) with seed_i from "
               "numpy SeedSequence(order_seed).spawn(n)"},
        generation={"tried": sum(c.get("tried") or 0 for c in fan["candidates"]),
                    "seconds": sum(c.get("seconds") or 0.0 for c in fan["candidates"])},
        cycles=per_cycle, files=files, timings_s=timings,
        extra={"targets": targets, "report_passed": rep.get("passed"), "dask": dask})
    write_manifest(stage, manifest)
    steps.deliver(stage, out, order_id)
    result = steps.rebase_paths({
        "order_id": order_id, "out_dir": stage, "report_html": rep.get("report_html"),
        "report_json": rep.get("report_json"), "manifest": str(Path(stage) / "manifest.json"),
        "passed": rep.get("passed"), "dataset_version": pinned["dataset_version"], "tpm_id": tpm.get("tpm_id"),
        "cycles": [{"name": e["name"], "path": next((p for p in e.get("paths", []) if p.endswith(".parquet")),
                                                     (e.get("paths") or [None])[0]),
                    "paths": e.get("paths", []), "status": e.get("status"), "error": e.get("error"),
                    "candidate_paths": [p for p in c.get("paths", []) if "/.work/" not in p],
                    "fuel_l_per_100km": (r or {}).get("fuel_l_per_100km")}
                   for c, e, r in zip(fan["candidates"], fan["equivalents"], fan["rig"])],
    }, stage, final)
    if rep.get("report_html"):
        publish_report_task(result["report_json"], order_id)
    log.info("order %s delivered to %s (report passed: %s)", order_id, final, rep.get("passed"))
    if rep.get("passed") is False:
        failed = [c["name"] for c in result["cycles"] if c.get("status") != "solved"]
        raise OrderFailedError(
            f"order {order_id}: the validation checks failed ({len(failed)} of {len(result['cycles'])} cycles not "
            f"equivalent: {', '.join(failed) or 'see the report'}); the delivery is kept for inspection at "
            f"{result['out_dir']}, report {result['report_html']}",
            order_id=order_id, out_dir=result["out_dir"], report_html=result["report_html"], failed=failed)
    return result
