"""Every chapter's training budget at each profile, in one place.

Profiles scale only these numbers (seeds, steps, evaluation episodes, dataset sizes), never the
algorithm. Each budget is a frozen dataclass built with keywords, one per profile.
"""

from __future__ import annotations

from dataclasses import dataclass

from .paths import check_profile

# --------------------------------------------------------------------------------------------------
# The Car (chapter 04) and the critic study (chapter 07)
# --------------------------------------------------------------------------------------------------


# --------------------------------------------------------------------------------------------------
# HalfCheetah (chapters 05 and 06)
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class HalfCheetahBudget:
    """How much the offline chapters spend at one profile; the algorithm is the same at every one."""

    dataset_transitions: int
    """Transitions of the generated medium dataset (D4RL's halfcheetah-medium: 1M)."""
    n_seeds: int
    """Seeds per agent (the thesis reports 5)."""
    total_updates: int
    """Gradient updates of the critic per run (O-RAAC: 200k)."""
    vae_updates: int
    """Updates of the VAE, trained first and alone, then frozen (this project)."""
    eval_every: int
    """Evaluate every this many updates (thesis: 1000)."""
    eval_episodes: int
    """Episodes per evaluation during training (thesis: 5)."""
    episode_steps: int
    """Steps per evaluation episode (thesis: 200)."""
    final_eval_episodes: int
    """Episodes of the final evaluation (finished thesis: 500)."""
    value_episodes: int
    """1000-step episodes checking the critic's estimate against the discounted return."""
    workers: int
    """Processes training side by side (each single-threaded)."""


#: Every code path in seconds on a dataset of a few episodes; the results mean nothing (two seeds,
#: so that the bands over seeds are drawn).
HALFCHEETAH_SMOKE = HalfCheetahBudget(
    dataset_transitions=3_000, n_seeds=2, total_updates=120, vae_updates=60, eval_every=40,
    eval_episodes=2, episode_steps=40, final_eval_episodes=8, value_episodes=1, workers=1,
)  # fmt: skip
#: 20,000 updates on 200,000 transitions: about what the Mean agent needs to start speeding, and
#: what fits on two cores.
HALFCHEETAH_QUICK = HalfCheetahBudget(
    dataset_transitions=200_000, n_seeds=3, total_updates=20_000, vae_updates=10_000,
    eval_every=1000, eval_episodes=5, episode_steps=200, final_eval_episodes=500,
    value_episodes=10, workers=2,
)  # fmt: skip
#: The thesis's scale: O-RAAC's 200k updates, 5 seeds, a dataset of D4RL's size (1M).
HALFCHEETAH_FULL = HalfCheetahBudget(
    dataset_transitions=1_000_000, n_seeds=5, total_updates=200_000, vae_updates=10_000,
    eval_every=1000, eval_episodes=5, episode_steps=200, final_eval_episodes=500,
    value_episodes=20, workers=2,
)  # fmt: skip
HALFCHEETAH_BUDGETS = {
    "smoke": HALFCHEETAH_SMOKE, "quick": HALFCHEETAH_QUICK, "full": HALFCHEETAH_FULL,
}  # fmt: skip


def halfcheetah_budget(profile: str) -> HalfCheetahBudget:
    """The :class:`HalfCheetahBudget` of ``profile`` (smoke, quick or full)."""
    return _lookup(HALFCHEETAH_BUDGETS, profile, "HalfCheetah")


# --------------------------------------------------------------------------------------------------
# Lookup
# --------------------------------------------------------------------------------------------------


def _lookup(table: dict, profile: str, what: str):
    """``table[profile]`` after checking the profile's name; ``what`` names the chapter's budget."""
    profile = check_profile(profile)
    if profile not in table:
        raise KeyError(f"no {what} budget for profile {profile!r}")
    return table[profile]
