"""Export a drive from the warehouse as a cycle file (Parquet via tasks.cycles.write_cycle, or CSV).

A drive with a road grade (samples ``grade_frac``) becomes a cycle whose grade belongs to the road
(``Cycle.grade_by == "distance"``): the files carry ``grade_frac`` and ``distance_m`` columns, and a
changed speed trace of it meets the grade of the place it has reached. A flat drive is a flat cycle
(``t_s, speed_mps`` only), as before.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv

from equicycle.errors import InputError, WarehouseError
from tasks.cycles import Cycle, cycle_from_arrays, write_cycle
from tasks.ingest.warehouse import Warehouse


def drive_cycle(drive_id: str, warehouse: str | Path | Warehouse | None = None, version: int | None = None) -> Cycle:
    """A committed drive as a 1 Hz :class:`~tasks.cycles.Cycle` (t_s from 0 [s], speed_mps [m/s], and its
    grade_frac [-] by distance when it has one)."""
    wh = warehouse if isinstance(warehouse, Warehouse) else Warehouse(warehouse)
    d = wh.drives(version)
    hit = d.filter(pa.compute.equal(d["drive_id"], drive_id))
    if hit.num_rows == 0:
        v = wh.version() if version is None else version
        raise WarehouseError(f"drive {drive_id!r} is not in warehouse {wh.root} at version {v}; "
                             f"see `equicycle drives list`", drive_id=drive_id, version=v)
    s = wh.samples(version, drive_ids=[drive_id], columns=["t_s", "speed_mps", "grade_frac"])
    row = hit.to_pylist()[0]
    src = f"{row['source_file']} (sha256 {row['source_sha256'][:12]}, {row['source_format']})"
    g = s["grade_frac"].to_numpy(zero_copy_only=False).astype(np.float64)  # null → NaN
    grade = g if g.size and np.isfinite(g).all() else None
    return cycle_from_arrays(drive_id, s["t_s"].to_numpy(), s["speed_mps"].to_numpy(), source=src,
                             grade_frac=grade, grade_by="distance" if grade is not None else "time")


def export_drive(drive_id: str, out: str | Path, warehouse: str | Path | Warehouse | None = None,
                 version: int | None = None) -> tuple[Path, int]:
    """Write a drive to ``out`` (.parquet: cycle file with units in the schema; .csv: t_s,speed_mps
    [,grade_frac,distance_m])."""
    out = Path(out)
    suffix = out.suffix.lower()
    if suffix not in (".parquet", ".csv"):
        raise InputError(f"--out {out}: use a .parquet or .csv file name", out=str(out))
    c = drive_cycle(drive_id, warehouse, version)
    if suffix == ".parquet":
        write_cycle(c, out, metadata={"equicycle.drive_id": drive_id})
    else:
        out.parent.mkdir(parents=True, exist_ok=True)
        cols = {"t_s": np.asarray(c.t_s, float), "speed_mps": c.speed_mps}
        if c.grade_frac is not None:
            x, g = c.road_profile()
            cols.update(grade_frac=g, distance_m=x)
        pacsv.write_csv(pa.table(cols), out)
    return out, len(c)
