"""DDACVaR: a deterministic actor maximising a distorted expectation (CVaR_α) of an IQN critic.

The thesis's algorithm (thesis §3.1–3.3: the off-policy deterministic actor-critic of §3.1, its
distributional critic of §3.1.2, the risk-distorted actor of §3.2 and the technical ingredients
listed in §3.3, which are DDPG's and TD3's), one update on a replay minibatch (x, a, r, x', d):

1. critic: draw τ_i, τ'_j ~ U[0, 1]; a' = μ'(x') plus clipped Gaussian noise (target policy
   smoothing, TD3); targets y_j = r + γ(1 − d)·Z'(x', a'; τ'_j) (thesis eq. 3.2); one Adam step on
   the quantile-Huber loss Σ_i mean_j ρ^κ_{τ_i}(y_j − Z(x, a; τ_i)) (thesis eq. 3.3);
2. every ``policy_delay`` critic steps: actor: draw K levels τ_k from the risk distortion (for
   CVaR_α, τ_k ~ U[0, α]) and one Adam step ascending mean_k Z(x, μ(x); τ_k) (thesis eq. 3.12–3.13);
   then soft-update both targets with rate ``polyak``.

The functions below are top level so tests and notebooks can call them on a hand-made batch; the
:class:`DDACVaR` class only holds the networks, optimisers and generator and calls them in order.

This project's own options (the static objective, the action search, the iterated target, the
straight-through actor gradient) are separate agents built from these same functions:
:mod:`thesis_rl.agents.options` and :mod:`thesis_rl.agents.static`;
:func:`thesis_rl.agents.factory.build_agent` makes the agent a config asks for. The optimised
kernels that compute the critic, the loss and the target updates bit for bit during training are
in :mod:`thesis_rl.speed`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch

from ..draws import normal, uniform
from ..nets import Actor, IQNCritic
from ..quantile import quantile_td_loss
from ..replay import Batch
from ..risk import Distortion, sample_taus
from ..validate import check_choice, check_positive_ints, check_unit_interval
from .base import Checkpointed, critic_step, update_targets
from .common import (
    frozen,
    gradient_step,
    noise_free_action,
    smoothed_target_action,
)

DISTORTIONS = ("cvar", "wang", "cpw", "power")

#: The settings of the single DDACVaR config on which the first run hashes were taken, with every
#: option a field, at their values then (and their defaults now). The thesis's config and each
#: option's class count those they do not have at these values (``RETIRED_FIELDS``,
#: :mod:`thesis_rl.identity`), so the runs made before the split keep their folders.
SINGLE_CONFIG_DEFAULTS: dict[str, Any] = {
    "target": "distribution",
    "search_candidates": 0,
    "search_weight": 1.0,
    "actor_gradient": "tanh",
    "objective": "thesis",
    "threshold_low": -100.0,
    "threshold_high": 300.0,
    "threshold_init": 0.0,
    "threshold_update": True,
}


@dataclass(frozen=True)
class RiskActorCriticConfig:
    """What DDACVaR and O-DDACVaR share: the fields both list first, in their order, and the checks
    of those and of the fields each lists later (``polyak``, ``policy_delay``, ``actor_hidden``),
    once; each config adds its own fields, sources and checks."""

    alpha: float = 1.0
    """CVaR level of the actor's objective; 1 is the risk-neutral "Mean" agent (thesis §3.2)."""
    distortion: str = "cvar"
    """Risk distortion of the actor: cvar, wang, cpw or power (finished thesis §3.5)."""
    eta: float | None = None
    """Parameter of wang/cpw/power; None uses −0.75 / 0.71 / −2 (O-RAAC defaults)."""
    gamma: float = 0.99
    """Discount factor (O-RAAC; the thesis leaves it unstated)."""
    batch_size: int = 128
    """Minibatch size (O-RAAC; the thesis leaves it unstated)."""
    n_taus: int = 32
    """N: levels τ_i for the online critic in the TD loss (thesis eq. 3.3)."""
    n_tau_primes: int = 32
    """N': levels τ'_j for the target critic in the TD loss (thesis eq. 3.3)."""
    n_actor_taus: int = 8
    """K: levels τ_k for the actor's distorted expectation (thesis eq. 3.12)."""
    kappa: float = 1.0
    """Huber threshold κ of the quantile-Huber loss (thesis, Dabney et al. 2018a)."""
    actor_lr: float = 1e-4
    """Adam learning rate of the actor (thesis §3.3, O-RAAC)."""
    critic_lr: float = 1e-3
    """Adam learning rate of the critic (thesis §3.3, O-RAAC)."""

    def __post_init__(self):
        if not 0.0 < self.alpha <= 1.0:
            raise ValueError(f"alpha must lie in (0, 1] (1 = risk neutral), got {self.alpha}")
        check_choice("distortion", self.distortion, DISTORTIONS)
        if self.distortion == "cvar" and self.eta is not None:
            raise ValueError("the cvar distortion takes alpha, not eta: leave eta as None")
        check_positive_ints(
            self, ("batch_size", "n_taus", "n_tau_primes", "n_actor_taus", "policy_delay")
        )
        check_unit_interval("gamma", self.gamma)
        check_unit_interval("polyak", self.polyak)
        if self.kappa < 0:
            raise ValueError(f"kappa must be ≥ 0, got {self.kappa}")
        object.__setattr__(self, "actor_hidden", tuple(self.actor_hidden))
        _ = self.risk  # builds the Distortion, which checks eta

    @property
    def risk(self) -> Distortion:
        """The actor's distortion as a :class:`thesis_rl.risk.Distortion`."""
        if self.distortion == "cvar":
            return Distortion("cvar", alpha=self.alpha)
        return Distortion(self.distortion, eta=self.eta)


