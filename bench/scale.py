"""Benchmark: how the cost grows with the fleet — the CMAP sample fleet replicated N times, with jitter.

Replica k of the sample fleet (48 day files, 22 vehicles) gets new vehicle ids
(``<household>_<vehicle>_r<k>``), its dates shifted by k·7 days plus a random 0–600 s, and its speeds
scaled by a random factor in [0.97, 1.03] per (replica, vehicle): every file and every drive is new to
the warehouse (its own sha256, its own content hash), so nothing dedups. Two "nights" of 1,000 files
each (replicas beyond the largest N, the same files for every N) are held back. For each N a fresh
warehouse is filled and the bench measures, each step in its own process (so ``peak RSS`` is that
step's own high-water mark, its children included):

- ``ingest``: all N·48 files in one run — wall, CPU (user + system), peak RSS;
- ``first refresh``: ``equicycle refresh`` (statistics, categories and TPMs of every drive);
- ``no-op refresh``: the same again, with nothing new: the flow's own time (what a served
  deployment against a running server pays) and the shell's (Python start and a temporary
  Prefect server included);
- ``categorise +1 day``: ingest night 1 (1,000 files), then the incremental drive statistics and the
  category memberships (``equicycle categorise``);
- ``TPM per category``: after night 1, every built-in category's TPM from its stored counts plus the
  new drives' (``TPM update``), and the urban one counted again from all its samples (``TPM rebuild``,
  not stored; checked equal);
- ``one-night refresh``: night 2's 1,000 files in the landing folder, ``equicycle refresh``;
- ``order``: one urban cycle (conditioned sampler, NLP transformation, simulated rig) on the warehouse;
- ``warehouse``: bytes on disk and files, then ``compact`` (OPTIMIZE of every table but drives).

Each is printed per N, then against the first N as a ratio, and as the growth exponent
log(t₂/t₁) / log(N₂/N₁) between consecutive sizes (1: linear, 0: flat). The acceptance targets of
issue 38 at the largest N are checked last.

Usage: ``python bench/scale.py [--sizes 50,100,500] [--quick] [--keep DIR]`` (``--n`` is an alias of
``--sizes``; ``--quick``: N = 1, 2). Generated data goes to a temporary folder (``--keep``: there).
"""

from __future__ import annotations

import argparse
import json
import math
import os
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
ORDER = ROOT / "data" / "orders" / "example-urban-nedc.json"
NIGHT_FILES = 1000
CATEGORIES = ("urban", "mixed", "highway", "short", "medium", "long")
#: the category whose TPM is also counted again from every sample (one pass over the samples each)
REBUILT = "urban"
SEED = 38


def _day(stem: str):
    from datetime import datetime

    return datetime.strptime(stem.split(".")[0], "%Y-%m-%d")


def replicate(pool: Path, replicas: range) -> dict[int, list[Path]]:
    """Write the replicas of data/sample/cmap into ``pool/<k>/<vehicle>_r<k>/<day>.csv.zst`` (jittered);
    returns replica → its files. A replica already in the pool is reused."""
    import numpy as np
    import pyarrow as pa
    import pyarrow.compute as pc
    import pyarrow.csv as pacsv

    days = sorted(p for p in (SAMPLE_DIR / "cmap").glob("*/2007-*.csv.zst"))
    tables = {}
    out: dict[int, list[Path]] = {}
    for k in replicas:
        done = pool / f"{k:04d}" / ".done"
        if done.is_file():
            out[k] = sorted((pool / f"{k:04d}").glob("*/*.csv.zst"))
            continue
        if not tables:
            for p in days:
                tab = pacsv.read_csv(p, convert_options=pacsv.ConvertOptions(column_types={"timestamp": pa.string()}))
                tables[p] = (tab, pc.strptime(tab["timestamp"], format="%Y-%m-%d %H:%M:%S", unit="s"))
        rng = np.random.default_rng([SEED, k])
        scale = {v: float(rng.uniform(0.97, 1.03)) for v in sorted({p.parent.name for p in days})}
        out[k] = []
        for p, (tab, ts) in tables.items():
            jitter_s = int(rng.integers(0, 601))
            shift = pa.scalar((k * 7 * 86400 + jitter_s) * 1_000_000, pa.duration("us"))
            stamps = pc.strftime(pc.add(ts.cast(pa.timestamp("us")), shift), format="%Y-%m-%d %H:%M:%S")
            t2 = tab.set_column(tab.schema.get_field_index("timestamp"), "timestamp", stamps)
            for col in ("speed_mph", "accel_meters_ps"):
                i = t2.schema.get_field_index(col)
                t2 = t2.set_column(i, col, pc.multiply(t2[col].cast(pa.float64()), scale[p.parent.name]))
            day_shift = pa.scalar(k * 7 * 86400 * 1_000_000, pa.duration("us"))
            day = pc.strftime(pc.add(pa.scalar(_day(p.stem), pa.timestamp("us")), day_shift), format="%Y-%m-%d").as_py()
            f = pool / f"{k:04d}" / f"{p.parent.name}_r{k:04d}" / f"{day}.csv.zst"
            f.parent.mkdir(parents=True, exist_ok=True)
            with pa.CompressedOutputStream(str(f), "zstd") as sink:
                pacsv.write_csv(t2, sink)
            out[k].append(f)
        done.write_text("")
    return out


