"""Driver model: PI on the speed error plus feed-forward from the reference (paper C §4).

At every control step k (Δt = 1/step_hz) the driver wants the wheel force::

    F = F_ff + m (kp e_k + ki Σ e Δt),     e_k = v_ref(t_k) − v_k
    F_ff = m a_ref,k + F_res(v_ref(t_k)) + m g sin θ(x_ref,k)
    a_ref,k = (v_ref(t_{k+1}) − v_ref(t_k)) / Δt

with x_ref,k the reference's travelled distance at t_k and θ the grade the rig's road puts there
(:func:`tasks.rig.road.feed_forward_grade_n`; 0 on a flat road, which then adds nothing), so
that the PI part only corrects what the model misses and tracking stays as tight on hills as on
the flat.

and turns it into pedals with its own model of the powertrain (the rig file's engine and
gearbox, at the gear and engine speed the rig reports)::

    T_e = F r_w / (i_g η);  p = (T_e − T_min(n)) / (T_full(n) − T_min(n)) clipped to 0…1
    brake = (F_min − F) / (m a_brake,max) when F < F_min = T_min(n) i_g η / r_w, clipped to 0…1

The pedals reach the commanded positions through a first-order lag of ``pedal_lag_s`` (the
pedal robot's position loop, paper B; 0 = ideal actuators)::

    p_k+1 = p_k + (p_cmd − p_k) · Δt / (τ + Δt)

The integrator is frozen while a pedal is saturated in the direction of the error
(anti-wind-up) and reset while standing. While the reference stands still and the car is
(nearly) stopped, the driver releases the accelerator and holds the brake.
"""

from __future__ import annotations

import collections

from tasks.rig.params import RigParams
from tasks.rig.powertrain import RPM_PER_RADPS, Engine, Gearbox
from tasks.rig.simulated import scalar_resistance
from tasks.vehicle import Vehicle


def pedals_for_force(f: float, tmin: float, tfull: float, ratio: float, rw: float, f_brake_max: float
                     ) -> tuple[float, float]:
    """The pedals for the wheel force ``f`` [N] (module docstring; also compiled, :mod:`tasks.rig.kernel`): at
    engine torque T_min … T_full [N m] through ``ratio`` (i_g η) at wheel radius ``rw`` [m], with the brakes'
    full force ``f_brake_max`` [N]; each clipped at 1."""
    t_req = f * rw / ratio
    accel = brake = 0.0
    if t_req >= tmin:
        span = tfull - tmin
        accel = (t_req - tmin) / span if span > 0 else 1.0
        if accel > 1.0:
            accel = 1.0
    else:
        f_min = tmin * ratio / rw
        brake = (f_min - f) / f_brake_max
        if brake > 1.0:
            brake = 1.0
    return accel, brake


class PIDriver:
    """The driver; :meth:`command` returns ``(accelerator, brake)`` for the next step."""

    def __init__(self, vehicle: Vehicle, params: RigParams) -> None:
        d = params.driver
        self.m = vehicle.mass_kg
        self.rw = vehicle.wheel_radius_m
        self.kp = d.kp_per_s
        self.ki = d.ki_per_s2
        self.ff = d.feed_forward
        self.hold = d.hold_brake
        self.h = 1.0 / params.rig.step_hz
        self.engine = Engine(params.engine, params.fuel)
        self.gearbox = Gearbox(params.gearbox)
        self.f_brake_max = vehicle.mass_kg * params.brakes.max_decel_mps2
        self.res = scalar_resistance(vehicle, params.road.headwind_mps)
        self.integral = 0.0
        self.lag = self.h / (d.pedal_lag_s + self.h)
        self.accel = 0.0
        self.brake = 0.0
        self.last_force = 0.0

    def reset(self) -> None:
        self.integral = 0.0
        self.accel = self.brake = 0.0

    def _actuate(self, accel: float, brake: float) -> tuple[float, float]:
        k = self.lag
        a = self.accel + (accel - self.accel) * k
        b = self.brake + (brake - self.brake) * k
        # a released pedal reaches its stop (no endless exponential tail)
        self.accel = 0.0 if accel == 0.0 and a < 1e-3 else a
        self.brake = 0.0 if brake == 0.0 and b < 1e-3 else b
        return self.accel, self.brake

    def command(self, v_ref: float, v_ref_next: float, v: float, gear: int, f_grade: float = 0.0) -> tuple[float, float]:
        """Pedals for the step from t_k to t_k+1: reference now and next [m/s], measured speed [m/s],
        the rig's gear (0 = neutral), the grade force m g sin θ at the reference's position [N]."""
        if v_ref <= 0.0 and v_ref_next <= 0.0 and v < 0.5:
            self.integral = 0.0
            self.last_force = 0.0
            return self._actuate(0.0, self.hold)
        m = self.m
        e = v_ref - v
        f = m * (self.kp * e + self.ki * self.integral)
        if self.ff:
            f += m * (v_ref_next - v_ref) / self.h + self.res(v_ref)
            if f_grade:
                f += f_grade
        self.last_force = f  # the wheel force asked for [N] (SmithDriver's model follows it)
        gb = self.gearbox
        g = gear if gear > 0 else 1
        ratio = gb.ratios[g - 1] * gb.efficiency
        eng = self.engine
        n = v / self.rw * gb.ratios[g - 1] * RPM_PER_RADPS
        if n < eng.idle_rpm:
            n = eng.idle_rpm
        tmin = eng.min_torque_nm(n) if gear > 0 else 0.0
        tfull = eng.full_load_nm(n)
        accel, brake = pedals_for_force(f, tmin, tfull, ratio, self.rw, self.f_brake_max)
        # anti-wind-up: integrate unless saturated in the direction of the error
        if not ((accel >= 1.0 and e > 0.0) or (brake >= 1.0 and e < 0.0)):
            self.integral += e * self.h
        return self._actuate(accel, brake)


