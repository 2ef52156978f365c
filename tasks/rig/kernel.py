"""The simulated rig's 100 Hz loop compiled (numba): one run of :func:`tasks.rig.base.drive` on a
:class:`~tasks.rig.simulated.SimulatedRig`, behind the impaired link or not, as machine code.

Each function is the scalar Python of its twin, statement for statement, on float64 and int64: the driver
(:meth:`tasks.rig.driver.PIDriver.command`, :meth:`~tasks.rig.driver.SmithDriver.command_at`), the engine and
gearbox (:class:`tasks.rig.powertrain.Engine`, :class:`~tasks.rig.powertrain.Gearbox`), the road load
(:func:`tasks.rig.simulated.scalar_resistance`), the dyno and its envelope (:meth:`SimulatedRig.step`,
:meth:`tasks.rig.envelope.DynoGuard.apply`), the link's pedals (:meth:`tasks.rig.impair.ImpairedLink.step`) and
the loop with its stop rules (:func:`tasks.rig.base._follow`). numba compiles without ``fastmath``: every
operation is the IEEE 754 double operation Python performs, in the same order, so a run gives the scalar
loop's trace bit for bit (``tests/test_rig_batch.py`` pins it, impairments, the Smith driver and the stops
included). Where the physics is a plain function of numbers it is the scalar loop's own function, compiled here
(``net_force``, ``pedals_for_force``, ``fuel_rate``, ``select_gear``): one source for both loops. Compiled once
per machine and sources (``cache=True``, in :func:`_cache_dir`; 10–20 s), then loaded in about a second per process; a whole
run then costs about 0.6–1 µs per control step against the scalar loop's 4–12 µs (``bench/link.py``,
``bench/rig.py --batched``).

The parameters come in two arrays (:data:`CF` names the floats, :data:`CI` the integers) beside the lookups:
the reference per step (extended for the look-ahead), the driver's grade force, the link's pedal segments
(pointer, command index, weight per rig step) and the state index the driver holds at each tick with the
loop delay it reads. The run's stored samples come back in ``rows`` (:data:`tasks.rig.batch.ROW` order), its
end in ``out`` (:data:`OUT`).
"""

from __future__ import annotations

import hashlib
import math
import os
import tempfile
from pathlib import Path

import numba
import numpy as np
from numba import njit

from tasks.rig.driver import pedals_for_force
from tasks.rig.powertrain import fuel_rate, select_gear
from tasks.rig.simulated import net_force
from tasks.vehicle import IDLE_SPEED_MPS


def _cache_dir() -> str:
    """Where numba keeps the compiled kernel: a folder named by the hash of every source it compiles. (numba
    invalidates a cached function when its own file changes, not when a function it calls from another file
    does; the shared functions live in simulated.py, driver.py and powertrain.py.) ``$NUMBA_CACHE_DIR`` wins;
    else ``$XDG_CACHE_HOME/equicycle/numba`` (``~/.cache``; the temporary folder without a home)."""
    here = Path(__file__).resolve().parent
    h = hashlib.sha256()
    for name in ("kernel.py", "simulated.py", "driver.py", "powertrain.py"):
        h.update((here / name).read_bytes())
    try:
        home = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    except RuntimeError:  # no home directory (a service account)
        home = Path(tempfile.gettempdir())
    return str(home / "equicycle" / "numba" / h.hexdigest()[:16])


if not os.environ.get("NUMBA_CACHE_DIR"):
    numba.config.CACHE_DIR = _cache_dir()

#: the float parameters, in order
CF = ("h", "m", "rw", "mg", "fbm", "grade", "sin_grade", "k_air", "f_roll", "vw", "idle", "max_rpm", "cutoff",
      "a0", "a1", "a2", "pump", "lhv", "idle_fuel", "eta_opt", "eta_max", "eta_sd", "enrich_load", "enrich_drop",
      "eff", "t_c", "t_m", "p_c", "p_m", "max_s", "env_max_rpm", "kp", "ki", "hold", "lag", "abort_err", "table_rpm")
