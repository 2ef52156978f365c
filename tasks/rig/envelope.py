"""The hub dynamometers' envelope (paper B's laboratory): limits, the duty rule, run and cycle checks.

Paper B: "In the speed range 0-1000 rpm the dynamometer can deliver 1180 Nm of continuous torque
and up to 2200 Nm momentarily per axle. In the speed range 1000 - 2100 rpm the power is the
limiting factor. The continuous power is 124 kW and up to 230 kW momentarily can be exerted per
axle." (2WD; four-wheel drive doubles it, 248 kW continuous.) The rig file's ``dyno`` section
(:class:`tasks.rig.params.DynoParams`) holds these numbers. At axle speed ω the limits are::

    T_cont(ω) = min(T_c, P_c / ω),   T_mom(ω) = min(T_m, P_m / ω),   ω ≤ ω_max

The dyno is four-quadrant: the same limit holds absorbing (the powertrain drives) and motoring
(the dyno drives the hubs against the car's brakes to emulate its inertia). The axle torque is
the net wheel torque (drive minus brake) shared equally by the ``driven_axles`` on hub dynos.

Every sample falls in one **zone**:

``0`` inside the continuous envelope;
``1`` in the momentary band (above the continuous, within the momentary limit) — allowed for at
      most ``momentary_max_s`` in a row (the duty rule; paper B gives no duration: ASSUMPTION);
``2`` beyond the momentary envelope: above the momentary limit, above the continuous limit after
      the momentary band has lasted longer than ``momentary_max_s`` (the dyno derates to its
      continuous limit until the demand is back inside the continuous envelope), or faster than
      ``max_rpm``.

:class:`DynoGuard` applies this step by step: the simulated rig clips the axle torque at the
limit (the test bed's torque limiter: the car then accelerates, or brakes, less, and the driven
speed follows physics); on other rigs :func:`tasks.rig.base.drive` only observes the reported
torque. A run with a zone-2 step is not ``completed`` (the reason names the first time stamp).

:func:`check_cycle` predicts from the road load alone (no simulation) whether a cycle fits:
F_k = F_res(v_k) + m a_k (+ m g sin θ), a_k the backward difference (the rig joins the samples
linearly, so a_k is the acceleration over the step that ends at v_k), T_axle = F_k r_w / n_axles,
ω_k = v_k / r_w. It leaves out what the run adds: the driver's PI corrections, the pedal lag, gear
shifts; a cycle near a limit may still leave it on the rig.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from tasks.rig.params import DynoParams, RigParams, load_rig_params

RPM_PER_RADPS = 30.0 / math.pi
ZONE_CONTINUOUS, ZONE_MOMENTARY, ZONE_BEYOND = 0, 1, 2
ZONE_NAMES = {ZONE_CONTINUOUS: "continuous", ZONE_MOMENTARY: "momentary band", ZONE_BEYOND: "beyond momentary"}


class Envelope:
    """The per-axle limits of a :class:`DynoParams` as scalar and array functions (SI inside)."""

    def __init__(self, p: DynoParams) -> None:
        self.p = p
        self.axles = p.driven_axles
        self.t_c, self.t_m = p.continuous_torque_nm, p.momentary_torque_nm
        self.p_c, self.p_m = p.continuous_power_kw * 1e3, p.momentary_power_kw * 1e3
        self.base_rpm, self.max_rpm = p.base_rpm, p.max_rpm
        self.max_s = p.momentary_max_s

    def limits_nm(self, rpm: float) -> tuple[float, float]:
        """(continuous, momentary) axle torque limit at axle speed ``rpm`` [N m]."""
        w = abs(rpm) / RPM_PER_RADPS
        if w <= 0.0:
            return self.t_c, self.t_m
        tc, tm = self.p_c / w, self.p_m / w
        return (tc if tc < self.t_c else self.t_c), (tm if tm < self.t_m else self.t_m)

    def limit_arrays(self, rpm: Any) -> tuple[np.ndarray, np.ndarray]:
        w = np.abs(np.asarray(rpm, dtype=float)) / RPM_PER_RADPS
        with np.errstate(divide="ignore"):
            tc = np.where(w > 0, np.minimum(self.t_c, self.p_c / np.where(w > 0, w, 1.0)), self.t_c)
            tm = np.where(w > 0, np.minimum(self.t_m, self.p_m / np.where(w > 0, w, 1.0)), self.t_m)
        return tc, tm

    def describe(self) -> dict[str, Any]:
        return {**self.p.model_dump(), "continuous_total_kw": self.p_c * self.axles / 1e3,
                "momentary_total_kw": self.p_m * self.axles / 1e3}


@dataclass
class Event:
    """The first step (or sample) beyond an envelope: where, and by how much."""

    t_s: float
    index: int
    axle_speed_rpm: float
    axle_torque_nm: float
    limit_nm: float
    why: str

    @property
    def excess_nm(self) -> float:
        return abs(self.axle_torque_nm) - self.limit_nm

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["excess_nm"] = self.excess_nm
        d["excess_pct"] = 100.0 * self.excess_nm / self.limit_nm if self.limit_nm > 0 else None
        d["axle_power_kw"] = abs(self.axle_torque_nm) * abs(self.axle_speed_rpm) / RPM_PER_RADPS / 1e3
        return d

    def sentence(self) -> str:
        if self.why == "speed":
            return (f"axle speed {self.axle_speed_rpm:.0f} rpm above the dyno's maximum {self.limit_nm:.0f} rpm "
                    f"at t={self.t_s:.2f} s")
        what = {"momentary": "momentary limit", "duty": "continuous limit (momentary band used longer than allowed)",
                "continuous": "continuous limit"}[self.why]
        return (f"axle torque {self.axle_torque_nm:+.0f} N m at {self.axle_speed_rpm:.0f} rpm beyond the {what} "
                f"{self.limit_nm:.0f} N m by {self.excess_nm:.0f} N m ({100 * self.excess_nm / self.limit_nm:.0f} %) "
                f"at t={self.t_s:.2f} s")


class DynoGuard:
    """The envelope step by step, with the duty rule: :meth:`apply` (clip) or :meth:`observe`.

    ``h_s`` is the step [s]. After the steps: ``longest_band_s`` (the longest stretch in the
    momentary band), ``first_beyond`` and ``first_outside_continuous`` (:class:`Event` or None).
    """

    def __init__(self, env: Envelope, h_s: float) -> None:
        self.env = env
        self.h = h_s
        self.k = 0
        self.timer = 0.0
        self.derated = False
        self.band = 0.0
        self.longest_band_s = 0.0
        self.first_beyond: Event | None = None
        self.first_outside_continuous: Event | None = None

    def apply(self, torque_nm: float, rpm: float, clip: bool = True) -> tuple[float, int]:
        """The axle torque the dyno passes for a demand ``torque_nm`` at ``rpm``, and the zone."""
        env = self.env
        self.k += 1
        cont, mom = env.limits_nm(rpm)
        a = torque_nm if torque_nm >= 0.0 else -torque_nm
        if a > cont:
            self.timer += self.h
            if self.timer > env.max_s + 1e-9:
                self.derated = True
        else:
            self.timer = 0.0
            self.derated = False
        lim = cont if self.derated else mom
        zone = ZONE_CONTINUOUS if a <= cont else ZONE_MOMENTARY
        out = torque_nm
        # observed (not clipped here): a torque at the limit was clipped by the rig that reports it
        if a > lim or (not clip and a >= lim * (1.0 - 1e-9)):
            zone = ZONE_BEYOND
            if clip:
                out = lim if torque_nm > 0 else -lim
            if self.first_beyond is None:
                self.first_beyond = Event(self.k * self.h, self.k, rpm, torque_nm, lim,
                                          "duty" if self.derated else "momentary")
        if abs(rpm) > env.max_rpm:
            zone = ZONE_BEYOND
            if self.first_beyond is None:
                self.first_beyond = Event(self.k * self.h, self.k, rpm, torque_nm, env.max_rpm, "speed")
        if zone >= ZONE_MOMENTARY and self.first_outside_continuous is None:
            self.first_outside_continuous = Event(self.k * self.h, self.k, rpm, torque_nm, cont, "continuous")
        if zone == ZONE_MOMENTARY:
            self.band += self.h
            if self.band > self.longest_band_s:
                self.longest_band_s = self.band
        else:
            self.band = 0.0
        return out, zone

    def observe(self, torque_nm: float, rpm: float) -> int:
        """The zone of a torque the rig reports (no clipping); a torque at the limit counts as beyond it
        (the rig that reports it has clipped it there)."""
        return self.apply(torque_nm, rpm, clip=False)[1]

    def summary(self) -> dict[str, Any]:
        return {"longest_momentary_s": self.longest_band_s,
                "first_beyond": self.first_beyond.to_dict() if self.first_beyond else None,
                "first_outside_continuous": (self.first_outside_continuous.to_dict()
                                             if self.first_outside_continuous else None)}


def axle_torque_speed(vehicle: Any, params: RigParams, wheel_torque_nm: Any, speed_mps: Any) -> tuple[np.ndarray, np.ndarray]:
    """Axle torque [N m] (the net wheel torque over the driven axles) and axle speed [rpm]."""
    n = params.dyno.driven_axles
    return (np.asarray(wheel_torque_nm, dtype=float) / n,
            np.asarray(speed_mps, dtype=float) / vehicle.wheel_radius_m * RPM_PER_RADPS)


def _stretches(mask: np.ndarray) -> np.ndarray:
    """Lengths (in samples) of the runs of True in ``mask``."""
    if not mask.any():
        return np.zeros(0, dtype=int)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(np.int8), [0]])))
    return edges[1::2] - edges[::2]


def zone_counts(zone: Any, dt_s: float) -> dict[str, Any]:
    """Samples outside the continuous envelope, in the momentary band (and its longest stretch [s]),
    beyond the momentary envelope, from a zone array at sample time ``dt_s``."""
    z = np.asarray(zone)
    band = _stretches(z == ZONE_MOMENTARY)
    return {"samples": int(z.size), "outside_continuous_samples": int(np.count_nonzero(z >= ZONE_MOMENTARY)),
            "momentary_samples": int(np.count_nonzero(z == ZONE_MOMENTARY)),
            "momentary_longest_s": float(band.max() * dt_s) if band.size else 0.0,
            "beyond_momentary_samples": int(np.count_nonzero(z == ZONE_BEYOND))}


def momentary_braking(zone: Any, torque_nm: Any) -> dict[str, Any]:
    """Of the samples in the momentary band, how many are braking (negative axle torque: the dyno motoring
    against the car's brakes), and the lowest axle torque among them [N m] (None without one)."""
    z, t = np.asarray(zone), np.asarray(torque_nm, dtype=float)
    m = (z == ZONE_MOMENTARY) & (t < 0)
    return {"momentary_braking_samples": int(np.count_nonzero(m)),
            "momentary_min_torque_nm": float(t[m].min()) if m.any() else None}


def peaks(torque_nm: Any, rpm: Any) -> dict[str, float]:
    """Peak axle torque (absorbing, i.e. drive, and motoring, i.e. braking) [N m] and power [kW]."""
    t = np.asarray(torque_nm, dtype=float)
    p = t * np.asarray(rpm, dtype=float) / RPM_PER_RADPS / 1e3
    if t.size == 0:
        return {"peak_axle_torque_nm": 0.0, "min_axle_torque_nm": 0.0, "peak_axle_power_kw": 0.0,
                "min_axle_power_kw": 0.0}
    return {"peak_axle_torque_nm": float(t.max()), "min_axle_torque_nm": float(t.min()),
            "peak_axle_power_kw": float(p.max()), "min_axle_power_kw": float(p.min())}


def exceeded_limits(torque_nm: Any, rpm: Any, env: Envelope, dt_s: float, t0_s: float = 0.0) -> list[dict[str, Any]]:
    """Every limit of the dyno envelope that a demand exceeds, worst first, each with its figure and limit.

    The limits, per axle: momentary torque T_m [N m], momentary power P_m [kW], maximum speed [rpm], the
    duty rule (the longest stretch above the continuous envelope [s] against ``momentary_max_s``, an
    ASSUMPTION: paper B gives no duration), continuous torque T_c and continuous power P_c. Worst first:
    the limits that refuse the cycle (the first four) before those that only put it in the momentary band,
    and within each group the larger figure/limit first. Each entry: ``limit``, ``figure``, ``limit_value``,
    ``unit``, ``ratio`` (figure/limit), ``refuses``, ``t_s`` (where the figure is reached) and ``sentence``
    (e.g. ``momentary power: 307 kW vs 230 kW per axle at t=…``).
    """
    t = np.abs(np.asarray(torque_nm, dtype=float))
    r = np.abs(np.asarray(rpm, dtype=float))
    if t.size == 0:
        return []
    p_kw = t * r / RPM_PER_RADPS / 1e3
    tc, _ = env.limit_arrays(r)
    above = t > tc * (1 + 1e-12)
    runs = _stretches(above)
    longest = float(runs.max() * dt_s) if runs.size else 0.0
    end_of_longest = None
    if runs.size:
        edges = np.flatnonzero(np.diff(np.concatenate([[0], above.astype(np.int8), [0]])))
        k = int(np.argmax(edges[1::2] - edges[::2]))
        end_of_longest = int(edges[2 * k])
    # (name, figure, limit, unit, refuses, index of the figure, note)
    cands = [("momentary torque", float(t.max()), env.t_m, "N m", True, int(t.argmax()), ""),
             ("momentary power", float(p_kw.max()), env.p_m / 1e3, "kW", True, int(p_kw.argmax()), ""),
             ("maximum axle speed", float(r.max()), env.max_rpm, "rpm", True, int(r.argmax()), ""),
             ("duty rule (above the continuous envelope in a row)", longest, env.max_s, "s", True,
              end_of_longest, " (ASSUMPTION: paper B gives no duration)"),
             ("continuous torque", float(t.max()), env.t_c, "N m", False, int(t.argmax()), ""),
             ("continuous power", float(p_kw.max()), env.p_c / 1e3, "kW", False, int(p_kw.argmax()), "")]
    out = []
    for name, fig, lim, unit, refuses, i, note in cands:
        if not fig > lim * (1 + 1e-9) or i is None:
            continue
        ts = t0_s + i * dt_s
        out.append({"limit": name, "figure": fig, "limit_value": float(lim), "unit": unit, "ratio": fig / lim,
                    "refuses": refuses, "t_s": ts,
                    "sentence": f"{name}: {_num(fig)} {unit} vs {_num(lim)} {unit}"
                                f"{' per axle' if unit in ('N m', 'kW') else ''} at t={ts:.1f} s{note}"})
    out.sort(key=lambda d: (not d["refuses"], -d["ratio"]))
    return out


def _num(x: float) -> str:
    return f"{x:.1f}" if abs(x) < 100 else f"{x:.0f}"


@dataclass
class EnvelopeCheck:
    """:func:`check_cycle`'s verdict on a cycle (from the road load alone)."""

    cycle: str
    vehicle: str
    fits: bool                  #: nothing beyond the momentary envelope (the bench can drive it)
    fits_continuous: bool       #: everything inside the continuous envelope
    counts: dict[str, Any]
    peaks: dict[str, float]
    first_beyond: dict[str, Any] | None
    first_outside_continuous: dict[str, Any] | None
    beyond_samples: list[int] = field(default_factory=list)  #: the first (up to 20) sample indices beyond
    envelope: dict[str, Any] = field(default_factory=dict)
    #: every limit exceeded, worst first, with figure and limit (:func:`exceeded_limits`)
    exceeded: list[dict[str, Any]] = field(default_factory=list)

    @property
    def verdict(self) -> str:
        if self.fits_continuous:
            return "fits the continuous envelope"
        if self.fits:
            return "fits, using the momentary band"
        return "does not fit"

    def sentence(self) -> str:
        pk = self.peaks
        s = (f"{self.cycle} with {self.vehicle}: {self.verdict} (peak axle torque {pk['peak_axle_torque_nm']:.0f} N m, "
             f"peak axle power {pk['peak_axle_power_kw']:.1f} kW")
        if not self.fits:
            fb = self.first_beyond or {}
            s += (f"; {self.counts['beyond_momentary_samples']} samples beyond the momentary envelope, the first is "
                  f"sample {fb.get('index')}: {Event(**{k: fb[k] for k in ('t_s', 'index', 'axle_speed_rpm', 'axle_torque_nm', 'limit_nm', 'why')}).sentence()}")
        s += ")"
        refusing = [e for e in self.exceeded if e["refuses"]]
        if refusing:
            s += "; limits exceeded, worst first: " + "; ".join(e["sentence"] for e in refusing)
        return s

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["verdict"] = self.verdict
        d["message"] = self.sentence()
        return d


def demand(cycle: Any, vehicle: Any, params: RigParams) -> tuple[np.ndarray, np.ndarray]:
    """Axle torque [N m] and axle speed [rpm] the road load asks of the dyno at every cycle sample."""
    from tasks.vehicle import acceleration, road_load_n

    v = np.asarray(cycle.speed_mps, dtype=float)
    grade = cycle.grade_frac if getattr(cycle, "grade_frac", None) is not None else 0.0
    f = road_load_n(vehicle, v, acceleration(v, cycle.dt_s), grade)
    return axle_torque_speed(vehicle, params, f * vehicle.wheel_radius_m, v)


def check_cycle(cycle: Any, vehicle: Any, params: RigParams | dict | str | None = None) -> EnvelopeCheck:
    """Does ``cycle`` with ``vehicle`` fit the rig's dyno envelope? From the road load alone."""
    params = load_rig_params(params)
    env = Envelope(params.dyno)
    torque, rpm = demand(cycle, vehicle, params)
    guard = DynoGuard(env, cycle.dt_s)
    zone = np.array([guard.observe(float(t), float(r)) for t, r in zip(torque, rpm)], dtype=np.int8)
    t0 = float(cycle.t0_s)

    def shift(ev: dict | None) -> dict | None:  # the guard counts steps from 1; samples from 0
        if ev is None:
            return None
        i = ev["index"] - 1
        return {**ev, "index": i, "t_s": t0 + i * cycle.dt_s, "speed_kmh": float(cycle.speed_mps[i] * 3.6)}

    s = guard.summary()
    beyond = np.flatnonzero(zone == ZONE_BEYOND)
    counts = {**zone_counts(zone, cycle.dt_s), **momentary_braking(zone, torque)}
    return EnvelopeCheck(cycle=cycle.name, vehicle=vehicle.name, fits=beyond.size == 0,
                         fits_continuous=counts["outside_continuous_samples"] == 0, counts=counts,
                         peaks=peaks(torque, rpm), first_beyond=shift(s["first_beyond"]),
                         first_outside_continuous=shift(s["first_outside_continuous"]),
                         beyond_samples=beyond[:20].tolist(), envelope=env.describe(),
                         exceeded=exceeded_limits(torque, rpm, env, cycle.dt_s, t0))


__all__ = ["DynoGuard", "Envelope", "EnvelopeCheck", "Event", "ZONE_BEYOND", "ZONE_CONTINUOUS", "ZONE_MOMENTARY",
           "ZONE_NAMES", "axle_torque_speed", "check_cycle", "demand", "exceeded_limits", "momentary_braking", "peaks",
           "zone_counts"]
