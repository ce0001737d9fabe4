"""Quantile losses, the Wasserstein-1 metric, the quantile projection and quantile-regression TD.

Chapter 4 of the thesis in code, in the order the chapter introduces it:

- the return distribution of a small finite MDP under a fixed policy, computed exactly by enumeration,
  and one application of the distributional Bellman operator T^π (eqs. 4.4–4.7);
- the Wasserstein-1 metric between 1-D distributions given as weighted atoms, both as the area between
  the CDFs and as the L1 distance between quantile functions (eq. 4.8), exact on atoms;
- the quantile midpoints τ̂_i = (2i − 1)/(2N) and the quantile projection Π_W1 (eqs. 4.14–4.16);
- the pinball loss ρ_τ (eq. 4.17), its Huber variant (Dabney et al. 2018b, eq. 10) and the reduction
  used by the IQN critics (Dabney et al. 2018a);
- the projected operator Π_W1 T^π iterated to its fixed point, and stochastic quantile-regression TD
  (eqs. 4.19–4.21), on a chain MDP with stochastic rewards;
- fitting an IQN quantile function to samples of a known distribution by quantile regression.

Distributions are passed as ``(values, probs)`` pairs of 1-D numpy arrays; ``probs=None`` means
equally weighted samples. Losses accept torch tensors and numpy arrays alike.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from scipy.special import ndtr

from . import speed

#: Slack used when comparing a cumulative probability with a level, so that float round-off in a
#: cumulative sum (0.1 + 0.2 ≠ 0.3) does not move a quantile to the next atom.
PROB_ATOL = 1e-12

Array = np.ndarray | torch.Tensor


# --------------------------------------------------------------------------------------------------
# Input checks
# --------------------------------------------------------------------------------------------------


def _check_levels(taus: Array, name: str = "taus") -> None:
    """Raise ``ValueError`` unless every level lies in [0, 1]."""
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
    if not np.isfinite(kappa) or kappa < 0:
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


# --------------------------------------------------------------------------------------------------
# Finite MDPs under a fixed policy: exact return distribution and the distributional Bellman operator
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class FiniteMDP:
    """A finite MDP under a fixed policy π, i.e. a Markov reward process (thesis §4.1).

    Rewards are attached to transitions: on x → x' the reward is one of the atoms
    ``reward_values[x, x']`` with probabilities ``reward_probs[x, x']`` (K atoms, zero-padded).
    The return from a terminal state is 0, so its row of ``P`` is ignored.
    """

    P: np.ndarray
    """(S, S) transition matrix P[x, x'] under π; rows of non-terminal states sum to 1."""
    reward_values: np.ndarray
    """(S, S, K) reward atoms for each transition."""
    reward_probs: np.ndarray
    """(S, S, K) their probabilities; sum to 1 over K wherever P[x, x'] > 0."""
    terminal: np.ndarray
    """(S,) booleans marking terminal (absorbing, zero-return) states."""
    gamma: float = 1.0
    """Discount factor γ in [0, 1]."""

    def __post_init__(self):
        P = np.asarray(self.P, dtype=float)
        rv = np.asarray(self.reward_values, dtype=float)
        rp = np.asarray(self.reward_probs, dtype=float)
        term = np.asarray(self.terminal, dtype=bool)
        S = P.shape[0]
        if P.ndim != 2 or P.shape != (S, S):
            raise ValueError(f"P must be a square (S, S) matrix, got shape {P.shape}")
        if rv.ndim != 3 or rv.shape[:2] != (S, S) or rp.shape != rv.shape:
            raise ValueError(
                f"reward_values and reward_probs must both have shape (S, S, K) = ({S}, {S}, K), "
                f"got {rv.shape} and {rp.shape}"
            )
        if term.shape != (S,):
            raise ValueError(f"terminal must have shape ({S},), got {term.shape}")
        if not 0.0 <= self.gamma <= 1.0:
            raise ValueError(f"gamma must lie in [0, 1], got {self.gamma}")
        if np.any(P < 0) or np.any(rp < 0):
            raise ValueError("transition and reward probabilities must be non-negative")
        live = ~term
        row_sums = P[live].sum(axis=1)
        if not np.allclose(row_sums, 1.0, atol=1e-9):
            raise ValueError(
                f"rows of P for non-terminal states must sum to 1, got sums {row_sums.round(6)}"
            )
        used = (P > 0) & live[:, None]
        reward_sums = rp.sum(axis=2)[used]
        if not np.allclose(reward_sums, 1.0, atol=1e-9):
            raise ValueError("reward_probs must sum to 1 over K on every transition with P > 0")
        object.__setattr__(self, "P", P)
        object.__setattr__(self, "reward_values", rv)
        object.__setattr__(self, "reward_probs", rp)
        object.__setattr__(self, "terminal", term)

    @property
    def n_states(self) -> int:
        """Number of states S."""
        return self.P.shape[0]


def chain_mdp(
    n_states: int = 5,
    p_skip: float = 0.25,
    step_rewards: Sequence[float] = (0.0, 1.0),
    step_probs: Sequence[float] = (0.5, 0.5),
    final_rewards: Sequence[float] = (-6.0, 4.0),
    final_probs: Sequence[float] = (0.25, 0.75),
    gamma: float = 0.9,
) -> FiniteMDP:
    """A chain 0 → 1 → … → n_states-1 (terminal) with stochastic rewards.

    From state x the chain moves to x + 1, or skips to x + 2 with probability ``p_skip`` (capped at
    the terminal state). A transition into a non-terminal state pays a reward drawn from
    ``step_rewards``/``step_probs``; the transition into the terminal state pays one drawn from
    ``final_rewards``/``final_probs`` (by default a large win or a rarer, larger loss), so the return
    from the start is multi-modal. With ``p_skip=0`` and a single step reward the only randomness is
    the final reward.
    """
    if int(n_states) != n_states or n_states < 2:
        raise ValueError(
            f"n_states must be an integer >= 2 (last state is terminal), got {n_states}"
        )
    if not 0.0 <= p_skip <= 1.0:
        raise ValueError(f"p_skip must lie in [0, 1], got {p_skip}")
    step_v, step_p = as_distribution(step_rewards, step_probs)
    final_v, final_p = as_distribution(final_rewards, final_probs)
    S = int(n_states)
    K = max(step_v.size, final_v.size)
    P = np.zeros((S, S))
    rv = np.zeros((S, S, K))
    rp = np.zeros((S, S, K))
    last = S - 1
    for x in range(last):
        for nxt, p in ((min(x + 1, last), 1.0 - p_skip), (min(x + 2, last), p_skip)):
            P[x, nxt] += p
    for x in range(last):
        for nxt in range(S):
            v, p = (final_v, final_p) if nxt == last else (step_v, step_p)
            rv[x, nxt, : v.size] = v
            rp[x, nxt, : p.size] = p
    terminal = np.zeros(S, dtype=bool)
    terminal[last] = True
    return FiniteMDP(P, rv, rp, terminal, gamma)


Distribution = tuple[np.ndarray, np.ndarray]


def bellman_target(mdp: FiniteMDP, state: int, next_dists: Sequence[Distribution]) -> Distribution:
    """(T^π Z)(x) = R + γ Z(X'), X' ~ P(·|x), as merged atoms (eqs. 4.5–4.7 of the thesis).

    ``next_dists[x']`` is the distribution ``(values, probs)`` of Z(x'); terminal states count as a
    point mass at 0 whatever is passed for them.
    """
    if mdp.terminal[state]:
        return np.zeros(1), np.ones(1)
    if len(next_dists) != mdp.n_states:
        raise ValueError(f"next_dists needs one distribution per state ({mdp.n_states})")
    vals, probs = [], []
    for nxt in np.flatnonzero(mdp.P[state] > 0):
        z_vals, z_probs = (
            (np.zeros(1), np.ones(1)) if mdp.terminal[nxt] else as_distribution(*next_dists[nxt])
        )
        for r, pr in zip(mdp.reward_values[state, nxt], mdp.reward_probs[state, nxt], strict=True):
            if pr > 0:
                vals.append(r + mdp.gamma * z_vals)  # (K_z,)
                probs.append(mdp.P[state, nxt] * pr * z_probs)  # (K_z,)
    return merge_atoms(np.concatenate(vals), np.concatenate(probs))


def exact_return_distribution(mdp: FiniteMDP) -> list[Distribution]:
    """The return distribution Z^π(x) of every state by enumeration (eq. 4.4, Bellemare et al. 2017).

    Works for episodic MDPs whose transition graph has no cycle (like :func:`chain_mdp`): then the
    return takes finitely many values and dynamic programming from the terminal states is exact.
    """
    S = mdp.n_states
    dists: list[Distribution | None] = [None] * S
    state_of = [0] * S  # 0 unvisited, 1 on the current path, 2 done

    def visit(x: int) -> None:
        if state_of[x] == 2:
            return
        if state_of[x] == 1:
            raise ValueError(
                "the MDP has a cycle, so its return distribution has infinitely many atoms; "
                "exact enumeration needs an acyclic (episodic) MDP"
            )
        state_of[x] = 1
        if not mdp.terminal[x]:
            for nxt in np.flatnonzero(mdp.P[x] > 0):
                visit(int(nxt))
        placeholder = (np.zeros(1), np.ones(1))
        dists[x] = bellman_target(mdp, x, [d if d is not None else placeholder for d in dists])
        state_of[x] = 2

    for x in range(S):
        visit(x)
    return dists  # type: ignore[return-value]


def uniform_atoms(theta: np.ndarray) -> Distribution:
    """The quantile distribution (1/N)·Σ_i δ_{θ_i} of eq. 4.14 as ``(values, probs)``."""
    theta = np.asarray(theta, dtype=float).reshape(-1)
    return theta, np.full(theta.size, 1.0 / theta.size)


def projected_bellman_operator(mdp: FiniteMDP, theta: np.ndarray) -> np.ndarray:
    """One step of Π_W1 T^π on quantile atoms θ (S, N) → (S, N) (Dabney et al. 2018b, Prop. 2).

    Each state's target T^π Z_θ(x) is built exactly from the atoms of its successors, then projected
    back onto N atoms at the midpoint levels τ̂_i. Terminal rows are 0.
    """
    theta = np.asarray(theta, dtype=float)
    if theta.ndim != 2 or theta.shape[0] != mdp.n_states:
        raise ValueError(f"theta must have shape (S, N) with S = {mdp.n_states}, got {theta.shape}")
    n = theta.shape[1]
    dists = [uniform_atoms(row) for row in theta]
    new = np.zeros_like(theta)  # (S, N)
    for x in range(mdp.n_states):
        if not mdp.terminal[x]:
            new[x] = quantile_projection(*bellman_target(mdp, x, dists), n)
    return new


def projected_fixed_point(
    mdp: FiniteMDP, n_quantiles: int, tol: float = 1e-10, max_iter: int = 10_000
) -> tuple[np.ndarray, int]:
    """The fixed point θ* = Π_W1 T^π θ* (the limit of QR-TD), by iteration from zeros.

    Returns ``(theta (S, N), iterations)``. Π_W1 T^π is a γ-contraction in the maximal W∞ metric
    (Dabney et al. 2018b, Prop. 2); on an acyclic chain the fixed point is reached after one sweep per
    transition of the longest path, and one more sweep confirms it.
    """
    theta = np.zeros((mdp.n_states, int(n_quantiles)))  # (S, N)
    quantile_midpoints(n_quantiles)  # validates n_quantiles
    for it in range(1, max_iter + 1):
        new = projected_bellman_operator(mdp, theta)
        if np.max(np.abs(new - theta)) <= tol:
            return new, it
        theta = new
    raise RuntimeError(f"no convergence to tol={tol} in {max_iter} iterations; raise max_iter")


@dataclass
class QRTDResult:
    """What :func:`qr_td` returns: final atoms, when W1 was measured, and the W1 history."""

    theta: np.ndarray
    """(S, N) learned quantile atoms θ_i(x)."""
    episodes: np.ndarray
    """(E,) number of episodes completed at each evaluation (0 = before learning)."""
    w1: np.ndarray
    """(E, S) W1(Z_θ(x), Z^π(x)) per evaluation and state (0 for terminal states)."""


def sample_transition(mdp: FiniteMDP, state: int, rng: np.random.Generator) -> tuple[int, float]:
    """Draw x' ~ P(·|x) and r ~ R(x, x') with ``rng``; returns ``(next_state, reward)``."""
    nxt = int(rng.choice(mdp.n_states, p=mdp.P[state]))
    k = int(rng.choice(mdp.reward_probs.shape[2], p=mdp.reward_probs[state, nxt]))
    return nxt, float(mdp.reward_values[state, nxt, k])


def qr_td(
    mdp: FiniteMDP,
    n_quantiles: int,
    n_episodes: int,
    lr: float = 0.05,
    lr_end: float | None = None,
    seed: int = 0,
    start_state: int = 0,
    eval_every: int = 10,
    reference: Sequence[Distribution] | None = None,
    max_steps: int = 10_000,
) -> QRTDResult:
    """Stochastic quantile-regression TD on a finite MDP (eqs. 4.19–4.21 of the thesis).

    Episodes start in ``start_state``. At every visited non-terminal state x, with x' ~ P(·|x),
    r ~ R(x, x') and one target sample z' ~ Z_θ(x') (0 if x' is terminal), every atom moves by
    θ_i(x) ← θ_i(x) + lr·(τ̂_i − 1{u_i < 0}), u_i = r + γz' − θ_i(x). The step size decays
    geometrically from ``lr`` to ``lr_end`` over the episodes if ``lr_end`` is given. W1 to the exact
    return distribution (``reference``, by default :func:`exact_return_distribution`) is recorded
    every ``eval_every`` episodes.
    """
    if n_episodes < 0 or eval_every < 1:
        raise ValueError("n_episodes must be >= 0 and eval_every >= 1")
    if lr <= 0 or (lr_end is not None and lr_end <= 0):
        raise ValueError("learning rates must be positive")
    if not 0 <= start_state < mdp.n_states:
        raise ValueError(
            f"start_state must be a state index in [0, {mdp.n_states}), got {start_state}"
        )
    taus_hat = quantile_midpoints(n_quantiles)  # (N,)
    reference = exact_return_distribution(mdp) if reference is None else list(reference)
    rng = np.random.default_rng(seed)
    theta = np.zeros((mdp.n_states, int(n_quantiles)))  # (S, N)
    decay = 1.0 if lr_end is None or n_episodes == 0 else (lr_end / lr) ** (1.0 / n_episodes)

    def measure() -> np.ndarray:
        return np.array(
            [
                0.0 if mdp.terminal[x] else w1_to_atoms(*reference[x], theta[x])
                for x in range(mdp.n_states)
            ]
        )

    episodes, history = [0], [measure()]
    step_size = lr
    for ep in range(1, n_episodes + 1):
        x = start_state
        for _ in range(max_steps):
            if mdp.terminal[x]:
                break
            nxt, r = sample_transition(mdp, x, rng)
            z_next = 0.0 if mdp.terminal[nxt] else theta[nxt, rng.integers(n_quantiles)]
            u = r + mdp.gamma * z_next - theta[x]  # (N,)
            theta[x] += step_size * (taus_hat - (u < 0))
            x = nxt
        step_size *= decay
        if ep % eval_every == 0 or ep == n_episodes:
            episodes.append(ep)
            history.append(measure())
    return QRTDResult(theta=theta, episodes=np.array(episodes), w1=np.array(history))


# --------------------------------------------------------------------------------------------------
# A known continuous target for the IQN demo: a Gaussian mixture
# --------------------------------------------------------------------------------------------------


def _check_mixture(weights, means, stds) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    weights = np.asarray(weights, dtype=float)
    means = np.asarray(means, dtype=float)
    stds = np.asarray(stds, dtype=float)
    if not (weights.shape == means.shape == stds.shape) or weights.ndim != 1:
        raise ValueError("weights, means and stds must be 1-D arrays of one length")
    if np.any(stds <= 0):
        raise ValueError("mixture standard deviations must be positive")
    as_distribution(means, weights)  # checks the weights
    return weights, means, stds


def gaussian_mixture_cdf(z, weights, means, stds) -> np.ndarray:
    """F(z) = Σ_k w_k Φ((z − μ_k)/σ_k) of a 1-D Gaussian mixture."""
    weights, means, stds = _check_mixture(weights, means, stds)
    z = np.asarray(z, dtype=float)
    return np.sum(weights * ndtr((z[..., None] - means) / stds), axis=-1)


def gaussian_mixture_quantile(levels, weights, means, stds, iters: int = 200) -> np.ndarray:
    """F^{-1}(w) of a 1-D Gaussian mixture by bisection (monotone CDF; accurate to ~1e-12)."""
    weights, means, stds = _check_mixture(weights, means, stds)
    _check_levels(levels, "levels")
    levels = np.asarray(levels, dtype=float)
    lo = np.full(levels.shape, np.min(means - 40 * stds))
    hi = np.full(levels.shape, np.max(means + 40 * stds))
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        below = gaussian_mixture_cdf(mid, weights, means, stds) < levels
        lo = np.where(below, mid, lo)
        hi = np.where(below, hi, mid)
    return 0.5 * (lo + hi)


def sample_gaussian_mixture(n: int, weights, means, stds, seed: int = 0) -> np.ndarray:
    """``n`` seeded samples of a 1-D Gaussian mixture."""
    weights, means, stds = _check_mixture(weights, means, stds)
    rng = np.random.default_rng(seed)
    comp = rng.choice(weights.size, size=n, p=weights / weights.sum())
    return means[comp] + stds[comp] * rng.standard_normal(n)


# --------------------------------------------------------------------------------------------------
# IQN fitted to samples by quantile regression
# --------------------------------------------------------------------------------------------------


@dataclass
class IQNFit:
    """What :func:`fit_iqn_to_samples` returns: the trained quantile function and its loss history."""

    model: torch.nn.Module
    """A :class:`thesis_rl.nets.LearnedFeatureIQN`: ``model(taus (B, N)) → Z(τ) (B, N)``."""
    losses: np.ndarray
    """(n_steps,) training loss per step."""


def fit_iqn_to_samples(
    samples,
    n_steps: int = 2000,
    batch_size: int = 128,
    n_taus: int = 32,
    kappa: float = 0.0,
    lr: float = 3e-3,
    lr_decay: bool = True,
    seed: int = 0,
    feature_dim: int = 16,
    n_cos: int = 16,
    hidden: int = 32,
) -> IQNFit:
    """Fit an IQN quantile function τ ↦ Z(τ) to 1-D samples by quantile regression (Dabney 2018a).

    Each step draws ``batch_size`` samples y and, for each, ``n_taus`` levels τ ~ U[0, 1]; the loss is
    :func:`quantile_td_loss` with the samples as a one-column target (``kappa=0``: pinball loss,
    whose minimiser at each τ is the τ-quantile). Adam, seeded by ``torch.manual_seed(seed)``; with
    ``lr_decay`` the step size falls linearly to 0, which removes most of the end-of-run jitter that
    single-sample quantile gradients cause at a constant step size.
    """
    from .nets import LearnedFeatureIQN

    data = torch.as_tensor(np.asarray(samples, dtype=np.float32).reshape(-1))  # (M,)
    if data.numel() < 2:
        raise ValueError("fit_iqn_to_samples needs at least two samples")
    if n_steps < 0 or batch_size < 1 or n_taus < 1:
        raise ValueError("n_steps must be >= 0, batch_size and n_taus >= 1")
    _check_kappa(kappa)
    torch.manual_seed(seed)
    gen = torch.Generator().manual_seed(seed)
    model = LearnedFeatureIQN(feature_dim=feature_dim, n_cos=n_cos, hidden=hidden)
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    schedule = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda s: 1.0 - s / n_steps if lr_decay else 1.0
    )
    losses = np.zeros(n_steps)
    for step in range(n_steps):
        idx = torch.randint(data.numel(), (batch_size,), generator=gen)
        target = data[idx].unsqueeze(1)  # (B, 1)
        taus = torch.rand(batch_size, n_taus, generator=gen)  # (B, N)
        loss = quantile_td_loss(model(taus), target, taus, kappa)
        opt.zero_grad()
        loss.backward()
        opt.step()
        schedule.step()
        losses[step] = loss.item()
    return IQNFit(model=model, losses=losses)


def iqn_quantiles(model: torch.nn.Module, levels) -> np.ndarray:
    """Evaluate a fitted IQN quantile function at ``levels`` (1-D) without gradients."""
    _check_levels(levels, "levels")
    taus = torch.as_tensor(np.asarray(levels, dtype=np.float32)).reshape(1, -1)  # (1, L)
    with torch.no_grad():
        return model(taus).squeeze(0).numpy().astype(float)  # (L,)
