#!/usr/bin/env python3
"""Checks the relative links of README.md and docs/*.md: every target path exists and every
#anchor names a heading of its page (GitHub's heading slugs). Run from anywhere:

    python3 docs/check_links.py

Targets listed in PENDING may be absent (files another change adds); they are reported, not failed.
Exit status 1 when a link is broken.
"""

import pathlib
import re
import sys

ROOT = pathlib.Path(__file__).resolve().parent.parent
PENDING = {"data/README.md"}
LINK = re.compile(r"!?\[(?:[^\]\\]|\\.)*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")
FENCE = re.compile(r"^\s*(```|~~~)")


def slug(heading):
    """GitHub's anchor for a heading text."""
    text = re.sub(r"<[^>]+>", "", heading).strip().lower()
    text = text.replace("`", "")
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def anchors(path):
    seen, out, fenced = {}, set(), False
    for line in path.read_text(encoding="utf-8").splitlines():
        if FENCE.match(line):
            fenced = not fenced
            continue
        m = None if fenced else re.match(r"^#{1,6}\s+(.*?)\s*#*\s*$", line)
        if m:
            s = slug(m.group(1))
            n = seen.get(s, 0)
            seen[s] = n + 1
            out.add(s if n == 0 else f"{s}-{n}")
    return out


def links(path):
    fenced = False
    for no, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        if FENCE.match(line):
            fenced = not fenced
            continue
        if fenced:
            continue
        for m in LINK.finditer(line):
            yield no, m.group(1)


def main():
    pages = [ROOT / "README.md"] + sorted((ROOT / "docs").glob("*.md"))
    ok = pending = broken = 0
    for page in pages:
        for no, target in links(page):
            if re.match(r"^[a-z][a-z0-9+.-]*:", target):  # http:, https:, mailto:
                continue
            where = f"{page.relative_to(ROOT)}:{no}: {target}"
            path_part, _, anchor = target.partition("#")
            dest = page if not path_part else (page.parent / path_part).resolve()
            try:
                rel = dest.relative_to(ROOT).as_posix()
            except ValueError:
                print(f"BROKEN  {where} (outside the repository)")
                broken += 1
                continue
            if not dest.exists():
                if rel in PENDING:
                    print(f"PENDING {where} ({rel} is added by another change)")
                    pending += 1
                else:
                    print(f"BROKEN  {where} (no such path)")
                    broken += 1
                continue
            if anchor and dest.suffix == ".md" and anchor not in anchors(dest):
                print(f"BROKEN  {where} (no heading #{anchor} in {rel})")
                broken += 1
                continue
            ok += 1
    print(f"{ok} links ok, {pending} pending, {broken} broken in {len(pages)} pages")
    return 1 if broken else 0


if __name__ == "__main__":
    sys.exit(main())
