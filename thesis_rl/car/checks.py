"""What the Car's results are checked against: the thesis's numbers, the exact optima, the targets.

- :data:`THESIS_REPORTED`: what the thesis reports for each case and agent (draft §6.1; finished
  thesis §5.1);
- :func:`exact_optimum`, :func:`optima_table`, :func:`frontier_table`,
  :func:`static_optimum_table`: the exact answers of :mod:`thesis_rl.envs.car`, as tables;
- :data:`TARGETS` and :func:`reproduction_checks`: this project's reading of the thesis's claims,
  per seed, and whether enough seeds meet them;
- :func:`seed_outcomes`: what the seeds' policies do, counted, so that a table never averages a
  seed that never arrives with seeds that do;
- :func:`summary_table`, :func:`results_table`, :func:`selection_table`,
  :func:`cruise_recipe_table`: the chapters' result tables, each a
  :func:`thesis_rl.display.markdown_table`;
- :func:`target_name`: a target's name among the chapters' claims (:mod:`thesis_rl.car.claims`).
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..display import markdown_table
from ..envs.car_exact import optimal_plan
from ..stats import mean_std_text
from .grid import ALPHA, CASES, case_params
from .records import SELECTIONS, as_results, select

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


# --------------------------------------------------------------------------------------------------
# The exact answers
# --------------------------------------------------------------------------------------------------


def exact_optimum(preset: str, prob: float, agent: str, alpha: float = ALPHA) -> dict:
    """The open-loop plan the agent's objective prefers: the mean for "Mean", CVaR_α for "CVaR"."""
    objective = {"Mean": "mean", "CVaR": "cvar"}.get(agent)
    if objective is None:
        raise ValueError(f"agent must be 'Mean' or 'CVaR', got {agent!r}")
    return optimal_plan(case_params(preset, prob), objective, alpha)


def optimum_text(opt: Mapping[str, Any], decimals: int = 1) -> str:
    """An exact optimum in one cell: "μ 30.0, CVaR -18.0 (T 20, n 10)"."""
    return f"μ {opt['mean']:.{decimals}f}, CVaR {opt['cvar']:.1f} (T {opt['T']}, n {opt['n']})"


def optima_table(cases: Sequence[tuple[str, float]] = CASES) -> str:
    """The exact optimum of each case and agent: case | agent | T | n | mean | CVaR_0.1."""
    rows = []
    for preset, prob in cases:
        for agent in ("Mean", "CVaR"):
            opt = exact_optimum(preset, prob, agent)
            rows.append(
                (f"{preset}, P = {prob:g}", agent, opt["T"], opt["n"], f"{opt['mean']:.2f}",
                 f"{opt['cvar']:.2f}")
            )  # fmt: skip
    return markdown_table(rows, ("case", "agent", "T", "n", "mean", "CVaR_0.1"), "llrrrr")


def frontier_table(points: Sequence[Mapping[str, float]]) -> str:
    """The exact frontier as a markdown table: T | n | mean | CVaR_0.1."""
    rows = [(p["T"], p["n"], f"{p['mean']:.2f}", f"{p['cvar']:.2f}") for p in points]
    return markdown_table(rows, ("T", "n", "mean", "CVaR_0.1"))


def static_optimum_table(optimum: Mapping[str, Any]) -> str:
    """The rows of :func:`thesis_rl.envs.car_exact.static_cvar_optimum`: threshold b | the least
    shortfall E[(b − G)^+] over all policies | the Rockafellar–Uryasev value b − shortfall/α."""
    rows = [(f"{r['b']:.0f}", f"{r['shortfall']:.3f}", f"{r['ru']:.2f}") for r in optimum["table"]]
    header = ("threshold b", "min shortfall E[(b − G)^+]", "b − shortfall/α")
    return markdown_table(rows, header, "rrr")


# --------------------------------------------------------------------------------------------------
# What the seeds did
# --------------------------------------------------------------------------------------------------


