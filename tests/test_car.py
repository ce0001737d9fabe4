"""The Car task: parameters, gymnasium env, batched twin, exact return laws and exact optima."""

import importlib
import math
import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import thesis_rl  # noqa: F401  (registers thesis_rl/Car-v0)
from thesis_rl.envs import car as car_mod
from thesis_rl.envs.car import (
    BatchedCar,
    CarEnv,
    CarParams,
    car_params,
    full_throttle,
    plan_policy,
    rollout_policy,
    safe_policy,
)
from thesis_rl.envs.car_exact import (
    arrival_frontier,
    exact_stats,
    frontier,
    min_speeding,
    optimal_plan,
    policy_return_distribution,
    return_distribution,
    trajectory,
)

# --------------------------------------------------------------------------------------------------
# Parameters
# --------------------------------------------------------------------------------------------------


def test_presets_match_the_thesis():
    draft, final = car_params("draft"), car_params("final")
    assert (draft.x_goal, draft.goal_reward, draft.speed_penalty) == (2.0, 270.0, -20.0)
    assert (final.x_goal, final.goal_reward, final.speed_penalty) == (2.5, 370.0, -25.0)
    for p in (draft, final):
        assert (p.step_reward, p.speed_limit, p.dt, p.max_steps) == (-10.0, 1.0, 0.1, 400)
        assert (p.x0, p.v0, p.penalty_prob, p.tol) == (0.0, 0.0, 0.0, 1e-6)
    assert car_params("final", penalty_prob=0.2, max_steps=50).max_steps == 50
    assert CarParams() == draft


def test_unknown_preset_and_field_list_the_valid_ones():
    with pytest.raises(ValueError, match="draft, final"):
        car_params("fast")
    with pytest.raises(ValueError, match="valid fields are x_goal"):
        car_params("draft", goal=3.0)
    with pytest.raises(ValueError, match="draft, final"):
        CarEnv(preset="nope")


@pytest.mark.parametrize(
    "field, value",
    [
        ("penalty_prob", -0.1),
        ("penalty_prob", 1.5),
        ("dt", 0.0),
        ("dt", -0.1),
        ("max_steps", 0),
        ("max_steps", 2.5),
        ("max_steps", True),
        ("speed_penalty", 5.0),
        ("speed_limit", 0.0),
        ("x_goal", 0.0),
        ("tol", -1e-6),
        ("goal_reward", math.nan),
        ("step_reward", math.inf),
        ("x0", "0"),
    ],
)
def test_bad_params_raise(field, value):
    with pytest.raises(ValueError, match=field):
        car_params("draft", **{field: value})


# --------------------------------------------------------------------------------------------------
# The gymnasium environment
# --------------------------------------------------------------------------------------------------


def test_check_env_passes():
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # check_env reports problems as warnings
        for preset, penalty_prob in [("draft", 0.2), ("final", 1.0)]:
            # Made through gymnasium so the env has a spec (check_env wants one for its render test).
            env = gymnasium.make("thesis_rl/Car-v0", preset=preset, penalty_prob=penalty_prob)
            check_env(env.unwrapped)


def test_registered_and_made_with_kwargs():
    env = gymnasium.make("thesis_rl/Car-v0", preset="final", penalty_prob=0.2)
    assert env.spec.max_episode_steps is None
    assert env.unwrapped.params == car_params("final", penalty_prob=0.2)
    obs, info = env.reset(seed=3)
    assert obs.dtype == np.float32 and obs.shape == (2,) and info["steps"] == 0
    obs, rew, terminated, truncated, info = env.step(np.array([1.0], dtype=np.float32))
    assert rew == -10.0 and not terminated and not truncated
    assert set(info) >= {"speeding", "penalised", "steps"}
    # Registering again (a reload of the package) is a no-op, not an error or a warning.
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        importlib.reload(importlib.import_module("thesis_rl.envs"))
        importlib.import_module("thesis_rl.envs").register_envs()


