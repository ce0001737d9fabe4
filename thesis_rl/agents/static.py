"""The static CVaR of the whole return, on the state augmented with the remaining threshold (this
project, after Bäuerle and Ott 2011 and Lim and Malik 2022; not part of the thesis).

The thesis's actor ascends the distorted expectation of Z at every replayed state (thesis eq. 3.13),
which is not the CVaR of the return from the start state that the thesis reports (eq. 3.9). That one
is the value of an ordinary control problem on an augmented state (Bäuerle and Ott 2011):

    CVaR_α(G) = max_b { b − E[(b − G)^+]/α },

and for a fixed b the shortfall E[(b − G)^+] is minimised by a policy that sees, besides x, the
threshold still to be reached, c, which starts at b and becomes c' = (c − r)/γ after each reward.
:class:`StaticCVaR` learns that policy with the thesis's building blocks:

1. critic: the same quantile-Huber step as the thesis's (thesis eq. 3.2–3.3) on the augmented states
   (x, c) and (x', c'), with a fresh threshold c ~ U[threshold_low, threshold_high] drawn for each
   replayed transition (c evolves deterministically, so every stored transition is a transition of
   the augmented state for every c);
2. every ``policy_delay`` steps: actor: minimise the shortfall mean_i (c − Z((x, c), μ(x, c); τ_i))^+
   (Lim and Malik 2022, eq. 9, with a deterministic actor); soft target updates;
3. before each evaluation: b ← VaR_α of the critic's law at the start state, the outer step of
   Bäuerle and Ott's alternating maximisation (:meth:`StaticCVaR.update_threshold`).

With ``search_candidates > 0`` the critic's target action and the actor's pull use the action search
(:mod:`thesis_rl.agents.search`) ranked by the shortfall below the threshold, the greedy step of the
augmented MDP as in Lim and Malik (2022, Algorithm 1) over sampled actions.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch

from ..draws import uniform
from ..envs.car import ThresholdPolicy
from ..nets import Actor, IQNCritic
from ..replay import Batch
from .base import critic_step, update_targets
from .common import frozen, gradient_step
from .ddacvar import (
    SINGLE_CONFIG_DEFAULTS,
    DDACVaR,
    DDACVaRConfig,
    iqn_critic_loss,
    iqn_td_target,
    uniform_taus,
)
from .search import (
    candidate_actions,
    candidate_values,
    check_search_settings,
    risk_levels,
    search_actor_loss,
)


@dataclass(frozen=True)
class StaticCVaRConfig(DDACVaRConfig):
    """The thesis's hyperparameters plus the static objective's settings (this project)."""

    search_candidates: int = 0
    """M: sampled actions for the action search ranked by the shortfall (0 = no search; this
    project). The searched action replaces the smoothed target action."""
    search_weight: float = 1.0
    """Weight of the actor's pull toward the candidate with the least shortfall (this project)."""
    threshold_low: float = -100.0
    """Lower end of the thresholds c drawn for each replayed transition, in return units (this
    project: below every Car plan that arrives within about 35 transitions)."""
    threshold_high: float = 300.0
    """Upper end of the drawn thresholds, in return units; the networks see c clipped to
    [threshold_low, threshold_high] (this project: above the Car's goal rewards)."""
    threshold_init: float = 0.0
    """The start threshold b before the critic's first estimate (this project)."""
    threshold_update: bool = True
    """Re-estimate b before each evaluation (Bäuerle and Ott 2011's outer step); False holds b at
    threshold_init, which isolates the inner problem (this project)."""

    #: The run hash counts the options it does not have at the single config's defaults, and
    #: ``objective`` as "static".
    RETIRED_FIELDS: ClassVar[dict[str, Any]] = {
        "target": SINGLE_CONFIG_DEFAULTS["target"],
        "actor_gradient": SINGLE_CONFIG_DEFAULTS["actor_gradient"],
        "objective": "static",
    }

    def __post_init__(self):
        super().__post_init__()
        if self.distortion != "cvar":
            raise ValueError(
                "the static objective optimises CVaR_alpha: leave distortion='cvar' "
                f"(got {self.distortion!r})"
            )
        check_search_settings(self.search_candidates, self.search_weight)
        if not self.threshold_low < self.threshold_high:
            raise ValueError(
                f"threshold_low ({self.threshold_low}) must lie below threshold_high "
                f"({self.threshold_high})"
            )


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
    u = uniform(batch_size, generator, device)  # (B,)
    return low + (high - low) * u


