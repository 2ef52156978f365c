"""Arrow schemas of the tables and files equicycle writes, and JSON Schemas of its inputs.

Arrow schemas are Python modules here (one per area); every field carries its unit in the
field metadata (key ``unit``) and in its name (``speed_mps``). JSON Schemas (orders, source
profiles, category rules) are the ``*.json`` files beside them.
"""

from __future__ import annotations

import json
from pathlib import Path

import pyarrow as pa

SCHEMA_DIR = Path(__file__).resolve().parent


def field(name: str, type_: pa.DataType, unit: str | None = None, doc: str = "", nullable: bool = True) -> pa.Field:
    """An Arrow field whose metadata carries its unit and a description."""
    meta = {"unit": unit or "", "doc": doc}
    return pa.field(name, type_, nullable=nullable, metadata=meta)


def unit_of(schema: pa.Schema, name: str) -> str:
    md = schema.field(name).metadata or {}
    return md.get(b"unit", b"").decode()


def load_json_schema(name: str) -> dict:
    """A JSON Schema shipped in this folder, by file stem (``order``, ``source_profile``...)."""
    return json.loads((SCHEMA_DIR / f"{name}.json").read_text())
