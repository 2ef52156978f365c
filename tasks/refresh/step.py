"""The steps of a fleet-database refresh as plain functions (no Prefect here).

A refresh is planned first (:func:`plan_refresh`: the landing folder's source groups,
:func:`discover_sources`, or explicit ones, :func:`expand_sources`, and the files the warehouse does
not hold yet, :func:`new_files`, by sha256), into a :class:`RefreshPlan`. It then ingests the new
files (the ingest stage), updates statistics and categories (:func:`update_categories`), finds the
categories whose drives changed (:func:`changed_tpms`), has the categorise stage stage their TPMs
(:func:`tasks.categorise.step.stage_tpm`) and writes a :class:`RefreshReport`
(:func:`refresh_report`, :func:`write_refresh_report`). :mod:`tasks.refresh.prefect_tasks` wraps
them as tasks and ``flows/refresh.py`` only calls the tasks.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field
from datetime import UTC
from pathlib import Path
from typing import Any

from equicycle.errors import InputError
from equicycle.jsonable import jsonable
from tasks.categorise.step import StagedTPM
from tasks.ingest.step import IngestResult
from tasks.ingest.warehouse import open_warehouse

PROFILE_NAMES = ("profile.yaml", "profile.yml", "profile.json")
PROFILE_SUFFIXES = (".yaml", ".yml", ".json")
SOURCES_FILE = "sources.yaml"


def sha256_of(path: str | Path) -> str:
    """The ingest stage's file identity (a ROS 2 bag folder hashes its contents)."""
    from tasks.ingest.step import sha256_of as _sha

    return _sha(path)


def _expand(paths: Sequence[str | Path], profile: str | Path, exclude_files: bool = False) -> list[str]:
    """The files an ingest with ``profile`` would read from ``paths``; ``exclude_files``: the
    profile's ``exclude`` globs drop files named directly too (the hits of a sources.yaml glob),
    not only files found in folders."""
    import fnmatch

    from tasks.ingest.profile import load_profile
    from tasks.ingest.step import expand_paths

    prof_path = Path(profile).resolve()
    prof = load_profile(prof_path)
    files = expand_paths([Path(p) for p in paths], prof)
    if exclude_files and prof.exclude:
        files = [f for f in files if not any(fnmatch.fnmatch(Path(f).name, g) for g in prof.exclude)]
    return sorted({str(Path(f).resolve()) for f in files if Path(f).resolve() != prof_path
                   and Path(f).name not in PROFILE_NAMES and Path(f).name != SOURCES_FILE})


def check_claims(groups: Sequence[dict[str, Any]], where: str = "the sources") -> list[dict[str, Any]]:
    """The groups with each file once: a file listed twice under one profile is kept once; a file
    claimed by two different profiles is an :class:`InputError` naming the file and both profiles
    (which one reads it would decide its speeds, so neither is guessed)."""
    owner: dict[str, str] = {}
    clashes: list[str] = []
    out = []
    for g in groups:
        mine = []
        for f in g["paths"]:
            prev = owner.setdefault(f, g["profile"])
            if prev != g["profile"]:
                clashes.append(f"{f} is claimed by {prev} and by {g['profile']}")
            elif f not in mine and not any(f in o["paths"] for o in out if o["profile"] == g["profile"]):
                mine.append(f)
        if mine:
            out.append({**g, "paths": mine})
    if clashes:
        more = f" (and {len(clashes) - 3} more)" if len(clashes) > 3 else ""
        raise InputError(f"{where}: {len(clashes)} files are claimed by two profiles: " + "; ".join(clashes[:3]) + more +
                         "; give each file one profile (narrow the globs, or add it to one profile's exclude)",
                         where=where, problems=clashes)
    return out