def link_into(landing: Path, files: list[Path]) -> list[Path]:
    """Hard-link ``files`` into ``landing/cmap/<vehicle>/`` (the profiles layout); returns the links."""
    (landing / "profiles").mkdir(parents=True, exist_ok=True)
    shutil.copy(PROFILE, landing / "profiles" / "cmap.yaml")
    out = []
    for f in files:
        dst = landing / "cmap" / f.parent.name / f.name
        dst.parent.mkdir(parents=True, exist_ok=True)
        if not dst.exists():
            os.link(f, dst)
        out.append(dst)
    return out


_STEP = r"""
import json, resource, subprocess, sys, time
sys.path.insert(0, {root!r})
t0 = time.perf_counter()
{body}
me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
print(json.dumps({{"seconds": time.perf_counter() - t0, "cpu_s": me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime,
                   "peak_rss_mb": max(me.ru_maxrss, kids.ru_maxrss) / 1024, **out}}))
"""


def _step(body: str) -> dict:
    """Run ``body`` (which sets ``out``, a dict) in a fresh Python; its wall, CPU and peak RSS, and ``out``."""
    code = _STEP.format(root=str(ROOT), body=body)
    with tempfile.NamedTemporaryFile("w", suffix=".py", prefix="scale-step-", delete=False) as fh:
        fh.write(code)  # a file, not ``-c``: a 24,000-file list is longer than an argument may be
    try:
        r = subprocess.run([sys.executable, fh.name], capture_output=True, text=True, cwd=ROOT,
                           env={**os.environ, "PYTHONPATH": str(ROOT)})
    finally:
        os.unlink(fh.name)
    if r.returncode != 0:
        raise SystemExit(f"step failed:\n{r.stderr[-3000:]}")
    res = json.loads(r.stdout.strip().splitlines()[-1])
    brief = {k: v for k, v in res.items() if k != "doc"}
    print(f"  step {body.splitlines()[-1][:60]!r}: {json.dumps(brief)[:300]}", file=sys.stderr, flush=True)
    return res


def _cli(args: list[str]) -> dict:
    """``python -m equicycle ARGS --json`` as a step: its wall, CPU, peak RSS and the JSON it printed."""
    return _step(f"r = subprocess.run([sys.executable, '-m', 'equicycle', *{args!r}, '--json'], capture_output=True, "
                 f"text=True)\n"
                 f"if r.returncode != 0:\n    raise SystemExit(r.stderr[-3000:])\n"
                 f"out = {{'doc': json.loads(r.stdout)}}")


def disk(path: Path) -> tuple[int, int]:
    """(bytes, files) under ``path``."""
    n = b = 0
    for dirpath, _, names in os.walk(path):
        for name in names:
            n += 1
            b += os.stat(os.path.join(dirpath, name)).st_size
    return b, n


def bench_order(work: Path) -> Path:
    """The example urban order cut to one cycle, without the candidates' files."""
    o = json.loads(ORDER.read_text())
    o.update(order_id="scale-bench", n_cycles=1)
    o["outputs"] = {"formats": ["parquet"], "report": False, "candidates": False}
    p = work / "order.json"
    p.write_text(json.dumps(o))
    return p


