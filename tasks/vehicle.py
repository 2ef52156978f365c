"""Longitudinal vehicle model: parameter sets Ω, road load, coasting, a_max, operating modes.

Everything here is SI inside: speed [m/s], acceleration [m/s²], force [N], mass [kg].
This module is the *one* definition of the operating modes (METHOD §2) used by the
measures, the candidate selection and the transformation constraints.

Road load (METHOD §1), on a flat road unless ``grade`` is given::

    F(t)   = F_air + F_roll + F_m (+ F_grade)
    F_air  = ½ ρ_a c_d A_f (v + v0)²        v0 = head wind [m/s]
    F_roll = m g c_r                       only while v > 0
    F_m    = m a
    F_grade = m g sin θ                    p = tan θ = grade (rise/run), see tasks.grade

With a grade, coasting and the modes see it too: a sample that holds its speed down a hill
is coasting (or braking), not traction. With no grade (``None``) or θ ≡ 0 every function takes
the flat code path, so every flat number is unchanged to the bit.

or, when dyno coefficients are given, ``F_air + F_roll = F0 + F1 v + F2 v² + F3 v³ + F4 v⁴``.

Coasting (F = 0) obeys dv/dt = −k1² v² − k2², k1 = sqrt(ρ_a c_d A_f / 2m), k2 = sqrt(c_r g)::

    v_coast(v, Δt) = (k2/k1) tan(arctan((k1/k2) v) − k1 k2 Δt),   clipped at 0

References: Nyberg, "Evaluation, Generation, and Transformation of Driving Cycles",
Linköping 2015, papers C (Table 1) and D (§2.2, §5.1).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field, replace
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from equicycle.errors import VehicleError
from equicycle.units import KMH  # noqa: F401 - 1 km/h in m/s, re-exported
from tasks.grade import is_flat, is_symbolic, sin_theta

FloatArray = npt.NDArray[np.float64]

# ---------------------------------------------------------------------------------------
# operating modes: the single definition
# ---------------------------------------------------------------------------------------
IDLE = 0
TRACTION = 1
COASTING = 2
BRAKING = 3
MODE_NAMES = {IDLE: "idle", TRACTION: "traction", COASTING: "coasting", BRAKING: "braking"}

#: a sample is idle when its speed is below this [m/s] (0.036 km/h; ingestion snaps to 0)
IDLE_SPEED_MPS = 1e-2
#: |v_k − v_coast(v_{k−1})| within this is coasting [m/s]; above is traction, below braking
MODE_TOL_MPS = 1e-6



@dataclass(frozen=True)
class Vehicle:
    """A parameter set Ω (METHOD §1).

    Parameters
    ----------
    name : preset or file name.
    mass_kg : vehicle (test) mass m. [kg]
    cd : aerodynamic drag coefficient c_d. [-]
    frontal_area_m2 : frontal area A_f. [m²]
    cr : rolling resistance coefficient c_r. [-]
    rho_air_kgpm3 : air density ρ_a. [kg/m³]
    g_mps2 : gravitational acceleration g. [m/s²]
    wheel_radius_m : wheel radius r_w. [m]
    headwind_mps : head wind v0 for the dyno form of F_air. [m/s]
    road_load_n : optional dyno coefficients (F0 [N], F1 [N/(m/s)], F2 [N/(m/s)²],
        F3, F4); when given they replace F_air + F_roll.
    """

    name: str
    mass_kg: float
    cd: float
    frontal_area_m2: float
    cr: float
    rho_air_kgpm3: float = 1.29
    g_mps2: float = 9.81
    wheel_radius_m: float = 0.30
    headwind_mps: float = 0.0
    road_load_n: tuple[float, ...] | None = None
    extra: dict[str, Any] = field(default_factory=dict, compare=False, hash=False)

    def __post_init__(self) -> None:
        problems = []
        for f in ("mass_kg", "cd", "frontal_area_m2", "cr", "rho_air_kgpm3", "g_mps2", "wheel_radius_m"):
            val = getattr(self, f)
            if isinstance(val, bool) or not isinstance(val, (int, float)) or not math.isfinite(val) or val <= 0:
                problems.append(f"{f}={val!r} must be a positive finite number")
        if self.road_load_n is not None:
            rl_ok = isinstance(self.road_load_n, (list, tuple)) and all(
                not isinstance(x, bool) and isinstance(x, (int, float)) and math.isfinite(x) for x in self.road_load_n)
            if not rl_ok or not 1 <= len(self.road_load_n) <= 5:
                problems.append(f"road_load_n={self.road_load_n!r} must be a list of 1 to 5 finite numbers F0..F4 "
                                "[N, N/(m/s), N/(m/s)², ...]")
            else:
                object.__setattr__(self, "road_load_n", tuple(float(x) for x in self.road_load_n))
        if problems:
            raise VehicleError(f"vehicle {self.name!r}: " + "; ".join(problems), vehicle=self.name)

    # -- derived constants -------------------------------------------------------------
    @property
    def k_air(self) -> float:
        """½ ρ_a c_d A_f, so that F_air = k_air v². [N/(m/s)² = kg/m]"""
        return 0.5 * self.rho_air_kgpm3 * self.cd * self.frontal_area_m2

    @property
    def f_roll_n(self) -> float:
        """m g c_r. [N]"""
        return self.mass_kg * self.g_mps2 * self.cr

    @property
    def k1(self) -> float:
        """sqrt(ρ_a c_d A_f / 2m). [1/m^½]"""
        return math.sqrt(self.k_air / self.mass_kg)

    @property
    def k2(self) -> float:
        """sqrt(c_r g). [m^½/s]"""
        return math.sqrt(self.cr * self.g_mps2)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["road_load_n"] = list(self.road_load_n) if self.road_load_n is not None else None
        return d

    def with_(self, **changes: Any) -> Vehicle:
        return replace(self, **changes)


PRESETS: dict[str, Vehicle] = {
    # papers C and D, Table 1
    "paper-d": Vehicle("paper-d", mass_kg=1600.0, cd=0.40, frontal_area_m2=2.15, cr=0.013,
                       rho_air_kgpm3=1.29, g_mps2=9.81, wheel_radius_m=0.30),
    # paper B: VW Passat Ecofuel DSG, 110 kW
    "passat-2009": Vehicle("passat-2009", mass_kg=1401.0, cd=0.32, frontal_area_m2=2.0, cr=0.01,
                           rho_air_kgpm3=1.202, g_mps2=9.81, wheel_radius_m=0.30),
}

_FIELDS = {"mass_kg", "cd", "frontal_area_m2", "cr", "rho_air_kgpm3", "g_mps2", "wheel_radius_m",
           "headwind_mps", "road_load_n", "name"}
#: a vehicle file's rated power [kW], its source, and v_max [km/h] (GTR 15's class and downscaling,
#: :mod:`tasks.regulation`); kept in ``extra["rated"]``, outside the road-load parameters Ω
RATED_FIELDS = ("rated_power_kw", "rated_power_source", "max_speed_kmh")


def _pop_rated(d: dict[str, Any], name: str) -> dict[str, Any]:
    rated = {k: d.pop(k) for k in RATED_FIELDS if k in d}
    for k in ("rated_power_kw", "max_speed_kmh"):
        x = rated.get(k)
        if x is not None and (isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x) or x <= 0):
            raise VehicleError(f"vehicle {name!r}: {k}={x!r} must be a positive finite number")
    return rated


def vehicle_from_dict(d: dict[str, Any], name: str = "custom") -> Vehicle:
    """Build a Vehicle from a mapping; ``base: PRESET`` starts from a preset."""
    if not isinstance(d, dict):
        raise VehicleError(f"vehicle {name!r}: expected a mapping of parameters, got {type(d).__name__}")
    d = dict(d)
    base = d.pop("base", None)
    if isinstance(d.get("road_load_n"), list):      # JSON has no tuples
        d["road_load_n"] = tuple(d["road_load_n"])
    rated = _pop_rated(d, name)
    unknown = sorted(set(d) - _FIELDS)
    if unknown:
        raise VehicleError(f"vehicle {name!r}: unknown parameter(s) {unknown}; known: {sorted(_FIELDS | set(RATED_FIELDS))}")
    if rated:
        d["extra"] = {"rated": rated}
    if base is not None:
        if base not in PRESETS:
            raise VehicleError(f"vehicle {name!r}: unknown base preset {base!r}; presets: {sorted(PRESETS)}")
        d.setdefault("name", name)
        return replace(PRESETS[base], **d)
    missing = sorted({"mass_kg", "cd", "frontal_area_m2", "cr"} - set(d))
    if missing:
        raise VehicleError(f"vehicle {name!r}: missing parameter(s) {missing} (or give 'base: PRESET')")
    d.setdefault("name", name)
    return Vehicle(**d)


def load_vehicle(spec: str | Path | dict | Vehicle | None = None) -> Vehicle:
    """A preset name, a YAML/JSON file, a mapping or a Vehicle → Vehicle (default ``paper-d``).

    A FASTSim vehicle (a shipped one by name, ``"2022 Tesla Model 3 RWD"``, or a FASTSim vehicle
    file) is mapped onto a Vehicle by :func:`vehicle_from_fastsim`.
    """
    if spec is None:
        return PRESETS["paper-d"]
    if isinstance(spec, Vehicle):
        return spec
    if isinstance(spec, dict):
        return vehicle_from_dict(spec)
    s = str(spec)
    if s in PRESETS:
        return PRESETS[s]
    p = Path(s)
    if not p.is_file():
        from tasks.vehicle_fastsim import fastsim_resource  # FASTSim's shipped vehicles

        if fastsim_resource(s) is not None:
            return vehicle_from_fastsim(s)
        raise VehicleError(f"vehicle {s!r} is neither a preset ({', '.join(sorted(PRESETS))}), a FASTSim vehicle "
                           f"(`equicycle rig vehicles`) nor a file")
    text = p.read_text()
    try:
        if p.suffix.lower() == ".json":
            data = json.loads(text)
        else:
            import yaml

            data = yaml.safe_load(text)
    except Exception as exc:  # noqa: BLE001 - any parse error becomes one clear message
        raise VehicleError(f"vehicle file {s}: cannot parse: {exc}") from None
    if isinstance(data, dict) and "vehicle" in data and isinstance(data["vehicle"], dict):
        data = data["vehicle"]
    if isinstance(data, dict) and "pt_type" in data and "chassis" in data:  # a FASTSim vehicle file
        return vehicle_from_fastsim(p)
    return vehicle_from_dict(data, name=p.stem)


def vehicle_from_fastsim(spec: str | Path | Any, name: str | None = None) -> Vehicle:
    """Our Vehicle for a FASTSim vehicle (resource name, file or fastsim.Vehicle), mapped by
    :func:`tasks.vehicle_fastsim.vehicle_fields` (one Vehicle per name or file, built once)."""
    from tasks.vehicle_fastsim import vehicle_fields, vehicle_key

    if isinstance(spec, (str, Path)):
        return _fastsim_mapped(vehicle_key(spec), name)
    return Vehicle(**vehicle_fields(spec, name))


@lru_cache(maxsize=32)
def _fastsim_mapped(key: str, name: str | None) -> Vehicle:
    from tasks.vehicle_fastsim import vehicle_fields

    return Vehicle(**vehicle_fields(key, name))


# ---------------------------------------------------------------------------------------
# road load and power
# ---------------------------------------------------------------------------------------
def resistance_n(veh: Vehicle, v: npt.ArrayLike, grade: npt.ArrayLike = 0.0) -> FloatArray:
    """F_air + F_roll (+ F_grade = m g sin θ, p = tan θ) at speed ``v`` [m/s] → [N]. F_roll only while v > 0."""
    v = np.asarray(v, dtype=float)
    moving = v > IDLE_SPEED_MPS
    if veh.road_load_n is not None:
        f = np.zeros_like(v)
        for i, c in enumerate(veh.road_load_n):
            f = f + c * v**i
        f = np.where(moving, f, 0.0)
    else:
        f = veh.k_air * (v + veh.headwind_mps) ** 2 * np.sign(v + veh.headwind_mps) + np.where(moving, veh.f_roll_n, 0.0)
    return f + veh.mass_kg * veh.g_mps2 * sin_theta(grade)


def road_load_n(veh: Vehicle, v: npt.ArrayLike, a: npt.ArrayLike, grade: npt.ArrayLike = 0.0) -> FloatArray:
    """Tractive force F(v, a) = F_air + F_roll + m a (+ m g sin θ). [N]"""
    return resistance_n(veh, v, grade) + veh.mass_kg * np.asarray(a, dtype=float)


def previous(v: npt.ArrayLike) -> FloatArray:
    """v_{k−1} for every sample; the first sample's predecessor is itself (a_0 = 0)."""
    v = np.asarray(v, dtype=float)
    return np.concatenate([v[..., :1], v[..., :-1]], axis=-1)


