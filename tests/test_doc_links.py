"""Every relative link in the project's Markdown (README, docs/, the shipped READMEs) names a file
that exists and, for a Markdown file, a heading that it has: the numbers are only as good as the
way to the record behind them."""

from __future__ import annotations

import re
from functools import lru_cache
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LINK = re.compile(r"\]\(([^)\s]+)\)")


def github_anchors(markdown: str) -> set[str]:
    """The anchors GitHub gives a file's headings: lower case, punctuation dropped, spaces to
    hyphens, a repeated heading numbered -1, -2, ..."""
    seen: dict[str, int] = {}
    out = set()
    for heading in re.findall(r"^#+ (.*)$", re.sub(r"```.*?```", "", markdown, flags=re.S), flags=re.M):
        slug = re.sub(r"[^\w\- ]", "", heading.replace("`", "").strip().lower()).replace(" ", "-")
        n = seen.get(slug, 0)
        seen[slug] = n + 1
        out.add(slug if n == 0 else f"{slug}-{n}")
    return out


@lru_cache(maxsize=None)
def _anchors_of(path: Path) -> frozenset[str]:
    return frozenset(github_anchors(path.read_text()))  # README links into one file dozens of times


def markdown_files() -> list[Path]:
    return [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")), *sorted((ROOT / "shipped").rglob("*.md"))]


def broken_links(md: Path) -> list[str]:
    bad = []
    for target in LINK.findall(md.read_text()):
        if re.match(r"[a-z]+:", target):
            continue  # http(s), mailto: not checked offline
        path, _, anchor = target.partition("#")
        dest = (md.parent / path).resolve() if path else md
        if not dest.exists():
            bad.append(f"{target}: no such file")
        elif anchor and dest.suffix == ".md" and anchor not in _anchors_of(dest):
            bad.append(f"{target}: no heading with that anchor in {path or md.name}")
    return bad


def test_anchors_follow_githubs_rule():
    text = "# The paper's local model: LSTM-PPO per region\n## Region 1 and 4: what was tried\n## Speed\n## Speed\n"
    assert github_anchors(text) == {"the-papers-local-model-lstm-ppo-per-region",
                                    "region-1-and-4-what-was-tried", "speed", "speed-1"}


def test_a_broken_link_is_found(tmp_path):
    (tmp_path / "a.md").write_text("# Here\nsee [b](b.md), [here](#here), [gone](#gone), [c](c.md#x)\n")
    (tmp_path / "c.md").write_text("# Y\n")
    assert broken_links(tmp_path / "a.md") == ["b.md: no such file", "#gone: no heading with that anchor in a.md",
                                               "c.md#x: no heading with that anchor in c.md"]


def test_every_relative_link_resolves():
    bad = {str(md.relative_to(ROOT)): broken_links(md) for md in markdown_files()}
    bad = {k: v for k, v in bad.items() if v}
    assert not bad, bad
