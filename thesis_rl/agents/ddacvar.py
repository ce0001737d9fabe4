"""DDACVaR: a deterministic actor maximising a distorted expectation (CVaR_α) of an IQN critic.

The algorithm, one update on a replay minibatch (x, a, r, x', d) (thesis §3.1–3.2, with the TD3
ingredients the thesis adopts in §3.3):

1. critic: draw τ_i, τ'_j ~ U[0, 1]; a' = μ'(x') plus clipped Gaussian noise (target smoothing);
   target y_j = r + γ(1 − d)·Z'(x', a'; τ'_j) (thesis eq. 3.2); minimise the quantile-Huber loss
   Σ_i mean_j ρ^κ_{τ_i}(y_j − Z(x, a; τ_i)) (thesis eq. 3.3, Dabney et al. 2018a eq. 3);
2. every ``policy_delay`` critic steps: actor: draw K levels τ_k from the risk distortion
   (for CVaR_α, τ_k ~ U[0, α]) and ascend mean_k Z(x, μ(x); τ_k) (thesis eq. 3.13);
   then soft-update both targets with rate ``polyak``.

The functions below are top level so tests and notebooks can call them on a hand-made batch; the
:class:`DDACVaR` class only holds the networks, optimisers and generator and calls them in order.

Options beyond the thesis, each a :class:`DDACVaRConfig` field whose default is the thesis's
choice: ``reward_scale`` (rewards scaled inside the critic; 0.01 is what lets the Car runs reach
the goal at all), and two options under study that have not been shown to fix the Car's risk case:
``target="nested"`` (an iterated-CVaR critic target) and ``actor_gradient="straight_through"``
(a saturated tanh actor keeps a gradient). ``objective="static"`` optimises the static CVaR of the
whole return instead (Bäuerle & Ott 2011): actor and critic see the state augmented with the
remaining threshold c, and the actor minimises the shortfall E[(c − Z)^+] (see
:func:`shortfall_actor_loss` and :meth:`DDACVaR._update_static`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import torch
from torch import nn

from ..nets import Actor, IQNCritic
from ..quantile import quantile_td_loss
from ..replay import Batch
from ..risk import Distortion, level_map, sample_taus
from .common import (
    actor_action,
    default_device,
    frozen,
    gradient_step,
    make_adam,
    make_target,
    noise_free_action,
    smoothed_target_action,
    soft_update,
)

DISTORTIONS = ("cvar", "wang", "cpw", "power")
TARGETS = ("distribution", "nested")
OBJECTIVES = ("thesis", "static")


@dataclass(frozen=True)
class DDACVaRConfig:
    """Hyperparameters of DDACVaR; each field names the source of its default."""

    alpha: float = 1.0
    """CVaR level of the actor's objective; 1 is the risk-neutral "Mean" agent (thesis)."""
    distortion: str = "cvar"
    """Risk distortion of the actor: cvar, wang, cpw or power (finished thesis §3.5)."""
    eta: float | None = None
    """Parameter of wang/cpw/power; None uses −0.75 / 0.71 / −2 (O-RAAC defaults)."""
    gamma: float = 0.99
    """Discount factor (O-RAAC; the thesis leaves it unstated)."""
    batch_size: int = 128
    """Minibatch size (O-RAAC; the thesis leaves it unstated)."""
    n_taus: int = 32
    """N: levels τ_i for the online critic in the TD loss (thesis)."""
    n_tau_primes: int = 32
    """N': levels τ'_j for the target critic in the TD loss (thesis)."""
    n_actor_taus: int = 8
    """K: levels τ_k for the actor's distorted expectation (thesis)."""
    kappa: float = 1.0
    """Huber threshold κ of the quantile-Huber loss (thesis, Dabney et al. 2018a)."""
    actor_lr: float = 1e-4
    """Adam learning rate of the actor (thesis, O-RAAC)."""
    critic_lr: float = 1e-3
    """Adam learning rate of the critic (thesis, O-RAAC)."""
    polyak: float = 0.005
    """Soft target update rate: θ' ← polyak·θ + (1 − polyak)·θ' (O-RAAC)."""
    policy_delay: int = 2
    """Critic updates per actor and target update (TD3, used by the thesis)."""
    target_noise: float = 0.2
    """Std of the target policy smoothing noise; 0 switches it off (TD3, used by the thesis). Not
    used with ``search_candidates > 0``: the searched action replaces the smoothed one."""
    target_noise_clip: float = 0.5
    """Clip of the target policy smoothing noise (TD3, used by the thesis); unused with the search."""
    reward_scale: float = 1.0
    """Rewards are multiplied by this inside the critic's target (1 = thesis; the Car runs use 0.01)."""
    target: str = "distribution"
    """Critic target: "distribution" = r + γZ'(x', a'; τ'), τ' ~ U[0, 1] (thesis eq. 3.2); "nested" =
    r + γ·(the actor's risk measure of Z'(x', a')), an iterated CVaR (this project; an option under study, not shown to fix the Car)."""
    search_candidates: int = 0
    """M: sampled actions for the action search (0 = thesis: no search). With M > 0 the critic's
    target action is the best of μ'(x') and M stratified uniform actions under the actor's risk
    measure, ranked by the online critic and valued by the target one, and the actor is also pulled
    toward the best of μ(x) and M such actions at x (this project; see :func:`search_actions`)."""
    search_weight: float = 1.0
    """Weight of the actor's pull toward the best candidate (this project)."""
    actor_gradient: str = "tanh"
    """How the actor's loss differentiates its tanh: "tanh" (thesis) or "straight_through", which
    keeps a saturated actor responsive (this project; under study, not shown to fix the Car)."""
    critic_hidden: int = 256
    """Width of the critic's state and action layers (O-RAAC code)."""
    critic_features: int = 16
    """Size of ψ(x, a) and of the cosine embedding φ(τ) (O-RAAC code)."""
    actor_hidden: tuple[int, ...] = (400, 300)
    """Hidden sizes of the tanh actor (O-RAAC code)."""
    objective: str = "thesis"
    """What the actor optimises: "thesis" = the distorted expectation of Z at each state (thesis
    eq. 3.13); "static" = the static CVaR_α of the whole return, on the state augmented with the
    remaining threshold (Bäuerle & Ott 2011; this project, see :func:`shortfall_actor_loss`)."""
    threshold_low: float = -100.0
    """Static objective: lower end of the thresholds c drawn for each replayed transition, in
    return units (this project: below every Car plan that arrives within about 35 transitions)."""
    threshold_high: float = 300.0
    """Static objective: upper end of the drawn thresholds, in return units; the networks see c
    clipped to [threshold_low, threshold_high] (this project: above the Car's goal rewards)."""
    threshold_init: float = 0.0
    """Static objective: the start threshold b before the critic's first estimate (this project)."""
    threshold_update: bool = True
    """Static objective: re-estimate b before each evaluation (Bäuerle & Ott 2011's outer step);
    False holds b at threshold_init, which isolates the inner problem (this project)."""

    def __post_init__(self):
        if not 0.0 < self.alpha <= 1.0:
            raise ValueError(f"alpha must lie in (0, 1] (1 = risk neutral), got {self.alpha}")
        if self.distortion not in DISTORTIONS:
            raise ValueError(f"distortion must be one of {DISTORTIONS}, got {self.distortion!r}")
        for name in ("batch_size", "n_taus", "n_tau_primes", "n_actor_taus", "policy_delay"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be a positive integer, got {getattr(self, name)}")
        if not 0.0 <= self.gamma <= 1.0 or not 0.0 <= self.polyak <= 1.0:
            raise ValueError(
                f"gamma and polyak must lie in [0, 1], got {self.gamma}, {self.polyak}"
            )
        if not isinstance(self.search_candidates, int) or self.search_candidates < 0:
            raise ValueError(
                f"search_candidates must be an integer ≥ 0 (0 = no action search), "
                f"got {self.search_candidates!r}"
            )
        if self.search_weight < 0:
            raise ValueError(f"search_weight must be ≥ 0, got {self.search_weight}")
        if self.kappa < 0:
            raise ValueError(f"kappa must be ≥ 0, got {self.kappa}")
        if self.actor_gradient not in ("tanh", "straight_through"):
            raise ValueError(
                f"actor_gradient must be 'tanh' or 'straight_through', got {self.actor_gradient!r}"
            )
        if self.target not in TARGETS:
            raise ValueError(f"target must be one of {TARGETS}, got {self.target!r}")
        if self.objective not in OBJECTIVES:
            raise ValueError(f"objective must be one of {OBJECTIVES}, got {self.objective!r}")
        if self.objective == "static":
            if self.distortion != "cvar" or self.target != "distribution":
                raise ValueError(
                    "objective='static' optimises CVaR_alpha with the distribution target: "
                    "leave distortion='cvar' and target='distribution'"
                )
            if not self.threshold_low < self.threshold_high:
                raise ValueError(
                    f"threshold_low ({self.threshold_low}) must lie below threshold_high "
                    f"({self.threshold_high})"
                )
        if self.distortion == "cvar" and self.eta is not None:
            raise ValueError("the cvar distortion takes alpha, not eta: leave eta as None")
        object.__setattr__(self, "actor_hidden", tuple(self.actor_hidden))
        _ = self.risk  # builds the Distortion, which checks eta

    @property
    def risk(self) -> Distortion:
        """The actor's distortion as a :class:`thesis_rl.risk.Distortion`."""
        if self.distortion == "cvar":
            return Distortion("cvar", alpha=self.alpha)
        return Distortion(self.distortion, eta=self.eta)


# --- the critic ----------------------------------------------------------------------------------


def uniform_taus(
    batch_size: int, n: int, generator: torch.Generator | None = None, device="cpu"
) -> torch.Tensor:
    """τ ~ U[0, 1] of shape (B, n): the levels of the critic's TD loss (thesis eq. 3.3)."""
    return torch.rand(batch_size, n, generator=generator, device=device)  # (B, n)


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
    nested: bool = False,
    next_act: torch.Tensor | None = None,
) -> torch.Tensor:
    """y_j = s·r + γ(1 − d)·Z'(x', a'; τ'_j) with a' the smoothed target action (thesis eq. 3.2,
    TD3 eq. 14); shape (B, N'). No gradient flows into the targets.

    ``nested=True`` averages over the levels instead: y = s·r + γ(1 − d)·mean_j Z'(x', a'; τ'_j),
    shape (B, 1). With τ'_j drawn from the actor's distortion (U[0, α] for CVaR_α) that mean is the
    risk measure of the next return, so the critic learns the law of r + γ·ρ(Z(x')) and its CVaR is
    the iterated (nested) CVaR V(x) = CVaR_α[r + γV(x')] (Ruszczyński 2010) instead of the static
    CVaR of the whole return.

    ``next_act`` (B, act_dim), when given, replaces the smoothed target action (the action search).
    """
    if next_act is None:
        next_act = smoothed_target_action(
            actor_targ, batch.next_obs, target_noise, target_noise_clip, generator
        )  # (B, act_dim)
    next_z = critic_targ(batch.next_obs, next_act, tau_primes)  # (B, N')
    if nested:
        next_z = next_z.mean(dim=1, keepdim=True)  # (B, 1)
    rew = (reward_scale * batch.rew).unsqueeze(-1)  # (B, 1)
    not_done = (1.0 - batch.done).unsqueeze(-1)  # (B, 1)
    return rew + gamma * not_done * next_z  # (B, N')


