"""The Car task of the thesis (draft §6.1, finished thesis §5.1): the MDP, a batched twin, policies.

A car on a line starts at rest at ``x0`` and must reach ``x_goal``. Its action is an acceleration
``a ∈ [-1, 1]``; every transition costs ``step_reward``, arriving pays ``goal_reward`` and ends the
episode, and a transition whose new speed exceeds ``speed_limit`` is fined ``speed_penalty`` with
probability ``penalty_prob``. The fine never changes the dynamics, so a deterministic policy drives
one deterministic trajectory: it arrives after ``T`` transitions, ``n`` of them speeding, and its
return is ``R_F·[reached] + step_reward·T + R_v·K`` with ``K ~ Binomial(n, P)``. That makes the
whole task solvable exactly, which :mod:`thesis_rl.envs.car_exact` does; this module holds the task:

- :class:`CarEnv` is the gymnasium environment (registered as ``thesis_rl/Car-v0``);
- :class:`BatchedCar` steps many episodes as numpy arrays (evaluation, Monte Carlo checks), and
  :func:`rollout_policy` rolls a policy out in it;
- the reference policies (:func:`safe_policy`, :func:`full_throttle`, open-loop plans) and the
  static CVaR's :class:`ThresholdPolicy`, which acts on the state augmented with a threshold.

Floating point: the dynamics run in float64, and ten steps of ``+0.1`` give ``v = 0.9999999999999999``
and positions a hair off the exact grid, so the goal and the speed limit are tested with a tolerance
``tol`` (``x' ≥ x_goal - tol`` arrives, ``v' > speed_limit + tol`` speeds).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

__all__ = [
    "PRESETS",
    "CarParams",
    "car_params",
    "car_step",
    "CarEnv",
    "BatchedCar",
    "rollout_policy",
    "PlanPolicy",
    "plan_policy",
    "safe_policy",
    "full_throttle",
    "ThresholdPolicy",
]

PolicyFn = Callable[[np.ndarray], np.ndarray]

# Values that differ between the thesis draft (§6.1) and the finished thesis (§5.1).
PRESETS: dict[str, dict[str, float]] = {
    "draft": {"x_goal": 2.0, "goal_reward": 270.0, "speed_penalty": -20.0},
    "final": {"x_goal": 2.5, "goal_reward": 370.0, "speed_penalty": -25.0},
}


# --------------------------------------------------------------------------------------------------
# Parameters
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CarParams:
    """Everything that defines a Car task; build one with :func:`car_params` (presets + overrides)."""

    x_goal: float = 2.0
    """Goal position x_F in m (draft §6.1: 2.0; finished thesis §5.1: 2.5)."""
    goal_reward: float = 270.0
    """R_F, paid on the transition that reaches the goal (draft §6.1: +270; finished thesis: +370)."""
    step_reward: float = -10.0
    """R_ts, paid on every transition including the arriving one (draft §6.1 and finished thesis)."""
    speed_penalty: float = -20.0
    """R_v ≤ 0, the fine for a speeding transition (draft §6.1.2: -20; finished thesis: -25)."""
    speed_limit: float = 1.0
    """A transition speeds when its new velocity v' exceeds this, in m/ts (draft §6.1.2: 1)."""
    dt: float = 0.1
    """Time discretisation t_d of the dynamics (draft §6.1: 0.1)."""
    max_steps: int = 400
    """Truncation after this many transitions, no extra penalty (draft §6.1: T_F = 400)."""
    penalty_prob: float = 0.0
    """P, the probability that a speeding transition is fined (cases P = 0, 1, 0.2 of draft §6.1)."""
    x0: float = 0.0
    """Start position in m (draft §6.1: 0)."""
    v0: float = 0.0
    """Start velocity in m/ts (draft §6.1: 0)."""
    tol: float = 1e-6
    """Float tolerance of the goal and speed tests (this project's choice; see the module docstring)."""

    def __post_init__(self) -> None:
        for name in (
            "x_goal",
            "goal_reward",
            "step_reward",
            "speed_penalty",
            "speed_limit",
            "dt",
            "penalty_prob",
            "x0",
            "v0",
            "tol",
        ):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(
                value, (int, float, np.integer, np.floating)
            ):
                raise ValueError(f"CarParams.{name} must be a real number, got {value!r}")
            value = float(value)
            if not math.isfinite(value):
                raise ValueError(f"CarParams.{name} must be finite, got {value!r}")
            object.__setattr__(self, name, value)
        steps = self.max_steps
        if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 1:
            raise ValueError(f"CarParams.max_steps must be an integer ≥ 1, got {steps!r}")
        object.__setattr__(self, "max_steps", int(steps))
        if not 0.0 <= self.penalty_prob <= 1.0:
            raise ValueError(f"CarParams.penalty_prob must lie in [0, 1], got {self.penalty_prob}")
        if self.dt <= 0.0:
            raise ValueError(f"CarParams.dt must be > 0, got {self.dt}")
        if self.speed_limit <= 0.0:
            raise ValueError(f"CarParams.speed_limit must be > 0, got {self.speed_limit}")
        if self.speed_penalty > 0.0:
            raise ValueError(
                f"CarParams.speed_penalty is a fine and must be ≤ 0, got {self.speed_penalty}"
            )
        if self.tol < 0.0:
            raise ValueError(f"CarParams.tol must be ≥ 0, got {self.tol}")
        if self.x_goal <= self.x0 + self.tol:
            raise ValueError(
                f"CarParams.x_goal ({self.x_goal}) must lie ahead of the start x0 ({self.x0}) "
                f"by more than tol ({self.tol})"
            )


