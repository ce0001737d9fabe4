"""Chapter 05's small example of extrapolation error: a one-state task with a continuous action.

The task: one state x = 0 that always returns to itself, actions a ∈ [−1, 1], reward
r(a) = 1 − 2a² + ε with ε ~ N(0, σ²) (its best action is 0), discount γ. A deterministic policy that
plays a has the exact value Q(a) = E[r(a)]/(1 − γ), so a critic's estimate can be checked against the
truth at every step of training.

The dataset only shows actions near ``behaviour_mean`` (a narrow Gaussian): a critic is fitted there
and only there. An off-policy actor-critic that climbs its critic walks off the data, where nothing
corrects the critic, and the TD target r + γ·Q(x', μ(x')) feeds the error of the unseen action back
into every value (Fujimoto et al. 2019, §3). A behaviour-constrained actor (the VAE's proposal plus a
bounded perturbation) keeps the target's action inside the data, and its estimate stays honest.
"""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
import torch

from ..plots import COLORS
from .datasets import OfflineDataset
from .loop import DatasetSampler


def bandit_reward(act: np.ndarray) -> np.ndarray:
    """The mean reward 1 − 2a² of the one-state task (its best action is a = 0)."""
    act = np.asarray(act, dtype=float)
    return 1.0 - 2.0 * act**2


def bandit_value(act: np.ndarray, gamma: float) -> np.ndarray:
    """The exact discounted value E[r(a)]/(1 − γ) of playing action a forever."""
    return bandit_reward(act) / (1.0 - gamma)


def bandit_dataset(
    n: int = 2000,
    behaviour_mean: float = -0.6,
    behaviour_std: float = 0.05,
    reward_noise: float = 0.1,
    seed: int = 0,
) -> OfflineDataset:
    """``n`` transitions of the one-state task under a narrow Gaussian behaviour policy."""
    rng = np.random.default_rng(seed)
    act = np.clip(rng.normal(behaviour_mean, behaviour_std, size=(n, 1)), -1.0, 1.0)  # (n, 1)
    rew = bandit_reward(act[:, 0]) + reward_noise * rng.standard_normal(n)  # (n,)
    zeros = np.zeros((n, 1), np.float32)
    return OfflineDataset(
        observations=zeros,
        actions=act.astype(np.float32),
        rewards=rew.astype(np.float32),
        next_observations=zeros.copy(),
        terminals=np.zeros(n, np.float32),
        episode_ids=np.zeros(n, np.int64),
        metadata={
            "name": "one-state task",
            "behaviour_mean": behaviour_mean,
            "behaviour_std": behaviour_std,
        },  # fmt: skip
    )


def extrapolation_study(
    agent,
    dataset: OfflineDataset,
    updates: int = 3000,
    log_every: int = 100,
    seed: int = 0,
) -> dict[str, np.ndarray]:
    """Train ``agent`` (O-DDACVaR or the plain offline baseline) on the one-state ``dataset`` and log,
    every ``log_every`` updates, the policy's action, the critic's estimate of its value (the mean of
    Z(0, π(0); τ) over τ) and the exact value of that action."""
    gamma = agent.config.gamma
    sampler = DatasetSampler(dataset, seed)
    obs = np.zeros((1, 1), np.float32)
    taus = (np.arange(32, dtype=np.float32) + 0.5) / 32
    rows: dict[str, list[float]] = {"update": [], "action": [], "estimate": [], "true": []}
    for step in range(1, updates + 1):
        agent.update(sampler.sample(agent.config.batch_size))
        if step % log_every == 0:
            with torch.no_grad():
                act = float(agent.act(obs)[0, 0])
                estimate = float(agent.quantiles(obs, taus).mean())
            rows["update"].append(step)
            rows["action"].append(act)
            rows["estimate"].append(estimate)
            rows["true"].append(float(bandit_value(act, gamma)))
    return {k: np.asarray(v) for k, v in rows.items()}