class SmithDriver(PIDriver):
    """The driver with delay compensation: a Smith predictor and a look-ahead feed-forward.

    Behind a link whose measured round trip is m steps longer than the unimpaired lock-step (m from
    the link's echo, :attr:`tasks.rig.impair.ImpairedLink.loop_delay_steps`), the command computed at
    tick k acts on the rig m steps later, and the state in hand is ``age`` steps old (0 when fresh).
    The driver therefore steers the speed it predicts for the moment its command will act::

        v̂(t_{k+m}) = v(t_{k−age}) + [v_M(k) − v_M(k − age − m)]
        v_M(i+1)   = max(0, v_M(i) + (F_i − F_res(v_M(i))) / m_veh · Δt)

    with v_M the driver's own model of the car driven by the forces F_i it asked for (the Smith
    predictor: measured speed plus the model's response to the commands still in flight), and
    tracks the reference there: PI on v_ref(t_{k+m}) − v̂, feed-forward from v_ref(t_{k+m}) and
    v_ref(t_{k+m+1}) (the look-ahead). On an unimpaired link (m = 0, age 0) it is exactly
    :class:`PIDriver`.
    """

    #: the model speeds kept (the longest dead time compensated, in steps)
    HISTORY = 4096

    def __init__(self, vehicle: Vehicle, params: RigParams) -> None:
        super().__init__(vehicle, params)
        self.v_model: collections.deque[float] = collections.deque([0.0], maxlen=self.HISTORY)  # v_M(… k)

    def command_at(self, k: int, ref: list[float], v_meas: float, age: int, delay_steps: int, gear: int,
                   f_grade: float = 0.0) -> tuple[float, float]:
        """Pedals of tick k: ``ref`` the reference per step [m/s] (long enough for the look-ahead),
        ``v_meas`` the speed in the state in hand [m/s], its ``age`` [steps], the measured extra loop
        delay [steps], the state's gear and the grade force at the look-ahead's position [N]."""
        vm = self.v_model
        m = min(delay_steps, self.HISTORY // 2)
        back = min(age + m, len(vm) - 1)
        v_hat = v_meas + (vm[-1] - vm[-1 - back]) if back > 0 else v_meas
        if v_hat < 0.0:
            v_hat = 0.0
        i = k + m
        last = len(ref) - 2
        vr, vr_next = (ref[i], ref[i + 1]) if i <= last else (ref[last], ref[last + 1])
        accel, brake = self.command(vr, vr_next, v_hat, gear, f_grade)
        # the model follows the force asked for (0 while the driver holds the car at a standstill), at
        # most full braking against the road load
        v = vm[-1]
        r = self.res(v) if v > 0.0 else 0.0
        f = self.last_force
        if f < -self.f_brake_max:
            f = -self.f_brake_max
        v_next = v + (f - r) / self.m * self.h
        vm.append(v_next if v_next > 0.0 else 0.0)
        return accel, brake


DRIVERS = {"pi": PIDriver, "smith": SmithDriver}


def make_driver(vehicle: Vehicle, params: RigParams) -> PIDriver:
    """The driver the rig file names (``driver.delay_compensation``: none → PI, smith → :class:`SmithDriver`)."""
    return SmithDriver(vehicle, params) if params.driver.delay_compensation == "smith" else PIDriver(vehicle, params)
