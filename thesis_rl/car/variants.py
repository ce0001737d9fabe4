"""Variants of the Car recipe, trained and checked across seeds (the ``thesis-rl car`` command).

Chapter 04 trains one grid with one recipe. To try another setting on some of its cases, say the
action search at P = 1, a user needs the same runs with a few fields changed, over several seeds,
scored against the same reproduction targets. This module builds those runs:

- :func:`parse_overrides` turns ``key=value`` strings into typed fields of a config dataclass
  (``DDACVaRConfig`` for the agent, ``CarRunConfig`` for the run), with errors that name the field;
- :meth:`Variant.configs` is the chapter's grid (:func:`thesis_rl.car.grid.car_grid`) restricted
  to the chosen cases, agents and seeds, with the overrides applied and optionally another number of
  environment steps;
- :func:`run_variant` trains them (finished runs are reused from the run cache) and returns a results
  dict in the format of ``results/car.json`` plus a ``"variant"`` entry saying what was changed;
- :func:`variant_report` prints the per-run table and the targets of chapter 04 for those cases.

Nothing here changes the chapter's recipe; the command is for exploring beside it.
"""

from __future__ import annotations

import ast
import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..agents.factory import (
    config_fields,  # the DDACVaR configs: every class's fields
    ddacvar_config,
)
from ..display import markdown_table
from ..paths import runs_root
from .checks import checks_table, reproduction_checks
from .grid import ALPHA, CAR_AGENT_CONFIG, GRID_FIELDS, STATIC_AGENT, STATIC_RUN, budget, car_grid
from .loop import run_car_grid
from .records import agent_name, results_from_runs, write_results

#: The agents by name, as the chapter calls them: their actor's CVaR level.
AGENT_ALPHAS: dict[str, float] = {"Mean": 1.0, "CVaR": ALPHA}
#: Fields a variant may not set through overrides: the grid's, and the actor's risk level and
#: distortion (the agents are Mean and CVaR). The budget's fields below are the profile's; ``--steps`` changes the step count.
_GRID_FIELDS = GRID_FIELDS | {"alpha", "distortion"}
_BUDGET_FIELDS = frozenset(
    {"total_steps", "warmup_steps", "max_steps", "eval_every", "eval_episodes",
     "final_eval_episodes", "eval_alpha"}
)  # fmt: skip


def _coerce(name: str, text: str, default: Any) -> Any:
    """``text`` as a value of the type of ``default`` (the field's default), or ValueError."""
    if isinstance(default, str):
        return text
    try:
        value = ast.literal_eval(text)
    except (ValueError, SyntaxError):
        value = text
    if default is None:  # optional numbers (eta, train_max_steps): a number or None
        if value is None or (isinstance(value, (int, float)) and not isinstance(value, bool)):
            return value
    elif isinstance(default, bool):
        if isinstance(value, bool):
            return value
        if str(value).lower() in ("true", "false"):
            return str(value).lower() == "true"
    elif isinstance(default, int):
        if isinstance(value, int) and not isinstance(value, bool):
            return value
    elif isinstance(default, float):
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
    elif isinstance(default, tuple):
        items = value if isinstance(value, (tuple, list)) else (value,)
        if all(isinstance(v, int) and not isinstance(v, bool) for v in items):
            return tuple(items)
    kind = "a number or None" if default is None else type(default).__name__
    raise ValueError(f"{name}={text!r}: expected {kind} (default {default!r})")


def parse_overrides(items: Sequence[str], cls: type) -> dict[str, Any]:
    """``["key=value", ...]`` → ``{key: typed value}`` for fields of the dataclass ``cls``.

    Values are read as Python literals and checked against the type of the field's default:
    ``search_candidates=16``, ``kappa=0.01``, ``target=nested``, ``actor_hidden=64,64``.
    """
    fields = {n: f for n, f in config_fields(cls).items() if n not in _GRID_FIELDS | _BUDGET_FIELDS}
    out: dict[str, Any] = {}
    for item in items:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ValueError(f"override {item!r} is not of the form key=value")
        if key in _GRID_FIELDS:
            raise ValueError(
                f"{key} is set by the grid: choose cases with --case, agents with --agent and "
                "seeds with --seeds"
            )
        if key in _BUDGET_FIELDS:
            raise ValueError(
                f"{key} is part of the profile's budget: choose --profile, or --steps for the "
                "number of environment steps"
            )
        if key not in fields:
            raise ValueError(
                f"{cls.__name__} has no field {key!r}; fields that can be set: "
                + ", ".join(sorted(fields))
            )
        f = fields[key]
        if f.default is not dataclasses.MISSING:
            default = f.default
        elif f.default_factory is not dataclasses.MISSING:
            default = f.default_factory()
        else:
            default = None
        out[key] = _coerce(key, text.strip(), default)
    return out


def parse_case(text: str) -> tuple[str, float]:
    """``"draft:0.2"`` → ``("draft", 0.2)``."""
    preset, sep, prob = text.partition(":")
    try:
        value = float(prob)
    except ValueError:
        value = None
    if not sep or preset not in ("draft", "final") or value is None or not 0.0 <= value <= 1.0:
        raise ValueError(
            f"case {text!r} is not PRESET:P with PRESET draft or final and P in [0, 1], "
            "e.g. draft:0.2"
        )
    return preset, value


def parse_seeds(text: str) -> list[int]:
    """``"0-4"`` → ``[0, 1, 2, 3, 4]``; ``"0,2,5"`` → ``[0, 2, 5]``."""
    try:
        if "-" in text.strip("-"):
            lo, hi = (int(p) for p in text.split("-", 1))
            seeds = list(range(lo, hi + 1))
        else:
            seeds = [int(p) for p in text.split(",")]
    except ValueError:
        seeds = []
    if not seeds or any(s < 0 for s in seeds) or len(set(seeds)) != len(seeds):
        raise ValueError(f"seeds {text!r}: give a range such as 0-4 or a list such as 0,2,5")
    return seeds


