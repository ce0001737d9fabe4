"""Evaluation: sampled and exact statistics of known Car policies, and the critic's start-state view."""

import numpy as np
import pytest
import torch

from thesis_rl.car.evaluate import (
    critic_cvar_at_start,
    critic_quantiles_at_start,
    critic_w1_at_start,
    evaluate_agent,
    evaluate_policy,
    exact_policy_stats,
    return_histogram,
)
from thesis_rl.envs.car import car_params, full_throttle, safe_policy

torch.set_num_threads(1)  # small networks: one thread is fastest, and the machine is shared


def test_full_throttle_in_the_risk_case():
    params = car_params("draft", penalty_prob=0.2)
    out = evaluate_policy(full_throttle, params, n_episodes=4000, seed=0, alpha=0.1)
    assert out["transitions"] == 20 and out["speeding"] == 10 and out["reached"] == 1.0
    # mean return 270 − 200 − 20·E[K] = 30 with K ~ Binomial(10, 0.2); sampling error ~0.4
    assert out["mean"] == pytest.approx(30.0, abs=1.5)
    exact = exact_policy_stats(full_throttle, params, alpha=0.1)
    assert exact["mean"] == pytest.approx(30.0) and exact["cvar"] == pytest.approx(
        -18.0219, abs=1e-4
    )
    assert out["cvar"] == pytest.approx(exact["cvar"], abs=4.0)


def test_safe_policy_is_deterministic():
    params = car_params("draft", penalty_prob=0.2)
    out = evaluate_policy(safe_policy(params), params, n_episodes=50, seed=0)
    assert out["mean"] == out["cvar"] == 20.0 and out["speeding"] == 0 and out["transitions"] == 25
    assert exact_policy_stats(safe_policy(params), params) == {"mean": 20.0, "cvar": 20.0}


class _FakeAgent:
    """A policy with a known quantile function Z(τ) = a + b·τ at every state."""

    def __init__(self, policy, a=0.0, b=100.0):
        self.policy, self.a, self.b = policy, a, b

    def act(self, obs):
        return np.asarray(self.policy(obs), dtype=np.float32).reshape(-1, 1)

    def quantiles(self, obs, taus):
        return np.tile(self.a + self.b * np.asarray(taus, float), (len(obs), 1))


def test_critic_cvar_is_the_tail_mean_of_the_quantile_function():
    params = car_params("draft", penalty_prob=0.2)
    agent = _FakeAgent(full_throttle, a=-10.0, b=100.0)
    # (1/α)∫_0^α (a + bτ) dτ = a + bα/2, exact for the midpoint rule on a linear function
    assert critic_cvar_at_start(agent, params, alpha=0.1) == pytest.approx(-10.0 + 5.0)
    assert critic_cvar_at_start(agent, params, alpha=1.0) == pytest.approx(40.0)
    q = critic_quantiles_at_start(agent, params, np.array([0.0, 0.5, 1.0]))
    np.testing.assert_allclose(q, [-10.0, 40.0, 90.0])
    with pytest.raises(ValueError, match="alpha"):
        critic_cvar_at_start(agent, params, alpha=0.0)


def test_critic_w1_is_zero_for_the_exact_quantiles_and_the_offset_otherwise():
    params = car_params("draft", penalty_prob=1.0)
    # the safe policy's return is 20 surely; a critic saying Z ≡ 20 has W1 = 0, Z ≡ 25 has W1 = 5
    assert (
        critic_w1_at_start(_FakeAgent(safe_policy(params), 20.0, 0.0), safe_policy(params), params)
        == 0.0
    )
    w1 = critic_w1_at_start(_FakeAgent(safe_policy(params), 25.0, 0.0), safe_policy(params), params)
    assert w1 == pytest.approx(5.0)


def test_evaluate_agent_row_and_histogram():
    params = car_params("draft", penalty_prob=0.2)
    row = evaluate_agent(_FakeAgent(full_throttle), params, 200, seed=1, detailed=True)
    assert row["exact_mean"] == pytest.approx(30.0) and row["eval_transitions"] == 20
    assert sum(row["histogram"]["counts"]) == 200 == sum(row["return_atoms"]["counts"])
    assert set(row["return_atoms"]["values"]) <= {70.0 - 20.0 * k for k in range(11)}
    assert (row["T"], row["n_speeding"], row["reached"]) == (20, 10, True)
    assert len(row["trajectory"]["a"]) == 20 and row["trajectory"]["x"][-1] == pytest.approx(2.0)
    q = row["critic_quantiles"]
    assert len(q["taus"]) == len(q["critic"]) == len(q["exact"]) == 100
    # F^{-1}(0.005) of 70 - 20K, K ~ Binomial(10, 0.2): P(K ≥ 6) = 0.0064 > 0.005 > P(K ≥ 7)
    assert q["exact"][0] == -50.0 and q["exact"][-1] == 70.0
    hist = return_histogram(np.array([1.0, 2.0, 2.0, 3.0]), bins=2)
    assert hist["counts"] == [1, 3] and hist["edges"] == [1.0, 2.0, 3.0]
    with pytest.raises(ValueError, match="n_episodes"):
        evaluate_policy(full_throttle, params, 0, seed=0)


def test_noise_free_evaluation_runs_the_policy_once_per_distinct_state():
    params = car_params("draft", penalty_prob=0.2)
    calls = []

    def policy(obs):
        calls.append(len(obs))
        return np.where(obs[:, 1] < 1.0 - 1e-9, 1.0, 0.0)  # the safe plan as state feedback

    out = evaluate_policy(policy, params, n_episodes=300, seed=3)
    assert set(calls) == {1}  # every episode is in the same state
    from thesis_rl.envs.car import rollout_policy

    ref = rollout_policy(policy, params, 300, seed=3)
    np.testing.assert_array_equal(out["returns"], ref["returns"])
    assert out["transitions"] == 25 and out["speeding"] == 0 and out["mean"] == 20.0
