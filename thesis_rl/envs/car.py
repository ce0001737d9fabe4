"""The Car task of the thesis (draft §6.1, finished thesis §5.1), a batched twin, and exact references.

A car on a line starts at rest at ``x0`` and must reach ``x_goal``. Its action is an acceleration
``a ∈ [-1, 1]``; every transition costs ``step_reward``, arriving pays ``goal_reward`` and ends the
episode, and a transition whose new speed exceeds ``speed_limit`` is fined ``speed_penalty`` with
probability ``penalty_prob``. The fine never changes the dynamics, so a deterministic policy drives
one deterministic trajectory: it arrives after ``T`` transitions, ``n`` of them speeding, and its
return is ``R_F·[reached] + step_reward·T + R_v·K`` with ``K ~ Binomial(n, P)``. That makes the
whole task solvable exactly, which this module does:

- :class:`CarEnv` is the gymnasium environment (registered as ``thesis_rl/Car-v0``);
- :class:`BatchedCar` steps many episodes as numpy arrays (evaluation, Monte Carlo checks);
- :func:`trajectory`, :func:`return_distribution` and :func:`policy_return_distribution` give the
  exact return distribution of any deterministic policy;
- :func:`arrival_frontier`, :func:`frontier` and :func:`optimal_plan` find, by dynamic programming
  over open-loop plans, the fewest speeding transitions with which the goal can be reached in ``T``
  transitions, and from that the risk-neutral and the CVaR-optimal behaviour.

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

from thesis_rl.risk import cvar

__all__ = [
    "PRESETS",
    "CarParams",
    "car_params",
    "car_step",
    "CarEnv",
    "BatchedCar",
    "rollout_policy",
    "trajectory",
    "return_distribution",
    "policy_return_distribution",
    "exact_stats",
    "arrival_frontier",
    "min_speeding",
    "frontier",
    "optimal_plan",
    "PlanPolicy",
    "plan_policy",
    "safe_policy",
    "full_throttle",
    "ThresholdPolicy",
    "threshold_return_distribution",
    "static_cvar_optimum",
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
# Exact return distributions
# --------------------------------------------------------------------------------------------------


def trajectory(policy_fn: PolicyFn, params: CarParams) -> dict[str, Any]:
    """The one trajectory of a deterministic policy: x, v (T+1,), a (T,), T, n speeding, reached."""
    quiet = dataclasses.replace(params, penalty_prob=0.0)  # the fine never moves the car
    out = rollout_policy(policy_fn, quiet, 1, seed=0)
    traj = out["trajectory"]
    return {
        "x": traj["x"],
        "v": traj["v"],
        "a": traj["a"],
        "T": int(out["transitions"][0]),
        "n": int(out["speeding_steps"][0]),
        "reached": bool(out["reached_goal"][0]),
    }


def return_distribution(
    T: int, n: int, params: CarParams, reached: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """Atoms of ``R_F·[reached] + R_ts·T + R_v·K``, ``K ~ Binomial(n, P)``, sorted by value.

    The draft (Fig. 6.4) remarks on this binomial shape. Returns (values, probs),
    both float64 (n + 1,), with probs summing to one.
    """
    for name, value in (("T", T), ("n", n)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
            raise ValueError(f"return_distribution: {name} must be an integer ≥ 0, got {value!r}")
    if n > T:
        raise ValueError(
            f"return_distribution: n={n} speeding transitions exceed T={T} transitions"
        )
    if T > params.max_steps:
        raise ValueError(f"return_distribution: T={T} exceeds max_steps={params.max_steps}")
    p = params.penalty_prob
    ks = np.arange(n + 1)  # (n + 1,)
    probs = np.array([math.comb(n, int(k)) * p**k * (1.0 - p) ** (n - k) for k in ks])
    base = params.goal_reward * bool(reached) + params.step_reward * T
    values = base + params.speed_penalty * ks.astype(np.float64)
    order = np.argsort(values, kind="stable")
    return values[order], probs[order]


def policy_return_distribution(
    policy_fn: PolicyFn, params: CarParams
) -> tuple[np.ndarray, np.ndarray]:
    """The exact return distribution of a deterministic policy: :func:`trajectory` + binomial fines.

    A :class:`ThresholdPolicy` reacts to the fines it has drawn, so its law comes from
    :func:`threshold_return_distribution` instead (ValueError if that needs too many branches)."""
    if isinstance(policy_fn, ThresholdPolicy):
        law = threshold_return_distribution(policy_fn, params)
        if law is None:
            raise ValueError("the threshold policy's fine tree has too many branches to enumerate")
        return law
    traj = trajectory(policy_fn, params)
    return return_distribution(traj["T"], traj["n"], params, reached=traj["reached"])


def exact_stats(values: Any, probs: Any, alpha: float) -> tuple[float, float]:
    """Mean and lower-tail CVaR_α = (1/α)∫_0^α F⁻¹(u) du (draft eq. 6.1) of a discrete law, exactly."""
    values = np.asarray(values, dtype=np.float64).reshape(-1)
    probs = np.asarray(probs, dtype=np.float64).reshape(-1)
    if values.shape != probs.shape or values.size == 0:
        raise ValueError(
            f"exact_stats: values and probs must be non-empty and of equal length, "
            f"got {values.shape} and {probs.shape}"
        )
    if not (np.all(np.isfinite(values)) and np.all(np.isfinite(probs))):
        raise ValueError("exact_stats: values and probs must be finite")
    if np.any(probs < 0.0) or abs(probs.sum() - 1.0) > 1e-9:
        raise ValueError(f"exact_stats: probs must be ≥ 0 and sum to 1, got sum {probs.sum()!r}")
    if not (isinstance(alpha, (int, float, np.floating)) and 0.0 < float(alpha) <= 1.0):
        raise ValueError(f"exact_stats: alpha must lie in (0, 1], got {alpha!r}")
    # Imported here so that `import thesis_rl` (which registers the env) does not pull in torch.

    mean = float(np.dot(values, probs))
    # risk.cvar is exact on atoms: the atom that straddles alpha enters with its part below alpha.
    return mean, float(cvar(values, float(alpha), weights=probs))


# --------------------------------------------------------------------------------------------------
# Exact optima over open-loop plans
# --------------------------------------------------------------------------------------------------


def _grid_units(params: CarParams, levels: int) -> tuple[int, int, int]:
    """Integer units of the plan grid: start velocity, speed limit and goal distance.

    With actions in multiples of 1/levels, velocities live on multiples of ``du = dt/levels`` and
    positions on multiples of ``dt²/(2·levels)``: ``x' - x = dt·(v + v')/2`` becomes ``X' = X + u + u'``.
    """
    du = params.dt / levels
    unit = params.dt * params.dt / (2 * levels)
    u0, ulim = params.v0 / du, params.speed_limit / du
    for name, value in (("v0", u0), ("speed_limit", ulim)):
        if abs(value - round(value)) > 1e-9 * max(1.0, abs(value)):
            raise ValueError(
                f"exact Car references need {name} to be a multiple of dt/{levels} "
                f"(= {du}); got {getattr(params, name)}"
            )
    if params.tol >= du / 2:
        raise ValueError(f"exact Car references need tol < dt/(2·{levels}); got tol={params.tol}")
    # Speeds up to speed_limit + tol and the goal slack tol may gain this much distance off the grid.
    off_grid = params.max_steps * params.tol * params.dt + params.tol
    if off_grid >= unit / 2:
        raise ValueError(
            f"exact Car references need max_steps·tol·dt + tol < dt²/(4·{levels}); got "
            f"{off_grid:.3g} (lower tol or max_steps)"
        )
    # Arrival test x0 + X·unit ≥ x_goal - tol; the small slack absorbs the float error of the ratio.
    goal = math.ceil((params.x_goal - params.tol - params.x0) / unit - 1e-9)
    return int(round(u0)), int(round(ulim)), goal


def arrival_frontier(params: CarParams, levels: int = 1) -> list[dict[str, Any]]:
    """Pareto set of first arrivals (T, n): for each, the fewest speeding transitions and a plan.

    Dynamic programming over open-loop plans with actions in {j/levels : j = -levels..levels}: the
    state after k transitions is (velocity, speeding count) on the plan grid, and for each state only
    the farthest position matters (from the same state, going farther never arrives later nor speeds
    more). An arrival (T, n) enters the list when n is below every earlier arrival's count.

    levels = 1 (actions -1, 0, 1) is already exact for continuous actions: for a fixed set of
    speeding transitions, the farthest plan follows the largest velocity profile that changes by at
    most dt per step and stays under the caps (speed_limit off the set, dt·k after k steps), and that
    profile lies on the dt grid; the tolerance ``tol`` adds at most ``max_steps·tol·dt + tol`` of
    distance, far below one grid unit (checked). Larger ``levels`` re-derive the same frontier on finer grids.
    Returns dicts (T, n, actions) with T increasing and n decreasing.
    """
    if isinstance(levels, bool) or not isinstance(levels, (int, np.integer)) or levels < 1:
        raise ValueError(f"arrival_frontier: levels must be an integer ≥ 1, got {levels!r}")
    levels = int(levels)
    u0, ulim, goal = _grid_units(params, levels)
    kmax = _cruise_arrival(u0, ulim, goal, levels, params.max_steps)
    u_lo = min(u0, 0)  # reversing never helps, so velocities below min(v0, 0) are not needed
    n_u = u0 - u_lo + levels * kmax + 1
    n_s = kmax + 1
    neg = np.iinfo(np.int64).min // 4
    best = np.full((n_u, n_s), neg, dtype=np.int64)  # (U, S) farthest X for (velocity, speeding)
    best[u0 - u_lo, 0] = 0
    u_grid = np.arange(n_u)[:, None] + u_lo  # (U, 1) velocity in grid units
    parents: list[np.ndarray] = []  # per step: the action index that led to each state
    frontier: list[dict[str, Any]] = []
    s_cap = n_s  # only counts below the best arrival so far can still improve the frontier
    js = np.arange(levels, -levels - 1, -1)  # throttle first, so ties prefer accelerating
    speeds = u_grid[:, 0] > ulim  # (U,) whether a transition into each velocity speeds
    for k in range(1, kmax + 1):
        new_best = np.full_like(best, neg)
        new_parent = np.zeros((n_u, n_s), dtype=np.int16)
        for idx, j in enumerate(js):
            # Previous state (u - j, s_prev) → (u, s); reads shifted views of `best`.
            lo, hi = max(0, j), n_u + min(0, j)
            prev = np.full_like(best, neg)
            prev[lo:hi] = best[lo - j : hi - j]  # (U, S) indexed by the new velocity
            shifted = np.full_like(best, neg)
            shifted[~speeds] = prev[~speeds]
            shifted[speeds, 1:] = prev[speeds, :-1]  # a speeding transition adds one to s
            valid = shifted > neg
            cand = np.where(valid, shifted + (u_grid - j) + u_grid, neg)  # X + u_prev + u_new
            better = cand > new_best
            new_best = np.where(better, cand, new_best)
            new_parent = np.where(better, idx, new_parent).astype(np.int16)
        new_best[:, s_cap:] = neg
        parents.append(new_parent)
        arrived = new_best >= goal  # (U, S)
        if arrived.any():
            s_idx = np.nonzero(arrived.any(axis=0))[0]
            s_min = int(s_idx.min())
            # Of the arrivals with the fewest fines, back-track the one that got farthest.
            u_idx = int(np.argmax(np.where(arrived[:, s_min], new_best[:, s_min], neg)))
            frontier.append(
                {
                    "T": k,
                    "n": s_min,
                    "actions": _backtrack(parents, js, u_idx, s_min, u_lo, ulim, levels),
                }
            )
            s_cap = s_min
            new_best[arrived] = neg  # arrived episodes have ended
            if s_min == 0:
                break
        best = new_best
        if not (best > neg).any():
            break
    return frontier


def _cruise_arrival(u0: int, ulim: int, goal: int, levels: int, max_steps: int) -> int:
    """Steps after which the DP may stop: when "accelerate to the limit, cruise" arrives unfined.

    Once a plan without speeding has arrived, no later arrival can join the frontier. Without such
    a plan (a start above the limit, or a goal too far), the DP runs to ``max_steps``.
    """
    if u0 > ulim:
        return max_steps
    u, x = u0, 0
    for k in range(1, max_steps + 1):
        nu = min(u + levels, ulim)
        x += u + nu
        u = nu
        if x >= goal:
            return k
    return max_steps


def _backtrack(
    parents: list[np.ndarray], js: np.ndarray, u_idx: int, s: int, u_lo: int, ulim: int, levels: int
) -> np.ndarray:
    """Recover the actions of the plan that ends in state (u_idx, s) after len(parents) steps."""
    actions = []
    for parent in reversed(parents):
        j = int(js[parent[u_idx, s]])
        actions.append(j / levels)
        if u_idx + u_lo > ulim:
            s -= 1
        u_idx -= j
    return np.array(actions[::-1], dtype=np.float64)


def min_speeding(params: CarParams) -> dict[int, int]:
    """For every T the goal can be reached in, the fewest speeding transitions n_min(T).

    Waiting at rest before a plan delays its arrival without new speeding, so n_min is the frontier
    of :func:`arrival_frontier` extended as a step function up to ``max_steps``; an arrival in
    exactly T transitions with n speeding ones is possible only if n ≥ n_min(T).
    """
    points = arrival_frontier(params)
    table: dict[int, int] = {}
    for i, point in enumerate(points):
        end = points[i + 1]["T"] if i + 1 < len(points) else params.max_steps + 1
        for T in range(point["T"], end):
            table[T] = point["n"]
    return table


def frontier(params: CarParams, alpha: float = 0.1) -> list[dict[str, Any]]:
    """The risk–return frontier: every Pareto-optimal arrival (T, n) with its exact mean and CVaR_α."""
    out = []
    for point in arrival_frontier(params):
        values, probs = return_distribution(point["T"], point["n"], params)
        mean, cvar = exact_stats(values, probs, alpha)
        out.append({"T": point["T"], "n": point["n"], "mean": mean, "cvar": cvar})
    return out


def optimal_plan(params: CarParams, objective: str = "mean", alpha: float = 0.1) -> dict[str, Any]:
    """The open-loop plan maximising the mean or the CVaR_α of the return, with its actions.

    Candidates are the frontier of :func:`arrival_frontier` and, for completeness, standing still
    until truncation. Ties are broken by the other statistic, then fewer speeding transitions, then
    fewer transitions. Returns dict(T, n, mean, cvar, reached, actions); the actions, fed to
    :func:`plan_policy`, reproduce T and n in :class:`CarEnv` and :class:`BatchedCar`.
    """
    if objective not in ("mean", "cvar"):
        raise ValueError(f"optimal_plan: objective must be 'mean' or 'cvar', got {objective!r}")
    candidates = []
    for point in arrival_frontier(params):
        candidates.append({**point, "reached": True})
    candidates.append(
        {"T": params.max_steps, "n": 0, "reached": False, "actions": np.zeros(params.max_steps)}
    )
    for cand in candidates:
        values, probs = return_distribution(cand["T"], cand["n"], params, reached=cand["reached"])
        cand["mean"], cand["cvar"] = exact_stats(values, probs, alpha)
    other = "cvar" if objective == "mean" else "mean"

    def key(c: dict[str, Any]) -> tuple[float, float, int, int]:
        # Rounding makes ties robust to float noise in the statistics.
        return (round(c[objective], 9), round(c[other], 9), -c["n"], -c["T"])

    best = max(candidates, key=key)
    return {k: best[k] for k in ("T", "n", "mean", "cvar", "reached", "actions")}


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
    :func:`threshold_return_distribution`.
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


def threshold_return_distribution(
    policy: ThresholdPolicy, params: CarParams, max_branches: int = 1 << 16, gamma: float = 1.0
) -> tuple[np.ndarray, np.ndarray] | None:
    """The exact law of the return Σ_t γ^t r_t (default γ = 1) of a :class:`ThresholdPolicy`.

    Such a policy may react to the fines it has drawn, so every speeding transition splits each
    running episode into a fined branch (probability P) and an unfined one; branches that meet
    again in the same (x, v, c, return so far) are merged. Returns (values, probs) sorted by value,
    or None when more than ``max_branches`` branches would run at once.
    """
    if not isinstance(policy, ThresholdPolicy):
        raise ValueError(f"threshold_return_distribution needs a ThresholdPolicy, got {policy!r}")
    if not 0.0 < gamma <= 1.0:
        raise ValueError(f"gamma must lie in (0, 1], got {gamma}")
    p, prob = params, params.penalty_prob
    x, v = np.array([p.x0]), np.array([p.v0])  # (m,) each, m running branches
    c, g, w = policy.start(1), np.zeros(1), np.ones(1)  # threshold, return so far, probability
    ended_g, ended_w = [], []
    for t in range(p.max_steps):
        act = policy.act_fn(policy.augment(np.column_stack([x, v]), c))
        a = _clean_actions(act, len(x), "threshold_return_distribution")  # (m,)
        x, v = car_step(x, v, a, p.dt)
        speeding = v > p.speed_limit + p.tol  # (m,)
        fined = np.zeros(len(x), dtype=bool)
        if prob >= 1.0:
            fined = speeding
        elif prob > 0.0 and speeding.any():
            idx = np.nonzero(speeding)[0]  # the fined copies of the speeding branches
            x, v, c, g = (np.concatenate([arr, arr[idx]]) for arr in (x, v, c, g))
            w = np.concatenate([np.where(speeding, w * (1.0 - prob), w), w[idx] * prob])
            fined = np.concatenate([fined, np.ones(len(idx), dtype=bool)])  # (m',)
        reached = x >= p.x_goal - p.tol
        rew = p.step_reward + p.goal_reward * reached + p.speed_penalty * fined  # (m',)
        g = g + gamma**t * rew
        c = policy.next_threshold(c, rew)
        ended = reached | (t + 1 >= p.max_steps)
        ended_g.append(g[ended])
        ended_w.append(w[ended])
        keep = ~ended
        if not keep.any():
            break
        rows = np.round(np.column_stack([x[keep], v[keep], c[keep], g[keep]]), 9)  # (m, 4)
        rows, inverse = np.unique(rows, axis=0, return_inverse=True)
        w = np.bincount(inverse.reshape(-1), weights=w[keep])
        x, v, c, g = rows.T
        if len(x) > max_branches:
            return None
    values, inverse = np.unique(np.round(np.concatenate(ended_g), 9), return_inverse=True)
    probs = np.bincount(inverse.reshape(-1), weights=np.concatenate(ended_w))
    return values, probs / probs.sum()


def _integer_rewards(params: CarParams) -> tuple[int, int, int, int]:
    """|R_ts|, |R_v|, R_F and their lattice step gcd(|R_ts|, |R_v|); ValueError if not integers."""
    values = (-params.step_reward, -params.speed_penalty, params.goal_reward)
    if any(abs(r - round(r)) > 1e-9 for r in values) or values[0] <= 0:
        raise ValueError(
            "the exact static-CVaR optimum needs integer rewards and step_reward < 0, got "
            f"step_reward={params.step_reward}, speed_penalty={params.speed_penalty}, "
            f"goal_reward={params.goal_reward}"
        )
    cost, fine, goal_reward = (int(round(r)) for r in values)
    return cost, fine, goal_reward, math.gcd(cost, fine)


def _shortfall_tables(params: CarParams, levels: int):
    """The grid of :func:`static_cvar_optimum`: units, the moves, and W(X, U), the least expected
    cost Σ(|R_ts| + |R_v|·fine) still to pay until arrival (the risk-neutral problem)."""
    cost, fine, _, _ = _integer_rewards(params)
    u0, ulim, goal = _grid_units(params, levels)
    if u0 < 0:
        raise ValueError("the exact static-CVaR optimum needs v0 ≥ 0")
    # Any move into a velocity above u_cap arrives: X' ≥ 2U' − levels ≥ goal.
    u_cap = max(u0, (goal + levels + 1) // 2)
    us = np.arange(u_cap + 1)  # (U,)
    moves = []  # per action j: new velocity, whether it speeds, and validity, over U
    for j in range(-levels, levels + 1):
        new_u = us + j  # (U,)
        moves.append((new_u, new_u > ulim, new_u >= 0))
    prob = params.penalty_prob
    big = np.inf
    W = np.full((goal, u_cap + 1), big)  # (X, U)
    for X in range(goal - 1, -1, -1):
        best = np.full(u_cap + 1, big)
        for j, (new_u, speeds, valid) in zip(range(-levels, levels + 1), moves, strict=True):
            new_x = X + us + new_u  # (U,)
            arrives = (new_x >= goal) | (new_u > u_cap)
            step_cost = cost + fine * prob * speeds
            later = np.where(arrives, 0.0, W[np.minimum(new_x, goal - 1), np.clip(new_u, 0, u_cap)])
            total = np.where(valid & ~((us == 0) & (j == 0)), step_cost + later, big)
            best = np.minimum(best, total)
        W[X] = best
    return u0, ulim, goal, u_cap, us, moves, W


def _min_shortfall(params: CarParams, b: float, tables) -> float:
    """min over history-dependent policies (grid actions) of E[(b − G)^+] from the start state.

    The augmented state is (X, U, s) with s = b − (reward so far, R_F excluded) on the lattice
    b + step·k; s only grows, by |R_ts| per transition and |R_v| per fine, so the levels are
    solved from the top down. Once s ≥ R_F every outcome falls short, the shortfall is linear,
    E[(b − G)^+] = s − R_F + W(X, U), and the recursion closes exactly.
    """
    u0, ulim, goal, u_cap, _, _, W = tables
    cost, fine, goal_reward, step = _integer_rewards(params)
    levels = (len(tables[5]) - 1) // 2
    prob = params.penalty_prob
    k_lin = max(0, math.ceil((goal_reward - b) / step - 1e-9))  # first level with s ≥ R_F
    # Below k_lin at most k_lin·step/|R_ts| transitions have run, which bounds the velocity.
    n_u = min(u_cap, u0 + levels * (k_lin * step // cost + 1)) + 1
    xs, us = np.arange(goal)[:, None], np.arange(n_u)  # (X, 1), (U,)
    V: dict[int, np.ndarray] = {}

    def level(k: int, ix: np.ndarray, iu: np.ndarray) -> np.ndarray:
        if k >= k_lin:
            return b + step * k - goal_reward + W[ix, iu]
        return V[k][ix, np.minimum(iu, n_u - 1)]

    for k in range(k_lin - 1, -1, -1):
        s = b + step * k
        best = np.full((goal, n_u), np.inf)
        for j in range(-levels, levels + 1):
            new_u = us + j  # (U,)
            speeds, valid = new_u > ulim, new_u >= 0
            new_x = xs + us + new_u  # (X, U)
            arrives = (new_x >= goal) | (new_u > u_cap)[None, :]
            ix = np.minimum(new_x, goal - 1)
            iu = np.broadcast_to(np.clip(new_u, 0, u_cap), new_x.shape)
            total = np.zeros((goal, n_u))
            for fined in (False, True):
                spd = speeds[None, :] & fined  # only a speeding transition can be fined
                arrive_cost = np.maximum(s + cost + fine * spd - goal_reward, 0.0)  # (X, U)
                later = np.where(
                    spd, level(k + (cost + fine) // step, ix, iu), level(k + cost // step, ix, iu)
                )
                # the unfined outcome of a speeding move has weight 1 − P, of any other move 1
                weight = np.where(speeds, prob, 0.0) if fined else np.where(speeds, 1 - prob, 1.0)
                total = total + weight[None, :] * np.where(arrives, arrive_cost, later)
            best = np.minimum(best, np.where(valid[None, :], total, np.inf))
        V[k] = best
    return float(level(0, np.array(0), np.array(u0)))


def static_cvar_optimum(params: CarParams, alpha: float = 0.1, levels: int = 1) -> dict[str, Any]:
    """The static CVaR_α of the (undiscounted) return, maximised over history-dependent policies.

    CVaR_α(G) = max_b {b − min_π E[(b − G)^+]/α} (Rockafellar & Uryasev 2000; Bäuerle & Ott 2011):
    for each threshold b the inner minimum is an MDP on the state augmented with the reward so far,
    solved exactly by dynamic programming over (position, velocity, shortfall level) with actions
    on the grid {j/levels}. For a fixed policy the outer maximum sits at an atom of its return,
    and atoms of arriving returns lie on R_F − step·m (step = gcd(|R_ts|, |R_v|)), so b runs over
    that lattice from the largest arriving return down until b falls below the best value found
    (the objective never exceeds b); returns without arriving (−|R_ts|·max_steps and below) lie
    far beneath any arriving plan's and are not candidates. Returns dict(cvar, threshold, table) with ``table`` the rows
    (b, min shortfall, b − shortfall/α), and ``open_loop``, the best open-loop plan's CVaR_α
    (:func:`optimal_plan`) for comparison.
    """
    if not (isinstance(alpha, (int, float)) and 0.0 < float(alpha) <= 1.0):
        raise ValueError(f"static_cvar_optimum: alpha must lie in (0, 1], got {alpha!r}")
    if isinstance(levels, bool) or not isinstance(levels, (int, np.integer)) or levels < 1:
        raise ValueError(f"static_cvar_optimum: levels must be an integer ≥ 1, got {levels!r}")
    cost, _, goal_reward, step = _integer_rewards(params)
    tables = _shortfall_tables(params, int(levels))
    table, best, best_b = [], -math.inf, None
    fastest = arrival_frontier(params, int(levels))[0]["T"]
    b = float(goal_reward - cost * fastest)  # the fastest arrival unfined: the largest return
    while b > best:
        shortfall = _min_shortfall(params, b, tables)
        value = b - shortfall / alpha
        table.append({"b": b, "shortfall": shortfall, "ru": value})
        if value > best + 1e-9:
            best, best_b = value, b
        b -= step
    open_loop = optimal_plan(params, "cvar", alpha)["cvar"]
    return {"cvar": best, "threshold": best_b, "table": table, "open_loop": open_loop}
