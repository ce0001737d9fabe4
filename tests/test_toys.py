"""The worked examples against closed forms: chapter 01's skewed reward; chapter 02's chain MDP, QR-TD
and IQN fit; chapter 03's DPG, OU spread, Car actors, IQN evaluation and risk; chapter 05's one-state
extrapolation task; and the chapters' figure functions on small inputs."""

import math

import numpy as np
import pytest
import torch
from scipy.special import ndtr

from thesis_rl import quantile as q
from thesis_rl.agents import DDACVaR, OUNoise, ddacvar_config
from thesis_rl.agents.ddacvar import DDACVaRConfig
from thesis_rl.agents.ddpg import q_actor_loss
from thesis_rl.envs.car import car_params, car_step, full_throttle, safe_policy
from thesis_rl.envs.car_exact import policy_return_distribution, trajectory
from thesis_rl.nets import Actor
from thesis_rl.risk import Distortion, distorted_expectation
from thesis_rl.risk import cvar_of_quantile_fn as cvar_quantile
from thesis_rl.toys import cvar as cvar_examples
from thesis_rl.toys import ddpg_iqn as demos
from thesis_rl.toys import distributional as dist
from thesis_rl.toys import extrapolation

torch.set_num_threads(1)

PARAMS = car_params("draft", penalty_prob=0.2)


def _states(n: int = 64, seed: int = 0) -> torch.Tensor:
    rng = np.random.default_rng(seed)
    return torch.as_tensor(
        np.stack([rng.uniform(0, 2, n), rng.uniform(0, 1.5, n)], axis=1), dtype=torch.float32
    )  # (n, 2)


# --- chapter 01: the skewed reward ---------------------------------------------------------------


def test_skewed_reward_closed_forms_match_quadrature_and_the_tail_integral():
    z = cvar_examples.SkewedReward(shift=4.0, sigma=0.8)
    assert z.mean() == pytest.approx(4.0 - math.exp(0.32))
    assert float(z.cvar(1.0)) == pytest.approx(z.mean(), abs=1e-12)
    for alpha in (0.01, 0.1, 0.5):
        exact = float(z.cvar(alpha))
        assert cvar_quantile(z.quantile, alpha) == pytest.approx(exact, abs=1e-6)
        assert z.tail_expectation(alpha) == pytest.approx(exact, abs=1e-6)
    # the density is that of Z: its integral up to a quantile is the level
    from scipy import integrate

    mass, _ = integrate.quad(z.density, -np.inf, z.quantile(0.3))
    assert mass == pytest.approx(0.3, abs=1e-8)


def test_cvar_six_ways_agree():
    z = cvar_examples.SkewedReward()
    samples = z.shift - np.random.default_rng(0).lognormal(0.0, z.sigma, size=20_000)
    forms = cvar_examples.cvar_six_ways(z, samples, 0.1)
    dist_forms = [forms[k] for k in ("closed form", "tail expectation", "quantile integral")]
    sample_forms = [forms[k] for k in ("tail weights", "Rockafellar–Uryasev", "dual LP")]
    assert np.ptp(dist_forms) < 1e-6 and np.ptp(sample_forms) < 1e-6
    assert abs(sample_forms[0] - dist_forms[0]) < 0.1  # sampling error of 20,000 draws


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


# --- chapter 02: finite MDPs, exact return distribution, projected operator, QR-TD ----------------


def test_exact_return_distribution_two_step_chain_by_hand():
    # 0 → 1 → 2 (terminal), deterministic moves, step reward in {0, 1} w.p. 1/2, final in {-6, 4}.
    mdp = dist.chain_mdp(n_states=3, p_skip=0.0, final_probs=(0.25, 0.75), gamma=0.5)
    z = dist.exact_return_distribution(mdp)
    np.testing.assert_allclose(z[1][0], [-6.0, 4.0])
    np.testing.assert_allclose(z[1][1], [0.25, 0.75])
    # Z(0) = R_step + 0.5·Z(1): {-3, -2, 2, 3} with probs {1/8, 1/8, 3/8, 3/8}
    np.testing.assert_allclose(z[0][0], [-3.0, -2.0, 2.0, 3.0])
    np.testing.assert_allclose(z[0][1], [0.125, 0.125, 0.375, 0.375])
    np.testing.assert_allclose(z[2][0], [0.0])


