"""Check the documentation's links: ``python scripts/check_docs.py [FILE.md ...]`` (default: README.md and
docs/*.md). Standard library only, under a second.

For every markdown link or image ``[text](target)`` outside code blocks and inline code whose target is
relative (not ``http(s):``, ``mailto:``):

- the path, resolved from the linking file's folder, must exist (a file or a folder);
- an anchor (``page.md#heading`` or ``#heading``) must name a heading of that markdown file, slugged
  the way GitHub does (lower case, punctuation dropped, spaces to hyphens).

Also, in every file: each ``python -m training.NAME`` names a ``training/NAME.py`` (or package), and each
``scripts/NAME`` mentioned exists. Prints one line per problem and exits 1 if there is any, else 0.
"""
from __future__ import annotations

import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LINK = re.compile(r"!?\[(?:[^\[\]]|\[[^\]]*\])*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
FENCE = re.compile(r"^\s*(```|~~~)")
INLINE_CODE = re.compile(r"(`+)(?:(?!\1).)+?\1")
HEADING = re.compile(r"^\s{0,3}(#{1,6})\s+(.*?)\s*#*\s*$")
MODULE = re.compile(r"python\S* -m (training(?:\.[A-Za-z_][A-Za-z0-9_]*)+)")
SCRIPT = re.compile(r"(?<![\w./-])scripts/[A-Za-z0-9_.-]+\.(?:py|sh)\b")


def prose_lines(text: str):
    """(line number, line) of the lines outside fenced code blocks."""
    fenced = False
    for n, line in enumerate(text.splitlines(), 1):
        if FENCE.match(line):
            fenced = not fenced
            continue
        if not fenced:
            yield n, line


def slug(heading: str) -> str:
    """GitHub's anchor of a heading: markup and punctuation dropped, lower case, spaces to hyphens."""
    h = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", heading)  # a link's text only
    h = h.replace("`", "").strip().lower()
    h = re.sub(r"[^\w\- ]", "", h)
    return h.replace(" ", "-")


def anchors(path: Path) -> set[str]:
    seen: dict[str, int] = {}
    out = set()
    for _, line in prose_lines(path.read_text(encoding="utf-8")):
        m = HEADING.match(line)
        if not m:
            continue
        s = slug(m.group(2))
        k = seen.get(s, 0)
        seen[s] = k + 1
        out.add(s if k == 0 else f"{s}-{k}")
    return out


def check(md: Path) -> list[str]:
    problems = []
    text = md.read_text(encoding="utf-8")
    rel = md.relative_to(ROOT) if md.is_relative_to(ROOT) else md
    for n, line in prose_lines(text):
        for m in LINK.finditer(INLINE_CODE.sub(lambda c: " " * len(c.group(0)), line)):
            target = m.group(1)
            if re.match(r"^[a-z][a-z0-9+.-]*:", target):  # http:, https:, mailto:, ...
                continue
            path_part, _, anchor = target.partition("#")
            dest = (md.parent / path_part).resolve() if path_part else md
            if not dest.exists():
                problems.append(f"{rel}:{n}: missing link target `{target}`")
                continue
            if anchor and dest.is_file() and dest.suffix == ".md" and anchor not in anchors(dest):
                problems.append(f"{rel}:{n}: no heading `#{anchor}` in {dest.relative_to(ROOT)}")
    for n, line in enumerate(text.splitlines(), 1):
        for m in MODULE.finditer(line):
            parts = m.group(1).split(".")
            base = ROOT.joinpath(*parts)
            if not (base.with_suffix(".py").is_file() or (base / "__init__.py").is_file()):
                problems.append(f"{rel}:{n}: no module `{m.group(1)}` (training/ has no such file)")
        for m in SCRIPT.finditer(line):
            if not (ROOT / m.group(0)).is_file():
                problems.append(f"{rel}:{n}: no script `{m.group(0)}`")
    return problems


def main(argv: list[str]) -> int:
    files = [Path(a).resolve() for a in argv] or [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
    problems = [p for f in files for p in check(f)]
    for p in problems:
        print(p)
    print(f"check_docs: {len(files)} file(s), {len(problems)} problem(s)", file=sys.stderr)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