#: the integer parameters, in order
CI = ("ng", "clip", "axles", "ff", "every", "abort_steps", "n_ticks", "lead", "smith", "rig_abort", "client_abort",
      "poly", "has_fg", "hist")
#: what ``out`` holds after a run
OUT = ("why", "tick", "rig_k", "env_tick", "fa_err", "fa_t", "fa_x", "fb_k", "fb_rpm", "fb_tq", "fb_lim", "fb_why",
       "foc_k", "foc_rpm", "foc_tq", "foc_lim", "longest", "rows")
#: how a run ended (``out[0]``)
DONE, RIG_SILENT, CLIENT_SILENT, FOLLOW = 0, 1, 2, 3
_F = {n: i for i, n in enumerate(CF)}
_I = {n: i for i, n in enumerate(CI)}
RPM = 30.0 / math.pi
# the indices, as numba's compile-time constants
H, M, RW, MG, FBM, GRADE, SING, KAIR, FROLL, VW, IDLE, MAXRPM, CUT = (_F[n] for n in CF[:13])
A0, A1, A2, PUMP, LHV, IFUEL, EOPT, EMAX, ESD, ELOAD, EDROP, EFF = (_F[n] for n in CF[13:25])
TC, TM, PC, PM, MAXS, EMAXRPM, KP, KI, HOLD, LAG, ABERR, TRPM = (_F[n] for n in CF[25:])
NG, CLIP, AXLES, FF, EVERY, ABSTEPS, NTICKS, LEAD, SMITH, RABORT, CABORT, POLY, HASFG, HIST = range(len(CI))
IDLE_SPEED = IDLE_SPEED_MPS  # (a global: a constant to numba)
# the scalar loop's own functions, compiled: one source for both loops
_net_force = njit(cache=True)(net_force)
_pedals_for_force = njit(cache=True)(pedals_for_force)
_fuel_rate = njit(cache=True)(fuel_rate)
_select_gear = njit(cache=True)(select_gear)


@njit(cache=True)
def _res(c, poly, v):  # scalar_resistance
    if poly.size:
        if v <= IDLE_SPEED:
            return 0.0
        acc = 0.0
        for i in range(poly.size):
            acc = acc * v + poly[i]
        return acc
    w = v + c[VW]
    f = c[KAIR] * w * abs(w)
    if v > IDLE_SPEED:
        f += c[FROLL]
    return f


@njit(cache=True)
def _full_load(c, fl, n):  # Engine.full_load_nm
    if n >= c[MAXRPM]:
        return 0.0
    x = n * (1.0 / c[TRPM])
    i = int(x)
    lo = fl[i]
    return lo + (x - i) * (fl[i + 1] - lo)


@njit(cache=True)
def _friction(c, n):
    k = n * 1e-3
    return c[A0] + k * (c[A1] + k * c[A2])


@njit(cache=True)
def _min_torque(c, n):
    if n > c[CUT]:
        return -(_friction(c, n) + c[PUMP])
    return 0.0


@njit(cache=True)
def _fuel(c, fl, n, t, pedal):  # Engine.fuel_gps
    if pedal <= 0.0:
        return 0.0 if n > c[CUT] else c[IFUEL]
    return _fuel_rate(n, t, _full_load(c, fl, n), _friction(c, n), c[PUMP], c[CUT], c[IFUEL], c[LHV], c[EOPT],
                      c[EMAX], c[ESD], c[ELOAD], c[EDROP])