_FIELDS = tuple(f.name for f in dataclasses.fields(CarParams))


def car_params(preset: str = "draft", **overrides: Any) -> CarParams:
    """The :class:`CarParams` of ``preset`` ("draft" or "final", see :data:`PRESETS`) with overrides."""
    if preset not in PRESETS:
        raise ValueError(f"unknown Car preset {preset!r}: use one of {', '.join(PRESETS)}")
    unknown = sorted(set(overrides) - set(_FIELDS))
    if unknown:
        raise ValueError(
            f"unknown CarParams field(s) {', '.join(unknown)}: valid fields are {', '.join(_FIELDS)}"
        )
    return CarParams(**{**PRESETS[preset], **overrides})


# --------------------------------------------------------------------------------------------------
# Dynamics
# --------------------------------------------------------------------------------------------------


def car_step(x: Any, v: Any, a: Any, dt: float) -> tuple[Any, Any]:
    """One transition ``x' = x + v·dt + ½·a·dt²``, ``v' = v + a·dt`` (draft §6.1), elementwise."""
    next_x = x + v * dt + 0.5 * a * dt * dt
    next_v = v + a * dt
    return next_x, next_v


def _observation_bounds(params: CarParams) -> np.ndarray:
    """A box that holds every reachable [x, v] within ``max_steps`` transitions (plus a margin)."""
    horizon = params.max_steps * params.dt
    v_max = abs(params.v0) + horizon
    x_max = abs(params.v0) * horizon + 0.5 * horizon * horizon
    margin = 1.0 + 1e-3
    return np.array([abs(params.x0) + x_max * margin + 1.0, v_max * margin + 1.0], dtype=np.float64)


def _clean_actions(act: Any, n: int, where: str) -> np.ndarray:
    """Actions as float64 (n,), clipped to [-1, 1]; ValueError on a wrong shape or a non-finite value."""
    arr = np.asarray(act, dtype=np.float64)
    if arr.shape not in ((n,), (n, 1)) and not (n == 1 and arr.size == 1):
        raise ValueError(f"{where}: expected actions of shape ({n},) or ({n}, 1), got {arr.shape}")
    arr = arr.reshape(n)  # (n,)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{where}: actions must be finite, got {arr}")
    return np.clip(arr, -1.0, 1.0)


