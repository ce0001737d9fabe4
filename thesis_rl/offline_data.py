"""A fixed dataset of transitions, the form every offline learner reads, and its uniform sampler.

An :class:`OfflineDataset` is a flat table of N transitions (s, a, r, s', d) that never cross an
episode boundary, with the episode each transition belongs to and optional per-transition extras.
The offline wing loads and writes datasets in this form (:mod:`thesis_rl.offline.datasets`) and
trains on them through a :class:`DatasetSampler`; the chapters' one-state example
(:mod:`thesis_rl.toys.extrapolation`) builds a small one by hand.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from .draws import integers
from .replay import Batch


class DatasetError(ValueError):
    """A dataset is missing, malformed or does not fit the environment; the message says the remedy."""


@dataclass(frozen=True)
class OfflineDataset:
    """N transitions as arrays (leading dimension N), ordered by episode.

    ``terminals[i] = 1`` when transition i ends in a true terminal state (no bootstrapping); the end
    of a truncated episode (a time limit) is not terminal. ``episode_ids[i]`` numbers the episodes
    0, 1, …; the transitions of one episode are consecutive. ``extras`` holds optional arrays with
    leading dimension N, for example ``x_velocity`` (the forward speed of each step, from
    ``info["x_velocity"]``), ``qpos`` and ``qvel`` (the MuJoCo state before the step).
    ``metadata``: where the data came from (name, env id, source, generation settings).
    """

    observations: np.ndarray  # (N, obs_dim)
    actions: np.ndarray  # (N, act_dim)
    rewards: np.ndarray  # (N,)
    next_observations: np.ndarray  # (N, obs_dim)
    terminals: np.ndarray  # (N,)
    episode_ids: np.ndarray  # (N,)
    extras: dict[str, np.ndarray] = field(default_factory=dict)
    metadata: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.observations.shape[0])

    @property
    def obs_dim(self) -> int:
        """Size of an observation."""
        return int(self.observations.shape[1])

    @property
    def act_dim(self) -> int:
        """Size of an action."""
        return int(self.actions.shape[1])

    @property
    def n_episodes(self) -> int:
        """Number of (possibly partial) episodes the transitions come from."""
        return int(len(np.unique(self.episode_ids))) if len(self) else 0

    def replace(self, **changes: Any) -> OfflineDataset:
        """A copy with some fields replaced (e.g. relabelled ``rewards``)."""
        return dataclasses.replace(self, **changes)

    def validate(self, obs_dim: int | None = None, act_dim: int | None = None) -> OfflineDataset:
        """Check shapes, lengths, finite values and episode numbering; raise :class:`DatasetError`
        naming the first problem found, else return the dataset itself."""
        label = self.metadata.get("name") or self.metadata.get("dataset_id") or "dataset"
        columns = {
            "observations": (self.observations, 2),
            "actions": (self.actions, 2),
            "rewards": (self.rewards, 1),
            "next_observations": (self.next_observations, 2),
            "terminals": (self.terminals, 1),
            "episode_ids": (self.episode_ids, 1),
        }
        for name, (array, ndim) in columns.items():
            if not isinstance(array, np.ndarray):
                raise DatasetError(
                    f"{label}: {name} is a {type(array).__name__}, not a numpy array"
                )
            if array.ndim != ndim:
                want = "(N,)" if ndim == 1 else "(N, dim)"
                raise DatasetError(f"{label}: {name} has shape {array.shape}, expected {want}")
            if not (np.issubdtype(array.dtype, np.number) or array.dtype == bool):
                raise DatasetError(f"{label}: {name} has non-numeric dtype {array.dtype}")
        n = len(self.observations)
        for name, (array, _) in columns.items():
            if len(array) != n:
                raise DatasetError(
                    f"{label}: {name} has {len(array)} rows but observations has {n}; "
                    "every array needs one row per transition"
                )
        for name, array in self.extras.items():
            if not isinstance(array, np.ndarray) or array.ndim < 1 or len(array) != n:
                shape = getattr(array, "shape", type(array).__name__)
                raise DatasetError(
                    f"{label}: extras[{name!r}] has shape {shape}, expected a leading dimension of {n}"
                )
        if n == 0:
            raise DatasetError(f"{label}: holds no transitions")
        if self.next_observations.shape != self.observations.shape:
            raise DatasetError(
                f"{label}: next_observations has shape {self.next_observations.shape} but "
                f"observations has {self.observations.shape}"
            )
        for what, want, have in (
            ("observation", obs_dim, self.obs_dim),
            ("action", act_dim, self.act_dim),
        ):
            if want is not None and int(want) != have:
                raise DatasetError(
                    f"{label}: {what}s have {have} dimensions but the environment's have {want}; "
                    "is this dataset from another environment?"
                )
        finite = {name: array for name, (array, _) in columns.items() if name != "episode_ids"}
        finite.update({f"extras[{k!r}]": v for k, v in self.extras.items()})
        for name, array in finite.items():
            if np.issubdtype(array.dtype, np.inexact):
                bad = ~np.isfinite(array)
                if bad.any():
                    rows = np.flatnonzero(bad.reshape(n, -1).any(axis=1))
                    raise DatasetError(
                        f"{label}: {name} has {int(bad.sum())} non-finite values (NaN or inf), "
                        f"first at row {int(rows[0])}; clean or regenerate the data"
                    )
        if not np.isin(self.terminals, (0, 1)).all():
            raise DatasetError(f"{label}: terminals must be 0 or 1")
        ids = self.episode_ids
        if not np.issubdtype(ids.dtype, np.integer):
            raise DatasetError(f"{label}: episode_ids has dtype {ids.dtype}, expected integers")
        steps = np.diff(ids)
        if ids[0] != 0 or ((steps != 0) & (steps != 1)).any():
            row = 0 if ids[0] != 0 else int(np.flatnonzero((steps != 0) & (steps != 1))[0]) + 1
            raise DatasetError(
                f"{label}: episode_ids must number episodes 0, 1, 2, ... with each episode's "
                f"transitions consecutive; row {row} has id {int(ids[row])}"
            )
        return self

    def episode_returns(self) -> np.ndarray:
        """The undiscounted return of each episode (E,) float64: the sum of its transitions' rewards."""
        return np.bincount(
            self.episode_ids, weights=self.rewards.astype(np.float64), minlength=self.n_episodes
        )

    def episode_lengths(self) -> np.ndarray:
        """The number of transitions of each episode (E,) int64."""
        return np.bincount(self.episode_ids, minlength=self.n_episodes).astype(np.int64)

    def to_float32(self) -> OfflineDataset:
        """A copy with float32 observations, actions, rewards, next observations and terminals and
        int64 episode ids; extras keep their dtypes (a float64 MuJoCo state re-simulates exactly)."""
        f32 = {
            name: np.asarray(getattr(self, name), dtype=np.float32)
            for name in ("observations", "actions", "rewards", "next_observations", "terminals")
        }
        return self.replace(**f32, episode_ids=np.asarray(self.episode_ids, dtype=np.int64))