def _count(value: float) -> str:
    """A per-episode count: a whole number where it is one (a deterministic policy), else 1 decimal."""
    return f"{value:.0f}" if abs(value - round(value)) < 0.05 else f"{value:.1f}"


def arrival_text(rec: Mapping[str, Any]) -> str:
    """One record's policy, short: "T 21, 11 fines" or "never arrives"."""
    if rec["reached"] < 1.0:
        return "never arrives" if rec["reached"] <= 0.0 else f"arrives in {rec['reached']:.0%}"
    fines = _count(rec["speeding_steps"])
    return f"T {_count(rec['transitions'])}, {fines} fine{'' if fines == '1' else 's'}"


def seed_outcomes(records: Sequence[Mapping[str, Any]]) -> str:
    """What the seeds' policies do, counted, then mean ± std over seeds of the mean and CVaR_0.1
    of those that arrive in every episode, e.g. "4/5: T 21, 11 fines; 1/5: never arrives;
    arriving: μ 16.4 ± 0.4, CVaR −24.0 ± 0.1". "not run" without records."""
    if not records:
        return "not run"
    n = len(records)
    counts = Counter(arrival_text(r) for r in records)
    parts = [f"{k}/{n}: {text}" for text, k in counts.most_common()]
    arriving = [r for r in records if r["reached"] >= 1.0]
    if arriving:
        label = "" if len(arriving) == n else "arriving: "
        parts.append(
            f"{label}μ {mean_std_text([r['mean'] for r in arriving])}, "
            f"CVaR {mean_std_text([r['cvar_0.1'] for r in arriving])}"
        )
    return "; ".join(parts)


# --------------------------------------------------------------------------------------------------
# Reproduction targets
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
    """The records' objective (:func:`thesis_rl.car.records.run_objective`)."""
    selection: str = "final"
    """The records' selection: the final policy, or the thesis's selected checkpoint."""
    scored: bool = True
    """False for a case reported as measured, with no pass or fail."""
    recipe: str = "thesis"
    """The records' recipe (:func:`thesis_rl.car.records.run_recipe`): the thesis's, or the
    cruise option."""
    measured: str = ""
    """For a target reported as measured: what its predicate asks, for the chapter's claim."""

    @property
    def thesis(self) -> bool:
        """True for a target on the thesis's own agents (objective and recipe the thesis's)."""
        return self.objective == "thesis" and self.recipe == "thesis"

    def records(self, results: Mapping[str, Any]) -> list[dict]:
        """The records this target reads."""
        return select(results["records"], preset=self.preset, P=self.P, agent=self.agent,
                      objective=self.objective, selection=self.selection, recipe=self.recipe)  # fmt: skip


_EPS = 1e-6


def _reaches_fast(r: Mapping) -> bool:
    return r["transitions"] <= 21 + _EPS and r["mean"] >= 60 - _EPS


def _cruises(r: Mapping) -> bool:
    return r["speeding_steps"] <= _EPS and r["mean"] >= 10 - _EPS


def _cruises_optimally(r: Mapping) -> bool:
    return r["speeding_steps"] <= _EPS and r["mean"] >= 20 - _EPS


def _safe(cvar: float) -> Callable[[Mapping], bool]:
    return lambda r: r["speeding_steps"] < 0.5 and r["cvar_0.1"] >= cvar - _EPS


#: The targets (this project's reading of the thesis's claims, see chapter 04).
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
        measured="cautious as the thesis reports (speeds < 0.5 steps/episode, CVaR_0.1 ≥ 10)",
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
        measured="cautious as the thesis reports (speeds < 0.5 steps/episode, CVaR_0.1 ≥ 50)",
    ),
    Target(
        0.2, "CVaR", "no speeding, CVaR_0.1 ≥ 50", _safe(50.0),
        "CVaR_0.1 = 70 (the optimum)", lambda r: r["cvar_0.1"] >= 70 - _EPS, preset="final",
        objective="static",
    ),
)  # fmt: skip
#: The targets on the thesis's own agents (chapter 04) and on this project's variants (chapter 07).
THESIS_TARGETS = tuple(t for t in TARGETS if t.thesis)
PROJECT_TARGETS = tuple(t for t in TARGETS if not t.thesis)


