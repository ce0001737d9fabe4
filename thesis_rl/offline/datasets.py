"""Offline datasets: D4RL files, Minari datasets and the data generated here, loaded as one form.

Every loader returns an :class:`~thesis_rl.offline_data.OfflineDataset` (the core's flat table of
transitions), validated: arrays of the right shapes, finite, float32.

* :func:`load_d4rl` reads a D4RL HDF5 file, :func:`load_minari` a locally installed Minari dataset
  (the project's own generated data lives in ``paths.datasets_dir()`` in Minari's layout), and
  :func:`load_dataset` picks one of the two from its argument.
* :func:`dataset_report` summarises a dataset as D4RL reports them (returns, normalised score), with
  the share of speeding and of fined steps.

The thesis's stochastic reward on a dataset (relabelling) is beside the fined tasks, in
:mod:`thesis_rl.envs.relabel`.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import gymnasium
import h5py
import numpy as np
from minari import MinariDataset

from ..envs.relabel import resimulate
from ..offline_data import DatasetError, OfflineDataset
from ..paths import datasets_dir

# --------------------------------------------------------------------------------------------------
# References and remedies
# --------------------------------------------------------------------------------------------------

# D4RL's normalisation references (d4rl/infos.py): the return of a random and of an expert policy
# over a 1000-step episode.
D4RL_REF_SCORES = {
    "halfcheetah": (-280.178953, 12135.0),
    "walker2d": (1.629008, 4592.3),
    "hopper": (-20.272305, 3234.3),
}
# The gymnasium env each body is re-simulated in.
ENV_IDS = {"halfcheetah": "HalfCheetah-v5", "walker2d": "Walker2d-v5", "hopper": "Hopper-v5"}

D4RL_KEYS = ("observations", "actions", "rewards", "terminals")
D4RL_LAYOUT = (
    "a D4RL file holds the datasets observations (N, obs_dim), actions (N, act_dim), rewards (N,) "
    "and terminals (N,), optionally timeouts (N,), next_observations (N, obs_dim) and infos/qpos, "
    "infos/qvel (N, nq), (N, nv)"
)
GENERATE_HINT = (
    "or run `thesis-rl dataset generate` to make the project's own medium dataset "
    "(thesis_rl/halfcheetah/medium-v0 in datasets/)"
)


def normalized_score(mean_return: float, env_name: str) -> float:
    """D4RL's normalised score 100·(R − R_random)/(R_expert − R_random) (Fu et al. 2020)."""
    if env_name not in D4RL_REF_SCORES:
        raise ValueError(
            f"no D4RL reference scores for {env_name!r}: use one of {', '.join(D4RL_REF_SCORES)}"
        )
    random, expert = D4RL_REF_SCORES[env_name]
    return 100.0 * (float(mean_return) - random) / (expert - random)


def infer_env_name(metadata: dict[str, Any]) -> str | None:
    """``halfcheetah``, ``walker2d`` or ``hopper`` from a dataset's env id or name, else None."""
    for key in ("env_id", "dataset_id", "name", "path"):
        text = "".join(c for c in str(metadata.get(key) or "").lower() if c.isalnum())
        for env_name, marker in (
            ("halfcheetah", "cheetah"),
            ("walker2d", "walker"),
            ("hopper", "hopper"),
        ):
            if marker in text:
                return env_name
    return None


def _env_dims(env_id: str) -> tuple[int, int, int | None]:
    """(obs_dim, act_dim, time limit) of a registered gymnasium env."""
    try:
        spec = gymnasium.spec(env_id)
    except gymnasium.error.Error as e:
        raise DatasetError(f"unknown env id {env_id!r} ({e}); use e.g. 'HalfCheetah-v5'") from e
    env = gymnasium.make(env_id)
    try:
        dims = int(np.prod(env.observation_space.shape)), int(np.prod(env.action_space.shape))
    finally:
        env.close()
    return dims[0], dims[1], spec.max_episode_steps


