"""Chapter 02's worked examples: a chain MDP solved exactly, quantile-regression TD on it, and an IQN
fitted to samples of a known mixture.

They exercise the formulas of :mod:`thesis_rl.quantile` (thesis chapter 4) on problems small enough
to solve exactly, in the order the chapter uses them:

- a finite MDP under a fixed policy (a Markov reward process) with stochastic rewards, its exact
  return distribution by enumeration and one application of the distributional Bellman operator
  T^π (eqs. 4.4–4.7);
- the projected operator Π_W1 T^π iterated to its fixed point, and stochastic quantile-regression
  TD (eqs. 4.19–4.21; Dabney et al. 2018b);
- a Gaussian mixture with an exact CDF and quantile function, and an IQN quantile function
  (Dabney et al. 2018a) fitted to its samples by quantile regression;
- one plotting function per figure of the chapter (W1, the projection, the losses, QR-TD, the IQN
  fit); each returns a matplotlib Figure and writes nothing.

Distributions are ``(values, probs)`` pairs of 1-D numpy arrays, as in :mod:`thesis_rl.quantile`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import matplotlib.pyplot as plt
import numpy as np
import torch
from scipy.special import ndtr
from torch import nn

from ..nets import IQNHead
from ..plots import COLORS
from ..quantile import (
    _check_kappa,
    _check_levels,
    as_distribution,
    cdf,
    merge_atoms,
    pinball_loss,
    quantile_function,
    quantile_huber_loss,
    quantile_midpoints,
    quantile_projection,
    quantile_td_loss,
    w1_to_atoms,
    wasserstein1,
    wasserstein1_quantile_form,
)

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


@dataclass
class IQNFit:
    """What :func:`fit_iqn_to_samples` returns: the trained quantile function and its loss history."""

    model: torch.nn.Module
    """A :class:`LearnedFeatureIQN`: ``model(taus (B, N)) → Z(τ) (B, N)``."""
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


def gaussian_mixture_pdf(z, weights, means, stds) -> np.ndarray:
    """f(z) = Σ_k w_k φ((z − μ_k)/σ_k)/σ_k of a 1-D Gaussian mixture."""
    weights, means, stds = _check_mixture(weights, means, stds)
    z = np.asarray(z, dtype=float)
    u = (z[..., None] - means) / stds
    return np.sum(weights / (stds * np.sqrt(2 * np.pi)) * np.exp(-0.5 * u**2), axis=-1)


def w1_of_shifted_levels(atoms: np.ndarray, n: int, offsets: Sequence[float]) -> list[float]:
    """W1 between the equally weighted ``atoms`` and their N-atom approximations at the shifted
    levels τ_i = (i − 1 + s)/N, one per offset s (s = ½: the midpoints, the quantile projection)."""
    return [
        w1_to_atoms(atoms, None, quantile_function(atoms, None, (np.arange(n) + s) / n))
        for s in offsets
    ]


# --------------------------------------------------------------------------------------------------
# Figures (one function each; only plots.save_figure writes files)
# --------------------------------------------------------------------------------------------------


def plot_wasserstein_area(
    u_vals, u_probs, y_vals, y_probs, z_range: tuple[float, float] = (-0.5, 4.5)
) -> plt.Figure:
    """W1 of two atom distributions U and Y as the area between their CDFs and as the area between
    their quantile functions (eq. 4.8)."""
    w1_cdf = wasserstein1(u_vals, y_vals, u_probs, y_probs)
    w1_qf = wasserstein1_quantile_form(u_vals, y_vals, u_probs, y_probs)
    z_grid = np.linspace(*z_range, 2001)
    w_grid = np.linspace(0.0, 1.0, 2001)[1:]
    fig, (ax_c, ax_q) = plt.subplots(1, 2, figsize=(8.0, 3.2))
    f_u, f_y = cdf(u_vals, u_probs, z_grid), cdf(y_vals, y_probs, z_grid)
    ax_c.fill_between(z_grid, f_u, f_y, step="post", color="0.8",
                      label=f"area = $W_1$ = {w1_cdf:.2f}")  # fmt: skip
    ax_c.step(z_grid, f_u, where="post", color=COLORS["mean"], label="$F_U$")
    ax_c.step(z_grid, f_y, where="post", color=COLORS["cvar"], label="$F_Y$")
    ax_c.set(xlabel="return $z$", ylabel="CDF", title="between the CDFs")
    ax_c.legend(loc="upper left")
    qf_u = quantile_function(u_vals, u_probs, w_grid)
    qf_y = quantile_function(y_vals, y_probs, w_grid)
    ax_q.fill_between(w_grid, qf_u, qf_y, step="post", color="0.8", label=f"area = {w1_qf:.2f}")
    ax_q.step(w_grid, qf_u, where="post", color=COLORS["mean"], label="$F_U^{-1}$")
    ax_q.step(w_grid, qf_y, where="post", color=COLORS["cvar"], label="$F_Y^{-1}$")
    ax_q.set(
        xlabel="level $w$", ylabel="quantile", title="between the quantile functions (eq. 4.8)"
    )
    ax_q.legend(loc="upper left")
    fig.tight_layout()
    return fig


def plot_quantile_projection(
    mixture: dict, theta: np.ndarray, offsets: np.ndarray, w1_by_offset: dict[int, Sequence[float]]
) -> plt.Figure:
    """Left: the CDF of a Gaussian ``mixture`` (keywords weights, means, stds) and its quantile
    projection ``theta`` onto N atoms at the midpoint levels. Right: W1 of the N-atom approximation
    against the offset of its levels, one line per N (:func:`w1_of_shifted_levels`)."""
    n = len(theta)
    fig, (ax_p, ax_w) = plt.subplots(1, 2, figsize=(8.0, 3.2))
    z_grid = np.linspace(-4.0, 4.5, 801)
    ax_p.plot(z_grid, gaussian_mixture_cdf(z_grid, **mixture), color=COLORS["exact"],
              label="$F_Z$")  # fmt: skip
    edges = np.concatenate([[z_grid[0]], theta, [z_grid[-1]]])
    ax_p.stairs(np.arange(n + 1) / n, edges, color=COLORS["learned"], lw=1.8, baseline=None,
                label=rf"$\Pi_{{W_1}}Z$, $N={n}$")  # fmt: skip
    for tau_hat, theta_i in zip(quantile_midpoints(n), theta, strict=True):
        ax_p.plot([z_grid[0], theta_i], [tau_hat, tau_hat], ls=":", color="0.5", lw=0.8)
        ax_p.plot(theta_i, tau_hat, "o", color=COLORS["learned"], ms=4)
    ax_p.set(xlabel="return $z$", ylabel="CDF",
             title=r"atoms at $F^{-1}(\hat\tau_i)$ (dotted: $\hat\tau_i$)")  # fmt: skip
    ax_p.legend(loc="center right")
    for n_atoms, w1s in w1_by_offset.items():
        ax_w.plot(offsets, w1s, label=f"$N={n_atoms}$")
    ax_w.axvline(0.5, color="0.5", ls="--", lw=0.8)
    ax_w.set(xlabel=r"offset $s$ of the levels $\tau_i = (i-1+s)/N$",
             ylabel="$W_1(Z, Z_\\theta)$", title="midpoints ($s = 1/2$) minimise $W_1$")  # fmt: skip
    ax_w.legend()
    fig.tight_layout()
    return fig


def plot_quantile_losses(
    taus: Sequence[float] = (0.25, 0.5, 0.75, 0.9), kappa: float = 0.5
) -> plt.Figure:
    """The pinball loss ρ_τ (eq. 4.17) and its Huber variant ρ^κ_τ (Dabney et al. 2018b, eq. 10)
    for a few levels τ, the pinball loss dotted beside the Huber one."""
    u_grid = np.linspace(-1.0, 1.0, 401)
    fig, (ax_l, ax_h) = plt.subplots(1, 2, figsize=(8.0, 3.2), sharey=True)
    for tau in taus:
        (line,) = ax_l.plot(u_grid, pinball_loss(u_grid, tau), label=rf"$\tau = {tau}$")
        ax_h.plot(u_grid, quantile_huber_loss(u_grid, tau, kappa), color=line.get_color(),
                  label=rf"$\tau = {tau}$")  # fmt: skip
        ax_h.plot(u_grid, pinball_loss(u_grid, tau), color=line.get_color(), ls=":", lw=0.9)
    ax_h.axvspan(-kappa, kappa, color="0.9", zorder=0)
    ax_h.text(0.0, 0.75, "dotted: $\\rho_\\tau$", ha="center", fontsize=8)
    ax_l.set(xlabel="$u$", ylabel="loss", title=r"quantile loss $\rho_\tau(u)$ (eq. 4.17)")
    ax_h.set(xlabel="$u$", title=rf"quantile Huber $\rho^\kappa_\tau(u)$, $\kappa = {kappa}$")
    ax_l.legend()
    ax_h.text(0.0, 0.85, r"$|u| \leq \kappa$", ha="center", fontsize=8)
    fig.tight_layout()
    return fig


def plot_qrtd_chain(
    exact: Sequence[Distribution], theta_star: np.ndarray, theta_qrtd: np.ndarray, states
) -> plt.Figure:
    """Per state of ``states`` (four): the exact quantile function of the return, its quantile
    projection, the fixed point of Π_W1 T^π and the atoms learned by QR-TD, at the midpoints."""
    n = theta_star.shape[1]
    hat_taus = quantile_midpoints(n)
    fig, axes = plt.subplots(2, 2, figsize=(8.0, 5.6), sharex=True)
    for ax, x in zip(axes.ravel(), states, strict=True):
        vals, probs = exact[x]
        ax.stairs(vals, np.concatenate([[0.0], np.cumsum(probs)]), color=COLORS["exact"], lw=1.2,
                  baseline=None, label=r"exact $F^{-1}_{Z(x)}$")  # fmt: skip
        ax.plot(hat_taus, quantile_projection(vals, probs, n), "s", mfc="none",
                color=COLORS["exact"], ms=7, label=r"projection $\Pi_{W_1}Z$")  # fmt: skip
        ax.plot(hat_taus, theta_star[x], "x", color=COLORS["cvar"], ms=7,
                label=r"fixed point of $\Pi_{W_1}\mathcal{T}^\pi$")  # fmt: skip
        ax.plot(hat_taus, theta_qrtd[x], "o", color=COLORS["learned"], ms=4, label="QRTD")
        ax.set_title(f"state {x}")
    for ax in axes[1]:
        ax.set_xlabel(r"level $\tau$")
    for ax in axes[:, 0]:
        ax.set_ylabel("return")
    axes[1, 1].legend(loc="lower right", fontsize=7)
    fig.tight_layout()
    return fig


def plot_qrtd_w1(result: QRTDResult, w1_fixed: Sequence[float], states) -> plt.Figure:
    """QR-TD's W1 error per state over the episodes (log scale), with the W1 of the fixed point of
    Π_W1 T^π dashed (``w1_fixed[i]`` belongs to ``states[i]``)."""
    fig, ax = plt.subplots()
    for x, floor in zip(states, w1_fixed, strict=True):
        (line,) = ax.plot(result.episodes, result.w1[:, x], label=f"state {x}")
        ax.axhline(floor, color=line.get_color(), ls="--", lw=0.8)
    ax.set_yscale("log")
    ax.set(xlabel="episodes", ylabel=r"$W_1(Z_\theta(x), Z^\pi(x))$",
           title="QRTD against the exact return (dashed: fixed point)")  # fmt: skip
    ax.legend()
    return fig


def plot_iqn_fit(
    levels: np.ndarray, fitted: np.ndarray, samples: np.ndarray, mixture: dict
) -> plt.Figure:
    """An IQN quantile function ``fitted`` at ``levels`` beside the exact one of the Gaussian
    ``mixture``, and the same as densities beside the training ``samples``."""
    exact_q = gaussian_mixture_quantile(levels, **mixture)
    fig, (ax_q, ax_h) = plt.subplots(1, 2, figsize=(8.0, 3.2))
    ax_q.plot(levels, exact_q, color=COLORS["exact"], label="exact $F^{-1}$")
    ax_q.plot(levels, fitted, color=COLORS["learned"], ls="--", label=r"IQN $Z(\tau)$")
    ax_q.set(xlabel=r"level $\tau$", ylabel="value", title="quantile function")
    ax_q.legend(loc="upper left")
    bins = np.linspace(-4.0, 4.5, 60)
    z_grid = np.linspace(-4.0, 4.5, 400)
    ax_h.hist(samples, bins=bins, density=True, color="0.8", label="training samples")
    ax_h.hist(fitted, bins=bins, density=True, histtype="step", color=COLORS["learned"], lw=1.5,
              label=r"IQN at $\tau$ on a grid")  # fmt: skip
    ax_h.plot(z_grid, gaussian_mixture_pdf(z_grid, **mixture), color=COLORS["exact"], lw=1.0,
              label="exact density")  # fmt: skip
    ax_h.set(xlabel="value", ylabel="density", title="the same, as densities")
    ax_h.legend(loc="upper left")
    fig.tight_layout()
    return fig
