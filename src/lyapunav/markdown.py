"""Markdown of the reports (``report.md``, ``comparison.md``) with user text made inert.

Agent names, scenario names and the values of a table come from users. In Markdown they could
open a link, an image or raw HTML, break a table row with ``|`` or start a new block with a line
break; :func:`escape` turns them into plain text: control characters and line breaks become
spaces and the characters that open Markdown constructs get a backslash (CommonMark escapes).
Underscores are left as they are: at most they emphasize, and names such as ``grid_step`` stay
readable in the file.
"""

from __future__ import annotations

from collections.abc import Sequence

#: Characters that open links, images, raw HTML, entities, code, emphasis or table cells.
SPECIAL = frozenset("\\`*[]<>|&!")


def escape(text: object) -> str:
    """``text`` as plain Markdown text on one line."""
    return "".join(
        f"\\{char}" if char in SPECIAL else char if char.isprintable() else " "
        for char in str(text)
    )


def table(header: Sequence[object], rows: Sequence[Sequence[object]]) -> str:
    """A Markdown table; every cell is escaped."""
    lines = [_row(header), "|" + "---|" * len(header)]
    return "\n".join(lines + [_row(row) for row in rows])


def _row(cells: Sequence[object]) -> str:
    return "| " + " | ".join(escape(cell) for cell in cells) + " |"
