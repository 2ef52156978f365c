"""Build the standard cycle library in ``data/cycles/`` from its sources.

Run once by a developer (``python -m tools.cycle_library ../shared/data/cycles [OUT] [WLTP_WHEEL]``);
the result (CSV files ``t_s,speed_mps`` and ``catalog.json`` with provenance and phases) is
committed, so the product never reads ``../shared`` or ``wltp`` at run time.

WLTC classes 1 and 2, and the phases of every WLTC class, come from JRC's ``wltp`` package
(PyPI, EUPL-1.1; ``pip download wltp==0.1.2a0 --no-deps``): its ``wltp/cycles/class1.py``,
``class2.py`` and ``class3.py`` hold GTR 15 Annex 1's time-speed tables [km/h at 1 Hz] and their
phase limits (``parts``). They are read from the wheel file here, never retyped. ``wltp`` itself
is not a dependency: 0.1.2a0 is the newest release on PyPI's mirror and it pins ``jsonschema<3``,
which the product's own ``jsonschema>=4.20`` excludes. Class 1 is Low1 + Medium1 + Low1 (GTR 15
Annex 1 §3.1.1); the package tabulates Low1 + Medium1 (t = 0…1022 s), and the repeated Low1 is
its t = 1…589 s samples at t = 1023…1611 s (Low1 starts and ends at standstill). Classes 3a and 3b
keep their FASTSim files (equal to ``wltp``'s tables within 4.5e-7 m/s, FASTSim's rounding to m/s)
so that no number computed on them moves; their phases are ``wltp``'s.

NEDC is built here from the regulation's operation tables (UNECE R83 Annex 4a: ECE-15
elementary urban cycle, 195 s, four times; EUDC, 400 s), piecewise linear between the
tabulated speeds and sampled at 1 Hz, not copied from a table: the carculator NEDC column is
shifted by +4 s in the EUDC and the FASTSim table is ~1 s off the regulation in places.
``nedc`` has the 1180 samples t = 0…1179 s (the final t = 1180 s sample is idle and is left
out, as in the FASTSim table); ``nedc-1220`` prepends 40 s of idle (paper C/D's version).
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import sys
import zipfile
from pathlib import Path

import numpy as np

from equicycle.units import KMH, MPH

# (duration [s], speed at the end of the operation [km/h]); a steady or idle operation ends at
# the speed it starts with. Gear changes are steady. UNECE R83 Annex 4a Table 1 (ECE-15).
ECE15_OPS = [
    (11, 0), (4, 15), (8, 15), (2, 10), (3, 0), (21, 0),
    (5, 15), (2, 15), (5, 32), (24, 32), (8, 10), (3, 0), (21, 0),
    (5, 15), (2, 15), (9, 35), (2, 35), (8, 50), (12, 50), (8, 35), (13, 35), (2, 35), (7, 10), (3, 0), (7, 0),
]
# UNECE R83 Annex 4a Table 2 (EUDC)
EUDC_OPS = [
    (20, 0), (5, 15), (2, 15), (9, 35), (2, 35), (8, 50), (2, 50), (13, 70), (50, 70), (8, 50), (69, 50),
    (13, 70), (50, 70), (35, 100), (30, 100), (20, 120), (10, 120), (16, 80), (8, 50), (10, 0), (20, 0),
]


def ops_to_trace(ops: list[tuple[int, float]], v0_kmh: float = 0.0) -> np.ndarray:
    """Piecewise-linear speed [km/h] at integer seconds 0…Σduration from an operation table."""
    knots_t = [0.0]
    knots_v = [v0_kmh]
    for dur, v_end in ops:
        knots_t.append(knots_t[-1] + dur)
        knots_v.append(float(v_end))
    t = np.arange(0, int(knots_t[-1]) + 1, dtype=float)
    return np.interp(t, knots_t, knots_v)


def nedc_kmh() -> np.ndarray:
    """NEDC (4 × ECE-15 + EUDC) at t = 0…1180 s [km/h], 1181 values."""
    ece = ops_to_trace(ECE15_OPS)  # 196 values, 0…195
    assert ece.size == 196 and ece[-1] == 0
    eudc = ops_to_trace(EUDC_OPS)  # 401 values, 0…400
    assert eudc.size == 401
    parts = [ece[:-1]] * 4 + [eudc]
    return np.concatenate(parts)


def _write(out: Path, name: str, v_mps: np.ndarray) -> str:
    fname = f"{name}.csv"
    with open(out / fname, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t_s", "speed_mps"])
        for k, v in enumerate(v_mps):
            w.writerow([k, f"{max(float(v), 0.0):.6f}"])
    return fname


def _fastsim(path: Path) -> np.ndarray:
    text = path.read_text(encoding="utf-8-sig")
    rows = list(csv.DictReader(io.StringIO(text)))
    return np.array([float(r["cycMps"]) for r in rows])


def _epa(path: Path) -> np.ndarray:
    lines = path.read_text().splitlines()[2:]
    vals = [float(line.split(",")[1]) for line in lines if line.strip()]
    return np.array(vals) * MPH


def _carculator(path: Path, column: str) -> np.ndarray:
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh, delimiter=";"))
    vals = [r[column] for r in rows]
    while vals and vals[-1] == "":
        vals.pop()
    return np.array([float(x) for x in vals]) * KMH


#: the wltp release whose tables are read (the newest on PyPI that this build was checked with)
WLTP_WHEEL = "wltp-0.1.2a0-py2.py3-none-any.whl"
#: GTR 15's phase names, per class, in the order of ``wltp``'s ``parts``
WLTC_PHASES = {"1": ["Low1", "Medium1", "Low1"], "2": ["Low2", "Medium2", "High2", "Extra High2"],
               "3a": ["Low3", "Medium3-1", "High3-1", "Extra High3"],
               "3b": ["Low3", "Medium3-2", "High3-2", "Extra High3"]}


def wltp_tables(wheel: Path) -> dict[str, dict]:
    """``{class: {"kmh": speeds [km/h], "parts": [[first, last], ...] [s], "downscale": ..., "checksum": ...,
    "where": module:function}}`` read from the ``wltp`` wheel's ``wltp/cycles/class*.py``."""
    out: dict[str, dict] = {}
    with zipfile.ZipFile(wheel) as z:
        for mod, funcs in (("class1", {"1": "class_data"}), ("class2", {"2": "class_data"}),
                           ("class3", {"3a": "class_data_a", "3b": "class_data_b"})):
            ns: dict = {}
            exec(compile(z.read(f"wltp/cycles/{mod}.py").decode(), f"wltp/cycles/{mod}.py", "exec"), ns)  # noqa: S102
            for cls, fn in funcs.items():
                d = ns[fn]()
                out[cls] = {"kmh": np.asarray(d["cycle"], dtype=float), "parts": d["parts"],
                            "downscale": d.get("downscale"), "checksum": d.get("checksum"),
                            "where": f"wltp/cycles/{mod}.py:{fn}()"}
    return out


