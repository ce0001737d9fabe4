"""Environments: the Car task of the thesis (registered with gymnasium as ``thesis_rl/Car-v0``)."""

from __future__ import annotations

import gymnasium

from .car import (
    PRESETS,
    BatchedCar,
    CarEnv,
    CarParams,
    PlanPolicy,
    arrival_frontier,
    car_params,
    car_step,
    exact_stats,
    frontier,
    full_throttle,
    min_speeding,
    optimal_plan,
    plan_policy,
    policy_return_distribution,
    return_distribution,
    rollout_policy,
    safe_policy,
    trajectory,
)

CAR_ID = "thesis_rl/Car-v0"


def register_envs() -> None:
    """Register ``thesis_rl/Car-v0`` with gymnasium once (importing twice or reloading is harmless)."""
    if CAR_ID in gymnasium.registry:
        return
    # The env truncates itself after CarParams.max_steps, so gymnasium adds no TimeLimit.
    gymnasium.register(id=CAR_ID, entry_point="thesis_rl.envs.car:CarEnv", max_episode_steps=None)


register_envs()

__all__ = [
    "CAR_ID",
    "PRESETS",
    "BatchedCar",
    "CarEnv",
    "CarParams",
    "PlanPolicy",
    "arrival_frontier",
    "car_params",
    "car_step",
    "exact_stats",
    "frontier",
    "full_throttle",
    "min_speeding",
    "optimal_plan",
    "plan_policy",
    "policy_return_distribution",
    "register_envs",
    "return_distribution",
    "rollout_policy",
    "safe_policy",
    "trajectory",
]
