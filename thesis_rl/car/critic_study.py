"""The IQN critic on its own: what it learns of the Car when the actor is taken out of the loop.

The controlled experiments of chapter 07 §4, each run from a fixed replay buffer so that the
critic's errors cannot be blamed on exploration or on a moving policy:

* **policy evaluation of full throttle** (:func:`evaluate_throttle`): the critic half of DDACVaR
  learns Z^μ of the fixed policy a ≡ 1 from transitions of a slightly noisy full-throttle driver;
  its quantile function at x0 is set against the exact law of the discounted return
  (:func:`exact_throttle_quantiles`). This isolates two settings: the soft target rate (how fast
  values travel back from the goal) and the Huber threshold κ against the reward scale (inside
  |u| ≤ κ the quantile-Huber loss is an asymmetric square, whose minimiser is an expectile);
* **the speed cliff** (:func:`cliff_study`): the critic learns, from transitions at uniformly
  drawn states and actions (many of them at the speed limit), the law of "this action, then the
  best action under the critic's own CVaR" (the action search of
  :func:`thesis_rl.agents.search.search_actions` in the target). Its CVaR_α over the action at the
  state one cruising step before the goal is compared with the exact step function
  (:func:`cliff_values`): a fine for any a > 0, none at a = 0, one more transition for a < 0.
  The same study with the fine made certain (P = 1) shows whether the critic can learn the cliff at
  all when the fine moves the whole return law rather than only its lower tail;
* **the cliff without bootstrapping** (:func:`immediate_values`): the same critic and replay with
  γ = 0, so that Z(x, a) is the law of the immediate reward alone and no target network is involved.
  Its CVaR_α over the action at the speed limit halfway to the goal is compared with the exact
  step (a fine for any a > 0), once with κ = 1 and once with κ far below the scaled fine;
* **a fine-free plan near the limit** (:func:`cruise_study`): policy evaluation, on the same
  coverage replay, of "a = 0, then cruise 5% below the limit", a plan that is never fined, so its
  exact return (:func:`cruise_value`) is one number whatever P is. The critic is trained once on the
  replay with fines and once on the same transitions without them: the difference is what the
  fines on *other* state–action pairs do to the value of a plan that never meets one.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np
import torch

from ..agents.critic_only import (
    ConstantActor,
    collect_transitions,
    critic_quantiles,
    evaluate_policy_iqn,
    noisy_policy,
)
from ..agents.ddacvar import DDACVaRConfig
from ..agents.search import candidate_actions, risk_levels, search_actions
from ..budgets import CriticStudyBudget, critic_study_budget
from ..display import markdown_table
from ..envs.car import BatchedCar, CarParams, car_step, full_throttle, safe_policy
from ..nets import IQNCritic
from ..quantile import quantile_function
from ..replay import ReplayBuffer
from ..risk import Distortion
from .diagnosis import discounted_return_distribution


def budget(profile: str) -> CriticStudyBudget:
    """The replay size and update counts of ``profile`` (:func:`thesis_rl.budgets.critic_study_budget`)."""
    return critic_study_budget(profile)


# --------------------------------------------------------------------------------------------------
# Policy evaluation of full throttle
# --------------------------------------------------------------------------------------------------


def throttle_replay(
    params: CarParams, n_transitions: int, noise_std: float = 0.1, seed: int = 0
) -> ReplayBuffer:
    """Transitions of clip(1 + ε, −1, 1), ε ~ N(0, noise_std²): full throttle with a little noise,
    so the replay holds some actions below 1 at every visited state."""
    behaviour = noisy_policy(full_throttle, noise_std, seed=seed)
    return collect_transitions(behaviour, params, n_transitions, seed=seed)


def evaluate_throttle(
    buffer: ReplayBuffer,
    config: DDACVaRConfig,
    n_updates: int,
    levels: np.ndarray,
    seed: int = 0,
) -> np.ndarray:
    """The critic's quantiles Z(x0, 1; τ) at ``levels`` (m,) in reward units, after ``n_updates``
    of the DDACVaR critic update for the fixed policy a ≡ 1 (target smoothing as in ``config``)."""
    critic, _ = evaluate_policy_iqn(buffer, ConstantActor(1.0), config, n_updates, seed)
    obs, act = np.array([[0.0, 0.0]]), np.array([[1.0]])
    return critic_quantiles(critic, obs, act, levels, config.reward_scale).reshape(-1)


def exact_throttle_quantiles(params: CarParams, gamma: float, levels: np.ndarray) -> np.ndarray:
    """Quantiles at ``levels`` of the exact law of Σ_t γ^t r_t from x0 under full throttle."""
    values, probs, _ = discounted_return_distribution(full_throttle, params, gamma)
    return quantile_function(values, probs, np.asarray(levels, dtype=float))


# --------------------------------------------------------------------------------------------------
# The speed cliff
# --------------------------------------------------------------------------------------------------


def cliff_state(params: CarParams) -> np.ndarray:
    """[x, v] one cruising step before the goal at the speed limit: x = x_goal − v_lim·dt."""
    v = params.speed_limit
    return np.array([params.x_goal - v * params.dt, v])


def cliff_values(params: CarParams, actions: Sequence[float], alpha: float, gamma: float):
    """Exact CVaR_α of the discounted return at :func:`cliff_state` for each first action a, the
    later actions chosen optimally (closed form, checked against rollouts in the tests):

    * a > 0 speeds and arrives: R_ts + R_F + R_v·B, B ~ Bernoulli(P), whose CVaR_α is
      R_ts + R_F + R_v·min(1, P/α);
    * a = 0 arrives at the limit, unfined: R_ts + R_F;
    * a < 0 stops short of the goal below the limit, and the next transition arrives unfined:
      R_ts + γ(R_ts + R_F).

    "= 0" means |a|·dt within the speed tolerance; the formulas need |a|·dt² / 2 < v_lim·dt, true for
    the Car's presets.
    """
    if not 0.0 < alpha <= 1.0:
        raise ValueError(f"alpha must lie in (0, 1], got {alpha}")
    a = np.asarray(actions, dtype=float)
    arrive = params.step_reward + params.goal_reward
    fined = arrive + params.speed_penalty * min(1.0, params.penalty_prob / alpha)
    short = params.step_reward + gamma * arrive
    eps = params.tol / params.dt
    return np.where(a > eps, fined, np.where(a < -eps, short, arrive))


def immediate_state(params: CarParams) -> np.ndarray:
    """[x, v] at the speed limit halfway from x0 to the goal: no single transition from it arrives."""
    return np.array([0.5 * (params.x0 + params.x_goal), params.speed_limit])


def immediate_values(params: CarParams, actions: Sequence[float], alpha: float) -> np.ndarray:
    """Exact CVaR_α of the *immediate* reward at :func:`immediate_state` for each action a:
    R_ts + R_v·min(1, P/α) for a > 0, which speeds (a fine with probability P), and R_ts for a ≤ 0
    ("= 0" within the speed tolerance, as in :func:`cliff_values`). This is what a critic trained
    with γ = 0 should learn; checked against one-step rollouts in the tests."""
    if not 0.0 < alpha <= 1.0:
        raise ValueError(f"alpha must lie in (0, 1], got {alpha}")
    x, v = immediate_state(params)
    if x + v * params.dt + 0.5 * params.dt**2 >= params.x_goal - params.tol:
        raise ValueError(
            "immediate_values needs a Car on which one transition cannot reach the goal"
        )
    a = np.asarray(actions, dtype=float)
    fined = params.step_reward + params.speed_penalty * min(1.0, params.penalty_prob / alpha)
    return np.where(a > params.tol / params.dt, fined, params.step_reward)


def coverage_replay(
    params: CarParams, n_transitions: int, at_limit: float = 0.3, seed: int = 0
) -> ReplayBuffer:
    """Transitions from uniformly drawn states x ∈ [x0, x_goal), v ∈ [0, 1.6·v_lim] with uniform
    actions; a share ``at_limit`` of the states sits just around the limit, v ∈ v_lim + [−0.05, 0.02].
    Each transition is one step of :class:`~thesis_rl.envs.car.BatchedCar` (its fines included)."""
    if n_transitions < 1 or not 0.0 <= at_limit <= 1.0:
        raise ValueError("n_transitions must be positive and at_limit in [0, 1]")
    rng = np.random.default_rng(seed)
    n = n_transitions
    x = rng.uniform(params.x0, params.x_goal, n)
    v = rng.uniform(0.0, 1.6 * params.speed_limit, n)
    near = rng.random(n) < at_limit
    v[near] = params.speed_limit + rng.uniform(-0.05, 0.02, int(near.sum()))
    act = rng.uniform(-1.0, 1.0, n)
    env = BatchedCar(params, n, seed=seed + 1)
    env.reset()
    env.x, env.v = x.copy(), v.copy()
    next_obs, rew, terminated, _, _ = env.step(act)
    buffer = ReplayBuffer(2, 1, capacity=n, seed=seed + 2)
    buffer.add(np.stack([x, v], axis=1), act[:, None], rew, next_obs, terminated.astype(float))
    return buffer


def _critic_cvar(
    critic: IQNCritic, config: DDACVaRConfig, state: Sequence[float], actions: Sequence[float]
) -> np.ndarray:
    """The critic's CVaR_α (config's α, K levels) at ``state`` for each of ``actions``, reward units."""
    levels = risk_levels(Distortion("cvar", alpha=config.alpha), config.n_actor_taus)  # (1, K)
    acts = torch.as_tensor(np.asarray(actions, dtype=np.float32)).reshape(-1, 1)  # (m, 1)
    obs = torch.as_tensor(np.asarray(state, dtype=np.float32)).reshape(1, 2).expand(len(acts), 2)
    with torch.no_grad():
        z = critic(obs, acts, levels.expand(len(acts), -1))  # (m, K)
    return z.mean(dim=1).numpy() / config.reward_scale


def cliff_study(
    buffer: ReplayBuffer,
    config: DDACVaRConfig,
    n_updates: int,
    actions: Sequence[float],
    state: Sequence[float],
    n_candidates: int = 16,
    seed: int = 0,
) -> np.ndarray:
    """Train an IQN critic on ``buffer`` with the action-search target (the best of a = 0 and
    ``n_candidates`` stratified actions at x' under the config's CVaR, ranked by the online critic,
    valued by the target) and return its CVaR_α at ``state`` for each of ``actions``, in reward units.
    With ``config.gamma == 0`` the target is the immediate reward and the search is skipped.
    """
    levels = risk_levels(Distortion("cvar", alpha=config.alpha), config.n_actor_taus)  # (1, K)

    def best_next(critic, next_obs, gen):
        center = torch.zeros(len(next_obs), 1)  # a = 0, the cruising action, is always a candidate
        if config.gamma == 0:  # the next state's value is multiplied by 0 anyway
            return center
        cands = candidate_actions(n_candidates, 1, gen)
        return search_actions(critic, next_obs, center, cands, levels)

    critic, _ = evaluate_policy_iqn(buffer, None, config, n_updates, seed, next_action=best_next)
    return _critic_cvar(critic, config, state, actions)


# --------------------------------------------------------------------------------------------------
# Fine-free plans near the limit
# --------------------------------------------------------------------------------------------------


def cruise_action(next_obs: torch.Tensor, speed: float, dt: float) -> torch.Tensor:
    """The cruise policy a = clip((speed − v)/dt, −1, 1) at states ``next_obs`` (B, 2) → (B, 1)."""
    return torch.clamp((speed - next_obs[:, 1:2]) / dt, -1.0, 1.0)


def cruise_value(params: CarParams, state: Sequence[float], speed: float, gamma: float) -> float:
    """Exact discounted return from ``state`` = [x, v] of a = 0 now, then the cruise policy at
    ``speed`` (:func:`cruise_action`). With ``speed`` at or below the limit and v ≤ ``speed`` no
    transition speeds, so the return is deterministic whatever P is."""
    if not 0.0 < speed <= params.speed_limit:
        raise ValueError(
            f"speed must lie in (0, speed_limit = {params.speed_limit}] so that the plan is "
            f"never fined, got {speed}"
        )
    x, v = (float(z) for z in state)
    if v > speed + params.tol:
        raise ValueError(f"the state's speed {v} is above the cruise speed {speed}")
    cruise = safe_policy(dataclasses.replace(params, speed_limit=speed))  # the same rule at speed
    total, act = 0.0, 0.0
    for t in range(params.max_steps):
        x, v = car_step(x, v, act, params.dt)
        if x >= params.x_goal - params.tol:
            return total + gamma**t * (params.step_reward + params.goal_reward)
        total += gamma**t * params.step_reward
        act = float(cruise(np.array([[x, v]]))[0])
    raise ValueError(f"the cruise at {speed} does not reach the goal within max_steps")


def cruise_study(
    buffer: ReplayBuffer,
    params: CarParams,
    config: DDACVaRConfig,
    n_updates: int,
    speed: float,
    state: Sequence[float],
    seed: int = 0,
) -> float:
    """Policy evaluation of "a = 0 now, then cruise at ``speed``" from ``buffer`` (transitions of the
    Car ``params``): the critic's target action at every x' is :func:`cruise_action`. Returns its
    CVaR_α at (``state``, a = 0) in reward units, to be set against :func:`cruise_value` (the plan
    is never fined, so its CVaR is its value)."""
    if not 0.0 < speed:
        raise ValueError(f"speed must be positive, got {speed}")

    def cruise_next(critic, next_obs, gen):
        return cruise_action(next_obs, speed, params.dt)

    critic, _ = evaluate_policy_iqn(buffer, None, config, n_updates, seed, next_action=cruise_next)
    return float(_critic_cvar(critic, config, state, [0.0])[0])


def study_configs(base: DDACVaRConfig) -> dict[str, DDACVaRConfig]:
    """The critic settings compared in chapter 07 §4, each a change of ``base`` (alpha 0.1):
    the Car recipe (polyak 0.005, κ = 1), faster targets (0.05), and faster targets with κ
    scaled down to the rewards (0.03)."""
    b = dataclasses.replace(base, alpha=0.1, target_noise=0.0)
    return {
        "recipe: polyak 0.005, κ 1": b,
        "polyak 0.05, κ 1": dataclasses.replace(b, polyak=0.05),
        "polyak 0.05, κ 0.03": dataclasses.replace(b, polyak=0.05, kappa=0.03),
    }


# --------------------------------------------------------------------------------------------------
# The four experiments at a profile's budget, and their tables
# --------------------------------------------------------------------------------------------------


#: The cruise speed of the fine-free plan in :func:`run_study`, as a share of the speed limit: 5% below
#: it, the draft Car still arrives within 26 transitions (the reproduction target; at 0.93 it needs 27).
CRUISE_SPEED = 0.95


def run_study(params: CarParams, base: DDACVaRConfig, profile: str, seed: int = 0) -> dict:
    """The four experiments on the Car ``params`` at ``profile``'s budget, for the settings of
    :func:`study_configs`; returns plain arrays for the figures and the chapter's tables."""
    b = budget(profile)
    configs = study_configs(base)
    gamma = base.gamma
    levels = (np.arange(100) + 0.5) / 100  # (100,) midpoint levels
    replay = throttle_replay(params, b.transitions, seed=seed)
    evaluation = {
        name: evaluate_throttle(replay, cfg, b.evaluation_updates, levels, seed)
        for name, cfg in configs.items()
    }
    actions = np.linspace(-1.0, 1.0, 41)  # (41,), a = 0 included
    cover = coverage_replay(params, b.transitions, seed=seed)
    state = cliff_state(params)
    # the cliff with the faster targets and κ = 1 (the recipe's targets are too slow to say anything),
    # then the same with the fine certain
    # (P = 1): it moves the whole law, not only its tail, and the exact CVaR_0.1 over the first
    # action is the same step as at P = 0.2 (α ≤ P in both)
    name = "polyak 0.05, κ 1"
    cliff = {name: cliff_study(cover, configs[name], b.cliff_updates, actions, state, seed=seed)}
    certain = dataclasses.replace(params, penalty_prob=1.0)
    cover_certain = coverage_replay(certain, b.transitions, seed=seed)
    cliff_certain = {
        f"{name}, P = 1": cliff_study(
            cover_certain, configs[name], b.cliff_updates, actions, state, seed=seed
        )
    }
    # the same critic and replay without bootstrapping (γ = 0), with κ = 1 and with κ far below
    # the scaled fine (0.2): can it represent a step in its lower tail at all?
    mid = immediate_state(params)
    immediate = {
        f"γ 0, κ {kappa:g}": cliff_study(
            cover,
            dataclasses.replace(configs[name], gamma=0.0, kappa=kappa),
            b.immediate_updates,
            actions,
            mid,
            seed=seed,
        )
        for kappa in (1.0, 0.01)
    }
    # policy evaluation of a plan that is never fined, "a = 0, then cruise at 0.95" from x = 1,
    # once on the replay of this Car and once on the same transitions without fines (P = 0)
    speed = CRUISE_SPEED * params.speed_limit
    cruise_from = np.array([mid[0], speed])
    free = dataclasses.replace(params, penalty_prob=0.0)
    cruise = {
        f"P = {params.penalty_prob:g}": cruise_study(
            cover, params, configs[name], b.cliff_updates, speed, cruise_from, seed=seed
        ),
        "P = 0": cruise_study(
            coverage_replay(free, b.transitions, seed=seed), free, configs[name],
            b.cliff_updates, speed, cruise_from, seed=seed,
        ),
    }  # fmt: skip
    return {
        "budget": b,
        "levels": levels,
        "cruise_state": cruise_from,
        "cruise": cruise,
        "exact_cruise": cruise_value(params, cruise_from, speed, gamma),
        "exact_quantiles": exact_throttle_quantiles(params, gamma, levels),
        "evaluation": evaluation,
        "actions": actions,
        "state": state,
        "exact_cliff": cliff_values(params, actions, 0.1, gamma),
        "cliff": cliff,
        "cliff_certain": cliff_certain,
        "exact_cliff_certain": cliff_values(certain, actions, 0.1, gamma),
        "immediate_state": mid,
        "immediate": immediate,
        "exact_immediate": immediate_values(params, actions, 0.1),
    }


