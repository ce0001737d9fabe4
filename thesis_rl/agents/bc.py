"""Behaviour cloning: the bar every offline RL agent is judged against (Fu et al. 2020).

A deterministic tanh policy μ(x) regressed onto the dataset's actions: one update minimises
mean_b ‖μ(x_b) − a_b‖² on a minibatch (x, a) of the data, and nothing else (no reward, no critic).
On a dataset of one behaviour policy it learns that policy's mean action in each state.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ..nets import Actor
from ..replay import Batch
from ..validate import check_positive_int, check_unit_interval
from .base import Checkpointed
from .common import gradient_step, make_adam, noise_free_action


@dataclass(frozen=True)
class BCConfig:
    """Hyperparameters of behaviour cloning; each field names its default's source."""

    batch_size: int = 128
    """Minibatch size (as O-DDACVaR's, so that both see the same data per update)."""
    lr: float = 1e-3
    """Adam learning rate (BCQ's and O-RAAC's rate for their behaviour model)."""
    actor_hidden: tuple[int, ...] = (400, 300)
    """Hidden sizes of the policy (O-DDACVaR's actor's)."""
    gamma: float = 0.99
    """Discount of the discounted returns the evaluation reports (the policy ignores rewards)."""

    def __post_init__(self):
        check_positive_int("batch_size", self.batch_size)
        if not self.lr > 0.0:
            raise ValueError(f"lr must be positive, got {self.lr}")
        check_unit_interval("gamma", self.gamma)
        object.__setattr__(self, "actor_hidden", tuple(self.actor_hidden))


def bc_loss(actor: Actor, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
    """mean_b ‖μ(x_b) − a_b‖²: the squared error of the policy's action, summed over the action's
    dimensions and averaged over the batch."""
    return ((actor(obs) - act) ** 2).sum(dim=-1).mean()


class BC(Checkpointed):
    """The cloned policy, its optimiser and update counter."""

    kind = "bc"
    checkpointed = ("actor", "opt")

    def __init__(self, obs_dim: int, act_dim: int, config: BCConfig, seed: int = 0, device=None):
        self._begin(config, seed, device)
        self.actor = Actor(obs_dim, act_dim, config.actor_hidden).to(self.device)
        self.opt = make_adam(self.actor.parameters(), config.lr)

    def update(self, batch: Batch) -> dict[str, torch.Tensor]:
        """One regression step on ``batch``; returns the loss as a detached 0-d tensor."""
        loss = bc_loss(self.actor, batch.obs, batch.act)
        gradient_step(self.opt, loss)
        self.n_updates += 1
        return {"bc_loss": loss.detach()}

    @torch.no_grad()
    def act(self, obs: np.ndarray) -> np.ndarray:
        """μ(x) for observations (n, obs_dim) → actions (n, act_dim)."""
        return noise_free_action(self.actor, obs, self.device)
