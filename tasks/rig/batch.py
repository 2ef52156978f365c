"""Many independent runs of the embedded simulated rig at once: the 100 Hz loop in numpy over steps, the runs
as a vector (the studies: fuel against MTF, the link study).

:func:`drive_many` drives each cycle (each with its own rig parameters: its link impairment and driver may
differ) exactly as :func:`tasks.rig.base.drive` does on a :class:`~tasks.rig.simulated.SimulatedRig`, and
returns the same :class:`~tasks.rig.base.RigRun` — the same trace **bit for bit**, the same reason, link and
dyno records (tested against the scalar loop, ``tests/test_rig_batch.py``). It is the same arithmetic: every
formula of the driver (:mod:`tasks.rig.driver`), the powertrain (:mod:`tasks.rig.powertrain`), the dyno and its
envelope (:mod:`tasks.rig.simulated`, :mod:`tasks.rig.envelope`) and the impaired link's pedal mean
(:mod:`tasks.rig.impair`) is evaluated in the same order on float64 lanes, a branch becomes ``np.where`` of the
same two expressions, and IEEE 754 arithmetic gives each lane the value the scalar loop gives its run. A lane
therefore does not depend on which runs share its batch, nor on how many (same seed, same table, whatever the
worker count). The link itself is the scalar loop's schedule (:meth:`tasks.rig.impair.ImpairedLink.schedule`):
drawn when the run opens, it is a set of lookups.

The loop runs tick by tick (the driver's control step k); at tick k each lane's rig takes its step
r = k + lead (the lead: the rig runs ⌊D_down/Δt⌋ steps ahead of the driver, as behind the scalar shim; the
first ``lead`` steps, before tick 0, see no command yet). Per tick: the driver's command from the state the
link delivered, the rig's pedals over its step (the time-weighted mean of the commands in force), the rig
step, the stored sample every ``store_hz``, and the stop rules in the scalar loop's order (the rig's link
silence before its step; the client's after it; the driver's abort when the speed error stays beyond its
limit; the end of the cycle). A lane that stops leaves the batch; its run is built by
:func:`tasks.rig.base.finish_run`, as the scalar loop's.

What stays scalar: a batch of fewer than :data:`BATCH_MIN` runs (the numpy calls of a step cost as much as
that many scalar steps), a run on a road profile (its cursor over the profile's points) goes through
:func:`tasks.rig.base.drive`, and so does everything that is not a batch of studies' runs: ``equicycle rig
run``, orders, the UDP rig and ``rig serve`` step one run in Python, at about 0.6 s for NEDC-1220.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from equicycle.units import KMH_PER_MPS
from tasks.cycles import Cycle
from tasks.rig.base import RigRun, cannot_follow_reason, drive, finish_run, prepare_run, trace_from_columns
from tasks.rig.driver import SmithDriver
from tasks.rig.envelope import RPM_PER_RADPS, ZONE_BEYOND, ZONE_MOMENTARY, Envelope, Event
from tasks.rig.impair import NS, ImpairedLink
from tasks.rig.params import RigParams, load_rig_params
from tasks.rig.powertrain import _TABLE_RPM, Engine, Gearbox
from tasks.rig.simulated import SimulatedRig
from tasks.vehicle import IDLE_SPEED_MPS, Vehicle

#: the driver model's speed history (:attr:`tasks.rig.driver.SmithDriver.HISTORY`) and its look-ahead cap
HIST = SmithDriver.HISTORY
HALF = HIST // 2
#: below this many runs a batch costs more than the runs one by one: a step of the batch costs about 0.4 ms of
#: numpy calls whatever the lanes (+ ~1 µs per lane), a step of the scalar loop about 12 µs (bench/rig.py --batched)
BATCH_MIN = 32
#: the stored trace's fields, in :data:`tasks.rig.base.ROW_FIELDS` order
ROW = ("ref_speed_mps", "accel_pedal", "brake_pedal", "t_s", "speed_mps", "wheel_torque_nm", "engine_speed_rpm",
       "engine_torque_nm", "fuel_rate_gps", "fuel_g", "distance_m", "gear", "grade_frac", "axle_torque_nm",
       "axle_speed_rpm", "dyno_zone")
_WHY = ("momentary", "duty", "speed", "continuous")


class VecPlant:
    """The simulated rig's and the driver's physics on float64 lanes (the scalar twins: :class:`Engine`,
    :class:`Gearbox`, :func:`tasks.rig.simulated.scalar_resistance`, :meth:`Envelope.limits_nm`)."""

    def __init__(self, vehicle: Vehicle, params: RigParams) -> None:
        eng, gb = Engine(params.engine, params.fuel), Gearbox(params.gearbox)
        self.idle, self.max_rpm, self.cutoff = eng.idle_rpm, eng.max_rpm, eng.cutoff_rpm
        self.fl = np.asarray(eng._fl, dtype=float)
        self.a, self.pump, self.lhv, self.idle_fuel, self.f = eng._a, eng._pump, eng._lhv, eng.idle_fuel_gps, eng.f
        self.ng, self.eff = gb.n_gears, gb.efficiency
        self.ratios = np.asarray((1.0,) + gb.ratios)  # by gear (index 0, neutral, is never used)
        self.up = np.asarray(gb.up_mps + (np.inf,))  # up[g − 1]: shift up from gear g
        self.down = np.asarray((-np.inf,) + gb.down_mps)  # down[g − 1]: shift down from gear g
        self.h = 1.0 / params.rig.step_hz
        self.m, self.rw = vehicle.mass_kg, vehicle.wheel_radius_m
        self.mg = vehicle.mass_kg * vehicle.g_mps2
        self.fbm = vehicle.mass_kg * params.brakes.max_decel_mps2
        self.grade = params.road.grade
        self.sin_grade = self.grade / np.sqrt(1.0 + self.grade * self.grade)
        self.poly = tuple(reversed(vehicle.road_load_n)) if vehicle.road_load_n is not None else None
        self.k_air, self.f_roll = vehicle.k_air, vehicle.f_roll_n
        hw = params.road.headwind_mps
        self.vw = vehicle.headwind_mps if hw is None else float(hw)
        self.env = Envelope(params.dyno)
        self.clip, self.axles = params.dyno.enabled, params.dyno.driven_axles

    def res(self, v: np.ndarray) -> np.ndarray:
        """F_air + F_roll [N] (flat road)."""
        if self.poly is not None:
            acc = np.zeros_like(v)
            for c in self.poly:
                acc = acc * v + c
            return np.where(v <= IDLE_SPEED_MPS, 0.0, acc)
        w = v + self.vw
        f = self.k_air * w * np.abs(w)
        return np.where(v > IDLE_SPEED_MPS, f + self.f_roll, f)

    def full_load(self, n: np.ndarray) -> np.ndarray:
        over = n >= self.max_rpm
        x = n * (1.0 / _TABLE_RPM)
        i = np.where(over, 0.0, x).astype(np.int64)
        lo = self.fl[i]
        return np.where(over, 0.0, lo + (x - i) * (self.fl[i + 1] - lo))

    def friction(self, n: np.ndarray) -> np.ndarray:
        k = n * 1e-3
        a0, a1, a2 = self.a
        return a0 + k * (a1 + k * a2)

    def min_torque(self, n: np.ndarray) -> np.ndarray:
        return np.where(n > self.cutoff, -(self.friction(n) + self.pump), 0.0)

    def fuel(self, n: np.ndarray, t: np.ndarray, pedal: np.ndarray, tfull: np.ndarray | None = None,
             fric: np.ndarray | None = None) -> np.ndarray:
        """The Willans-type map [g/s] (:meth:`Engine.fuel_gps`); ``tfull``, ``fric``: T_full(n) and the friction
        torque at n, when the caller has them."""
        f = self.f
        tfull = self.full_load(n) if tfull is None else tfull
        load = t / np.where(tfull > 0.0, tfull, 1.0)
        load = np.where(load < 0.0, 0.0, np.where(load > 1.0, 1.0, load))
        t_ind = t + (self.friction(n) if fric is None else fric) + self.pump * (1.0 - load)
        t_ind = np.where(t_ind < 0.0, 0.0, t_ind)
        dn = (n - f.eta_opt_rpm) * 1e-3
        eta = f.eta_max * (1.0 - f.eta_speed_drop * dn * dn)
        eta = np.where(load > f.enrich_load,
                       eta * (1.0 - f.enrich_drop * (load - f.enrich_load) / (1.0 - f.enrich_load)), eta)
        eta = np.where(eta < 0.05, 0.05, eta)
        rate = t_ind * n / RPM_PER_RADPS / (eta * self.lhv) * 1e3
        rate = np.where((n <= self.cutoff) & (rate < self.idle_fuel), self.idle_fuel, rate)
        rate = np.where(tfull <= 0.0, 0.0, rate)
        return np.where(pedal <= 0.0, np.where(n > self.cutoff, 0.0, self.idle_fuel), rate)

    def select(self, gear: np.ndarray, v: np.ndarray) -> np.ndarray:
        """The speed schedule with hysteresis (:meth:`Gearbox.select`)."""
        g = np.where(gear < 1, 1, gear)
        for _ in range(self.ng - 1):
            up = (g < self.ng) & (v > self.up[g - 1])
            if not up.any():
                break
            g = g + up
        for _ in range(self.ng - 1):
            down = (g > 1) & (v < self.down[g - 1])
            if not down.any():
                break
            g = g - down
        return g

    def limits(self, rpm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(continuous, momentary) axle torque limit [N m] (:meth:`Envelope.limits_nm`)."""
        e = self.env
        w = np.abs(rpm) / RPM_PER_RADPS
        pos = w > 0.0
        ws = np.where(pos, w, 1.0)
        tc, tm = e.p_c / ws, e.p_m / ws
        return (np.where(pos & (tc < e.t_c), tc, e.t_c), np.where(pos & (tm < e.t_m), tm, e.t_m))


