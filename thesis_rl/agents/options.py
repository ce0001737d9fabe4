"""This project's options on top of the thesis's DDACVaR (none of them is part of the thesis).

Each option is a field of :class:`DDACVaROptionsConfig` whose default is the thesis's choice, and
:class:`DDACVaROptions` is the thesis's agent with its update rewritten to take them, from the same
functions as :meth:`thesis_rl.agents.ddacvar.DDACVaR.update`; with every option at its default it
computes exactly what the thesis's agent computes.

* **The iterated (nested) target** (``target="nested"``, :func:`nested_td_target`): the critic
  learns r + γ·ρ(Z(x')), the risk measure of the next return instead of its law, so its CVaR is
  the iterated CVaR V(x) = CVaR_α[r + γV(x')] (Ruszczyński 2010), a time-consistent objective.
  Under study; it has not been shown to fix the Car's risk case.
* **The action search** (``search_candidates > 0``, :mod:`thesis_rl.agents.search`): the critic's
  target action is the best of μ'(x') and M sampled actions under the actor's risk measure, and the
  actor is also pulled toward the best of μ(x) and M such actions. With ``critic_features=64`` it
  is the cruise option of chapter 04, which finds the safe cruise at P = 1.
* **The straight-through actor gradient** (``actor_gradient="straight_through"``): the actor's loss
  skips tanh's vanishing derivative, so a saturated actor still follows the critic (a
  straight-through estimator, Bengio et al. 2013; see
  :func:`thesis_rl.agents.common.actor_action`). Under study; not shown to fix the Car.

The static objective has an agent of its own, :mod:`thesis_rl.agents.static`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import torch

from ..nets import Actor, IQNCritic
from ..replay import Batch
from .base import critic_step, update_targets
from .common import actor_action, frozen, gradient_step, smoothed_target_action
from .ddacvar import (
    SINGLE_CONFIG_DEFAULTS,
    DDACVaR,
    DDACVaRConfig,
    actor_taus,
    critic_loss_at,
    iqn_critic_loss,
    uniform_taus,
)
from .search import (
    candidate_actions,
    check_search_settings,
    risk_levels,
    search_actions,
    search_actor_loss,
)

TARGETS = ("distribution", "nested")
ACTOR_GRADIENTS = ("tanh", "straight_through")


@dataclass(frozen=True)
class DDACVaROptionsConfig(DDACVaRConfig):
    """The thesis's hyperparameters plus this project's options; each default is the thesis's."""

    target: str = "distribution"
    """Critic target: "distribution" = r + γZ'(x', a'; τ'), τ' ~ U[0, 1] (thesis eq. 3.2); "nested"
    = r + γ·(the actor's risk measure of Z'(x', a')), an iterated CVaR (Ruszczyński 2010; this
    project, an option under study, not shown to fix the Car)."""
    search_candidates: int = 0
    """M: sampled actions for the action search (0 = thesis: no search). With M > 0 the critic's
    target action is the best of μ'(x') and M stratified uniform actions under the actor's risk
    measure, ranked by the online critic and valued by the target one, and the actor is also pulled
    toward the best of μ(x) and M such actions at x (this project). The searched action replaces the
    smoothed one, so ``target_noise`` is then unused."""
    search_weight: float = 1.0
    """Weight of the actor's pull toward the best candidate (this project)."""
    actor_gradient: str = "tanh"
    """How the actor's loss differentiates its tanh: "tanh" (thesis) or "straight_through", which
    keeps a saturated actor responsive (Bengio et al. 2013; this project, under study, not shown
    to fix the Car)."""

    #: The run hash counts the static objective's settings at their defaults (the single config's).
    RETIRED_FIELDS: ClassVar[dict[str, Any]] = {
        name: SINGLE_CONFIG_DEFAULTS[name]
        for name in ("objective", "threshold_low", "threshold_high", "threshold_init",
                     "threshold_update")
    }  # fmt: skip

    def __post_init__(self):
        super().__post_init__()
        check_search_settings(self.search_candidates, self.search_weight)
        if self.actor_gradient not in ACTOR_GRADIENTS:
            raise ValueError(
                f"actor_gradient must be 'tanh' or 'straight_through', got {self.actor_gradient!r}"
            )
        if self.target not in TARGETS:
            raise ValueError(f"target must be one of {TARGETS}, got {self.target!r}")


