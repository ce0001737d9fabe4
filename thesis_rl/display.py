"""What the chapters display: a package function's source and markdown tables.

Every chapter shows the code it explains with :func:`show_source` and prints its tables with
:func:`markdown_table`, so no notebook defines either.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable, Sequence
from typing import Any


def show_source(*objs: Callable | type) -> Any:
    """The source of one or more package functions or classes, as one syntax-highlighted IPython
    display object (sources separated by a blank line, in the order given)."""
    from IPython.display import Code

    if not objs:
        raise TypeError("show_source needs at least one function or class")
    sources = []
    for obj in objs:
        try:
            sources.append(inspect.getsource(obj).rstrip("\n"))
        except (TypeError, OSError) as exc:
            raise TypeError(
                f"show_source needs functions or classes defined in a Python file, got {obj!r}"
            ) from exc
    return Code("\n\n\n".join(sources) + "\n", language="python")


def _cell(value: Any) -> str:
    text = "–" if value is None else str(value)
    return text.replace("|", "\\|").replace("\n", " ")


def markdown_table(
    rows: Sequence[Sequence[Any]], header: Sequence[str], align: str | None = None
) -> str:
    """A markdown table from ``rows`` under ``header``; ``align`` has one character per column
    (``l``, ``r`` or ``c``; default all left). None prints as "–" and "|" is escaped."""
    n = len(header)
    if align is None:
        align = "l" * n
    if len(align) != n or set(align) - set("lrc"):
        raise ValueError(f"align needs one of l, r, c per column ({n}), got {align!r}")
    for i, row in enumerate(rows):
        if len(row) != n:
            raise ValueError(f"row {i} has {len(row)} cells, the header {n}: {row!r}")
    rule = {"l": "---", "r": "---:", "c": ":---:"}
    lines = [
        "| " + " | ".join(_cell(h) for h in header) + " |",
        "|" + "|".join(rule[a] for a in align) + "|",
    ]
    lines += ["| " + " | ".join(_cell(v) for v in row) + " |" for row in rows]
    return "\n".join(lines)


def show_table(rows: Sequence[Sequence[Any]], header: Sequence[str], align: str | None = None):
    """:func:`markdown_table` rendered as a Markdown display object (for a notebook cell)."""
    from IPython.display import Markdown

    return Markdown(markdown_table(rows, header, align))