@dataclass(frozen=True)
class DDACVaRConfig(RiskActorCriticConfig):
    """Hyperparameters of the thesis's DDACVaR; each field names the source of its default."""

    polyak: float = 0.005
    """Soft target update rate: θ' ← polyak·θ + (1 − polyak)·θ' (O-RAAC code)."""
    policy_delay: int = 2
    """Critic updates per actor and target update (TD3, Fujimoto et al. 2018; used by the thesis)."""
    target_noise: float = 0.2
    """Std of the target policy smoothing noise; 0 switches it off (TD3; used by the thesis)."""
    target_noise_clip: float = 0.5
    """Clip of the target policy smoothing noise (TD3; used by the thesis)."""
    reward_scale: float = 1.0
    """Rewards are multiplied by this inside the critic's target (1 = thesis; the Car runs use 0.01)."""
    critic_hidden: int = 256
    """Width of the critic's state and action layers (O-RAAC code)."""
    critic_features: int = 16
    """Size of ψ(x, a) and of the cosine embedding φ(τ) (O-RAAC code)."""
    actor_hidden: tuple[int, ...] = (400, 300)
    """Hidden sizes of the tanh actor (O-RAAC code)."""

    #: The run hash counts every option of the single config at its default (the thesis's).
    RETIRED_FIELDS: ClassVar[dict[str, Any]] = SINGLE_CONFIG_DEFAULTS


# --- the critic ----------------------------------------------------------------------------------


def uniform_taus(
    batch_size: int, n: int, generator: torch.Generator | None = None, device="cpu"
) -> torch.Tensor:
    """τ ~ U[0, 1] of shape (B, n): the levels of the critic's TD loss (thesis eq. 3.3)."""
    return uniform((batch_size, n), generator, device)  # (B, n)


@torch.no_grad()
def iqn_td_target(
    critic_targ: IQNCritic,
    actor_targ: Actor,
    batch: Batch,
    tau_primes: torch.Tensor,
    gamma: float,
    target_noise: float = 0.2,
    target_noise_clip: float = 0.5,
    reward_scale: float = 1.0,
    generator: torch.Generator | None = None,
    next_act: torch.Tensor | None = None,
    unit_noise: torch.Tensor | None = None,
) -> torch.Tensor:
    """y_j = s·r + γ(1 − d)·Z'(x', a'; τ'_j) with a' the smoothed target action (thesis eq. 3.2,
    TD3 eq. 14); shape (B, N'). No gradient flows into the targets. ``next_act`` (B, act_dim),
    when given, is used as a' instead (the offline agent's and this project's options);
    ``unit_noise`` (B, act_dim): the smoothing's N(0, 1) draws, made by the caller instead of
    drawn here from ``generator``."""
    if next_act is None:
        next_act = smoothed_target_action(
            actor_targ, batch.next_obs, target_noise, target_noise_clip, generator,
            unit_noise=unit_noise,
        )  # fmt: skip  # (B, act_dim)
    next_z = critic_targ(batch.next_obs, next_act, tau_primes)  # (B, N')
    rew = (reward_scale * batch.rew).unsqueeze(-1)  # (B, 1)
    not_done = (1.0 - batch.done).unsqueeze(-1)  # (B, 1)
    return rew + gamma * not_done * next_z  # (B, N')