def state_matches_observations(
    observations: np.ndarray, qpos: np.ndarray, qvel: np.ndarray
) -> bool | None:
    """Whether (qpos, qvel) is the MuJoCo state each observation shows: obs = [qpos (without the
    x position, as gymnasium's locomotion envs), qvel (perhaps clipped to ±10, as Walker2d and
    Hopper)]; None when the sizes fit neither layout."""
    obs = np.asarray(observations, dtype=np.float64)
    qpos, qvel = np.asarray(qpos, dtype=np.float64), np.asarray(qvel, dtype=np.float64)
    if qpos.ndim != 2 or qvel.ndim != 2 or len(qpos) != len(obs) or len(qvel) != len(obs):
        return None
    nq, nv = qpos.shape[1], qvel.shape[1]
    if obs.shape[1] not in (nq - 1 + nv, nq + nv):
        return None
    pos = qpos[:, 1:] if obs.shape[1] == nq - 1 + nv else qpos
    k = pos.shape[1]

    def close(a: np.ndarray, b: np.ndarray) -> bool:
        return bool(np.allclose(a, b, rtol=1e-4, atol=1e-4))  # float32 observations of the state

    velocity_ok = close(obs[:, k:], qvel) or close(obs[:, k:], np.clip(qvel, -10.0, 10.0))
    return close(obs[:, :k], pos) and velocity_ok


def _finalise(dataset: OfflineDataset, env_id: str | None) -> OfflineDataset:
    """float32, validated, and checked against ``env_id``'s observation and action sizes if given.

    A stored MuJoCo state (extras qpos, qvel) that does not match the observations is dropped, so
    that nothing re-simulates from it: some D4RL files hold wrong ``infos/qpos`` (D4RL issues 84 and
    100); ``metadata["dropped_extras"]`` says so.
    """
    extras = dataset.extras
    if "qpos" in extras and "qvel" in extras:
        if (
            state_matches_observations(dataset.observations, extras["qpos"], extras["qvel"])
            is False
        ):
            extras = {k: v for k, v in extras.items() if k not in ("qpos", "qvel")}
            note = (
                "qpos, qvel: they do not match the observations, so nothing re-simulates from them"
            )
            dataset = dataset.replace(
                extras=extras, metadata={**dataset.metadata, "dropped_extras": note}
            )
    dataset = dataset.to_float32()
    if env_id is None:
        return dataset.validate()
    obs_dim, act_dim, _ = _env_dims(env_id)
    return dataset.validate(obs_dim=obs_dim, act_dim=act_dim)


# --------------------------------------------------------------------------------------------------
# D4RL HDF5 files
# --------------------------------------------------------------------------------------------------


def _resolve_file(path: str | os.PathLike) -> Path:
    """``path`` itself, or for a relative path missing here, the same path under ``datasets_dir()``."""
    file = Path(path).expanduser()
    if file.is_file():
        return file
    if not file.is_absolute() and (datasets_dir() / file).is_file():
        return datasets_dir() / file
    raise DatasetError(
        f"D4RL file {str(path)!r} not found (looked here and in {datasets_dir()}). Download the "
        "file where the internet is reachable, e.g. "
        "http://rail.eecs.berkeley.edu/datasets/offline_rl/gym_mujoco/halfcheetah_medium.hdf5 "
        "(halfcheetah-medium-v0; d4rl's get_dataset keeps it in ~/.d4rl/datasets), put it in "
        f"datasets/ (or $THESIS_RL_DATASETS) and pass its path; {GENERATE_HINT}"
    )


def _column(array: np.ndarray, name: str, file: Path) -> np.ndarray:
    """A per-step column (N,) from an (N,) or (N, 1) dataset."""
    if array.ndim == 2 and array.shape[1] == 1:
        array = array[:, 0]
    if array.ndim != 1:
        raise DatasetError(f"{file}: {name} has shape {array.shape}, expected (N,); {D4RL_LAYOUT}")
    return array


def _read_d4rl(file: Path) -> dict[str, Any]:
    """The raw arrays of a D4RL file; h5py's errors come back as DatasetError naming the file."""
    try:
        with h5py.File(file, "r") as f:
            missing = [k for k in D4RL_KEYS if not isinstance(f.get(k), h5py.Dataset)]
            if missing:
                raise DatasetError(f"{file} lacks {', '.join(missing)}: {D4RL_LAYOUT}")
            raw: dict[str, Any] = {k: f[k][()] for k in D4RL_KEYS}
            for k in ("timeouts", "next_observations"):
                raw[k] = f[k][()] if isinstance(f.get(k), h5py.Dataset) else None
            infos = {}
            if isinstance(f.get("infos"), h5py.Group):
                for name, item in f["infos"].items():
                    if isinstance(item, h5py.Dataset) and item.ndim >= 1:
                        if np.issubdtype(item.dtype, np.number) or item.dtype == bool:
                            infos[name] = item[()]
            raw["infos"] = infos
    except DatasetError:
        raise
    except (OSError, KeyError, ValueError, TypeError, RuntimeError) as e:
        raise DatasetError(
            f"cannot read {file} as a D4RL HDF5 file ({type(e).__name__}: {e}); it is corrupt or "
            "incomplete: download it again"
        ) from e
    return raw