def measure(n: int, work: Path, replicas: dict[int, list[Path]], nights: list[list[Path]]) -> dict:
    landing, wh = work / f"landing-{n}", str(work / f"wh-{n}")
    files = link_into(landing, [f for k in range(n) for f in replicas[k]])
    ing = _step(f"from tasks.ingest.step import ingest\n"
                f"r = ingest({[str(f) for f in files]!r}, {str(PROFILE)!r}, {wh!r}, progress=False)\n"
                f"out = {{'files': len(r.ingested) + len(r.quarantined), 'drives': len(r.drive_ids), "
                f"'samples': int(r.n_samples), 'duplicates': len(r.duplicates) + len(r.duplicate_drives)}}")
    refresh = ["refresh", "--landing", str(landing), "--warehouse", wh, "--report-dir", str(work / "refresh")]
    first = _cli(refresh)
    noop = _cli(refresh)
    assert noop["doc"]["n_new"] == 0 and not noop["doc"]["new_version"], noop["doc"]["n_new"]
    night1 = link_into(landing, nights[0])
    cat = _step(f"from tasks.ingest.step import ingest\n"
                f"from tasks.categorise import categorise_and_store, compute_drive_stats\n"
                f"from tasks.ingest.warehouse import Warehouse\n"
                f"ingest({[str(f) for f in night1]!r}, {str(PROFILE)!r}, {wh!r}, progress=False)\n"
                f"t1 = time.perf_counter()\n"
                f"wh = Warehouse({wh!r}); st = compute_drive_stats(wh, 'paper-d'); c = categorise_and_store(wh)\n"
                f"out = {{'categorise_s': time.perf_counter() - t1, 'new_stats': st.get('n_new')}}")
    tpm = _step(f"from tasks.categorise import stage_tpm, categorise\n"
                f"from tasks.markov.tpm import build_tpm_chunked\n"
                f"from tasks.categorise.tpm_store import drive_chunks\n"
                f"from tasks.ingest.warehouse import Warehouse\n"
                f"wh = Warehouse({wh!r}); out = {{'update_s': {{}}, 'rebuild_s': {{}}, 'equal': {{}}}}\n"
                f"for c in {CATEGORIES!r}:\n"
                f"    t = time.perf_counter(); s = stage_tpm(wh, c); out['update_s'][c] = time.perf_counter() - t\n"
                f"    if c != {REBUILT!r}:\n        continue\n"
                f"    t = time.perf_counter(); ids = categorise(wh, None, None, categories=[c])[c]\n"
                f"    ch = drive_chunks(wh, wh.version(), ids)\n"
                f"    full = build_tpm_chunked(ch); out['rebuild_s'][c] = time.perf_counter() - t\n"
                f"    out['equal'][c] = bool(full.equals(s.tpm))")
    link_into(landing, nights[1])
    night = _cli(refresh)
    order = _cli(["order", str(bench_order(work)), "--warehouse", wh, "--out", str(work / f"orders-{n}")])
    nbytes, nfiles = disk(Path(wh))
    comp = _cli(["warehouse", "compact", "--warehouse", wh])
    cbytes, cfiles = disk(Path(wh))
    tpms = night["doc"].get("tpms") or []
    return {"n": n, "files": ing["files"], "drives": ing["drives"], "samples": ing["samples"],
            "duplicates": ing["duplicates"], "ingest_s": ing["seconds"], "ingest_cpu_s": ing["cpu_s"],
            "ingest_rss_mb": ing["peak_rss_mb"], "first_refresh_s": first["seconds"],
            "first_refresh_rss_mb": first["peak_rss_mb"], "noop_flow_s": float(noop["doc"]["seconds"]),
            "noop_shell_s": noop["seconds"], "noop_rss_mb": noop["peak_rss_mb"],
            "categorise_day_s": cat["categorise_s"], "categorise_rss_mb": cat["peak_rss_mb"],
            "tpm_update_s": tpm["update_s"], "tpm_rebuild_s": tpm["rebuild_s"], "tpm_equal": tpm["equal"],
            "tpm_rss_mb": tpm["peak_rss_mb"], "night_flow_s": float(night["doc"]["seconds"]),
            "night_shell_s": night["seconds"], "night_rss_mb": night["peak_rss_mb"], "night_new": night["doc"]["n_new"],
            "night_tpms": {t["category"]: t["action"] for t in tpms},
            "order_s": order["seconds"], "order_rss_mb": order["peak_rss_mb"],
            "wh_bytes": nbytes, "wh_files": nfiles, "compact_s": comp["seconds"], "compact_rss_mb": comp["peak_rss_mb"],
            "wh_bytes_compacted": cbytes, "wh_files_compacted": cfiles,
            "active_files": (comp["doc"]["files_before"], comp["doc"]["files_after"])}


