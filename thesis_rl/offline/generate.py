"""A "medium" offline dataset made here: the behaviour agent rolled out into a Minari dataset.

The dataset is made in two stages: the **behaviour agent** trained online
(:mod:`thesis_rl.offline.behaviour`), then the **rollout** (:func:`rollout_episodes`,
:func:`write_minari_dataset`): the final behaviour policy (SAC: sampled actions; TD3: Gaussian
action noise), episodes of 1000 steps, written atomically into a local Minari dataset.
:func:`generate_medium_dataset` chains both for a profile and reuses what is already there, and
:func:`submit_medium_dataset` runs it as one task on the grids' executor.

Info convention (what the loaders rely on to relabel rewards exactly): the reset info and each
step's info hold ``qpos`` and ``qvel``, the MuJoCo state at that time (after the step), and
``x_velocity``, the step's ``info["x_velocity"]`` (0.0 in the reset info). Rewards are the plain
env's. So ``infos[t]`` is the state before action t and ``infos[t + 1]`` the state after it.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
import shutil
import time
import uuid
import warnings
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import minari
import numpy as np
from minari.data_collector import EpisodeBuffer
from minari.dataset.minari_dataset import parse_dataset_id
from tqdm import tqdm

from .._io import atomic_write_json
from ..agents.common import torch_threads
from ..budgets import halfcheetah_budget
from ..executors import grid_executor, run_device, run_one
from ..locks import pid_alive
from ..paths import check_profile, datasets_dir, runs_dir
from ..runs import (
    config_hash,
    run_path,
)
from ..validate import check_positive_int
from .behaviour import (
    _ROLLOUT_NOISE,
    _ROLLOUT_RESET,
    BehaviourConfig,
    PolicyFn,
    SamplerFn,
    behaviour_config,
    behaviour_noise,
    derived_seed,
    load_behaviour_agent,
    make_env,
    run_episode,
    train_behaviour,
)
from .datasets import D4RL_REF_SCORES

#: The generated dataset of each profile. Profiles scale only its size (``dataset_transitions`` of
#: :class:`~thesis_rl.budgets.HalfCheetahBudget`); quick and full share one behaviour run.
DATASET_IDS = {
    "smoke": "thesis_rl/halfcheetah/medium-smoke-v0",
    "quick": "thesis_rl/halfcheetah/medium-200k-v1",
    "full": "thesis_rl/halfcheetah/medium-v1",
}

# --- the dataset ---------------------------------------------------------------------------------


def rollout_episodes(
    policy: PolicyFn,
    env_id: str,
    n_transitions: int,
    episode_steps: int = 1000,
    action_noise: float = 0.1,
    seed: int = 0,
    progress: bool = True,
    sampler: SamplerFn | None = None,
) -> list:
    """Episodes of ``policy`` with N(0, action_noise²) action noise (or, with ``sampler``, of actions
    drawn from a stochastic policy; then ``action_noise`` must be 0), ``n_transitions`` in all, as
    Minari ``EpisodeBuffer``s in this module's info convention. Episode e resets with a seed from
    (seed, e) and draws its noise from another; the last episode is cut short (truncated) if
    ``n_transitions`` is not a multiple of the episode length."""
    check_positive_int("n_transitions", n_transitions)
    check_positive_int("episode_steps", episode_steps)
    if not (math.isfinite(action_noise) and action_noise >= 0.0):
        raise ValueError(f"action_noise must be ≥ 0, got {action_noise}")
    env = make_env(env_id, episode_steps)
    if not hasattr(env.unwrapped, "data"):
        env.close()
        raise ValueError(f"{env_id} is not a MuJoCo env: its state (qpos, qvel) cannot be recorded")
    episodes, total = [], 0
    with tqdm(
        total=n_transitions, disable=not progress, desc="rollout", unit="step", mininterval=1.0
    ) as bar:
        while total < n_transitions:
            e = len(episodes)
            reset_seed = derived_seed(seed, _ROLLOUT_RESET, e)
            rng = np.random.default_rng(derived_seed(seed, _ROLLOUT_NOISE, e))
            steps = min(episode_steps, n_transitions - total)
            ep = run_episode(
                env, policy, reset_seed, steps, action_noise, rng, record=True, sampler=sampler
            )
            episodes.append(
                EpisodeBuffer(
                    id=e, seed=reset_seed, observations=ep["observations"],
                    actions=ep["actions"], rewards=ep["rewards"], terminations=ep["terminations"],
                    truncations=ep["truncations"], infos=ep["infos"],
                )
            )  # fmt: skip
            total += ep["steps"]
            bar.update(ep["steps"])
    env.close()
    return episodes


_PARTIAL = ".partial-"


def clean_partial_datasets(root: str | os.PathLike | None = None) -> list[Path]:
    """Remove the temporary folders that interrupted writes left under ``root`` (those whose
    writing process is gone); returns what was removed. Minari never lists them (hidden folders)."""
    root = Path(root or datasets_dir())
    removed = []
    if not root.is_dir():
        return removed
    for path in root.iterdir():
        if not (path.is_dir() and path.name.startswith(_PARTIAL)):
            continue
        try:
            pid = int(path.name[len(_PARTIAL) :].split("-")[0])
        except ValueError:
            continue
        if not pid_alive(pid):
            shutil.rmtree(path, ignore_errors=True)
            removed.append(path)
    return removed


@contextlib.contextmanager
def _minari_root(path: Path) -> Iterator[None]:
    """Point Minari's ``MINARI_DATASETS_PATH`` at ``path`` inside the block."""
    old = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(path)
    try:
        yield
    finally:
        if old is None:
            os.environ.pop("MINARI_DATASETS_PATH", None)
        else:
            os.environ["MINARI_DATASETS_PATH"] = old


