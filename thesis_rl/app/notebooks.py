"""Keep each chapter's two files in step: the jupytext ``.py`` (edited) and the paired ``.ipynb``.

The committed ``.ipynb`` carries the same inputs as the ``.py`` and no outputs, except the final check
cell (marked ``# NBVAL_CHECK_OUTPUT``), whose output is recorded from a run at profile ``smoke``. nbval
re-runs every notebook at smoke and compares exactly those outputs. Full outputs, at any profile, are
in the executed copies under ``build/notebooks/`` that ``thesis-rl figures`` writes.
"""

from __future__ import annotations

import argparse
import copy
import os
from pathlib import Path

import jupytext
import nbclient
from jupytext.compare import compare_notebooks

from .._io import atomic_write_text
from .batch import KERNEL_ARGUMENTS, environment

CHECK_MARKER = "NBVAL_CHECK_OUTPUT"


def _execute_smoke(nb, cwd: Path, timeout: int):
    with environment({"MPLBACKEND": "Agg", "THESIS_RL_PROFILE": "smoke"}):
        run = copy.deepcopy(nb)
        nbclient.NotebookClient(
            run, kernel_name="python3", timeout=timeout,
            resources={"metadata": {"path": str(cwd)}}, extra_arguments=KERNEL_ARGUMENTS,
        ).execute()  # fmt: skip
        return run


def sync(py_path: str | os.PathLike, record: bool = True, timeout: int = 600) -> Path:
    """Write the paired ``.ipynb`` of ``py_path``: same inputs, check-cell outputs recorded at smoke."""
    py_path = Path(py_path)
    if py_path.suffix != ".py":
        raise ValueError(f"expected a jupytext .py chapter, got {py_path}")
    nb = jupytext.read(py_path)
    executed = _execute_smoke(nb, py_path.parent, timeout) if record else None
    for i, cell in enumerate(nb.cells):
        if cell.cell_type != "code":
            continue
        cell.outputs = []
        cell.execution_count = None
        if executed is not None and CHECK_MARKER in cell.source:
            cell.outputs = executed.cells[i].outputs
            cell.execution_count = executed.cells[i].execution_count
    target = py_path.with_suffix(".ipynb")
    atomic_write_text(target, jupytext.writes(nb, fmt="ipynb"))
    return target


def inputs_match(py_path: str | os.PathLike) -> None:
    """Raise ``AssertionError`` (jupytext's comparison) if the pair's inputs differ."""
    py_path = Path(py_path)
    nb_py = jupytext.read(py_path)
    nb_ipynb = jupytext.read(py_path.with_suffix(".ipynb"))
    compare_notebooks(nb_ipynb, nb_py, fmt="py:percent", compare_outputs=False)


def main(argv: list[str] | None = None) -> int:
    """``python -m thesis_rl.app.notebooks [--no-record] FILE.py ...``: re-pair the given chapters."""
    p = argparse.ArgumentParser(prog="python -m thesis_rl.app.notebooks", description=__doc__)
    p.add_argument("files", nargs="+", type=Path)
    p.add_argument("--no-record", action="store_true", help="do not execute; write inputs only")
    args = p.parse_args(argv)
    for f in args.files:
        out = sync(f, record=not args.no_record)
        print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