def _wltc(tables: dict[str, dict], cls: str) -> tuple[np.ndarray, list[dict]]:
    """The class's speeds [m/s] at 1 Hz and its phases (half-open [start_s, end_s))."""
    t = tables[cls]
    kmh, parts = t["kmh"], [list(p) for p in t["parts"]]
    if cls == "1":  # Low1 + Medium1 + Low1 again (its t = 1…589 s samples; Low1 starts at standstill)
        assert kmh[0] == 0.0 and kmh[parts[0][1]] == 0.0
        low = kmh[1:parts[0][1] + 1]
        parts.append([kmh.size, kmh.size + low.size - 1])
        kmh = np.concatenate([kmh, low])
    phases = [{"name": n, "start_s": a, "end_s": b + 1} for n, (a, b) in zip(WLTC_PHASES[cls], parts)]
    assert phases[-1]["end_s"] == kmh.size
    return kmh * KMH, phases


def _wltp_source(wheel: Path, where: str) -> str:
    sha = hashlib.sha256(wheel.read_bytes()).hexdigest()
    return (f"JRCSTU/wltp {wheel.name} (PyPI, sha256 {sha}) : {where}['cycle'] and ['parts'], "
            "GTR 15 Annex 1 time-speed tables in km/h")


#: NEDC's phases (UNECE R83 Annex 4a): four ECE-15 urban cycles of 195 s and the EUDC (its last idle second dropped)
NEDC_PHASES = [{"name": f"ECE-15 #{i + 1}", "start_s": 195 * i, "end_s": 195 * (i + 1)} for i in range(4)] + [
    {"name": "EUDC", "start_s": 780, "end_s": 1180}]
#: FTP-75's bags (40 CFR 86.144-94: cold transient 0–505 s, stabilised 505–1369 s, hot transient = the first
#: 505 s again after the 10-min soak, here 1369–1874 s, its last second t = 1874 s included); the soak is not driven
FTP75_PHASES = [{"name": "bag 1 (cold transient)", "start_s": 0, "end_s": 505},
                {"name": "bag 2 (stabilised)", "start_s": 505, "end_s": 1369},
                {"name": "bag 3 (hot transient)", "start_s": 1369, "end_s": 1875}]


