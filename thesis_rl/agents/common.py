"""Pieces shared by the online agents: exploration noise, target networks, optimisers, devices.

* Ornstein–Uhlenbeck exploration noise with an exponential decay of its scale per episode
  (Lillicrap et al. 2016, §7; the decay is the thesis's, its rate is this project's choice).
* Soft (Polyak) target updates θ' ← polyak·θ + (1 − polyak)·θ' (Lillicrap et al. 2016, Algorithm 1).
* Target policy smoothing a' = clip(μ'(x') + clip(ε, −c, c), −1, 1), ε ~ N(0, σ²) (Fujimoto et al. 2018,
  TD3, eq. 14).

Each is written as its formula. Those marked ``@speed.optimised`` (the target networks and their soft
updates, Adam, the noise-free action) run, outside ``speed.reference()``, as kernels of
:mod:`thesis_rl.speed` that compute the same numbers bit for bit with less work.
"""

from __future__ import annotations

import contextlib
import copy
import math
import os

import numpy as np
import torch
from torch import nn

from .. import speed
from ..draws import normal


def default_device() -> torch.device:
    """The device an agent built without one uses: ``$THESIS_RL_DEVICE`` when set (``thesis-rl
    figures --device`` sets it for the chapters; the tests set cpu), else CUDA when available,
    else the CPU."""
    named = os.environ.get("THESIS_RL_DEVICE")
    if named:
        return torch.device(named)
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


def speed_setup() -> None:
    """Process settings for fast small-tensor maths on the CPU: flush float32 denormals to zero
    (Adam's moments of dead units otherwise slow CPU maths ~2×) and, outside
    :func:`thesis_rl.speed.reference`, keep freed memory in the process
    (:func:`thesis_rl.speed.keep_freed_memory`)."""
    torch.set_flush_denormal(True)
    if not speed.use_reference():
        speed.keep_freed_memory()


@contextlib.contextmanager
def torch_threads(num_threads: int | None):
    """Torch's intra-op threads set to ``num_threads`` inside the block (None: left alone). One
    thread is fastest for these small networks, and leaves the other core to a second run: two
    processes of two threads each on two cores run several times slower than one thread each."""
    threads = torch.get_num_threads()
    if num_threads is not None:
        torch.set_num_threads(num_threads)
    try:
        yield
    finally:
        torch.set_num_threads(threads)


@speed.optimised
def make_adam(params, lr: float) -> torch.optim.Optimizer:
    """Adam (Kingma and Ba 2015; the thesis's optimiser, §3.3), the fused implementation where this
    torch build supports it (≈3× faster steps on CPU)."""
    params = list(params)
    try:
        return torch.optim.Adam(params, lr=lr, fused=True)
    except (RuntimeError, TypeError, ValueError):
        return torch.optim.Adam(params, lr=lr)


@speed.optimised
def make_target(net: nn.Module) -> nn.Module:
    """A frozen copy of ``net`` to serve as its target network (Lillicrap et al. 2016)."""
    target = copy.deepcopy(net)
    for p in target.parameters():
        p.requires_grad_(False)
    return target


def gradient_step(optimizer: torch.optim.Optimizer, loss: torch.Tensor) -> None:
    """One optimiser step on ``loss``: clear the gradients, back-propagate, step."""
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    optimizer.step()


def first_nonfinite(losses: dict) -> tuple[str, float] | None:
    """The first (name, value) among ``losses`` (floats or 0-d tensors) that is NaN or infinite, or
    None; tensors are checked together, so the device is read once, not once per loss."""
    tensors = [v for v in losses.values() if isinstance(v, torch.Tensor)]
    if tensors and bool(torch.isfinite(torch.stack(tensors)).all()):
        if all(math.isfinite(v) for v in losses.values() if not isinstance(v, torch.Tensor)):
            return None
    for name, value in losses.items():
        if value is not None and not math.isfinite(float(value)):
            return name, float(value)
    return None


def loss_floats(losses: dict) -> dict:
    """``losses`` with 0-d tensors read out as floats (None stays None), for logs and checkpoints."""
    return {name: None if v is None else float(v) for name, v in losses.items()}


@contextlib.contextmanager
def frozen(net: nn.Module):
    """Inside the block ``net`` takes no gradient (the critic while the actor's loss is built)."""
    params = list(net.parameters())
    for p in params:
        p.requires_grad_(False)
    try:
        yield net
    finally:
        for p in params:
            p.requires_grad_(True)


@speed.optimised
@torch.no_grad()
def noise_free_action(actor: nn.Module, obs, device: torch.device) -> np.ndarray:
    """μ(x) for a batch of observations (n, obs_dim) → actions (n, act_dim) as a numpy array."""
    obs_t = torch.as_tensor(np.asarray(obs, np.float32), device=device)
    return actor(obs_t.reshape(-1, obs_t.shape[-1])).cpu().numpy()  # (n, act_dim)


@speed.optimised
@torch.no_grad()
def soft_update(net: nn.Module, target: nn.Module, polyak: float) -> None:
    """θ' ← polyak·θ + (1 − polyak)·θ' for every parameter (Lillicrap et al. 2016, Algorithm 1);
    buffers are copied."""
    if not 0.0 <= polyak <= 1.0:
        raise ValueError(f"the soft-update rate polyak must lie in [0, 1], got {polyak}")
    for p, p_targ in zip(net.parameters(), target.parameters(), strict=True):
        p_targ.mul_(1.0 - polyak).add_(p, alpha=polyak)
    for b, b_targ in zip(net.buffers(), target.buffers(), strict=True):
        b_targ.copy_(b)


