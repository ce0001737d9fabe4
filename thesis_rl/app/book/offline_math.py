"""A Sphinx extension that serves MathJax from the book itself, so formulas render without a network.

MathJax's files come from the ``sphinx-mathjax-offline`` package (a pinned dependency); only the
TeX-to-HTML component and its fonts are copied into the book's ``_static/mathjax``.
"""

from __future__ import annotations

import importlib.util
import shutil
from pathlib import Path

MATHJAX_FILES = ("tex-chtml.js",)
MATHJAX_DIRS = ("output/chtml/fonts/woff-v2",)


def mathjax_source() -> Path:
    """The folder of MathJax's files inside the installed ``sphinx-mathjax-offline`` package."""
    spec = importlib.util.find_spec("sphinx-mathjax-offline")
    if spec is None or spec.origin is None:
        raise RuntimeError(
            "the book serves MathJax from the package sphinx-mathjax-offline: "
            "install the project again (pip install -e .) to get it"
        )
    return Path(spec.origin).parent / "static" / "mathjax"


def copy_mathjax(app, exc) -> None:
    """After a successful build, copy MathJax's component and fonts into ``_static/mathjax``."""
    if exc is not None or app.builder.format != "html":
        return
    src, out = mathjax_source(), Path(app.outdir) / "_static" / "mathjax"
    for name in MATHJAX_FILES:
        (out / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(src / name, out / name)
    for name in MATHJAX_DIRS:
        shutil.copytree(src / name, out / name, dirs_exist_ok=True)


def setup(app):
    mathjax_source()  # fail at start-up, not after the build, when the files are missing
    app.config.mathjax_path = "mathjax/tex-chtml.js"
    app.connect("build-finished", copy_mathjax)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
