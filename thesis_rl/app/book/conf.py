"""Sphinx configuration of the companion's book; :func:`thesis_rl.app.book.build_book` copies it
into the staged source folder. The notebooks are rendered from the executed copies: nothing is
executed.

Launch buttons (Binder, Colab) need the repository the book is published from:
``$THESIS_RL_REPOSITORY_URL`` (the publishing workflow sets it), else the checkout's ``origin``
remote when it is a GitHub URL; without one the pages offer the notebook's download only.
"""

import os

REPOSITORY_URL = os.environ.get("THESIS_RL_REPOSITORY_URL", "").rstrip("/")
REPOSITORY_BRANCH = os.environ.get("THESIS_RL_REPOSITORY_BRANCH", "main")

project = "thesis_rl"
author = "thesis_rl"
copyright = "thesis_rl"
extensions = [
    "myst_nb",
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",
    "sphinx.ext.viewcode",
    "sphinxcontrib.bibtex",
    "sphinx_copybutton",
    "thesis_rl.app.book.offline_math",
    "thesis_rl.app.book.docstrings",
]
root_doc = "index"
exclude_patterns = ["_build", "**.ipynb_checkpoints"]
nb_execution_mode = "off"  # the batch executed the chapters; a missing output is not re-run
nb_output_stderr = "remove"  # progress bars and warnings of the training runs
nb_merge_streams = True
nb_render_markdown_format = (
    "myst"  # the chapters' tables are markdown outputs (commonmark has none)
)
myst_enable_extensions = ["dollarmath", "amsmath"]
bibtex_bibfiles = ["references.bib"]
bibtex_reference_style = "author_year"  # "Rockafellar and Uryasev (2000)", as the chapters write
bibtex_default_style = "plain"
copybutton_exclude = ".linenos, .gp, .go"  # copy the code, not prompts or outputs
myst_heading_anchors = 3
autodoc_member_order = "bysource"
autodoc_typehints = "none"  # the signatures stay readable; docstrings name the shapes
autodoc_default_options = {"members": True, "undoc-members": False, "show-inheritance": True}
html_theme = "sphinx_book_theme"
html_title = "thesis_rl: risk-averse RL with distributional critics"
html_static_path = ["_static"]
html_css_files = ["book.css"]
html_theme_options = {
    "show_toc_level": 2,
    "use_download_button": True,  # each chapter's notebook (.ipynb), as executed for the book
    "use_fullscreen_button": False,
    "search_bar_text": "Search the book",
}
if REPOSITORY_URL:
    html_theme_options.update(
        repository_url=REPOSITORY_URL,
        repository_branch=REPOSITORY_BRANCH,
        path_to_docs="notebooks",  # the staged chapters have the names of the repository's notebooks
        use_repository_button=True,
        launch_buttons={
            "binderhub_url": "https://mybinder.org",
            "colab_url": "https://colab.research.google.com",
            "notebook_interface": "jupyterlab",
        },
    )
html_last_updated_fmt = None
html_copy_source = True  # the download button serves the page's source notebook
html_show_sourcelink = False
# The configs' fields (preset, P, agent, ...) share names across classes; a bare name in a docstring
# is left unlinked rather than guessed.
suppress_warnings = ["myst.header", "ref.python"]