@njit(cache=True)
def _guard(c, ci, g, torque, rpm):  # DynoGuard.apply; g: its state (see _rig_step)
    h = c[H]
    g[17] += 1.0
    kk = g[17]
    w = abs(rpm) / RPM
    if w <= 0.0:
        cont, mom = c[TC], c[TM]
    else:
        tc, tm = c[PC] / w, c[PM] / w
        cont = tc if tc < c[TC] else c[TC]
        mom = tm if tm < c[TM] else c[TM]
    a = torque if torque >= 0.0 else -torque
    if a > cont:
        g[4] += h
        if g[4] > c[MAXS] + 1e-9:
            g[5] = 1.0
    else:
        g[4] = 0.0
        g[5] = 0.0
    lim = cont if g[5] > 0.0 else mom
    zone = 0 if a <= cont else 1
    out = torque
    clip = ci[CLIP] != 0
    if a > lim or (not clip and a >= lim * (1.0 - 1e-9)):
        zone = 2
        if clip:
            out = lim if torque > 0 else -lim
        if g[8] < 0.0:
            g[8], g[9], g[10], g[11], g[12] = kk, rpm, torque, lim, (1.0 if g[5] > 0.0 else 0.0)
    if abs(rpm) > c[EMAXRPM]:
        zone = 2
        if g[8] < 0.0:
            g[8], g[9], g[10], g[11], g[12] = kk, rpm, torque, c[EMAXRPM], 2.0
    if zone >= 1 and g[13] < 0.0:
        g[13], g[14], g[15], g[16] = kk, rpm, torque, cont
    if zone == 1:
        g[6] += h
        if g[6] > g[7]:
            g[7] = g[6]
    else:
        g[6] = 0.0
    return out, zone


@njit(cache=True)
def _rig_step(c, ci, fl, ratios, up, down, poly, g, accel, brake, st, r):
    """SimulatedRig.step: state ``g`` (v, x, fuel_g, gear, then the guard's), the outputs of step r into st[:, r]
    (t, v, wheel torque, n, T_e, fuel rate, fuel, x, gear, axle torque, axle rpm, zone)."""
    v, h, rw = g[0], c[H], c[RW]
    if v < 0.1 and accel <= 0.0:
        gear = 0
    else:
        gear = _select_gear(int(g[3]), v, up, down, ci[NG])
    if gear == 0:
        n, t_e, fuel, f_drive = c[IDLE], 0.0, c[IFUEL], 0.0
    else:
        ratio = ratios[gear - 1]
        n = v / rw * ratio * RPM
        slipping = n < c[IDLE]
        if slipping:
            n = c[IDLE]
        tmin = _min_torque(c, n)
        t_e = tmin + accel * (_full_load(c, fl, n) - tmin)
        if slipping and t_e < 0.0:
            t_e = 0.0
        fuel = _fuel(c, fl, n, t_e, accel)
        f_drive = t_e * ratio * c[EFF] / rw
    f_brake = brake * c[FBM]
    if c[GRADE] == 0.0:
        f_res = _res(c, poly, v)
    else:
        f_res = _res(c, poly, v) + c[MG] * c[SING]
    moving = v > IDLE_SPEED
    t_dem = (f_drive - f_brake if moving else f_drive) * rw
    axles = ci[AXLES]
    t_axle, zone = _guard(c, ci, g, t_dem / axles, v / rw * RPM)
    if zone == 2 and ci[CLIP] != 0 and t_axle * axles != t_dem:
        t_new = t_axle * axles
        if t_new > 0.0:
            f_drive = t_new / rw + (f_brake if moving else 0.0)
            t_e = f_drive * rw / (ratios[gear - 1] * c[EFF])
            fuel = _fuel(c, fl, n, t_e, accel)
        else:
            f_brake = f_drive - t_new / rw
    v_new = v + _net_force(f_drive, f_brake, f_res, moving) / c[M] * h
    if v_new < 0.0:
        v_new = 0.0
    g[0] = v_new
    g[1] += v_new * h
    g[2] += fuel * h
    g[3] = gear
    st[0, r], st[1, r], st[2, r] = (r + 1) * h, v_new, (f_drive - (f_brake if v > IDLE_SPEED else 0.0)) * rw
    st[3, r], st[4, r], st[5, r], st[6, r], st[7, r], st[8, r] = n, t_e, fuel, g[2], g[1], gear
    st[9, r], st[10, r], st[11, r] = t_axle, v_new / rw * RPM, zone


