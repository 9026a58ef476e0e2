"""Replace a generated block of README.md: the text between two marker comments.

Shared by the scripts that write their tables into the README
(``stability_report.py``, ``paper_findings.py``); the write is atomic.
"""

from __future__ import annotations

import os
import re

from jaxgran.io import atomic_write

README = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "README.md")


def replace_block(text: str, body: str, begin: str, end: str) -> str:
    """``text`` with everything between ``begin`` and ``end`` replaced by ``body``."""
    pattern = re.compile(re.escape(begin) + r".*?" + re.escape(end), re.S)
    found = pattern.findall(text)
    if len(found) != 1:
        raise ValueError(f"README: expected exactly one {begin} ... {end} block, found {len(found)}")
    return pattern.sub(lambda _: f"{begin}\n{body.rstrip()}\n{end}", text)


def write_block(body: str, begin: str, end: str, path: str = README) -> None:
    """Replace the block in the file at ``path`` (atomically)."""
    with open(path, encoding="utf-8") as f:
        new = replace_block(f.read(), body, begin, end)
    with atomic_write(path, "w") as f:
        f.write(new)


def check_block(begin: str, end: str, path: str = README) -> None:
    """Raise ValueError now, before a long run, if the file lacks the block."""
    with open(path, encoding="utf-8") as f:
        replace_block(f.read(), "", begin, end)
