"""FASTSim vehicles: finding them by name, loading them, and mapping them onto our :class:`~tasks.vehicle.Vehicle`.

NREL's FASTSim 3 (PyPI ``fastsim``, Apache-2.0) ships nine vehicles as resources
(``fastsim.Vehicle.list_resources()``): conventional (2012 Ford Fusion, 2026 Chrysler Pacifica),
HEV (2016 Toyota Prius Two, 2021 Hyundai Sonata Hybrid) and BEV (2016 Nissan Leaf 30 kWh,
2020 Chevrolet Bolt EV, 2022 Tesla Model 3 RWD, 2022 Renault Zoe). A vehicle is named by its
resource file name, by that name without ``.yaml`` and ``thrml`` (case and ``_``/space do not
matter: ``"2022 Tesla Model 3 RWD"``, ``"2016_TOYOTA_Prius_Two"``), by the vehicle's own ``name``
field (``"2016 Toyota Prius Two FWD"``), or by a FASTSim vehicle file (YAML/JSON with ``pt_type``
and ``chassis``). Where a model exists with and without a thermal model (the Pacifica), the bare
name is the one without; add ``thrml`` for the other.

**The mapping** (:func:`vehicle_fields`; :func:`tasks.vehicle.vehicle_from_fastsim` builds the Vehicle). MTF targets, operating modes and the P3 power
constraints need m, c_d, A_f, c_r, ρ_a, g. FASTSim's road load at speed v (``pwr_drag``,
``pwr_rr``, ``pwr_accel``, ``pwr_whl_inertia`` of its vehicle history) is::

    P_drag = ½ ρ_F c_d A_f v̄³            P_rr = m g_F c_rr v̄   (times cos θ on a grade)
    P_accel = m (v_k² − v_{k−1}²)/(2Δt)   P_whl = ½ n_w J_w / r_w² (v_k² − v_{k−1}²)/Δt

with v̄ the step's mean speed, m the vehicle's test mass, n_w wheels of inertia J_w and radius
r_w. ρ_F and g_F are FASTSim's own constants; they are *read from FASTSim* by a probe run at a
constant 20 m/s (FASTSim 3.1.0 gives ρ_F = 1.17285 kg/m³, g_F = 9.8 m/s²: its history column
``air_density`` says 1.2, but its drag uses 1.17285), so the mapping follows the installed
FASTSim rather than a remembered number. Our Vehicle has one mass, so the wheels' rotating
inertia m_rot = n_w J_w / r_w² (29 kg on the Tesla, 1.7 %) is folded into it::

    mass_kg = m + m_rot      cr = c_rr m / (m + m_rot)      cd, frontal_area_m2 = FASTSim's
    rho_air_kgpm3 = ρ_F      g_mps2 = g_F                  wheel_radius_m = r_w

so that F_roll = (m + m_rot) g cr = m g_F c_rr (FASTSim's rolling resistance, exactly), F_air =
FASTSim's drag at steady speed (exactly), and the inertial force (m + m_rot) a = FASTSim's
P_accel + P_whl over v. What differs: the grade force (ours (m + m_rot) g sin θ, FASTSim's
m g sin θ: 1.7 % of it) and the discretisation of drag (FASTSim's step-mean speed, ours the
sample's). ``extra["fastsim"]`` keeps FASTSim's own m, c_rr, m_rot, powertrain and battery.
"""

from __future__ import annotations

import re
from functools import lru_cache
from pathlib import Path
from typing import Any

from equicycle.errors import VehicleError

#: the constant speed of the probe run that reads FASTSim's ρ and g [m/s]
PROBE_SPEED_MPS = 20.0
#: FASTSim's powertrain type → our word
POWERTRAINS = {"Conv": "conventional", "HEV": "HEV", "BEV": "BEV", "PHEV": "PHEV"}


def _norm(s: str) -> str:
    s = str(s).strip().lower().replace("_", " ")
    s = re.sub(r"\.(yaml|yml|json)$", "", s)
    return re.sub(r"\s+", " ", s).strip()


def _bare(s: str) -> str:
    return re.sub(r"\s*thrml$", "", _norm(s)).strip()


def _fastsim() -> Any:
    try:
        import fastsim
    except ImportError as exc:  # pragma: no cover - a regular dependency
        raise VehicleError(f"FASTSim is not installed ({exc}); `pip install 'fastsim>=3.1,<3.2'`") from None
    return fastsim


@lru_cache(maxsize=1)
def resource_files() -> tuple[str, ...]:
    """The vehicle resource files FASTSim ships, sorted."""
    return tuple(sorted(str(p) for p in _fastsim().Vehicle.list_resources()))


