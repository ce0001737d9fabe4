"""The static CVaR on the Car: threshold policies, their exact return laws, the exact optimum over
history-dependent policies (against a brute-force recursion), and the static-CVaR agent's pieces."""

import dataclasses
import functools
import math

import numpy as np
import pytest
import torch

from thesis_rl.agents import DDACVaRConfig, build_agent, ddacvar_config
from thesis_rl.agents.static import (
    StaticCVaR,
    StaticCVaRConfig,
    augment_obs,
    draw_thresholds,
    search_shortfall_actions,
    shortfall_actor_loss,
    var_threshold,
)
from thesis_rl.car.evaluate import evaluate_policy, exact_policy_stats
from thesis_rl.envs.car import (
    ThresholdPolicy,
    car_params,
    full_throttle,
    rollout_policy,
    safe_policy,
)
from thesis_rl.envs.car_exact import (
    optimal_plan,
    policy_return_distribution,
    static_cvar_optimum,
    threshold_return_distribution,
)
from thesis_rl.replay import Batch

torch.set_num_threads(1)

DRAFT = car_params("draft", penalty_prob=0.2)


def _ignoring(policy_fn):
    """A threshold policy that ignores c and plays ``policy_fn`` on [x, v]."""
    return lambda aug: policy_fn(aug[:, :2])


# --------------------------------------------------------------------------------------------------
# Threshold policies and their laws
# --------------------------------------------------------------------------------------------------


def test_a_policy_that_ignores_the_threshold_has_the_binomial_law():
    for fn in (full_throttle, safe_policy(DRAFT)):
        policy = ThresholdPolicy(_ignoring(fn), threshold=5.0, gamma=0.99)
        values, probs = threshold_return_distribution(policy, DRAFT)
        ref_values, ref_probs = policy_return_distribution(fn, DRAFT)
        np.testing.assert_allclose(values, ref_values)
        np.testing.assert_allclose(probs, ref_probs, atol=1e-12)
        np.testing.assert_allclose(policy_return_distribution(policy, DRAFT)[1], ref_probs)
        a = rollout_policy(policy, DRAFT, 200, seed=3)["returns"]
        b = rollout_policy(fn, DRAFT, 200, seed=3)["returns"]
        np.testing.assert_array_equal(a, b)


def test_the_threshold_follows_c_prime_equals_c_minus_r_over_gamma():
    seen = []

    def act(aug):
        seen.append(aug[0].copy())
        return np.ones(len(aug))

    gamma, b = 0.9, 7.0
    out = rollout_policy(
        ThresholdPolicy(act, b, gamma), dataclasses.replace(DRAFT, penalty_prob=0.0), 1
    )
    cs = np.array([s[2] for s in seen], dtype=np.float64)  # c_t before each action
    rews = np.full(len(cs), -10.0)
    expected = [(b - sum(gamma**k * rews[k] for k in range(t))) / gamma**t for t in range(len(cs))]
    np.testing.assert_allclose(cs, expected, rtol=1e-6)
    assert out["transitions"][0] == 20


def test_a_policy_that_reacts_to_fines_has_its_exact_law_by_branching():
    params = DRAFT

    def act(aug):  # b = 0, γ = 1: c = 10·t + 20·K; under full throttle v = 0.1·t gives t
        v, c = aug[:, 1].astype(np.float64), aug[:, 2]
        t = np.round(v / 0.1)
        fined = c > 10.0 * t + 1e-3
        cruise = np.clip((params.speed_limit - v) / params.dt, -1.0, 1.0)
        return np.where(fined, cruise, 1.0)

    policy = ThresholdPolicy(act, 0.0, 1.0)
    values, probs = threshold_return_distribution(policy, params)
    assert math.isclose(probs.sum(), 1.0) and len(values) > 2
    returns = rollout_policy(policy, params, 40_000, seed=1)["returns"]
    for value, prob in zip(values, probs, strict=True):
        assert (
            abs(np.mean(returns == value) - prob) < 4 * math.sqrt(prob * (1 - prob) / 40_000) + 1e-3
        )
    # never fined: full throttle all the way (T = 20, return 70)
    assert math.isclose(probs[values == 70.0][0], 0.8**10)
    sampled = evaluate_policy(policy, params, 5000, seed=2)
    assert abs(sampled["mean"] - float(values @ probs)) < 2.0
    exact = exact_policy_stats(policy, params)
    assert math.isclose(exact["mean"], float(values @ probs))
    assert exact_policy_stats(policy, params, max_branches=2) == {"mean": None, "cvar": None}


def test_threshold_policy_validation():
    with pytest.raises(ValueError, match="gamma"):
        ThresholdPolicy(full_throttle, 0.0, gamma=0.0)
    with pytest.raises(TypeError, match="rollout_policy"):
        ThresholdPolicy(full_throttle, 0.0)(np.zeros((1, 2)))
    with pytest.raises(ValueError, match="ThresholdPolicy"):
        threshold_return_distribution(full_throttle, DRAFT)


# --------------------------------------------------------------------------------------------------
# The exact static-CVaR optimum over history-dependent policies
# --------------------------------------------------------------------------------------------------


