"""Benchmark of the rig stage: simulation speed, the UDP link (paper B's statistics), fuel study.

In one process:

1. **simulated rig** — NEDC-1220 (1220 s, 100 Hz control, 122,000 steps) with preset
   paper-d: wall time and the ratio to real time; next to it the **baseline**, the same plant
   stepped with numpy scalar calls (``np.interp`` for the full-load curve,
   ``tasks.vehicle.resistance_n`` per step), timed on the first 300 s — the per-step cost ratio
   says what the scalar tables save. Then the same NEDC on a road (±4 % sinusoid of 2 km
   wavelength by distance, the cycle's grade, road-profile mode): wall time, RMSSE and fuel
   beside the flat run.
2. **UDP lock-step** — the same run against ``equicycle rig serve`` in a subprocess on
   loopback: wall time, ratio to the embedded run, and round-trip statistics as in paper B
   (min, median, max, 99.9 %, drops, reordering), plus whether the metrics match (≤ 2 %).
3. **FASTSim beside the simulated rig** — the validated 2012 Ford Fusion (FASTSim 3) beside
   paper-d on the simulated rig on NEDC, FTP-75 and WLTC in l/100 km (the ratio says how far the
   hand-written car sits from a validated one), and ``study recuperation`` (7 points × 3
   vehicles) against its 60-s budget.
4. **fuel study** (paper C §4) — N Markov-generated cycles (TPM of the CMAP fleet in
   ``../shared``): r² and MAPE on the validation half for the MTF components and the total MTF.
5. **the studies' compiled loop** (``--batched N``) — N generated cycles (as the fuel study's) driven one by
   one on the scalar loop (:func:`tasks.rig.base.drive`, still the path of single runs) and then by
   :func:`tasks.rig.batch.drive_many` (the studies' path: the loop compiled, ``tasks/rig/kernel.py``), in the
   same process: wall and CPU time of each, the ratio, and whether every trace is equal bit for bit.

Usage: ``python bench/rig.py [--quick] [--study N] [--duration S] [--seed K] [--no-udp] [--no-fastsim]
[--batched N]`` (``--batched 100 --study 0 --no-udp --no-fastsim``: only the comparison)
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tasks.cycles import Cycle, cycle_from_arrays, library_cycle  # noqa: E402
from tasks.grade import distance_m  # noqa: E402
from tasks.rig.base import drive  # noqa: E402
from tasks.rig.params import RigParams  # noqa: E402
from tasks.rig.runner import rig_metrics, run_on_rig  # noqa: E402
from tasks.rig.simulated import SimulatedRig  # noqa: E402
from tasks.rig.udp import free_udp_port  # noqa: E402
from tasks.vehicle import load_vehicle, resistance_n  # noqa: E402


class NumpyStepRig(SimulatedRig):
    """Baseline: the same plant, but numpy scalar calls per step (the overhead to avoid)."""

    name = "numpy-per-step"

    def open(self, vehicle, params=None):
        state = super().open(vehicle, params)
        eng = self.engine
        rpm = np.asarray(eng.p.full_load_rpm)
        nm = np.asarray(eng.p.full_load_nm)
        eng.full_load_nm = lambda n: float(np.interp(n, rpm, nm)) if n < eng.max_rpm else 0.0
        self.res = lambda v: float(resistance_n(vehicle, np.float64(v)))
        return state


def bench_sim() -> dict:
    veh = load_vehicle("paper-d")
    c = library_cycle("nedc-1220")
    t0 = time.perf_counter()
    run = run_on_rig(c, veh)
    wall = time.perf_counter() - t0
    m = rig_metrics(run)
    short = cycle_from_arrays("nedc-300", c.t_s[:301], c.speed_mps[:301])
    t0 = time.perf_counter()
    fast = drive(SimulatedRig(), short, veh)
    t_fast = time.perf_counter() - t0
    t0 = time.perf_counter()
    base = drive(NumpyStepRig(), short, veh)
    t_base = time.perf_counter() - t0
    same = np.allclose(fast.trace["speed_mps"], base.trace["speed_mps"], atol=1e-9)
    print(f"[sim] NEDC-1220 on the simulated rig: {wall:.2f} s wall for 1220 s (122,000 steps) "
          f"-> {1220 / wall:.0f}x real time; {wall / 122000 * 1e6:.1f} us/step")
    print(f"[sim] fuel {m['fuel_l_per_100km']:.2f} l/100 km ({m['fuel_g']:.0f} g), RMSSE "
          f"{m['j2951']['rmsse_kmh']:.4f} km/h, tolerance violations {m['tolerance_violations']}")
    print(f"[sim] first 300 s: scalar tables {t_fast:.3f} s vs numpy-per-step baseline {t_base:.3f} s "
          f"-> ratio {t_base / t_fast:.1f}x (same trace: {same})")
    x = distance_m(c.speed_mps, c.dt_s)
    hill = Cycle("nedc-sine", c.speed_mps, c.dt_s, grade_frac=0.04 * np.sin(2 * np.pi * x / 2000.0), grade_by="distance")
    t0 = time.perf_counter()
    hr = run_on_rig(hill, veh)
    t_hill = time.perf_counter() - t0
    mh = rig_metrics(hr)
    print(f"[sim] NEDC-1220 on a ±4 % road (2 km sinusoid by distance): {t_hill:.2f} s wall -> {1220 / t_hill:.0f}x "
          f"real time ({t_hill / wall:.2f}x the flat run); RMSSE {mh['j2951']['rmsse_kmh']:.4f} km/h (flat "
          f"{m['j2951']['rmsse_kmh']:.4f}), fuel {mh['fuel_g']:.1f} g vs flat {m['fuel_g']:.1f} g "
          f"({(mh['fuel_g'] / m['fuel_g'] - 1) * 100:+.1f} %), elevation gain {mh['elevation_gain_m']:.1f} m")
    return m


def bench_udp(direct: dict) -> None:
    port = free_udp_port()
    proc = subprocess.Popen([sys.executable, "-m", "equicycle", "rig", "serve", "--port", str(port)], cwd=ROOT,
                            stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)
    try:
        proc.stderr.readline()
        params = RigParams().with_(link={"max_rtt_s": 1.0, "silent_s": 3.0, "reply_timeout_s": 0.25})
        t0 = time.perf_counter()
        run = run_on_rig("nedc-1220", rig=f"udp://127.0.0.1:{port}", rig_params=params)
        wall = time.perf_counter() - t0
    finally:
        proc.terminate()
        proc.wait()
    m = rig_metrics(run)
    lk = run.link
    print(f"[udp] NEDC-1220 lock-step over loopback: {wall:.2f} s wall (completed={run.completed}) "
          f"-> {wall / direct['wall_time_s']:.1f}x the embedded run, {1220 / wall:.0f}x real time")
    print(f"[udp] round trips: {lk['packets']} packets, min {lk['rtt_min_ms']:.3f} ms, median "
          f"{lk['rtt_median_ms']:.3f} ms, 99.9 % {lk['rtt_p999_ms']:.3f} ms, max {lk['rtt_max_ms']:.3f} ms, "
          f"drops {lk['drops']}, reordered {lk['reordered']} (paper B: 0.20 / 0.22 / 0.27 / 2.17 ms, 0, 0)")
    if m["valid"]:
        dev = abs(m["fuel_g"] / direct["fuel_g"] - 1)
        print(f"[udp] fuel {m['fuel_g']:.2f} g vs embedded {direct['fuel_g']:.2f} g (deviation {dev:.2e}); "
              f"within 2 %: {dev <= 0.02}")


def bench_study(n: int, duration_s: float, seed: int) -> None:
    from tasks.studies.fuel_mtf import fuel_study, generate_study_cycles

    t0 = time.perf_counter()
    cycles, src = generate_study_cycles(n, seed=seed, duration_s=duration_s)
    t_gen = time.perf_counter() - t0
    t0 = time.perf_counter()
    res = fuel_study(cycles, "paper-d", None, seed=seed, out_dir=ROOT / "out" / "bench_rig")
    t_run = time.perf_counter() - t0
    s = res.summary
    sim_s = sum(len(c) - 1 for c in cycles)
    print(f"[study] {n} cycles ({src['source']}, {duration_s:.0f} s target, {sim_s} s driven) generated in "
          f"{t_gen:.1f} s, driven in {t_run:.1f} s ({sim_s / t_run:.0f}x real time); {s['n_dropped']} dropped")
    print(f"[study] validation ({s['n_fit']} fit / {s['n_validate']} validate): r² components "
          f"{s['r2_components']:.3f} vs total {s['r2_total']:.3f}; MAPE {s['mape_components']:.4f} vs "
          f"{s['mape_total']:.4f} (paper C: 0.68 / 0.09, 0.026 / 0.048); components better: "
          f"{s['r2_components'] > s['r2_total']}; plot {s['plot']}")


def bench_batched(n: int, duration_s: float, seed: int) -> None:
    from tasks.rig.batch import drive_many
    from tasks.studies.fuel_mtf import generate_study_cycles

    veh = load_vehicle("paper-d")
    cycles, src = generate_study_cycles(n, seed=seed, duration_s=duration_s)
    drive_many(cycles[:1], veh, [None])  # the kernel compiled or loaded from numba's cache: not timed
    t0, c0 = time.perf_counter(), time.process_time()
    scalar = [drive(SimulatedRig(), c, veh) for c in cycles]
    w_s, c_s = time.perf_counter() - t0, time.process_time() - c0
    t0, c0 = time.perf_counter(), time.process_time()
    fast = drive_many(cycles, veh, [None] * n)
    w_f, c_f = time.perf_counter() - t0, time.process_time() - c0
    same = all(np.array_equal(a.trace[k], b.trace[k]) for a, b in zip(scalar, fast) for k in a.trace)
    steps = sum(len(c) - 1 for c in cycles) * 100
    print(f"[batched] {n} cycles ({src['source']}, {steps:,} steps at 100 Hz): scalar loop {w_s:.2f} s wall / "
          f"{c_s:.2f} s CPU ({w_s / steps * 1e6:.2f} us/step), compiled loop {w_f:.2f} s wall / {c_f:.2f} s CPU "
          f"({w_f / steps * 1e6:.2f} us/step, whole runs) -> ratio {w_s / w_f:.1f}x wall, {c_s / c_f:.1f}x CPU; "
          f"traces identical bit for bit: {same}")


def bench_fastsim(study_points: int = 7) -> None:
    """FASTSim's validated 2012 Ford Fusion beside the simulated rig's car (paper-d, our hand-written
    engine map) on NEDC, FTP-75 and WLTC, in l/100 km; then the recuperation study's wall time."""
    from tasks.rig.fastsim_backend import run_fastsim
    from tasks.studies.recuperation import recuperation_study

    run_fastsim(library_cycle("nedc"), "2012 Ford Fusion")  # warm-up: FASTSim's import and the mapping's probe
    for name in ("nedc", "ftp75", "wltc-3b"):
        c = library_cycle(name)
        t0 = time.perf_counter()
        sim = rig_metrics(run_on_rig(c, load_vehicle("paper-d")))
        t_sim = time.perf_counter() - t0
        t0 = time.perf_counter()
        _, fs = run_fastsim(c, "2012 Ford Fusion")
        t_fs = time.perf_counter() - t0
        print(f"[fastsim] {name:8s} simulated rig (paper-d, 1600 kg) {sim['fuel_l_per_100km']:.2f} l/100 km | "
              f"FASTSim 2012 Ford Fusion ({fs['energy']['distance_m'] / 1e3:.2f} km) "
              f"{fs['fuel_l_per_100km']:.2f} l/100 km -> ratio simulated/FASTSim "
              f"{sim['fuel_l_per_100km'] / fs['fuel_l_per_100km']:.3f}; wall {t_sim:.2f} s vs {t_fs:.3f} s "
              f"(ratio {t_sim / t_fs:.0f}x); FASTSim trace miss: {fs['trace_miss']['flagged']}")
    t0 = time.perf_counter()
    st = recuperation_study("nedc-1220", points=study_points, out_dir=ROOT / "out" / "bench_recuperation")
    wall = time.perf_counter() - t0
    print(f"[fastsim] study recuperation NEDC-1220, {study_points} points x 3 vehicles: {wall:.1f} s "
          f"(budget 60 s: ratio {wall / 60.0:.2f}); feasible {sum(r['feasible'] for r in st.rows)}/{len(st.rows)}; "
          f"plot {st.plot}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="30-cycle study")
    ap.add_argument("--study", type=int, default=None, help="cycles in the fuel study (default 100, quick 30)")
    ap.add_argument("--duration", type=float, default=300.0, help="target duration of generated cycles [s]")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-udp", action="store_true")
    ap.add_argument("--no-fastsim", action="store_true", help="skip the FASTSim comparison and study")
    ap.add_argument("--batched", type=int, default=0, help="N cycles on the scalar and the compiled loop (0: skip)")
    a = ap.parse_args()
    if a.batched:
        bench_batched(a.batched, a.duration, a.seed)
    m = bench_sim()
    if not a.no_fastsim:
        bench_fastsim()
    if not a.no_udp:
        bench_udp(m)
    n = a.study if a.study is not None else (30 if a.quick else 100)
    if n:
        bench_study(n, a.duration, a.seed)


if __name__ == "__main__":
    from _record import recorded  # noqa: E402  (bench/results/<bench>.json)

    with recorded(__file__):
        main()