def test_ten_small_steps_do_not_speed_and_full_throttle_lands_on_the_goal():
    env = CarEnv(preset="draft", penalty_prob=1.0)
    env.reset(seed=0)
    for _ in range(10):
        _, rew, _, _, info = env.step([1.0])
        assert not info["speeding"] and rew == -10.0
    x, v = env.state
    assert v == 0.9999999999999999 and abs(x - 0.5) < 1e-12  # the float effect the tol absorbs
    _, rew, _, _, info = env.step([0.0])
    assert not info["speeding"]  # cruising at v ≈ 1 is not speeding
    _, rew, _, _, info = env.step([1.0])
    assert info["speeding"] and info["penalised"] and rew == -30.0

    env.reset(seed=0)
    for k in range(1, 21):
        _, rew, terminated, truncated, info = env.step([1.0])
        assert terminated == (k == 20) and not truncated
    assert abs(env.state[0] - 2.0) < 1e-12 and info["steps"] == 20 and info["reached_goal"]
    assert rew == -10.0 + 270.0 - 20.0  # step, goal and (P = 1) the fine on the last step
    # Twenty half-throttle steps overshoot v = 1 by one ulp: the tolerance keeps that legal.
    env.reset(seed=0)
    batch = BatchedCar(car_params("draft", penalty_prob=1.0), 2, seed=0)
    batch.reset()
    for _ in range(20):
        _, _, _, _, info = env.step([0.5])
        _, _, _, _, batch_info = batch.step(np.full(2, 0.5))
        assert not info["speeding"] and not batch_info["speeding"].any()
    assert env.state[1] == 1.0000000000000002 and batch.v[0] == env.state[1]
    # The knife edge: a hair below full throttle costs a step.
    assert trajectory(lambda obs: np.full(len(obs), 0.999), car_params("draft"))["T"] == 21


def test_actions_are_clipped_and_bad_actions_raise():
    env = CarEnv()
    env.reset(seed=0)
    env.step([5.0])
    clipped = env.state
    env.reset(seed=0)
    env.step([1.0])
    assert env.state == clipped and np.allclose(clipped, (0.005, 0.1), atol=1e-15)
    with pytest.raises(ValueError, match="finite"):
        env.step([math.nan])
    with pytest.raises(ValueError, match="shape"):
        env.step([1.0, 1.0])
    with pytest.raises(ValueError, match="render"):
        CarEnv(render_mode="human")
    with pytest.raises(ValueError, match="unknown option"):
        env.reset(options={"speed": 1.0})


def test_reset_options_and_step_order():
    env = CarEnv(preset="draft")
    with pytest.raises(RuntimeError, match="reset"):
        env.step([0.0])
    obs, _ = env.reset(seed=0, options={"x": 1.95, "v": 1.0})
    assert np.allclose(obs, [1.95, 1.0])
    _, rew, terminated, _, _ = env.step([0.0])
    assert terminated and rew == 260.0
    with pytest.raises(RuntimeError, match="ended"):
        env.step([0.0])


def test_truncation_at_max_steps():
    env = CarEnv(preset="draft", penalty_prob=1.0)
    env.reset(seed=0)
    total = 0.0
    for k in range(1, 401):
        _, rew, terminated, truncated, info = env.step([0.0])
        total += rew
        assert not terminated and truncated == (k == 400)
    assert total == -4000.0 and info["steps"] == 400
    short = rollout_policy(full_throttle, car_params("draft", max_steps=5), 3, seed=0)
    assert np.all(short["transitions"] == 5) and not short["reached_goal"].any()
    assert np.all(short["returns"] == -50.0)


def _penalty_sequence(env, seed, n_steps=30):
    env.reset(seed=seed)
    flags = []
    for _ in range(n_steps):
        _, _, terminated, truncated, info = env.step([1.0])
        flags.append(info["penalised"])
        if terminated or truncated:
            env.reset()
    return flags


