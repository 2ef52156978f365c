"""Validated numbers for every YAML and JSON file the product reads (profiles, rig files, orders,
rules): finite, in range, typed.

* :class:`StrictNumbers` is the base of every pydantic model of such a file: no NaN and no ±inf in
  any float field (``allow_inf_nan=False``, lists and nested models included), and a bool is not
  a number (``n_cycles: true`` is refused, not read as 1). Ranges are each field's own
  ``Field(ge=..., le=...)``; keys given once is :mod:`equicycle.strictload`'s part.
* :func:`reject_nonfinite` walks parsed YAML/JSON that is checked by a JSON Schema rather than a
  model (category rules, source profiles before their model) and names the first NaN or ±inf.
"""

from __future__ import annotations

import math
import types
import typing
from typing import Any

from pydantic import BaseModel, ConfigDict, ValidationInfo, field_validator

from equicycle.errors import InputError


def _types(annotation: Any) -> set[Any]:
    """The plain types a field annotation admits (``int | None`` → {int, NoneType})."""
    origin = typing.get_origin(annotation)
    if origin in (typing.Union, types.UnionType):
        out: set[Any] = set()
        for a in typing.get_args(annotation):
            out |= _types(a)
        return out
    if origin is typing.Annotated:
        return _types(typing.get_args(annotation)[0])
    if origin is typing.Literal:
        return {type(a) for a in typing.get_args(annotation)}
    return {annotation}


class StrictNumbers(BaseModel):
    """A model whose numbers are finite and typed: NaN, ±inf and a bool given for a number are errors."""

    model_config = ConfigDict(allow_inf_nan=False)

    @field_validator("*", mode="before")
    @classmethod
    def _bool_is_not_a_number(cls, v: Any, info: ValidationInfo) -> Any:
        if isinstance(v, bool) and info.field_name is not None:
            admits = _types(cls.model_fields[info.field_name].annotation)
            if bool not in admits and admits & {int, float}:
                raise ValueError(f"{str(v).lower()} is a yes/no, not a number; give a number")
        return v


def reject_nonfinite(data: Any, where: str, path: str = "") -> None:
    """InputError naming the first NaN or ±inf anywhere in parsed YAML/JSON ``data``."""
    if isinstance(data, float) and not math.isfinite(data):
        raise InputError(f"{where}: {path or 'the value'} is {data!r}; give a finite number", where=where)
    if isinstance(data, dict):
        for k, v in data.items():
            reject_nonfinite(v, where, f"{path}.{k}" if path else str(k))
    elif isinstance(data, list | tuple):
        for i, v in enumerate(data):
            reject_nonfinite(v, where, f"{path}[{i}]")


__all__ = ["StrictNumbers", "reject_nonfinite"]
