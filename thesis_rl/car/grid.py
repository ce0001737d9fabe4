"""The Car's experiment grid: its cases, the recipe its runs share, and the runs of each chapter.

The thesis's grid (draft §6.1, finished thesis §5.1) is the cases (preset, P) × the two agents by
their actor's CVaR level (α = 1 "Mean", α = 0.1 "CVaR") × seeds, every run with the DDACVaR
settings of :data:`CAR_AGENT_CONFIG` and the thesis's model selection (:func:`thesis_selection`).
Beside it this project trains three variants, each one documented change of those settings: the
static-CVaR agent (:data:`STATIC_AGENT`), the iterated-CVaR target (:data:`NESTED_AGENT`) and a
cruise option for P = 1 (:data:`CRUISE_AGENT`); chapter 07 explains why. Profiles change only the
budget (:func:`thesis_rl.budgets.car_budget`), never these settings.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Mapping, Sequence
from typing import Any

from ..agents.ddacvar import DDACVaRConfig
from ..agents.factory import ddacvar_config
from ..budgets import CarBudget, car_budget
from ..envs.car import CarParams, car_params
from ..paths import runs_root
from .loop import CarRunConfig, run_car_grid

#: The CVaR level of every reported statistic and of the CVaR agent (thesis).
ALPHA = 0.1
#: The experiment cases (preset, P): the draft's three, then the finished thesis's risk case.
CASES: tuple[tuple[str, float], ...] = (
    ("draft", 0.0),
    ("draft", 1.0),
    ("draft", 0.2),
    ("final", 0.2),
)
#: The two agents by their actor's CVaR level: 1 is the risk-neutral "Mean" agent (thesis).
ALPHAS: tuple[float, ...] = (1.0, ALPHA)

#: The DDACVaR settings used for the Car results: the thesis's, except rewards × 0.01 inside the
#: critic (returns span about −4000 to +70, and an IQN output moves by about the learning rate per
#: Adam step: at raw scale the runs do not reach the goal within the budget). Its α is set per run.
CAR_AGENT_CONFIG = DDACVaRConfig(reward_scale=0.01)
#: Fields of CarRunConfig shared by every run of the grid beyond its defaults (the recipe; budgets and
#: the grid's own fields excluded).
RUN_RECIPE: dict[str, Any] = {}

#: CarRunConfig fields the grid sets per run (a recipe or a variant may not).
GRID_FIELDS = frozenset(
    {"preset", "penalty_prob", "seed", "agent", "agent_config", "select_metric", "select_window",
     "select_patience"}
)  # fmt: skip

#: The static-CVaR agent (this project): the DDACVaR settings of the grid with
#: ``objective="static"`` (the actor minimises the shortfall below the remaining threshold on the
#: augmented state, with thresholds relabelled per transition and b re-estimated before each
#: evaluation), trained on the risk cases of both presets.
STATIC_AGENT: dict[str, Any] = {"objective": "static"}
#: CarRunConfig fields of the static agent's runs beyond the grid's.
STATIC_RUN: dict[str, Any] = {}
#: The cases the static agent is trained on.
STATIC_CASES: tuple[tuple[str, float], ...] = (("draft", 0.2), ("final", 0.2))
#: The iterated-CVaR target (``target="nested"``), beside the other two objectives at P = 0.2.
NESTED_AGENT: dict[str, Any] = {"target": "nested"}
#: The safe cruise at P = 1 (this project): DDACVaR settings changed from the thesis's recipe,
#: the action search with 16 candidates and a joint feature ψ(x, a) of 64 units (chapter 07),
#: trained beside the recipe for both agents.
CRUISE_AGENT: dict[str, Any] = {"search_candidates": 16, "critic_features": 64}
#: CarRunConfig fields of the cruise's runs beyond the grid's.
CRUISE_RUN: dict[str, Any] = {}
#: The records' ``recipe``: the thesis's settings, or the cruise option (anything else: a variant).
RECIPES = ("thesis", "cruise", "variant")


def budget(profile: str) -> CarBudget:
    """The Car grid's budget at ``profile`` (:func:`thesis_rl.budgets.car_budget`)."""
    return car_budget(profile)


def case_params(preset: str, prob: float) -> CarParams:
    """The task's parameters for a case (the 400-step limit of the thesis)."""
    return car_params(preset, penalty_prob=prob)


def thesis_selection(prob: float) -> dict[str, Any]:
    """The thesis's model selection for a case (draft §6.1.2–6.1.3), as CarRunConfig fields: with
    the fine certain or absent, the best evaluation return with early stopping after 100 episodes
    without improvement; in the risk case, the best evaluation CVaR_0.1 over 10 evaluations."""
    if 0.0 < prob < 1.0:
        return {"select_metric": "eval_cvar", "select_window": 10, "select_patience": None}
    return {"select_metric": "eval_mean", "select_window": 1, "select_patience": 100}


def compile_requested() -> bool:
    """True when ``$THESIS_RL_COMPILE`` asks for compiled updates (1, true, yes; 0, false, no or
    unset: eager); anything else is an error that says what the variable takes."""
    value = os.environ.get("THESIS_RL_COMPILE", "").strip().lower()
    if value in ("", "0", "false", "no"):
        return False
    if value in ("1", "true", "yes"):
        return True
    raise ValueError(f"THESIS_RL_COMPILE must be 1/true/yes or 0/false/no, got {value!r}")