def dataset_path(dataset_id: str, root: str | os.PathLike | None = None) -> Path:
    """Where the dataset ``dataset_id`` lives (Minari's layout: ``root/<namespace>/<name>-vN``)."""
    parse_dataset_id(dataset_id)  # a malformed id fails here, with Minari's message
    return Path(root or datasets_dir()) / dataset_id


def load_generated_dataset(dataset_id: str, root: str | os.PathLike | None = None):
    """The complete Minari dataset ``dataset_id`` under ``root`` (default ``datasets/``)."""
    path = dataset_path(dataset_id, root)
    if not (path / "data" / "metadata.json").exists():
        raise FileNotFoundError(
            f"no dataset {dataset_id!r} under {path.parent}: generate it first "
            "(thesis-rl dataset generate)"
        )
    return minari.MinariDataset(path / "data")


def write_minari_dataset(
    dataset_id: str,
    episodes: Iterable,
    env_id: str,
    root: str | os.PathLike | None = None,
    metadata: dict[str, Any] | None = None,
    episode_steps: int | None = None,
    ref_scores: tuple[float, float] | None = None,
    progress: bool = False,
    algorithm: str = "SAC behaviour",
    how: str = "actions sampled from the stochastic policy",
):
    """Write ``episodes`` (Minari ``EpisodeBuffer``s) as the Minari dataset ``dataset_id`` under
    ``root`` (default ``datasets/``) and return it as a ``MinariDataset``.

    Atomic: the dataset is built in a hidden temporary folder under ``root`` and renamed into place,
    so an interrupted write leaves nothing that loads as a dataset (and :func:`clean_partial_datasets`
    removes the remains later). An existing dataset of the same id is replaced. ``metadata`` is
    stored in Minari's metadata under the key ``thesis_rl``; ``episode_steps`` sets the time limit of
    the stored env spec; ``ref_scores``: (random, expert) returns for Minari's normalised score;
    ``algorithm`` and ``how`` describe the behaviour policy in Minari's own fields.
    """
    final = dataset_path(dataset_id, root)
    root = Path(root or datasets_dir())
    root.mkdir(parents=True, exist_ok=True)
    clean_partial_datasets(root)
    kwargs = {} if episode_steps is None else {"max_episode_steps": episode_steps}
    spec = gym.make(env_id, **kwargs).spec
    tmp = root / f"{_PARTIAL}{os.getpid()}-{uuid.uuid4().hex[:8]}"
    total = len(episodes) if isinstance(episodes, Sequence) else None
    episodes = tqdm(episodes, total=total, disable=not progress, desc="write", unit="episode")
    refs = {}
    if ref_scores is not None:
        refs = {"ref_min_score": float(ref_scores[0]), "ref_max_score": float(ref_scores[1])}
    try:
        with _minari_root(tmp), warnings.catch_warnings():
            # no permalink, author or e-mail is recorded: this project's datasets are local caches
            warnings.filterwarnings("ignore", message=r"`(code_permalink|author|author_email)`")
            built = minari.create_dataset_from_buffers(
                dataset_id, episodes, env=spec, eval_env=spec, algorithm_name=algorithm,
                description=f"thesis_rl: a {algorithm} policy rolled out ({how}); infos hold qpos, "
                "qvel (MuJoCo state after each step) and x_velocity",
                **refs,
            )  # fmt: skip
            built.storage.update_metadata({"thesis_rl": dict(metadata or {})})
        staged = tmp / dataset_id
        # Minari marks each namespace level with a metadata file; give the final tree the same.
        level = Path(dataset_id).parent
        while str(level) != ".":
            marker = root / level / "namespace_metadata.json"
            if not marker.exists():
                atomic_write_json(marker, {})
            level = level.parent
        if final.exists():  # replace: move the old one aside first (a rename cannot overwrite)
            os.rename(final, tmp / "replaced")
        os.rename(staged, final)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return minari.MinariDataset(final / "data")


