"""The Prefect test server under load (issue 36): the harness's wait follows the load, and a flow runs on it."""

from __future__ import annotations

import time

import pytest

from tests import loadwait


def test_a_wait_is_stretched_by_the_load_per_core_and_capped(monkeypatch):
    monkeypatch.setattr(loadwait.os, "getloadavg", lambda: (12.0, 10.0, 8.0))
    monkeypatch.setattr(loadwait.os, "cpu_count", lambda: 2)
    assert loadwait.load_per_core() == 6.0
    assert loadwait.scaled_s(120.0) == 720.0 and loadwait.scaled_s(600.0) == loadwait.CAP_S
    monkeypatch.setattr(loadwait.os, "getloadavg", lambda: (0.5, 0.5, 0.5))
    assert loadwait.scaled_s(120.0) == 120.0  # a quiet machine: never shorter than the base


def test_a_wait_grows_when_the_machine_gets_busy_during_it(monkeypatch):
    load = {"now": 0.0}
    monkeypatch.setattr(loadwait.os, "getloadavg", lambda: (load["now"], 0.0, 0.0))
    monkeypatch.setattr(loadwait.os, "cpu_count", lambda: 1)
    calls = []

    def ready():
        calls.append(time.monotonic())
        if len(calls) == 2:
            load["now"] = 20.0  # busy from the second poll on: a 0.3 s wait becomes 6 s
        return len(calls) >= 8

    t0 = time.monotonic()
    assert loadwait.wait_until(ready, 0.3, "ready", first_poll_s=0.05, max_poll_s=0.2)
    assert time.monotonic() - t0 > 0.3 and len(calls) == 8
    gaps = [b - a for a, b in zip(calls, calls[1:])]
    assert gaps[-1] > gaps[0]  # backoff


def test_a_wait_that_runs_out_names_what_it_waited_for_and_the_load(monkeypatch):
    monkeypatch.setattr(loadwait.os, "getloadavg", lambda: (0.0, 0.0, 0.0))
    with pytest.raises(AssertionError, match=r"timed out after \d+ s \(load 0.0 per core\) waiting for the thing"):
        loadwait.wait_until(lambda: False, 0.2, "the thing", first_poll_s=0.05)


def test_the_session_harness_runs_a_flow(prefect_harness):
    from prefect import flow, task

    @task
    def double(x: int) -> int:
        return 2 * x

    @flow
    def twice(x: int) -> int:
        return double(x)

    assert twice(21) == 42