def iqn_critic_loss(
    critic: IQNCritic, batch: Batch, taus: torch.Tensor, target: torch.Tensor, kappa: float = 1.0
) -> torch.Tensor:
    """Quantile-Huber TD loss of Z(x, a; τ_i) against the targets y_j (thesis eq. 3.3)."""
    pred = critic(batch.obs, batch.act, taus)  # (B, N)
    return quantile_td_loss(pred, target, taus, kappa)


def critic_loss_at(
    critic: IQNCritic,
    critic_targ: IQNCritic,
    batch: Batch,
    taus: torch.Tensor,
    tau_primes: torch.Tensor,
    next_act: torch.Tensor,
    gamma: float,
    reward_scale: float,
    kappa: float,
) -> torch.Tensor:
    """The quantile-Huber TD loss (thesis eq. 3.3) against the targets y_j of the given target
    action a' = ``next_act`` (B, act_dim) (eq. 3.2): the critic step of the agents that choose a'
    their own way (O-DDACVaR's behaviour model, this project's action search)."""
    target = iqn_td_target(
        critic_targ, None, batch, tau_primes, gamma, reward_scale=reward_scale, next_act=next_act
    )  # (B, N')
    return iqn_critic_loss(critic, batch, taus, target, kappa)


def target_unit_noise(
    batch_size: int, act_dim: int, target_noise: float, generator: torch.Generator | None, device
) -> torch.Tensor | None:
    """The N(0, 1) draws (B, act_dim) of the target policy smoothing, or None where it is off
    (``target_noise`` 0); drawn in the order the smoothing would draw them itself."""
    if target_noise <= 0.0:
        return None
    return normal((batch_size, act_dim), generator, device)  # (B, act_dim)


def ddacvar_critic_loss(
    critic: IQNCritic,
    critic_targ: IQNCritic,
    actor_targ: Actor,
    batch: Batch,
    taus: torch.Tensor,
    tau_primes: torch.Tensor,
    unit_noise: torch.Tensor | None,
    gamma: float,
    target_noise: float,
    target_noise_clip: float,
    reward_scale: float,
    kappa: float,
) -> torch.Tensor:
    """The critic's loss of one DDACVaR update, its target included (thesis eq. 3.2–3.3), from the
    caller's draws: levels ``taus`` (B, N), ``tau_primes`` (B, N') and the smoothing noise
    ``unit_noise`` of :func:`target_unit_noise`. The eager update calls it as it is;
    :mod:`thesis_rl.compiled` compiles it."""
    target = iqn_td_target(
        critic_targ, actor_targ, batch, tau_primes, gamma, target_noise, target_noise_clip,
        reward_scale, unit_noise=unit_noise,
    )  # fmt: skip  # (B, N')
    return iqn_critic_loss(critic, batch, taus, target, kappa)


# --- the actor -----------------------------------------------------------------------------------


def actor_taus(
    batch_size: int,
    k: int,
    distortion: Distortion | str,
    generator: torch.Generator | None = None,
    device=None,
) -> torch.Tensor:
    """K levels per sample for the actor (B, K): β(u), u ~ U[0, 1], with β the distortion's level
    map; for CVaR_α, β(u) = α·u so τ_k ~ U[0, α] (thesis eq. 3.12)."""
    return sample_taus(distortion, (batch_size, k), generator, device=device)  # (B, K)


def risk_actor_loss(
    actor: Actor, critic: IQNCritic, obs: torch.Tensor, taus: torch.Tensor
) -> torch.Tensor:
    """−mean_k Z(x, μ(x); τ_k): minus the sampled distorted expectation (thesis eq. 3.12–3.13; the
    draft's factor 1/α only rescales the gradient and is left out)."""
    z = critic(obs, actor(obs), taus)  # (B, K)
    return -z.mean()


# --- the agent -----------------------------------------------------------------------------------


