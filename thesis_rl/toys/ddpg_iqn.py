"""Small, tested helpers behind the demos of chapter 03 (the algorithm: DDPG, IQN, risk, TD3).

Each helper feeds one demo of ``notebooks/03_ddpg_and_iqn.py`` and leans on the package's own pieces
(the DDACVaR losses, the TD3 smoothing, the OU noise, the exact Car references):

* a hand-made critic :class:`QuadraticCritic` whose action gradient is known in closed form, the
  deterministic policy gradient assembled from its two factors (thesis eq. 3.1), and a short actor
  ascent on it;
* Ornstein–Uhlenbeck paths over episodes and the closed-form spread of the process;
* the Car's two reference policies as torch modules, transitions gathered by a noisy behaviour
  policy, and the critic half of DDACVaR run as policy evaluation of a fixed policy (eqs. 3.2–3.3;
  :func:`thesis_rl.agents.critic_only.evaluate_policy_iqn`, which chapter 07's critic study runs too);
* sampled distorted expectations (eq. 3.12) and exact distorted expectations of given return laws;
* the probability that target policy smoothing (TD3) turns a given action into a speeding one.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence

import matplotlib.pyplot as plt
import numpy as np
import torch
from matplotlib.ticker import NullFormatter
from scipy.special import ndtr
from torch import nn

from ..agents.common import OUNoise, smoothed_target_action
from ..agents.critic_only import ConstantActor as ConstantActor
from ..agents.critic_only import collect_transitions as collect_transitions
from ..agents.critic_only import critic_quantiles as critic_quantiles
from ..agents.critic_only import evaluate_policy_iqn as evaluate_policy_iqn
from ..agents.critic_only import noisy_policy as noisy_policy
from ..agents.ddpg import q_actor_loss
from ..envs.car import CarParams, car_step
from ..plots import COLORS
from ..quantile import quantile_function, quantile_midpoints
from ..risk import as_distortion, distorted_expectation, distortion_weight, sample_taus

PolicyFn = Callable[[np.ndarray], np.ndarray]

# --------------------------------------------------------------------------------------------------
# The deterministic policy gradient on a hand-made critic (thesis eq. 3.1)
# --------------------------------------------------------------------------------------------------


class QuadraticCritic(nn.Module):
    """Q(x, a) = −½·c·(a − a*(x))² with a*(x) = gain·(v_limit − v): a critic with a known argmax.

    Its action gradient is ∇_a Q = −c·(a − a*(x)), so the deterministic policy gradient pushes
    μ(x) toward a*(x), "accelerate in proportion to the gap to the speed limit".
    """

    def __init__(self, gain: float = 0.5, v_limit: float = 1.0, curvature: float = 1.0):
        super().__init__()
        if curvature <= 0:
            raise ValueError(f"curvature must be > 0 for Q to have a maximum, got {curvature}")
        self.gain, self.v_limit, self.curvature = float(gain), float(v_limit), float(curvature)

    def best_action(self, obs: torch.Tensor) -> torch.Tensor:
        """a*(x) = gain·(v_limit − v) for obs (B, 2) → (B, 1)."""
        return self.gain * (self.v_limit - obs[:, 1:2])  # (B, 1)

    def action_gradient(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """The closed form ∇_a Q(x, a) = −c·(a − a*(x)), (B, 2), (B, 1) → (B, 1)."""
        return -self.curvature * (act - self.best_action(obs))  # (B, 1)

    def forward(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """(B, 2), (B, 1) → Q values (B,)."""
        gap = act - self.best_action(obs)  # (B, 1)
        return -0.5 * self.curvature * (gap**2).sum(dim=-1)  # (B,)


def dpg_gradient(actor: nn.Module, critic: nn.Module, obs: torch.Tensor) -> list[torch.Tensor]:
    """∇_θ J ≈ mean_x ∇_θ μ(x)·∇_a Q(x, a)|_{a=μ(x)}, assembled from its two factors (thesis eq. 3.1).

    First ∇_a Q at the actor's actions (the critic's parameters play no part), then the vector-Jacobian
    product with μ. One tensor per actor parameter; it equals minus the autograd gradient of
    :func:`thesis_rl.agents.ddpg.q_actor_loss`.
    """
    act = actor(obs)  # (B, act_dim)
    a = act.detach().requires_grad_(True)  # (B, act_dim), a leaf at a = μ(x)
    (dq_da,) = torch.autograd.grad(critic(obs, a).sum(), a)  # (B, act_dim)
    grads = torch.autograd.grad(act, list(actor.parameters()), grad_outputs=dq_da / len(obs))
    return [g.detach() for g in grads]


def train_actor_dpg(
    actor: nn.Module,
    critic: nn.Module,
    obs: torch.Tensor,
    probe_obs: torch.Tensor,
    n_steps: int,
    lr: float = 1e-3,
) -> dict[str, np.ndarray]:
    """Ascend Q(x, μ(x)) on a fixed set of states with Adam (the actor half of DDPG, thesis eq. 3.1).

    Returns ``probe_actions`` (n_steps + 1, P): μ at the probe states before every step and after the
    last, and ``objective`` (n_steps + 1,): mean_x Q(x, μ(x)) at the same moments.
    """
    if n_steps < 0:
        raise ValueError(f"n_steps must be ≥ 0, got {n_steps}")
    opt = torch.optim.Adam(actor.parameters(), lr=lr)
    probes, objective = [], []
    for step in range(n_steps + 1):
        with torch.no_grad():
            probes.append(actor(probe_obs)[:, 0].numpy().copy())  # (P,)
            objective.append(float(critic(obs, actor(obs)).mean()))
        if step == n_steps:
            break
        loss = q_actor_loss(actor, critic, obs)
        opt.zero_grad()
        loss.backward()
        opt.step()
    return {"probe_actions": np.stack(probes), "objective": np.array(objective)}


# --------------------------------------------------------------------------------------------------
# Ornstein–Uhlenbeck exploration noise
# --------------------------------------------------------------------------------------------------


def ou_marginal_std(theta: float, sigma: float, n_steps, dt: float = 1.0) -> np.ndarray:
    """Std of the discretised OU state after k steps from its mean: σ·√dt·√((1 − ρ^{2k})/(1 − ρ²)).

    With ρ = 1 − θ·dt the update x_k − μ = ρ(x_{k−1} − μ) + σ√dt·ε_k sums k independent terms
    (Uhlenbeck & Ornstein 1930, discretised as in :class:`thesis_rl.agents.OUNoise`); as k grows
    the std tends to σ·√(dt/(1 − ρ²)). ``n_steps`` may be an array of step counts.
    """
    if sigma < 0 or dt <= 0:
        raise ValueError(f"ou_marginal_std needs sigma ≥ 0 and dt > 0, got {sigma}, {dt}")
    k = np.asarray(n_steps, dtype=np.float64)
    rho2 = (1.0 - theta * dt) ** 2
    if not rho2 < 1.0:
        raise ValueError(
            f"the OU process is stationary only for 0 < theta·dt < 2, got {theta * dt}"
        )
    return sigma * np.sqrt(dt * (1.0 - rho2**k) / (1.0 - rho2))


def ou_episode_paths(
    episodes: Sequence[int],
    n_steps: int,
    n_paths: int = 1,
    theta: float = 0.15,
    sigma: float = 0.3,
    decay: float = 0.99,
    seed: int = 0,
) -> np.ndarray:
    """OU noise as an agent sees it: ``n_steps`` samples per episode, a reset (and decay) between.

    Runs every episode up to ``max(episodes)`` and keeps those listed; ``n_paths`` independent
    processes run side by side as the coordinates of one :class:`~thesis_rl.agents.OUNoise`.
    Returns (len(episodes), n_steps, n_paths).
    """
    keep = [int(e) for e in episodes]
    if not keep or min(keep) < 0:
        raise ValueError(f"episodes must be a non-empty list of indices ≥ 0, got {episodes!r}")
    if min(n_steps, n_paths) < 1:
        raise ValueError("n_steps and n_paths must be positive integers")
    noise = OUNoise(n_paths, theta=theta, sigma=sigma, decay=decay, seed=seed)
    out = np.zeros((len(keep), n_steps, n_paths))
    for episode in range(max(keep) + 1):
        path = np.stack([noise.sample() for _ in range(n_steps)])  # (n_steps, n_paths)
        for i, e in enumerate(keep):
            if e == episode:
                out[i] = path
        noise.reset()
    return out


# --------------------------------------------------------------------------------------------------
# Car policies as torch modules, behaviour data, and policy evaluation with the IQN critic
# --------------------------------------------------------------------------------------------------


class SafeActor(nn.Module):
    """μ(x) = clip((v_c − v)/dt, −1, 1): accelerate to the cruise speed v_c, then hold it.

    With ``cruise_speed=None`` v_c is the speed limit, and this is the Car's safe policy
    (:func:`thesis_rl.envs.car.safe_policy`) as a torch actor without parameters.
    """

    def __init__(self, params: CarParams, cruise_speed: float | None = None):
        super().__init__()
        self.cruise_speed = params.speed_limit if cruise_speed is None else float(cruise_speed)
        if not 0.0 < self.cruise_speed:
            raise ValueError(f"cruise_speed must be > 0, got {cruise_speed}")
        self.dt = params.dt

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """obs (B, 2) → actions (B, 1)."""
        return ((self.cruise_speed - obs[:, 1:2]) / self.dt).clamp(-1.0, 1.0)  # (B, 1)


def torch_policy_fn(actor: nn.Module) -> PolicyFn:
    """A torch actor as a numpy policy obs (n, 2) → act (n,), for the Car's rollouts."""

    def policy(obs: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            obs_t = torch.as_tensor(np.atleast_2d(np.asarray(obs, np.float32)))  # (n, 2)
            return actor(obs_t)[:, 0].double().numpy()  # (n,)

    return policy


# --------------------------------------------------------------------------------------------------
# Distorted expectations: exact and sampled (thesis eqs. 3.8–3.12)
# --------------------------------------------------------------------------------------------------


def sampled_distorted_expectation(
    values, probs, distortion, k: int, n_reps: int = 1, seed: int = 0
) -> np.ndarray:
    """mean_k F⁻¹(β(ũ_k)), ũ_k ~ U[0, 1]: the actor's K-sample estimate (thesis eq. 3.12), repeated.

    ``values``/``probs`` define the return law, ``F⁻¹`` is its exact quantile function, ``β`` the
    distortion's level map (for CVaR_α the levels are uniform on [0, α]). Returns (n_reps,).
    Unbiased for the distorted expectation; its spread falls like 1/√k.
    """
    if k < 1 or n_reps < 1:
        raise ValueError(f"k and n_reps must be positive integers, got {k}, {n_reps}")
    levels = sample_taus(distortion, (n_reps, k), np.random.default_rng(seed))  # (n_reps, k)
    z = quantile_function(values, probs, levels.ravel()).reshape(n_reps, k)  # (n_reps, k)
    return z.mean(axis=1)  # (n_reps,)


def distortion_table(
    laws: Mapping[str, tuple[np.ndarray, np.ndarray]], distortions: Sequence
) -> dict[str, dict[str, float]]:
    """Exact distorted expectation of every named return law under every distortion (eq. 3.8).

    ``laws`` maps a name to (values, probs); the answer maps each distortion's label to
    {name: value}, computed by :func:`thesis_rl.risk.distorted_expectation`.
    """
    table: dict[str, dict[str, float]] = {}
    for d in distortions:
        d = as_distortion(d)
        table[d.label] = {
            name: float(distorted_expectation(values, d, weights=probs))
            for name, (values, probs) in laws.items()
        }
    return table


# --------------------------------------------------------------------------------------------------
# Target policy smoothing at the speed limit (TD3)
# --------------------------------------------------------------------------------------------------


def smoothing_speeding_probability(
    act: float, v: float, params: CarParams, noise_std: float = 0.2, noise_clip: float = 0.5
) -> float:
    """P(v + a'·dt > v_limit + tol) for a' = clip(a + clip(ε, −c, c), −1, 1), ε ~ N(0, σ²), exactly.

    The chance that TD3's smoothed target action (Fujimoto et al. 2018, eq. 14) turns the action
    ``act`` at speed ``v`` into a speeding transition of the Car.
    """
    if noise_std < 0 or noise_clip < 0:
        raise ValueError(f"noise_std and noise_clip must be ≥ 0, got {noise_std}, {noise_clip}")
    threshold = (params.speed_limit + params.tol - v) / params.dt  # a' must exceed this
    if threshold >= 1.0:
        return 0.0
    if threshold < -1.0:
        return 1.0
    gap = threshold - act  # the clipped noise must exceed this
    if gap >= noise_clip:
        return 0.0
    if gap < -noise_clip:
        return 1.0
    if noise_std == 0:
        return float(gap < 0)
    return float(1.0 - ndtr(gap / noise_std))


@torch.no_grad()
def smoothing_speeding_fraction(
    actor: nn.Module,
    obs: np.ndarray,
    params: CarParams,
    noise_std: float = 0.2,
    noise_clip: float = 0.5,
    n_draws: int = 10_000,
    seed: int = 0,
) -> np.ndarray:
    """Fraction of ``n_draws`` smoothed target actions a' = clip(μ(x) + clip(ε), −1, 1) that speed.

    Uses :func:`thesis_rl.agents.common.smoothed_target_action` itself, at each state of ``obs``
    (S, 2) → (S,).
    """
    obs = np.atleast_2d(np.asarray(obs, dtype=np.float64))  # (S, 2)
    gen = torch.Generator().manual_seed(seed)
    out = np.zeros(len(obs))
    for i, (x, v) in enumerate(obs):
        rep = torch.tensor([[x, v]], dtype=torch.float64).expand(n_draws, 2)  # (n_draws, 2)
        act = smoothed_target_action(actor, rep, noise_std, noise_clip, gen)  # (n_draws, 1)
        _, next_v = car_step(x, v, act[:, 0].numpy(), params.dt)  # (n_draws,)
        out[i] = np.mean(next_v > params.speed_limit + params.tol)
    return out


# --- chapter 03's figures (one function each; only plots.save_figure writes files) ----------------


def plot_dpg_quadratic_critic(
    v_grid: np.ndarray,
    mu_before: np.ndarray,
    mu_after: np.ndarray,
    grad_before: np.ndarray,
    critic: QuadraticCritic,
    probe_obs: torch.Tensor,
    run: Mapping[str, np.ndarray],
):
    """Figure ``dpg-quadratic-critic``: the quadratic critic over (v, a) at x = 1 with its argmax,
    the actor before and after ``len(run["objective"]) - 1`` DPG steps (arrows: ∇_a Q at μ(x)), and
    the actions at three probe states converging to their argmax."""
    n_steps = len(run["probe_actions"]) - 1
    v_grid = np.asarray(v_grid)
    fig, (ax_q, ax_p) = plt.subplots(1, 2, figsize=(8.4, 3.3))
    a_grid = np.linspace(-1, 1, 101)
    vv, aa = np.meshgrid(v_grid, a_grid)
    q_map = -0.5 * (aa - 0.5 * (1 - vv)) ** 2
    mesh = ax_q.pcolormesh(vv, aa, q_map, cmap="Greys_r", shading="auto", vmin=-1.5, vmax=0)
    fig.colorbar(mesh, ax=ax_q, label="$Q(x, a)$")
    ax_q.plot(v_grid, 0.5 * (1 - v_grid), color=COLORS["exact"], ls="--", label="argmax $a^*(x)$")
    ax_q.plot(v_grid, mu_before, color=COLORS["cvar"], label=r"$\mu(x)$ at the start")
    ax_q.plot(v_grid, mu_after, color=COLORS["learned"], label=rf"$\mu(x)$ after {n_steps} steps")
    idx = np.arange(0, v_grid.size, 10)
    ax_q.quiver(
        v_grid[idx], mu_before[idx], np.zeros(idx.size), grad_before[idx],
        color=COLORS["cvar"], angles="xy", scale_units="xy", scale=2.0, width=0.006,
    )  # fmt: skip
    ax_q.set(
        xlabel="speed $v$ (at $x = 1$)",
        ylabel="action $a$",
        title=r"arrows: $\nabla_a Q$ at $\mu(x)$",
    )
    ax_q.legend(loc="lower left", fontsize=7)
    steps = np.arange(n_steps + 1)
    best_probe = critic.best_action(probe_obs)[:, 0].numpy()
    for j in range(len(probe_obs)):
        (line,) = ax_p.plot(steps, run["probe_actions"][:, j], label=f"$v = {probe_obs[j, 1]:.1f}$")
        ax_p.axhline(best_probe[j], color=line.get_color(), ls="--", lw=0.8)
    ax_p.set(
        xlabel="actor steps (Adam)",
        ylabel=r"$\mu(x)$",
        title="eq. 3.1 pulls $\\mu$ to the argmax (dashed)",
    )
    ax_p.legend()
    fig.tight_layout()
    return fig


def plot_ou_noise(
    paths: np.ndarray, episodes: Sequence[int], closed_form: Mapping[int, np.ndarray]
):
    """Figure ``ou-noise``: two OU paths per episode of ``episodes`` and the spread over all paths
    ``paths`` (E, steps, n_paths) against the closed form (dashed)."""
    k_steps = np.arange(1, paths.shape[1] + 1)
    spread = paths.std(axis=2)  # (E, steps)
    fig, (ax_path, ax_std) = plt.subplots(1, 2, figsize=(8.0, 3.2), sharey=False)
    for i, e in enumerate(episodes):
        (line,) = ax_path.plot(k_steps, paths[i, :, 0], label=f"episode {e}")
        ax_path.plot(k_steps, paths[i, :, 1], color=line.get_color(), lw=0.8, alpha=0.6)
        ax_std.plot(k_steps, spread[i], color=line.get_color(), label=f"episode {e}, sampled")
        ax_std.plot(k_steps, closed_form[e], color=line.get_color(), ls="--", lw=1.0)
    ax_path.set(
        xlabel="step in the episode", ylabel=r"noise $\epsilon_t$", title="two paths per episode"
    )
    ax_path.legend()
    ax_std.set(
        xlabel="step in the episode",
        ylabel=r"std of $\epsilon_t$",
        title=rf"spread over {paths.shape[2]} paths (dashed: closed form)",
    )
    ax_std.legend()
    fig.tight_layout()
    return fig


def plot_iqn_car_quantiles(
    levels: np.ndarray, curves: Mapping[str, tuple[np.ndarray, np.ndarray]], alpha: float
):
    """Figure ``iqn-car-quantiles``: per policy, the IQN critic's quantile function at the start
    state against the exact one, ``curves[name] = (learned, exact)``; the lowest ``alpha`` shaded."""
    fig, axes = plt.subplots(1, len(curves), figsize=(11.0, 3.3), sharey=True)
    for ax, (name, (learned, exact)) in zip(axes, curves.items(), strict=True):
        ax.plot(levels, exact, color=COLORS["exact"], label=r"exact $F^{-1}_{Z^\mu(x_0)}$")
        ax.plot(
            levels, learned, color=COLORS["learned"], ls="--", label=r"IQN $Z(x_0, \mu(x_0); \tau)$"
        )
        ax.axvspan(0, alpha, color="0.92", zorder=0)
        ax.set(xlabel=r"level $\tau$", title=name, ylim=(-120, 140))
    axes[0].set_ylabel("return")
    axes[0].legend(loc="upper left")
    axes[0].text(0.05, -110, "shaded: the lowest 10%", fontsize=7)
    fig.tight_layout()
    return fig


def plot_actor_tau_samples(pooled: Mapping[str, np.ndarray], distortions: Sequence):
    """Figure ``actor-tau-samples``: the pooled actor levels of each distortion as a histogram,
    beside the distortion's density g'(u)."""
    fig, axes = plt.subplots(1, len(distortions), figsize=(11.0, 2.6), sharex=True)
    u_grid = quantile_midpoints(400)
    bins = np.linspace(0, 1, 41)
    for ax, d in zip(axes, distortions, strict=True):
        ax.hist(pooled[d.label], bins=bins, density=True, color="0.8", label="actor levels")
        weight = distortion_weight(d, u_grid)
        ax.plot(u_grid, weight, color=COLORS["cvar"], lw=1.2, label="density $g'(u)$")
        ax.set(
            title=d.label,
            xlabel=r"level $\tau$",
            ylim=(0, min(12.0, 1.15 * max(weight.max(), 1.0))),
        )
    axes[0].set_ylabel("density")
    axes[1].legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    return fig


def plot_risk_estimate_samples(
    estimates: np.ndarray,
    exact_cvar: float,
    ks: np.ndarray,
    spread: Mapping[str, np.ndarray],
    cvar_label: str,
):
    """Figure ``risk-estimate-samples``: the K = 8 estimates of full throttle's CVaR_0.1 (eq. 3.12)
    against the exact value and the safe policy's 20, and each distortion's spread against K."""
    fig, (ax_h, ax_s) = plt.subplots(1, 2, figsize=(8.4, 3.2))
    edges = -10.0 + 2.5 * (np.arange(-21, 14) - 0.5)  # K = 8 averages of atoms 20 apart
    ax_h.hist(
        estimates, bins=edges, density=True, color="0.75",
        label=f"K = 8 estimates ({len(estimates)})",
    )  # fmt: skip
    ax_h.axvline(exact_cvar, color=COLORS["cvar"], label=f"exact CVaR$_{{0.1}}$ = {exact_cvar:.1f}")
    ax_h.axvline(20.0, color=COLORS["mean"], ls="--", label="safe policy: 20")
    ax_h.set(xlabel="estimate (eq. 3.12)", ylabel="density", title="full throttle, CVaR$_{0.1}$")
    ax_h.legend(loc="upper left", fontsize=7)
    for label, s in spread.items():
        if s.max() > 0:
            ax_s.plot(ks, s, "o-", ms=3, label=label)
    ax_s.plot(
        ks, spread[cvar_label][0] / np.sqrt(ks), color="0.5", ls=":", label=r"$\propto 1/\sqrt{K}$"
    )
    ax_s.set(
        xscale="log",
        yscale="log",
        xlabel="levels per state $K$",
        ylabel="std of the estimate",
        title="spread of the sampled objective",
    )
    ax_s.set_yticks([2, 5, 10, 20], labels=["2", "5", "10", "20"])
    ax_s.yaxis.set_minor_formatter(NullFormatter())
    ax_s.legend(fontsize=7)
    fig.tight_layout()
    return fig