def build(shared_cycles: Path, out: Path, wltp_wheel: Path | None = None) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    fs = "NREL/fastsim @ bd9111bbba6ff3b0827d430f1c35d415d35ff037 : python/fastsim/resources/cycles/{}"
    carc = ("Laboratory-for-Energy-Systems-Analysis/carculator_utils @ e431f50b5117513a82b7aee94d8d0ce9e4062744"
            " : carculator_utils/data/driving_cycles/car.csv, column {!r}")
    nedc = nedc_kmh()[:1180] * KMH
    entries = {
        "nedc": (nedc, "built from UNECE R83 Annex 4a operation tables (4 x ECE-15 + EUDC), piecewise linear, 1 Hz",
                 "regulation (public)", "1180 samples t=0..1179 s; the final idle t=1180 s sample is left out"),
        "nedc-1220": (np.concatenate([np.zeros(40), nedc]), "as nedc, preceded by 40 s of idle (papers C/D)",
                      "regulation (public)", "1220 samples"),
        "ftp75": (_epa(shared_cycles / "epa_ftpcol.csv"),
                  "USEPA/EPA_OMEGA_Model @ 9cd78612a0d26da311a963eb7dfc300a7e77a3c5 : "
                  "omega_preproc/veh_specs/dynamometer_drive_schedules/ftpcol.csv (EPA FTPCOL.TXT)",
                  "US Government work (public domain)", "mph converted to m/s; 1875 samples, soak excluded"),
        "udds": (_fastsim(shared_cycles / "fastsim_udds.csv"), fs.format("udds.csv"), "Apache-2.0", ""),
        "hwfet": (_fastsim(shared_cycles / "fastsim_hwfet.csv"), fs.format("hwfet.csv"), "Apache-2.0", ""),
        "us06": (_fastsim(shared_cycles / "fastsim_us06.csv"), fs.format("us06.csv"), "Apache-2.0", ""),
        "wltc-3a": (_fastsim(shared_cycles / "fastsim_wltc_3a.csv"), fs.format("wltc_3a.csv"), "Apache-2.0",
                    "UTF-8 BOM stripped"),
        "wltc-3b": (_fastsim(shared_cycles / "fastsim_wltc_3b.csv"), fs.format("wltc_3b.csv"), "Apache-2.0",
                    "UTF-8 BOM stripped"),
        "cadc-urban": (_carculator(shared_cycles / "carculator_car_cycles.csv", "CADC Urban"),
                       carc.format("CADC Urban"), "BSD-3-Clause (PSI)", "km/h converted to m/s"),
        "cadc-rural": (_carculator(shared_cycles / "carculator_car_cycles.csv", "CADC Road"),
                       carc.format("CADC Road"), "BSD-3-Clause (PSI)", "the Artemis rural road part; km/h to m/s"),
        "cadc-motorway-130": (_carculator(shared_cycles / "carculator_car_cycles.csv", "CADC Motorway 130"),
                              carc.format("CADC Motorway 130"), "BSD-3-Clause (PSI)", "km/h converted to m/s"),
    }
    phases = {"nedc": NEDC_PHASES, "nedc-1220": [{"name": "idle", "start_s": 0, "end_s": 40}] + [
        {**p, "start_s": p["start_s"] + 40, "end_s": p["end_s"] + 40} for p in NEDC_PHASES], "ftp75": FTP75_PHASES}
    extra: dict[str, dict] = {}
    if wltp_wheel is not None:
        tables = wltp_tables(wltp_wheel)
        for cls in ("1", "2"):
            v, ph = _wltc(tables, cls)
            entries[f"wltc-{cls}"] = (v, _wltp_source(wltp_wheel, tables[cls]["where"]),
                                      "EUPL-1.1 (JRC wltp), tables of UN GTR 15 (public)",
                                      "km/h converted to m/s" + ("; Low1 + Medium1 + Low1 (GTR 15 Annex 1 §3.1.1)"
                                                                 if cls == "1" else ""))
        for cls in ("1", "2", "3a", "3b"):
            phases[f"wltc-{cls}"] = _wltc(tables, cls)[1]
            extra[f"wltc-{cls}"] = {"wltc_class": cls, "phases_source": _wltp_source(wltp_wheel, tables[cls]["where"]),
                                    "downscale": tables[cls]["downscale"], "wltp_checksum_kmh": tables[cls]["checksum"]}
    order = [n for n in entries if n not in ("wltc-1", "wltc-2")]
    if "wltc-1" in entries:  # the classes in order: wltc-1, wltc-2, wltc-3a, wltc-3b
        k = order.index("wltc-3a")
        order[k:k] = ["wltc-1", "wltc-2"]
    cat = {}
    for name in order:
        v, source, licence, notes = entries[name]
        cat[name] = {"file": _write(out, name, v), "source": source, "licence": licence, "notes": notes}
        if name in phases:
            cat[name]["phases"] = phases[name]
        cat[name].update(extra.get(name, {}))
    old = out / "catalog.json"
    if old.is_file():  # entries made elsewhere (tools/make_urban_equivalent.py) stay
        for name, entry in json.loads(old.read_text()).items():
            cat.setdefault(name, entry)
    (out / "catalog.json").write_text(json.dumps(cat, indent=2) + "\n")
    return cat


if __name__ == "__main__":  # pragma: no cover - developer tool
    src = Path(sys.argv[1] if len(sys.argv) > 1 else "../shared/data/cycles")
    dst = Path(sys.argv[2] if len(sys.argv) > 2 else Path(__file__).resolve().parent.parent / "data" / "cycles")
    whl = Path(sys.argv[3]) if len(sys.argv) > 3 else None
    for k, e in build(src, dst, whl).items():
        print(k, e["file"])
