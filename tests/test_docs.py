"""The method notes the package cites ship with it: every ``methods.md §x.y`` cited in studio/, the notebooks and
the README is a section heading of docs/methods.md, and every cited note is a file in docs/."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
#: "methods.md §1.2", "methods.md §2.4, §3.2, §7", "methods.md §3, §9"
CITE = re.compile(r"methods\.md\s*((?:§[0-9][0-9.]*[0-9]?(?:,\s*|\s+and\s+)?)+)")


def _sources():
    files = sorted((ROOT / "studio").rglob("*.py")) + sorted((ROOT / "notebooks").glob("*.ipynb"))
    return files + sorted((ROOT / "tests").glob("*.py")) + [ROOT / "README.md", ROOT / "problems" / "README.md"]


def _sections():
    heads = re.findall(r"^#{2,4}\s+([0-9][0-9.]*)[.\s]", (DOCS / "methods.md").read_text(), flags=re.M)
    return {h.rstrip(".") for h in heads}


def test_the_notes_are_shipped():
    for name in ("methods.md", "paper.md"):
        assert (DOCS / name).is_file() and (DOCS / name).stat().st_size > 1000, name


def test_every_cited_section_exists():
    sections = _sections()
    assert {"1.1", "1.2", "2.8", "9"} <= sections
    cited = {}
    for f in _sources():
        if not f.is_file():
            continue
        for m in CITE.finditer(f.read_text()):
            for sec in re.findall(r"§([0-9][0-9.]*[0-9]|[0-9])", m.group(1)):
                cited.setdefault(sec, set()).add(f.relative_to(ROOT).as_posix())
    assert len(cited) >= 20
    missing = {sec: sorted(where) for sec, where in cited.items() if sec not in sections}
    assert not missing, f"sections cited but not in docs/methods.md: {missing}"


def test_citations_point_at_docs():
    """Notebooks and the README name the file where it is: docs/methods.md, docs/paper.md."""
    for f in sorted((ROOT / "notebooks").glob("*.ipynb")) + [ROOT / "README.md"]:
        text = f.read_text()
        bare = re.findall(r"(?<![/\w])(?:methods|paper)\.md", text)
        assert not bare, f"{f.name}: {len(bare)} citation(s) without docs/"