class _Lanes:
    """The runs of one batch (same vehicle and plant), their lookups flattened with offsets, and their state."""

    def __init__(self, plant: VecPlant, jobs: list[dict[str, Any]]) -> None:
        self.P, self.jobs = plant, jobs
        n = len(jobs)
        refs, offs, uniq = [], [], {}
        for j in jobs:  # one copy of each cycle's reference (the link study's lanes share theirs)
            key = id(j["ref"])
            if key not in uniq:
                uniq[key] = sum(r.size for r in refs)
                refs.append(j["ref"])
            offs.append(uniq[key])
        self.REF = np.concatenate(refs)
        #: the driver's grade feed-forward beside the reference (a constant grade; None on a flat road)
        self.FG = None if jobs[0]["fg"] is None else np.concatenate([_fg_of(jobs, id(r)) for r in refs])
        last = np.array([j["ref"].size - 2 for j in jobs])
        ptr, seq, w, seen, lds = ([], [], [], [], [])
        o_ptr, o_seg, o_seen = 0, 0, 0
        lane = {k: np.zeros(n, dtype=np.int64) for k in ("ptr_off", "seen_off", "lead", "n_ticks", "rig_abort",
                                                          "client_abort")}
        rs, rc = 2, 2
        for i, j in enumerate(jobs):
            lk = j.pop("arrays")
            lane["ptr_off"][i], lane["seen_off"][i] = o_ptr, o_seen
            lane["lead"][i], lane["n_ticks"][i] = lk["lead"], j["n_steps"]
            lane["rig_abort"][i], lane["client_abort"][i] = lk["rig_abort"], lk["client_abort"]
            ptr.append(lk["ptr"] + o_seg)
            seq.append(lk["seq"])
            w.append(lk["w"])
            seen.append(lk["seen"])
            lds.append(lk["lds"])
            o_ptr += lk["ptr"].size
            o_seg += lk["seq"].size
            o_seen += lk["seen"].size
            rs, rc = max(rs, lk["state_span"]), max(rc, lk["cmd_span"])
        self.PTR, self.SEQ, self.W = np.concatenate(ptr), np.concatenate(seq), np.concatenate(w)
        self.SEEN, self.LDS = np.concatenate(seen), np.concatenate(lds)
        self.Rs, self.Rc = _pow2(rs + 2), _pow2(rc + 2)
        self.S = {**lane, "col": np.arange(n), "ref_off": np.asarray(offs, dtype=np.int64), "ref_last": last,
                  "smith": np.array([j["smith"] for j in jobs])}
        self._init_state(n)

    def _init_state(self, n: int) -> None:
        S, P = self.S, self.P
        z = np.zeros(n)
        for k in ("v", "x", "fuel_g", "timer", "band", "longest", "integral", "acc", "brk", "last_force"):
            S[k] = z.copy()
        for k in ("gear", "bad", "zmax"):
            S[k] = np.zeros(n, dtype=np.int64)
        for k in ("fa_tick", "z2_first", "fb_k", "foc_k"):
            S[k] = np.full(n, -1, dtype=np.int64)
        for k in ("fa_err", "fa_t", "fa_x", "fa_grade", "fb_rpm", "fb_tq", "fb_lim", "foc_rpm", "foc_tq", "foc_lim"):
            S[k] = z.copy()
        S["derated"] = np.zeros(n, dtype=bool)
        S["fb_why"] = np.zeros(n, dtype=np.int64)
        self.ring_v, self.ring_g = np.zeros((self.Rs, n)), np.zeros((self.Rs, n), dtype=np.int64)
        self.ring_a, self.ring_b = np.zeros((self.Rc, n)), np.zeros((self.Rc, n))
        self.vm = np.zeros((HIST, n))
        rows = int(max(j["n_steps"] for j in self.jobs) // self.jobs[0]["every"]) + 1
        self.rows = {f: np.zeros((rows, n), dtype=np.int64 if f in ("gear", "dyno_zone") else float) for f in ROW}
        self.rows["ref_speed_mps"][0] = self.REF[self.S["ref_off"]]
        self.rows["engine_speed_rpm"][0] = P.idle
        self.rows["fuel_rate_gps"][0] = P.idle_fuel
        self.rows["grade_frac"][0] = P.grade

    def keep(self, mask: np.ndarray) -> None:
        """Only the lanes in ``mask`` go on (the columns of the rings and rows stay where they are)."""
        self.S = {k: v[mask] for k, v in self.S.items()}


def _fg_of(jobs: list[dict[str, Any]], ref_id: int) -> np.ndarray:
    return next(j["fg"] for j in jobs if id(j["ref"]) == ref_id)


def _pow2(n: int) -> int:
    return 1 << max(1, int(n - 1).bit_length())


def _link_arrays(n: int, link: ImpairedLink | None) -> dict[str, Any]:
    """A lane's link as arrays: the pedal segments of every rig step (pointer, command index, weight), the state
    index the driver holds and the loop delay it reads at every tick, the lead, the silence stops, and how far
    back the rings must reach. Without an impairment: one segment per step, the tick's own command, a fresh
    state."""
    if link is None:
        ticks = np.arange(n + 1, dtype=np.int64)
        return {"lead": 0, "rig_abort": -1, "client_abort": -1, "ptr": ticks.copy(), "seq": ticks[1:].astype(np.int32),
                "w": np.ones(n), "seen": ticks.astype(np.int32), "lds": np.zeros(n + 1, dtype=np.int32),
                "state_span": 1, "cmd_span": 1}
    lead = link.lead
    ptr = np.asarray(link.seg_ptr, dtype=np.int64)
    seq = np.asarray(link.seg_seq, dtype=np.int64)
    seen = np.asarray(link.seen_seq, dtype=np.int64)
    ticks = np.arange(seen.size, dtype=np.int64)
    oldest = np.minimum.reduceat(seq, ptr[:-1]) if seq.size else np.zeros(0, dtype=np.int64)
    r = np.arange(oldest.size, dtype=np.int64)
    newest = np.maximum(r - lead + 1, 0)  # the command of the tick that runs step r
    return {"lead": lead, "rig_abort": link.rig_abort_step, "client_abort": link.client_abort_tick, "ptr": ptr,
            "seq": seq.astype(np.int32), "w": np.asarray(link.seg_w, dtype=float), "seen": seen.astype(np.int32),
            "lds": np.asarray(link.lds, dtype=np.int32),
            "state_span": int((ticks + lead - seen).max()) + 1, "cmd_span": int((newest - oldest).max()) + 1}


class _Batch(_Lanes):
    """The loop over ticks (module docstring)."""

    def __init__(self, plant: VecPlant, jobs: list[dict[str, Any]], params: RigParams,
                 on_run: Callable[[int, RigRun], None]) -> None:
        super().__init__(plant, jobs)
        d = params.driver
        self.kp, self.ki, self.ff, self.hold = d.kp_per_s, d.ki_per_s2, d.feed_forward, d.hold_brake
        self.lag = plant.h / (d.pedal_lag_s + plant.h)
        self.every = int(round(params.rig.step_hz / params.rig.store_hz))
        self.abort_err = d.abort_error_kmh / KMH_PER_MPS
        self.abort_steps = int(round(d.abort_after_s * params.rig.step_hz))
        self.h_ns = int(round(NS / params.rig.step_hz))
        self.on_run = on_run
        self.next_stop = 0  # (the tick from which the stop rules are checked: _lanes_changed)
        self.t0 = time.perf_counter()

    # -- the driver ----------------------------------------------------------------------
    def command(self, vr: np.ndarray, vrn: np.ndarray, v: np.ndarray, gear: np.ndarray,
                f_grade: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`tasks.rig.driver.PIDriver.command` on the lanes: the pedals after the lag."""
        S, P = self.S, self.P
        stand = (vr <= 0.0) & (vrn <= 0.0) & (v < 0.5)
        e = vr - v
        f = P.m * (self.kp * e + self.ki * S["integral"])
        if self.ff:
            f = f + (P.m * (vrn - vr) / P.h + P.res(vr))  # (f += …: the sum first)
            if f_grade is not None:
                f = np.where(f_grade != 0.0, f + f_grade, f)
        S["last_force"] = np.where(stand, 0.0, f)
        g = np.where(gear > 0, gear, 1)
        rg = P.ratios[g]
        ratio = rg * P.eff
        n = v / P.rw * rg * RPM_PER_RADPS
        n = np.where(n < P.idle, P.idle, n)
        tmin = np.where(gear > 0, P.min_torque(n), 0.0)
        tfull = P.full_load(n)
        t_req = f * P.rw / ratio
        drive_ = t_req >= tmin
        span = tfull - tmin
        accel = np.where(span > 0, (t_req - tmin) / np.where(span > 0, span, 1.0), 1.0)
        accel = np.where(drive_, np.where(accel > 1.0, 1.0, accel), 0.0)
        brake = (tmin * ratio / P.rw - f) / P.fbm
        brake = np.where(drive_, 0.0, np.where(brake > 1.0, 1.0, brake))
        wind = ~(((accel >= 1.0) & (e > 0.0)) | ((brake >= 1.0) & (e < 0.0)))
        S["integral"] = np.where(stand, 0.0, np.where(wind, S["integral"] + e * P.h, S["integral"]))
        ca, cb = np.where(stand, 0.0, accel), np.where(stand, self.hold, brake)
        a = S["acc"] + (ca - S["acc"]) * self.lag
        b = S["brk"] + (cb - S["brk"]) * self.lag
        S["acc"] = np.where((ca == 0.0) & (a < 1e-3), 0.0, a)
        S["brk"] = np.where((cb == 0.0) & (b < 1e-3), 0.0, b)
        return S["acc"], S["brk"]

    def tick_command(self, k: int) -> None:
        """Tick k's command of every lane (the Smith predictor's where the lane has it), into the command ring."""
        S, P = self.S, self.P
        col = S["col"]
        seen = self.SEEN[S["seen_off"] + k].astype(np.int64)
        v_meas, g_meas = self.ring_v[seen % self.Rs, col], self.ring_g[seen % self.Rs, col]
        smith = S["smith"]
        m = np.where(smith, np.minimum(self.LDS[S["seen_off"] + k], HALF), 0)
        back = np.where(smith, np.minimum(k - seen + m, min(k + 1, HIST) - 1), 0)
        vm_last = self.vm[k % HIST, col]
        v_hat = np.where(back > 0, v_meas + (vm_last - self.vm[(k - back) % HIST, col]), v_meas)
        v_hat = np.where(v_hat < 0.0, 0.0, v_hat)
        i = np.minimum(k + m, S["ref_last"]) + S["ref_off"]
        accel, brake = self.command(self.REF[i], self.REF[i + 1], v_hat, g_meas, None if self.FG is None else self.FG[i])
        # the driver's model of the car follows the force asked for (SmithDriver.command_at)
        rr = np.where(vm_last > 0.0, P.res(vm_last), 0.0)
        f = np.where(S["last_force"] < -P.fbm, -P.fbm, S["last_force"])
        v_next = vm_last + (f - rr) / P.m * P.h
        self.vm[(k + 1) % HIST, col] = np.where(v_next > 0.0, v_next, 0.0)
        self.ring_a[(k + 1) % self.Rc, col] = accel
        self.ring_b[(k + 1) % self.Rc, col] = brake

    # -- the link's pedals over a rig step ---------------------------------------------------
    def pedals(self, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The pedals over rig step r of every lane: the command in force, or the time-weighted mean of the
        commands switching within the step (:meth:`tasks.rig.impair.ImpairedLink.step`)."""
        S = self.S
        col = S["col"]
        p0 = self.PTR[S["ptr_off"] + r]
        cnt = self.PTR[S["ptr_off"] + r + 1] - p0
        s = self.SEQ[p0] % self.Rc
        pa, pb = self.ring_a[s, col], self.ring_b[s, col]
        multi = np.flatnonzero(cnt > 1)
        if multi.size:
            ma, mb = np.zeros(multi.size), np.zeros(multi.size)
            cm, pm, cc = cnt[multi], p0[multi], col[multi]
            for j in range(int(cm.max())):
                sel = np.flatnonzero(cm > j)
                q = pm[sel] + j
                sj, w = self.SEQ[q] % self.Rc, self.W[q]
                ma[sel] += self.ring_a[sj, cc[sel]] * w
                mb[sel] += self.ring_b[sj, cc[sel]] * w
            pa[multi] = np.where(ma > 1.0, 1.0, np.where(ma < 0.0, 0.0, ma))
            pb[multi] = np.where(mb > 1.0, 1.0, np.where(mb < 0.0, 0.0, mb))
        return pa, pb

    # -- the dyno and its envelope -------------------------------------------------------
    def guard(self, torque: np.ndarray, rpm: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`tasks.rig.envelope.DynoGuard.apply` on the lanes: the axle torque passed and the zone."""
        S, P = self.S, self.P
        e, h = P.env, P.h
        cont, mom = P.limits(rpm)
        a = np.abs(torque)
        above = a > cont
        S["timer"] = timer = np.where(above, S["timer"] + h, 0.0)
        S["derated"] = derated = above & (S["derated"] | (timer > e.max_s + 1e-9))
        lim = np.where(derated, cont, mom)
        beyond = a > lim if P.clip else a >= lim * (1.0 - 1e-9)
        zone = np.where(beyond, ZONE_BEYOND, np.where(a <= cont, 0, ZONE_MOMENTARY))
        out = np.where(beyond, np.where(torque > 0, lim, -lim), torque) if P.clip else torque
        kk = r + 1
        self._event("fb", beyond & (S["fb_k"] < 0), kk, rpm, torque, lim, derated.astype(np.int64))
        fast = np.abs(rpm) > e.max_rpm
        if fast.any():
            zone = np.where(fast, ZONE_BEYOND, zone)
            self._event("fb", fast & (S["fb_k"] < 0), kk, rpm, torque, np.full(rpm.size, e.max_rpm),
                        np.full(rpm.size, 2))
        self._event("foc", (zone >= ZONE_MOMENTARY) & (S["foc_k"] < 0), kk, rpm, torque, cont, None)
        band = zone == ZONE_MOMENTARY
        S["band"] = np.where(band, S["band"] + h, 0.0)
        S["longest"] = np.where(band & (S["band"] > S["longest"]), S["band"], S["longest"])
        return out, zone

    def _event(self, key: str, new: np.ndarray, kk: np.ndarray, rpm: np.ndarray, tq: np.ndarray, lim: np.ndarray,
               why: np.ndarray | None) -> None:
        """The first event of its kind of the lanes in ``new``."""
        if new.any():
            idx = np.flatnonzero(new)
            S = self.S
            S[f"{key}_k"][idx], S[f"{key}_rpm"][idx], S[f"{key}_tq"][idx] = kk[idx], rpm[idx], tq[idx]
            S[f"{key}_lim"][idx] = lim[idx]
            if why is not None:
                S["fb_why"][idx] = why[idx]

    def _events(self, i: int) -> dict[str, Any]:
        """Lane i's :meth:`DynoGuard.summary`."""
        S, h = self.S, self.P.h

        def ev(key: str, why: str) -> dict[str, Any] | None:
            k = int(S[f"{key}_k"][i])
            return None if k < 0 else Event(k * h, k, float(S[f"{key}_rpm"][i]), float(S[f"{key}_tq"][i]),
                                            float(S[f"{key}_lim"][i]), why).to_dict()

        return {"longest_momentary_s": float(S["longest"][i]), "first_beyond": ev("fb", _WHY[int(S["fb_why"][i])]),
                "first_outside_continuous": ev("foc", "continuous")}

    # -- the rig step ------------------------------------------------------------------
    def rig_step(self, pa: np.ndarray, pb: np.ndarray, r: np.ndarray, k: int | None = None) -> None:
        """:meth:`tasks.rig.simulated.SimulatedRig.step` on the lanes (rig step r of each), then its state into the
        state ring, the driver's abort rule on it, and the stored sample when one is due."""
        S, P = self.S, self.P
        v, h, rw = S["v"], P.h, P.rw
        gear = np.where((v < 0.1) & (pa <= 0.0), 0, P.select(S["gear"], v))
        geared = gear > 0
        ratio = P.ratios[gear]
        n = v / rw * ratio * RPM_PER_RADPS
        slipping = n < P.idle
        n = np.where(slipping | ~geared, P.idle, n)
        fric, tfull = P.friction(n), P.full_load(n)
        tmin = np.where(n > P.cutoff, -(fric + P.pump), 0.0)
        t_e = tmin + pa * (tfull - tmin)
        t_e = np.where(~geared | (slipping & (t_e < 0.0)), 0.0, t_e)
        fuel = np.where(geared, P.fuel(n, t_e, pa, tfull, fric), P.idle_fuel)
        f_drive = np.where(geared, t_e * ratio * P.eff / rw, 0.0)
        f_brake = pb * P.fbm
        f_res = P.res(v) if P.grade == 0.0 else P.res(v) + P.mg * P.sin_grade
        moving = v > IDLE_SPEED_MPS
        t_dem = np.where(moving, f_drive - f_brake, f_drive) * rw
        t_axle, zone = self.guard(t_dem / P.axles, v / rw * RPM_PER_RADPS, r)
        if P.clip:
            fix = np.flatnonzero((zone == ZONE_BEYOND) & (t_axle * P.axles != t_dem))
            if fix.size:
                self._clipped(fix, t_axle, f_drive, f_brake, t_e, fuel, n, pa, gear, moving)
        net0 = f_drive - f_res
        stand = np.where(net0 <= f_brake, np.where(net0 >= -f_brake, 0.0, net0 + f_brake), net0 - f_brake)
        net = np.where(moving, f_drive - f_brake - f_res, stand)
        v_new = v + net / P.m * h
        v_new = np.where(v_new < 0.0, 0.0, v_new)
        S["v"], S["gear"] = v_new, gear
        S["x"] = S["x"] + v_new * h
        S["fuel_g"] = S["fuel_g"] + fuel * h
        col = S["col"]
        slot = (r + 1) % self.Rs
        self.ring_v[slot, col], self.ring_g[slot, col] = v_new, gear
        S["zmax"] = np.maximum(S["zmax"], zone)
        S["z2_first"] = np.where((zone == ZONE_BEYOND) & (S["z2_first"] < 0), r, S["z2_first"])
        wheel = (f_drive - np.where(moving, f_brake, 0.0)) * rw
        state = {"accel_pedal": pa, "brake_pedal": pb, "t_s": (r + 1) * h, "speed_mps": v_new,
                 "wheel_torque_nm": wheel, "engine_speed_rpm": n, "engine_torque_nm": t_e, "fuel_rate_gps": fuel,
                 "fuel_g": S["fuel_g"], "distance_m": S["x"], "gear": gear, "axle_torque_nm": t_axle,
                 "axle_speed_rpm": v_new / rw * RPM_PER_RADPS}
        self._follow_rule(r, state)
        self._store(r, state, k)

    def _clipped(self, i: np.ndarray, t_axle: np.ndarray, f_drive: np.ndarray, f_brake: np.ndarray,
                 t_e: np.ndarray, fuel: np.ndarray, n: np.ndarray, pa: np.ndarray, gear: np.ndarray,
                 moving: np.ndarray) -> None:
        """The lanes whose demand the envelope clipped: the engine held back, or the brakes beyond what the dyno
        can hold (in place)."""
        P = self.P
        t_new = t_axle[i] * P.axles
        up, dn = i[t_new > 0.0], i[t_new <= 0.0]
        tu = t_new[t_new > 0.0]
        f_drive[up] = tu / P.rw + np.where(moving[up], f_brake[up], 0.0)
        t_e[up] = f_drive[up] * P.rw / (P.ratios[gear[up]] * P.eff)
        fuel[up] = P.fuel(n[up], t_e[up], pa[up])
        f_brake[dn] = f_drive[dn] - t_new[t_new <= 0.0] / P.rw

    def _follow_rule(self, r: np.ndarray, st: dict[str, np.ndarray]) -> None:
        """The driver's abort rule on the state after step r (the scalar loop checks it at tick r)."""
        S = self.S
        err = self.REF[S["ref_off"] + r + 1] - st["speed_mps"]
        S["bad"] = bad = np.where((err > self.abort_err) | (err < -self.abort_err), S["bad"] + 1, 0)
        hit = bad >= self.abort_steps
        new = np.flatnonzero(hit & (S["fa_tick"] < 0) & (r < S["n_ticks"])) if hit.any() else hit[:0]
        if new.size:
            self.next_stop = min(self.next_stop, int(r[new].min()))
            S["fa_tick"][new], S["fa_err"][new] = r[new], err[new]
            S["fa_t"][new], S["fa_x"][new] = st["t_s"][new], st["distance_m"][new]
            S["fa_grade"][new] = self.P.grade

    def _store(self, r: np.ndarray, st: dict[str, np.ndarray], k: int | None = None) -> None:
        """The stored sample of the lanes whose step r ends a storage interval (in the loop at tick k: the lanes
        of the lead that brings them there)."""
        S = self.S
        if k is None:
            due = np.flatnonzero(((r + 1) % self.every == 0) & (r < S["n_ticks"]))
        else:
            due = self.by_phase.get((-k) % self.every)
            if due is None:
                return
            due = due[r[due] < S["n_ticks"][due]]
        if not due.size:
            return
        row, col = (r[due] + 1) // self.every, S["col"][due]
        rows = self.rows
        rows["ref_speed_mps"][row, col] = self.REF[S["ref_off"][due] + r[due] + 1]
        for f, v in st.items():
            rows[f][row, col] = v[due]
        rows["grade_frac"][row, col] = self.P.grade
        rows["dyno_zone"][row, col] = S["zmax"][due]
        S["zmax"][due] = 0

    # -- the loop ----------------------------------------------------------------------------
    _RIG = ("v", "x", "fuel_g", "gear", "timer", "derated", "band", "longest", "zmax", "bad", "z2_first", "fa_tick",
            "fa_err", "fa_t", "fa_x", "fa_grade", "fb_k", "fb_rpm", "fb_tq", "fb_lim", "fb_why", "foc_k", "foc_rpm",
            "foc_tq", "foc_lim")

    def run(self) -> None:
        """Every lane from its first rig step to its stop (module docstring)."""
        S = self.S
        for p in range(int(S["lead"].max())):  # the rig's lead: its first steps, before the driver's first tick
            frozen = S["lead"] <= p
            saved = {key: S[key].copy() for key in self._RIG}
            r = np.full(S["col"].size, p, dtype=np.int64)
            self.rig_step(*self.pedals(r), r)
            for key in self._RIG:  # the lanes whose lead is shorter take this step in the loop
                S[key] = np.where(frozen, saved[key], S[key])
        self._lanes_changed()
        for k in range(int(S["n_ticks"].max())):
            self.tick_command(k)
            r = k + self.S["lead"]
            if k >= self.next_stop:
                self._stop(np.flatnonzero(self.S["rig_abort"] == r), k, "rig")
                if not self.S["col"].size:
                    break
                r = k + self.S["lead"]
            self.rig_step(*self.pedals(r), r, k)
            if k >= self.next_stop:
                self._stop(np.flatnonzero(self.S["client_abort"] == k + 1), k, "client")
                self._stop(np.flatnonzero(self.S["fa_tick"] == k), k, "follow")
                self._stop(np.flatnonzero(self.S["n_ticks"] == k + 1), k, "done")
                if not self.S["col"].size:
                    break
                self._lanes_changed()

    def _lanes_changed(self) -> None:
        """After lanes left: the tick of the next stop to check for, the lanes by their storage phase."""
        S = self.S
        fa = S["fa_tick"][S["fa_tick"] >= 0]
        stops = [S["n_ticks"] - 1, np.where(S["rig_abort"] >= 0, S["rig_abort"] - S["lead"], S["n_ticks"]),
                 np.where(S["client_abort"] > 0, S["client_abort"] - 1, S["n_ticks"]), fa]
        self.next_stop = int(min(int(x.min()) for x in stops if x.size)) if S["col"].size else 0
        phase = (S["lead"] + 1) % self.every  # a lane stores at tick k when (k + phase) % every == 0
        self.by_phase = {int(p): np.flatnonzero(phase == p) for p in np.unique(phase)}

    def _stop(self, idx: np.ndarray, k: int, why: str) -> None:
        """The lanes ``idx`` stop at tick k (``why``: the rig's link silence before its step, the client's after
        it, the driver's abort, the cycle's end): their runs are made and handed on, the lanes leave."""
        if not idx.size:
            return
        share = (time.perf_counter() - self.t0) / max(1, len(self.jobs))
        for i in idx:
            self.on_run(int(self.S["col"][i]), self._finish(int(i), k, why, share))
        keep = np.ones(self.S["col"].size, dtype=bool)
        keep[idx] = False
        self.keep(keep)

    def _finish(self, i: int, k: int, why: str, wall_s: float) -> RigRun:
        S, P = self.S, self.P
        job = self.jobs[int(S["col"][i])]
        r = k + int(S["lead"][i])
        last_tick = k + 1 if why == "done" else k  # the stored samples: of the ticks before this one
        checked = k - 1 if why in ("rig", "client") else k  # the dyno zone was checked up to this tick
        status: dict[str, Any] = {"completed": why == "done", "reason": None, "envelope_reason": None}
        link, packets = None, None
        if job["impaired"]:
            if why == "rig":
                at, reason = (k, r if k >= 1 else 0, k), "rig_silent_reason"
            else:
                at, reason = (k + 1, r + 1, k if why == "client" else k + 1), "client_silent_reason"
            shim = None if why == "done" else _shim(job, *at)
            if why in ("rig", "client"):
                status["reason"] = shim.stopped_by = getattr(shim, reason)(r if why == "rig" else k + 1)
            link = job["link_done"] if shim is None else shim.close(False)
            packets = (lambda job=job, at=at: _shim(job, *at).packets)  # (the schedule drawn again, when asked)
        if why == "follow":
            status["reason"] = cannot_follow_reason(float(S["fa_err"][i]), float(S["fa_t"][i]), float(S["fa_x"][i]),
                                                    float(S["fa_grade"][i]), job["params"], job["road"])
        z2 = int(S["z2_first"][i])
        if P.clip and 0 <= z2 <= checked:
            fb = Event(int(S["fb_k"][i]) * P.h, int(S["fb_k"][i]), float(S["fb_rpm"][i]), float(S["fb_tq"][i]),
                       float(S["fb_lim"][i]), _WHY[int(S["fb_why"][i])])
            status["envelope_reason"] = f"the dyno left its momentary envelope: {fb.sentence()}"
        col, n_rows = int(S["col"][i]), last_tick // self.every + 1
        t_s, trace = trace_from_columns({f: self.rows[f][:n_rows, col] for f in ROW})
        dyno = {"enabled": P.clip, "driven_axles": P.axles, "observed": False, **self._events(i)}
        return finish_run(job["cycle"], job["vehicle"], job["params"], job["road"], "simulated", self.every * P.h,
                          t_s, trace, status, link, dyno, packets, wall_s)


def _plant_key(params: RigParams) -> str:
    """What lanes of one batch share: everything but the link and the driver's delay compensation."""
    d = params.model_dump(mode="json")
    d.pop("link", None)
    d["driver"].pop("delay_compensation", None)
    return repr(sorted(d.items()))


def _job(cycle: Cycle, vehicle: Vehicle, params: RigParams, cycle_grade: bool, refs: dict[Any, Any]
         ) -> dict[str, Any] | None:
    """A lane's run as :func:`tasks.rig.base.drive` prepares it; None on a road profile (the scalar loop's)."""
    p, road, every, h, n_steps, ref_a, fg = prepare_run(cycle, vehicle, params, cycle_grade)
    if road.mode == "profile":
        return None
    key = (id(cycle), n_steps, h)
    if key not in refs:  # the look-ahead reads past the end: the reference (and grade force) held at its last value
        refs[key] = np.concatenate([ref_a, np.full(HALF + 2, ref_a[-1])])
        refs[key, "fg"] = None if fg is None else np.concatenate([fg, np.full(HALF + 2, fg[-1])])
    job = {"cycle": cycle, "vehicle": vehicle, "params": p, "road": road, "every": every, "n_steps": n_steps,
           "ref": refs[key], "fg": refs[key, "fg"], "impaired": p.link.impairment is not None,
           "smith": p.driver.delay_compensation == "smith", "link_done": None}
    link = None
    if job["impaired"]:  # the link's schedule, and its record should the run complete
        link = ImpairedLink(SimulatedRig(), p.link.impairment, p.link.silent_s)
        link.schedule(p, n_steps)
        link.k, link.rig_k, link.loop_delay_steps = n_steps, n_steps + link.lead, int(link.lds[n_steps])
        job["link_done"] = link.close(True)
    job["arrays"] = _link_arrays(n_steps, link)
    return job


def _shim(job: dict[str, Any], k: int, rig_k: int, ld: int) -> ImpairedLink:
    """A lane's link as the scalar loop leaves it after tick ``k`` − 1 (its schedule drawn again: the same seed):
    for its records."""
    p = job["params"]
    shim = ImpairedLink(SimulatedRig(), p.link.impairment, p.link.silent_s)
    shim.schedule(p, job["n_steps"])
    shim.k, shim.rig_k = k, rig_k
    shim.loop_delay_steps = int(shim.lds[ld]) if ld > 0 else 0
    return shim


def drive_many(cycles: Sequence[Cycle], vehicle: Vehicle, params: Sequence[RigParams | dict | str | None],
               on_run: Callable[[int, RigRun], None] | None = None, cycle_grade: bool = True,
               lanes: int = 320, batch_min: int = BATCH_MIN) -> list[RigRun]:
    """Drive ``cycles[i]`` with ``params[i]`` on the simulated rig, all at once (module docstring): the runs
    :func:`tasks.rig.base.drive` gives one by one. With ``on_run`` each run is handed to it as ``on_run(i, run)``
    when it ends (and not kept: a study keeps its row, not the trace); else the runs come back in order.
    ``lanes``: the most runs stepped together (memory: about 6 MB per lane of a 1220-s cycle behind an impaired
    link); a batch of fewer than ``batch_min`` runs is driven run by run (:data:`BATCH_MIN`)."""
    if len(cycles) != len(params):
        raise ValueError("drive_many: one rig parameter set per cycle")
    out: list[RigRun | None] = [None] * len(cycles)
    give = on_run or (lambda i, run: out.__setitem__(i, run))
    groups: dict[str, list[int]] = {}
    loaded = [load_rig_params(p) for p in params]
    for i, p in enumerate(loaded):
        groups.setdefault(_plant_key(p), []).append(i)
    refs: dict[Any, Any] = {}
    for members in groups.values():
        for c0 in range(0, len(members), lanes):
            chunk = members[c0:c0 + lanes]
            jobs, index = [], []
            for i in chunk:
                job = _job(cycles[i], vehicle, loaded[i], cycle_grade, refs) if len(chunk) >= batch_min else None
                if job is None:
                    give(i, drive(SimulatedRig(), cycles[i], vehicle, loaded[i], cycle_grade=cycle_grade))
                else:
                    jobs.append(job)
                    index.append(i)
            if jobs:
                plant = VecPlant(vehicle, jobs[0]["params"])
                _Batch(plant, jobs, jobs[0]["params"], lambda j, run, ix=index: give(ix[j], run)).run()
    return [] if on_run is not None else out  # type: ignore[return-value]


__all__ = ["VecPlant", "drive_many"]