def load_d4rl(
    path: str | os.PathLike, env_id: str | None = None, max_episode_steps: int | None = None
) -> OfflineDataset:
    """A D4RL HDF5 file as transitions that never cross an episode boundary (Fu et al. 2020).

    Row i of the file holds o_i, a_i, r_i and terminals_i; an episode ends at a terminal or a time
    limit. The time-limit ends are ``timeouts`` where the file has them; in older files without
    them they are where ``next_observations`` (if present) stops matching the next row, else
    every ``max_episode_steps`` steps of an episode (default: ``env_id``'s time limit, else 1000, as
    D4RL's ``qlearning_dataset``); an episode longer than that is an error (missing ends). Without ``next_observations`` the next observation is the next row,
    so the step at a time limit and the file's last step have none and are dropped; a terminal step
    is kept (its signal matters) with its own observation as a placeholder next observation, never
    bootstrapped from as done = 1. ``infos/qpos`` and ``infos/qvel`` (the state before each step)
    and other numeric ``infos/*`` become ``extras`` (qpos and qvel only if they match the
    observations: some D4RL files hold wrong ones). ``env_id`` (e.g. "HalfCheetah-v5") checks the
    observation and action sizes. A relative path missing here is looked up in ``datasets_dir()``.
    """
    file = _resolve_file(path)
    raw = _read_d4rl(file)
    obs = raw["observations"]
    if obs.ndim != 2:
        raise DatasetError(f"{file}: observations has shape {obs.shape}; {D4RL_LAYOUT}")
    n = len(obs)
    rewards = _column(raw["rewards"], "rewards", file)
    terminals = _column(raw["terminals"], "terminals", file).astype(bool)
    timeouts = raw["timeouts"]
    timeouts = None if timeouts is None else _column(timeouts, "timeouts", file).astype(bool)
    next_obs = raw["next_observations"]
    lengths = {"actions": len(raw["actions"]), "rewards": len(rewards), "terminals": len(terminals)}
    if timeouts is not None:
        lengths["timeouts"] = len(timeouts)
    if next_obs is not None:
        lengths["next_observations"] = len(next_obs)
    lengths.update({f"infos/{k}": len(v) for k, v in raw["infos"].items()})
    wrong = {k: m for k, m in lengths.items() if m != n}
    if wrong:
        raise DatasetError(f"{file}: observations has {n} rows but {wrong}; {D4RL_LAYOUT}")
    if n == 0:
        raise DatasetError(f"{file} holds no steps")
    if next_obs is not None and next_obs.shape != obs.shape:
        raise DatasetError(
            f"{file}: next_observations has shape {next_obs.shape} but observations {obs.shape}"
        )
    if max_episode_steps is None:
        max_episode_steps = (_env_dims(env_id)[2] if env_id else None) or 1000
    if int(max_episode_steps) < 1:
        raise ValueError(f"max_episode_steps must be a positive integer, got {max_episode_steps!r}")
    max_episode_steps = int(max_episode_steps)

    # Where each episode ends by its time limit.
    if timeouts is not None:
        limit_ends, ends_from = timeouts & ~terminals, "timeouts"
    elif next_obs is not None:
        limit_ends = np.zeros(n, dtype=bool)
        limit_ends[:-1] = (next_obs[:-1] != obs[1:]).any(axis=1) & ~terminals[:-1]
        ends_from = "next_observations"
    else:
        limit_ends = np.zeros(n, dtype=bool)
        step = 0
        for i in range(n):
            if terminals[i] or step == max_episode_steps - 1:
                limit_ends[i] = not terminals[i]
                step = 0
            else:
                step += 1
        ends_from = f"every {max_episode_steps} steps"
    ends = terminals | limit_ends
    last_complete = bool(ends[-1])
    ends[-1] = True
    episode = np.concatenate([[0], np.cumsum(ends[:-1])])  # (n,)
    longest = int(np.bincount(episode).max())
    if longest > max_episode_steps:
        raise DatasetError(
            f"{file}: an episode runs {longest} steps by the file's {ends_from}, longer than the "
            f"time limit of {max_episode_steps}: the file misses episode ends, and transitions would "
            "cross from one episode into the next. Pass max_episode_steps=... if the data's time "
            "limit is longer"
        )
    if not last_complete and ends_from == "next_observations":
        last_complete = bool((episode == episode[-1]).sum() >= max_episode_steps)

    if next_obs is None:
        next_obs = np.empty_like(obs)
        next_obs[:-1] = obs[1:]
        next_obs[terminals] = obs[terminals]  # placeholder: a terminal transition never bootstraps
        keep = ~limit_ends
        keep[-1] = terminals[-1]
    else:
        keep = np.ones(n, dtype=bool)
    _, episode_ids = np.unique(episode[keep], return_inverse=True)
    extras = {k: v[keep] for k, v in raw["infos"].items()}
    n_episodes = int(episode_ids.max()) + 1 if keep.any() else 0
    partial = (
        []
        if last_complete or not keep.any() or episode[keep][-1] != episode[-1]
        else [n_episodes - 1]
    )
    dataset = OfflineDataset(
        observations=obs[keep],
        actions=raw["actions"][keep],
        rewards=rewards[keep],
        next_observations=next_obs[keep],
        terminals=terminals[keep],
        episode_ids=episode_ids.reshape(-1),
        extras=extras,
        metadata={
            "source": "d4rl",
            "name": file.stem,
            "path": str(file),
            "env_id": env_id,
            "episode_ends": ends_from,
            "next_observations_in_file": raw["next_observations"] is not None,
            "dropped_steps": int(n - keep.sum()),
            "partial_episodes": partial,
        },
    )
    return _finalise(dataset, env_id)


