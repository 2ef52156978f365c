"""The lab-rig stage: simulated chassis dyno / HIL rig, UDP rig link, drive quality, fuel study.

Public API (METHOD §8–9)::

    run_on_rig(cycle, vehicle, rig="simulated" | "udp://host:port", rig_params=None) -> RigRun
    rig_metrics(run) -> dict        # fuel, SAE J2951, tolerance-band violations (None if incomplete)
    store_run(run, warehouse=None)  # versioned Delta tables rig_runs / rig_traces
    fuel_study(cycles, vehicle)     # paper C §4: fuel ~ MTF components vs total MTF
"""

from tasks.rig.base import RigRun, cycle_sha256, drive
from tasks.rig.params import RigParams, load_rig_params
from tasks.rig.runner import make_rig, rig_metrics, run_on_rig
from tasks.rig.simulated import SimulatedRig

__all__ = ["RigRun", "RigParams", "SimulatedRig", "cycle_sha256", "drive", "load_rig_params", "make_rig",
           "rig_metrics", "run_on_rig"]
