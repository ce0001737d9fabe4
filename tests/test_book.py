"""The book: built from the smoke-executed chapters with warnings as errors, then read as HTML.

The chapters are executed once per test session by the smoke figure batch (``smoke_batch`` in
conftest.py); the book itself executes nothing."""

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
        return book.build_book("smoke").parent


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
        assert str(len(json.loads(path.read_text())["records"])) in text
    api = _parse(site / "api" / "index.html")
    assert any("thesis_rl.risk" in h for h in api.links)


def test_missing_chapters_name_the_command_that_makes_them(tmp_path, monkeypatch):
    monkeypatch.setenv("THESIS_RL_ROOT", str(tmp_path))
    (tmp_path / "notebooks").mkdir()
    shutil.copy2(Path(__file__).parents[1] / "notebooks" / "01_cvar.ipynb", tmp_path / "notebooks")
    with pytest.raises(book.BookError, match=r"thesis-rl figures --profile smoke"):
        book.build_book("smoke")
