"""Deployments of the flows, built from ``prefect.yaml`` and served by ``equicycle serve``.

:func:`load_deployments` reads the ``deployments`` list of ``prefect.yaml`` (entrypoint,
parameters, schedules with cron and timezone, description, tags) and turns each into a
``flow.to_deployment(...)``; :func:`serve` runs them all in this process with
:func:`prefect.serve` (no work pool or worker needed). The refresh schedule can be changed
without editing the file: ``cron``/``timezone`` arguments, or ``EQUICYCLE_REFRESH_CRON`` /
``EQUICYCLE_REFRESH_TZ``.
"""

from __future__ import annotations

import importlib.util
import os
import sys
from pathlib import Path
from typing import Any

import yaml

from equicycle.errors import InputError
from equicycle.paths import ROOT

PREFECT_YAML = ROOT / "prefect.yaml"
#: the deployment whose schedule ``cron``/``timezone`` and EQUICYCLE_REFRESH_CRON/_TZ override
REFRESH_DEPLOYMENT = "nightly"


def _load_flow(entrypoint: str, base: Path):
    path, _, name = entrypoint.partition(":")
    p = (base / path).resolve()
    if not p.is_file() or not name:
        raise InputError(f"deployment entrypoint {entrypoint!r}: expected 'path/to/file.py:flow_function' "
                         f"relative to {base}", where=entrypoint)
    mod_name = ".".join(p.relative_to(ROOT).with_suffix("").parts) if p.is_relative_to(ROOT) else p.stem
    if mod_name in sys.modules:
        mod = sys.modules[mod_name]
    else:
        mod = importlib.import_module(mod_name) if p.is_relative_to(ROOT) else _import_file(p)
    fl = getattr(mod, name, None)
    if fl is None:
        raise InputError(f"deployment entrypoint {entrypoint!r}: {p} has no flow {name!r}", where=entrypoint)
    return fl


def _import_file(p: Path):
    spec = importlib.util.spec_from_file_location(p.stem, p)
    mod = importlib.util.module_from_spec(spec)
    assert spec.loader is not None
    spec.loader.exec_module(mod)
    return mod


def deployment_specs(config: str | Path | None = None) -> list[dict[str, Any]]:
    """The ``deployments`` entries of ``prefect.yaml``."""
    p = Path(config) if config else PREFECT_YAML
    if not p.is_file():
        raise InputError(f"{p} does not exist; pass the prefect.yaml to serve", where=str(p))
    data = yaml.safe_load(p.read_text()) or {}
    deps = data.get("deployments") or []
    if not deps:
        raise InputError(f"{p}: no deployments", where=str(p))
    return deps


def load_deployments(config: str | Path | None = None, cron: str | None = None, timezone: str | None = None,
                     parameters: dict[str, dict[str, Any]] | None = None) -> list[Any]:
    """RunnerDeployments for every entry of ``prefect.yaml`` (see the module docstring).

    parameters : per deployment name, parameter defaults to add/override (e.g. the warehouse).
    """
    from prefect.schedules import Cron

    base = Path(config).resolve().parent if config else ROOT
    cron = cron or os.environ.get("EQUICYCLE_REFRESH_CRON")
    timezone = timezone or os.environ.get("EQUICYCLE_REFRESH_TZ")
    out = []
    for spec in deployment_specs(config):
        fl = _load_flow(spec["entrypoint"], base)
        schedules = []
        for s in spec.get("schedules") or []:
            if "cron" in s:
                mine = spec["name"] == REFRESH_DEPLOYMENT  # the overrides are the refresh's schedule
                schedules.append(Cron((mine and cron) or s["cron"], timezone=(mine and timezone) or s.get("timezone"),
                                      active=s.get("active", True)))
        params = dict(spec.get("parameters") or {})
        params.update((parameters or {}).get(spec["name"], {}))
        out.append(fl.to_deployment(name=spec["name"], schedules=schedules or None, parameters=params,
                                    description=spec.get("description"), tags=spec.get("tags")))
    return out


def serve(config: str | Path | None = None, cron: str | None = None, timezone: str | None = None,
          parameters: dict[str, dict[str, Any]] | None = None, limit: int | None = None) -> None:
    """Serve every deployment of ``prefect.yaml`` until interrupted."""
    from prefect import serve as prefect_serve

    prefect_serve(*load_deployments(config, cron, timezone, parameters), limit=limit)
