"""Networks: MLPs, the cosine τ embedding, the IQN head and critic, a scalar critic and actors.

Architectures follow THESIS_FACTS §2 (the O-RAAC code's sizes): the IQN critic computes a state-action
feature ψ(x, a) once per sample and broadcasts it over the τ's, which is what makes it cheap.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import nn


def mlp(
    sizes: Sequence[int],
    activation: type[nn.Module] = nn.ReLU,
    out_activation: type[nn.Module] | None = None,
) -> nn.Sequential:
    """A fully connected net ``sizes[0] → … → sizes[-1]`` with ``activation`` between layers."""
    if len(sizes) < 2:
        raise ValueError(f"mlp needs at least an input and an output size, got {list(sizes)}")
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2:
            layers.append(activation())
        elif out_activation is not None:
            layers.append(out_activation())
    return nn.Sequential(*layers)


class CosineTauEmbedding(nn.Module):
    """φ(τ) = ReLU(W·[cos(π·i·τ)]_{i=0..n_cos-1} + b), the IQN embedding (Dabney et al. 2018a, eq. 4)."""

    def __init__(self, n_cos: int = 16, dim: int = 16):
        super().__init__()
        self.n_cos = n_cos
        self.linear = nn.Linear(n_cos, dim)
        self.register_buffer("freqs", math.pi * torch.arange(n_cos, dtype=torch.float32))

    def forward(self, taus: torch.Tensor) -> torch.Tensor:
        """``taus`` of shape (B, N) → embeddings of shape (B, N, dim)."""
        cos = torch.cos(taus.unsqueeze(-1) * self.freqs)  # (B, N, n_cos)
        return torch.relu(self.linear(cos))  # (B, N, dim)


class IQNHead(nn.Module):
    """Z(τ) = f(ψ ⊙ φ(τ)): maps a feature ψ (B, F) and levels τ (B, N) to quantile values (B, N)."""

    def __init__(self, feature_dim: int = 16, n_cos: int = 16, hidden: int = 32):
        super().__init__()
        self.embed = CosineTauEmbedding(n_cos, feature_dim)
        self.out = mlp([feature_dim, hidden, 1])

    def forward(self, psi: torch.Tensor, taus: torch.Tensor) -> torch.Tensor:
        """``psi`` (B, F), ``taus`` (B, N) → quantile values (B, N)."""
        phi = self.embed(taus)  # (B, N, F)
        h = psi.unsqueeze(1) * phi  # (B, N, F): ψ computed once, broadcast over the τ's
        return self.out(h).squeeze(-1)  # (B, N)


class IQNCritic(nn.Module):
    """Implicit quantile critic Z(x, a; τ) for continuous actions (THESIS_FACTS §2 sizes)."""

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        hidden: int = 256,
        feature_dim: int = 16,
        n_cos: int = 16,
        head_hidden: int = 32,
    ):
        super().__init__()
        self.obs_net = nn.Sequential(nn.Linear(obs_dim, hidden), nn.ReLU())
        self.act_net = nn.Sequential(nn.Linear(act_dim, hidden), nn.ReLU())
        self.joint = nn.Sequential(nn.Linear(2 * hidden, feature_dim), nn.ReLU())
        self.head = IQNHead(feature_dim, n_cos, head_hidden)

    def features(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """ψ(x, a) of shape (B, feature_dim)."""
        h = torch.cat([self.obs_net(obs), self.act_net(act)], dim=-1)  # (B, 2·hidden)
        return self.joint(h)  # (B, F)

    def forward(self, obs: torch.Tensor, act: torch.Tensor, taus: torch.Tensor) -> torch.Tensor:
        """``obs`` (B, obs_dim), ``act`` (B, act_dim), ``taus`` (B, N) → Z values (B, N)."""
        return self.head(self.features(obs, act), taus)

    def candidate_values(
        self, obs: torch.Tensor, candidates: torch.Tensor, levels: torch.Tensor
    ) -> torch.Tensor:
        """Z(x_b, c_m; τ_k) for M candidate actions shared by all B states and K levels shared by
        all pairs: ``obs`` (B, obs_dim), ``candidates`` (M, act_dim), ``levels`` (1, K) → (B, M, K).

        Equal to calling the critic on every (x_b, c_m) pair, but cheaper: the joint layer is split
        into its state and action blocks, so the state branch runs once per state, the action branch
        once per candidate and φ(τ) once in all.
        """
        hidden = self.obs_net[0].out_features
        joint = self.joint[0]
        w_obs, w_act = joint.weight[:, :hidden], joint.weight[:, hidden:]  # (F, H) each
        s = self.obs_net(obs) @ w_obs.T + joint.bias  # (B, F)
        a = self.act_net(candidates) @ w_act.T  # (M, F)
        psi = torch.relu(s.unsqueeze(1) + a.unsqueeze(0))  # (B, M, F)
        phi = self.head.embed(levels)  # (1, K, F)
        h = psi.unsqueeze(2) * phi.unsqueeze(1)  # (B, M, K, F)
        return self.head.out(h).squeeze(-1)  # (B, M, K)


class ScalarCritic(nn.Module):
    """Q(x, a): the risk-neutral critic of DDPG/TD3."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: Sequence[int] = (400, 300)):
        super().__init__()
        self.net = mlp([obs_dim + act_dim, *hidden, 1])

    def forward(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """(B, obs_dim), (B, act_dim) → (B,)."""
        return self.net(torch.cat([obs, act], dim=-1)).squeeze(-1)


class Actor(nn.Module):
    """Deterministic policy μ(x) = max_action · tanh(f(x))."""

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        hidden: Sequence[int] = (400, 300),
        max_action: float = 1.0,
    ):
        super().__init__()
        self.net = mlp([obs_dim, *hidden, act_dim])
        self.max_action = max_action

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """(B, obs_dim) → actions (B, act_dim) in [-max_action, max_action]."""
        return self.max_action * torch.tanh(self.net(obs))


class LearnedFeatureIQN(nn.Module):
    """A state-free IQN quantile function τ ↦ Z(τ): an :class:`IQNHead` on a learned constant ψ.

    Used to fit one distribution from samples (chapter 02); ``taus`` (B, N) → Z values (B, N).
    """

    def __init__(self, feature_dim: int = 16, n_cos: int = 16, hidden: int = 32):
        super().__init__()
        # start ψ positive, so that ψ ⊙ φ(τ) is non-zero wherever φ(τ) is
        self.psi = nn.Parameter(torch.rand(1, feature_dim))  # (1, F)
        self.head = IQNHead(feature_dim, n_cos, hidden)

    def forward(self, taus: torch.Tensor) -> torch.Tensor:
        """``taus`` (B, N) → quantile values (B, N)."""
        psi = self.psi.expand(taus.shape[0], -1)  # (B, F)
        return self.head(psi, taus)