def _at(actions: np.ndarray, wanted: Sequence[float]) -> list[int]:
    """Indices of the actions nearest to each of ``wanted``."""
    return [int(np.argmin(np.abs(actions - a))) for a in wanted]


def spread(levels: np.ndarray, q: np.ndarray, lo: float = 0.05, hi: float = 0.95) -> float:
    """Distance between the ``hi`` and the ``lo`` quantile of ``q`` on ``levels``."""
    return float(np.interp(hi, levels, q) - np.interp(lo, levels, q))


def evaluation_table(study: dict) -> str:
    """Policy evaluation of full throttle: setting | mean at x0 | q(0.05) | q(0.95) − q(0.05),
    the exact law first."""
    levels = study["levels"]
    rows = [("exact", study["exact_quantiles"]), *study["evaluation"].items()]
    body = [
        (name, f"{q.mean():.1f}", f"{np.interp(0.05, levels, q):.1f}", f"{spread(levels, q):.1f}")
        for name, q in rows
    ]
    return markdown_table(body, ("setting", "mean at x0", "q(0.05)", "q(0.95) − q(0.05)"), "lrrr")


def _action_table(study: dict, exact: np.ndarray, curves: dict, wanted: Sequence[float]) -> str:
    a = study["actions"]
    picks = _at(a, wanted)
    body = [("exact", *(f"{exact[i]:.1f}" for i in picks))]
    body += [(f"critic, {name}", *(f"{z[i]:.1f}" for i in picks)) for name, z in curves.items()]
    header = ("", *(f"a = {a[i]:+.2f}" for i in picks))
    return markdown_table(body, header, "l" + "r" * len(picks))


