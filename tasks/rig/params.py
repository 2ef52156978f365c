"""Rig parameter file: engine, fuel map, gearbox, brakes, driver, road, link, rates.

A rig file is YAML with the sections below; every key is optional and falls back to the
defaults of ``data/rigs/default.yaml`` (the values in this module are the same defaults, so
the product works without the file). Units are in the key names.

``engine``  full-load torque curve (2.0 l DI turbo petrol, ~194 kW / 350 Nm as paper C's rig),
            idle and maximum speed, fuel cut-off speed.
``fuel``    the parametric Willans-type map (see :mod:`tasks.rig.powertrain`).
``gearbox`` the paper C ratios incl. final drive and a speed-based shift schedule with
            hysteresis.
``driver``  PI gains and limits of the driver model (see :mod:`tasks.rig.driver`).
``road``    constant grade or a grade profile by travelled distance, optional head wind.
``link``    UDP timeouts and fault tolerances (see :mod:`tasks.rig.udp`).
``dyno``    the hub dynamometers' envelope per axle (paper B's laboratory by default; see
            :mod:`tasks.rig.envelope`).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Literal

from pydantic import ConfigDict, Field, ValidationError, model_validator

from equicycle.errors import InputError
from equicycle.numbers import StrictNumbers
from equicycle.paths import DATA_DIR
from tasks.rig.impair import LinkImpairment

RIGS_DIR = DATA_DIR / "rigs"
DEFAULT_RIG_FILE = RIGS_DIR / "default.yaml"


class _Model(StrictNumbers):
    model_config = ConfigDict(extra="forbid", frozen=True)


class EngineParams(_Model):
    displacement_l: float = Field(2.0, gt=0)
    idle_rpm: float = Field(800.0, gt=0)
    max_rpm: float = Field(6500.0, gt=0)
    cutoff_rpm: float = Field(1100.0, ge=0, description="overrun fuel cut-off above this speed [rpm]")
    full_load_rpm: tuple[float, ...] = (800.0, 1000.0, 1500.0, 1800.0, 5300.0, 6000.0, 6500.0)
    full_load_nm: tuple[float, ...] = (150.0, 200.0, 300.0, 350.0, 350.0, 309.0, 270.0)

    @model_validator(mode="after")
    def _check(self) -> EngineParams:
        if len(self.full_load_rpm) != len(self.full_load_nm) or len(self.full_load_rpm) < 2:
            raise ValueError("full_load_rpm and full_load_nm must have the same length (≥ 2)")
        if any(b <= a for a, b in zip(self.full_load_rpm, self.full_load_rpm[1:])):
            raise ValueError("full_load_rpm must be strictly increasing")
        if any(t <= 0 for t in self.full_load_nm):
            raise ValueError("full_load_nm must be positive")
        if not self.idle_rpm < self.max_rpm:
            raise ValueError("idle_rpm must be below max_rpm")
        return self


class FuelParams(_Model):
    model: str = Field("willans-map", pattern="^willans-map$")
    lhv_mj_per_kg: float = Field(43.0, gt=0, description="lower heating value of the fuel [MJ/kg]")
    density_kg_per_l: float = Field(0.745, gt=0)
    eta_max: float = Field(0.40, gt=0, le=0.6, description="peak indicated efficiency [-]")
    eta_opt_rpm: float = Field(2500.0, gt=0)
    eta_speed_drop: float = Field(0.012, ge=0, description="relative efficiency loss per (1000 rpm)² off optimum")
    enrich_load: float = Field(0.85, gt=0, le=1, description="full-load enrichment starts at this load [-]")
    enrich_drop: float = Field(0.20, ge=0, lt=1, description="efficiency loss at full load from enrichment [-]")
    fmep_bar: tuple[float, float, float] = Field((0.97, 0.15, 0.05),
                                                 description="friction mean eff. pressure a0 + a1 n + a2 n², n in krpm")
    pmep_bar: float = Field(0.6, ge=0, description="pumping mean eff. pressure at zero load (0 at full load) [bar]")
    idle_fuel_gps: float = Field(0.15, ge=0, description="fuel rate at idle [g/s]")


class GearboxParams(_Model):
    ratios: tuple[float, ...] = (9.97, 5.86, 3.84, 3.68, 2.14)
    upshift_kmh: tuple[float, ...] = (17.0, 30.0, 45.0, 60.0)
    downshift_kmh: tuple[float, ...] = (10.0, 22.0, 36.0, 50.0)
    efficiency: float = Field(1.0, gt=0, le=1)

    @model_validator(mode="after")
    def _check(self) -> GearboxParams:
        n = len(self.ratios)
        if n < 1 or any(r <= 0 for r in self.ratios):
            raise ValueError("ratios must be one or more positive numbers")
        if len(self.upshift_kmh) != n - 1 or len(self.downshift_kmh) != n - 1:
            raise ValueError(f"upshift_kmh and downshift_kmh need {n - 1} values for {n} gears")
        for i, (u, d) in enumerate(zip(self.upshift_kmh, self.downshift_kmh)):
            if not d < u:
                raise ValueError(f"downshift {i + 2}→{i + 1} at {d} km/h must be below upshift "
                                 f"{i + 1}→{i + 2} at {u} km/h (hysteresis)")
        if any(b <= a for a, b in zip(self.upshift_kmh, self.upshift_kmh[1:])):
            raise ValueError("upshift_kmh must be increasing")
        return self


class BrakeParams(_Model):
    max_decel_mps2: float = Field(9.0, gt=0, description="deceleration at full brake pedal [m/s²]")


class DriverParams(_Model):
    kp_per_s: float = Field(2.0, ge=0, description="proportional gain: force m·kp·e [1/s]")
    ki_per_s2: float = Field(0.5, ge=0, description="integral gain: force m·ki·∫e [1/s²]")
    feed_forward: bool = True
    hold_brake: float = Field(0.3, ge=0, le=1, description="brake pedal while standing still [-]")
    pedal_lag_s: float = Field(0.1, ge=0, le=2, description="first-order lag of the pedal actuators (pedal robot) [s]")
    abort_error_kmh: float = Field(15.0, gt=0, description="stop the run when |v_ref − v| exceeds this ...")
    abort_after_s: float = Field(2.0, gt=0, description="... for this long [s]")
    delay_compensation: Literal["none", "smith"] = Field(
        "none", description="none: the PI driver as tuned; smith: a Smith predictor with look-ahead feed-forward by "
                            "the link's measured delay (tasks.rig.driver.SmithDriver)")


class RoadParams(_Model):
    grade: float = Field(0.0, ge=-0.3, le=0.3, description="constant grade (rise/run) [-]")
    grade_profile_distance_m: tuple[float, ...] | None = None
    grade_profile: tuple[float, ...] | None = None
    headwind_mps: float | None = Field(None, description="overrides the vehicle's head wind [m/s]")

    @model_validator(mode="after")
    def _check(self) -> RoadParams:
        d, g = self.grade_profile_distance_m, self.grade_profile
        if (d is None) != (g is None):
            raise ValueError("give both grade_profile_distance_m and grade_profile, or neither")
        if d is not None:
            if len(d) != len(g) or len(d) < 1:
                raise ValueError("grade_profile_distance_m and grade_profile must have the same length")
            if any(b <= a for a, b in zip(d, d[1:])):
                raise ValueError("grade_profile_distance_m must be strictly increasing")
            if any(abs(x) > 0.3 for x in g):
                raise ValueError("grade_profile values must be within ±0.3")
        return self


class LinkParams(_Model):
    reply_timeout_s: float = Field(0.05, gt=0, description="a command not answered within this counts as lost [s]")
    retransmit_s: float | None = Field(None, gt=0, description="a command not yet answered is sent again this "
                                       "often, so that a datagram lost to a flood is replaced within "
                                       "reply_timeout_s (null: reply_timeout_s / 4; reply_timeout_s: the first "
                                       "loss counts) [s]")
    silent_s: float = Field(0.5, gt=0, description="no reply at all for this long: the rig is silent [s]")
    max_rtt_s: float = Field(0.1, gt=0, description="a round trip longer than this is excessive delay [s]")
    max_drops: int = Field(0, ge=0, description="lost replies tolerated (retransmitted) before the run stops")
    max_reordered: int = Field(0, ge=0, description="out-of-order replies tolerated before the run stops")
    realtime: bool = Field(False, description="pace the lock-step loop to wall-clock time")
    busy_wait_s: float = Field(0.0, ge=0, le=86400, description="a rig busy with another session is waited for "
                               "this long (HELLO again every 0.25 s) before the run is refused [s]")
    protocol_version: int | None = Field(None, ge=1, le=3, description="protocol version to write (default 3; "
                                         "1 or 2 for an older rig: no sessions ids, no key)")
    impairment: LinkImpairment | None = Field(None, description="a seeded link impairment on the simulated clock "
                                              "(delay, jitter, loss, bursts, reordering, duplication per direction; "
                                              "tasks.rig.impair); null: none")


class DynoParams(_Model):
    """The hub dynamometers' envelope, per axle (paper B's laboratory by default).

    Up to ``base_rpm`` the torque limits, above it the power limits, up to ``max_rpm``: the limit
    at axle speed ω is min(T, P/ω). ``momentary_max_s`` is how long the momentary band (above the
    continuous limit, within the momentary one) may be used in a row before the dyno derates to its
    continuous limit (until the demand is back inside the continuous envelope): paper B gives no
    duration, 10 s is an ASSUMPTION. ``driven_axles``: hub dynos on one axle (2WD) or both (4WD:
    twice the limits, 248 kW continuous).
    """

    enabled: bool = Field(True, description="clip the dyno torque at the envelope and check runs against it")
    base_rpm: float = Field(1000.0, gt=0, description="axle speed up to which the torque limits apply [rpm]")
    max_rpm: float = Field(2100.0, gt=0, description="maximum axle speed of the dyno [rpm]")
    continuous_torque_nm: float = Field(1180.0, gt=0, description="continuous torque per axle up to base_rpm [N m]")
    momentary_torque_nm: float = Field(2200.0, gt=0, description="momentary torque per axle up to base_rpm [N m]")
    continuous_power_kw: float = Field(124.0, gt=0, description="continuous power per axle above base_rpm [kW]")
    momentary_power_kw: float = Field(230.0, gt=0, description="momentary power per axle above base_rpm [kW]")
    momentary_max_s: float = Field(10.0, gt=0, description="longest stretch in the momentary band (assumption) [s]")
    driven_axles: int = Field(1, ge=1, le=2, description="axles on hub dynos: 1 (2WD) or 2 (4WD)")

    @model_validator(mode="after")
    def _check(self) -> DynoParams:
        if not self.base_rpm < self.max_rpm:
            raise ValueError(f"base_rpm ({self.base_rpm:g}) must be below max_rpm ({self.max_rpm:g})")
        if self.momentary_torque_nm < self.continuous_torque_nm:
            raise ValueError(f"momentary_torque_nm ({self.momentary_torque_nm:g}) must be at least "
                             f"continuous_torque_nm ({self.continuous_torque_nm:g})")
        if self.momentary_power_kw < self.continuous_power_kw:
            raise ValueError(f"momentary_power_kw ({self.momentary_power_kw:g}) must be at least "
                             f"continuous_power_kw ({self.continuous_power_kw:g})")
        w_base = self.base_rpm * math.pi / 30.0
        for kind, t, p in (("continuous", self.continuous_torque_nm, self.continuous_power_kw),
                           ("momentary", self.momentary_torque_nm, self.momentary_power_kw)):
            at_base = t * w_base / 1e3
            if abs(at_base - p) > 0.05 * p:
                raise ValueError(f"{kind}: {t:g} N m at base_rpm {self.base_rpm:g} is {at_base:.1f} kW, more than 5 % "
                                 f"off {kind}_power_kw {p:g} (the envelope would jump at the base speed); make "
                                 f"{kind}_power_kw ≈ {kind}_torque_nm × base_rpm × π/30 / 1000")
        return self


class RigInfo(_Model):
    name: str = "default"
    step_hz: float = Field(100.0, ge=10, le=1000, description="simulation and control rate [Hz]")
    store_hz: float = Field(10.0, ge=1, le=1000, description="rate of the stored trace [Hz]")

    @model_validator(mode="after")
    def _check(self) -> RigInfo:
        ratio = self.step_hz / self.store_hz
        if abs(ratio - round(ratio)) > 1e-9 or ratio < 1:
            raise ValueError("step_hz must be an integer multiple of store_hz")
        return self


class RigParams(_Model):
    rig: RigInfo = RigInfo()
    engine: EngineParams = EngineParams()
    fuel: FuelParams = FuelParams()
    gearbox: GearboxParams = GearboxParams()
    brakes: BrakeParams = BrakeParams()
    driver: DriverParams = DriverParams()
    road: RoadParams = RoadParams()
    link: LinkParams = LinkParams()
    dyno: DynoParams = DynoParams()

    def with_(self, **sections: dict[str, Any]) -> RigParams:
        """A copy with some keys of some sections changed: ``p.with_(link={"max_drops": 3})``."""
        data = self.model_dump()
        for sec, vals in sections.items():
            if sec not in data:
                raise InputError(f"rig parameters: unknown section {sec!r}; sections: {sorted(data)}")
            data[sec].update(vals)
        return rig_params_from_dict(data)


def rig_params_from_dict(data: dict[str, Any] | None, where: str = "rig parameters") -> RigParams:
    """Validate a (nested) mapping into :class:`RigParams`; missing keys take the defaults."""
    if data is None:
        return RigParams()
    if not isinstance(data, dict):
        raise InputError(f"{where}: expected a mapping of sections, got {type(data).__name__}", where=where)
    try:
        return RigParams.model_validate(data)
    except ValidationError as exc:
        problems = "; ".join(f"{'.'.join(str(x) for x in e['loc']) or '(root)'}: {e['msg']}" for e in exc.errors())
        raise InputError(f"{where}: {problems}. Fix the rig file (see data/rigs/default.yaml for every key "
                         f"with its unit).", where=where) from None


def load_rig_params(spec: str | Path | dict | RigParams | None = None) -> RigParams:
    """A rig file (YAML), a mapping, a RigParams or None (→ ``data/rigs/default.yaml`` if present)."""
    if isinstance(spec, RigParams):
        return spec
    if isinstance(spec, dict):
        return rig_params_from_dict(spec)
    path = Path(spec) if spec is not None else DEFAULT_RIG_FILE
    if spec is None and not path.is_file():
        return RigParams()
    if not path.is_file():
        what = "is not a regular file (a FIFO, socket or device)" if path.exists() else "does not exist"
        raise InputError(f"rig file {path} {what}; give a YAML file like data/rigs/default.yaml", where=str(path))
    import yaml

    from equicycle.strictload import ConfigFileError, DuplicateKeyError, load_yaml, read_config_text

    try:
        data = load_yaml(read_config_text(path)) or {}
    except DuplicateKeyError as exc:
        raise InputError(f"rig file {path}: {exc}", where=str(path)) from None
    except (ConfigFileError, UnicodeDecodeError) as exc:
        raise InputError(f"rig file {path}: {exc}", where=str(path)) from None
    except OSError as exc:
        raise InputError(f"rig file {path}: cannot read it: {exc.strerror or exc}", where=str(path)) from None
    except yaml.YAMLError as exc:
        raise InputError(f"rig file {path}: cannot parse YAML: {exc}", where=str(path)) from None
    return rig_params_from_dict(data, where=f"rig file {path}")
