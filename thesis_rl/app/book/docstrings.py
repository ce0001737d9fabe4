"""A Sphinx extension that reads the package's docstrings as they are written: plain text with
maths in Unicode (``|u|`` is an absolute value, not a reST substitution) and pseudocode indented
under a line that ends in a colon (a literal block, as ``::`` would make it)."""

from __future__ import annotations

import re

_LITERAL = re.compile(r"(``.*?``)")


def _escape_bars(line: str) -> str:
    parts = _LITERAL.split(line)
    return "".join(p if p.startswith("``") else p.replace("|", r"\|") for p in parts)


def _indent(line: str) -> int:
    return len(line) - len(line.lstrip())


def normalise(lines: list[str]) -> list[str]:
    """The docstring ``lines`` as reST: bars escaped, indented blocks after a colon made literal."""
    out = [_escape_bars(line) for line in lines]
    for i, line in enumerate(out):
        if not line.rstrip().endswith(":") or line.rstrip().endswith("::"):
            continue
        j = i + 1
        while j < len(out) and not out[j].strip():
            j += 1
        if j == i + 1 or j >= len(out) or _indent(out[j]) <= _indent(line):
            continue  # a blank line and a deeper indent mark pseudocode, not a list or a field
        if out[j].lstrip().startswith(("-", "*", "1.", ":")):
            continue
        out[i] = line.rstrip() + ":"
        for k in range(j, len(out)):  # the block keeps its own text: no escaped bars in it
            if out[k].strip() and _indent(out[k]) <= _indent(line):
                break
            out[k] = lines[k]
    return out


def process_docstring(app, what, name, obj, options, lines) -> None:
    lines[:] = normalise(lines)


def setup(app):
    app.connect("autodoc-process-docstring", process_docstring)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
