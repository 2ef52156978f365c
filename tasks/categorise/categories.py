"""Categorise the drives of a dataset version (built-in schemes + user rules), on the fly.

See :mod:`tasks.categorise.rules` for the rule language and the definition hash.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import pyarrow as pa

from schemas.stats import CATEGORIES_SCHEMA
from tasks.categorise.rules import (
    DRIVE_NUMERIC,
    TAG_COLUMNS,
    category_frame,
    definition_hash,
    definitions,
    memberships,
    resolve,
)
from tasks.categorise.stats import _dataset_version, drive_stats_table, vehicle_hash
from tasks.categorise.store import append_table, read_table, table_version
from tasks.vehicle import Vehicle, load_vehicle

Rules = str | Path | Mapping[str, Any] | None
TABLE = "categories"


def category_hashes(rules: Rules = None, vehicle: str | Vehicle = "paper-d") -> dict[str, str]:
    """category → definition hash for the built-ins and the user categories of ``rules``."""
    defs = definitions(rules)
    vh = vehicle_hash(load_vehicle(vehicle))
    return {n: definition_hash(resolve(n, defs), vh) for n in defs}


def categorise(wh: Any, rules: Rules = None, version: int | None = None, vehicle: str | Vehicle = "paper-d",
               categories: list[str] | None = None,
               progress: Callable[[int, int], None] | None = None) -> dict[str, list[str]]:
    """category → sorted drive_ids of dataset ``version`` (default: current), built-ins first.

    Drive statistics missing for that version are computed first (incrementally; ``progress(done,
    total)`` is called per drive). ``categories`` restricts the evaluation to some names (raises
    :class:`InputError` for unknown ones).
    """
    defs = definitions(rules)
    if categories is not None:
        for c in categories:
            resolve(c, defs, where="categorise")
    dv = _dataset_version(wh, version)
    veh = load_vehicle(vehicle)
    key = _memo_key(wh, dv, veh, defs, wh.drives(dv, columns=["drive_id", "ingest_id"]))
    every = _MEMO.get(key)
    if every is None:  # the drive columns the rules can read, not the profile JSON every drive carries
        drives = wh.drives(dv, columns=["drive_id", "ingest_id", "tags", *TAG_COLUMNS, *DRIVE_NUMERIC])
        stats = drive_stats_table(wh, dv, veh, progress=progress)
        every = memberships(category_frame(drives, stats), defs, None)
        _MEMO[key] = every
        while len(_MEMO) > MEMO_SIZE:
            _MEMO.pop(next(iter(_MEMO)))
    return {c: list(every[c]) for c in (categories if categories is not None else every)}


#: memberships of the last few (warehouse, dataset version, vehicle, rules) evaluated in this process
_MEMO: dict[tuple[str, ...], dict[str, list[str]]] = {}
MEMO_SIZE = 4


def _memo_key(wh: Any, dv: int, veh: Vehicle, defs: Mapping[str, Any], drives: pa.Table) -> tuple[str, ...]:
    """What a dataset version's memberships depend on: the warehouse, the version, the vehicle's
    parameters, the rules and the drives (ids and ingests: a warehouse rebuilt at the same path has
    other drives). A refresh asks for the same version's categories several times (the categories
    step, the changed-TPM check, each TPM); dataset versions are immutable, so they are evaluated once."""
    import hashlib
    import json

    h = hashlib.sha256()
    for col in ("drive_id", "ingest_id"):
        if col in drives.column_names:
            h.update("\x1f".join(map(str, drives[col].to_pylist())).encode())
    rules = hashlib.sha256(json.dumps(defs, sort_keys=True, default=str).encode()).hexdigest()
    return str(wh.root), str(dv), vehicle_hash(veh), rules, h.hexdigest()


def store_memberships(wh: Any, members: Mapping[str, list[str]], dataset_version: int,
                      hashes: Mapping[str, str]) -> int | None:
    """Record memberships in the Delta table ``categories``, once per (rules_hash, dataset_version).

    Returns the table version (unchanged when every category was already recorded).
    """
    have = read_table(wh, TABLE, CATEGORIES_SCHEMA, columns=["rules_hash", "dataset_version"])
    seen = set(zip(have["rules_hash"].to_pylist(), have["dataset_version"].to_pylist()))
    now = datetime.now(UTC)
    rows = []
    for cat, ids in members.items():
        if (hashes[cat], dataset_version) in seen:
            continue
        rows += [{"category": cat, "drive_id": d, "dataset_version": dataset_version, "rules_hash": hashes[cat],
                  "computed_at": now} for d in ids]
    if not rows:
        return table_version(wh, TABLE)
    return append_table(wh, TABLE, pa.Table.from_pylist(rows, schema=CATEGORIES_SCHEMA), CATEGORIES_SCHEMA,
                        meta={"equicycle.dataset_version": str(dataset_version)})


def categorise_and_store(wh: Any, rules: Rules = None, version: int | None = None,
                         vehicle: str | Vehicle = "paper-d",
                         progress: Callable[[int, int], None] | None = None) -> dict[str, Any]:
    """Categorise, record in ``categories`` and summarise: counts, hashes, versions (CLI payload)."""
    dv = _dataset_version(wh, version)
    members = categorise(wh, rules, dv, vehicle, progress=progress)
    hashes = category_hashes(rules, vehicle)
    tv = store_memberships(wh, members, dv, hashes)
    defs = definitions(rules)
    n_drives = wh.drives(dv, columns=["drive_id"]).num_rows
    return {"dataset_version": dv, "categories_table_version": tv,
            "drive_stats_table_version": table_version(wh, "drive_stats"), "n_drives": n_drives,
            "categories": [{"category": c, "n_drives": len(ids), "rules_hash": hashes[c],
                            "builtin": c in ("urban", "mixed", "highway", "short", "medium", "long"),
                            "description": defs[c].get("description", "")} for c, ids in members.items()]}

