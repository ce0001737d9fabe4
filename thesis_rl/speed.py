"""The optimised kernels, kept apart from the formulas they compute, and the switch between the two.

The core states every formula as plain PyTorch, as the thesis writes it: the IQN critic's features
and head (:class:`thesis_rl.nets.IQNCritic`), the quantile-Huber TD loss
(:func:`thesis_rl.quantile.quantile_td_loss`), the Huber function, the soft target update, the
target networks, Adam and the noise-free action (:mod:`thesis_rl.agents.common`). Each of those is
marked ``@speed.optimised``, and this module holds, under the same name, a kernel that computes the
same numbers with less work:

* **fused autograd functions** (:class:`IQNHeadFunction`, :class:`IQNFeaturesFunction`,
  :class:`QuantileHuberTD`): one graph node with a hand-written backward instead of a dozen nodes
  over (B·N, ·) tensors, skipping the gradients nobody asked for;
* **flat parameter buffers** (:func:`flatten_parameters`): a network and its target keep their
  parameters in one buffer each, so a soft update is one pass over one tensor;
* **a lean Adam step** (:class:`LeanAdam`): torch's fused Adam without its per-step list rebuilding;
* **the actor by its layers' functions** for the noise-free action, without the module calls;
* **an allocator setting** (:func:`keep_freed_memory`) that reuses freed memory instead of paying
  page faults for every update's temporaries.

A kernel runs the same operators on the same numbers as its formula, so the two agree bit for bit on
the CPU at the agents' shapes; ``tests/test_speed.py`` pins every kernel against its formula and
whole updates of every agent against their plain versions. A kernel may decline inputs it does not
cover (it returns ``NotImplemented``); the formula then runs.

Inside ``with reference():`` every marked function runs its formula (and networks, targets and
optimisers built inside the block are plain too), so any agent assembled from these building blocks
can be run either way without a change to its code. Outside it, the default, the kernels run. Code
above the core may consult :func:`use_reference` for fast paths of its own (the Car's evaluation
does).
"""

from __future__ import annotations

import contextlib
import copy
import ctypes
import ctypes.util
import functools
import math
import threading
from collections.abc import Callable

import numpy as np
import torch
from torch import nn
from torch.optim.adam import adam

_mode = threading.local()


def use_reference() -> bool:
    """True inside :func:`reference`: the marked functions run their plain formulas."""
    return getattr(_mode, "reference", False)


@contextlib.contextmanager
def reference(on: bool = True):
    """Run the plain formulas inside the block (``on=False``: the optimised kernels)."""
    before = use_reference()
    _mode.reference = bool(on)
    try:
        yield
    finally:
        _mode.reference = before


@contextlib.contextmanager
def for_compiler():
    """Inside the block the kernels with hand-written backward passes give way to their formulas,
    which ``torch.compile`` can see into; the kernels made of plain torch operators (``plain``
    in :func:`kernel`: the Huber function) stay. :mod:`thesis_rl.compiled` traces in here."""
    before = getattr(_mode, "compiling", False)
    _mode.compiling = True
    try:
        yield
    finally:
        _mode.compiling = before


#: The kernels by the qualified name of the formula they compute ("soft_update", "IQNHead.forward").
KERNELS: dict[str, Callable] = {}
#: The names of the kernels made of plain torch operators, which run inside :func:`for_compiler`.
PLAIN_KERNELS: set[str] = set()


def kernel(name: str, plain: bool = False):
    """Register the decorated function as the kernel of the formula called ``name``; ``plain``:
    it is made of torch operators only (no autograd function of its own)."""

    def register(fn: Callable) -> Callable:
        KERNELS[name] = fn
        if plain:
            PLAIN_KERNELS.add(name)
        return fn

    return register


def optimised(formula: Callable) -> Callable:
    """Mark ``formula`` as computed, outside :func:`reference`, by the kernel registered under its
    qualified name; the kernel returns ``NotImplemented`` for inputs it does not cover, and the
    formula runs instead. The plain formula stays reachable as ``.formula``."""
    name = formula.__qualname__
    if name not in KERNELS:
        raise KeyError(f"no optimised kernel is registered for {name!r} in thesis_rl.speed")
    fast, plain = KERNELS[name], name in PLAIN_KERNELS

    @functools.wraps(formula)
    def dispatch(*args, **kwargs):
        if not use_reference() and (plain or not getattr(_mode, "compiling", False)):
            out = fast(*args, **kwargs)
            if out is not NotImplemented:
                return out
        return formula(*args, **kwargs)

    dispatch.formula = formula
    return dispatch


# --- the Huber function and the quantile-Huber TD loss -------------------------------------------


def _positive_kappa(kappa) -> float | None:
    """κ as a float where it is finite and positive (the kernels' domain), else None."""
    try:
        kappa = float(kappa)
    except (TypeError, ValueError):
        return None
    return kappa if math.isfinite(kappa) and kappa > 0 else None