def shortfall_actor_loss(
    actor: Actor, critic: IQNCritic, obs: torch.Tensor, threshold: torch.Tensor, taus: torch.Tensor
) -> torch.Tensor:
    """E[(c − Z(s, μ(s)))^+] = mean_i (c − Z(s, μ(s); τ_i))^+, τ_i ~ U[0, 1], at augmented states
    ``obs`` (B, 3) with thresholds ``threshold`` (B,) in the critic's units: the expected shortfall
    of the return-to-go below c, which the actor minimises (Bäuerle and Ott 2011, §3; Lim and Malik
    2022, eq. 9, with a deterministic actor)."""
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
    the greedy step of the augmented MDP, as in Lim and Malik (2022, Algorithm 1), over sampled
    actions instead of a finite action set."""
    b = len(obs)
    thr = threshold.reshape(b, 1)  # (B, 1)
    own = torch.relu(thr - critic(obs, center, levels.expand(b, -1))).mean(dim=1)  # (B,)
    others = candidate_values(critic, obs, candidates, levels)  # (B, M, K)
    short = torch.relu(thr.unsqueeze(-1) - others).mean(dim=2)  # (B, M)
    best_other, idx = short.min(dim=1)  # (B,), (B,)
    better = (best_other < own).unsqueeze(-1)  # (B, 1)
    return torch.where(better, candidates[idx], center)  # (B, A)


def var_threshold(agent: StaticCVaR, start_obs: np.ndarray) -> float:
    """VaR_α of the critic's law at the start state under the current threshold b:
    Z(x0, b, μ(x0, b); α) in return units. With b set to it, b − E[(b − G)^+]/α is the
    Rockafellar–Uryasev bound at its maximiser for the current policy's law (Bäuerle and Ott 2011,
    the outer step of their alternating optimisation)."""
    q = agent.quantiles(np.asarray(start_obs, np.float32), np.array([agent.config.alpha]))
    return float(q.reshape(-1)[0])


class StaticCVaR(DDACVaR):
    """The static-CVaR learner: the thesis's networks on the augmented state (x, c), the threshold
    b of the evaluation policy, and the update of the module docstring."""

    static = True

    def __init__(
        self, obs_dim: int, act_dim: int, config: StaticCVaRConfig, seed: int = 0, device=None
    ):
        super().__init__(obs_dim + 1, act_dim, config, seed, device)  # the networks also see c
        self.threshold = float(config.threshold_init)  # b, the start threshold
        # the search's levels for the shortfall: midpoints of [0, 1]
        self.shortfall_levels = risk_levels("neutral", 4 * config.n_actor_taus, self.device)

    def update(self, batch: Batch) -> dict[str, torch.Tensor]:
        """The thesis's critic step on the augmented state (x, c) with a fresh threshold
        c ~ U[threshold_low, threshold_high] per transition and c' = (c − r)/γ; every
        ``policy_delay`` steps an actor step on the shortfall E[(c − Z)^+], then the soft target
        updates."""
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
        next_act = None  # the smoothed target action, unless searching
        if c.search_candidates > 0:  # a' = the candidate with the least shortfall below c'
            next_c = next_thr.clamp(lo, hi) * scale  # (B,) as the networks see it
            next_act = self.searched_action(aug.next_obs, self.actor_targ(aug.next_obs), next_c)
        target = iqn_td_target(
            self.critic_targ, self.actor_targ, aug, tau_primes, c.gamma,
            c.target_noise, c.target_noise_clip, scale, g, next_act=next_act,
        )  # fmt: skip  # (B, N')
        critic_loss = iqn_critic_loss(self.critic, aug, taus, target, c.kappa)
        out = {"critic_loss": critic_loss.detach()}
        if critic_step(self, critic_loss, c.policy_delay):
            with frozen(self.critic):  # the actor's loss only trains the actor
                levels = uniform_taus(b, c.n_taus, g, self.device)  # (B, N)
                thr_z = thr * scale  # (B,) in the critic's units
                actor_loss = shortfall_actor_loss(self.actor, self.critic, aug.obs, thr_z, levels)
                if c.search_candidates > 0 and c.search_weight > 0:
                    with torch.no_grad():
                        center = self.actor(aug.obs)  # (B, A)
                    best = self.searched_action(aug.obs, center, thr_z)
                    search_loss = search_actor_loss(self.actor, aug.obs, best)
                    out["search_loss"] = search_loss.detach()
                    actor_loss = actor_loss + c.search_weight * search_loss
                gradient_step(self.actor_opt, actor_loss)
            update_targets(self, c.polyak)
            out["actor_loss"] = actor_loss.detach()
        return out

    @torch.no_grad()
    def searched_action(
        self, obs: torch.Tensor, center: torch.Tensor, threshold: torch.Tensor
    ) -> torch.Tensor:
        """The best of ``center`` (B, A) and M fresh candidates at the augmented states ``obs`` by
        the least shortfall below ``threshold`` (B,) in the critic's units."""
        m, act_dim = self.config.search_candidates, center.shape[1]
        cands = candidate_actions(m, act_dim, self.generator, self.device)  # (M, A)
        return search_shortfall_actions(
            self.critic, obs, center, cands, self.shortfall_levels, threshold
        )

    def obs_tensor(self, obs: np.ndarray) -> torch.Tensor:
        """Observations as the networks' input (n, 3): [x, v, c] as given, or [x, v] (n, 2) with
        c = the current threshold b."""
        obs_t = super().obs_tensor(obs)  # (n, 2) or (n, 3)
        if obs_t.shape[1] == 2:
            thr = torch.full((obs_t.shape[0],), self.threshold, device=self.device)
        else:
            thr, obs_t = obs_t[:, 2], obs_t[:, :2]
        c = self.config
        return augment_obs(obs_t, thr, c.threshold_low, c.threshold_high, c.reward_scale)

    @torch.no_grad()
    def act(self, obs: np.ndarray) -> np.ndarray:
        """μ(x, c) for observations [x, v] (c = b) or [x, v, c] → actions (n, act_dim), noise-free."""
        return self.actor(self.obs_tensor(obs)).cpu().numpy()

    def evaluation_policy(self):
        """The noise-free policy to evaluate: a :class:`~thesis_rl.envs.car.ThresholdPolicy` that
        starts at b and tracks c."""
        return ThresholdPolicy(self.act, self.threshold, self.config.gamma)

    def update_threshold(self, start_obs: np.ndarray) -> float:
        """b ← VaR_α of the critic's law at the start state (:func:`var_threshold`), clipped to
        [threshold_low, threshold_high] (unless ``threshold_update`` is False); returns the new b."""
        c = self.config
        if c.threshold_update:
            self.threshold = float(np.clip(var_threshold(self, start_obs), c.threshold_low,
                                           c.threshold_high))  # fmt: skip
        return self.threshold

    def state_dict(self) -> dict:
        """The thesis agent's state and the threshold b."""
        return {**super().state_dict(), "threshold": self.threshold}

    def load_state_dict(self, state: dict) -> None:
        """Restore what :meth:`state_dict` saved."""
        super().load_state_dict(state)
        self.threshold = float(state.get("threshold", self.config.threshold_init))
