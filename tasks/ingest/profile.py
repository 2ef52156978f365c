"""Source profiles: where speed is in a log file, and how to split it into drives.

A profile is a YAML or JSON file validated against ``schemas/source_profile.json``; see that
schema for every key. Examples live in ``data/sample/profiles/``. Relative file paths in a
profile (``speed.dbc``) resolve relative to the profile file.

.. code-block:: yaml

    format: csv
    vehicle_id: null          # default: the file's parent folder name
    tags: {region: chicago, vehicle_type: car}
    speed: {time_column: timestamp, time_unit: datetime, speed_column: speed_mph, speed_unit: mph}
    segmentation: {gap_s: 30, standstill_split_s: 300}
"""

from __future__ import annotations

import json
from functools import lru_cache
from pathlib import Path
from typing import Any, Literal

import jsonschema
import yaml
from pydantic import ConfigDict, Field

from equicycle.errors import ProfileError
from equicycle.numbers import StrictNumbers
from schemas import load_json_schema


class MdfChannel(StrictNumbers):
    """MDF decoded-signal channel: a name, or names of which the first found wins; optional group."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    channel: str | list[str]
    group: int | str | None = None  # 0-based data group index, or its acquisition / source name


class SignalSpec(StrictNumbers):
    """Where one signal is; only the keys of the profile's format are used (see the JSON Schema)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    # CAN
    dbc: str | None = None
    message: str | int | None = None
    signal: str | None = None
    frame_id: int | None = None
    allow_truncated: bool = False  # CAN/CSV: keep what comes before a truncated/damaged last record
    # ROS / MCAP
    topic: str | None = None
    field: str | None = None
    kind: Literal["field", "navsatfix"] | None = None
    time_source: Literal["auto", "header", "log"] = "auto"
    abs: bool = False                        # speed = |field|
    norm: list[str] | None = None            # speed = Euclidean norm of these dotted fields
    distance: Literal["haversine", "enu"] | None = None  # navsatfix: distance between fixes
    # CSV
    column: str | int | None = None
    time_column: str | int | None = None
    time_unit: str | None = None
    time_format: str | None = None
    timezone: str | None = None
    speed_column: str | int | None = None
    speed_unit: Literal["mps", "kmh", "mph"] | None = None
    delimiter: str | None = None
    decimal: Literal[".", ","] = "."          # CSV: decimal mark ("12,5" needs ",")
    skip_rows: int = 0
    header: bool = True
    # MDF (decoded signals; bus-logging MDF uses the CAN keys)
    mdf: MdfChannel | None = None
    # any format
    unit: str | None = None
    scale: float | None = None


class Segmentation(StrictNumbers):
    """How a trace is split into drives and flagged (all SI)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    gap_s: float = 30.0                       # [s] a gap longer than this ends a drive
    standstill_split_s: float | None = 300.0  # [s] a standstill longer than this ends a drive
    min_drive_s: float = 3.0                  # [s] shorter drives are dropped
    min_distance_m: float = 0.0               # [m] drives with less distance are dropped
    implausible_accel_mps2: float = 6.0       # [m/s²] |a| above this is flagged
    standstill_mps: float = 0.01              # [m/s] |v| below this is snapped to 0


class Limits(StrictNumbers):
    """What a decoded trace must respect to be stored as is (all SI; ``limits`` in the profile).

    File-level: a median sample period outside ``sample_period_s`` (a time column in ms read as
    s shows as a 1000-s period) quarantines the file with a hint at the unit; time stamps beyond
    ``max_abs_time_s`` (e.g. ``1e300``) are dropped with a note; time going back by more than
    ``max_time_back_s`` is a clock reset and ends the drive there (smaller steps back are sorted).

    Drive-level: speeds above ``max_speed_mps``, and negative speeds below
    ``-negative_tolerance_mps`` unless ``signed_speed`` says the signal is a signed reversing speed
    (then |v| is taken), are violations; smaller negatives are noise around standstill (|v| taken). ``on_violation``
    chooses what happens to a violating drive: ``quarantine`` (default; the drive is left out
    and a quarantine row gives the file, the drive and the reason) or ``flag`` (the drive is kept
    and its quality record names the violations, ``violations`` plus the counts).
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    max_speed_mps: float = 70.0                         # [m/s] 252 km/h
    sample_period_s: list[float] = Field(default_factory=lambda: [1e-4, 10.0], min_length=2, max_length=2)  # [s]
    max_abs_time_s: float = 1e10                        # [s] |t| beyond this is not a time stamp
    max_time_back_s: float = 1.0                        # [s] a larger step back is a clock reset
    signed_speed: bool = False                          # negative speed = reversing: take |v|
    negative_tolerance_mps: float = 0.5                 # [m/s] smaller negatives are sensor noise
    on_violation: Literal["quarantine", "flag"] = "quarantine"


