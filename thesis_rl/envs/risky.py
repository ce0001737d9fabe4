"""Stochastic-penalty MuJoCo tasks of the offline chapter: a cheetah fined for speeding, a walker or
hopper fined for a non-robust pose.

The thesis draft (§6.2) makes HalfCheetah risky: on every step whose forward velocity
``info["x_velocity"]`` exceeds 4, a fine of -100 is added to the reward with probability 0.05 (the
"thesis" variant). O-RAAC's code (Urpí, Curi, Krause 2021, ``RewardHighVelocity``) fines -70 instead and
also takes the forward-reward term ``info["reward_forward"]`` out of a fined step's reward (the "oraac"
variant). For Walker2d and Hopper, O-RAAC's ``RewardUnhealthyPose`` fines a torso angle outside a
"robust" range, but only while the angle is still inside the env's healthy range (an unhealthy pose ends
the episode, and is not fined on top).

All fines come from one function, :func:`penalty_draws`, which draws exactly one uniform per step
whether the step is risky or not. The random stream therefore does not depend on the policy, and the
env wrappers here and the relabelling of offline datasets (``thesis_rl.envs.relabel.relabel_rewards``),
which both draw from :func:`penalty_rng`, share one law: an episode stepped after ``reset(seed=s)`` and
the same transitions relabelled with ``seed=s`` receive the same fines.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from typing import Any

import gymnasium
import mujoco
import numpy as np
from gymnasium.envs.mujoco.half_cheetah_v5 import HalfCheetahEnv
from gymnasium.envs.mujoco.hopper_v5 import HopperEnv
from gymnasium.envs.mujoco.walker2d_v5 import Walker2dEnv
from tqdm import tqdm

PolicyFn = Callable[[np.ndarray], np.ndarray]

VARIANTS = ("thesis", "oraac")
DEFAULT_PENALTY = {"thesis": -100.0, "oraac": -70.0}  # thesis draft §6.2; O-RAAC halfcheetah json

# O-RAAC's RewardUnhealthyPose: the "robust" torso angles (qpos[2]) of each body. The healthy ranges are
# the env's own ``healthy_angle_range`` (gymnasium v5 defaults: Walker2d (-1, 1), Hopper (-0.2, 0.2)).
ROBUST_ANGLE_RANGE = {"Walker2dEnv": (-0.5, 0.5), "HopperEnv": (-0.15, 0.1)}
HEALTHY_ANGLE_RANGE = {"Walker2dEnv": (-1.0, 1.0), "HopperEnv": (-0.2, 0.2)}

# The fines' stream is a child of the seed, apart from the env's own reset noise (SeedSequence(seed)).
_FINE_STREAM = 1


#: MuJoCo warnings that concern gymnasium's own model files, not anything a user can change: MuJoCo
#: 4 deprecates the ``settotalmass`` attribute that the HalfCheetah, Walker2d and Hopper models use.
_SILENCED_MUJOCO_WARNINGS = ("compiler attribute 'settotalmass' is deprecated",)


def _mujoco_warning(message: str) -> None:
    if not any(message.startswith(m) for m in _SILENCED_MUJOCO_WARNINGS):
        warnings.warn(f"MuJoCo: {message}", RuntimeWarning, stacklevel=2)


def route_mujoco_warnings() -> None:
    """Send MuJoCo's warnings to Python's ``warnings`` (instead of printing them and appending them to
    ``MUJOCO_LOG.TXT`` in the working folder), dropping the deprecation notice about gymnasium's model
    files that every env construction prints. A handler the user installed is left alone."""
    if mujoco.get_mju_user_warning() is None:
        mujoco.set_mju_user_warning(_mujoco_warning)


# --------------------------------------------------------------------------------------------------
# The fines
# --------------------------------------------------------------------------------------------------


def penalty_rng(seed: int | None) -> np.random.Generator:
    """The generator of the fines for ``seed`` (fresh entropy when None); env and relabelling share it."""
    if seed is None:
        return np.random.default_rng()
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer or None, got {seed!r}")
    return np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(_FINE_STREAM,)))


def check_penalty(penalty_prob: float, penalty: float) -> tuple[float, float]:
    """Return (penalty_prob, penalty) as floats if 0 <= penalty_prob <= 1 and penalty <= 0, else raise."""
    prob = float(penalty_prob)
    fine = float(penalty)
    if not (math.isfinite(prob) and 0.0 <= prob <= 1.0):
        raise ValueError(f"penalty_prob must be a probability in [0, 1], got {penalty_prob!r}")
    if not (math.isfinite(fine) and fine <= 0.0):
        raise ValueError(
            f"penalty must be a finite reward change <= 0 (a fine, e.g. -100), got {penalty!r}"
        )
    return prob, fine


def penalty_draws(
    speeding: np.ndarray, rng: np.random.Generator, prob: float, penalty: float
) -> np.ndarray:
    """The fine of each step: ``penalty`` where the step is risky and its uniform is below ``prob``.

    Thesis draft §6.2 (a fine of -100 w.p. 0.05 when v > 4). Exactly one uniform is drawn per step,
    risky or not, so which uniform belongs to which step never depends on the policy. Returns float64
    with the shape of ``speeding``.
    """
    prob, penalty = check_penalty(prob, penalty)
    speeding = np.asarray(speeding, dtype=bool)
    u = rng.random(speeding.shape)  # one uniform per step
    return np.where(speeding & (u < prob), penalty, 0.0)


def velocity_fines(
    x_velocity: np.ndarray,
    reward_forward: np.ndarray,
    rng: np.random.Generator,
    variant: str = "thesis",
    penalty_prob: float = 0.05,
    penalty: float | None = None,
    speed_limit: float = 4.0,
) -> dict[str, np.ndarray]:
    """Speeding, fired fines and the total reward change of steps with these forward velocities.

    Thesis draft §6.2 ("thesis": the fine alone) and O-RAAC's ``RewardHighVelocity`` ("oraac": the fine
    and, on a fined step, minus the forward reward). Returns ``speeding`` and ``fined`` (bool) and
    ``penalty`` (float64; 0 or negative, as a fined step is speeding forward), each shaped like
    ``x_velocity``.
    """
    variant, penalty_prob, penalty, speed_limit = check_velocity_args(
        variant, penalty_prob, penalty, speed_limit
    )
    x_velocity = np.asarray(x_velocity, dtype=np.float64)
    speeding = x_velocity > speed_limit
    fine = penalty_draws(speeding, rng, penalty_prob, penalty)
    fined = fine != 0.0  # with penalty = 0 nothing is ever fined, and the forward reward stays
    change = fine.copy()
    if variant == "oraac":
        change = change - np.where(fined, np.asarray(reward_forward, dtype=np.float64), 0.0)
    return {"speeding": speeding, "fined": fined, "penalty": change}


def check_velocity_args(
    variant: str, penalty_prob: float, penalty: float | None, speed_limit: float
) -> tuple[str, float, float, float]:
    """Validate the speeding-fine settings; fill ``penalty=None`` with the variant's default."""
    if variant not in VARIANTS:
        raise ValueError(f"unknown variant {variant!r}: use one of {', '.join(VARIANTS)}")
    if penalty is None:
        penalty = DEFAULT_PENALTY[variant]
    prob, fine = check_penalty(penalty_prob, penalty)
    limit = float(speed_limit)
    if not math.isfinite(limit):
        raise ValueError(f"speed_limit must be a finite velocity, got {speed_limit!r}")
    return variant, prob, fine, limit


