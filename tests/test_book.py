"""The book: built from the smoke-executed chapters with warnings as errors, then read as HTML.

The chapters are executed once per test session by the smoke figure batch (``smoke_batch`` in
conftest.py); the book itself executes nothing. The numbers of the chapters' prose are glued
(myst-nb): the book shows each as text, and a key that no cell glued fails the build."""

from __future__ import annotations

import json
import re
import shutil
from html.parser import HTMLParser
from pathlib import Path

import pytest

from thesis_rl.app import batch, book


class _Page(HTMLParser):
    """The images, scripts and links of one HTML page."""

    def __init__(self):
        super().__init__()
        self.images, self.scripts, self.links, self.classes = [], [], [], set()

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        self.classes.update((a.get("class") or "").split())
        if tag == "img":
            self.images.append(a.get("src", ""))
        elif tag == "script" and a.get("src"):
            self.scripts.append(a["src"])
        elif tag == "a" and a.get("href"):
            self.links.append(a["href"])


def _parse(path: Path) -> _Page:
    page = _Page()
    page.feed(path.read_text())
    return page


@pytest.fixture(scope="module")
def site(smoke_batch, smoke_cache) -> Path:
    from conftest import smoke_root

    with pytest.MonkeyPatch.context() as mp:
        for key, value in smoke_root(smoke_cache, smoke_batch).items():
            mp.setenv(key, value)
        mp.setenv("THESIS_RL_REPOSITORY_URL", REPOSITORY)
        return book.build_book("smoke").parent


#: A repository for the launch buttons' links (the tests open none of them).
REPOSITORY = "https://github.com/example-org/thesis_rl"


def test_the_book_builds_and_its_index_links_every_chapter(site):
    index = _parse(site / "index.html")
    for nb in batch.chapter_notebooks():
        assert (site / f"{nb.stem}.html").exists(), f"no page for {nb.name}"
        assert f"{nb.stem}.html" in index.links, f"the landing page does not link {nb.stem}"
    assert "results/index.html" in index.links and "api/index.html" in index.links


@pytest.mark.parametrize("nb", batch.chapter_notebooks(), ids=lambda p: p.stem)
def test_each_chapter_page_shows_its_figures_and_maths(site, nb):
    path = site / f"{nb.stem}.html"
    text, page = path.read_text(), _parse(path)
    slugs = batch.slugs_for(nb.stem)
    assert len(page.images) >= len(slugs)
    for slug in slugs:  # each saved figure is shown once, with its slug under it
        assert text.count(f'<p class="figure-caption"><code>{slug}</code>') == 1, slug
    for src in page.images:
        assert (path.parent / src).is_file(), f"{nb.stem}: image {src} is missing"
    assert "math" in page.classes, f"{nb.stem} has no rendered maths"
    assert "Traceback (most recent call last)" not in text
    assert "PosixPath(" not in text, f"{nb.stem}: a cell shows the paths save_figure returned"
    assert "|---" not in text, f"{nb.stem}: a markdown table is shown as raw text"
    assert "traceback" not in page.classes and "stderr" not in page.classes
    assert "injected-parameters" not in text and "PROFILE = os.environ.get" not in text


def test_maths_is_served_by_the_book_itself(site):
    page = _parse(site / "01_cvar.html")
    mathjax = [s for s in page.scripts if "mathjax" in s.lower()]
    assert mathjax and all(not re.match(r"[a-z]+://", s) for s in page.scripts)
    assert (site / mathjax[0].split("?")[0]).is_file()
    assert any((site / "_static/mathjax/output/chtml/fonts/woff-v2").glob("*.woff"))


def test_shown_source_links_to_the_books_source_pages(site):
    page = _parse(site / "03_ddpg_and_iqn.html")
    links = [h for h in page.links if h.startswith("_modules/")]
    assert links, "chapter 03 shows code but links to none of it"
    for href in links:
        file, anchor = href.split("#")
        target = site / file
        assert target.is_file(), href
        assert f'id="{anchor}"' in target.read_text(), href