def iqn_critic_loss(
    critic: IQNCritic, batch: Batch, taus: torch.Tensor, target: torch.Tensor, kappa: float = 1.0
) -> torch.Tensor:
    """Quantile-Huber TD loss of Z(x, a; τ_i) against the targets y_j (thesis eq. 3.3)."""
    pred = critic(batch.obs, batch.act, taus)  # (B, N)
    return quantile_td_loss(pred, target, taus, kappa)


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
    actor: Actor,
    critic: IQNCritic,
    obs: torch.Tensor,
    taus: torch.Tensor,
    gradient: str = "tanh",
    pre: torch.Tensor | None = None,
) -> torch.Tensor:
    """−mean_k Z(x, μ(x); τ_k): minus the sampled distorted expectation (thesis eq. 3.12–3.13; the
    draft's factor 1/α only rescales the gradient and is left out). ``gradient`` and ``pre``: see
    :func:`~thesis_rl.agents.common.actor_action`."""
    z = critic(obs, actor_action(actor, obs, gradient, pre=pre), taus)  # (B, K)
    return -z.mean()


# --- the action search (this project) ------------------------------------------------------------


def risk_levels(distortion: Distortion | str, k: int, device=None) -> torch.Tensor:
    """K fixed levels β((k + ½)/K), k = 0..K−1, shape (1, K): the midpoint rule for the distorted
    expectation, used to rank candidate actions without sampling noise."""
    u = (torch.arange(k, dtype=torch.float32, device=device) + 0.5) / k  # (K,)
    return level_map(distortion, u).reshape(1, k)  # (1, K)


