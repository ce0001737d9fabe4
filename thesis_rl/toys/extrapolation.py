"""Chapter 05's worked example of extrapolation error: a one-state task with a continuous action.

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

from collections.abc import Mapping, Sequence

import matplotlib.pyplot as plt
import numpy as np
import torch

from ..claims import Claim
from ..offline_data import DatasetSampler, OfflineDataset
from ..plots import COLORS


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
# Figure (only plots.save_figure writes files)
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


def extrapolation_claims(
    studies: Mapping[str, Sequence[Mapping[str, np.ndarray]]],
    behaviour_mean: float,
    behaviour_std: float,
    perturbation: float,
    profile: str,
    unconstrained: str = "DDACVaR-no-VAE",
    constrained: str = "O-DDACVaR",
) -> list[Claim]:
    """Chapter 05's claims on :func:`extrapolation_study` runs (``studies``: per agent, one result
    per seed), each read from every seed's last record: the unconstrained actor leaves the data
    (its action more than three behaviour stds from the behaviour mean) and its critic
    overestimates the action's exact value; the constrained actor stays within the perturbation
    λ of the data's band (three stds) and its critic does not overestimate."""
    band = 3.0 * behaviour_std
    last = {name: [{k: float(v[-1]) for k, v in r.items()} for r in runs]
            for name, runs in studies.items()}  # fmt: skip
    free, kept = last[unconstrained], last[constrained]

    def claim(name, sentence, rows, passes):
        k = sum(bool(passes(r)) for r in rows)
        values = {"passing": k, "seeds": len(rows),
                  "action-min": min(r["action"] for r in rows),
                  "action-max": max(r["action"] for r in rows),
                  "estimate-min": min(r["estimate"] for r in rows),
                  "estimate-max": max(r["estimate"] for r in rows),
                  "true-min": min(r["true"] for r in rows),
                  "true-max": max(r["true"] for r in rows)}  # fmt: skip
        return Claim("05", name, sentence, values, k == len(rows) if rows else None, profile,
                     f"{k}/{len(rows)} seeds", seeds=len(rows))  # fmt: skip

    return [
        claim("no-vae-leaves-data",
              f"The {unconstrained} actor's final action lies outside the data (more than three "
              "behaviour stds from the behaviour mean) in every seed",
              free, lambda r: abs(r["action"] - behaviour_mean) > band),
        claim("no-vae-overestimates",
              f"The {unconstrained} critic's final estimate of its action's value exceeds the exact "
              "value in every seed", free, lambda r: r["estimate"] > r["true"]),
        claim("constrained-stays-near-data",
              f"The {constrained} actor's final action lies within λ of the data's band (three "
              "behaviour stds) in every seed",
              kept, lambda r: abs(r["action"] - behaviour_mean) <= band + perturbation),
        claim("constrained-no-overestimate",
              f"The {constrained} critic's final estimate does not exceed the exact value of its "
              "action in any seed", kept, lambda r: r["estimate"] <= r["true"]),
    ]  # fmt: skip