def test_a_page_per_results_file_and_an_api_reference(site):
    for path in (Path(__file__).parents[1] / "results").glob("*.json"):
        text = (site / "results" / f"{path.stem}.html").read_text()
        data = json.loads(path.read_text())
        assert f"{len(data.get('records', data.get('claims', [])))} records" in text
    api = _parse(site / "api" / "index.html")
    assert any("thesis_rl.risk" in h for h in api.links)


def test_missing_chapters_name_the_command_that_makes_them(tmp_path, monkeypatch):
    monkeypatch.setenv("THESIS_RL_ROOT", str(tmp_path))
    (tmp_path / "notebooks").mkdir()
    shutil.copy2(Path(__file__).parents[1] / "notebooks" / "01_cvar.ipynb", tmp_path / "notebooks")
    with pytest.raises(book.BookError, match=r"thesis-rl figures --profile smoke"):
        book.build_book("smoke")


def _bib_keys() -> list[str]:
    text = (Path(book.__file__).parent / "references.bib").read_text()
    return re.findall(r"^@\w+\{([\w-]+),", text, flags=re.M)


def test_the_bibliography_page_lists_every_reference(site):
    keys = _bib_keys()
    assert {"armengol2020thesis", "dabney2018iqn", "agarwal2021precipice"} <= set(keys)
    page = (site / "references.html").read_text()
    entries = re.findall(r'<div class="citation" id="id\d+" role="doc-biblioentry">', page)
    assert len(entries) == len(keys), "every entry of references.bib is on the references page"
    assert "references.html" in _parse(site / "index.html").links


@pytest.mark.parametrize("nb", batch.chapter_notebooks(), ids=lambda p: p.stem)
def test_each_chapter_cites_from_the_bibliography(site, nb):
    html = (site / f"{nb.stem}.html").read_text()
    assert "{cite" not in html, "an unresolved citation role"
    cites = [h for h in _parse(site / f"{nb.stem}.html").links if h.startswith("references.html#")]
    assert cites, f"{nb.stem} cites nothing from the bibliography"


@pytest.mark.parametrize("nb", batch.chapter_notebooks(), ids=lambda p: p.stem)
def test_each_chapter_page_has_launch_download_and_copy_buttons(site, nb):
    page = _parse(site / f"{nb.stem}.html")
    path = f"notebooks/{nb.name}"
    assert any(h.startswith("https://mybinder.org/v2/gh/example-org/thesis_rl/") and
               h.endswith(f"tree/{path}") for h in page.links), "no Binder button"  # fmt: skip
    assert f"https://colab.research.google.com/github/example-org/thesis_rl/blob/main/{path}" in (
        page.links
    ), "no Colab button"
    assert f"_sources/{nb.name}" in page.links, "no download of the chapter's notebook"
    assert (site / "_sources" / nb.name).exists()
    assert any("clipboard" in s or "copybutton" in s for s in page.scripts), "no copy buttons"


def test_shown_source_wraps_instead_of_scrolling(site):
    css = (site / "_static" / "book.css").read_text()
    assert re.search(r"div\.highlight pre[^{]*\{[^}]*white-space:\s*pre-wrap", css)


def test_without_a_repository_the_pages_have_no_launch_buttons(monkeypatch, tmp_path):
    monkeypatch.setenv("THESIS_RL_REPOSITORY_URL", "")
    assert book.repository_url() == ""
    monkeypatch.delenv("THESIS_RL_REPOSITORY_URL")
    monkeypatch.setenv("THESIS_RL_ROOT", str(tmp_path))  # not a git checkout: no remote
    assert book.repository_url() == ""


GLUE = re.compile(r"\{glue(?::\w+)?\}`")


def test_glued_numbers_render_as_text_and_no_role_is_left(site):
    """Every ``{glue:text}`KEY``` a chapter cites became the glued text in the page (a missing
    key fails the build, see below), so no page shows the role itself."""
    for nb in batch.chapter_notebooks():
        cited = sum(
            len(GLUE.findall("".join(c["source"])))
            for c in json.loads(nb.read_text())["cells"]
            if c["cell_type"] == "markdown"
        )
        text = (site / f"{nb.stem}.html").read_text()
        assert "glue:" not in text, f"{nb.stem}: a glue role is shown as raw text"
        assert text.count('class="pasted-text"') >= cited, f"{nb.stem}: a glued value is missing"


