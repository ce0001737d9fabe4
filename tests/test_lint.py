"""The package, the tests, the benchmarks and the notebooks' .py side pass ruff's linter and are
formatted as ruff formats them (settings in pyproject.toml; ruff pinned in the dev extras)."""

import subprocess
import sys

from thesis_rl.paths import project_root

#: What ruff checks: the notebooks folder whole (its .py and .ipynb sides, see extend-include).
CHECKED = ["thesis_rl", "tests", "notebooks", "benchmarks", "conftest.py"]


def _ruff(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "ruff", *args], cwd=project_root(), capture_output=True, text=True
    )


def test_ruff_check_passes():
    result = _ruff("check", *CHECKED)
    assert result.returncode == 0, result.stdout + result.stderr


def test_ruff_format_check_passes():
    # the notebooks' .py side only: the paired .ipynb is written by thesis_rl.app.notebooks from it
    root = project_root()
    notebooks = sorted(p.relative_to(root).as_posix() for p in (root / "notebooks").glob("*.py"))
    result = _ruff(
        "format", "--check", "thesis_rl", "tests", "benchmarks", "conftest.py", *notebooks
    )
    assert result.returncode == 0, (
        result.stdout + result.stderr + "\nrun: python -m ruff format thesis_rl tests benchmarks "
        "conftest.py notebooks/*.py"
    )
