"""DDPG: the risk-neutral baseline with a scalar critic Q(x, a) (Lillicrap et al. 2016).

One update on a replay minibatch (x, a, r, x', d):

1. critic: y = s·r + γ(1 − d)·Q'(x', μ'(x')); minimise mean (Q(x, a) − y)² (Lillicrap et al. 2016,
   Algorithm 1);
2. actor: ascend Q(x, μ(x)) (the deterministic policy gradient, thesis eq. 3.1); soft-update targets.

With ``td3=True`` the three tricks of TD3 (Fujimoto et al. 2018) are switched on: twin critics with
the minimum of their targets (clipped double Q, eq. 10), target policy smoothing (eq. 14), and actor
and target updates only every ``policy_delay`` critic steps.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from ..nets import Actor, ScalarCritic
from ..replay import Batch
from ..validate import check_unit_interval
from .base import Checkpointed, critic_step
from .common import (
    actor_action,
    frozen,
    gradient_step,
    noise_free_action,
    smoothed_target_action,
    soft_update,
)


@dataclass(frozen=True)
class DDPGConfig:
    """Hyperparameters of DDPG (and TD3 with ``td3=True``); each field names its default's source."""

    gamma: float = 0.99
    """Discount factor (O-RAAC; the thesis leaves it unstated)."""
    batch_size: int = 128
    """Minibatch size (O-RAAC)."""
    actor_lr: float = 1e-4
    """Adam learning rate of the actor (Lillicrap et al. 2016, thesis)."""
    critic_lr: float = 1e-3
    """Adam learning rate of the critic (Lillicrap et al. 2016, thesis)."""
    polyak: float = 0.005
    """Soft target update rate θ' ← polyak·θ + (1 − polyak)·θ' (O-RAAC, TD3)."""
    td3: bool = False
    """Switch on TD3's twin critics, target smoothing and delayed actor updates (Fujimoto et al. 2018)."""
    policy_delay: int = 2
    """Critic updates per actor update when ``td3`` is on (TD3); plain DDPG updates every step."""
    target_noise: float = 0.2
    """Std of the target policy smoothing noise when ``td3`` is on (TD3)."""
    target_noise_clip: float = 0.5
    """Clip of the target policy smoothing noise when ``td3`` is on (TD3)."""
    reward_scale: float = 1.0
    """Rewards are multiplied by this inside the critic's target (1 = thesis; the Car runs use 0.01)."""
    actor_gradient: str = "tanh"
    """How the actor's loss differentiates its tanh: "tanh" (thesis) or "straight_through", which
    keeps a saturated actor responsive (this project; under study, not shown to fix the Car)."""
    critic_hidden: tuple[int, ...] = (400, 300)
    """Hidden sizes of the scalar critic (Lillicrap et al. 2016)."""
    actor_hidden: tuple[int, ...] = (400, 300)
    """Hidden sizes of the tanh actor (Lillicrap et al. 2016, O-RAAC)."""

    def __post_init__(self):
        if self.batch_size < 1 or self.policy_delay < 1:
            raise ValueError(
                f"batch_size and policy_delay must be positive, got {self.batch_size}, "
                f"{self.policy_delay}"
            )
        if self.actor_gradient not in ("tanh", "straight_through"):
            raise ValueError(
                f"actor_gradient must be 'tanh' or 'straight_through', got {self.actor_gradient!r}"
            )
        check_unit_interval("gamma", self.gamma)
        check_unit_interval("polyak", self.polyak)
        object.__setattr__(self, "critic_hidden", tuple(self.critic_hidden))
        object.__setattr__(self, "actor_hidden", tuple(self.actor_hidden))


