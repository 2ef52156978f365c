"""Cross-check :mod:`tasks.regulation`'s downscaling against JRC's ``wltp`` (the wheel's own code).

``python -m tools.wltp_crosscheck WLTP_WHEEL [VEHICLE ...]`` (``pip download wltp==0.1.2a0 --no-deps``).
``wltp`` cannot be installed beside the product (0.1.2a0, the newest on PyPI's mirror, pins
``jsonschema<3``), so this loads three functions of the wheel's ``wltp/experiment.py`` —
``calcPower_required``, ``calcDownscaleFactor``, ``downscaleCycle`` — by themselves, with numpy, and runs
them on the same vehicles and class tables. Printed per vehicle: wltp's factor (its own coefficients,
rounding and inertia factor), ours (GTR 15's current ones), and the largest difference between
wltp's downscaled trace and ours at the same factor [km/h].
"""

from __future__ import annotations

import ast
import sys
import zipfile
from pathlib import Path

import numpy as np

from tasks.cycles import catalog, library_cycle
from tasks.regulation import downscale_trace_kmh, downscale_wltc, rated_power, wltc_class
from tasks.vehicle import load_vehicle, resistance_n

FUNCS = ("_shapes", "calcPower_required", "calcDownscaleFactor", "downscaleCycle")
DEFAULT_VEHICLES = ("data/vehicles/wltc-class1-example.yaml", "data/vehicles/wltc-class2-example.yaml",
                    "data/vehicles/wltc-class3-lowpower-example.yaml")


def wltp_functions(wheel: Path) -> dict:
    """The wheel's downscaling functions, compiled alone from its experiment.py."""
    with zipfile.ZipFile(wheel) as z:
        src = z.read("wltp/experiment.py").decode()
    tree = ast.parse(src)
    mod = ast.Module(body=[n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name in FUNCS], type_ignores=[])
    ns: dict = {"np": np}
    exec(compile(mod, "wltp/experiment.py", "exec"), ns)  # noqa: S102 - a developer tool running JRC's code
    return ns


def crosscheck(wheel: Path, spec: str) -> dict:
    fn = wltp_functions(wheel)
    veh = load_vehicle(spec)
    rated = rated_power(veh)
    ours = downscale_wltc(veh, rated, cap=False)
    name = wltc_class(veh, rated)["cycle"]
    entry = catalog()[name]
    v = library_cycle(name).speed_mps * 3.6
    a = np.append(np.diff(v), 0.0) / 3.6
    f0, f1, f2 = veh.f_roll_n, 0.0, veh.k_air / 3.6 ** 2  # F = f0 + f1 v + f2 v², v in km/h
    dsc = entry["downscale"]
    p_req = fn["calcPower_required"](v, a, None, veh.mass_kg, f0, f1, f2, 1.1)  # wltp 0.1.2a0's default f_inertial
    f_wltp = fn["calcDownscaleFactor"](p_req, dsc["p_max_values"], dsc["factor_coeffs"], dsc.get("v_max_split"),
                                       rated.power_w / 1e3, rated.v_max_mps * 3.6, 0.01)
    # our formula under wltp 0.1.2a0's rules (its draft coefficients, f_inertial 1.1, the trace's forward
    # difference at t_p, rounding to 1 decimal): if the factors then agree, the differences are those rules
    t_p = dsc["p_max_values"][0]
    v_p = v[t_p] / 3.6
    p_req_draft = (float(resistance_n(veh, v_p)) + 1.1 * veh.mass_kg * a[t_p]) * v_p
    coeffs = dsc["factor_coeffs"]
    if dsc.get("v_max_split") is not None:
        coeffs = coeffs[0] if rated.v_max_mps * 3.6 <= dsc["v_max_split"] else coeffs[1]
    f_draft = 0.0
    if coeffs is not None and p_req_draft / rated.power_w >= coeffs[0]:
        f_draft = round(coeffs[1] * p_req_draft / rated.power_w + coeffs[2], 1)
        f_draft = f_draft if f_draft > 0.01 else 0.0
    same = {}
    for f in {ours.f_dsc, f_wltp} - {0.0}:
        theirs = fn["downscaleCycle"](v, f, dsc["phases"])
        same[f] = float(np.max(np.abs(theirs - downscale_trace_kmh(v, f, tuple(dsc["phases"])))))
    return {"vehicle": veh.name, "cycle": name, "pmr": rated.power_w / veh.mass_kg, "f_dsc_ours": ours.f_dsc,
            "f_dsc_raw_ours": ours.f_dsc_raw, "f_dsc_wltp": float(f_wltp), "f_dsc_ours_under_wltp_rules": f_draft,
            "p_req_kw_wltp": float(p_req[dsc["p_max_values"][0]]), "p_req_kw_ours": ours.p_req_w / 1e3,
            "trace_max_diff_kmh": same}


if __name__ == "__main__":  # pragma: no cover - developer tool
    whl = Path(sys.argv[1])
    for s in sys.argv[2:] or DEFAULT_VEHICLES:
        print(crosscheck(whl, s))