def car_grid(
    profile: str,
    seed: int = 0,
    cases: Sequence[tuple[str, float]] = CASES,
    alphas: Sequence[float] = ALPHAS,
    agent_config: DDACVaRConfig | None = None,
    run_recipe: Mapping[str, Any] | None = None,
    seeds: Sequence[int] | None = None,
    selection: bool = True,
    compile: bool | None = None,
) -> list:
    """Every run of the chapter: cases × agents × seeds ``seed, seed + 1, ...`` at ``profile``.

    ``agent_config`` (a DDACVaRConfig; its alpha is replaced per run) defaults to
    :data:`CAR_AGENT_CONFIG`; ``run_recipe`` (default :data:`RUN_RECIPE`) sets further
    CarRunConfig fields shared by every run. ``seeds``, when given, replaces the profile's
    ``n_seeds`` seeds counted up from ``seed``. ``selection``: each run also keeps the thesis's
    selected checkpoint (:func:`thesis_selection`; training is the same either way). ``compile``:
    the runs' updates compiled (``CarRunConfig.compile``); None reads ``$THESIS_RL_COMPILE``
    (``thesis-rl figures --compile`` sets it) and applies it to the thesis's agent only (this
    project's options stay eager), so eager unless asked.
    """
    if compile is None:
        compile = compile_requested() and (
            agent_config is None or type(agent_config) is DDACVaRConfig
        )

    b = budget(profile)
    base = CAR_AGENT_CONFIG if agent_config is None else agent_config
    if not isinstance(base, DDACVaRConfig):
        raise ValueError(f"agent_config must be a DDACVaRConfig, got {type(base).__name__}")
    run_recipe = dict(RUN_RECIPE if run_recipe is None else run_recipe)
    if compile:
        run_recipe["compile"] = True
    clash = sorted(set(run_recipe) & GRID_FIELDS)
    if clash:
        raise ValueError(f"the recipe may not set {clash}: the grid sets cases, agents and seeds")
    budget_fields = sorted(set(run_recipe) & {*vars(b), "eval_alpha"})
    if budget_fields:
        raise ValueError(
            f"the recipe may not set {budget_fields}: budgets live in thesis_rl.budgets.CAR_BUDGETS"
        )
    unknown = sorted(set(run_recipe) - {f.name for f in dataclasses.fields(CarRunConfig)})
    if unknown:
        raise ValueError(f"run_recipe sets unknown CarRunConfig field(s) {unknown}")
    configs = []
    for preset, prob in cases:
        for alpha in alphas:
            for s in range(seed, seed + b.n_seeds) if seeds is None else seeds:
                configs.append(
                    CarRunConfig(
                        preset=preset,
                        penalty_prob=prob,
                        agent="ddacvar",
                        seed=s,
                        total_steps=b.total_steps,
                        warmup_steps=b.warmup_steps,
                        max_steps=b.max_steps,
                        eval_every=b.eval_every,
                        eval_episodes=b.eval_episodes,
                        final_eval_episodes=b.final_eval_episodes,
                        eval_alpha=ALPHA,
                        agent_config=dataclasses.replace(base, alpha=alpha),
                        **run_recipe,
                        **(thesis_selection(prob) if selection else {}),
                    )
                )
    return configs


def nested_grid(profile: str, seed: int = 0, seeds: Sequence[int] | None = None) -> list:
    """The iterated-CVaR target's runs: the CVaR agent on the draft Car at P = 0.2 × seeds."""
    agent = ddacvar_config(CAR_AGENT_CONFIG, **NESTED_AGENT)
    return car_grid(profile, seed, (("draft", 0.2),), (ALPHA,), agent, None, seeds)


def cruise_grid(profile: str, seed: int = 0, seeds: Sequence[int] | None = None) -> list:
    """The cruise option's runs: both agents on the draft Car at P = 1 × seeds, with
    :data:`CRUISE_AGENT` and :data:`CRUISE_RUN`."""
    agent = ddacvar_config(CAR_AGENT_CONFIG, **CRUISE_AGENT)
    return car_grid(profile, seed, (("draft", 1.0),), ALPHAS, agent, CRUISE_RUN, seeds)


def static_grid(profile: str, seed: int = 0, seeds: Sequence[int] | None = None) -> list:
    """The static-CVaR agent's runs: :data:`STATIC_CASES` × α = 0.1 × seeds, with the grid's
    budget and the settings :data:`STATIC_AGENT` and :data:`STATIC_RUN`."""
    agent = ddacvar_config(CAR_AGENT_CONFIG, **STATIC_AGENT)
    return car_grid(profile, seed, STATIC_CASES, (ALPHA,), agent, STATIC_RUN, seeds)


def chapter_grids(profile: str, seed: int = 0) -> dict[str, list]:
    """Every run chapters 04 and 07 read, by name: the thesis's ``grid``, then this project's
    ``static``, ``nested`` and ``cruise`` runs (the results file holds them all)."""
    return {
        "grid": car_grid(profile, seed=seed),
        "static": static_grid(profile, seed=seed),
        "nested": nested_grid(profile, seed=seed),
        "cruise": cruise_grid(profile, seed=seed),
    }


def train_chapter_runs(profile: str, seed: int = 0, progress: bool = True) -> dict[str, list]:
    """Train (or fetch from the run cache, :func:`thesis_rl.paths.runs_root`) every run of
    :func:`chapter_grids` at ``profile``, the profile's workers side by side; returns the finished
    runs under the same names, in the same order."""
    grids = chapter_grids(profile, seed)
    flat = [c for configs in grids.values() for c in configs]
    runs = iter(run_car_grid(flat, budget(profile).workers, runs_root(profile), progress))
    return {name: [next(runs) for _ in configs] for name, configs in grids.items()}