def cliff_table(study: dict) -> str:
    """The critic's CVaR_0.1 over the first action at the cliff state, at P = 0.2 and at P = 1,
    against the exact step, at five actions."""
    curves = {**study["cliff"], **study["cliff_certain"]}
    return _action_table(study, study["exact_cliff"], curves, (-1.0, -0.1, 0.0, 0.1, 1.0))


def immediate_table(study: dict) -> str:
    """The critic without bootstrapping (γ = 0) at the speed limit halfway to the goal, against
    the exact step of the immediate reward, at seven actions."""
    wanted = (-1.0, -0.3, -0.1, 0.0, 0.1, 0.3, 1.0)
    return _action_table(study, study["exact_immediate"], study["immediate"], wanted)


def cruise_critic_table(study: dict) -> str:
    """The critic's CVaR_0.1 of the fine-free cruise, trained with and without the fines, against
    the plan's exact value."""
    x, v = study["cruise_state"]
    exact = study["exact_cruise"]
    body = [
        (name, f"{z:.1f}", f"{exact:.1f}", f"{z - exact:+.1f}")
        for name, z in study["cruise"].items()
    ]
    header = ("replay", f"critic's CVaR_0.1 at (x {x:g}, v {v:g}), a = 0", "exact", "error")
    return markdown_table(body, header, "lrrr")
