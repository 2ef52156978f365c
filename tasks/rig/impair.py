"""A seeded link impairment on the rig link, acting on the **simulated clock** (issue 26).

What it models
--------------
A rig linked over a WAN: the rig (its own clock, ``rig.step_hz``) and the driver (the client) each
send one packet per step — the rig a STATE at every step boundary t_j = j h, the client a COMMAND
at every tick c_k — and the network between them, **per direction** (``up``: client → rig,
commands; ``down``: rig → client, states), applies:

* a fixed one-way delay D [s];
* jitter J: each packet's delay is D + J·z, z ~ N(0, 1) (``jitter_dist: normal``, the default, as
  ``tc netem``'s default) or z ~ U(−√3, √3) (``uniform``: the same standard deviation J); a delay
  below 0 is set to 0 (a packet never arrives before it was sent);
* Bernoulli loss: each packet is lost with probability ``loss``;
* Gilbert–Elliott burst loss (``burst``): a two-state Markov chain per packet, good → bad with
  probability p, bad → good with r (mean burst 1/r packets); a packet is lost with ``loss_good``
  in the good state and ``loss_bad`` (default 1) in the bad one. Stationary loss
  p/(p + r)·loss_bad + r/(p + r)·loss_good. With ``loss`` as well a packet is lost if either says so;
* reordering: with probability ``reorder`` a packet is held back by ``reorder_hold_s`` more
  (default two steps, 20 ms at 100 Hz), so it arrives after the one or two packets behind it
  (jitter larger than the step reorders packets too);
* duplication: with probability ``duplicate`` a second copy is sent, its delay drawn anew;
* an outage (tests): every packet sent in [``outage_at_s``, ``outage_at_s`` + ``outage_s``) is lost.

What the rig and the client do with late and lost packets (the stated policy)
-----------------------------------------------------------------------------
* **Rig end (commands):** the rig applies the newest command (highest seq) **from the moment it
  arrives** — within a step, the pedals over the step are the time-weighted mean of the commands
  in force (a command arriving 0.44 ms into a 10 ms step acts for the remaining 9.56 ms). A command
  older than the one in force (overtaken by reordering) is **stale and dropped**; a duplicate is
  dropped. With ``late_command: drop`` a command older than ``max_command_age_s`` on arrival is
  dropped too (default ``apply``: a late command is applied when it arrives). No new command:
  **the last one is held**.
* **Client end (states):** at every tick the driver uses the newest state that has arrived; an
  older one arriving after a newer is dropped (reordered), a duplicate is dropped; no new state
  (lost or late): **the last one is held** (its age is known to the driver).
* **Silence:** the rig with no command for ``link.silent_s`` (simulated time), or the client with
  no state for as long, **aborts the run as incomplete** (the rig releases the pedals: a safe
  stop) — never a hang. Each end's silence clock starts when its first packet is due (the client at
  its first tick, c_0 = D_down; the rig when the first command can arrive, D_down + D_up), so a long
  delay is not mistaken for silence.

Why simulated time, and why it is faithful
------------------------------------------
The client's tick k is at c_k = t_k + D_down (phase-locked to the link's nominal delay: with
D = 0 it is today's lock-step, where the state after step k − 1 is read at t_k). Every packet is
stamped with its send time on the simulated clock and released by the shim at send time + its
drawn delay, on the same clock. The rig steps once per step period of simulated time whatever
arrives, so both ends share one clock: they cannot drift apart, and the run takes as long as the
compute, not as long as the delays (a 200 ms delay costs no wall time). Over a real UDP link
(``--rig udp://…``) the shim sits in front of the client's socket: per rig step the lock-step
exchange carries the pedals in force at the rig end of the impaired link for that step, and the
state after it, whose delivery to the driver is then impaired. The rig's physics thus sees exactly
the pedal signal a free-running rig would see behind that network; sleeping in wall-clock time
instead would make a 1220 s cycle take 1220 s and would add the host's scheduling noise to the
delays. The transport's own limits (``max_rtt_s``, ``max_drops``, ``max_reordered``, wall-clock
``silent_s``) keep guarding the real socket (which is not impaired); the impaired link's delay,
loss and reordering are the experiment, measured per packet and recorded, not limited, and its
silence rule is ``link.silent_s`` in simulated time.

Records
-------
:meth:`ImpairedLink.close` returns the link statistics with ``impairment``: the settings and, per
direction, what was measured from the packets' own time stamps (arrival − send on the simulated
clock): packets, lost, loss fraction, duplicates, reordered, stale, delay min/mean/median/p99/max
[ms]; the client's held ticks; the measured round trip (echo: the command in force at the end of a
step comes back with that step's state). :attr:`ImpairedLink.packets` holds every packet
(direction, seq, send and arrival time [s], NaN when lost, copy, fate), written beside the trace.
"""

from __future__ import annotations

import math
import re
from typing import Any, Literal

import numpy as np
from pydantic import ConfigDict, Field, model_validator

from equicycle.errors import InputError, RigError
from equicycle.numbers import StrictNumbers