def _noise_setting(config: BehaviourConfig, action_noise: float | None) -> float | str:
    """How the dataset's actions were drawn, as recorded in its settings: "sampled" (SAC's policy)
    or the std of the Gaussian noise on μ(x)."""
    if action_noise is not None:
        if not (math.isfinite(action_noise) and action_noise >= 0.0):
            raise ValueError(f"action_noise must be ≥ 0, got {action_noise}")
        return float(action_noise)
    return "sampled" if config.learner == "sac" else float(config.behaviour_noise)


def dataset_id(profile: str, seed: int = 0, device: str = "cpu") -> str:
    """The id of a profile's generated dataset; seeds other than 0 get their own ``-seedN`` name,
    and a behaviour run on another device than the CPU its own ``-cuda`` name."""
    base = DATASET_IDS[check_profile(profile)]
    tags = ([f"seed{seed}"] if seed != 0 else []) + ([] if device == "cpu" else [device])
    if not tags:
        return base
    head, version = base.rsplit("-v", 1)
    return "-".join([head, *tags]).replace(":", "") + f"-v{version}"


def generate_medium_dataset(
    profile: str = "quick",
    seed: int = 0,
    root: str | os.PathLike | None = None,
    progress: bool = True,
    runs_root: str | os.PathLike | None = None,
    action_noise: float | None = None,
    num_threads: int | None = 2,
    device: str | None = None,
):
    """The profile's "medium" HalfCheetah dataset as a ``MinariDataset``: a complete stored one whose
    settings match is reused; else the behaviour run is trained (or reused) and rolled out.

    ``root``: where datasets live (default ``datasets/``); ``runs_root``: where runs live (default
    ``runs/``); ``action_noise``: None = the behaviour policy's own (SAC: sampled actions; TD3:
    its ``behaviour_noise``), a number = Gaussian noise of that std on the noise-free policy instead;
    ``num_threads``: torch's threads for training and rollout (2: the behaviour run is the only job
    while it trains, and SAC's updates run about 1.3 times faster on two threads than on one);
    ``device``: the behaviour run's (default ``$THESIS_RL_DEVICE``, else the CPU; another device
    makes a run and a dataset of its own). The dataset's metadata (key ``thesis_rl``) records the
    settings, the behaviour run (folder, hash, final evaluation, steps) and the rollout's wall time.
    """
    if not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    config = dataclasses.replace(behaviour_config(profile, seed), device=run_device(device))
    did = dataset_id(profile, seed, config.device)
    run_dir = run_path(config.kind, config.run_key(), runs_root)
    settings = {
        "env_id": config.env_id,
        "seed": seed,
        "n_transitions": halfcheetah_budget(profile).dataset_transitions,
        "episode_steps": config.episode_steps,
        "action_noise": _noise_setting(config, action_noise),
        "behaviour_run": run_dir.name,
    }
    with contextlib.suppress(FileNotFoundError):
        existing = load_generated_dataset(did, root)
        if existing.storage.metadata.get("thesis_rl", {}).get("settings") == settings:
            return existing
        warnings.warn(
            f"dataset {did} under {dataset_path(did, root).parent} was made with other settings; "
            "it is regenerated",
            stacklevel=2,
        )
    run = train_behaviour(config, runs_root, progress=progress, num_threads=num_threads)
    summary = run.summary()
    agent = load_behaviour_agent(run)
    start = time.perf_counter()
    how = behaviour_noise(config, agent) if action_noise is None else {"action_noise": action_noise}
    with torch_threads(num_threads):
        episodes = rollout_episodes(
            agent.act, config.env_id, settings["n_transitions"], config.episode_steps,
            how.get("action_noise", 0.0), seed, progress=progress, sampler=how.get("sampler"),
        )  # fmt: skip
    seconds = time.perf_counter() - start
    metadata = {
        "profile": profile,
        "settings": settings,
        "behaviour": {
            "run": run.path.name,
            "hash": config_hash(config.run_key()),
            "learner": config.learner,
            "final_eval_return": summary["final_behaviour"]["behaviour_mean"],
            "final_noise_free_return": summary["final_eval"]["eval_mean"],
            "steps": summary["steps"],
            "reached_target": summary["reached_target"],
            "target_return": config.target_return,
            "train_seconds": summary["train_seconds"],
            "num_threads": num_threads,
        },
        "rollout_seconds": seconds,
    }
    return write_minari_dataset(
        did, episodes, config.env_id, root, metadata, episode_steps=config.episode_steps,
        ref_scores=D4RL_REF_SCORES["halfcheetah"], progress=progress,
        algorithm=f"{config.learner.upper()} behaviour",
        how="actions sampled from the stochastic policy" if "sampler" in how
        else f"Gaussian action noise of std {how['action_noise']:g}",
    )  # fmt: skip


