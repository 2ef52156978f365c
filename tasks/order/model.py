"""Cycle orders: what a customer asks for, as a pydantic model, and its validation.

An order names the fleet data to learn from (a category, or filter rules), optionally pins a
dataset version, names the vehicle (a preset or parameters), the equivalence targets (a
reference cycle and/or explicit α, β, γ, P_avg, E_recup, P_max), the selection thresholds ψ,
how many cycles of what duration to deliver, the seed, segments to insert, the rig and the
outputs. Its JSON Schema is ``schemas/order.json`` (exported from :class:`Order` by
:func:`order_json_schema`; a test checks the committed file equals the export).

:func:`validate_order` checks an order *before any work starts* and reports **every** problem
at once in one :class:`~equicycle.errors.OrderError` (``problems`` is the list): the schema
errors pydantic finds plus semantic checks that need the product's registries (library
cycles, vehicle presets, vehicle parameters, insert placement, rig address, and, given a
warehouse, the dataset version).

Units: SI inside (``duration_s``, ``p_avg_w``); an insert may be given in km/h
(``speed_kmh``) because that is how segments are specified in practice, and is converted here.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import ConfigDict, Field, ValidationError, model_validator

from equicycle.errors import EquicycleError, OrderError
from equicycle.numbers import StrictNumbers
from equicycle.units import KMH
from tasks.rig.impair import LinkImpairment

#: measures a reference cycle can lend to the targets (delta: a reference with a grade)
MATCHABLE = ("alpha", "beta", "gamma", "p_avg_w", "e_recup_j", "p_max_w", "delta")
#: measures the transformation keeps equal (P_max is an upper bound there)
EQUALITY_TARGETS = ("alpha", "beta", "gamma", "p_avg_w", "e_recup_j", "delta")

_ID_RE = r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$"


class _Strict(StrictNumbers):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Targets(_Strict):
    """Equivalence targets: a reference cycle's measures and/or explicit values (SI)."""

    reference: str | None = Field(None, description="library cycle name (e.g. nedc-1220) or a CSV/Parquet file")
    match: list[Literal["alpha", "beta", "gamma", "p_avg_w", "e_recup_j", "p_max_w", "delta"]] = Field(
        default_factory=lambda: ["alpha", "beta", "gamma"],
        description="measures of the reference to match (alpha, beta, gamma by default; delta needs a reference "
                    "with a grade)")
    alpha: float | None = Field(None, gt=0, description="α [m²/s²]; overrides the reference's")
    beta: float | None = Field(None, gt=0, le=1, description="β [-]; overrides the reference's")
    gamma: float | None = Field(None, gt=0, description="γ [m/s²]; overrides the reference's")
    p_avg_w: float | None = Field(None, description="average tractive power P_avg [W] (equality)")
    e_recup_j: float | None = Field(None, ge=0, description="recuperable braking energy E_recup [J] (equality)")
    p_max_w: float | None = Field(None, gt=0, description="upper bound on tractive power P_max [W]")
    delta: float | None = Field(None, description="grade component δ [m/s²] (F̄_grade = m δ; equality, needs roads "
                                                  "or graded candidates)")


class Psi(_Strict):
    """Candidate selection thresholds |1 − θ(v)/θ′| ≤ ψ_θ (paper C §5.3)."""

    alpha: float = Field(0.06, gt=0, le=1)
    beta: float = Field(0.04, gt=0, le=1)
    gamma: float = Field(0.24, gt=0, le=1)


class Insert(_Strict):
    """A speed segment v_spec on τ_spec = [t_start_s, t_start_s + (len − 1) Δt] kept fixed."""

    t_start_s: float = Field(..., ge=0, description="time of the first sample of the segment [s]")
    speed_kmh: list[float] | None = Field(None, min_length=1, description="segment speeds [km/h], 1 Hz")
    speed_mps: list[float] | None = Field(None, min_length=1, description="segment speeds [m/s], 1 Hz")

    def speeds_mps(self) -> np.ndarray:
        if self.speed_mps is not None:
            return np.asarray(self.speed_mps, dtype=float)
        return np.asarray(self.speed_kmh or [], dtype=float) * KMH

    def times_s(self, dt_s: float = 1.0) -> np.ndarray:
        return self.t_start_s + dt_s * np.arange(self.speeds_mps().size)