@kernel("huber", plain=True)
def _huber(u, kappa: float = 1.0):
    """Huber_κ(u) by torch's fused kernel: one pass instead of the formula's five (~3× on CPU)."""
    kappa = _positive_kappa(kappa)
    if not isinstance(u, torch.Tensor) or kappa is None:
        return NotImplemented
    return torch.nn.functional.huber_loss(u, torch.zeros_like(u), reduction="none", delta=kappa)


class QuantileHuberTD(torch.autograd.Function):
    """The quantile-Huber TD loss and its gradient in one pass (Dabney et al. 2018b, eq. 10).

    The same value and gradient as the plain :func:`thesis_rl.quantile.quantile_td_loss`, bit for
    bit, from the positive and negative parts of the errors u = u⁺ + u⁻ (u⁺ = max(u, 0),
    u⁻ = min(u, 0), one of them zero): the weight |τ − 1{u<0}| is τ on u⁺ and 1 − τ on u⁻, so

        ρ^κ_τ(u) = [τ·Huber_κ(u⁺) + (1 − τ)·Huber_κ(u⁻)]/κ,
        ∂ρ^κ_τ(u)/∂u = [τ·clip(u⁺, 0, κ) + (1 − τ)·clip(u⁻, −κ, 0)]/κ,

    since Huber_κ'(u) = clip(u, −κ, κ). Each sum adds an exact zero to the product the plain form
    computes, and the reductions are the plain form's, so nothing changes but the work: no mask or
    weight tensor of shape (B, N, N'), no autograd graph over it, and the (B, N) gradient computed
    in the forward pass (for the usual backward from the loss itself, whose upstream gradient is 1).
    Bit for bit on the CPU where B·N·N' fills whole vector registers (every agent's shape); at other
    sizes torch's kernels treat the last few elements differently and the two agree to rounding.
    """

    @staticmethod
    def forward(ctx, pred, target, taus, kappa: float):
        """The loss (0-d); the (B, N) gradient is computed here and kept for backward."""
        b, n = pred.shape
        m = target.shape[1]
        parts = pred.new_empty(2, b, n, m)  # (2, B, N, N'): u⁺ and u⁻
        torch.sub(target.unsqueeze(1), pred.unsqueeze(2), out=parts[0])  # u_ij = y_j − Z_i
        torch.clamp(parts[0], max=0.0, out=parts[1])
        parts[0].clamp_(min=0.0)
        zero = parts.new_zeros(()).expand_as(parts)
        huber = torch.nn.functional.huber_loss(parts, zero, reduction="none", delta=kappa)
        tau = taus.unsqueeze(2)  # (B, N, 1)
        rho = huber[0].mul_(tau).addcmul_(huber[1], 1.0 - tau)  # (B, N, N') |τ − 1{u<0}|·Huber
        if kappa != 1.0:
            rho.div_(kappa)
        loss = rho.mean(dim=2).sum(dim=1).mean()
        if ctx.needs_input_grad[0]:
            # the plain backward's chain: d loss / d ρ_ij = ((1/B)/N')/κ, times the weight
            scale = pred.new_ones(()).div(b).div(m).div(kappa)
            slope = parts.clamp_(-kappa, kappa)  # (2, B, N, N') Huber_κ'(u⁺), Huber_κ'(u⁻)
            d_u = slope[0].mul_(scale * tau).addcmul_(slope[1], scale * (1.0 - tau))  # (B, N, N')
            ctx.save_for_backward(d_u.sum(dim=2).neg_())  # (B, N): ∂loss/∂Z_i
        return loss

    @staticmethod
    def backward(ctx, grad_loss):
        """The kept gradient times the upstream one (1 for ``loss.backward()``)."""
        (grad,) = ctx.saved_tensors
        return grad * grad_loss, None, None, None


@kernel("quantile_td_loss")
def _quantile_td_loss(pred, target, taus, kappa: float = 1.0):
    """The TD loss by :class:`QuantileHuberTD`, for well-formed inputs, κ > 0 and levels that take no
    gradient (anything else, including every input the formula rejects, goes to the formula)."""
    kappa = _positive_kappa(kappa)
    if (
        kappa is None
        or not all(isinstance(t, torch.Tensor) for t in (pred, target, taus))
        or pred.dim() != 2
        or target.dim() != 2
        or pred.shape[0] != target.shape[0]
        or taus.shape != pred.shape
        or taus.requires_grad
    ):
        return NotImplemented
    return QuantileHuberTD.apply(pred, target.detach(), taus, kappa)


# --- the IQN critic ------------------------------------------------------------------------------