def test_seeding_is_reproducible():
    env_a, env_b = CarEnv(penalty_prob=0.5), CarEnv(penalty_prob=0.5)
    assert _penalty_sequence(env_a, 7) == _penalty_sequence(env_b, 7)
    assert _penalty_sequence(env_a, 7) != _penalty_sequence(env_b, 8)
    p = car_params("draft", penalty_prob=0.5)
    r1 = rollout_policy(full_throttle, p, 50, seed=11)["returns"]
    r2 = rollout_policy(full_throttle, p, 50, seed=11)["returns"]
    r3 = rollout_policy(full_throttle, p, 50, seed=12)["returns"]
    assert np.array_equal(r1, r2) and not np.array_equal(r1, r3)


# --------------------------------------------------------------------------------------------------
# The batched twin
# --------------------------------------------------------------------------------------------------


def _random_actions(n_episodes, n_steps, seed):
    """Random action sequences that sometimes reach the goal and sometimes truncate."""
    rng = np.random.default_rng(seed)
    drift = rng.uniform(-0.3, 1.0, size=(n_episodes, 1))
    return np.clip(drift + rng.normal(0.0, 0.6, size=(n_episodes, n_steps)), -1.3, 1.3)


@pytest.mark.parametrize("penalty_prob", [0.0, 1.0, 0.4])
def test_batched_equals_gym_env_step_for_step(penalty_prob):
    params = car_params("draft", penalty_prob=penalty_prob, max_steps=40)
    n, horizon = 24, 45
    actions = _random_actions(n, horizon, seed=1)
    batch = BatchedCar(params, n, seed=5)
    batch_obs = [batch.reset()]
    batch_out = []
    for k in range(horizon):
        obs, rew, term, trunc, info = batch.step(actions[:, k : k + 1])  # (n, 1) actions
        batch_obs.append(obs)
        batch_out.append((rew, term, trunc, info["speeding"], info["penalised"], info["active"]))
    assert batch.all_done
    outcomes = set()
    for i in range(n):
        env = CarEnv.from_params(params)
        obs, _ = env.reset(seed=100 + i)
        assert np.array_equal(obs, batch_obs[0][i])
        ended = False
        for k in range(horizon):
            rew_b, term_b, trunc_b, speed_b, pen_b, active_b = (a[i] for a in batch_out[k])
            assert active_b == (not ended)
            if ended:  # frozen: no reward, no flags, same observation
                assert rew_b == 0.0 and not (term_b or trunc_b or speed_b or pen_b)
                assert np.array_equal(batch_obs[k + 1][i], batch_obs[k][i])
                continue
            obs, rew, term, trunc, info = env.step(actions[i, k : k + 1])
            assert np.array_equal(obs, batch_obs[k + 1][i])
            assert (term, trunc, info["speeding"]) == (term_b, trunc_b, speed_b)
            if penalty_prob in (0.0, 1.0):  # otherwise the two draw fines from different streams
                assert info["penalised"] == pen_b and rew == rew_b
            ended = term or trunc
            if ended:
                outcomes.add("goal" if term else "time")
        assert ended
    assert outcomes == {"goal", "time"}  # the random plans exercised both endings


def test_batched_bad_inputs():
    params = car_params("draft")
    with pytest.raises(ValueError, match="CarParams"):
        BatchedCar({"x_goal": 2.0}, 3)
    with pytest.raises(ValueError, match="n_envs"):
        BatchedCar(params, 0)
    env = BatchedCar(params, 3, seed=0)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(3))
    env.reset()
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(4))
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([0.0, math.inf, 0.0]))


def test_rollout_trajectory_shapes():
    out = rollout_policy(safe_policy(car_params("final")), car_params("final"), 4, seed=0)
    traj = out["trajectory"]
    assert len(traj["a"]) == 30 and len(traj["x"]) == len(traj["v"]) == 31
    assert np.all(out["transitions"] == 30) and out["reached_goal"].all()
    assert np.all(out["speeding_steps"] == 0) and np.allclose(out["returns"], 70.0)
    assert np.isclose(traj["x"][-1], 2.5) and np.isclose(traj["v"].max(), 1.0)


