"""Benchmark: how the cost grows with the fleet — the CMAP sample fleet replicated N times.

Each replica k of the sample fleet (48 day files, 22 vehicles) gets new vehicle ids
(``<household>_<vehicle>_r<k>``) and its dates shifted by k·7 days, so every file is new to the
warehouse (its own sha256). For each N (default 1, 10, 50) a fresh warehouse is filled and the
bench prints, each measured in its own process (so ``peak RSS`` is that step's own high-water mark):

- ``ingest``: all N·48 files in one run — total and per file, peak RSS;
- ``refresh, nothing new``: ``equicycle refresh`` on the same landing folder a second time (the
  first computes the drive statistics, categories and TPMs of the ingested drives), which must find
  nothing to do: the CLI's wall time (Python start and a temporary Prefect server included) and the
  flow's own time (what a served deployment against a running server pays);
- ``categorise +1 file``: ingest one new file, then the incremental drive statistics and the
  category memberships (``equicycle categorise``);
- ``TPM build``: the urban TPM of the newest dataset version.

Then the growth ratios from the middle N to the largest (ingest should grow linearly: ≤ 5.5 for 5×
the data; the others should stay bounded). Goals (issue 14): refresh with nothing new ≤ 10 s at
N = 50; peak RSS bounded.

Usage: ``python bench/scale.py [--n 1,10,50] [--quick] [--keep DIR]`` (``--quick``: N = 1, 3).
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from equicycle.paths import SAMPLE_DIR  # noqa: E402

PROFILE = SAMPLE_DIR / "profiles" / "cmap.yaml"


def replicate(landing: Path, n: int) -> list[Path]:
    """Write n replicas of data/sample/cmap under ``landing/cmap`` (profiles layout); returns the files."""
    import pyarrow as pa
    import pyarrow.compute as pc
    import pyarrow.csv as pacsv

    (landing / "profiles").mkdir(parents=True, exist_ok=True)
    shutil.copy(PROFILE, landing / "profiles" / "cmap.yaml")
    days = sorted(p for p in (SAMPLE_DIR / "cmap").glob("*/2007-*.csv.zst"))
    tables = {}
    for p in days:
        tab = pacsv.read_csv(p, convert_options=pacsv.ConvertOptions(column_types={"timestamp": pa.string()}))
        tables[p] = (tab, pc.strptime(tab["timestamp"], format="%Y-%m-%d %H:%M:%S", unit="s"))
    out = []
    for k in range(n):
        shift = pa.scalar(k * 7 * 86400 * 1_000_000, pa.duration("us"))
        for p, (tab, ts) in tables.items():
            stamps = pc.strftime(pc.add(ts.cast(pa.timestamp("us")), shift), format="%Y-%m-%d %H:%M:%S")
            t2 = tab.set_column(tab.schema.get_field_index("timestamp"), "timestamp", stamps)
            day = pc.strftime(pc.add(pa.scalar(_day(p.stem), pa.timestamp("us")), shift), format="%Y-%m-%d").as_py()
            f = landing / "cmap" / f"{p.parent.name}_r{k:03d}" / f"{day}.csv.zst"
            f.parent.mkdir(parents=True, exist_ok=True)
            with pa.CompressedOutputStream(str(f), "zstd") as sink:
                pacsv.write_csv(t2, sink)
            out.append(f)
    return out


def _day(stem: str):
    from datetime import datetime

    return datetime.strptime(stem.split(".")[0], "%Y-%m-%d")


_STEP = r"""
import json, resource, sys, time
sys.path.insert(0, {root!r})
t0 = time.perf_counter()
{body}
print(json.dumps({{"seconds": time.perf_counter() - t0, "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, **out}}))
"""


def _step(body: str) -> dict:
    code = _STEP.format(root=str(ROOT), body=body)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    if r.returncode != 0:
        raise SystemExit(f"step failed:\n{r.stderr[-3000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def measure(n: int, work: Path) -> dict:
    landing = work / f"landing-{n}"
    t = time.perf_counter()
    files = replicate(landing, n)
    extra = files.pop()  # held back: the "one new file" of the incremental step
    made = time.perf_counter() - t
    wh = str(work / f"wh-{n}")
    folders = sorted({str(f.parent) for f in files})
    ing = _step(f"from tasks.ingest.step import ingest\n"
                f"files = [p for d in {folders!r} for p in __import__('pathlib').Path(d).glob('*.csv.zst')]\n"
                f"files = [p for p in files if str(p) != {str(extra)!r}]\n"
                f"r = ingest(files, {str(PROFILE)!r}, {wh!r}, progress=False)\n"
                f"out = {{'files': len(files), 'drives': len(r.drive_ids)}}")
    extra.rename(work / "held-back.csv.zst")  # the landing folder holds exactly what was ingested
    refresh = [sys.executable, "-m", "equicycle", "refresh", "--landing", str(landing), "--warehouse", wh,
               "--report-dir", str(work / "refresh"), "--json"]
    t = time.perf_counter()  # the first refresh brings statistics, categories and TPMs up to date
    r = subprocess.run(refresh, capture_output=True, text=True, cwd=ROOT)
    first_refresh_s = time.perf_counter() - t
    if r.returncode != 0:
        raise SystemExit(f"refresh failed:\n{r.stderr[-3000:]}")
    t = time.perf_counter()  # the second has nothing at all to do
    r = subprocess.run(refresh, capture_output=True, text=True, cwd=ROOT)
    refresh_s = time.perf_counter() - t
    if r.returncode != 0:
        raise SystemExit(f"refresh failed:\n{r.stderr[-3000:]}")
    rep = json.loads(r.stdout)
    assert rep["n_new"] == 0 and not rep["new_version"], rep["n_new"]
    (work / "held-back.csv.zst").rename(extra)
    cat = _step(f"from tasks.ingest.step import ingest\n"
                f"from tasks.categorise import categorise_and_store, compute_drive_stats\n"
                f"from tasks.ingest.warehouse import Warehouse\n"
                f"ingest([{str(extra)!r}], {str(PROFILE)!r}, {wh!r}, progress=False)\n"
                f"t1 = time.perf_counter()\n"
                f"wh = Warehouse({wh!r}); st = compute_drive_stats(wh, 'paper-d'); c = categorise_and_store(wh)\n"
                f"out = {{'categorise_s': time.perf_counter() - t1, 'new_stats': st.get('n_new')}}")
    tpm = _step(f"from tasks.categorise import stage_tpm\n"
                f"from tasks.ingest.warehouse import Warehouse\n"
                f"t = stage_tpm(Warehouse({wh!r}), 'urban').tpm\n"
                f"out = {{'transitions': int(t.meta['n_transitions']), 'reused': t.meta['reused']}}")
    return {"n": n, "files": ing["files"], "drives": ing["drives"], "replicate_s": made,
            "ingest_s": ing["seconds"], "ingest_per_file_ms": 1e3 * ing["seconds"] / ing["files"],
            "ingest_rss_mb": ing["peak_rss_mb"], "refresh_nothing_new_s": refresh_s,
            "refresh_flow_s": float(rep["seconds"]), "first_refresh_s": first_refresh_s,
            "categorise_plus_one_s": cat["categorise_s"], "categorise_rss_mb": cat["peak_rss_mb"],
            "tpm_build_s": tpm["seconds"], "tpm_transitions": tpm["transitions"], "tpm_rss_mb": tpm["peak_rss_mb"]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", default="1,10,50", help="replica counts, comma-separated")
    ap.add_argument("--quick", action="store_true", help="N = 1, 3")
    ap.add_argument("--keep", type=Path, default=None, help="keep the landing folders and warehouses here")
    args = ap.parse_args(argv)
    ns = [1, 3] if args.quick else [int(x) for x in args.n.split(",")]
    work = args.keep or Path(tempfile.mkdtemp(prefix="equicycle-scale-"))
    work.mkdir(parents=True, exist_ok=True)
    rows = []
    try:
        for n in ns:
            rows.append(measure(n, work))
            r = rows[-1]
            print(f"N={n:3d}: {r['files']:5d} files, {r['drives']:6d} drives | ingest {r['ingest_s']:7.1f} s "
                  f"({r['ingest_per_file_ms']:5.1f} ms/file, peak {r['ingest_rss_mb']:6.0f} MB) | refresh, nothing "
                  f"new {r['refresh_nothing_new_s']:5.1f} s (flow {r['refresh_flow_s']:4.1f} s; the first refresh "
                  f"{r['first_refresh_s']:5.1f} s) | categorise +1 file {r['categorise_plus_one_s']:5.2f} s "
                  f"(peak {r['categorise_rss_mb']:5.0f} MB) | TPM build {r['tpm_build_s']:5.2f} s "
                  f"({r['tpm_transitions']} transitions, peak {r['tpm_rss_mb']:5.0f} MB)", flush=True)
    finally:
        if args.keep is None:
            shutil.rmtree(work, ignore_errors=True)
    if len(rows) >= 2:
        a, b = rows[-2], rows[-1]
        k = b["n"] / a["n"]
        print(f"growth N={a['n']} → N={b['n']} ({k:g}× the data): ingest {b['ingest_s'] / a['ingest_s']:.2f}× "
              f"(goal ≤ {1.1 * k:.1f}), refresh nothing new {b['refresh_nothing_new_s'] / a['refresh_nothing_new_s']:.2f}×, "
              f"categorise +1 {b['categorise_plus_one_s'] / a['categorise_plus_one_s']:.2f}×, "
              f"TPM build {b['tpm_build_s'] / a['tpm_build_s']:.2f}×, ingest peak RSS "
              f"{b['ingest_rss_mb'] / a['ingest_rss_mb']:.2f}×")
        print(f"goal refresh with nothing new ≤ 10 s at N={b['n']}: the flow {b['refresh_flow_s']:.1f} s "
              f"({'met' if b['refresh_flow_s'] <= 10 else 'NOT met'}); the CLI's wall time "
              f"{b['refresh_nothing_new_s']:.1f} s includes starting Python and a temporary Prefect server "
              f"(≈ 8–9 s here), which a served deployment against a running server does not pay")
    print(json.dumps(rows))
    return 0


if __name__ == "__main__":
    from _record import recorded  # noqa: E402  (bench/results/<bench>.json)

    with recorded(__file__):
        sys.exit(main())