def target_case(t: Target) -> str:
    """A target's case as the tables name it, e.g. "draft, P = 0.2, CVaR (static)"."""
    tags = [t.objective] if t.objective != "thesis" else []
    tags += ["cruise option"] if t.recipe == "cruise" else []
    tags += ["selected checkpoint"] if t.selection == "best" else []
    suffix = f" ({', '.join(tags)})" if tags else ""
    return f"{t.preset}, P = {t.P:g}, {t.agent}{suffix}"


def target_name(t: Target) -> str:
    """A target's claim name, e.g. ``target-draft-p02-cvar-static`` or
    ``target-draft-p1-mean-cruise-selected``."""
    parts = ["target", t.preset, "p" + f"{t.P:g}".replace(".", ""), t.agent.lower()]
    parts += [t.objective] if t.objective != "thesis" else []
    parts += ["cruise"] if t.recipe == "cruise" else []
    parts += ["selected"] if t.selection == "best" else []
    return "-".join(parts)


def reproduction_checks(
    results: Mapping[str, Any] | str | Path,
    preset: str | None = "draft",
    min_fraction: float = 0.8,
    targets: Sequence[Target] = TARGETS,
) -> list[dict]:
    """Pass/fail of every target of ``preset`` (None: all) with "k/n seeds"; a case passes if
    ≥ ⌈min_fraction·n⌉ seeds do. A target reported as measured has ``passed`` None."""
    if not 0.0 < min_fraction <= 1.0:
        raise ValueError(f"min_fraction must lie in (0, 1], got {min_fraction}")
    results = as_results(results)
    out = []
    for t in targets:
        if preset is not None and t.preset != preset:
            continue
        recs = t.records(results)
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
                "need": need,
                "name": target_name(t),
                "claim": t.measured or t.text,
                "met": n > 0 and k >= need,
            }
        )
    return out


def _verdict(check: Mapping[str, Any]) -> str:
    return {True: "pass", False: "FAIL", None: "reported"}[check["passed"]]


def checks_table(checks: Sequence[Mapping]) -> str:
    """The checks as a markdown table: case | target | seeds passing | also | result."""
    rows = [(c["case"], c["target"], c["seeds"], c["extra"], _verdict(c)) for c in checks]
    return markdown_table(rows, ("case", "target", "seeds passing", "also", "result"))


# --------------------------------------------------------------------------------------------------
# The result tables
# --------------------------------------------------------------------------------------------------


def results_table(
    results: Mapping[str, Any] | str | Path, cases: Sequence[tuple[str, float]] = CASES
) -> str:
    """case | exact optimum | thesis | this project, for the final policies of the thesis's
    recipe; this project: :func:`seed_outcomes` of the seeds."""
    results = as_results(results)
    rows = []
    for preset, prob in cases:
        for agent in ("Mean", "CVaR"):
            thesis = THESIS_REPORTED.get((preset, prob, agent), {}).get("text")
            recs = select(results["records"], preset=preset, P=prob, agent=agent,
                          objective="thesis", selection="final", recipe="thesis")  # fmt: skip
            rows.append(
                (f"{preset}, P = {prob:g}, {agent}", optimum_text(exact_optimum(preset, prob, agent)),
                 thesis, seed_outcomes(recs))
            )  # fmt: skip
    return markdown_table(rows, ("case", "exact optimum", "thesis", "this project"))