def _glue_output(name: str, value: str) -> dict:
    """A code cell's output as :func:`thesis_rl.display.glue` leaves it (myst-nb's hidden glue)."""
    from IPython.core.formatters import format_display_data

    bundle, meta = format_display_data(value)
    prefix = "application/papermill.record/"
    meta["scrapbook"] = {"name": name, "mime_prefix": prefix}
    data = {prefix + k: v for k, v in bundle.items()}
    return {"output_type": "display_data", "data": data, "metadata": meta}


def _tiny_book(root: Path, cited: str) -> tuple[int, Path]:
    """A one-page book with the book's own Sphinx configuration, built with warnings as errors
    as :func:`thesis_rl.app.book.build_book` builds it: a chapter gluing ``demo-value`` and citing
    ``cited``. Returns Sphinx's exit status and the page."""
    from sphinx.cmd.build import build_main

    source = root / "source"
    (source / "_static").mkdir(parents=True)
    shutil.copy2(book.HERE / "conf.py", source / "conf.py")
    shutil.copy2(book.HERE / "book.css", source / "_static" / "book.css")
    shutil.copy2(book.HERE / "references.bib", source / "references.bib")
    (source / "index.md").write_text("# Tiny\n\n```{toctree}\nchapter\n```\n")
    cells = [
        {"cell_type": "markdown", "id": "a", "metadata": {}, "source": ["# Chapter"]},
        {"cell_type": "code", "id": "b", "metadata": {}, "execution_count": 1,
         "source": ["glue('demo-value', -12.3)"], "outputs": [_glue_output("demo-value", "−12.3")]},
        {"cell_type": "markdown", "id": "c", "metadata": {},
         "source": [f"The value is {{glue:text}}`{cited}` at this profile."]},
    ]  # fmt: skip
    nb = {"cells": cells, "nbformat": 4, "nbformat_minor": 5,
          "metadata": {"kernelspec": {"name": "python3", "display_name": "Python 3",
                                      "language": "python"}}}  # fmt: skip
    (source / "chapter.ipynb").write_text(json.dumps(nb))
    html = root / "html"
    status = build_main(["-q", "-b", "html", "-W", "--keep-going", "-d", str(root / "doctrees"),
                         str(source), str(html)])  # fmt: skip
    return status, html / "chapter.html"


def test_the_books_configuration_renders_a_glued_value_and_fails_on_a_missing_key(tmp_path, capsys):
    status, page = _tiny_book(tmp_path / "ok", "demo-value")
    assert status == 0
    assert '<span class="pasted-text">−12.3</span> at this profile' in page.read_text()
    status, _ = _tiny_book(tmp_path / "missing", "demo-missing")
    assert status != 0, "a glue key no cell glued must fail the book's build"
    assert "No key 'demo-missing' found in glue data" in capsys.readouterr().err


def test_docstrings_cite_the_papers_they_name_from_the_bibliography():
    from thesis_rl.app.book.docstrings import CITATIONS, cite, normalise

    assert cite("(Fu et al. 2020)") == "(:cite:t:`fu2020d4rl`)"
    assert cite("Dabney et al. 2018b, eq. 10") == ":cite:t:`dabney2018qr`, eq. 10"
    assert cite("IQN (Dabney et al. (2018a))") == "IQN (:cite:t:`dabney2018iqn`)"
    assert cite("Bäuerle & Ott 2011; Lim and Malik (2022)") == (
        ":cite:t:`bauerle2011avar`; :cite:t:`lim2022risk`"
    )
    assert cite("``Fu et al. 2020`` and Wang 20001") == "``Fu et al. 2020`` and Wang 20001"
    assert normalise(["TD3 (Fujimoto et al. 2018): |u|"]) == [
        "TD3 (:cite:t:`fujimoto2018td3`): \\|u\\|"
    ]
    keys = set(_bib_keys())
    assert {key for _, key in CITATIONS} <= keys, "every cited key is in references.bib"


def test_the_api_reference_links_the_papers_its_docstrings_name(site):
    page = _parse(site / "api" / "thesis_rl.agents.ddpg.html")
    assert any(h.startswith("../references.html#") for h in page.links)
