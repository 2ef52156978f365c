"""JSON and YAML parsing that refuses a key given twice in one object.

``json.loads`` and ``yaml.safe_load`` keep the last value of a repeated key without a word, so an
order with two ``"n_cycles"`` or a profile with two ``speed_unit`` silently runs with one of them.
:func:`loads_json` and :func:`load_yaml` raise :class:`DuplicateKeyError` naming the key (and, for
YAML, its line) instead.
"""

from __future__ import annotations

import json
import os
import stat
from pathlib import Path
from typing import Any

import yaml


class DuplicateKeyError(ValueError):
    """A key given twice in one JSON object or YAML mapping; ``key`` names it."""

    def __init__(self, key: str, where: str = "") -> None:
        super().__init__(f"the key {key!r} is given twice in one object{where}; keep one of them")
        self.key = key


def _pairs(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in pairs:
        if k in out:
            raise DuplicateKeyError(k, f" (with the keys {', '.join(sorted(map(str, out)))})")
        out[k] = v
    return out


def loads_json(text: str) -> Any:
    """``json.loads`` that raises :class:`DuplicateKeyError` on a repeated key."""
    return json.loads(text, object_pairs_hook=_pairs)


class _StrictLoader(yaml.SafeLoader):
    pass


def _mapping(loader: _StrictLoader, node: yaml.MappingNode, deep: bool = False) -> dict[Any, Any]:
    loader.flatten_mapping(node)
    seen: dict[Any, Any] = {}
    for k_node, _v_node in node.value:
        k = loader.construct_object(k_node, deep=deep)
        if k in seen:
            raise DuplicateKeyError(str(k), f" (line {k_node.start_mark.line + 1}, first on line {seen[k] + 1})")
        seen[k] = k_node.start_mark.line
    return yaml.SafeLoader.construct_mapping(loader, node, deep=deep)


_StrictLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _mapping)


def load_yaml(text: str) -> Any:
    """``yaml.safe_load`` that raises :class:`DuplicateKeyError` on a repeated key."""
    return yaml.load(text, Loader=_StrictLoader)  # noqa: S506 - a SafeLoader subclass


#: a configuration file (profile, rig file, order, rules) is at most this big [bytes]
MAX_CONFIG_BYTES = 64 * 1024 * 1024


class ConfigFileError(ValueError):
    """A configuration file that is not a regular file of bounded size (a FIFO, a device, a huge file)."""


def read_config_text(path: str | Path, max_bytes: int = MAX_CONFIG_BYTES) -> str:
    """The text of a configuration file: a regular file (a FIFO or ``/dev/zero`` is refused before a
    byte is read; the open does not block) of at most ``max_bytes``. OSError as ``open`` raises it."""
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise ConfigFileError(f"{path} is not a regular file (a FIFO, socket or device); give a file")
        if st.st_size > max_bytes:
            raise ConfigFileError(f"{path} holds {st.st_size} bytes, more than a configuration file's "
                                  f"{max_bytes}")
        with os.fdopen(fd, "rb", closefd=False) as f:
            data = f.read(max_bytes + 1)
    finally:
        os.close(fd)
    if len(data) > max_bytes:
        raise ConfigFileError(f"{path} grew beyond {max_bytes} bytes while it was read")
    return data.decode("utf-8")


__all__ = ["ConfigFileError", "DuplicateKeyError", "MAX_CONFIG_BYTES", "load_yaml", "loads_json", "read_config_text"]