@njit(cache=True)
def _command(c, ci, fl, ratios, poly, d, v_ref, v_ref_next, v, gear, f_grade):
    """PIDriver.command: driver state d (integral, accelerator, brake, last force); the pedals after the lag."""
    h = c[H]
    if v_ref <= 0.0 and v_ref_next <= 0.0 and v < 0.5:
        d[0] = 0.0
        d[3] = 0.0
        return _actuate(c, d, 0.0, c[HOLD])
    m = c[M]
    e = v_ref - v
    f = m * (c[KP] * e + c[KI] * d[0])
    if ci[FF] != 0:
        f += m * (v_ref_next - v_ref) / h + _res(c, poly, v_ref)
        if f_grade:
            f += f_grade
    d[3] = f
    gg = gear if gear > 0 else 1
    ratio = ratios[gg - 1] * c[EFF]
    n = v / c[RW] * ratios[gg - 1] * RPM
    if n < c[IDLE]:
        n = c[IDLE]
    tmin = _min_torque(c, n) if gear > 0 else 0.0
    tfull = _full_load(c, fl, n)
    accel, brake = _pedals_for_force(f, tmin, tfull, ratio, c[RW], c[FBM])
    if not ((accel >= 1.0 and e > 0.0) or (brake >= 1.0 and e < 0.0)):
        d[0] += e * h
    return _actuate(c, d, accel, brake)


@njit(cache=True)
def _actuate(c, d, accel, brake):
    k = c[LAG]
    a = d[1] + (accel - d[1]) * k
    b = d[2] + (brake - d[2]) * k
    d[1] = 0.0 if accel == 0.0 and a < 1e-3 else a
    d[2] = 0.0 if brake == 0.0 and b < 1e-3 else b
    return d[1], d[2]


