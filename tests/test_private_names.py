"""No studio module uses another module's private names (architecture.md): a name that starts with ``_`` is
the business of the file that defines it. What another module needs is public (e.g. the invariance proofs
that the cover builder and the checker share live in :mod:`studio.invariance`). Checked on the syntax tree of
every file, function-level imports included:

* ``from .x import _y`` (any private name imported from another file);
* ``x._y`` where ``x`` is a studio module bound by an import (``from . import cover as cv; cv._y``);
* a private module (``lmi/_solve.py``) imported from outside its own package.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "studio"
FILES = sorted(p for p in PKG.rglob("*.py") if "__pycache__" not in p.parts)


def _private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def _package_of(path: Path) -> tuple[str, ...]:
    """The dotted package of a file, as a tuple (``studio/lmi/certify.py`` -> ("studio", "lmi"))."""
    return ("studio", *path.relative_to(PKG).parts[:-1])


def _resolve(path: Path, node: ast.ImportFrom) -> tuple[str, ...] | None:
    """The absolute module path of a ``from ... import`` (None: not a studio module)."""
    if node.level == 0:
        parts = tuple((node.module or "").split("."))
        return parts if parts[0] == "studio" else None
    base = _package_of(path)
    if node.level - 1 > len(base) - 1:
        return None
    base = base[: len(base) - (node.level - 1)]
    return base + (tuple(node.module.split(".")) if node.module else ())


def _is_module(parts: tuple[str, ...]) -> bool:
    rel = Path(*parts[1:]) if len(parts) > 1 else Path()
    return (PKG / rel).with_suffix(".py").is_file() or (PKG / rel / "__init__.py").is_file()


def violations(path: Path, source: str | None = None) -> list[str]:
    """Every use in ``path`` of another module's private name (the rules of the module docstring)."""
    tree = ast.parse(source if source is not None else path.read_text(), filename=str(path))
    own = _package_of(path)
    bad = []
    modules = set()  # local names bound to studio modules
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            target = _resolve(path, node)
            if target is None:
                continue
            for i, part in enumerate(target):
                if _private(part) and own[:i] != target[:i]:  # only from inside its own package
                    bad.append(f"line {node.lineno}: imports the private module {'.'.join(target[: i + 1])}")
                    break
            for a in node.names:
                if _private(a.name):
                    bad.append(f"line {node.lineno}: imports the private name {a.name} from {'.'.join(target)}")
                elif _is_module((*target, a.name)):
                    modules.add(a.asname or a.name)
        elif isinstance(node, ast.Import):
            for a in node.names:
                parts = tuple(a.name.split("."))
                if parts[0] == "studio":
                    if any(_private(p) for p in parts):
                        bad.append(f"line {node.lineno}: imports the private module {a.name}")
                    modules.add(a.asname or parts[0])
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and _private(node.attr) and isinstance(node.value, ast.Name) \
                and node.value.id in modules:
            bad.append(f"line {node.lineno}: uses the private name {node.value.id}.{node.attr}")
    return bad


@pytest.mark.parametrize("path", FILES, ids=[str(p.relative_to(PKG)) for p in FILES])
def test_no_private_name_of_another_module(path):
    bad = violations(path)
    assert not bad, f"{path.relative_to(PKG.parent)}:\n" + "\n".join(bad)


@pytest.mark.parametrize("source, found", [
    ("from .cover import _rational_basis\n", "private name _rational_basis"),
    ("def f():\n    from . import cover as cv\n    return cv._physical_points\n", "cv._physical_points"),
    ("import studio.cover as cv\ncv._directions\n", "cv._directions"),
    ("from .lmi._solve import solver_versions\n", "private module studio.lmi._solve"),
    ("from studio.frf import _as_record\n", "private name _as_record"),
])
def test_the_rule_catches_each_form(source, found):
    """The check itself fails on each form it forbids (as if written in studio/certificate.py)."""
    bad = violations(PKG / "certificate.py", source)
    assert any(found in b for b in bad), bad


@pytest.mark.parametrize("source", [
    "from ._solve import solve\n",  # a private module inside its own package
    "from . import __version__\n",
    "from .cover import affine_lift\nimport numpy as np\nnp._NoValue\n",
])
def test_the_rule_allows_what_is_public_or_inside_a_package(source):
    assert not violations(PKG / "lmi" / "analysis.py", source)