class RigSpec(_Strict):
    """Where the cycles are driven: ``simulated``, ``udp://host:port``, ``none`` (skip), or a list of
    rigs the cycles are spread over (cycle i on rig i mod n). Runs on one UDP rig go one after
    another (a rig drives one test at a time); different rigs and the simulated rig run in parallel."""

    target: str | list[str] = Field(
        "simulated", description="simulated | udp://host:port | none, or a list of rigs (simulated, udp://host:port) "
                                 "to spread the cycles over, in turn")
    key_file: str | None = Field(None, description="pre-shared key file of the UDP rig(s) (`rig serve --key-file`); "
                                                   "a target's own ?key-file= wins")
    params: dict[str, Any] = Field(default_factory=dict, description="rig parameters passed to the rig stage")
    backend: Literal["simulated", "fastsim"] = Field(
        "simulated", description="simulated: our dyno and driver (or the UDP rig of target); fastsim: FASTSim 3 "
                                 "powertrains (BEV, HEV, conventional) in-process")
    vehicle: str | list[str] | None = Field(
        None, description="backend fastsim: the FASTSim vehicle(s) to drive (shipped names, `equicycle rig "
                          "vehicles`, or FASTSim vehicle files); several fan out like cycles; default: the order's "
                          "vehicle")

    ambient_c: float | None = Field(
        None, ge=-50, le=60, description="backend fastsim: the test cell's air temperature [°C], the vehicle soaked "
                                         "at it (FASTSim's thermal vehicles; default 22 °C)")
    impairment: LinkImpairment | None = Field(
        None, description="a seeded link impairment on the simulated clock (tasks/rig/impair.py): per direction "
                          "(up: commands, down: states) delay_s, jitter_s, jitter_dist, loss, burst (Gilbert–Elliott "
                          "p, r, loss_bad, loss_good), reorder, duplicate, outage_at_s/outage_s; seed; late_command. "
                          "The same as rig.params.link.impairment")

    def rig_params(self) -> dict[str, Any]:
        """The rig parameters of the runs: ``params`` with ``impairment`` in its link section."""
        if self.impairment is None:
            return self.params
        p = {k: (dict(v) if isinstance(v, dict) else v) for k, v in self.params.items()}
        p["link"] = {**(p.get("link") or {}), "impairment": self.impairment.model_dump(mode="json")}
        return p

    def vehicles(self) -> list[str] | None:
        """The FASTSim vehicles to drive (None: the order's vehicle)."""
        if self.vehicle is None:
            return None
        return [self.vehicle] if isinstance(self.vehicle, str) else list(self.vehicle)

    def targets(self) -> list[str]:
        """The rigs to drive on ([] for none), each UDP one with its key file in ``?key-file=``."""
        raw = [self.target] if isinstance(self.target, str) else list(self.target)
        if raw == ["none"]:
            return []
        return [t if not (t.startswith("udp://") and self.key_file and "?" not in t) else f"{t}?key-file={self.key_file}"
                for t in raw]


class Roads(_Strict):
    """Put the candidates on roads generated from the category's grade chain (its drives with a grade)."""

    enabled: bool = Field(False, description="generate a road for every candidate (tasks.markov.road)")
    delta: tuple[float | None, float | None] | None = Field(
        None, description="window [low, high] on the candidates' grade component δ [m/s²]")
    elevation_gain_m_per_100km: tuple[float | None, float | None] | None = Field(
        None, description="window [low, high] on the candidates' elevation gain [m/100 km] (RDE: below 1200)")


class Quality(_Strict):
    """Bounds on the delivered cycles' quality (tasks.quality); a candidate whose equivalent breaks one is
    replaced like one whose transformation failed, and the report says which bounds held."""

    max_unseen_transition_share: float | None = Field(
        None, ge=0, le=1, description="largest share of the equivalent's state-to-state transitions that the "
                                      "category's chain never made [-]")
    max_peak_speed_kmh: float | Literal["fleet-p99"] | None = Field(
        None, description="the equivalent's top speed at most this [km/h], or 'fleet-p99': the category's 99th "
                          "percentile speed")
    max_jerk_ratio: float | None = Field(
        None, gt=0, description="largest ‖Δ²v‖² of the equivalent over its candidate's (< 1: smoother) [-]")

    def bounds(self) -> dict[str, Any]:
        """The bounds that are set."""
        return {k: v for k, v in self.model_dump().items() if v is not None}


