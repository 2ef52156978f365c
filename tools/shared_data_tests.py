"""Which tests need ``../shared/data`` and what a user without it loses: the list in docs/testing.md.

The list is generated from the tests themselves (a pytest collection, nothing is run), so it stays true:
a test needs the shared data when it requests the ``shared_data`` fixture (or ``cmap_tpm``, which builds
on it), carries a ``skipif`` marker whose reason names ``../shared`` / the shared folder, or (in its code or
its fixtures') skips with a message naming it or on a module-level path under ``../shared``. What each
part of the folder gives the suite is in :data:`LOSES` (by the sub-folder the test's reason names, else by
its file); that text is the one hand-written part.

    python tools/shared_data_tests.py            # print the Markdown section
    python tools/shared_data_tests.py --write    # rewrite it in docs/testing.md (between the markers)
    python tools/shared_data_tests.py --check    # exit 1 when docs/testing.md is out of date
"""

from __future__ import annotations

import argparse
import io
import re
import sys
from collections import defaultdict
from contextlib import redirect_stdout
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DOC = REPO / "docs" / "testing.md"
BEGIN, END = "<!-- shared-data tests: begin (tools/shared_data_tests.py --write) -->", "<!-- shared-data tests: end -->"
FIXTURES = ("shared_data", "cmap_tpm")

#: test file → what its shared-data tests check (what a user without the folder does not get checked)
LOSES: dict[str, str] = {
    "test_generate.py": "Markov generation on a TPM of the real CMAP fleet (`real_world/cmap_subset`): candidate "
                        "statistics and MTF selection on real drives, not only on the synthetic sample",
    "test_generate_conditioned.py": "the conditioned chain's law and speed-ups on the real CMAP TPM",
    "test_generate_cli.py": "`equicycle generate` end to end on the real CMAP TPM",
    "test_grade.py": "the grade component and elevation pinned on the real TSDC trip (`real_world/`)",
    "test_ingest_acceptance.py": "ingest acceptance on the real logs (CMAP CSV days, CAN, ROS, RAV4 scan-tool "
                                 "export): counts, distances and maxima pinned to SOURCES.md",
    "test_ingest_can_dbc.py": "DBC decoding against the real DBC files of `can/` (opendbc, Toyota)",
    "test_ingest_can_logs.py": "the real CAN logs of `can/` (candump, ASC, BLF, TRC) decoded to speed traces",
    "test_ingest_csv.py": "the CSV reader on the real exports (decimal commas, BOMs, duplicate stamps, 15 Hz)",
    "test_ingest_grade.py": "road grade from the altitude of real logs",
    "test_ingest_ros.py": "ROS 1 / ROS 2 / MCAP bags of `ros/` read field by field",
    "test_ingest_ros_e2e.py": "the missing-topic quarantine on a real Ghost bag (the rest runs on the sample)",
    "test_rig_grade.py": "rig runs on a real hilly drive's road profile",
    "test_rig_study.py": "paper C's fuel-vs-MTF study on the real CMAP fleet",
    "test_tpm_build.py": "a TPM built from the real CMAP fleet",
    "test_transform_paper_d.py": "paper D's P2 transformation of a real CMAP drive to NEDC-1220",
}


class _Collector:
    """A pytest plugin that keeps, per collected test, why it needs the shared data (or nothing)."""

    def __init__(self) -> None:
        self.needs: dict[str, list[tuple[str, str]]] = defaultdict(list)  # file → [(test, why)]
        self.total = 0

    def pytest_collection_modifyitems(self, session, config, items) -> None:  # noqa: ARG002 - pytest's hook
        for item in items:
            self.total += 1
            why = self._why(item)
            if why:
                self.needs[Path(str(item.fspath)).name].append((item.name, why))

    @staticmethod
    def _why(item) -> str | None:
        used = [f for f in FIXTURES if f in getattr(item, "fixturenames", ())]
        if used:
            return f"fixture `{used[0]}`"
        for m in item.iter_markers("skipif"):
            reason = str(m.kwargs.get("reason", ""))
            if re.search(r"shared", reason, re.I):
                return f"skipif: {reason}"
        return _why_in_code(item)


