"""The docs stay true to the code: every citation of docs/architecture.md names a real section."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ARCHITECTURE = ROOT / "docs" / "architecture.md"

# `docs/architecture.md "Section title"` or `docs/architecture.md, "Section title"` in a docstring.
CITATION = re.compile(r'docs/architecture\.md,?\s+"([^"]+)"')


def _sections() -> set[str]:
    """Heading titles, with and without a trailing "(`module`)"."""
    titles = {line.lstrip("#").strip() for line in ARCHITECTURE.read_text().splitlines()
              if line.startswith("#")}
    return titles | {re.sub(r"\s*\(`[^)]*`\)$", "", title) for title in titles}


def _sources() -> list[Path]:
    return [p for folder in ("labd", "drivers", "plans", "tests", "benchmarks")
            for p in sorted((ROOT / folder).rglob("*.py")) if p != Path(__file__)]


def test_every_cited_section_exists() -> None:
    sections = _sections()
    cited = {(path.relative_to(ROOT).as_posix(), title)
             for path in _sources()
             for title in CITATION.findall(path.read_text())}
    assert cited, "no citations found: the pattern no longer matches the docstrings"
    missing = sorted((where, title) for where, title in cited if title not in sections)
    assert not missing, f"citations of sections docs/architecture.md does not have: {missing}"


def test_nothing_cites_the_old_contract_file() -> None:
    stale = [path.relative_to(ROOT).as_posix() for path in _sources()
             if "ARCHITECTURE.md" in path.read_text()]
    assert not stale, f"cite docs/architecture.md instead of ARCHITECTURE.md in {stale}"
