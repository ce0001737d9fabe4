"""What the chapters display: a package function's source, markdown tables and the numbers of
their prose.

Every chapter shows the code it explains with :func:`show_source` and prints its tables with
:func:`markdown_table`, so no notebook defines either. A results chapter never types a number about
its own runs into its markdown: a code cell computes it and :func:`glue` stores it in the cell's
output under a name, and the markdown cell cites it as ``{glue:text}`name```, which the book
(myst-nb) replaces by the value of the profile that executed the chapter. In JupyterLab the
role reads as a placeholder and the value is in the output of the code cell above it.
:func:`glue_claim` does the same for a :class:`thesis_rl.claims.Claim`: its verdict and values.
"""

from __future__ import annotations

import html
import inspect
from collections.abc import Callable, Sequence
from typing import Any

from IPython.display import Code, Markdown
from myst_nb import glue as _myst_glue


def source_location(obj: Callable | type) -> tuple[str, str, int]:
    """Where ``obj`` is defined: its module's name, its qualified name and its first line."""
    target = inspect.unwrap(obj)
    module = inspect.getmodule(target)
    if module is None:
        raise TypeError(f"cannot tell which module defines {obj!r}")
    _, line = inspect.getsourcelines(target)
    return module.__name__, getattr(target, "__qualname__", target.__name__), line


class SourceCode(Code):
    """Highlighted source of package objects, with a link under it to each object's definition:
    in JupyterLab to the file beside the notebooks, in the book to its page of highlighted source
    (the book rewrites the links, keyed by the ``data-object`` attribute)."""

    def __init__(self, objs: Sequence[Callable | type]):
        sources, self.locations = [], []
        for obj in objs:
            try:
                sources.append(inspect.getsource(obj).rstrip("\n"))
                self.locations.append(source_location(obj))
            except (TypeError, OSError) as exc:
                raise TypeError(
                    f"show_source needs functions or classes defined in a Python file, got {obj!r}"
                ) from exc
        super().__init__("\n\n\n".join(sources) + "\n", language="python")

    def _repr_html_(self) -> str:
        links = []
        for module, qualname, line in self.locations:
            path = module.replace(".", "/") + ".py"
            links.append(
                f'<a class="source-link" data-object="{html.escape(module)}.{html.escape(qualname)}" '
                f'href="../{html.escape(path)}">{html.escape(qualname)}</a> '
                f"({html.escape(path)}, line {line})"
            )
        footer = '<p class="source-links">Source: ' + "; ".join(links) + "</p>"
        return super()._repr_html_() + footer


def show_source(*objs: Callable | type) -> SourceCode:
    """The source of one or more package functions or classes, as one syntax-highlighted display
    object (sources separated by blank lines, in the order given) that links to each definition."""
    if not objs:
        raise TypeError("show_source needs at least one function or class")
    return SourceCode(objs)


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
    return Markdown(markdown_table(rows, header, align))


def number_text(value: Any, digits: int = 1) -> str:
    """``value`` as the chapters print it: ``digits`` decimals, a true minus sign, "–" for None or
    NaN; integers and strings as they are."""
    if value is None or (isinstance(value, float) and value != value):
        return "–"
    if isinstance(value, bool) or isinstance(value, str):
        return str(value)
    if isinstance(value, int):
        return str(value).replace("-", "−")
    return f"{float(value):.{digits}f}".replace("-", "−")


def glue(name: str, value: Any, digits: int = 1) -> str:
    """Store ``value`` as text (:func:`number_text`) under ``name`` in the running cell's output,
    hidden, for a markdown cell's ``{glue:text}`name``` to cite; returns the text. Names are
    unique within a chapter: lowercase words, digits, ``-`` and ``.``."""
    if not name or any(not (c.islower() or c.isdigit() or c in "-._") for c in name):
        raise ValueError(
            f"a glue name is lowercase words and digits joined by '-', '.' or '_', got {name!r}"
        )
    text = number_text(value, digits)
    _myst_glue(name, text, display=False)
    return text


def glue_many(prefix: str, values: dict[str, Any], digits: int = 1) -> dict[str, str]:
    """:func:`glue` each of ``values`` under ``prefix.key``; returns the texts by key."""
    return {k: glue(f"{prefix}.{k}", v, digits) for k, v in values.items()}


def glue_claim(claim: Any, digits: int = 1) -> str:
    """Glue a :class:`thesis_rl.claims.Claim`: its verdict (``holds``, ``does not hold``, ``is not
    resolved at this profile``) under its key (``chapter-name``) and each of its values under
    ``key.value-name``; returns the verdict."""
    glue(claim.key, claim.verdict)
    for k, v in claim.values.items():
        glue(f"{claim.key}.{k}", v, digits)
    return claim.verdict