@njit(cache=True)
def _smith(c, ci, fl, ratios, poly, d, vm, k, ref, v_meas, age, delay_steps, gear, f_grade):
    """SmithDriver.command_at; ``vm`` the model speeds v_M(0 … k) in a ring of ci[HIST] (v_M(i) at i % HIST)."""
    hist = ci[HIST]
    m = min(delay_steps, hist // 2)
    back = min(age + m, min(k + 1, hist) - 1)
    last = vm[k % hist]
    v_hat = v_meas + (last - vm[(k - back) % hist]) if back > 0 else v_meas
    if v_hat < 0.0:
        v_hat = 0.0
    i = k + m
    top = ref.size - 2
    if i > top:
        i = top
    accel, brake = _command(c, ci, fl, ratios, poly, d, ref[i], ref[i + 1], v_hat, gear, f_grade)
    r = _res(c, poly, last) if last > 0.0 else 0.0
    f = d[3]
    if f < -c[FBM]:
        f = -c[FBM]
    v_next = last + (f - r) / c[M] * c[H]
    vm[(k + 1) % hist] = v_next if v_next > 0.0 else 0.0
    return accel, brake


@njit(cache=True)
def _pedals(ptr, seq, w, cmd_a, cmd_b, r):
    """ImpairedLink.step: the pedals over rig step r (the command in force, or the time-weighted mean)."""
    s0, s1 = ptr[r], ptr[r + 1]
    if s1 == s0 + 1:
        i = seq[s0]
        return cmd_a[i], cmd_b[i]
    pa = pb = 0.0
    for j in range(s0, s1):
        pa += cmd_a[seq[j]] * w[j]
        pb += cmd_b[seq[j]] * w[j]
    pa = 1.0 if pa > 1.0 else (0.0 if pa < 0.0 else pa)
    pb = 1.0 if pb > 1.0 else (0.0 if pb < 0.0 else pb)
    return pa, pb


@njit(cache=True)
def run_lane(c, ci, fl, ratios, up, down, poly, ref, fg, ptr, seq, w, seen, lds, rows, out):
    """One run (module docstring): _follow's loop over the ticks, the rig ``lead`` steps ahead."""
    n_ticks, lead, every = ci[NTICKS], ci[LEAD], ci[EVERY]
    n_rig = n_ticks + lead
    st = np.zeros((14, n_rig + 1))  # per rig step: _rig_step's outputs, then the pedals
    g = np.zeros(18)
    g[8] = g[13] = -1.0
    d = np.zeros(4)
    vm = np.zeros(ci[HIST])
    cmd_a, cmd_b = np.zeros(n_ticks + 2), np.zeros(n_ticks + 2)
    sv, sg = np.zeros(n_rig + 2), np.zeros(n_rig + 2, dtype=np.int64)  # state j: speed, gear (0: the start)
    zmax = bad = 0
    why, tick, env_tick, r = DONE, n_ticks, -1, 0
    out[4] = out[5] = out[6] = 0.0
    for k in range(n_ticks):
        j0 = seen[k]
        m = lds[k]
        f_grade = 0.0
        if ci[HASFG] != 0:  # (the Smith driver's at its look-ahead)
            f_grade = fg[min(k + m, fg.size - 1)] if ci[SMITH] != 0 else fg[k]
        if ci[SMITH] != 0:
            a, b = _smith(c, ci, fl, ratios, poly, d, vm, k, ref, sv[j0], k - j0, m, sg[j0], f_grade)
        else:
            a, b = _command(c, ci, fl, ratios, poly, d, ref[k], ref[k + 1], sv[j0], sg[j0], f_grade)
        cmd_a[k + 1], cmd_b[k + 1] = a, b
        rig_k0 = r
        while r <= k + lead:
            if r == ci[RABORT]:
                why = RIG_SILENT
                break
            pa, pb = _pedals(ptr, seq, w, cmd_a, cmd_b, r)
            _rig_step(c, ci, fl, ratios, up, down, poly, g, pa, pb, st, r)
            st[12, r], st[13, r] = pa, pb
            sv[r + 1], sg[r + 1] = st[1, r], int(st[8, r])
            r += 1
        if why == RIG_SILENT:
            tick, r = k, rig_k0
            break
        if k + 1 == ci[CABORT]:
            why, tick = CLIENT_SILENT, k
            break
        zone = int(st[11, k])
        if zone > zmax:
            zmax = zone
            if zone == 2 and env_tick < 0 and ci[CLIP] != 0 and g[8] >= 0.0:
                env_tick = k
        err = ref[k + 1] - st[1, k]
        if err > c[ABERR] or err < -c[ABERR]:
            bad += 1
            if bad >= ci[ABSTEPS]:
                why, tick = FOLLOW, k
                out[4], out[5], out[6] = err, st[0, k], st[7, k]
                break
        else:
            bad = 0
        if (k + 1) % every == 0:
            _store(st, k, (k + 1) // every, ref[k + 1], zmax, c[GRADE], rows)
            zmax = 0
    out[0], out[1], out[2], out[3] = why, tick, r, env_tick
    out[7:16] = g[8:17]
    out[16] = g[7]
    out[17] = tick // every + 1


@njit(cache=True)
def _store(st, k, row, ref_next, zmax, grade, rows):
    """The stored sample of tick k (tasks.rig.batch.ROW order)."""
    rows[0, row], rows[1, row], rows[2, row] = ref_next, st[12, k], st[13, k]
    for i in range(9):
        rows[3 + i, row] = st[i, k]
    rows[12, row], rows[13, row], rows[14, row], rows[15, row] = grade, st[9, k], st[10, k], zmax