def acceleration(v: npt.ArrayLike, dt: float = 1.0) -> FloatArray:
    """Backward-difference acceleration a_k = (v_k − v_{k−1})/Δt, a_0 = 0. [m/s²]

    The same discretisation as the modes: sample k's mode and acceleration both describe
    the step from k−1 to k.
    """
    v = np.asarray(v, dtype=float)
    return (v - previous(v)) / dt


def tractive_power_w(veh: Vehicle, v: Any, v_prev: Any, f_res_n: Any, dt: float = 1.0) -> Any:
    """The power formula of :func:`power_w` from its pieces, for numpy arrays or CasADi symbols. [W]

    ``P_k = f_res,k v̄_k + m (v_k² − v_{k−1}²) / (2Δt)`` with v̄_k = (v_k + v_{k−1})/2, ``f_res_n`` =
    F_air + F_roll (+ F_grade) at v̄_k [N] and ``v_prev`` = v_{k−1} [m/s]. Plain arithmetic only, so
    the transformation NLP calls it on CasADi expressions and sees exactly this definition.
    """
    return f_res_n * (v + v_prev) * 0.5 + veh.mass_kg * (v * v - v_prev * v_prev) / (2.0 * dt)


def power_w(veh: Vehicle, v: npt.ArrayLike, dt: float = 1.0, grade: npt.ArrayLike = 0.0) -> FloatArray:
    """Tractive power of the step k−1 → k at every sample: midpoint speed, backward acceleration. [W]

    ::

        P_k = (m a_k + F_air(v̄_k) + F_roll(v̄_k) (+ F_grade,k)) v̄_k,   a_k = (v_k − v_{k−1})/Δt,
        v̄_k = (v_k + v_{k−1})/2,   so   m a_k v̄_k = m (v_k² − v_{k−1}²)/(2Δt)

    (v_{−1} := v_0, so P_0 has no inertial term). This is the discretisation that reproduces paper
    D §6.3's NEDC numbers (NEDC-1220, ``paper-d``): P_avg 3.6595 kW (paper 3.66), P_max 41.815 kW
    (paper 41.8), E_recup 1.3360 MJ (paper 1.33: 0.006 MJ = 0.45 % above; no discretisation tried
    reaches it together with the other two — see README "Power and recuperation"). The inertial
    part is the exact rate of change of kinetic energy over the step (it telescopes: over a cycle
    from standstill to standstill it sums to 0, and over a traction run to [v²/2]·m, the form of
    γ in :func:`tasks.measures.abg`); the resistive part is taken at the step's mean speed. The
    older forms: F(v_k, a_k)·v_k gave E_recup 1.271 MJ, P_max 42.16 kW; the kinetic-energy form with
    the resistance at v_k gave 1.365 MJ, 42.10 kW (both miss the paper).
    """
    v = np.asarray(v, dtype=float)
    vp = previous(v)
    return tractive_power_w(veh, v, vp, resistance_n(veh, 0.5 * (v + vp), grade), dt)


