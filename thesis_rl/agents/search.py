"""The action search: the best of the actor's action and M sampled actions under the critic (this
project; not part of the thesis).

A deterministic policy gradient only sees the critic's slope at μ(x). On the Car a saturated
full-throttle actor sits on a flat stretch of Z(x, ·) while the better action (cruise, a ≤ 0) lies
behind the penalty's cliff at v' = 1, and a critic trained on a' = μ'(x') only learns the value of
the current policy, for which one-step deviations do not pay (chapter 04). A search over sampled
actions sees past both: the critic's target can use the best sampled action at x' (a greedy step
over a finite set, as Q-learning takes over all actions), and the actor can be pulled toward the best
sampled action at x. The agents that use it are :class:`thesis_rl.agents.options.DDACVaROptions`
(ranking by the distorted expectation) and :class:`thesis_rl.agents.static.StaticCVaR` (ranking
by the shortfall below the threshold).
"""

from __future__ import annotations

import torch

from ..draws import uniform
from ..nets import Actor, IQNCritic
from ..risk import Distortion, level_map
from .common import actor_action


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
    u = uniform((m, act_dim), generator, device)  # (M, A)
    u[:, 0] = (torch.arange(m, device=u.device) + u[:, 0]) / m  # one draw per slice
    return (2.0 * u - 1.0) * max_action  # (M, A)


def candidate_values(
    critic: IQNCritic, obs: torch.Tensor, candidates: torch.Tensor, levels: torch.Tensor
) -> torch.Tensor:
    """Z(x_b, c_m; τ_k) for M candidate actions shared by all B states and K levels shared by all
    pairs: ``obs`` (B, obs_dim), ``candidates`` (M, act_dim), ``levels`` (1, K) → (B, M, K).

    Equal to calling the critic on every (x_b, c_m) pair, but cheaper: the joint layer is split into
    its state and action blocks, so the state branch runs once per state, the action branch once per
    candidate and φ(τ) once in all.
    """
    hidden = critic.obs_net[0].out_features
    joint = critic.joint[0]
    w_obs, w_act = joint.weight[:, :hidden], joint.weight[:, hidden:]  # (F, H) each
    s = critic.obs_net(obs) @ w_obs.T + joint.bias  # (B, F)
    a = critic.act_net(candidates) @ w_act.T  # (M, F)
    psi = torch.relu(s.unsqueeze(1) + a.unsqueeze(0))  # (B, M, F)
    phi = critic.head.embed(levels)  # (1, K, F)
    h = psi.unsqueeze(2) * phi.unsqueeze(1)  # (B, M, K, F)
    return critic.head.out(h).squeeze(-1)  # (B, M, K)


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
    Ties keep the actor's action."""
    b = len(obs)
    own = critic(obs, center, levels.expand(b, -1)).mean(dim=1)  # (B,)
    others = candidate_values(critic, obs, candidates, levels).mean(dim=2)  # (B, M)
    best_other, idx = others.max(dim=1)  # (B,), (B,)
    better = (best_other > own).unsqueeze(-1)  # (B, 1)
    return torch.where(better, candidates[idx], center)  # (B, A)


def search_actor_loss(
    actor: Actor, obs: torch.Tensor, best: torch.Tensor, pre: torch.Tensor | None = None
) -> torch.Tensor:
    """½·mean ||μ(x) − a*(x)||², differentiated straight through the actor's tanh so that a saturated
    actor still moves toward the searched action a*(x). ``pre``: see
    :func:`~thesis_rl.agents.common.actor_action`."""
    mu = actor_action(actor, obs, "straight_through", pre=pre)  # (B, A)
    return 0.5 * (mu - best).pow(2).sum(dim=-1).mean()


def check_search_settings(candidates: int, weight: float) -> None:
    """A clear error for an action search that cannot run: M candidates must be an integer ≥ 0
    (0 = no search) and the actor's pull toward the best one a weight ≥ 0."""
    if not isinstance(candidates, int) or candidates < 0:
        raise ValueError(
            f"search_candidates must be an integer ≥ 0 (0 = no action search), got {candidates!r}"
        )
    if weight < 0:
        raise ValueError(f"search_weight must be ≥ 0, got {weight}")
