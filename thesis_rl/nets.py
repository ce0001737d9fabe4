"""Networks: MLPs, the cosine τ embedding, the IQN head and critic, a scalar critic, actors, and the
offline agent's behaviour model (a conditional VAE) and perturbation actor.

Architectures follow the sizes of the O-RAAC code (Urpí, Curi and Krause 2021) that the thesis uses
(§3.3): the IQN critic computes a state-action feature ψ(x, a) once per sample and broadcasts it over
the τ's, which is what makes it cheap.

Every network is written as its formula. The two marked ``@speed.optimised`` (the IQN head and the
critic's features) are computed during training by fused kernels in :mod:`thesis_rl.speed`, bit for
bit the same; inside ``speed.reference()`` the code below runs as written.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import nn

from . import speed
from .draws import normal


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

    @speed.optimised
    def forward(self, psi: torch.Tensor, taus: torch.Tensor) -> torch.Tensor:
        """``psi`` (B, F), ``taus`` (B, N) → quantile values (B, N)."""
        phi = self.embed(taus)  # (B, N, F)
        h = psi.unsqueeze(1) * phi  # (B, N, F): ψ computed once, broadcast over the τ's
        return self.out(h).squeeze(-1)  # (B, N)


class IQNCritic(nn.Module):
    """Implicit quantile critic Z(x, a; τ) = f(ψ(x, a) ⊙ φ(τ)) for continuous actions (thesis
    §3.1.2; Dabney et al. 2018a, eq. 4), with ψ(x, a) = ReLU(W_j·[ReLU(W_x·x), ReLU(W_a·a)]) (biases
    left out) and the sizes of the O-RAAC code."""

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

    @speed.optimised
    def features(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """ψ(x, a) of shape (B, feature_dim)."""
        h = torch.cat([self.obs_net(obs), self.act_net(act)], dim=-1)  # (B, 2·hidden)
        return self.joint(h)  # (B, F)

    def forward(self, obs: torch.Tensor, act: torch.Tensor, taus: torch.Tensor) -> torch.Tensor:
        """``obs`` (B, obs_dim), ``act`` (B, act_dim), ``taus`` (B, N) → Z values (B, N)."""
        return self.head(self.features(obs, act), taus)


class ScalarCritic(nn.Module):
    """Q(x, a): the risk-neutral critic of DDPG/TD3."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: Sequence[int] = (400, 300)):
        super().__init__()
        self.net = mlp([obs_dim + act_dim, *hidden, 1])

    def forward(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """(B, obs_dim), (B, act_dim) → (B,)."""
        return self.net(torch.cat([obs, act], dim=-1)).squeeze(-1)


@speed.layerwise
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


class VAE(nn.Module):
    """A state-conditional variational auto-encoder of the dataset's actions (thesis §5.1; the
    behaviour model of BCQ, Fujimoto et al. 2019, §4, with its sizes).

    Encoder q(z | x, a) = N(μ(x, a), σ(x, a)²): cat(x, a) → 750 → 750 → (μ, log σ), log σ clamped to
    [−4, 15]; decoder D(x, z) = max_action · tanh(f(cat(x, z))), f: → 750 → 750 → act_dim. The latent
    size is 2·act_dim (BCQ). Decoding without a given z draws z ~ N(0, I) clipped to ±``latent_clip``
    (BCQ), so the decoder proposes actions near the centre of the behaviour distribution.
    """

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        latent_dim: int | None = None,
        hidden: Sequence[int] = (750, 750),
        max_action: float = 1.0,
        log_std_range: tuple[float, float] = (-4.0, 15.0),
        latent_clip: float = 0.5,
    ):
        super().__init__()
        self.latent_dim = int(latent_dim or 2 * act_dim)
        self.max_action, self.latent_clip = max_action, latent_clip
        self.log_std_range = log_std_range
        self.encoder = mlp([obs_dim + act_dim, *hidden], out_activation=nn.ReLU)
        self.mean = nn.Linear(hidden[-1], self.latent_dim)
        self.log_std = nn.Linear(hidden[-1], self.latent_dim)
        self.decoder = mlp([obs_dim + self.latent_dim, *hidden, act_dim])

    def encode(self, obs: torch.Tensor, act: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """μ and log σ of q(z | x, a): (B, obs_dim), (B, act_dim) → (B, L), (B, L)."""
        h = self.encoder(torch.cat([obs, act], dim=-1))  # (B, hidden)
        return self.mean(h), self.log_std(h).clamp(*self.log_std_range)  # (B, L) each

    def decode(
        self,
        obs: torch.Tensor,
        z: torch.Tensor | None = None,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """D(x, z) of shape (B, act_dim); ``z=None`` draws z ~ N(0, I) clipped to ±latent_clip."""
        if z is None:
            shape = (obs.shape[0], self.latent_dim)
            z = normal(shape, generator, obs.device, obs.dtype)
            z = z.clamp(-self.latent_clip, self.latent_clip)  # (B, L)
        return self.max_action * torch.tanh(self.decoder(torch.cat([obs, z], dim=-1)))

    def decode_mode(self, obs: torch.Tensor) -> torch.Tensor:
        """D(x, 0): the decoder at the prior's mode, the deterministic proposal used at evaluation."""
        z = torch.zeros(obs.shape[0], self.latent_dim, device=obs.device, dtype=obs.dtype)
        return self.decode(obs, z)

    def forward(
        self, obs: torch.Tensor, act: torch.Tensor, generator: torch.Generator | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Reconstruction D(x, μ + σ ⊙ ε) (reparameterisation trick), μ and log σ, each (B, ·)."""
        mean, log_std = self.encode(obs, act)  # (B, L) each
        eps = normal(mean.shape, generator, mean.device, mean.dtype)
        z = mean + log_std.exp() * eps  # (B, L)
        return self.decode(obs, z), mean, log_std


class PerturbationActor(nn.Module):
    """The perturbation model of BCQ (Fujimoto et al. 2019, eq. 11), the O-DDACVaR actor:
    π(x) = clip(â + λ·max_action·tanh(f(cat(x, â))), −max_action, max_action) for a proposed action
    â, so the policy stays within λ·max_action of what the behaviour model proposes.
    """

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        hidden: Sequence[int] = (400, 300),
        perturbation: float = 0.5,
        max_action: float = 1.0,
    ):
        super().__init__()
        if not 0.0 <= perturbation <= 2.0:
            raise ValueError(
                f"the perturbation scale λ must lie in [0, 2] (a fraction of the action range), "
                f"got {perturbation}"
            )
        self.net = mlp([obs_dim + act_dim, *hidden, act_dim])
        self.perturbation, self.max_action = perturbation, max_action

    def forward(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """(B, obs_dim), proposed actions (B, act_dim) → perturbed actions (B, act_dim)."""
        xi = self.perturbation * self.max_action * torch.tanh(self.net(torch.cat([obs, act], -1)))
        return (act + xi).clamp(-self.max_action, self.max_action)  # (B, act_dim)