class CarEnv(gym.Env):
    """The Car task as a gymnasium environment: obs ``[x, v]`` (float32), action ``[a]`` in [-1, 1]."""

    metadata = {"render_modes": []}

    def __init__(
        self,
        preset: str = "draft",
        penalty_prob: float = 0.0,
        render_mode: str | None = None,
        **overrides: Any,
    ):
        if render_mode is not None:
            raise ValueError(f"CarEnv has no render modes, got render_mode={render_mode!r}")
        self.params = car_params(preset, penalty_prob=penalty_prob, **overrides)
        self.preset = preset
        bounds = _observation_bounds(self.params).astype(np.float32)
        self.observation_space = spaces.Box(-bounds, bounds, shape=(2,), dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self._x = self.params.x0
        self._v = self.params.v0
        self._steps = 0
        self._needs_reset = True

    @classmethod
    def from_params(cls, params: CarParams) -> CarEnv:
        """A :class:`CarEnv` for an existing :class:`CarParams`."""
        if not isinstance(params, CarParams):
            raise ValueError(f"from_params needs a CarParams, got {type(params).__name__}")
        fields = {name: getattr(params, name) for name in _FIELDS}
        return cls(**fields)

    @property
    def state(self) -> tuple[float, float]:
        """The current (x, v) in float64."""
        return self._x, self._v

    def _obs(self) -> np.ndarray:
        return np.array([self._x, self._v], dtype=np.float32)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode at (x0, v0); ``options={"x": .., "v": ..}`` starts it elsewhere."""
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = sorted(set(options) - {"x", "v"})
        if unknown:
            raise ValueError(f"CarEnv.reset: unknown option(s) {unknown}; valid options are x, v")
        x = float(options.get("x", self.params.x0))
        v = float(options.get("v", self.params.v0))
        if not (math.isfinite(x) and math.isfinite(v)):
            raise ValueError(f"CarEnv.reset: start state must be finite, got x={x}, v={v}")
        self._x, self._v = x, v
        self._steps = 0
        self._needs_reset = False
        return self._obs(), {"steps": 0}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """One transition: dynamics of :func:`car_step`, then rewards, goal test and truncation."""
        if self._needs_reset:
            raise RuntimeError("CarEnv.step called before reset() or after the episode ended")
        p = self.params
        a = float(_clean_actions(action, 1, "CarEnv.step")[0])
        self._x, self._v = car_step(self._x, self._v, a, p.dt)
        self._steps += 1
        speeding = bool(self._v > p.speed_limit + p.tol)
        # One uniform draw per transition, speeding or not, keeps the stream independent of P.
        penalised = bool(speeding and self.np_random.random() < p.penalty_prob)
        reached = bool(self._x >= p.x_goal - p.tol)
        reward = p.step_reward + (p.goal_reward if reached else 0.0)
        reward += p.speed_penalty if penalised else 0.0
        truncated = bool(not reached and self._steps >= p.max_steps)
        self._needs_reset = reached or truncated
        info = {
            "speeding": speeding,
            "penalised": penalised,
            "reached_goal": reached,
            "steps": self._steps,
        }
        return self._obs(), float(reward), reached, truncated, info


class BatchedCar:
    """``n_envs`` Car episodes stepped together as numpy arrays; ended episodes stay frozen."""

    def __init__(self, params: CarParams, n_envs: int, seed: int | None = None):
        if not isinstance(params, CarParams):
            raise ValueError(f"BatchedCar needs a CarParams (see car_params), got {params!r}")
        if isinstance(n_envs, bool) or not isinstance(n_envs, (int, np.integer)) or n_envs < 1:
            raise ValueError(f"BatchedCar.n_envs must be an integer ≥ 1, got {n_envs!r}")
        self.params = params
        self.n_envs = int(n_envs)
        self.rng = np.random.default_rng(seed)
        n = self.n_envs
        self.x = np.full(n, params.x0)  # (n,)
        self.v = np.full(n, params.v0)  # (n,)
        self.steps = np.zeros(n, dtype=np.int64)  # (n,)
        self.done = np.ones(n, dtype=bool)  # (n,) True until reset()
        self._was_reset = False

    @property
    def all_done(self) -> bool:
        """True when every episode has ended (reached the goal or hit ``max_steps``)."""
        return bool(self.done.all())

    def obs(self) -> np.ndarray:
        """The current observations ``[x, v]``, float32 (n, 2)."""
        return np.stack([self.x, self.v], axis=1).astype(np.float32)  # (n, 2)

    def reset(self, seed: int | None = None) -> np.ndarray:
        """Restart every episode at (x0, v0); a ``seed`` reseeds the penalty draws."""
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        self.x[:] = self.params.x0
        self.v[:] = self.params.v0
        self.steps[:] = 0
        self.done[:] = False
        self._was_reset = True
        return self.obs()

    def step(
        self, act: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        """Step every running episode; returns obs (n, 2), rew (n,), terminated, truncated, info."""
        if not self._was_reset:
            raise RuntimeError("BatchedCar.step called before reset()")
        p = self.params
        n = self.n_envs
        active = ~self.done  # (n,)
        arr = np.asarray(act, dtype=np.float64)
        if arr.shape not in ((n,), (n, 1)):
            raise ValueError(
                f"BatchedCar.step: expected actions of shape ({n},) or ({n}, 1), got {arr.shape}"
            )
        arr = arr.reshape(n)  # (n,)
        # Ended episodes may receive anything (a policy sees their frozen obs); only running ones count.
        a = _clean_actions(np.where(active, arr, 0.0), n, "BatchedCar.step")  # (n,)
        next_x, next_v = car_step(self.x, self.v, a, p.dt)  # (n,), (n,)
        speeding = active & (next_v > p.speed_limit + p.tol)  # (n,)
        draws = self.rng.random(n)  # (n,) one draw per episode and step, as in CarEnv
        penalised = speeding & (draws < p.penalty_prob)  # (n,)
        reached = active & (next_x >= p.x_goal - p.tol)  # (n,)
        self.steps += active
        truncated = active & ~reached & (self.steps >= p.max_steps)  # (n,)
        rew = np.where(
            active,
            p.step_reward + p.goal_reward * reached + p.speed_penalty * penalised,
            0.0,
        )  # (n,) float64
        self.x = np.where(active, next_x, self.x)
        self.v = np.where(active, next_v, self.v)
        self.done = self.done | reached | truncated
        info = {"speeding": speeding, "penalised": penalised, "active": active}
        return self.obs(), rew, reached, truncated, info


def _reset_policy(policy_fn: PolicyFn) -> None:
    """Call ``policy_fn.reset()`` if it has one (open-loop plans count their steps)."""
    reset = getattr(policy_fn, "reset", None)
    if callable(reset):
        reset()


def rollout_policy(
    policy_fn: PolicyFn, params: CarParams, n_episodes: int, seed: int | None = None
) -> dict[str, Any]:
    """Run a deterministic policy (obs (n, 2) → act (n,)) for ``n_episodes`` batched episodes.

    Returns ``returns`` (n,) float64, ``speeding_steps``, ``penalised_steps`` and ``transitions``
    (n,) int, ``reached_goal`` (n,) bool, and ``trajectory`` = dict(x, v, a) of episode 0 (x and v
    include the start state, so they are one longer than a).
    """
    env = BatchedCar(params, n_episodes, seed=seed)
    _reset_policy(policy_fn)
    obs = env.reset()
    n = env.n_envs
    threshold = policy_fn.start(n) if isinstance(policy_fn, ThresholdPolicy) else None  # (n,)
    returns = np.zeros(n)
    speeding_steps = np.zeros(n, dtype=np.int64)
    penalised_steps = np.zeros(n, dtype=np.int64)
    reached_goal = np.zeros(n, dtype=bool)
    xs, vs, acts = [float(env.x[0])], [float(env.v[0])], []
    while not env.all_done:
        if threshold is None:
            act = np.asarray(policy_fn(obs), dtype=np.float64)
        else:
            act = np.asarray(policy_fn.act_fn(policy_fn.augment(obs, threshold)), np.float64)
        first_running = not env.done[0]
        obs, rew, terminated, _, info = env.step(act)
        if threshold is not None:
            threshold = np.where(
                info["active"], policy_fn.next_threshold(threshold, rew), threshold
            )
        returns += rew
        speeding_steps += info["speeding"]
        penalised_steps += info["penalised"]
        reached_goal |= terminated
        if first_running:
            acts.append(float(np.clip(act.reshape(n)[0], -1.0, 1.0)))
            xs.append(float(env.x[0]))
            vs.append(float(env.v[0]))
    return {
        "returns": returns,
        "speeding_steps": speeding_steps,
        "penalised_steps": penalised_steps,
        "transitions": env.steps.copy(),
        "reached_goal": reached_goal,
        "trajectory": {"x": np.array(xs), "v": np.array(vs), "a": np.array(acts)},
    }


# --------------------------------------------------------------------------------------------------
# Reference policies
# --------------------------------------------------------------------------------------------------


class PlanPolicy:
    """An open-loop plan as a policy: the k-th call returns ``actions[k]`` (0 after the plan ends)."""

    def __init__(self, actions: Any):
        actions = np.asarray(actions, dtype=np.float64).reshape(-1)
        if not np.all(np.isfinite(actions)):
            raise ValueError("plan_policy: actions must be finite")
        self.actions = actions
        self.k = 0

    def reset(self) -> None:
        """Restart the plan at its first action (rollout_policy and trajectory call this)."""
        self.k = 0

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """The plan's action for the current step, for every row of ``obs`` (n, 2) → (n,)."""
        obs = np.asarray(obs)
        n = obs.shape[0] if obs.ndim == 2 else 1
        a = self.actions[self.k] if self.k < len(self.actions) else 0.0
        self.k += 1
        return np.full(n, a)  # (n,)


def plan_policy(actions: Any) -> PlanPolicy:
    """An open-loop policy that plays ``actions`` by step count (for batched lock-step rollouts)."""
    return PlanPolicy(actions)


def safe_policy(params: CarParams) -> PolicyFn:
    """a(v) = clip((speed_limit − v)/dt, −1, 1): accelerate to the speed limit, then cruise."""

    def policy(obs: np.ndarray) -> np.ndarray:
        obs = np.atleast_2d(np.asarray(obs, dtype=np.float64))  # (n, 2)
        return np.clip((params.speed_limit - obs[:, 1]) / params.dt, -1.0, 1.0)  # (n,)

    return policy


def full_throttle(obs: np.ndarray) -> np.ndarray:
    """a = 1 always: the fastest way to the goal (draft §6.1.1)."""
    obs = np.atleast_2d(np.asarray(obs))  # (n, 2)
    return np.ones(obs.shape[0])  # (n,)


# --------------------------------------------------------------------------------------------------
# The static CVaR: the state augmented with the remaining threshold (Bäuerle & Ott 2011)
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ThresholdPolicy:
    """A policy of the Car state augmented with the remaining threshold c (Bäuerle & Ott 2011).

    CVaR_α(G) = max_b {b − E[(b − G)^+]/α} (Rockafellar & Uryasev 2000), and for a fixed b the
    shortfall E[(b − G)^+] is the cost of an ordinary MDP on the state augmented with what is still
    to be earned. ``act_fn`` maps augmented observations [x, v, c] (n, 3) to actions (n,); the
    threshold starts at ``threshold`` (b) and after each reward r becomes c' = (c − r)/γ. At step t
    this is c_t = (b − Σ_{k<t} γ^k r_k)/γ^t, and (b − G)^+ = γ^t (c_t − G_t)^+ with G_t the
    discounted return-to-go, so the policy can act on c_t alone. Roll it out with
    :func:`rollout_policy` (which tracks c) and get its exact law from
    :func:`~thesis_rl.envs.car_exact.threshold_return_distribution`.
    """

    act_fn: Callable[[np.ndarray], np.ndarray]
    """Actions for augmented observations [x, v, c], (n, 3) → (n,) or (n, 1)."""
    threshold: float
    """b, the threshold at the start of an episode, in return units."""
    gamma: float = 1.0
    """Discount of the threshold's update c' = (c − r)/γ (the agent's γ)."""

    def __post_init__(self) -> None:
        if not math.isfinite(float(self.threshold)):
            raise ValueError(f"ThresholdPolicy.threshold must be finite, got {self.threshold!r}")
        if not 0.0 < float(self.gamma) <= 1.0:
            raise ValueError(f"ThresholdPolicy.gamma must lie in (0, 1], got {self.gamma!r}")

    def start(self, n: int) -> np.ndarray:
        """The thresholds of ``n`` new episodes, (n,)."""
        return np.full(n, float(self.threshold))

    def augment(self, obs: np.ndarray, threshold: np.ndarray) -> np.ndarray:
        """[x, v] (n, 2) and c (n,) → the augmented observations [x, v, c], float32 (n, 3)."""
        obs = np.asarray(obs, dtype=np.float64).reshape(len(threshold), -1)  # (n, 2)
        return np.column_stack([obs[:, :2], threshold]).astype(np.float32)  # (n, 3)

    def next_threshold(self, threshold: np.ndarray, rew: np.ndarray) -> np.ndarray:
        """c' = (c − r)/γ, elementwise."""
        return (np.asarray(threshold, np.float64) - np.asarray(rew, np.float64)) / self.gamma

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        raise TypeError(
            "a ThresholdPolicy acts on [x, v, c]: roll it out with rollout_policy, which tracks c"
        )
