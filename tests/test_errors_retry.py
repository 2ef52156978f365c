"""Which failures a Prefect task retries: an allow-list of transient errors, never a product input error."""

from __future__ import annotations

import pytest

from equicycle.errors import (
    GenerationError,
    InfeasibleTargetError,
    InputError,
    RigError,
    WarehouseError,
    is_transient,
    retry_if_transient,
)


@pytest.mark.parametrize("exc, transient", [
    (TimeoutError("rig did not answer"), True),
    (ConnectionResetError("peer reset"), True),
    (OSError(5, "I/O error"), True),
    (RigError("link lost"), True),
    (FileNotFoundError("no such file"), False),
    (PermissionError("denied"), False),
    (InputError("bad order"), False),
    (WarehouseError("TPM artifacts need a local warehouse folder"), False),
    (GenerationError("window unreachable"), False),
    (InfeasibleTargetError("alpha", target="alpha"), False),
    (ValueError("a bug"), False),
    (KeyError("a bug"), False),
])
def test_only_allow_listed_errors_are_transient(exc, transient):
    assert is_transient(exc) is transient


def test_delta_commit_conflicts_are_transient():
    from deltalake.exceptions import CommitFailedError

    assert is_transient(CommitFailedError("concurrent commit"))


class _State:
    def __init__(self, exc: BaseException | None) -> None:
        self.exc = exc

    def result(self):
        if self.exc is not None:
            raise self.exc
        return 1


def test_the_prefect_retry_condition_reads_the_failed_state():
    assert retry_if_transient(None, None, _State(TimeoutError())) is True
    assert retry_if_transient(None, None, _State(InputError("bad"))) is False
    assert retry_if_transient(None, None, _State(None)) is False
