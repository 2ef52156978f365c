"""No import circle in ``tasks/``, ``equicycle/`` and ``flows/`` (issue 35), read from the code with ``ast``
(:mod:`tools.import_graph`: module-level and lazy imports alike), and the walker itself on hand-made trees."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
import import_graph as ig  # noqa: E402


def test_the_product_has_no_import_circle():
    g = ig.graph()
    assert "tasks.rig.step" in g and "equicycle.cli.app" in g and "flows.order" in g  # the walk found the tree
    assert ig.circles(g) == []


def test_every_module_is_in_a_layer_and_no_layer_imports_one_above_it():
    order = [name for name, _ in ig.LAYERS]
    rank = {"CLI": 0, "flows": 1, "reproduce": 1, "studies": 2, "core": 4}  # the stages are rank 3
    for mod, deps in ig.graph().items():
        for dep in deps:
            a, b = ig.layer_of(mod), ig.layer_of(dep)
            assert a in order and b in order
            assert rank.get(b, 3) >= rank.get(a, 3), f"{mod} ({a}) imports {dep} ({b}), a layer above it"


def _tree(tmp_path: Path, files: dict[str, str]) -> Path:
    for rel, text in files.items():
        p = tmp_path / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)
    for pkg in ig.PACKAGES:
        (tmp_path / pkg).mkdir(exist_ok=True)
        (tmp_path / pkg / "__init__.py").touch()
    return tmp_path


@pytest.mark.parametrize("b_imports_a", [
    "from tasks.a import X\n",                      # at module level
    "def f():\n    from tasks.a import X\n",         # lazily, inside a function: still a circle
    "def f():\n    import tasks.a\n",
    "from . import a\n",                             # relative
])
def test_a_circle_through_any_kind_of_import_is_found(tmp_path, b_imports_a):
    root = _tree(tmp_path, {"tasks/a.py": "from tasks.b import Y\n", "tasks/b.py": b_imports_a})
    assert ig.circles(ig.graph(root)) == [["tasks.a", "tasks.b"]]


def test_a_chain_and_type_checking_imports_are_not_circles(tmp_path):
    root = _tree(tmp_path, {"tasks/a.py": "from tasks.b import Y\n",
                            "tasks/b.py": "from typing import TYPE_CHECKING\nfrom tasks.c import Z\n"
                                          "if TYPE_CHECKING:\n    from tasks.a import X\n",
                            "tasks/c.py": "import numpy\n"})
    g = ig.graph(root)
    assert g["tasks.a"] == {"tasks.b": 1} and g["tasks.b"] == {"tasks.c": 1} and not g["tasks.c"]
    assert ig.circles(g) == []


def test_a_longer_circle_is_one_component(tmp_path):
    root = _tree(tmp_path, {"tasks/a.py": "import tasks.b\n", "tasks/b.py": "import tasks.c\n",
                            "tasks/c.py": "import tasks.a\n", "flows/d.py": "import tasks.a\n"})
    assert ig.circles(ig.graph(root)) == [["tasks.a", "tasks.b", "tasks.c"]]
