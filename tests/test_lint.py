"""The package, the tests and the notebooks' .py side pass ruff (config in pyproject.toml)."""

import subprocess
import sys

from thesis_rl.paths import project_root


def test_ruff_check_passes():
    root = project_root()
    result = subprocess.run(
        [sys.executable, "-m", "ruff", "check", "thesis_rl", "tests", "notebooks", "benchmarks"],
        cwd=root,
        capture_output=True,
        text=True,
    )
    assert result.returncode == 0, result.stdout + result.stderr