# --------------------------------------------------------------------------------------------------
# Figures (one function each; only plots.save_figure writes files)
# --------------------------------------------------------------------------------------------------


def plot_extrapolation_toy(
    studies: dict[str, list[dict[str, np.ndarray]]],
    gamma: float,
    behaviour_mean: float,
    behaviour_std: float,
    colors: dict[str, str],
) -> plt.Figure:
    """The one-state task: each agent's critic estimate (solid) and the exact value of its action
    (dashed) over training, one line per seed, and the actions it plays beside the data's band."""
    fig, (ax_v, ax_a) = plt.subplots(1, 2, figsize=(8.5, 3.4))
    for label, runs in studies.items():
        color = colors[label]
        for i, s in enumerate(runs):
            kw = {"label": f"{label}: critic's estimate"} if i == 0 else {}
            ax_v.plot(s["update"], s["estimate"], color=color, lw=1.4, **kw)
            kw = {"label": f"{label}: exact value of its action"} if i == 0 else {}
            ax_v.plot(s["update"], s["true"], color=color, lw=1.0, ls="--", **kw)
            ax_a.plot(s["update"], s["action"], color=color, lw=1.2,
                      label=label if i == 0 else None)  # fmt: skip
    best = float(bandit_value(0.0, gamma))
    ax_v.axhline(best, color=COLORS["exact"], lw=0.8, ls=":", label="best value (a = 0)")
    lo, hi = behaviour_mean - 2 * behaviour_std, behaviour_mean + 2 * behaviour_std
    ax_a.axhspan(lo, hi, color="0.85", label="data (mean ± 2 std)")
    ax_v.set(xlabel="gradient updates", ylabel="value of the policy", title="value")
    ax_a.set(xlabel="gradient updates", ylabel="action played", ylim=(-1.05, 1.05),
             title="action")  # fmt: skip
    ax_v.legend(fontsize=7, loc="best")
    ax_a.legend(fontsize=7, loc="best")
    fig.tight_layout()
    return fig


def plot_oddacvar_diagram() -> plt.Figure:
    """A block diagram of O-DDACVaR: what each network reads from the dataset and feeds the others."""
    fig, ax = plt.subplots(figsize=(7.5, 3.6))
    ax.set_axis_off()
    ax.set(xlim=(0, 10), ylim=(0, 5))
    boxes = {
        "data": (0.2, 2.0, "dataset\n(s, a, r, s')"),
        "vae": (3.0, 3.6, "VAE\nE(s, a) → z\nD(s, z) → â"),
        "actor": (6.0, 3.6, "perturbation actor\nπ(s) = â + λ·ξ(s, â)"),
        "critic": (3.0, 0.4, "IQN critic\nZ(s, a; τ)"),
        "target": (6.0, 0.4, "targets Z', π'\ny = r + γ Z'(s', π'(s', D(s')); τ')"),
    }
    for x, y, text in boxes.values():
        ax.add_patch(plt.Rectangle((x, y), 2.6 if x > 5 else 2.2, 1.1, fc="#f2f2f2", ec="0.3"))
        ax.text(x + (1.3 if x > 5 else 1.1), y + 0.55, text, ha="center", va="center", fontsize=7.5)

    def arrow(a, b, text="", dy=0.0):
        ax.annotate("", xy=b, xytext=a, arrowprops={"arrowstyle": "->", "color": "0.3"})
        if text:
            ax.text((a[0] + b[0]) / 2, (a[1] + b[1]) / 2 + dy, text, fontsize=7, ha="center",
                    color="0.25")  # fmt: skip

    arrow((2.4, 3.0), (3.0, 4.0))
    ax.text(1.2, 3.75, "(s, a): MSE + ½ KL", fontsize=7, ha="center", color="0.25")
    arrow((2.4, 2.4), (3.0, 1.0))
    ax.text(1.5, 1.35, "(s, a, r, s')", fontsize=7, ha="center", color="0.25")
    arrow((5.2, 4.15), (6.0, 4.15), "â", 0.12)
    arrow((7.0, 3.6), (5.2, 1.3))
    ax.text(6.55, 2.35, "ascend CVaR$_α$\nof Z(s, π(s))", fontsize=7, ha="left", color="0.25")
    arrow((6.0, 0.95), (5.2, 0.95), "TD target", 0.12)
    arrow((8.9, 3.6), (8.9, 1.5))
    ax.text(9.0, 2.5, "soft\nupdate", fontsize=7, ha="left", color="0.25")
    fig.tight_layout()
    return fig