@dataclass(frozen=True)
class Variant:
    """Which of the chapter's runs to train, and what to change in them."""

    profile: str
    """Budget profile: smoke, quick or full."""
    cases: tuple[tuple[str, float], ...]
    """(preset, P) pairs, e.g. ("draft", 0.2)."""
    agents: tuple[str, ...] = ("Mean", "CVaR")
    """Agent names (:data:`AGENT_ALPHAS`)."""
    seeds: tuple[int, ...] | None = None
    """Seeds; None = the profile's, 0 .. n_seeds − 1."""
    agent_overrides: Mapping[str, Any] = field(default_factory=dict)
    """DDACVaRConfig fields changed from :data:`thesis_rl.car.grid.CAR_AGENT_CONFIG`."""
    run_overrides: Mapping[str, Any] = field(default_factory=dict)
    """CarRunConfig fields changed from their defaults."""
    total_steps: int | None = None
    """Environment steps per run, warm-up included; None = the profile's."""
    objective: str = "thesis"
    """"thesis" (the grid's recipe) or "static" (the static-CVaR agent of
    :data:`thesis_rl.car.grid.STATIC_AGENT`, its settings applied before the overrides)."""

    def configs(self) -> list:
        """The runs: the chapter's grid for these cases × agents × seeds, changed as asked."""
        cases = list(self.cases)
        bad = [a for a in self.agents if a not in AGENT_ALPHAS]
        if bad or not self.agents:
            raise ValueError(
                f"agents must be among {sorted(AGENT_ALPHAS)}, got {list(self.agents)}"
            )
        if not cases:
            raise ValueError("give at least one case, e.g. draft:0.2")
        b = budget(self.profile)
        seeds = list(range(b.n_seeds)) if self.seeds is None else list(self.seeds)
        steps = self.total_steps
        if steps is not None and steps <= b.warmup_steps:
            raise ValueError(
                f"--steps {steps} must exceed the {b.warmup_steps} warm-up steps of profile "
                f"{self.profile}"
            )
        if self.objective not in ("thesis", "static"):
            raise ValueError(f"objective must be 'thesis' or 'static', got {self.objective!r}")
        if self.objective == "static" and "Mean" in self.agents:
            raise ValueError("the static objective is the CVaR agent's: choose --agent CVaR")
        agent_over, run_over = dict(self.agent_overrides), dict(self.run_overrides)
        if self.objective == "static":
            agent_over, run_over = {**STATIC_AGENT, **agent_over}, {**STATIC_RUN, **run_over}
        agent_cfg = ddacvar_config(CAR_AGENT_CONFIG, **agent_over)
        alphas = tuple(AGENT_ALPHAS[a] for a in self.agents)
        out = car_grid(self.profile, 0, cases, alphas, agent_cfg, run_over, seeds=seeds)
        if steps is not None:
            out = [dataclasses.replace(c, total_steps=steps) for c in out]
        order = {s: i for i, s in enumerate(seeds)}
        return sorted(
            out,
            key=lambda c: (
                cases.index((c.preset, c.penalty_prob)),
                -c.agent_config.alpha,
                order[c.seed],
            ),
        )


def run_variant(
    variant: Variant,
    workers: int = 2,
    root: str | Path | None = None,
    out: str | Path | None = None,
    progress: bool = True,
    executor: str | None = None,
    device=None,
    **options,
) -> dict:
    """Train the variant's runs (reusing finished ones) and return their results; write them to
    ``out`` (atomically) when given. ``root``: the run cache (default: the chapter's);
    ``executor``, ``device`` and the executor's ``options``: see :func:`~.loop.run_car_grid`."""
    configs = variant.configs()
    root = runs_root(variant.profile) if root is None else root
    runs = run_car_grid(
        configs, workers, root, progress, executor=executor, device=device, **options
    )  # fmt: skip
    results = results_from_runs(runs, variant.profile)
    results["variant"] = {
        "objective": variant.objective,
        "agent": dict(variant.agent_overrides),
        "run": dict(variant.run_overrides),
        "total_steps": configs[0].total_steps,
    }
    if out is not None:
        write_results(results, out)
    return results


def variant_report(results: Mapping[str, Any], selection: str | None = None) -> str:
    """The runs one per line (only the records of ``selection``, "final" or "best", if given),
    then the chapter's targets that have records among them (each target reads the records of its
    own objective and selection; a variant's records count as those of the recipe it changes)."""
    rows = [
        (f"{r['preset']}, P = {r['P']:g}", agent_name(r["alpha"]), r.get("objective", "thesis"),
         r.get("selection", "final"), r["seed"],
         f"{r['transitions']:.0f}" if r["reached"] >= 1.0 else "not reached",
         f"{r['speeding_steps']:.2f}", f"{r['mean']:.1f}", f"{r['cvar_0.1']:.1f}")
        for r in results["records"]
        if selection is None or r.get("selection", "final") == selection
    ]  # fmt: skip
    header = ("case", "agent", "objective", "selection", "seed", "T", "speeding steps", "mean",
              "CVaR_0.1")  # fmt: skip
    lines = [markdown_table(rows, header)]
    # a variant is scored against the targets of the recipe it changes
    scored = [{**r, "recipe": "thesis"} if r.get("recipe") == "variant" else r
              for r in results["records"]]  # fmt: skip
    checks = [c for c in reproduction_checks({"records": scored}, preset=None) if c["n"] > 0]
    if checks:
        lines += ["", checks_table(checks)]
    return "\n".join(lines)
