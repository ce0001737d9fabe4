"""The Car results chapter (notebook 04): the run grid, the results file, checks and figures.

What lives here, in the order the chapter uses it:

- the experiment grid: the cases (preset, P) × the two agents (α = 1 "Mean", α = 0.1 "CVaR") ×
  seeds, with the per-profile budgets (:data:`BUDGETS`, :func:`car_grid`);
- one record per finished run from its final policy's evaluation, the results file
  ``results/car.json`` (``build/results/car.json`` at profile smoke) and its loaders;
- the reproduction checks and the README table (case | exact optimum | thesis | this project);
- the exact discounted return distribution of a deterministic policy, which is what the critic
  learns (γ < 1), and the critic's quantile function at the start state against it;
- exact one-step deviations along a policy's trajectory, alone and beside a trained agent's critic
  (does the critic see the better actions, and does the actor follow it?);
- one plotting function per figure; each returns a matplotlib Figure and writes nothing.

The thesis's recipe is not chosen here: its runs use the DDACVaR settings of
:data:`thesis_rl.car.loop.CAR_AGENT_CONFIG` (alpha set per run) and the CarRunConfig fields in
:data:`RUN_RECIPE`; beside them this project trains the static-CVaR agent (:data:`STATIC_AGENT`),
the iterated target (:data:`NESTED_AGENT`) and a cruise option for P = 1 (:data:`CRUISE_AGENT`),
each a documented change of those settings. Every run also keeps the thesis's selected checkpoint
(:func:`thesis_selection`), and each record says its ``objective``, ``recipe`` and ``selection``.
The budgets of profiles quick and full are those of :data:`thesis_rl.car.loop.CAR_BUDGETS`.
Profiles change only :class:`CarBudget`.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import numpy as np

from .._io import read_results_file, write_results_file
from ..envs.car import (
    BatchedCar,
    CarParams,
    _reset_policy,
    car_params,
    exact_stats,
    optimal_plan,
    plan_policy,
    rollout_policy,
    trajectory,
)
from ..paths import check_profile, project_root, results_dir
from ..plots import COLORS
from ..quantile import quantile_function, quantile_midpoints
from ..stats import align_metric, mean_std_over_seeds, mean_std_text

PolicyFn = Callable[[np.ndarray], np.ndarray]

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
#: Fields of CarRunConfig shared by every run of the grid beyond its defaults (the recipe; budgets and
#: the grid's own fields excluded).
RUN_RECIPE: dict[str, Any] = {}

#: CarRunConfig fields the grid sets per run (a recipe or a variant may not).
GRID_FIELDS = frozenset(
    {"preset", "penalty_prob", "alpha", "seed", "agent", "agent_config", "select_metric",
     "select_window", "select_patience"}
)  # fmt: skip


def thesis_selection(prob: float) -> dict[str, Any]:
    """The thesis's model selection for a case (draft §6.1.2–6.1.3), as CarRunConfig fields: with
    the fine certain or absent, the best evaluation return with early stopping after 100 episodes
    without improvement; in the risk case, the best evaluation CVaR_0.1 over 10 evaluations."""
    if 0.0 < prob < 1.0:
        return {"select_metric": "eval_cvar", "select_window": 10, "select_patience": None}
    return {"select_metric": "eval_mean", "select_window": 1, "select_patience": 100}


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
#: the action search with 16 candidates and a joint feature ψ(x, a) of 64 units (chapter 04 §10),
#: trained beside the recipe for both agents.
CRUISE_AGENT: dict[str, Any] = {"search_candidates": 16, "critic_features": 64}
#: CarRunConfig fields of the cruise's runs beyond the grid's.
CRUISE_RUN: dict[str, Any] = {}
#: The records' ``recipe``: the thesis's settings, or the cruise option (anything else: a variant).
RECIPES = ("thesis", "cruise", "variant")

#: Numbers the thesis reports for each (preset, P, agent): text for the table, (mean, CVaR_0.1)
#: where both are given (draft §6.1; finished thesis §5.1, its 500-episode evaluation).
THESIS_REPORTED: dict[tuple[str, float, str], dict[str, Any]] = {
    ("draft", 0.0, "Mean"): {"text": "return 60 (full throttle)", "point": (60.0, 60.0)},
    ("draft", 0.0, "CVaR"): {"text": "return 60 (full throttle)", "point": (60.0, 60.0)},
    ("draft", 1.0, "Mean"): {"text": "return 20 (accelerate, cruise)", "point": (20.0, 20.0)},
    ("draft", 1.0, "CVaR"): {"text": "return 20 (accelerate, cruise)", "point": (20.0, 20.0)},
    ("draft", 0.2, "Mean"): {"text": "μ 20.11, CVaR −27.12", "point": (20.11, -27.12)},
    ("draft", 0.2, "CVaR"): {"text": "μ 0, CVaR 0", "point": (0.0, 0.0)},
    ("final", 0.2, "Mean"): {"text": "μ 78.1, CVaR 12", "point": (78.1, 12.0)},
    ("final", 0.2, "CVaR"): {"text": "μ 60, CVaR 60", "point": (60.0, 60.0)},
}

AGENT_COLORS = {
    "Mean": COLORS["risk_neutral"],
    "CVaR": COLORS["risk_averse"],
    "static": COLORS["learned"],
    "nested": COLORS["var"],
}


# --------------------------------------------------------------------------------------------------
# The grid and its budgets
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CarBudget:
    """How much of everything one profile spends; the algorithm is the same at every profile."""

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


def _from_train(profile: str, workers: int = 2) -> CarBudget:
    """The budget ``train.CAR_BUDGETS`` documents for ``profile``, on the task's 400-step episodes."""
    from .loop import CAR_BUDGETS

    b = dict(CAR_BUDGETS[profile])
    return CarBudget(
        n_seeds=b["seeds"],
        total_steps=b["total_steps"],
        warmup_steps=b["warmup_steps"],
        max_steps=400,
        eval_every=b["eval_every"],
        eval_episodes=b["eval_episodes"],
        final_eval_episodes=b["final_eval_episodes"],
        workers=workers,
    )


#: smoke: every code path in seconds, results meaningless (two seeds so that the bands are drawn,
#: 50-step episodes so that a few hundred steps hold several episodes and evaluations); quick and
#: full: the budgets of train.CAR_BUDGETS, trained two runs at a time.
BUDGETS: dict[str, CarBudget] = {
    "smoke": CarBudget(
        n_seeds=2,
        total_steps=150,
        warmup_steps=60,
        max_steps=50,
        eval_every=1,
        eval_episodes=10,
        final_eval_episodes=100,
        workers=1,
    ),
    "quick": _from_train("quick"),
    "full": _from_train("full"),
}


def budget(profile: str) -> CarBudget:
    """The :class:`CarBudget` of ``profile`` (smoke, quick or full)."""
    return BUDGETS[check_profile(profile)]


