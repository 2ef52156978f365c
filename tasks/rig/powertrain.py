"""Engine, fuel map and gearbox of the simulated rig (paper C §4's engine-in-the-loop rig).

Engine: full-load torque T_full(n) from a table (2.0 l DI turbo petrol, ~194 kW / 350 Nm).
The accelerator pedal p ∈ [0, 1] is a torque request between the zero-pedal torque T_min(n)
and full load (a torque-based engine controller)::

    T_e = T_min(n) + p (T_full(n) − T_min(n))
    T_min(n) = −T_loss(n, 0)   above the fuel cut-off speed (overrun: fuel cut, engine drags)
    T_min(n) = 0               at or below it (the idle controller keeps the engine turning)

Fuel: a parametric Willans-type map depending on engine speed **and** torque. With the
friction mean effective pressure fmep(n) = a0 + a1 n + a2 n² (n in krpm) and pumping
pmep (1 − load), load = T_e / T_full::

    T_loss(n, T_e) = (fmep(n) + pmep (1 − load)) · 1e5 · V_d / (4π)     [N m]
    η_i(n, load)   = η_max (1 − c_n ((n − n_opt)/1000)²) (1 − c_e max(0, load − l_e)/(1 − l_e))
    ṁ_f            = (T_e + T_loss) ω / (η_i · LHV)                      [kg/s]

so the efficiency falls at part load (pumping, friction share), off the optimum speed and at
full load (enrichment): the same wheel work costs different fuel at different operating points,
which is what lets the MTF components predict fuel better than the total MTF (paper C §4).
Zero pedal above the cut-off speed burns no fuel; standing still (neutral) or below it burns
``idle_fuel_gps``.

Gearbox: the paper C ratios (incl. final drive) 9.97, 5.86, 3.84, 3.68, 2.14, an ideal
(or constant-efficiency) driveline, gear chosen by vehicle speed with hysteresis (upshift
above ``upshift_kmh[i]`` from gear i+1, downshift below ``downshift_kmh[i]`` from gear i+2).
Below the speed where the engine would run under idle in first gear the clutch slips: the
engine runs at idle speed and passes its torque through.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from equicycle.units import KMH
from tasks.rig.params import EngineParams, FuelParams, GearboxParams

RPM_PER_RADPS = 30.0 / math.pi
#: knot spacing of the precomputed full-load table (linear in between, so exact for knots on the grid) [rpm]
_TABLE_RPM = 5.0


class Engine:
    """Full-load curve, zero-pedal torque and the fuel map, as fast scalar functions."""

    def __init__(self, eng: EngineParams, fuel: FuelParams) -> None:
        self.p = eng
        self.f = fuel
        self.idle_rpm = eng.idle_rpm
        self.max_rpm = eng.max_rpm
        self.cutoff_rpm = eng.cutoff_rpm
        grid = np.arange(0.0, eng.max_rpm + 2 * _TABLE_RPM, _TABLE_RPM)
        self._fl = np.interp(grid, eng.full_load_rpm, eng.full_load_nm).tolist()
        self._nm_per_bar = 1e5 * eng.displacement_l * 1e-3 / (4.0 * math.pi)
        a0, a1, a2 = fuel.fmep_bar
        self._a = (a0 * self._nm_per_bar, a1 * self._nm_per_bar, a2 * self._nm_per_bar)
        self._pump = fuel.pmep_bar * self._nm_per_bar
        self._lhv = fuel.lhv_mj_per_kg * 1e6
        self.idle_fuel_gps = fuel.idle_fuel_gps

    # -- torque -------------------------------------------------------------------------
    def full_load_nm(self, n_rpm: float) -> float:
        """T_full(n) [N m]; 0 above the maximum speed (rev limiter)."""
        if n_rpm >= self.max_rpm:
            return 0.0
        x = n_rpm * (1.0 / _TABLE_RPM)
        i = int(x)
        fl = self._fl
        lo = fl[i]
        return lo + (x - i) * (fl[i + 1] - lo)

    def friction_nm(self, n_rpm: float) -> float:
        """Friction torque fmep(n) V_d / 4π [N m]."""
        k = n_rpm * 1e-3
        a0, a1, a2 = self._a
        return a0 + k * (a1 + k * a2)

    def min_torque_nm(self, n_rpm: float) -> float:
        """Zero-pedal torque T_min(n) [N m]: engine drag above the cut-off speed, else 0."""
        if n_rpm > self.cutoff_rpm:
            return -(self.friction_nm(n_rpm) + self._pump)
        return 0.0

    def torque_nm(self, n_rpm: float, pedal: float) -> float:
        """Engine torque for an accelerator position ``pedal`` ∈ [0, 1] [N m]."""
        tmin = self.min_torque_nm(n_rpm)
        return tmin + pedal * (self.full_load_nm(n_rpm) - tmin)

    # -- fuel ---------------------------------------------------------------------------
    def fuel_gps(self, n_rpm: float, torque_nm: float, pedal: float) -> float:
        """Fuel rate at engine speed [rpm] and torque [N m] [g/s] (the Willans-type map, :func:`fuel_rate`)."""
        if pedal <= 0.0:
            return 0.0 if n_rpm > self.cutoff_rpm else self.idle_fuel_gps
        f = self.f
        return fuel_rate(n_rpm, torque_nm, self.full_load_nm(n_rpm), self.friction_nm(n_rpm), self._pump,
                         self.cutoff_rpm, self.idle_fuel_gps, self._lhv, f.eta_opt_rpm, f.eta_max, f.eta_speed_drop,
                         f.enrich_load, f.enrich_drop)

    def fuel_map(self, n_rpm: np.ndarray, torque_nm: np.ndarray) -> np.ndarray:
        """The map on a grid (for plots and tests) [g/s]; torque ≤ 0 means zero pedal."""
        out = np.empty(np.broadcast(n_rpm, torque_nm).shape)
        for idx, (n, t) in enumerate(np.broadcast(n_rpm, torque_nm)):
            out.flat[idx] = self.fuel_gps(float(n), float(t), 1.0 if t > 0 else 0.0)
        return out


def fuel_rate(n_rpm: float, torque_nm: float, tfull: float, friction: float, pump: float, cutoff: float,
              idle_fuel: float, lhv: float, eta_opt: float, eta_max: float, eta_sd: float, enrich_load: float,
              enrich_drop: float) -> float:
    """The Willans-type map above a pressed pedal [g/s] (module docstring; also compiled, :mod:`tasks.rig.kernel`):
    T_full(n) ``tfull`` and the friction torque ``friction`` [N m] at n, the pumping torque ``pump`` [N m], the
    cut-off speed [rpm], the idle fuel [g/s], LHV [J/kg] and the efficiency's parameters."""
    if tfull <= 0.0:
        return 0.0  # rev limiter: injection cut
    load = torque_nm / tfull
    if load < 0.0:
        load = 0.0
    elif load > 1.0:
        load = 1.0
    t_ind = torque_nm + friction + pump * (1.0 - load)
    if t_ind < 0.0:
        t_ind = 0.0
    dn = (n_rpm - eta_opt) * 1e-3
    eta = eta_max * (1.0 - eta_sd * dn * dn)
    if load > enrich_load:
        eta *= 1.0 - enrich_drop * (load - enrich_load) / (1.0 - enrich_load)
    if eta < 0.05:
        eta = 0.05
    rate = t_ind * n_rpm / RPM_PER_RADPS / (eta * lhv) * 1e3
    if n_rpm <= cutoff and rate < idle_fuel:
        rate = idle_fuel
    return rate


