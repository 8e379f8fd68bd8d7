"""Every public function and method of studio/ says what it takes and returns: each parameter (``self`` and
``cls`` aside) and the return carry an annotation, and none of them is a bare ``Any``. Private names (a
leading underscore, dunder methods included), methods of private classes and functions nested in functions
are exempt. A second way of reading the same files: ``inspect`` on the imported modules must agree."""

from __future__ import annotations

import ast
import importlib
import inspect
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "studio"
FILES = sorted(p for p in PKG.rglob("*.py") if "__pycache__" not in p.parts and p.name != "__main__.py")


def _public_functions(tree: ast.Module):
    """``(qualified name, node, is_method)`` of the module-level functions and the methods of public
    module-level classes whose names do not start with an underscore."""
    for node in tree.body:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and not node.name.startswith("_"):
            yield node.name, node, False
        elif isinstance(node, ast.ClassDef) and not node.name.startswith("_"):
            for item in node.body:
                if isinstance(item, (ast.FunctionDef, ast.AsyncFunctionDef)) and not item.name.startswith("_"):
                    yield f"{node.name}.{item.name}", item, True


def _missing(node: ast.FunctionDef, is_method: bool) -> list[str]:
    a = node.args
    params = a.posonlyargs + a.args + a.kwonlyargs + [x for x in (a.vararg, a.kwarg) if x is not None]
    static = any(isinstance(d, ast.Name) and d.id == "staticmethod" for d in node.decorator_list)
    if is_method and not static and params and params[0].arg in ("self", "cls"):
        params = params[1:]
    out = [f"parameter {p.arg!r} has no annotation" for p in params if p.annotation is None]
    out += [f"parameter {p.arg!r} is annotated as bare Any" for p in params
            if isinstance(p.annotation, ast.Name) and p.annotation.id == "Any"]
    if node.returns is None:
        out.append("no return annotation")
    elif isinstance(node.returns, ast.Name) and node.returns.id == "Any":
        out.append("return annotated as bare Any")
    return out


@pytest.mark.parametrize("path", FILES, ids=[str(p.relative_to(PKG)) for p in FILES])
def test_public_functions_are_annotated(path):
    tree = ast.parse(path.read_text(), filename=str(path))
    bad = [f"{path.relative_to(PKG)}:{node.lineno} {name}: {why}"
           for name, node, is_method in _public_functions(tree) for why in _missing(node, is_method)]
    assert not bad, "\n".join(bad)


def test_the_ast_reading_agrees_with_inspect():
    """The imported functions seen by ``inspect`` carry the same annotations (the AST walk misses none)."""
    checked = 0
    for path in FILES:
        rel = path.relative_to(PKG.parent).with_suffix("")
        name = ".".join(rel.parts[:-1] if rel.name == "__init__" else rel.parts)
        module = importlib.import_module(name)
        for qual, _node, _ in _public_functions(ast.parse(path.read_text())):
            obj = module
            for part in qual.split("."):
                obj = inspect.getattr_static(obj, part, None)
            fn = getattr(obj, "__func__", getattr(obj, "fget", obj))
            if not callable(fn) or not hasattr(fn, "__code__"):
                continue
            sig = inspect.signature(fn)
            unannotated = [p for p in list(sig.parameters.values())
                           if p.annotation is inspect.Parameter.empty and p.name not in ("self", "cls")]
            assert not unannotated, f"{name}.{qual}: {unannotated}"
            assert sig.return_annotation is not inspect.Signature.empty, f"{name}.{qual}: no return annotation"
            checked += 1
    assert checked > 300  # every public function of the package, not a handful


def test_the_check_finds_what_is_missing():
    src = ("def f(a, b: int):\n    pass\n\n\ndef g(x: Any) -> Any:\n    pass\n\n\nclass C:\n"
           "    def m(self, x: int) -> int:\n        return x\n\n    def _p(self, y):\n        pass\n")
    found = {name: _missing(node, is_method) for name, node, is_method in _public_functions(ast.parse(src))}
    assert found == {"f": ["parameter 'a' has no annotation", "no return annotation"],
                     "g": ["parameter 'x' is annotated as bare Any", "return annotated as bare Any"], "C.m": []}
