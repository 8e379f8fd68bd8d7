"""No function-level import of a module the file already imports at module level: such an import defers
nothing (the module is loaded with the file) and only hides which names the file uses."""

from __future__ import annotations

import ast
from pathlib import Path

PKG = Path(__file__).resolve().parents[1] / "studio"


def _sources(node) -> list[str]:
    if isinstance(node, ast.Import):
        return [a.name for a in node.names]
    return ["." * node.level + (node.module or "")]


def _reimports(text: str) -> list[tuple[int, str]]:
    """``(line, statement)`` of each import inside a function from a module the file imports at the top."""
    tree = ast.parse(text)
    top = {s for node in tree.body if isinstance(node, (ast.Import, ast.ImportFrom)) for s in _sources(node)}
    found = set()
    for fn in ast.walk(tree):
        if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
            for node in ast.walk(fn):
                if isinstance(node, (ast.Import, ast.ImportFrom)) and set(_sources(node)) & top:
                    found.add((node.lineno, ast.unparse(node)))
    return sorted(found)


def test_no_function_level_reimports():
    found = [f"{path.relative_to(PKG.parent)}:{line}: {stmt}"
             for path in sorted(PKG.rglob("*.py")) for line, stmt in _reimports(path.read_text())]
    assert not found, "function-level imports of modules imported at module level:\n" + "\n".join(found)


def test_the_check_finds_reimports():
    text = ("import numpy as np\nfrom .errors import A\n\n\ndef f():\n    from .errors import B\n"
            "    from .plant import C\n\n    def g():\n        import numpy\n")
    assert _reimports(text) == [(6, "from .errors import B"), (10, "import numpy")]
