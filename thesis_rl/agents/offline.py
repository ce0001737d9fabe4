"""O-DDACVaR: DDACVaR learned from a fixed dataset, with a VAE behaviour model (thesis ch. 5).

Offline, a critic trained by bootstrapping is only right on actions the dataset contains: the TD
target evaluates the actor's own next action, and an actor that climbs the critic walks into actions
the data never shows, where the critic's errors go uncorrected (extrapolation error, Fujimoto et al.
2019). O-DDACVaR keeps the actor near the data, as BCQ does: a conditional VAE learns the dataset's
actions given the state, and the actor only perturbs the VAE's proposal by at most λ.

One update on a dataset minibatch (x, a, r, x', d) (thesis §5.1; the O-RAAC code's order):

1. VAE (while it trains): (â, μ, log σ) = VAE(x, a); minimise ||â − a||² + ½·KL(N(μ, σ²) ‖ N(0, I))
   (thesis eqs. 5.1–5.2);
2. critic: a' = π'(x', D(x', z')), z' ~ N(0, I) clipped to ±0.5; τ_i, τ'_j ~ U[0, 1];
   y_j = r + γ(1 − d)·Z'(x', a'; τ'_j); minimise the quantile-Huber loss (thesis eq. 3.3);
3. every ``policy_delay`` steps: actor: â = D(x, z), π(x) = clip(â + λ·tanh(f(x, â)), −1, 1); ascend
   mean_k Z(x, π(x); τ_k) with τ_k from the risk distortion (U[0, α] for CVaR_α, thesis eq. 3.13);
   soft-update the critic's and the actor's targets.

At evaluation the VAE proposes D(x, 0), the decoder at the prior's mode (the thesis's note: "remove
randn sampling of z in deployment"), so the policy is deterministic.

The VAE's loss involves neither the critic nor the actor. O-RAAC trains it on the critic's minibatches
and freezes it once its loss has settled (:class:`VAEStopper`); this project can also train it first,
alone, and freeze it for the whole run (``vae_pretrain_updates``), which lets one trained VAE serve every
agent of a seed and makes each later update several times cheaper. The offline baseline without a
behaviour model is :class:`~thesis_rl.agents.ddacvar.DDACVaR` with α = 1 trained on the dataset.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ..nets import VAE, IQNCritic, PerturbationActor
from ..replay import Batch
from .base import Checkpointed, critic_step, update_targets
from .common import frozen, gradient_step, make_adam
from .ddacvar import RiskActorCriticConfig, actor_taus, critic_loss_at, uniform_taus


@dataclass(frozen=True)
class ODDACVaRConfig(RiskActorCriticConfig):
    """Hyperparameters of O-DDACVaR; each field names the source of its default (those it shares
    with DDACVaR, from α to the critic's learning rate: :class:`~thesis_rl.agents.ddacvar.
    RiskActorCriticConfig`; O-RAAC's halfcheetah settings agree with them)."""

    vae_lr: float = 1e-3
    """Adam learning rate of the VAE (O-RAAC and BCQ: Adam's default)."""
    polyak: float = 0.005
    """Soft target update rate θ' ← polyak·θ + (1 − polyak)·θ' (O-RAAC)."""
    policy_delay: int = 2
    """Critic updates per actor and target update (O-RAAC)."""
    perturbation: float = 0.5
    """λ: the actor moves the VAE's proposal by at most λ·max_action (thesis and O-RAAC for
    halfcheetah-medium; BCQ's default is 0.05)."""
    latent_dim: int | None = None
    """Size of the VAE's latent z; None = 2·act_dim (BCQ)."""
    vae_hidden: tuple[int, ...] = (750, 750)
    """Hidden sizes of the VAE's encoder and decoder (BCQ)."""
    kl_weight: float = 0.5
    """Weight of the KL term in the VAE loss (BCQ, O-RAAC)."""
    vae_pretrain_updates: int = 0
    """0 = train the VAE with the critic on the same minibatches until :class:`VAEStopper` freezes it
    (O-RAAC); n > 0 = train it alone for n updates before the critic and actor start, then freeze it
    (this project: one VAE per dataset and seed serves every agent)."""
    vae_stop: bool = True
    """Freeze a jointly trained VAE once its loss has settled (O-RAAC's early stopper)."""
    critic_hidden: int = 256
    """Width of the critic's state and action layers (O-RAAC code)."""
    critic_features: int = 16
    """Size of ψ(x, a) and of the cosine embedding φ(τ) (O-RAAC code)."""
    actor_hidden: tuple[int, ...] = (400, 300)
    """Hidden sizes of the perturbation actor (BCQ, O-RAAC)."""
    reward_scale: float = 1.0
    """Rewards are multiplied by this inside the critic's target (1 = thesis and O-RAAC)."""

    def __post_init__(self):
        super().__post_init__()
        if not isinstance(self.vae_pretrain_updates, int) or self.vae_pretrain_updates < 0:
            raise ValueError(
                "vae_pretrain_updates must be an integer ≥ 0 (0 = train the VAE jointly), "
                f"got {self.vae_pretrain_updates!r}"
            )
        if not 0.0 <= self.perturbation <= 2.0:
            raise ValueError(f"perturbation λ must lie in [0, 2], got {self.perturbation}")
        if self.kl_weight < 0:
            raise ValueError(f"kl_weight must be ≥ 0, got {self.kl_weight}")
        object.__setattr__(self, "vae_hidden", tuple(self.vae_hidden))


# --- the behaviour model -------------------------------------------------------------------------


def gaussian_kl(mean: torch.Tensor, log_std: torch.Tensor) -> torch.Tensor:
    """KL(N(μ, σ²) ‖ N(0, 1)) per latent coordinate, ½(μ² + σ² − 1) − log σ (thesis eq. 5.2 with
    the sign flipped; Kingma & Welling 2014, appendix B); same shape as ``mean``."""
    return 0.5 * (mean.pow(2) + (2.0 * log_std).exp() - 1.0) - log_std


def vae_loss(
    vae: VAE,
    obs: torch.Tensor,
    act: torch.Tensor,
    kl_weight: float = 0.5,
    generator: torch.Generator | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The VAE's loss MSE(â, a) + kl_weight·KL, both averaged over the batch and the coordinates
    (the negative ELBO of thesis eq. 5.1 with a Gaussian decoder; BCQ's weights). Returns
    (loss, reconstruction term, KL term)."""
    recon, mean, log_std = vae(obs, act, generator)  # (B, A), (B, L), (B, L)
    recon_loss = (recon - act).pow(2).mean()
    kl = gaussian_kl(mean, log_std).mean()
    return recon_loss + kl_weight * kl, recon_loss, kl


class VAEStopper:
    """O-RAAC's rule for freezing a jointly trained VAE: after ``start`` updates, record its loss
    every ``every`` updates; once the last ``window`` records span at most ``tol`` for ``patience``
    records in a row, stop training it."""

    def __init__(
        self, start: int = 10_000, every: int = 100, window: int = 50, tol: float = 0.03,
        patience: int = 10,
    ):  # fmt: skip
        self.start, self.every, self.window, self.tol, self.patience = (
            start, every, window, tol, patience,
        )  # fmt: skip
        self.history: list[float] = []
        self.count = 0

    def observe(self, n_updates: int, loss: float) -> bool:
        """Feed the loss of update ``n_updates``; True once the VAE should be frozen."""
        if n_updates <= self.start or n_updates % self.every:
            return False
        self.history.append(float(loss))
        self.history = self.history[-self.window :]
        if len(self.history) == self.window:
            settled = max(self.history) - min(self.history) <= self.tol
            self.count = self.count + 1 if settled else 0
        return self.count >= self.patience

    def state_dict(self) -> dict:
        """The recorded losses and the counter."""
        return {"history": list(self.history), "count": self.count}

    def load_state_dict(self, state: dict) -> None:
        """Restore what :meth:`state_dict` saved."""
        self.history, self.count = list(state["history"]), int(state["count"])


# --- the critic and the actor --------------------------------------------------------------------


@torch.no_grad()
def behaviour_target_action(
    actor_targ: PerturbationActor,
    vae: VAE,
    next_obs: torch.Tensor,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """a' = π'(x', D(x', z')), z' ~ N(0, I) clipped: the critic's next action stays near the data
    (BCQ, O-RAAC); shape (B, act_dim)."""
    return actor_targ(next_obs, vae.decode(next_obs, generator=generator))


def perturbation_actor_loss(
    actor: PerturbationActor,
    critic: IQNCritic,
    vae: VAE,
    obs: torch.Tensor,
    taus: torch.Tensor,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """−mean_k Z(x, π(x, â); τ_k) with â = D(x, z) a VAE proposal (no gradient through it): minus the
    sampled distorted expectation at the perturbed action (thesis eq. 3.13, O-RAAC)."""
    with torch.no_grad():
        proposed = vae.decode(obs, generator=generator)  # (B, A)
    z = critic(obs, actor(obs, proposed), taus)  # (B, K)
    return -z.mean()


# --- the agent -----------------------------------------------------------------------------------


class ODDACVaR(Checkpointed):
    """Networks, targets, optimisers, generator and VAE state of one O-DDACVaR learner."""

    kind = "oddacvar"
    checkpointed = (
        "actor", "critic", "vae", "actor_targ", "critic_targ", "actor_opt", "critic_opt", "vae_opt",
    )  # fmt: skip

    def __init__(
        self, obs_dim: int, act_dim: int, config: ODDACVaRConfig, seed: int = 0, device=None
    ):
        self._begin(config, seed, device)
        c = config
        self.risk = config.risk
        self.actor = PerturbationActor(obs_dim, act_dim, c.actor_hidden, c.perturbation)
        self.critic = IQNCritic(
            obs_dim, act_dim, hidden=c.critic_hidden, feature_dim=c.critic_features
        )
        self.vae = VAE(obs_dim, act_dim, c.latent_dim, c.vae_hidden)
        for net in (self.actor, self.critic, self.vae):
            net.to(self.device)
        self._targets_and_optimisers("critic", seed)
        self.vae_opt = make_adam(self.vae.parameters(), c.vae_lr)
        self.stopper = VAEStopper()
        self.vae_trainable = c.vae_pretrain_updates == 0
        self.n_vae_updates = 0

    def freeze_vae(self) -> None:
        """Stop training the VAE (it stays as it is for the rest of the run)."""
        self.vae_trainable = False
        self.vae.requires_grad_(False)

    def update_vae(self, batch: Batch) -> dict[str, float]:
        """One VAE step on ``batch`` (thesis eqs. 5.1–5.2)."""
        loss, recon, kl = vae_loss(
            self.vae, batch.obs, batch.act, self.config.kl_weight, self.generator
        )
        gradient_step(self.vae_opt, loss)
        self.n_vae_updates += 1
        return {"vae_loss": loss.item(), "recon_loss": recon.item(), "kl": kl.item()}

    def update(self, batch: Batch) -> dict[str, float]:
        """One O-DDACVaR update: the VAE (while it trains), the critic, and every ``policy_delay``
        steps the actor and the soft target updates."""
        c, g, b = self.config, self.generator, len(batch)
        out: dict[str, float] = {}
        if self.vae_trainable:
            out.update(self.update_vae(batch))
            if c.vae_stop and self.stopper.observe(self.n_updates + 1, out["vae_loss"]):
                self.freeze_vae()
        taus = uniform_taus(b, c.n_taus, g, self.device)  # (B, N)
        tau_primes = uniform_taus(b, c.n_tau_primes, g, self.device)  # (B, N')
        next_act = behaviour_target_action(self.actor_targ, self.vae, batch.next_obs, g)  # (B, A)
        critic_loss = critic_loss_at(
            self.critic, self.critic_targ, batch, taus, tau_primes, next_act, c.gamma,
            c.reward_scale, c.kappa,
        )  # fmt: skip
        out["critic_loss"] = critic_loss.item()
        if critic_step(self, critic_loss, c.policy_delay):
            taus_k = actor_taus(b, c.n_actor_taus, self.risk, g, self.device)  # (B, K)
            with frozen(self.critic):  # the actor's loss only trains the actor
                actor_loss = perturbation_actor_loss(
                    self.actor, self.critic, self.vae, batch.obs, taus_k, g
                )
                gradient_step(self.actor_opt, actor_loss)
            update_targets(self, c.polyak)
            out["actor_loss"] = actor_loss.item()
        return out

    def _obs_tensor(self, obs) -> torch.Tensor:
        obs_t = torch.as_tensor(np.asarray(obs, np.float32), device=self.device)
        return obs_t.reshape(-1, obs_t.shape[-1])  # (n, obs_dim)

    @torch.no_grad()
    def policy(self, obs_t: torch.Tensor) -> torch.Tensor:
        """The deterministic policy π(x, D(x, 0)) on a tensor batch (n, obs_dim) → (n, act_dim)."""
        return self.actor(obs_t, self.vae.decode_mode(obs_t))

    @torch.no_grad()
    def act(self, obs: np.ndarray) -> np.ndarray:
        """π(x, D(x, 0)) for a batch of observations (n, obs_dim) → actions (n, act_dim)."""
        return self.policy(self._obs_tensor(obs)).cpu().numpy()

    @torch.no_grad()
    def quantiles(self, obs: np.ndarray, taus: np.ndarray) -> np.ndarray:
        """The critic's Z(x, π(x); τ) in return units (rewards unscaled): (n, obs_dim), (m,) → (n, m)."""
        obs_t = self._obs_tensor(obs)
        taus_t = torch.as_tensor(np.asarray(taus, np.float32), device=self.device)
        taus_t = taus_t.reshape(1, -1).expand(obs_t.shape[0], -1)  # (n, m)
        z = self.critic(obs_t, self.policy(obs_t), taus_t)  # (n, m)
        return z.cpu().numpy() / self.config.reward_scale

    def state_dict(self) -> dict:
        """Everything needed to resume: networks, targets, optimisers, generator, VAE state."""
        return {
            **super().state_dict(),
            "stopper": self.stopper.state_dict(),
            "vae_trainable": self.vae_trainable,
            "n_vae_updates": self.n_vae_updates,
        }

    def load_state_dict(self, state: dict) -> None:
        """Restore what :meth:`state_dict` saved."""
        super().load_state_dict(state)
        self.stopper.load_state_dict(state["stopper"])
        self.vae_trainable = True
        self.vae.requires_grad_(True)
        if not state["vae_trainable"]:
            self.freeze_vae()
        self.n_vae_updates = int(state["n_vae_updates"])
