"""The embedded simulated rig: a chassis dynamometer in road-force simulation mode.

The dyno integrates the vehicle speed from the wheel force (METHOD §9, paper C §4)::

    m dv/dt = T_w / r_w − F_res(v) − m g sin θ(x),   T_w = T_e · i_g · η − T_brake,   tan θ = p

with F_res the vehicle's road load (physical ½ ρ c_d A (v + v0)² + m g c_r while moving, or the
dyno polynomial F0…F4 — the same model as :func:`tasks.vehicle.resistance_n`), an optional
grade p and an optional head wind v0. The grade is constant, or a profile by travelled distance
(road-profile mode): the grade at the distance x the rig has travelled at the start of the step,
linear between the profile's points and held beyond its ends (as
:func:`tasks.grade.grade_at_distance`). Its force is m g sin θ (:func:`tasks.grade.grade_force_n`);
a flat road adds nothing, so a flat run's numbers do not depend on this code. The powertrain
(:mod:`tasks.rig.powertrain`) turns the pedal commands into wheel torque and fuel. Semi-implicit
Euler at ``rig.step_hz`` (100 Hz by default); speed is clipped at 0 (brakes and rolling
resistance do not reverse the car; a car held on a hill by its brakes stays put).

The hub dynos' envelope (the rig file's ``dyno`` section, :mod:`tasks.rig.envelope`): the net
wheel torque over the driven axles is clipped at the envelope's limit at the axle speed (the test
bed's torque limiter holds the engine back; beyond it in braking the dyno cannot hold the emulated
inertia), so T_w above is the clipped torque and the speed follows from it; ``last_dyno`` keeps the
axle torque, axle speed and envelope zone of the last step. Inside the envelope nothing changes.

Each :meth:`SimulatedRig.step` takes the pedal positions for the next step and returns the
rig state after it (a plain tuple, see :data:`tasks.rig.base.STATE_FIELDS`), and leaves the
grade it applied over the step in :attr:`SimulatedRig.last_grade`; the loop is plain Python on floats, ~122,000 steps for 1220 s
of cycle. The profile lookup follows the distance with a cursor (the car never reverses), so a
step costs the same on any profile length.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from equicycle.errors import InputError
from tasks.rig.envelope import DynoGuard, Envelope
from tasks.rig.params import RigParams, load_rig_params
from tasks.rig.powertrain import RPM_PER_RADPS, Engine, Gearbox
from tasks.vehicle import IDLE_SPEED_MPS, Vehicle

State = tuple  # (t_s, speed_mps, wheel_torque_nm, engine_rpm, engine_nm, fuel_rate_gps, fuel_g, distance_m, gear)


def scalar_resistance(veh: Vehicle, headwind_mps: float | None = None) -> Callable[[float], float]:
    """F_air + F_roll at a scalar speed [m/s] → [N], the scalar twin of ``resistance_n`` (flat road)."""
    if veh.road_load_n is not None:
        coeffs = tuple(reversed(veh.road_load_n))

        def f_poly(v: float) -> float:
            if v <= IDLE_SPEED_MPS:
                return 0.0
            acc = 0.0
            for c in coeffs:
                acc = acc * v + c
            return acc

        return f_poly
    k_air = veh.k_air
    f_roll = veh.f_roll_n
    vw = veh.headwind_mps if headwind_mps is None else float(headwind_mps)

    def f_phys(v: float) -> float:
        w = v + vw
        f = k_air * w * abs(w)
        if v > IDLE_SPEED_MPS:
            f += f_roll
        return f

    return f_phys


def grade_lookup(params: RigParams) -> tuple[float, list[float] | None, list[float] | None]:
    """(constant grade, profile distances [m], profile grades [-]); the profile lists are None
    without a road profile."""
    r = params.road
    if r.grade_profile is None:
        return r.grade, None, None
    return r.grade, [float(x) for x in r.grade_profile_distance_m], [float(g) for g in r.grade_profile]


class SimulatedRig:
    """Simulated chassis dyno + powertrain. ``open`` → ``step`` … → ``close``."""

    name = "simulated"

    def __init__(self) -> None:
        self.params: RigParams | None = None
        self.vehicle: Vehicle | None = None

    # -- rig interface ------------------------------------------------------------------
    def open(self, vehicle: Vehicle, params: RigParams | dict | None = None) -> State:
        params = load_rig_params(params)
        self.params = params
        self.vehicle = vehicle
        self.engine = Engine(params.engine, params.fuel)
        self.gearbox = Gearbox(params.gearbox)
        self.h = 1.0 / params.rig.step_hz
        self.m = vehicle.mass_kg
        self.rw = vehicle.wheel_radius_m
        self.mg = vehicle.mass_kg * vehicle.g_mps2
        self.f_brake_max = vehicle.mass_kg * params.brakes.max_decel_mps2
        self.res = scalar_resistance(vehicle, params.road.headwind_mps)
        self.grade, self._pd, self._pg = grade_lookup(params)
        self.graded = self._pd is not None or self.grade != 0.0
        self.sin_grade = self.grade / math.sqrt(1.0 + self.grade * self.grade)
        if self._pd is not None:  # the cursor starts before the first point (its grade held)
            self._pi = -1
            self._seg = (0.0, self._pg[0], 0.0, self._pd[0])
        self.k = 0
        self.v = 0.0
        self.x = 0.0
        self.fuel_g = 0.0
        self.gear = 0
        #: the grade under the car at the start, then the grade applied over the last step [-]
        self.last_grade = self._grade_at(0.0) if self._pd is not None else self.grade
        self.last = (0.0, 0.0, 0.0, self.engine.idle_rpm, 0.0, self.engine.idle_fuel_gps, 0.0, 0.0, 0)
        # the hub dynos' envelope (tasks.rig.envelope): clipped when enabled, else only observed
        self.dyno_guard = DynoGuard(Envelope(params.dyno), self.h)
        self._clip = params.dyno.enabled
        self._axles = params.dyno.driven_axles
        #: (axle torque [N m], axle speed [rpm], envelope zone) of the last step
        self.last_dyno = (0.0, 0.0, 0)
        return self.last

    def step(self, accel: float, brake: float) -> State:
        """Apply accelerator and brake pedal positions (0…1) for one step; the state after it."""
        if not (0.0 <= accel <= 1.0) or not (0.0 <= brake <= 1.0):
            raise InputError(f"simulated rig: pedal positions must be within 0…1, got accelerator={accel!r}, "
                             f"brake={brake!r}")
        eng = self.engine
        v = self.v
        h = self.h
        # gear: neutral while standing with the accelerator released, else the speed schedule
        if v < 0.1 and accel <= 0.0:
            gear = 0
        else:
            gear = self.gearbox.select(self.gear, v)
        if gear == 0:
            n = eng.idle_rpm
            t_e = 0.0
            fuel = eng.idle_fuel_gps
            f_drive = 0.0
        else:
            ratio = self.gearbox.ratios[gear - 1]
            n = v / self.rw * ratio * RPM_PER_RADPS
            slipping = n < eng.idle_rpm
            if slipping:
                n = eng.idle_rpm
            t_e = eng.torque_nm(n, accel)
            if slipping and t_e < 0.0:
                t_e = 0.0
            fuel = eng.fuel_gps(n, t_e, accel)
            f_drive = t_e * ratio * self.gearbox.efficiency / self.rw
        # brake force opposes motion (or holds the car still)
        f_brake = brake * self.f_brake_max
        if not self.graded:
            grade = 0.0
            f_res = self.res(v)
        elif self._pd is None:
            grade = self.grade
            f_res = self.res(v) + self.mg * self.sin_grade
        else:
            x = self.x
            x0, g0, slope, x1 = self._seg
            if x >= x1:
                self._advance(x)
                x0, g0, slope, x1 = self._seg
            grade = g0 + (x - x0) * slope
            f_res = self.res(v) + self.mg * (grade / math.sqrt(1.0 + grade * grade))
        # the dyno passes at most its envelope's axle torque (the test bed's torque limiter derates the
        # engine, or the dyno cannot motor harder against the brakes): the car then follows physics
        moving = v > IDLE_SPEED_MPS
        t_dem = (f_drive - f_brake if moving else f_drive) * self.rw
        axles = self._axles
        rpm = v / self.rw * RPM_PER_RADPS
        t_axle, zone = self.dyno_guard.apply(t_dem / axles, rpm, self._clip)
        if zone == 2 and self._clip and t_axle * axles != t_dem:
            t_new = t_axle * axles
            if t_new > 0.0:  # drive beyond the envelope: the engine is held back
                f_drive = t_new / self.rw + (f_brake if moving else 0.0)
                t_e = f_drive * self.rw / (self.gearbox.ratios[gear - 1] * self.gearbox.efficiency)
                fuel = eng.fuel_gps(n, t_e, accel)
            else:  # braking beyond the envelope: the dyno cannot hold the emulated inertia
                f_brake = f_drive - t_new / self.rw
        v_new = v + net_force(f_drive, f_brake, f_res, moving) / self.m * h
        if v_new < 0.0:
            v_new = 0.0
        self.v = v_new
        # the torque over the step, the axle speed after it (as the state's wheel torque and speed)
        self.last_dyno = (t_axle, v_new / self.rw * RPM_PER_RADPS, zone)
        self.x += v_new * h
        self.fuel_g += fuel * h
        self.gear = gear
        self.k += 1
        self.last = (self.k * h, v_new, (f_drive - (f_brake if v > IDLE_SPEED_MPS else 0.0)) * self.rw, n, t_e,
                     fuel, self.fuel_g, self.x, gear)
        self.last_grade = grade
        return self.last

    # -- road profile -------------------------------------------------------------------
    def _advance(self, x: float) -> None:
        """Move the profile cursor to the segment that holds ``x`` (the distance never decreases)."""
        d, g = self._pd, self._pg
        i = self._pi
        last = len(d) - 1
        while i < last and x >= d[i + 1]:
            i += 1
        self._pi = i
        if i < 0:  # still before the first point: its grade held
            self._seg = (0.0, g[0], 0.0, d[0])
        elif i >= last:  # beyond the last point: its grade held
            self._seg = (d[last], g[last], 0.0, math.inf)
        else:
            self._seg = (d[i], g[i], (g[i + 1] - g[i]) / (d[i + 1] - d[i]), d[i + 1])

    def _grade_at(self, x: float) -> float:
        x0, g0, slope, x1 = self._seg
        if x >= x1:
            self._advance(x)
            x0, g0, slope, x1 = self._seg
        return g0 + (x - x0) * slope

    def close(self, completed: bool = True) -> dict | None:
        """End of the run; the simulated rig has no link statistics."""
        return None


def net_force(f_drive: float, f_brake: float, f_res: float, moving: bool) -> float:
    """The net force on the car over a step [N] (also compiled, :mod:`tasks.rig.kernel`): moving, drive − brake −
    road load; standing, the brakes and static friction hold the car unless the drive force wins."""
    if not moving:
        net = f_drive - f_res
        if net <= f_brake:
            return 0.0 if net >= -f_brake else net + f_brake
        return net - f_brake
    return f_drive - f_brake - f_res


def engine_power_w(n_rpm: float, torque_nm: float) -> float:
    """Engine power [W] from speed [rpm] and torque [N m]."""
    return torque_nm * n_rpm / RPM_PER_RADPS


__all__ = ["SimulatedRig", "scalar_resistance", "grade_lookup", "engine_power_w", "net_force"]
