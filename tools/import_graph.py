"""The import graph of ``tasks/``, ``equicycle/`` and ``flows/``, read from the code with :mod:`ast`.

Every ``import`` and ``from … import`` counts, at module level or inside a function (a lazy import
is still an import, and an import circle through one still makes the modules depend on each other);
only the blocks under ``if TYPE_CHECKING:`` are left out (they never run). An edge goes to the
deepest module of the three packages that the imported name resolves to (``from tasks.rig import
step`` → ``tasks.rig.step``; ``from tasks.rig import drive`` → ``tasks.rig``).

``python tools/import_graph.py`` prints the import circles (strongly connected components of more
than one module) and exits 1 when there is one; ``make lint`` runs it. ``--dot FILE`` writes the
graph of the layers (``LAYERS``, the stages as one node) as Graphviz DOT, each edge labelled with its number
of imports; ``--stages-dot FILE`` the imports between the stages.
"""

from __future__ import annotations

import argparse
import ast
import sys
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("tasks", "equicycle", "flows")

#: the layers, top first (issue 35): a module belongs to the first layer with a matching prefix
LAYERS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("CLI", ("equicycle.cli", "equicycle.__main__")),
    ("flows", ("flows",)),
    ("reproduce", ("tasks.reproduce",)),
    ("studies", ("tasks.studies",)),
    ("ingest", ("tasks.ingest",)), ("categorise", ("tasks.categorise",)), ("markov", ("tasks.markov",)),
    ("transform", ("tasks.transform",)), ("rig", ("tasks.rig",)), ("report", ("tasks.report",)),
    ("order", ("tasks.order",)), ("refresh", ("tasks.refresh",)),
    ("core", ("tasks", "equicycle")),
)


def modules(root: Path = ROOT) -> dict[str, Path]:
    """Every module of the three packages by dotted name (a package by its own name)."""
    out = {}
    for pkg in PACKAGES:
        for p in sorted((root / pkg).rglob("*.py")):
            parts = p.relative_to(root).with_suffix("").parts
            out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = p
    return out


def _type_checking(node: ast.AST) -> bool:
    t = getattr(node, "test", None)
    return isinstance(node, ast.If) and (
        (isinstance(t, ast.Name) and t.id == "TYPE_CHECKING")
        or (isinstance(t, ast.Attribute) and t.attr == "TYPE_CHECKING"))


def _imports(tree: ast.AST) -> list[ast.Import | ast.ImportFrom]:
    found: list[ast.Import | ast.ImportFrom] = []
    todo = [tree]
    while todo:
        node = todo.pop()
        if _type_checking(node):
            todo.extend(getattr(node, "orelse", []))
            continue
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            found.append(node)
        todo.extend(ast.iter_child_nodes(node))
    return found


def graph(root: Path = ROOT) -> dict[str, Counter[str]]:
    """module → Counter of the modules it imports (each import statement's name counted once)."""
    mods = modules(root)

    def resolve(name: str) -> str | None:
        while name and name not in mods:
            name = name.rpartition(".")[0]
        return name or None

    out: dict[str, Counter[str]] = {}
    for name, path in mods.items():
        deps: Counter[str] = Counter()
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        for node in _imports(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.Import):
                targets = [resolve(a.name) for a in node.names]
            else:
                base = node.module or ""
                if node.level:
                    up = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                    base = ".".join(up + ([node.module] if node.module else []))
                targets = [resolve(f"{base}.{a.name}") if f"{base}.{a.name}" in mods else resolve(base)
                           for a in node.names]
            deps.update(t for t in targets if t is not None and t != name)
        out[name] = deps
    return out


def circles(g: dict[str, Counter[str]]) -> list[list[str]]:
    """The import circles: strongly connected components of more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []
    for start in sorted(g):
        if start in index:
            continue
        work = [(start, iter(sorted(g[start])))]
        index[start] = low[start] = len(index)
        stack.append(start)
        on_stack.add(start)
        while work:
            v, it = work[-1]
            w = next(it, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = len(index)
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(g.get(w, ())))))
                elif w in on_stack:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    w = stack.pop()
                    on_stack.discard(w)
                    comp.append(w)
                    if w == v:
                        break
                if len(comp) > 1:
                    found.append(sorted(comp))
    return sorted(found)


def layer_of(module: str) -> str:
    for layer, prefixes in LAYERS:
        if any(module == p or module.startswith(p + ".") for p in prefixes):
            return layer
    raise ValueError(f"{module}: in no layer")


STAGES = ("ingest", "categorise", "markov", "transform", "rig", "report", "order", "refresh")


def layer_dot(g: dict[str, Counter[str]], stages: str = "merged") -> str:
    """Graphviz DOT of the layers' imports: an edge A → B labelled with the imports of B's modules in A's.

    ``stages="merged"``: the stages as one node (the layer picture); ``"only"``: the stages alone, each its own
    node, with the imports between them (the stages' picture).
    """
    def group(layer: str) -> str:
        return "stages" if stages == "merged" and layer in STAGES else layer

    edges: Counter[tuple[str, str]] = Counter()
    for mod, deps in g.items():
        for dep, n in deps.items():
            a, b = group(layer_of(mod)), group(layer_of(dep))
            if a != b and (stages != "only" or (a in STAGES and b in STAGES)):
                edges[a, b] += n
    if stages == "merged":
        ranks = [["CLI"], ["flows", "reproduce"], ["studies"], ["stages"], ["core"]]
    else:
        ranks = [[n for n in STAGES]]
    lines = ["digraph layers {", '  rankdir=TB; nodesep=0.4; ranksep=0.5; node [shape=box, style="rounded,filled", '
             'fillcolor="#eef3fb", fontname="Helvetica"]; edge [color="#5a6b85", fontname="Helvetica", fontsize=10];']
    if stages == "only":
        lines[1] = lines[1].replace("rankdir=TB", "rankdir=LR")
    for same in ranks:
        lines.append("  { rank=same; " + " ".join(f'"{n}";' for n in same) + " }" if stages == "merged"
                     else "  " + " ".join(f'"{n}";' for n in same))
    for (a, b), n in sorted(edges.items()):
        lines.append(f'  "{a}" -> "{b}" [label="{n}"];')
    lines.append("}")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dot", type=Path, help="write the layers' graph (the stages as one node) as DOT to this file")
    ap.add_argument("--stages-dot", type=Path, help="write the imports between the stages as DOT to this file")
    args = ap.parse_args(argv)
    g = graph()
    if args.dot:
        args.dot.write_text(layer_dot(g))
    if args.stages_dot:
        args.stages_dot.write_text(layer_dot(g, stages="only"))
    found = circles(g)
    for c in found:
        print("import circle: " + " <-> ".join(c), file=sys.stderr)
    print(f"{len(g)} modules, {sum(len(d) for d in g.values())} imported modules, {len(found)} import circles")
    return 1 if found else 0


if __name__ == "__main__":
    raise SystemExit(main())
