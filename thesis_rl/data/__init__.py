"""Data for the agents: the online replay buffer (and, for the offline chapter, datasets)."""

from .replay import Batch, ReplayBuffer

__all__ = ["Batch", "ReplayBuffer"]