# --------------------------------------------------------------------------------------------------
# Env wrappers
# --------------------------------------------------------------------------------------------------


class _SeededFines(gymnasium.Wrapper, gymnasium.utils.RecordConstructorArgs):
    """Shared seeding: the fines' generator restarts from :func:`penalty_rng` on ``reset(seed=...)``
    and continues its stream on later resets without a seed."""

    def __init__(self, env: gymnasium.Env, **kwargs: Any):
        gymnasium.utils.RecordConstructorArgs.__init__(self, **kwargs)
        gymnasium.Wrapper.__init__(self, env)
        self.fine_rng = penalty_rng(None)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        """Reset the env; a seed also restarts the fines' stream (``penalty_rng(seed)``)."""
        obs, info = self.env.reset(seed=seed, options=options)
        if seed is not None:
            self.fine_rng = penalty_rng(seed)
        return obs, info


class RiskyVelocity(_SeededFines):
    """HalfCheetah (or any env reporting ``x_velocity``) fined for speeding, thesis draft §6.2.

    On a step with ``info["x_velocity"] > speed_limit`` a fine ``penalty`` (default -100 for
    ``variant="thesis"``, -70 for ``"oraac"``) is added with probability ``penalty_prob``; the "oraac"
    variant also removes ``info["reward_forward"]`` from a fined step (O-RAAC's ``RewardHighVelocity``).
    ``info`` gains ``speeding`` (bool), ``fined`` (bool) and ``penalty`` (this step's reward minus the
    plain env's, 0 or negative).
    """

    def __init__(
        self,
        env: gymnasium.Env,
        variant: str = "thesis",
        penalty_prob: float = 0.05,
        penalty: float | None = None,
        speed_limit: float = 4.0,
    ):
        variant, penalty_prob, fine, speed_limit = check_velocity_args(
            variant, penalty_prob, penalty, speed_limit
        )
        super().__init__(
            env,
            variant=variant,
            penalty_prob=penalty_prob,
            penalty=penalty,
            speed_limit=speed_limit,
        )
        self.variant = variant
        self.penalty_prob = penalty_prob
        self.penalty = fine
        self.speed_limit = speed_limit

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        """Step the env, then draw this step's fine (one uniform, speeding or not)."""
        obs, reward, terminated, truncated, info = self.env.step(action)
        missing = [k for k in ("x_velocity", "reward_forward") if k not in info]
        if missing:
            raise ValueError(
                f"RiskyVelocity needs info keys {missing} from the wrapped env "
                f"({self.env.unwrapped.__class__.__name__}); wrap a gymnasium MuJoCo v5 locomotion env"
            )
        out = velocity_fines(
            np.array([info["x_velocity"]]),
            np.array([info["reward_forward"]]),
            self.fine_rng,
            self.variant,
            self.penalty_prob,
            self.penalty,
            self.speed_limit,
        )
        change = float(out["penalty"][0])
        info["speeding"] = bool(out["speeding"][0])
        info["fined"] = bool(out["fined"][0])
        info["penalty"] = change
        return obs, float(reward) + change, terminated, truncated, info