def _generate_task(args: tuple) -> str:
    profile, seed, root, runs_root, action_noise, progress, device = args
    made = generate_medium_dataset(
        profile, seed, root, progress, runs_root, action_noise, device=device
    )
    return made.id


def submit_medium_dataset(
    profile: str = "quick",
    seed: int = 0,
    root: str | os.PathLike | None = None,
    progress: bool = True,
    runs_root: str | os.PathLike | None = None,
    action_noise: float | None = None,
    executor: str | None = None,
    device: str | None = None,
    **options,
) -> str:
    """:func:`generate_medium_dataset` as one task of :func:`thesis_rl.executors.run_one` on
    ``executor`` (default ``$THESIS_RL_EXECUTOR``, else in this process), holding the behaviour
    run's lock; returns the dataset's id. ``device``: the behaviour run's (default
    ``$THESIS_RL_DEVICE``, else the CPU). Remote workers must see both folders."""
    ex, device = grid_executor(executor, device=device, **options)
    folders = (Path(root or datasets_dir()).absolute(), Path(runs_root or runs_dir()).absolute())
    config = dataclasses.replace(behaviour_config(profile, seed), device=device)
    lock = run_path(config.kind, config.run_key(), folders[1])
    task = (profile, seed, str(folders[0]), str(folders[1]), action_noise,
            progress and ex.name == "local", device)  # fmt: skip
    return run_one(_generate_task, task, ex, "dataset", lock=lock, shared=folders)
