"""Categories of drives: the paper's two built-in schemes and user rules (YAML, JSON Schema).

Built-in categories (METHOD §4, paper C §5.1), on the drive_stats columns::

    urban    0 < v̄_pos ≤ 40 km/h        short    0 < x_tot ≤ 14 km
    mixed   40 < v̄_pos ≤ 72 km/h        medium  14 < x_tot ≤ 32 km
    highway 72 < v̄_pos                  long    32 < x_tot

User rules (``schemas/category_rules.json``)::

    version: 1
    categories:
      urban_cars:
        description: urban drives of passenger cars in the west
        where:
          all:
            - category: urban                  # a built-in or another user category
            - tag: vehicle_type                # drives.tags JSON (also vehicle_id, source_format)
              in: [car, suv]                   # or  equals: car   /  exists: true
            - stat: max_speed_kmh              # any drive_stats / drives column, units in the name;
              max: 90                          #   edge aliases *_kmh *_km *_kw *_kj *_mj convert to SI
            - any:
                - stat: stops_per_km
                  gt: 1
                - not: {tag: region, equals: north}

Ranges: ``min`` ≤ x, x ≤ ``max``, ``gt`` < x, x < ``lt``; every given bound must hold; a NaN
statistic or a missing tag never matches (``not`` of it does). Tag values compare as strings
(non-strings as their JSON text, so ``equals: 3`` matches the tag 3 and "3").

Memberships are computed on the fly from the drive_stats table (cheap: one vectorised pass over
a table with one row per drive), so they can never go stale; :func:`store_memberships` also
records them in the Delta table ``categories`` (category, drive_id, dataset_version, rules_hash),
once per (category hash, dataset version).

Definition hash: a category's ``where`` with every category reference expanded inline, stat
aliases resolved to their SI column and bounds, as canonical JSON, plus the reference vehicle's
parameter hash when a vehicle-dependent statistic (α, β, γ, MTF, power, modes) is used. Two
spellings of the same rule (``max_speed_kmh: {max: 36}`` vs ``max_speed_mps: {max: 10}``) give
the same hash. It keys the TPM artifacts.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import jsonschema
import numpy as np
import numpy.typing as npt
import pandas as pd
import pyarrow as pa
import yaml

from equicycle.errors import InputError
from equicycle.units import KMH
from schemas import load_json_schema
from schemas.stats import STAT_COLUMNS

LANG_VERSION = 1

BUILTIN: dict[str, dict[str, Any]] = {
    "urban": {"description": "0 < mean positive speed ≤ 40 km/h (paper C §5.1)",
              "where": {"stat": "mean_pos_speed_kmh", "gt": 0, "max": 40}},
    "mixed": {"description": "40 < mean positive speed ≤ 72 km/h",
              "where": {"stat": "mean_pos_speed_kmh", "gt": 40, "max": 72}},
    "highway": {"description": "mean positive speed > 72 km/h",
                "where": {"stat": "mean_pos_speed_kmh", "gt": 72}},
    "short": {"description": "0 < distance ≤ 14 km", "where": {"stat": "distance_km", "gt": 0, "max": 14}},
    "medium": {"description": "14 < distance ≤ 32 km", "where": {"stat": "distance_km", "gt": 14, "max": 32}},
    "long": {"description": "distance > 32 km", "where": {"stat": "distance_km", "gt": 32}},
}
SCHEMES = {"speed": ("urban", "mixed", "highway"), "distance": ("short", "medium", "long")}

#: unit aliases accepted at the edge: suffix → (SI suffix, factor to SI)
ALIASES = {"_kmh": ("_mps", KMH), "_km": ("_m", 1000.0), "_kw": ("_w", 1000.0), "_kj": ("_j", 1000.0),
           "_mj": ("_j", 1e6)}
#: measure() names accepted for the renamed columns
RENAMED = {k: col for k, (col, *_rest) in STAT_COLUMNS.items() if k != col}
#: columns of the drives table usable as tags
TAG_COLUMNS = ("vehicle_id", "source_format")
#: numeric columns of the drives table usable as stats (drive_stats columns win on a clash)
DRIVE_NUMERIC = ("duration_s", "distance_m", "max_speed_mps", "mean_pos_speed_mps", "n_samples")


# ------------------------------------------------------------------------------------- loading
def load_rules(rules: str | Path | Mapping[str, Any] | None) -> dict[str, dict[str, Any]]:
    """User categories from a YAML/JSON file or a mapping, validated; ``{}`` for None.

    Raises :class:`InputError` listing every schema problem with its location, unknown category
    references, reference cycles and names that shadow a built-in category.
    """
    if rules is None:
        return {}
    where = "rules"
    if isinstance(rules, (str, Path)):
        p = Path(rules)
        where = str(p)
        if not p.is_file():
            what = "is not a regular file (a FIFO, socket or device)" if p.exists() else "does not exist"
            raise InputError(f"rules file {p} {what}; pass a YAML file following schemas/category_rules.json",
                             where=where)
        from equicycle.strictload import ConfigFileError, DuplicateKeyError, load_yaml, read_config_text

        try:
            data = load_yaml(read_config_text(p))
        except (DuplicateKeyError, ConfigFileError, UnicodeDecodeError) as e:
            raise InputError(f"rules file {p}: {e}", where=where) from None
        except OSError as e:
            raise InputError(f"rules file {p}: cannot read it: {e.strerror or e}", where=where) from None
        except yaml.YAMLError as e:
            raise InputError(f"rules file {p} is not valid YAML: {e}", where=where) from None
    else:
        data = dict(rules)
    from equicycle.numbers import reject_nonfinite

    reject_nonfinite(data, where)
    validator = jsonschema.Draft202012Validator(load_json_schema("category_rules"))
    errors = sorted(validator.iter_errors(data), key=lambda e: list(e.absolute_path))
    if errors:
        problems = [f"at {_loc(e.absolute_path)}: {_msg(e)}" for e in errors]
        raise InputError(f"{where}: category rules do not follow schemas/category_rules.json: "
                         + "; ".join(problems), where=where, problems=problems)
    cats = dict(data["categories"])
    clash = sorted(set(cats) & set(BUILTIN))
    if clash:
        raise InputError(f"{where}: categories {clash} are built in; give your categories other names",
                         where=where, problems=clash)
    all_defs = {**BUILTIN, **cats}
    for name in cats:
        resolve(name, all_defs, where=where)  # unknown refs, cycles
    return cats


def _loc(path: Any) -> str:
    parts = []
    for p in path:
        parts.append(f"[{p}]" if isinstance(p, int) else (f".{p}" if parts else str(p)))
    return "".join(parts) or "top level"


def _msg(e: jsonschema.ValidationError) -> str:
    if e.validator == "oneOf" and isinstance(e.instance, dict):
        return (f"{json.dumps(e.instance)[:80]} is not a valid condition (use exactly one of all/any/not/"
                "tag/stat/category; a tag needs one of equals/in/exists; a stat needs min/max/gt/lt)")
    return e.message


def definitions(rules: str | Path | Mapping[str, Any] | None = None) -> dict[str, dict[str, Any]]:
    """Built-in plus user category definitions (name → {description, where})."""
    return {**BUILTIN, **load_rules(rules)}


# ------------------------------------------------------------------------------------- resolving
def stat_column(name: str, columns: Any = None) -> tuple[str, float]:
    """(SI column, factor to SI) for a stat name, resolving edge aliases (``*_kmh`` → ``*_mps`` / 3.6)."""
    name = RENAMED.get(name, name)
    if columns is not None and name in columns:
        return name, 1.0
    for suf, (si, f) in ALIASES.items():
        if name.endswith(suf):
            base = RENAMED.get(name[: -len(suf)] + si, name[: -len(suf)] + si)
            if columns is None or base in columns:
                return base, f
    if columns is None:
        return name, 1.0
    raise InputError(f"unknown statistic {name!r}; known: {sorted(columns)} (aliases: *_kmh, *_km, *_kw, *_kj, "
                     "*_mj convert to the SI column)", where="category rules", stat=name)


def known_stats() -> list[str]:
    return sorted(set(c for c, *_ in STAT_COLUMNS.values()) | set(DRIVE_NUMERIC) | {"n_samples"})


def resolve(name: str, defs: Mapping[str, Mapping[str, Any]], where: str = "rules",
            _stack: tuple[str, ...] = ()) -> dict[str, Any]:
    """The ``where`` of category ``name`` with references expanded and stats in SI (canonical form)."""
    if name not in defs:
        raise InputError(f"{where}: unknown category {name!r}" + (f" (referenced from {_stack[-1]!r})" if _stack else "")
                         + f"; known: {sorted(defs)}", where=where, category=name)
    if name in _stack:
        raise InputError(f"{where}: category reference cycle {' → '.join(_stack + (name,))}", where=where,
                         category=name)
    return _canon(defs[name]["where"], defs, where, _stack + (name,))


def _canon(node: Mapping[str, Any], defs: Mapping[str, Any], where: str, stack: tuple[str, ...]) -> dict[str, Any]:
    if "all" in node:
        return {"all": [_canon(n, defs, where, stack) for n in node["all"]]}
    if "any" in node:
        return {"any": [_canon(n, defs, where, stack) for n in node["any"]]}
    if "not" in node:
        return {"not": _canon(node["not"], defs, where, stack)}
    if "category" in node:
        return resolve(node["category"], defs, where, stack)
    if "tag" in node:
        out: dict[str, Any] = {"tag": node["tag"]}
        if "equals" in node:
            out["in"] = [_tagval(node["equals"])]
        elif "in" in node:
            out["in"] = sorted({_tagval(x) for x in node["in"]})
        else:
            out["exists"] = bool(node["exists"])
        return out
    try:
        col, f = stat_column(node["stat"], known_stats())
    except InputError as e:
        raise InputError(f"{where}: category {stack[-1]!r}: {e.message}", where=where, category=stack[-1],
                         stat=node["stat"]) from None
    out = {"stat": col}
    for b in ("min", "max", "gt", "lt"):
        if b in node:
            out[b] = float(node[b]) * f
    lo = max([out[b] for b in ("min", "gt") if b in out], default=-np.inf)
    hi = min([out[b] for b in ("max", "lt") if b in out], default=np.inf)
    if lo > hi:
        raise InputError(f"{where}: range on {node['stat']!r} is empty (lower bound {lo:g} > upper bound {hi:g} in SI)",
                         where=where, stat=node["stat"])
    return out


def _tagval(x: Any) -> str:
    return x if isinstance(x, str) else json.dumps(x)


def uses_vehicle(node: Mapping[str, Any]) -> bool:
    from tasks.categorise.stats import VEHICLE_DEPENDENT

    if "stat" in node:
        return node["stat"] in VEHICLE_DEPENDENT
    kids = node.get("all") or node.get("any") or ([node["not"]] if "not" in node else [])
    return any(uses_vehicle(k) for k in kids)


def definition_hash(canonical: Mapping[str, Any], vehicle_hash: str | None = None) -> str:
    """sha256[:16] of a resolved definition (+ the vehicle hash when it uses vehicle-dependent stats)."""
    key: dict[str, Any] = {"lang": LANG_VERSION, "where": canonical}
    if vehicle_hash is not None and uses_vehicle(canonical):
        key["vehicle_hash"] = vehicle_hash
    return hashlib.sha256(json.dumps(key, sort_keys=True, separators=(",", ":")).encode()).hexdigest()[:16]


# ------------------------------------------------------------------------------------- evaluating
def category_frame(drives: pa.Table, stats: pa.Table) -> pd.DataFrame:
    """One row per drive (index drive_id): drive_stats columns, numeric drive columns, parsed tags."""
    st = stats.to_pandas().set_index("drive_id")
    dr = drives.to_pandas().set_index("drive_id")
    missing = sorted(set(dr.index) - set(st.index))
    if missing:
        raise InputError(f"no drive statistics for {len(missing)} drive(s) (e.g. {missing[0]}); run "
                         "compute_drive_stats first", where="category_frame")
    frame = st.loc[dr.index].copy()
    for c in DRIVE_NUMERIC:
        if c in dr.columns and c not in frame.columns:
            frame[c] = dr[c]
    tags = []
    cols = {c: dr[c].tolist() for c in TAG_COLUMNS if c in dr.columns}  # plain lists: no per-row pandas lookups
    for i, raw in enumerate(dr["tags"].tolist() if "tags" in dr.columns else [None] * len(dr)):
        t = json.loads(raw) if isinstance(raw, str) and raw else {}
        t = dict(t) if isinstance(t, dict) else {}
        for c, vals in cols.items():
            if c not in t and vals[i] is not None:
                t[c] = vals[i]
        tags.append({k: _tagval(v) for k, v in t.items() if v is not None})
    frame["_tags"] = tags
    return frame


def evaluate(node: Mapping[str, Any], frame: pd.DataFrame) -> npt.NDArray[np.bool_]:
    """Membership mask of a *resolved* condition (see :func:`resolve`) over ``frame``."""
    n = len(frame)
    if "all" in node:
        m = np.ones(n, dtype=bool)
        for k in node["all"]:
            m &= evaluate(k, frame)
        return m
    if "any" in node:
        m = np.zeros(n, dtype=bool)
        for k in node["any"]:
            m |= evaluate(k, frame)
        return m
    if "not" in node:
        return ~evaluate(node["not"], frame)
    if "tag" in node:
        name = node["tag"]
        if "exists" in node:
            has = np.fromiter((name in t for t in frame["_tags"]), dtype=bool, count=n)
            return has if node["exists"] else ~has
        allowed = set(node["in"])
        return np.fromiter((t.get(name) in allowed for t in frame["_tags"]), dtype=bool, count=n)
    col = node["stat"]
    if col not in frame.columns:
        raise InputError(f"statistic {col!r} is not in the drive statistics; known: "
                         f"{sorted(c for c in frame.columns if not c.startswith('_'))}", where="category rules",
                         stat=col)
    x = frame[col].to_numpy(dtype=float)
    with np.errstate(invalid="ignore"):
        m = np.isfinite(x)
        if "min" in node:
            m &= x >= node["min"]
        if "max" in node:
            m &= x <= node["max"]
        if "gt" in node:
            m &= x > node["gt"]
        if "lt" in node:
            m &= x < node["lt"]
    return m


def memberships(frame: pd.DataFrame, defs: Mapping[str, Mapping[str, Any]],
                names: list[str] | None = None) -> dict[str, list[str]]:
    """category → sorted member drive_ids (pure: a frame from :func:`category_frame`)."""
    out = {}
    for name in names or list(defs):
        mask = evaluate(resolve(name, defs), frame)
        out[name] = sorted(frame.index[mask].tolist())
    return out
