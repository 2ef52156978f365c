"""The steps of an order as plain functions on files (no Prefect here; the refresh's are in :mod:`tasks.refresh.step`).

The order's own steps: pin the dataset, stage a folder, write the report, and
assemble and move the delivery (:func:`deliver_order`). Generating, transforming and driving
the cycles, like getting the TPM (:func:`tasks.categorise.step.stage_tpm`), are the stages' own steps (:mod:`tasks.markov.step`, :mod:`tasks.transform.step`,
:mod:`tasks.rig.step`), asked by the :class:`~tasks.order.plan.OrderPlan`.
:mod:`tasks.order.prefect_tasks` wraps these as tasks and ``flows/order.py`` only composes them.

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

import os
import shutil
import uuid
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from equicycle.errors import OrderFailedError, WarehouseError
from tasks.categorise.step import TPM_FILE
from tasks.cycles import Cycle, read_cycle, resolve_cycle
from tasks.ingest.warehouse import open_warehouse
from tasks.markov.quality_ref import load_fleet_reference
from tasks.order.manifest import MANIFEST_NAME, build_manifest, file_entries, table_versions, write_manifest
from tasks.order.plan import Candidate, CycleOutcome, OrderPlan, PinnedDataset


def read_delivered_cycle(paths: Sequence[str], name: str | None = None) -> Cycle:
    """The cycle of a delivery entry (Parquet preferred, CSV otherwise)."""
    pq_paths = [p for p in paths if p.endswith(".parquet")]
    return read_cycle(pq_paths[0] if pq_paths else paths[0], name=name)


# ---------------------------------------------------------------------------------------
# order steps
# ---------------------------------------------------------------------------------------
def new_staging_dir(out_root: str | Path, order_id: str) -> str:
    """A fresh staging folder under ``<out_root>/.staging`` (absolute, so that paths derived
    from it stay valid whatever the working directory of a task is), held as this order's own
    (:mod:`tasks.order.staging`); the folders that killed orders left there are removed first."""
    from tasks.order import staging

    staging.remove_stale(out_root)
    return staging.claim(out_root, order_id)


def pin_dataset(warehouse: str | None, dataset_version: int | None = None) -> PinnedDataset:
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
    samples_v = wh.samples_version_of(v) if hasattr(wh, "samples_version_of") else None
    n_drives = wh.drives(version=v, columns=["drive_id"]).num_rows
    return PinnedDataset(wh.root, v, cur, samples_v, n_drives, table_versions(wh.root))


def category_sa_points(warehouse: str | None, category: str, filters: dict[str, Any] | None,
                       dataset_version: int, vehicle: Any) -> tuple[tuple[np.ndarray, np.ndarray, np.ndarray],
                                                                   dict[str, float] | None]:
    """(v [m/s], forward acceleration [m/s²], weight 1) of every sample of the category's drives
    at the pinned version for the order's vehicle: the category's speed–acceleration distribution, unbinned;
    and those drives' drivability figures (:func:`tasks.quality.fleet_drivability`)."""
    from tasks.categorise import categorise
    from tasks.quality import fleet_drivability
    from tasks.report.figures import cycles_sa_points

    wh = open_warehouse(warehouse)
    members = categorise(wh, filters, dataset_version, vehicle, categories=[category])[category]
    speeds = [sp for _, sp in wh.iter_drive_speeds(dataset_version, drive_ids=members)]
    v, a = cycles_sa_points(speeds)
    return (v, a, np.ones_like(v)), fleet_drivability(speeds)


def _generation_summary(method: str, candidates: Sequence[Candidate]) -> dict[str, Any]:
    """How the candidates were drawn: method, per candidate how it was found, the sampler's overlap."""
    out: dict[str, Any] = {"method": method, "found_by": [c.how for c in candidates]}
    sampler = next((c.request["sampler"] for c in candidates if c.request.get("sampler")), None)
    if sampler:
        out.update({"pool_seed": candidates[0].pool_seed, "sampler_runs": sampler.runs,
                    "largest_excursion_share": round(float(sampler.share_max), 4),
                    "max_share": sampler.max_share, "seconds": round(float(sampler.seconds), 3)})
    return out