def test_exact_distribution_is_fixed_point_of_bellman_operator_and_mean_matches():
    mdp = dist.chain_mdp()
    z = dist.exact_return_distribution(mdp)
    # mean return by the ordinary Bellman equation V = r̄ + γ P V (solve the linear system)
    S = mdp.n_states
    r_bar = np.sum(mdp.P[:, :, None] * mdp.reward_values * mdp.reward_probs, axis=(1, 2))
    live = ~mdp.terminal
    P_live = mdp.P[np.ix_(live, live)]
    v = np.zeros(S)
    v[live] = np.linalg.solve(np.eye(live.sum()) - mdp.gamma * P_live, r_bar[live])
    for x in range(S):
        assert np.sum(z[x][0] * z[x][1]) == pytest.approx(v[x], abs=1e-12)
        assert z[x][1].sum() == pytest.approx(1.0)
        target = dist.bellman_target(mdp, x, z)
        assert q.wasserstein1(target[0], z[x][0], target[1], z[x][1]) == pytest.approx(0, abs=1e-12)


def test_cyclic_mdp_is_refused_by_enumeration():
    P = np.array([[0.5, 0.5], [0.0, 1.0]])
    mdp = dist.FiniteMDP(P, np.zeros((2, 2, 1)), np.ones((2, 2, 1)), np.array([False, True]), 0.9)
    with pytest.raises(ValueError, match="cycle"):
        dist.exact_return_distribution(mdp)


def test_fixed_point_equals_projection_with_deterministic_moves_and_step_rewards():
    # Only the final reward is random: Z(x) = c_x + γ^k R_final. Quantiles commute with increasing
    # affine maps and a shifted, scaled uniform N-atom distribution is again one, so Π T^π keeps
    # the projection exact at every state: θ*(x) = Π_W1 Z^π(x).
    mdp = dist.chain_mdp(
        n_states=6,
        p_skip=0.0,
        step_rewards=(-1.0,),
        step_probs=(1.0,),
        final_rewards=(-10.0, 0.0, 5.0),
        final_probs=(0.1, 0.3, 0.6),
        gamma=0.8,
    )
    z = dist.exact_return_distribution(mdp)
    for n in (3, 5, 10):
        theta, iters = dist.projected_fixed_point(mdp, n)
        assert iters == mdp.n_states  # one sweep per step of the chain, plus the confirming one
        for x in range(mdp.n_states):
            np.testing.assert_allclose(theta[x], q.quantile_projection(*z[x], n), atol=1e-12)


def test_fixed_point_on_stochastic_chain_exact_next_to_terminal_and_never_better_than_projection():
    mdp = dist.chain_mdp()  # stochastic skips and step rewards
    z = dist.exact_return_distribution(mdp)
    n = 8
    theta, _ = dist.projected_fixed_point(mdp, n)
    last_live = mdp.n_states - 2  # its only successor is terminal: T^π Z_θ is the reward itself
    np.testing.assert_allclose(theta[last_live], q.quantile_projection(*z[last_live], n))
    gaps = []
    for x in range(mdp.n_states - 1):
        w_fixed = q.w1_to_atoms(*z[x], theta[x])
        w_proj = q.w1_to_atoms(*z[x], q.quantile_projection(*z[x], n))
        assert w_fixed >= w_proj - 1e-12  # the projection is the W1-best N-atom distribution
        gaps.append(w_fixed - w_proj)
    assert gaps[0] > 0.01  # at the start state the projected operator does not commute with Π
    # and the fixed point is really fixed
    np.testing.assert_allclose(dist.projected_bellman_operator(mdp, theta), theta, atol=1e-12)


