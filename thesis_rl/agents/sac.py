"""SAC: soft actor-critic with a learned temperature (Haarnoja et al. 2018a, 2018b), the learner of
D4RL's behaviour policies (Fu et al. 2020), here only to make the offline chapter's dataset.

The policy is a squashed Gaussian: u ~ N(m(x), diag s(x)²), a = tanh(u), with log-density
log π(a | x) = log N(u; m, s²) − Σ_i log(1 − tanh²(u_i)) (Haarnoja et al. 2018b, Appendix C). One
update on a replay minibatch (x, a, r, x', d), in the order of Haarnoja et al. (2018b, Algorithm 1):

1. critics: y = r + γ(1 − d)·(min_k Q'_k(x', a') − α·log π(a' | x')), a' ~ π(· | x');
   minimise Σ_k mean (Q_k(x, a) − y)² (eq. 5, with the two critics of §5);
2. actor: minimise mean (α·log π(ã | x) − min_k Q_k(x, ã)), ã = tanh(m + s·ε) (eq. 7, the
   reparameterised sample);
3. temperature: minimise −log α · mean(log π(ã | x) + H̄) with the target entropy H̄ = −|A| (eq. 18);
4. soft update of the target critics.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from .. import draws
from ..nets import ScalarCritic, mlp
from ..replay import Batch
from ..validate import check_positive_int, check_unit_interval
from .base import Checkpointed
from .common import frozen, gradient_step, make_adam, make_target, soft_update

#: The log-std of the Gaussian is clipped to this range (the SAC authors' code; keeps exp finite).
LOG_STD_RANGE = (-20.0, 2.0)


@dataclass(frozen=True)
class SACConfig:
    """Hyperparameters of SAC; the defaults are Haarnoja et al. (2018b, Table 1)."""

    gamma: float = 0.99
    """Discount factor."""
    batch_size: int = 256
    """Minibatch size."""
    actor_lr: float = 3e-4
    """Adam learning rate of the policy."""
    critic_lr: float = 3e-4
    """Adam learning rate of the critics."""
    alpha_lr: float = 3e-4
    """Adam learning rate of log α."""
    polyak: float = 0.005
    """Soft target update rate of the critics."""
    init_alpha: float = 1.0
    """The temperature α before learning (the authors' code starts at log α = 0)."""
    critic_hidden: tuple[int, ...] = (256, 256)
    """Hidden sizes of each of the two critics."""
    actor_hidden: tuple[int, ...] = (256, 256)
    """Hidden sizes of the policy's trunk."""

    def __post_init__(self):
        check_positive_int("batch_size", self.batch_size)
        check_unit_interval("gamma", self.gamma)
        check_unit_interval("polyak", self.polyak)
        for name in ("actor_lr", "critic_lr", "alpha_lr", "init_alpha"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be a positive number, got {value}")
        object.__setattr__(self, "critic_hidden", tuple(self.critic_hidden))
        object.__setattr__(self, "actor_hidden", tuple(self.actor_hidden))


class GaussianActor(nn.Module):
    """π(· | x): a tanh-squashed Gaussian whose mean and log-std are two heads on one trunk."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: tuple[int, ...] = (256, 256)):
        super().__init__()
        self.trunk = mlp([obs_dim, *hidden], out_activation=nn.ReLU)
        self.mean = nn.Linear(hidden[-1], act_dim)
        self.log_std = nn.Linear(hidden[-1], act_dim)

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, obs_dim) → the mean m(x) and std s(x) of the pre-squash Gaussian, (B, act_dim) each."""
        h = self.trunk(obs)  # (B, hidden)
        log_std = self.log_std(h).clamp(*LOG_STD_RANGE)
        return self.mean(h), log_std.exp()

    def sample(
        self, obs: torch.Tensor, generator: torch.Generator | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """A reparameterised action a = tanh(m + s·ε), ε ~ N(0, I), and log π(a | x): (B, act_dim), (B,)."""
        mean, std = self(obs)
        eps = draws.normal(mean.shape, generator, mean.device)
        return squashed_sample(mean, std, eps)


def squashed_sample(
    mean: torch.Tensor, std: torch.Tensor, eps: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """a = tanh(u), u = mean + std·eps, and log π(a) = log N(u; mean, std²) − Σ log(1 − tanh² u)
    (Haarnoja et al. 2018b, eq. 26), the last term in the stable form 2(log 2 − u − softplus(−2u))."""
    u = mean + std * eps  # (B, act_dim)
    log_normal = -0.5 * eps.pow(2) - std.log() - 0.5 * math.log(2.0 * math.pi)
    log_det = 2.0 * (math.log(2.0) - u - nn.functional.softplus(-2.0 * u))
    return torch.tanh(u), (log_normal - log_det).sum(dim=-1)


class SAC(Checkpointed):
    """Policy, twin critics and their targets, the temperature, optimisers and generator."""

    kind = "sac"
    checkpointed = ("actor", "critics", "critics_targ", "actor_opt", "critic_opt", "alpha_opt")

    def __init__(self, obs_dim: int, act_dim: int, config: SACConfig, seed: int = 0, device=None):
        self._begin(config, seed, device)
        self.actor = GaussianActor(obs_dim, act_dim, config.actor_hidden).to(self.device)
        self.critics = nn.ModuleList(
            ScalarCritic(obs_dim, act_dim, config.critic_hidden) for _ in range(2)
        ).to(self.device)
        self.critics_targ = make_target(self.critics)
        self.log_alpha = torch.tensor(
            math.log(config.init_alpha), device=self.device, requires_grad=True
        )
        self.target_entropy = -float(act_dim)
        self.actor_opt = make_adam(self.actor.parameters(), config.actor_lr)
        self.critic_opt = make_adam(self.critics.parameters(), config.critic_lr)
        self.alpha_opt = make_adam([self.log_alpha], config.alpha_lr)
        self._seed_generator(seed)

    @property
    def alpha(self) -> float:
        """The current temperature α."""
        return float(self.log_alpha.detach().exp())

    def update(self, batch: Batch) -> dict[str, torch.Tensor]:
        """One step of the critics, the policy and the temperature, then the soft update."""
        c = self.config
        alpha = self.log_alpha.detach().exp()
        with torch.no_grad():
            next_act, next_logp = self.actor.sample(batch.next_obs, self.generator)
            next_q = torch.min(*(q(batch.next_obs, next_act) for q in self.critics_targ))
            target = batch.rew + c.gamma * (1.0 - batch.done) * (next_q - alpha * next_logp)
        critic_loss = sum(((q(batch.obs, batch.act) - target) ** 2).mean() for q in self.critics)
        gradient_step(self.critic_opt, critic_loss)
        act, logp = self.actor.sample(batch.obs, self.generator)
        with frozen(self.critics):  # the policy's loss trains the policy only
            q_pi = torch.min(*(q(batch.obs, act) for q in self.critics))
            actor_loss = (alpha * logp - q_pi).mean()
            gradient_step(self.actor_opt, actor_loss)
        alpha_loss = -(self.log_alpha * (logp.detach() + self.target_entropy)).mean()
        gradient_step(self.alpha_opt, alpha_loss)
        soft_update(self.critics, self.critics_targ, c.polyak)
        self.n_updates += 1
        return {
            "critic_loss": critic_loss.detach(),
            "actor_loss": actor_loss.detach(),
            "alpha": alpha,
            "entropy": -logp.detach().mean(),
        }

    @torch.no_grad()
    def act(self, obs: np.ndarray) -> np.ndarray:
        """The policy's mode tanh(m(x)) for observations (n, obs_dim) → (n, act_dim)."""
        obs_t = torch.as_tensor(np.asarray(obs, np.float32), device=self.device)
        mean, _ = self.actor(obs_t.reshape(-1, obs_t.shape[-1]))
        return torch.tanh(mean).cpu().numpy()

    @torch.no_grad()
    def sample_act(self, obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """An action drawn from π(· | x), its noise ε taken from the numpy ``rng`` (so a rollout is
        reproducible whatever torch's generators did): (n, obs_dim) → (n, act_dim)."""
        obs_t = torch.as_tensor(np.asarray(obs, np.float32), device=self.device)
        mean, std = self.actor(obs_t.reshape(-1, obs_t.shape[-1]))
        eps = torch.as_tensor(rng.standard_normal(mean.shape), dtype=mean.dtype, device=self.device)
        return torch.tanh(mean + std * eps).cpu().numpy()

    def state_dict(self) -> dict:
        """Everything needed to resume: networks, targets, temperature, optimisers, generator."""
        return {**super().state_dict(), "log_alpha": self.log_alpha.detach().clone()}

    def load_state_dict(self, state: dict) -> None:
        """Restore what :meth:`state_dict` saved."""
        super().load_state_dict(state)
        with torch.no_grad():
            self.log_alpha.copy_(state["log_alpha"])
