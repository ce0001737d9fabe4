"""Chapter 05's figures and tables: the O-DDACVaR diagram, the VAE's training and decoded actions,
and the spread of the behaviour policy's actions in a state.

Each plotting function returns a matplotlib Figure and writes nothing. The chapter's one-state
example of extrapolation error is a worked example, in :mod:`thesis_rl.toys.extrapolation`.
"""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
import torch

from ..offline_data import OfflineDataset
from ..plots import COLORS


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


# --------------------------------------------------------------------------------------------------
# Figures (one function each; only plots.save_figure writes files)
# --------------------------------------------------------------------------------------------------


def plot_oddacvar_diagram() -> plt.Figure:
    """A block diagram of O-DDACVaR in which every arrow means one thing: "is an input of". Each box
    names its network and the loss it is trained on; the targets are slow copies of the critic and
    the actor (soft updates), said in words, not drawn as an arrow."""
    fig, ax = plt.subplots(figsize=(8.6, 4.2))
    ax.set_axis_off()
    ax.set(xlim=(0, 11), ylim=(0, 5.4))
    w, h = 2.9, 1.25
    boxes = {
        "data": (0.1, 2.1, "dataset\n(s, a, r, s')"),
        "vae": (3.7, 3.9, "VAE: E(s, a) → z, D(s, z) → â\ntrained first on (s, a), frozen\n"
                "loss: MSE + ½ KL"),
        "actor": (7.9, 3.9, "perturbation actor\nπ(s) = â + λ·ξ(s, â)\n"
                  "loss: −CVaR$_α$ of Z(s, π(s))"),
        "critic": (3.7, 0.2, "IQN critic Z(s, a; τ)\nloss: quantile Huber\nof Z(s, a; τ) − y"),
        "target": (7.9, 0.2, "targets Z', π' (soft copies)\n"
                   "y = r + γ Z'(s', π'(s', â'); τ')"),
    }  # fmt: skip
    sizes = {"data": (2.2, h)}
    for name, (x, y, text) in boxes.items():
        bw, bh = sizes.get(name, (w, h))
        ax.add_patch(plt.Rectangle((x, y), bw, bh, fc="#f2f2f2", ec="0.3"))
        ax.text(x + bw / 2, y + bh / 2, text, ha="center", va="center", fontsize=7.5)

    def arrow(a, b, text, dx=0.0, dy=0.0):
        ax.annotate("", xy=b, xytext=a, arrowprops={"arrowstyle": "->", "color": "0.25"})
        ax.text((a[0] + b[0]) / 2 + dx, (a[1] + b[1]) / 2 + dy, text, fontsize=7, ha="center",
                va="center", color="0.15", bbox={"fc": "white", "ec": "none", "pad": 0.5})  # fmt: skip

    arrow((1.2, 3.35), (3.7, 4.5), "(s, a)", -0.3, 0.1)
    arrow((1.2, 2.1), (3.7, 0.8), "(s, a)", -0.3, -0.1)
    arrow((2.3, 2.6), (7.9, 1.2), "(r, s')", -1.1, 0.35)
    arrow((6.6, 4.5), (7.9, 4.5), "â = D(s, z)", 0.0, 0.2)
    arrow((6.0, 3.9), (8.5, 1.45), "â' = D(s', z')", -0.25, 0.25)
    arrow((9.3, 3.9), (6.3, 1.45), "π(s)", 0.9, 0.55)
    arrow((7.9, 0.55), (6.6, 0.55), "y", 0.0, 0.18)
    ax.text(5.5, 5.3, "every arrow: \"is an input of\"; the targets follow the critic and the actor "
            "by soft updates (θ' ← τθ + (1 − τ)θ')", ha="center", fontsize=7, color="0.3")  # fmt: skip
    fig.tight_layout()
    return fig


def behaviour_action_spread(
    sampler, dataset: OfflineDataset, n_states: int, n_draws: int = 64, seed: int = 0
) -> np.ndarray:
    """The behaviour policy's own spread of actions in a state: for ``n_states`` states of
    ``dataset`` (seeded draw), the sample std of ``n_draws`` actions ``sampler(obs, rng)`` per
    action coordinate: (n_states, act_dim)."""
    rng = np.random.default_rng(seed)
    idx = rng.choice(len(dataset), size=min(n_states, len(dataset)), replace=False)
    obs = np.repeat(dataset.observations[idx], n_draws, axis=0)  # (n·draws, obs_dim)
    acts = np.asarray(sampler(obs, rng)).reshape(len(idx), n_draws, -1)  # (n, draws, A)
    return acts.std(axis=1, ddof=1)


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
