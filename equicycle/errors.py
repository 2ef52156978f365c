"""One error hierarchy for the product.

Every error says what was wrong, where, and (where it can) what to do. All errors are
picklable, because Prefect and Dask move them between processes: the constructor keeps
its arguments in ``self.args`` and ``__reduce__`` rebuilds the error from them.
"""

from __future__ import annotations

from typing import Any


class EquicycleError(Exception):
    """Base class of every error equicycle raises on purpose."""

    #: process exit code used by the CLI for this kind of error
    exit_code = 2

    def __init__(self, message: str, **context: Any) -> None:
        super().__init__(message)
        self.message = message
        self.context = context

    def __reduce__(self):  # keep keyword context through pickling
        return (_rebuild, (type(self), self.message, self.context))

    def __str__(self) -> str:
        return self.message

    def to_dict(self) -> dict[str, Any]:
        return {"error": type(self).__name__, "message": self.message, **_jsonable(self.context)}


def _rebuild(cls, message, context):
    err = cls.__new__(cls)
    EquicycleError.__init__(err, message, **context)
    return err


def _jsonable(d: dict[str, Any]) -> dict[str, Any]:
    out = {}
    for k, v in d.items():
        if isinstance(v, (str, int, float, bool)) or v is None:
            out[k] = v
        elif isinstance(v, (list, tuple)):
            out[k] = [x if isinstance(x, (str, int, float, bool)) or x is None else str(x) for x in v]
        else:
            out[k] = str(v)
    return out


class InputError(EquicycleError, ValueError):
    """Bad user input: a cycle, a vehicle file, a profile, an order."""


class CycleError(InputError):
    """A speed trace that cannot be used (empty, NaN, negative, non-monotonic time...)."""


class UnitError(InputError):
    """An unknown or inconsistent unit."""


class VehicleError(InputError):
    """A vehicle parameter set that is missing values or is not physical."""


class UnknownCycleError(InputError, KeyError):
    """A cycle name that is neither in the library nor an existing file."""

    def __str__(self) -> str:  # KeyError would quote the message
        return self.message


class EmptyCategoryError(InputError):
    """A category without drives at the dataset version asked (nothing to build a TPM or roads from)."""


class IngestError(EquicycleError):
    """A log file that cannot be read or decoded (the file is quarantined)."""


class ProfileError(InputError):
    """A source profile that does not validate or does not match the file."""


class WarehouseError(EquicycleError):
    """The drive database is missing, locked or inconsistent."""


class InfeasibleTargetError(EquicycleError):
    """An equivalence target that cannot be met; ``target`` names it, ``reason`` says why."""

    exit_code = 3


class SolverError(EquicycleError):
    """The optimiser failed for a reason other than a proven infeasible target."""

    exit_code = 3


class QualityBoundError(EquicycleError):
    """A delivered cycle breaks one of the order's quality bounds (tasks.quality.check_bounds)."""

    exit_code = 3


class GenerationError(EquicycleError):
    """Markov generation or selection could not deliver what was asked."""

    exit_code = 3


class RigError(EquicycleError):
    """The rig link failed or a rig run could not complete."""

    exit_code = 4


class OrderError(InputError):
    """A cycle order with one or more problems; ``problems`` lists all of them."""


class OrderFailedError(EquicycleError):
    """An order ran but its deliverables failed the validation checks (kept for inspection)."""

    exit_code = 3


#: I/O errors that say the same thing on every try (a wrong path, a missing permission)
_PERMANENT_OS_ERRORS = (FileNotFoundError, FileExistsError, PermissionError, IsADirectoryError, NotADirectoryError)


def is_transient(exc: BaseException) -> bool:
    """True for errors worth retrying (an allow-list): I/O and network failures that may pass on a
    second try, a Delta commit conflict, and a rig link failure. Every other product error (bad
    input, infeasible target, empty warehouse, failed generation) fails the same way every time."""
    if isinstance(exc, RigError):
        return True
    if isinstance(exc, EquicycleError):
        return False
    if isinstance(exc, _PERMANENT_OS_ERRORS):
        return False
    if isinstance(exc, (TimeoutError, ConnectionError, OSError)):
        return True
    try:
        from deltalake.exceptions import CommitFailedError
    except ImportError:  # pragma: no cover - deltalake is a dependency
        return False
    return isinstance(exc, CommitFailedError)


def retry_if_transient(task: Any, task_run: Any, state: Any) -> bool:
    """Prefect ``retry_condition_fn``: retry a failed task run only when :func:`is_transient` says so."""
    try:
        state.result()
    except BaseException as exc:  # noqa: BLE001 - classified, not handled
        return is_transient(exc)
    return False
