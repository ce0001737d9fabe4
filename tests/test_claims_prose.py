"""The chapters' words against their evidence: every number a results chapter states about its own
runs is glued from them, every claim it states carries its computed verdict, and the claims file
behind both the chapters and the README's What holds / What is open is complete.

Three layers:

- At profile smoke, after the session's figure batch (``smoke_batch`` in conftest.py), every glue
  name a chapter's markdown cites was glued by an output of that executed chapter, and every glued
  verdict is a claim recorded in ``build/results/claims.json`` with the same verdict.
- The committed quick file ``results/claims.json`` (when it exists): no markdown cell of chapters
  04–07 states a claim's sentence without citing its glued verdict, every claim a chapter cites is
  recorded, and the README lists each claim under its verdict.
- No decimal number typed into the markdown of chapters 04–07 (a number about the runs is glued).

A chapter still typing its numbers by hand is listed in :data:`CONVERTED`'s complement: its tests
are expected to fail (strict xfail), so that the list is updated when the chapter is converted.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import jupytext
import pytest

from thesis_rl.app import batch, report
from thesis_rl.claims import VERDICT_WORDS, claims_by_key, claims_path, read_claims

#: The results chapters whose prose must cite its numbers and verdicts.
RESULTS_CHAPTERS = ("04", "05", "06", "07")
#: The results chapters whose prose is converted to glued numbers and verdicts; each one not yet
#: listed is an expected (strict) failure of the tests below.
CONVERTED: frozenset[str] = frozenset({"04", "05", "06", "07"})

#: A markdown cell's citation of a glued value: {glue}`KEY`, {glue:text}`KEY` (myst-nb's roles).
CITE = re.compile(r"\{glue(?::\w+)?\}`([^`]+)`")
#: A decimal number as a sentence types it (true or ASCII minus).
DECIMAL = re.compile(r"(?<![\w.])[-−]?\d+\.\d+")
#: Words after which a decimal number is a reference (a section, an equation, a figure), not a
#: result, and characters after which it is part of a range, a setting, a subscript or a role.
REFERENCE = re.compile(r"(§|eqs?\.|figures?|figs?\.|tables?|section|chapter|thesis|[–=_{-])\s*$")
#: Where myst-nb's hidden glue outputs keep their text.
GLUE_PREFIX = "application/papermill.record/"


def _chapter(number: str) -> Path:
    (path,) = sorted(batch.notebooks_dir().glob(f"{number}_*.py"))
    return path


def _markdown_cells(nb: dict | jupytext.jupytext.NotebookNode) -> list[str]:
    cells = nb["cells"]
    return [
        c["source"] if isinstance(c["source"], str) else "".join(c["source"])
        for c in cells
        if c["cell_type"] == "markdown"
    ]


def _chapter_markdown(number: str) -> list[str]:
    return _markdown_cells(jupytext.read(_chapter(number)))


def _param(number: str):
    marks = ()
    if number not in CONVERTED:
        marks = pytest.mark.xfail(
            strict=True,
            reason=f"chapter {number} is not converted yet: it types its numbers and records no claims",
        )
    return pytest.param(number, marks=marks, id=number)


def typed_decimals(text: str) -> list[str]:
    """The decimal numbers typed into ``text`` that are not a reference (within the ten characters
    after §, eq., figure, table, section, chapter or thesis) nor part of a range, setting, subscript
    or role (right after –, =, _, {, -), line by line."""
    found = []
    for line in text.splitlines():
        for m in DECIMAL.finditer(line):
            before = line[max(0, m.start() - 10) : m.start()].lower()
            if REFERENCE.search(before):
                continue
            found.append(m.group())
    return found


def _glued(executed: Path) -> dict[str, str]:
    """Every name an executed chapter glued, with its text (quotes of a glued string removed)."""
    out = {}
    for cell in json.loads(executed.read_text())["cells"]:
        for output in cell.get("outputs", []):
            name = output.get("metadata", {}).get("scrapbook", {}).get("name")
            if name is None:
                continue
            text = output.get("data", {}).get(GLUE_PREFIX + "text/plain", "")
            text = "".join(text) if isinstance(text, list) else text
            out[name] = text[1:-1] if text[:1] == text[-1:] and text[:1] in "'\"" else text
    return out


def _normal(text: str) -> str:
    return " ".join(text.lower().split())


# --------------------------------------------------------------------------------------------------
# The counter itself
# --------------------------------------------------------------------------------------------------


def test_typed_decimals_count_results_not_references():
    text = (
        "The CVaR agent returns 118.6 against −27.12 and -4.5 (thesis 6.1, §6.2, eq. 4.14, "
        "Figure 6.3); at α = 0.1, CVaR_0.1, P = 0.2, §2.1–2.3 and {glue:text}`06-x.1`. "
        "Version v1.2, 10 steps."
    )
    assert typed_decimals(text) == ["118.6", "−27.12", "-4.5"]


# --------------------------------------------------------------------------------------------------
# No number typed into the results chapters' markdown
# --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("number", [_param(n) for n in RESULTS_CHAPTERS])
def test_no_number_about_the_runs_is_typed_into_the_markdown(number):
    typed = [
        (i, d) for i, cell in enumerate(_chapter_markdown(number)) for d in typed_decimals(cell)
    ]
    assert not typed, (
        f"chapter {number} types {len(typed)} decimal numbers into its markdown (cell, number): "
        f"{typed[:12]}; glue each number about the runs (thesis_rl.display.glue) and cite it as "
        "{glue:text}`name`"
    )


# --------------------------------------------------------------------------------------------------
# At smoke: the mechanism end to end
# --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("nb", batch.chapter_notebooks(), ids=lambda p: p.stem)
def test_every_cited_glue_name_is_glued_by_the_executed_chapter(smoke_batch_root, nb):
    executed = batch.executed_dir("smoke") / nb.name
    glued = _glued(executed)
    cells = _markdown_cells(json.loads(executed.read_text()))
    cited = [name for cell in cells for name in CITE.findall(cell)]
    missing = sorted(set(cited) - set(glued))
    assert not missing, f"{nb.stem} cites glue names no cell glued: {missing}"


@pytest.mark.parametrize("number", [_param(n) for n in RESULTS_CHAPTERS])
def test_the_smoke_batch_records_each_chapters_claims(smoke_batch_root, number):
    path = claims_path("smoke")
    assert path.exists(), f"the smoke figure batch wrote no {path}"
    assert json.loads(path.read_text())["profile"] == "smoke"
    recorded = claims_by_key(read_claims("smoke"))
    mine = {k: c for k, c in recorded.items() if c["chapter"] == number}
    assert mine, f"chapter {number} recorded no claim at smoke"
    executed = batch.executed_dir("smoke") / f"{_chapter(number).stem}.ipynb"
    glued = _glued(executed)
    cited = {
        n for cell in _markdown_cells(json.loads(executed.read_text())) for n in CITE.findall(cell)
    }
    verdicts = {n: t for n, t in glued.items() if t in VERDICT_WORDS.values()}
    for name in cited:
        head = name.split(".", 1)[0]
        if name in verdicts or (head != name and head in recorded):
            assert head in recorded, f"chapter {number} cites claim {head!r}, not recorded"
        if name in verdicts:
            assert recorded[name]["verdict"] == verdicts[name], name
        elif head != name and head in recorded:
            value = name.split(".", 1)[1]
            assert value in recorded[head]["values"], f"{name}: claim {head} has no value {value!r}"
    for key, claim in mine.items():  # each recorded claim's verdict is the one the chapter glued
        if key in glued:
            assert glued[key] == claim["verdict"], key


# --------------------------------------------------------------------------------------------------
# At quick: the committed claims file against the chapters and the README
# --------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def quick_claims() -> dict[str, dict]:
    path = claims_path(report.README_PROFILE)
    if not path.exists():
        pytest.skip(
            f"{path} is not committed yet: the next `thesis-rl figures` at profile quick writes it"
        )
    return claims_by_key(read_claims(report.README_PROFILE))


@pytest.mark.parametrize("number", RESULTS_CHAPTERS)
def test_no_sentence_states_a_claim_without_its_verdict(quick_claims, number):
    cells = _chapter_markdown(number)
    for key, claim in quick_claims.items():
        sentence = _normal(claim["sentence"])
        for cell in cells:
            if sentence in _normal(cell):
                assert key in CITE.findall(cell), (
                    f"chapter {number} states claim {key} ({claim['sentence']!r}) without citing "
                    f"its verdict {{glue:text}}`{key}` (it {claim['verdict']} at quick)"
                )


@pytest.mark.parametrize("number", RESULTS_CHAPTERS)
def test_every_claim_value_a_chapter_cites_is_recorded_at_quick(quick_claims, number):
    for cell in _chapter_markdown(number):
        for name in CITE.findall(cell):
            head, _, value = name.partition(".")
            if head in quick_claims and value:
                assert value in quick_claims[head]["values"], (
                    f"chapter {number} cites {name}, but claim {head} has no value {value!r} in "
                    "results/claims.json"
                )


def test_the_readme_lists_each_claim_under_its_verdict(quick_claims):
    readme = report.readme_path().read_text(encoding="utf-8")
    text = report.generated_part(readme, report.CLAIMS_START, report.CLAIMS_END)
    holds, open_ = text.split("**What is open.**")
    for key, claim in quick_claims.items():
        clause = report.claim_text(claim)
        where = holds if claim["holds"] is True else open_
        assert clause in where, f"the README does not list {key} as {claim['verdict']}"
