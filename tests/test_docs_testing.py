"""docs/testing.md's list of the tests that need ../shared/data is the one the tests themselves give."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_the_shared_data_list_in_docs_testing_is_current():
    r = subprocess.run([sys.executable, str(REPO / "tools" / "shared_data_tests.py"), "--check"], cwd=REPO,
                       capture_output=True, text=True, timeout=1200, env={**os.environ, "PYTHONPATH": str(REPO)})
    assert r.returncode == 0, r.stderr[-2000:]


def test_the_generator_finds_tests_by_fixture_marker_and_skip():
    sys.path.insert(0, str(REPO / "tools"))
    import shared_data_tests as g

    class Item:  # a collected test as the generator sees it
        def __init__(self, fixturenames=(), markers=(), function=None):
            self.fixturenames, self._markers, self.function = fixturenames, markers, function

        def iter_markers(self, name):
            return iter(self._markers if name == "skipif" else ())

    class Mark:
        kwargs = {"reason": "../shared/data/can is not present"}

    def uses_nothing():
        return 1

    assert g._Collector._why(Item(fixturenames=("tmp_path", "shared_data"))) == "fixture `shared_data`"
    assert g._Collector._why(Item(markers=(Mark(),))) == "skipif: ../shared/data/can is not present"
    assert g._Collector._why(Item(function=uses_nothing)) is None