class Outputs(_Strict):
    """What is delivered to ``out/<order_id>/``."""

    formats: list[Literal["parquet", "csv", "csv-kmh", "csv-mph", "mdf4"]] = Field(
        default_factory=lambda: ["parquet"], min_length=1,
        description="parquet / csv (SI: t_s, speed_mps); with one of them, the bench formats csv-kmh, csv-mph, mdf4 "
                    "(10 Hz, a phase column where the cycle has phases; tasks/cycle_export.py)")
    report: bool = Field(True, description="write the validation report (HTML + report.json)")
    candidates: bool = Field(True, description="also deliver the untransformed candidates")


class Order(_Strict):
    """A cycle order (see the module docstring)."""

    order_id: str = Field(..., pattern=_ID_RE, description="identifier, also the output folder name")
    category: str | None = Field(None, description="fleet category (e.g. urban, mixed, highway, short...)")
    filters: dict[str, Any] | None = Field(None, description="category rules passed to the categorise stage")
    dataset_version: int | None = Field(None, ge=0, description="warehouse dataset version; default: current")
    vehicle: str | dict[str, Any] = Field("paper-d", description="preset name or parameter mapping (base: PRESET ok)")
    targets: Targets
    psi: Psi = Field(default_factory=Psi)
    n_cycles: int = Field(3, ge=1, le=1000)
    duration_s: float = Field(1220.0, gt=0, le=86400, description="target duration of the generated cycles [s]")
    seed: int = Field(0, ge=0, le=2**63 - 1)
    max_tries: int = Field(200_000, ge=1, le=100_000_000, description="rejection: generated cycles allowed; "
                           "conditioned: sampler runs allowed (at most 10^8: a bound a run reaches in hours, "
                           "not years)")
    generation_method: Literal["conditioned", "rejection"] = Field(
        "conditioned", description="conditioned: the category's chain conditioned on the psi window, sampled by "
                                   "excursions (exact rejection, MCMC where that is rare); rejection: step whole "
                                   "chains and keep those inside")
    transform_method: str = Field("nlp", description="transformation method: nlp (paper D) or three-step (baseline)")
    inserts: list[Insert] = Field(default_factory=list)
    rig: RigSpec = Field(default_factory=RigSpec)
    roads: Roads = Field(default_factory=Roads)
    quality: Quality = Field(default_factory=Quality)
    outputs: Outputs = Field(default_factory=Outputs)
    notes: str = ""

    @model_validator(mode="after")
    def _category_or_filters(self) -> Order:
        if self.category is None and self.filters is None:
            raise ValueError("give a 'category' or 'filters' (category rules)")
        return self

    # -- convenience ---------------------------------------------------------------
    def vehicle_obj(self):
        from tasks.vehicle import load_vehicle

        return load_vehicle(self.vehicle)

    def category_name(self) -> str:
        """The category to use: ``category``, or the one category the ``filters`` define."""
        if self.category is not None:
            return self.category
        cats = (self.filters or {}).get("categories") or {}
        return next(iter(cats)) if len(cats) == 1 else "custom"

    def category_label(self) -> str:
        return self.category_name()

    def inserts_arrays(self) -> list[tuple[list[float], float]]:
        """Inserts as the transformation stage takes them: ``[(speeds [m/s], start time [s]), ...]``."""
        return [(ins.speeds_mps().tolist(), float(ins.t_start_s)) for ins in self.inserts]


def order_json_schema() -> dict[str, Any]:
    """The JSON Schema of :class:`Order` (committed as ``schemas/order.json``)."""
    schema = Order.model_json_schema()
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    schema["$id"] = "https://equicycle.example/schemas/order.json"
    return schema


def _loc(loc: tuple[Any, ...]) -> str:
    return ".".join(str(x) for x in loc) or "order"


def _pydantic_problems(exc: ValidationError) -> list[str]:
    out = []
    for e in exc.errors(include_url=False):
        msg = e["msg"]
        if e.get("type") == "extra_forbidden":
            msg = "unknown field (typo?)"
        inp = e.get("input")
        shown = "" if e.get("type") in ("missing", "extra_forbidden") or isinstance(inp, dict) else f" (got {inp!r})"
        out.append(f"{_loc(e['loc'])}: {msg}{shown}")
    return out


