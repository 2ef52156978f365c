"""The laboratory's hub-dyno envelope against paper B (papers A and B): the study behind reproduce's rows.

:func:`run` compares the envelope in the default rig file with paper B's quoted values and paper B's
vehicle (the ``passat-2009`` preset) with METHOD §1's table, checks the road-load demand of NEDC,
FTP-75 and WLTC 3b for ``passat-2009`` against the envelope, and draws paper B's figure — the
envelope with the road load of a typical car and operating points (in the full run also NEDC driven
on the simulated rig). :func:`tasks.reproduce.dyno.paper_dyno_rows` turns its :class:`EnvelopeStudy`
into the reproduce page's rows.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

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


@dataclass
class EnvelopeStudy:
    """What :func:`run` found: the rig file's envelope and vehicle beside paper B's, the cycles' checks, the figure."""

    ours: dict[str, float]               #: the default rig file's envelope, keys of :data:`PAPER_B`
    momentary_max_s: float               #: how long the momentary band may last in a row [s] (an assumption)
    continuous_total_4wd_kw: float       #: the continuous power of both axles on hub dynos [kW]
    vehicle: dict[str, float]            #: the ``passat-2009`` preset, keys of :data:`PAPER_B_VEHICLE`
    checks: list[Any]                    #: :class:`tasks.rig.envelope.EnvelopeCheck` of NEDC, FTP-75, WLTC 3b
    png: bytes                           #: paper B's envelope figure
    rig_runs: list[Any] = field(default_factory=list)  #: NEDC driven on the simulated rig (full run only)

    @property
    def fits_continuous(self) -> bool:
        return all(c.fits_continuous for c in self.checks)


def run(quick: bool) -> EnvelopeStudy:
    """The study's step: the envelope and vehicle against paper B, the three cycles' road-load checks and the
    figure (``quick``: without NEDC driven on the simulated rig)."""
    from tasks.cycles import library_cycle
    from tasks.rig.envelope import Envelope, check_cycle
    from tasks.rig.envelope_plot import envelope_png
    from tasks.rig.params import load_rig_params
    from tasks.vehicle import load_vehicle

    params = load_rig_params()  # data/rigs/default.yaml
    d = params.dyno
    ours = {k: getattr(d, k) for k in PAPER_B}
    total_4wd_kw = Envelope(params.with_(dyno={"driven_axles": 2}).dyno).describe()["continuous_total_kw"]
    veh = load_vehicle("passat-2009")
    got = {k: getattr(veh, k) for k in PAPER_B_VEHICLE}
    cycles = [library_cycle(c) for c in ("nedc", "ftp75", "wltc-3b")]
    checks = [check_cycle(c, veh, params) for c in cycles]
    runs = []
    if not quick:
        from tasks.rig.runner import run_on_rig

        runs.append(run_on_rig(cycles[0], veh, rig_params=params))
    png = envelope_png(veh, params, runs=runs, cycles=cycles,
                       title="hub-dyno envelope per axle with passat-2009 (paper B's figure)")
    return EnvelopeStudy(ours, d.momentary_max_s, total_4wd_kw, got, checks, png, runs)


__all__ = ["PAPER_B", "PAPER_B_VEHICLE", "QUOTE", "EnvelopeStudy", "run"]