NS = 1_000_000_000


class _Model(StrictNumbers):
    model_config = ConfigDict(extra="forbid")


class BurstLoss(_Model):
    """Gilbert–Elliott burst loss: good → bad with ``p``, bad → good with ``r`` per packet."""

    p: float = Field(..., ge=0, le=1, description="probability good → bad per packet [-]")
    r: float = Field(..., gt=0, le=1, description="probability bad → good per packet [-] (mean burst 1/r packets)")
    loss_bad: float = Field(1.0, ge=0, le=1, description="loss probability in the bad state [-]")
    loss_good: float = Field(0.0, ge=0, le=1, description="loss probability in the good state [-]")

    @property
    def stationary_loss(self) -> float:
        return (self.p * self.loss_bad + self.r * self.loss_good) / (self.p + self.r)


class DirectionImpairment(_Model):
    """One direction's impairment (module docstring)."""

    delay_s: float = Field(0.0, ge=0, le=10, description="fixed one-way delay [s]")
    jitter_s: float = Field(0.0, ge=0, le=10, description="standard deviation of the delay's jitter [s]")
    jitter_dist: Literal["normal", "uniform"] = Field("normal", description="jitter distribution (same std. dev.)")
    loss: float = Field(0.0, ge=0, lt=1, description="Bernoulli loss probability per packet [-]")
    burst: BurstLoss | None = Field(None, description="Gilbert–Elliott burst loss (with loss: lost if either)")
    reorder: float = Field(0.0, ge=0, le=1, description="probability a packet is held back by reorder_hold_s [-]")
    reorder_hold_s: float | None = Field(None, ge=0, le=10, description="extra delay of a held-back packet "
                                         "(default two steps) [s]")
    duplicate: float = Field(0.0, ge=0, le=1, description="probability a packet is sent twice [-]")
    outage_at_s: float | None = Field(None, ge=0, description="every packet sent from here on ... [s]")
    outage_s: float = Field(0.0, ge=0, description="... for this long is lost (an outage) [s]")

    @property
    def random(self) -> bool:
        """Whether the seed matters (any random element)."""
        return bool(self.jitter_s or self.loss or self.burst or self.reorder or self.duplicate)

    @property
    def nominal_loss(self) -> float:
        """The expected loss fraction of the loss processes (outage aside)."""
        g = self.burst.stationary_loss if self.burst is not None else 0.0
        return 1.0 - (1.0 - self.loss) * (1.0 - g)


class LinkImpairment(_Model):
    """The impairment of both directions, its seed and the late-command policy."""

    seed: int = Field(0, ge=0, description="seed of the impairment's random draws")
    up: DirectionImpairment = Field(default_factory=DirectionImpairment, description="client → rig (commands)")
    down: DirectionImpairment = Field(default_factory=DirectionImpairment, description="rig → client (states)")
    late_command: Literal["apply", "drop"] = Field("apply", description="a late command: applied on arrival, or "
                                                   "dropped when older than max_command_age_s")
    max_command_age_s: float | None = Field(None, gt=0, description="late_command drop: the age limit [s]")

    @model_validator(mode="after")
    def _check(self) -> LinkImpairment:
        if self.late_command == "drop" and self.max_command_age_s is None:
            raise ValueError("late_command 'drop' needs max_command_age_s (the age above which a command is dropped)")
        return self

    @property
    def random(self) -> bool:
        return self.up.random or self.down.random

    def describe(self) -> str:
        parts = []
        for name, d in (("up", self.up), ("down", self.down)):
            bits = [f"{d.delay_s * 1e3:g} ms"]
            if d.jitter_s:
                bits.append(f"± {d.jitter_s * 1e3:g} ms ({d.jitter_dist})")
            if d.loss:
                bits.append(f"loss {d.loss * 100:g} %")
            if d.burst is not None:
                bits.append(f"burst p={d.burst.p:g} r={d.burst.r:g}")
            if d.reorder:
                bits.append(f"reorder {d.reorder * 100:g} %")
            if d.duplicate:
                bits.append(f"dup {d.duplicate * 100:g} %")
            if d.outage_at_s is not None and d.outage_s:
                bits.append(f"outage {d.outage_s:g} s at {d.outage_at_s:g} s")
            parts.append(f"{name} " + ", ".join(bits))
        return "; ".join(parts) + f"; seed {self.seed}"


def symmetric(delay_s: float = 0.0, loss: float = 0.0, jitter_s: float = 0.0, seed: int = 0,
              **extra: Any) -> LinkImpairment:
    """The same impairment both ways (the study's points)."""
    d = DirectionImpairment(delay_s=delay_s, loss=loss, jitter_s=jitter_s, **extra)
    return LinkImpairment(seed=seed, up=d, down=d)


# ---------------------------------------------------------------------------------------------
# command-line values: "20ms", "0.02s", "1%", "0.01", "up=20ms,down=5ms"
# ---------------------------------------------------------------------------------------------
_TIME = re.compile(r"^\s*([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)\s*(ms|s|us|µs)?\s*$")
_FRAC = re.compile(r"^\s*([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)\s*(%)?\s*$")