@torch.no_grad()
def q_td_target(
    critic_targs: list[ScalarCritic],
    actor_targ: Actor,
    batch: Batch,
    gamma: float,
    target_noise: float = 0.0,
    target_noise_clip: float = 0.5,
    reward_scale: float = 1.0,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """y = s·r + γ(1 − d)·min_k Q'_k(x', a') (Lillicrap et al. 2016; with two critics and smoothing,
    TD3 eq. 10 and 14); shape (B,). No gradient flows into the targets."""
    next_act = smoothed_target_action(
        actor_targ, batch.next_obs, target_noise, target_noise_clip, generator
    )  # (B, act_dim)
    next_q = (
        torch.stack([q(batch.next_obs, next_act) for q in critic_targs]).min(dim=0).values
    )  # (B,)
    return reward_scale * batch.rew + gamma * (1.0 - batch.done) * next_q  # (B,)


def q_critic_loss(critic: ScalarCritic, batch: Batch, target: torch.Tensor) -> torch.Tensor:
    """Mean squared TD error mean_b (Q(x_b, a_b) − y_b)² (Lillicrap et al. 2016, Algorithm 1)."""
    return ((critic(batch.obs, batch.act) - target) ** 2).mean()


def q_actor_loss(
    actor: Actor, critic: ScalarCritic, obs: torch.Tensor, gradient: str = "tanh"
) -> torch.Tensor:
    """−mean_b Q(x_b, μ(x_b)): minus the deterministic policy objective (thesis eq. 3.1).
    ``gradient``: see :func:`~thesis_rl.agents.common.actor_action`."""
    return -critic(obs, actor_action(actor, obs, gradient)).mean()


class DDPG(Checkpointed):
    """Networks, targets, optimisers and generator of one DDPG (or TD3) learner."""

    kind = "ddpg"
    checkpointed = ("actor", "critics", "actor_targ", "critics_targ", "actor_opt", "critic_opt")

    def __init__(self, obs_dim: int, act_dim: int, config: DDPGConfig, seed: int = 0, device=None):
        self._begin(config, seed, device)
        self.actor = Actor(obs_dim, act_dim, config.actor_hidden).to(self.device)
        n_critics = 2 if config.td3 else 1
        self.critics = nn.ModuleList(
            ScalarCritic(obs_dim, act_dim, config.critic_hidden) for _ in range(n_critics)
        ).to(self.device)
        self._targets_and_optimisers("critics", seed)

    @property
    def critic(self) -> ScalarCritic:
        """The (first) critic, the one the actor climbs."""
        return self.critics[0]

    def update(self, batch: Batch) -> dict[str, torch.Tensor]:
        """One critic step; an actor step and the soft updates every step (every ``policy_delay``
        steps with ``td3``). Returns the losses as detached 0-d tensors."""
        c = self.config
        noise = c.target_noise if c.td3 else 0.0
        target = q_td_target(
            list(self.critics_targ), self.actor_targ, batch, c.gamma, noise,
            c.target_noise_clip, c.reward_scale, self.generator,
        )  # fmt: skip
        critic_loss = sum(q_critic_loss(q, batch, target) for q in self.critics)
        out = {"critic_loss": critic_loss.detach()}
        if critic_step(self, critic_loss, c.policy_delay if c.td3 else 1):
            with frozen(self.critics):  # the actor's loss only trains the actor
                actor_loss = q_actor_loss(self.actor, self.critic, batch.obs, c.actor_gradient)
                gradient_step(self.actor_opt, actor_loss)
            soft_update(self.critics, self.critics_targ, c.polyak)
            soft_update(self.actor, self.actor_targ, c.polyak)
            out["actor_loss"] = actor_loss.detach()
        return out

    @torch.no_grad()
    def act(self, obs: np.ndarray) -> np.ndarray:
        """μ(x) for a batch of observations (n, obs_dim) → actions (n, act_dim), noise-free."""
        return noise_free_action(self.actor, obs, self.device)

    @torch.no_grad()
    def value(self, obs: np.ndarray) -> np.ndarray:
        """The critic's Q(x, μ(x)) in return units (rewards unscaled): (n, obs_dim) → (n,)."""
        obs_t = torch.as_tensor(np.asarray(obs, np.float32), device=self.device)
        obs_t = obs_t.reshape(-1, obs_t.shape[-1])  # (n, obs_dim)
        q = self.critic(obs_t, self.actor(obs_t))  # (n,)
        return q.cpu().numpy() / self.config.reward_scale