# --------------------------------------------------------------------------------------------------
# Exact return distributions
# --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "preset, penalty_prob, T, n", [("draft", 0.2, 20, 10), ("final", 0.3, 29, 5)]
)
def test_binomial_return_distribution(preset, penalty_prob, T, n):
    p = car_params(preset, penalty_prob=penalty_prob)
    values, probs = return_distribution(T, n, p)
    assert len(values) == n + 1 and np.all(np.diff(values) >= 0)
    assert math.isclose(probs.sum(), 1.0, abs_tol=1e-12)
    mean = p.goal_reward + p.step_reward * T + p.speed_penalty * n * penalty_prob
    var = p.speed_penalty**2 * n * penalty_prob * (1 - penalty_prob)
    assert math.isclose(values @ probs, mean, abs_tol=1e-9)
    assert math.isclose(((values - mean) ** 2) @ probs, var, rel_tol=1e-9)
    # The worst atom is "fined on every speeding transition".
    assert math.isclose(probs[0], penalty_prob**n, rel_tol=1e-12)
    lost, lost_probs = return_distribution(400, 0, p, reached=False)
    assert lost.tolist() == [-4000.0] and lost_probs.tolist() == [1.0]


def test_return_distribution_bad_inputs():
    p = car_params("draft")
    for T, n in [(-1, 0), (5, 6), (401, 0), (3.0, 1), (True, 0)]:
        with pytest.raises(ValueError, match="return_distribution"):
            return_distribution(T, n, p)


def test_exact_stats_closed_forms():
    mean, cvar = exact_stats([0.0, 1.0], [0.05, 0.95], 0.1)
    assert math.isclose(mean, 0.95) and math.isclose(cvar, 0.5)  # half the tail mass sits at 1
    assert exact_stats([3.0, -1.0], [0.5, 0.5], 1.0) == (1.0, 1.0)
    assert exact_stats([3.0, -1.0], [0.5, 0.5], 0.5)[1] == -1.0
    # Uniform atoms 1..10: CVaR_0.25 = (1 + 2 + 0.5·3) / 2.5.
    assert math.isclose(exact_stats(np.arange(10, 0, -1), np.full(10, 0.1), 0.25)[1], 1.8)
    for args in [([1.0], [0.5], 0.1), ([1.0, 2.0], [0.5], 0.1), ([1.0], [1.0], 0.0), ([], [], 0.5)]:
        with pytest.raises(ValueError, match="exact_stats"):
            exact_stats(*args)


# --------------------------------------------------------------------------------------------------
# Exact optima: T, n, mean and CVaR_0.1 of the best open-loop plans, both presets, P ∈ {0, 1, 0.2}
# --------------------------------------------------------------------------------------------------

# preset, P, objective, T, n, mean, CVaR_0.1, tolerance (0.05 where the table rounds)
EXACT_OPTIMA = [
    ("draft", 0.0, "mean", 20, 10, 70.0, 70.0, 1e-9),
    ("draft", 0.0, "cvar", 20, 10, 70.0, 70.0, 1e-9),
    ("draft", 1.0, "mean", 25, 0, 20.0, 20.0, 1e-9),
    ("draft", 1.0, "cvar", 25, 0, 20.0, 20.0, 1e-9),
    ("draft", 0.2, "mean", 20, 10, 30.0, -18.0, 0.05),
    ("draft", 0.2, "cvar", 25, 0, 20.0, 20.0, 1e-9),
    ("final", 0.0, "mean", 23, 12, 140.0, 140.0, 1e-9),
    ("final", 0.0, "cvar", 23, 12, 140.0, 140.0, 1e-9),
    ("final", 1.0, "mean", 30, 0, 70.0, 70.0, 1e-9),
    ("final", 1.0, "cvar", 30, 0, 70.0, 70.0, 1e-9),
    ("final", 0.2, "mean", 23, 12, 80.0, 15.9, 0.05),
    ("final", 0.2, "cvar", 30, 0, 70.0, 70.0, 1e-9),
]