@dataclass
class OrderReport:
    """The written validation report: its files and verdict."""

    report_html: str | None = None
    report_json: str | None = None
    passed: bool | None = None
    n_cycles: int = 0
    n_passed: int = 0
    #: cycle name → why it failed its checks (not equivalent, or its rig run did not complete)
    failures: dict[str, str] = field(default_factory=dict)


def write_order_report(plan: OrderPlan, outcomes: Sequence[CycleOutcome]) -> OrderReport:
    """Build the validation report from the staged files (nothing when the order asks for none)."""
    from tasks.report import build_report

    o = plan.order
    if not o.outputs.report:  # no report, but the same verdict: solved and (if driven) completed on the rig
        failures = {}
        for oc in outcomes:
            if not oc.ok:
                failures[oc.name] = oc.equivalent.error or f"transformation {oc.equivalent.status}"
            elif any(r.failure is not None for r in (oc.rigs or [oc.rig]) if r is not None):
                failures[oc.name] = next(r.failure for r in (oc.rigs or [oc.rig]) if r is not None and r.failure)
        return OrderReport(passed=not failures, n_cycles=len(outcomes), n_passed=len(outcomes) - len(failures),
                           failures=failures)
    ref = resolve_cycle(o.targets.reference) if o.targets.reference else None
    fixed = None
    items = []
    for oc in outcomes:
        cand, eq = oc.candidate, oc.equivalent
        c = read_delivered_cycle(cand.paths, name=cand.name) if cand.paths else None
        e = read_delivered_cycle(eq.paths, name=eq.name) if eq.paths else None
        if c is not None and o.inserts:
            fixed = np.zeros(len(c), bool)
            for ins in o.inserts:
                k0 = int(round(ins.t_start_s / c.dt_s))
                fixed[k0:k0 + ins.speeds_mps().size] = True
        solver = eq.to_dict()
        items.append({"name": oc.name, "candidate": c, "equivalent": e, "fixed_mask": fixed, "error": eq.error,
                      "quality": solver.get("quality"), "guards": solver.get("guards"),
                      "attempts": oc.attempt_records(),
                      "transform": {k: solver.get(k) for k in ("status", "iterations", "solve_s", "rel_dev",
                                                               "modes_kept", "a_max_ok", "method")},
                      "rig": relative_paths(oc.rig.to_dict(), plan.stage_dir) if oc.rig is not None else None,
                      "rigs": [relative_paths(r.to_dict(), plan.stage_dir) for r in oc.rigs]})
    sa, fleet_drv = category_sa_points(plan.pinned.warehouse, o.category_name(), o.filters,
                                       plan.pinned.dataset_version, plan.vehicle)
    for it in items:
        if it["quality"] is not None:
            it["quality"]["fleet_drivability"] = fleet_drv
    meta = {"dataset_version": plan.pinned.dataset_version, "duration_s": o.duration_s, "tpm_id": plan.tpm.tpm_id,
            "seed": o.seed, "psi": o.psi.model_dump(), "reference": o.targets.reference,
            "quality_bounds": o.quality.bounds(),
            "generation": _generation_summary(o.generation_method, [oc.candidate for oc in outcomes])}
    doc = build_report(plan.stage_dir, order_id=o.order_id, vehicle=plan.vehicle, targets=plan.targets, items=items,
                       reference=ref, category=o.category_label(), category_sa=sa, meta=meta,
                       fleet=load_fleet_reference(plan.tpm.path))
    failures = {c["name"]: str(c["checks"].get("reason") or "not equivalent within the tolerance")
                for c in doc["cycles"] if not c["checks"].get("passed")}
    return OrderReport(str(Path(plan.stage_dir) / "report.html"), str(Path(plan.stage_dir) / "report.json"),
                       doc["passed"], len(items), sum(bool(c["checks"].get("passed")) for c in doc["cycles"]),
                       failures)


