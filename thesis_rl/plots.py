"""One plotting style for every figure, and ``save_figure``, the only function that writes figure files."""

from __future__ import annotations

import contextlib
import html
from pathlib import Path

import matplotlib as mpl
import matplotlib.pyplot as plt
from IPython import get_ipython
from IPython.display import HTML, display

from ._io import atomic_write
from .figure_registry import figure_spec
from .paths import figures_dir

#: The house style: small, print-friendly figures with a colour-blind-safe cycle.
STYLE = {
    "figure.figsize": (5.5, 3.4),
    "figure.dpi": 110,
    "savefig.dpi": 150,
    "savefig.bbox": "tight",
    "font.size": 10,
    "axes.titlesize": 10,
    "axes.labelsize": 10,
    "legend.fontsize": 8,
    "legend.frameon": False,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "lines.linewidth": 1.6,
    "axes.prop_cycle": mpl.cycler(
        color=["#0072B2", "#D55E00", "#009E73", "#CC79A7", "#E69F00", "#56B4E9", "#000000"]
    ),
}

#: Colours with a fixed meaning across chapters.
COLORS = {
    "mean": "#0072B2",
    "var": "#E69F00",
    "cvar": "#D55E00",
    "exact": "#000000",
    "learned": "#009E73",
    "risk_neutral": "#0072B2",
    "risk_averse": "#D55E00",
}


def use_style() -> None:
    """Apply the house style to matplotlib globally (notebooks call this once at the top)."""
    mpl.rcParams.update(STYLE)


@contextlib.contextmanager
def style():
    """Context manager applying the house style only inside the block."""
    with mpl.rc_context(STYLE):
        yield


def save_figure(fig: plt.Figure, slug: str, *, profile: str) -> list[Path]:
    """Write ``fig`` as ``<slug>.pdf`` and ``<slug>.png`` atomically and return the two paths.

    The slug must be registered in :data:`thesis_rl.figure_registry.FIGURES` (that list feeds the figure index
    and ``thesis-rl figures --list``). At profiles quick and full the files go to ``figures/``; at smoke
    to ``build/figures/``, so a test run never overwrites the committed figures.
    """
    spec = figure_spec(slug)  # raises a clear error for an unregistered slug
    out = figures_dir(profile)
    paths = []
    for ext in ("pdf", "png"):
        target = out / f"{slug}.{ext}"
        # Matplotlib picks the format from the extension; the temporary name hides it, so pass it.
        # No creation date in the PDF, so regenerating an unchanged figure changes no bytes.
        meta = {"CreationDate": None} if ext == "pdf" else None
        atomic_write(
            target, lambda tmp, ext=ext, meta=meta: fig.savefig(tmp, format=ext, metadata=meta)
        )
        paths.append(target)
    show_in_notebook(fig, spec)
    return paths


def _inline_kernel() -> bool:
    """True inside an IPython kernel whose figures are images in the cell's output (inline)."""
    shell = get_ipython()
    return shell is not None and hasattr(shell, "kernel") and "inline" in mpl.get_backend()


def show_in_notebook(fig: plt.Figure, spec) -> None:
    """In a notebook, show ``fig`` as the cell's image output with its slug and caption under it,
    then close it so the inline backend does not show it a second time. Elsewhere: nothing."""
    if not _inline_kernel():
        return

    thesis = f", thesis figure {spec.thesis}" if spec.thesis else ""
    display(fig)
    display(HTML(
        f'<p class="figure-caption"><code>{spec.slug}</code>{thesis}: {html.escape(spec.caption)}</p>'
    ))  # fmt: skip
    plt.close(fig)