# ---------------------------------------------------------------------------------------
# coasting and modes
# ---------------------------------------------------------------------------------------
class _NumpyOps:
    tan = staticmethod(np.tan)
    atan = staticmethod(np.arctan)

    @staticmethod
    def fmax(a, b):
        return np.maximum(a, b)


class ScalarOps:
    """Plain-float operations for :func:`v_coast` and :func:`a_max_mps2` in sequential loops
    (a trace rebuilt sample by sample), where numpy's per-call overhead dominates."""

    tan = staticmethod(math.tan)
    atan = staticmethod(math.atan)
    fmax = staticmethod(max)
    fmin = staticmethod(min)

    @staticmethod
    def if_else(cond: bool, a: float, b: float) -> float:
        return a if cond else b


def v_coast(veh: Vehicle, v_prev: Any, dt: float = 1.0, ops: Any = None, grade: Any = None) -> Any:
    """Speed after coasting (F = 0) for Δt from ``v_prev`` [m/s] → [m/s].

    ``ops`` supplies ``tan``, ``atan`` and ``fmax``: numpy by default; pass the ``casadi``
    module to get the same expression symbolically for the transformation NLP. For a
    vehicle with dyno coefficients F0…F4, or on a grade (``grade``: p = tan θ, a number or one
    per step, numeric also under casadi), the coasting ODE m dv/dt = −F_res(v) − m g sin θ is
    integrated with RK4 (10 sub-steps), with the same operations. Down a hill steeper than the
    rolling resistance a coasting car speeds up, from standstill too.
    """
    ops = ops or _NumpyOps
    climb = None if is_flat(grade) else veh.g_mps2 * sin_theta(grade)
    if climb is None and veh.road_load_n is None and veh.headwind_mps == 0.0:
        k1, k2 = veh.k1, veh.k2
        arg = ops.atan((k1 / k2) * v_prev) - k1 * k2 * dt
        return (k2 / k1) * ops.tan(ops.fmax(arg, 0.0))
    if climb is not None and not is_symbolic(climb):
        climb = float(climb) if np.ndim(climb) == 0 else (ops.DM(climb) if hasattr(ops, "DM") else climb)
    n = 10
    h = dt / n
    v = v_prev
    for _ in range(n):
        s1 = _coast_rate(veh, v, ops, climb)
        s2 = _coast_rate(veh, v + 0.5 * h * s1, ops, climb)
        s3 = _coast_rate(veh, v + 0.5 * h * s2, ops, climb)
        s4 = _coast_rate(veh, v + h * s3, ops, climb)
        v = ops.fmax(v + h / 6.0 * (s1 + 2 * s2 + 2 * s3 + s4), 0.0)
    return v