def parse_time_s(text: str, opt: str) -> float:
    """``20ms`` / ``0.02s`` / ``500us`` → seconds; InputError naming the option."""
    m = _TIME.match(str(text))
    if not m:
        raise InputError(f"{opt} {text!r}: not a time; give e.g. 20ms, 0.02s or 500us (a number without a unit "
                         f"is seconds)", where=opt)
    v = float(m.group(1)) * {"ms": 1e-3, "s": 1.0, None: 1.0, "us": 1e-6, "µs": 1e-6}[m.group(2)]
    if not v <= 10.0:
        raise InputError(f"{opt} {text!r}: at most 10 s", where=opt)
    return v


def parse_fraction(text: str, opt: str, upper: float = 1.0) -> float:
    """``1%`` / ``0.01`` → 0.01; InputError naming the option (0 ≤ value < upper)."""
    m = _FRAC.match(str(text))
    if not m:
        raise InputError(f"{opt} {text!r}: not a fraction; give e.g. 1% or 0.01", where=opt)
    v = float(m.group(1)) / (100.0 if m.group(2) else 1.0)
    if not 0.0 <= v < upper:
        raise InputError(f"{opt} {text!r}: must be from 0 to below {upper * 100:g} %", where=opt)
    return v


def _per_direction(text: str, opt: str) -> dict[str, str]:
    """``X`` → both; ``up=X,down=Y`` → each (a missing one: 0)."""
    s = str(text).strip()
    if "=" not in s:
        return {"up": s, "down": s}
    out: dict[str, str] = {}
    for part in s.split(","):
        k, sep, v = part.partition("=")
        k = k.strip()
        if not sep or k not in ("up", "down") or k in out:
            raise InputError(f"{opt} {text!r}: give one value for both directions, or up=VALUE,down=VALUE", where=opt)
        out[k] = v
    return out


def impairment_from_options(delay: str | None = None, jitter: str | None = None, loss: str | None = None,
                            burst: str | None = None, reorder: str | None = None, duplicate: str | None = None,
                            jitter_dist: str | None = None, seed: int | None = None,
                            late_command: str | None = None, outage: str | None = None) -> LinkImpairment | None:
    """The impairment of ``rig run``'s ``--link-*`` options (None when none is given)."""
    given = {k: v for k, v in (("--link-delay", delay), ("--link-jitter", jitter), ("--link-loss", loss),
                                ("--link-burst", burst), ("--link-reorder", reorder), ("--link-duplicate", duplicate),
                                ("--link-outage", outage)) if v is not None}
    if not given and jitter_dist is None and seed is None and late_command is None:
        return None
    dirs: dict[str, dict[str, Any]] = {"up": {}, "down": {}}
    for opt, text in given.items():
        for side, val in _per_direction(text, opt).items():
            d = dirs[side]
            if opt == "--link-delay":
                d["delay_s"] = parse_time_s(val, opt)
            elif opt == "--link-jitter":
                d["jitter_s"] = parse_time_s(val, opt)
            elif opt == "--link-loss":
                d["loss"] = parse_fraction(val, opt)
            elif opt == "--link-reorder":
                d["reorder"] = parse_fraction(val, opt, 1.0 + 1e-12)
            elif opt == "--link-duplicate":
                d["duplicate"] = parse_fraction(val, opt, 1.0 + 1e-12)
            elif opt == "--link-burst":
                bits = [b for b in val.split(":")] if ":" in val else val.split("/")
                if not 2 <= len(bits) <= 4:
                    raise InputError(f"{opt} {text!r}: give P:R[:LOSS_BAD[:LOSS_GOOD]] (Gilbert–Elliott: good→bad "
                                     f"P, bad→good R per packet), e.g. 1%:25%", where=opt)
                vals = [parse_fraction(b, opt, 1.0 + 1e-12) for b in bits]
                if vals[1] <= 0:
                    raise InputError(f"{opt} {text!r}: R (bad → good) must be above 0", where=opt)
                d["burst"] = dict(zip(("p", "r", "loss_bad", "loss_good"), vals))
            elif opt == "--link-outage":
                at, sep, dur = val.partition("+")
                if not sep:
                    raise InputError(f"{opt} {text!r}: give AT+DURATION, e.g. 10s+1s", where=opt)
                d["outage_at_s"], d["outage_s"] = parse_time_s(at, opt), parse_time_s(dur, opt)
    for side in ("up", "down"):
        if jitter_dist is not None:
            if jitter_dist not in ("normal", "uniform"):
                raise InputError(f"--link-jitter-dist {jitter_dist!r}: 'normal' or 'uniform'", where="--link-jitter-dist")
            dirs[side]["jitter_dist"] = jitter_dist
    extra: dict[str, Any] = {}
    if late_command is not None:
        lc, _, age = str(late_command).partition(":")
        if lc not in ("apply", "drop") or (lc == "drop") != bool(age):
            raise InputError(f"--link-late-command {late_command!r}: 'apply' (a late command is applied when it "
                             f"arrives) or 'drop:AGE' (dropped when older than AGE, e.g. drop:100ms)",
                             where="--link-late-command")
        extra["late_command"] = lc
        if age:
            extra["max_command_age_s"] = parse_time_s(age, "--link-late-command")
    if seed is not None and seed < 0:
        raise InputError(f"--link-seed {seed}: a seed is 0 or more", where="--link-seed")
    return LinkImpairment(seed=seed or 0, up=DirectionImpairment(**dirs["up"]),
                          down=DirectionImpairment(**dirs["down"]), **extra)


