"""Replace a generated block of a docs page: the text between two marker comments.

Shared by the scripts that write their tables into the docs pages
(``stability_report.py`` into docs/stability.md, ``paper_findings.py`` into
docs/paper.md); the write is atomic.  The module keeps its old name so that
existing commands and imports keep working.
"""

from __future__ import annotations

import os
import re

from jaxgran.io import atomic_write

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..")
STABILITY_DOC = os.path.join(ROOT, "docs", "stability.md")
FINDINGS_DOC = os.path.join(ROOT, "docs", "paper.md")


def replace_block(text: str, body: str, begin: str, end: str) -> str:
    """``text`` with everything between ``begin`` and ``end`` replaced by ``body``."""
    pattern = re.compile(re.escape(begin) + r".*?" + re.escape(end), re.S)
    found = pattern.findall(text)
    if len(found) != 1:
        raise ValueError(f"expected exactly one {begin} ... {end} block, found {len(found)}")
    return pattern.sub(lambda _: f"{begin}\n{body.rstrip()}\n{end}", text)


def write_block(body: str, begin: str, end: str, path: str) -> None:
    """Replace the block in the file at ``path`` (atomically)."""
    with open(path, encoding="utf-8") as f:
        new = replace_block(f.read(), body, begin, end)
    with atomic_write(path, "w") as f:
        f.write(new)


def check_block(begin: str, end: str, path: str) -> None:
    """Raise ValueError now, before a long run, if the file lacks the block."""
    with open(path, encoding="utf-8") as f:
        replace_block(f.read(), "", begin, end)
