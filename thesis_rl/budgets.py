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


@dataclass(frozen=True, kw_only=True)
class CarBudget:
    """What one profile spends on the Car's run grid (:func:`thesis_rl.car.grid.car_grid`)."""

    n_seeds: int
    """Seeds per (case, agent); the thesis reports 5."""
    total_steps: int
    """Environment steps per run, warm-up included."""
    warmup_steps: int
    """Uniform random steps before learning."""
    max_steps: int
    """Episode time limit in transitions (the task's 400; shorter at smoke, so episodes end)."""
    eval_every: int
    """Evaluate every this many training episodes (thesis: 10)."""
    eval_episodes: int
    """Noise-free episodes per evaluation during training (thesis: 500)."""
    final_eval_episodes: int
    """Noise-free episodes of the final policy's evaluation (thesis draft: 5000)."""
    workers: int
    """Processes that train the grid side by side (each single-threaded)."""


#: smoke: every code path in seconds, results meaningless (two seeds so that the bands are drawn,
#: 50-step episodes so that a few hundred steps hold several episodes and evaluations). quick:
#: 11,000 steps (9,000 updates) keep chapter 04's runs within about 25 minutes on 2 cores. full:
#: 60,000 steps per run.
CAR_BUDGETS: dict[str, CarBudget] = {
    "smoke": CarBudget(
        n_seeds=2, total_steps=150, warmup_steps=60, max_steps=50, eval_every=1,
        eval_episodes=10, final_eval_episodes=100, workers=1,
    ),
    "quick": CarBudget(
        n_seeds=5, total_steps=11_000, warmup_steps=2_000, max_steps=400, eval_every=10,
        eval_episodes=500, final_eval_episodes=5000, workers=2,
    ),
    "full": CarBudget(
        n_seeds=5, total_steps=60_000, warmup_steps=2_000, max_steps=400, eval_every=10,
        eval_episodes=500, final_eval_episodes=5000, workers=2,
    ),
}  # fmt: skip


def car_budget(profile: str) -> CarBudget:
    """The Car grid's :class:`CarBudget` at ``profile`` (smoke, quick or full)."""
    return _lookup(CAR_BUDGETS, profile, "Car")


@dataclass(frozen=True, kw_only=True)
class CriticStudyBudget:
    """What one profile spends on the critic alone (:func:`thesis_rl.car.critic_study.run_study`)."""

    transitions: int
    """Transitions in each fixed replay."""
    evaluation_updates: int
    """Critic updates of the policy evaluation of full throttle."""
    cliff_updates: int
    """Critic updates of the speed-cliff and fine-free-cruise studies."""
    immediate_updates: int
    """Critic updates of the study without bootstrapping (γ = 0)."""


CRITIC_STUDY_BUDGETS: dict[str, CriticStudyBudget] = {
    "smoke": CriticStudyBudget(
        transitions=2_000, evaluation_updates=150, cliff_updates=150, immediate_updates=150
    ),
    "quick": CriticStudyBudget(
        transitions=20_000, evaluation_updates=3_000, cliff_updates=6_000, immediate_updates=4_000
    ),
    "full": CriticStudyBudget(
        transitions=30_000, evaluation_updates=10_000, cliff_updates=20_000,
        immediate_updates=10_000,
    ),
}  # fmt: skip


def critic_study_budget(profile: str) -> CriticStudyBudget:
    """The critic study's :class:`CriticStudyBudget` at ``profile`` (smoke, quick or full)."""
    return _lookup(CRITIC_STUDY_BUDGETS, profile, "critic study")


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
    critic_only_updates: int
    """Updates of each critic-only test of the critic's gap (chapter 06: the actor frozen)."""
    gap_states: int
    """Dataset states the critic-gap diagnostics read."""
    gap_steps: int
    """Steps of the policy's own rollouts in the critic-gap diagnostics."""
    gap_horizon: int
    """Steps left that a state needs for its truncated return-to-go to count (γ^horizon missing)."""


#: Every code path in seconds on a dataset of a few episodes; the results mean nothing (two seeds,
#: so that the bands over seeds are drawn).
HALFCHEETAH_SMOKE = HalfCheetahBudget(
    dataset_transitions=3_000, n_seeds=2, total_updates=120, vae_updates=60, eval_every=40,
    eval_episodes=2, episode_steps=40, final_eval_episodes=8, value_episodes=1, workers=1,
    critic_only_updates=60, gap_states=200, gap_steps=60, gap_horizon=20,
)  # fmt: skip
#: 20,000 updates on 200,000 transitions: about what the Mean agent needs to start speeding, and
#: what fits on two cores; 5 seeds per agent, the thesis's count (20 runs, about 40 minutes on 2
#: cores with model selection's second test).
HALFCHEETAH_QUICK = HalfCheetahBudget(
    dataset_transitions=200_000, n_seeds=5, total_updates=20_000, vae_updates=10_000,
    eval_every=1000, eval_episodes=5, episode_steps=200, final_eval_episodes=500,
    value_episodes=10, workers=2, critic_only_updates=60_000, gap_states=5000, gap_steps=1000,
    gap_horizon=500,
)  # fmt: skip
#: The thesis's scale: O-RAAC's 200k updates, 5 seeds, a dataset of D4RL's size (1M).
HALFCHEETAH_FULL = HalfCheetahBudget(
    dataset_transitions=1_000_000, n_seeds=5, total_updates=200_000, vae_updates=10_000,
    eval_every=1000, eval_episodes=5, episode_steps=200, final_eval_episodes=500,
    value_episodes=20, workers=2, critic_only_updates=60_000, gap_states=5000, gap_steps=1000,
    gap_horizon=500,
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