# ---------------------------------------------------------------------------------------------
# the draws: every packet's fate, seeded, vectorised
# ---------------------------------------------------------------------------------------------
class Schedule:
    """Per packet i of one direction (sent at ``send_ns[i]``): the delay of its first copy [ns]
    (−1: lost) and of its duplicate (−1: none), as int64 arrays."""

    def __init__(self, d: DirectionImpairment, send_ns: np.ndarray, step_ns: int, rng: np.random.Generator) -> None:
        n = send_ns.size
        z = rng.standard_normal(n) if d.jitter_dist == "normal" else rng.uniform(-math.sqrt(3), math.sqrt(3), n)
        u_loss, u_reo, u_dup = rng.random(n), rng.random(n), rng.random(n)
        z_dup = rng.standard_normal(n) if d.jitter_dist == "normal" else rng.uniform(-math.sqrt(3), math.sqrt(3), n)
        hold = d.reorder_hold_s if d.reorder_hold_s is not None else 2 * step_ns / NS
        delay = d.delay_s + d.jitter_s * z
        if d.reorder:
            delay = np.where(u_reo < d.reorder, delay + hold, delay)
        lost = u_loss < d.loss
        if d.burst is not None:
            lost |= _gilbert_elliott(d.burst, rng, n)
        out = np.zeros(n, dtype=bool)
        if d.outage_at_s is not None and d.outage_s > 0:
            t = send_ns / NS
            out = (t >= d.outage_at_s) & (t < d.outage_at_s + d.outage_s)
        first = np.round(np.maximum(delay, 0.0) * NS).astype(np.int64)
        first[lost | out] = -1
        dup = np.full(n, -1, dtype=np.int64)
        if d.duplicate:
            dd = np.round(np.maximum(d.delay_s + d.jitter_s * z_dup, 0.0) * NS).astype(np.int64)
            has = (u_dup < d.duplicate) & ~out
            dup[has] = dd[has]
        self.first, self.dup = first, dup


def _gilbert_elliott(b: BurstLoss, rng: np.random.Generator, n: int) -> np.ndarray:
    """Losses of a Gilbert–Elliott chain over n packets (starts in its stationary distribution)."""
    u_state, u_loss = rng.random(n), rng.random(n)
    bad = np.empty(n, dtype=bool)
    s = rng.random() < b.p / (b.p + b.r)
    p, r = b.p, b.r
    us = u_state.tolist()
    for i in range(n):
        bad[i] = s
        s = (us[i] >= r) if s else (us[i] < p)
    return np.where(bad, u_loss < b.loss_bad, u_loss < b.loss_good)


class _Copies:
    """Every copy of one direction's packets that arrives: seq, copy (0 first, 1 duplicate), send and
    arrival [ns], sorted by arrival (ties: lower seq, then first copy first)."""

    def __init__(self, sched: Schedule, send_ns: np.ndarray, seq0: int = 0) -> None:
        n = send_ns.size
        seq = np.arange(n, dtype=np.int64) + seq0
        parts = []
        for copy, d in ((0, sched.first), (1, sched.dup)):
            ok = d >= 0
            parts.append((seq[ok], np.full(int(ok.sum()), copy, dtype=np.int8), send_ns[ok], send_ns[ok] + d[ok]))
        s, c, snd, arr = (np.concatenate([p[i] for p in parts]) for i in range(4))
        order = np.lexsort((c, s, arr))
        self.seq, self.copy, self.send, self.arrival = s[order], c[order], snd[order], arr[order]


def _exclusive_cummax(x: np.ndarray, start: int) -> np.ndarray:
    """m[i] = max(start, x[0 … i−1])."""
    if x.size == 0:
        return x.copy()
    inc = np.maximum.accumulate(np.maximum(x, start))
    return np.concatenate([[start], inc[:-1]])