class RiskyPose(_SeededFines):
    """Walker2d or Hopper fined for a non-robust torso angle (O-RAAC's ``RewardUnhealthyPose``).

    After each step the torso angle ``qpos[2]`` is "risky" outside the open ``robust_angle_range``
    (Walker2d (-0.5, 0.5), Hopper (-0.15, 0.1)); a risky step whose angle is still inside the env's
    healthy range (``healthy_angle_range``, Walker2d (-1, 1), Hopper (-0.2, 0.2)) is fined ``penalty``
    with probability ``penalty_prob`` (the thesis's walker2d experiment: -100 w.p. 0.1). ``info`` gains
    ``risky_pose`` (bool), ``fined`` (bool) and ``penalty`` (0 or the fine).
    """

    def __init__(
        self,
        env: gymnasium.Env,
        penalty_prob: float = 0.1,
        penalty: float = -100.0,
        robust_angle_range: tuple[float, float] | None = None,
    ):
        penalty_prob, penalty = check_penalty(penalty_prob, penalty)
        body = env.unwrapped.__class__.__name__
        if robust_angle_range is None:
            if body not in ROBUST_ANGLE_RANGE:
                raise ValueError(
                    f"RiskyPose knows the robust angles of {sorted(ROBUST_ANGLE_RANGE)}, not {body}; "
                    "pass robust_angle_range=(low, high) for another body"
                )
            robust_angle_range = ROBUST_ANGLE_RANGE[body]
        low, high = (float(v) for v in robust_angle_range)
        if not (math.isfinite(low) and math.isfinite(high) and low < high):
            raise ValueError(
                f"robust_angle_range must be finite with low < high, got {robust_angle_range!r}"
            )
        healthy = getattr(env.unwrapped, "_healthy_angle_range", HEALTHY_ANGLE_RANGE.get(body))
        if healthy is None:
            raise ValueError(
                f"{body} has no healthy_angle_range; RiskyPose wraps Walker2d or Hopper"
            )
        super().__init__(
            env, penalty_prob=penalty_prob, penalty=penalty, robust_angle_range=(low, high)
        )
        self.penalty_prob = penalty_prob
        self.penalty = penalty
        self.robust_angle_range = (low, high)
        self.healthy_angle_range = (float(healthy[0]), float(healthy[1]))

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        """Step the env, then draw this step's fine (one uniform, risky or not)."""
        obs, reward, terminated, truncated, info = self.env.step(action)
        angle = float(self.env.unwrapped.data.qpos[2])
        risky = not (self.robust_angle_range[0] < angle < self.robust_angle_range[1])
        healthy = self.healthy_angle_range[0] < angle < self.healthy_angle_range[1]
        fine = float(
            penalty_draws(
                np.array([risky and healthy]), self.fine_rng, self.penalty_prob, self.penalty
            )[0]
        )
        info["risky_pose"] = risky
        info["fined"] = fine != 0.0
        info["penalty"] = fine
        return obs, float(reward) + fine, terminated, truncated, info


