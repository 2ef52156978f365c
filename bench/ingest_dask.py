"""Benchmark: ingest and TPM counting on a local Dask cluster beside one process, in the same run.

The CMAP sample fleet is replicated ``--n`` times (default 10: 480 day files, about 5,400 drives
and 2.3 million 1-Hz samples; :func:`bench.scale.replicate`). Rounds alternate, so a burst of
load on a shared machine hits both sides alike; each side's best of ``--repeat`` rounds is kept:

- ``ingest``: all files into a fresh warehouse, one process (:func:`tasks.ingest.step.ingest`)
  against the same call with ``dask=`` the running cluster (hash, read, normalise on the workers;
  staging and the one commit in the driver); the two warehouses are checked equal (drive ids,
  drives rows, samples);
- ``TPM count``: the TPM of each of urban, mixed and highway from the warehouse, one process
  (:func:`tasks.markov.tpm.build_tpm_chunked` over the drives read in chunks) against
  :func:`tasks.markov.tpm_counts.count_on_dask` (each worker reads and counts its chunk of drives,
  the driver sums); the TPMs are checked equal.

The cluster (``--workers`` single-threaded worker processes, default 2, as ``--dask local``) is
started once before the rounds and its workers import the stages' modules; both times are printed
on their own line: they are what ``--dask local`` adds to one command. The ratio is one-process time / Dask time (> 1: Dask is
faster). The load average is printed before and after.

Usage: ``python bench/ingest_dask.py [--n 10] [--repeat 2] [--workers 2] [--quick]`` (``--quick``: n = 2, one round).
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

CATEGORIES = ("urban", "mixed", "highway")


def _load() -> str:
    one, five, fifteen = os.getloadavg()
    return f"load average {one:.2f}, {five:.2f}, {fifteen:.2f} ({os.cpu_count()} cores)"


def _warm() -> None:
    """On each worker: the imports a first ingest or count task would pay."""
    import tasks.categorise.tpm_store  # noqa: F401
    import tasks.ingest.readers.csv  # noqa: F401
    import tasks.ingest.step  # noqa: F401
    import tasks.markov.tpm_counts  # noqa: F401


def _ingest_round(files: list[Path], profile: Path, work: Path, k: int, address: str | None) -> tuple[float, Path]:
    from tasks.ingest.step import ingest

    wh = work / f"wh-{'dask' if address else 'one'}-{k}"
    t = time.perf_counter()
    ingest(files, profile, wh, progress=False, dask=address)
    return time.perf_counter() - t, wh


def _same_warehouse(a: Path, b: Path) -> None:
    from tasks.ingest.warehouse import Warehouse

    wa, wb = Warehouse(a), Warehouse(b)
    drop = ["ingest_id", "ingested_at"]
    if not (wa.drives().drop_columns(drop).equals(wb.drives().drop_columns(drop))
            and wa.samples().drop_columns(["ingest_id"]).equals(wb.samples().drop_columns(["ingest_id"]))):
        raise SystemExit(f"the Dask warehouse {b} differs from the one-process warehouse {a}")


def _tpm_round(wh_path: Path, members: dict[str, list[str]], address: str) -> dict[str, tuple[float, float]]:
    """Per category: (one-process s, Dask s), after checking both TPMs are equal."""
    from tasks.categorise.tpm_store import DRIVES_PER_CHUNK, count_drives_on_dask
    from tasks.ingest.warehouse import Warehouse
    from tasks.markov.tpm import build_tpm_chunked

    wh = Warehouse(wh_path)
    dv = wh.version()
    out = {}
    for cat, ids in members.items():
        t = time.perf_counter()
        chunks = ([v for _, v in wh.iter_drive_speeds(dv, drive_ids=ids[k:k + DRIVES_PER_CHUNK])]
                  for k in range(0, len(ids), DRIVES_PER_CHUNK))
        one = build_tpm_chunked(chunks, category=cat)
        t_one = time.perf_counter() - t
        t = time.perf_counter()
        on = count_drives_on_dask(wh, dv, ids, address).to_tpm(category=cat)
        t_dask = time.perf_counter() - t
        if not one.equals(on, meta=True):
            raise SystemExit(f"the Dask TPM of {cat} differs from the one-process TPM")
        out[cat] = (t_one, t_dask)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=10, help="replicas of the sample fleet (default 10)")
    ap.add_argument("--repeat", type=int, default=2, help="rounds; each side's best is kept")
    ap.add_argument("--workers", type=int, default=2, help="Dask worker processes (one thread each)")
    ap.add_argument("--quick", action="store_true", help="n = 2, one round")
    args = ap.parse_args(argv)
    n, repeat = (2, 1) if args.quick else (args.n, args.repeat)
    import scale
    from distributed import Client, LocalCluster

    from tasks.categorise import compute_drive_stats
    from tasks.categorise.categories import categorise
    from tasks.ingest.warehouse import Warehouse

    work = Path(tempfile.mkdtemp(prefix="equicycle-ingest-dask-"))
    try:
        print(f"before: {_load()}")
        files = scale.replicate(work / "landing", n)
        print(f"fleet: {n}x the sample ({len(files)} day files)")
        t = time.perf_counter()
        cluster = LocalCluster(n_workers=args.workers, threads_per_worker=1, processes=True, dashboard_address=None)
        start_s = time.perf_counter() - t
        address = cluster.scheduler_address
        t = time.perf_counter()
        with Client(address) as client:
            client.run(_warm)
        warm_s = time.perf_counter() - t
        ingest_s: dict[str, list[float]] = {"one": [], "dask": []}
        tpm_s: dict[str, dict[str, list[float]]] = {c: {"one": [], "dask": []} for c in CATEGORIES}
        members = None
        for k in range(repeat):
            t_one, wh_one = _ingest_round(files, scale.PROFILE, work, k, None)
            t_dask, wh_dask = _ingest_round(files, scale.PROFILE, work, k, address)
            _same_warehouse(wh_one, wh_dask)
            ingest_s["one"].append(t_one)
            ingest_s["dask"].append(t_dask)
            if members is None:
                wh = Warehouse(wh_one)
                compute_drive_stats(wh, "paper-d")
                members = categorise(wh, None, wh.version(), categories=list(CATEGORIES))
            for cat, (a, b) in _tpm_round(wh_one, members, address).items():
                tpm_s[cat]["one"].append(a)
                tpm_s[cat]["dask"].append(b)
            if k < repeat - 1:
                shutil.rmtree(wh_dask)
        cluster.close()
        drives = len(Warehouse(wh_one).drives(columns=["drive_id"]))
        print(f"cluster start ({args.workers} worker processes): {start_s:.2f} s, then the workers' imports "
              f"{warm_s:.2f} s (both paid once per --dask local command, not in the rows below)")
        print(f"{'step':<34}{'one process s':>14}{'Dask s':>10}{'ratio':>8}")
        rows = [(f"ingest {len(files)} files, {drives} drives", ingest_s)] + \
               [(f"TPM count {c} ({len(members[c])} drives)", tpm_s[c]) for c in CATEGORIES]
        for name, s in rows:
            a, b = min(s["one"]), min(s["dask"])
            print(f"{name:<34}{a:>14.2f}{b:>10.2f}{a / b:>8.2f}")
        print("ratio = one-process time / Dask time (> 1: Dask faster); best of "
              f"{repeat} interleaved round(s); results checked equal")
        print(f"after: {_load()}")
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    from _record import recorded  # noqa: E402  (bench/results/<bench>.json)

    with recorded(__file__):
        raise SystemExit(main())