def candidate_actions(
    m: int,
    act_dim: int,
    generator: torch.Generator | None = None,
    device=None,
    max_action: float = 1.0,
) -> torch.Tensor:
    """M candidate actions shared by a minibatch, (M, act_dim): a stratified uniform sample of the
    action box, one uniform draw in each of M equal slices of the first coordinate (the Car's only
    one) and uniform draws in the others."""
    if m < 1:
        raise ValueError(f"the number of candidate actions must be positive, got {m}")
    u = torch.rand(m, act_dim, generator=generator, device=device)  # (M, A)
    u[:, 0] = (torch.arange(m, device=u.device) + u[:, 0]) / m  # one draw per slice
    return (2.0 * u - 1.0) * max_action  # (M, A)


@torch.no_grad()
def search_actions(
    critic: IQNCritic,
    obs: torch.Tensor,
    center: torch.Tensor,
    candidates: torch.Tensor,
    levels: torch.Tensor,
) -> torch.Tensor:
    """The best of the actor's action ``center`` (B, A) and the shared ``candidates`` (M, A) at each
    state under the critic's distorted expectation mean_k Z(x, c; β_k), ``levels`` (1, K) → (B, A).
    Ties keep the actor's action.

    Why (this project): a deterministic policy gradient only sees the critic's slope at μ(x). On the
    Car a saturated full-throttle actor sits on a flat stretch of Z(x, ·) while the better action
    (cruise, a ≤ 0) lies behind the penalty's cliff at v' = 1, and a critic trained on a' = μ'(x') only
    learns the value of the current policy, for which one-step deviations do not pay (chapter 04). A
    search over sampled actions sees past both.
    """
    b = len(obs)
    own = critic(obs, center, levels.expand(b, -1)).mean(dim=1)  # (B,)
    others = critic.candidate_values(obs, candidates, levels).mean(dim=2)  # (B, M)
    best_other, idx = others.max(dim=1)  # (B,), (B,)
    better = (best_other > own).unsqueeze(-1)  # (B, 1)
    return torch.where(better, candidates[idx], center)  # (B, A)


