"""The laboratory's hub-dyno envelope as the rig sees it (papers A and B): the study behind reproduce's rows.

:func:`run` reads the envelope in the default rig file (one driven axle, and both: 4WD), paper B's
vehicle (the ``passat-2009`` preset), checks the road-load demand of NEDC, FTP-75 and WLTC 3b for
``passat-2009`` against the envelope, and draws paper B's figure — the envelope with the road load of a
typical car and operating points (in the full run also NEDC driven on the simulated rig).
:func:`tasks.reproduce.dyno.paper_dyno_rows` sets its :class:`EnvelopeStudy` beside paper B's values.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any


@dataclass
class EnvelopeStudy:
    """What :func:`run` found: the rig file's envelope and vehicle, the cycles' checks, the figure."""

    dyno: dict[str, Any]                 #: the default rig file's ``dyno`` section (per axle; [N m], [kW], [rpm], [s])
    continuous_total_4wd_kw: float       #: the continuous power of both axles on hub dynos [kW]
    vehicle: dict[str, Any]              #: the ``passat-2009`` preset's parameters
    checks: list[Any]                    #: :class:`tasks.rig.envelope.EnvelopeCheck` of NEDC, FTP-75, WLTC 3b
    png: bytes                           #: paper A Fig. 6, the envelope figure
    rig_runs: list[Any] = field(default_factory=list)  #: NEDC driven on the simulated rig (full run only)

    @property
    def fits_continuous(self) -> bool:
        return all(c.fits_continuous for c in self.checks)


def run(quick: bool) -> EnvelopeStudy:
    """The study's step: the rig file's envelope and passat-2009, the three cycles' road-load checks and the
    figure (``quick``: without NEDC driven on the simulated rig)."""
    from tasks.cycles import library_cycle
    from tasks.rig.envelope import Envelope, check_cycle
    from tasks.rig.envelope_plot import envelope_png
    from tasks.rig.params import load_rig_params
    from tasks.vehicle import load_vehicle

    params = load_rig_params()  # data/rigs/default.yaml
    d = params.dyno
    dyno = {k: getattr(d, k) for k in type(d).model_fields}
    total_4wd_kw = Envelope(params.with_(dyno={"driven_axles": 2}).dyno).describe()["continuous_total_kw"]
    veh = load_vehicle("passat-2009")
    cycles = [library_cycle(c) for c in ("nedc", "ftp75", "wltc-3b")]
    checks = [check_cycle(c, veh, params) for c in cycles]
    runs = []
    if not quick:
        from tasks.rig.runner import run_on_rig

        runs.append(run_on_rig(cycles[0], veh, rig_params=params))
    png = envelope_png(veh, params, runs=runs, cycles=cycles,
                       title="hub-dyno envelope per axle with passat-2009 (paper A Fig. 6)")
    return EnvelopeStudy(dyno, total_4wd_kw, veh.to_dict(), checks, png, runs)


__all__ = ["EnvelopeStudy", "run"]
