"""Cycle orders: the pydantic order model and its validation, and the lineage manifest."""

from tasks.order.manifest import (
    build_manifest,
    code_version,
    derive_seeds,
    file_entries,
    read_manifest,
    sha256_file,
    table_versions,
    verify_files,
    write_manifest,
)
from tasks.order.model import Order, load_order_data, order_json_schema, resolve_targets, validate_order

__all__ = ["Order", "build_manifest", "code_version", "derive_seeds", "file_entries", "load_order_data",
           "order_json_schema", "read_manifest", "resolve_targets", "sha256_file", "table_versions",
           "validate_order", "verify_files", "write_manifest"]
