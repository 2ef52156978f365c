"""An order resolved for running: :class:`OrderPlan`, and what each ordered cycle became: :class:`CycleOutcome`.

The order flow validates the order once (:func:`tasks.order.model.validate_order`), pins the
dataset, gets the TPM and stages a folder; :func:`plan_order` puts all of that, with the
resolved vehicle, the numeric targets, the cycle names and the seeds, into one typed plan. The
plan then says what each stage's task is asked (:meth:`OrderPlan.generation`,
:meth:`OrderPlan.transformation`, :meth:`OrderPlan.rig_run`), so the flow only passes objects
from task to task.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tasks.categorise.step import StagedTPM
from tasks.cycles import with_ext
from tasks.markov.step import DEFAULT_MAX_TRIES, GeneratedCandidates
from tasks.order.manifest import derive_seeds, retry_seed
from tasks.order.model import Order, resolve_targets
from tasks.rig.step import RigResult
from tasks.transform.step import TransformedCycle, targets_metadata
from tasks.vehicle import Vehicle

CYCLES_DIR = "cycles"
CANDIDATES_DIR = "candidates"
RIG_DIR = "rig"
#: where candidates go when the order does not deliver them (removed at delivery)
WORK_CANDIDATES_DIR = ".work/candidates"
#: candidates tried per ordered cycle before it is reported as failed
TRANSFORM_ATTEMPTS = 3


def cycle_name(order_id: str, i: int) -> str:
    return f"{order_id}-{i + 1:02d}"


@dataclass
class Candidate:
    """One candidate of a generation request: its files and how it was found.

    ``request`` holds the request's statistics (tries, sampler, seconds) on the first candidate
    of each request only, so that sums over candidates count the work once.
    """

    name: str
    paths: list[str]
    seed: int | None
    k: int | None
    method: str | None
    how: str | None
    rel_dev: dict[str, float] | None
    pool_seed: int | None = None
    request: dict[str, Any] = field(default_factory=dict)

    @property
    def file(self) -> str:
        """The file to read it from (Parquet preferred)."""
        return next((p for p in self.paths if p.endswith(".parquet")), self.paths[0])

    @classmethod
    def from_generated(cls, generated: GeneratedCandidates) -> list[Candidate]:
        """The candidates of a :class:`~tasks.markov.step.GeneratedCandidates`, in order; the first
        carries the request's statistics (and the conditioned sampler's)."""
        res = generated.result
        pool_seed = res.meta.get("pool_seed")
        request = {"tried": res.tried, "accepted": res.accepted, "capped": res.capped, "seconds": res.seconds}
        if res.meta.get("sampler") is not None:
            request["sampler"] = res.meta["sampler"]
        return [cls(name, list(paths), c.seed, c.k, res.meta.get("method"), c.how, c.rel_dev,
                    None if pool_seed is None else int(pool_seed),
                    request if i == 0 else {"tried": 0, "accepted": 0, "capped": 0, "seconds": 0.0})
                for i, (c, name, paths) in enumerate(zip(res.candidates, generated.names, generated.paths))]

    def record(self) -> dict[str, Any]:
        """The manifest's record of the candidate."""
        return {"seed": self.seed, "k": self.k, "tried": self.request.get("tried"),
                "accepted": self.request.get("accepted"), "capped": self.request.get("capped"),
                "seconds": self.request.get("seconds"), "rel_dev": self.rel_dev, "method": self.method,
                "how": self.how, "pool_seed": self.pool_seed,
                "sampler": self.request["sampler"].to_dict() if self.request.get("sampler") else None}


