"""Pieces shared by the online agents: exploration noise, target networks, optimisers, devices.

* Ornstein–Uhlenbeck exploration noise with an exponential decay of its scale per episode
  (Lillicrap et al. 2016, §7; the decay is the thesis's, its rate is this project's choice).
* Soft (Polyak) target updates θ' ← polyak·θ + (1 − polyak)·θ' (Lillicrap et al. 2016, Algorithm 1).
* Target policy smoothing a' = clip(μ'(x') + clip(ε, −c, c), −1, 1), ε ~ N(0, σ²) (Fujimoto et al. 2018,
  TD3, eq. 14).

Outside :func:`thesis_rl.speed.reference` a network and its target keep their parameters in one
flat buffer each (:func:`flatten_parameters`), so that a soft update is one pass over one tensor
instead of two dozen small ones, and Adam skips its per-step bookkeeping (:class:`LeanAdam`); the
arithmetic is the same, element for element.
"""

from __future__ import annotations

import contextlib
import copy
import ctypes
import ctypes.util
import math

import numpy as np
import torch
from torch import nn
from torch.optim.adam import adam

from .. import speed
from ..nets import Actor


def default_device() -> torch.device:
    """CUDA when available, else the CPU (the Car runs are meant for the CPU)."""
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


def speed_setup() -> None:
    """Process settings for fast small-tensor maths on the CPU: flush float32 denormals to zero
    (Adam's moments of dead units otherwise slow CPU maths ~2×) and, outside
    :func:`thesis_rl.speed.reference`, keep freed memory in the process (:func:`keep_freed_memory`)."""
    torch.set_flush_denormal(True)
    if not speed.use_reference():
        keep_freed_memory()


def keep_freed_memory(limit_bytes: int = 256 << 20) -> bool:
    """Ask glibc's allocator to keep up to ``limit_bytes`` of freed memory instead of returning it.

    An update allocates and frees a few MB of temporaries; by default glibc serves blocks above
    ~128 kB with fresh pages from the kernel and trims the heap after they are freed, so every update
    pays page faults for its (B, N, N') tensors (measured: up to half the update's time). With
    larger mmap and trim thresholds the same memory is reused. Returns False where the C library has
    no ``mallopt`` (not glibc); the setting then stays as it was.
    """
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError, TypeError):
        return False
    m_trim_threshold, m_mmap_threshold = -1, -3  # the constants of glibc's malloc.h
    ok = mallopt(m_mmap_threshold, 16 << 20) == 1  # glibc caps this threshold at 32 MiB
    return ok and mallopt(m_trim_threshold, int(limit_bytes)) == 1


def flatten_parameters(module: nn.Module) -> torch.Tensor:
    """Move the parameters of ``module`` into one contiguous buffer and return it; each parameter
    becomes a view of it, values unchanged (the buffer is ``torch.cat`` of the flattened parameters
    in ``module.parameters()`` order). Do it after ``module.to(device)``, which allocates anew.

    The module remembers its parameters and buffers, so that :func:`soft_update` and
    :func:`frozen` need not walk its submodules on every call; parameters replaced by new objects
    afterwards are not seen (``load_state_dict`` copies in place and is fine).
    """
    params = list(module.parameters())
    with torch.no_grad():
        flat = torch.cat([p.detach().reshape(-1) for p in params])  # (P,)
        offset = 0
        for p in params:
            p.data = flat[offset : offset + p.numel()].view_as(p)
            offset += p.numel()
    ptrs = tuple(p.data_ptr() for p in params)
    module._flat_parameters = (flat, params, ptrs, list(module.buffers()))
    return flat


def flat_parameters(module: nn.Module) -> torch.Tensor | None:
    """The buffer of :func:`flatten_parameters` while the parameters of ``module`` are still views of
    it, else None (after ``module.to(device)``, say)."""
    cached = module.__dict__.get("_flat_parameters")
    if cached is None:
        return None
    flat, params, ptrs, _ = cached
    if any(p.data_ptr() != ptr for p, ptr in zip(params, ptrs, strict=True)):
        return None
    return flat


def _parameters(module: nn.Module) -> list:
    """The parameters of ``module``, remembered by :func:`flatten_parameters` where it ran."""
    cached = module.__dict__.get("_flat_parameters")
    return cached[1] if cached is not None else list(module.parameters())


class LeanAdam(torch.optim.Adam):
    """torch's Adam with less bookkeeping per step, the same arithmetic to the bit.

    ``torch.optim.Adam.step`` rebuilds its lists of parameters, gradients and moments and checks
    them on every call before it hands them to torch's functional ``adam``; for a small network
    that costs more than the fused kernel itself. Once torch's own first step has created the
    state, :meth:`step` passes the same tensors straight to the same function. Anything unusual
    (a closure, several groups, amsgrad, a parameter without gradient) takes torch's full step.
    State dicts are torch's.
    """

    @torch.no_grad()
    def step(self, closure=None):
        """One Adam step (torch's, see the class)."""
        group = self.param_groups[0]
        params = group["params"]
        grads = [p.grad for p in params]
        states = [self.state.get(p) for p in params]
        if (
            closure is not None
            or len(self.param_groups) > 1
            or group["amsgrad"]
            or any(g is None or g.is_sparse for g in grads)
            or not all(states)
        ):
            return super().step(closure)
        beta1, beta2 = group["betas"]
        adam(
            params, grads, [st["exp_avg"] for st in states], [st["exp_avg_sq"] for st in states],
            [], [st["step"] for st in states], amsgrad=False, has_complex=False,
            beta1=beta1, beta2=beta2, lr=group["lr"], weight_decay=group["weight_decay"],
            eps=group["eps"], maximize=group["maximize"], foreach=group["foreach"],
            capturable=group["capturable"], differentiable=group["differentiable"],
            fused=group["fused"], grad_scale=None, found_inf=None,
            decoupled_weight_decay=group["decoupled_weight_decay"],
        )  # fmt: skip
        return None

    def zero_grad(self, set_to_none: bool = True) -> None:
        """Clear the gradients (torch's ``zero_grad``, without its profiling and grouping)."""
        if not set_to_none or len(self.param_groups) > 1:
            return super().zero_grad(set_to_none)
        for p in self.param_groups[0]["params"]:
            p.grad = None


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


