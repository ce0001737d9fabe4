"""Test-wide settings, however pytest is invoked (``pytest``, ``pytest tests/x.py``, ``pytest notebooks/``).

- Headless matplotlib, no dataset hub, and profile smoke for everything a test runs: the profile is
  forced, not defaulted, so a ``THESIS_RL_PROFILE=quick`` left in the shell cannot make the tests
  train at quick.
- The CPU for everything a test builds or trains without naming a device (``THESIS_RL_DEVICE``,
  forced likewise): the tests pin CPU numbers bit for bit, also on a machine with a GPU, and the
  unit tests say ``device="cpu"`` themselves; the CUDA tests (``tests/test_cuda.py``) name theirs.
- The local executor for every grid (``THESIS_RL_EXECUTOR``, forced): ``tests/test_executors.py``
  names the others.
- Every notebook nbval executes runs in a kernel whose project root (``THESIS_RL_ROOT``) is a
  temporary folder made for this pytest session: its figures, results, runs and datasets go there,
  never to the checkout's ``results/``, ``figures/`` or ``build/``, and nothing left there by an
  earlier session is read back. Only the kernels see that root; the tests themselves keep the
  checkout as their project root (they read README.md, results/ and notebooks/ from it).
- The session's smoke runs and datasets are cached once for all of the session's notebooks
  (:func:`smoke_cache`): nbval's kernels and the figure batch's test train each smoke run once.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import pytest

os.environ.setdefault("MPLBACKEND", "Agg")
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ["THESIS_RL_PROFILE"] = "smoke"
os.environ["THESIS_RL_DEVICE"] = "cpu"
os.environ["THESIS_RL_EXECUTOR"] = "local"
for _name in (
    "THESIS_RL_WORKERS", "THESIS_RL_RAY_ADDRESS", "THESIS_RL_GPUS_PER_TASK",
    "THESIS_RL_RAY_RETRIES", "THESIS_RL_SLURM_SET", "THESIS_RL_SLURM_SETUP",
    "THESIS_RL_SUBMITIT_DETACH",
):  # fmt: skip
    os.environ.pop(_name, None)  # a cluster's settings left in the shell do not reach the tests

_CACHE = pytest.StashKey[Path]()


def pytest_configure(config: pytest.Config) -> None:
    config.stash[_CACHE] = Path(tempfile.mkdtemp(prefix="thesis-rl-smoke-"))


def pytest_unconfigure(config: pytest.Config) -> None:
    cache = config.stash.get(_CACHE, None)
    if cache is not None:
        shutil.rmtree(cache, ignore_errors=True)


def smoke_root(cache: Path, root: Path) -> dict[str, str]:
    """Make ``root`` a project root whose smoke runs and datasets live in the session's ``cache``;
    return the environment that points the package at it."""
    (cache / "runs").mkdir(parents=True, exist_ok=True)
    (root / "build").mkdir(parents=True, exist_ok=True)
    link = root / "build" / "runs"  # where profile smoke caches runs (paths.runs_root)
    if not link.exists():
        link.symlink_to(cache / "runs", target_is_directory=True)
    return {
        "THESIS_RL_ROOT": str(root),
        "THESIS_RL_RUNS": str(cache / "runs"),
        "THESIS_RL_DATASETS": str(cache / "datasets"),
        "MINARI_DATASETS_PATH": str(cache / "minari"),
        "THESIS_RL_PROFILE": "smoke",
    }


@pytest.fixture(scope="session")
def smoke_cache(pytestconfig: pytest.Config) -> Path:
    """The session's cache of smoke runs and datasets (a temporary folder, removed at the end)."""
    return pytestconfig.stash[_CACHE]


@pytest.fixture
def smoke_project(smoke_cache: Path, monkeypatch: pytest.MonkeyPatch):
    """A function making a folder a fresh project root at profile smoke that shares the session's
    cache of runs and datasets, with the environment pointed at it for the test's duration."""

    def make(root: Path) -> Path:
        for key, value in smoke_root(smoke_cache, root).items():
            monkeypatch.setenv(key, value)
        return root

    return make


@pytest.fixture(scope="session")
def smoke_batch(smoke_cache: Path) -> Path:
    """The figure batch at profile smoke, run once per session in a fresh project root whose
    notebooks, README and results are the checkout's (links) and whose outputs are new: the
    executed chapters (figures as outputs) and the figures. Returns that root."""
    from thesis_rl.app import batch
    from thesis_rl.paths import project_root

    checkout = project_root()
    root = smoke_cache / "batch-root"
    root.mkdir(parents=True, exist_ok=True)
    for name in ("notebooks", "README.md", "results", "pyproject.toml"):
        (root / name).symlink_to(checkout / name)
    with pytest.MonkeyPatch.context() as mp:
        for key, value in smoke_root(smoke_cache, root).items():
            mp.setenv(key, value)
        assert batch.run_batch(profile="smoke") == 0
    return root


@pytest.fixture
def smoke_batch_root(smoke_batch: Path, smoke_cache: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """For one test, the environment pointed at the root where :func:`smoke_batch` ran."""
    for key, value in smoke_root(smoke_cache, smoke_batch).items():
        monkeypatch.setenv(key, value)
    return smoke_batch


def _is_nbval_cell(item: pytest.Item) -> bool:
    return type(item).__module__.startswith("nbval")


@pytest.hookimpl(wrapper=True)
def pytest_runtest_setup(item: pytest.Item):
    """Around the setup of a notebook's cells (where nbval starts the notebook's kernel), point the
    environment at the session's temporary project root; the kernel keeps what it started with."""
    if not _is_nbval_cell(item):
        return (yield)
    cache = item.config.stash[_CACHE]
    from thesis_rl.app.batch import environment

    with environment(smoke_root(cache, cache / "nbval-root")):
        return (yield)