@torch.no_grad()
def nested_td_target(
    critic_targ: IQNCritic,
    batch: Batch,
    next_act: torch.Tensor,
    tau_primes: torch.Tensor,
    gamma: float,
    reward_scale: float = 1.0,
) -> torch.Tensor:
    """y = s·r + γ(1 − d)·mean_j Z'(x', a'; τ'_j), shape (B, 1): the iterated target.

    With τ'_j drawn from the actor's distortion (U[0, α] for CVaR_α) the mean is the risk measure of
    the next return, so the critic learns the law of r + γ·ρ(Z(x')) and its CVaR is the iterated
    (nested) CVaR V(x) = CVaR_α[r + γV(x')] (Ruszczyński 2010) instead of the static CVaR of the
    whole return. No gradient flows into the targets.
    """
    next_z = critic_targ(batch.next_obs, next_act, tau_primes).mean(dim=1, keepdim=True)  # (B, 1)
    rew = (reward_scale * batch.rew).unsqueeze(-1)  # (B, 1)
    not_done = (1.0 - batch.done).unsqueeze(-1)  # (B, 1)
    return rew + gamma * not_done * next_z  # (B, 1)


def risk_actor_loss_via(
    actor: Actor,
    critic: IQNCritic,
    obs: torch.Tensor,
    taus: torch.Tensor,
    gradient: str = "tanh",
    pre: torch.Tensor | None = None,
) -> torch.Tensor:
    """The thesis's −mean_k Z(x, μ(x); τ_k) (:func:`~thesis_rl.agents.ddacvar.risk_actor_loss`)
    with tanh differentiated as ``gradient`` says; ``pre``, the actor's pre-activations when already
    computed (see :func:`~thesis_rl.agents.common.actor_action`)."""
    z = critic(obs, actor_action(actor, obs, gradient, pre=pre), taus)  # (B, K)
    return -z.mean()


class DDACVaROptions(DDACVaR):
    """DDACVaR with this project's options (:class:`DDACVaROptionsConfig`)."""

    def __init__(
        self, obs_dim: int, act_dim: int, config: DDACVaROptionsConfig, seed: int = 0, device=None
    ):
        super().__init__(obs_dim, act_dim, config, seed, device)
        self.levels = risk_levels(self.risk, config.n_actor_taus, self.device)  # (1, K)

    @torch.no_grad()
    def searched_action(self, obs: torch.Tensor, center: torch.Tensor) -> torch.Tensor:
        """The best of ``center`` (B, A) and M fresh candidates at ``obs`` under the online critic's
        distorted expectation (:func:`~thesis_rl.agents.search.search_actions`)."""
        m, act_dim = self.config.search_candidates, center.shape[1]
        cands = candidate_actions(m, act_dim, self.generator, self.device)  # (M, A)
        return search_actions(self.critic, obs, center, cands, self.levels)  # (B, A)

    def update(self, batch: Batch) -> dict[str, torch.Tensor]:
        """The thesis's update (:meth:`DDACVaR.update`) with the iterated target, the action search
        and the straight-through actor gradient where the config asks for them."""
        c, g, b = self.config, self.generator, len(batch)
        search, nested = c.search_candidates > 0, c.target == "nested"
        taus = uniform_taus(b, c.n_taus, g, self.device)  # (B, N)
        if nested:  # the next state's risk measure, from the actor's levels
            tau_primes = actor_taus(b, c.n_tau_primes, self.risk, g, self.device)  # (B, N')
        else:
            tau_primes = uniform_taus(b, c.n_tau_primes, g, self.device)  # (B, N')
        if search:  # a' = the best candidate at x' (ranked online, valued by the target)
            next_act = self.searched_action(batch.next_obs, self.actor_targ(batch.next_obs))
        else:
            next_act = smoothed_target_action(
                self.actor_targ, batch.next_obs, c.target_noise, c.target_noise_clip, g
            )  # (B, A)
        if nested:
            target = nested_td_target(
                self.critic_targ, batch, next_act, tau_primes, c.gamma, c.reward_scale
            )  # (B, 1)
            critic_loss = iqn_critic_loss(self.critic, batch, taus, target, c.kappa)
        else:
            critic_loss = critic_loss_at(
                self.critic, self.critic_targ, batch, taus, tau_primes, next_act, c.gamma,
                c.reward_scale, c.kappa,
            )  # fmt: skip
        out = {"critic_loss": critic_loss.detach()}
        if critic_step(self, critic_loss, c.policy_delay):
            taus_k = actor_taus(b, c.n_actor_taus, self.risk, g, self.device)  # (B, K)
            with frozen(self.critic):  # the actor's loss only trains the actor
                pre = self.actor.net(batch.obs)  # (B, A): one forward pass for both losses
                actor_loss = risk_actor_loss_via(
                    self.actor, self.critic, batch.obs, taus_k, c.actor_gradient, pre
                )
                if search and c.search_weight > 0:  # pull μ(x) toward the best candidate at x
                    center = self.actor.max_action * torch.tanh(pre.detach())  # μ(x), (B, A)
                    best = self.searched_action(batch.obs, center)
                    search_loss = search_actor_loss(self.actor, batch.obs, best, pre)
                    actor_loss = actor_loss + c.search_weight * search_loss
                    out["search_loss"] = search_loss.detach()
                gradient_step(self.actor_opt, actor_loss)
            update_targets(self, c.polyak)
            out["actor_loss"] = actor_loss.detach()
        return out
