"""Every relative link in the README, the top-level guides, docs/ and reports/ resolves: the
file (or folder) it names exists, and an anchor into a markdown page names one of its headings
(GitHub's rule: lower case, punctuation dropped, spaces as hyphens)."""

from __future__ import annotations

import re
from functools import cache
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = sorted(
    [ROOT / n for n in ("README.md", "CHANGELOG.md", "CONTRIBUTING.md") if (ROOT / n).exists()]
    + list((ROOT / "docs").rglob("*.md"))
    + list((ROOT / "reports").rglob("*.md"))
)
LINK = re.compile(r"!?\[(?:[^\]\[]|\[[^\]]*\])*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
FENCE = re.compile(r"^(```|~~~).*?^\1", re.M | re.S)
CODE = re.compile(r"`[^`\n]*`")


def _links(text: str) -> list[str]:
    text = CODE.sub("", FENCE.sub("", text))  # links inside code are not links
    return [m.group(1) for m in LINK.finditer(text)]


def _slug(heading: str) -> str:
    s = re.sub(r"[`*_]|<[^>]+>", "", heading.strip().lower())
    s = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", s)  # a link in a heading keeps its text
    s = re.sub(r"[^\w\- ]", "", s)
    return s.replace(" ", "-")


@cache
def _anchors(page: Path) -> frozenset[str]:
    seen: dict[str, int] = {}
    out = set()
    for line in FENCE.sub("", page.read_text(encoding="utf-8")).splitlines():
        m = re.match(r"#{1,6}\s+(.*?)\s*#*\s*$", line)
        if not m:
            continue
        slug = _slug(m.group(1))
        k = seen.get(slug, 0)
        seen[slug] = k + 1
        out.add(slug if k == 0 else f"{slug}-{k}")
    return frozenset(out)


def _broken(page: Path) -> list[str]:
    bad = []
    for target in _links(page.read_text(encoding="utf-8")):
        if re.match(r"[a-z][a-z0-9+.-]*:", target, re.I):  # http:, https:, mailto: ...
            continue
        path, _, anchor = target.partition("#")
        dest = (page.parent / path).resolve() if path else page
        if not dest.exists():
            bad.append(f"{target} (no such file)")
        elif anchor and dest.suffix == ".md" and anchor.lower() not in _anchors(dest):
            bad.append(f"{target} (no heading #{anchor})")
    return bad


def test_the_pages_are_found():
    assert ROOT / "README.md" in PAGES and len(PAGES) > 20


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_every_relative_link_resolves(page):
    assert _broken(page) == []


def test_the_slug_rule_on_headings_with_code_and_punctuation():
    assert _slug("`exact@smc` memory: a compact table (2026-12-18)") == (
        "exactsmc-memory-a-compact-table-2026-12-18"
    )
    assert _slug("The hallway pair at equal budget, arch 2, 3,000 steps") == (
        "the-hallway-pair-at-equal-budget-arch-2-3000-steps"
    )