@lru_cache(maxsize=1)
def _resource_names() -> dict[str, str]:
    """Every accepted spelling → resource file (the thermal-free file wins a bare name)."""
    fs = _fastsim()
    out: dict[str, str] = {}
    for f in resource_files():
        out[_norm(f)] = f
        for key in (_bare(f), _norm(fs.Vehicle.from_resource(f, skip_init=True).to_dict().get("name") or "")):
            if key and (key not in out or "thrml" in out[key]):
                out[key] = f
    return out


def fastsim_resource(spec: str) -> str | None:
    """The resource file ``spec`` names (see the module docstring), or None."""
    s = str(spec)
    if s.lower().startswith("fastsim:"):
        s = s[len("fastsim:"):]
    return _resource_names().get(_norm(s)) or _resource_names().get(_bare(s))


def is_fastsim_file(path: str | Path) -> bool:
    """A YAML/JSON file that holds a FASTSim vehicle (``pt_type`` and ``chassis`` at the top)."""
    p = Path(path)
    if not p.is_file() or p.suffix.lower() not in (".yaml", ".yml", ".json"):
        return False
    head = p.read_text(errors="replace")[:200_000]
    return bool(re.search(r"^\"?pt_type\"?\s*:", head, re.M) and re.search(r"^\"?chassis\"?\s*:", head, re.M)) or (
        p.suffix.lower() == ".json" and '"pt_type"' in head and '"chassis"' in head)


def is_fastsim_spec(spec: Any) -> bool:
    """``spec`` names a FASTSim vehicle (a resource or a FASTSim vehicle file)."""
    if not isinstance(spec, (str, Path)):
        return False
    s = str(spec)
    if Path(s).is_file():
        return is_fastsim_file(s)
    return fastsim_resource(s) is not None


def load_fastsim_vehicle(spec: str | Path | Any) -> Any:
    """A ``fastsim.Vehicle`` from a resource name or a FASTSim vehicle file (a new object each call)."""
    fs = _fastsim()
    if isinstance(spec, fs.Vehicle):
        return fs.Vehicle.from_dict(spec.to_dict())
    s = str(spec)
    p = Path(s)
    try:
        if p.is_file():
            if not is_fastsim_file(p):
                raise VehicleError(f"vehicle file {s}: not a FASTSim vehicle (no top-level 'pt_type' and 'chassis')")
            return fs.Vehicle.from_file(str(p))
        res = fastsim_resource(s)
        if res is None:
            raise VehicleError(f"vehicle {s!r} is not a FASTSim vehicle: give one of {list(vehicle_names())} "
                               f"(`equicycle rig vehicles`) or a FASTSim vehicle file")
        return fs.Vehicle.from_resource(res)
    except VehicleError:
        raise
    except Exception as exc:  # noqa: BLE001 - FASTSim's parse/init errors become one message
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise VehicleError(f"FASTSim vehicle {s!r}: FASTSim cannot load it: {first}") from None


def display_name(resource: str) -> str:
    """The short name of a shipped vehicle: its file name without ``.yaml``, ``_`` as spaces, and
    without ``thrml`` unless another file has the same bare name."""
    stem = re.sub(r"\s+", " ", Path(resource).stem.replace("_", " ")).strip()
    bare = re.sub(r"\s*thrml$", "", stem)
    twins = [f for f in resource_files() if _bare(f) == _bare(resource)]
    return stem if len(twins) > 1 else bare


def vehicle_names() -> tuple[str, ...]:
    """The short names of the shipped vehicles (:func:`display_name`)."""
    return tuple(display_name(f) for f in resource_files())


def powertrain(fs_vehicle: Any) -> str:
    """``conventional``, ``HEV``, ``BEV`` (or ``PHEV``) of a fastsim.Vehicle."""
    t = fs_vehicle.veh_type()
    return POWERTRAINS.get(t, t)


def battery_of(fs_vehicle: Any) -> dict[str, float] | None:
    """Usable-window facts of the vehicle's battery (None for a conventional car):
    capacity [J], min/max SOC [-]."""
    d = fs_vehicle.to_dict()
    pt = next(iter(d["pt_type"].values()))
    res = pt.get("res") if isinstance(pt, dict) else None
    if not res:
        return None
    return {"energy_capacity_j": float(res["energy_capacity_joules"]), "min_soc": float(res["min_soc"]),
            "max_soc": float(res["max_soc"])}