def _functions(item) -> list:
    """The test function and the functions of the fixtures it uses."""
    fns = [getattr(item, "function", None)]
    info = getattr(item, "_fixtureinfo", None)
    for defs in (info.name2fixturedefs.values() if info is not None else ()):
        fns += [d.func for d in defs]
    return [f for f in fns if f is not None]


def _shared_globals(fn) -> list[str]:
    """Module-level names used by ``fn`` that are paths under ``../shared``."""
    shared = str(REPO.parent / "shared")
    names = getattr(getattr(fn, "__code__", None), "co_names", ())
    g = getattr(fn, "__globals__", {})
    def is_shared(n: str) -> bool:  # a path under ../shared, or one that falls back elsewhere without it (SHARED_<n>)
        return any(isinstance(g.get(k), Path) and str(g[k]).startswith(shared) for k in (n, f"SHARED_{n}"))

    return [n for n in names if is_shared(n)]


def _why_in_code(item) -> str | None:
    """A ``pytest.skip("... shared ...")`` in the test or its fixtures, or a ``../shared`` path it skips on
    (without a skip, a check that runs only with the data: "partly")."""
    import inspect

    for fn in _functions(item):
        try:
            src = inspect.getsource(fn)
        except (OSError, TypeError):
            continue
        if re.search(r"pytest\.skip\([^)]*shared", src, re.I):
            return "skips in the test or its fixture"
        names = _shared_globals(fn)
        if names and "skip" in src:
            return f"skips without `{names[0]}`"
        if names:
            return f"partly: one check runs only with `{names[0]}`"
    return None


def collect() -> _Collector:
    """Collect the suite (nothing runs) and return what needs the shared data."""
    import pytest

    plugin = _Collector()
    with redirect_stdout(io.StringIO()):
        code = pytest.main(["--collect-only", "-q", "-p", "no:cacheprovider", str(REPO / "tests")], plugins=[plugin])
    if code not in (0, 5):
        raise SystemExit(f"pytest could not collect the tests (exit {code})")
    return plugin


def section(c: _Collector) -> str:
    """The generated Markdown: the count, then per file its tests, why, and what is lost without the data."""
    n = sum(len(v) for v in c.needs.values())
    lines = [BEGIN, "", f"**{n} tests** need `../shared/data` (generated by "
             "`python tools/shared_data_tests.py --write` from the tests' fixtures and skip markers; "
             "`--check` fails when this list is stale).", "",
             "| test file | tests | needs it through | without it, not checked |", "|---|---:|---|---|"]
    for f in sorted(c.needs):
        whys = sorted({w for _, w in c.needs[f]})
        lines.append(f"| `tests/{f}` | {len(c.needs[f])} | {'; '.join(whys)} | {LOSES.get(f, '(not described)')} |")
    lines += ["", "<details><summary>Every such test</summary>", ""]
    for f in sorted(c.needs):
        lines.append(f"- `tests/{f}`: " + ", ".join(f"`{t}`" for t, _ in c.needs[f]))
    lines += ["", "</details>", "", END]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--write", action="store_true", help="rewrite the section in docs/testing.md")
    ap.add_argument("--check", action="store_true", help="exit 1 when docs/testing.md's section is stale")
    a = ap.parse_args(argv)
    text = section(collect())
    if not (a.write or a.check):
        print(text)
        return 0
    doc = DOC.read_text()
    if BEGIN not in doc or END not in doc:
        raise SystemExit(f"{DOC}: no section markers {BEGIN!r} … {END!r}")
    new = doc[:doc.index(BEGIN)] + text + doc[doc.index(END) + len(END):]
    if a.check:
        if new != doc:
            print(f"{DOC} is stale: run python tools/shared_data_tests.py --write", file=sys.stderr)
            return 1
        return 0
    DOC.write_text(new)
    return 0


if __name__ == "__main__":
    sys.exit(main())
