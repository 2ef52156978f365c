"""Beyond the papers: GTR 15's downscaling beside paper D's P3 (issue 37; :mod:`tasks.studies.downscaling`).

Measurements, not verdicts: no paper prints these numbers. The study's table and conclusion go on the
page as the section's own HTML, its cycles and JSON beside the page under ``downscaling/``.
"""

from __future__ import annotations

from tasks.reproduce.row import OURS, Context, Row

TITLE_DOWNSCALING = "Beyond the papers — WLTP downscaling beside P3 (GTR 15 Annex 1 §8)"
#: the question (issue 37's, not the dissertation's: the quote cell says the papers have no number here)
QUESTION = (OURS + " — issue 37 asks: for a low-power vehicle, the downscaled WLTC next to a P3 transformation of "
            "the WLTC meeting the same P_max; which keeps the excitation, and at what cost?")


def downscaling_rows(quick: bool, ctx: Context) -> list[Row]:
    """The study (``quick``: without the rig runs, so without fuel) as measured rows and the section's HTML."""
    from tasks.studies.downscaling import run, section_html

    out = ctx.out / "downscaling"
    study = run(rig=not quick, out_dir=out)
    ctx.section_html[TITLE_DOWNSCALING] = section_html(study)
    files = [str((out / "downscaling.json").relative_to(ctx.out))]
    o, d, p = study.rows
    rows = [Row("beyond", "GTR 15 §8 vs P3", "downscaling factor f_dsc", None, QUESTION, study.f_dsc, "", "measured",
                f"{study.vehicle}, {study.rated_power_kw:.0f} kW, r_max {study.r_max:.4f} on {study.cycle}",
                "measured", files)]
    for k, label in (("alpha", "α"), ("p_avg_w", "P_avg"), ("e_recup_j", "E_recup")):
        rows.append(Row("beyond", "GTR 15 §8 vs P3", f"{label}: downscaled / P3 against the original [%]", None,
                        "the same question (first row)",
                        f"{(d[k] / o[k] - 1) * 100:+.2f} / {(p[k] / o[k] - 1) * 100:+.2e}", "", "measured",
                        f"both at P_max {d['p_max_w']:.2f} kW (the original's {o['p_max_w']:.2f} kW)", "measured",
                        files))
    return rows  # the conclusion follows the section's table (section_html)


__all__ = ["TITLE_DOWNSCALING", "downscaling_rows"]
