"""Environments: the Car task of the thesis and the stochastic-penalty MuJoCo tasks of its offline
chapter, registered with gymnasium as ``thesis_rl/Car-v0``, ``thesis_rl/RiskyHalfCheetah-v0``,
``thesis_rl/RiskyWalker2d-v0`` and ``thesis_rl/RiskyHopper-v0``. The Car's exact answers are in
:mod:`thesis_rl.envs.car_exact`, the relabelling of a fixed dataset to the fined task in
:mod:`thesis_rl.envs.relabel`."""

from __future__ import annotations

import gymnasium

from .car import (
    PRESETS,
    BatchedCar,
    CarEnv,
    CarParams,
    PlanPolicy,
    car_params,
    car_step,
    full_throttle,
    plan_policy,
    rollout_policy,
    safe_policy,
)
from .risky import (
    RISKY_HALF_CHEETAH_ID,
    RISKY_HOPPER_ID,
    RISKY_WALKER2D_ID,
    RiskyPose,
    RiskyVelocity,
    episode_seed,
    penalty_draws,
    penalty_rng,
    rollout_risky,
    route_mujoco_warnings,
    velocity_fines,
)

CAR_ID = "thesis_rl/Car-v0"


def register_envs() -> None:
    """Register the project's envs with gymnasium once (importing twice or reloading is harmless)."""
    if CAR_ID not in gymnasium.registry:
        # The env truncates itself after CarParams.max_steps, so gymnasium adds no TimeLimit.
        gymnasium.register(
            id=CAR_ID, entry_point="thesis_rl.envs.car:CarEnv", max_episode_steps=None
        )
    # The risky MuJoCo tasks keep the time limit of the gymnasium v5 env they wrap (1000 steps).
    for env_id, factory in (
        (RISKY_HALF_CHEETAH_ID, "make_risky_half_cheetah"),
        (RISKY_WALKER2D_ID, "make_risky_walker2d"),
        (RISKY_HOPPER_ID, "make_risky_hopper"),
    ):
        if env_id not in gymnasium.registry:
            gymnasium.register(
                id=env_id, entry_point=f"thesis_rl.envs.risky:{factory}", max_episode_steps=1000
            )


register_envs()
route_mujoco_warnings()

__all__ = [
    "CAR_ID",
    "PRESETS",
    "RISKY_HALF_CHEETAH_ID",
    "RISKY_HOPPER_ID",
    "RISKY_WALKER2D_ID",
    "BatchedCar",
    "CarEnv",
    "CarParams",
    "PlanPolicy",
    "RiskyPose",
    "RiskyVelocity",
    "car_params",
    "car_step",
    "episode_seed",
    "full_throttle",
    "penalty_draws",
    "penalty_rng",
    "plan_policy",
    "register_envs",
    "rollout_policy",
    "rollout_risky",
    "route_mujoco_warnings",
    "safe_policy",
    "velocity_fines",
]