def car_grid(
    profile: str,
    seed: int = 0,
    cases: Sequence[tuple[str, float]] = CASES,
    alphas: Sequence[float] = ALPHAS,
    agent_config=None,
    run_recipe: Mapping[str, Any] | None = None,
    seeds: Sequence[int] | None = None,
    selection: bool = True,
) -> list:
    """Every run of the chapter: cases × agents × seeds ``seed, seed + 1, ...`` at ``profile``.

    ``agent_config`` (a DDACVaRConfig; its alpha is replaced per run) defaults to
    ``train.CAR_AGENT_CONFIG``; ``run_recipe`` (default :data:`RUN_RECIPE`) sets further
    CarRunConfig fields shared by every run. ``seeds``, when given, replaces the profile's
    ``n_seeds`` seeds counted up from ``seed``. ``selection``: each run also keeps the thesis's
    selected checkpoint (:func:`thesis_selection`; training is the same either way).
    """
    from ..agents.ddacvar import DDACVaRConfig
    from .loop import CAR_AGENT_CONFIG, CarRunConfig

    b = budget(profile)
    base = CAR_AGENT_CONFIG if agent_config is None else agent_config
    if not isinstance(base, DDACVaRConfig):
        raise ValueError(f"agent_config must be a DDACVaRConfig, got {type(base).__name__}")
    run_recipe = dict(RUN_RECIPE if run_recipe is None else run_recipe)
    clash = sorted(set(run_recipe) & GRID_FIELDS)
    if clash:
        raise ValueError(f"the recipe may not set {clash}: the grid sets cases, agents and seeds")
    budget_fields = sorted(set(run_recipe) & {*vars(b), "eval_alpha"})
    if budget_fields:
        raise ValueError(
            f"the recipe may not set {budget_fields}: budgets live in thesis_rl.car.results.BUDGETS"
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
                        alpha=alpha,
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
    from ..agents.factory import ddacvar_config
    from .loop import CAR_AGENT_CONFIG

    agent = ddacvar_config(CAR_AGENT_CONFIG, **NESTED_AGENT)
    return car_grid(profile, seed, (("draft", 0.2),), (ALPHA,), agent, None, seeds)


def cruise_grid(profile: str, seed: int = 0, seeds: Sequence[int] | None = None) -> list:
    """The cruise option's runs: both agents on the draft Car at P = 1 × seeds, with
    :data:`CRUISE_AGENT` and :data:`CRUISE_RUN`."""
    from ..agents.factory import ddacvar_config
    from .loop import CAR_AGENT_CONFIG

    agent = ddacvar_config(CAR_AGENT_CONFIG, **CRUISE_AGENT)
    return car_grid(profile, seed, (("draft", 1.0),), ALPHAS, agent, CRUISE_RUN, seeds)


def static_grid(profile: str, seed: int = 0, seeds: Sequence[int] | None = None) -> list:
    """The static-CVaR agent's runs: :data:`STATIC_CASES` × α = 0.1 × seeds, with the grid's
    budget and the settings :data:`STATIC_AGENT` and :data:`STATIC_RUN`."""
    from ..agents.factory import ddacvar_config
    from .loop import CAR_AGENT_CONFIG

    agent = ddacvar_config(CAR_AGENT_CONFIG, **STATIC_AGENT)
    return car_grid(profile, seed, STATIC_CASES, (ALPHA,), agent, STATIC_RUN, seeds)


def runs_root(profile: str) -> Path | None:
    """Where the chapter's runs are cached: ``build/runs`` at smoke (tests), else ``runs/``."""
    return project_root() / "build" / "runs" if check_profile(profile) == "smoke" else None


# --------------------------------------------------------------------------------------------------
# Records and the results file
# --------------------------------------------------------------------------------------------------


def agent_name(alpha: float) -> str:
    """The thesis's name of a DDACVaR agent: "Mean" for α = 1, "CVaR" for α < 1."""
    if not 0.0 < alpha <= 1.0:
        raise ValueError(f"alpha must lie in (0, 1], got {alpha}")
    return "Mean" if alpha == 1.0 else "CVaR"


def run_params(run) -> CarParams:
    """The Car parameters a run trained and was evaluated on."""
    cfg = run.config
    return car_params(cfg["preset"], penalty_prob=cfg["penalty_prob"], max_steps=cfg["max_steps"])


def run_objective(config: Mapping[str, Any]) -> str:
    """What a run's actor optimised: "static" (the static CVaR on the augmented state), "nested"
    (the iterated-CVaR target) or "thesis" (the state-wise distorted expectation)."""
    from ..agents.factory import flat_settings

    agent_cfg = flat_settings(config.get("agent_config") or {})  # every option named
    if agent_cfg.get("objective") == "static":
        return "static"
    return "nested" if agent_cfg.get("target") == "nested" else "thesis"


def run_recipe(config: Mapping[str, Any]) -> str:
    """Which settings a run used besides its objective: "thesis" (``train.CAR_AGENT_CONFIG`` and
    the grid's run fields), "cruise" (the P = 1 option, :data:`CRUISE_AGENT`), else "variant"."""
    from ..agents.factory import flat_settings
    from .loop import CAR_AGENT_CONFIG, CarRunConfig

    agent_cfg = flat_settings(config.get("agent_config") or {})  # every option named
    for name in ("alpha", "objective", "target"):  # the objective has its own field
        agent_cfg.pop(name, None)
    base = flat_settings(CAR_AGENT_CONFIG)
    run_defaults = {f.name: f.default for f in dataclasses.fields(CarRunConfig)}
    own = set(GRID_FIELDS) | set(vars(BUDGETS["quick"])) | {"eval_alpha", "seed", "max_steps"}
    run_fields = {k: v for k, v in config.items() if k not in own and k in run_defaults}
    changed_run = {k: v for k, v in run_fields.items() if v != run_defaults[k]}
    changed = {k: v for k, v in agent_cfg.items() if k in base and _differs(v, base[k])}
    own_run = STATIC_RUN if run_objective(config) == "static" else RUN_RECIPE
    if not changed and changed_run == own_run:
        return "thesis"
    if changed == CRUISE_AGENT and changed_run == CRUISE_RUN:
        return "cruise"
    return "variant"


def _differs(a: Any, b: Any) -> bool:
    """Config values compared as stored (tuples come back from JSON as lists)."""
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return list(a) != list(b)
    return a != b


#: How a record's policy was chosen: the run's last policy, or the thesis's selected checkpoint.
SELECTIONS = ("final", "best")


def run_record(run, selection: str = "final") -> dict:
    """One record of the results file: a finished run's final evaluation (or, with
    ``selection="best"``, its selected checkpoint's re-evaluation) and its exact stats."""
    cfg = run.config
    if cfg.get("eval_alpha") != ALPHA:
        raise ValueError(
            f"run {run.path.name} reports CVaR at level {cfg.get('eval_alpha')}, the results file "
            f"needs {ALPHA}: train it with eval_alpha={ALPHA}"
        )
    if selection not in SELECTIONS:
        raise ValueError(f"selection must be one of {SELECTIONS}, got {selection!r}")
    summary = run.summary()
    if selection not in summary:
        raise ValueError(f"run {run.path.name} has no {selection!r} evaluation (no select_metric)")
    final = summary[selection]
    return {
        "preset": cfg["preset"],
        "P": cfg["penalty_prob"],
        "agent": agent_name(cfg["alpha"]),
        "alpha": cfg["alpha"],
        "objective": run_objective(cfg),
        "recipe": run_recipe(cfg),
        "selection": selection,
        "seed": cfg["seed"],
        "episodes": cfg["final_eval_episodes"],
        "mean": final["eval_mean"],
        "cvar_0.1": final["eval_cvar"],
        "speeding_steps": final["eval_speeding"],
        "transitions": final["eval_transitions"],
        "reached": final["eval_reached"],
        "exact_mean": final["exact_mean"],
        "exact_cvar_0.1": final["exact_cvar"],
        "total_steps": cfg["total_steps"],
        "run": run.path.name,
    }


def results_from_runs(runs: Iterable, profile: str) -> dict:
    """The results file's content: ``{"profile", "records"}``, one record per run for its final
    policy, followed by one for its selected checkpoint where the run kept one. Timings are left
    out, so that retraining the same runs writes the same file."""
    records = []
    for run in runs:
        records.append(run_record(run))
        if "best" in run.summary():
            records.append(run_record(run, "best"))
    return {"profile": check_profile(profile), "records": records}


def training_seconds(runs: Iterable) -> list[float]:
    """The training time of each run in seconds, as its summary recorded it (not in the results
    file: timings change from one machine and one regeneration to the next)."""
    return [float(r.summary()["train_seconds"]) for r in runs if "train_seconds" in r.summary()]


def results_path(profile: str) -> Path:
    """``results/car.json`` at quick and full; ``build/results/car.json`` at smoke (tests)."""
    return results_dir(profile) / "car.json"


def write_results(results: Mapping[str, Any], path: str | Path | None = None) -> Path:
    """Write the results atomically to ``path`` (default: :func:`results_path` of their profile)."""
    target = Path(path) if path is not None else results_path(results.get("profile", "quick"))
    return write_results_file(results, target, required=("profile", "records"))


def load_results(path: str | Path) -> dict:
    """Read a results file written by :func:`write_results`."""
    return read_results_file(
        path, "Car", "run notebooks/04_results_car.ipynb (profile quick) first"
    )


def _as_results(results: Mapping[str, Any] | str | Path) -> Mapping[str, Any]:
    """A results mapping, read from disk when given a path."""
    if isinstance(results, (str, Path)):
        return load_results(results)
    if not isinstance(results, Mapping) or "records" not in results:
        raise ValueError("pass a results mapping with a 'records' list, or the path of car.json")
    return results


#: Fields that records written before they existed lack, with the value those records had.
RECORD_DEFAULTS = {"objective": "thesis", "selection": "final", "recipe": "thesis"}


def select(records: Iterable[Mapping], **match: Any) -> list[dict]:
    """The records whose fields equal every ``match`` (floats compared to 1e-9), sorted by seed;
    a record without ``objective`` or ``selection`` counts as the thesis's final policy."""
    out = []
    for rec in records:
        ok = True
        for key, want in match.items():
            have = rec.get(key, RECORD_DEFAULTS.get(key))
            if isinstance(want, float) and isinstance(have, (int, float)):
                ok &= abs(have - want) < 1e-9
            else:
                ok &= have == want
        if ok:
            out.append(dict(rec))
    return sorted(out, key=lambda r: r.get("seed", 0))


def agent_points(
    results: Mapping[str, Any],
    preset: str,
    prob: float,
    exact: bool = True,
    objective: str = "thesis",
    selection: str = "final",
    recipe: str = "thesis",
) -> dict[str, list[tuple[float, float]]]:
    """Per agent, the (mean, CVaR_0.1) of every seed's final policy in one case: exact (from the
    policy's (T, n)) or, with ``exact=False``, the sampled evaluation's; ``objective`` and
    ``selection`` pick the records (a record without exact stats uses the sampled ones)."""
    keys = ("exact_mean", "exact_cvar_0.1") if exact else ("mean", "cvar_0.1")

    def point(r):
        if r[keys[0]] is None or r[keys[1]] is None:
            return float(r["mean"]), float(r["cvar_0.1"])
        return float(r[keys[0]]), float(r[keys[1]])

    return {
        agent: [
            point(r)
            for r in select(
                results["records"],
                preset=preset,
                P=prob,
                agent=agent,
                objective=objective,
                selection=selection,
                recipe=recipe,
            )
        ]  # fmt: skip
        for agent in ("Mean", "CVaR")
    }


def group_runs(runs: Iterable) -> dict[tuple[str, float, str], list]:
    """Runs grouped by (preset, P, agent name), each group sorted by seed."""
    groups: dict[tuple[str, float, str], list] = {}
    for run in runs:
        cfg = run.config
        key = (cfg["preset"], float(cfg["penalty_prob"]), agent_name(cfg["alpha"]))
        groups.setdefault(key, []).append(run)
    return {k: sorted(v, key=lambda r: r.config["seed"]) for k, v in groups.items()}


# --------------------------------------------------------------------------------------------------
# Reproduction checks and the README table
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Target:
    """One reproduction target: a per-seed predicate on a record, and an extra count to report."""

    P: float
    agent: str
    text: str
    passes: Callable[[Mapping], bool]
    extra_text: str
    extra: Callable[[Mapping], bool]
    preset: str = "draft"
    """The Car preset of the records it reads."""
    objective: str = "thesis"
    """The records' objective (:func:`run_objective`)."""
    selection: str = "final"
    """The records' selection: the final policy, or the thesis's selected checkpoint."""
    scored: bool = True
    """False for a case reported as measured, with no pass or fail."""
    recipe: str = "thesis"
    """The records' recipe (:func:`run_recipe`): the thesis's, or the cruise option."""


_EPS = 1e-6


#: The targets (this project's reading of the thesis's claims, see chapter 04).
def _reaches_fast(r: Mapping) -> bool:
    return r["transitions"] <= 21 + _EPS and r["mean"] >= 60 - _EPS


def _cruises(r: Mapping) -> bool:
    return r["speeding_steps"] <= _EPS and r["mean"] >= 10 - _EPS


def _cruises_optimally(r: Mapping) -> bool:
    return r["speeding_steps"] <= _EPS and r["mean"] >= 20 - _EPS


def _safe(cvar: float) -> Callable[[Mapping], bool]:
    return lambda r: r["speeding_steps"] < 0.5 and r["cvar_0.1"] >= cvar - _EPS


TARGETS: tuple[Target, ...] = (
    Target(
        0.0, "Mean", "reaches the goal in ≤ 21 transitions (return ≥ 60)", _reaches_fast,
        "return 70 (T = 20)", lambda r: r["mean"] >= 70 - _EPS,
    ),
    Target(
        0.0, "CVaR", "reaches the goal in ≤ 21 transitions (return ≥ 60)", _reaches_fast,
        "return 70 (T = 20)", lambda r: r["mean"] >= 70 - _EPS,
    ),
    Target(
        1.0, "Mean", "never speeds, return ≥ 10", _cruises,
        "return 20 (T = 25)", _cruises_optimally, selection="best",
    ),
    Target(
        1.0, "CVaR", "never speeds, return ≥ 10", _cruises,
        "return 20 (T = 25)", _cruises_optimally, selection="best",
    ),
    Target(
        1.0, "Mean", "never speeds, return ≥ 10", _cruises,
        "return 20 (T = 25)", _cruises_optimally, selection="best", recipe="cruise",
    ),
    Target(
        1.0, "CVaR", "never speeds, return ≥ 10", _cruises,
        "return 20 (T = 25)", _cruises_optimally, selection="best", recipe="cruise",
    ),
    Target(
        0.2, "Mean", "speeds ≥ 8 steps/episode, mean ≥ 15",
        lambda r: r["speeding_steps"] >= 8 - _EPS and r["mean"] >= 15 - _EPS,
        "full throttle (T = 20)", lambda r: r["transitions"] <= 20 + _EPS,
    ),
    Target(
        0.2, "CVaR", "reported as measured (thesis: μ 0, CVaR_0.1 0)", _safe(10.0),
        "CVaR_0.1 = 20 (the optimum)", lambda r: r["cvar_0.1"] >= 20 - _EPS, scored=False,
    ),
    Target(
        0.2, "CVaR", "speeds < 0.5 steps/episode, CVaR_0.1 ≥ 0", _safe(0.0),
        "CVaR_0.1 = 20 (the optimum)", lambda r: r["cvar_0.1"] >= 20 - _EPS, objective="static",
    ),
    Target(
        0.2, "Mean", "arrives in every evaluation episode, mean ≥ 60",
        lambda r: r["reached"] >= 1.0 - _EPS and r["mean"] >= 60 - _EPS,
        "full throttle (T = 23)", lambda r: r["transitions"] <= 23 + _EPS, preset="final",
    ),
    Target(
        0.2, "CVaR", "reported as measured (thesis: μ 60, CVaR_0.1 60)", _safe(50.0),
        "CVaR_0.1 = 70 (the optimum)", lambda r: r["cvar_0.1"] >= 70 - _EPS, preset="final",
        scored=False,
    ),
    Target(
        0.2, "CVaR", "no speeding, CVaR_0.1 ≥ 50", _safe(50.0),
        "CVaR_0.1 = 70 (the optimum)", lambda r: r["cvar_0.1"] >= 70 - _EPS, preset="final",
        objective="static",
    ),
)  # fmt: skip


def target_case(t: Target) -> str:
    """A target's case as the tables name it, e.g. "draft, P = 0.2, CVaR (static)"."""
    tags = [t.objective] if t.objective != "thesis" else []
    tags += ["cruise option"] if t.recipe == "cruise" else []
    tags += ["selected checkpoint"] if t.selection == "best" else []
    suffix = f" ({', '.join(tags)})" if tags else ""
    return f"{t.preset}, P = {t.P:g}, {t.agent}{suffix}"


def reproduction_checks(
    results: Mapping[str, Any] | str | Path,
    preset: str | None = "draft",
    min_fraction: float = 0.8,
) -> list[dict]:
    """Pass/fail of every target of ``preset`` (None: all) with "k/n seeds"; a case passes if
    ≥ ⌈min_fraction·n⌉ seeds do. A target reported as measured has ``passed`` None."""
    if not 0.0 < min_fraction <= 1.0:
        raise ValueError(f"min_fraction must lie in (0, 1], got {min_fraction}")
    results = _as_results(results)
    out = []
    for t in TARGETS:
        if preset is not None and t.preset != preset:
            continue
        recs = select(results["records"], preset=t.preset, P=t.P, agent=t.agent,
                      objective=t.objective, selection=t.selection, recipe=t.recipe)  # fmt: skip
        n = len(recs)
        k = sum(bool(t.passes(r)) for r in recs)
        extra = sum(bool(t.extra(r)) for r in recs)
        need = math.ceil(min_fraction * n - 1e-9)
        out.append(
            {
                "case": target_case(t),
                "target": t.text,
                "seeds": f"{k}/{n} seeds",
                "passing": k,
                "n": n,
                "passed": (n > 0 and k >= need) if t.scored else None,
                "extra": f"{extra}/{n}: {t.extra_text}",
            }
        )
    return out


def checks_table(checks: Sequence[Mapping]) -> str:
    """The checks as a markdown table: case | target | seeds passing | also | result."""
    lines = ["| case | target | seeds passing | also | result |", "|---|---|---|---|---|"]
    for c in checks:
        verdict = {True: "pass", False: "FAIL", None: "reported"}[c["passed"]]
        lines.append(f"| {c['case']} | {c['target']} | {c['seeds']} | {c['extra']} | {verdict} |")
    return "\n".join(lines)


def case_params(preset: str, prob: float) -> CarParams:
    """The task's parameters for a case (the 400-step limit of the thesis)."""
    return car_params(preset, penalty_prob=prob)


def exact_optimum(preset: str, prob: float, agent: str, alpha: float = ALPHA) -> dict:
    """The open-loop plan the agent's objective prefers: the mean for "Mean", CVaR_α for "CVaR"."""
    objective = {"Mean": "mean", "CVaR": "cvar"}.get(agent)
    if objective is None:
        raise ValueError(f"agent must be 'Mean' or 'CVaR', got {agent!r}")
    return optimal_plan(case_params(preset, prob), objective, alpha)


def results_table(
    results: Mapping[str, Any] | str | Path, cases: Sequence[tuple[str, float]] = CASES
) -> str:
    """The README table "case | exact optimum | thesis | this project" (markdown) from results.

    This project: mean ± std over seeds of the final policies' mean, CVaR_0.1 and speeding steps.
    """
    results = _as_results(results)
    lines = [
        "| case | exact optimum | thesis | this project |",
        "|---|---|---|---|",
    ]
    for preset, prob in cases:
        for agent in ("Mean", "CVaR"):
            opt = exact_optimum(preset, prob, agent)
            best = f"μ {opt['mean']:.1f}, CVaR {opt['cvar']:.1f} (T {opt['T']}, n {opt['n']})"
            thesis = THESIS_REPORTED.get((preset, prob, agent), {}).get("text", "–")
            recs = select(results["records"], preset=preset, P=prob, agent=agent,
                          objective="thesis", selection="final", recipe="thesis")  # fmt: skip
            if recs:
                ours = (
                    f"μ {mean_std_text([r['mean'] for r in recs])}, "
                    f"CVaR {mean_std_text([r['cvar_0.1'] for r in recs])}, "
                    f"speeding {mean_std_text([r['speeding_steps'] for r in recs])} "
                    f"({len(recs)} seeds)"
                )
            else:
                ours = "not run"
            lines.append(f"| {preset}, P = {prob:g}, {agent} | {best} | {thesis} | {ours} |")
    return "\n".join(lines)


def summary_table(results: Mapping[str, Any] | str | Path, min_fraction: float = 0.8) -> str:
    """One row per target (:data:`TARGETS`): case | exact optimum | thesis | this project |
    target met, the README's results table. The exact optimum is the plan the agent's objective
    prefers (the CVaR-optimal plan for both CVaR agents: the static optimum over history-dependent
    policies is the same plan, :func:`thesis_rl.envs.car.static_cvar_optimum`); this project is
    the mean ± std over seeds of the records the target reads."""
    results = _as_results(results)
    checks = reproduction_checks(results, preset=None, min_fraction=min_fraction)
    lines = [
        "| case | exact optimum | thesis | this project | target met |",
        "|---|---|---|---|---|",
    ]
    for t, c in zip([t for t in TARGETS], checks, strict=True):
        opt = exact_optimum(t.preset, t.P, t.agent)
        best = f"μ {opt['mean']:.0f}, CVaR {opt['cvar']:.1f} (T {opt['T']}, n {opt['n']})"
        thesis = THESIS_REPORTED.get((t.preset, t.P, t.agent), {}).get("text", "–")
        if t.objective != "thesis":
            thesis = "–"
        recs = select(results["records"], preset=t.preset, P=t.P, agent=t.agent,
                      objective=t.objective, selection=t.selection, recipe=t.recipe)  # fmt: skip
        if recs:
            ours = (
                f"μ {mean_std_text([r['mean'] for r in recs])}, "
                f"CVaR {mean_std_text([r['cvar_0.1'] for r in recs])}, "
                f"speeding {mean_std_text([r['speeding_steps'] for r in recs])}"
            )
        else:
            ours = "not run"
        if c["passed"] is None:
            met = "reported as measured"
        else:
            met = f"{'yes' if c['passed'] else 'no'}: {c['passing']}/{c['n']} seeds, {t.text}"
        lines.append(f"| {c['case']} | {best} | {thesis} | {ours} | {met} |")
    return "\n".join(lines)


# --------------------------------------------------------------------------------------------------
# What the critic learns: the discounted return distribution
# --------------------------------------------------------------------------------------------------


def discounted_return_distribution(
    policy_fn: PolicyFn,
    params: CarParams,
    gamma: float,
    max_exact: int = 16,
    n_samples: int = 200_000,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray, bool]:
    """Law of G = Σ_t γ^t r_t from x0 under a deterministic policy: values, probs and whether exact.

    The trajectory fixes the arrival T and the speeding transitions S; the return is
    Σ_{t<T} γ^t R_ts + γ^{T−1} R_F [reached] + Σ_{t∈S} γ^t R_v B_t, independent B_t ~ Bernoulli(P)
    (the discounted form of draft eq. 6.1's binomial return; for γ = 1 it is R_F − 10T + R_v·K).
    The 2^|S| atoms are enumerated (equal values merged) when |S| ≤ ``max_exact`` or P ∈ {0, 1};
    otherwise ``n_samples`` seeded Monte Carlo draws stand in for them.
    """
    if not 0.0 < gamma <= 1.0:
        raise ValueError(f"gamma must lie in (0, 1], got {gamma}")
    traj = trajectory(policy_fn, params)
    speeding = traj["v"][1:] > params.speed_limit + params.tol  # (T,) v' after each transition
    return _discounted_law(
        traj["T"], traj["reached"], speeding, params, gamma, max_exact, n_samples, seed
    )


def _discounted_law(
    T: int,
    reached: bool,
    speeding: np.ndarray,
    params: CarParams,
    gamma: float,
    max_exact: int = 16,
    n_samples: int = 200_000,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray, bool]:
    """The law of :func:`discounted_return_distribution` from a trajectory's arrival ``T``,
    ``reached`` and speeding flags per transition ``speeding`` (T,)."""
    discounts = gamma ** np.arange(T)  # (T,)
    base = params.step_reward * discounts.sum()
    if reached:
        base += params.goal_reward * discounts[T - 1]
    fines = params.speed_penalty * discounts[np.asarray(speeding, dtype=bool)]  # (n,)
    p = params.penalty_prob
    if p in (0.0, 1.0) or fines.size == 0:
        return np.array([base + p * fines.sum()]), np.array([1.0]), True
    if fines.size <= max_exact:
        values, probs = np.array([base]), np.array([1.0])
        for fine in fines:
            values = np.concatenate([values, values + fine])  # (2m,)
            probs = np.concatenate([probs * (1.0 - p), probs * p])  # (2m,)
            values, inverse = np.unique(np.round(values, 9), return_inverse=True)
            probs = np.bincount(inverse, weights=probs)
        return values, probs, True
    rng = np.random.default_rng(seed)
    samples = np.full(n_samples, base)  # (M,)
    for fine in fines:  # one column at a time: a never-arriving policy may speed 400 times
        samples += fine * (rng.random(n_samples) < p)
    return np.sort(samples), np.full(n_samples, 1.0 / n_samples), False


def discounted_plan_cvar(
    actions: np.ndarray, params: CarParams, gamma: float, alpha: float = ALPHA
) -> float:
    """CVaR_α of the discounted return of an open-loop plan from x0 (what an exact critic gives)."""
    values, probs, _ = discounted_return_distribution(plan_policy(actions), params, gamma)
    return exact_stats(values, probs, alpha)[1]


def critic_quantile_data(agent, params: CarParams, n_levels: int = 200) -> dict:
    """The critic's Z(x0, μ(x0); τ) on midpoint levels against the exact discounted law of μ; W1.

    W1 = ∫_0^1 |Z(x0, μ(x0); τ) − F^{-1}(τ)| dτ by the midpoint rule (thesis eq. 4.8), with F the
    law of the discounted return (γ of the agent), the quantity the critic is trained on.
    """
    from .evaluate import critic_quantiles_at_start

    gamma = float(agent.config.gamma)
    values, probs, exact = discounted_return_distribution(agent.act, params, gamma)
    taus = quantile_midpoints(n_levels)  # (n_levels,)
    learned = np.asarray(critic_quantiles_at_start(agent, params, taus), dtype=float)  # (n_levels,)
    target = quantile_function(values, probs, taus)  # (n_levels,)
    return {
        "taus": taus,
        "learned": learned,
        "exact": target,
        "values": values,
        "probs": probs,
        "exact_law": exact,
        "gamma": gamma,
        "w1": float(np.mean(np.abs(learned - target))),
    }


def final_returns(run, agent, n_episodes: int | None = None) -> np.ndarray:
    """Returns of ``n_episodes`` (default: the run's final evaluation size) noise-free episodes."""
    n = int(n_episodes or run.config["final_eval_episodes"])
    seed = int(np.random.SeedSequence([run.config["seed"], 11]).generate_state(1)[0])
    return np.asarray(rollout_policy(agent.act, run_params(run), n, seed)["returns"], dtype=float)


# --------------------------------------------------------------------------------------------------
# Aggregation over seeds
# --------------------------------------------------------------------------------------------------


def trajectory_bands(trajs: Sequence[Mapping[str, np.ndarray]]) -> dict[str, dict[str, np.ndarray]]:
    """Per step mean and std over seeds of x, v (length T+1) and a (length T); NaN once all ended.

    Episodes end at different steps; a seed counts at step k while its episode is still running,
    so ``count[k]`` tells how many seeds each value averages.
    """
    if not trajs:
        raise ValueError("trajectory_bands needs at least one trajectory")
    out = {}
    for key in ("x", "v", "a"):
        rows = [np.asarray(t[key], dtype=float) for t in trajs]
        length = max(r.size for r in rows)
        padded = np.full((len(rows), length), np.nan)  # (S, L)
        for i, r in enumerate(rows):
            padded[i, : r.size] = r
        count = np.sum(~np.isnan(padded), axis=0)  # (L,)
        with np.errstate(invalid="ignore"):
            mean = np.nansum(padded, axis=0) / count  # (L,)
            std = np.sqrt(np.nansum((padded - mean) ** 2, axis=0) / count)  # (L,)
        out[key] = {"step": np.arange(length), "mean": mean, "std": std, "count": count}
    return out


# --------------------------------------------------------------------------------------------------
# Figures (one function each; only plots.save_figure writes files)
# --------------------------------------------------------------------------------------------------


def _color(label: str) -> str:
    for name in ("static", "nested"):  # "CVaR (static)" is the static agent's colour
        if name in label:
            return AGENT_COLORS[name]
    for name, color in AGENT_COLORS.items():
        if label.startswith(name):
            return color
    return COLORS["learned"]


def plot_trajectories(
    groups: Mapping[str, Sequence[Mapping[str, np.ndarray]]],
    params: CarParams,
    references: Mapping[str, Mapping[str, np.ndarray]] | None = None,
    title: str = "",
) -> plt.Figure:
    """Position, velocity and acceleration against the step for each agent (mean ± std over seeds),
    with the goal, the speed limit and reference plans (e.g. the exact optima) dashed."""
    fig, axes = plt.subplots(3, 1, figsize=(5.5, 5.6), sharex=True)
    styles = ["--", ":", "-."]
    for i, (name, traj) in enumerate((references or {}).items()):
        for ax, key in zip(axes, ("x", "v", "a"), strict=True):
            y = np.asarray(traj[key], dtype=float)
            kw = dict(color=COLORS["exact"], lw=1.0, ls=styles[i % 3], label=name)
            if key == "a":
                ax.step(np.arange(y.size), y, where="post", **kw)
            else:
                ax.plot(np.arange(y.size), y, **kw)
    for label, trajs in groups.items():
        bands = trajectory_bands(trajs)
        color = _color(label)
        n = len(trajs)
        for ax, key in zip(axes, ("x", "v", "a"), strict=True):
            b = bands[key]
            text = f"{label} ({n} seed{'s' if n != 1 else ''})"
            if key == "a":
                ax.step(b["step"], b["mean"], where="post", color=color, label=text)
                ax.fill_between(
                    b["step"],
                    b["mean"] - b["std"],
                    b["mean"] + b["std"],
                    step="post",
                    color=color,
                    alpha=0.2,
                    lw=0,
                )
            else:
                ax.plot(b["step"], b["mean"], color=color, label=text)
                ax.fill_between(
                    b["step"],
                    b["mean"] - b["std"],
                    b["mean"] + b["std"],
                    color=color,
                    alpha=0.2,
                    lw=0,
                )
    for ax, y, text in (
        (axes[0], params.x_goal, "goal"),
        (axes[1], params.speed_limit, "speed limit"),
    ):
        ax.axhline(y, color="0.5", lw=0.8, ls=":")
        ax.annotate(
            text, (0, y), xytext=(2, 2), textcoords="offset points", fontsize=8, color="0.4"
        )
    axes[0].set(ylabel="position x [m]")
    axes[1].set(ylabel="velocity v [m/ts]")
    axes[2].set(ylabel="acceleration a", xlabel="step", ylim=(-1.1, 1.1))
    handles, labels = axes[0].get_legend_handles_labels()
    legend = fig.legend(
        handles, labels, loc="upper center", ncol=2, bbox_to_anchor=(0.5, 1.0), title=title or None
    )
    legend.get_title().set_fontsize(10)
    rows = math.ceil(len(labels) / 2) + (1 if title else 0)
    fig.tight_layout(rect=(0, 0, 1, 1 - 0.04 * rows))
    return fig


def plot_training_curve(
    groups: Mapping[str, Sequence[Sequence[Mapping]]],
    key: str,
    ylabel: str,
    total_steps: int,
    title: str = "",
    hlines: Sequence[tuple[float, str, str]] = (),
    warmup_steps: int | None = None,
    n_grid: int = 200,
) -> plt.Figure:
    """A metric against environment steps for each agent: mean ± 1 std over seeds (each seed held at
    its last evaluation), with horizontal reference lines ``(y, label, colour)``."""
    fig, ax = plt.subplots()
    grid = np.linspace(0.0, float(total_steps), n_grid)  # (G,)
    for y, text, color in hlines:
        ax.axhline(y, color=color, lw=1.0, ls="--", label=text)
    for label, rows_per_seed in groups.items():
        mean, std, count = mean_std_over_seeds(align_metric(rows_per_seed, key, grid))
        color = _color(label)
        n = len(rows_per_seed)
        ax.plot(grid, mean, color=color, label=f"{label} ({n} seed{'s' if n != 1 else ''})")
        ax.fill_between(grid, mean - std, mean + std, color=color, alpha=0.2, lw=0)
    if warmup_steps:
        ax.axvline(warmup_steps, color="0.6", lw=0.8, ls=":")
        ax.annotate(
            "end of warm-up",
            (warmup_steps, 1.0),
            xycoords=("data", "axes fraction"),
            xytext=(3, -10),
            textcoords="offset points",
            fontsize=8,
            color="0.4",
        )
    ax.set(xlabel="environment steps", ylabel=ylabel, title=title)
    ax.legend(loc="best")
    fig.tight_layout()
    return fig


def lattice_step(values: np.ndarray, default: float = 10.0) -> float:
    """The spacing of the lattice integer-valued returns lie on: the gcd of their differences
    (Car returns are R_F·[arrived] + R_ts·T + R_v·k); ``default`` for one value or non-integers."""
    unique = np.unique(np.asarray(values, dtype=float))
    if unique.size < 2 or not np.allclose(unique, np.round(unique)):
        return float(default)
    return float(np.gcd.reduce(np.diff(np.round(unique)).astype(np.int64)))


def histogram_bins(
    returns: Sequence[np.ndarray], width: float | None = None, max_bins: int = 80
) -> np.ndarray:
    """Bin edges centred on the returns' lattice (spacing ``width``, default :func:`lattice_step`),
    widened by whole lattice steps to at most ``max_bins`` bins over the pooled range."""
    pooled = np.concatenate([np.asarray(r, dtype=float).reshape(-1) for r in returns])
    if pooled.size == 0:
        raise ValueError("histogram_bins needs at least one return")
    step = float(width) if width is not None else lattice_step(pooled)
    if step <= 0:
        raise ValueError(f"the bin width must be > 0, got {step}")
    lo, hi = float(pooled.min()), float(pooled.max())
    w = step * max(1, math.ceil((hi - lo) / (step * max_bins)))
    start = w * math.floor(lo / w) - w / 2
    stop = w * math.ceil(hi / w) + w / 2
    return np.arange(start, stop + w / 2, w)


def plot_return_histogram(
    returns: Mapping[str, np.ndarray], alpha: float = ALPHA, title: str = ""
) -> plt.Figure:
    """Histograms of the final policies' evaluation returns per agent (bars side by side on the
    return lattice), with each agent's mean (solid) and CVaR_α (dashed)."""
    from ..risk import cvar

    fig, ax = plt.subplots()
    arrays = [np.asarray(r, dtype=float).reshape(-1) for r in returns.values()]
    bins = histogram_bins(arrays)
    colors = [_color(label) for label in returns]
    labels = []
    for label, r, color in zip(returns, arrays, colors, strict=True):
        mean, tail = float(r.mean()), float(cvar(r, alpha))
        labels.append(f"{label}: μ = {mean:.1f}, CVaR$_{{{alpha:g}}}$ = {tail:.1f}")
        ax.axvline(mean, color=color, lw=1.2)
        ax.axvline(tail, color=color, lw=1.2, ls="--")
    ax.hist(arrays, bins=bins, color=colors, label=labels, alpha=0.85)
    ax.set(xlabel="return", ylabel="episodes", title=title)
    ax.legend(loc="upper left", title="solid: mean, dashed: CVaR", title_fontsize=8)
    fig.tight_layout()
    return fig


def plot_frontier(
    points: Sequence[Mapping[str, float]],
    agents: Mapping[str, Sequence[tuple[float, float]]],
    thesis: Mapping[str, tuple[float, float]] | None = None,
    alpha: float = ALPHA,
    title: str = "",
    hlines: Sequence[tuple[float, str]] = (),
) -> plt.Figure:
    """The exact risk–return frontier (mean vs CVaR_α of every optimal arrival (T, n)) with each
    trained agent's final point (agents at the same point side by side, shifted a little in the
    mean); points far off the frontier are drawn hollow in the lower-left corner. ``hlines``:
    reference levels of CVaR_α ``(value, label)``, drawn dotted."""
    fig, ax = plt.subplots(figsize=(7.0, 3.6))
    fm = np.array([p["mean"] for p in points], dtype=float)
    fc = np.array([p["cvar"] for p in points], dtype=float)
    ax.plot(fm, fc, ":o", color=COLORS["exact"], ms=4, lw=0.8, label="exact frontier (T, n)")
    for i, p in enumerate(points):
        ax.annotate(
            f"{p['T']},{p['n']}",
            (p["mean"], p["cvar"]),
            xytext=(4, 3) if i % 2 else (4, -10),
            textcoords="offset points",
            fontsize=7,
            color="0.35",
        )
    known = [
        np.concatenate([fm, [v[0] for v in (thesis or {}).values()]]),
        np.concatenate([fc, [v[1] for v in (thesis or {}).values()]]),
    ]
    span = max(np.ptp(known[0]), np.ptp(known[1]), 20.0)
    all_pts = [pt for pts in agents.values() for pt in pts]
    near = [pt for pt in all_pts if min(pt) >= min(known[0].min(), known[1].min()) - 0.5 * span]
    xs = np.concatenate([known[0], [pt[0] for pt in near]])
    ys = np.concatenate([known[1], [pt[1] for pt in near]])
    pad = 0.08 * span
    xlim = (xs.min() - pad, xs.max() + pad)
    ylim = (ys.min() - pad, ys.max() + pad)
    for j, (label, pts) in enumerate(agents.items()):
        color = _color(label)
        arr = np.asarray(pts, dtype=float).reshape(-1, 2)  # (S, 2)
        inside = (arr[:, 0] >= xlim[0]) & (arr[:, 1] >= ylim[0])
        seeds = f"{len(arr)} seed{'s' if len(arr) != 1 else ''}"
        if inside.any():
            # Seeds that found the same policy share a point: one marker, labelled with the count.
            where, counts = np.unique(np.round(arr[inside], 6), axis=0, return_counts=True)
            # agents that found the same policy are set side by side, a little apart in the mean
            where = where + [0.015 * span * (j - (len(agents) - 1) / 2), 0.0]
            ax.scatter(
                where[:, 0],
                where[:, 1],
                color=color,
                s=24 + 8 * (counts - 1),
                alpha=0.85,
                zorder=3,
                label=f"{label} agents ({seeds})",
            )
            for (m, c), k in zip(where, counts, strict=True):
                if k > 1:
                    ax.annotate(
                        f"×{k}",
                        (m, c),
                        xytext=(-6, 5),
                        textcoords="offset points",
                        fontsize=7,
                        color=color,
                        ha="right",
                    )
        if (~inside).any():
            # Far points (a car that never arrives returns about -4000) sit on the lower-left edge,
            # one agent beside the other.
            corner = (xlim[0] + pad * (0.5 + 0.7 * j), ylim[0] + pad / 2)
            far = int((~inside).sum())
            ax.scatter(
                [corner[0]],
                [corner[1]],
                facecolor="none",
                edgecolor=color,
                s=36,
                zorder=3,
                label=f"{label} agents ({seeds}): {far} off the axes, drawn at the corner",
            )
    for i, (value, text) in enumerate(hlines):
        ax.axhline(value, color="0.45", lw=0.8, ls=(0, (1, 2 + i)), label=text, zorder=1)
    for label, (m, c) in (thesis or {}).items():
        ax.scatter(
            [m],
            [c],
            marker="*",
            s=90,
            facecolor="none",
            edgecolor=_color(label),
            zorder=4,
            label=f"thesis: {label}",
        )
    ax.set(
        xlim=xlim,
        ylim=ylim,
        xlabel="mean return",
        ylabel=f"CVaR$_{{{alpha:g}}}$ of the return",
        title=title,
    )
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    return fig


def plot_critic_quantiles(panels: Mapping[str, Sequence[Mapping[str, Any]]]) -> plt.Figure:
    """Per agent: the critic's quantile function at x0 against the exact (discounted) one of its
    own policy, for the first seed, with W1 for that seed and over all seeds."""
    fig, axes = plt.subplots(
        1, len(panels), figsize=(5.5 * max(1, len(panels)) / 1.6, 3.2), squeeze=False, sharey=True
    )
    for ax, (label, datas) in zip(axes[0], panels.items(), strict=True):
        first = datas[0]
        color = _color(label)
        ax.plot(first["taus"], first["learned"], color=color, label="critic Z(x0, μ(x0); τ)")
        ax.step(
            first["taus"],
            first["exact"],
            where="mid",
            color=COLORS["exact"],
            lw=1.0,
            ls="--",
            label="exact, discounted",
        )
        w1s = np.array([d["w1"] for d in datas])
        text = f"W1 = {first['w1']:.2f}"
        if len(datas) > 1:
            text += f"\nover {len(datas)} seeds: {w1s.mean():.2f} ± {w1s.std():.2f}"
        ax.set(xlabel="level τ", title=f"{label} agent (γ = {first['gamma']:g})")
        legend = ax.legend(loc="best", title=text)
        legend.get_title().set_fontsize(8)
    axes[0, 0].set_ylabel("return at the start state")
    fig.tight_layout()
    return fig


def frontier_table(points: Sequence[Mapping[str, float]]) -> str:
    """The exact frontier as a markdown table: T | n | mean | CVaR_0.1."""
    lines = ["| T | n | mean | CVaR_0.1 |", "|---|---|---|---|"]
    lines += [f"| {p['T']} | {p['n']} | {p['mean']:.2f} | {p['cvar']:.2f} |" for p in points]
    return "\n".join(lines)


def _first_then_laws(
    policy_fn: PolicyFn, params: CarParams, first: np.ndarray, gamma: float
) -> list[tuple[np.ndarray, np.ndarray, bool]]:
    """The discounted return law from (x0, v0) of "action ``first[i]`` now, then ``policy_fn``" for
    every i, from one batched noise-free rollout (the fines never move the car)."""
    m = len(first)
    env = BatchedCar(dataclasses.replace(params, penalty_prob=0.0), m, seed=0)
    _reset_policy(policy_fn)
    obs = env.reset()
    speeding = np.zeros((params.max_steps, m), dtype=bool)  # (max_steps, m)
    reached = np.zeros(m, dtype=bool)
    t = 0
    while not env.all_done:
        act = first if t == 0 else np.asarray(policy_fn(obs), dtype=np.float64).reshape(m)
        obs, _, terminated, _, info = env.step(act)
        speeding[t] = info["speeding"]
        reached |= terminated
        t += 1
    return [
        _discounted_law(int(env.steps[i]), bool(reached[i]), speeding[: env.steps[i], i], params,
                        gamma)
        for i in range(m)
    ]  # fmt: skip


def _deviation_scores(
    policy_fn: PolicyFn,
    params: CarParams,
    alpha: float,
    gamma: float,
    actions: Sequence[float],
    max_states: int | None = None,
):
    """For each state (x_t, v_t) on the trajectory of ``policy_fn`` (the first ``max_states``): t,
    x, v, the policy's action, the exact CVaR_α of the discounted return-to-go of that action then
    the policy, and the same for each of ``actions`` (len(actions),)."""
    traj = trajectory(policy_fn, params)
    acts = np.asarray(actions, dtype=np.float64).reshape(-1)  # (m,)
    n_states = traj["T"] if max_states is None else min(traj["T"], max_states)
    for t in range(n_states):
        x, v = float(traj["x"][t]), float(traj["v"][t])
        start = dataclasses.replace(params, x0=x, v0=v, max_steps=params.max_steps - t)
        own = float(traj["a"][t])
        laws = _first_then_laws(policy_fn, start, np.concatenate([[own], acts]), gamma)
        cvars = np.array([exact_stats(values, probs, alpha)[1] for values, probs, _ in laws])
        yield t, x, v, own, float(cvars[0]), cvars[1:]


def one_step_deviations(
    policy_fn: PolicyFn,
    params: CarParams,
    alpha: float = ALPHA,
    gamma: float = 0.99,
    actions: Sequence[float] = tuple(np.linspace(-1.0, 1.0, 21)),
) -> list[dict[str, float]]:
    """Is ``policy_fn`` a resting point of the state-wise CVaR-greedy actor along its own trajectory?

    At every state (x_t, v_t) the policy visits, the exact CVaR_α of the discounted return-to-go of
    "action a now, then the policy" is computed for each a in ``actions`` and for the policy's own
    action μ(x_t) (the quantity the DDACVaR actor ascends, with an exact critic). Rows: t, x, v, the
    policy's action and its CVaR, the best deviation and its CVaR; ``gain`` > 0 means a one-step
    deviation would improve the CVaR of the return-to-go at that state.
    """
    rows = []
    for t, x, v, own, own_cvar, scores in _deviation_scores(
        policy_fn, params, alpha, gamma, actions
    ):
        best = int(np.argmax(scores))
        rows.append(
            {"t": t, "x": x, "v": v, "action": own, "cvar": own_cvar,
             "best_action": float(actions[best]), "best_cvar": float(scores[best]),
             "gain": float(scores[best]) - own_cvar}
        )  # fmt: skip
    return rows


def critic_deviations(
    agent,
    params: CarParams,
    alpha: float | None = None,
    actions: Sequence[float] = tuple(np.linspace(-1.0, 1.0, 11)),
    n_levels: int = 16,
    max_states: int = 30,
) -> list[dict[str, float]]:
    """Does a trained agent's critic see what one-step deviations from its own policy are worth?

    Along the agent's noise-free trajectory, at each state the critic's CVaR_α of "action a now,
    then μ" (``n_levels`` midpoints of [0, α], return units) is set beside the exact CVaR_α of the
    discounted return-to-go of the same, for the agent's own action and for each a in ``actions``.
    ``alpha`` defaults to the agent's own (1 for the Mean agent: the mean); γ is the agent's. Only
    the first ``max_states`` states are visited (a policy that never arrives has 400).
    Rows: t, x, v, ``action`` = μ(x_t), ``cvar`` and ``critic_cvar`` of it, the exact best deviation
    ``best_action`` and its ``gain`` over μ(x_t), and the critic's ``critic_best_action`` and
    ``critic_gain``. A learner whose critic is right gets its gains from the critic; one whose
    critic is right but whose policy does not follow it has an actor problem.
    """
    if not hasattr(agent, "action_quantiles"):
        raise ValueError("critic_deviations needs a distributional agent (DDACVaR)")
    alpha = float(agent.config.alpha if alpha is None else alpha)
    if not 0.0 < alpha <= 1.0:
        raise ValueError(f"alpha must lie in (0, 1], got {alpha}")
    if n_levels < 1 or max_states < 1:
        raise ValueError(f"n_levels and max_states must be positive, got {n_levels}, {max_states}")
    gamma = float(agent.config.gamma)
    levels = alpha * quantile_midpoints(n_levels)  # (n_levels,)
    acts = np.asarray(actions, dtype=np.float64).reshape(-1)  # (m,)
    rows = []
    for t, x, v, own, own_cvar, scores in _deviation_scores(
        agent.act, params, alpha, gamma, acts, max_states
    ):
        tried = np.concatenate([[own], acts])[:, None]  # (m + 1, 1)
        obs = np.tile([x, v], (len(tried), 1))  # (m + 1, 2)
        critic = agent.action_quantiles(obs, tried, levels).mean(axis=1)  # (m + 1,)
        best, critic_best = int(np.argmax(scores)), int(np.argmax(critic[1:]))
        rows.append(
            {"t": t, "x": x, "v": v, "action": own, "cvar": own_cvar,
             "critic_cvar": float(critic[0]), "best_action": float(acts[best]),
             "gain": float(scores[best]) - own_cvar, "critic_best_action": float(acts[critic_best]),
             "critic_gain": float(critic[1 + critic_best] - critic[0])}
        )  # fmt: skip
    return rows


def deviation_summary(rows: Sequence[Mapping[str, float]], threshold: float = 1.0) -> dict:
    """Counts over the rows of :func:`critic_deviations`: the states, the critic's mean absolute and
    mean signed error at the policy's own action, the states where a one-step deviation gains more
    than ``threshold`` exactly (``improvable``), those of them where the critic also shows a gain
    above ``threshold`` (``seen``), and the states where the critic shows such a gain that is not
    there (``false``)."""
    if not rows:
        raise ValueError("deviation_summary needs at least one row")
    err = np.array([r["critic_cvar"] - r["cvar"] for r in rows])  # (n,)
    gain = np.array([r["gain"] for r in rows]) > threshold  # (n,)
    seen = np.array([r["critic_gain"] for r in rows]) > threshold  # (n,)
    return {
        "states": len(rows),
        "mean_abs_error": float(np.abs(err).mean()),
        "mean_error": float(err.mean()),
        "improvable": int(gain.sum()),
        "seen": int((gain & seen).sum()),
        "false": int((~gain & seen).sum()),
    }