def _semantic_problems(data: dict[str, Any], warehouse: Any = None) -> list[str]:
    """Checks that need the product's registries, on the raw mapping (best effort per field)."""
    return (_vehicle_problems(data) + _target_problems(data) + _road_problems(data) + _insert_problems(data)
            + _rig_and_method_problems(data) + _envelope_problems(data) + _category_problems(data)
            + _version_problems(data, warehouse))


def _vehicle_problems(data: dict[str, Any]) -> list[str]:
    from tasks.vehicle import PRESETS, load_vehicle
    from tasks.vehicle_fastsim import is_fastsim_spec

    veh = data.get("vehicle", "paper-d")
    if isinstance(veh, str):
        if veh not in PRESETS and not Path(veh).is_file() and not is_fastsim_spec(veh):
            return [f"vehicle: unknown preset {veh!r}; presets: {', '.join(sorted(PRESETS))} "
                    "(or a FASTSim vehicle from `equicycle rig vehicles`, a parameter mapping, an existing "
                    "YAML/JSON file)"]
    elif isinstance(veh, dict):
        try:
            load_vehicle(veh)
        except EquicycleError as exc:
            return [f"vehicle: {exc}"]
    return []


def _target_problems(data: dict[str, Any]) -> list[str]:
    from tasks.cycles import catalog, resolve_cycle

    targets = data.get("targets")
    if not isinstance(targets, dict):
        return []
    ref = targets.get("reference")
    if isinstance(ref, str):
        try:
            ref_cycle = resolve_cycle(ref)
        except EquicycleError:
            return [f"targets.reference: unknown cycle {ref!r}; library cycles: "
                    f"{', '.join(catalog())} (or an existing CSV/Parquet file)"]
        if "delta" in (targets.get("match") or []) and ref_cycle.grade_frac is None:
            return [f"targets.match: delta asked but the reference {ref!r} is flat (no grade_frac "
                    "column); give a reference with a grade, or an explicit delta"]
    elif ref is None:
        missing = [k for k in ("alpha", "beta", "gamma") if targets.get(k) is None]
        if missing:
            return [f"targets: without a reference cycle give alpha, beta and gamma explicitly "
                    f"(missing {', '.join(missing)})"]
    return []


def _road_problems(data: dict[str, Any]) -> list[str]:
    problems = []
    roads = data.get("roads") or {}
    roads_on = isinstance(roads, dict) and bool(roads.get("enabled"))
    targets = data.get("targets")
    if isinstance(targets, dict):
        wants_delta = targets.get("delta") is not None or "delta" in (targets.get("match") or [])
        if wants_delta and not roads_on:
            problems.append("targets: a delta (grade component) target needs graded candidates: set roads.enabled "
                            "(roads from the category's grade chain)")
    if roads_on and data.get("transform_method") in ("three-step", "three-step-shape"):
        problems.append("transform_method: three-step takes a grade by time, and candidates on roads have theirs "
                        "by distance; use nlp with roads")
    if roads_on and data.get("inserts"):
        problems.append("inserts: inserted segments on candidates with a road (a grade by distance) are not "
                        "supported; drop the inserts or the roads")
    return problems


def _insert_problems(data: dict[str, Any]) -> list[str]:
    problems: list[str] = []
    dur = data.get("duration_s", 1220.0)
    inserts = data.get("inserts") or []
    if not isinstance(inserts, list):
        return problems
    for i, ins in enumerate(inserts):
        if not isinstance(ins, dict):
            continue
        has_kmh, has_mps = ins.get("speed_kmh") is not None, ins.get("speed_mps") is not None
        if has_kmh == has_mps:
            problems.append(f"inserts.{i}: give exactly one of speed_kmh or speed_mps")
            continue
        sp = ins.get("speed_kmh") if has_kmh else ins.get("speed_mps")
        t0 = ins.get("t_start_s")
        if isinstance(sp, list) and all(isinstance(x, (int, float)) for x in sp):
            if any(x < 0 for x in sp):
                problems.append(f"inserts.{i}: speeds must be ≥ 0")
            if isinstance(t0, (int, float)) and isinstance(dur, (int, float)) and t0 + len(sp) > dur:
                problems.append(f"inserts.{i}: segment [{t0}, {t0 + len(sp) - 1}] s does not fit in "
                                f"duration_s={dur} s")
    return problems


