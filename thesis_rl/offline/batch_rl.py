"""Chapter 05's figures and tables: the O-DDACVaR diagram, the VAE's training and decoded actions,
and the critics' estimates against the returns obtained on HalfCheetah.

Each plotting function returns a matplotlib Figure and writes nothing. The chapter's one-state
example of extrapolation error is a worked example, in :mod:`thesis_rl.toys.batch_rl`.
"""

from __future__ import annotations

from collections.abc import Iterable

import matplotlib.pyplot as plt
import numpy as np
import torch

from ..plots import COLORS
from .datasets import OfflineDataset
from .halfcheetah import agent_label


def decoded_actions(
    vae, dataset: OfflineDataset, n_states: int, seed: int = 0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For ``n_states`` states drawn from ``dataset`` without replacement (seeded): the dataset's
    actions there, the VAE's samples D(s, z) with z ~ N(0, I) clipped, and its mode D(s, 0)."""
    rng = np.random.default_rng(seed)
    idx = rng.choice(len(dataset), size=min(n_states, len(dataset)), replace=False)
    obs = torch.as_tensor(dataset.observations[idx])
    with torch.no_grad():
        decoded = vae.decode(obs, generator=torch.Generator().manual_seed(seed)).numpy()
        mode = vae.decode_mode(obs).numpy()
    return dataset.actions[idx], decoded, mode


def value_check_rows(runs: Iterable) -> list[tuple]:
    """Per finished run with a value check: agent, seed, the critic's estimate at the start states of
    the 1000-step episodes and the discounted return they obtained (means over the episodes)."""
    rows = []
    for run in runs:
        check = run.summary()["final"].get("value_check")
        if check:
            rows.append((
                agent_label(run.config), run.config["seed"],
                f"{np.mean(check['critic_mean']):.1f}", f"{np.mean(check['discounted_return']):.1f}",
            ))  # fmt: skip
    return rows


# --------------------------------------------------------------------------------------------------
# Figures (one function each; only plots.save_figure writes files)
# --------------------------------------------------------------------------------------------------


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
