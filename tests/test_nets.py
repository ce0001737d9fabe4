"""The cosine τ embedding, the IQN head and critic, and the learned-feature IQN quantile function."""

import math

import pytest
import torch

from thesis_rl import nets, speed


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)


def test_cosine_embedding_shape_and_exact_features_at_zero():
    emb = nets.CosineTauEmbedding(n_cos=16, dim=8)
    taus = torch.rand(5, 7)
    assert emb(taus).shape == (5, 7, 8)
    # at τ = 0 every cos(π·i·τ) is 1, so φ(0) = ReLU(W·1 + b)
    zero = emb(torch.zeros(2, 3))  # (2, 3, 8)
    expected = torch.relu(emb.linear.weight.sum(dim=1) + emb.linear.bias)  # (8,)
    torch.testing.assert_close(zero, expected.expand(2, 3, 8))


def test_cosine_embedding_frequencies_are_pi_times_i():
    emb = nets.CosineTauEmbedding(n_cos=4, dim=4)
    taus = torch.tensor([[0.5]])
    cos = torch.cos(taus.unsqueeze(-1) * emb.freqs)  # (1, 1, 4)
    torch.testing.assert_close(
        cos.squeeze(), torch.tensor([1.0, 0.0, -1.0, 0.0]), atol=1e-6, rtol=0
    )
    assert emb.freqs[3].item() == pytest.approx(3 * math.pi)


def test_iqn_head_shapes_and_per_tau_independence():
    head = nets.IQNHead(feature_dim=16, n_cos=16, hidden=32)
    psi = torch.randn(4, 16)
    taus = torch.rand(4, 9)
    z = head(psi, taus)
    assert z.shape == (4, 9)
    # each τ is mapped on its own: evaluating a subset of the levels gives the same values
    torch.testing.assert_close(head(psi, taus[:, 2:5]), z[:, 2:5])


def test_iqn_critic_shape_and_features_computed_once_per_sample():
    critic = nets.IQNCritic(obs_dim=3, act_dim=2, hidden=32)
    obs, act = torch.randn(6, 3), torch.randn(6, 2)
    rows_seen = []
    critic.obs_net.register_forward_hook(lambda m, inp, out: rows_seen.append(inp[0].shape[0]))
    with speed.reference():  # the plain modules (the fused path computes the same: test_speed)
        for n_taus in (1, 8, 32):
            z = critic(obs, act, torch.rand(6, n_taus))
            assert z.shape == (6, n_taus)
    # ψ(x, a) sees B rows whatever the number of τ's (it is broadcast over them, not repeated)
    assert rows_seen == [6, 6, 6]
    psi = critic.features(obs, act)
    assert psi.shape == (6, 16)
    taus = torch.rand(6, 5)
    torch.testing.assert_close(critic(obs, act, taus), critic.head(psi, taus))


def test_iqn_critic_gradients_reach_every_parameter():
    critic = nets.IQNCritic(obs_dim=3, act_dim=2, hidden=32)
    obs = torch.randn(64, 3)
    act = torch.randn(64, 2, requires_grad=True)
    critic(obs, act, torch.rand(64, 8)).mean().backward()
    for name, p in critic.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, name
    assert act.grad is not None and act.grad.abs().sum() > 0  # the actor's DPG path
