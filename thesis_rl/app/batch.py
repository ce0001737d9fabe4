"""The papermill batch behind ``thesis-rl figures``: every chapter executed at a profile, the figures
it saves checked against the registry (:mod:`thesis_rl.figure_registry`, re-exported here as
:data:`FIGURES`, :func:`figure_spec` and :func:`slugs_for`), and ``figures/INDEX.md`` written from it.
"""

from __future__ import annotations

import contextlib
import os
import sys
import time
from pathlib import Path

import papermill as pm
from papermill.exceptions import PapermillExecutionError

from .._io import atomic_write_text
from ..executors import batch_environment
from ..figure_registry import FIGURES as FIGURES
from ..figure_registry import FigureSpec as FigureSpec
from ..figure_registry import figure_spec as figure_spec
from ..figure_registry import slugs_for as slugs_for
from ..paths import (
    build_dir,
    check_profile,
    datasets_dir,
    figures_dir,
    project_root,
    runs_dir,
    runs_root,
)


def notebooks_dir() -> Path:
    """The folder holding the chapter notebooks."""
    return project_root() / "notebooks"


def chapter_notebooks() -> list[Path]:
    """The paired ``.ipynb`` chapters in reading order (by file name)."""
    return sorted(notebooks_dir().glob("[0-9][0-9]_*.ipynb"))


def write_index(profile: str) -> Path:
    """Write ``INDEX.md`` (slug → thesis figure → notebook → caption) beside the figures of ``profile``."""
    out = figures_dir(profile)
    lines = [
        "# Figure index",
        "",
        "Regenerate with `thesis-rl figures` (profile `quick`). Thesis numbers use the draft's numbering,",
        "with the finished thesis's number in brackets; a dash marks a figure the thesis does not have.",
        "",
        "| figure | thesis | notebook | caption |",
        "|---|---|---|---|",
    ]
    for s in FIGURES:
        lines.append(
            f"| [`{s.slug}`]({s.slug}.png) | {s.thesis or '–'} | "
            f"`notebooks/{s.notebook}.ipynb` | {s.caption} |"
        )
    return atomic_write_text(out / "INDEX.md", "\n".join(lines) + "\n")


class NotebookFailed(RuntimeError):
    """A chapter notebook raised while the batch executed it."""


def _describe_failure(nb_path: Path, executed: Path, exc: Exception) -> str:
    index = getattr(exc, "cell_index", None)
    ename = getattr(exc, "ename", type(exc).__name__)
    evalue = getattr(exc, "evalue", str(exc))
    source = (getattr(exc, "source", "") or "").strip().splitlines()
    first = next((line for line in source if line.strip() and not line.startswith("#")), "")
    where = f"cell {index} of {executed}" if index is not None else f"{executed}"
    if first:
        where += f" (the cell starting `{first[:80]}`)"
    return f"notebook {nb_path.name} failed in {where}: {ename}: {evalue}"


#: Arguments of the kernels the batch starts: ipykernel's start-up notice about its TCP transport
#: (local kernels, nothing crosses a network) says nothing about the chapter, so it is silenced.
KERNEL_ARGUMENTS = ["--IPKernelApp.log_level=ERROR"]
#: The matplotlib backend of the batch's kernels (JupyterLab's): figures become cell outputs.
INLINE_BACKEND = "module://matplotlib_inline.backend_inline"


def executed_dir(profile: str) -> Path:
    """Where the batch writes the executed chapters of ``profile``: ``build/notebooks/<profile>/``."""
    return build_dir() / "notebooks" / check_profile(profile)


def run_notebook(
    nb_path: Path, profile: str, out_dir: Path, seed: int | None = None, progress: bool = False
) -> Path:
    """Execute one chapter with papermill at ``profile``; return the executed copy's path.

    ``progress``: show papermill's bar over the chapter's cells and forward what the chapter writes
    to stderr (the progress bars of its training runs) to this process's stderr as it comes."""
    out_dir.mkdir(parents=True, exist_ok=True)
    target = out_dir / nb_path.name
    params = {"PROFILE": profile}
    if seed is not None:
        params["SEED"] = seed
    # The inline backend, as in JupyterLab: each figure a cell leaves open becomes an image output
    # of that cell, so the executed copy shows what the chapter saved.
    try:
        with environment({"MPLBACKEND": INLINE_BACKEND, "THESIS_RL_PROFILE": profile}):
            pm.execute_notebook(
                str(nb_path),
                str(target),
                parameters=params,
                kernel_name="python3",
                cwd=str(nb_path.parent),
                progress_bar=progress,
                stderr_file=sys.stderr if progress else None,
                extra_arguments=KERNEL_ARGUMENTS,
            )
    except PapermillExecutionError as exc:
        raise NotebookFailed(_describe_failure(nb_path, target, exc)) from exc
    return target


