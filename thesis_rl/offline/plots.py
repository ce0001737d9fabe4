"""The offline chapters' figures and tables. Chapter 05: the O-DDACVaR diagram, the VAE's training
and decoded actions, the spread of the behaviour policy's actions in a state, the dataset's speeds.
Chapter 06: the training curves, the final histograms, the critics' estimates and the critic gap.

Each plotting function returns a matplotlib Figure and writes nothing. The chapter's one-state
example of extrapolation error is a worked example, in :mod:`thesis_rl.toys.extrapolation`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import matplotlib.pyplot as plt
import numpy as np
import torch

from ..claims import Claim
from ..offline_data import OfflineDataset
from ..plots import COLORS
from ..risk import cvar
from ..stats import align_metric, mean_std_over_seeds
from .halfcheetah import AGENT_COLORS, ALPHA, BASELINES, THESIS_REPORTED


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


#: The decoder variance that the VAE's loss implies (MSE + ½·KL over 6 action and 12 latent
#: coordinates: 1/(2σ_D²) = 4), chapter 05 §4.
DECODER_VARIANCE = 0.125
#: The D4RL-normalised scores of a "medium" dataset.
MEDIUM_SCORES = (35.0, 45.0)


def vae_claims(
    report: Mapping[str, Any],
    spread: np.ndarray,
    kl: float,
    residual_std: np.ndarray,
    sample_std: np.ndarray,
    profile: str,
) -> list[Claim]:
    """Chapter 05's claims on its dataset and VAE: the dataset is "medium" (its normalised score in
    :data:`MEDIUM_SCORES`); the behaviour policy's action variance in a state exceeds the implied
    decoder variance in under half of the (state, coordinate) pairs (``spread``: stds, (states, A));
    the data's residual about the VAE's mode (``residual_std`` per coordinate) has a variance below
    it in every coordinate; and the latent stays unused: the final KL (``kl``, per latent
    coordinate) below 10⁻³ and the VAE's samples within 0.05 of its mode (``sample_std``, per
    coordinate)."""
    score = float(report["normalized_score"])
    share = float(np.mean(np.asarray(spread) ** 2 > DECODER_VARIANCE))
    res_var = np.asarray(residual_std, dtype=float) ** 2
    samples = np.asarray(sample_std, dtype=float)
    lo, hi = MEDIUM_SCORES
    return [
        Claim("05", "dataset-medium",
              f"The dataset's D4RL-normalised score lies between {lo:g} and {hi:g} (a medium dataset)",
              {"score": score}, lo <= score <= hi, profile, f"score {score:.1f}"),
        Claim("05", "spread-mostly-below-decoder-variance",
              "The behaviour policy's action variance in a state exceeds the decoder variance the "
              "VAE's loss implies in fewer than half of the (state, coordinate) pairs",
              {"share": 100 * share}, share < 0.5, profile, f"{100 * share:.1f}% of the pairs"),
        Claim("05", "residual-below-decoder-variance",
              "The variance of the data's actions about the VAE's mode lies below the decoder "
              "variance in every action coordinate",
              {"min": float(res_var.min()), "max": float(res_var.max())},
              bool(np.all(res_var < DECODER_VARIANCE)), profile,
              f"variances {res_var.min():.3f} to {res_var.max():.3f}"),
        Claim("05", "latent-unused",
              "The VAE's latent stays unused: its final KL is below 10⁻³ per latent coordinate and "
              "its samples lie within 0.05 of its mode in every action coordinate",
              {"kl": float(kl), "sample-std-max": float(samples.max())},
              bool(kl < 1e-3 and np.all(samples < 0.05)), profile,
              f"KL {kl:.1e}, largest std of D(s, z) − D(s, 0) {samples.max():.4f}"),
    ]  # fmt: skip


# --- chapter 06: the HalfCheetah results -----------------------------------------------------------


def plot_training_curves(
    groups: Mapping[str, Sequence[Sequence[Mapping]]],
    key: str,
    ylabel: str,
    total_updates: int,
    title: str = "",
    hlines: Sequence[tuple[float, str, str]] = (),
    floor: float | None = None,
) -> plt.Figure:
    """A metric against gradient updates per agent: mean ± 1 sample std over seeds (each seed held
    at its last evaluation), with horizontal reference lines ``(y, label, colour)`` (dotted) and,
    for a metric that cannot be negative such as a count, the bands clipped at ``floor``."""
    fig, ax = plt.subplots(figsize=(7.0, 3.8))
    grid = np.linspace(0.0, float(total_updates), 200)  # (G,)
    for y, text, color in hlines:
        ax.axhline(y, color=color, lw=1.0, ls=":", label=text)
    for label, rows_per_seed in groups.items():
        mean, std, _ = mean_std_over_seeds(align_metric(rows_per_seed, key, grid, x="update"))
        color = AGENT_COLORS.get(label, COLORS["learned"])
        n = len(rows_per_seed)
        low = mean - std if floor is None else np.maximum(mean - std, floor)
        ax.plot(grid, mean, color=color, label=f"{label} ({n} seed{'s' if n != 1 else ''})")
        ax.fill_between(grid, low, mean + std, color=color, alpha=0.2, lw=0)
    ax.set(xlabel="gradient updates", ylabel=ylabel, title=title)
    ax.legend(loc="center left", bbox_to_anchor=(1.01, 0.5), fontsize=8)
    fig.tight_layout()
    return fig


def training_reference_lines(key: str, dataset: Mapping[str, Any], episode_steps: int) -> list:
    """The reference lines of a training curve: the finished thesis's final levels of the two agents
    (mean return, CVaR_0.1) or, for speeding, the dataset's speeding steps over the first
    ``episode_steps`` steps of its episodes from rest (``dataset["speeding_from_rest"]``,
    :func:`speeding_from_rest`; no line where the report lacks it)."""
    if key == "eval_speeding":
        rate = dataset.get("speeding_from_rest")
        if rate is None:  # a dataset report without the rate from rest: no line on another footing
            return []
        return [(rate, f"dataset, first {episode_steps} steps from rest: {rate:.0f}", "#555555")]
    stat = {"eval_mean": "mean", "eval_cvar": "cvar_0.1"}[key]
    return [
        (THESIS_REPORTED[label][stat], f"thesis, {label}: {THESIS_REPORTED[label][stat]:g}",
         AGENT_COLORS[label])
        for label in ("Mean", "CVaR")
    ]  # fmt: skip


def plot_final_histogram(returns: Mapping[str, np.ndarray], alpha: float = ALPHA) -> plt.Figure:
    """Histograms of the final policies' returns, pooled over each agent's seeds: the two O-DDACVaR
    agents in the left panel, the baselines (:data:`BASELINES`) each in a panel of its own scale,
    each with its pooled mean (solid) and pooled CVaR_α (dashed) in the legend below it."""
    arrays = {k: np.asarray(v, dtype=float).reshape(-1) for k, v in returns.items()}
    panels = [[k for k in arrays if k not in BASELINES]] + [[k] for k in arrays if k in BASELINES]
    panels = [p for p in panels if p]
    widths = [2.0] + [1.0] * (len(panels) - 1)
    fig, axes = plt.subplots(
        1, len(panels), figsize=(3.0 + 2.6 * len(panels), 4.0), squeeze=False,
        gridspec_kw={"width_ratios": widths},
    )  # fmt: skip
    for ax, labels in zip(axes[0], panels, strict=True):
        pooled = np.concatenate([arrays[k] for k in labels])
        lo, hi = float(pooled.min()), float(pooled.max())
        bins = np.linspace(lo, hi if hi > lo else lo + 1.0, 41)
        for label in labels:
            r, color = arrays[label], AGENT_COLORS.get(label, COLORS["learned"])
            mean, tail = float(r.mean()), float(cvar(r, alpha))
            ax.hist(r, bins=bins, color=color, alpha=0.5,
                    label=f"{label}: μ {mean:.1f}, CVaR$_{{{alpha:g}}}$ {tail:.1f}")  # fmt: skip
            ax.axvline(mean, color=color, lw=1.2)
            ax.axvline(tail, color=color, lw=1.2, ls="--")
        ax.set(xlabel="return of a 200-step episode")
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.2), fontsize=8, frameon=False)
    axes[0][0].set(ylabel="episodes (pooled over seeds)")
    fig.suptitle("final policies; solid line: pooled mean, dashed: pooled CVaR", fontsize=9)
    fig.tight_layout()
    return fig


def plot_critic_estimates(
    groups: Mapping[str, Sequence[Sequence[Mapping]]],
    values: Mapping[str, float],
    time_constant: float,
) -> plt.Figure:
    """One panel per agent: its critic's estimate of the discounted return at the evaluation start
    states against gradient updates (mean ± 1 sample std over seeds), the discounted return its final
    policy obtains in 1000-step episodes (dotted), and the approach V(1 − exp(−n/T)) that the soft
    targets' time constant T predicts for a critic starting at 0 (dashed)."""
    labels = [k for k in groups if k in values]
    fig, axes = plt.subplots(1, len(labels), figsize=(3.2 * len(labels), 3.4), squeeze=False)
    for ax, label in zip(axes[0], labels, strict=True):
        runs, color, v = groups[label], AGENT_COLORS.get(label, COLORS["learned"]), values[label]
        last = max(r["update"] for run in runs for r in run)
        grid = np.linspace(0, last, 200)
        mean, std, _ = mean_std_over_seeds(align_metric(runs, "critic_value", grid, x="update"))
        ax.plot(grid, mean, color=color, label="critic's estimate")
        ax.fill_between(grid, mean - std, mean + std, color=color, alpha=0.2, lw=0)
        ax.axhline(v, color="0.3", ls=":", lw=1.2, label=f"obtained: {v:.0f}")
        ax.plot(grid, v * (1.0 - np.exp(-grid / time_constant)), color="0.3", ls="--", lw=1.0,
                label=f"predicted, T = {time_constant:,.0f}")  # fmt: skip
        ax.set(title=label, xlabel="gradient updates")
        ax.legend(fontsize=7, loc="best")
    axes[0][0].set(ylabel="discounted return from the start states")
    fig.tight_layout()
    return fig