@torch.no_grad()
def smoothed_target_action(
    actor_targ: nn.Module,
    next_obs: torch.Tensor,
    noise_std: float,
    noise_clip: float,
    generator: torch.Generator | None = None,
    max_action: float = 1.0,
    unit_noise: torch.Tensor | None = None,
) -> torch.Tensor:
    """a' = clip(μ'(x') + clip(ε, −c, c), −1, 1), ε ~ N(0, σ²): TD3 target smoothing (Fujimoto et al.
    2018, eq. 14). ``noise_std = 0`` gives the plain target action μ'(x'). ``unit_noise``: N(0, 1)
    draws (B, act_dim) made by the caller, used instead of drawing them from ``generator``."""
    next_act = actor_targ(next_obs)  # (B, act_dim)
    if noise_std <= 0.0:
        return next_act
    if unit_noise is None:
        unit_noise = normal(next_act.shape, generator, next_act.device)  # (B, act_dim)
    eps = (unit_noise * noise_std).clamp(-noise_clip, noise_clip)  # (B, act_dim)
    return (next_act + eps).clamp(-max_action, max_action)


class OUNoise:
    """Ornstein–Uhlenbeck process x ← x + θ(μ − x)·dt + σ_e·√dt·ε with σ_e = σ·decay^episode.

    Lillicrap et al. (2016) use θ = 0.15 and σ = 0.2 with DDPG; the thesis uses θ = 0.15, σ = 0.3 and
    decays the noise exponentially per episode (the rate is unstated). :meth:`reset` starts a new
    episode: the state returns to μ and the scale decays by one more factor.
    """

    def __init__(
        self,
        act_dim: int,
        theta: float = 0.15,
        sigma: float = 0.3,
        decay: float = 1.0,
        sigma_min: float = 0.0,
        mu: float = 0.0,
        dt: float = 1.0,
        seed: int = 0,
    ):
        if theta < 0 or sigma < 0 or dt <= 0:
            raise ValueError(
                f"OU noise needs theta ≥ 0, sigma ≥ 0, dt > 0; got {theta}, {sigma}, {dt}"
            )
        if not 0.0 < decay <= 1.0:
            raise ValueError(f"the OU decay per episode must lie in (0, 1], got {decay}")
        self.act_dim, self.theta, self.sigma, self.decay = act_dim, theta, sigma, decay
        self.sigma_min, self.mu, self.dt = sigma_min, mu, dt
        self.rng = np.random.default_rng(seed)
        self.episode = 0
        self.state = np.full(act_dim, mu, dtype=np.float64)

    @property
    def scale(self) -> float:
        """The current σ_e = max(σ·decay^episode, sigma_min)."""
        return max(self.sigma * self.decay**self.episode, self.sigma_min)

    def reset(self) -> None:
        """Start a new episode: state back to μ, scale decayed once more."""
        self.episode += 1
        self.state[:] = self.mu

    def sample(self) -> np.ndarray:
        """Advance the process one step and return its state (act_dim,)."""
        eps = self.rng.standard_normal(self.act_dim)
        self.state += (
            self.theta * (self.mu - self.state) * self.dt + self.scale * np.sqrt(self.dt) * eps
        )
        return self.state.copy()

    def state_dict(self) -> dict:
        """Process state, episode counter and generator state."""
        return {
            "state": self.state.copy(),
            "episode": self.episode,
            "rng": self.rng.bit_generator.state,
        }

    def load_state_dict(self, state: dict) -> None:
        """Restore a state saved by :meth:`state_dict`."""
        self.state = np.array(state["state"], dtype=np.float64)
        self.episode = int(state["episode"])
        self.rng.bit_generator.state = state["rng"]


class _StraightThroughTanh(torch.autograd.Function):
    """tanh forward; backward passes the gradient unchanged (no 1 − tanh² factor), except where it
    would push a pre-activation already beyond ±bound further out."""

    @staticmethod
    def forward(ctx, pre: torch.Tensor, bound: float) -> torch.Tensor:
        ctx.save_for_backward(pre)
        ctx.bound = bound
        return torch.tanh(pre)

    @staticmethod
    def backward(ctx, grad_out: torch.Tensor):
        (pre,) = ctx.saved_tensors
        # gradient descent moves pre by −grad: outward means pre > bound with grad < 0, or mirrored
        outward = ((pre > ctx.bound) & (grad_out < 0)) | ((pre < -ctx.bound) & (grad_out > 0))
        return grad_out.masked_fill(outward, 0.0), None


def actor_action(
    actor: nn.Module,
    obs: torch.Tensor,
    gradient: str = "tanh",
    bound: float = 3.0,
    pre: torch.Tensor | None = None,
):
    """μ(x) for the actor's loss. ``gradient="tanh"`` is the plain actor (thesis). With
    ``"straight_through"`` the forward value is the same but the backward pass skips tanh's
    derivative 1 − tanh²(u), which vanishes once the actor saturates (|u| ≳ 3): a saturated actor can
    then still follow the critic back inside (a straight-through estimator, Bengio et al. 2013; this
    project). Pre-activations are not pushed beyond ±``bound``. ``pre``: the actor's pre-activations
    f(x), when already computed (several losses can then share one forward pass).
    """
    if gradient not in ("tanh", "straight_through"):
        raise ValueError(f"actor gradient must be 'tanh' or 'straight_through', got {gradient!r}")
    if pre is None:
        pre = actor.net(obs)  # (B, act_dim) pre-activations
    if gradient == "tanh":
        return actor.max_action * torch.tanh(pre)
    return actor.max_action * _StraightThroughTanh.apply(pre, bound)
