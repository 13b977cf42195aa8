"""The Markdown tables the benchmark reports are written in: one place that counts a header's
cells, so a table's separator row can never have one cell fewer than its header (GitHub then
renders the table as plain text)."""

from __future__ import annotations

from collections.abc import Sequence


def row(cells: Sequence[object]) -> str:
    """One table row from its cells."""
    return "| " + " | ".join(str(c) for c in cells) + " |"


def head(cells: Sequence[str], numeric: bool = False) -> list[str]:
    """A table's header row and its separator row; `numeric` right-aligns every column but the first."""
    align = "---:" if numeric else "---"
    return [row(cells), "|" + "|".join(["---"] + [align] * (len(cells) - 1)) + "|"]


def malformed(text: str) -> list[str]:
    """The tables in a Markdown text whose rows do not all have as many cells as their header,
    each named by its header row (a cell's own `|` escaped as `\\|` does not count)."""
    bad, header, width = [], None, 0
    for line in text.splitlines() + [""]:
        if line.startswith("|"):
            cells = line.replace("\\|", "").strip().strip("|").count("|") + 1
            if header is None:
                header, width = line, cells
            elif cells != width and header not in bad:
                bad.append(header)
        else:
            header = None
    return bad
