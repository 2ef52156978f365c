"""The dissertation's own words, each a short quotation with its place, that the reproduce page's rows stand
beside (the dissertation: P. Nyberg, Linköping Studies in Science and Technology, Dissertations No. 1669, 2015).

A :class:`Quote` renders as ``place: "text"``; ``text`` may be several verbatim fragments joined by " … ",
each found in the dissertation in that order. :func:`normalise` makes the dissertation's text extraction
(LaTeX formulas, tab-separated tables) and a quotation (Unicode: α, ·, 10⁻⁵) comparable, and
:func:`find` says whether a quotation's fragments are in a text; ``tests/test_reproduce_quotes.py``
checks every quotation here, and every tight row's, against the dissertation's text where it is present.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

#: the file name of the dissertation's text beside the project (``../shared/papers/``)
DISSERTATION_TXT = "nyberg-2015-dissertation.txt"


@dataclass(frozen=True)
class Quote:
    """A quotation: ``place`` (paper, section, table or figure) and the verbatim ``text``."""

    place: str
    text: str

    def __str__(self) -> str:
        return f'{self.place}: "{self.text}"'

    def plus(self, note: str) -> str:
        """The quotation followed by a note of ours (outside the quotation marks)."""
        return f"{self} ({note})"


_GREEK = {"alpha": "α", "beta": "β", "gamma": "γ", "rho": "ρ", "tau": "τ", "psi": "ψ", "epsilon": "ε",
          "theta": "θ", "Theta": "Θ", "cdot": "·", "%": "%", "le": "≤", "leq": "≤"}
_SUP = str.maketrans("⁰¹²³⁴⁵⁶⁷⁸⁹⁻", "0123456789-")
_DROP = re.compile(r"\\(?:text|rm|mathrm|mathbf|operatorname|bar|overline|left|right)\b|[${}~]|\\[ ,;!]")


def normalise(s: str) -> str:
    """One spelling for the dissertation's LaTeX and a quotation's Unicode: no ``$``, braces, ``\\rm``/``\\text``,
    bars or macrons; Greek and ``\\cdot`` as characters; superscripts as ``^``; no space before ``%,.;:)`` or
    after ``(`` and ``_``; every run of whitespace one space."""
    s = s.replace("\u0304", "")  # the combining macron of F̄
    s = re.sub(r"[⁰¹²³⁴⁵⁶⁷⁸⁹⁻]+", lambda m: "^" + m.group(0).translate(_SUP), s)
    s = re.sub(r"\\([A-Za-z]+|%)", lambda m: _GREEK.get(m.group(1), m.group(0)), s)
    s = _DROP.sub(" ", s)
    s = re.sub(r"\s+", " ", s)
    s = re.sub(r"\s*([_^])\s*", r"\1", s)
    s = re.sub(r"\s+([%,.;:)])", r"\1", s)
    s = re.sub(r"\s*·\s*", " · ", s)
    s = re.sub(r"\(\s+", "(", s)
    return s.strip()


def fragments(quote: str) -> list[list[str]]:
    """The quoted parts of a row's ``quote`` (between double quotes), each split at " … " into pieces."""
    return [[p.strip() for p in part.split("…") if p.strip()] for part in re.findall(r'"([^"]+)"', quote)]


def find(text_normalised: str, quote: str) -> list[str]:
    """The pieces of ``quote`` not found in ``text_normalised`` (each part's pieces in order); empty: all found."""
    missing = []
    for pieces in fragments(quote):
        at = 0
        for p in pieces:
            i = text_normalised.find(normalise(p), at)
            if i < 0:
                missing.append(p)
            else:
                at = i + len(normalise(p))
    return missing


def dissertation_path(start: Path | None = None) -> Path | None:
    """The dissertation's text: ``$EQUICYCLE_PAPERS/…`` or ``../shared/papers/…`` from the project (or from
    the folder above a worktree); None when it is not on this machine."""
    import os

    here = (start or Path(__file__)).resolve()
    cands = [Path(os.environ["EQUICYCLE_PAPERS"]) / DISSERTATION_TXT] if os.environ.get("EQUICYCLE_PAPERS") else []
    cands += [p / "shared" / "papers" / DISSERTATION_TXT for p in here.parents]
    return next((p for p in cands if p.is_file()), None)


# ------------------------------------------------------------------------------------- paper D
D_NEDC_ABG = Quote("paper D §6.1", "(α_NEDC, β_NEDC, γ_NEDC) = (317.1, 0.86, 0.11)")
D_IDLE = Quote("paper D §6.1, Computational Complexity", "However, 333 of these are in idle")
D_POWER = Quote("paper D §6.3", "E_recup = 1.33 MJ, the maximum power is P_max = 41.8 kW, and the average power "
                "is P_avg = 3.66 kW")
D_FTP_ABG = Quote("paper D §6.2", "(α_FTP75, β_FTP75, γ_FTP75) = (223.3, 0.79, 0.15)")
D_MEAN_SPEED = Quote("paper D §6.2, Transforming NEDC to FTP75", "the mean speed in the FTP75 is higher than in "
                     "the NEDC, (34.1 vs 33.6 km/h)")
D_P1_FREE = Quote("paper D §6.1, Computational Complexity", "the number of optimization variables that the method "
                  "can change freely, considering the constraints, are 870")
D_P1_COUNTS = Quote("paper D §6.1, Computational Complexity", "there are 2400 inequality and 3 equality constraints")
D_P1_INEQ = Quote("paper D §6.1, Computational Complexity", "this results in 1220 different inequality constraints … "
                  "additional 1220 different inequality constraints")
D_P1_RES = Quote("paper D §6.1", "have a difference of (1.3 · 10⁻⁵, 9.6 · 10⁻⁵, 0.02) % in the characterizing "
                 "measures")
D_P2_FTP_RES = Quote("paper D §6.2, Transforming FTP75 to NEDC", "(3.5 · 10⁻⁵, 2.8 · 10⁻⁵, 0.0054) %")
D_P2_NEDC_RES = Quote("paper D §6.2, Transforming NEDC to FTP75", "(1.6 · 10⁻⁴, 1.3 · 10⁻⁴, 2.8 · 10⁻⁴) %")
D_FIG5_RES = Quote("paper D §6.2, Real-world driving cycle (Fig. 5)", "(2.2 · 10⁻⁴, 0.01, 0.009) %")
D_FIG5_ABG = Quote("paper D §6.2, Real-world driving cycle (Fig. 5)", "(α, β, γ) = (332.0, 0.855, 0.111)")
D_FTP_REDUCED = Quote("paper D §6.2, Transforming NEDC to FTP75", "To fulfill the constraints the vehicle speed need "
                      "to be reduced during the traction regions")
D_P3 = Quote("paper D §6.3", "P_max = 38.81 kW, P_avg = 4.000 kW, and E_recup = 1.597 MJ")
D_P3_DEV = Quote("paper D §6.3", "For the average power and amount of recuperative energy, which are equality "
                 "constraints the deviation are 0.0027 % and 0.009 %")
D_P3_RES = Quote("paper D §6.3", "(0.006, 1.6 · 10⁻⁶, 0.05) %")
D_SOLVE = Quote("paper D §6", "each problem instances takes around 1-2 minutes to solve")
D_TABLE1 = Quote("paper D Table 1", "A_f = 2.15 … c_d = 0.4 … c_r = 0.013 … m = 1600 … ρ_a = 1.29 … g = 9.81")
D_P1_P2_SAME = Quote("paper D §4.2", "Problems P1 and P2 are the same as in (Nyberg et al., 2013)")

# ------------------------------------------------------------------------------------- paper C
C_MIXED_RES = Quote("paper C §6 (Mixed)", "0.06%, 0.003%, and 0.001% for the MTF components")
C_URBAN_RES = Quote("paper C §6 (Urban)", "the EqDC_urban has the relative differences of 0.03%, 0.002%, and 0.001%")
C_SHORT_RES = Quote("paper C §6 (Short)", "the EqDC_short (solid line) has the relative differences of 0.008%, "
                    "0.001%, and 0.001%")
C_MIXED_CDC = Quote("paper C §6 (Mixed)", "4%, 1%, and 17% for the MTF components")
C_URBAN_CDC = Quote("paper C §6 (Urban)", "the CDC_urban has the relative difference compared to the NEDC of 1%, 1%, "
                    "and 11%")
C_SHORT_CDC = Quote("paper C §6 (Short)", "The CDC_short (dashed line) has the relative difference compared to the "
                    "NEDC of 1%, 1%, and 21%")
C_STEPS = Quote("paper C §5.4", "the speed points within the traction regions are altered iteratively … the speed "
                "points at the start or end of each traction region … keeping the average speed")
C_LONGER = Quote("paper C §6 (about Mixed)", "the distance is somewhat higher in EqDC_mixed compared to CDC_mixed, "
                 "see second row, since the β in (11) needs to be raised in the transformation")
C_IDLE_KEPT = Quote("paper C §6", "the idling time is not changed in the transformation step")
C_FLEET = Quote("paper C §5.1", "a set of 466 drives from a test in the western parts of Sweden")
C_TABLE2 = Quote("paper C Table 2", "Urban … 328 … Mixed … 133 … Highway … 5")
C_TABLE3 = Quote("paper C Table 3", "Short … 409 … Medium … 42 … Long … 15")
C_TABLE1 = Quote("paper C Table 1", "A_f = 2.15 … c_d = 0.4 … c_r = 0.013 … m = 1600 … r_w = 0.3 … ρ_a = 1.29 … "
                 "g = 9.81")
C_R2 = Quote("paper C §4.2", "for the MTF components and the total MTF are 0.68 and 0.09, respectively")
C_MAPE = Quote("paper C §4.2", "are 0.026 and 0.048, respectively")
C_COEF = Quote("paper C §4.2", "(b_0, b_1, b_2, b_3) = (0.3982, -0.2038, 0.3558, 0.3379) and in (16) are "
               "(b'_0, b'_1) = (0.6671, 0.2335)")
C_TRUSTED = Quote("paper C §4.2", "the total MTF has too low correlation to the fuel consumption to be trusted")
C_PROFILES = Quote("paper C §4.1", "the resulting speed profiles were used to calculate the MTF and its components")
C_SHORT_CAT = Quote("paper C Table 3", "Short … 0 < x_tot ≤ 14")
#: Table 4's rows as the paper prints them (the row label and its seven cells: NEDC, EqDC_mixed, CDC_mixed,
#: EqDC_urban, CDC_urban, EqDC_short, CDC_short)
C_TABLE4 = {
    "mtf": Quote("paper C Table 4", "MTF comp. 176, 175, 178 176, 175, 178 183,173,210 176, 175, 178 178, 172, 197 "
                 "176, 175, 178 177,172,215"),
    "distance_km": Quote("paper C Table 4", "Distance 11.01 10.52 10.05 5.94 5.47 4.07 3.77 km"),
    "mean_pos_speed_kmh": Quote("paper C Table 4", "Mean pos. vel. 44.66 48.13 45.96 45.70 42.05 33.92 31.39"),
    "std_speed_kmh": Quote("paper C Table 4", "Std. vel. 31.03 30.03 31.25 30.57 30.91 29.18 28.98"),
    "mean_pos_accel": Quote("paper C Table 4", "Mean pos. acc. 0.59 0.46 0.53 0.41 0.47 0.69 0.54"),
    "std_accel": Quote("paper C Table 4", "Std. acc. 0.43 0.71 0.58 0.69 0.52 0.67 0.54"),
    "idle_pct": Quote("paper C Table 4", "Perc. idle 27 12 12 18 18 24 24 %"),
}
C_FIG1 = Quote("paper C Fig. 1", "Real-world driving cycle with marked traction regions")
C_FIG2 = Quote("paper C Fig. 2", "NEDC with marked traction regions")

# ------------------------------------------------------------------------------------- papers A, B
A_ENVELOPE = Quote("paper A §4.2, Fig. 6 caption", "In the speed range 0-1000 rpm the dynamometer can deliver 1180 Nm "
                   "of continuous torque and up to 2200 Nm momentarily per axle. In the speed range 1000 - 2100 rpm the "
                   "power is the limiting factor. The continuous power is 124 kW and up to 230 kW momentarily can be "
                   "exerted per axle.")
A_4WD = Quote("paper A §4.2", "for four wheel driven vehicles the continuous power that the vehicle can either be "
              "braked or propelled by is 248 kW")
A_FIG6 = Quote("paper A §4.2", "The operating points (torque vs speed) from three tests with different drivers are "
               "also shown")
B_TABLE1 = Quote("paper B Table 1 (m_v, c_d, A_f, c_r, r_w)", "1 401 kg … 0.320 … 2.0 m^2 … 0.01 … 0.3 m")
B_BUILT_IN = Quote("paper B §2.1, Vehicle dynamics parameters", "Air density (1.202 kg/m³ … Gravitational "
                   "acceleration (9.81 m/s^2)")
B_TABLE4 = {"packets": Quote("paper B Table 4", "Number of Packets 1 000 000"),
            "min_ms": Quote("paper B Table 4", "Min delay 0.20 ms"),
            "max_ms": Quote("paper B Table 4", "Max delay 2.17 ms"),
            "median_ms": Quote("paper B Table 4", "Median delay 0.22 ms"),
            "drops": Quote("paper B Table 4", "Dropped packets none"),
            "spikes": Quote("paper B Table 4", "Spikes above 0.5 ms 18"),
            "p999_ms": Quote("paper B §3.1", "99.9 percent of the packages had a delay of 0.27 ms or faster"),
            "reorders": Quote("paper B §3.1", "No packets were received in the wrong order")}
B_PACKET = Quote("paper B Table 3", "time_t send_sec … suseconds_t send_usec … time_t recv_sec … suseconds_t "
                 "recv_usec … long counter … float data[70]")
B_LOOP = Quote("paper B §4", "The maximum delay is shorter than the simulation loop time")
B_LOOP_MS = Quote("paper B §3.1", "the largest obtained packet delay was 2.17 ms and a complete simulation loop is 5 ms")
B_FIG8 = Quote("paper B §3.1", "The round trip times for one of these test can be seen in Figure 8")

# ------------------------------------------------------------------------------------- outlook
OUTLOOK_RECUPERATION = Quote("§1.5 Outlook", "the sensitivity of the sizing of the energy buffer or the fuel "
                             "consumption in a hybrid electric vehicle, of the recuperation energy can be evaluated by "
                             "changing the available recuperation energy in the driving cycle")


def all_quotes() -> dict[str, Quote]:
    """Every quotation constant of this module by name (the test checks each against the dissertation)."""
    out: dict[str, Quote] = {}
    for k, v in globals().items():
        if isinstance(v, Quote):
            out[k] = v
        elif isinstance(v, dict) and v and all(isinstance(x, Quote) for x in v.values()):
            out.update({f"{k}[{kk}]": x for kk, x in v.items()})
    return out
