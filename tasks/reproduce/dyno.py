"""``equicycle reproduce``'s rows and figure for the laboratory's hub-dyno envelope (paper A §4.2, Fig. 6).

:func:`paper_dyno_rows` is called by :func:`tasks.reproduce.rows.paper_a` (a small hook): the
envelope in the default rig file against paper A's printed values (§4.2 and the caption of its Fig. 6),
paper B's vehicle (the ``passat-2009`` preset) against paper B's Table 1 and its built-in ρ_air and g
(§2.1), and paper A's Fig. 6 — the envelope with the road load of a typical car and operating points
(here: the road-load demand of NEDC, FTP-75 and WLTC 3b for ``passat-2009``; in the full run also NEDC
driven on the simulated rig). What is measured comes from the study :func:`tasks.studies.envelope.run`;
the paper's values and the rows are here.
"""

from __future__ import annotations

from typing import Any

import tasks.reproduce.quotes as Q
from tasks.reproduce.row import Context, Row, exact_row
from tasks.studies.envelope import run

#: paper A's envelope per axle (§4.2, Fig. 6: 0–1000 rpm torque, 1000–2100 rpm power; 4WD 248 kW)
PAPER_A = {"continuous_torque_nm": 1180.0, "momentary_torque_nm": 2200.0, "continuous_power_kw": 124.0,
           "momentary_power_kw": 230.0, "base_rpm": 1000.0, "max_rpm": 2100.0}
PAPER_B = PAPER_A  # the name before issue 34 (the envelope is paper A's)
#: paper B's vehicle (VW Passat Ecofuel DSG): its Table 1 (m_v, c_d, A_f, c_r, r_w)
PAPER_B_TABLE1 = {"mass_kg": 1401.0, "cd": 0.32, "frontal_area_m2": 2.0, "cr": 0.01, "wheel_radius_m": 0.30}
#: paper B §2.1's built-in parameters of the dyno's road-force model (ρ_air, g)
PAPER_B_BUILT_IN = {"rho_air_kgpm3": 1.202, "g_mps2": 9.81}
PAPER_B_VEHICLE = {**PAPER_B_TABLE1, **PAPER_B_BUILT_IN}


def paper_dyno_rows(quick: bool, ctx: Context) -> list[Row]:
    """The rows; the figure goes into ``ctx.figures["A6"]``."""
    st = run(quick)  # the default rig file's envelope, passat-2009, the three cycles' checks, the figure
    return _envelope_rows(st) + _vehicle_rows(st) + [_figure(quick, ctx, st)]


def _envelope_rows(st: Any) -> list[Row]:
    d = st.dyno
    ours = {k: d[k] for k in PAPER_A}
    total = st.continuous_total_4wd_kw
    return [Row("A", "§4.2, Fig. 6 the laboratory's dynamometers", "per axle: T cont / mom [N m] to base rpm; P cont "
                "/ mom [kW] to max rpm; base / max rpm", " / ".join(f"{PAPER_A[k]:g}" for k in PAPER_A),
                str(Q.A_ENVELOPE), " / ".join(f"{ours[k]:g}" for k in PAPER_A), "= (exact)", "tight",
                "the default rig file's dyno section; the simulated rig clips the axle torque at it; momentary may "
                f"last {d['momentary_max_s']:g} s in a row (an assumption: paper A gives no duration)",
                "pass" if ours == PAPER_A else "fails"),
            Row("A", "§4.2 the laboratory's dynamometers", "4WD continuous power [kW]", "248", str(Q.A_4WD),
                f"{total:g}", "= (exact)", "tight", "dyno.driven_axles: 2 (both axles on hub dynos)",
                "pass" if total == 248 else "fails")]


def _vehicle_rows(st: Any) -> list[Row]:
    why = "the passat-2009 preset (VW Passat Ecofuel DSG, 110 kW)"
    veh = st.vehicle
    return [exact_row("B", "Table 1 (passat-2009)", "m_v, c_d, A_f, c_r, r_w", PAPER_B_TABLE1,
                      {k: veh[k] for k in PAPER_B_TABLE1}, Q.B_TABLE1, why),
            exact_row("B", "§2.1 built-in parameters (passat-2009)", "ρ_air, g", PAPER_B_BUILT_IN,
                      {k: veh[k] for k in PAPER_B_BUILT_IN}, Q.B_BUILT_IN,
                      why + "; not in Table 1: the dyno's own constants")]


def _figure(quick: bool, ctx: Context, st: Any) -> Row:
    """Paper A's Fig. 6 with three cycles' road-load demand (the full run: also NEDC on the simulated rig)."""
    checks = st.checks
    ctx.figures["A6"] = (st.png, "Paper A Fig. 6: the hub dyno's continuous and momentary envelope per axle, the "
                                 "steady road load of passat-2009, the road-load demand of NEDC, FTP-75 and WLTC 3b"
                                 + ("" if quick else " and NEDC's operating points on the simulated rig") + ".")
    return Row("A", "§4.2, Fig. 6", "NEDC / FTP-75 / WLTC 3b with passat-2009: peak axle torque [N m] / power [kW] "
               "(road load)", "inside the continuous envelope", str(Q.A_FIG6),
               "; ".join(f"{c.cycle} {c.peaks['peak_axle_torque_nm']:.0f} / {c.peaks['peak_axle_power_kw']:.1f}"
                         for c in checks), "inside the continuous envelope", "qualitative",
               "paper A draws three drivers' operating points on a simulated highway; here the three cycles' road-load "
               "demand" + ("" if quick else " and NEDC driven on the simulated rig"),
               "holds" if st.fits_continuous else "does not hold")


__all__ = ["PAPER_A", "PAPER_B", "PAPER_B_BUILT_IN", "PAPER_B_TABLE1", "PAPER_B_VEHICLE", "paper_dyno_rows"]
