"""A uniform replay buffer of transitions (obs, act, rew, next_obs, done) for off-policy agents.

Storage is a ring of preallocated float32 numpy arrays; sampling draws indices uniformly with the
buffer's own seeded generator, so a run is reproducible and the buffer's state (contents, write
position and generator) can be checkpointed and restored exactly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch


@dataclass(frozen=True)
class Batch:
    """A minibatch of transitions as tensors: obs (B, obs_dim), act (B, act_dim), rew/done (B,)."""

    obs: torch.Tensor
    act: torch.Tensor
    rew: torch.Tensor
    next_obs: torch.Tensor
    done: torch.Tensor

    def __len__(self) -> int:
        return self.obs.shape[0]

    def to(self, device: torch.device | str) -> Batch:
        """The same batch on ``device``."""
        return Batch(
            *(t.to(device) for t in (self.obs, self.act, self.rew, self.next_obs, self.done))
        )

    @staticmethod
    def from_arrays(obs, act, rew, next_obs, done) -> Batch:
        """A batch from array-likes (handy for hand-made test batches)."""

        def f(x):
            return torch.as_tensor(np.asarray(x, dtype=np.float32))

        act_t = f(act)
        if act_t.ndim == 1:
            act_t = act_t.unsqueeze(-1)  # (B,) -> (B, 1)
        return Batch(f(obs), act_t, f(rew).reshape(-1), f(next_obs), f(done).reshape(-1))


class ReplayBuffer:
    """Fixed-capacity ring buffer; the oldest transitions are overwritten once it is full."""

    def __init__(self, obs_dim: int, act_dim: int, capacity: int = 1_000_000, seed: int = 0):
        if capacity < 1:
            raise ValueError(f"replay capacity must be a positive integer, got {capacity}")
        if obs_dim < 1 or act_dim < 1:
            raise ValueError(f"obs_dim and act_dim must be positive, got {obs_dim}, {act_dim}")
        self.obs_dim, self.act_dim, self.capacity = int(obs_dim), int(act_dim), int(capacity)
        self.rng = np.random.default_rng(seed)
        self._empty()
        self.pos = 0  # next write index
        self.size = 0  # number of stored transitions

    def __len__(self) -> int:
        return self.size

    def _empty(self) -> None:
        """No storage yet: the arrays grow on demand up to ``capacity`` (:meth:`_grow`), so a 10^6
        buffer for a 20k-step run stays small."""
        self._alloc = 0
        self.obs = np.zeros((0, self.obs_dim), np.float32)
        self.act = np.zeros((0, self.act_dim), np.float32)
        self.rew = np.zeros(0, np.float32)
        self.next_obs = np.zeros((0, self.obs_dim), np.float32)
        self.done = np.zeros(0, np.float32)

    def _grow(self, needed: int) -> None:
        if needed <= self._alloc:
            return
        new = min(self.capacity, max(needed, 2 * self._alloc, 1024))

        def pad(a: np.ndarray) -> np.ndarray:
            out = np.zeros((new, *a.shape[1:]), np.float32)
            out[: len(a)] = a
            return out

        self.obs, self.act, self.next_obs = pad(self.obs), pad(self.act), pad(self.next_obs)
        self.rew, self.done = pad(self.rew), pad(self.done)
        self._alloc = new

    def add(self, obs, act, rew, next_obs, done) -> None:
        """Store one transition, or a batch of them (leading dimension n)."""
        obs = np.asarray(obs, np.float32).reshape(-1, self.obs_dim)  # (n, obs_dim)
        n = obs.shape[0]
        act = np.asarray(act, np.float32).reshape(n, self.act_dim)  # (n, act_dim)
        next_obs = np.asarray(next_obs, np.float32).reshape(n, self.obs_dim)
        rew = np.asarray(rew, np.float32).reshape(n)
        done = np.asarray(done, np.float32).reshape(n)
        if n > self.capacity:
            raise ValueError(f"cannot add {n} transitions to a buffer of capacity {self.capacity}")
        self._grow(
            min(self.capacity, self.size + n) if self.size < self.capacity else self.capacity
        )
        idx = (self.pos + np.arange(n)) % self.capacity  # (n,)
        self.obs[idx], self.act[idx], self.rew[idx] = obs, act, rew
        self.next_obs[idx], self.done[idx] = next_obs, done
        self.pos = int((self.pos + n) % self.capacity)
        self.size = int(min(self.size + n, self.capacity))

    def sample(self, batch_size: int, device: torch.device | str = "cpu") -> Batch:
        """A uniformly drawn minibatch (with replacement) of ``batch_size`` transitions."""
        if self.size == 0:
            raise ValueError("cannot sample from an empty replay buffer: add transitions first")
        if batch_size < 1:
            raise ValueError(f"batch_size must be positive, got {batch_size}")
        idx = self.rng.integers(0, self.size, size=batch_size)  # (B,)

        def t(a: np.ndarray) -> torch.Tensor:
            return torch.from_numpy(a[idx]).to(device)

        return Batch(t(self.obs), t(self.act), t(self.rew), t(self.next_obs), t(self.done))

    def state_dict(self) -> dict:
        """Contents, write position and generator state (only the filled part is stored)."""
        n = self.size
        return {
            "obs_dim": self.obs_dim,
            "act_dim": self.act_dim,
            "capacity": self.capacity,
            "pos": self.pos,
            "size": n,
            "obs": self.obs[:n].copy(),
            "act": self.act[:n].copy(),
            "rew": self.rew[:n].copy(),
            "next_obs": self.next_obs[:n].copy(),
            "done": self.done[:n].copy(),
            "rng": self.rng.bit_generator.state,
        }

    def load_state_dict(self, state: dict) -> None:
        """Restore a buffer saved by :meth:`state_dict`."""
        dims = (state["obs_dim"], state["act_dim"], state["capacity"])
        if dims != (self.obs_dim, self.act_dim, self.capacity):
            raise ValueError(
                f"replay state has (obs_dim, act_dim, capacity) = {dims}, this buffer "
                f"{(self.obs_dim, self.act_dim, self.capacity)}: build the buffer from the same config"
            )
        n = int(state["size"])
        self._empty()
        self._grow(n)
        for name in ("obs", "act", "rew", "next_obs", "done"):
            getattr(self, name)[:n] = state[name]
        self.size, self.pos = n, int(state["pos"])
        self.rng.bit_generator.state = state["rng"]
