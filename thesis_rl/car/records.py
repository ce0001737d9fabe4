"""The Car's results: one record per finished run, the results file, and how chapters select them.

A record is a finished run's final policy's evaluation (or, with ``selection="best"``, the thesis's
selected checkpoint's re-evaluation) with the policy's exact statistics; it names the run's case,
agent, ``objective`` (:func:`run_objective`), ``recipe`` (:func:`run_recipe`) and ``selection``.
``results/car.json`` (``build/results/car.json`` at profile smoke) holds every record of chapter
04's runs; timings stay out of it, so that retraining the same runs writes the same file.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from .._io import read_results_file, write_results_file
from ..agents.factory import flat_settings
from ..envs.car import CarParams, car_params, rollout_policy
from ..paths import check_profile, results_dir
from .grid import (
    ALPHA,
    CAR_AGENT_CONFIG,
    CRUISE_AGENT,
    CRUISE_RUN,
    GRID_FIELDS,
    RUN_RECIPE,
    STATIC_RUN,
    budget,
)
from .loop import CarRunConfig

#: How a record's policy was chosen: the run's last policy, or the thesis's selected checkpoint.
SELECTIONS = ("final", "best")
#: Fields that records written before they existed lack, with the value those records had.
RECORD_DEFAULTS = {"objective": "thesis", "selection": "final", "recipe": "thesis"}


def agent_name(alpha: float) -> str:
    """The thesis's name of a DDACVaR agent: "Mean" for α = 1, "CVaR" for α < 1."""
    if not 0.0 < alpha <= 1.0:
        raise ValueError(f"alpha must lie in (0, 1], got {alpha}")
    return "Mean" if alpha == 1.0 else "CVaR"


def run_alpha(config: Mapping[str, Any]) -> float:
    """The actor's CVaR level of a run (its agent config's; 1 for an agent without one)."""
    return float((config.get("agent_config") or {}).get("alpha", 1.0))


def run_params(run) -> CarParams:
    """The Car parameters a run trained and was evaluated on."""
    cfg = run.config
    return car_params(cfg["preset"], penalty_prob=cfg["penalty_prob"], max_steps=cfg["max_steps"])


def run_objective(config: Mapping[str, Any]) -> str:
    """What a run's actor optimised: "static" (the static CVaR on the augmented state), "nested"
    (the iterated-CVaR target) or "thesis" (the state-wise distorted expectation)."""
    agent_cfg = flat_settings(config.get("agent_config") or {})  # every option named
    if agent_cfg.get("objective") == "static":
        return "static"
    return "nested" if agent_cfg.get("target") == "nested" else "thesis"


def run_recipe(config: Mapping[str, Any]) -> str:
    """Which settings a run used besides its objective: "thesis" (:data:`CAR_AGENT_CONFIG` and
    the grid's run fields), "cruise" (the P = 1 option, :data:`CRUISE_AGENT`), else "variant"."""
    agent_cfg = flat_settings(config.get("agent_config") or {})  # every option named
    for name in ("alpha", "objective", "target"):  # the objective has its own field
        agent_cfg.pop(name, None)
    base = flat_settings(CAR_AGENT_CONFIG)
    run_defaults = {f.name: f.default for f in dataclasses.fields(CarRunConfig)}
    own = set(GRID_FIELDS) | set(vars(budget("quick"))) | {"eval_alpha", "seed", "max_steps"}
    own.add("device")  # where the recipe ran, not the recipe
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
    alpha = run_alpha(cfg)
    return {
        "preset": cfg["preset"],
        "P": cfg["penalty_prob"],
        "agent": agent_name(alpha),
        "alpha": alpha,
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


def as_results(results: Mapping[str, Any] | str | Path) -> Mapping[str, Any]:
    """A results mapping, read from disk when given a path."""
    if isinstance(results, (str, Path)):
        return load_results(results)
    if not isinstance(results, Mapping) or "records" not in results:
        raise ValueError("pass a results mapping with a 'records' list, or the path of car.json")
    return results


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

    match = dict(preset=preset, P=prob, objective=objective, selection=selection, recipe=recipe)
    return {
        agent: [point(r) for r in select(results["records"], agent=agent, **match)]
        for agent in ("Mean", "CVaR")
    }


def group_runs(runs: Iterable) -> dict[tuple[str, float, str], list]:
    """Runs grouped by (preset, P, agent name), each group sorted by seed."""
    groups: dict[tuple[str, float, str], list] = {}
    for run in runs:
        cfg = run.config
        key = (cfg["preset"], float(cfg["penalty_prob"]), agent_name(run_alpha(cfg)))
        groups.setdefault(key, []).append(run)
    return {k: sorted(v, key=lambda r: r.config["seed"]) for k, v in groups.items()}


def final_returns(run, agent, n_episodes: int | None = None) -> np.ndarray:
    """Returns of ``n_episodes`` (default: the run's final evaluation size) noise-free episodes."""
    n = int(n_episodes or run.config["final_eval_episodes"])
    seed = int(np.random.SeedSequence([run.config["seed"], 11]).generate_state(1)[0])
    return np.asarray(rollout_policy(agent.act, run_params(run), n, seed)["returns"], dtype=float)