@dataclass
class OrderDelivery:
    """A delivered order: where everything is, and whether its checks passed."""

    order_id: str
    out_dir: str
    manifest: str
    report_html: str | None
    report_json: str | None
    passed: bool | None
    dataset_version: int
    tpm_id: str | None
    cycles: list[dict[str, Any]]
    failures: dict[str, str] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """The JSON that ``equicycle order --json`` prints."""
        return {"order_id": self.order_id, "out_dir": self.out_dir, "report_html": self.report_html,
                "report_json": self.report_json, "manifest": self.manifest, "passed": self.passed,
                "dataset_version": self.dataset_version, "tpm_id": self.tpm_id, "cycles": self.cycles}

    def raise_if_failed(self) -> None:
        """An order whose validation checks failed ends in :class:`OrderFailedError` (never a success)."""
        if self.passed is not False:
            return
        failed = list(self.failures) or [c["name"] for c in self.cycles if c.get("status") != "solved"]
        why = "; ".join(f"{name}: {self.failures[name]}" for name in failed if name in self.failures)
        raise OrderFailedError(
            f"order {self.order_id}: the validation checks failed for {len(failed)} of {len(self.cycles)} cycles "
            f"({why or ', '.join(failed) or 'see the report'}); the delivery is kept for inspection at "
            f"{self.out_dir}, report {self.report_html}",
            order_id=self.order_id, out_dir=self.out_dir, report_html=self.report_html, failed=failed,
            reasons=self.failures)


#: the solver fields the manifest records per cycle (None where a failed transformation has none)
SOLVER_KEYS = ("status", "iterations", "solve_s", "rel_dev", "modes_kept", "a_max_ok", "method", "error")


def _rig_record(plan: OrderPlan, oc: CycleOutcome) -> dict[str, Any] | None:
    """The manifest's rig entry of a cycle: its run (paths relative to the delivery), a skip with its
    reason when the order drives cycles but this one had no equivalent, or None without a rig."""
    if oc.rig is not None:
        rec = relative_paths(oc.rig.to_dict(), plan.stage_dir)
        if len(oc.rigs) > 1:  # several rig vehicles: every run
            rec = {**rec, "runs": [relative_paths(r.to_dict(), plan.stage_dir) for r in oc.rigs]}
        return rec
    if plan.rig_target:
        return {"name": oc.name, "skipped": True, "reason": "no equivalent cycle"}
    return None


def _delivered_files(plan: OrderPlan, outcomes: Sequence[CycleOutcome], report: OrderReport) -> list[str]:
    """Every staged file that is delivered (the work folder's are not)."""
    files = [p for oc in outcomes for p in oc.equivalent.paths]
    files += [p for oc in outcomes for p in oc.candidate.paths if "/.work/" not in p]
    files += [p for oc in outcomes for r in (oc.rigs or ([oc.rig] if oc.rig is not None else []))
              for p in (r.metrics_path, r.trace) if p]
    files.append(plan.tpm.path)
    if report.report_html:
        files += [report.report_html, report.report_json]
    return files