def _brute_force_shortfall(params, b, max_steps):
    """min E[(b − G)^+] by plain recursion over (t, position, velocity, fines), actions {−1, 0, 1},
    truncation at ``max_steps``: an independent check of the level-wise dynamic programme."""
    dt, goal = params.dt, params.x_goal - params.tol

    @functools.cache
    def value(t, x10, u, k):  # position x10 in units of dt²/2, velocity u in units of dt
        best = math.inf
        for j in (-1, 0, 1):
            nu = u + j
            if nu < 0:
                continue
            nx10 = x10 + u + nu
            speeds = nu * dt > params.speed_limit + params.tol
            total = 0.0
            for fined, w in ((False, 1 - params.penalty_prob), (True, params.penalty_prob)):
                if not speeds:
                    w = 1.0 if not fined else 0.0
                if w == 0.0:
                    continue
                nk = k + fined
                acc = params.step_reward * (t + 1) + params.speed_penalty * nk
                if nx10 * dt * dt / 2 >= goal:
                    total += w * max(b - (params.goal_reward + acc), 0.0)
                elif t + 1 >= max_steps:
                    total += w * max(b - acc, 0.0)
                else:
                    total += w * value(t + 1, nx10, nu, nk)
            best = min(best, total)
        return best

    return value(0, 0, 0, 0)


@pytest.mark.parametrize("prob", [0.2, 0.5, 1.0])
def test_the_shortfall_programme_matches_a_brute_force_recursion(prob):
    tiny = car_params(
        "draft", x_goal=0.1, goal_reward=60.0, speed_limit=0.2, penalty_prob=prob, max_steps=14
    )
    out = static_cvar_optimum(tiny, alpha=0.3)
    assert len(out["table"]) >= 2
    for row in out["table"]:
        assert math.isclose(
            row["shortfall"], _brute_force_shortfall(tiny, row["b"], 14), abs_tol=1e-9
        )
    best = max(out["table"], key=lambda r: r["ru"])
    assert math.isclose(out["cvar"], best["ru"]) and out["threshold"] == best["b"]
    assert out["cvar"] >= out["open_loop"] - 1e-9  # history can only help


def test_the_static_optimum_on_the_draft_car_is_the_safe_plan():
    out = static_cvar_optimum(DRAFT, alpha=0.1)
    safe = optimal_plan(DRAFT, "cvar", 0.1)
    assert (safe["T"], safe["n"]) == (25, 0)
    assert math.isclose(out["cvar"], 20.0) and math.isclose(out["open_loop"], 20.0)
    assert out["threshold"] == 20.0
    # every threshold above the safe value does worse: reacting to fines does not pay here
    assert all(r["ru"] < 20.0 - 1.0 for r in out["table"] if r["b"] > 20.0)
    assert math.isclose(static_cvar_optimum(DRAFT, alpha=0.1, levels=2)["cvar"], 20.0)
    none = dataclasses.replace(DRAFT, penalty_prob=0.0)
    assert math.isclose(static_cvar_optimum(none, 0.1)["cvar"], 70.0)  # full throttle


def test_the_static_optimum_on_the_final_car_is_the_safe_plan():
    final = car_params("final", penalty_prob=0.2)
    out = static_cvar_optimum(final, alpha=0.1)
    assert math.isclose(out["cvar"], 70.0) and out["threshold"] == 70.0
    assert math.isclose(out["open_loop"], 70.0)


def test_static_optimum_validation():
    with pytest.raises(ValueError, match="alpha"):
        static_cvar_optimum(DRAFT, alpha=0.0)
    with pytest.raises(ValueError, match="integer rewards"):
        static_cvar_optimum(dataclasses.replace(DRAFT, speed_penalty=-20.5))


# --------------------------------------------------------------------------------------------------
# The static-CVaR agent
# --------------------------------------------------------------------------------------------------


def _static_agent(**kw):
    cfg = StaticCVaRConfig(
        alpha=0.1, batch_size=16, critic_hidden=16, actor_hidden=(16,), reward_scale=0.01,
        search_candidates=4, **kw,
    )  # fmt: skip
    return StaticCVaR(2, 1, cfg, seed=0, device="cpu")


def test_augmented_inputs_clip_and_scale_the_threshold():
    obs = torch.tensor([[0.5, 1.0], [1.0, 0.2], [0.0, 0.0]])
    thr = torch.tensor([-500.0, 50.0, 900.0])
    out = augment_obs(obs, thr, -100.0, 300.0, 0.01)
    np.testing.assert_allclose(out[:, 2].numpy(), [-1.0, 0.5, 3.0])
    np.testing.assert_array_equal(out[:, :2].numpy(), obs.numpy())
    draws = draw_thresholds(1000, -100.0, 300.0, torch.Generator().manual_seed(0))
    assert draws.min() >= -100.0 and draws.max() <= 300.0 and draws.std() > 100.0


class _FixedCritic(torch.nn.Module):
    """Z(s, a; τ) = s[:, 2] + a + 10·τ: a closed form for the shortfall."""

    def forward(self, obs, act, taus):
        return obs[:, 2:3] + act + 10.0 * taus