@dataclass
class CycleOutcome:
    """An ordered cycle: every (candidate, transformation) attempt, and the rig run of the result."""

    name: str
    attempts: list[tuple[Candidate, TransformedCycle]] = field(default_factory=list)
    rig: RigResult | None = None
    #: every rig run of the cycle (one per rig vehicle of a FASTSim order; ``rig`` is the first)
    rigs: list[RigResult] = field(default_factory=list)

    @property
    def candidate(self) -> Candidate:
        return self.attempts[-1][0]

    @property
    def equivalent(self) -> TransformedCycle:
        return self.attempts[-1][1]

    @property
    def ok(self) -> bool:
        return self.equivalent.ok

    @property
    def delivered(self) -> bool:
        """An equivalent cycle was written (to drive on the rig and report)."""
        return bool(self.equivalent.paths)

    def needs_replacement(self) -> bool:
        """The last candidate's transformation failed and another attempt is allowed."""
        return not self.ok and len(self.attempts) < TRANSFORM_ATTEMPTS

    def attempt_records(self) -> list[dict[str, Any]]:
        return [{"seed": c.seed, "k": c.k, "status": e.status, "error": e.error} for c, e in self.attempts]


@dataclass
class PinnedDataset:
    """The dataset version an order reads, fixed when it starts.

    warehouse : the warehouse root. dataset_version : the pinned version of ``drives``.
    current_version : the newest version then. samples_version : the ``samples`` version
    that belongs to it. n_drives : drives at that version. table_versions : every table's version.
    """

    warehouse: str
    dataset_version: int
    current_version: int
    samples_version: int | None
    n_drives: int
    table_versions: dict[str, int]