# --------------------------------------------------------------------------------------------------
# Registered tasks (entry points of thesis_rl/RiskyHalfCheetah-v0, -Walker2d-v0, -Hopper-v0)
# --------------------------------------------------------------------------------------------------


def make_risky_half_cheetah(
    variant: str = "thesis",
    penalty_prob: float = 0.05,
    penalty: float | None = None,
    speed_limit: float = 4.0,
    **half_cheetah_kwargs: Any,
) -> RiskyVelocity:
    """HalfCheetah-v5 (its keyword arguments pass through) inside :class:`RiskyVelocity`."""
    # Check first, so that bad settings fail before MuJoCo compiles a model.
    check_velocity_args(variant, penalty_prob, penalty, speed_limit)
    return RiskyVelocity(
        HalfCheetahEnv(**half_cheetah_kwargs), variant, penalty_prob, penalty, speed_limit
    )


def make_risky_walker2d(
    penalty_prob: float = 0.1,
    penalty: float = -100.0,
    robust_angle_range: tuple[float, float] | None = None,
    **walker_kwargs: Any,
) -> RiskyPose:
    """Walker2d-v5 (its keyword arguments pass through) inside :class:`RiskyPose`."""
    check_penalty(penalty_prob, penalty)
    return RiskyPose(Walker2dEnv(**walker_kwargs), penalty_prob, penalty, robust_angle_range)


def make_risky_hopper(
    penalty_prob: float = 0.1,
    penalty: float = -100.0,
    robust_angle_range: tuple[float, float] | None = None,
    **hopper_kwargs: Any,
) -> RiskyPose:
    """Hopper-v5 (its keyword arguments pass through) inside :class:`RiskyPose`."""
    check_penalty(penalty_prob, penalty)
    return RiskyPose(HopperEnv(**hopper_kwargs), penalty_prob, penalty, robust_angle_range)


RISKY_HALF_CHEETAH_ID = "thesis_rl/RiskyHalfCheetah-v0"
RISKY_WALKER2D_ID = "thesis_rl/RiskyWalker2d-v0"
RISKY_HOPPER_ID = "thesis_rl/RiskyHopper-v0"


# --------------------------------------------------------------------------------------------------
# Batched evaluation rollouts
# --------------------------------------------------------------------------------------------------


def episode_seed(seed: int, i: int) -> int:
    """The reset seed of episode ``i`` of a rollout with ``seed``: a function of (seed, i) alone."""
    if seed < 0 or i < 0:
        raise ValueError(f"seed and episode index must be non-negative, got seed={seed}, i={i}")
    return int(np.random.SeedSequence([int(seed), int(i)]).generate_state(1)[0])