class _FixedActor(torch.nn.Module):
    def forward(self, obs):
        return torch.zeros(len(obs), 1)


def test_shortfall_loss_is_the_mean_hinge_below_the_threshold():
    obs = torch.zeros(2, 3)
    taus = torch.tensor([[0.1, 0.5, 0.9], [0.1, 0.5, 0.9]])
    thr = torch.tensor([4.0, -1.0])  # Z = 1, 5, 9 at these levels
    loss = shortfall_actor_loss(_FixedActor(), _FixedCritic(), obs, thr, taus)
    expected = np.mean([3.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    assert math.isclose(float(loss), expected, rel_tol=1e-6)


def test_the_shortfall_search_picks_the_candidate_with_the_least_shortfall():
    from thesis_rl.nets import IQNCritic

    torch.manual_seed(0)
    critic = IQNCritic(3, 1, hidden=16, feature_dim=8)
    obs = torch.rand(5, 3)
    center = torch.zeros(5, 1)
    cands = torch.linspace(-1, 1, 7).reshape(7, 1)
    levels = torch.linspace(0.05, 0.95, 10).reshape(1, 10)
    thr = torch.full((5,), 0.2)
    best = search_shortfall_actions(critic, obs, center, cands, levels, thr)

    def shortfall(a):
        z = critic(obs, a.expand(5, 1), levels.expand(5, -1))  # (5, 10)
        return torch.relu(thr.unsqueeze(-1) - z).mean(dim=1)  # (5,)

    with torch.no_grad():
        scores = torch.stack([shortfall(c) for c in cands])  # (7, 5)
        own = shortfall(torch.zeros(1))
    for i in range(5):
        want = cands[scores[:, i].argmin()] if scores[:, i].min() < own[i] else center[i]
        assert torch.allclose(best[i], want)


def test_the_static_agent_acts_on_its_threshold_and_learns():
    agent = _static_agent()
    obs = np.array([[0.0, 0.0], [0.5, 1.0]], dtype=np.float32)
    with_b = np.column_stack([obs, np.full(2, agent.threshold)])
    np.testing.assert_array_equal(agent.act(obs), agent.act(with_b))
    policy = agent.evaluation_policy()
    assert isinstance(policy, ThresholdPolicy) and policy.threshold == agent.threshold
    rng = np.random.default_rng(0)
    batch = Batch.from_arrays(
        rng.uniform(0, 2, (16, 2)), rng.uniform(-1, 1, 16), rng.choice([-10.0, -30.0], 16),
        rng.uniform(0, 2, (16, 2)), np.zeros(16),
    )  # fmt: skip
    before = [p.clone() for p in agent.actor.parameters()]
    for _ in range(2):
        out = agent.update(batch)
    assert math.isfinite(out["critic_loss"]) and math.isfinite(out["actor_loss"])
    assert math.isfinite(out["search_loss"])
    assert any(not torch.equal(a, b) for a, b in zip(before, agent.actor.parameters(), strict=True))
    start = np.array([[0.0, 0.0]], dtype=np.float32)
    var = var_threshold(agent, start)
    assert math.isclose(var, float(agent.quantiles(start, np.array([0.1]))[0, 0]))
    assert agent.update_threshold(start) == pytest.approx(np.clip(var, -100.0, 300.0))
    state = agent.state_dict()
    other = _static_agent()
    other.load_state_dict(state)
    assert other.threshold == agent.threshold


def test_static_config_validation():
    with pytest.raises(ValueError, match="objective must be"):
        ddacvar_config(objective="dynamic")
    with pytest.raises(ValueError, match="distribution target"):
        ddacvar_config(objective="static", target="nested")
    with pytest.raises(ValueError, match="threshold_low"):
        StaticCVaRConfig(threshold_low=5.0, threshold_high=5.0)
    with pytest.raises(ValueError, match="distortion='cvar'"):
        StaticCVaRConfig(distortion="wang")
    with pytest.raises(ValueError, match="search_candidates"):
        StaticCVaRConfig(search_candidates=-2)


def test_the_static_agent_sees_the_threshold_and_the_thesis_agent_does_not():
    """The static agent's networks take [x, v, c]; its checkpoints carry b, the thesis's do not."""
    agent = _static_agent(threshold_init=5.0)
    assert agent.actor.net[0].in_features == 3 and agent.critic.obs_net[0].in_features == 3
    assert agent.state_dict()["threshold"] == 5.0 and agent.static
    obs = np.array([[0.0, 0.0, 5.0]], dtype=np.float32)
    q = agent.quantiles(obs, np.array([0.1, 0.9]))
    np.testing.assert_array_equal(q, agent.quantiles(obs[:, :2], np.array([0.1, 0.9])))
    thesis = build_agent(
        DDACVaRConfig(alpha=0.1, critic_hidden=16, actor_hidden=(16,)), 2, 1, device="cpu"
    )
    assert thesis.actor.net[0].in_features == 2 and not getattr(thesis, "static", False)
    assert "threshold" not in thesis.state_dict()
