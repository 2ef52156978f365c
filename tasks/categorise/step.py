"""The categorise stage's step: :func:`stage_tpm`, a category's TPM (and grade chain) as the later stages read it.

It is the one way to get them: ``equicycle tpm build``, ``equicycle generate``, the order
(with the order's vehicle) and the refresh all call it, through the stage's single Prefect task
(:func:`tasks.categorise.prefect_tasks.stage_tpm_task`) where a flow runs it. The vehicle
matters: the drive statistics a category's rules read (α, β, γ, MTF, power, modes:
:data:`tasks.categorise.stats.VEHICLE_DEPENDENT`) are those of that vehicle, so the same
category can hold other drives, and has another TPM id, for another vehicle.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from equicycle.jsonable import jsonable
from tasks.categorise.categories import Rules
from tasks.categorise.tpm_store import category_grade_chain, get_or_build_tpm, summary, tpm_path
from tasks.ingest.warehouse import Warehouse, open_warehouse
from tasks.markov.tpm import TransitionMatrix
from tasks.vehicle import Vehicle, load_vehicle

if TYPE_CHECKING:
    from tasks.markov.road import GradeChain

#: the staged TPM's file name in ``out_dir``
TPM_FILE = "tpm.parquet"
#: the staged grade chain's file name in ``out_dir`` (with roads)
GRADE_CHAIN_FILE = "grade_chain.json"


@dataclass
class StagedTPM:
    """A category's TPM at a dataset version for a vehicle, and (with roads) its grade chain.

    tpm : the transition matrix (``tpm.meta`` holds its id, key and counts, ``reused``).
    path : its file: the staged copy in ``out_dir`` when one was given, else the warehouse's.
    vehicle : the name of the vehicle whose drive statistics chose the category's drives.
    grade_chain, grade_chain_path : the category's grade chain and its staged file (None without roads).
    """

    tpm: TransitionMatrix
    path: str
    vehicle: str
    grade_chain: GradeChain | None = None
    grade_chain_path: str | None = None

    @property
    def tpm_id(self) -> str:
        return str(self.tpm.meta["tpm_id"])

    @property
    def category(self) -> str:
        return str(self.tpm.meta["category"])

    @property
    def dataset_version(self) -> int:
        return int(self.tpm.meta["dataset_version"])

    @property
    def reused(self) -> bool:
        return bool(self.tpm.meta.get("reused"))

    def to_dict(self) -> dict[str, Any]:
        """The JSON form (``tpm build --json``, the order's manifest): the TPM's summary, its file, the
        vehicle, and the grade chain's file and size when there is one."""
        out = summary(self.tpm) | {"path": self.path, "vehicle": self.vehicle,
                                   "live_states": int(self.tpm.live_states().size),
                                   "speed_bin_mps": self.tpm.speed_bin_mps}
        if self.grade_chain is not None:
            out |= {"grade_chain_path": self.grade_chain_path, "grade_chain_roads": self.grade_chain.n_roads,
                    "grade_chain_road_km": self.grade_chain.road_m / 1e3}
        return jsonable(out)


def stage_tpm(warehouse: str | Warehouse | None, category: str, version: int | None = None, rules: Rules = None,
              vehicle: str | Vehicle = "paper-d", out_dir: str | Path | None = None, roads: bool = False,
              speed_bin_kmh: float = 1.0, accel_bin_mps2: float = 0.2, dask: Any = None) -> StagedTPM:
    """The TPM of ``category`` (built-in or of ``rules``) at dataset ``version`` (default: current) for
    ``vehicle``, built once per key and reused after (:func:`tasks.categorise.tpm_store.get_or_build_tpm`).

    With ``out_dir`` the TPM is also written there as ``tpm.parquet`` (an order's staging folder);
    with ``roads`` the category's grade chain is built too (and written as ``grade_chain.json`` in
    ``out_dir``). Raises :class:`~equicycle.errors.EmptyCategoryError` when the category has no
    drives, :class:`~equicycle.errors.InputError` for an unknown category or (with roads) one
    without graded drives. With ``dask`` a TPM that must be built is counted on that cluster.
    """
    wh = open_warehouse(warehouse)
    veh = load_vehicle(vehicle)
    tpm = get_or_build_tpm(wh, category, version, rules, speed_bin_kmh, accel_bin_mps2, veh, dask=dask)
    path = str(tpm.save(Path(out_dir) / TPM_FILE)) if out_dir is not None else tpm_path(wh, tpm.meta["tpm_id"])
    chain = chain_path = None
    if roads:
        chain = category_grade_chain(wh, category, tpm.meta["dataset_version"], rules, veh)
        if out_dir is not None:
            chain_path = str(chain.save(Path(out_dir) / GRADE_CHAIN_FILE))
    return StagedTPM(tpm, path, veh.name, chain, chain_path)


def category_speed_accel_histogram(wh: Any, category: str, version: int | None = None, rules: Rules = None,
                                   speed_bin_kmh: float = 1.0, accel_bin_mps2: float = 0.2,
                                   vehicle: str | Vehicle = "paper-d") -> dict[str, Any]:
    """Speed–acceleration frequency distribution of a category (from its TPM, built if needed).

    Returns ``{"tpm_id", "category", "dataset_version", "counts" (n_speed × n_accel int),
    "freq" (same, sums to 1), "speed_edges_mps", "accel_edges_mps2", "tpm"}``; compare a cycle
    with :func:`tasks.categorise.tpm_store.cycle_histogram` on the same grid.
    """
    from tasks.categorise.tpm_store import grid_edges, occupancy_grid

    tpm = stage_tpm(wh, category, version, rules, vehicle, speed_bin_kmh=speed_bin_kmh,
                    accel_bin_mps2=accel_bin_mps2).tpm
    counts = occupancy_grid(tpm)
    se, ae = grid_edges(tpm)
    return {"tpm_id": tpm.meta["tpm_id"], "category": category, "dataset_version": tpm.meta["dataset_version"],
            "counts": counts, "freq": counts / counts.sum(), "speed_edges_mps": se, "accel_edges_mps2": ae,
            "tpm": tpm}


__all__ = ["GRADE_CHAIN_FILE", "StagedTPM", "TPM_FILE", "category_speed_accel_histogram", "stage_tpm"]