def select_gear(gear: int, v_mps: float, up_mps: Any, down_mps: Any, n_gears: int) -> int:
    """Next gear (1-based) from the current one and the speed [m/s] by the shift speeds with hysteresis (upshift
    above ``up_mps[i]`` from gear i+1, downshift below ``down_mps[i]`` from gear i+2; also compiled)."""
    if gear < 1:
        gear = 1
    while gear < n_gears and v_mps > up_mps[gear - 1]:
        gear += 1
    while gear > 1 and v_mps < down_mps[gear - 2]:
        gear -= 1
    return gear


class Gearbox:
    """Ratios (incl. final drive) and the speed-based shift schedule with hysteresis."""

    def __init__(self, p: GearboxParams) -> None:
        self.p = p
        self.ratios = tuple(p.ratios)
        self.n_gears = len(self.ratios)
        self.up_mps = tuple(u * KMH for u in p.upshift_kmh)
        self.down_mps = tuple(d * KMH for d in p.downshift_kmh)
        self.efficiency = p.efficiency

    def select(self, gear: int, v_mps: float) -> int:
        """Next gear (1-based) from the current one and the vehicle speed [m/s] (:func:`select_gear`)."""
        return select_gear(gear, v_mps, self.up_mps, self.down_mps, self.n_gears)
