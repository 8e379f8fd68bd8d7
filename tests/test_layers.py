"""The package's data flow runs one way (architecture.md): every import, function-level ones and those under
``if TYPE_CHECKING:`` included, points down or sideways in the layer order below, and no two modules import
each other (directly or through others). cvxpy is imported only under studio/lmi/."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "studio"

#: layer of each module (a package counts as one module); lower layers never import higher ones
LAYERS = [
    ["errors", "cores", "files"],
    ["problem", "signals", "metrics", "comfort", "paper", "acceptance"],
    ["plant", "symbolic"],
    ["discretize", "lti"],
    ["structure", "box"],
    ["feedforward", "smc", "frf", "identify"],
    ["loop"],
    ["invariance"],
    # two chains above the loop (architecture.md, "The next shape"): the simulation, kernels -> rig ->
    # verify -> twr, and the proof, cover -> certificate -> lmi; a layer holds one step of each
    ["kernels", "cover", "simulate"],
    ["rig", "certificate"],
    ["verify", "lmi", "noise"],
    ["twr", "learning"],
    ["io", "export"],
    ["pipeline"],
    ["report", "html", "figures", "sweep"],
    ["cli", "__main__", "__init__"],
]
LAYER = {name: i for i, names in enumerate(LAYERS) for name in names}


def _module_name(path: Path) -> str:
    rel = path.relative_to(PKG)
    return rel.parts[0].removesuffix(".py") if len(rel.parts) == 1 else rel.parts[0]


def _imports(path: Path):
    """``(line, imported top-level studio module or external package)`` of every import in a file."""
    tree = ast.parse(path.read_text(), filename=str(path))
    rel = path.relative_to(PKG)
    depth = len(rel.parts) - 1  # 0 for studio/x.py, 1 for studio/lmi/x.py
    for node in ast.walk(tree):  # `if TYPE_CHECKING:` imports count: a type is a dependency too
        if isinstance(node, ast.Import):
            for a in node.names:
                parts = a.name.split(".")
                if parts[0] == "studio":
                    yield node.lineno, parts[1] if len(parts) > 1 else "__init__"
                else:
                    yield node.lineno, "ext:" + parts[0]
        elif isinstance(node, ast.ImportFrom):
            if node.level == 0:
                parts = (node.module or "").split(".")
                if parts[0] == "studio":
                    if len(parts) > 1:
                        yield node.lineno, parts[1]
                    else:
                        for a in node.names:
                            yield node.lineno, a.name
                else:
                    yield node.lineno, "ext:" + parts[0]
            else:
                up = node.level - 1  # levels above the file's own package
                if up > depth:
                    continue
                if up == depth:  # relative to studio/ itself
                    if node.module:
                        yield node.lineno, node.module.split(".")[0]
                    else:
                        for a in node.names:
                            yield node.lineno, a.name
                else:  # inside a sub-package: same top-level module
                    yield node.lineno, rel.parts[0]


FILES = sorted(p for p in PKG.rglob("*.py") if "__pycache__" not in p.parts)


def test_every_module_has_a_layer():
    missing = sorted({_module_name(p) for p in FILES} - set(LAYER))
    assert not missing, f"modules without a layer in tests/test_layers.py: {missing}"


@pytest.mark.parametrize("path", FILES, ids=[str(p.relative_to(PKG)) for p in FILES])
def test_imports_point_down_the_layers(path):
    me = _module_name(path)
    bad = []
    for line, target in _imports(path):
        if target.startswith("ext:"):
            if target == "ext:cvxpy" and me != "lmi":
                bad.append(f"line {line}: cvxpy outside studio/lmi/")
            continue
        if target == me or target not in LAYER:
            continue
        if LAYER[target] > LAYER[me]:
            bad.append(f"line {line}: {me} (layer {LAYER[me]}) imports {target} (layer {LAYER[target]})")
    assert not bad, "\n".join(bad)


def test_no_import_cycles():
    graph: dict[str, set] = {}
    for path in FILES:
        me = _module_name(path)
        graph.setdefault(me, set())
        for _, target in _imports(path):
            if not target.startswith("ext:") and target != me and target in LAYER and target != "__init__":
                graph[me].add(target)
    graph.pop("__init__", None)
    for g in graph.values():
        g.discard("__init__")
    # Tarjan's strongly connected components: any component of more than one module is a cycle
    index, low, stack, on, comps = {}, {}, [], set(), []

    def visit(v, counter=[0]):  # noqa: B006 - a shared counter for the recursion
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            comps.append(comp)

    for v in list(graph):
        if v not in index:
            visit(v)
    cycles = [sorted(c) for c in comps if len(c) > 1]
    assert not cycles, f"import cycles: {cycles}"


def test_lmi_submodules_have_no_cycle():
    """Inside studio/lmi/: synthesis may use certify and analysis, certify may use analysis, never the reverse."""
    order = {"_solve": 0, "analysis": 1, "certify": 2, "synthesis": 3, "__init__": 4}
    bad = []
    for path in sorted((PKG / "lmi").glob("*.py")):
        me = path.stem
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.level == 1 and node.module:
                target = node.module.split(".")[0]
                if target in order and me in order and order[target] > order[me] and me != "__init__":
                    bad.append(f"lmi/{me} line {node.lineno} imports lmi/{target}")
    assert not bad, "\n".join(bad)
