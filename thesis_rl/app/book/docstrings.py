"""A Sphinx extension that reads the package's docstrings as they are written: plain text with
maths in Unicode (``|u|`` is an absolute value, not a reST substitution), pseudocode indented
under a line that ends in a colon (a literal block, as ``::`` would make it), and papers cited as
"Author et al. YEAR", which become citations of the book's bibliography (``references.bib``), so
that the source keeps reading as plain text in a chapter and the API reference links each paper."""

from __future__ import annotations

import re

_LITERAL = re.compile(r"(``.*?``)")


def _cited(names: str, year: str) -> str:
    """A pattern for "names year" with the year bare or in parentheses: "Fu et al. 2020",
    "Fu et al. (2020)"."""
    return rf"{names},? (?:\({year}\)|{year})(?![\w])"


#: How the docstrings name each paper, and its key in ``references.bib``. The thesis's own
#: convention: Dabney et al. 2018a is IQN, 2018b quantile regression.
CITATIONS: tuple[tuple[re.Pattern, str], ...] = tuple(
    (re.compile(_cited(names, year)), key)
    for names, year, key in (
        (r"Dabney et al\.", "2018a", "dabney2018iqn"),
        (r"Dabney et al\.", "2018b", "dabney2018qr"),
        (r"Bellemare et al\.", "2017", "bellemare2017distributional"),
        (r"Silver et al\.", "2014", "silver2014dpg"),
        (r"Lillicrap et al\.", "2016", "lillicrap2016ddpg"),
        (r"Fujimoto et al\.", "2018", "fujimoto2018td3"),
        (r"Fujimoto et al\.", "2019", "fujimoto2019bcq"),
        (r"Fu et al\.", "2020", "fu2020d4rl"),
        (r"(?:Urpí et al\.|Urpí, Curi,? and Krause|Urpí, Curi, Krause)", "2021", "urpi2021oraac"),
        (r"Rockafellar (?:and|&) Uryasev", "2000", "rockafellar2000cvar"),
        (r"Bäuerle (?:and|&) Ott", "2011", "bauerle2011avar"),
        (r"Agarwal et al\.", "2021", "agarwal2021precipice"),
        (r"Artzner et al\.", "1999", "artzner1999coherent"),
        (r"Kingma (?:and|&) Welling", "2014", "kingma2014vae"),
        (r"Kingma (?:and|&) Ba", "2015", "kingma2015adam"),
        (r"Haarnoja et al\.", "2018a", "haarnoja2018sac"),
        (r"Haarnoja et al\.", "2018b", "haarnoja2018sacapps"),
        (r"Lim (?:and|&) Malik", "2022", "lim2022risk"),
        (r"Uhlenbeck (?:and|&) Ornstein", "1930", "uhlenbeck1930brownian"),
        (r"Wang", "2000", "wang2000distortion"),
        (r"Tversky (?:and|&) Kahneman", "1992", "tversky1992prospect"),
        (r"Dhaene et al\.", "2012", "dhaene2012quantiles"),
        (r"Takahasi (?:and|&) Mori", "1974", "takahasi1974double"),
        (r"Bengio et al\.", "2013", "bengio2013estimating"),
        (r"Kumar et al\.", "2019", "kumar2019bear"),
        (r"Ruszczyński", "2010", "ruszczynski2010risk"),
        (r"Degris et al\.", "2012", "degris2012offpac"),
    )
)


def cite(line: str) -> str:
    """``line`` with each paper it names (:data:`CITATIONS`) as a ``:cite:t:`` role, outside
    literal text."""
    parts = _LITERAL.split(line)
    for i, part in enumerate(parts):
        if part.startswith("``"):
            continue
        for pattern, key in CITATIONS:
            part = pattern.sub(f":cite:t:`{key}`", part)
        parts[i] = part
    return "".join(parts)


def _escape_bars(line: str) -> str:
    parts = _LITERAL.split(line)
    return "".join(p if p.startswith("``") else p.replace("|", r"\|") for p in parts)


def _indent(line: str) -> int:
    return len(line) - len(line.lstrip())


def normalise(lines: list[str]) -> list[str]:
    """The docstring ``lines`` as reST: bars escaped, indented blocks after a colon made literal."""
    out = [cite(_escape_bars(line)) for line in lines]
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