class SourceProfile(StrictNumbers):
    """A validated source profile (see ``schemas/source_profile.json``)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    format: Literal["auto", "can", "mcap", "rosbag1", "rosbag2", "csv", "mdf"]
    speed: SignalSpec
    name: str | None = None
    vehicle_id: str | None = None
    tags: dict[str, Any] = Field(default_factory=dict)
    include: list[str] = Field(default_factory=list)
    exclude: list[str] = Field(default_factory=list)
    extras: dict[str, SignalSpec] = Field(default_factory=dict)
    segmentation: Segmentation = Field(default_factory=Segmentation)
    limits: Limits = Field(default_factory=Limits)
    #: folder of the profile file; relative paths resolve against it (None: the working directory)
    base_dir: str | None = None
    #: where the profile came from (file path or "<dict>")
    source: str = "<dict>"

    def resolve(self, rel: str | Path) -> Path:
        """A path named in the profile, resolved relative to the profile file."""
        p = Path(rel).expanduser()
        if p.is_absolute() or self.base_dir is None:
            return p
        return Path(self.base_dir) / p

    def to_json(self) -> str:
        """The profile as a compact JSON string (stored with every drive)."""
        d = self.model_dump(mode="json", exclude_none=True, exclude={"base_dir"})
        return json.dumps(d, sort_keys=True, separators=(",", ":"))


@lru_cache(maxsize=1)
def _validator() -> jsonschema.protocols.Validator:
    schema = load_json_schema("source_profile")
    cls = jsonschema.validators.validator_for(schema)
    cls.check_schema(schema)
    return cls(schema)


def validate_profile_dict(data: Any, where: str = "<dict>") -> None:
    """Raise :class:`ProfileError` listing every problem of ``data`` against the JSON Schema."""
    errors = sorted(_validator().iter_errors(data), key=lambda e: list(e.absolute_path))
    if errors:
        problems = [f"{'/'.join(str(p) for p in e.absolute_path) or '(top level)'}: {e.message}" for e in errors]
        raise ProfileError(f"source profile {where} is invalid: " + "; ".join(problems) +
                           " (see schemas/source_profile.json)", file=where, problems=problems)


def profile_from_dict(data: dict[str, Any], base_dir: str | Path | None = None, source: str = "<dict>") -> SourceProfile:
    """Validate a profile mapping and build a :class:`SourceProfile`."""
    from pydantic import ValidationError

    from equicycle.numbers import reject_nonfinite

    reject_nonfinite(data, f"source profile {source}")
    validate_profile_dict(data, source)
    _check_format_keys(data, source)
    try:
        return SourceProfile(**data, base_dir=None if base_dir is None else str(base_dir), source=source)
    except ValidationError as e:
        problems = [f"{'.'.join(map(str, x['loc']))}: {x['msg']}" for x in e.errors()]
        raise ProfileError(f"source profile {source} is invalid: " + "; ".join(problems), file=source,
                           problems=problems) from None


def load_profile(path: str | Path | dict[str, Any] | SourceProfile) -> SourceProfile:
    """Load and validate a profile from a YAML/JSON file (or pass through a dict / profile)."""
    if isinstance(path, SourceProfile):
        return path
    if isinstance(path, dict):
        return profile_from_dict(path)
    p = Path(path)
    if p.is_dir():
        inside = sorted(q.name for q in p.iterdir() if q.suffix.lower() in (".yaml", ".yml", ".json"))[:5]
        hint = f" (it holds {', '.join(inside)})" if inside else ""
        raise ProfileError(f"source profile {p} is a folder, not a profile file{hint}; pass --profile with one "
                           f"YAML or JSON file (examples: data/sample/profiles/cmap.yaml)", file=str(p))
    if not p.is_file():
        what = "is not a regular file (a FIFO, socket or device)" if p.exists() else "does not exist"
        raise ProfileError(f"source profile {p} {what}; pass --profile with a YAML or JSON file "
                           f"(examples: data/sample/profiles/)", file=str(p))
    from equicycle.strictload import ConfigFileError, DuplicateKeyError, load_yaml, loads_json, read_config_text

    try:
        text = read_config_text(p)
        data = loads_json(text) if p.suffix.lower() == ".json" else load_yaml(text)
    except DuplicateKeyError as e:
        raise ProfileError(f"source profile {p}: {e}", file=str(p), key=e.key) from None
    except ConfigFileError as e:
        raise ProfileError(f"source profile {e}", file=str(p)) from None
    except (OSError, UnicodeDecodeError, yaml.YAMLError, json.JSONDecodeError) as e:
        raise ProfileError(f"source profile {p} cannot be parsed: {e}", file=str(p)) from None
    if not isinstance(data, dict):
        raise ProfileError(f"source profile {p} must be a mapping with at least `format` and `speed`",
                           file=str(p))
    return profile_from_dict(data, base_dir=p.resolve().parent, source=str(p))


def _check_format_keys(data: dict[str, Any], where: str) -> None:
    fmt = data.get("format")
    speed = data.get("speed", {})
    problems = []
    if fmt == "can":
        for k in ("dbc", "signal"):
            if k not in speed:
                problems.append(f"speed.{k} is required for format can")
        if "message" not in speed and "frame_id" not in speed:
            problems.append("speed.message or speed.frame_id is required for format can")
    elif fmt == "mdf":
        can_keys = "dbc" in speed and "signal" in speed and ("message" in speed or "frame_id" in speed)
        if "mdf" not in speed and not can_keys:
            problems.append("format mdf needs speed.mdf.channel (decoded signals) or speed.dbc, speed.message and "
                            "speed.signal (bus logging), or both")
    elif fmt == "csv":
        for k in ("time_column", "speed_column", "speed_unit"):
            if k not in speed:
                problems.append(f"speed.{k} is required for format csv")
    elif fmt in ("mcap", "rosbag1", "rosbag2"):
        if "topic" not in speed:
            problems.append(f"speed.topic is required for format {fmt}")
        if "field" not in speed and "norm" not in speed and speed.get("kind") != "navsatfix":
            problems.append(f"speed.field (dotted path), speed.norm or speed.kind: navsatfix is required "
                            f"for format {fmt}")
    if problems:
        raise ProfileError(f"source profile {where} is incomplete: " + "; ".join(problems), file=where,
                           problems=problems)
