"""The helpers of chapter 03 against closed forms: DPG, OU spread, Car actors, IQN evaluation, risk."""

import math

import numpy as np
import pytest
import torch
from scipy.special import ndtr

from thesis_rl import toys as demos
from thesis_rl.agents import OUNoise, ddacvar_config
from thesis_rl.agents.ddacvar import DDACVaRConfig
from thesis_rl.agents.ddpg import q_actor_loss
from thesis_rl.envs.car import (
    car_params,
    car_step,
    full_throttle,
    policy_return_distribution,
    safe_policy,
    trajectory,
)
from thesis_rl.nets import Actor
from thesis_rl.risk import Distortion, distorted_expectation

torch.set_num_threads(1)

PARAMS = car_params("draft", penalty_prob=0.2)


def _states(n: int = 64, seed: int = 0) -> torch.Tensor:
    rng = np.random.default_rng(seed)
    return torch.as_tensor(
        np.stack([rng.uniform(0, 2, n), rng.uniform(0, 1.5, n)], axis=1), dtype=torch.float32
    )  # (n, 2)


# --- the deterministic policy gradient --------------------------------------------------------------


def test_quadratic_critic_gradient_and_argmax_are_its_closed_forms():
    critic = demos.QuadraticCritic(gain=0.5, curvature=2.0)
    obs = _states()
    act = torch.rand(len(obs), 1, requires_grad=True)
    (grad,) = torch.autograd.grad(critic(obs, act).sum(), act)
    torch.testing.assert_close(grad, critic.action_gradient(obs, act.detach()))
    best = critic.best_action(obs)
    torch.testing.assert_close(best, 0.5 * (1.0 - obs[:, 1:2]))
    assert torch.all(critic(obs, best) == 0) and torch.all(critic(obs, act.detach()) <= 0)
    with pytest.raises(ValueError, match="curvature"):
        demos.QuadraticCritic(curvature=0.0)


def test_dpg_gradient_is_minus_the_autograd_gradient_of_the_actor_loss():
    torch.manual_seed(0)
    actor, critic, obs = Actor(2, 1, (16,)), demos.QuadraticCritic(), _states()
    mine = demos.dpg_gradient(actor, critic, obs)
    actor.zero_grad()
    q_actor_loss(actor, critic, obs).backward()
    for g, p in zip(mine, actor.parameters(), strict=True):
        torch.testing.assert_close(g, -p.grad, rtol=1e-5, atol=1e-7)
    # the output-bias gradient is mean_x tanh'(·)·∇_a Q: check it by hand
    with torch.no_grad():
        pre = actor.net(obs)  # (B, 1)
        act = torch.tanh(pre)
        by_hand = ((1 - act**2) * critic.action_gradient(obs, act)).mean()
    torch.testing.assert_close(mine[-1][0], by_hand, rtol=1e-5, atol=1e-7)


def test_dpg_ascent_moves_the_actor_to_the_critics_argmax():
    torch.manual_seed(0)
    actor, critic, obs = Actor(2, 1, (16,)), demos.QuadraticCritic(), _states(128)
    probe = torch.tensor([[0.5, 0.0], [0.5, 0.5], [0.5, 1.0]])
    out = demos.train_actor_dpg(actor, critic, obs, probe, n_steps=400, lr=1e-2)
    assert out["probe_actions"].shape == (401, 3) and out["objective"].shape == (401,)
    best = critic.best_action(probe)[:, 0].numpy()
    err0 = np.abs(out["probe_actions"][0] - best).max()
    err1 = np.abs(out["probe_actions"][-1] - best).max()
    assert err1 < 0.05 < err0
    assert out["objective"][-1] > out["objective"][0]
    with pytest.raises(ValueError, match="n_steps"):
        demos.train_actor_dpg(actor, critic, obs, probe, n_steps=-1)


# --- OU noise -------------------------------------------------------------------------------------


def test_ou_marginal_std_matches_the_process_and_its_limits():
    theta, sigma = 0.15, 0.3
    paths = demos.ou_episode_paths([0], 60, n_paths=20_000, theta=theta, sigma=sigma, decay=1.0)
    empirical = paths[0].std(axis=1)  # (60,)
    closed = demos.ou_marginal_std(theta, sigma, np.arange(1, 61))
    np.testing.assert_allclose(empirical, closed, rtol=0.03)
    assert demos.ou_marginal_std(theta, sigma, 1) == pytest.approx(sigma)
    stationary = sigma / np.sqrt(1 - (1 - theta) ** 2)
    assert demos.ou_marginal_std(theta, sigma, 10_000) == pytest.approx(stationary)
    assert demos.ou_marginal_std(0.3, 0.2, 3, dt=0.5) == pytest.approx(
        0.2 * np.sqrt(0.5 * (1 + 0.85**2 + 0.85**4))
    )
    with pytest.raises(ValueError, match="stationary"):
        demos.ou_marginal_std(2.0, 0.3, 5)