def _rig_and_method_problems(data: dict[str, Any]) -> list[str]:
    from tasks.vehicle_fastsim import is_fastsim_spec

    problems = []
    rig = data.get("rig")
    veh = data.get("vehicle", "paper-d")
    problems.extend(_rig_problems(rig))
    if isinstance(rig, dict) and rig.get("backend") == "fastsim":  # FASTSim powertrains (tasks/rig/fastsim_backend.py)
        if rig.get("target", "simulated") != "simulated":
            problems.append(f"rig.backend: fastsim runs in-process; rig.target {rig.get('target')!r} (UDP and HIL "
                            "stay with the simulated rig) cannot be combined with it")
        rv = rig.get("vehicle")
        if isinstance(rv, str):
            specs = [("rig.vehicle", rv)]
        elif isinstance(rv, list):
            specs = [(f"rig.vehicle.{j}", x) for j, x in enumerate(rv)]
        else:
            specs = [("vehicle", veh)] if rv is None else []
        for where, spec in specs:
            if not isinstance(spec, str) or not is_fastsim_spec(spec):
                problems.append(f"{where}: {spec!r} is not a FASTSim vehicle (a name from `equicycle rig vehicles` "
                                "or a FASTSim vehicle file), and rig.backend is fastsim")
    if isinstance(rig, dict) and rig.get("impairment") is not None:
        if rig.get("backend") == "fastsim":
            problems.append("rig.impairment: FASTSim runs have no rig link; drop the impairment or use the simulated "
                            "or a UDP rig")
        if isinstance(rig.get("params"), dict) and isinstance(rig["params"].get("link"), dict) and \
                rig["params"]["link"].get("impairment") is not None:
            problems.append("rig.impairment and rig.params.link.impairment: give the impairment once")
    fmts = (data.get("outputs") or {}).get("formats") if isinstance(data.get("outputs"), dict) else None
    if isinstance(fmts, list) and fmts and not {"parquet", "csv"} & set(fmts):
        problems.append(f"outputs.formats {fmts}: the bench formats (csv-kmh, csv-mph, mdf4) come beside parquet or "
                        "csv, which the order's later stages read back; add one of them")
    if isinstance(rig, dict) and rig.get("backend") != "fastsim" and rig.get("ambient_c") is not None:
        problems.append("rig.ambient_c: only FASTSim's thermal vehicles model the ambient; set rig.backend to fastsim")
    if isinstance(rig, dict) and rig.get("backend") != "fastsim" and rig.get("vehicle") is not None:
        problems.append("rig.vehicle: names FASTSim vehicles; set rig.backend to fastsim (the simulated rig drives "
                        "the order's vehicle)")
    method = data.get("transform_method", "nlp")
    if isinstance(method, str) and method not in ("nlp", "three-step", "three-step-shape"):
        problems.append(f"transform_method: {method!r} is not 'nlp', 'three-step' or 'three-step-shape'")
    return problems


def _rig_problems(rig: Any) -> list[str]:
    """The rig block checked when the order is loaded: every target's scheme and port, its key file
    readable, its host name resolvable (not 45 s later, at the rig stage)."""
    if not isinstance(rig, dict):
        return []
    tgt, key_file = rig.get("target", "simulated"), rig.get("key_file")
    targets = [tgt] if isinstance(tgt, str) else tgt if isinstance(tgt, list) else []
    problems = []
    if isinstance(tgt, list) and not tgt:
        problems.append("rig.target: an empty list; give one rig or more (or 'none' to skip the rig runs)")
    if isinstance(tgt, list) and "none" in tgt:
        problems.append("rig.target: 'none' cannot be in a list of rigs; give 'none' alone to skip the rig runs")
    from tasks.rig.wire import check_rig_target, read_key_file

    for i, t in enumerate(targets):
        where = "rig.target" if isinstance(tgt, str) else f"rig.target.{i}"
        if not isinstance(t, str) or t in ("simulated", "none"):
            continue
        try:
            check_rig_target(t, where=where)
        except EquicycleError as exc:
            problems.append(str(exc))
    if isinstance(key_file, str):
        if not any(isinstance(t, str) and t.startswith("udp://") for t in targets):
            problems.append("rig.key_file: given, but no rig target is udp://host:port (a key is for the UDP link)")
        try:
            read_key_file(key_file, where="rig.key_file")
        except EquicycleError as exc:
            problems.append(str(exc))
    return problems