def search_actor_loss(
    actor: Actor, obs: torch.Tensor, best: torch.Tensor, pre: torch.Tensor | None = None
) -> torch.Tensor:
    """½·mean ||μ(x) − a*(x)||², differentiated straight through the actor's tanh so that a saturated
    actor still moves toward the searched action a*(x) (this project). ``pre``: see
    :func:`~thesis_rl.agents.common.actor_action`."""
    mu = actor_action(actor, obs, "straight_through", pre=pre)  # (B, A)
    return 0.5 * (mu - best).pow(2).sum(dim=-1).mean()


# --- the static CVaR on the augmented state (this project) ---------------------------------------


def augment_obs(obs: torch.Tensor, threshold: torch.Tensor, low: float, high: float, scale: float):
    """[x, v] (B, 2) and thresholds c (B,) in return units → the networks' input [x, v, s·clip(c)]
    (B, 3), with c clipped to [low, high] and scaled like the rewards (s = reward_scale)."""
    c = threshold.clamp(low, high).unsqueeze(-1) * scale  # (B, 1)
    return torch.cat([obs, c], dim=-1)  # (B, 3)


def draw_thresholds(
    batch_size: int, low: float, high: float, generator: torch.Generator | None = None, device=None
) -> torch.Tensor:
    """Thresholds c ~ U[low, high] for a minibatch (B,), in return units.

    c evolves deterministically, c' = (c − r)/γ, so every stored transition is a valid transition
    of the augmented state for every c; drawing c afresh for each replayed transition teaches the
    critic and the actor all thresholds from the same data (threshold relabelling, this project)."""
    u = torch.rand(batch_size, generator=generator, device=device)  # (B,)
    return low + (high - low) * u