def test_ou_episode_paths_reset_and_decay_per_episode():
    paths = demos.ou_episode_paths([0, 1, 3], 40, n_paths=20_000, decay=0.5, seed=1)
    assert paths.shape == (3, 40, 20_000)
    std = paths.std(axis=2)  # (3, 40)
    np.testing.assert_allclose(std[1] / std[0], 0.5, rtol=0.05)
    np.testing.assert_allclose(std[2] / std[0], 0.125, rtol=0.05)
    # same stream as OUNoise itself
    noise = OUNoise(2, decay=0.5, seed=3)
    first = np.array([noise.sample() for _ in range(5)])
    np.testing.assert_array_equal(demos.ou_episode_paths([0], 5, 2, decay=0.5, seed=3)[0], first)
    with pytest.raises(ValueError, match="episodes"):
        demos.ou_episode_paths([], 5)


# --- Car actors, behaviour data -------------------------------------------------------------------


def test_torch_actors_match_the_numpy_reference_policies():
    obs = _states().double()
    safe = demos.SafeActor(PARAMS)
    np.testing.assert_allclose(
        demos.torch_policy_fn(safe)(obs.numpy()), safe_policy(PARAMS)(obs.numpy()), atol=1e-6
    )
    np.testing.assert_array_equal(
        demos.torch_policy_fn(demos.ConstantActor(1.0))(obs.numpy()), full_throttle(obs.numpy())
    )
    slow = demos.SafeActor(PARAMS, cruise_speed=0.9)
    traj = trajectory(demos.torch_policy_fn(slow), PARAMS)
    assert traj["n"] == 0 and np.allclose(traj["v"][9:], 0.9)
    with pytest.raises(ValueError, match="lie in"):
        demos.ConstantActor(2.0)
    with pytest.raises(ValueError, match="cruise_speed"):
        demos.SafeActor(PARAMS, cruise_speed=0.0)


def test_noisy_policy_adds_clipped_gaussian_noise():
    obs = np.zeros((10_000, 2))
    quiet = demos.noisy_policy(lambda o: np.zeros(len(o)), 0.0)
    np.testing.assert_array_equal(quiet(obs), 0.0)
    clipped = demos.noisy_policy(lambda o: np.zeros(len(o)), 0.2, noise_clip=0.1, seed=0)(obs)
    assert clipped.min() == -0.1 and clipped.max() == 0.1
    loose = demos.noisy_policy(lambda o: np.zeros(len(o)), 0.2, seed=0)(obs)
    assert loose.std() == pytest.approx(0.2, rel=0.03)
    with pytest.raises(ValueError, match="noise_std"):
        demos.noisy_policy(full_throttle, -1.0)


def test_collect_transitions_follow_the_car_dynamics():
    policy = demos.noisy_policy(safe_policy(PARAMS), 0.3, seed=0)
    buf = demos.collect_transitions(policy, PARAMS, 1000, n_envs=4, seed=0)
    assert len(buf) == 1000
    x, v, a = buf.obs[:, 0], buf.obs[:, 1], buf.act[:, 0]
    nx, nv = car_step(x.astype(float), v.astype(float), a.astype(float), PARAMS.dt)
    np.testing.assert_allclose(buf.next_obs[:, 0], nx, atol=1e-5)
    np.testing.assert_allclose(buf.next_obs[:, 1], nv, atol=1e-5)
    done = buf.done.astype(bool)
    assert done.any()
    np.testing.assert_array_equal(done, buf.next_obs[:, 0] >= PARAMS.x_goal - 1e-5)
    fined = buf.rew - (-10.0 + 270.0 * done)
    assert set(np.unique(fined.round(4))) <= {0.0, -20.0}
    assert np.all(fined[buf.next_obs[:, 1] <= 1.0 + 1e-6] == 0)


# --- policy evaluation with the IQN critic --------------------------------------------------------


def test_iqn_policy_evaluation_learns_a_two_atom_return():
    # Start at the speed limit with the goal a hair away: every transition arrives, and it speeds
    # (fine -20 with probability 1/2) whenever a > 0. Z(x0, 1) is 260 or 240 with probability 1/2.
    params = car_params("draft", v0=1.0, x_goal=0.05, penalty_prob=0.5)
    buf = demos.collect_transitions(full_throttle, params, 512, n_envs=64, seed=0)
    cfg = DDACVaRConfig(
        batch_size=64, reward_scale=0.01, kappa=0.01, polyak=0.05, critic_hidden=32,
        critic_lr=3e-3,
    )  # fmt: skip
    critic, losses = demos.evaluate_policy_iqn(buf, demos.ConstantActor(1.0), cfg, 600, seed=0)
    assert losses.shape == (600,) and np.all(np.isfinite(losses))
    z = demos.critic_quantiles(critic, [0.0, 1.0], [1.0], [0.2, 0.3, 0.7, 0.8], reward_scale=0.01)
    np.testing.assert_allclose(z, [240, 240, 260, 260], atol=6.0)
    untrained, none = demos.evaluate_policy_iqn(buf, demos.ConstantActor(1.0), cfg, 0, seed=0)
    assert none.shape == (0,)
    z0 = demos.critic_quantiles(untrained, [0.0, 1.0], [1.0], [0.2, 0.8], reward_scale=0.01)
    assert np.all(np.abs(z0) < 100)
    nested = ddacvar_config(cfg, target="nested")  # this project's iterated target
    with pytest.raises(ValueError, match="distribution"):
        demos.evaluate_policy_iqn(buf, demos.ConstantActor(1.0), nested, 1)