class DDACVaR(Checkpointed):
    """Networks, targets, optimisers and generator of one DDACVaR learner."""

    kind = "ddacvar"
    checkpointed = ("actor", "critic", "actor_targ", "critic_targ", "actor_opt", "critic_opt")

    def __init__(
        self, obs_dim: int, act_dim: int, config: DDACVaRConfig, seed: int = 0, device=None
    ):
        self._begin(config, seed, device)
        self.risk = config.risk
        self.actor = Actor(obs_dim, act_dim, config.actor_hidden).to(self.device)
        self.critic = IQNCritic(
            obs_dim, act_dim, hidden=config.critic_hidden, feature_dim=config.critic_features
        ).to(self.device)
        self._targets_and_optimisers("critic", seed)

    def critic_draws(self, batch: Batch):
        """The critic step's random draws, in order: τ_i (B, N), τ'_j (B, N') and the target
        smoothing's N(0, 1) noise (B, act_dim) or None."""
        c, g, b = self.config, self.generator, len(batch)
        taus = uniform_taus(b, c.n_taus, g, self.device)  # (B, N)
        tau_primes = uniform_taus(b, c.n_tau_primes, g, self.device)  # (B, N')
        unit_noise = target_unit_noise(b, batch.act.shape[-1], c.target_noise, g, self.device)
        return taus, tau_primes, unit_noise

    def update(
        self,
        batch: Batch,
        critic_loss_fn: Callable = ddacvar_critic_loss,
        actor_loss_fn: Callable = risk_actor_loss,
    ) -> dict[str, torch.Tensor]:
        """One update on a replay minibatch (thesis §3.1–3.3): a critic step on the quantile-Huber
        TD loss; every ``policy_delay`` steps an actor step on the distorted expectation, then the
        soft target updates. Returns the losses as detached 0-d tensors (reading them out would
        wait for the device). ``critic_loss_fn``, ``actor_loss_fn``: the two losses, for
        :func:`thesis_rl.compiled.compiled_update` to pass their compiled versions."""
        c, g, b = self.config, self.generator, len(batch)
        # critic: y_j = s·r + γ(1 − d)·Z'(x', a'; τ'_j), a' = μ'(x') + clipped noise
        taus, tau_primes, unit_noise = self.critic_draws(batch)
        critic_loss = critic_loss_fn(
            self.critic, self.critic_targ, self.actor_targ, batch, taus, tau_primes, unit_noise,
            c.gamma, c.target_noise, c.target_noise_clip, c.reward_scale, c.kappa,
        )  # fmt: skip
        out = {"critic_loss": critic_loss.detach()}
        if critic_step(self, critic_loss, c.policy_delay):
            # actor: ascend mean_k Z(x, μ(x); τ_k), τ_k from the distortion (U[0, α] for CVaR_α)
            taus_k = actor_taus(b, c.n_actor_taus, self.risk, g, self.device)  # (B, K)
            with frozen(self.critic):  # the actor's loss only trains the actor
                actor_loss = actor_loss_fn(self.actor, self.critic, batch.obs, taus_k)
                gradient_step(self.actor_opt, actor_loss)
            update_targets(self, c.polyak)
            out["actor_loss"] = actor_loss.detach()
        return out

    def obs_tensor(self, obs: np.ndarray) -> torch.Tensor:
        """Observations (n, obs_dim) as the networks' input tensor on the agent's device."""
        obs_t = torch.as_tensor(np.asarray(obs, np.float32), device=self.device)
        return obs_t.reshape(-1, obs_t.shape[-1])  # (n, obs_dim)

    @torch.no_grad()
    def act(self, obs: np.ndarray) -> np.ndarray:
        """μ(x) for a batch of observations (n, obs_dim) → actions (n, act_dim), noise-free."""
        return noise_free_action(self.actor, obs, self.device)

    @torch.no_grad()
    def quantiles(self, obs: np.ndarray, taus: np.ndarray) -> np.ndarray:
        """The critic's Z(x, μ(x); τ) in return units (rewards unscaled): (n, obs_dim), (m,) → (n, m)."""
        return self.action_quantiles(obs, None, taus)

    @torch.no_grad()
    def action_quantiles(
        self, obs: np.ndarray, act: np.ndarray | None, taus: np.ndarray
    ) -> np.ndarray:
        """The critic's Z(x, a; τ) in return units for the given actions (None: a = μ(x)):
        ``obs`` (n, obs_dim), ``act`` (n, act_dim), ``taus`` (m,) → (n, m)."""
        obs_t = self.obs_tensor(obs)  # (n, ·)
        if act is None:
            act_t = self.actor(obs_t)  # (n, act_dim)
        else:
            act_t = torch.as_tensor(np.asarray(act, np.float32), device=self.device)
            act_t = act_t.reshape(obs_t.shape[0], -1)  # (n, act_dim)
        taus_t = torch.as_tensor(np.asarray(taus, np.float32), device=self.device)
        taus_t = taus_t.reshape(1, -1).expand(obs_t.shape[0], -1)  # (n, m)
        z = self.critic(obs_t, act_t, taus_t)  # (n, m)
        return z.cpu().numpy() / self.config.reward_scale