class ImpairedLink:
    """A rig behind an impaired link on the simulated clock (module docstring).

    Wraps any rig (:class:`~tasks.rig.simulated.SimulatedRig`, :class:`~tasks.rig.udp.UdpRig`).
    Every packet's delay and fate is drawn when the run opens (seeded), so the network is a schedule:
    which commands are in force over each rig step, for how long, and which state the driver holds
    at each tick are worked out from it once (numpy), and :meth:`step` only looks them up.
    :meth:`step` takes the driver's command of this tick and returns the state the driver has at
    the next tick (the newest arrived, or the held one); :attr:`rig_state` is the rig's own state
    after the step (what the car did: the trace records it), :attr:`applied` the pedals the rig
    applied over it, :attr:`state_age` the age of the driver's state in steps (0: fresh) and
    :attr:`loop_delay_steps` the measured round trip in steps beyond one (0 on an unimpaired link).
    """

    def __init__(self, inner: Any, impairment: LinkImpairment, silent_s: float) -> None:
        self.inner = inner
        self.imp = impairment
        self.silent_ns = int(round(silent_s * NS))
        self.name = inner.name
        self.k: int | None = None

    def open(self, vehicle: Any, params: Any, n_steps: int) -> tuple:
        state = self.inner.open(vehicle, params)
        self.schedule(params, n_steps)
        # the loop's lookups as Python lists (a list index is cheaper than a numpy scalar in the scalar loop)
        self.seg_ptr, self.seg_seq, self.seg_w = self.seg_ptr.tolist(), self.seg_seq.tolist(), self.seg_w.tolist()
        self.seen_seq, self.age, self.lds = self.seen_seq.tolist(), self.age.tolist(), self.lds.tolist()
        self.cmd_a, self.cmd_b = [0.0], [0.0]  # index 0: no command yet (pedals released); command k at k + 1
        self.states = [state]  # state j (after step j − 1) at index j; 0: READY's
        self.pedals: list[tuple[float, float]] = []  # applied over step j
        self.grades: list[float] = []
        self.dynos: list[Any] = []
        self.rig_state = state
        self.applied = (0.0, 0.0)
        self._grade = hasattr(self.inner, "last_grade")  # what the inner rig keeps of its last step
        self._dyno = hasattr(self.inner, "last_dyno")
        self.last_grade = getattr(self.inner, "last_grade", 0.0)
        self.last_dyno = getattr(self.inner, "last_dyno", (0.0, 0.0, 0))
        return state

    def schedule(self, params: Any, n_steps: int) -> None:
        """The whole run's link from the seeded draws, as numpy arrays (:meth:`open` without the inner rig; the
        batched loop, :mod:`tasks.rig.batch`, reads the arrays): ``lead``, the pedal segments of every rig step
        (``seg_ptr``, ``seg_seq``, ``seg_w``), the state the driver holds at every tick (``seen_seq``, ``age``),
        the loop delay it reads (``lds``), ``rig_abort_step`` and ``client_abort_tick`` (−1: none)."""
        h = int(round(NS / params.rig.step_hz))
        #: the rig runs this many steps ahead of the driver's tick: a state sent up to D_down before the
        #: tick can be there (jitter), and every command that can arrive before those steps end is known
        self.lead = int(int(round(self.imp.down.delay_s * NS)) // h)
        self._plan(h, n_steps)
        self.k = 0
        self.rig_k = 0  # the next rig step
        self.state_age = 0
        self.loop_delay_steps = 0
        self.stopped_by: str | None = None

    def __getattr__(self, name: str) -> Any:
        if name == "dyno_guard":
            return getattr(self.__dict__["inner"], "dyno_guard", None)
        raise AttributeError(name)

    # -- the schedule --------------------------------------------------------------------
    def _plan(self, h: int, n_ticks: int) -> None:
        """Work out the whole run's link from the drawn schedule (rig steps 0 … n − 1, n = ticks + lead;
        ticks 1 … n_ticks)."""
        imp = self.imp
        n = n_ticks + self.lead
        self.h_ns, self.n = h, n
        seeds = np.random.SeedSequence(imp.seed).spawn(2)
        self.d_down_ns = dd = int(round(imp.down.delay_s * NS))
        ks = np.arange(n + 1, dtype=np.int64)
        self.up_send = ks * h + dd  # command k at the client's tick c_k
        self.down_send = (ks + 1) * h  # state j = k + 1 at the rig's step boundary t_j
        self.up = Schedule(imp.up, self.up_send, h, np.random.default_rng(seeds[0]))
        self.down = Schedule(imp.down, self.down_send, h, np.random.default_rng(seeds[1]))
        ack_of_state = self._plan_uplink(h, n, dd)
        self._plan_downlink(h, n, dd, ack_of_state)

    def _plan_uplink(self, h: int, n: int, dd: int) -> np.ndarray:
        """The commands: which copy is applied, stale, a duplicate or late; the pedal segments of every rig step;
        when the rig falls silent. Returns the command each state echoes (state j → command seq, −1: none)."""
        # uplink: which copy is applied, stale, a duplicate or dropped as too late
        up = self.up_c = _Copies(self.up, self.up_send, seq0=0)
        late = np.zeros(up.seq.size, dtype=bool)
        if self.imp.late_command == "drop" and self.imp.max_command_age_s is not None:
            late = (up.arrival - up.send) > int(round(self.imp.max_command_age_s * NS))
        valid = ~late
        m_prev = _exclusive_cummax(np.where(valid, up.seq, -1), -1)
        self.up_applied = valid & (up.seq > m_prev)
        self.up_dupl = valid & (up.seq == m_prev)
        self.up_stale = valid & (up.seq < m_prev)
        self.up_late = late
        a_arr, a_seq = up.arrival[self.up_applied], up.seq[self.up_applied] + 1  # command index in cmd_a
        # the segments of every rig step: the command in force at its start, then each arrival in it
        t_steps = np.arange(n, dtype=np.int64) * h
        idx = np.searchsorted(a_arr, t_steps, side="left") - 1
        carry = np.where(idx >= 0, a_seq[np.maximum(idx, 0)], 0)
        inside = a_arr < n * h
        starts = np.concatenate([t_steps, a_arr[inside]])
        seqs = np.concatenate([carry, a_seq[inside]])
        kinds = np.concatenate([np.zeros(n, dtype=np.int8), np.ones(int(inside.sum()), dtype=np.int8)])
        order = np.lexsort((kinds, starts))
        starts, seqs = starts[order], seqs[order]
        ends = np.concatenate([starts[1:], [n * h]])
        dur = ends - starts
        keep = dur > 0
        starts, seqs, dur = starts[keep], seqs[keep], dur[keep]
        steps = starts // h
        counts = np.bincount(steps, minlength=n)[:n]
        self.seg_ptr = np.concatenate([[0], np.cumsum(counts)])
        self.seg_seq = seqs
        self.seg_w = dur / h
        # the echo: state j carries the command in force at the end of step j − 1
        last_seg = self.seg_ptr[1:] - 1
        ack_of_state = np.concatenate([[-1], seqs[last_seg] - 1])  # state j → command seq (−1: none)
        # the rig's silence: no packet at all for silent_s before a step's end
        arr_all = up.arrival
        t1 = t_steps + h
        li = np.searchsorted(arr_all, t1, side="left") - 1
        # (its silence clock starts when the first command is due: the client's first tick plus the up delay)
        due = dd + int(round(self.imp.up.delay_s * NS))
        last = np.where(li >= 0, np.maximum(arr_all[np.maximum(li, 0)], due), due)
        bad = np.flatnonzero(t1 - last >= self.silent_ns)
        self.rig_abort_step = int(bad[0]) if bad.size else -1
        return ack_of_state

    def _plan_downlink(self, h: int, n: int, dd: int, ack_of_state: np.ndarray) -> None:
        """The states: which copy the driver holds at each tick, its age, when the client falls silent; then the
        round trip the echoes measure."""
        # downlink: the state the driver holds at each tick
        dn = self.down_c = _Copies(self.down, self.down_send, seq0=1)
        m_prev = _exclusive_cummax(dn.seq, 0)
        self.down_used = dn.seq > m_prev
        self.down_dupl = dn.seq == m_prev
        self.down_reord = dn.seq < m_prev
        inc = np.maximum.accumulate(np.maximum(dn.seq, 0)) if dn.seq.size else dn.seq
        ticks = np.arange(n + 1, dtype=np.int64)
        c = ticks * h + dd
        ti = np.searchsorted(dn.arrival, c, side="right") - 1
        seen = np.where(ti >= 0, inc[np.maximum(ti, 0)], 0)
        seen[0] = 0
        seen = np.minimum(seen, ticks + self.lead)  # (the rig's lead: a state arrives after it is sent)
        self.seen_seq = seen
        self.age = ticks - seen
        lastd = np.where(ti >= 0, np.maximum(dn.arrival[np.maximum(ti, 0)], dd), dd)  # (from its first tick)
        badc = np.flatnonzero((c - lastd >= self.silent_ns) & (ticks > 0))
        self.client_abort_tick = int(badc[0]) if badc.size else -1
        self.held = np.concatenate([[False], seen[1:] == seen[:-1]])
        self._plan_rtt(h, n, c, ticks, ack_of_state[seen])

    def _plan_rtt(self, h: int, n: int, c: np.ndarray, ticks: np.ndarray, acks: np.ndarray) -> None:
        """The measured round trip (``acks``: the command each tick's state echoes) and the loop delay in steps the
        Smith driver reads at each tick."""
        # the measured round trip: a new echo at a tick, c_k − the echoed command's send time
        prev_max = _exclusive_cummax(acks, -1)
        new = np.flatnonzero((acks > prev_max) & (acks >= 0))
        rtt = c[new] - self.up_send[acks[new]]
        # refreshed every 100 echoes: the median of the last 1000 (fewer at the start), from that tick on
        at = np.arange(99, rtt.size, 100)
        meds = np.empty(at.size)
        early = at < 999
        for j in np.flatnonzero(early):
            meds[j] = np.median(rtt[:at[j] + 1])
        if (~early).any():
            win = np.lib.stride_tricks.sliding_window_view(rtt, 1000)
            meds[~early] = np.median(win[at[~early] - 999], axis=1)
        steps_of = np.maximum(0, np.round(meds / h).astype(np.int64) - 1)
        which = np.searchsorted(new[at], ticks, side="right") - 1 if at.size else np.full(n + 1, -1)
        lds = np.where(which >= 0, steps_of[np.maximum(which, 0)] if at.size else 0, 0)
        self.lds = lds
        self.rtt_ticks, self.rtt_ns = new, rtt

    # -- the loop --------------------------------------------------------------------------
    def step(self, accel: float, brake: float) -> tuple:
        k = self.k
        ca, cb = self.cmd_a, self.cmd_b
        ca.append(accel)
        cb.append(brake)
        r = self.rig_k
        stop = k + self.lead
        if r <= stop:  # the rig's steps up to its lead over the next tick (one, once the lead is built up)
            inner_step, ptr, segs, states = self.inner.step, self.seg_ptr, self.seg_seq, self.states
            lead = self.lead
            while r <= stop:
                if r == self.rig_abort_step:
                    self._abort(self.rig_silent_reason(r))
                s0 = ptr[r]
                s1 = ptr[r + 1]
                if s1 == s0 + 1:  # one command over the whole step (unimpaired: the command itself, bit for bit)
                    i = segs[s0]
                    pa = ca[i]
                    pb = cb[i]
                else:  # commands switching within the step: their time-weighted mean
                    pa = pb = 0.0
                    w = self.seg_w
                    for j in range(s0, s1):
                        pa += ca[segs[j]] * w[j]
                        pb += cb[segs[j]] * w[j]
                    pa = 1.0 if pa > 1.0 else (0.0 if pa < 0.0 else pa)
                    pb = 1.0 if pb > 1.0 else (0.0 if pb < 0.0 else pb)
                states.append(inner_step(pa, pb))
                if lead:  # the trace of step r is read when the driver's tick gets there
                    self.pedals.append((pa, pb))
                    if self._grade:
                        self.grades.append(self.inner.last_grade)
                    if self._dyno:
                        self.dynos.append(self.inner.last_dyno)
                r += 1
            self.rig_k = r
            if not lead:
                self.applied = (pa, pb)
                if self._grade:
                    self.last_grade = self.inner.last_grade
                if self._dyno:
                    self.last_dyno = self.inner.last_dyno
        j = k + 1
        self.k = j
        # what the trace records for step k: the rig's state after it, the pedals and grade over it
        self.rig_state = self.states[j]
        if self.lead:
            self.applied = self.pedals[k]
            if self._grade:
                self.last_grade = self.grades[k]
            if self._dyno:
                self.last_dyno = self.dynos[k]
        if j == self.client_abort_tick:
            self._abort(self.client_silent_reason(j))
        self.state_age = self.age[j]
        self.loop_delay_steps = self.lds[j]
        return self.states[self.seen_seq[j]]

    def rig_silent_reason(self, r: int) -> str:
        """Why the run stops before rig step ``r`` (:attr:`rig_abort_step`)."""
        return (f"rig link silent: the rig received no command for {self.silent_ns / NS:g} s (simulated time, "
                f"link.silent_s) at t={(r + 1) * self.h_ns / NS:.2f} s: safe stop, run aborted")

    def client_silent_reason(self, j: int) -> str:
        """Why the run stops at tick ``j`` (:attr:`client_abort_tick`)."""
        return (f"rig link silent: the client received no state for {self.silent_ns / NS:g} s (simulated time, "
                f"link.silent_s) at t={j * self.h_ns / NS:.2f} s: run aborted")

    def _abort(self, reason: str) -> None:
        self.stopped_by = reason
        raise RigError(reason, rig=self.name)

    def close(self, completed: bool = True) -> dict | None:
        stats = self.inner.close(completed and self.stopped_by is None)
        out: dict[str, Any] = dict(stats) if stats else {}
        if self.stopped_by and not out.get("fault"):
            out["fault"] = self.stopped_by
        if self.k is not None:
            out["impairment"] = self.summary()
        return out

    # -- records ---------------------------------------------------------------------------
    def _processed(self) -> tuple[np.ndarray, np.ndarray]:
        """Which copies the run got to: uplink sent before the last step ran and arrived before its end;
        downlink sent by then and arrived by the last tick."""
        k, r, h = self.k or 0, getattr(self, "rig_k", 0), self.h_ns
        up, dn = self.up_c, self.down_c
        up_ok = (up.seq < k) & (up.arrival < r * h)
        dn_ok = (dn.seq <= r) & (dn.arrival <= k * h + self.d_down_ns)
        return up_ok, dn_ok

    def summary(self) -> dict[str, Any]:
        """The settings and what the packets measured (module docstring)."""
        k = self.k or 0
        up_ok, dn_ok = self._processed()
        up = _measure(self.up_c, up_ok, self.up.first[:k], self.up.dup[:k], 0)
        down = _measure(self.down_c, dn_ok, self.down.first[:k], self.down.dup[:k], 1)
        up.update({"stale_dropped": int((self.up_stale & up_ok).sum()), "late_dropped": int((self.up_late & up_ok).sum()),
                   "duplicates_dropped": int((self.up_dupl & up_ok).sum())})
        down.update({"reordered_dropped": int((self.down_reord & dn_ok).sum()),
                     "duplicates_dropped": int((self.down_dupl & dn_ok).sum())})
        sel = self.rtt_ticks <= k
        rtt = self.rtt_ns[sel] / 1e6
        return {"settings": self.imp.model_dump(mode="json"), "describe": self.imp.describe(), "clock": "simulated",
                "up": up, "down": down, "held_ticks": int(self.held[1:k + 1].sum()), "ticks": k,
                "rtt_echo_median_ms": float(np.median(rtt)) if rtt.size else None,
                "rtt_echo_mean_ms": float(rtt.mean()) if rtt.size else None,
                "loop_delay_steps": self.loop_delay_steps,
                "policy": {"late_command": self.imp.late_command, "max_command_age_s": self.imp.max_command_age_s,
                           "stale_command": "dropped", "lost_command": "last one held",
                           "lost_state": "last one held", "silent_s": self.silent_ns / NS}}

    @property
    def packets(self) -> dict[str, np.ndarray]:
        """Every packet of the run: direction (0 up, 1 down), seq, copy, send and arrival time [s]
        (NaN: lost, or still in flight at the end), measured delay [ms] and its fate."""
        k = self.k or 0
        up_ok, dn_ok = self._processed()
        cols: dict[str, list[np.ndarray]] = {c: [] for c in ("direction", "seq", "copy", "t_send_s", "t_arrive_s",
                                                              "fate")}
        for direction, c, ok, send, sched, seq0, fates in (
                (0, self.up_c, up_ok, self.up_send[:k], self.up, 0,
                 ((self.up_applied, "applied"), (self.up_stale, "stale"), (self.up_dupl, "duplicate"),
                  (self.up_late, "late-dropped"))),
                (1, self.down_c, dn_ok, self.down_send[:k], self.down, 1,
                 ((self.down_used, "used"), (self.down_reord, "reordered"), (self.down_dupl, "duplicate")))):
            fate = np.full(c.seq.size, "in flight", dtype=object)
            for mask, name in fates:
                fate[mask & ok] = name
            sel = c.seq - seq0 < k
            cols["direction"].append(np.full(int(sel.sum()), direction, dtype=np.int8))
            cols["seq"].append(c.seq[sel])
            cols["copy"].append(c.copy[sel].astype(np.int8))
            cols["t_send_s"].append(c.send[sel] / NS)
            cols["t_arrive_s"].append(np.where(ok[sel], c.arrival[sel] / NS, np.nan))
            cols["fate"].append(fate[sel])
            lost = np.flatnonzero(sched.first[:k] < 0)  # lost first copies: never arrive
            cols["direction"].append(np.full(lost.size, direction, dtype=np.int8))
            cols["seq"].append(lost + seq0)
            cols["copy"].append(np.zeros(lost.size, dtype=np.int8))
            cols["t_send_s"].append(send[lost] / NS)
            cols["t_arrive_s"].append(np.full(lost.size, np.nan))
            cols["fate"].append(np.full(lost.size, "lost", dtype=object))
        out = {name: np.concatenate(v) for name, v in cols.items()}
        out["delay_ms"] = (out["t_arrive_s"] - out["t_send_s"]) * 1e3
        order = np.lexsort((out["copy"], out["seq"], out["direction"]))
        return {name: v[order] for name, v in out.items()}


def _measure(c: _Copies, ok: np.ndarray, first: np.ndarray, dup: np.ndarray, seq0: int) -> dict[str, Any]:
    """A direction's measured statistics from its packets' time stamps (first copies; arrival − send)."""
    n = int(first.size)
    lost = int(np.count_nonzero(first < 0))
    firsts = (c.copy == 0) & (c.seq - seq0 < n)
    arrived = firsts & ok
    in_flight = int(np.count_nonzero(firsts & ~ok))
    d = (c.arrival[arrived] - c.send[arrived]) / 1e6
    n_c = n - in_flight
    out: dict[str, Any] = {"packets": n, "lost": lost, "in_flight_at_end": in_flight,
                           "loss_measured": lost / n_c if n_c > 0 else None,
                           "duplicates_sent": int(np.count_nonzero(dup >= 0)), "arrived": int(arrived.sum())}
    if d.size:
        seqs = c.seq[arrived]  # in arrival order: a packet arriving before one sent earlier is out of order
        out.update({"delay_min_ms": float(d.min()), "delay_mean_ms": float(d.mean()),
                    "delay_median_ms": float(np.median(d)), "delay_p99_ms": float(np.percentile(d, 99)),
                    "delay_max_ms": float(d.max()), "delay_std_ms": float(d.std()),
                    "arrived_out_of_order": int(np.count_nonzero(seqs < np.maximum.accumulate(seqs)))})
    else:
        out.update({k: None for k in ("delay_min_ms", "delay_mean_ms", "delay_median_ms", "delay_p99_ms",
                                      "delay_max_ms", "delay_std_ms")})
        out["arrived_out_of_order"] = 0
    return out


__all__ = ["BurstLoss", "DirectionImpairment", "ImpairedLink", "LinkImpairment", "impairment_from_options",
           "parse_fraction", "parse_time_s", "symmetric"]