@pytest.mark.parametrize("preset, P, objective, T, n, mean, cvar, tol", EXACT_OPTIMA)
def test_exact_optima_table(preset, P, objective, T, n, mean, cvar, tol):
    params = car_params(preset, penalty_prob=P)
    plan = optimal_plan(params, objective, alpha=0.1)
    assert (plan["T"], plan["n"], plan["reached"]) == (T, n, True)
    assert abs(plan["mean"] - mean) < 1e-9  # every mean of the table is exact
    assert abs(plan["cvar"] - cvar) < tol
    # The plan's actions, simulated by the gym env, arrive in T transitions with n speeding ones.
    env = CarEnv(preset=preset, penalty_prob=P)
    env.reset(seed=0)
    speeding = 0
    for k, a in enumerate(plan["actions"], start=1):
        _, _, terminated, _, info = env.step([a])
        speeding += info["speeding"]
        assert terminated == (k == T)
    assert speeding == n


def test_named_policies_reproduce_the_table():
    draft = car_params("draft", penalty_prob=0.2)
    mean, cvar = exact_stats(*policy_return_distribution(full_throttle, draft), 0.1)
    assert abs(mean - 30.0) < 1e-9 and abs(cvar - (-18.0)) < 0.05
    for preset, T, value in [("draft", 25, 20.0), ("final", 30, 70.0)]:
        params = car_params(preset, penalty_prob=0.2)
        traj = trajectory(safe_policy(params), params)
        assert (traj["T"], traj["n"], traj["reached"]) == (T, 0, True)
        assert exact_stats(*policy_return_distribution(safe_policy(params), params), 0.1) == (
            value,
            value,
        )
    # In the final preset plain full throttle arrives at T = 23 but speeds once more than needed.
    traj = trajectory(full_throttle, car_params("final"))
    assert (traj["T"], traj["n"]) == (23, 13)


def test_frontier_is_pareto_and_grid_independent():
    for preset in ("draft", "final"):
        params = car_params(preset, penalty_prob=0.2)
        coarse = [(p["T"], p["n"]) for p in arrival_frontier(params)]
        for levels in (2, 4):
            assert [(p["T"], p["n"]) for p in arrival_frontier(params, levels=levels)] == coarse
        Ts, ns = zip(*coarse, strict=True)
        assert np.all(np.diff(Ts) > 0) and np.all(np.diff(ns) < 0) and ns[-1] == 0
        points = frontier(params, 0.1)
        assert [(p["T"], p["n"]) for p in points] == coarse
        table = min_speeding(params)
        assert min(table) == Ts[0] and max(table) == params.max_steps
        assert all(table[T] == n for T, n in coarse) and table[params.max_steps] == 0
    draft = [(p["T"], p["n"]) for p in arrival_frontier(car_params("draft"))]
    assert draft == [(20, 10), (21, 9), (22, 8), (23, 7), (24, 5), (25, 0)]


class _MatrixPlan:
    """Per-episode open-loop plans for brute force: row i is episode i's action sequence."""

    def __init__(self, actions):
        self.actions, self.k = actions, 0

    def reset(self):
        self.k = 0

    def __call__(self, obs):
        k = min(self.k, self.actions.shape[1] - 1)
        self.k += 1
        return self.actions[:, k]