def discover_sources(landing: str | Path) -> list[dict[str, Any]]:
    """Source groups of a landing folder: ``[{"profile": path, "paths": [files...]}]``.

    Three layouts are recognised (any mix):

    - ``<landing>/sources.yaml``: a list of ``{profile: PATH, paths: [GLOB or folder, ...]}``
      (relative to the landing folder);
    - ``<landing>/profiles/<name>.yaml`` (or .yml/.json) for the folder ``<landing>/<name>/``
      (the layout of ``data/sample``);
    - any folder holding a ``profile.yaml``/``profile.json``: the files below it.

    Folders are expanded with the profile's include/exclude globs (the ingest stage's
    :func:`~tasks.ingest.step.expand_paths`), so the list names exactly the files an ingest
    would read.
    """
    import yaml

    root = Path(landing)
    if not root.is_dir():
        raise InputError(f"landing folder {root} does not exist; create it or pass --landing DIR", where=str(root))
    groups: list[dict[str, Any]] = []
    sf = root / SOURCES_FILE
    if sf.is_file():
        try:
            from equicycle.strictload import DuplicateKeyError, load_yaml

            spec = load_yaml(sf.read_text(encoding="utf-8")) or []
        except DuplicateKeyError as exc:
            raise InputError(f"{sf}: {exc}", where=str(sf), key=exc.key) from None
        except (yaml.YAMLError, UnicodeDecodeError) as exc:
            where = getattr(exc, "problem_mark", None)
            at = f" (line {where.line + 1}, column {where.column + 1})" if where is not None else ""
            raise InputError(f"{sf}: not valid YAML{at}: {getattr(exc, 'problem', None) or exc}; it should be a list "
                             "of {profile: PATH, paths: [GLOB, ...]}", where=str(sf)) from None
        if isinstance(spec, dict):
            spec = spec.get("sources", [])
        if not isinstance(spec, list):
            raise InputError(f"{sf}: expected a list of {{profile: PATH, paths: [GLOB, ...]}}, got "
                             f"{type(spec).__name__}", where=str(sf))
        for i, g in enumerate(spec):
            if not isinstance(g, dict) or "profile" not in g or "paths" not in g:
                raise InputError(f"{sf}: entry {i} needs 'profile' and 'paths' (a list of globs)", where=str(sf))
            prof = (root / str(g["profile"])).resolve()
            if not prof.is_file():
                raise InputError(f"{sf}: entry {i}: profile {g['profile']} does not exist (looked for {prof})",
                                 where=str(sf))
            hits: list[Path] = []
            for pat in g["paths"] if isinstance(g["paths"], list) else [g["paths"]]:
                if not isinstance(pat, str) or not pat:
                    raise InputError(f"{sf}: entry {i}: paths holds {pat!r}; use glob strings such as 'cmap/**/*.csv'",
                                     where=str(sf))
                try:
                    hits += sorted(root.glob(pat))
                except (ValueError, NotImplementedError) as exc:
                    raise InputError(f"{sf}: entry {i}: bad glob {pat!r}: {exc}", where=str(sf)) from None
            groups.append({"profile": str(prof), "paths": _expand(hits, prof, exclude_files=True)})
    pdir = root / "profiles"
    if pdir.is_dir():
        for prof in sorted(p for p in pdir.iterdir() if p.suffix.lower() in PROFILE_SUFFIXES):
            folder = root / prof.stem
            if folder.is_dir():
                groups.append({"profile": str(prof.resolve()), "paths": _expand([folder], prof)})
    for prof in sorted(p for name in PROFILE_NAMES for p in root.rglob(name)):
        groups.append({"profile": str(prof.resolve()), "paths": _expand([prof.parent], prof)})
    return check_claims([g for g in groups if g["paths"]], f"landing folder {root}")


