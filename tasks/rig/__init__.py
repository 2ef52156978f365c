"""The lab-rig stage: simulated chassis dyno / HIL rig, UDP rig link, drive quality.

The stage's step is :func:`~tasks.rig.step.drive_and_record` (drive one cycle on a rig and record
the run); its result type is :class:`~tasks.rig.step.RigResult`. The CLI (``equicycle rig run``),
the stage's Prefect task (:func:`tasks.rig.prefect_tasks.rig_run_task`) and the order flow call it.

Public API (METHOD §8–9)::

    drive_and_record(cycle, vehicle, rig, rig_params, trace=...) -> RigResult   # the step
    run_on_rig(cycle, vehicle, rig="simulated" | "udp://host:port[?key-file=F]", rig_params=None) -> RigRun
    rig_metrics(run) -> dict        # fuel, SAE J2951, tolerance-band violations (None if incomplete)
    make_rig(rig) -> Rig            # SimulatedRig, or UdpRig for a udp:// address
    UdpRig, RigServer               # the UDP link's client and server (docs/rig_protocol.md)
    store_run(run, warehouse=None)  # versioned Delta tables rig_runs / rig_traces (tasks.rig.store)

``store_run`` stays in its module (it pulls in the warehouse); the names above are exported here.
The studies that drive the rig (fuel against MTF, recuperation, the link study, the dyno envelope
against paper B) are a layer above the stages: :mod:`tasks.studies`.
"""

from tasks.rig.base import RigRun, cycle_sha256, drive
from tasks.rig.params import RigParams, load_rig_params
from tasks.rig.runner import make_rig, rig_metrics, run_on_rig
from tasks.rig.server import RigServer
from tasks.rig.simulated import SimulatedRig
from tasks.rig.step import RigResult, drive_and_record, rig_failure
from tasks.rig.udp import UdpRig

__all__ = ["RigResult", "RigRun", "RigParams", "RigServer", "SimulatedRig", "UdpRig", "cycle_sha256", "drive",
           "drive_and_record", "load_rig_params", "make_rig", "rig_failure", "rig_metrics", "run_on_rig"]
