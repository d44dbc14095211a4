"""Every document that code, messages and docs point to is in the repository."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# a path into the repository's documents, or a bare upper-case markdown file name (not inside a longer path)
REFERENCE = re.compile(r"(?<![\w/.-])((?:docs|models|textures)/[\w./-]+\.(?:md|png)|[A-Z_]+\.md)\b")


def referenced_documents() -> dict[str, list[str]]:
    """Document paths named in the package, the tests, the config and the documents, with where."""
    found: dict[str, list[str]] = {}
    sources = [
        *ROOT.glob("blur_imu_ros/**/*.py"),
        *ROOT.glob("test/*.py"),
        *ROOT.glob("bench/*.py"),
        *ROOT.glob("config/*.yaml"),
        *ROOT.glob("docs/*.md"),
        ROOT / "README.md",
        ROOT / "setup.py",
    ]
    for path in sources:
        for name in REFERENCE.findall(path.read_text(encoding="utf-8")):
            found.setdefault(name, []).append(str(path.relative_to(ROOT)))
    return found


def test_every_referenced_document_exists_in_the_repository() -> None:
    found = referenced_documents()
    assert "docs/design.md" in found  # the design document is referenced (model errors point there)
    missing = {
        name: where
        for name, where in found.items()
        if not any((folder / name).is_file() for folder in (ROOT, ROOT / "docs", ROOT / "models"))
    }
    assert not missing, f"documents referenced but not in the repository: {missing}"
