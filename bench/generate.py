"""Benchmark: conditioned generation beside rejection, on the same TPMs, in one process.

The setting of the conditioned-generation issue: the whole sample fleet ``data/sample/cmap`` ingested
with its default profile (``--fleet sample``), or the raw CMAP day files of
``../shared/data/real_world/cmap_subset`` through a minimal CSV profile (``cycle_sec`` [s],
``speed_mph``; ``--fleet raw``), categorised as in METHOD §4; preset paper-d, NEDC-1220 targets,
duration 1220 s. Printed, each row beside its baseline:

1. **whole-command wall and CPU time** (``python -m equicycle generate … --json``, start-up included;
   CPU of the command and its worker processes) and the in-process time of each, both methods side
   by side (conditioned with ``--workers`` 1 and 2, whose candidate traces are compared), with the
   machine's load average, for issue 28's requests: urban → NEDC at the paper's ψ with n = 10 and
   n = 100, at ψ = (0.01, 0.01, 0.05) with n = 10, and mixed → NEDC at the paper's ψ; each against
   its target. Then the **time per accepted candidate** in process, conditioned (``--n``
   candidates) against rejection of whole chains (``method="rejection"``, run for at most
   ``--rejection-budget`` seconds), with the ratio;
2. **realism cost**: the Hellinger distance of the speed–acceleration distribution (the report's
   bins) of plain chain draws and of conditioned candidates to the category's drives;
3. **how far the transformation moves a candidate**: RMS of v_eq − v_cand [km/h] after the NLP
   transformation to exact NEDC-1220 equivalence, at loose ψ = (0.1, 0.08, 0.3), the paper's and tight.
4. raw chain stepping: the vectorised stream against a per-step Python loop (states per second).

Usage: ``python bench/generate.py [--fleet sample|raw] [--quick] [--n 10]``
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from equicycle.errors import GenerationError  # noqa: E402
from tasks.categorise.categories import categorise  # noqa: E402
from tasks.categorise.step import stage_tpm  # noqa: E402
from tasks.ingest.step import ingest  # noqa: E402
from tasks.ingest.warehouse import Warehouse  # noqa: E402
from tasks.markov.select import targets_from  # noqa: E402
from tasks.markov.step import ChainStream, candidate_rng, compile_chain, generate_candidates  # noqa: E402
from tasks.report.figures import cycles_sa_points, hellinger, sa_histogram  # noqa: E402
from tasks.transform import transform  # noqa: E402
from tasks.vehicle import KMH, PRESETS  # noqa: E402

RAW = ROOT.parent / "shared" / "data" / "real_world" / "cmap_subset"
PAPER, TIGHT, LOOSE = (0.06, 0.04, 0.24), (0.01, 0.01, 0.05), (0.1, 0.08, 0.3)
RAW_PROFILE = {"name": "cmap-raw-minimal", "format": "csv", "exclude": ["trips.csv*"],
               "speed": {"time_column": "cycle_sec", "time_unit": "s", "speed_column": "speed_mph",
                         "speed_unit": "mph"}}


def build_warehouse(fleet: str, root: Path) -> Warehouse:
    if fleet == "sample":
        ingest([ROOT / "data" / "sample" / "cmap"], ROOT / "data" / "sample" / "profiles" / "cmap.yaml", str(root),
               progress=False)
    else:
        if not RAW.is_dir():
            sys.exit(f"raw CMAP day files not found at {RAW}")
        ingest([RAW], RAW_PROFILE, str(root), progress=False)
    return Warehouse(str(root))


def baseline_loop(ch, seed: int, ks: range, n_min: int, cap: int) -> int:
    """Per-step Python loop over the same masked chain; returns the number of states generated."""
    probs = ch.probs()
    rows = {}
    total = 0
    for k in ks:
        rng = candidate_rng(seed, k)
        s = ch.start
        n = 1
        while True:
            if s not in rows:
                lo, hi = ch.indptr[s], ch.indptr[s + 1]
                rows[s] = (ch.indices[lo:hi], np.cumsum(probs[lo:hi]))
            nxt, cum = rows[s]
            s = int(nxt[min(int(np.searchsorted(cum, rng.random(), side="right")), nxt.size - 1)])
            n += 1
            if (n >= n_min and ch.standstill[s]) or n >= cap:
                break
        total += n - 1
    return total


def whole_command(wh_root: Path, cat: str, psi, n: int, seed: int, method: str, workers: int = 1,
                  budget_s: float | None = None) -> tuple[float, float, dict | None, str]:
    """``python -m equicycle generate … --json`` (start-up and imports included): wall time [s], CPU time of the
    command and its worker processes [s], its JSON, and a digest of the candidate traces it wrote."""
    import hashlib
    import json
    import os
    import resource
    import subprocess

    import pyarrow.parquet as pq

    with tempfile.TemporaryDirectory(prefix="equicycle-bench-out-") as out:
        cmd = [sys.executable, "-m", "equicycle", "generate", "--warehouse", str(wh_root), "--category", cat,
               "--target", "nedc-1220", "--psi", ",".join(f"{p:g}" for p in psi), "--n", str(n), "--seed", str(seed),
               "--method", method, "--workers", str(workers), "--out", out, "--json"]
        if budget_s is not None:
            cmd += ["--time-budget", f"{budget_s:g}"]
        env = dict(os.environ, PYTHONPATH=str(ROOT))
        r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        t = time.perf_counter()
        r = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=out)
        wall = time.perf_counter() - t
        r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
        h = hashlib.sha256()
        for f in sorted(Path(out).glob("*.parquet")):
            h.update(f.name.encode())
            h.update(pq.read_table(f).column("speed_mps").to_numpy().tobytes())
    try:
        return wall, cpu, (json.loads(r.stdout) if r.returncode == 0 else None), h.hexdigest()[:12]
    except json.JSONDecodeError:
        return wall, cpu, None, h.hexdigest()[:12]


def per_candidate(tpm, tg, veh, psi, n: int, seed: int, budget_s: float) -> dict:
    """Conditioned (n candidates) and rejection (≤ budget) on the same TPM: seconds per accepted candidate."""
    t = time.perf_counter()
    cond = generate_candidates(tpm, tg, veh, psi=psi, duration_s=1220, n=n, seed=seed)
    cond_s = time.perf_counter() - t
    t = time.perf_counter()
    try:
        rej = generate_candidates(tpm, tg, veh, psi=psi, duration_s=1220, n=n, seed=seed, method="rejection",
                                  max_tries=2_000_000, time_budget_s=budget_s, partial_ok=True)
    except GenerationError as exc:   # nothing at all within the budget
        rej = exc.context.get("tried", 0)
    rej_s = time.perf_counter() - t
    return {"cond": cond, "cond_s": cond_s, "rej": rej, "rej_s": rej_s}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--fleet", choices=("sample", "raw"), default="sample")
    ap.add_argument("--n", type=int, default=10, help="candidates per request")
    ap.add_argument("--quick", action="store_true", help="shorter rejection budget, fewer transformations")
    ap.add_argument("--rejection-budget", type=float, default=None, help="seconds of rejection per request")
    args = ap.parse_args()
    budget = args.rejection_budget or (20.0 if args.quick else 60.0)
    veh = PRESETS["paper-d"]
    tg = targets_from("nedc-1220", veh)

    with tempfile.TemporaryDirectory(prefix="equicycle-bench-") as tmp:
        t0 = time.perf_counter()
        wh = build_warehouse(args.fleet, Path(tmp) / "wh")
        cats = categorise(wh, categories=["urban", "mixed"])
        tpms = {c: stage_tpm(wh, c).tpm for c in ("urban", "mixed")}
        print(f"fleet {args.fleet}: {wh.drives(columns=['drive_id']).num_rows} drives; urban {len(cats['urban'])} "
              f"drives, mixed {len(cats['mixed'])} drives; warehouse + TPMs in {time.perf_counter() - t0:.1f} s")

        # 1. whole commands, then time per accepted candidate ----------------------------------
        import os

        def load() -> str:
            la = os.getloadavg()
            return f"load {la[0]:.1f}/{la[1]:.1f}/{la[2]:.1f}"

        print(f"\n1. whole command `equicycle generate … --json` (NEDC-1220, paper-d, 1220 s), wall and CPU "
              f"(the command and its workers); machine: {os.cpu_count()} CPUs, {load()} (1/5/15 min) at the start")
        # issue 28's targets for the whole command's wall time [s]
        requests = (("urban, paper ψ, n = 10", "urban", PAPER, args.n, 5.0),
                    ("urban, paper ψ, n = 100", "urban", PAPER, 10 * args.n, 30.0),
                    ("urban, ψ 0.01/0.01/0.05, n = 10", "urban", TIGHT, args.n, 30.0),
                    ("mixed, paper ψ, n = 10", "mixed", PAPER, args.n, None))
        for label, cat, psi, n, goal in requests:
            rows = {}
            for method, workers in (("conditioned", 1), ("conditioned", 2), ("rejection", 1)):
                wall, cpu, doc, digest = whole_command(Path(tmp) / "wh", cat, psi, n, 1, method, workers,
                                                       None if method == "conditioned" else budget)
                rows[(method, workers)] = (wall, doc, digest)
                st = (doc or {}).get("sampler") or {}
                got = "failed/partial (budget)" if doc is None else f"{doc['accepted']} candidates"
                path = f", path {st.get('path') or 'rejection'}" if doc is not None else ""
                print(f"   {label:<32} {method:<11} --workers {workers}: {wall:6.2f} s wall, {cpu:6.2f} CPU-s, {got}"
                      f"{path} (in-process {'-' if doc is None else format(doc['seconds'], '.2f')} s; {load()})")
            w1, d1, h1 = rows[("conditioned", 1)]
            w2, d2, h2 = rows[("conditioned", 2)]
            wr, dr, _ = rows[("rejection", 1)]
            same = "same traces" if h1 == h2 else "DIFFERENT traces"
            print(f"      --workers 2 vs 1: {same}, wall ratio {w1 / w2:.2f}x")
            if goal is not None:
                print(f"      goal (issue 28): ≤ {goal:g} s wall: {'met' if w1 <= goal else 'MISSED'} ({w1:.2f} s)")
            else:
                ratio = f"{wr / w1:.2f}x" if dr is not None else "rejection did not finish"
                print(f"      goal (issue 28): no slower than rejection: rejection / conditioned wall = {ratio}")

        print(f"\n   in process: time per accepted candidate, conditioned (n = {args.n}) against rejection of whole "
              f"chains (≤ {budget:g} s)")
        print(f"   {'request':<28} {'conditioned':>26} {'rejection':>34} {'ratio':>8}")
        results = {}
        for label, cat, psi in (("urban, paper ψ", "urban", PAPER), ("urban, ψ 0.01/0.01/0.05", "urban", TIGHT),
                                ("mixed, paper ψ", "mixed", PAPER)):
            r = per_candidate(tpms[cat], tg, veh, psi, args.n, 1, budget)
            results[label] = r
            c, rej = r["cond"], r["rej"]
            st = c.meta["sampler"].to_dict()
            c_per = r["cond_s"] / c.accepted
            ctext = f"{c.accepted} in {r['cond_s']:6.2f} s = {c_per:6.3f} s"
            if not isinstance(rej, int) and rej.accepted:
                r_per = r["rej_s"] / rej.accepted
                rtext = f"{rej.accepted} in {r['rej_s']:6.1f} s = {r_per:7.2f} s ({rej.tried} chains)"
                ratio = f"{r_per / c_per:7.1f}x"
            else:
                rtext = f"0 in {r['rej_s']:6.1f} s ({rej} chains)"
                ratio = f"> {r['rej_s'] / c_per:5.0f}x"
            print(f"   in-process {label:<17} {ctext:>26} {rtext:>34} {ratio:>8}")
            if st.get("path") == "rejection":
                print(f"      conditioned: the probe ({st['probe']['accepted']} of {st['probe']['chains']} plain chains "
                      "inside) chose plain rejection")
            else:
                print(f"      conditioned: {st['by_rejection']} by excursion rejection, {st['by_mcmc']} by MCMC, "
                      f"{st['runs']} runs, {st['trials']} trials, {st['proposals']} proposals, "
                      f"{st['pool_excursions']} fresh excursions ({st['pool_samples']} samples); walk "
                      f"{st['walk_seconds']:.2f} s, rejection {st['rejection_seconds']:.2f} s, MCMC "
                      f"{st['mcmc_seconds']:.2f} s; {100 * st['identical_run_share']:.1f} % of the candidates share "
                      "a ≥ 60 s run")

        # 2. realism ----------------------------------------------------------------------------
        print("\n2. realism: Hellinger distance of the speed–acceleration distribution to the category's drives")
        for cat in ("urban", "mixed"):
            drives = [sp for _, sp in wh.iter_drive_speeds(None, drive_ids=cats[cat])]
            h_cat = sa_histogram(*cycles_sa_points(drives))
            key = f"{cat}, paper ψ"
            conds = results[key]["cond"].candidates
            m = len(conds)
            plain = generate_candidates(tpms[cat], tg, veh, psi=1e9, duration_s=1220, n=20 * m, seed=3,
                                        method="rejection").candidates

            def dist(cands) -> float:
                return hellinger(h_cat, sa_histogram(*cycles_sa_points([c.cycle.speed_mps for c in cands])))

            d_plain = [dist(plain[i:i + m]) for i in range(0, len(plain), m)]
            print(f"   {cat:<6}: plain chain draws {np.mean(d_plain):.3f} ± {np.std(d_plain):.3f} (20 sets of {m} "
                  f"cycles), conditioned on NEDC at the paper's ψ {dist(conds):.3f} ({m} cycles)")

        # 3. how far the transformation moves the candidates --------------------------------------
        n_tr = 3 if args.quick else 5
        print(f"\n3. RMS of v_eq − v_cand after the NLP transformation to exact NEDC-1220 equivalence "
              f"(urban, {n_tr} candidates each)")
        target = {"alpha": tg.alpha, "beta": tg.beta, "gamma": tg.gamma}
        for label, psi in (("loose 0.1/0.08/0.3", LOOSE), ("paper 0.06/0.04/0.24", PAPER),
                           ("tight 0.01/0.01/0.05", TIGHT)):
            res = generate_candidates(tpms["urban"], tg, veh, psi=psi, duration_s=1220, n=n_tr, seed=11)
            rms, solve = [], []
            for c in res.candidates:
                tr = transform(c.cycle, target, veh)
                rms.append(float(np.sqrt(np.mean((tr.cycle.speed_mps - c.cycle.speed_mps) ** 2))) / KMH)
                solve.append(tr.solve_s)
            print(f"   {label:<22}: RMS {np.mean(rms):5.2f} km/h (min {min(rms):.2f}, max {max(rms):.2f}); "
                  f"IPOPT {np.mean(solve):.2f} s each")

        # 4. raw chain stepping -----------------------------------------------------------------
        ch = compile_chain(tpms["urban"], vehicle=veh)
        n_vec, n_base = (2000, 20) if args.quick else (8000, 60)
        stream = ChainStream(ch, 1, 0, n_vec, 1220, 3660)
        t = time.perf_counter()
        sum(1 for _ in stream)
        vec = stream.states_generated / (time.perf_counter() - t)
        t = time.perf_counter()
        states = baseline_loop(ch, 1, range(n_base), 1220, 3660)
        base = states / (time.perf_counter() - t)
        print(f"\n4. chain stepping (urban): vectorised {vec / 1e6:.2f} M states/s, per-step loop "
              f"{base / 1e6:.3f} M states/s, ratio {vec / base:.1f}x")


if __name__ == "__main__":
    from _record import recorded  # noqa: E402  (bench/results/<bench>.json)

    with recorded(__file__):
        main()
