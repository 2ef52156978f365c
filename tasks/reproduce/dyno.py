"""Papers A and B: the laboratory's hub-dyno envelope as reproduce rows (from :mod:`tasks.studies.envelope`).

:func:`paper_dyno_rows` is called by :func:`tasks.reproduce.rows.paper_a` (a small hook): the envelope in
the default rig file against paper B's quoted values, paper B's vehicle (the ``passat-2009`` preset)
against METHOD §1's table, the three cycles' road-load demand inside the continuous envelope, and paper
B's figure (into ``ctx.figures["B-envelope"]``).
"""

from __future__ import annotations

from tasks.reproduce.row import RESTATED_METHOD, Context, Row
from tasks.studies.envelope import PAPER_B, PAPER_B_VEHICLE, QUOTE, run


def paper_dyno_rows(quick: bool, ctx: Context) -> list[Row]:
    """The rows; the figure goes into ``ctx.figures["B-envelope"]``."""
    st = run(quick)
    ours, got = st.ours, st.vehicle
    rows = [Row("B", "§ the laboratory's dynamometers", "per axle: T cont / mom [N m] to base rpm; P cont / mom [kW] "
                "to max rpm; base / max rpm", " / ".join(f"{PAPER_B[k]:g}" for k in PAPER_B), QUOTE,
                " / ".join(f"{ours[k]:g}" for k in PAPER_B), "= (exact)", "tight",
                "the default rig file's dyno section; the simulated rig clips the axle torque at it; momentary may "
                f"last {st.momentary_max_s:g} s in a row (an assumption: paper B gives no duration)",
                "pass" if ours == PAPER_B else "fails"),
            Row("B", "§ the laboratory's dynamometers", "4WD continuous power [kW]", "248", RESTATED_METHOD.format("§9")
                + " and issue 29 (248 kW continuous for four-wheel drive)",
                f"{st.continuous_total_4wd_kw:g}", "= (exact)", "tight", "dyno.driven_axles: 2 (both axles on hub dynos)",
                "pass" if st.continuous_total_4wd_kw == 248 else "fails")]
    rows.append(Row("B", "Table 1 (passat-2009)", "m, c_d, A_f, c_r, ρ_a, g, r_w",
                    ", ".join(f"{v:g}" for v in PAPER_B_VEHICLE.values()), RESTATED_METHOD.format("§1"),
                    ", ".join(f"{v:g}" for v in got.values()), "= (exact)", "tight",
                    "the passat-2009 preset (VW Passat Ecofuel DSG, 110 kW)", "pass" if got == PAPER_B_VEHICLE else "fails"))
    rows.append(Row("B", "the envelope figure", "NEDC / FTP-75 / WLTC 3b with passat-2009: peak axle torque [N m] / "
                    "power [kW] (road load)", "inside the continuous envelope",
                    "the figure draws the envelope with the road-load power of a typical car and the operating points "
                    "of three drivers (issue 29's summary of paper B's figure)",
                    "; ".join(f"{c.cycle} {c.peaks['peak_axle_torque_nm']:.0f} / {c.peaks['peak_axle_power_kw']:.1f}"
                              for c in st.checks), "inside the continuous envelope", "qualitative",
                    "paper B draws three drivers' operating points; here the three cycles' road-load demand"
                    + ("" if quick else " and NEDC driven on the simulated rig"),
                    "holds" if st.fits_continuous else "does not hold"))
    ctx.figures["B-envelope"] = (st.png, "Paper B's envelope figure: the hub dyno's continuous and momentary envelope "
                                         "per axle, the steady road load of passat-2009, the road-load demand of NEDC, "
                                         "FTP-75 and WLTC 3b" + ("" if quick else " and NEDC's operating points on the "
                                                                                 "simulated rig") + ".")
    return rows


__all__ = ["paper_dyno_rows"]