# --------------------------------------------------------------------------------------------------
# Minari datasets
# --------------------------------------------------------------------------------------------------


def minari_root() -> Path:
    """Minari's own folder of installed datasets: ``$MINARI_DATASETS_PATH`` or ``~/.minari/datasets``."""
    env = os.environ.get("MINARI_DATASETS_PATH")
    return Path(env).expanduser() if env else Path.home() / ".minari" / "datasets"


def _minari_folder(dataset_id: str, root: str | os.PathLike | None) -> Path:
    """The folder ``<root>/<dataset_id>`` of the first root that holds the dataset."""
    if not isinstance(dataset_id, str) or not dataset_id.strip() or ".." in Path(dataset_id).parts:
        raise DatasetError(
            f"a Minari dataset id looks like 'namespace/name-v0', got {dataset_id!r}"
        )
    roots = [Path(root).expanduser()] if root is not None else [datasets_dir(), minari_root()]
    for folder in (r / dataset_id for r in roots):
        if folder.exists():
            return folder
    where = " or ".join(str(r) for r in roots)
    raise DatasetError(
        f"Minari dataset {dataset_id!r} is not installed (looked in {where}). Install it where "
        f"the internet is reachable with `minari download {dataset_id}` and copy its folder to "
        f"{minari_root()} (or set MINARI_DATASETS_PATH, or pass root=...); {GENERATE_HINT}"
    )


