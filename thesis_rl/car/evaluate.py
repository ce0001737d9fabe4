"""Evaluation of a Car policy: sampled, exact, and what the critic itself believes.

Three views of one deterministic policy μ on the Car:

* **sampled**: noise-free batched rollouts (``BatchedCar``) give the returns of ``n_episodes``
  episodes; from them the mean, CVaR_α (the exact fractional-tail estimator of ``risk.cvar``), speeding
  steps per episode, transitions to the goal and a return histogram;
* **exact**: the penalty never changes the dynamics, so μ's return is R_F·[reached] + R_ts·T + R_v·K
  with K ~ Binomial(n, P) and its distribution is known exactly (``policy_return_distribution``);
* **critic**: the critic's quantile function Z(x0, μ(x0); τ) at the start state and its tail mean
  CVaR_α ≈ (1/α)∫_0^α Z(x0, μ(x0); τ) dτ (the draft's eq. 6.1), here by the midpoint rule on a fixed
  grid of levels instead of random τ's, so the logged curve carries no sampling noise.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np

from .. import speed
from ..envs.car import CarParams, ThresholdPolicy, rollout_policy
from ..envs.car_exact import (
    exact_stats,
    policy_return_distribution,
    threshold_return_distribution,
    trajectory,
)
from ..quantile import quantile_function, quantile_midpoints
from ..risk import cvar

PolicyFn = Callable[[np.ndarray], np.ndarray]


class _distinct_rows:
    """A deterministic policy evaluated once per distinct observation and broadcast back.

    The penalty never moves the car, so every noise-free episode sits in the same state: the network
    then runs on one row instead of thousands, with the same actions.
    """

    def __init__(self, policy_fn: PolicyFn):
        self.policy_fn = policy_fn

    def reset(self) -> None:
        reset = getattr(self.policy_fn, "reset", None)
        if callable(reset):
            reset()

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs)
        flat = obs.reshape(len(obs), -1)  # (n, d)
        if not speed.use_reference() and len(flat) > 1 and (flat == flat[0]).all():
            # noise-free episodes all sit in one state: one row, no sort (the usual case)
            act = np.asarray(self.policy_fn(flat[:1]))
            return np.repeat(act.reshape(1, -1), len(flat), axis=0)
        rows, inverse = np.unique(flat, axis=0, return_inverse=True)
        act = np.asarray(self.policy_fn(rows.astype(obs.dtype)))
        return act.reshape(len(rows), -1)[inverse.reshape(-1)]


def evaluate_policy(
    policy_fn: PolicyFn, params: CarParams, n_episodes: int, seed: int, alpha: float = 0.1
) -> dict:
    """Noise-free rollouts of ``policy_fn``: mean return, CVaR_α, speeding steps, transitions."""
    if n_episodes < 1:
        raise ValueError(f"n_episodes must be a positive integer, got {n_episodes}")
    if isinstance(policy_fn, ThresholdPolicy):  # rows differ by their thresholds, not per episode
        distinct = dataclasses.replace(policy_fn, act_fn=_distinct_rows(policy_fn.act_fn))
    else:
        distinct = _distinct_rows(policy_fn)
    out = rollout_policy(distinct, params, n_episodes, seed)
    returns = np.asarray(out["returns"], dtype=float)  # (n_episodes,)
    return {
        "mean": float(returns.mean()),
        "cvar": float(cvar(returns, alpha)),
        "speeding": float(np.mean(out["speeding_steps"])),
        "transitions": float(np.mean(out["transitions"])),
        "reached": float(np.mean(out["reached_goal"])),
        "returns": returns,
    }


def exact_policy_stats(
    policy_fn: PolicyFn, params: CarParams, alpha: float = 0.1, max_branches: int = 1 << 14
) -> dict:
    """The exact mean and CVaR_α of the deterministic policy's return (binomial penalty count).

    A :class:`~thesis_rl.envs.car.ThresholdPolicy` gets its law from its tree of fines; where
    that needs more than ``max_branches`` branches, mean and CVaR are None."""
    if isinstance(policy_fn, ThresholdPolicy):
        law = threshold_return_distribution(policy_fn, params, max_branches)
        if law is None:
            return {"mean": None, "cvar": None}
        values, probs = law
    else:
        values, probs = policy_return_distribution(policy_fn, params)
    mean, tail = exact_stats(values, probs, alpha)
    return {"mean": mean, "cvar": tail}


def return_histogram(returns: np.ndarray, bins: int | np.ndarray = 40) -> dict:
    """Histogram of returns as plain lists (counts per bin and the bin edges), for run summaries."""
    counts, edges = np.histogram(np.asarray(returns, dtype=float), bins=bins)
    return {"counts": counts.tolist(), "edges": edges.tolist()}


def return_atoms(returns: np.ndarray) -> dict:
    """The distinct returns and how often each occurred (Car returns take few values)."""
    values, counts = np.unique(np.asarray(returns, dtype=float), return_counts=True)
    return {"values": values.tolist(), "counts": counts.tolist()}


def start_obs(params: CarParams) -> np.ndarray:
    """The Car's start observation [x0, v0] of shape (1, 2)."""
    return np.array([[params.x0, params.v0]], dtype=np.float32)