def test_stochastic_qr_td_converges_near_projected_fixed_point():
    mdp = dist.chain_mdp()
    n = 8
    theta_star, _ = dist.projected_fixed_point(mdp, n)
    res = dist.qr_td(mdp, n, n_episodes=4000, lr=0.2, lr_end=0.01, seed=0, eval_every=500)
    start_gap = [q.wasserstein1(theta_star[x], np.zeros(n)) for x in range(4)]
    end_gap = [q.wasserstein1(theta_star[x], res.theta[x]) for x in range(4)]
    assert min(start_gap) > 2.0
    assert max(end_gap) < 0.3  # a tenth of the smallest starting distance, or better
    assert res.w1.shape == (len(res.episodes), mdp.n_states)
    assert res.w1[-1, 0] < 0.25 * res.w1[0, 0]
    # seeded: the same call gives the same atoms
    again = dist.qr_td(mdp, n, n_episodes=50, lr=0.1, seed=0)
    np.testing.assert_array_equal(
        again.theta, dist.qr_td(mdp, n, n_episodes=50, lr=0.1, seed=0).theta
    )


# --- chapter 02: Gaussian mixture and the IQN fit -------------------------------------------------


def test_gaussian_mixture_quantile_inverts_cdf():
    w, mu, sd = (0.3, 0.7), (-2.0, 1.5), (0.5, 0.7)
    levels = np.array([0.01, 0.3, 0.5, 0.99])
    z = dist.gaussian_mixture_quantile(levels, w, mu, sd)
    np.testing.assert_allclose(dist.gaussian_mixture_cdf(z, w, mu, sd), levels, atol=1e-10)
    # one component: the normal quantile
    assert dist.gaussian_mixture_quantile(0.8, (1.0,), (1.0,), (2.0,)) == pytest.approx(
        1.0 + 2.0 * 0.8416212335729143
    )


def test_fit_iqn_to_samples_learns_a_point_mass_and_is_seeded():
    torch.set_num_threads(1)
    samples = np.full(64, 1.5)
    fit = dist.fit_iqn_to_samples(samples, n_steps=300, batch_size=16, n_taus=8, lr=1e-2, seed=0)
    z = dist.iqn_quantiles(fit.model, [0.1, 0.5, 0.9])
    np.testing.assert_allclose(z, 1.5, atol=0.1)
    assert fit.losses[-20:].mean() < fit.losses[:20].mean()
    again = dist.fit_iqn_to_samples(samples, n_steps=5, batch_size=4, n_taus=3, seed=0)
    same = dist.fit_iqn_to_samples(samples, n_steps=5, batch_size=4, n_taus=3, seed=0)
    np.testing.assert_array_equal(again.losses, same.losses)


def test_learned_feature_iqn_shape_and_gradients():
    model = dist.LearnedFeatureIQN(feature_dim=8, n_cos=8, hidden=16)
    z = model(torch.rand(5, 11))
    assert z.shape == (5, 11)
    z.sum().backward()
    assert model.psi.grad is not None and model.psi.grad.abs().sum() > 0
    # one shared feature: every row of the batch is the same function of τ
    taus = torch.rand(1, 4).expand(3, 4)
    out = model(taus)
    torch.testing.assert_close(out, out[:1].expand(3, 4))


def test_gaussian_mixture_pdf_is_the_derivative_of_its_cdf():
    w, mu, sd = (0.3, 0.7), (-2.0, 1.5), (0.5, 0.7)
    z = np.linspace(-4.0, 4.0, 17)
    h = 1e-5
    slope = dist.gaussian_mixture_cdf(z + h, w, mu, sd) - dist.gaussian_mixture_cdf(
        z - h, w, mu, sd
    )
    np.testing.assert_allclose(dist.gaussian_mixture_pdf(z, w, mu, sd), slope / (2 * h), atol=1e-7)


