"""Validated numbers (issue 39): finite, typed, in range; the rig server's per-source limit of failed packets."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st
from pydantic import Field, ValidationError

from equicycle.errors import InputError
from equicycle.numbers import StrictNumbers, reject_nonfinite


class _M(StrictNumbers):
    n: int = Field(1, ge=1, le=10)
    x: float = 0.0
    xs: list[float] = []
    maybe: int | None = None
    flag: bool = False


@pytest.mark.parametrize("key", ["n", "x", "maybe"])
@pytest.mark.parametrize("value", [True, False])
def test_a_bool_is_not_a_number(key, value):
    with pytest.raises(ValidationError, match=f"{str(value).lower()} is a yes/no, not a number"):
        _M(**{key: value})


def test_a_bool_field_still_takes_a_bool():
    assert _M(flag=True).flag is True


@given(st.sampled_from([math.nan, math.inf, -math.inf]), st.sampled_from(["x", "xs"]))
def test_nan_and_inf_are_refused_in_every_float_field_and_list(bad, key):
    with pytest.raises(ValidationError, match="finite number"):
        _M(**{key: [0.0, bad] if key == "xs" else bad})


@given(st.floats(allow_nan=False, allow_infinity=False), st.integers(1, 10))
def test_finite_numbers_in_range_pass(x, n):
    m = _M(x=x, n=n, xs=[x])
    assert m.x == x and m.n == n


def test_ranges_are_the_fields_own():
    with pytest.raises(ValidationError, match="less than or equal to 10"):
        _M(n=11)


def test_reject_nonfinite_names_the_first_key_path():
    reject_nonfinite({"a": [1.0, {"b": 2}], "c": "nan"}, "rules")  # the string "nan" is not a number: no error
    with pytest.raises(InputError, match=r"rules: a\[1\]\.b is nan; give a finite number"):
        reject_nonfinite({"a": [1.0, {"b": math.nan}]}, "rules")


def test_the_fail_limiter_allows_a_burst_then_the_rate(monkeypatch):
    """Burst 3, 2 per second, on a clock the test moves: 3 failures, blocked; 0.5 s later one more token."""
    import tasks.rig.server as server

    now = [100.0]
    monkeypatch.setattr(server.time, "monotonic", lambda: now[0])
    lim = server.FailLimiter(burst=3, rate_hz=2.0, sources=2)
    a, b, c = ("10.0.0.1", 1), ("10.0.0.2", 1), ("10.0.0.3", 1)
    assert not lim.blocked(a)
    for _ in range(3):
        lim.fail(a)
    assert lim.blocked(a) and not lim.blocked(b)
    now[0] += 0.5  # one token back
    assert not lim.blocked(a)
    lim.fail(a)
    assert lim.blocked(a)
    lim.fail(b)
    lim.fail(c)  # a third source: the least recently failing (a) is forgotten
    assert not lim.blocked(a)
