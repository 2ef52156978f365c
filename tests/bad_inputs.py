"""The bad-input corpus: files and command lines a new user (or a broken logger) produces, each
with the outcome it must get.

``python tests/bad_inputs.py OUT_DIR`` writes every case's files under ``OUT_DIR/<case id>/`` and
prints the command lines; ``tests/test_bad_inputs.py`` runs each case through the CLI and checks
its exit code, the message that names the problem, what was quarantined or flagged, and that the
warehouse's earlier version is untouched.

Classes (``Case.cls``): ``implausible`` (wrong time unit, impossible speed, clock reset, negative
speed, tiny drives, absurd time stamps), ``truncated`` (CSV, candump, ASC, TRC cut off),
``garbage`` (empty, binary, header only), ``paths`` (not a warehouse, nothing to ingest),
``cycle`` (cycle files the measures/transform/rig/plot commands refuse), ``target`` (targets and
numeric options out of range), ``vehicle`` (vehicle files with wrong values), ``order`` (orders
refused before any work).
"""

from __future__ import annotations

import json
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CAN_SAMPLE = ROOT / "data" / "sample" / "can"
CAN_LOG = CAN_SAMPLE / "cmap_4033363_3_2007-08-22_prius"

#: a warehouse marker in argv, replaced by the case's (copied) warehouse
WH = "{warehouse}"


@dataclass
class Case:
    """One bad input.

    argv : the CLI arguments (``WH`` stands for the warehouse); built by ``make(folder)``, which
        writes the case's files into ``folder``.
    exit : the exit code it must get. match : a regex the output (stdout + stderr) must contain.
    quarantined : regex one quarantine reason of this run must match (None: no quarantine expected).
    drives : how many drives this run must store (None: not checked).
    check : a further check of the stored drives' quality records (list of dicts), or None.
    ingest : the case writes to the warehouse (so it runs on a copy and the copy's version 0 is compared).
    """

    id: str
    cls: str
    make: Callable[[Path], list[str]]
    exit: int
    match: str
    quarantined: str | None = None
    drives: int | None = None
    check: Callable[[list[dict[str, Any]]], bool] | None = None
    ingest: bool = False
    tags: dict[str, Any] = field(default_factory=dict)


# --------------------------------------------------------------------------- file makers
def trip_kmh(n: int = 300, peak: float = 45.0, period: int = 100) -> np.ndarray:
    """A plausible urban speed trace [km/h]: smooth stop-and-go waves from and to standstill."""
    k = np.arange(n)
    return peak * (1 - np.cos(2 * np.pi * k / period)) / 2


def write_csv(path: Path, t: np.ndarray, v: np.ndarray, header: str = "t,v", newline: bool = True) -> Path:
    rows = [header] + [f"{a!r},{b!r}" for a, b in zip(np.asarray(t, float).tolist(), np.asarray(v, float).tolist())]
    path.write_text("\n".join(rows) + ("\n" if newline else ""))
    return path


def write_profile(folder: Path, limits: dict | None = None, speed: dict | None = None,
                  segmentation: dict | None = None) -> Path:
    prof: dict[str, Any] = {"format": "csv", "speed": {"time_column": "t", "time_unit": "s", "speed_column": "v",
                                                       "speed_unit": "kmh", **(speed or {})}}
    if limits:
        prof["limits"] = limits
    if segmentation:
        prof["segmentation"] = segmentation
    p = folder / "profile.json"
    p.write_text(json.dumps(prof))
    return p


def csv_ingest(t: np.ndarray, v: np.ndarray, limits: dict | None = None, speed: dict | None = None,
               newline: bool = True, keep_last: int | None = None) -> Callable[[Path], list[str]]:
    """An ingest of a CSV of (t, v); ``keep_last``: cut the file after that many characters of its last row."""
    def make(folder: Path) -> list[str]:
        f = write_csv(folder / "trace.csv", t, v, newline=newline)
        if keep_last is not None:
            body = f.read_bytes()
            start = body.rstrip(b"\n").rfind(b"\n") + 1
            f.write_bytes(body[:start + keep_last])
        return ["ingest", str(f), "--profile", str(write_profile(folder, limits, speed)), "--warehouse", WH]
    return make


def can_ingest(suffix: str, edit: Callable[[bytes], bytes], allow_truncated: bool = False) -> Callable[[Path], list[str]]:
    def make(folder: Path) -> list[str]:
        f = folder / f"log{suffix}"
        f.write_bytes(edit(CAN_LOG.with_suffix(suffix).read_bytes()))
        prof = {"format": "can", "speed": {"dbc": str(CAN_SAMPLE / "opendbc_toyota_prius_2010_pt.dbc"),
                                           "message": "SPEED", "signal": "SPEED",
                                           "allow_truncated": allow_truncated}}
        p = folder / "profile.json"
        p.write_text(json.dumps(prof))
        return ["ingest", str(f), "--profile", str(p), "--warehouse", WH]
    return make


def raw_file(name: str, content: bytes, profile: dict | None = None) -> Callable[[Path], list[str]]:
    def make(folder: Path) -> list[str]:
        f = folder / name
        f.write_bytes(content)
        p = folder / "profile.json"
        p.write_text(json.dumps(profile or {"format": "csv", "speed": {"time_column": "t", "time_unit": "s",
                                                                       "speed_column": "v", "speed_unit": "kmh"}}))
        return ["ingest", str(f), "--profile", str(p), "--warehouse", WH]
    return make


def cycle_file(name: str, text: str) -> Callable[[Path], Path]:
    def make(folder: Path) -> Path:
        f = folder / name
        f.write_text(text)
        return f
    return make


def _quality(pred: Callable[[dict], bool]) -> Callable[[list[dict]], bool]:
    return lambda drives: bool(drives) and all(pred(d) for d in drives)


# --------------------------------------------------------------------------- the cases
def _implausible() -> list[Case]:
    v = trip_kmh()
    t = np.arange(v.size, dtype=float)
    out: list[Case] = []
    for rate in (1, 2, 5, 10):  # time in ms read as s: every step is 1000/rate "s"
        tt = np.arange(v.size) * 1000.0 / rate
        out.append(Case(f"time-in-ms-at-{rate}hz", "implausible", csv_ingest(tt, v), 2, r"nothing was stored",
                        quarantined=r"median sample period .* outside .*is the time in ms", drives=0, ingest=True))
    for rate in (1, 10):
        tt = np.arange(v.size) * 1e6 / rate
        out.append(Case(f"time-in-us-at-{rate}hz", "implausible", csv_ingest(tt, v), 2, r"nothing was stored",
                        quarantined=r"outside .*is the time in us", drives=0, ingest=True))
    for top in (260, 300, 500, 900, 2000):
        vv = v.copy()
        vv[140:160] = top
        out.append(Case(f"speed-{top}-kmh", "implausible", csv_ingest(t, vv), 2, r"nothing was stored",
                        quarantined=rf"speed up to {top:.1f} km/h .*above the limit 252\.0 km/h", drives=0,
                        ingest=True))
    for top in (300, 900, 5000):  # a good drive, then (after a gap) an impossible one: the good one goes in
        tt = np.r_[t, t + 400.0]
        vv = np.r_[v, np.where(trip_kmh() > 40, top, trip_kmh())]
        out.append(Case(f"good-then-{top}-kmh", "implausible", csv_ingest(tt, vv), 0, r"quarantined: 1",
                        quarantined=r"ImplausibleDrive|above the limit", drives=1, ingest=True))
    for top in (300, 900, 2000):  # the profile keeps implausible drives with flags
        vv = v.copy()
        vv[140:160] = top
        out.append(Case(f"speed-{top}-kmh-flagged", "implausible", csv_ingest(t, vv, limits={"on_violation": "flag"}),
                        0, r"kept 1 implausible drives with quality flags", quarantined=None, drives=1,
                        check=_quality(lambda q: any("above the limit" in x for x in q.get("violations", []))),
                        ingest=True))
    for back in (60, 100, 30, 119):  # clock reset: 0…119 s, then from 120 − back on
        tt = np.r_[np.arange(120.0), np.arange(120.0) + 120 - back]
        vv = np.r_[trip_kmh(120, period=120), trip_kmh(120, period=120)]
        out.append(Case(f"clock-reset-back-{back}s", "implausible", csv_ingest(tt, vv), 0, r"clock reset",
                        drives=2, check=_quality(lambda q: q["implausible_accel"] == 0), ingest=True))
    for neg in (-40, -10, -100):
        vv = v.copy()
        vv[150:170] = neg
        out.append(Case(f"negative-speed-{-neg}-kmh", "implausible", csv_ingest(t, vv), 2, r"nothing was stored",
                        quarantined=r"samples of negative speed .*signed_speed", drives=0, ingest=True))
        out.append(Case(f"negative-speed-{-neg}-kmh-signed", "implausible",
                        csv_ingest(t, vv, limits={"signed_speed": True}), 0, r"took \|v\| of 20 negative",
                        drives=1, check=_quality(lambda q: q["negative_samples"] == 20), ingest=True))
    for n in (1, 2):
        out.append(Case(f"only-{n}-sample-drive", "implausible", csv_ingest(np.arange(float(n)), np.full(n, 30.0)), 2,
                        r"nothing was stored", drives=0, ingest=True))
    for unit, f in (("ms", 1e3), ("us", 1e6), ("ns", 1e9)):  # epoch time in ms/us/ns read as s
        tt = (1.7e9 + t) * f
        out.append(Case(f"epoch-time-in-{unit}", "implausible", csv_ingest(tt, v), 2, r"nothing was stored",
                        quarantined=rf"time stamps are beyond .*is the time in ms, us or ns since the epoch|"
                                    rf"is the time in {unit}", drives=0, ingest=True))
    for noise in (0.05, 0.2, 0.45):  # sensor noise around standstill is not reversing
        vv = v.copy()
        vv[:10] = -noise * 3.6
        out.append(Case(f"negative-noise-{noise}-mps-at-standstill", "implausible", csv_ingest(t, vv), 0,
                        r"ingested 1 files → 1 drives", drives=1, ingest=True))
    out.append(Case("newest-first-export", "implausible", csv_ingest(t[::-1], v[::-1]), 0,
                    r"run backwards .*reversed them", drives=1, ingest=True))
    tt = t.copy()
    tt[150] = 40.0  # one sample arriving late is sorted in, not a clock reset
    out.append(Case("one-late-sample-is-not-a-clock-reset", "implausible", csv_ingest(tt, v), 0,
                    r"sorted 1 out-of-order time stamps", drives=1, ingest=True))
    tt = np.r_[t, 1000.0]
    out.append(Case("good-drive-and-a-1-sample-blip", "implausible", csv_ingest(tt, np.r_[v, 30.0]), 0,
                    r"dropped 1 drives shorter than min_drive_s", drives=1, ingest=True))
    for far in (1e300, 1e15, -1e20):
        tt = np.r_[t, far]
        out.append(Case(f"time-stamp-{far:g}", "implausible", csv_ingest(tt, np.r_[v, 20.0]), 0,
                        r"implausible time stamps", drives=1, ingest=True))
    return out


