"""One reproduced quantity (:class:`Row`) and the run's :class:`Context`, in a module of their own.

The sections of ``equicycle reproduce`` (:mod:`tasks.reproduce.rows`, :mod:`tasks.reproduce.beyond`,
:mod:`tasks.reproduce.dyno`) build rows; they import this module and nothing imports them back, so the
reproduce page has no import circle. Nothing below ``tasks/reproduce`` (a stage, a study) imports it:
a study returns its own typed result, and the reproduce page turns that into rows.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from tasks.reproduce.data import Delivery

#: where a number comes from when the paper's own wording is not at hand
RESTATED_METHOD = "number as restated in METHOD.md {}"
RESTATED_ISSUE = "number as restated in issue 21 ({})"

#: the sections whose titles other modules need (a section's own HTML is keyed by its title)
TITLE_RECUPERATION = "Beyond the papers — recuperation energy on electrified vehicles (outlook §1.5)"
TITLE_LINK = "Beyond the papers — what delay can a rig link take? (outlook §1.5)"
TITLE_B = "Paper B — the rig link"


@dataclass
class Row:
    """One reproduced quantity beside the paper's."""

    paper: str
    item: str  # the place: section, table or figure
    quantity: str
    paper_value: Any
    quote: str  # the paper's wording verbatim, or where the number is restated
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


__all__ = ["RESTATED_ISSUE", "RESTATED_METHOD", "TITLE_B", "TITLE_LINK", "TITLE_RECUPERATION", "Context", "Row"]
