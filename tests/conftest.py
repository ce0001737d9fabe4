"""Test-wide settings: headless matplotlib and the smoke profile for every notebook a test executes."""

import os

import pytest

# Set before any kernel starts, so nbval's and papermill's kernels inherit them.
os.environ.setdefault("MPLBACKEND", "Agg")
os.environ.setdefault("THESIS_RL_PROFILE", "smoke")
os.environ.setdefault("HF_HUB_OFFLINE", "1")


@pytest.fixture(scope="session")
def smoke_batch():
    """The figure batch at profile smoke, once per session: the executed chapters (with their
    figures as outputs) in build/notebooks/smoke/ and the figures in build/figures/."""
    from thesis_rl import figures

    assert figures.run_batch(profile="smoke") == 0
    return figures.executed_dir("smoke")
