"""The critic-only experiments of chapter 07: exact references, replays, the runners, the tables."""

import dataclasses

import numpy as np
import pytest
import torch

from thesis_rl.car import critic_study as cs
from thesis_rl.car.grid import CAR_AGENT_CONFIG
from thesis_rl.envs.car import BatchedCar, car_params, car_step
from thesis_rl.risk import cvar

torch.set_num_threads(1)  # small networks: one thread is fastest, and the machine is shared


@pytest.mark.parametrize("preset", ["draft", "final"])
def test_cliff_values_match_rollouts(preset):
    params = car_params(preset, penalty_prob=0.2)
    gamma, n = 0.99, 20_000
    for first, expected in zip(
        [-0.5, 0.0, 0.5], cs.cliff_values(params, [-0.5, 0.0, 0.5], 0.1, gamma), strict=True
    ):
        env = BatchedCar(params, n, seed=1)
        env.reset()
        env.x[:], env.v[:] = cs.cliff_state(params)
        returns, discount, act = np.zeros(n), 1.0, first
        while not env.all_done:
            _, rew, _, _, _ = env.step(np.full(n, act))
            returns += discount * rew
            discount *= gamma
            act = 0.0  # then cruise: never fined, arrives on the next transition
        assert cvar(returns, 0.1) == pytest.approx(expected, abs=1e-9)
    arrive = params.step_reward + params.goal_reward
    assert cs.cliff_values(params, [0.0], 0.5, gamma)[0] == arrive
    # CVaR_0.5 of a fine with probability 0.2: the worst half holds all of it, 0.4 of the mass
    assert cs.cliff_values(params, [1.0], 0.5, gamma)[0] == pytest.approx(
        arrive + params.speed_penalty * 0.4
    )
    with pytest.raises(ValueError, match="alpha"):
        cs.cliff_values(params, [0.0], 0.0, gamma)


def test_exact_throttle_quantiles_without_risk_are_the_discounted_return():
    params = car_params("draft", penalty_prob=0.0)
    gamma = 0.99
    expected = -10 * sum(gamma**t for t in range(20)) + 270 * gamma**19
    q = cs.exact_throttle_quantiles(params, gamma, np.array([0.05, 0.5, 0.95]))
    np.testing.assert_allclose(q, expected)
    risky = cs.exact_throttle_quantiles(
        car_params("draft", penalty_prob=0.2), gamma, np.array([0.05, 0.95])
    )
    assert risky[0] < risky[1] <= expected + 1e-9


def test_coverage_replay_holds_true_car_transitions():
    params = car_params("draft", penalty_prob=0.2)
    buf = cs.coverage_replay(params, 3000, at_limit=0.3, seed=0)
    obs, act, rew = buf.obs[: len(buf)], buf.act[: len(buf), 0], buf.rew[: len(buf)]
    nx, nv = car_step(obs[:, 0], obs[:, 1], act, params.dt)
    np.testing.assert_allclose(
        buf.next_obs[: len(buf)], np.stack([nx, nv], 1), rtol=1e-6, atol=1e-7
    )  # float32
    near = np.abs(obs[:, 1] - 1.0) <= 0.05
    assert 0.25 < near.mean() < 0.45
    assert set(np.round(np.unique(rew), 6)) <= {-10.0, -30.0, 260.0, 240.0}
    with pytest.raises(ValueError, match="at_limit"):
        cs.coverage_replay(params, 10, at_limit=1.5)