def plot_vae_training(rows: list[dict]) -> plt.Figure:
    """The VAE's reconstruction error and KL term against its updates (minibatch values)."""
    fig, ax = plt.subplots()
    upd = [r["update"] for r in rows]
    ax.plot(upd, [r["vae_loss"] for r in rows], color=COLORS["exact"], lw=2.4, alpha=0.35,
            label="loss = MSE + ½ KL")  # fmt: skip
    ax.plot(upd, [r["recon_loss"] for r in rows], color=COLORS["mean"], lw=1.0,
            label="reconstruction (MSE)")  # fmt: skip
    ax.plot(upd, [r["kl"] for r in rows], color=COLORS["cvar"], label="KL(q(z|s,a) ‖ N(0, I))")
    ax.set(xlabel="VAE updates", ylabel="per coordinate", yscale="log")
    ax.legend()
    fig.tight_layout()
    return fig


def plot_decoded_actions(
    data_actions: np.ndarray, decoded: np.ndarray, mode: np.ndarray
) -> plt.Figure:
    """Per action coordinate: the dataset's actions, the VAE's samples D(s, z), z ~ N(0, I) clipped,
    and its mode D(s, 0), for the same states."""
    act_dim = data_actions.shape[1]
    cols = min(3, act_dim)
    rows = int(np.ceil(act_dim / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(8.5, 2.3 * rows), squeeze=False)
    bins = np.linspace(-1, 1, 41)
    for j, ax in enumerate(axes.flat):
        if j >= act_dim:
            ax.set_axis_off()
            continue
        ax.hist(data_actions[:, j], bins=bins, color="0.6", label="dataset a")
        ax.hist(decoded[:, j], bins=bins, histtype="step", color=COLORS["learned"], lw=1.4,
                label="D(s, z)")  # fmt: skip
        ax.hist(mode[:, j], bins=bins, histtype="step", color=COLORS["cvar"], lw=1.0,
                label="D(s, 0)")  # fmt: skip
        ax.set_title(f"action {j}", fontsize=9)
        ax.set_yticks([])
    axes.flat[0].legend(fontsize=7)
    fig.tight_layout()
    return fig


def plot_critic_estimates(
    groups: dict[str, list[list[dict]]], colors: dict[str, str]
) -> plt.Figure:
    """Per agent: the critic's estimate of the discounted return at the evaluation start states
    (solid) against the discounted return of those 200-step episodes (dashed), mean over seeds."""
    from ..stats import align_metric, mean_std_over_seeds

    fig, ax = plt.subplots()
    last = max(r["update"] for rows in groups.values() for run in rows for r in run)
    grid = np.linspace(0, last, 200)
    for label, runs in groups.items():
        for key, ls, what in (("critic_value", "-", "critic's estimate"),
                              ("discounted_return", "--", "discounted return obtained")):  # fmt: skip
            mean, std, _ = mean_std_over_seeds(align_metric(runs, key, grid, x="update"))
            ax.plot(grid, mean, color=colors[label], ls=ls, label=f"{label}: {what}")
            if ls == "-":
                ax.fill_between(grid, mean - std, mean + std, color=colors[label], alpha=0.15, lw=0)
    ax.set(xlabel="gradient updates", ylabel="value at the start states", yscale="symlog")
    ax.legend(fontsize=7)
    fig.tight_layout()
    return fig
