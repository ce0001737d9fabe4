"""The chapter notebooks: pairing, the parameters cell, the check cell, and the smoke figure batch.

nbval itself runs every ``notebooks/*.ipynb`` at profile smoke as part of the same pytest run (see
``[tool.pytest.ini_options]``), comparing the outputs of each final check cell; the root
``conftest.py`` gives its kernels a temporary project root.
"""

from __future__ import annotations

import json
import re

import jupytext
import pytest

from thesis_rl.app import batch, notebooks
from thesis_rl.paths import figures_dir

CHAPTERS = sorted(batch.notebooks_dir().glob("[0-9][0-9]_*.py"))
IPYNBS = sorted(batch.notebooks_dir().glob("[0-9][0-9]_*.ipynb"))


def test_there_are_chapters():
    assert CHAPTERS, "no chapter notebooks found"


@pytest.mark.parametrize("path", IPYNBS, ids=lambda p: p.name)
def test_every_ipynb_has_its_py(path):
    assert path.with_suffix(".py").exists(), f"{path.name} has no paired .py"


@pytest.mark.parametrize("py", CHAPTERS, ids=lambda p: p.name)
def test_pair_has_identical_inputs(py):
    assert py.with_suffix(".ipynb").exists(), f"{py.name} has no paired .ipynb"
    notebooks.inputs_match(py)  # jupytext's own comparison; raises on any difference


@pytest.mark.parametrize("py", CHAPTERS, ids=lambda p: p.name)
def test_pairing_is_configured(py):
    nb = jupytext.read(py)
    assert nb.metadata.get("jupytext", {}).get("formats") == "ipynb,py:percent"
    assert nb.metadata.get("kernelspec", {}).get("name") == "python3"


@pytest.mark.parametrize("py", CHAPTERS, ids=lambda p: p.name)
def test_exactly_one_parameters_cell_reading_the_profile(py):
    nb = jupytext.read(py)
    params = [c for c in nb.cells if "parameters" in c.metadata.get("tags", [])]
    assert len(params) == 1, f"{py.name}: {len(params)} cells tagged 'parameters'"
    src = params[0].source
    assert re.search(r'PROFILE\s*=\s*os\.environ\.get\("THESIS_RL_PROFILE",\s*"quick"\)', src)
    assert re.search(r"^SEED\s*=", src, re.M)


@pytest.mark.parametrize("py", CHAPTERS, ids=lambda p: p.name)
def test_title_and_final_check_cell(py):
    nb = jupytext.read(py)
    assert nb.cells[0].cell_type == "markdown" and nb.cells[0].source.lstrip().startswith("# ")
    last = nb.cells[-1]
    assert last.cell_type == "code" and last.source.startswith(f"# {notebooks.CHECK_MARKER}")
    recorded = jupytext.read(py.with_suffix(".ipynb")).cells[-1]
    assert recorded.outputs, (
        f"{py.name}: check cell output not recorded; re-run thesis_rl.app.notebooks"
    )


@pytest.mark.parametrize("py", CHAPTERS, ids=lambda p: p.name)
def test_overview_names_the_chapter_figures(py):
    nb = jupytext.read(py)
    text = "\n".join(c.source for c in nb.cells if c.cell_type == "markdown")
    for slug in batch.slugs_for(py.stem):
        assert f"`{slug}`" in text, f"{py.name} does not name its figure `{slug}` in its prose"
        assert f'"{slug}"' in "\n".join(c.source for c in nb.cells if c.cell_type == "code")


def test_smoke_batch_produces_every_listed_figure(smoke_batch, smoke_batch_root):
    """The batch ran in a fresh temporary project root (conftest.py's ``smoke_batch``): only
    figures that run made can satisfy this."""
    out = figures_dir("smoke")
    assert out == smoke_batch / "build" / "figures"
    for spec in batch.FIGURES:
        for ext in ("pdf", "png"):
            assert (out / f"{spec.slug}.{ext}").exists(), (
                f"smoke batch did not make {spec.slug}.{ext}"
            )
    assert (out / "INDEX.md").exists()
    executed = batch.executed_dir("smoke")
    assert sorted(p.name for p in executed.glob("*.ipynb")) == [p.name for p in IPYNBS]


def test_executed_chapters_carry_each_saved_figure_once(smoke_batch, smoke_batch_root):
    for path in sorted(batch.executed_dir("smoke").glob("*.ipynb")):
        nb = json.loads(path.read_text())
        images = [
            o for c in nb["cells"] for o in c.get("outputs", []) if "image/png" in o.get("data", {})
        ]
        slugs = batch.slugs_for(path.stem)
        assert len(images) >= len(slugs), f"{path.name}: {len(images)} images, {len(slugs)} figures"
        html = "".join(
            "".join(o["data"]["text/html"])
            for c in nb["cells"]
            for o in c.get("outputs", [])
            if "text/html" in o.get("data", {})
        )
        for slug in slugs:
            assert html.count(f"<code>{slug}</code>") == 1, f"{path.name}: {slug}"


BROKEN = """# %% [markdown]
# # A broken chapter

# %% tags=["parameters"]
import os

PROFILE = os.environ.get("THESIS_RL_PROFILE", "quick")
SEED = 0

# %%
x = 1

# %%
raise ValueError("the cell that fails")
"""


def test_batch_names_the_failing_notebook_cell_and_error(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("THESIS_RL_ROOT", str(tmp_path))
    (tmp_path / "notebooks").mkdir()
    nb = jupytext.reads(BROKEN, fmt="py:percent")
    nb.metadata["kernelspec"] = {
        "name": "python3",
        "display_name": "Python 3",
        "language": "python",
    }
    jupytext.write(nb, tmp_path / "notebooks" / "01_broken.ipynb")
    assert batch.run_batch(profile="smoke") == 1
    err = capsys.readouterr().err
    assert "01_broken.ipynb" in err
    assert 'the cell starting `raise ValueError("the cell that fails")`' in err
    assert "ValueError: the cell that fails" in err
