"""The critic half of DDACVaR on a fixed replay buffer: policy evaluation with the IQN critic.

With the actor taken out of the loop, the critic's update of :meth:`thesis_rl.agents.DDACVaR.update`
learns the return law Z^μ of whatever gives the target action a' (thesis eqs. 3.2–3.3): a fixed
target policy with the config's target smoothing (chapter 03's demo), or a rule of the caller's,
such as the action search of the critic's own CVaR or a cruise plan (chapter 07's critic study).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch
from torch import nn

from ..envs.car import BatchedCar, CarParams, PolicyFn
from ..nets import IQNCritic
from ..replay import ReplayBuffer
from .common import gradient_step, make_adam, make_target, soft_update
from .ddacvar import DDACVaRConfig, iqn_critic_loss, iqn_td_target, uniform_taus

#: a' from the online critic, the next states x' (B, obs_dim) and the study's generator → (B, act_dim)
NextAction = Callable[[IQNCritic, torch.Tensor, torch.Generator], torch.Tensor]


def fresh_critic(config: DDACVaRConfig, buffer: ReplayBuffer, seed: int = 0):
    """An IQN critic for ``buffer``'s shapes initialised from ``seed``, its frozen target, its Adam
    optimiser and a torch generator for the τ's; the buffer's sampling is reseeded too, so a study
    is a function of seed."""
    torch.manual_seed(seed)
    critic = IQNCritic(
        buffer.obs_dim, buffer.act_dim, hidden=config.critic_hidden,
        feature_dim=config.critic_features,
    )  # fmt: skip
    critic_targ = make_target(critic)
    opt = make_adam(critic.parameters(), config.critic_lr)
    gen = torch.Generator().manual_seed(seed + 1)
    buffer.rng = np.random.default_rng(seed + 2)
    return critic, critic_targ, opt, gen


def evaluate_policy_iqn(
    buffer: ReplayBuffer,
    target_actor: nn.Module | None,
    config: DDACVaRConfig,
    n_updates: int,
    seed: int = 0,
    next_action: NextAction | None = None,
) -> tuple[IQNCritic, np.ndarray]:
    """The critic half of DDACVaR with the actor frozen: learn Z^μ of a fixed policy μ from replay.

    Each update draws a minibatch and τ_i, τ'_j ~ U[0, 1], builds y_j = s·r + γ(1 − d)·Z'(x', a'; τ'_j)
    with a' = ``target_actor``(x') plus the config's target smoothing (thesis eq. 3.2), steps Adam on
    the quantile-Huber loss (eq. 3.3) and, every ``policy_delay`` updates, soft-updates Z' with rate
    ``polyak``, exactly as :meth:`thesis_rl.agents.DDACVaR.update` does. ``next_action`` (with
    ``target_actor`` None) gives a' instead, drawn before the levels: ``next_action(critic, x',
    generator)`` (B, act_dim). Returns the critic (its outputs are in reward units ×
    ``reward_scale``) and the loss per update.
    """
    if n_updates < 0:
        raise ValueError(f"n_updates must be ≥ 0, got {n_updates}")
    if (target_actor is None) == (next_action is None):
        raise ValueError("give the target action by exactly one of target_actor and next_action")
    c = config
    if getattr(c, "target", "distribution") != "distribution":
        raise ValueError(
            f"evaluate_policy_iqn learns the return distribution (thesis eq. 3.2); got a config with "
            f"target={c.target!r}: pass target='distribution'"
        )
    critic, critic_targ, opt, gen = fresh_critic(c, buffer, seed)
    losses = np.zeros(n_updates)
    for step in range(n_updates):
        batch = buffer.sample(c.batch_size)
        next_act = None if next_action is None else next_action(critic, batch.next_obs, gen)
        b = len(batch)
        taus = uniform_taus(b, c.n_taus, gen)  # (B, N)
        tau_primes = uniform_taus(b, c.n_tau_primes, gen)  # (B, N')
        target = iqn_td_target(
            critic_targ, target_actor, batch, tau_primes, c.gamma,
            c.target_noise, c.target_noise_clip, c.reward_scale, gen, next_act=next_act,
        )  # fmt: skip  # (B, N')
        loss = iqn_critic_loss(critic, batch, taus, target, c.kappa)
        gradient_step(opt, loss)
        losses[step] = loss.item()
        if (step + 1) % c.policy_delay == 0:
            soft_update(critic, critic_targ, c.polyak)
    return critic, losses


class ConstantActor(nn.Module):
    """μ(x) = a for every state (a = 1: full throttle) as a torch actor (no parameters)."""

    def __init__(self, act: float = 1.0):
        super().__init__()
        if not -1.0 <= act <= 1.0:
            raise ValueError(f"the Car's actions lie in [-1, 1], got {act}")
        self.act = float(act)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """obs (B, 2) → actions (B, 1)."""
        return torch.full((obs.shape[0], 1), self.act, dtype=obs.dtype, device=obs.device)


def noisy_policy(
    policy_fn: PolicyFn, noise_std: float, noise_clip: float | None = None, seed: int = 0
) -> PolicyFn:
    """clip(μ(x) + ε, −1, 1), ε ~ N(0, σ²) drawn afresh each call (clipped to ±noise_clip if given).

    With ``noise_clip`` it is the policy that TD3's target smoothing evaluates; without, a simple
    Gaussian behaviour policy.
    """
    if noise_std < 0:
        raise ValueError(f"noise_std must be ≥ 0, got {noise_std}")
    rng = np.random.default_rng(seed)

    def policy(obs: np.ndarray) -> np.ndarray:
        act = np.asarray(policy_fn(obs), dtype=np.float64).reshape(-1)  # (n,)
        eps = noise_std * rng.standard_normal(act.shape)  # (n,)
        if noise_clip is not None:
            eps = np.clip(eps, -noise_clip, noise_clip)
        return np.clip(act + eps, -1.0, 1.0)

    policy.reset = getattr(policy_fn, "reset", lambda: None)  # type: ignore[attr-defined]
    return policy


def collect_transitions(
    policy_fn: PolicyFn, params: CarParams, n_transitions: int, n_envs: int = 16, seed: int = 0
) -> ReplayBuffer:
    """Fill a replay buffer with ``n_transitions`` Car transitions of a (noisy) behaviour policy.

    ``n_envs`` episodes run side by side (:class:`~thesis_rl.envs.car.BatchedCar`), all restarted
    together once every one has ended; ``done`` marks reaching the goal, not truncation.
    """
    if n_transitions < 1 or n_envs < 1:
        raise ValueError("n_transitions and n_envs must be positive integers")
    buffer = ReplayBuffer(2, 1, capacity=n_transitions, seed=seed)
    env = BatchedCar(params, n_envs, seed=seed)
    obs = env.reset()
    while len(buffer) < n_transitions:
        active = ~env.done  # (n,)
        act = np.clip(np.asarray(policy_fn(obs), dtype=np.float64).reshape(n_envs), -1.0, 1.0)
        next_obs, rew, terminated, _, _ = env.step(act)
        take = np.nonzero(active)[0][: n_transitions - len(buffer)]
        buffer.add(obs[take], act[take], rew[take], next_obs[take], terminated[take])
        obs = next_obs
        if env.all_done:
            _ = getattr(policy_fn, "reset", lambda: None)()
            obs = env.reset()
    return buffer


@torch.no_grad()
def critic_quantiles(critic: IQNCritic, obs, act, levels, reward_scale: float = 1.0) -> np.ndarray:
    """Z(x, a; τ) at one state-action pair and the given levels (L,), in return units → (L,)."""
    obs_t = torch.as_tensor(np.asarray(obs, np.float32)).reshape(1, -1)  # (1, obs_dim)
    act_t = torch.as_tensor(np.asarray(act, np.float32)).reshape(1, -1)  # (1, act_dim)
    taus = torch.as_tensor(np.asarray(levels, np.float32)).reshape(1, -1)  # (1, L)
    return critic(obs_t, act_t, taus)[0].double().numpy() / reward_scale  # (L,)