#: (label, row key or function of a row, unit) of the summary table
METRICS = [
    ("ingest wall", "ingest_s", "s"), ("ingest CPU", "ingest_cpu_s", "s"), ("ingest peak RSS", "ingest_rss_mb", "MB"),
    ("first refresh (shell)", "first_refresh_s", "s"), ("first refresh peak RSS", "first_refresh_rss_mb", "MB"),
    ("no-op refresh, flow", "noop_flow_s", "s"), ("no-op refresh, shell", "noop_shell_s", "s"),
    ("categorise +1 day (1,000 files)", "categorise_day_s", "s"), ("categorise peak RSS", "categorise_rss_mb", "MB"),
    ("TPM update, 6 categories", lambda r: sum(r["tpm_update_s"].values()), "s"),
    ("TPM update, urban", lambda r: r["tpm_update_s"][REBUILT], "s"),
    ("TPM rebuild, urban (all samples)", lambda r: r["tpm_rebuild_s"][REBUILT], "s"),
    ("TPM peak RSS", "tpm_rss_mb", "MB"),
    ("one-night refresh, flow", "night_flow_s", "s"), ("one-night refresh, shell", "night_shell_s", "s"),
    ("one-night refresh peak RSS", "night_rss_mb", "MB"), ("order (1 cycle)", "order_s", "s"),
    ("order peak RSS", "order_rss_mb", "MB"), ("warehouse on disk", lambda r: r["wh_bytes"] / 1e6, "MB"),
    ("warehouse files", "wh_files", ""), ("compaction", "compact_s", "s"),
    ("active table files after compaction", lambda r: r["active_files"][1], ""),
]


def _get(row: dict, key) -> float:
    return float(key(row) if callable(key) else row[key])


def summary(rows: list[dict]) -> list[str]:
    """The table: each metric per N, its ratio against the first N, the growth exponents between sizes."""
    ns = [r["n"] for r in rows]
    head = f"{'':38s}" + "".join(f"{f'N={n}':>11s}" for n in ns) + "".join(f"{f'/{ns[0]}×':>9s}" for n in ns[1:]) + \
        "".join(f"{f'exp {a}→{b}':>13s}" for a, b in zip(ns, ns[1:]))
    out = [head]
    for label, key, unit in METRICS:
        vals = [_get(r, key) for r in rows]
        cells = "".join(f"{v:11.1f}" if unit else f"{v:11.0f}" for v in vals)
        ratios = "".join(f"{v / vals[0]:9.2f}" if vals[0] else f"{'—':>9s}" for v in vals[1:])
        exps = "".join(f"{math.log(b / a) / math.log(m / n):13.2f}" if a > 0 and b > 0 else f"{'—':>13s}"
                       for a, b, n, m in zip(vals, vals[1:], ns, ns[1:]))
        out.append(f"{label + (f' [{unit}]' if unit else ''):38s}{cells}{ratios}{exps}")
    return out