def deliver_order(plan: OrderPlan, outcomes: Sequence[CycleOutcome], report: OrderReport,
                  timings_s: dict[str, float], dask: str | None = None) -> OrderDelivery:
    """Write the lineage manifest, move the staging folder to ``<out>/<order_id>`` and describe the delivery."""
    o, stage = plan.order, plan.stage_dir
    pinned = plan.pinned
    per_cycle = [{"name": oc.name, "candidate": oc.candidate.record(),
                  "solver": {k: oc.equivalent.to_dict().get(k) for k in SOLVER_KEYS},
                  "attempts": oc.attempt_records(), "rig": _rig_record(plan, oc)}
                 for oc in outcomes]
    manifest = build_manifest(
        order=o.model_dump(mode="json"), warehouse=pinned.warehouse, dataset_version=pinned.dataset_version,
        tables={"at_pin": pinned.table_versions, "at_delivery": table_versions(pinned.warehouse),
                "samples_version_of_dataset": pinned.samples_version},
        tpm={k: v for k, v in plan.tpm.to_dict().items() if k != "path"} | {"file": TPM_FILE},
        seeds={"order_seed": o.seed, "cycle_seeds": plan.seeds, "derivation": "the candidates are the n lowest "
               "accepted k of one request with the order seed (conditioned: pool seed = order seed); a replacement "
               "candidate after a failed transformation uses SeedSequence([seed_i, attempt]) with seed_i from "
               "numpy SeedSequence(order_seed).spawn(n)"},
        generation={"tried": sum(c.request.get("tried") or 0 for oc in outcomes for c, _ in oc.attempts),
                    "seconds": sum(c.request.get("seconds") or 0.0 for oc in outcomes for c, _ in oc.attempts)},
        cycles=per_cycle, files=file_entries(stage, _delivered_files(plan, outcomes, report)), timings_s=timings_s,
        extra={"targets": plan.targets, "report_passed": report.passed, "dask": dask})
    write_manifest(stage, manifest)
    final = deliver(stage, plan.out_root, o.order_id)
    cycles = [{"name": oc.name, "path": oc.equivalent.paths[0] if oc.equivalent.paths else None,
               "paths": list(oc.equivalent.paths), "status": oc.equivalent.status, "error": oc.equivalent.error,
               "candidate_paths": [p for p in oc.candidate.paths if "/.work/" not in p],
               "fuel_l_per_100km": oc.rig.metrics.get("fuel_l_per_100km") if oc.rig is not None else None}
              for oc in outcomes]
    return OrderDelivery(**rebase_paths({
        "order_id": o.order_id, "out_dir": stage, "manifest": str(Path(stage) / MANIFEST_NAME),
        "report_html": report.report_html, "report_json": report.report_json, "passed": report.passed,
        "dataset_version": pinned.dataset_version, "tpm_id": plan.tpm.tpm_id, "cycles": cycles,
        "failures": report.failures}, stage, final))


def discard_staging(stage_dir: str) -> None:
    """Remove the staging folder of a failed order (the previous delivery stays untouched)."""
    from tasks.order import staging

    shutil.rmtree(stage_dir, ignore_errors=True)
    staging.release(stage_dir)


def deliver(stage_dir: str, out_root: str | Path, order_id: str) -> str:
    """Move the staging folder to ``<out_root>/<order_id>`` (replacing an older delivery)."""
    final = Path(out_root) / order_id
    shutil.rmtree(Path(stage_dir) / ".work", ignore_errors=True)
    old = None
    if final.exists():
        old = Path(out_root) / ".staging" / f"{order_id}-old-{uuid.uuid4().hex[:8]}"
        os.replace(final, old)
    os.replace(stage_dir, final)
    from tasks.order import staging

    staging.release(stage_dir)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
    return str(final)


def relative_paths(obj: Any, root: str) -> Any:
    """Every path string under ``root`` in a nested record made relative to ``root`` (what a delivery's
    own files say, so they stay valid wherever the delivery folder is moved)."""
    return rebase_paths(obj, str(root).rstrip("/") + "/", "")


def rebase_paths(obj: Any, old: str, new: str) -> Any:
    """Replace the staging prefix in every path string of a nested result."""
    if isinstance(obj, str):
        return new + obj[len(old):] if obj.startswith(old) else obj
    if isinstance(obj, list):
        return [rebase_paths(x, old, new) for x in obj]
    if isinstance(obj, dict):
        return {k: rebase_paths(v, old, new) for k, v in obj.items()}
    return obj