def shortfall_actor_loss(
    actor: Actor, critic: IQNCritic, obs: torch.Tensor, threshold: torch.Tensor, taus: torch.Tensor
) -> torch.Tensor:
    """E[(c − Z(s, μ(s)))^+] = mean_i (c − Z(s, μ(s); τ_i))^+, τ_i ~ U[0, 1], at augmented states
    ``obs`` (B, 3) with thresholds ``threshold`` (B,) in the critic's units: the expected shortfall
    of the return-to-go below c, which the actor minimises (Bäuerle & Ott 2011, §3; Lim & Malik 2022,
    eq. 9, with a deterministic actor)."""
    z = critic(obs, actor(obs), taus)  # (B, N)
    return torch.relu(threshold.unsqueeze(-1) - z).mean()


@torch.no_grad()
def search_shortfall_actions(
    critic: IQNCritic,
    obs: torch.Tensor,
    center: torch.Tensor,
    candidates: torch.Tensor,
    levels: torch.Tensor,
    threshold: torch.Tensor,
) -> torch.Tensor:
    """The action search of the static objective: the best of ``center`` (B, A) and the shared
    ``candidates`` (M, A) at augmented states ``obs`` (B, 3) by the smallest shortfall
    mean_k (c − Z(s, a; β_k))^+ below each state's threshold ``threshold`` (B,), ``levels``
    (1, K) spread over [0, 1] → (B, A). Ties keep ``center``. Choosing the next action this way is
    the greedy step of the augmented MDP, as in Lim & Malik (2022, Algorithm 1), over sampled
    actions instead of a finite action set."""
    b = len(obs)
    thr = threshold.reshape(b, 1)  # (B, 1)
    own = torch.relu(thr - critic(obs, center, levels.expand(b, -1))).mean(dim=1)  # (B,)
    others = critic.candidate_values(obs, candidates, levels)  # (B, M, K)
    short = torch.relu(thr.unsqueeze(-1) - others).mean(dim=2)  # (B, M)
    best_other, idx = short.min(dim=1)  # (B,), (B,)
    better = (best_other < own).unsqueeze(-1)  # (B, 1)
    return torch.where(better, candidates[idx], center)  # (B, A)


def var_threshold(agent: DDACVaR, start_obs: np.ndarray) -> float:
    """VaR_α of the critic's law at the start state under the current threshold b:
    Z(x0, b, μ(x0, b); α) in return units. With b set to it, b − E[(b − G)^+]/α is the
    Rockafellar–Uryasev bound at its maximiser for the current policy's law (Bäuerle & Ott 2011,
    the outer step of their alternating optimisation)."""
    q = agent.quantiles(np.asarray(start_obs, np.float32), np.array([agent.config.alpha]))
    return float(q.reshape(-1)[0])