def _envelope_problems(data: dict[str, Any]) -> list[str]:
    """The rig parameters validate, and (unless ``rig.target`` is none) the reference cycle and every
    insert fit the rig's dyno envelope (:func:`tasks.rig.envelope.check_cycle`, from the road load
    alone): the delivered cycles keep the reference's α, β, γ and carry the inserts as they are."""
    from tasks.rig.params import rig_params_from_dict

    rig = data.get("rig") if isinstance(data.get("rig"), dict) else {}
    if rig.get("target", "simulated") == "none":
        return []
    try:
        params = rig_params_from_dict(rig.get("params") or {}, where="rig.params")
    except EquicycleError as exc:
        return [str(exc)]
    try:
        from tasks.cycles import cycle_from_arrays, resolve_cycle
        from tasks.rig.envelope import check_cycle
        from tasks.vehicle import load_vehicle

        veh = load_vehicle(data.get("vehicle", "paper-d"))
    except EquicycleError:  # reported by _vehicle_problems
        return []
    fix = ("the bench cannot drive it; give a rig with a larger envelope (rig.params.dyno), a lighter demand, "
           "or rig.target none to deliver without driving")
    problems = []
    targets = data.get("targets") if isinstance(data.get("targets"), dict) else {}
    ref = targets.get("reference")
    if isinstance(ref, str):
        try:
            cyc = resolve_cycle(ref)
        except EquicycleError:  # reported by _target_problems
            cyc = None
        if cyc is not None:
            chk = check_cycle(cyc, veh, params)
            if not chk.fits:
                problems.append(f"targets.reference: {_beyond(chk)}; the equivalent cycles keep its α, β, γ: {fix}")
    for i, ins in enumerate(data.get("inserts") or []):
        if not isinstance(ins, dict):
            continue
        sp = ins.get("speed_mps") if ins.get("speed_mps") is not None else ins.get("speed_kmh")
        if not isinstance(sp, list) or not sp or not all(isinstance(x, (int, float)) and x >= 0 for x in sp):
            continue
        v = np.asarray(sp, dtype=float) * (1.0 if ins.get("speed_mps") is not None else KMH)
        t0 = ins.get("t_start_s") if isinstance(ins.get("t_start_s"), (int, float)) else 0.0
        try:
            chk = check_cycle(cycle_from_arrays(f"insert {i}", t0 + np.arange(v.size), v), veh, params)
        except EquicycleError:  # a segment too short to be a cycle asks nothing of the dyno's envelope
            continue
        if not chk.fits:
            problems.append(f"inserts.{i}: {_beyond(chk)}; every delivered cycle carries the insert: {fix}")
    return problems


def _beyond(chk: Any) -> str:
    fb = chk.first_beyond or {}
    n = chk.counts["beyond_momentary_samples"]
    shown = ", ".join(map(str, chk.beyond_samples)) + (" ..." if n > len(chk.beyond_samples) else "")
    return (f"{chk.cycle} does not fit the rig's dyno envelope with {chk.vehicle}: {n} samples beyond the momentary "
            f"envelope (samples {shown}); the first, sample {fb.get('index')} at t={fb.get('t_s', 0):.0f} s, asks "
            f"{fb.get('axle_torque_nm', 0):+.0f} N m per axle at {fb.get('axle_speed_rpm', 0):.0f} rpm, "
            f"{fb.get('excess_nm', 0):.0f} N m ({fb.get('excess_pct') or 0:.0f} %) beyond the limit "
            f"{fb.get('limit_nm', 0):.0f} N m")


def _version_problems(data: dict[str, Any], warehouse: Any) -> list[str]:
    version = data.get("dataset_version")
    if warehouse is None or not isinstance(version, int) or isinstance(version, bool):
        return []
    cur = warehouse.version()
    if cur is None:
        return [f"dataset_version: {version} asked but the warehouse {getattr(warehouse, 'root', '')} "
                "is empty; run `equicycle refresh` (or ingest) first"]
    if version > cur:
        return [f"dataset_version: {version} does not exist yet (current version is {cur})"]
    return []


