"""Risk measures of a reward: VaR, CVaR in its three equal forms, the dual envelope, distortions.

Conventions used throughout (thesis §2.2 and §3.2):

* ``Z`` is a *reward* (or return): large is good, and risk lives in the **lower** tail. ``VaR_alpha`` is
  the alpha-quantile ``inf{z : F(z) >= alpha}`` and ``CVaR_alpha`` the mean of the worst alpha-fraction of
  outcomes, ``(1/alpha) * integral_0^alpha F^{-1}(u) du`` (eq. 2.2). ``alpha`` lies in (0, 1];
  ``CVaR_1`` is the mean.
* Estimators of samples are *exact* on the empirical distribution the samples (and optional non-negative
  weights) define. When ``alpha`` cuts through an atom, that atom enters the tail with the fraction of
  its probability that lies below ``alpha``: five zeros and 95 ones give ``CVaR_0.1 = 0.5``.
* Samples lie along ``axis`` (default: the last one), so a ``(B, N)`` array gives ``B`` values. Every
  function accepts numpy arrays (and anything ``np.asarray`` takes) or torch tensors and answers in the
  kind of ``samples``; with torch the estimators are built from torch operations and are differentiable
  in the samples (and in the weights, where they enter smoothly).
* Distortions follow the IQN / O-RAAC convention (Dabney et al. 2018a; finished thesis §3.5). A
  distortion is given by its **level map** ``beta: [0, 1] -> [0, 1]``: the actor draws
  ``tilde_tau ~ U[0, 1]`` and evaluates the critic at the level ``beta(tilde_tau)``. The distorted
  expectation is ``E[F^{-1}(beta(tilde_tau))]`` (eq. 3.8). The sampled levels have the CDF
  ``g = beta^{-1}``, so the same number is ``integral_0^1 F^{-1}(u) dg(u)``: ``g`` is the distortion of
  the probability axis and ``g'(u)`` the weight the measure puts on the quantile at level ``u``. For
  CVaR, ``beta(tilde_tau) = alpha * tilde_tau`` and ``g(u) = min(u / alpha, 1)`` (eq. 3.10).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
from scipy import optimize, special

from .draws import uniform

# ------------------------------------------------------------------------------------------------
# Input checks and the two array libraries
# ------------------------------------------------------------------------------------------------


def check_alpha(alpha) -> float:
    """Return ``alpha`` as a float if it lies in (0, 1]; raise ``ValueError`` naming it otherwise."""
    try:
        value = float(alpha)
    except (TypeError, ValueError):
        raise ValueError(
            f"alpha must be a number in (0, 1], got {alpha!r}; "
            "pass the CVaR level as a float, e.g. alpha=0.1"
        ) from None
    if not (0.0 < value <= 1.0):  # False for NaN as well
        raise ValueError(
            f"alpha must lie in (0, 1], got {alpha!r}; alpha is the probability mass of the "
            "lower tail (alpha=1 gives the mean)"
        )
    return value


class _Ops:
    """The handful of array operations the estimators need; ``lib`` (numpy or torch) supplies those
    that both spell alike, and the two backends below add the rest."""

    lib = np

    @classmethod
    def cumsum(cls, x):
        return cls.lib.cumsum(x, -1)

    @classmethod
    def minimum(cls, a, b):
        return cls.lib.minimum(a, b)

    @classmethod
    def maximum(cls, a, b):
        return cls.lib.maximum(a, b)

    @classmethod
    def where(cls, cond, a, b):
        return cls.lib.where(cond, a, b)

    @staticmethod
    def sum(x):
        return x.sum(-1)


class _NumpyOps(_Ops):
    """The operations in numpy."""

    @staticmethod
    def sort(z, p):
        idx = np.argsort(z, axis=-1, kind="stable")
        return np.take_along_axis(z, idx, -1), np.take_along_axis(p, idx, -1)

    @staticmethod
    def take(x, idx):
        return np.take_along_axis(x, idx[..., None], -1)[..., 0]

    @staticmethod
    def like(x, ref):
        return np.asarray(x, dtype=ref.dtype)

    @staticmethod
    def finish(x):
        return x[()] if isinstance(x, np.ndarray) and x.ndim == 0 else x


class _TorchOps(_Ops):
    """The operations in torch (differentiable through ``sort``, ``cumsum`` and ``gather``)."""

    lib = torch

    @staticmethod
    def sort(z, p):
        zs, idx = torch.sort(z, dim=-1, stable=True)
        return zs, torch.gather(p, -1, idx)

    @staticmethod
    def take(x, idx):
        return torch.gather(x, -1, idx.unsqueeze(-1)).squeeze(-1)

    @staticmethod
    def like(x, ref):
        if isinstance(x, torch.Tensor):
            return x.to(dtype=ref.dtype)
        return torch.as_tensor(x, dtype=ref.dtype, device=ref.device)

    @staticmethod
    def finish(x):
        return x


def _ops(is_torch: bool):
    return _TorchOps if is_torch else _NumpyOps


def _check_axis(axis: int, ndim: int) -> int:
    if not isinstance(axis, int | np.integer) or not -ndim <= axis < ndim:
        raise ValueError(
            f"axis {axis!r} is out of range for samples with {ndim} dimension(s); "
            f"pass an integer in [{-ndim}, {ndim - 1}]"
        )
    return int(axis) % ndim


def _to_torch(x, dtype, device) -> torch.Tensor:
    """``x`` as a torch tensor of ``dtype``, keeping autograd; never through float32 on the way."""
    if isinstance(x, torch.Tensor):
        return x.to(device=device, dtype=dtype)
    return torch.as_tensor(np.asarray(x, dtype=np.float64), device=device).to(dtype)


def _as_backend(x, ref, dtype=None):
    """``x`` in the kind of the prepared samples ``ref``: a torch tensor of ``dtype`` (default
    ``ref``'s) on ``ref``'s device, keeping autograd; or a float64 numpy array (a tensor given with
    numpy samples is detached and copied)."""
    if isinstance(ref, torch.Tensor):
        return _to_torch(x, ref.dtype if dtype is None else dtype, ref.device)
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu().numpy()
    return np.asarray(x, dtype=np.float64)


def _prepare(samples, weights, axis: int):
    """Samples moved to the last axis and their probabilities (float64, same shape)."""
    is_torch = isinstance(samples, torch.Tensor)
    if is_torch:
        z = samples if samples.is_floating_point() else samples.to(torch.get_default_dtype())
    else:
        try:
            z = np.asarray(samples, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"samples must be an array of real numbers: {exc}") from None
    if z.ndim == 0:
        raise ValueError(
            "samples must have at least one dimension (the sample axis); "
            "wrap a single value in a list, e.g. [z]"
        )
    shape = tuple(z.shape)
    ax = _check_axis(axis, z.ndim)
    n = shape[ax]
    if n == 0:
        raise ValueError(f"samples of shape {shape} are empty along axis {axis}: pass at least one")
    finite = bool(torch.isfinite(z).all()) if is_torch else bool(np.isfinite(z).all())
    if not finite:
        raise ValueError(
            "samples contain NaN or infinite values; the risk measures need finite ones"
        )
    z = z.movedim(ax, -1) if is_torch else np.moveaxis(z, ax, -1)

    if weights is None:
        if is_torch:
            p = torch.full(z.shape, 1.0 / n, dtype=torch.float64, device=z.device)
        else:
            p = np.full(z.shape, 1.0 / n)
        return z, p, is_torch

    w = _as_backend(weights, z, torch.float64)
    wshape = tuple(w.shape)
    if wshape == shape:
        w = w.movedim(ax, -1) if is_torch else np.moveaxis(w, ax, -1)
    elif wshape == (n,):
        w = w.expand(z.shape) if is_torch else np.broadcast_to(w, z.shape)
    else:
        raise ValueError(
            f"weights of shape {wshape} do not match samples of shape {shape}: pass weights of the "
            f"same shape, or a 1-D array of length {n} (one weight per sample along axis {axis})"
        )
    finite = torch.isfinite(w).all() if is_torch else np.isfinite(w).all()
    if not bool(finite):
        raise ValueError(
            "weights contain NaN or infinite values; pass finite, non-negative weights"
        )
    if bool((w < 0).any()):
        raise ValueError("weights must be non-negative; a sample's weight is its probability mass")
    total = w.sum(dim=-1, keepdim=True) if is_torch else w.sum(axis=-1, keepdims=True)
    if bool((total <= 0).any()):
        raise ValueError(
            "weights sum to zero (for at least one set of samples); give some sample a positive weight"
        )
    return z, w / total, is_torch


def _level_tolerance(n: int) -> float:
    """How far float64 cumulative sums of ``n`` probabilities may be off (see :func:`var`)."""
    return 4.0 * n * np.finfo(np.float64).eps


# ------------------------------------------------------------------------------------------------
# VaR and CVaR of samples (eq. 2.2)
# ------------------------------------------------------------------------------------------------


def expectation(samples, weights=None, axis: int = -1):
    """The (weighted) mean of ``samples`` along ``axis``: E[Z] on the empirical distribution."""
    z, p, is_torch = _prepare(samples, weights, axis)
    ops = _ops(is_torch)
    return ops.finish(ops.sum(ops.like(p, z) * z))


def var(samples, alpha, weights=None, axis: int = -1):
    """Value-at-Risk ``VaR_alpha = inf{z : F(z) >= alpha}`` of the empirical distribution (thesis §2.2.1).

    Cumulative probabilities within a few float64 rounding steps of ``alpha`` count as reaching it, so
    that five samples out of 100 do reach level 0.05.
    """
    alpha = check_alpha(alpha)
    z, p, is_torch = _prepare(samples, weights, axis)
    ops = _ops(is_torch)
    zs, ps = ops.sort(z, p)  # (..., N) each, ascending in z
    cum = ops.cumsum(ps)  # (..., N): F at each sorted sample
    below = ops.sum(cum < alpha - _level_tolerance(z.shape[-1]))  # (...,): atoms with F < alpha
    idx = ops.minimum(below, ops.like(z.shape[-1] - 1, below))  # guard against rounding at alpha=1
    return ops.finish(ops.take(zs, idx))


def tail_weights(samples, alpha, weights=None, axis: int = -1):
    """Sorted samples and the probability mass each contributes to the lower alpha-tail (eq. 2.2).

    Returns ``(sorted_samples, mass)``, both with the sample axis last. The mass of the i-th sorted atom
    is ``min(p_i, max(alpha - F_{i-1}, 0))``: whole atoms below ``alpha``, the fraction of the boundary
    atom that lies below it, nothing above. The masses sum to ``alpha``.
    """
    alpha = check_alpha(alpha)
    z, p, is_torch = _prepare(samples, weights, axis)
    ops = _ops(is_torch)
    zs, ps = ops.sort(z, p)  # (..., N)
    before = ops.cumsum(ps) - ps  # (..., N): probability strictly before each sorted atom
    mass = ops.minimum(ops.maximum(alpha - before, ops.like(0.0, before)), ps)  # (..., N)
    return zs, mass


def cvar(samples, alpha, weights=None, axis: int = -1):
    """Exact ``CVaR_alpha = (1/alpha) * integral_0^alpha F^{-1}(u) du`` of the samples (eq. 2.2).

    The integral of the empirical quantile function is a sum over atoms, each weighted by the part of
    its probability that lies below ``alpha`` (see :func:`tail_weights`).
    """
    alpha = check_alpha(alpha)
    zs, mass = tail_weights(samples, alpha, weights, axis)  # (..., N) each
    ops = _ops(isinstance(zs, torch.Tensor))
    return ops.finish(ops.sum(ops.like(mass, zs) * zs) / alpha)


def conditional_tail_mean(samples, alpha, weights=None, axis: int = -1):
    """The naive tail mean ``E[Z | Z <= VaR_alpha]`` (left side of eq. 2.2).

    It equals ``CVaR_alpha`` when ``F(VaR_alpha) = alpha`` (continuous laws, or ``alpha * N`` an integer
    with distinct samples); when an atom straddles ``alpha`` it counts the whole atom and differs.
    """
    alpha = check_alpha(alpha)
    z, p, is_torch = _prepare(samples, weights, axis)
    ops = _ops(is_torch)
    threshold = var(z, alpha, p, axis=-1)  # (...,)
    if not is_torch:
        threshold = np.asarray(threshold)
    inside = z <= threshold[..., None]  # (..., N)
    pz = ops.like(p, z)
    zero = ops.like(0.0, z)
    num = ops.sum(ops.where(inside, pz * z, zero))  # (...,)
    den = ops.sum(ops.where(inside, pz, zero))  # (...,)
    return ops.finish(num / den)


# ------------------------------------------------------------------------------------------------
# Rockafellar–Uryasev form (eq. 2.3) and the dual risk envelope (eqs. 2.4–2.5)
# ------------------------------------------------------------------------------------------------


def ru_objective(samples, nu, alpha, weights=None, axis: int = -1):
    """The Rockafellar–Uryasev objective ``nu + (1/alpha) * E[(Z - nu)^-]``, ``(x)^- = min(x, 0)`` (eq. 2.3).

    ``nu`` is a scalar or an array broadcasting against the batch shape (the sample shape without
    ``axis``): for one set of samples, a grid of ``G`` values of ``nu`` gives ``G`` objective values.
    Its maximum over ``nu`` is ``CVaR_alpha``, attained at ``nu = VaR_alpha``
    (Rockafellar & Uryasev 2000, Theorem 1).
    """
    alpha = check_alpha(alpha)
    z, p, is_torch = _prepare(samples, weights, axis)
    ops = _ops(is_torch)
    nu = _as_backend(nu, z)
    shortfall = ops.minimum(z - nu[..., None], ops.like(0.0, z))  # (..., N) after broadcasting
    return ops.finish(nu + ops.sum(ops.like(p, z) * shortfall) / alpha)


def cvar_rockafellar_uryasev(samples, alpha, weights=None, axis: int = -1, return_nu: bool = False):
    """``CVaR_alpha`` as ``max_nu {nu + (1/alpha) E[(Z - nu)^-]}`` (eq. 2.3), maximised exactly.

    The objective is concave and piecewise linear in ``nu`` with kinks at the samples, so its maximum is
    attained at a sample; the objective at every sorted sample ``z_k`` comes from two cumulative sums,
    ``z_k + (E[Z 1{Z < z_k}] - z_k P(Z < z_k)) / alpha``. With ``return_nu`` a maximising sample is
    returned too: ``VaR_alpha`` when the maximum is unique; when ``F`` equals ``alpha`` on an interval
    the top is flat, ``VaR_alpha`` is its left end, and rounding decides which sample on it is returned.
    """
    alpha = check_alpha(alpha)
    z, p, is_torch = _prepare(samples, weights, axis)
    ops = _ops(is_torch)
    zs, ps = ops.sort(z, p)  # (..., N)
    ps = ops.like(ps, zs)
    prob_below = ops.cumsum(ps) - ps  # (..., N): P(Z < z_k)
    mean_below = ops.cumsum(ps * zs) - ps * zs  # (..., N): E[Z 1{Z < z_k}]
    objective = zs + (mean_below - zs * prob_below) / alpha  # (..., N): eq. 2.3 at nu = z_k
    if is_torch:
        value, k = objective.max(dim=-1)  # (...,) each
    else:
        k = np.argmax(objective, axis=-1)  # (...,)
        value = ops.take(objective, k)
    if return_nu:
        return ops.finish(value), ops.finish(ops.take(zs, k))
    return ops.finish(value)


def cvar_dual_lp(samples, alpha, weights=None):
    """``CVaR_alpha`` as the worst reweighted mean ``min_xi E_P[xi Z]`` over the risk envelope (eq. 2.4).

    Solves the linear program ``min_xi sum_i p_i xi_i z_i`` subject to ``0 <= xi_i <= 1/alpha`` and
    ``sum_i p_i xi_i = 1`` (eq. 2.5; Artzner et al. 1999) with ``scipy.optimize.linprog`` (HiGHS), for
    one 1-D set of samples. Returns ``(value, xi)``: the optimal value and the density ``xi`` of the
    worst-case distribution ``xi * P`` relative to ``P``, one entry per sample. Not differentiable;
    torch inputs give detached torch outputs.
    """
    alpha = check_alpha(alpha)
    z, p, is_torch = _prepare(samples, weights, -1)
    if z.ndim != 1:
        raise ValueError(
            f"cvar_dual_lp solves one linear program for one set of samples; got samples of shape "
            f"{tuple(z.shape)}: pass a 1-D array (loop over the batch yourself)"
        )
    if is_torch:
        zn = z.detach().cpu().to(torch.float64).numpy()
        pn = p.detach().cpu().numpy()
    else:
        zn, pn = z, p
    result = optimize.linprog(
        c=pn * zn,
        A_eq=pn[None, :],
        b_eq=[1.0],
        bounds=(0.0, 1.0 / alpha),
        method="highs",
    )
    if result.status != 0:
        raise RuntimeError(f"the CVaR dual linear program did not solve: {result.message}")
    value, xi = float(result.fun), np.asarray(result.x)
    if is_torch:
        return torch.tensor(value, dtype=z.dtype), torch.as_tensor(xi, dtype=z.dtype)
    return np.float64(value), xi


# ------------------------------------------------------------------------------------------------
# Quantile functions: quadrature on the unit interval
# ------------------------------------------------------------------------------------------------


def tanh_sinh_rule(n_nodes: int = 101) -> tuple[np.ndarray, np.ndarray]:
    """Nodes in (0, 1) and weights (summing to 1) of the tanh-sinh rule (Takahasi & Mori 1974).

    The substitution ``v = (1 + tanh(pi/2 sinh t)) / 2`` crowds the nodes towards 0 and 1 double
    exponentially, so integrands with integrable endpoint singularities, such as the quantile function
    of a normal or an exponential law, are integrated to about machine precision with ~50 nodes.
    The nodes stay at least ~1e-15 away from 0 and 1.
    """
    if not isinstance(n_nodes, int | np.integer) or n_nodes < 3:
        raise ValueError(f"n_nodes must be an integer >= 3, got {n_nodes!r}")
    t_max = 3.1  # keeps the outermost nodes about 7e-16 inside (0, 1)
    t = np.linspace(-t_max, t_max, int(n_nodes))  # (n,)
    h = t[1] - t[0]
    s = 0.5 * np.pi * np.sinh(t)
    nodes = special.expit(2.0 * s)  # = (1 + tanh s) / 2, accurate near 0
    weights = h * 0.25 * np.pi * np.cosh(t) / np.cosh(s) ** 2  # dv/dt times the step
    return nodes, weights


def distorted_expectation_of_quantile_fn(
    quantile_fn: Callable, distortion="neutral", n_nodes: int = 101
):
    """``E[F^{-1}(beta(tilde_tau))] = integral_0^1 F^{-1}(beta(v)) dv`` by quadrature (eq. 3.8).

    ``quantile_fn`` maps an array of levels (float64 numpy, last axis the ``n_nodes`` levels) to the
    quantile values at those levels, of the same shape or with leading batch axes; it may answer with
    a torch tensor (e.g. a critic), and the result is then a differentiable torch tensor. The levels
    are kept inside the open interval (0, 1), so quantile functions may be infinite at 0 and 1.
    """
    d = as_distortion(distortion)
    nodes, weights = tanh_sinh_rule(n_nodes)
    # A risk-seeking map can round an outer node to exactly 1 (or a strong risk-averse one to 0),
    # where most quantile functions are infinite; those nodes carry weights of order 1e-15.
    levels = np.clip(
        level_map(d, nodes), np.finfo(np.float64).tiny, 1.0 - np.finfo(np.float64).epsneg
    )
    values = quantile_fn(levels)  # (..., n_nodes)
    if tuple(values.shape)[-1:] != (len(nodes),):
        raise ValueError(
            f"quantile_fn returned shape {tuple(values.shape)} for {len(nodes)} levels; it must "
            "return one value per level along the last axis"
        )
    if isinstance(values, torch.Tensor):
        w = torch.as_tensor(weights, dtype=values.dtype, device=values.device)
        return (values * w).sum(dim=-1)
    return _NumpyOps.finish(np.asarray(values, dtype=np.float64) @ weights)


def cvar_of_quantile_fn(quantile_fn: Callable, alpha, n_nodes: int = 101):
    """``CVaR_alpha = (1/alpha) * integral_0^alpha F^{-1}(u) du`` by quadrature (eq. 2.2).

    Written as ``integral_0^1 F^{-1}(alpha v) dv``; see :func:`distorted_expectation_of_quantile_fn`.
    """
    return distorted_expectation_of_quantile_fn(
        quantile_fn, Distortion("cvar", alpha=alpha), n_nodes
    )


# ------------------------------------------------------------------------------------------------
# Distortion risk measures: level maps beta, distortions g = beta^{-1}, weights g', samplers
# ------------------------------------------------------------------------------------------------


def cvar_level(v, alpha):
    """The CVaR level map ``beta(v) = alpha * v``: sampled levels are uniform on [0, alpha] (eq. 3.12)."""
    return check_alpha(alpha) * v


def wang_level(v, eta):
    """Wang's level map ``beta(v) = Phi(Phi^{-1}(v) + eta)`` (Wang 2000; Dabney et al. 2018a, §3.1).

    ``eta < 0`` shifts levels down (risk-averse), ``eta > 0`` up (risk-seeking).
    """
    if isinstance(v, torch.Tensor):
        return torch.special.ndtr(torch.special.ndtri(v) + eta)
    return special.ndtr(special.ndtri(v) + eta)


def cpw_level(v, eta):
    """The CPW level map ``beta(v) = v^eta / (v^eta + (1-v)^eta)^(1/eta)`` (Tversky & Kahneman 1992).

    Increasing on [0, 1] only for ``eta`` above about 0.279; ``eta = 1`` is the identity.
    """
    a = v**eta
    return a / (a + (1 - v) ** eta) ** (1.0 / eta)


def power_level(v, eta):
    """The power level map: ``v^(1/(1+|eta|))`` if ``eta >= 0``, else ``1 - (1-v)^(1/(1+|eta|))``.

    ``eta < 0`` is risk-averse (Dabney et al. 2018a, §3.1; finished thesis §3.5).
    """
    k = 1.0 / (1.0 + abs(eta))
    if eta >= 0:
        return v**k
    return 1 - (1 - v) ** k


#: The distortion names, and the default parameter of each (finished thesis §3.5; the O-RAAC code's defaults).
DISTORTION_NAMES = ("neutral", "cvar", "wang", "cpw", "power")
DEFAULT_ALPHA = 0.1
DEFAULT_ETA = {"wang": -0.75, "cpw": 0.71, "power": -2.0}
#: Smallest CPW parameter for which the CPW level map is increasing (checked in the tests).
CPW_MIN_ETA = 0.28


@dataclass(frozen=True)
class Distortion:
    """A distortion risk measure: ``name`` in :data:`DISTORTION_NAMES` and its parameter.

    ``alpha`` (in (0, 1], default 0.1) belongs to ``"cvar"``; ``eta`` to ``"wang"`` (any finite real,
    default -0.75), ``"cpw"`` (in [0.28, 1], default 0.71; below about 0.279 the map is not increasing,
    and 1 is the identity) and ``"power"`` (any finite real, default -2). ``"neutral"`` (the mean) has
    no parameter. Negative ``eta`` is risk-averse for Wang and power.
    """

    name: str
    alpha: float | None = None
    eta: float | None = None

    def __post_init__(self):
        if self.name not in DISTORTION_NAMES:
            raise ValueError(
                f"unknown distortion {self.name!r}; use one of {', '.join(DISTORTION_NAMES)}"
            )
        if self.name == "cvar":
            if self.eta is not None:
                raise ValueError("the cvar distortion takes alpha, not eta")
            alpha = DEFAULT_ALPHA if self.alpha is None else self.alpha
            object.__setattr__(self, "alpha", check_alpha(alpha))
            return
        if self.alpha is not None:
            raise ValueError(f"the {self.name} distortion takes no alpha (only cvar does)")
        if self.name == "neutral":
            if self.eta is not None:
                raise ValueError("the neutral distortion takes no parameter")
            return
        eta = DEFAULT_ETA[self.name] if self.eta is None else self.eta
        try:
            eta = float(eta)
        except (TypeError, ValueError):
            raise ValueError(f"eta must be a real number, got {eta!r}") from None
        if not math.isfinite(eta):
            raise ValueError(f"eta of the {self.name} distortion must be finite, got {eta!r}")
        if self.name == "cpw" and not CPW_MIN_ETA <= eta <= 1.0:
            raise ValueError(
                f"eta of the cpw distortion must lie in [{CPW_MIN_ETA}, 1], got {eta!r}: below "
                "about 0.279 the CPW map is not increasing, and 1 is already the identity"
            )
        object.__setattr__(self, "eta", eta)

    @property
    def label(self) -> str:
        """A short name for legends, e.g. ``CVaR(0.1)`` or ``Wang(-0.75)``."""
        if self.name == "neutral":
            return "neutral (mean)"
        if self.name == "cvar":
            return f"CVaR({self.alpha:g})"
        pretty = {"wang": "Wang", "cpw": "CPW", "power": "Power"}[self.name]
        return f"{pretty}({self.eta:g})"


def as_distortion(distortion) -> Distortion:
    """A :class:`Distortion` from itself or from a name (which takes the default parameter)."""
    if isinstance(distortion, Distortion):
        return distortion
    if isinstance(distortion, str):
        return Distortion(distortion)
    raise ValueError(
        f"expected a Distortion or one of the names {', '.join(DISTORTION_NAMES)}, got {distortion!r}"
    )


def level_map(distortion, v):
    """``beta(v)``: the level at which the critic is evaluated for a uniform draw ``v`` (eq. 3.8)."""
    d = as_distortion(distortion)
    if d.name == "neutral":
        return v * 1.0
    if d.name == "cvar":
        return cvar_level(v, d.alpha)
    return {"wang": wang_level, "cpw": cpw_level, "power": power_level}[d.name](v, d.eta)


def distortion_fn(distortion, u):
    """``g(u) = beta^{-1}(u)``: the CDF of the sampled levels, i.e. the distortion of probabilities.

    The distorted expectation is ``integral_0^1 F^{-1}(u) dg(u)`` (eq. 3.10). Closed forms for CVaR
    (``min(u/alpha, 1)``), Wang (``Phi(Phi^{-1}(u) - eta)``) and power; CPW is inverted by bisection.
    Numpy in, numpy out.
    """
    d = as_distortion(distortion)
    u = np.asarray(u, dtype=np.float64)
    if d.name == "neutral":
        return u.copy()
    if d.name == "cvar":
        return np.minimum(u / d.alpha, 1.0)
    if d.name == "wang":
        return special.ndtr(special.ndtri(u) - d.eta)
    if d.name == "power":
        k = 1.0 + abs(d.eta)
        return u**k if d.eta >= 0 else 1.0 - (1.0 - u) ** k
    # CPW: beta is increasing with beta(0) = 0 and beta(1) = 1, so bisection always brackets the root.
    lo, hi = np.zeros_like(u), np.ones_like(u)
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        up = cpw_level(mid, d.eta) < u
        lo, hi = np.where(up, mid, lo), np.where(up, hi, mid)
    return 0.5 * (lo + hi)


def distortion_weight(distortion, u):
    """``g'(u)``: the weight the distortion puts on the quantile at level ``u`` (integrates to 1).

    CVaR: ``1/alpha`` on ``[0, alpha)``, 0 above; Wang: ``exp(eta x - eta^2/2)`` with
    ``x = Phi^{-1}(u)`` (derivative of ``Phi(x - eta)``); power: the derivative of the closed form; CPW:
    ``1 / beta'(g(u))``. Numpy in, numpy out.
    """
    d = as_distortion(distortion)
    u = np.asarray(u, dtype=np.float64)
    if d.name == "neutral":
        return np.ones_like(u)
    if d.name == "cvar":
        return np.where(u < d.alpha, 1.0 / d.alpha, 0.0)
    if d.name == "wang":
        x = special.ndtri(u)
        return np.exp(d.eta * x - 0.5 * d.eta**2)
    if d.name == "power":
        k = 1.0 + abs(d.eta)
        return k * u ** (k - 1.0) if d.eta >= 0 else k * (1.0 - u) ** (k - 1.0)
    eta = d.eta
    v = distortion_fn(d, u)
    with np.errstate(divide="ignore", invalid="ignore"):
        beta = cpw_level(v, eta)
        denom = v**eta + (1.0 - v) ** eta
        dlog = eta / v - (v ** (eta - 1.0) - (1.0 - v) ** (eta - 1.0)) / denom  # d log beta / dv
        weight = 1.0 / (beta * dlog)
    return np.where((v <= 0.0) | (v >= 1.0), 0.0, weight)


def distorted_expectation(samples, distortion="neutral", weights=None, axis: int = -1):
    """``integral_0^1 F^{-1}(u) dg(u)`` of the empirical distribution, exactly (eqs. 3.8, 3.10).

    The i-th sorted atom occupies the levels ``(F_{i-1}, F_i]`` and so gets the weight
    ``g(F_i) - g(F_{i-1})`` (Dhaene et al. 2012). For the cvar distortion this is :func:`cvar`.
    With torch samples the result is differentiable in the samples (the weights enter as constants).
    """
    d = as_distortion(distortion)
    z, p, is_torch = _prepare(samples, weights, axis)
    ops = _ops(is_torch)
    zs, ps = ops.sort(z, p)  # (..., N)
    cum = ops.cumsum(ps)  # (..., N)
    cum = cum.detach().cpu().numpy() if is_torch else np.array(cum)
    cum[..., -1] = 1.0  # the last atom ends the unit interval, whatever the rounding
    g = distortion_fn(d, np.clip(cum, 0.0, 1.0))  # (..., N)
    atom_weights = np.diff(g, axis=-1, prepend=0.0)  # (..., N)
    if is_torch:
        atom_weights = torch.as_tensor(atom_weights, dtype=zs.dtype, device=zs.device)
    return ops.finish(ops.sum(atom_weights * zs))


def sample_taus(distortion, shape, generator=None, *, device=None, dtype=None):
    """Levels ``beta(tilde_tau)`` with ``tilde_tau ~ U[0, 1]``, for the actor's objective (eq. 3.12).

    The mean of ``Z(beta(tilde_tau))`` over these levels estimates the distorted expectation; for
    ``cvar`` the levels are uniform on ``[0, alpha]`` and the mean estimates ``CVaR_alpha``. A
    ``torch.Generator`` (or ``None``: torch's global generator) gives a torch tensor of ``shape``
    (drawn on the generator's device and moved to ``device``, default the generator's;
    :mod:`thesis_rl.draws`; ``dtype`` default torch's default); a
    ``numpy.random.Generator`` gives a float64 numpy array.
    """
    d = as_distortion(distortion)
    if isinstance(generator, np.random.Generator):
        return level_map(d, generator.random(shape))
    if generator is None or isinstance(generator, torch.Generator):
        dtype = dtype or torch.get_default_dtype()
        size = (shape,) if isinstance(shape, int) else tuple(shape)
        u = uniform(size, generator, device, dtype)  # drawn where the generator lives
        return level_map(d, u)
    raise ValueError(
        f"generator must be a torch.Generator, a numpy.random.Generator or None, got {generator!r}"
    )