def test_shifted_levels_are_w1_best_at_the_midpoints():
    atoms = dist.gaussian_mixture_quantile(
        q.quantile_midpoints(400), (0.3, 0.7), (-2, 1.5), (0.5, 0.7)
    )
    offsets = np.linspace(0.0, 1.0, 21)
    w1s = dist.w1_of_shifted_levels(atoms, 5, offsets)
    assert int(np.argmin(w1s)) == 10  # s = 0.5
    assert w1s[10] == pytest.approx(
        q.w1_to_atoms(atoms, None, q.quantile_projection(atoms, None, 5))
    )


def test_bad_chain_input_raises_a_clear_error():
    with pytest.raises(ValueError, match="sum to 1"):
        dist.chain_mdp(step_probs=(0.5, 0.4))


# --- chapter 05: the one-state extrapolation task -------------------------------------------------


def test_bandit_values_and_dataset():
    assert extrapolation.bandit_value(0.0, 0.9) == pytest.approx(10.0)
    assert extrapolation.bandit_value(1.0, 0.5) == pytest.approx(-2.0)
    data = extrapolation.bandit_dataset(n=500, behaviour_mean=-0.6, behaviour_std=0.05, seed=1)
    assert len(data) == 500 and data.obs_dim == 1 and data.act_dim == 1
    assert abs(float(data.actions.mean()) + 0.6) < 0.01 and float(data.actions.std()) < 0.06
    assert np.all(data.observations == 0) and np.all(data.terminals == 0)


def test_extrapolation_study_logs_the_policy_and_the_exact_value_of_its_action():
    agent = DDACVaR(
        1,
        1,
        DDACVaRConfig(actor_hidden=(32, 32), critic_hidden=32, batch_size=32, gamma=0.9),
        seed=0,
        device="cpu",
    )
    out = extrapolation.extrapolation_study(
        agent, extrapolation.bandit_dataset(n=200), updates=20, log_every=10
    )
    np.testing.assert_array_equal(out["update"], [10, 20])
    np.testing.assert_allclose(out["true"], extrapolation.bandit_value(out["action"], 0.9))
    assert np.all(np.isfinite(out["estimate"]))


# --- the chapters' figure functions ------------------------------------------------------------------


def test_figure_functions_draw_their_panels():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    z = cvar_examples.SkewedReward()
    sample = z.shift - np.random.default_rng(0).lognormal(0.0, z.sigma, size=200)
    dice = np.r_[-2000.0, np.full(35, 200.0)]
    mix = {"weights": (0.3, 0.7), "means": (-2.0, 1.5), "stds": (0.5, 0.7)}
    chain = dist.chain_mdp()
    exact = dist.exact_return_distribution(chain)
    theta, _ = dist.projected_fixed_point(chain, 4)
    qrtd = dist.qr_td(chain, 4, n_episodes=20, seed=0, eval_every=5)
    levels = q.quantile_midpoints(50)
    figures = {
        cvar_examples.plot_cvar_why(z): 1,
        cvar_examples.plot_rockafellar_uryasev(z, sample, dice): 2,
        cvar_examples.plot_dual_envelope(np.sort(sample[:6]), np.full(6, 1 / 6), 0.3): 2,
        cvar_examples.plot_distortion_weights([Distortion("neutral"), Distortion("wang")]): 2,
        dist.plot_wasserstein_area([0.0, 1.0], [0.5, 0.5], [0.5], [1.0]): 2,
        dist.plot_quantile_projection(
            mix, np.array([-2.0, 1.0, 2.0]), np.r_[0.4, 0.5], {3: [1, 0]}
        ): 2,
        dist.plot_quantile_losses(): 2,
        dist.plot_qrtd_chain(exact, theta, qrtd.theta, [0, 1, 2, 3]): 4,
        dist.plot_qrtd_w1(qrtd, [0.2, 0.1, 0.1, 0.0], [0, 1, 2, 3]): 1,
        dist.plot_iqn_fit(levels, dist.gaussian_mixture_quantile(levels, **mix), sample, mix): 2,
    }
    for fig, n_axes in figures.items():
        assert len(fig.axes) == n_axes
        assert all(ax.has_data() for ax in fig.axes)
        plt.close(fig)