def run_batch(
    profile: str = "quick",
    only: list[str] | None = None,
    keep_going: bool = False,
    seed: int | None = None,
    out_dir: Path | None = None,
    progress: bool = False,
    executor: str | None = None,
    workers: int | None = None,
    device: str | None = None,
    compile: bool = False,
    **options,
) -> int:
    """Execute every chapter (or those producing ``only``) and regenerate the figures; 0 on success.
    ``progress``: see :func:`run_notebook` (the command line turns it on). ``executor`` (and its
    ``options``), ``workers`` and ``device`` reach every grid of the chapters through their
    variables (:func:`thesis_rl.executors.batch_environment`, checked before the first chapter).
    ``compile``: the Car grids train compiled runs (``$THESIS_RL_COMPILE``,
    :func:`thesis_rl.car.grid.car_grid`)."""
    check_profile(profile)
    wanted = set(only or [])
    for slug in wanted:
        figure_spec(slug)  # an unknown slug fails before anything runs
    notebooks = chapter_notebooks()
    if not notebooks:
        print(f"no chapter notebooks found in {notebooks_dir()}", file=sys.stderr)
        return 2
    if wanted:
        stems = {figure_spec(s).notebook for s in wanted}
        notebooks = [nb for nb in notebooks if nb.stem in stems]
    shared = (runs_root(profile) or runs_dir(), datasets_dir())
    env = batch_environment(executor, workers, device, shared, **options)
    if compile:
        env["THESIS_RL_COMPILE"] = "1"
    with environment(env):
        return _run_chapters(notebooks, profile, seed, out_dir, progress, keep_going)


@contextlib.contextmanager
def environment(env: dict[str, str]):
    """Inside the block the process's environment holds ``env`` (the chapters' kernels inherit
    it); afterwards every variable is as it was, unset ones unset again."""
    saved = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _run_chapters(notebooks, profile, seed, out_dir, progress, keep_going) -> int:
    out_dir = out_dir or executed_dir(profile)
    failures: list[str] = []
    t_all = time.perf_counter()
    for i, nb in enumerate(notebooks, 1):
        print(f"[{i}/{len(notebooks)}] {nb.name} (profile {profile}) ...", flush=True)
        t0 = time.perf_counter()
        try:
            run_notebook(nb, profile, out_dir, seed=seed, progress=progress)
        except NotebookFailed as exc:
            print(f"  FAILED: {exc}", file=sys.stderr, flush=True)
            failures.append(str(exc))
            if not keep_going:
                break
            continue
        made = slugs_for(nb.stem)
        missing = [s for s in made if not (figures_dir(profile) / f"{s}.png").exists()]
        dt = time.perf_counter() - t0
        if missing:
            msg = f"notebook {nb.name} ran but did not produce: {', '.join(missing)}"
            print(f"  FAILED: {msg}", file=sys.stderr, flush=True)
            failures.append(msg)
            if not keep_going:
                break
        else:
            print(f"  done in {dt:.1f} s: {len(made)} figure(s)", flush=True)
    index = write_index(profile)
    total = time.perf_counter() - t_all
    print(f"figure index: {index}  (total {total:.1f} s)")
    if failures:
        print(f"{len(failures)} notebook(s) failed:", file=sys.stderr)
        for f in failures:
            print(f"  {f}", file=sys.stderr)
        return 1
    return 0


def gallery_markdown(columns: int = 3, width: int = 260) -> str:
    """HTML-in-markdown thumbnails of every registered figure, grouped by notebook (for the README)."""
    out: list[str] = []
    for stem in dict.fromkeys(s.notebook for s in FIGURES):
        specs = [s for s in FIGURES if s.notebook == stem]
        out.append(f"**{stem}**\n")
        out.append("<table>")
        for row in range(0, len(specs), columns):
            cells = "".join(
                f'<td><a href="figures/{s.slug}.png"><img src="figures/{s.slug}.png" '
                f'width="{width}" alt="{s.slug}"></a><br><code>{s.slug}</code></td>'
                for s in specs[row : row + columns]
            )
            out.append(f"<tr>{cells}</tr>")
        out.append("</table>\n")
    return "\n".join(out)
