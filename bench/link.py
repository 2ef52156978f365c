"""Benchmark of the impaired rig link (issue 26): what the impairment and the Smith driver cost, and the study.

In one process, NEDC-1220 (122,000 steps at 100 Hz) with paper-d on the simulated rig, ``--rounds``
rounds alternating (so the shared machine's load falls on all alike):

1. **baseline** — the unimpaired run (no impairment configured);
2. **zero impairment** — the shim on the simulated clock with every setting 0 (the same trace, bit
   for bit: checked);
3. **50 ms / 5 %** — one-way delay 50 ms, 5 % Bernoulli loss both ways, PI driver;
4. **50 ms / 5 %, Smith** — the same with the Smith-predictor driver;
5. **200 ms** — one-way delay 200 ms (it costs no wall time: the delay is on the simulated clock).

Each mode runs twice per round: on the scalar loop (:func:`tasks.rig.base.drive`, the path of ``rig run``, orders
and the UDP rig) and on the compiled loop the studies use (:func:`tasks.rig.batch.drive_one`); the two traces
must be equal bit for bit (checked every round).

Printed: median wall and CPU time per mode, the ratio to the baseline, the real-time factor (1220 s of cycle over
the wall time), and the compiled loop's wall time with its speed-up over the scalar loop (the numba compilation
or cache load is paid once, before the rounds, and printed). Then (``--study quick`` / ``full`` / ``none``) the
link study itself: wall and CPU time (its workers' included), runs, and the load average before and after.

Usage: ``python bench/link.py [--rounds N] [--study quick|full|none] [--workers N]``
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tasks.cycles import library_cycle  # noqa: E402
from tasks.rig.batch import drive_one  # noqa: E402
from tasks.rig.impair import symmetric  # noqa: E402
from tasks.rig.params import RigParams  # noqa: E402
from tasks.rig.runner import run_on_rig  # noqa: E402
from tasks.vehicle import load_vehicle  # noqa: E402


def _load() -> str:
    la = os.getloadavg()
    return f"{la[0]:.2f} / {la[1]:.2f} / {la[2]:.2f} on {os.cpu_count()} cores"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--study", choices=("quick", "full", "none"), default="quick")
    ap.add_argument("--workers", type=int, default=None)
    a = ap.parse_args()
    cyc, veh = library_cycle("nedc-1220"), load_vehicle("paper-d")
    base = RigParams()
    modes = {
        "baseline (unimpaired)": base,
        "zero impairment": base.with_(link={"impairment": symmetric(0.0).model_dump()}),
        "50 ms / 5 %, PI": base.with_(link={"impairment": symmetric(0.05, 0.05, seed=1).model_dump()}),
        "50 ms / 5 %, Smith": base.with_(link={"impairment": symmetric(0.05, 0.05, seed=1).model_dump()},
                                         driver={"delay_compensation": "smith"}),
        "200 ms, PI": base.with_(link={"impairment": symmetric(0.2, 0.0).model_dump()}),
    }
    print(f"load average at the start: {_load()}")
    t0 = time.perf_counter()
    drive_one(cyc, veh, base)  # the kernel compiled (or loaded from numba's cache)
    print(f"compiled loop ready in {time.perf_counter() - t0:.1f} s (numba: once per process, cached on disk)")
    times: dict[str, list[tuple[float, float, float]]] = {k: [] for k in modes}
    ref = None
    for _ in range(a.rounds):
        for name, p in modes.items():
            t0, c0 = time.perf_counter(), time.process_time()
            run = run_on_rig(cyc, veh, rig_params=p)
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            t0 = time.perf_counter()
            fast = drive_one(cyc, veh, p)
            times[name].append((wall, cpu, time.perf_counter() - t0))
            assert run.completed, (name, run.reason)
            assert all(np.array_equal(run.trace[k], fast.trace[k]) for k in run.trace), f"{name}: compiled loop differs"
            if name.startswith("baseline"):
                ref = run
            elif name == "zero impairment" and ref is not None:
                same = all(np.array_equal(ref.trace[k], run.trace[k]) for k in ref.trace)
                assert same, "the zero impairment changed the trace"
    b_wall = float(np.median([w for w, _, _ in times["baseline (unimpaired)"]]))
    b_cpu = float(np.median([c for _, c, _ in times["baseline (unimpaired)"]]))
    print(f"{'mode':28s} {'wall s':>8s} {'CPU s':>8s} {'wall/base':>10s} {'CPU/base':>9s} {'× real time':>12s} "
          f"{'compiled s':>11s} {'scalar/compiled':>16s}")
    for name, ts in times.items():
        w = float(np.median([x for x, _, _ in ts]))
        c = float(np.median([y for _, y, _ in ts]))
        f = float(np.median([z for _, _, z in ts]))
        print(f"{name:28s} {w:8.2f} {c:8.2f} {w / b_wall:10.2f} {c / b_cpu:9.2f} {1220.0 / w:12.0f} {f:11.3f} "
              f"{w / f:16.1f}")
    print("compiled loop: every trace identical to the scalar loop's, bit for bit")
    print("zero impairment: trace identical to the baseline, bit for bit")
    print(f"load average after the runs: {_load()}")
    if a.study != "none":
        from tasks.studies.link import link_study

        t0 = time.perf_counter()
        s = link_study(quick=a.study == "quick", workers=a.workers)
        print(f"study link ({a.study}): {len(s.rows)} runs, {time.perf_counter() - t0:.1f} s wall, {s.cpu_s:.1f} s CPU "
              f"(workers included) on {s.workers} worker(s); load average after: {_load()}")


if __name__ == "__main__":
    from _record import recorded  # noqa: E402  (bench/results/<bench>.json)

    with recorded(__file__):
        main()