def _category_problems(data: dict[str, Any]) -> list[str]:
    """Unknown category, or filters (category rules) that do not validate."""
    cat, filters = data.get("category"), data.get("filters")
    if cat is not None and not isinstance(cat, str):
        return []
    if filters is not None and not isinstance(filters, dict):
        return []
    try:
        from tasks.categorise.rules import definitions, load_rules, resolve
    except ImportError:  # the categorise stage is not installed: only the schema checks apply
        return []
    try:
        user = load_rules(filters)
        defs = definitions(filters)
    except EquicycleError as exc:
        probs = exc.context.get("problems") or [str(exc)]
        return [f"filters: {p}" for p in probs]
    if cat is None:
        if filters is not None and len(user) != 1:
            return [f"category: the filters define {len(user)} categories ({', '.join(user) or 'none'}); "
                    "name the one to use in 'category'"]
        return []
    try:
        resolve(cat, defs, where="order")
    except EquicycleError:
        return [f"category: unknown category {cat!r}; known: {', '.join(defs)}"]
    return []


def load_order_data(order: Order | dict[str, Any] | str | Path) -> dict[str, Any]:
    """An order as a mapping: a dict, an :class:`Order`, a JSON file path, or a JSON string."""
    if isinstance(order, Order):
        return order.model_dump(mode="json")
    if isinstance(order, dict):
        return order
    s = str(order)
    if s.lstrip().startswith("{"):
        text, where = s, "order"
    else:
        p = Path(s)
        if not p.is_file():
            what = "is not a regular file (a FIFO, socket or device)" if p.exists() else "does not exist"
            raise OrderError(f"order file {s} {what}", problems=[f"order: file {s} {what}"])
        from equicycle.strictload import ConfigFileError, read_config_text

        try:
            text, where = read_config_text(p), str(p)
        except (ConfigFileError, OSError) as exc:
            raise OrderError(f"order file {exc}", problems=[f"order: {exc}"]) from None
        except UnicodeDecodeError as exc:
            raise OrderError(f"order file {s} is not UTF-8 text ({exc.reason} at byte {exc.start}); save it as "
                             "UTF-8 JSON", problems=[f"order: file {s} is not UTF-8 text"]) from None
    from equicycle.strictload import DuplicateKeyError, loads_json

    try:
        data = loads_json(text)
    except DuplicateKeyError as exc:
        raise OrderError(f"{where}: {exc}", problems=[f"order: {exc}"], key=exc.key) from None
    except json.JSONDecodeError as exc:
        raise OrderError(f"{where}: not valid JSON: {exc}", problems=[f"order: not valid JSON: {exc}"]) from None
    if not isinstance(data, dict):
        raise OrderError(f"{where}: an order is a JSON object, got {type(data).__name__}",
                         problems=["order: expected a JSON object"])
    return data


def validate_order(order: Order | dict[str, Any] | str | Path, warehouse: Any = None) -> Order:
    """Parse and check an order; raise one :class:`OrderError` listing every problem.

    ``warehouse`` (a :class:`tasks.ingest.warehouse.Warehouse`), when given, lets the check
    include the dataset version.
    """
    data = load_order_data(order)
    problems: list[str] = []
    model: Order | None = None
    try:
        model = Order.model_validate(data)
    except ValidationError as exc:
        problems.extend(_pydantic_problems(exc))
    problems.extend(_semantic_problems(data, warehouse))
    if problems:
        oid = data.get("order_id", "?")
        msg = (f"order {oid!r} has {len(problems)} problem(s):\n  - " + "\n  - ".join(problems)
               + "\nfix them and resubmit (schema: schemas/order.json)")
        raise OrderError(msg, order_id=str(oid), problems=problems)
    assert model is not None
    return model


def resolve_targets(order: Order) -> dict[str, float]:
    """The numeric targets of an order: the reference's matched measures, then explicit values."""
    from tasks.cycles import resolve_cycle
    from tasks.measures import measure

    t = order.targets
    out: dict[str, float] = {}
    if t.reference is not None:
        ref = resolve_cycle(t.reference)
        m = measure(order.vehicle_obj(), ref.speed_mps, ref.dt_s, where=ref.name, grade=ref.grade_frac)
        for k in t.match:
            out[k] = float(m[k])
    for k in MATCHABLE:
        val = getattr(t, k)
        if val is not None:
            out[k] = float(val)
    return out