def test_critic_runners_are_seeded_and_finite():
    params = car_params("draft", penalty_prob=0.2)
    config = cs.study_configs(CAR_AGENT_CONFIG)["polyak 0.05, κ 1"]
    assert config.alpha == 0.1 and config.polyak == 0.05 and config.target_noise == 0.0
    buf = cs.throttle_replay(params, 500)
    levels = np.array([0.1, 0.5, 0.9])
    q1 = cs.evaluate_throttle(buf, config, 20, levels, seed=0)
    q2 = cs.evaluate_throttle(buf, config, 20, levels, seed=0)
    assert q1.shape == (3,) and np.all(np.isfinite(q1))
    np.testing.assert_array_equal(q1, q2)
    cover = cs.coverage_replay(params, 500)
    acts = [-1.0, 0.0, 1.0]
    z1 = cs.cliff_study(cover, config, 20, acts, cs.cliff_state(params))
    z2 = cs.cliff_study(cover, config, 20, acts, cs.cliff_state(params))
    assert z1.shape == (3,) and np.all(np.isfinite(z1))
    np.testing.assert_array_equal(z1, z2)
    with pytest.raises(ValueError, match="n_updates"):
        cs.cliff_study(cover, config, -1, acts, cs.cliff_state(params))
    assert dataclasses.asdict(cs.budget("smoke")).keys() == {
        "transitions", "evaluation_updates", "cliff_updates", "immediate_updates",
    }  # fmt: skip
    # γ = 0 skips the search and is seeded too
    flat = dataclasses.replace(config, gamma=0.0)
    y1 = cs.cliff_study(cover, flat, 20, acts, cs.immediate_state(params))
    y2 = cs.cliff_study(cover, flat, 20, acts, cs.immediate_state(params))
    assert np.all(np.isfinite(y1))
    np.testing.assert_array_equal(y1, y2)


def test_the_cliff_is_the_same_step_with_the_fine_certain():
    acts = np.linspace(-1, 1, 9)
    risky, certain = car_params("draft", penalty_prob=0.2), car_params("draft", penalty_prob=1.0)
    np.testing.assert_array_equal(
        cs.cliff_values(risky, acts, 0.1, 0.99), cs.cliff_values(certain, acts, 0.1, 0.99)
    )


@pytest.mark.parametrize("preset", ["draft", "final"])
@pytest.mark.parametrize("prob", [0.2, 1.0])
def test_immediate_values_match_one_step_rollouts(preset, prob):
    params = car_params(preset, penalty_prob=prob)
    n, acts = 20_000, [-0.5, 0.0, 1e-7, 0.5, 1.0]
    for act, expected in zip(acts, cs.immediate_values(params, acts, 0.1), strict=True):
        env = BatchedCar(params, n, seed=2)
        env.reset()
        env.x[:], env.v[:] = cs.immediate_state(params)
        _, rew, terminated, _, _ = env.step(np.full(n, act))
        assert not terminated.any()
        assert cvar(rew, 0.1) == pytest.approx(expected, abs=1e-9)
    assert cs.immediate_values(params, [1.0], 1.0)[0] == pytest.approx(
        params.step_reward + prob * params.speed_penalty
    )
    with pytest.raises(ValueError, match="alpha"):
        cs.immediate_values(params, [0.0], 1.5)


@pytest.mark.parametrize("preset", ["draft", "final"])
def test_cruise_value_is_the_closed_form_and_the_rollout(preset):
    params = car_params(preset, penalty_prob=0.2)
    gamma, speed = 0.99, 0.95
    x, v = 1.0, speed
    # closed form: at v = speed with a = 0 every transition covers speed·dt, none is fined
    n_steps = int(np.ceil((params.x_goal - x - params.tol) / (speed * params.dt)))
    closed = sum(gamma**t * params.step_reward for t in range(n_steps - 1)) + gamma ** (
        n_steps - 1
    ) * (params.step_reward + params.goal_reward)
    assert cs.cruise_value(params, [x, v], speed, gamma) == pytest.approx(closed, abs=1e-9)
    # from below the cruise speed: a = 0, then accelerate to it; checked on the batched env,
    # where any fine would show up as spread across episodes
    n = 2_000
    env = BatchedCar(params, n, seed=3)
    env.reset()
    env.x[:], env.v[:] = x, 0.8
    returns, discount, act = np.zeros(n), 1.0, np.zeros(n)
    while not env.all_done:
        _, rew, _, _, _ = env.step(act)
        returns += discount * rew
        discount *= gamma
        act = np.clip((speed - env.v) / params.dt, -1.0, 1.0)
    assert np.ptp(returns) == 0.0
    assert cs.cruise_value(params, [x, 0.8], speed, gamma) == pytest.approx(returns[0], abs=1e-9)


