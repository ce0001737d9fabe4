"""Quantile losses, the Wasserstein-1 metric and the quantile projection.

Chapter 4 of the thesis in code, in the order the chapter introduces it:

- the Wasserstein-1 metric between 1-D distributions given as weighted atoms, both as the area between
  the CDFs and as the L1 distance between quantile functions (eq. 4.8), exact on atoms;
- the quantile midpoints τ̂_i = (2i − 1)/(2N) and the quantile projection Π_W1 (eqs. 4.14–4.16);
- the pinball loss ρ_τ (eq. 4.17), its Huber variant (Dabney et al. 2018b, eq. 10) and the reduction
  used by the IQN critics (Dabney et al. 2018a).

Chapter 02's worked examples on top of these (a chain MDP solved exactly, quantile-regression TD,
an IQN fitted to samples) are in :mod:`thesis_rl.toys.distributional`.

Distributions are passed as ``(values, probs)`` pairs of 1-D numpy arrays; ``probs=None`` means
equally weighted samples. Losses accept torch tensors and numpy arrays alike.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from . import speed

#: Slack used when comparing a cumulative probability with a level, so that float round-off in a
#: cumulative sum (0.1 + 0.2 ≠ 0.3) does not move a quantile to the next atom.
PROB_ATOL = 1e-12

Array = np.ndarray | torch.Tensor


# --------------------------------------------------------------------------------------------------
# Input checks
# --------------------------------------------------------------------------------------------------


def _check_levels(taus: Array, name: str = "taus") -> None:
    """Raise ``ValueError`` unless every level lies in [0, 1]. Skipped while ``torch.compile``
    traces (a data-dependent branch; the compiled updates draw their levels themselves)."""
    if torch.compiler.is_compiling():
        return
    if isinstance(taus, torch.Tensor):
        bad = bool(((taus < 0) | (taus > 1) | torch.isnan(taus)).any())
    else:
        arr = np.asarray(taus, dtype=float)
        bad = bool(((arr < 0) | (arr > 1) | np.isnan(arr)).any())
    if bad:
        raise ValueError(
            f"{name} must lie in [0, 1] (they are probability levels); got values outside"
        )


def _check_kappa(kappa: float) -> float:
    kappa = float(kappa)
    if not math.isfinite(kappa) or kappa < 0:
        raise ValueError(
            f"kappa must be a finite number >= 0 (0 means the pure pinball loss), got {kappa}"
        )
    return kappa


def _broadcast_check(u: Array, taus: Array) -> None:
    try:
        np.broadcast_shapes(tuple(u.shape), tuple(taus.shape))
    except ValueError:
        raise ValueError(
            f"u of shape {tuple(u.shape)} and taus of shape {tuple(taus.shape)} do not broadcast; "
            "for TD errors of shape (B, N, N') pass taus of shape (B, N, 1)"
        ) from None


def _as_pair(u: Array, taus: Array) -> tuple[Array, Array]:
    """Bring ``u`` and ``taus`` to one array library (torch if either is a tensor)."""
    if isinstance(u, torch.Tensor) or isinstance(taus, torch.Tensor):
        ref = u if isinstance(u, torch.Tensor) else taus
        u = torch.as_tensor(u, dtype=ref.dtype, device=ref.device)
        taus = torch.as_tensor(taus, dtype=u.dtype, device=u.device)
    else:
        u = np.asarray(u, dtype=float)
        taus = np.asarray(taus, dtype=float)
    _broadcast_check(u, taus)
    _check_levels(taus)
    return u, taus


def as_distribution(values, probs=None) -> tuple[np.ndarray, np.ndarray]:
    """Check a discrete distribution and return it sorted by value as float arrays ``(values, probs)``.

    ``probs=None`` gives every value weight ``1/len(values)`` (a sample). Otherwise ``probs`` must be
    non-negative, of the same length, and sum to 1.
    """
    values = np.asarray(values, dtype=float).reshape(-1)
    if values.size == 0:
        raise ValueError("a distribution needs at least one atom; got an empty array of values")
    if not np.all(np.isfinite(values)):
        raise ValueError("distribution values must be finite (no NaN or inf)")
    if probs is None:
        probs = np.full(values.size, 1.0 / values.size)
    else:
        probs = np.asarray(probs, dtype=float).reshape(-1)
        if probs.shape != values.shape:
            raise ValueError(
                f"values and probs must have the same length, got {values.size} and {probs.size}"
            )
        if np.any(probs < 0) or not np.all(np.isfinite(probs)):
            raise ValueError("probabilities must be finite and non-negative")
        total = probs.sum()
        if abs(total - 1.0) > 1e-6:
            raise ValueError(
                f"probabilities must sum to 1, they sum to {total:.8g}; normalise them first"
            )
    order = np.argsort(values, kind="stable")
    return values[order], probs[order]


def merge_atoms(values, probs, decimals: int = 12) -> tuple[np.ndarray, np.ndarray]:
    """Merge atoms whose values agree to ``decimals`` places; drop zero-probability atoms; sort."""
    values = np.asarray(values, dtype=float).reshape(-1)
    probs = np.asarray(probs, dtype=float).reshape(-1)
    keep = probs > 0
    rounded = np.round(values[keep], decimals)
    uniq, inverse = np.unique(rounded, return_inverse=True)
    merged = np.zeros(uniq.size)
    np.add.at(merged, inverse, probs[keep])
    return uniq, merged


# --------------------------------------------------------------------------------------------------
# CDF, quantile function, Wasserstein-1 (eqs. 4.8, 4.9)
# --------------------------------------------------------------------------------------------------


def cdf(values, probs, z) -> np.ndarray:
    """F(z) = P(Z ≤ z) of a discrete distribution, evaluated at the points ``z`` (right-continuous)."""
    values, probs = as_distribution(values, probs)
    cum = np.concatenate([[0.0], np.cumsum(probs)])  # (K + 1,)
    idx = np.searchsorted(values, np.asarray(z, dtype=float), side="right")
    return np.minimum(cum[idx], 1.0)


def quantile_function(values, probs, levels) -> np.ndarray:
    """F^{-1}(w) = inf{z : F(z) ≥ w} of a discrete distribution (eq. 4.9 of the thesis).

    For w = 0 the infimum is -∞; by convention the smallest atom is returned.
    """
    values, probs = as_distribution(values, probs)
    _check_levels(levels, "levels")
    levels = np.asarray(levels, dtype=float)
    cum = np.cumsum(probs)  # (K,)
    idx = np.searchsorted(cum, levels - PROB_ATOL, side="left")
    return values[np.minimum(idx, values.size - 1)]


def wasserstein1(u_values, y_values, u_probs=None, y_probs=None) -> float:
    """W1(U, Y) = ∫ |F_U(z) − F_Y(z)| dz, exact for discrete distributions (eq. 4.8 with p = 1).

    Both CDFs are step functions that only jump at the union of the atoms, so the integral is a
    finite sum of rectangles.
    """
    u_values, u_probs = as_distribution(u_values, u_probs)
    y_values, y_probs = as_distribution(y_values, y_probs)
    z = np.union1d(u_values, y_values)  # (M,) sorted breakpoints
    gap = np.abs(cdf(u_values, u_probs, z[:-1]) - cdf(y_values, y_probs, z[:-1]))  # (M - 1,)
    return float(np.sum(gap * np.diff(z)))


def wasserstein1_quantile_form(u_values, y_values, u_probs=None, y_probs=None) -> float:
    """W1(U, Y) = ∫_0^1 |F_U^{-1}(w) − F_Y^{-1}(w)| dw, exact on atoms (eq. 4.8 of the thesis, p = 1).

    Equal to :func:`wasserstein1`; kept separately because the quantile form is the one the quantile
    projection minimises. Both quantile functions are constant between the union of the cumulative
    probabilities, so each piece is evaluated at its midpoint.
    """
    u_values, u_probs = as_distribution(u_values, u_probs)
    y_values, y_probs = as_distribution(y_values, y_probs)
    w = np.union1d(np.cumsum(u_probs), np.cumsum(y_probs))
    w = np.union1d(np.clip(w, 0.0, 1.0), [0.0, 1.0])  # (M,) breakpoints in [0, 1]
    mid = 0.5 * (w[:-1] + w[1:])  # (M - 1,)
    gap = np.abs(
        quantile_function(u_values, u_probs, mid) - quantile_function(y_values, y_probs, mid)
    )
    return float(np.sum(gap * np.diff(w)))


# --------------------------------------------------------------------------------------------------
# Quantile projection (eqs. 4.14–4.16)
# --------------------------------------------------------------------------------------------------


def quantile_midpoints(n_quantiles: int) -> np.ndarray:
    """τ̂_i = (τ_{i-1} + τ_i)/2 = (2i − 1)/(2N), i = 1..N (eq. 4.16; Dabney et al. 2018b, Lemma 2)."""
    if int(n_quantiles) != n_quantiles or n_quantiles < 1:
        raise ValueError(f"n_quantiles must be a positive integer, got {n_quantiles!r}")
    n = int(n_quantiles)
    return (2.0 * np.arange(1, n + 1) - 1.0) / (2.0 * n)


def quantile_projection(values, probs, n_quantiles: int) -> np.ndarray:
    """Π_W1 Z: the atoms θ_i = F^{-1}(τ̂_i) of the W1-closest uniform N-atom distribution (eq. 4.15).

    By Lemma 2 of Dabney et al. (2018b), evaluating the quantile function at the midpoints of the N
    equal probability bins minimises eq. 4.16 over all choices of N atoms.
    """
    return quantile_function(values, probs, quantile_midpoints(n_quantiles))


def w1_to_atoms(values, probs, theta) -> float:
    """W1 between a distribution and the uniform mixture of Diracs at ``theta`` (eq. 4.16)."""
    return wasserstein1(values, theta, probs, None)


# --------------------------------------------------------------------------------------------------
# Quantile regression losses (eq. 4.17; Dabney et al. 2018b, eq. 10)
# --------------------------------------------------------------------------------------------------


def pinball_loss(u: Array, taus: Array) -> Array:
    """ρ_τ(u) = u·(τ − 1{u<0}), elementwise with broadcasting (eq. 4.17 of the thesis).

    ``u`` is the error "target − estimate"; the loss weighs under-estimates (u > 0) by τ and
    over-estimates by 1 − τ. For TD errors of shape (B, N, N') pass ``taus`` of shape (B, N, 1).
    """
    u, taus = _as_pair(u, taus)
    below = (u < 0).to(u.dtype) if isinstance(u, torch.Tensor) else (u < 0).astype(float)
    return u * (taus - below)


@speed.optimised
def huber(u: Array, kappa: float = 1.0) -> Array:
    """Huber_κ(u) = u²/2 if |u| ≤ κ else κ(|u| − κ/2) (Dabney et al. 2018b, eq. 9); needs κ > 0."""
    kappa = _check_kappa(kappa)
    if kappa == 0:
        raise ValueError("the Huber loss needs kappa > 0; use abs(u) for the kappa -> 0 limit")
    abs_u = abs(u)
    where = torch.where if isinstance(u, torch.Tensor) else np.where
    return where(abs_u <= kappa, 0.5 * u * u, kappa * (abs_u - 0.5 * kappa))


def quantile_huber_loss(u: Array, taus: Array, kappa: float = 1.0) -> Array:
    """ρ^κ_τ(u) = |τ − 1{u<0}|·Huber_κ(u)/κ, elementwise (Dabney et al. 2018b, eq. 10).

    The division by κ (as in the QR-DQN paper) makes the loss tend to the pinball loss
    |τ − 1{u<0}|·|u| as κ → 0, since Huber_κ(u)/κ = |u| − κ/2 outside [-κ, κ]. ``kappa=0`` means
    exactly the pinball loss. Inside |u| ≤ κ the loss is the asymmetric square |τ − 1{u<0}|·u²/(2κ),
    whose minimiser is an expectile rather than a quantile: κ should be small against the TD errors.
    """
    kappa = _check_kappa(kappa)
    u, taus = _as_pair(u, taus)
    if kappa == 0:
        return pinball_loss(u, taus)
    below = (u < 0).to(u.dtype) if isinstance(u, torch.Tensor) else (u < 0).astype(float)
    weight = abs(taus - below)
    return weight * huber(u, kappa) / kappa


def _check_td_shapes(pred: torch.Tensor, target: torch.Tensor, taus: torch.Tensor) -> None:
    """Raise ``ValueError`` unless pred (B, N), target (B, N') and taus (B, N) fit together."""
    if pred.dim() != 2 or target.dim() != 2:
        raise ValueError(
            f"pred and target must be 2-D (B, N) and (B, N'), got shapes {tuple(pred.shape)} "
            f"and {tuple(target.shape)}"
        )
    if pred.shape[0] != target.shape[0]:
        raise ValueError(
            f"pred and target must share the batch size, got {pred.shape[0]} and {target.shape[0]}"
        )
    if taus.shape != pred.shape:
        raise ValueError(
            f"taus must have the shape of pred {tuple(pred.shape)}, got {tuple(taus.shape)}"
        )


@speed.optimised
def quantile_td_loss(
    pred: torch.Tensor, target: torch.Tensor, taus: torch.Tensor, kappa: float = 1.0
) -> torch.Tensor:
    """Quantile-Huber TD loss Σ_i mean_j ρ^κ_{τ_i}(y_j − Z_i), averaged over the batch (thesis
    eq. 3.3 with the Huber variant of Dabney et al. 2018b, eq. 10). Eq. 3.3 divides the double sum
    by N, IQN (Dabney et al. 2018a) by N'; this follows IQN, and with N = N' the two agree.

    ``pred`` (B, N) are Z(x, a; τ_i) at the levels ``taus`` (B, N); ``target`` (B, N') are the
    samples r + γ(1 − done)·Z'(x', a'; τ'_j), detached here so no gradient reaches the target net.
    The pairwise errors are δ_ij = target_j − pred_i; ``kappa=0`` gives the pinball loss.
    """
    _check_td_shapes(pred, target, taus)
    u = target.detach().unsqueeze(1) - pred.unsqueeze(2)  # (B, N, N'): δ_ij = y_j − Z_i
    loss = quantile_huber_loss(u, taus.unsqueeze(2), kappa)  # (B, N, N')
    return loss.mean(dim=2).sum(dim=1).mean()