def make_adam(params, lr: float) -> torch.optim.Optimizer:
    """Adam, the fused implementation where this torch build supports it (≈3× faster steps on CPU);
    outside :func:`thesis_rl.speed.reference` with the leaner step of :class:`LeanAdam`."""
    params = list(params)
    cls = torch.optim.Adam if speed.use_reference() else LeanAdam
    try:
        return cls(params, lr=lr, fused=True)
    except (RuntimeError, TypeError, ValueError):
        return cls(params, lr=lr)


def make_target(net: nn.Module) -> nn.Module:
    """A frozen copy of ``net`` to serve as its target network. Outside
    :func:`thesis_rl.speed.reference` the parameters of both ``net`` and the copy are moved into one
    flat buffer each (:func:`flatten_parameters`; values unchanged), so that :func:`soft_update` is
    one pass over one tensor."""
    flat = not speed.use_reference() and len({(p.dtype, p.device) for p in net.parameters()}) == 1
    if flat and flat_parameters(net) is None:
        flatten_parameters(net)
    target = copy.deepcopy(net)
    for p in target.parameters():
        p.requires_grad_(False)
    if flat:
        flatten_parameters(target)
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
    params = _parameters(net)
    for p in params:
        p.requires_grad_(False)
    try:
        yield net
    finally:
        for p in params:
            p.requires_grad_(True)


@torch.no_grad()
def noise_free_action(actor: nn.Module, obs, device: torch.device) -> np.ndarray:
    """μ(x) for a batch of observations (n, obs_dim) → actions (n, act_dim) as a numpy array."""
    obs_t = torch.as_tensor(np.asarray(obs, np.float32), device=device)
    obs_t = obs_t.reshape(-1, obs_t.shape[-1])  # (n, obs_dim)
    if not speed.use_reference() and type(actor) is Actor:  # not a subclass with its own forward
        return _actor_layers(actor, obs_t).cpu().numpy()
    return actor(obs_t).cpu().numpy()


def _actor_layers(actor: nn.Module, x: torch.Tensor) -> torch.Tensor:
    """:class:`thesis_rl.nets.Actor`'s forward pass by its layers' functions: the same operators as
    calling the modules, without the module calls, which cost more than a row's products."""
    for layer in actor.net:
        if isinstance(layer, nn.Linear):
            x = torch.nn.functional.linear(x, layer.weight, layer.bias)
        elif isinstance(layer, nn.ReLU):
            x = torch.relu(x)
        else:
            x = layer(x)
    return actor.max_action * torch.tanh(x)


@torch.no_grad()
def soft_update(net: nn.Module, target: nn.Module, polyak: float) -> None:
    """θ' ← polyak·θ + (1 − polyak)·θ' for every parameter (Lillicrap et al. 2016, Algorithm 1)."""
    if not 0.0 <= polyak <= 1.0:
        raise ValueError(f"the soft-update rate polyak must lie in [0, 1], got {polyak}")
    flat, flat_targ = flat_parameters(net), flat_parameters(target)
    if flat is not None and flat_targ is not None and flat.shape == flat_targ.shape:
        flat_targ.mul_(1.0 - polyak).add_(flat, alpha=polyak)  # the same, on one buffer each
        buffers = zip(net._flat_parameters[3], target._flat_parameters[3], strict=True)
    else:
        for p, p_targ in zip(net.parameters(), target.parameters(), strict=True):
            p_targ.mul_(1.0 - polyak).add_(p, alpha=polyak)
        buffers = zip(net.buffers(), target.buffers(), strict=True)
    for b, b_targ in buffers:
        b_targ.copy_(b)


@torch.no_grad()
def smoothed_target_action(
    actor_targ: nn.Module,
    next_obs: torch.Tensor,
    noise_std: float,
    noise_clip: float,
    generator: torch.Generator | None = None,
    max_action: float = 1.0,
) -> torch.Tensor:
    """a' = clip(μ'(x') + clip(ε, −c, c), −1, 1), ε ~ N(0, σ²): TD3 target smoothing (Fujimoto et al.
    2018, eq. 14). ``noise_std = 0`` gives the plain target action μ'(x')."""
    next_act = actor_targ(next_obs)  # (B, act_dim)
    if noise_std <= 0.0:
        return next_act
    eps = torch.randn(next_act.shape, generator=generator, device=next_act.device) * noise_std
    eps = eps.clamp(-noise_clip, noise_clip)  # (B, act_dim)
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