class IQNHeadFunction(torch.autograd.Function):
    """The IQN head Z = W₂·ReLU(W₁(ψ ⊙ φ(τ)) + b₁) + b₂, φ(τ) = ReLU(W_e·cos(π·i·τ) + b_e), as one
    autograd node with a hand-written backward (Dabney et al. 2018a, eq. 4).

    It runs the same matrix products as the plain :class:`thesis_rl.nets.IQNHead` and the ones
    autograd would run backwards, so values and gradients agree bit for bit; what it saves is
    autograd's bookkeeping of a dozen nodes over (B·N, ·) tensors, the in-place ReLUs, and the
    gradient of the last layer's input as an outer product instead of a matrix product of inner
    size 1. Gradients that are not needed (the weights while the critic is frozen for the actor's
    loss) are skipped.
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


@kernel("IQNHead.forward")
def _iqn_head(head, psi, taus):
    """The head by :class:`IQNHeadFunction` (levels that take a gradient go to the formula)."""
    if taus.requires_grad:
        return NotImplemented
    first, last = head.out[0], head.out[2]
    return IQNHeadFunction.apply(
        psi, taus, head.embed.freqs, head.embed.linear.weight, head.embed.linear.bias,
        first.weight, first.bias, last.weight, last.bias,
    )  # fmt: skip


class IQNFeaturesFunction(torch.autograd.Function):
    """ψ(x, a) = ReLU(W_j·[ReLU(W_x·x + b_x), ReLU(W_a·a + b_a)] + b_j) as one autograd node with a
    hand-written backward (the critic's state and action branches).

    The same products as the plain :meth:`thesis_rl.nets.IQNCritic.features` forwards and as
    autograd's backward, so the values and gradients agree bit for bit; it saves autograd's nodes for
    the two branches, the concatenation and the joint layer, and skips what is not needed: while the
    critic is frozen for the actor's loss only the gradient of the action is computed.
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


@kernel("IQNCritic.features")
def _iqn_features(critic, obs, act):
    """ψ(x, a) by :class:`IQNFeaturesFunction` (states that take a gradient go to the formula)."""
    if obs.requires_grad:
        return NotImplemented
    o, a, j = critic.obs_net[0], critic.act_net[0], critic.joint[0]
    return IQNFeaturesFunction.apply(obs, act, o.weight, o.bias, a.weight, a.bias, j.weight, j.bias)


# --- target networks and their soft updates ------------------------------------------------------


def flatten_parameters(module: nn.Module) -> torch.Tensor:
    """Move the parameters of ``module`` into one contiguous buffer and return it; each parameter
    becomes a view of it, values unchanged (the buffer is ``torch.cat`` of the flattened parameters
    in ``module.parameters()`` order). Do it after ``module.to(device)``, which allocates anew.

    The module remembers its parameters and buffers, so that the soft update need not walk its
    submodules on every call; parameters replaced by new objects afterwards are not seen
    (``load_state_dict`` copies in place and is fine).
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


@kernel("make_target")
def _make_target(net: nn.Module) -> nn.Module:
    """The target network with ``net``'s and its own parameters in one flat buffer each (values
    unchanged), so that the soft update is one pass over one tensor."""
    if len({(p.dtype, p.device) for p in net.parameters()}) != 1:
        return NotImplemented
    if flat_parameters(net) is None:
        flatten_parameters(net)
    target = copy.deepcopy(net)
    for p in target.parameters():
        p.requires_grad_(False)
    flatten_parameters(target)
    return target


@kernel("soft_update")
@torch.no_grad()
def _soft_update(net: nn.Module, target: nn.Module, polyak: float):
    """θ' ← polyak·θ + (1 − polyak)·θ' on the two flat buffers, the same arithmetic element by
    element as the formula's loop over parameters."""
    flat, flat_targ = flat_parameters(net), flat_parameters(target)
    if flat is None or flat_targ is None or flat.shape != flat_targ.shape:
        return NotImplemented
    if not 0.0 <= polyak <= 1.0:
        return NotImplemented  # the formula says why
    flat_targ.mul_(1.0 - polyak).add_(flat, alpha=polyak)
    for b, b_targ in zip(net._flat_parameters[3], target._flat_parameters[3], strict=True):
        b_targ.copy_(b)
    return None


# --- Adam ----------------------------------------------------------------------------------------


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


@kernel("make_adam")
def _make_adam(params, lr: float) -> torch.optim.Optimizer:
    """Adam with the leaner step of :class:`LeanAdam` (fused where the torch build supports it)."""
    params = list(params)
    try:
        return LeanAdam(params, lr=lr, fused=True)
    except (RuntimeError, TypeError, ValueError):
        return LeanAdam(params, lr=lr)


# --- the noise-free action -----------------------------------------------------------------------


def actor_layers(actor: nn.Module, x: torch.Tensor) -> torch.Tensor:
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


#: The actor classes whose forward pass is :func:`actor_layers` exactly (:func:`layerwise`).
LAYERWISE: set[type] = set()


def layerwise(cls: type) -> type:
    """Mark the actor class ``cls`` (its instances, not its subclasses') as computed by
    :func:`actor_layers`: the networks register here, so that this module needs none of them."""
    LAYERWISE.add(cls)
    return cls


@kernel("noise_free_action")
@torch.no_grad()
def _noise_free_action(actor: nn.Module, obs, device: torch.device):
    """μ(x) by :func:`actor_layers` for a plain :class:`~thesis_rl.nets.Actor` (a subclass with a
    forward of its own goes to the formula)."""
    if type(actor) not in LAYERWISE:
        return NotImplemented
    obs_t = torch.as_tensor(np.asarray(obs, np.float32), device=device)
    return actor_layers(actor, obs_t.reshape(-1, obs_t.shape[-1])).cpu().numpy()


# --- process settings ----------------------------------------------------------------------------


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