@pytest.mark.parametrize("preset", ["draft", "final"])
def test_brute_force_plans_never_beat_the_frontier(preset):
    params = car_params(preset, max_steps=45)
    table = min_speeding(params)
    horizon = 45
    # "Accelerate, cruise, accelerate, brake" plans on the grid, every combination of lengths ...
    plans = []
    for a1 in range(6, 16):
        for c in range(0, 18):
            for a2 in range(0, 16):
                for b in range(0, 3):
                    row = [1.0] * a1 + [0.0] * c + [1.0] * a2 + [-1.0] * b
                    plans.append((row + [0.0] * horizon)[:horizon])
    grid = np.array(plans)
    # ... and random continuous plans around them.
    rng = np.random.default_rng(0)
    noisy = np.clip(
        grid[rng.integers(len(grid), size=3000)] + rng.normal(0, 0.3, (3000, horizon)), -1, 1
    )
    found = {}
    for actions in (grid, noisy, _random_actions(3000, horizon, seed=2)):
        out = rollout_policy(_MatrixPlan(actions), params, len(actions), seed=0)
        for T, n, reached in zip(
            out["transitions"], out["speeding_steps"], out["reached_goal"], strict=True
        ):
            if reached:
                assert T in table and n >= table[T], (T, n)
                found[int(T)] = min(found.get(int(T), n), int(n))
    # The grid family attains the frontier at every T it reaches.
    for T in range(min(table), 31):
        assert found[T] == table[T]


def test_monte_carlo_agrees_with_the_exact_distribution():
    params = car_params("draft", penalty_prob=0.2)
    values, probs = policy_return_distribution(full_throttle, params)
    mean, cvar = exact_stats(values, probs, 0.1)
    n_episodes = 4000
    out = rollout_policy(full_throttle, params, n_episodes, seed=123)
    returns = out["returns"]
    assert np.all(out["transitions"] == 20) and np.all(out["speeding_steps"] == 10)
    sd = math.sqrt(((values - mean) ** 2) @ probs)
    # CLT: the sample mean is within 4 standard errors with probability > 0.9999.
    assert abs(returns.mean() - mean) < 4 * sd / math.sqrt(n_episodes)
    freq = np.array([np.mean(np.isclose(returns, v)) for v in values])
    assert math.isclose(freq.sum(), 1.0)
    # Each atom's frequency within 4 binomial standard errors (plus one sample for tiny atoms).
    bound = 4 * np.sqrt(probs * (1 - probs) / n_episodes) + 1 / n_episodes
    assert np.all(np.abs(freq - probs) < bound)
    assert np.all(out["penalised_steps"] == (70.0 - returns) / 20.0)


def test_exact_references_reject_off_grid_params():
    with pytest.raises(ValueError, match="speed_limit"):
        arrival_frontier(car_params("draft", speed_limit=1.05))
    with pytest.raises(ValueError, match="v0"):
        optimal_plan(car_params("draft", v0=0.033))
    with pytest.raises(ValueError, match="objective"):
        optimal_plan(car_params("draft"), objective="median")
    with pytest.raises(ValueError, match="levels"):
        arrival_frontier(car_params("draft"), levels=0)


def test_unreachable_goal_falls_back_to_standing_still():
    params = car_params("draft", max_steps=15, step_reward=-1.0)
    assert arrival_frontier(params) == [] and min_speeding(params) == {}
    plan = optimal_plan(params, "cvar")
    assert (plan["T"], plan["n"], plan["reached"], plan["mean"]) == (15, 0, False, -15.0)


def test_plan_policy_counts_steps_and_resets():
    policy = plan_policy([1.0, -1.0])
    assert policy(np.zeros((3, 2))).tolist() == [1.0, 1.0, 1.0]
    assert policy(np.zeros((3, 2))).tolist() == [-1.0, -1.0, -1.0]
    assert policy(np.zeros((3, 2))).tolist() == [0.0, 0.0, 0.0]
    policy.reset()
    assert policy(np.zeros((1, 2))).tolist() == [1.0]
    with pytest.raises(ValueError, match="finite"):
        plan_policy([1.0, math.nan])
    cruise = car_mod.safe_policy(car_params("draft"))
    assert np.allclose(cruise(np.array([[0.0, 0.95], [0.0, 0.2], [0.0, 1.3]])), [0.5, 1.0, -1.0])