def targets(rows: list[dict]) -> list[str]:
    """Issue 38's acceptance targets at the largest N (ratios against the first N)."""
    a, b = rows[0], rows[-1]
    rss = max(v for k, v in b.items() if k.endswith("_rss_mb"))
    checks = [(f"peak RSS of every step ≤ 4 GB at N={b['n']}", f"{rss:.0f} MB", rss <= 4096),
              (f"ingest ≤ 12× the N={a['n']} time ({b['n'] / a['n']:g}× the data)",
               f"{b['ingest_s'] / a['ingest_s']:.2f}×", b["ingest_s"] <= 12 * a["ingest_s"]),
              ("no-op refresh ≤ 10 s of flow", f"{b['noop_flow_s']:.1f} s", b["noop_flow_s"] <= 10),
              ("one-night refresh ≤ 2 min", f"{b['night_flow_s']:.1f} s flow, {b['night_shell_s']:.1f} s shell",
               b["night_shell_s"] <= 120),
              (f"order within 1.5× of the N={a['n']} order", f"{b['order_s'] / a['order_s']:.2f}×",
               b["order_s"] <= 1.5 * a["order_s"])]
    return [f"target {what}: {got} — {'met' if ok else 'NOT met'}" for what, got, ok in checks]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", "--n", dest="sizes", default="50,100,500", help="replica counts, comma-separated")
    ap.add_argument("--quick", action="store_true", help="N = 1, 2")
    ap.add_argument("--keep", type=Path, default=None, help="keep the landing folders and warehouses here")
    ap.add_argument("--night-files", type=int, default=NIGHT_FILES, help="files of each held-back night")
    args = ap.parse_args(argv)
    ns = [1, 2] if args.quick else sorted(int(x) for x in args.sizes.split(","))
    work = args.keep or Path(tempfile.mkdtemp(prefix="equicycle-scale-", dir=os.environ.get("TMPDIR", "/tmp")))
    work.mkdir(parents=True, exist_ok=True)
    night_files = args.night_files
    per_night = math.ceil(night_files / 48)
    t = time.perf_counter()
    replicas = replicate(work / "pool", range(max(ns) + 2 * per_night))
    extra = [f for k in range(max(ns), max(ns) + 2 * per_night) for f in replicas[k]]
    nights = [extra[:night_files], extra[night_files:2 * night_files]]
    print(f"replicated the sample fleet {max(ns) + 2 * per_night}× with jitter in {time.perf_counter() - t:.0f} s "
          f"(nights: {len(nights[0])} + {len(nights[1])} files)", flush=True)
    rows = []
    try:
        for n in ns:
            rows.append(measure(n, work, replicas, nights))
            r = rows[-1]
            print(f"N={n}: {r['files']} files, {r['drives']} drives, {r['samples']:,} samples, {r['duplicates']} "
                  f"duplicates | ingest {r['ingest_s']:.1f} s (CPU {r['ingest_cpu_s']:.1f} s, peak "
                  f"{r['ingest_rss_mb']:.0f} MB) | first refresh {r['first_refresh_s']:.1f} s | no-op refresh flow "
                  f"{r['noop_flow_s']:.1f} s, shell {r['noop_shell_s']:.1f} s | categorise +1 day "
                  f"{r['categorise_day_s']:.2f} s | TPM update/rebuild "
                  + ", ".join(f"{c} {r['tpm_update_s'][c]:.2f}" + (f"/{r['tpm_rebuild_s'][c]:.2f}"
                              f"{'' if r['tpm_equal'][c] else ' (NOT EQUAL)'}" if c in r["tpm_rebuild_s"] else "")
                              + " s" for c in CATEGORIES)
                  + f" | one night ({r['night_new']} files) flow {r['night_flow_s']:.1f} s, shell "
                  f"{r['night_shell_s']:.1f} s, TPMs {sorted(set(r['night_tpms'].values()))} | order "
                  f"{r['order_s']:.1f} s | warehouse {r['wh_bytes'] / 1e6:.0f} MB in {r['wh_files']} files; "
                  f"compaction {r['compact_s']:.1f} s: active table files {r['active_files'][0]} → "
                  f"{r['active_files'][1]}, {r['wh_bytes_compacted'] / 1e6:.0f} MB on disk (no VACUUM)", flush=True)
    finally:
        if args.keep is None:
            shutil.rmtree(work, ignore_errors=True)
    if len(rows) >= 2:
        for line in summary(rows) + targets(rows):
            print(line)
    print(json.dumps(rows), file=sys.stderr)  # every number, for a machine (the page shows the lines above)
    return 0


if __name__ == "__main__":
    from _record import recorded  # noqa: E402  (bench/results/<bench>.json)

    with recorded(__file__):
        sys.exit(main())