def expand_sources(sources: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Explicit ``[{"profile": PATH, "paths": [file or folder, ...]}]`` → groups of files."""
    out = []
    for i, g in enumerate(sources):
        if not isinstance(g, dict) or "profile" not in g or "paths" not in g:
            raise InputError(f"sources[{i}]: needs 'profile' and 'paths' (files or folders)", where=f"sources[{i}]")
        paths = g["paths"] if isinstance(g["paths"], list) else [g["paths"]]
        out.append({"profile": str(Path(g["profile"]).resolve()), "paths": _expand(paths, g["profile"])})
    return [g for g in out if g["paths"]]


def new_files(warehouse: str | None, groups: Iterable[dict[str, Any]]) -> list[dict[str, Any]]:
    """The groups restricted to files whose sha256 the warehouse has not seen."""
    wh = open_warehouse(warehouse)
    known = wh.known_sha256()
    cache = ShaCache.load(wh.root)
    out = []
    for g in check_claims(list(groups)):
        fresh = [p for p in g["paths"] if cache.sha256(p) not in known]
        if fresh:
            out.append({"profile": g["profile"], "paths": fresh})
    cache.save()
    return out


class ShaCache:
    """The sha256 of landing files by (path, size [B], modification time [ns]), kept in a local
    warehouse as ``<root>/_landing_sha256.parquet``: a nightly refresh hashes only the files that are
    new or changed, not the whole landing folder (24,000 files, 1.9 GB at 500× the sample fleet).
    The warehouse's own sha256 sets stay the truth of what is ingested; this only saves reading a file
    whose size and time are unchanged. Folders (ROS 2 bags) and object-store warehouses are hashed each time."""

    NAME = "_landing_sha256.parquet"

    def __init__(self, path: Path | None, rows: dict[str, tuple[int, int, str]]) -> None:
        self.path, self.rows, self.changed = path, rows, False

    @classmethod
    def load(cls, root: str) -> ShaCache:
        if "://" in str(root):
            return cls(None, {})
        path = Path(root) / cls.NAME
        rows: dict[str, tuple[int, int, str]] = {}
        if path.is_file():
            import pyarrow as pa
            import pyarrow.parquet as pq

            try:
                t = pq.read_table(path).to_pydict()
                rows = {p: (int(n), int(m), h) for p, n, m, h in zip(t["path"], t["size"], t["mtime_ns"], t["sha256"])}
            except (pa.ArrowException, KeyError, OSError, ValueError):
                rows = {}  # an unreadable cache is rebuilt
        return cls(path, rows)

    def sha256(self, path: str) -> str:
        p = Path(path)
        if self.path is None or not p.is_file():
            return sha256_of(p)
        st = p.stat()
        hit = self.rows.get(str(p))
        if hit is not None and hit[:2] == (st.st_size, st.st_mtime_ns):
            return hit[2]
        sha = sha256_of(p)
        self.rows[str(p)] = (st.st_size, st.st_mtime_ns, sha)
        self.changed = True
        return sha

    def save(self) -> None:
        if self.path is None or not self.changed or not self.path.parent.is_dir():
            return
        import pyarrow as pa
        import pyarrow.parquet as pq

        items = sorted(self.rows.items())
        tab = pa.table({"path": [k for k, _ in items], "size": pa.array([v[0] for _, v in items], pa.int64()),
                        "mtime_ns": pa.array([v[1] for _, v in items], pa.int64()),
                        "sha256": [v[2] for _, v in items]})
        tmp = self.path.with_name(self.path.name + ".tmp")
        pq.write_table(tab, tmp)
        tmp.replace(self.path)


def repair_warehouse(warehouse: str | None) -> dict[str, int]:
    """Repair what killed runs left before anything else (the ingest stage's
    :meth:`~tasks.ingest.warehouse.Warehouse.repair`): files rows missing after an interrupted commit,
    orphan samples of a run that never committed. ``{"files_repaired": n, "orphan_samples_removed": m}``."""
    wh = open_warehouse(warehouse)
    res = wh.repair(auto=True)
    return {"files_repaired": int(res.get("files_repaired", 0)),
            "orphan_samples_removed": int(res.get("rows_removed", 0))}


def repair_lines(repairs: dict[str, Any] | None) -> list[str]:
    """The report's lines for what a refresh (and its ingests) repaired: none if nothing was."""
    r = repairs or {}
    out = []
    if r.get("files_repaired"):
        out.append(f"repaired {int(r['files_repaired']):,} files rows from an interrupted commit")
    if r.get("orphan_samples_removed"):
        out.append(f"removed {int(r['orphan_samples_removed']):,} orphan samples")
    return out


def ingest_summary(profile: str, result: IngestResult) -> dict[str, Any]:
    """The refresh report's record of one ingest: its counts, what it repaired first, every duplicate's and
    quarantine's reason and every note."""
    return {"ingest_id": result.ingest_id, "table_version": result.table_version, "n_drives": len(result.drive_ids),
            "n_samples": result.n_samples, "ingested": len(result.ingested), "duplicates": len(result.duplicates),
            "duplicate_drives": len(result.duplicate_drives), "recovered": len(result.recovered),
            "quarantined": len(result.quarantined), "repairs": dict(result.repairs),
            "duplicate_reasons": [{"file": d.get("file"), "drive_id": d.get("drive_id"), "reason": d.get("reason")}
                                  for d in [*result.duplicates, *result.duplicate_drives]],
            "quarantine_reasons": [{"file": q.get("file"), "drive_id": q.get("drive_id"), "reason": q.get("reason")}
                                   for q in result.quarantined],
            "notes": [{"file": r.get("file"), "note": n} for r in result.ingested for n in r.get("notes") or []],
            "profile": profile}


def update_categories(warehouse: str | None, vehicle: Any = "paper-d", rules: Any = None) -> dict[str, Any]:
    """Drive statistics (incremental) and category memberships of the current dataset version."""
    from tasks.categorise import categorise_and_store, compute_drive_stats

    wh = open_warehouse(warehouse)
    if wh.version() is None:
        return {"dataset_version": None, "categories": [], "drive_stats": None}
    st = compute_drive_stats(wh, vehicle)
    cat = categorise_and_store(wh, rules, None, vehicle)
    return jsonable({"drive_stats": st, **cat})


@dataclass
class RefreshPlan:
    """A refresh resolved before any work: where, for which vehicle and rules, and which files are new.

    groups : every source group seen (``{"profile", "paths"}``); fresh : the same restricted to new files.
    started : :func:`time.monotonic` when it was planned (the report's ``seconds`` count from it).
    repairs : what was repaired first of what killed runs left (:func:`repair_warehouse`).
    """

    warehouse: str
    landing: str | None
    vehicle: Any
    rules: Any
    report_dir: str
    version_before: int | None
    groups: list[dict[str, Any]]
    fresh: list[dict[str, Any]]
    started: float = field(default_factory=time.monotonic)
    repairs: dict[str, int] = field(default_factory=dict)

    @property
    def n_files(self) -> int:
        return sum(len(g["paths"]) for g in self.groups)

    @property
    def n_new(self) -> int:
        return sum(len(g["paths"]) for g in self.fresh)


def plan_refresh(warehouse: str | None, landing: str | None, sources: Sequence[dict[str, Any]] | None,
                 vehicle: Any = "paper-d", rules: Any = None, report_dir: str = "out/refresh") -> RefreshPlan:
    """The refresh's plan: the warehouse's version now and the source files it does not hold yet."""
    wh = open_warehouse(warehouse)
    repairs = repair_warehouse(wh.root)  # what a killed refresh or ingest left, before the scan
    before = wh.version()
    groups = (discover_sources(landing) if landing else []) + expand_sources(sources or [])
    return RefreshPlan(wh.root, landing, vehicle, rules, str(report_dir), before, groups, new_files(wh, groups),
                       repairs=repairs)


@dataclass
class TPMAction:
    """What the refresh does (``stale``: to build), or did, with a category's TPM.

    action : ``skipped`` (no drives), ``unchanged`` (same drives as its latest TPM), ``stale``
    (its drives changed: :func:`tasks.categorise.step.stage_tpm` is asked for it), ``built`` or ``reused``.
    """

    category: str
    action: str
    tpm_id: str | None = None
    tpm_dataset_version: int | None = None
    n_drives: int | None = None
    n_transitions: int | None = None
    reason: str | None = None

    def staged(self, staged: StagedTPM) -> TPMAction:
        """This stale category after its TPM was staged: built or reused, with the TPM's id and counts."""
        return TPMAction(self.category, "reused" if staged.reused else "built", staged.tpm_id, staged.dataset_version,
                         self.n_drives, staged.tpm.meta.get("n_transitions"))

    def to_dict(self) -> dict[str, Any]:
        return jsonable({k: v for k, v in asdict(self).items() if v is not None})


def changed_tpms(warehouse: str | None, rules: Any = None, vehicle: Any = "paper-d",
                 categories: Sequence[str] | None = None) -> list[TPMAction]:
    """Per category, whether its TPM must be rebuilt (``stale``) at the current dataset version.

    A category is *unchanged* when its members at the current version equal its members at the
    dataset version of its most recent TPM (so a refresh that brought nothing new for it, or a
    re-run after a crash, builds nothing); categories without drives are skipped.
    """
    import pyarrow.compute as pc

    from tasks.categorise import categorise, tpm_index

    wh = open_warehouse(warehouse)
    v = wh.version()
    if v is None:
        return []
    only = list(categories) if categories else None
    now = categorise(wh, rules, v, vehicle, categories=only)
    at: dict[int, dict[str, list[str]]] = {v: now}
    index = tpm_index(wh)
    out = []
    for cat, members in now.items():
        if not members:
            out.append(TPMAction(cat, "skipped", reason=f"no drives: the category rules put none of dataset version "
                                                        f"{v}'s drives in {cat}, so there is nothing to build a TPM from"))
            continue
        rows = index.filter(pc.equal(index["category"], cat)).to_pylist() if index.num_rows else []
        if rows:
            last = rows[-1]
            tv = int(last["dataset_version"])
            if tv not in at:  # every category at that version at once: one frame per version, not per category
                at[tv] = categorise(wh, rules, tv, vehicle, categories=only)
            if at[tv].get(cat) == members:
                out.append(TPMAction(cat, "unchanged", last["tpm_id"], tv, len(members)))
                continue
        out.append(TPMAction(cat, "stale", tpm_dataset_version=v, n_drives=len(members)))
    return out


@dataclass
class RefreshReport:
    """What a refresh did: its plan, the version after it, each ingest, the categories and the TPMs."""

    plan: RefreshPlan
    version_after: int | None
    ingests: list[tuple[str, IngestResult]]
    categories: dict[str, Any]
    tpms: list[TPMAction]
    seconds: float
    files: dict[str, str] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """The refresh report's JSON (the flow's result, the report files, the Prefect artifact)."""
        p = self.plan
        return jsonable({"warehouse": p.warehouse, "landing": p.landing, "version_before": p.version_before,
                         "version_after": self.version_after, "new_version": self.version_after != p.version_before,
                         "n_files": p.n_files, "n_new": p.n_new, "repairs": p.repairs,
                         "ingests": [ingest_summary(prof, r) for prof, r in self.ingests],
                         "categories": self.categories, "tpms": [t.to_dict() for t in self.tpms],
                         "seconds": self.seconds, "report": self.files})


def refresh_report(plan: RefreshPlan, ingests: Sequence[IngestResult], categories: dict[str, Any],
                   tpms: Sequence[TPMAction], staged: Sequence[StagedTPM]) -> RefreshReport:
    """The report of a refresh whose stale TPMs were staged (``staged``, in the order of the stale actions)."""
    done = iter(staged)
    actions = [t.staged(next(done)) if t.action == "stale" else t for t in tpms]
    return RefreshReport(plan, open_warehouse(plan.warehouse).version(),
                         [(g["profile"], r) for g, r in zip(plan.fresh, ingests)], categories, actions,
                         time.monotonic() - plan.started)


def write_refresh_report(report_dir: str | Path, report: dict[str, Any]) -> dict[str, str]:
    """``refresh-<UTC time>.json`` and ``.md`` in ``report_dir`` — a local folder or a URI
    (``s3://…``, beside an object-store warehouse) through pyarrow's filesystems; returns their paths."""
    from datetime import datetime

    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%S%fZ")
    texts = {"json": json.dumps(jsonable(report), indent=2) + "\n", "markdown": refresh_markdown(report)}
    names = {"json": f"refresh-{stamp}.json", "markdown": f"refresh-{stamp}.md"}
    if "://" in str(report_dir):
        import pyarrow.fs as pafs

        fs, base = pafs.FileSystem.from_uri(str(report_dir).rstrip("/"))
        fs.create_dir(base, recursive=True)
        for k, text in texts.items():
            with fs.open_output_stream(f"{base}/{names[k]}") as out:
                out.write(text.encode())
        return {k: f"{str(report_dir).rstrip('/')}/{names[k]}" for k in texts}
    d = Path(report_dir)
    d.mkdir(parents=True, exist_ok=True)
    for k, text in texts.items():
        (d / names[k]).write_text(text)
    return {k: str(d / names[k]) for k in texts}


def _cell(text: Any) -> str:
    """A Markdown table cell: one line, pipes escaped."""
    return " ".join(str(text or "").split()).replace("|", "\\|")


def refresh_markdown(r: dict[str, Any]) -> str:
    lines = [f"# Fleet DB refresh — dataset version {r.get('version_before')} → {r.get('version_after')}", "",
             f"Warehouse `{r.get('warehouse')}`; {r.get('n_files', 0)} source files seen, {r.get('n_new', 0)} new.", ""]
    fixed = repair_lines(r.get("repairs")) + [x for g in r.get("ingests") or [] for x in repair_lines(g.get("repairs"))]
    if fixed:
        lines += [f"- {x}" for x in fixed] + [""]
    ing = r.get("ingests") or []
    if ing:
        lines += ["| profile | ingested | duplicates | quarantined | table version |", "|---|---|---|---|---|"]
        lines += [f"| {Path(str(g.get('profile'))).name} | {g.get('ingested')} | {g.get('duplicates')} | "
                  f"{g.get('quarantined')} | {g.get('table_version')} |" for g in ing]
    else:
        lines.append("Nothing new to ingest.")
    quarantined = [q for g in ing for q in g.get("quarantine_reasons") or []]
    if quarantined:
        lines += ["", f"## Quarantined ({len(quarantined)})", "", "| file | drive | reason |", "|---|---|---|"]
        lines += [f"| `{q.get('file')}` | {q.get('drive_id') or ''} | {_cell(q.get('reason'))} |" for q in quarantined]
    notes = [n for g in ing for n in g.get("notes") or []]
    if notes:
        lines += ["", f"## Warnings ({len(notes)} notes)", "", "| file | note |", "|---|---|"]
        lines += [f"| `{Path(str(n.get('file'))).name}` | {_cell(n.get('note'))} |" for n in notes[:200]]
        if len(notes) > 200:
            lines.append(f"\n… {len(notes) - 200} more in the refresh JSON.")
    cats = (r.get("categories") or {}).get("categories") or []
    if cats:
        lines += ["", "| category | drives |", "|---|---|"] + [f"| {c['category']} | {c['n_drives']} |" for c in cats]
    tpms = r.get("tpms") or []
    if tpms:
        lines += ["", "| category | TPM | action |", "|---|---|---|"]
        lines += [f"| {t['category']} | {t.get('tpm_id', '')} | {t['action']}"
                  f"{(': ' + _cell(t['reason'])) if t.get('reason') else ''} |" for t in tpms]
    return "\n".join(lines) + "\n"