def rollout_risky(
    policy_fn: PolicyFn,
    n_episodes: int,
    episode_steps: int = 200,
    seed: int = 0,
    env_id: str = RISKY_HALF_CHEETAH_ID,
    env_kwargs: dict[str, Any] | None = None,
    progress: bool = False,
    chunk_size: int = 100,
    gamma: float | None = None,
) -> dict[str, np.ndarray]:
    """Run a deterministic policy for ``n_episodes`` episodes of at most ``episode_steps`` steps.

    ``policy_fn`` maps observations (n, obs_dim) float32 to actions (n, act_dim) and is called once
    per time step on all running episodes of a chunk together (the thesis's final evaluation is 500
    episodes of 200 steps). Episode i is reset with ``episode_seed(seed, i)``, so it is the episode
    that ``gymnasium.make(env_id, **env_kwargs)`` reset with that seed gives, whatever the chunking
    (bit for bit when the policy computes each row on its own: a BLAS matrix product may round the
    last bit differently for another batch size). ``chunk_size`` env instances (about 1 MB of MuJoCo
    state each) are made once and reused. An episode that terminates (Walker2d, Hopper) or hits the
    env's own time limit stops there. Returns per-episode arrays ``returns``, ``mean_x_velocity``
    (float64), ``speeding_steps`` (steps flagged ``speeding``, or ``risky_pose`` for RiskyPose),
    ``penalties`` (number of fines), ``lengths`` (int64), ``terminated`` (bool) and ``start_obs``
    (n, obs_dim), each episode's first observation; with ``gamma`` also ``discounted_returns``,
    Σ_t γ^t r_t over the episode (what a critic estimates at the start state).
    """
    for name, value in (("n_episodes", n_episodes), ("episode_steps", episode_steps)):
        if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
            raise ValueError(f"{name} must be a positive integer, got {value!r}")
    if (
        isinstance(chunk_size, bool)
        or not isinstance(chunk_size, int | np.integer)
        or chunk_size < 1
    ):
        raise ValueError(f"chunk_size must be a positive integer, got {chunk_size!r}")
    episode_seed(seed, 0)  # checks the seed

    n = int(n_episodes)
    returns = np.zeros(n)
    x_velocity_sum = np.zeros(n)
    speeding_steps = np.zeros(n, dtype=np.int64)
    penalties = np.zeros(n, dtype=np.int64)
    lengths = np.zeros(n, dtype=np.int64)
    terminated = np.zeros(n, dtype=bool)
    discounted = np.zeros(n)
    start_obs: list[np.ndarray] = []
    reset = getattr(policy_fn, "reset", None)
    if callable(reset):
        reset()
    envs = [gymnasium.make(env_id, **(env_kwargs or {})) for _ in range(min(int(chunk_size), n))]
    act_dim = int(np.prod(envs[0].action_space.shape))
    try:
        with tqdm(total=n, disable=not progress, desc="episodes", unit="ep") as bar:
            for start in range(0, n, len(envs)):
                episodes = np.arange(start, min(start + len(envs), n))
                obs = np.stack(
                    [
                        env.reset(seed=episode_seed(seed, int(i)))[0]
                        for env, i in zip(envs[: len(episodes)], episodes, strict=True)
                    ]
                )  # (chunk, obs_dim)
                start_obs.append(obs.copy())
                running = list(range(len(episodes)))
                for t in range(int(episode_steps)):
                    if not running:
                        break
                    act = np.asarray(policy_fn(obs[running].astype(np.float32)))
                    if act.shape != (len(running), act_dim):
                        raise ValueError(
                            f"policy_fn returned actions of shape {act.shape} for {len(running)} "
                            f"observations; expected ({len(running)}, {act_dim})"
                        )
                    still = []
                    for k, j in enumerate(running):
                        obs[j], reward, term, trunc, info = envs[j].step(act[k])
                        i = episodes[j]
                        returns[i] += float(reward)
                        if gamma is not None:
                            discounted[i] += gamma**t * float(reward)
                        lengths[i] += 1
                        x_velocity_sum[i] += float(info.get("x_velocity", 0.0))
                        speeding_steps[i] += bool(
                            info.get("speeding", info.get("risky_pose", False))
                        )
                        penalties[i] += bool(info.get("fined", False))
                        terminated[i] |= bool(term)
                        if not (term or trunc):
                            still.append(j)
                    running = still
                bar.update(len(episodes))
    finally:
        for env in envs:
            env.close()
    return {
        "returns": returns,
        "speeding_steps": speeding_steps,
        "penalties": penalties,
        "lengths": lengths,
        "mean_x_velocity": x_velocity_sum / lengths,
        "terminated": terminated,
        "start_obs": np.concatenate(start_obs),
        **({"discounted_returns": discounted} if gamma is not None else {}),
    }