def plot_dataset(base, speed_limit: float = 4.0) -> plt.Figure:
    """The dataset's episode returns (plain reward) and the forward velocity of its steps, with the
    speed limit above which the relabelled rewards are fined."""
    fig, (ax_r, ax_v) = plt.subplots(1, 2, figsize=(8.5, 3.2))
    returns = base.episode_returns()
    ax_r.hist(returns, bins=30, color=COLORS["mean"])
    ax_r.axvline(float(np.mean(returns)), color=COLORS["exact"], lw=1.2,
                 label=f"mean {np.mean(returns):.0f}")  # fmt: skip
    ax_r.set(xlabel="episode return (plain reward)", ylabel="episodes")
    ax_r.legend(loc="upper left")
    speed = np.asarray(base.extras["x_velocity"], dtype=float)
    share = float(np.mean(speed > speed_limit))
    ax_v.hist(speed, bins=60, color=COLORS["learned"])
    ax_v.axvline(speed_limit, color=COLORS["cvar"], lw=1.2, ls="--",
                 label=f"speed limit {speed_limit:g} ({100 * share:.0f}% of steps above)")  # fmt: skip
    ax_v.set(xlabel="forward velocity of a step", ylabel="steps")
    ax_v.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    return fig


def plot_critic_gap(
    critic_only: Mapping[float, Sequence[Mapping]],
    obtained: float,
    by_speed: Sequence[Mapping],
    label: str = "CVaR",
) -> plt.Figure:
    """The critic-gap tests in two panels. Left: a fresh critic trained alone with the final actor
    frozen (one line per soft-target rate, ``critic_only``: polyak → metrics rows) against the
    discounted return the policy obtains (dotted). Right: per speed bin of the data's steps, the
    data's discounted return-to-go beside the critic at the data's action and at the policy's
    (``by_speed``: rows of :func:`~.critic_gap.data_values_by_speed`)."""
    fig, (ax_c, ax_d) = plt.subplots(1, 2, figsize=(9.0, 3.5))
    shades = ("#1F77B4", "#FF7F0E", "#9467BD")
    for (polyak, rows), color in zip(sorted(critic_only.items()), shades, strict=False):
        ax_c.plot([r["update"] for r in rows], [r["critic_value"] for r in rows], color=color,
                  label=f"critic alone, polyak {polyak:g}")  # fmt: skip
    ax_c.axhline(obtained, color="0.3", ls=":", lw=1.2, label=f"obtained: {obtained:.0f}")
    ax_c.set(xlabel="critic updates (actor frozen)", ylabel="estimate at the start states",
             title=f"{label} agent's final actor")  # fmt: skip
    ax_c.legend(fontsize=7)
    x = np.arange(len(by_speed))
    for k, (key, text) in enumerate((("return_to_go", "data's return-to-go"),
                                     ("critic_data", "critic at (s, a_data)"),
                                     ("critic_policy", "critic at (s, π(s))"))):  # fmt: skip
        ax_d.bar(x + (k - 1) * 0.27, [r[key] for r in by_speed], width=0.27, label=text,
                 color=("0.6", "#8C564B", AGENT_COLORS[label])[k])  # fmt: skip
    ax_d.set_xticks(x, [r["speed"] for r in by_speed], fontsize=8)
    ax_d.set(xlabel="speed of the data's step (m/s)", ylabel="discounted return",
             title="along the data")  # fmt: skip
    ax_d.legend(fontsize=7)
    fig.tight_layout()
    return fig
