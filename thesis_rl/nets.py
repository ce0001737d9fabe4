"""Networks: MLPs, the cosine τ embedding, the IQN head and critic, a scalar critic, actors, and the
offline agent's behaviour model (a conditional VAE) and perturbation actor.

Architectures follow the sizes of the O-RAAC code (Urpí, Curi and Krause 2021) that the thesis uses (§3.3): the IQN critic computes a state-action
feature ψ(x, a) once per sample and broadcasts it over the τ's, which is what makes it cheap.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import nn

from . import speed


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
        if not speed.use_reference() and not taus.requires_grad:
            first, last = self.out[0], self.out[2]
            return IQNHeadFunction.apply(
                psi, taus, self.embed.freqs, self.embed.linear.weight, self.embed.linear.bias,
                first.weight, first.bias, last.weight, last.bias,
            )  # fmt: skip
        phi = self.embed(taus)  # (B, N, F)
        h = psi.unsqueeze(1) * phi  # (B, N, F): ψ computed once, broadcast over the τ's
        return self.out(h).squeeze(-1)  # (B, N)


class IQNHeadFunction(torch.autograd.Function):
    """The IQN head Z = W₂·ReLU(W₁(ψ ⊙ φ(τ)) + b₁) + b₂, φ(τ) = ReLU(W_e·cos(π·i·τ) + b_e), as one
    autograd node with a hand-written backward (Dabney et al. 2018a, eq. 4).

    It runs the same matrix products as :class:`IQNHead`'s plain forward and the ones autograd
    would run backwards, so values and gradients agree bit for bit; what it saves is autograd's
    bookkeeping of a dozen nodes over (B·N, ·) tensors, the in-place ReLUs, and the gradient of the
    last layer's input as an outer product instead of a matrix product of inner size 1. Gradients
    that are not needed (the weights while the critic is frozen for the actor's loss) are skipped.
    """

    @staticmethod
    def forward(ctx, psi, taus, freqs, w_embed, b_embed, w_first, b_first, w_last, b_last):
        """``psi`` (B, F), ``taus`` (B, N) and the head's weights → Z values (B, N)."""
        b, n = taus.shape
        f = psi.shape[1]
        cos = torch.cos(taus.reshape(-1, 1) * freqs)  # (B·N, n_cos)
        phi = torch.addmm(b_embed, cos, w_embed.t()).relu_()  # (B·N, F)
        h = (phi.view(b, n, f) * psi.unsqueeze(1)).view(b * n, f)  # (B·N, F) ψ ⊙ φ
        hidden = torch.addmm(b_first, h, w_first.t()).relu_()  # (B·N, hidden)
        z = torch.addmm(b_last, hidden, w_last.t())  # (B·N, 1)
        ctx.save_for_backward(psi, cos, phi, h, hidden, w_first, w_last)
        return z.view(b, n)

    @staticmethod
    def backward(ctx, grad_z):
        """Gradients of ψ and of the weights that need them, from ∂loss/∂Z (B, N)."""
        psi, cos, phi, h, hidden, w_first, w_last = ctx.saved_tensors
        need = ctx.needs_input_grad
        b, f = psi.shape
        n = grad_z.shape[1]
        grads = [None] * 9
        dz = grad_z.reshape(-1, 1)  # (B·N, 1)
        if need[7] or need[8]:
            grads[7], grads[8] = dz.t().mm(hidden), dz.sum(0)  # (1, hidden), (1,)
        d_hidden = torch.ops.aten.threshold_backward(dz * w_last, hidden, 0)  # (B·N, hidden)
        if need[5] or need[6]:
            grads[5], grads[6] = d_hidden.t().mm(h), d_hidden.sum(0)  # (hidden, F), (hidden,)
        d_h = d_hidden.mm(w_first).view(b, n, f)  # (B, N, F)
        if need[0]:
            grads[0] = (d_h * phi.view(b, n, f)).sum(1)  # (B, F)
        if need[3] or need[4]:
            d_phi = (d_h * psi.unsqueeze(1)).view(b * n, f)  # (B·N, F)
            d_phi = torch.ops.aten.threshold_backward(d_phi, phi, 0)
            grads[3], grads[4] = d_phi.t().mm(cos), d_phi.sum(0)  # (F, n_cos), (F,)
        return tuple(grads)


class IQNFeaturesFunction(torch.autograd.Function):
    """ψ(x, a) = ReLU(W_j·[ReLU(W_x·x + b_x), ReLU(W_a·a + b_a)] + b_j) as one autograd node with a
    hand-written backward (the critic's state and action branches).

    The same products as :meth:`IQNCritic.features` forwards and as autograd's backward, so the
    values and gradients agree bit for bit; it saves autograd's nodes for the two branches, the
    concatenation and the joint layer, and skips what is not needed: while the critic is frozen
    for the actor's loss only the gradient of the action is computed.
    """

    @staticmethod
    def forward(ctx, obs, act, w_obs, b_obs, w_act, b_act, w_joint, b_joint):
        """``obs`` (B, obs_dim), ``act`` (B, act_dim) and the weights → ψ (B, F)."""
        h_obs = torch.addmm(b_obs, obs, w_obs.t()).relu_()  # (B, hidden)
        h_act = torch.addmm(b_act, act, w_act.t()).relu_()  # (B, hidden)
        h = torch.cat([h_obs, h_act], dim=-1)  # (B, 2·hidden)
        psi = torch.addmm(b_joint, h, w_joint.t()).relu_()  # (B, F)
        ctx.save_for_backward(obs, act, h, psi, w_act, w_joint)
        return psi

    @staticmethod
    def backward(ctx, grad_psi):
        """Gradients of the action and of the weights that need them, from ∂loss/∂ψ (B, F)."""
        obs, act, h, psi, w_act, w_joint = ctx.saved_tensors
        need = ctx.needs_input_grad
        grads = [None] * 8
        d_pre = torch.ops.aten.threshold_backward(grad_psi, psi, 0)  # (B, F)
        if need[6] or need[7]:
            grads[6], grads[7] = d_pre.t().mm(h), d_pre.sum(0)  # (F, 2·hidden), (F,)
        if not any(need[1:6]):
            return tuple(grads)
        d_h = torch.ops.aten.threshold_backward(d_pre.mm(w_joint), h, 0)  # (B, 2·hidden)
        hidden = h.shape[1] // 2
        d_obs, d_act = d_h[:, :hidden], d_h[:, hidden:]  # (B, hidden) each
        if need[2] or need[3]:
            grads[2], grads[3] = d_obs.t().mm(obs), d_obs.sum(0)  # (hidden, obs_dim), (hidden,)
        if need[4] or need[5]:
            grads[4], grads[5] = d_act.t().mm(act), d_act.sum(0)  # (hidden, act_dim), (hidden,)
        if need[1]:
            grads[1] = d_act.mm(w_act)  # (B, act_dim)
        return tuple(grads)


class IQNCritic(nn.Module):
    """Implicit quantile critic Z(x, a; τ) for continuous actions (thesis §3.2–3.3; the O-RAAC code's sizes)."""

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
        if not speed.use_reference() and not obs.requires_grad:
            o, a, j = self.obs_net[0], self.act_net[0], self.joint[0]
            return IQNFeaturesFunction.apply(
                obs, act, o.weight, o.bias, a.weight, a.bias, j.weight, j.bias
            )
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
            z = torch.randn(shape, generator=generator, device=obs.device, dtype=obs.dtype)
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
        eps = torch.randn(mean.shape, generator=generator, device=mean.device, dtype=mean.dtype)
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
