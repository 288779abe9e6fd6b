"""Every link of README.md and docs/ resolves: relative files exist, and an anchor names a
heading of its document (GitHub's heading ids); every image the README shows exists."""

from __future__ import annotations

import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
LINK = re.compile(r"!?\[(?:[^\]\[]|\[[^\]]*\])*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")
FENCE = re.compile(r"^(```|~~~).*?^\1", re.S | re.M)
CODE = re.compile(r"`[^`\n]*`")


def documents() -> list[Path]:
    return [REPO / "README.md", *sorted((REPO / "docs").rglob("*.md"))]


def slug(heading: str) -> str:
    """GitHub's id of a heading: lower case, punctuation dropped (``-`` and ``_`` kept),
    spaces to ``-``."""
    text = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", heading.strip())   # links: their text
    text = text.replace("`", "").lower()
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def anchors(path: Path) -> set[str]:
    text = FENCE.sub("", path.read_text(encoding="utf-8"))
    seen: dict[str, int] = {}
    out = set()
    for line in text.splitlines():
        m = re.match(r"^#{1,6}\s+(.*?)\s*#*\s*$", line)
        if not m:
            continue
        base = slug(m.group(1))
        n = seen.get(base, 0)
        seen[base] = n + 1
        out.add(base if n == 0 else f"{base}-{n}")
    return out


def links(path: Path) -> list[str]:
    text = CODE.sub("", FENCE.sub("", path.read_text(encoding="utf-8")))
    return [m.group(1) for m in LINK.finditer(text)]


def broken(paths: list[Path], root: Path = REPO) -> list[str]:
    found = []
    for doc in paths:
        for target in links(doc):
            if re.match(r"^[a-z][a-z0-9+.-]*:", target):   # http:, mailto:, ...
                continue
            file, _, anchor = target.partition("#")
            dest = (doc.parent / file).resolve() if file else doc
            where = f"{doc.relative_to(root)}: {target}"
            if not dest.exists():
                found.append(f"{where}: no such file")
            elif anchor and dest.suffix == ".md" and anchor not in anchors(dest):
                found.append(f"{where}: no heading #{anchor}")
    return found


def test_every_link_in_readme_and_docs_resolves():
    found = broken(documents())
    assert not found, "\n".join(found)


def test_the_readme_shows_its_pictures():
    images = [t for t in re.findall(r"!\[[^\]]*\]\(([^)\s]+)\)",
                                    (REPO / "README.md").read_text(encoding="utf-8"))]
    assert len(images) >= 2
    assert all((REPO / t).is_file() and (REPO / t).stat().st_size > 1000 for t in images)


def test_the_checker_sees_a_broken_link_and_a_missing_heading(tmp_path):
    (tmp_path / "a.md").write_text("# Top\n## The `x` part (y.py)\n[ok](#the-x-part-ypy) "
                                   "[gone](b.md) [bad](#nowhere) `[code](c.md)`\n"
                                   "```\n[fenced](d.md)\n```\n[web](https://e.org)\n")
    found = broken([tmp_path / "a.md"], tmp_path)
    assert [f.split(": ", 1)[1] for f in found] == ["b.md: no such file",
                                                    "#nowhere: no heading #nowhere"]
