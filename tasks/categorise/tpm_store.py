"""TPM per category as a versioned artifact in the warehouse.

Key and id
----------
A TPM is keyed by (category definition hash, dataset version, speed bin [km/h], acceleration bin
[m/s²], Δt [s]); ``tpm_id`` = sha256[:16] of that key as canonical JSON. The file is
``<warehouse>/tpm/<tpm_id>.parquet`` (:meth:`tasks.markov.tpm.TransitionMatrix.save`), and the
Delta table ``tpm_index`` (schema :data:`schemas.stats.TPM_INDEX_SCHEMA`) holds one row per id
with its metadata. :func:`get_or_build_tpm` loads the stored TPM when the key is already built
(same id and the file exists) and otherwise builds, saves and indexes it. Because dataset
versions are immutable, pinning an older ``version`` rebuilds exactly the TPM of that version
(same members, same samples, same counts, same id).

The TPM files live in the warehouse's own storage: a local folder, or an object store through
pyarrow's filesystems (``s3://…``; credentials and endpoint from the environment, as for the
Delta tables), so a warehouse on S3 holds its TPMs beside its tables.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterator
from datetime import UTC, datetime
from typing import Any

import numpy as np
import numpy.typing as npt
import pyarrow as pa
import pyarrow.compute as pc

from equicycle.errors import EmptyCategoryError, InputError
from equicycle.units import KMH_PER_MPS
from schemas.stats import TPM_INDEX_SCHEMA
from tasks.categorise.categories import Rules, categorise
from tasks.categorise.rules import definition_hash, definitions, resolve
from tasks.categorise.stats import _dataset_version, vehicle_hash
from tasks.categorise.store import append_table, read_table
from tasks.categorise.tpm_counts import counts_path, load_counts, save_counts
from tasks.markov.tpm import TransitionMatrix, file_exists, forward_accel
from tasks.markov.tpm_counts import TransitionCounts, count_on_dask, count_transitions, empty_counts
from tasks.vehicle import Vehicle, load_vehicle

INDEX = "tpm_index"
#: drives read and counted at a time when a TPM is built (bounded memory; the TPM does not depend on it)
DRIVES_PER_CHUNK = 2000


def tpm_path(wh: Any, tpm_id: str) -> str:
    """Where the TPM ``tpm_id`` is stored: ``<warehouse root>/tpm/<tpm_id>.parquet`` (path or URI)."""
    return f"{str(wh.root).rstrip('/')}/tpm/{tpm_id}.parquet"


def tpm_id_of(category_hash: str, dataset_version: int, speed_bin_kmh: float, accel_bin_mps2: float,
              dt_s: float = 1.0) -> str:
    """sha256[:16] of the TPM key (canonical JSON)."""
    key = {"category_hash": category_hash, "dataset_version": int(dataset_version),
           "speed_bin_kmh": float(speed_bin_kmh), "accel_bin_mps2": float(accel_bin_mps2), "dt_s": float(dt_s)}
    return hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]


def tpm_index(wh: Any) -> pa.Table:
    """The ``tpm_index`` table (one row per built TPM; empty if none)."""
    tab = read_table(wh, INDEX, TPM_INDEX_SCHEMA)
    return tab.sort_by([("built_at", "ascending")])


def _index_row(wh: Any, tpm_id: str) -> dict[str, Any] | None:
    tab = read_table(wh, INDEX, TPM_INDEX_SCHEMA)
    tab = tab.filter(pc.equal(tab["tpm_id"], tpm_id))
    return tab.to_pylist()[0] if tab.num_rows else None


def load_tpm(wh: Any, tpm_id: str) -> TransitionMatrix:
    """The stored TPM ``tpm_id``; :class:`InputError` naming the known ids if there is none."""
    path = tpm_path(wh, tpm_id)
    if not file_exists(path):
        known = read_table(wh, INDEX, TPM_INDEX_SCHEMA, columns=["tpm_id"])["tpm_id"].to_pylist()
        raise InputError(f"no TPM {tpm_id!r} in warehouse {wh.root}; built: {sorted(set(known)) or 'none'} "
                         "(build one with `equicycle tpm build --category NAME`)", where=wh.root, tpm_id=tpm_id)
    return TransitionMatrix.load(path)


def stored_tpm_path(wh: Any, category: str, version: int | None = None, rules: Rules = None,
                    speed_bin_kmh: float = 1.0, accel_bin_mps2: float = 0.2, vehicle: str | Vehicle = "paper-d",
                    dt_s: float = 1.0) -> str | None:
    """Where :func:`get_or_build_tpm` would load this TPM from, or None when it would have to build
    (and write) it: lets a caller on read-only storage know before any work starts."""
    defs = definitions(rules)
    canon = resolve(category, defs, where="tpm build")
    chash = definition_hash(canon, vehicle_hash(load_vehicle(vehicle)))
    tid = tpm_id_of(chash, _dataset_version(wh, version), speed_bin_kmh, accel_bin_mps2, dt_s)
    path = tpm_path(wh, tid)
    return str(path) if file_exists(path) and _index_row(wh, tid) is not None else None


def get_or_build_tpm(wh: Any, category: str, version: int | None = None, rules: Rules = None,
                     speed_bin_kmh: float = 1.0, accel_bin_mps2: float = 0.2, vehicle: str | Vehicle = "paper-d",
                     dt_s: float = 1.0, dask: Any = None) -> TransitionMatrix:
    """The TPM of ``category`` at dataset ``version`` (default: current), built once per key; with
    ``dask`` (``"local"``, an address or a client) its drive chunks are read and counted on the
    cluster's workers and the counts summed here (:func:`count_drives_on_dask`: the same TPM).

    ``meta`` holds tpm_id, category, category_hash, definition, dataset_version, n_drives,
    n_samples, n_transitions, n_states (visited), bins, dead_end_policy and ``reused`` (True when
    loaded from the store). Raises :class:`InputError` for an unknown or empty category.
    """
    defs = definitions(rules)
    canon = resolve(category, defs, where="tpm build")
    veh = load_vehicle(vehicle)
    chash = definition_hash(canon, vehicle_hash(veh))
    dv = _dataset_version(wh, version)
    tid = tpm_id_of(chash, dv, speed_bin_kmh, accel_bin_mps2, dt_s)
    path = tpm_path(wh, tid)
    if file_exists(path) and _index_row(wh, tid) is not None:
        tpm = TransitionMatrix.load(path)
        tpm.meta["reused"] = True
        return tpm
    members = categorise(wh, rules, dv, veh, categories=[category])[category]
    if not members:
        raise EmptyCategoryError(f"category {category!r} has no drives at dataset version {dv}; check the rules or "
                         "ingest more drives (`equicycle categorise` shows the counts)", where="tpm build",
                         category=category, dataset_version=dv)
    ids_hash = _ids_hash(members)
    meta = {"tpm_id": tid, "category": category, "category_hash": chash, "definition": canon, "dataset_version": dv,
            "drive_ids_sha256": ids_hash, "vehicle": veh.name}
    tpm, counts, base = _counted(wh, members, dv, chash, speed_bin_kmh, accel_bin_mps2, dt_s, meta, dask)
    save_counts(counts_path(path), counts, {"tpm_id": tid, "dataset_version": dv, "category_hash": chash,
                                            "drive_ids_sha256": ids_hash, "base_tpm_id": base})
    tpm.save(path)
    m = tpm.meta
    row = {"tpm_id": tid, "category": category, "category_hash": chash,
           "definition": json.dumps(canon, sort_keys=True), "dataset_version": dv,
           "speed_bin_kmh": float(speed_bin_kmh), "accel_bin_mps2": float(accel_bin_mps2),
           "n_drives": m["n_drives"], "n_samples": m["n_samples"], "n_transitions": m["n_transitions"],
           "n_states": m["n_states"], "path": str(path), "built_at": datetime.now(UTC)}
    if _index_row(wh, tid) is None:
        append_table(wh, INDEX, pa.Table.from_pylist([row], schema=TPM_INDEX_SCHEMA), TPM_INDEX_SCHEMA,
                     meta={"equicycle.tpm_id": tid})
    tpm.meta["reused"] = False
    return tpm


#: drive chunks per Dask worker when a TPM is counted on a cluster (at most DRIVES_PER_CHUNK drives each;
#: each chunk is one warehouse read, and fewer, larger reads measured faster: bench/ingest_dask.py)
CHUNKS_PER_WORKER = 1


def chunk_speeds(wh: Any, version: int, drive_ids: list[str]) -> list[npt.NDArray[np.float64]]:
    """The speed traces [m/s] of ``drive_ids`` at dataset ``version`` (on a Dask worker: one chunk's read)."""
    return [v for _, v in wh.iter_drive_speeds(version, drive_ids=drive_ids)]


def count_drives_on_dask(wh: Any, version: int, members: list[str], dask: Any, dt_s: float = 1.0,
                         speed_bin_kmh: float = 1.0, accel_bin_mps2: float = 0.2) -> TransitionCounts:
    """The summed :class:`~tasks.markov.tpm_counts.TransitionCounts` of the drives ``members`` at dataset
    ``version`` (a category's, or a night's new ones), cut into chunks of drives that the workers of
    ``dask`` read from the warehouse and count."""
    from functools import partial

    from equicycle.cluster import dask_client, n_workers

    with dask_client(dask) as client:
        n_chunks = max(CHUNKS_PER_WORKER * n_workers(client), -(-len(members) // DRIVES_PER_CHUNK))
        size = max(1, -(-len(members) // n_chunks))
        loads = [partial(chunk_speeds, wh, version, members[k:k + size]) for k in range(0, len(members), size)]
        return count_on_dask(loads, client, dt_s=dt_s, speed_bin_kmh=speed_bin_kmh, accel_bin_mps2=accel_bin_mps2)


def drive_chunks(wh: Any, dv: int, ids: list[str], size: int = DRIVES_PER_CHUNK) -> Iterator[list[Any]]:
    """The speed traces [m/s] of drives ``ids`` at dataset version ``dv`` in lists of ``size`` drives: one
    pass over the samples a file at a time (:meth:`~tasks.ingest.warehouse.Warehouse.stream_drives`),
    else ``size`` drives read at a time. A TPM does not depend on the drives' order or chunks."""
    if hasattr(wh, "stream_drives"):
        chunk: list[Any] = []
        for _, c in wh.stream_drives(dv, ids, columns=("speed_mps",)):
            chunk.append(c["speed_mps"])
            if len(chunk) == size:
                yield chunk
                chunk = []
        if chunk:
            yield chunk
        return
    for k in range(0, len(ids), size):  # one chunk of samples in memory at a time
        yield [v for _, v in wh.iter_drive_speeds(dv, drive_ids=ids[k:k + size])]


def _ids_hash(drive_ids: list[str]) -> str:
    """sha256[:16] of the sorted drive ids, one a line: which drives a TPM counts."""
    return hashlib.sha256("\n".join(drive_ids).encode()).hexdigest()[:16]


def _counted(wh: Any, members: list[str], dv: int, chash: str, speed_bin_kmh: float, accel_bin_mps2: float,
             dt_s: float, meta: dict[str, Any], dask: Any = None
             ) -> tuple[TransitionMatrix, TransitionCounts, str | None]:
    """(TPM, counts, the id of the TPM whose counts it extends or None) of ``members`` at dataset version
    ``dv``: the latest earlier counts of this category definition and bins plus those of the drives added
    since (:func:`base_counts`), or, without a usable base, all members counted. The drives are counted
    ``DRIVES_PER_CHUNK`` at a time in this process, or on the workers of ``dask``
    (:func:`count_drives_on_dask`); counts add up, so either gives the same TPM."""
    def count(ids: list[str]) -> TransitionCounts:
        if dask is not None:
            return count_drives_on_dask(wh, dv, ids, dask, dt_s, speed_bin_kmh, accel_bin_mps2)
        total = empty_counts(dt_s, speed_bin_kmh, accel_bin_mps2)
        for chunk in drive_chunks(wh, dv, ids):  # one chunk of samples in memory at a time
            total = total + count_transitions(chunk, dt_s, speed_bin_kmh, accel_bin_mps2)
        return total

    base = base_counts(wh, members, dv, chash, speed_bin_kmh, accel_bin_mps2, dt_s)
    if base is None:
        counts, base_id = count(members), None
    else:
        counts, added, base_id = base
        if added:
            counts = counts + count(added)
    return counts.to_tpm(**meta), counts, base_id


def base_counts(wh: Any, members: list[str], dv: int, chash: str, speed_bin_kmh: float, accel_bin_mps2: float,
                dt_s: float = 1.0) -> tuple[TransitionCounts, list[str], str] | None:
    """(stored counts, drives added since, their TPM id) of the latest TPM of category hash ``chash``
    and these bins built at a dataset version before ``dv`` whose counted drives are exactly the
    members present, with the same ingest, at its version (checked by the sha256 of their ids); None
    when there is none (the first build, other bins, a drive re-ingested or left the category)."""
    index = read_table(wh, INDEX, TPM_INDEX_SCHEMA)
    mask = pc.and_(pc.and_(pc.equal(index["category_hash"], chash), pc.less(index["dataset_version"], dv)),
                   pc.and_(pc.equal(index["speed_bin_kmh"], float(speed_bin_kmh)),
                           pc.equal(index["accel_bin_mps2"], float(accel_bin_mps2))))
    rows = sorted(index.filter(mask).to_pylist(), key=lambda r: r["dataset_version"], reverse=True)
    for row in rows:
        path = counts_path(tpm_path(wh, row["tpm_id"]))
        if not file_exists(path):
            continue
        counts, hdr = load_counts(path)
        if counts.dt_s != float(dt_s):
            continue
        now = wh.drives(dv, columns=["drive_id", "ingest_id"])
        then = wh.drives(int(row["dataset_version"]), columns=["drive_id", "ingest_id"])
        had = set(zip(then["drive_id"].to_pylist(), then["ingest_id"].to_pylist()))
        ingest_of = dict(zip(now["drive_id"].to_pylist(), now["ingest_id"].to_pylist()))
        old = [d for d in members if (d, ingest_of.get(d)) in had]
        if _ids_hash(old) != hdr.get("drive_ids_sha256") or len(old) != counts.n_drives:
            return None  # the drives it counts are not all still members: rebuild from every sample
        added = sorted(set(members) - set(old))
        return counts, added, str(row["tpm_id"])
    return None


def category_roads(wh: Any, category: str, version: int | None = None, rules: Rules = None,
                   vehicle: str | Vehicle = "paper-d") -> list[tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]]:
    """The roads of ``category``'s drives that have a grade: (travelled distance [m], grade [-]) per sample."""
    from tasks.grade import distance_m

    dv = _dataset_version(wh, version)
    members = categorise(wh, rules, dv, load_vehicle(vehicle), categories=[category])[category]
    roads = []
    for k in range(0, len(members), DRIVES_PER_CHUNK):
        for _, v, g in wh.iter_drive_grades(dv, drive_ids=members[k:k + DRIVES_PER_CHUNK]):
            if g is not None:
                roads.append((distance_m(v, 1.0), g))
    return roads


def category_grade_chain(wh: Any, category: str, version: int | None = None, rules: Rules = None,
                         vehicle: str | Vehicle = "paper-d") -> Any:
    """The grade chain (:class:`tasks.markov.road.GradeChain`) of ``category``'s roads; an
    :class:`InputError` that says so when none of its drives has a grade."""
    from tasks.markov.road import build_grade_chain

    roads = category_roads(wh, category, version, rules, vehicle)
    if not roads:
        raise InputError(f"category {category!r}: none of its drives has a grade (all flat); ingest drives with a "
                         "grade or an altitude to generate roads", where="grade chain", category=category)
    return build_grade_chain(roads)


# ------------------------------------------------------------------------------------- histograms
def occupancy_grid(tpm: TransitionMatrix) -> npt.NDArray[np.int64]:
    """Samples per (speed bin, accel bin) of the TPM's drives, shape (n_speed, n_accel)."""
    return tpm.occupancy().reshape(tpm.n_speed, tpm.n_accel)


def grid_edges(tpm: TransitionMatrix) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """(speed edges [m/s], accel edges [m/s²]) of the TPM grid; speed bin 0 starts at 0."""
    w, b = tpm.speed_bin_mps, tpm.accel_bin_mps2
    se = (np.arange(tpm.n_speed + 1) - 0.5) * w
    se[0] = 0.0
    ae = tpm.accel_min_mps2 + np.arange(tpm.n_accel + 1) * b
    return se, ae


def cycle_histogram(tpm: TransitionMatrix, v: npt.ArrayLike, dt_s: float = 1.0) -> npt.NDArray[np.float64]:
    """Speed–acceleration frequency distribution of a cycle [m/s] on the TPM grid (sums to 1).

    Uses the TPM's state definition (forward-difference acceleration) and counts every sample
    but the last; values outside the grid go to the edge bins.
    """
    v = np.asarray(v, dtype=float)
    if v.size < 2:
        raise InputError("cycle_histogram: the cycle needs at least 2 samples", where="cycle_histogram")
    s = tpm.state_of(v[:-1], forward_accel(v, dt_s)[:-1], clip=True)
    h = np.bincount(np.atleast_1d(s), minlength=tpm.n_states).astype(float)
    return (h / h.sum()).reshape(tpm.n_speed, tpm.n_accel)


def summary(tpm: TransitionMatrix) -> dict[str, Any]:
    """Small JSON-able summary of a TPM (CLI / Prefect result)."""
    m = tpm.meta
    keys = ("tpm_id", "category", "category_hash", "dataset_version", "n_drives", "n_samples", "n_transitions",
            "n_states", "n_states_live", "speed_bin_kmh", "accel_bin_mps2", "dt_s", "dead_end_policy", "reused")
    out = {k: m.get(k) for k in keys}
    out.update(n_speed=tpm.n_speed, n_accel=tpm.n_accel, n_states_grid=tpm.n_states,
               n_dead_ends=int(tpm.dead_ends().size), accel_min_mps2=tpm.accel_min_mps2,
               max_speed_kmh=(tpm.n_speed - 1) * tpm.speed_bin_mps * KMH_PER_MPS)
    return out