def summary_table(
    results: Mapping[str, Any] | str | Path,
    min_fraction: float = 0.8,
    targets: Sequence[Target] = TARGETS,
) -> str:
    """One row per target: case | exact optimum | thesis | this project | target met. The exact
    optimum is the plan the agent's objective prefers (the CVaR-optimal plan for both CVaR agents:
    the static optimum over history-dependent policies is the same plan,
    :func:`thesis_rl.envs.car_exact.static_cvar_optimum`); this project is :func:`seed_outcomes` of the
    records the target reads."""
    results = as_results(results)
    checks = reproduction_checks(results, None, min_fraction, targets)
    rows = []
    for t, c in zip(targets, checks, strict=True):
        opt = optimum_text(exact_optimum(t.preset, t.P, t.agent), decimals=0)
        thesis = THESIS_REPORTED.get((t.preset, t.P, t.agent), {}).get("text")
        if c["passed"] is None:
            met = "reported as measured"
        else:
            met = f"{'yes' if c['passed'] else 'no'}: {c['passing']}/{c['n']} seeds, {t.text}"
        rows.append(
            (c["case"], opt, thesis if t.objective == "thesis" else None,
             seed_outcomes(t.records(results)), met)
        )  # fmt: skip
    header = ("case", "exact optimum", "thesis", "this project", "target met")
    return markdown_table(rows, header)


def _record_keys(records: Sequence[Mapping[str, Any]]) -> list[tuple]:
    """The (preset, P, agent, objective, recipe) of the records, in the order of :data:`CASES`."""
    keys = {(r["preset"], r["P"], r["agent"], r.get("objective", "thesis"),
             r.get("recipe", "thesis")) for r in records}  # fmt: skip
    return sorted(keys, key=lambda k: (CASES.index((k[0], k[1])), k[3], k[4], k[2] != "Mean"))


def selection_table(results: Mapping[str, Any] | str | Path) -> str:
    """The thesis's selected checkpoints beside the final policies, per case, agent, objective and
    recipe: the mean over seeds of mean, CVaR_0.1 and speeding of each, and the seeds whose
    selected checkpoint speeds at least half a transition per episode less than its final policy."""
    results = as_results(results)
    rows = []
    for preset, prob, agent, objective, recipe in _record_keys(results["records"]):
        sel = {
            s: select(results["records"], preset=preset, P=prob, agent=agent,
                      objective=objective, recipe=recipe, selection=s)
            for s in SELECTIONS
        }  # fmt: skip
        cells = [
            ", ".join(f"{np.mean([r[k] for r in recs]):.1f}"
                      for k in ("mean", "cvar_0.1", "speeding_steps")) if recs else None
            for recs in sel.values()
        ]  # fmt: skip
        by_seed = {r["seed"]: r for r in sel["final"]}
        better = sum(
            b["speeding_steps"] < by_seed[b["seed"]]["speeding_steps"] - 0.5
            for b in sel["best"] if b["seed"] in by_seed
        )  # fmt: skip
        rows.append(
            (f"{preset}, P = {prob:g}", agent, objective, recipe, *cells,
             f"{better}/{len(sel['best'])}")
        )  # fmt: skip
    header = ("case", "agent", "objective", "recipe", "final: mean, CVaR, speeding",
              "selected: mean, CVaR, speeding", "seeds whose selection speeds less")  # fmt: skip
    return markdown_table(rows, header)


def cruise_recipe_table(results: Mapping[str, Any] | str | Path, preset: str = "draft") -> str:
    """P = 1 seed by seed: agent | seed | the recipe's final and selected policy | the cruise
    option's final and selected policy (each :func:`arrival_text` with its return)."""
    results = as_results(results)
    cols = [(recipe, s) for recipe in ("thesis", "cruise") for s in SELECTIONS]
    rows = []
    for agent in ("Mean", "CVaR"):
        found = {
            col: {r["seed"]: r for r in select(results["records"], preset=preset, P=1.0,
                                               agent=agent, recipe=col[0], selection=col[1])}
            for col in cols
        }  # fmt: skip
        for seed in sorted(set().union(*found.values())):
            cells = [found[col].get(seed) for col in cols]
            rows.append(
                (agent, seed, *(None if r is None else f"{arrival_text(r)}, return {r['mean']:.0f}"
                                for r in cells))
            )  # fmt: skip
    header = ("agent", "seed", "recipe, final", "recipe, selected", "cruise, final",
              "cruise, selected")  # fmt: skip
    return markdown_table(rows, header, "lrllll")