@dataclass
class OrderPlan:
    """A validated order with everything resolved that its tasks need.

    order : the validated :class:`~tasks.order.model.Order`.
    targets : its numeric targets (SI).
    vehicle : the resolved vehicle.
    pinned : the pinned dataset (:func:`tasks.order.step.pin_dataset`).
    tpm : the staged TPM (:func:`tasks.categorise.step.stage_tpm` for the order's vehicle; ``path`` is the staged file).
    out_root : the output root; the delivery is ``<out_root>/<order_id>``.
    stage_dir : the staging folder everything is written to before delivery.
    seeds : one seed per cycle (the replacement candidates' seeds derive from them).
    """

    order: Order
    targets: dict[str, float]
    vehicle: Vehicle
    pinned: PinnedDataset
    tpm: StagedTPM
    out_root: str
    stage_dir: str
    seeds: list[int]

    @property
    def order_id(self) -> str:
        return self.order.order_id

    @property
    def names(self) -> list[str]:
        return [cycle_name(self.order_id, i) for i in range(self.order.n_cycles)]

    @property
    def rig_target(self) -> str | None:
        """The rig(s) the cycles are driven on (comma-separated when several); None: no rig runs."""
        if self.order.rig.backend == "fastsim":
            return "fastsim"
        return ", ".join(self.order.rig.targets()) or None

    def rig_of(self, i: int) -> str:
        """The rig of cycle i: the order's rigs in turn (cycle i on rig i mod n); ``fastsim`` for that backend."""
        if self.order.rig.backend == "fastsim":
            return "fastsim"
        targets = self.order.rig.targets()
        return targets[i % len(targets)]

    @property
    def rig_vehicles(self) -> list[Any]:
        """What the rig drives: the order's vehicle, or (backend fastsim) the rig block's FASTSim vehicles."""
        if self.order.rig.backend == "fastsim":
            return self.order.rig.vehicles() or [self.order.vehicle]
        return [self.vehicle]

    def generation(self, replacing: int | None = None, attempt: int = 0) -> dict[str, Any]:
        """Arguments of the generation task: every cycle's candidate in one request with the order's
        seed, or (``replacing`` cycle i) one replacement with seed ``retry_seed(seed_i, attempt)``."""
        o = self.order
        cand_dir = CANDIDATES_DIR if o.outputs.candidates else WORK_CANDIDATES_DIR
        if replacing is None:
            names, n, seed = self.names, o.n_cycles, o.seed
        else:
            names, n, seed = [self.names[replacing]], 1, retry_seed(self.seeds[replacing], attempt)
        return {"tpm_path": self.tpm.path, "targets": self.targets, "vehicle": self.vehicle,
                "psi": (o.psi.alpha, o.psi.beta, o.psi.gamma), "duration_s": o.duration_s, "n": n, "seed": seed,
                "out_dir": str(Path(self.stage_dir) / cand_dir), "max_tries": o.max_tries or DEFAULT_MAX_TRIES,
                "names": names, "formats": list(o.outputs.formats), "method": o.generation_method,
                "pool_seed": o.seed, **self.roads()}

    def roads(self) -> dict[str, Any]:
        """The generation's road arguments: the staged grade chain and the windows (none without roads)."""
        r = self.order.roads
        if not r.enabled:
            return {}
        return {"roads": self.tpm.grade_chain_path,
                "road_windows": {"delta": r.delta, "elevation_gain_m_per_100km": r.elevation_gain_m_per_100km}}

    def transformation(self, i: int, candidate: Candidate) -> dict[str, Any]:
        """Arguments of the transformation task for cycle i's candidate (failures are recorded)."""
        o = self.order
        name = self.names[i]
        return {"cycle": candidate.file, "targets": self.targets, "vehicle": self.vehicle,
                "out": str(Path(self.stage_dir) / CYCLES_DIR / name), "formats": list(o.outputs.formats),
                "name": name, "source": f"equivalent of {candidate.name}", "kind": "equivalent",
                "metadata": {"equicycle.candidate": candidate.name, "equicycle.targets": targets_metadata(self.targets)},
                "inserts": o.inserts_arrays(), "method": o.transform_method, "keep_going": True,
                "tpm_path": self.tpm.path, "quality_bounds": o.quality.bounds() or None}

    def rig_run(self, outcome: CycleOutcome) -> dict[str, Any]:
        """Arguments of the rig task for a cycle's equivalent (the first rig vehicle's; :meth:`rig_runs`)."""
        return self.rig_runs(outcome)[0]

    def rig_runs(self, outcome: CycleOutcome) -> list[dict[str, Any]]:
        """Arguments of the rig tasks for a cycle's equivalent, one per rig vehicle (several FASTSim
        vehicles fan out like cycles; their files are ``rig/<cycle>--<vehicle>.*``), on the cycle's rig
        (:meth:`rig_of`)."""
        vehicles = self.rig_vehicles
        out = []
        for v in vehicles:
            name = outcome.name if len(vehicles) == 1 else f"{outcome.name}--{_slug(v)}"
            stem = Path(self.stage_dir) / RIG_DIR / name
            out.append({"cycle": outcome.equivalent.paths[0], "vehicle": v,
                        "rig": self.rig_of(self.names.index(outcome.name)),
                        "rig_params": self.order.rig.rig_params() or None, "trace": str(with_ext(stem, ".parquet")),
                        "metrics_json": str(with_ext(stem, ".json")), "relative_to": self.stage_dir})
            if self.order.rig.ambient_c is not None:  # FASTSim's test cell (issue 37)
                out[-1]["ambient_c"] = self.order.rig.ambient_c
        return out


def _slug(v: Any) -> str:
    """A file-name part for a rig vehicle (a FASTSim name or file, or a Vehicle)."""
    import re

    s = getattr(v, "name", None) or Path(str(v)).stem
    return re.sub(r"[^A-Za-z0-9]+", "-", str(s)).strip("-").lower() or "vehicle"


def plan_order(order: Order, pinned: PinnedDataset, tpm: StagedTPM, out_root: str, stage_dir: str) -> OrderPlan:
    """The plan of a validated order on its pinned dataset and TPM."""
    return OrderPlan(order, resolve_targets(order), order.vehicle_obj(), pinned, tpm, str(out_root), stage_dir,
                     derive_seeds(order.seed, order.n_cycles))


__all__ = ["CANDIDATES_DIR", "CYCLES_DIR", "Candidate", "CycleOutcome", "OrderPlan", "PinnedDataset", "RIG_DIR", "TRANSFORM_ATTEMPTS",
           "cycle_name", "plan_order"]