def test_cruise_value_rejects_plans_that_speed():
    params = car_params("draft", penalty_prob=0.2)
    with pytest.raises(ValueError, match="speed must lie"):
        cs.cruise_value(params, [1.0, 1.0], 1.05, 0.99)
    with pytest.raises(ValueError, match="above the cruise speed"):
        cs.cruise_value(params, [1.0, 1.0], 0.9, 0.99)


def test_cruise_action_and_study():
    params = car_params("draft", penalty_prob=0.2)
    obs = torch.tensor([[0.5, 0.5], [0.5, 0.9], [0.5, 0.95], [0.5, 1.2]])
    np.testing.assert_allclose(
        cs.cruise_action(obs, 0.95, params.dt).numpy().ravel(), [1.0, 0.5, 0.0, -1.0], atol=1e-6
    )
    config = cs.study_configs(CAR_AGENT_CONFIG)["polyak 0.05, κ 1"]
    cover = cs.coverage_replay(params, 500)
    state = [1.0, 0.95]
    z1 = cs.cruise_study(cover, params, config, 20, 0.95, state, seed=0)
    z2 = cs.cruise_study(cover, params, config, 20, 0.95, state, seed=0)
    assert np.isfinite(z1) and z1 == z2
    with pytest.raises(ValueError, match="n_updates"):
        cs.cruise_study(cover, params, config, -1, 0.95, state)
    with pytest.raises(ValueError, match="speed must be positive"):
        cs.cruise_study(cover, params, config, 5, 0.0, state)


def _fake_study():
    """A study result with hand-made numbers, in the shape :func:`cs.run_study` returns."""
    from thesis_rl.budgets import critic_study_budget

    levels = (np.arange(100) + 0.5) / 100
    actions = np.linspace(-1.0, 1.0, 41)
    step = np.where(actions > 0, 240.0, np.where(actions < 0, 247.4, 260.0))
    return {
        "budget": critic_study_budget("smoke"),
        "levels": levels,
        "exact_quantiles": 10.0 * levels,
        "evaluation": {"recipe": np.full(100, 3.0)},
        "actions": actions,
        "state": np.array([1.9, 1.0]),
        "exact_cliff": step,
        "cliff": {"polyak 0.05, κ 1": step + 1.0},
        "cliff_certain": {"polyak 0.05, κ 1, P = 1": step - 1.0},
        "immediate_state": np.array([1.0, 1.0]),
        "exact_immediate": np.where(actions > 0, -30.0, -10.0),
        "immediate": {"γ 0, κ 1": np.full(41, -20.0)},
        "cruise_state": np.array([1.0, 0.95]),
        "cruise": {"P = 0.2": 180.0, "P = 0": 190.0},
        "exact_cruise": 191.5,
    }


def test_study_tables_read_the_study_at_the_named_actions_and_levels():
    study = _fake_study()
    evaluation = cs.evaluation_table(study).splitlines()
    assert (
        evaluation[2] == "| exact | 5.0 | 0.5 | 9.0 |"
        and evaluation[3] == "| recipe | 3.0 | 3.0 | 0.0 |"
    )
    cliff = cs.cliff_table(study).splitlines()
    assert cliff[0] == "|  | a = -1.00 | a = -0.10 | a = +0.00 | a = +0.10 | a = +1.00 |"
    assert cliff[2] == "| exact | 247.4 | 247.4 | 260.0 | 240.0 | 240.0 |"
    assert cliff[4].startswith("| critic, polyak 0.05, κ 1, P = 1 | 246.4 |")
    assert cs.immediate_table(study).count("\n") == 3
    cruise = cs.cruise_critic_table(study).splitlines()
    assert cruise[0].startswith("| replay | critic's CVaR_0.1 at (x 1, v 0.95), a = 0 |")
    assert cruise[2] == "| P = 0.2 | 180.0 | 191.5 | -11.5 |"


def test_study_figures_draw_every_setting_and_the_exact_reference():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from thesis_rl.car import plots

    study = _fake_study()
    fig = plots.plot_throttle_evaluation(study)
    labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert labels == ["recipe", "exact, discounted"]
    fig = plots.plot_cliff(study)
    labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert labels == ["critic, polyak 0.05, κ 1", "critic, polyak 0.05, κ 1, P = 1", "exact"]
    assert "150 updates" in fig.axes[0].get_title()
    plt.close("all")
