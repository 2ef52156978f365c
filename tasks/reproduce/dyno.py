"""``equicycle reproduce``'s rows and figure for the laboratory's hub-dyno envelope (papers A and B).

:func:`paper_dyno_rows` is called by :func:`tasks.reproduce.rows.paper_a` (a small hook): the
envelope in the default rig file against paper B's quoted values, paper B's vehicle (the
``passat-2009`` preset) against METHOD §1's table, and paper B's figure — the envelope with the
road load of a typical car and operating points (here: the road-load demand of NEDC, FTP-75 and
WLTC 3b for ``passat-2009``; in the full run also NEDC driven on the simulated rig). What is
measured comes from the study :func:`tasks.studies.envelope.run`; the paper's values and the rows are here.
"""

from __future__ import annotations

from tasks.reproduce.row import RESTATED_METHOD, Context, Row
from tasks.studies.envelope import run

#: paper B's envelope per axle, as quoted (0–1000 rpm torque, 1000–2100 rpm power; 4WD 248 kW)
PAPER_B = {"continuous_torque_nm": 1180.0, "momentary_torque_nm": 2200.0, "continuous_power_kw": 124.0,
           "momentary_power_kw": 230.0, "base_rpm": 1000.0, "max_rpm": 2100.0}
#: paper B's vehicle (VW Passat Ecofuel DSG), METHOD §1's table
PAPER_B_VEHICLE = {"mass_kg": 1401.0, "cd": 0.32, "frontal_area_m2": 2.0, "cr": 0.01, "rho_air_kgpm3": 1.202,
                   "g_mps2": 9.81, "wheel_radius_m": 0.30}


#: paper B, verbatim (as quoted in issue 29)
QUOTE = ("In the speed range 0-1000 rpm the dynamometer can deliver 1180 Nm of continuous torque and up to 2200 Nm "
         "momentarily per axle. In the speed range 1000 - 2100 rpm the power is the limiting factor. The continuous "
         "power is 124 kW and up to 230 kW momentarily can be exerted per axle.")


def paper_dyno_rows(quick: bool, ctx: Context) -> list[Row]:
    """The rows; the figure goes into ``ctx.figures["B-envelope"]``."""
    st = run(quick)  # the default rig file's envelope, passat-2009, the three cycles' checks, the figure
    d = st.dyno
    ours = {k: d[k] for k in PAPER_B}
    rows = [Row("B", "§ the laboratory's dynamometers", "per axle: T cont / mom [N m] to base rpm; P cont / mom [kW] "
                "to max rpm; base / max rpm", " / ".join(f"{PAPER_B[k]:g}" for k in PAPER_B), QUOTE,
                " / ".join(f"{ours[k]:g}" for k in PAPER_B), "= (exact)", "tight",
                "the default rig file's dyno section; the simulated rig clips the axle torque at it; momentary may "
                f"last {d['momentary_max_s']:g} s in a row (an assumption: paper B gives no duration)",
                "pass" if ours == PAPER_B else "fails"),
            Row("B", "§ the laboratory's dynamometers", "4WD continuous power [kW]", "248", RESTATED_METHOD.format("§9")
                + " and issue 29 (248 kW continuous for four-wheel drive)",
                f"{st.continuous_total_4wd_kw:g}",
                "= (exact)", "tight", "dyno.driven_axles: 2 (both axles on hub dynos)",
                "pass" if st.continuous_total_4wd_kw == 248
                else "fails")]
    got = {k: st.vehicle[k] for k in PAPER_B_VEHICLE}
    rows.append(Row("B", "Table 1 (passat-2009)", "m, c_d, A_f, c_r, ρ_a, g, r_w",
                    ", ".join(f"{v:g}" for v in PAPER_B_VEHICLE.values()), RESTATED_METHOD.format("§1"),
                    ", ".join(f"{v:g}" for v in got.values()), "= (exact)", "tight",
                    "the passat-2009 preset (VW Passat Ecofuel DSG, 110 kW)", "pass" if got == PAPER_B_VEHICLE else "fails"))
    checks = st.checks
    fits = st.fits_continuous
    rows.append(Row("B", "the envelope figure", "NEDC / FTP-75 / WLTC 3b with passat-2009: peak axle torque [N m] / "
                    "power [kW] (road load)", "inside the continuous envelope",
                    "the figure draws the envelope with the road-load power of a typical car and the operating points "
                    "of three drivers (issue 29's summary of paper B's figure)",
                    "; ".join(f"{c.cycle} {c.peaks['peak_axle_torque_nm']:.0f} / {c.peaks['peak_axle_power_kw']:.1f}"
                              for c in checks), "inside the continuous envelope", "qualitative",
                    "paper B draws three drivers' operating points; here the three cycles' road-load demand"
                    + ("" if quick else " and NEDC driven on the simulated rig"),
                    "holds" if fits else "does not hold"))
    png = st.png
    ctx.figures["B-envelope"] = (png, "Paper B's envelope figure: the hub dyno's continuous and momentary envelope "
                                      "per axle, the steady road load of passat-2009, the road-load demand of NEDC, "
                                      "FTP-75 and WLTC 3b" + ("" if quick else " and NEDC's operating points on the "
                                                                              "simulated rig") + ".")
    return rows


__all__ = ["PAPER_B", "PAPER_B_VEHICLE", "QUOTE", "paper_dyno_rows"]