def _coast_rate(veh: Vehicle, v: Any, ops: Any, climb: Any = None) -> Any:
    if veh.road_load_n is not None:
        f = 0.0
        for i, c in enumerate(veh.road_load_n):
            f = f + c * v**i
    else:
        w = v + veh.headwind_mps
        f = veh.k_air * w * w + veh.f_roll_n
    rate = -f / veh.mass_kg
    return rate if climb is None else rate - climb


def modes(veh: Vehicle, v: npt.ArrayLike, dt: float = 1.0, grade: Any = None) -> npt.NDArray[np.int8]:
    """Operating mode of every sample (METHOD §2), along the last axis.

    idle: v_k < IDLE_SPEED_MPS; otherwise traction if v_k > v_coast(v_{k−1}) + MODE_TOL_MPS,
    braking if v_k < v_coast(v_{k−1}) − MODE_TOL_MPS, coasting in between. ``grade`` (one per
    sample, the grade under the step k−1 → k) makes v_coast the coasting speed on that slope.
    """
    v = np.asarray(v, dtype=float)
    vc = v_coast(veh, previous(v), dt, grade=grade)
    out = np.full(v.shape, COASTING, dtype=np.int8)
    out[v > vc + MODE_TOL_MPS] = TRACTION
    out[v < vc - MODE_TOL_MPS] = BRAKING
    out[v < IDLE_SPEED_MPS] = IDLE
    return out


# ---------------------------------------------------------------------------------------
# acceleration limit
# ---------------------------------------------------------------------------------------
def a_max_mps2(v: Any, ops: Any = None) -> Any:
    """Fleet acceleration limit a_max(v) of paper C §5.2 [m/s²], v in [m/s].

    3 m/s² up to 60 km/h; from 60 to 160 km/h falling linearly 1.2 − 0.8 (v − 60)/100
    (v in km/h); 0.4 m/s² above 160 km/h. At exactly 60 km/h the lower branch applies
    (1.2 m/s²): the limit is defined as 3 m/s² on (0, 60) km/h and the linear branch on
    [60, 160] km/h, so a value is defined everywhere. With ``ops=casadi`` the same
    piecewise function is returned symbolically (``if_else``).
    """
    if ops is None:
        vk = np.asarray(v, dtype=float) / KMH
        lin = 1.2 - 0.8 * (np.clip(vk, 60.0, 160.0) - 60.0) / 100.0
        return np.where(vk < 60.0, 3.0, lin)
    vk = v / KMH
    lin = 1.2 - 0.8 * (ops.fmin(ops.fmax(vk, 60.0), 160.0) - 60.0) / 100.0
    return ops.if_else(vk < 60.0, 3.0, lin)
