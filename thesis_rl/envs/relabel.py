"""The fined tasks' rewards on a fixed dataset: relabelling a dataset of the plain env's rewards.

:func:`relabel_rewards` turns a dataset's rewards into the thesis's stochastic ones (a fine for
speeding, thesis draft §6.2), drawing the fines as the env wrapper
:class:`thesis_rl.envs.risky.RiskyVelocity` does; where a dataset lacks the forward velocity,
:func:`resimulate` steps each transition in MuJoCo from its state, as O-RAAC did.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from tqdm import tqdm

from ..offline_data import DatasetError, OfflineDataset
from .risky import check_velocity_args, penalty_rng, velocity_fines


def resimulate(
    dataset: OfflineDataset, env_id: str = "HalfCheetah-v5", progress: bool = False
) -> dict[str, Any]:
    """Step each transition's action in MuJoCo from its state, as O-RAAC relabelled D4RL data.

    The state is ``extras["qpos"]``, ``extras["qvel"]`` when present, else for HalfCheetah the
    observation alone: qpos = [0, obs[:8]], qvel = obs[8:17] (the x position never affects the
    dynamics; float32 observations reproduce ``x_velocity`` to about 1e-6). Transitions are stepped
    in dataset order, so MuJoCo's solver warm start follows the recorded episodes. Returns
    ``x_velocity`` and ``reward_forward`` (N,) float64 and ``state_from`` ("qpos/qvel" or
    "observations").
    """
    env = gymnasium.make(env_id).unwrapped
    try:
        env.reset(seed=0)
        nq, nv = env.model.nq, env.model.nv
        n = len(dataset)
        if "qpos" in dataset.extras and "qvel" in dataset.extras:
            qpos = np.asarray(dataset.extras["qpos"], dtype=np.float64)
            qvel = np.asarray(dataset.extras["qvel"], dtype=np.float64)
            if qpos.shape != (n, nq) or qvel.shape != (n, nv):
                raise DatasetError(
                    f"extras qpos {qpos.shape} and qvel {qvel.shape} do not fit {env_id} "
                    f"(nq = {nq}, nv = {nv}); re-simulate in the env the data came from"
                )
            state_from = "qpos/qvel"
        elif type(env).__name__ == "HalfCheetahEnv" and dataset.obs_dim == nq - 1 + nv:
            obs = dataset.observations.astype(np.float64)
            qpos = np.concatenate([np.zeros((n, 1)), obs[:, : nq - 1]], axis=1)  # (N, nq)
            qvel = obs[:, nq - 1 :]  # (N, nv)
            state_from = "observations"
        else:
            raise DatasetError(
                f"cannot re-simulate in {env_id}: the dataset has no extras qpos/qvel and its "
                f"{dataset.obs_dim}-dim observations are not a HalfCheetah state; use data with "
                "infos qpos/qvel or x_velocity"
            )
        if dataset.act_dim != int(np.prod(env.action_space.shape)):
            raise DatasetError(
                f"the dataset's actions have {dataset.act_dim} dimensions, {env_id}'s "
                f"{int(np.prod(env.action_space.shape))}"
            )
        x_velocity = np.empty(n)
        reward_forward = np.empty(n)
        for i in tqdm(
            range(n), disable=not progress, desc="re-simulating", unit="step", miniters=10_000
        ):
            env.set_state(qpos[i], qvel[i])
            *_, info = env.step(dataset.actions[i])
            x_velocity[i] = info["x_velocity"]
            reward_forward[i] = info["reward_forward"]
    finally:
        env.close()
    return {"x_velocity": x_velocity, "reward_forward": reward_forward, "state_from": state_from}


def _forward_reward_weight(env_id: str) -> float:
    """The weight of the forward reward of a gymnasium MuJoCo env (1 for the v5 defaults)."""
    env = gymnasium.make(env_id).unwrapped
    try:
        return float(getattr(env, "_forward_reward_weight", 1.0))
    finally:
        env.close()


def relabel_rewards(
    dataset: OfflineDataset,
    variant: str = "thesis",
    penalty_prob: float = 0.05,
    penalty: float | None = None,
    speed_limit: float = 4.0,
    seed: int = 0,
    env_id: str = "HalfCheetah-v5",
    progress: bool = False,
) -> OfflineDataset:
    """The thesis's stochastic reward on a dataset of the plain env's rewards (thesis draft §6.2).

    A transition is speeding when its forward velocity exceeds ``speed_limit``: from
    ``extras["x_velocity"]`` when present, otherwise by :func:`resimulate` in ``env_id``. Fines are
    drawn by ``envs.risky.penalty_draws`` from ``penalty_rng(seed)``, one uniform per transition in
    dataset order, so the transitions of an episode stepped in ``thesis_rl/RiskyHalfCheetah-v0`` after
    ``reset(seed=seed)`` get the fines that episode got. "thesis": the fine (default -100) is added;
    "oraac": the fine (default -70) is added and the forward reward removed. Adds extras
    ``speeding``, ``fined``, ``penalty`` (the reward change), ``x_velocity`` if re-simulated; records
    the settings in ``metadata["relabel"]``.
    """
    variant, penalty_prob, penalty, speed_limit = check_velocity_args(
        variant, penalty_prob, penalty, speed_limit
    )
    rng = penalty_rng(seed)
    if "relabel" in dataset.metadata:
        raise DatasetError(
            f"the dataset is already relabelled ({dataset.metadata['relabel']}); relabel the "
            "dataset as loaded, whose rewards are the plain env's"
        )
    dataset.validate()
    extras = dict(dataset.extras)
    if "x_velocity" in extras:
        x_velocity = np.asarray(extras["x_velocity"], dtype=np.float64).reshape(len(dataset))
        if "reward_forward" in extras:
            reward_forward = np.asarray(extras["reward_forward"], dtype=np.float64)
        elif variant == "oraac":
            reward_forward = _forward_reward_weight(env_id) * x_velocity
        else:
            reward_forward = np.zeros(len(dataset))  # unused by the thesis variant
        speed_from = "x_velocity"
    else:
        sim = resimulate(dataset, env_id, progress=progress)
        x_velocity, reward_forward = sim["x_velocity"], sim["reward_forward"]
        extras["x_velocity"] = x_velocity
        speed_from = f"re-simulated in {env_id} from {sim['state_from']}"
    out = velocity_fines(
        x_velocity, reward_forward, rng, variant, penalty_prob, penalty, speed_limit
    )
    rewards = (dataset.rewards.astype(np.float64) + out["penalty"]).astype(np.float32)
    extras.update(
        speeding=out["speeding"], fined=out["fined"], penalty=out["penalty"].astype(np.float32)
    )
    relabel = {
        "variant": variant,
        "penalty_prob": penalty_prob,
        "penalty": penalty,
        "speed_limit": speed_limit,
        "seed": int(seed),
        "speed_from": speed_from,
    }
    metadata = {**dataset.metadata, "relabel": relabel}
    return dataset.replace(rewards=rewards, extras=extras, metadata=metadata).validate()