# --- distorted expectations -----------------------------------------------------------------------


def test_sampled_estimate_is_unbiased_with_spread_falling_like_one_over_root_k():
    law = policy_return_distribution(full_throttle, PARAMS)
    cvar = Distortion("cvar", alpha=0.1)
    est8 = demos.sampled_distorted_expectation(*law, cvar, k=8, n_reps=20_000, seed=0)
    est32 = demos.sampled_distorted_expectation(*law, cvar, k=32, n_reps=20_000, seed=1)
    assert est8.mean() == pytest.approx(-18.0, abs=0.3)
    assert est32.std() == pytest.approx(est8.std() / 2, rel=0.05)
    wang = Distortion("wang")
    exact = distorted_expectation(law[0], wang, weights=law[1])
    est = demos.sampled_distorted_expectation(*law, wang, k=8, n_reps=20_000, seed=2)
    assert est.mean() == pytest.approx(exact, abs=0.3)
    with pytest.raises(ValueError, match="positive"):
        demos.sampled_distorted_expectation(*law, cvar, k=0)


def test_distortion_table_of_the_two_car_policies():
    laws = {
        "full throttle": policy_return_distribution(full_throttle, PARAMS),
        "safe": policy_return_distribution(safe_policy(PARAMS), PARAMS),
    }
    table = demos.distortion_table(laws, ["neutral", Distortion("cvar", alpha=0.1), "wang"])
    assert list(table) == ["neutral (mean)", "CVaR(0.1)", "Wang(-0.75)"]
    assert table["neutral (mean)"]["full throttle"] == pytest.approx(30.0)
    # CVaR_0.1 by hand: fines K ~ Bin(10, 0.2); K ≥ 5 lies wholly in the 10% tail, K = 4 in part
    pk = [math.comb(10, k) * 0.2**k * 0.8 ** (10 - k) for k in range(11)]
    whole = sum(pk[5:])
    tail = sum(pk[k] * (70 - 20 * k) for k in range(5, 11)) + (0.1 - whole) * (70 - 80)
    assert table["CVaR(0.1)"]["full throttle"] == pytest.approx(tail / 0.1)
    assert tail / 0.1 == pytest.approx(-18.02, abs=0.01)
    for row in table.values():
        assert row["safe"] == pytest.approx(20.0)


# --- target policy smoothing ----------------------------------------------------------------------


def test_smoothing_speeding_probability_closed_form_and_sampled():
    p = demos.smoothing_speeding_probability(0.0, 1.0, PARAMS, 0.2, 0.5)
    assert p == pytest.approx(1 - ndtr(PARAMS.tol / PARAMS.dt / 0.2))
    assert p == pytest.approx(0.5, abs=1e-4)
    assert demos.smoothing_speeding_probability(1.0, 0.9, PARAMS) == 0.0  # v' ≤ 1 whatever a'
    assert demos.smoothing_speeding_probability(-1.0, 1.5, PARAMS) == 1.0  # even a' = -1 speeds
    assert demos.smoothing_speeding_probability(-0.6, 1.0, PARAMS) == 0.0  # noise clip 0.5
    assert demos.smoothing_speeding_probability(0.0, 1.0, PARAMS, noise_std=0.0) == 0.0
    # sampled with TD3's own smoothing, at states where the safe and full-throttle actors act
    obs = np.array([[1.0, 1.0], [1.0, 0.95], [0.3, 0.9]])
    for actor in (demos.SafeActor(PARAMS), demos.ConstantActor(0.3)):
        acts = demos.torch_policy_fn(actor)(obs)
        frac = demos.smoothing_speeding_fraction(actor, obs, PARAMS, n_draws=20_000, seed=0)
        exact = [
            demos.smoothing_speeding_probability(a, v, PARAMS)
            for a, v in zip(acts, obs[:, 1], strict=True)
        ]
        np.testing.assert_allclose(frac, exact, atol=0.015)
    with pytest.raises(ValueError, match="noise_std"):
        demos.smoothing_speeding_probability(0.0, 1.0, PARAMS, noise_std=-0.1)