# --- the agent -----------------------------------------------------------------------------------


class DDACVaR:
    """Networks, targets, optimisers and generator of one DDACVaR learner."""

    kind = "ddacvar"

    def __init__(
        self, obs_dim: int, act_dim: int, config: DDACVaRConfig, seed: int = 0, device=None
    ):
        self.config = config
        self.risk = config.risk
        self.device = torch.device(device) if device is not None else default_device()
        torch.manual_seed(seed)  # network initialisation
        self.static = config.objective == "static"
        net_obs = obs_dim + 1 if self.static else obs_dim  # the static objective adds c
        self.actor = Actor(net_obs, act_dim, config.actor_hidden).to(self.device)
        self.critic = IQNCritic(
            net_obs, act_dim, hidden=config.critic_hidden, feature_dim=config.critic_features
        ).to(self.device)
        self.actor_targ = make_target(self.actor)
        self.critic_targ = make_target(self.critic)
        self.actor_opt = make_adam(self.actor.parameters(), config.actor_lr)
        self.critic_opt = make_adam(self.critic.parameters(), config.critic_lr)
        self.generator = torch.Generator(device=self.device)
        self.generator.manual_seed(seed + 1)
        self.levels = risk_levels(self.risk, config.n_actor_taus, self.device)  # (1, K)
        self.n_updates = 0
        self.threshold = float(config.threshold_init)  # b: the static objective's start threshold
        if self.static:  # the search's levels for the shortfall: midpoints of [0, 1]
            self.shortfall_levels = risk_levels("neutral", 4 * config.n_actor_taus, self.device)

    def update(self, batch: Batch) -> dict[str, torch.Tensor]:
        """One critic step; every ``policy_delay`` steps also one actor step and the soft updates.
        Returns the losses as detached 0-d tensors (reading them out would wait for the device)."""
        if self.static:
            return self._update_static(batch)
        c, g, b = self.config, self.generator, len(batch)
        taus = uniform_taus(b, c.n_taus, g, self.device)  # (B, N)
        nested = c.target == "nested"
        if nested:  # the next state's risk measure, from the actor's levels
            tau_primes = actor_taus(b, c.n_tau_primes, self.risk, g, self.device)  # (B, N')
        else:
            tau_primes = uniform_taus(b, c.n_tau_primes, g, self.device)  # (B, N')
        next_act = None
        if (
            c.search_candidates > 0
        ):  # a' = the best candidate at x' (ranked online, valued by targets)
            with torch.no_grad():
                center = self.actor_targ(batch.next_obs)  # (B, A)
                cands = candidate_actions(c.search_candidates, center.shape[1], g, self.device)
                next_act = search_actions(self.critic, batch.next_obs, center, cands, self.levels)
        target = iqn_td_target(
            self.critic_targ, self.actor_targ, batch, tau_primes, c.gamma,
            c.target_noise, c.target_noise_clip, c.reward_scale, g, nested, next_act,
        )  # fmt: skip  # (B, N') or (B, 1)
        critic_loss = iqn_critic_loss(self.critic, batch, taus, target, c.kappa)
        gradient_step(self.critic_opt, critic_loss)
        self.n_updates += 1
        out = {"critic_loss": critic_loss.detach()}
        if self.n_updates % c.policy_delay == 0:
            taus_k = actor_taus(b, c.n_actor_taus, self.risk, g, self.device)  # (B, K)
            with frozen(self.critic):  # the actor's loss only trains the actor
                pre = self.actor.net(batch.obs)  # (B, A): one forward pass for both losses
                actor_loss = risk_actor_loss(
                    self.actor, self.critic, batch.obs, taus_k, c.actor_gradient, pre
                )
                if c.search_candidates > 0 and c.search_weight > 0:
                    center = self.actor.max_action * torch.tanh(pre.detach())  # μ(x), (B, A)
                    cands = candidate_actions(c.search_candidates, center.shape[1], g, self.device)
                    best = search_actions(self.critic, batch.obs, center, cands, self.levels)
                    search_loss = search_actor_loss(self.actor, batch.obs, best, pre)
                    actor_loss = actor_loss + c.search_weight * search_loss
                    out["search_loss"] = search_loss.detach()
                gradient_step(self.actor_opt, actor_loss)
            soft_update(self.critic, self.critic_targ, c.polyak)
            soft_update(self.actor, self.actor_targ, c.polyak)
            out["actor_loss"] = actor_loss.detach()
        return out

    def _update_static(self, batch: Batch) -> dict[str, torch.Tensor]:
        """The update of the static objective: the same critic step on the augmented state
        (x, v, c) with a fresh threshold c ~ U[threshold_low, threshold_high] per transition and
        c' = (c − r)/γ, and an actor step on the shortfall E[(c − Z)^+] (this project)."""
        c, g, b = self.config, self.generator, len(batch)
        lo, hi, scale = c.threshold_low, c.threshold_high, c.reward_scale
        thr = draw_thresholds(b, lo, hi, g, self.device)  # (B,) return units
        next_thr = (thr - batch.rew) / c.gamma  # (B,)
        aug = Batch(
            augment_obs(batch.obs, thr, lo, hi, scale), batch.act, batch.rew,
            augment_obs(batch.next_obs, next_thr, lo, hi, scale), batch.done,
        )  # fmt: skip
        taus = uniform_taus(b, c.n_taus, g, self.device)  # (B, N)
        tau_primes = uniform_taus(b, c.n_tau_primes, g, self.device)  # (B, N')
        next_act = None
        if c.search_candidates > 0:  # a' = the candidate with the least shortfall below c'
            center = self.actor_targ(aug.next_obs)  # (B, A)
            cands = candidate_actions(c.search_candidates, center.shape[1], g, self.device)
            next_c = next_thr.clamp(lo, hi) * scale  # (B,) as the networks see it
            next_act = search_shortfall_actions(
                self.critic, aug.next_obs, center, cands, self.shortfall_levels, next_c
            )
        target = iqn_td_target(
            self.critic_targ, self.actor_targ, aug, tau_primes, c.gamma,
            c.target_noise, c.target_noise_clip, scale, g, next_act=next_act,
        )  # fmt: skip  # (B, N')
        critic_loss = iqn_critic_loss(self.critic, aug, taus, target, c.kappa)
        gradient_step(self.critic_opt, critic_loss)
        self.n_updates += 1
        out = {"critic_loss": critic_loss.detach()}
        if self.n_updates % c.policy_delay == 0:
            with frozen(self.critic):
                actor_loss = self._static_actor_loss(aug.obs, thr * scale, out)
                gradient_step(self.actor_opt, actor_loss)
            for net, targ in ((self.critic, self.critic_targ), (self.actor, self.actor_targ)):
                soft_update(net, targ, c.polyak)
            out["actor_loss"] = actor_loss.detach()
        return out

    def _static_actor_loss(self, obs: torch.Tensor, thr: torch.Tensor, out: dict) -> torch.Tensor:
        """The static actor's loss at augmented states ``obs`` (B, 3) with scaled thresholds
        ``thr`` (B,): the shortfall, plus the pull toward the searched action when searching."""
        c, g, b = self.config, self.generator, len(obs)
        levels = uniform_taus(b, c.n_taus, g, self.device)  # (B, N)
        loss = shortfall_actor_loss(self.actor, self.critic, obs, thr, levels)
        if c.search_candidates > 0 and c.search_weight > 0:
            with torch.no_grad():
                center = self.actor(obs)  # (B, A)
            cands = candidate_actions(c.search_candidates, center.shape[1], g, self.device)
            best = search_shortfall_actions(
                self.critic, obs, center, cands, self.shortfall_levels, thr
            )
            pull = search_actor_loss(self.actor, obs, best)
            out["search_loss"] = pull.detach()
            loss = loss + c.search_weight * pull
        return loss

    def _net_obs(self, obs: np.ndarray) -> torch.Tensor:
        """Observations as the networks' input (n, ·): the static objective takes [x, v, c] (n, 3),
        or [x, v] (n, 2) with c = the current threshold b."""
        obs_t = torch.as_tensor(np.asarray(obs, np.float32), device=self.device)
        if not self.static:
            return obs_t.reshape(-1, obs_t.shape[-1])
        obs_t = obs_t.reshape(-1, obs_t.shape[-1])  # (n, 2) or (n, 3)
        if obs_t.shape[1] == 2:
            thr = torch.full((obs_t.shape[0],), self.threshold, device=self.device)
        else:
            thr, obs_t = obs_t[:, 2], obs_t[:, :2]
        c = self.config
        return augment_obs(obs_t, thr, c.threshold_low, c.threshold_high, c.reward_scale)

    def evaluation_policy(self):
        """The noise-free policy to evaluate: :meth:`act` for the thesis's objective; for the
        static one a :class:`~thesis_rl.envs.car.ThresholdPolicy` that starts at b and tracks c."""
        if not self.static:
            return self.act
        from ..envs.car import ThresholdPolicy

        return ThresholdPolicy(self.act, self.threshold, self.config.gamma)

    def update_threshold(self, start_obs: np.ndarray) -> float:
        """Static objective: b ← VaR_α of the critic's law at the start state (:func:`var_threshold`),
        clipped to [threshold_low, threshold_high] (unless ``threshold_update`` is False); returns
        the new b."""
        c = self.config
        if c.threshold_update:
            self.threshold = float(np.clip(var_threshold(self, start_obs), c.threshold_low,
                                           c.threshold_high))  # fmt: skip
        return self.threshold

    @torch.no_grad()
    def act(self, obs: np.ndarray) -> np.ndarray:
        """μ(x) for a batch of observations (n, obs_dim) → actions (n, act_dim), noise-free."""
        if self.static:
            return self.actor(self._net_obs(obs)).cpu().numpy()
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
        obs_t = torch.as_tensor(np.asarray(obs, np.float32), device=self.device)
        obs_t = obs_t.reshape(-1, obs_t.shape[-1])  # (n, obs_dim)
        if self.static:
            obs_t = self._net_obs(obs)  # (n, 3)
        if act is None:
            act_t = self.actor(obs_t)  # (n, act_dim)
        else:
            act_t = torch.as_tensor(np.asarray(act, np.float32), device=self.device)
            act_t = act_t.reshape(obs_t.shape[0], -1)  # (n, act_dim)
        taus_t = torch.as_tensor(np.asarray(taus, np.float32), device=self.device)
        taus_t = taus_t.reshape(1, -1).expand(obs_t.shape[0], -1)  # (n, m)
        z = self.critic(obs_t, act_t, taus_t)  # (n, m)
        return z.cpu().numpy() / self.config.reward_scale

    def state_dict(self) -> dict:
        """Everything needed to resume: networks, targets, optimisers, generator, counter."""
        return {
            "config": asdict(self.config),
            "actor": self.actor.state_dict(),
            "critic": self.critic.state_dict(),
            "actor_targ": self.actor_targ.state_dict(),
            "critic_targ": self.critic_targ.state_dict(),
            "actor_opt": self.actor_opt.state_dict(),
            "critic_opt": self.critic_opt.state_dict(),
            "generator": self.generator.get_state(),
            "n_updates": self.n_updates,
            "threshold": self.threshold,
        }

    def load_state_dict(self, state: dict) -> None:
        """Restore what :meth:`state_dict` saved."""
        for name in ("actor", "critic", "actor_targ", "critic_targ", "actor_opt", "critic_opt"):
            module: nn.Module = getattr(self, name)
            module.load_state_dict(state[name])
        self.generator.set_state(state["generator"])
        self.n_updates = int(state["n_updates"])
        self.threshold = float(state.get("threshold", self.config.threshold_init))