def critic_quantiles_at_start(agent, params: CarParams, taus: np.ndarray) -> np.ndarray:
    """The critic's quantile function Z(x0, μ(x0); τ) at the levels ``taus`` (m,) → (m,)."""
    return agent.quantiles(start_obs(params), np.asarray(taus, dtype=np.float32))[0]


def critic_cvar_at_start(agent, params: CarParams, alpha: float = 0.1, n_levels: int = 64) -> float:
    """(1/α)∫_0^α Z(x0, μ(x0); τ) dτ by the midpoint rule on ``n_levels`` levels (draft eq. 6.1).

    A scalar critic (DDPG) has no quantiles; its Q(x0, μ(x0)) is returned instead.
    """
    if not 0.0 < alpha <= 1.0:
        raise ValueError(f"alpha must lie in (0, 1], got {alpha}")
    if not hasattr(agent, "quantiles"):
        return float(agent.value(start_obs(params))[0])
    taus = alpha * quantile_midpoints(n_levels)  # (n_levels,) midpoints of [0, α]
    return float(critic_quantiles_at_start(agent, params, taus).mean())


def critic_w1_at_start(agent, policy_fn: PolicyFn, params: CarParams, n_levels: int = 200) -> float:
    """W1 between the critic's return distribution at x0 and the policy's exact one: the L1 distance
    of the quantile functions, ∫_0^1 |Z(x0, μ(x0); τ) − F^{-1}(τ)| dτ, by the midpoint rule (eq. 4.8)."""
    values, probs = policy_return_distribution(policy_fn, params)
    taus = quantile_midpoints(n_levels)  # (n_levels,)
    learned = critic_quantiles_at_start(agent, params, taus)  # (n_levels,)
    exact = quantile_function(values, probs, taus)  # (n_levels,)
    return float(np.mean(np.abs(learned - exact)))


def evaluate_agent(
    agent,
    params: CarParams,
    n_episodes: int,
    seed: int,
    alpha: float = 0.1,
    detailed: bool = False,
) -> dict:
    """Everything logged at an evaluation: sampled, exact and critic statistics of ``agent.act``.

    ``detailed`` adds what the final evaluation keeps for figures: the return histogram and atoms,
    the noise-free trajectory, and the critic's quantile function at x0 next to the exact one.
    """
    policy_fn = agent.evaluation_policy() if hasattr(agent, "evaluation_policy") else agent.act
    sampled = evaluate_policy(policy_fn, params, n_episodes, seed, alpha)
    exact = exact_policy_stats(policy_fn, params, alpha, (1 << 14) if detailed else (1 << 10))
    row = {
        "eval_mean": sampled["mean"],
        "eval_cvar": sampled["cvar"],
        "eval_speeding": sampled["speeding"],
        "eval_transitions": sampled["transitions"],
        "eval_reached": sampled["reached"],
        "exact_mean": exact["mean"],
        "exact_cvar": exact["cvar"],
        "critic_cvar": critic_cvar_at_start(agent, params, alpha),
    }
    if hasattr(agent, "quantiles") and not isinstance(policy_fn, ThresholdPolicy):
        row["critic_w1"] = critic_w1_at_start(agent, policy_fn, params)
    if detailed:
        row["histogram"] = return_histogram(sampled["returns"])
        row["return_atoms"] = return_atoms(sampled["returns"])
        traj = trajectory(policy_fn, params)
        row["trajectory"] = {k: np.asarray(traj[k]).tolist() for k in ("x", "v", "a")}
        row["T"], row["n_speeding"], row["reached"] = traj["T"], traj["n"], traj["reached"]
        if hasattr(agent, "quantiles") and not isinstance(policy_fn, ThresholdPolicy):
            taus = quantile_midpoints(100)  # (100,)
            values, probs = policy_return_distribution(policy_fn, params)
            row["critic_quantiles"] = {
                "taus": taus.tolist(),
                "critic": critic_quantiles_at_start(agent, params, taus).tolist(),
                "exact": quantile_function(values, probs, taus).tolist(),
            }
    return row