def _read_minari(data: Path) -> tuple[list[Any], dict[str, Any], str | None]:
    """The episodes, raw metadata and env id of a Minari data folder; incomplete ones are errors."""
    incomplete = (
        f"{data} is not a complete Minari dataset: %s. Delete its folder and install or generate "
        "it again"
    )
    try:
        meta = json.loads((data / "metadata.json").read_text(encoding="utf-8"))
    except FileNotFoundError as e:
        raise DatasetError(incomplete % "metadata.json is missing") from e
    except (OSError, ValueError) as e:
        raise DatasetError(incomplete % f"metadata.json is unreadable ({e})") from e
    data_format = meta.get("data_format", "hdf5")
    if data_format == "hdf5" and not (data / "main_data.hdf5").is_file():
        raise DatasetError(incomplete % "its data file main_data.hdf5 is missing")
    os.environ.setdefault("HF_HUB_OFFLINE", "1")  # a local read: never reach for a hub
    try:
        minari_dataset = MinariDataset(data)
        episodes = list(minari_dataset.iterate_episodes())
        env_spec = minari_dataset.env_spec
    except ImportError as e:
        raise DatasetError(
            f"{data} is stored as {data_format!r}, which needs a package not installed here ({e}); "
            "convert it to hdf5 or install Minari's extras for that format"
        ) from e
    except (OSError, KeyError, ValueError, TypeError, AssertionError, RuntimeError) as e:
        raise DatasetError(incomplete % f"reading it failed ({type(e).__name__}: {e})") from e
    steps = sum(len(ep.rewards) for ep in episodes)
    if len(episodes) != meta.get("total_episodes") or steps != meta.get("total_steps"):
        raise DatasetError(
            incomplete
            % (
                f"its metadata promises {meta.get('total_episodes')} episodes and "
                f"{meta.get('total_steps')} steps, its data file holds {len(episodes)} and {steps}"
            )
        )
    return episodes, meta, (env_spec.id if env_spec is not None else None)


def load_minari(
    dataset_id: str, root: str | os.PathLike | None = None, env_id: str | None = None
) -> OfflineDataset:
    """A locally installed Minari dataset as transitions; nothing is ever downloaded (the folder is
    read directly, with ``HF_HUB_OFFLINE`` set).

    The dataset is looked up as ``<root>/<dataset_id>/data`` in ``root`` if given, else in
    ``paths.datasets_dir()`` (the project's generated data) and then Minari's own folder
    (:func:`minari_root`). Each episode's T + 1 observations give T transitions; ``terminals`` are
    Minari's ``terminations`` (a truncated episode ends non-terminal, with its true last observation).
    Infos holding ``qpos``, ``qvel`` and ``x_velocity`` in the reset info and each step's info (the
    state after that step; x_velocity 0 at reset), as the datasets generated here do, give extras
    ``qpos``, ``qvel`` = infos[t] (the state before step t) and ``x_velocity`` = infos[t + 1]; a key
    missing from any episode is left out. ``env_id`` checks observation and action sizes.
    """
    folder = _minari_folder(dataset_id, root)
    episodes, meta, spec_id = _read_minari(folder / "data")
    columns: dict[str, list[np.ndarray]] = {
        k: []
        for k in (
            "observations",
            "actions",
            "rewards",
            "next_observations",
            "terminals",
            "episode_ids",
        )
    }
    info_keys = {"qpos": slice(0, -1), "qvel": slice(0, -1), "x_velocity": slice(1, None)}
    extras: dict[str, list[np.ndarray]] = {k: [] for k in info_keys}
    present = set(info_keys)  # the info keys every episode so far has held
    partial = []
    for ep in episodes:
        observations = ep.observations
        steps = len(ep.rewards)
        if not isinstance(observations, np.ndarray) or observations.ndim != 2:
            raise DatasetError(
                f"{folder}: episode {ep.id} has observations of type {type(observations).__name__}; "
                "only flat Box observations load as transitions"
            )
        if steps == 0:
            continue
        if len(observations) != steps + 1:
            raise DatasetError(
                f"{folder}: episode {ep.id} has {len(observations)} observations for {steps} steps, "
                "expected steps + 1"
            )
        index = len(columns["rewards"])
        columns["observations"].append(observations[:-1])
        columns["next_observations"].append(observations[1:])
        columns["actions"].append(np.asarray(ep.actions).reshape(steps, -1))
        columns["rewards"].append(np.asarray(ep.rewards).reshape(steps))
        columns["terminals"].append(np.asarray(ep.terminations).reshape(steps))
        columns["episode_ids"].append(np.full(steps, index, dtype=np.int64))
        if not (ep.terminations[-1] or ep.truncations[-1]):
            partial.append(index)
        infos = ep.infos or {}
        for key, rows in info_keys.items():
            value = infos.get(key)
            if isinstance(value, np.ndarray) and len(value) == steps + 1:
                extras[key].append(value[rows])
            else:
                present.discard(key)  # absent from this episode: left out altogether
    if not columns["rewards"]:
        raise DatasetError(f"{folder} holds no steps")
    summary = {
        k: meta[k]
        for k in ("algorithm_name", "description", "ref_min_score", "ref_max_score", "author")
        if k in meta
    }
    custom = {
        k: v
        for k, v in meta.items()
        if k not in summary
        and k not in ("observation_space", "action_space", "env_spec", "eval_env_spec")
    }
    dataset = OfflineDataset(
        **{k: np.concatenate(v) for k, v in columns.items()},
        extras={k: np.concatenate(extras[k]) for k in sorted(present)},
        metadata={
            "source": "minari",
            "name": dataset_id,
            "dataset_id": dataset_id,
            "path": str(folder),
            "env_id": spec_id,
            "partial_episodes": partial,
            **summary,
            "minari": custom,
        },
    )
    return _finalise(dataset, env_id)