class DatasetSampler:
    """Uniform minibatches of a fixed dataset, with its own seeded generator (checkpointed)."""

    def __init__(self, dataset: OfflineDataset, seed: int, device="cpu"):
        def t(a):
            return torch.as_tensor(np.asarray(a, np.float32), device=device)

        self.obs, self.act = t(dataset.observations), t(dataset.actions)
        self.rew, self.next_obs = t(dataset.rewards).reshape(-1), t(dataset.next_observations)
        self.done = t(dataset.terminals).reshape(-1)
        self.size = len(dataset)
        if self.size == 0:
            raise ValueError("cannot sample from an empty dataset")
        self.generator = torch.Generator()  # on the CPU: the same minibatches on any device
        self.generator.manual_seed(seed)

    def sample(self, batch_size: int) -> Batch:
        """A minibatch of ``batch_size`` transitions drawn uniformly with replacement."""
        idx = integers(self.size, (batch_size,), self.generator, self.obs.device)  # (B,)
        return Batch(
            self.obs[idx], self.act[idx], self.rew[idx], self.next_obs[idx], self.done[idx]
        )

    def state_dict(self) -> dict:
        """The generator's state (the data itself is the dataset's)."""
        return {"generator": self.generator.get_state(), "size": self.size}

    def load_state_dict(self, state: dict) -> None:
        """Restore a state saved by :meth:`state_dict`."""
        if state["size"] != self.size:
            raise ValueError(
                f"the checkpoint sampled a dataset of {state['size']} transitions, this one has "
                f"{self.size}: resume with the same dataset"
            )
        self.generator.set_state(state["generator"])
