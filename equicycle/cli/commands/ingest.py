"""``equicycle ingest``, ``equicycle drives list|export`` and ``equicycle warehouse versions|cleanup``."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any, Optional

import typer
from rich.markup import escape

from equicycle.cli.options import DASK
from equicycle.cli.output import console, emit_json, err_console, progress_callback, table

JSON = typer.Option(False, "--json", help="machine-readable output on stdout")
WAREHOUSE = typer.Option(None, "--warehouse", "-w",
                         help="warehouse folder or URI (default: $EQUICYCLE_WAREHOUSE or data/warehouse)")
VERSION = typer.Option(None, "--version", help="dataset version to read (default: the current one)")

drives_app = typer.Typer(help="Drives in the warehouse.", no_args_is_help=True, rich_markup_mode=None)
warehouse_app = typer.Typer(help="The versioned drive warehouse.", no_args_is_help=True, rich_markup_mode=None)

#: columns of `drives list`, in order
DRIVE_FIELDS = ["drive_id", "vehicle_id", "source_file", "source_sha256", "source_format", "start_time",
                "duration_s", "distance_m", "max_speed_mps", "mean_pos_speed_mps", "n_samples", "tags", "quality"]


def ingest_cmd(paths: list[Path] = typer.Argument(..., help="log files or folders"),
               profile: Path = typer.Option(..., "--profile", "-p", help="source profile (YAML or JSON)"),
               warehouse: Optional[str] = WAREHOUSE, dask: Optional[str] = DASK, json_out: bool = JSON) -> None:
    """Ingest logs (CAN, MCAP, ROS1/ROS2 bags, CSV) into the warehouse as one atomic commit (``--dask``:
    the files read on a cluster's workers, committed here)."""
    from equicycle.cluster import check_spec
    from equicycle.errors import InputError
    from tasks.ingest.step import expand_paths, ingest

    check_spec(dask)

    missing = [str(p) for p in paths if not p.exists()]
    if missing:  # a mistyped path is the user's error, not a file to quarantine
        raise InputError(f"no such file or folder: {', '.join(missing)}; nothing was ingested", where="ingest",
                         paths=missing)
    from tasks.ingest.profile import load_profile
    from tasks.ingest.warehouse import Warehouse

    prof = load_profile(profile)
    wh = Warehouse(warehouse).check_writable()
    if not expand_paths(paths, prof):
        raise InputError(f"no log files found in {', '.join(map(str, paths))} for this profile (format "
                         f"{prof.format}; check its format / include / exclude); nothing was ingested",
                         where="ingest", paths=[str(p) for p in paths])
    with progress_callback("ingest", enabled=(not json_out) and sys.stderr.isatty()) as bar:
        res = ingest(paths, prof, wh, progress=bar, dask=dask)
    out = res.to_dict()
    failed = not res.drive_ids and not res.duplicates and not res.duplicate_drives and not res.recovered
    if json_out:
        emit_json(out)
    else:
        for line in repair_lines(res.repairs, res.recovered):
            console.print(line)
        dup_drives = f", {len(res.duplicate_drives)} duplicate drives" if res.duplicate_drives else ""
        console.print(f"ingested {len(res.ingested)} files → {len(res.drive_ids)} drives, {res.n_samples} samples; "
                      f"{len(res.duplicates)} duplicates{dup_drives}, {len(res.quarantined)} quarantined; "
                      f"dataset version {res.table_version}")
        print_duplicates(res.duplicates, res.duplicate_drives, stored=_stored_drives(wh, res.duplicates))
        if res.duplicates and not res.drive_ids and not res.quarantined and not res.ingested:
            console.print(escape(f"nothing new: all {len(res.duplicates)} files are already stored in the warehouse "
                                 f"{wh.root} (dataset version {res.table_version}); `equicycle drives list` lists "
                                 f"their drives"), soft_wrap=True)
        if res.drive_ids:
            console.print(grade_line(res.grade_sources))
        print_ingest_warnings(res.ingested, res.quarantined)
        if failed:
            err_console.print("nothing was stored: every file or drive was quarantined or dropped; fix the profile "
                              "or the files above and ingest again")
    if failed:
        raise SystemExit(2)  # nothing went in: a script must not take this for a success


def repair_lines(repairs: dict[str, int] | None, recovered: list[dict] | None = None) -> list[str]:
    """'repaired 48 files rows from an interrupted commit', 'removed 227,200 orphan samples': what a run
    repaired of what killed runs left (nothing: no line)."""
    r = repairs or {}
    lines = []
    if r.get("files_repaired"):
        lines.append(f"repaired {r['files_repaired']:,} files rows from an interrupted commit (their drives were "
                     f"already in the dataset)" + (f"; {len(recovered)} of this run's files are among them, not "
                                                   f"ingested again" if recovered else ""))
    if r.get("orphan_samples_removed"):
        lines.append(f"removed {r['orphan_samples_removed']:,} orphan samples (left by a run that never committed)")
    return lines


def _stored_drives(wh: Any, duplicates: list[dict]) -> dict[str, list[dict]]:
    """sha256 of each file left out as already stored → its stored drives (``drive_id``, ``source_file``)."""
    shas = {d["sha256"] for d in duplicates if not d.get("duplicate_of") and d.get("sha256")}
    if not shas:
        return {}
    out: dict[str, list[dict]] = {}
    for r in wh.drives(columns=["drive_id", "source_sha256", "source_file"]).to_pylist():
        if r["source_sha256"] in shas:
            out.setdefault(r["source_sha256"], []).append(r)
    return out


def print_duplicates(duplicates: list[dict], duplicate_drives: list[dict], first: int = 5,
                     stored: dict[str, list[dict]] | None = None) -> None:
    """Which files and drives were left out as duplicates by content, and of what: a file already stored
    names its stored drives (``stored``: sha256 → drives, :func:`_stored_drives`)."""
    stored = stored or {}

    def of(d: dict) -> str:
        if d.get("duplicate_of"):
            return f"{Path(d['duplicate_of']).name} (this run)"
        got = stored.get(d.get("sha256") or "")
        if not got:
            return "a stored file"
        return f"stored: {len(got)} drive{'s' if len(got) != 1 else ''}, {got[0]['drive_id']}" + (" …" if len(got) > 1
                                                                                                  else "")

    def short(f: str) -> str:  # folder/name: the same day's name recurs under each vehicle's folder
        p = Path(f)
        return f"{p.parent.name}/{p.name}" if p.parent.name else p.name

    rows = [{"log": short(d["file"]), "drive": "", "same content as": of(d)} for d in duplicates] + \
           [{"log": short(d["file"]), "drive": d["drive_id"],
             "same content as": f"{d['duplicate_of']} ({Path(d['duplicate_of_file']).name})"} for d in duplicate_drives]
    if rows:
        cols = ["log", "drive", "same content as"] if duplicate_drives else ["log", "same content as"]
        console.print(table(rows[:first], cols,
                            title=f"duplicates by content: {len(rows)}" + (f" (first {first})" if len(rows) > first
                                                                           else "")))


def grade_line(sources: dict[str, int]) -> str:
    """'road grade: 3 drives measured, 17 from altitude, 2 flat (no grade)' for the ingest summary."""
    n = sum(sources.values())
    parts = [f"{sources.get('measured', 0)} measured", f"{sources.get('altitude', 0)} from altitude",
             f"{sources.get('none', 0)} flat (no usable grade; drives.quality.grade says why)"]
    return f"road grade of the {n} drives: " + ", ".join(parts)


def print_ingest_warnings(ingested: list[dict], quarantined: list[dict], first: int = 5) -> None:
    """The quarantines (file, reason) and the notes of the files that went in, with counts: always
    shown on the console, not only under --json."""
    if quarantined:
        rows = [{"file": q["file"], "drive": q.get("drive_id") or "", "reason": q["reason"]} for q in quarantined]
        console.print(table(rows[:first], ["file", "drive", "reason"],
                            title=f"quarantined: {len(rows)}" + (f" (first {first})" if len(rows) > first else "")))
    noted = [(r["file"], n) for r in ingested for n in (r.get("notes") or [])]
    if noted:
        files = len({f for f, _ in noted})
        err_console.print(f"[yellow]notes[/]: {len(noted)} on {files} files", highlight=False)
        for f, n in noted[:first]:
            err_console.print(f"  {Path(f).name}: {n}", markup=False, highlight=False)
        if len(noted) > first:
            err_console.print(f"  … {len(noted) - first} more (equicycle ingest --json lists them all)",
                              highlight=False)


#: drives printed per page by ``drives list`` without ``--limit`` (text; ``--json`` prints every drive)
DRIVES_PAGE = 20


@drives_app.command("list")
def drives_list(warehouse: Optional[str] = WAREHOUSE, version: Optional[int] = VERSION,
                vehicle: Optional[str] = typer.Option(None, "--vehicle", help="only this vehicle_id"),
                limit: Optional[int] = typer.Option(None, "--limit", help=f"drives per page (default {DRIVES_PAGE}; "
                                                    "0: all; --json: all unless given)"),
                offset: int = typer.Option(0, "--offset", help="skip this many drives first (the next page: "
                                           "--offset LIMIT)"),
                json_out: bool = JSON) -> None:
    """One line per drive (fits 80 columns): id, vehicle, start, duration [min], distance [km] (``--json``:
    every field: source file, format and sha256, speeds, tags, quality), a page at a time, with the count."""
    from equicycle.errors import InputError
    from tasks.ingest.warehouse import Warehouse, check_version

    check_version(version)  # a bad argument is said before the warehouse is looked at
    if (limit is not None and limit < 0) or offset < 0:
        raise InputError(f"--limit {limit} --offset {offset}: give counts of 0 or more", where="--limit")
    wh = Warehouse(warehouse).require_existing()
    rows = []
    for r in wh.drives(version).to_pylist():
        if vehicle is not None and r["vehicle_id"] != vehicle:
            continue
        row = {k: r[k] for k in DRIVE_FIELDS}
        row["start_time"] = r["start_time"].isoformat() if r["start_time"] is not None else None
        row["tags"] = json.loads(r["tags"]) if r["tags"] else {}
        row["quality"] = json.loads(r["quality"]) if r["quality"] else {}
        rows.append(row)
    n = len(rows)
    size = (n if json_out else DRIVES_PAGE) if limit is None else (limit or n)
    page = rows[offset:offset + size]
    if json_out:
        emit_json(page)
        return
    shown = [{"drive_id": r["drive_id"], "vehicle": r["vehicle_id"],
              "start": (r["start_time"] or "")[:16].replace("T", " "), "min": r["duration_s"] / 60.0,
              "km": r["distance_m"] / 1e3} for r in page]
    console.print(table(shown, title=f"drives @ version {version if version is not None else wh.version()}",
                        fmt={"min": ".1f", "km": ".2f"}))
    more = offset + len(page) < n
    console.print(escape(f"drives {offset + 1 if page else offset}–{offset + len(page)} of {n}"
                         + (f" (vehicle {vehicle})" if vehicle else "")
                         + (f"; next page: --offset {offset + len(page)}" if more else "")
                         + ("; all: --limit 0" if more or offset else "")
                         + "; every field: --json"))


@drives_app.command("export")
def drives_export(drive_id: str = typer.Argument(..., help="drive id (see `equicycle drives list`)"),
                  out: Path = typer.Option(..., "--out", "-o", help="output file: .parquet (cycle file) or .csv"),
                  warehouse: Optional[str] = WAREHOUSE, version: Optional[int] = VERSION,
                  json_out: bool = JSON) -> None:
    """Export one drive as a cycle file with columns t_s [s] and speed_mps [m/s] (and grade_frac [-] with
    distance_m [m] when the drive has a road grade)."""
    from equicycle.cli.outfile import data_file_out
    from tasks.ingest.export import export_drive
    from tasks.ingest.warehouse import Warehouse, check_version

    out, _ = data_file_out(out, what="drive's cycle file")
    check_version(version)
    p, n = export_drive(drive_id, out, Warehouse(warehouse).require_existing(), version)
    if json_out:
        emit_json({"drive_id": drive_id, "out": str(p), "samples": n})
    else:
        console.print(f"wrote {p} ({n} samples)")


@warehouse_app.command("versions")
def warehouse_versions(warehouse: Optional[str] = WAREHOUSE, json_out: bool = JSON) -> None:
    """Dataset versions (Delta history of the drives table), newest first."""
    from tasks.ingest.warehouse import Warehouse

    wh = Warehouse(warehouse).require_existing()
    hist = wh.history()
    if json_out:
        emit_json(hist)
        return
    if not hist:
        err_console.print(f"warehouse {wh.root} is empty; run `equicycle ingest` first")
        return
    console.print(table(hist, ["version", "timestamp", "operation", "ingest_id", "n_files", "n_drives", "n_samples",
                               "n_duplicates", "n_quarantined"], title=f"warehouse {wh.root}"))


@warehouse_app.command("cleanup")
def warehouse_cleanup(warehouse: Optional[str] = WAREHOUSE,
                      out: Optional[Path] = typer.Option(None, "--out", help="also remove the staging folders killed "
                                                         "orders left in OUT/.staging (OUT: the orders' --out)"),
                      json_out: bool = JSON) -> None:
    """Repair what killed ingests left: record files missing from the files table (killed between the
    drives and the files commit) and delete orphan samples (killed before the drives commit). No VACUUM:
    every dataset version stays readable and unchanged; adds table versions, not a dataset version.
    With --out, also remove the staging folders of killed orders (running orders' folders stay)."""
    from tasks.ingest.warehouse import Warehouse

    res = Warehouse(warehouse).require_existing().repair()
    res.pop("files_repaired_sha256", None)
    if out is not None:
        from tasks.order.staging import remove_stale

        res["staging"] = remove_stale(out)
    if json_out:
        emit_json(res)
        return
    if out is not None:
        st = res["staging"]
        console.print(f"removed {len(st['removed'])} staging folders of killed orders in {st['staging']} "
                      f"({st['bytes'] / 1e6:.1f} MB); {st['kept_running']} of running orders kept")
    if res["files_repaired"]:
        console.print(f"recorded {res['files_repaired']} source files the files table lacked (an interrupted commit)")
    console.print(f"removed {res['rows_removed']} orphan samples ({res['drives_removed']} drive/ingest groups); "
                  f"samples-table version {res['samples_version_before']} → {res['samples_version']}; "
                  f"dataset version {res['dataset_version']} unchanged")


@warehouse_app.command("compact")
def warehouse_compact(warehouse: Optional[str] = WAREHOUSE,
                      min_files: int = typer.Option(8, "--min-files", min=1,
                                                    help="leave tables with fewer active files alone"),
                      z_order: bool = typer.Option(False, "--z-order", help="also z-order samples by drive_id"),
                      json_out: bool = JSON) -> None:
    """Compact the small files of every Delta table but drives (OPTIMIZE); the scheduled `compact`
    deployment runs this weekly. Never VACUUM: every dataset version, pinned ones included, stays
    readable; the dataset version is unchanged."""
    from tasks.ingest.warehouse import Warehouse
    from tasks.refresh.compact import compact_warehouse

    res = compact_warehouse(Warehouse(warehouse).require_existing(), min_files, z_order)
    if json_out:
        emit_json(res)
        return
    console.print(table(res["tables"], ["table", "files_before", "files_after", "version_before", "version_after",
                                        "seconds", "skipped"], title=f"warehouse {res['warehouse']}"))
    console.print(f"{res['files_before']} → {res['files_after']} active files in {res['seconds']:.1f} s; dataset "
                  f"version {res['dataset_version']} unchanged")


def register(app: typer.Typer) -> None:
    app.command("ingest")(ingest_cmd)
    app.add_typer(drives_app, name="drives")
    app.add_typer(warehouse_app, name="warehouse")