def load_dataset(source: str | os.PathLike, **kwargs: Any) -> OfflineDataset:
    """One entry point: a path ending in ``.hdf5``/``.h5`` loads as D4RL (:func:`load_d4rl`), anything
    else as a Minari dataset id (:func:`load_minari`); ``kwargs`` go to that loader."""
    if str(source).lower().endswith((".hdf5", ".h5")):
        return load_d4rl(source, **kwargs)
    return load_minari(str(source), **kwargs)


def dataset_report(
    dataset: OfflineDataset,
    env_name: str | None = None,
    speed_limit: float = 4.0,
    progress: bool = False,
) -> dict[str, Any]:
    """A dataset summarised as D4RL reports them (Fu et al. 2020), with its speeding and fines.

    ``mean_return`` averages the returns of complete episodes only (``metadata["partial_episodes"]``,
    the one a file's end cuts short, are left out; ``complete_episodes`` says how many count); a
    D4RL timeout step dropped for lack of a next observation is missing from its episode's return.
    ``normalized_score`` = 100·(R − random)/(expert − random) with D4RL's references for ``env_name``
    (inferred from the metadata when None; None when unknown). ``speeding_share`` is the share of
    transitions with forward velocity above ``speed_limit``, from ``extras["x_velocity"]`` or by
    re-simulation (None when neither is possible); ``fined_share`` and ``fined_share_of_speeding``
    appear for relabelled datasets.
    """
    dataset.validate()
    returns = dataset.episode_returns()
    lengths = dataset.episode_lengths()
    partial = set(int(e) for e in dataset.metadata.get("partial_episodes", []))
    complete = np.array([e not in partial for e in range(len(returns))], dtype=bool)
    env_name = env_name or infer_env_name(dataset.metadata)
    mean_return = float(returns[complete].mean()) if complete.any() else None
    report: dict[str, Any] = {
        "name": dataset.metadata.get("name"),
        "env_name": env_name,
        "transitions": len(dataset),
        "episodes": dataset.n_episodes,
        "complete_episodes": int(complete.sum()),
        "mean_episode_length": float(lengths.mean()),
        "terminal_transitions": int(dataset.terminals.sum()),
        "mean_return": mean_return,
        "std_return": float(returns[complete].std()) if complete.any() else None,
        "normalized_score": (
            normalized_score(mean_return, env_name)
            if mean_return is not None and env_name in D4RL_REF_SCORES
            else None
        ),
    }
    x_velocity, speed_from = None, None
    if "x_velocity" in dataset.extras:
        x_velocity, speed_from = (
            np.asarray(dataset.extras["x_velocity"], dtype=np.float64),
            "x_velocity",
        )
    else:
        env_id = dataset.metadata.get("env_id") or ENV_IDS.get(env_name or "")
        if env_id:
            try:
                sim = resimulate(dataset, env_id, progress=progress)
                x_velocity, speed_from = sim["x_velocity"], f"re-simulated in {env_id}"
            except DatasetError:
                pass  # nothing to re-simulate from: the share stays unknown
    report["speed_limit"] = float(speed_limit)
    report["speeding_share"] = (
        float((x_velocity > speed_limit).mean()) if x_velocity is not None else None
    )
    report["speeding_from"] = speed_from
    if "fined" in dataset.extras:
        fined = np.asarray(dataset.extras["fined"], dtype=bool)
        speeding = np.asarray(dataset.extras.get("speeding", fined), dtype=bool)
        report["fined_share"] = float(fined.mean())
        report["fined_share_of_speeding"] = (
            float(fined[speeding].mean()) if speeding.any() else None
        )
        report["relabel"] = dataset.metadata.get("relabel")
    return report
