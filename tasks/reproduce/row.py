"""One reproduced quantity (:class:`Row`) and the run's :class:`Context`, in a module of their own.

The sections of ``equicycle reproduce`` (:mod:`tasks.reproduce.rows`, :mod:`tasks.reproduce.paper_c`,
:mod:`tasks.reproduce.paper_b`, :mod:`tasks.reproduce.beyond`, :mod:`tasks.reproduce.dyno`) build rows with
the helpers here (:func:`tight`, :func:`residual_row`, :func:`exact_row`); they import this module and nothing
imports them back, so the reproduce page has no import circle. Nothing below ``tasks/reproduce`` (a stage, a study) imports it:
a study returns its own typed result, and the reproduce page turns that into rows.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tasks.reproduce.data import Delivery

PAPER_D_VEHICLE = "paper-d"
#: a row with no number in the papers (ours only) says so in its quote cell
OURS = "ours: no number in the papers"

#: where a number comes from when the paper's own wording is not at hand
RESTATED_METHOD = "number as restated in METHOD.md {}"
RESTATED_ISSUE = "number as restated in issue 21 ({})"

#: the sections whose titles other modules need (a section's own HTML is keyed by its title)
TITLE_RECUPERATION = "Beyond the papers — recuperation energy on electrified vehicles (outlook §1.5)"
TITLE_LINK = "Beyond the papers — what delay can a rig link take? (outlook §1.5)"
TITLE_B = "Paper B — the rig link"
TITLE_A = "Paper A — the hub dyno's envelope (§4.2, Fig. 6), with paper B's vehicle"


@dataclass
class Row:
    """One reproduced quantity beside the paper's."""

    paper: str
    item: str  # the place: section, table or figure
    quantity: str
    paper_value: Any
    quote: str  # place: "the paper's wording verbatim" (tasks.reproduce.quotes), or OURS
    ours: Any
    tolerance: str
    kind: str  # tight | differs | qualitative | measured
    why: str
    verdict: str  # pass | fails | differs | holds | does not hold | measured
    files: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class Context:
    out: Path
    figures: dict[str, tuple[bytes, str]] = field(default_factory=dict)
    tables: dict[str, tuple[list[dict[str, Any]], str]] = field(default_factory=dict)
    data: Delivery | None = None
    notes: dict[str, Any] = field(default_factory=dict)
    #: a section's own HTML (its tables and figures), placed after its rows; keyed by the section's title
    section_html: dict[str, str] = field(default_factory=dict)
    #: work already under way in a process of its own (:class:`tasks.reproduce.step.Lane`: ``.get()``), keyed by
    #: the section's title
    pending: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.data is None:
            self.data = Delivery(self.out)


def half_unit(printed: str) -> float:
    """Half a unit of the last printed digit of ``printed`` ("41.8" → 0.05, "333" → 0.5)."""
    s = printed.strip()
    if "e" in s.lower():
        mant, exp = s.lower().split("e")
        return half_unit(mant) * 10 ** int(exp)
    return 0.5 * 10 ** -(len(s.split(".")[1]) if "." in s else 0)


def tight(paper: str, item: str, quantity: str, printed: str, ours: float, quote: Any,
          why: str = "same cycle, same vehicle, same definition", files: list[str] | None = None,
          exact: bool = False) -> Row:
    """Passes when |ours − paper| ≤ half a unit of the paper's last printed digit (``exact``: equal)."""
    pv = float(printed)
    tol = 0.0 if exact else half_unit(printed)
    ok = abs(float(ours) - pv) <= tol * (1 + 1e-12)
    return Row(paper, item, quantity, printed, str(quote), _num(ours), "= (exact)" if exact else f"±{tol:g}", "tight",
               why, "pass" if ok else "fails", files or [])


def _num(x: Any) -> Any:
    if isinstance(x, (float, np.floating)):
        return float(f"{float(x):.6g}")
    return x


def residual_row(paper: str, item: str, res: Any, paper_pct: tuple[float, float, float], quote: Any,
                 files: list[str] | None = None, extra_ok: bool = True, why: str = "") -> Row:
    """Tight "≤ the paper's" on each of |residual| α, β, γ [%] (the paper's printed triple), re-measured; modes
    and a_max kept too."""
    ours = [abs(float(res.rel_dev.get(k, 0.0))) * 100 for k in ("alpha", "beta", "gamma")]
    txt = ", ".join(f"{x:.2g}" for x in ours)
    bound, pv = list(paper_pct), ", ".join(f"{x:g}" for x in paper_pct)
    ok = all(o <= b * (1 + 1e-9) for o, b in zip(ours, bound)) and res.modes_kept and res.a_max_ok and extra_ok
    why = (why + "; " if why else "") + (f"re-measured on the output; modes kept: {res.modes_kept}, a_max kept: "
                                         f"{res.a_max_ok}; {res.method}, {res.solver_status}")
    return Row(paper, item, "|residual| α, β, γ [%]", pv, str(quote), txt, "≤ the paper's, each", "tight", why,
               "pass" if ok else "fails", files or [])


def exact_row(paper: str, item: str, quantity: str, printed: dict[str, float], ours: dict[str, float], quote: Any,
              why: str, files: list[str] | None = None) -> Row:
    """Tight and exact on several printed values at once (a table of parameters): every value equal."""
    same = all(float(ours[k]) == float(v) for k, v in printed.items())
    return Row(paper, item, quantity, ", ".join(f"{v:g}" for v in printed.values()), str(quote),
               ", ".join(f"{float(ours[k]):g}" for k in printed), "= (exact)", "tight", why,
               "pass" if same else "fails", files or [])


__all__ = ["OURS", "PAPER_D_VEHICLE", "RESTATED_ISSUE", "RESTATED_METHOD", "TITLE_A", "TITLE_B", "TITLE_LINK",
           "TITLE_RECUPERATION", "Context", "Row", "exact_row", "half_unit", "residual_row", "tight"]
