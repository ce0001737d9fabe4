"""Where the project writes things: figures, build outputs, runs and results.

Everything is resolved from the project root (the folder holding ``pyproject.toml``), never from the
current working folder, so a notebook run from ``notebooks/`` and a batch run from the root agree.
Set ``THESIS_RL_ROOT`` to put all outputs somewhere else (the tests do).
"""

from __future__ import annotations

import os
from pathlib import Path

PROFILES = ("smoke", "quick", "full")


def project_root() -> Path:
    """The project root: ``$THESIS_RL_ROOT`` if set, else the folder above the package."""
    env = os.environ.get("THESIS_RL_ROOT")
    if env:
        return Path(env).expanduser().resolve()
    return Path(__file__).resolve().parents[1]


def check_profile(profile: str) -> str:
    """Return ``profile`` if it is one of ``smoke``, ``quick``, ``full``; raise ``ValueError`` otherwise."""
    if profile not in PROFILES:
        raise ValueError(
            f"unknown profile {profile!r}: use one of {', '.join(PROFILES)} "
            "(set THESIS_RL_PROFILE or pass --profile)"
        )
    return profile


def figures_dir(profile: str) -> Path:
    """``figures/`` at profiles quick and full; ``build/figures/`` at smoke, so tests never overwrite them."""
    check_profile(profile)
    root = project_root()
    return root / "build" / "figures" if profile == "smoke" else root / "figures"


def results_dir(profile: str) -> Path:
    """``results/`` at profiles quick and full (committed); ``build/results/`` at smoke (tests)."""
    root = project_root()
    return root / "build" / "results" if check_profile(profile) == "smoke" else root / "results"


def build_dir() -> Path:
    """``build/``: executed notebooks and other regenerable outputs."""
    return project_root() / "build"


def datasets_dir() -> Path:
    """``datasets/``: offline datasets generated here, in Minari's layout (override with
    ``$THESIS_RL_DATASETS``)."""
    env = os.environ.get("THESIS_RL_DATASETS")
    return Path(env).expanduser().resolve() if env else project_root() / "datasets"


def runs_root(profile: str) -> Path | None:
    """Where a chapter's runs are cached at ``profile``: ``build/runs`` at smoke (tests), else None,
    which means :func:`runs_dir` (``runs/`` or ``$THESIS_RL_RUNS``)."""
    return project_root() / "build" / "runs" if check_profile(profile) == "smoke" else None


def runs_dir() -> Path:
    """``runs/``: training runs keyed by config hash (override with ``$THESIS_RL_RUNS``)."""
    env = os.environ.get("THESIS_RL_RUNS")
    return Path(env).expanduser().resolve() if env else project_root() / "runs"
