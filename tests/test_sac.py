"""SAC, the dataset's behaviour learner: the squashed Gaussian's log-density against
torch.distributions, the temperature's update, reproducible sampling and an exact resume."""

import copy
import math

import numpy as np
import pytest
import torch

from thesis_rl.agents.sac import SAC, SACConfig, squashed_sample
from thesis_rl.replay import Batch

torch.set_num_threads(1)


def _batch(n=64, obs_dim=5, act_dim=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(n, obs_dim, generator=g)
    act = torch.rand(n, act_dim, generator=g) * 2 - 1
    return Batch(obs, act, torch.randn(n, generator=g), torch.randn(n, obs_dim, generator=g),
                 torch.zeros(n))  # fmt: skip


def test_squashed_log_density_is_the_change_of_variables_of_a_gaussian():
    g = torch.Generator().manual_seed(0)
    mean, std = torch.randn(2000, 3, generator=g) * 2, torch.rand(2000, 3, generator=g) + 0.05
    eps = torch.randn(2000, 3, generator=g)
    act, logp = squashed_sample(mean, std, eps)
    base = torch.distributions.Normal(mean.double(), std.double())
    law = torch.distributions.TransformedDistribution(
        base, [torch.distributions.transforms.TanhTransform()]
    )
    u = (mean + std * eps).double()
    exact = (base.log_prob(u) - torch.log1p(-(torch.tanh(u) ** 2))).sum(-1)
    np.testing.assert_allclose(logp.double(), exact, rtol=1e-4, atol=1e-4)
    inside = act.abs().max(-1).values < 0.999  # TanhTransform's inverse is exact away from ±1
    np.testing.assert_allclose(
        logp.double()[inside], law.log_prob(act.double()).sum(-1)[inside], rtol=1e-3, atol=1e-3
    )
    assert torch.equal(act, torch.tanh(mean + std * eps))


def test_the_temperature_falls_when_the_entropy_is_above_its_target():
    agent = SAC(5, 2, SACConfig(batch_size=64, critic_hidden=(16,), actor_hidden=(16,)),
                seed=0, device="cpu")  # fmt: skip
    out = agent.update(_batch())
    # a fresh policy has std ≈ 1 per coordinate: entropy far above the target −|A| = −2
    assert float(out["entropy"]) > -2.0 and agent.alpha < 1.0
    assert agent.alpha == pytest.approx(math.exp(-3e-4), rel=1e-3)  # one Adam step of size lr


def test_sampling_is_reproducible_from_the_numpy_generator_and_the_mode_is_tanh_of_the_mean():
    agent = SAC(5, 2, SACConfig(critic_hidden=(16,), actor_hidden=(16,)), seed=0, device="cpu")
    obs = np.random.default_rng(1).normal(size=(4, 5)).astype(np.float32)
    a = agent.sample_act(obs, np.random.default_rng(7))
    b = agent.sample_act(obs, np.random.default_rng(7))
    assert np.array_equal(a, b) and a.shape == (4, 2) and np.all(np.abs(a) <= 1.0)
    assert not np.array_equal(a, agent.sample_act(obs, np.random.default_rng(8)))
    with torch.no_grad():
        mean, _ = agent.actor(torch.as_tensor(obs))
    np.testing.assert_allclose(agent.act(obs), torch.tanh(mean).numpy(), rtol=0, atol=0)


def test_a_restored_agent_continues_exactly():
    cfg = SACConfig(batch_size=32, critic_hidden=(16, 16), actor_hidden=(16, 16))
    a = SAC(5, 2, cfg, seed=3, device="cpu")
    for k in range(5):
        a.update(_batch(32, seed=k))
    b = SAC(5, 2, cfg, seed=99, device="cpu")
    b.load_state_dict(
        copy.deepcopy(a.state_dict())
    )  # as a checkpoint file would: no shared buffers
    for k in range(5, 8):
        la, lb = a.update(_batch(32, seed=k)), b.update(_batch(32, seed=k))
        assert all(torch.equal(la[n], lb[n]) for n in la)
    assert a.alpha == b.alpha and a.n_updates == b.n_updates == 8


@pytest.mark.parametrize(
    ("changes", "message"),
    [({"batch_size": 0}, "batch_size"), ({"gamma": 1.5}, "gamma must lie in"),
     ({"alpha_lr": 0.0}, "alpha_lr must be a positive")],
)  # fmt: skip
def test_bad_settings(changes, message):
    with pytest.raises(ValueError, match=message):
        SACConfig(**changes)