def _truncated() -> list[Case]:
    v = trip_kmh()
    t = np.arange(v.size, dtype=float)
    out: list[Case] = []
    for keep in (1, 3, 5):  # cut inside the last row's first field: fewer fields than the header
        out.append(Case(f"csv-cut-after-{keep}-chars-of-the-last-row", "truncated",
                        csv_ingest(t, v, newline=False, keep_last=keep), 2, r"nothing was stored",
                        quarantined=r"ends inside a row .*allow_truncated", drives=0, ingest=True))
    for keep in (2, 4):
        out.append(Case(f"csv-cut-after-{keep}-chars-allowed", "truncated",
                        csv_ingest(t, v, speed={"allow_truncated": True}, newline=False, keep_last=keep), 0,
                        r"dropped the partial last row", drives=1, ingest=True))
    for cut in (3, 6, 12, 20, 40):
        out.append(Case(f"candump-cut-{cut}-bytes", "truncated", can_ingest(".log", lambda b, c=cut: b[:-c]), 2,
                        r"nothing was stored", quarantined=r"ends inside its last record|could not read record",
                        drives=0, ingest=True))
    out.append(Case("candump-cut-allowed", "truncated", can_ingest(".log", lambda b: b[:-6], True), 0,
                    r"truncated file", drives=None, ingest=True))
    out.append(Case("asc-without-end-triggerblock", "truncated",
                    can_ingest(".asc", lambda b: b.replace(b"End TriggerBlock", b"")), 2, r"nothing was stored",
                    quarantined=r"no closing 'End TriggerBlock'", drives=0, ingest=True))
    out.append(Case("asc-cut-mid-line", "truncated", can_ingest(".asc", lambda b: b[:len(b) // 2]), 2,
                    r"nothing was stored", quarantined=r"truncated", drives=0, ingest=True))
    out.append(Case("asc-cut-allowed", "truncated", can_ingest(".asc", lambda b: b[:len(b) // 2], True), 0,
                    r"truncated file", ingest=True))
    out.append(Case("trc-cut-mid-record", "truncated", can_ingest(".trc", lambda b: b[:-12]), 2,
                    r"nothing was stored", quarantined=r"truncated|cut off", drives=0, ingest=True))
    out.append(Case("blf-cut-in-half", "truncated", can_ingest(".blf", lambda b: b[:len(b) // 2]), 2,
                    r"nothing was stored", quarantined=r"truncated", drives=0, ingest=True))
    return out


def _garbage() -> list[Case]:
    return [
        Case("csv-empty", "garbage", raw_file("e.csv", b""), 2, r"nothing was stored", quarantined=r"zero-length",
             drives=0, ingest=True),
        Case("csv-binary", "garbage", raw_file("b.csv", b"\x00\x01garbage\xff" * 40), 2, r"nothing was stored",
             quarantined=r"NUL bytes", drives=0, ingest=True),
        Case("csv-header-only", "garbage", raw_file("h.csv", b"t,v\n"), 2, r"nothing was stored",
             quarantined=r"no data rows", drives=0, ingest=True),
        Case("csv-nan-speeds", "garbage", raw_file("n.csv", b"t,v\n0,nan\n1,nan\n2,nan\n"), 2, r"nothing was stored",
             quarantined=r"no row has both", drives=0, ingest=True),
        Case("csv-wrong-columns", "garbage", raw_file("w.csv", b"time,speed\n0,1\n1,2\n"), 2, r"nothing was stored",
             quarantined=r"not a column of this file", drives=0, ingest=True),
        Case("candump-text-garbage", "garbage",
             raw_file("g.log", b"hello world\nthis is not candump\n",
                      {"format": "can", "speed": {"dbc": str(CAN_SAMPLE / "opendbc_toyota_prius_2010_pt.dbc"),
                                                  "message": "SPEED", "signal": "SPEED"}}), 2,
             r"nothing was stored", quarantined=r"could not read|no frame|cannot read", drives=0, ingest=True),
    ]


def _paths() -> list[Case]:
    def empty_folder(folder: Path) -> list[str]:
        (folder / "landing").mkdir()
        (folder / "landing" / "README.md").write_text("not a log")
        return ["ingest", str(folder / "landing"), "--profile", str(write_profile(folder)), "--warehouse", WH]

    def into_file(nested: bool) -> Callable[[Path], list[str]]:
        def make(folder: Path) -> list[str]:
            f = write_csv(folder / "t.csv", np.arange(300.0), trip_kmh())
            target = folder / "plain.txt"
            target.write_text("x")
            return ["ingest", str(f), "--profile", str(write_profile(folder)), "--warehouse",
                    str(target / "wh" if nested else target)]
        return make

    out = [Case("ingest-folder-without-logs", "paths", empty_folder, 2, r"no log files found .*nothing was ingested"),
           Case("ingest-into-a-regular-file", "paths", into_file(False), 2, r"is a regular file, not a folder"),
           Case("ingest-below-a-regular-file", "paths", into_file(True), 2, r"is a regular file, not a folder")]
    for cmd in (["drives", "list"], ["warehouse", "versions"], ["warehouse", "cleanup"],
                ["drives", "export", "x-0000", "--out", "{folder}/x.parquet"]):
        for kind, match in (("missing", r"no such folder"), ("file", r"is a regular file, not a warehouse"),
                            ("empty", r"not an equicycle warehouse: it has no drives table")):
            def make(folder: Path, cmd=cmd, kind=kind) -> list[str]:
                wh = folder / "wh"
                if kind == "file":
                    wh.write_text("x")
                elif kind == "empty":
                    wh.mkdir()
                return [c.replace("{folder}", str(folder)) for c in cmd] + ["--warehouse", str(wh)]
            out.append(Case(f"{'-'.join(cmd[:2])}-on-{kind}-path", "paths", make, 2, match))
    out.append(Case("drives-list-version-minus-1", "paths", lambda f: ["drives", "list", "--version", "-1",
                                                                       "--warehouse", WH], 2, r"whole numbers ≥ 0"))
    out.append(Case("drives-list-version-999", "paths", lambda f: ["drives", "list", "--version", "999",
                                                                   "--warehouse", WH], 2, r"version 999"))
    return out


CYCLE_PROBLEMS: dict[str, tuple[str, str, str]] = {  # name → (file name, content, message regex)
    "one-sample": ("c.csv", "t_s,speed_mps\n0,0\n", r"at least 2 samples, this one has 1"),
    "no-time-column": ("c.csv", "speed_mps\n0\n1\n2\n1\n0\n", r"no time column 't_s'.*--dt"),
    "non-uniform-steps": ("c.csv", "t_s,speed_mps\n0,0\n1,1\n2,2\n4,4\n5,0\n", r"not uniform.*--resample"),
    "conflicting-speed-columns": ("c.csv", "t_s,speed_mps,speed_kmh\n0,0,0\n1,10,10\n2,0,0\n",
                                  r"speed columns 'speed_mps' and 'speed_kmh' disagree"),
    "negative-speed": ("c.csv", "t_s,speed_mps\n0,0\n1,-3\n2,0\n", r"negative speed"),
    "nan-speed": ("c.csv", "t_s,speed_mps\n0,0\n1,nan\n2,0\n", r"NaN"),
    "empty": ("c.csv", "t_s,speed_mps\n", r"empty"),
    "non-numeric": ("c.csv", "t_s,speed_mps\n0,0\n1,fast\n2,0\n", r"holds 'fast'|not a number|cannot read"),
    "time-backwards": ("c.csv", "t_s,speed_mps\n0,0\n2,1\n1,2\n3,0\n", r"not strictly increasing"),
    "unknown-suffix": ("c.xlsx", "t_s,speed_mps\n0,0\n", r"unknown cycle file type"),
}


def _cycle_cmd(cmd: str, f: Path, folder: Path, extra: tuple[str, ...] = ()) -> list[str]:
    if cmd == "measures":
        return ["measures", str(f), *extra]
    if cmd == "transform":
        return ["transform", str(f), "--target", "nedc-1220", "--out", str(folder / "eq.parquet"), *extra]
    if cmd == "rig":
        return ["rig", "run", str(f), "--no-store", "--out", str(folder / "rig"), *extra]
    return ["cycles", "plot", str(f), "--out", str(folder / "p.png"), *extra]


def _cycles() -> list[Case]:
    out: list[Case] = []
    for cmd in ("measures", "transform", "rig", "plot"):
        for prob, (name, text, match) in CYCLE_PROBLEMS.items():
            def make(folder: Path, cmd=cmd, name=name, text=text) -> list[str]:
                return _cycle_cmd(cmd, cycle_file(name, text)(folder), folder)
            out.append(Case(f"{cmd}-{prob}", "cycle", make, 2, match))
        fast = "t_s,speed_mps\n" + "".join(f"{k},{min(k * 25.0, 250.0)}\n" for k in range(30)) + "30,0\n"

        def make_fast(folder: Path, cmd=cmd, strict=False) -> list[str]:
            return _cycle_cmd(cmd, cycle_file("fast.csv", fast)(folder), folder, ("--strict",) if strict else ())
        out.append(Case(f"{cmd}-900-kmh-strict", "cycle", lambda f, m=make_fast: m(f, strict=True), 2,
                        r"speeds up to 900\.0 km/h, above the plausible 252 km/h.*--strict"))
    out.append(Case("measures-900-kmh-warns", "cycle",
                    lambda f: _cycle_cmd("measures", cycle_file("fast.csv", "t_s,speed_mps\n0,0\n1,250\n2,0\n")(f), f),
                    0, r"warning: .*above the plausible 252 km/h"))
    out.append(Case("measures-no-time-column-with-dt", "cycle",
                    lambda f: _cycle_cmd("measures", cycle_file("c.csv", "speed_mps\n0\n1\n2\n1\n0\n")(f), f,
                                         ("--dt", "1")), 0, r"alpha"))
    out.append(Case("measures-non-uniform-with-resample", "cycle",
                    lambda f: _cycle_cmd("measures", cycle_file("c.csv", CYCLE_PROBLEMS["non-uniform-steps"][1])(f), f,
                                         ("--resample",)), 0, r"resampled onto its median step"))
    out.append(Case("measures-dt-zero", "cycle",
                    lambda f: _cycle_cmd("measures", cycle_file("c.csv", "speed_mps\n0\n1\n0\n")(f), f, ("--dt", "0")),
                    2, r"--dt .*positive"))
    out.append(Case("transform-two-samples", "cycle",
                    lambda f: _cycle_cmd("transform", cycle_file("c.csv", "t_s,speed_mps\n0,0\n1,5\n")(f), f), 2,
                    r"2 samples: too short to transform"))
    out.append(Case("transform-never-moves", "cycle",
                    lambda f: ["transform", str(cycle_file("c.csv", "t_s,speed_mps\n0,0\n1,0\n2,0\n3,0\n")(f)),
                               "--alpha", "300", "--beta", "0.8", "--gamma", "0.1", "--out", str(f / "eq.parquet")],
                    2, r"never moves"))
    return out


def _targets() -> list[Case]:
    out: list[Case] = []
    gen = ["generate", "--category", "urban", "--out", "{folder}/gen", "--warehouse", WH, "--n", "1"]
    for key, val, match in (("beta", "1.5", r"beta=1\.5 must lie in \(0, 1\]"), ("beta", "0", r"beta=0\.0 must be"),
                            ("beta", "-1", r"beta=-1\.0 must be"), ("beta", "nan", r"beta=nan must be"),
                            ("alpha", "-1", r"alpha=-1\.0 must be"), ("alpha", "nan", r"alpha=nan must be"),
                            ("alpha", "inf", r"alpha=inf must be"), ("gamma", "0", r"gamma=0\.0 must be")):
        explicit = {"alpha": "300", "beta": "0.8", "gamma": "0.1", key: val}

        def make(folder: Path, explicit=explicit) -> list[str]:
            return [a.replace("{folder}", str(folder)) for a in gen] + [
                x for k, v in explicit.items() for x in (f"--{k}", v)]
        out.append(Case(f"generate-{key}-{val}", "target", make, 2, match))
    tr = ["transform", "nedc-1220", "--out", "{folder}/eq.parquet"]
    for opt, val, code, match in (
            ("--beta", "1.5", 3, r"infeasible target β′"), ("--beta", "0", 3, r"infeasible target β′"),
            ("--alpha", "-5", 3, r"infeasible target α′"), ("--alpha", "nan", 2, r"target alpha=nan must be finite"),
            ("--gamma", "inf", 2, r"target gamma=inf must be finite"),
            ("--deviation-weight", "nan", 2, r"deviation_weight=nan must be a finite number"),
            ("--deviation-weight", "-1", 2, r"deviation_weight=-1\.0 must be a finite number ≥ 0"),
            ("--v-max-kmh", "nan", 2, r"v_max_mps=nan must be a finite number > 0"),
            ("--v-max-kmh", "-5", 2, r"v_max_mps=-1\.38.* must be a finite number > 0"),
            ("--decel-max", "0", 2, r"decel_max_mps2=0\.0 must be a finite number > 0"),
            ("--decel-max", "nan", 2, r"decel_max_mps2=nan must be")):
        out.append(Case(f"transform{opt}-{val}", "target",
                        lambda folder, opt=opt, val=val: [a.replace("{folder}", str(folder)) for a in tr] + [opt, val],
                        code, match))
    return out


VEHICLES: dict[str, tuple[str, str]] = {
    "road-load-strings": ("mass_kg: 1500\ncd: 0.3\nfrontal_area_m2: 2.2\ncr: 0.01\nroad_load_n: [a, b, c]\n",
                          r"road_load_n=.* must be a list of 1 to 5 finite numbers"),
    "road-load-string": ("base: paper-d\nroad_load_n: abc\n", r"road_load_n='abc' must be a list"),
    "road-load-seven": ("base: paper-d\nroad_load_n: [1, 2, 3, 4, 5, 6, 7]\n", r"road_load_n=.* 1 to 5"),
    "mass-text": ("mass_kg: heavy\ncd: 0.3\nfrontal_area_m2: 2.2\ncr: 0.01\n", r"mass_kg='heavy' must be a positive"),
    "mass-negative": ("base: paper-d\nmass_kg: -5\n", r"mass_kg=-5 must be a positive"),
    "cd-nan": ("base: paper-d\ncd: .nan\n", r"cd=nan must be a positive"),
    "mass-bool": ("base: paper-d\nmass_kg: true\n", r"mass_kg=True must be a positive"),
    "unknown-key": ("base: paper-d\nweight: 1500\n", r"unknown parameter\(s\) \['weight'\]"),
    "missing-keys": ("mass_kg: 1500\n", r"missing parameter\(s\)"),
    "not-a-mapping": ("- 1\n- 2\n", r"expected a mapping"),
    "yaml-syntax": ("mass_kg: [1500\n", r"YAML|yaml|cannot read|not valid"),
    "unknown-base": ("base: no-such-car\n", r"unknown base preset 'no-such-car'"),
}


def _vehicles() -> list[Case]:
    out = []
    for name, (text, match) in VEHICLES.items():
        def make(folder: Path, text=text) -> list[str]:
            p = folder / "vehicle.yaml"
            p.write_text(text)
            return ["measures", "nedc-1220", "--vehicle", str(p)]
        out.append(Case(f"vehicle-{name}", "vehicle", make, 2, match))
    out.append(Case("vehicle-missing-file", "vehicle", lambda f: ["measures", "nedc-1220", "--vehicle",
                                                                  str(f / "nope.yaml")], 2, r"nope"))
    return out


BASE_ORDER: dict[str, Any] = {"order_id": "bad", "category": "urban", "vehicle": "paper-d",
                              "targets": {"reference": "nedc-1220"}, "n_cycles": 1, "duration_s": 600, "seed": 1}
ORDERS: dict[str, tuple[Any, str]] = {
    "not-utf8": (b"\xff\xfe{\x00", r"not UTF-8 text"),
    "not-json": (b"{order_id: bad", r"not valid JSON"),
    "json-array": (b"[1, 2]", r"an order is a JSON object"),
    "beta-above-one": ({**BASE_ORDER, "targets": {"alpha": 300, "beta": 1.5, "gamma": 0.1}}, r"beta"),
    "zero-cycles": ({**BASE_ORDER, "n_cycles": 0}, r"n_cycles"),
    "unknown-key": ({**BASE_ORDER, "colour": "red"}, r"colour"),
    "no-targets": ({k: v for k, v in BASE_ORDER.items() if k != "targets"}, r"targets"),
    "seed-text": ({**BASE_ORDER, "seed": "seven"}, r"seed"),
    "negative-duration": ({**BASE_ORDER, "duration_s": -600}, r"duration_s"),
    "unknown-category": ({**BASE_ORDER, "category": "lunar"}, r"lunar"),
    "unknown-reference": ({**BASE_ORDER, "targets": {"reference": "no-such-cycle"}}, r"no-such-cycle"),
    "bad-order-id": ({**BASE_ORDER, "order_id": "../escape"}, r"order_id"),
    "missing-dataset-version": ({**BASE_ORDER, "dataset_version": 999}, r"dataset version 999|dataset_version"),
}

#: the order's rig block, checked when the order is loaded (issue 27), not at the rig stage
RIG_ORDERS: dict[str, tuple[Any, str]] = {
    "rig-port-0": ({**BASE_ORDER, "rig": {"target": "udp://127.0.0.1:0"}}, r"port '0' is not a UDP port"),
    "rig-host-does-not-resolve": ({**BASE_ORDER, "rig": {"target": "udp://no-such-rig.invalid:47000"}},
                                  r"host name 'no-such-rig\.invalid' does not resolve"),
    "rig-scheme": ({**BASE_ORDER, "rig": {"target": "tcp://127.0.0.1:47000"}}, r"scheme tcp:// is not supported"),
    "rig-no-port": ({**BASE_ORDER, "rig": {"target": "udp://127.0.0.1"}}, r"no HOST:PORT"),
    "rig-key-file-missing": ({**BASE_ORDER, "rig": {"target": "udp://127.0.0.1:47000", "key_file": "nope.key"}},
                             r"key file nope\.key does not exist"),
    "rig-key-without-udp": ({**BASE_ORDER, "rig": {"target": "simulated", "key_file": "nope.key"}},
                            r"no rig target is udp"),
    "rig-empty-list": ({**BASE_ORDER, "rig": {"target": []}}, r"rig\.target: an empty list"),
    "rig-none-in-list": ({**BASE_ORDER, "rig": {"target": ["none", "simulated"]}}, r"'none' cannot be in a list"),
    "rig-bad-target-in-list": ({**BASE_ORDER, "rig": {"target": ["simulated", "udp://127.0.0.1:70000"]}},
                               r"rig\.target\.1 .*port '70000'"),
}
ORDERS.update(RIG_ORDERS)

#: the order's link impairment (issue 26), checked when the order is loaded
LINK_ORDERS: dict[str, tuple[Any, str]] = {
    "link-loss-above-one": ({**BASE_ORDER, "rig": {"impairment": {"up": {"loss": 1.5}}}},
                            r"rig\.impairment\.up\.loss"),
    "link-negative-delay": ({**BASE_ORDER, "rig": {"impairment": {"down": {"delay_s": -0.02}}}},
                            r"rig\.impairment\.down\.delay_s"),
    "link-unknown-key": ({**BASE_ORDER, "rig": {"impairment": {"up": {"latency": 0.02}}}},
                         r"rig\.impairment\.up\.latency"),
    "link-jitter-distribution": ({**BASE_ORDER, "rig": {"impairment": {"up": {"jitter_dist": "pareto"}}}},
                                 r"jitter_dist"),
    "link-burst-without-r": ({**BASE_ORDER, "rig": {"impairment": {"up": {"burst": {"p": 0.01}}}}},
                             r"rig\.impairment\.up\.burst\.r"),
    "link-drop-without-age": ({**BASE_ORDER, "rig": {"impairment": {"late_command": "drop"}}},
                              r"late_command 'drop' needs max_command_age_s"),
    "link-with-fastsim": ({**BASE_ORDER, "vehicle": "2012 Ford Fusion", "rig": {"backend": "fastsim",
                                                                                 "impairment": {"seed": 1}}},
                          r"FASTSim runs have no rig link"),
    "link-given-twice": ({**BASE_ORDER, "rig": {"impairment": {"seed": 1},
                                                "params": {"link": {"impairment": {"seed": 2}}}}},
                         r"give the impairment once"),
}
ORDERS.update(LINK_ORDERS)


def _link_options() -> list[Case]:
    """``rig run --link-*`` and ``study link`` options out of range or malformed (issue 26, class target):
    one clear line, exit 2, before any run."""
    def run(*extra: str) -> Callable[[Path], list[str]]:
        return lambda f: ["rig", "run", "nedc", "--no-store", "--out", str(f / "rig"), *extra]

    def study(*extra: str) -> Callable[[Path], list[str]]:
        return lambda f: ["study", "link", "--out", str(f / "study"), *extra]
    cases = [
        ("delay-no-unit-word", run("--link-delay", "twenty"), r"--link-delay 'twenty': not a time"),
        ("delay-too-long", run("--link-delay", "20s"), r"--link-delay '20s': at most 10 s"),
        ("delay-bad-direction", run("--link-delay", "left=20ms"), r"up=VALUE,down=VALUE"),
        ("jitter-negative", run("--link-jitter", "-5ms"), r"--link-jitter '-5ms': not a time"),
        ("jitter-dist", run("--link-jitter", "5ms", "--link-jitter-dist", "pareto"),
         r"--link-jitter-dist 'pareto': 'normal' or 'uniform'"),
        ("loss-100", run("--link-loss", "100%"), r"--link-loss '100%': must be from 0 to below 100 %"),
        ("loss-text", run("--link-loss", "some"), r"--link-loss 'some': not a fraction"),
        ("burst-one-value", run("--link-burst", "1%"), r"--link-burst '1%': give P:R"),
        ("burst-r-zero", run("--link-burst", "1%:0"), r"R \(bad → good\) must be above 0"),
        ("reorder-above-one", run("--link-reorder", "150%"), r"--link-reorder '150%'"),
        ("duplicate-text", run("--link-duplicate", "x"), r"--link-duplicate 'x': not a fraction"),
        ("outage-no-duration", run("--link-outage", "10s"), r"--link-outage '10s': give AT\+DURATION"),
        ("late-command", run("--link-late-command", "keep"), r"--link-late-command 'keep'"),
        ("late-drop-no-age", run("--link-late-command", "drop"), r"'drop:AGE'"),
        ("seed-negative", run("--link-seed", "-1"), r"--link-seed -1"),
        ("compensation", run("--delay-compensation", "kalman"), r"--delay-compensation 'kalman'"),
        ("fastsim", run("--rig", "fastsim", "--vehicle", "2012 Ford Fusion", "--link-delay", "20ms"),
         r"FASTSim runs have no rig link"),
        ("study-delays", study("--delays", "0,ten"), r"--delays '0,ten': give comma-separated numbers"),
        ("study-delays-negative", study("--delays", "-5"), r"delays must be 0 … 5000 ms"),
        ("study-losses", study("--losses", "100"), r"loss rates must be from 0 to below 100 %"),
        ("study-seeds", study("--seeds", "0.5"), r"seeds are whole numbers"),
        ("study-drivers", study("--drivers", "human"), r"drivers are none, smith"),
        ("study-workers", study("--workers", "0"), r"--workers 0: 1 to 64"),
        ("study-jitter", study("--jitter-frac", "2"), r"jitter fraction must be 0 … 1"),
        ("study-cycle", study("--cycles", "no-such-cycle"), r"no-such-cycle"),
    ]
    return [Case(f"link-{name}", "target", make, 2, match) for name, make, match in cases]


def _rig_link() -> list[Case]:
    """``rig run`` / ``rig serve`` options of the UDP link, refused before any packet (class target)."""
    def run(url: str) -> Callable[[Path], list[str]]:
        return lambda f: ["rig", "run", "nedc", "--rig", url.replace("{f}", str(f)), "--no-store",
                          "--out", str(f / "rig")]

    def short_key(f: Path) -> list[str]:
        (f / "short.key").write_text("abc\n")
        return run(f"udp://127.0.0.1:47000?key-file={f / 'short.key'}")(f)
    return [
        Case("rig-run-host-does-not-resolve", "target", run("udp://no-such-rig.invalid:47000"), 2,
             r"does not resolve.*give the rig's IP address"),
        Case("rig-run-port-0", "target", run("udp://127.0.0.1:0"), 2, r"port '0' is not a UDP port"),
        Case("rig-run-scheme", "target", run("tcp://127.0.0.1:47000"), 2, r"scheme tcp:// is not supported"),
        Case("rig-run-unknown-option", "target", run("udp://127.0.0.1:47000?key=abc"), 2,
             r"the only option is \?key-file=FILE"),
        Case("rig-run-key-file-missing", "target", run("udp://127.0.0.1:47000?key-file={f}/nope.key"), 2,
             r"key file .*nope\.key does not exist"),
        Case("rig-run-key-file-short", "target", short_key, 2, r"holds 3 bytes; a key needs at least 16"),
        Case("rig-run-wait-busy-negative", "target",
             lambda f: ["rig", "run", "nedc", "--rig", "udp://127.0.0.1:47000", "--wait-busy", "-1", "--no-store"],
             2, r"--wait-busy -1"),
        Case("rig-serve-key-file-missing", "target", lambda f: ["rig", "serve", "--port", "0", "--key-file",
                                                                 str(f / "nope.key")], 2, r"nope\.key does not exist"),
        Case("rig-serve-session-timeout-0", "target", lambda f: ["rig", "serve", "--port", "0",
                                                                  "--session-timeout", "0"], 2, r"--session-timeout"),
    ]


def _orders() -> list[Case]:
    out = _rig_link()
    for name, (body, match) in ORDERS.items():
        def make(folder: Path, body=body) -> list[str]:
            p = folder / "order.json"
            p.write_bytes(body if isinstance(body, bytes) else json.dumps(body).encode())
            return ["order", str(p), "--out", str(folder / "out"), "--warehouse", WH]
        out.append(Case(f"order-{name}", "order", make, 2, match))
    out.append(Case("order-missing-file", "order", lambda f: ["order", str(f / "nope.json"), "--warehouse", WH], 2,
                    r"does not exist"))
    return out


ROS_SAMPLE = ROOT / "data" / "sample" / "ros"
PROFILES = ROOT / "data" / "sample" / "profiles"

#: issue 27's items: every case of :func:`_issue27` names the one it checks in ``tags["issue27"]``
ISSUE27_ITEMS = {"same-drive-in-one-file", "same-drive-across-files", "two-profiles-claim-a-file",
                 "duplicate-json-key-order", "duplicate-key-profile",
                 "duplicate-key-sources", "undecodable-mcap", "decimal-commas", "profile-is-a-folder",
                 "bad-cell", "gamma-checked-first", "out-is-a-file"}


def undecodable_mcap(src: Path, dst: Path, keep: int = 8) -> Path:
    """``src`` re-written with every message cut to its first ``keep`` bytes (schemas and channels
    intact): an MCAP whose messages do not deserialise."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    with open(src, "rb") as fh, open(dst, "wb") as out:
        w = Writer(out)
        w.start()
        sch: dict[int, int] = {}
        chs: dict[int, int] = {}
        for schema, ch, msg in make_reader(fh).iter_messages():
            if schema.id not in sch:
                sch[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
            if ch.id not in chs:
                chs[ch.id] = w.register_channel(ch.topic, ch.message_encoding, sch[schema.id], dict(ch.metadata))
            w.add_message(chs[ch.id], msg.log_time, msg.data[:keep], msg.publish_time)
        w.finish()
    return dst


def _issue27() -> list[Case]:
    """Bad inputs that were silent or unclear (issue 27, items 6-8)."""
    v = trip_kmh(peak=52.0)  # not the base warehouse's drive
    t = np.arange(v.size, dtype=float)

    def twice_in_one(folder: Path) -> list[str]:  # one export appended to itself, header and all
        f = write_csv(folder / "export.csv", t, v)
        f.write_text(f.read_text() * 2)
        return ["ingest", str(f), "--profile", str(write_profile(folder)), "--warehouse", WH]

    def across_files(folder: Path) -> list[str]:  # the same drive in two files of different bytes
        a = write_csv(folder / "a.csv", t, v)
        b = folder / "b.csv"
        b.write_text(a.read_text() + "\n")  # one more blank line: other bytes, the same drive
        return ["ingest", str(a), str(b), "--profile", str(write_profile(folder)), "--warehouse", WH]

    def landing(folder: Path, sources: str, exclude: list[str] | None = None) -> Path:
        land = folder / "landing"
        (land / "logs").mkdir(parents=True)
        write_csv(land / "logs" / "a.csv", t, v)
        write_csv(land / "logs" / "trips.csv", t[:50], v[:50])
        for name in ("one", "two"):
            prof = json.loads(write_profile(folder).read_text())
            if exclude:
                prof["exclude"] = exclude
            (land / f"{name}.json").write_text(json.dumps(prof))
        (land / "sources.yaml").write_text(sources)
        return land

    def claimed_twice(folder: Path) -> list[str]:
        land = landing(folder, "- {profile: one.json, paths: ['logs/a.csv']}\n- {profile: two.json, paths: ['logs/*.csv']}\n")
        return ["refresh", "--landing", str(land), "--warehouse", WH, "--report-dir", str(folder / "rr")]

    def sources_dup_key(folder: Path) -> list[str]:
        land = landing(folder, "- profile: one.json\n  profile: two.json\n  paths: ['logs/*.csv']\n")
        return ["refresh", "--landing", str(land), "--warehouse", WH, "--report-dir", str(folder / "rr")]

    def order_dup_key(folder: Path) -> list[str]:
        p = folder / "order.json"
        body = json.dumps(BASE_ORDER)
        p.write_text(body[:-1] + ', "n_cycles": 3}')
        return ["order", str(p), "--out", str(folder / "out"), "--warehouse", WH]

    def profile_dup_key(suffix: str) -> Callable[[Path], list[str]]:
        def make(folder: Path) -> list[str]:
            f = write_csv(folder / "trace.csv", t, v)
            p = folder / f"profile{suffix}"
            if suffix == ".json":
                p.write_text('{"format": "csv", "speed": {"time_column": "t", "time_unit": "s", "speed_column": "v", '
                             '"speed_unit": "kmh", "speed_unit": "mph"}}')
            else:
                p.write_text("format: csv\nspeed:\n  time_column: t\n  time_unit: s\n  speed_column: v\n"
                             "  speed_unit: kmh\n  speed_unit: mph\n")
            return ["ingest", str(f), "--profile", str(p), "--warehouse", WH]
        return make

    def profile_dir(folder: Path) -> list[str]:
        f = write_csv(folder / "trace.csv", t, v)
        (folder / "profiles").mkdir()
        write_profile(folder / "profiles")
        return ["ingest", str(f), "--profile", str(folder / "profiles"), "--warehouse", WH]

    def csv_text(text: bytes, speed: dict | None = None) -> Callable[[Path], list[str]]:
        def make(folder: Path) -> list[str]:
            f = folder / "trace.csv"
            f.write_bytes(text)
            return ["ingest", str(f), "--profile", str(write_profile(folder, speed=speed)), "--warehouse", WH]
        return make

    semi = ("t;v\n" + "".join(f"{k};{x:.2f}".replace(".", ",") + "\n" for k, x in enumerate(v))).encode()
    bad_cell = b"t,v\n" + b"".join(f"{k},{x:.2f}\n".encode() for k, x in enumerate(v[:2])) + b"2,\xff\xfe\n" + \
        b"".join(f"{k + 3},{x:.2f}\n".encode() for k, x in enumerate(v[3:]))

    def mcap_bad(folder: Path) -> list[str]:
        f = undecodable_mcap(ROS_SAMPLE / "robot_localization_test1_husky_odom_fix.zstd.mcap", folder / "odom.mcap")
        return ["ingest", str(f), "--profile", str(PROFILES / "husky_mcap_odom.yaml"), "--warehouse", WH]

    def out_is_file(folder: Path) -> list[str]:
        p = folder / "order.json"
        p.write_text(json.dumps(BASE_ORDER))
        (folder / "out").write_text("a file")
        return ["order", str(p), "--out", str(folder / "out"), "--warehouse", WH]

    tr = lambda *a: lambda folder: ["transform", "nedc-1220", "--out", str(folder / "eq.parquet"), *a]  # noqa: E731
    return [
        Case("same-export-twice-in-one-csv", "garbage", twice_in_one, 0, r"1 duplicate drives", drives=1, ingest=True,
             tags={"issue27": "same-drive-in-one-file"}),
        Case("same-drive-in-two-files", "garbage", across_files, 0, r"1 duplicate drives.*has the same content as drive",
             drives=1,
             ingest=True, tags={"issue27": "same-drive-across-files"}),
        Case("sources-yaml-two-profiles-claim-a-file", "paths", claimed_twice, 2,
             r"claimed by two profiles: .*a\.csv is claimed by .*one\.json and by .*two\.json",
             tags={"issue27": "two-profiles-claim-a-file"}),
        Case("sources-yaml-duplicate-key", "paths", sources_dup_key, 2, r"the key 'profile' is given twice",
             tags={"issue27": "duplicate-key-sources"}),
        Case("order-duplicate-key", "order", order_dup_key, 2, r"the key 'n_cycles' is given twice",
             tags={"issue27": "duplicate-json-key-order"}),
        Case("profile-json-duplicate-key", "garbage", profile_dup_key(".json"), 2, r"the key 'speed_unit' is given twice",
             tags={"issue27": "duplicate-key-profile"}),
        Case("profile-yaml-duplicate-key", "garbage", profile_dup_key(".yaml"), 2,
             r"the key 'speed_unit' is given twice .*line 7, first on line 6", tags={"issue27": "duplicate-key-profile"}),
        Case("profile-is-a-folder", "paths", profile_dir, 2, r"is a folder, not a profile file",
             tags={"issue27": "profile-is-a-folder"}),
        Case("csv-decimal-commas", "garbage", csv_text(semi), 2, r"nothing was stored",
             quarantined=r"column 'v' holds numbers with a decimal comma \('[0-9]+,[0-9]+' in data row \d+\); set "
                         r"speed\.decimal: ','", drives=0, ingest=True, tags={"issue27": "decimal-commas"}),
        Case("csv-decimal-commas-with-decimal-option", "garbage", csv_text(semi, {"decimal": ","}), 0,
             r"ingested 1 files → 1 drives", drives=1, ingest=True, tags={"issue27": "decimal-commas"}),
        Case("csv-non-utf8-speed-cell", "garbage", csv_text(bad_cell), 2, r"nothing was stored",
             quarantined=r"trace\.csv: data row 3, column 'v': the cell .* is not UTF-8", drives=0, ingest=True,
             tags={"issue27": "bad-cell"}),
        Case("mcap-undecodable-messages", "garbage", mcap_bad, 2, r"nothing was stored",
             quarantined=r"odom\.mcap: topic /husky_velocity_controller/odom: \d+ of \d+ nav_msgs/msg/Odometry messages "
                         r"do not deserialise", drives=0, ingest=True, tags={"issue27": "undecodable-mcap"}),
        Case("transform--gamma--0.1", "target", tr("--gamma", "-0.1"), 3, r"γ′=-0\.1 m/s² must be positive",
             tags={"issue27": "gamma-checked-first"}),
        Case("transform--gamma-0", "target", tr("--gamma", "0"), 3, r"γ′=0 m/s² must be positive",
             tags={"issue27": "gamma-checked-first"}),
        Case("order-out-is-a-regular-file", "paths", out_is_file, 2,
             r"cannot use .*out as the order's output folder: it is a regular file, not a folder \(check --out\)",
             tags={"issue27": "out-is-a-file"}),
    ]


# --------------------------------------------------------------------------- MDF (issue 24)
# Each bad MDF file goes in a batch with a good one (the decoded-signal sample): the bad one is
# quarantined with its reason, the good one goes in (exit 0, one new drive).
MDF_SAMPLE = ROOT / "data" / "sample" / "mdf"
MDF_STEM = "cmap_4033363_3_2007-08-22_prius"


def mdf_profile(folder: Path, speed: dict | None = None) -> Path:
    """The MDF sample profile (DBC keys and ``mdf.channel``); ``speed`` entries set to None are dropped."""
    sp = {"dbc": str(CAN_SAMPLE / "opendbc_toyota_prius_2010_pt.dbc"), "message": "SPEED", "signal": "SPEED",
          "mdf": {"channel": ["VehicleSpeed"]}, **(speed or {})}
    prof = {"format": "mdf", "speed": {k: v for k, v in sp.items() if v is not None}}
    p = folder / "profile.json"
    p.write_text(json.dumps(prof))
    return p


def mdf_ingest(write: Callable[[Path], None], speed: dict | None = None, name: str = "bad.mf4",
               with_good: bool = True) -> Callable[[Path], list[str]]:
    """An ingest of ``name`` (written by ``write(path)``), plus the good decoded-signal sample."""
    def make(folder: Path) -> list[str]:
        f = folder / name
        write(f)
        files = [str(f)]
        if with_good:
            good = folder / "good_signals.mf4"
            good.write_bytes((MDF_SAMPLE / f"{MDF_STEM}_signals.mf4").read_bytes())
            files.append(str(good))
        return ["ingest", *files, "--profile", str(mdf_profile(folder, speed)), "--warehouse", WH]
    return make


def _mdf_cut(kind: str, frac: float) -> Callable[[Path], None]:
    def write(f: Path) -> None:
        b = (MDF_SAMPLE / f"{MDF_STEM}_{kind}.mf4").read_bytes()
        f.write_bytes(b[:int(len(b) * frac)])
    return write


def _mdf_bus_records():
    sys.path.insert(0, str(MDF_SAMPLE))
    import make_mdf  # data/sample/mdf/make_mdf.py: the sample's own writer

    msgs = make_mdf.log_frames()
    return make_mdf, np.array([m.timestamp for m in msgs]), make_mdf.can_records(msgs)


def _mdf_unfinalised(f: Path) -> None:
    """The bus-logging sample, uncompressed, as a logger leaves it when it loses power: identification
    ``UnFinMF``, flags 'update cycle counters' and 'update the last DT block's length', cycle count 0
    and the data block's length still that of an empty block."""
    import struct

    from asammdf import MDF

    mm, t, rec = _mdf_bus_records()
    mm.write_bus_logging(f, t, rec, compression=0)
    m = MDF(f)
    cgs = [g.channel_group.address for g in m.groups]
    dts = [g.data_blocks[0].address - 24 for g in m.groups]
    m.close()
    b = bytearray(f.read_bytes())
    b[0:8] = b"UnFinMF "
    struct.pack_into("<H", b, 60, 0x05)
    for a in cgs:
        links = struct.unpack_from("<Q", b, a + 16)[0]
        struct.pack_into("<Q", b, a + 24 + 8 * links + 8, 0)
    for a in dts:
        assert b[a:a + 4] == b"##DT"
        struct.pack_into("<Q", b, a + 8, 24)
    f.write_bytes(bytes(b))


def _mdf_unfinalised_unrecoverable(f: Path) -> None:
    """As above, but flagged only 'update SR cycle counters', which asammdf does not finalise: the
    frame count stays 0, nothing can be recovered."""
    import struct

    _mdf_unfinalised(f)
    b = bytearray(f.read_bytes())
    struct.pack_into("<H", b, 60, 0x02)
    f.write_bytes(bytes(b))


def _mdf_signal(unit: str, name: str = "VehicleSpeed", scale: float = 40.0) -> Callable[[Path], None]:
    def write(f: Path) -> None:
        from asammdf import MDF, Signal

        t = np.arange(0.0, 300.0, 0.1)
        mdf = MDF(version="4.11")
        mdf.append(Signal(np.interp(t, np.arange(300.0), trip_kmh()) * scale, t, name=name, unit=unit))
        mdf.save(f, overwrite=True)
        mdf.close()
    return write


def _mdf_bus_edit(edit: Callable[[np.ndarray], None]) -> Callable[[Path], None]:
    def write(f: Path) -> None:
        mm, t, rec = _mdf_bus_records()
        edit(rec)
        mm.write_bus_logging(f, t, rec)
    return write


def _mdf_other_ids(rec: np.ndarray) -> None:
    rec["CAN_DataFrame.ID"] += 0x300  # 0xB4 → 0x3B4, 0xAA → 0x3AA: not this vehicle's DBC


def _mdf_short_payloads(rec: np.ndarray) -> None:
    rec["CAN_DataFrame.DataLength"] = 2
    rec["CAN_DataFrame.DLC"] = 2


def _mdf() -> list[Case]:
    out = [Case(f"mdf-{kind}-cut-at-{int(frac * 100)}-percent", "truncated", mdf_ingest(_mdf_cut(kind, frac)), 0,
                r"quarantined", quarantined=r"bad\.mf4: the MDF file is truncated", drives=1, ingest=True)
           for kind, frac in (("can", 0.1), ("can", 0.97), ("signals", 0.5), ("signals", 0.97))]
    out += [
        Case("mdf-zero-length", "garbage", mdf_ingest(lambda f: f.write_bytes(b"")), 0, r"quarantined",
             quarantined=r"zero-length|empty", drives=1, ingest=True),
        Case("mdf-csv-named-mf4", "garbage",
             mdf_ingest(lambda f: f.write_text("t,v\n0,0\n1,1.5\n2,3\n")), 0, r"quarantined",
             quarantined=r"not an MDF file: it starts with 't,v", drives=1, ingest=True),
        Case("mdf-too-short-for-its-header", "truncated", mdf_ingest(lambda f: f.write_bytes(b"MDF     4.11    ")), 0,
             r"quarantined", quarantined=r"truncated", drives=1, ingest=True),
        Case("mdf-unfinalised-recovered", "truncated", mdf_ingest(_mdf_unfinalised), 0, r"unfinalised", drives=2,
             check=lambda q: len(q) == 2, ingest=True),
        Case("mdf-unfinalised-unrecoverable", "truncated", mdf_ingest(_mdf_unfinalised_unrecoverable), 0,
             r"quarantined", quarantined=r"unfinalised and asammdf could not recover its frames", drives=1,
             ingest=True),
        Case("mdf-missing-channel", "garbage", mdf_ingest(_mdf_signal("km/h", "EngineSpeed"), name="bad.mf4"), 0,
             r"quarantined", quarantined=r"none of the speed channels \['VehicleSpeed'\].*channels present: "
             r"\['EngineSpeed'\]", drives=1, ingest=True),
        Case("mdf-unit-not-speed", "garbage", mdf_ingest(_mdf_signal("rpm")), 0, r"quarantined",
             quarantined=r"unit 'rpm', which is not a speed", drives=1, ingest=True),
        # the profile's unit wins over the file's (issue 36), with a note naming both
        Case("mdf-unit-disagrees-with-profile", "garbage",
             mdf_ingest(_mdf_signal("km/h", scale=1.0), speed={"unit": "mph"}, with_good=False), 0,
             r"the file says 'km/h', speed.unit says 'mph'; the profile's unit is used", drives=1, ingest=True),
        Case("mdf-unit-as-loggers-write-it", "garbage", mdf_ingest(_mdf_signal("km h-1", scale=1.0), with_good=False), 0,
             r"ingested 1 files → 1 drives", drives=1, ingest=True),
        Case("mdf-frames-of-other-ids", "garbage", mdf_ingest(_mdf_bus_edit(_mdf_other_ids)), 0, r"quarantined",
             quarantined=r"no frame of message SPEED \(id 0xB4\).*ids present include 0x3B4", drives=1, ingest=True),
        Case("mdf-frames-too-short-for-the-dbc", "garbage", mdf_ingest(_mdf_bus_edit(_mdf_short_payloads)), 0,
             r"quarantined", quarantined=r"none of the \d+ frames of SPEED .* decodes", drives=1, ingest=True),
        Case("mdf-bus-logging-without-dbc", "garbage",
             mdf_ingest(_mdf_cut("can", 1.0), speed={"dbc": None, "message": None, "signal": None}, with_good=False), 2, r"nothing was stored",
             quarantined=r"bus-logging MDF .* names no DBC", drives=0, ingest=True),
    ]
    return out


# --------------------------------------------------------------------------- issue 39
#: issue 39's items: every case of :func:`_issue39` names the one it checks in ``tags["issue39"]``
ISSUE39_ITEMS = {"key-file-device", "key-file-fifo", "ingest-device", "ingest-fifo", "ingest-link-out",
                 "mdf-dg-loop", "symlink-loop-out", "symlink-loop-warehouse", "nan-grade", "nan-headwind",
                 "inf-timeout", "speed-bin-tiny", "n-cycles-bool", "max-tries-huge", "gap-nan", "dyno-twice",
                 "mdf-all-nan", "mdf-inf", "mdf-cycle-count", "mdf-time-back", "csv-dst-fall-back", "measures-1e7", "generate-huge"}


def _mdf_patch_u64(f: Path, where: Callable[[bytes], int], value: Callable[[bytes, int], int]) -> None:
    b = bytearray(f.read_bytes())
    at = where(bytes(b))
    b[at:at + 8] = int(value(bytes(b), at)).to_bytes(8, "little")
    f.write_bytes(bytes(b))


def _dg_first(b: bytes) -> int:
    return int.from_bytes(b[64 + 24:64 + 32], "little")  # HD's first link: the first data group


def _mdf_dg_loop(f: Path) -> None:
    """The sample's first data group's "next" link pointed at itself."""
    f.write_bytes((MDF_SAMPLE / f"{MDF_STEM}_signals.mf4").read_bytes())
    _mdf_patch_u64(f, lambda b: _dg_first(b) + 24, lambda b, at: _dg_first(b))


def _mdf_cycle_count(f: Path) -> None:
    """The first channel group's cycle count set to 2⁴⁰."""
    f.write_bytes((MDF_SAMPLE / f"{MDF_STEM}_signals.mf4").read_bytes())
    b = f.read_bytes()
    dg = _dg_first(b)
    cg = int.from_bytes(b[dg + 32:dg + 40], "little")
    n_links = int.from_bytes(b[cg + 16:cg + 24], "little")
    _mdf_patch_u64(f, lambda _b: cg + 24 + 8 * n_links + 8, lambda _b, _at: 2 ** 40)


def _mdf_speed(v: Callable[[np.ndarray], np.ndarray], t: Callable[[np.ndarray], np.ndarray] = lambda t: t
               ) -> Callable[[Path], None]:
    def write(f: Path) -> None:
        from asammdf import MDF, Signal

        tt = np.arange(0.0, 300.0, 0.1)
        vv = np.interp(tt, np.arange(300.0), trip_kmh())
        mdf = MDF(version="4.11")
        mdf.append(Signal(v(vv), t(tt), name="VehicleSpeed", unit="km/h"))
        mdf.save(f, overwrite=True)
        mdf.close()
    return write


def _loop(folder: Path) -> Path:
    a, b = folder / "loop_a", folder / "loop_b"
    a.symlink_to(b)
    b.symlink_to(a)
    return a


def _fifo(folder: Path, name: str) -> Path:
    import os

    p = folder / name
    os.mkfifo(p)
    return p


def _rig_file(text: str) -> Callable[[Path], list[str]]:
    def make(folder: Path) -> list[str]:
        (folder / "rig.yaml").write_text(text)
        return ["rig", "run", "nedc", "--rig-file", str(folder / "rig.yaml"), "--no-store", "--out", str(folder / "o")]
    return make


def _order(body: dict[str, Any]) -> Callable[[Path], list[str]]:
    def make(folder: Path) -> list[str]:
        (folder / "order.json").write_text(json.dumps(body))
        return ["order", str(folder / "order.json"), "--out", str(folder / "out"), "--warehouse", WH]
    return make


def _ingest_landing_with_link_out(folder: Path) -> list[str]:
    land = folder / "landing"
    land.mkdir()
    write_csv(land / "trip.csv", np.arange(300.0), trip_kmh(peak=41.0))
    (land / "root").symlink_to("/")
    (land / "passwd.csv").symlink_to("/etc/passwd")
    import os

    os.mkfifo(land / "pipe.csv")  # a FIFO in the landing folder: named, never opened
    return ["ingest", str(land), "--profile", str(write_profile(folder)), "--warehouse", WH]


def _csv_dst_fall_back(folder: Path) -> list[str]:
    """A logger's local wall-clock stamps across the fall-back of America/Chicago: 01:00–01:59 twice."""
    from datetime import UTC, datetime
    from zoneinfo import ZoneInfo

    epochs = datetime(2007, 11, 4, 5, 30, tzinfo=UTC).timestamp() + np.arange(10800.0)
    zone = ZoneInfo("America/Chicago")
    local = [datetime.fromtimestamp(e, zone).strftime("%Y-%m-%d %H:%M:%S") for e in epochs]
    v = trip_kmh(epochs.size, peak=44.0, period=300)
    (folder / "fall.csv").write_text("t,v\n" + "".join(f"{a},{b!r}\n" for a, b in zip(local, v.tolist())))
    prof = write_profile(folder, speed={"time_unit": "datetime", "timezone": "America/Chicago"})
    return ["ingest", str(folder / "fall.csv"), "--profile", str(prof), "--warehouse", WH]


def _measures_1e7(folder: Path) -> list[str]:
    import pyarrow as pa
    import pyarrow.parquet as pq

    n = 10 ** 7
    pq.write_table(pa.table({"t_s": np.arange(n, dtype=float), "speed_mps": np.zeros(n)}), folder / "long.parquet")
    return ["measures", str(folder / "long.parquet")]


def _issue39() -> list[Case]:
    def i39(item: str, *a: Any, **k: Any) -> Case:
        return Case(*a, **k, tags={"issue39": item})
    good = lambda f: str(write_csv(f / "t.csv", np.arange(300.0), trip_kmh(peak=43.0)))  # noqa: E731
    return [
        i39("key-file-device", "i39-rig-run-key-file-dev-urandom", "target",
            lambda f: ["rig", "run", "nedc", "--rig", "udp://127.0.0.1:47000?key-file=/dev/urandom", "--no-store"], 2,
            r"key file /dev/urandom is not a regular file"),
        i39("key-file-device", "i39-rig-serve-key-file-dev-urandom", "target",
            lambda f: ["rig", "serve", "--port", "0", "--key-file", "/dev/urandom"], 2,
            r"key file /dev/urandom is not a regular file"),
        i39("key-file-fifo", "i39-rig-run-key-file-fifo", "target",
            lambda f: ["rig", "run", "nedc", "--rig", f"udp://127.0.0.1:47000?key-file={_fifo(f, 'k.key')}",
                       "--no-store"], 2, r"k\.key is not a regular file \(a FIFO"),
        i39("key-file-fifo", "i39-order-key-file-fifo", "order",
            _order_key_fifo, 2, r"k\.key is not a regular file"),
        i39("ingest-device", "i39-ingest-dev-zero", "paths",
            lambda f: ["ingest", "/dev/zero", "--profile", str(write_profile(f)), "--warehouse", WH], 2,
            r"nothing was stored", quarantined=r"/dev/zero: not a regular file", drives=0, ingest=True),
        i39("ingest-fifo", "i39-ingest-fifo", "paths",
            lambda f: ["ingest", str(_fifo(f, "land.csv")), "--profile", str(write_profile(f)), "--warehouse", WH],
            2, r"nothing was stored", quarantined=r"land\.csv: not a regular file \(a FIFO", drives=0, ingest=True),
        i39("ingest-link-out", "i39-ingest-landing-links-to-root-and-etc", "paths", _ingest_landing_with_link_out, 0,
            r"quarantined: 3", quarantined=r"a symbolic link to /, outside the folder", drives=1, ingest=True),
        i39("mdf-dg-loop", "i39-mdf-data-group-links-to-itself", "garbage", mdf_ingest(_mdf_dg_loop), 0,
            r"quarantined", quarantined=r"block graph is broken: a loop: the data group chain", drives=1, ingest=True),
        i39("mdf-cycle-count", "i39-mdf-cycle-count-2-to-the-40", "garbage", mdf_ingest(_mdf_cycle_count), 0,
            r"quarantined", quarantined=r"claims 1,099,511,627,776 records", drives=1, ingest=True),
        i39("mdf-all-nan", "i39-mdf-speed-all-nan", "garbage",
            mdf_ingest(_mdf_speed(lambda v: np.full_like(v, np.nan)), with_good=False), 2, r"nothing was stored",
            quarantined=r"none of the 3000 speed samples is a finite number \(3000 NaN", drives=0, ingest=True),
        i39("mdf-inf", "i39-mdf-speed-plus-and-minus-inf", "implausible",
            mdf_ingest(_mdf_speed(lambda v: np.where(v > 40, np.inf, np.where(v < 1, -np.inf, v))),
                       with_good=False), 0, r"dropped \d+ of 3000 speed samples that are not finite numbers", drives=1,
            ingest=True),
        i39("mdf-time-back", "i39-mdf-time-runs-backwards", "implausible",
            mdf_ingest(_mdf_speed(lambda v: v, lambda t: np.r_[t[:1500], t[1500:] - 100.0]), with_good=False), 0,
            r"time went back 1 times \(clock reset", drives=2, ingest=True),
        i39("symlink-loop-out", "i39-symlink-loop-as-out", "paths",
            lambda f: ["rig", "run", "nedc", "--no-store", "--out", str(_loop(f))], 2,
            r"loop_a: a symbolic link that leads nowhere \(a loop of links"),
        i39("symlink-loop-warehouse", "i39-symlink-loop-as-warehouse", "paths",
            lambda f: ["ingest", good(f), "--profile", str(write_profile(f)), "--warehouse", str(_loop(f))], 2,
            r"loop_a: a loop of symbolic links"),
        i39("nan-grade", "i39-rig-file-nan-in-grade-profile", "target",
            _rig_file("road: {grade_profile_distance_m: [0, 100], grade_profile: [0.0, .nan]}\n"), 2,
            r"road\.grade_profile\.1: Input should be a finite number"),
        i39("nan-headwind", "i39-rig-file-nan-headwind", "target", _rig_file("road: {headwind_mps: .nan}\n"), 2,
            r"road\.headwind_mps: Input should be a finite number"),
        i39("inf-timeout", "i39-rig-file-inf-reply-timeout", "target", _rig_file("link: {reply_timeout_s: .inf}\n"),
            2, r"link\.reply_timeout_s: Input should be a finite number"),
        i39("inf-timeout", "i39-rig-file-inf-silent", "target", _rig_file("link: {silent_s: .inf}\n"), 2,
            r"link\.silent_s: Input should be a finite number"),
        i39("dyno-twice", "i39-rig-file-dyno-twice", "target",
            _rig_file("dyno: {driven_axles: 1}\ndyno: {driven_axles: 2}\n"), 2,
            r"the key 'dyno' is given twice .*line 2, first on line 1"),
        i39("speed-bin-tiny", "i39-tpm-build-speed-bin-tiny", "target",
            lambda f: ["tpm", "build", "--category", "urban", "--speed-bin-kmh", "1e-7", "--warehouse", WH], 2,
            r"above the cap of 10,000,000; use wider bins"),
        i39("n-cycles-bool", "i39-order-n-cycles-true", "order", _order({**BASE_ORDER, "n_cycles": True}), 2,
            r"n_cycles.*true is a yes/no, not a number"),
        i39("max-tries-huge", "i39-order-max-tries-1e15", "order", _order({**BASE_ORDER, "max_tries": 1e15}), 2,
            r"max_tries"),
        i39("csv-dst-fall-back", "i39-csv-dst-fall-back-hour", "implausible", _csv_dst_fall_back, 0,
            r"the 3600 after the local clock went back are read as its second pass", drives=1, ingest=True),
        i39("measures-1e7", "i39-measures-on-1e7-samples", "cycle", _measures_1e7, 2,
            r"10,000,000 samples, more than the 2,000,000 a cycle file may hold"),
        i39("generate-huge", "i39-generate-duration-1e9", "target",
            lambda f: ["generate", "--category", "urban", "--target", "nedc-1220", "--duration", "1e9", "--out",
                       str(f / "gen"), "--warehouse", WH], 2, r"duration_s=1e\+09 s is more than a day"),
        i39("generate-huge", "i39-generate-n-1e9", "target",
            lambda f: ["generate", "--category", "urban", "--target", "nedc-1220", "--n", "1000000000", "--out",
                       str(f / "gen"), "--warehouse", WH], 2, r"n=1,000,000,000: the number of candidates is above"),
        i39("generate-huge", "i39-generate-max-tries-1e15", "target",
            lambda f: ["generate", "--category", "urban", "--target", "nedc-1220", "--max-tries", "1000000000000000",
                       "--out", str(f / "gen"), "--warehouse", WH], 2, r"max_tries=1,000,000,000,000,000 is above"),
        i39("gap-nan", "i39-profile-gap-nan", "garbage",
            lambda f: ["ingest", good(f), "--profile", str(write_profile(f, segmentation={"gap_s": float("nan")})),
                       "--warehouse", WH], 2, r"segmentation\.gap_s.*finite number"),
    ]


def _order_key_fifo(folder: Path) -> list[str]:
    body = {**BASE_ORDER, "rig": {"target": "udp://127.0.0.1:47000", "key_file": str(_fifo(folder, "k.key"))}}
    return _order(body)(folder)


def all_cases() -> list[Case]:
    cases = _implausible() + _truncated() + _garbage() + _paths() + _cycles() + _targets() + _vehicles() + _orders()
    cases += _mdf()  # issue 24
    cases += _issue27()
    cases += _link_options()  # issue 26
    cases += _issue39()
    ids = [c.id for c in cases]
    assert len(ids) == len(set(ids)), "case ids must be unique"
    return cases


CASES = all_cases()


def main(argv: list[str]) -> int:  # pragma: no cover - a tool for looking at the corpus
    out = Path(argv[1] if len(argv) > 1 else "bad_inputs")
    for c in CASES:
        folder = out / c.id
        folder.mkdir(parents=True, exist_ok=True)
        args = c.make(folder)
        print(f"{c.cls:12s} {c.id:45s} exit {c.exit}  equicycle {' '.join(args)}")
    print(f"{len(CASES)} cases in {out}/ ({', '.join(sorted({c.cls for c in CASES}))})")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main(sys.argv))