@lru_cache(maxsize=1)
def fastsim_constants() -> dict[str, float]:
    """FASTSim's air density ρ_F [kg/m³] and gravity g_F [m/s²], read from a constant-speed probe run
    of the Fusion (its drag and rolling-resistance powers at :data:`PROBE_SPEED_MPS`)."""
    fs = _fastsim()
    veh = fs.Vehicle.from_resource(_resource_names()[_bare("2012 Ford Fusion")])
    v = PROBE_SPEED_MPS
    n = int(v) + 5  # 1 m/s² up to v, then 5 s at v
    sd = fs.SimDrive(veh, fs.Cycle.from_dict({"time_seconds": [float(k) for k in range(n + 1)],
                                              "speed_meters_per_second": [min(float(k), v) for k in range(n + 1)]}))
    sd.run()
    h = sd.to_dict()["veh"]["history"]
    ch = veh.to_dict()["chassis"]
    m = float(h["mass_kilograms"][-1])
    rho = float(h["pwr_drag_watts"][-1]) / (0.5 * ch["drag_coef"] * ch["frontal_area_square_meters"] * v ** 3)
    g = float(h["pwr_rr_watts"][-1]) / (m * ch["wheel_rr_coef"] * v)
    return {"rho_air_kgpm3": rho, "g_mps2": g}


def fastsim_mass_kg(fs_vehicle: Any) -> float:
    """The vehicle's test mass m as FASTSim simulates it [kg]."""
    m = fs_vehicle.to_dict().get("mass_kilograms")
    if m is None:  # pragma: no cover - every shipped vehicle has its mass after init
        raise VehicleError(f"FASTSim vehicle {fs_vehicle.to_dict().get('name')!r} has no mass after init")
    return float(m)


def vehicle_key(spec: str | Path) -> str:
    """The cache key of a FASTSim vehicle given by name or file: the file's path, else the shipped resource."""
    key = str(spec)
    return key if Path(key).is_file() else (fastsim_resource(key) or key)


def vehicle_fields(spec: str | Path | Any, name: str | None = None) -> dict[str, Any]:
    """The fields of our :class:`~tasks.vehicle.Vehicle` for a FASTSim vehicle (resource name, file or
    fastsim.Vehicle); :func:`tasks.vehicle.vehicle_from_fastsim` builds the Vehicle from them.

    The mapping is the module docstring's: rotating wheel inertia folded into the mass, c_r
    scaled so m g c_r stays FASTSim's, FASTSim's own ρ and g. ``extra["fastsim"]`` records the
    resource or file, the powertrain, FASTSim's m [kg], c_rr [-], m_rot [kg] and the battery.
    """
    if isinstance(spec, (str, Path)):
        key = vehicle_key(spec)
        return _map(load_fastsim_vehicle(key), key, name)
    return _map(spec, None, name)


def _map(fsv: Any, source: str | None, name: str | None) -> dict[str, Any]:
    d = fsv.to_dict()
    ch = d["chassis"]
    m = fastsim_mass_kg(fsv)
    r_w = float(ch["wheel_radius_meters"])
    m_rot = float(ch["num_wheels"]) * float(ch["wheel_inertia_kilogram_square_meters"]) / r_w ** 2
    c = fastsim_constants()
    m_eff = m + m_rot
    extra = {"fastsim": {"source": source, "name": d.get("name"), "powertrain": powertrain(fsv), "mass_kg": m,
                         "wheel_rr_coef": float(ch["wheel_rr_coef"]), "rotating_mass_kg": m_rot,
                         "battery": battery_of(fsv)}}
    return {"name": name or str(d.get("name") or source or "fastsim"), "mass_kg": m_eff, "cd": float(ch["drag_coef"]),
            "frontal_area_m2": float(ch["frontal_area_square_meters"]), "cr": float(ch["wheel_rr_coef"]) * m / m_eff,
            "rho_air_kgpm3": c["rho_air_kgpm3"], "g_mps2": c["g_mps2"], "wheel_radius_m": r_w, "extra": extra}


def vehicles_table() -> list[dict[str, Any]]:
    """What can be driven on the FASTSim rig: one row per shipped vehicle (name, resource,
    powertrain, mass, c_d, A_f, c_rr, battery capacity and window)."""
    rows = []
    for f in resource_files():
        fsv = load_fastsim_vehicle(f)
        d = fsv.to_dict()
        ch = d["chassis"]
        bat = battery_of(fsv)
        rows.append({"name": display_name(f), "resource": f,
                     "vehicle_name": d.get("name"), "powertrain": powertrain(fsv), "mass_kg": fastsim_mass_kg(fsv),
                     "cd": ch["drag_coef"], "frontal_area_m2": ch["frontal_area_square_meters"],
                     "cr": ch["wheel_rr_coef"], "battery_kwh": bat["energy_capacity_j"] / 3.6e6 if bat else None,
                     "soc_window": [bat["min_soc"], bat["max_soc"]] if bat else None})
    return rows


__all__ = ["battery_of", "fastsim_constants", "fastsim_mass_kg", "fastsim_resource", "is_fastsim_file",
           "is_fastsim_spec", "load_fastsim_vehicle", "powertrain", "resource_files", "vehicle_fields",
           "vehicle_key", "vehicle_names", "vehicles_table"]
