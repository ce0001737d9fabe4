"""The Car chapters' statements about their runs as :class:`thesis_rl.claims.Claim`, evaluated
from the same reproduction checks and records as their tables (one evaluation, not two).

- :func:`target_claims`: each reproduction target of :mod:`thesis_rl.car.checks` as a claim;
- :func:`count_claim`: a per-seed predicate that at least four of five seeds must meet;
- :func:`comparison_claim`: "X scores above Y" over seeds, by the probability of improvement and
  its 95% interval, with each side's mean and IQM and their intervals (Agarwal et al. 2021);
- :func:`car_claims` (chapter 04), :func:`diagnosis_claims` and :func:`critic_study_claims`
  (chapter 07), and :func:`claims_table` to show them.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..claims import Claim
from ..display import markdown_table
from ..stats import aggregate, probability_of_improvement
from .checks import _EPS, _safe
from .records import as_results, select

#: Seeds per side that a comparison over seeds needs before it can be resolved (the thesis's five).
MIN_COMPARISON_SEEDS = 5


def target_claims(checks: Sequence[Mapping[str, Any]], chapter: str, profile: str) -> list[Claim]:
    """One claim per reproduction check (:func:`reproduction_checks`): "case: target in at least
    k of n seeds". It holds when enough seeds meet the target, also for a target the tables report
    as measured (there the claim is the thesis's report); without records it is not resolved."""
    out = []
    for c in checks:
        n = c["n"]
        out.append(
            Claim(
                chapter=chapter,
                name=c["name"],
                sentence=f"{c['case']}: {c['claim']}, in at least {c['need']} of {n} seeds",
                values={"passing": c["passing"], "seeds": n, "need": c["need"]},
                holds=c["met"] if n > 0 else None,
                profile=profile,
                detail=f"{c['seeds']} meet it; {c['extra']}",
                seeds=n,
            )
        )
    return out


def count_claim(
    records: Sequence[Mapping[str, Any]],
    passes: Callable[[Mapping[str, Any]], bool],
    chapter: str,
    name: str,
    sentence: str,
    profile: str,
    min_fraction: float = 0.8,
) -> Claim:
    """A claim on each seed's record: it holds when at least ⌈min_fraction·n⌉ of the n seeds pass
    (four of five, as for the targets); without records it is not resolved."""
    n = len(records)
    k = sum(bool(passes(r)) for r in records)
    need = math.ceil(min_fraction * n - 1e-9)
    return Claim(
        chapter=chapter, name=name, sentence=sentence,
        values={"passing": k, "seeds": n, "need": need},
        holds=(k >= need) if n > 0 else None, profile=profile,
        detail=f"{k}/{n} seeds pass, {need} needed", seeds=n,
    )  # fmt: skip


def comparison_claim(
    x: Sequence[float],
    y: Sequence[float],
    chapter: str,
    name: str,
    sentence: str,
    profile: str,
    min_seeds: int = MIN_COMPARISON_SEEDS,
) -> Claim:
    """ "X scores above Y" over seeds: each side's mean and IQM with their 95% stratified-bootstrap
    intervals (:func:`thesis_rl.stats.aggregate`) and the probability of improvement P(X > Y) with
    its interval (:func:`thesis_rl.stats.probability_of_improvement`). It holds when the interval
    lies above 0.5, does not when it lies below, and is not resolved when it contains 0.5, when a
    side has fewer than ``min_seeds`` seeds or when the sides' seeds differ in number."""
    keys = [f"{side}-{k}" for side in "xy" for k in ("mean", "mean-lo", "mean-hi", "iqm", "iqm-lo",
                                                       "iqm-hi")]  # fmt: skip
    values: dict[str, Any] = dict.fromkeys([*keys, "p", "p-lo", "p-hi"])  # None where not computed
    for side, vals in (("x", x), ("y", y)):
        if len(vals):
            agg = aggregate(vals)
            values |= {f"{side}-mean": agg.mean, f"{side}-mean-lo": agg.mean_ci[0],
                       f"{side}-mean-hi": agg.mean_ci[1], f"{side}-iqm": agg.iqm,
                       f"{side}-iqm-lo": agg.iqm_ci[0], f"{side}-iqm-hi": agg.iqm_ci[1]}  # fmt: skip
    n = min(len(x), len(y))
    holds, detail = None, f"{len(x)} against {len(y)} seeds, fewer than {min_seeds} a side"
    if n >= 1 and len(x) == len(y):
        imp = probability_of_improvement(x, y)
        values |= {"p": imp.p, "p-lo": imp.ci[0], "p-hi": imp.ci[1]}
        detail = f"{imp.text()} over {n} seeds a side"
        if n >= min_seeds:
            holds = imp.verdict
        else:
            detail += f"; fewer than {min_seeds} seeds a side"
    return Claim(
        chapter=chapter, name=name, sentence=sentence, values=values, holds=holds,
        profile=profile, detail=detail, seeds=n,
    )  # fmt: skip


def _arrives(r: Mapping[str, Any]) -> bool:
    return r["reached"] >= 1.0 - _EPS


def _full_throttle(r: Mapping[str, Any]) -> bool:
    return r["speeding_steps"] >= 8 - _EPS


def _cautious(r: Mapping[str, Any]) -> bool:
    """No speeding and arriving with a CVaR_0.1 of at least 0 (the static agent's target)."""
    return _safe(0.0)(r) and _arrives(r)


def _values(records: Sequence[Mapping[str, Any]], key: str) -> list[float]:
    return [float(r[key]) for r in records]


def claims_table(claims: Iterable[Claim]) -> str:
    """The claims as a markdown table: claim | verdict | what it rests on."""
    rows = [(c.sentence, c.verdict, c.detail) for c in claims]
    return markdown_table(rows, ("claim", "verdict at this profile", "evidence"))


def car_claims(
    results: Mapping[str, Any] | str | Path,
    checks: Sequence[Mapping[str, Any]],
    profile: str,
) -> list[Claim]:
    """Chapter 04's claims: the thesis's targets (from ``checks``, the chapter's
    :func:`reproduction_checks` of :data:`THESIS_TARGETS`) and, in the draft Car's risk case, what
    the thesis's two agents do and how they compare over seeds, and what its model selection
    keeps."""
    results = as_results(results)
    recs = results["records"]
    risk = dict(preset="draft", P=0.2, objective="thesis", recipe="thesis")
    mean = select(recs, agent="Mean", selection="final", **risk)
    cvar = select(recs, agent="CVaR", selection="final", **risk)
    picked = select(recs, agent="CVaR", selection="best", **risk)
    out = target_claims(checks, "04", profile)
    out.append(count_claim(
        mean + cvar, _arrives, "04", "risk-every-seed-arrives",
        "In the draft Car's risk case (P = 0.2) the final policies of both agents arrive in every "
        "evaluation episode, in every seed", profile, min_fraction=1.0,
    ))  # fmt: skip
    out.append(count_claim(
        cvar, _full_throttle, "04", "cvar-not-risk-averse",
        "The thesis's CVaR agent is not risk-averse at P = 0.2: its final policy stays at full "
        "throttle (at least 8 speeding transitions per episode) in at least four fifths of the seeds",
        profile,
    ))  # fmt: skip
    out.append(comparison_claim(
        _values(mean, "speeding_steps"), _values(cvar, "speeding_steps"), "04", "cvar-speeds-less",
        "At P = 0.2 the thesis's CVaR agent speeds less often than its Mean agent (probability of "
        "improvement of the speeding transitions per episode, final policies)", profile,
    ))  # fmt: skip
    out.append(comparison_claim(
        _values(cvar, "cvar_0.1"), _values(mean, "cvar_0.1"), "04", "cvar-higher-tail",
        "At P = 0.2 the thesis's CVaR agent has a higher evaluation CVaR_0.1 than its Mean agent "
        "(probability of improvement, final policies)", profile,
    ))  # fmt: skip
    out.append(count_claim(
        picked, _safe(10.0), "04", "selection-cautious",
        "The thesis's model selection keeps a cautious checkpoint of the CVaR agent at P = 0.2 (no "
        "speeding, CVaR_0.1 at least 10, the thesis's report) in at least four fifths of the seeds "
        "that kept one", profile,
    ))  # fmt: skip
    return out


def diagnosis_claims(
    results: Mapping[str, Any] | str | Path,
    checks: Sequence[Mapping[str, Any]],
    thresholds: Sequence[float],
    best_threshold: float,
    profile: str,
) -> list[Claim]:
    """Chapter 07's claims on the runs: this project's targets (from ``checks``, the chapter's
    :func:`reproduction_checks` of :data:`PROJECT_TARGETS`), whether the two other CVaR readings
    leave full throttle, whether the static agent's last thresholds (``thresholds``) lie below the
    best one, and what the cruise option does at P = 1 against the thesis's recipe."""
    results = as_results(results)
    recs = results["records"]
    risk = dict(preset="draft", P=0.2, agent="CVaR", selection="final")
    nested = select(recs, objective="nested", **risk)
    static = select(recs, objective="static", **risk)
    out = target_claims(checks, "07", profile)
    out.append(count_claim(
        nested, _cautious, "07", "nested-cautious",
        "The iterated-CVaR target's final policy is cautious at P = 0.2 (arrives without speeding, "
        "CVaR_0.1 at least 0) in at least four fifths of the seeds", profile,
    ))  # fmt: skip
    either = nested + static
    out.append(count_claim(
        either, lambda r: not _cautious(r), "07", "no-objective-escapes",
        "Neither the iterated target nor the static agent reaches a cautious policy at P = 0.2 in "
        "any seed (draft Car, final policies)", profile, min_fraction=1.0,
    ))  # fmt: skip
    below = sum(b < best_threshold for b in thresholds)
    n = len(thresholds)
    out.append(Claim(
        chapter="07", name="static-threshold-low",
        sentence="Every static agent's last threshold b lies below the best threshold (the "
        "cruise's discounted return)",
        values={"below": below, "seeds": n, "best": best_threshold,
                "lowest": min(thresholds) if n else None, "highest": max(thresholds) if n else None},
        holds=(below == n) if n else None, profile=profile,
        detail=f"{below}/{n} thresholds below {best_threshold:.2f}", seeds=n,
    ))  # fmt: skip
    cruise = select(recs, preset="draft", P=1.0, recipe="cruise")
    out.append(count_claim(
        cruise, lambda r: _arrives(r) and r["speeding_steps"] <= _EPS, "07", "cruise-no-fines",
        "At P = 1 every policy of the cruise option (both agents, final and selected) arrives "
        "without speeding", profile, min_fraction=1.0,
    ))  # fmt: skip
    for agent in ("Mean", "CVaR"):
        pick = dict(preset="draft", P=1.0, agent=agent, selection="best")
        option = select(recs, recipe="cruise", objective="thesis", **pick)
        recipe = select(recs, recipe="thesis", objective="thesis", **pick)
        out.append(comparison_claim(
            _values(option, "mean"), _values(recipe, "mean"), "07",
            f"cruise-beats-recipe-{agent.lower()}",
            f"At P = 1 the cruise option's selected checkpoints of the {agent} agent return more "
            "than the thesis's recipe's (probability of improvement)", profile,
        ))  # fmt: skip
    return out


def _step_at_zero(actions: np.ndarray, values: np.ndarray) -> float:
    """How far ``values`` over the first action drop from a = 0 to the mean over a > 0."""
    actions, values = np.asarray(actions, dtype=float), np.asarray(values, dtype=float)
    zero = int(np.argmin(np.abs(actions)))
    return float(values[zero] - values[actions > 1e-9].mean())


def _spread(levels: np.ndarray, q: np.ndarray) -> float:
    return float(np.interp(0.95, levels, q) - np.interp(0.05, levels, q))


def critic_study_claims(study: Mapping[str, Any], profile: str) -> list[Claim]:
    """Chapter 07's claims on its critic studies (:func:`thesis_rl.car.critic_study.run_study`):
    the evaluations in the order recipe, faster targets, faster targets with a small κ; the cliff
    with the faster targets at the Car's P and at P = 1; the critic without bootstrapping at κ = 1
    and at the small κ; the fine-free cruise trained with the fines and without. "Holds a step"
    means at least half the exact drop from a = 0 to a > 0."""
    levels = np.asarray(study["levels"], dtype=float)
    exact_q = np.asarray(study["exact_quantiles"], dtype=float)
    recipe, fast, small_kappa = (np.asarray(q, dtype=float) for q in study["evaluation"].values())
    exact_mean = float(exact_q.mean())
    gap_recipe, gap_fast = exact_mean - float(recipe.mean()), exact_mean - float(fast.mean())
    spreads = {"exact": _spread(levels, exact_q), "fast": _spread(levels, fast),
               "small-kappa": _spread(levels, small_kappa)}  # fmt: skip
    a = study["actions"]
    (cliff,) = study["cliff"].values()
    (certain,) = study["cliff_certain"].values()
    steps = {
        "cliff": _step_at_zero(a, cliff), "cliff-exact": _step_at_zero(a, study["exact_cliff"]),
        "certain": _step_at_zero(a, certain),
        "certain-exact": _step_at_zero(a, study["exact_cliff_certain"]),
    }  # fmt: skip
    no_boot_kappa1, no_boot_small = study["immediate"].values()
    immediate = {"kappa1": _step_at_zero(a, no_boot_kappa1),
                 "small": _step_at_zero(a, no_boot_small),
                 "exact": _step_at_zero(a, study["exact_immediate"])}  # fmt: skip
    with_fines, without = (float(z) for z in study["cruise"].values())
    exact_cruise = float(study["exact_cruise"])

    def claim(name, sentence, values, holds, detail):
        return Claim("07", name, sentence, values, bool(holds), profile, detail)

    return [
        claim(
            "study-slow-targets",
            "With the recipe's soft target rate the critic's mean at x0 is below the exact mean of "
            "full throttle's discounted return, and further from it than with the faster targets",
            {"exact": exact_mean, "recipe": float(recipe.mean()), "fast": float(fast.mean())},
            gap_recipe > 0 and gap_recipe > abs(gap_fast),
            f"gap {gap_recipe:.1f} with the recipe, {gap_fast:.1f} with faster targets",
        ),
        claim(
            "study-expectile-spread",
            "With faster targets and κ = 1 the critic's spread between the 5% and 95% levels at x0 "
            "is less than half the exact one, and with the small κ it is wider",
            spreads,
            spreads["fast"] < 0.5 * spreads["exact"] and spreads["small-kappa"] > spreads["fast"],
            f"spreads {spreads['fast']:.1f} (κ 1) and {spreads['small-kappa']:.1f} (small κ) "
            f"against {spreads['exact']:.1f}",
        ),  # fmt: skip
        claim(
            "study-no-cliff",
            "At the cliff state the bootstrapped critic's CVaR_0.1 holds less than half of the "
            "exact drop from a = 0 to a > 0, while with the fine certain (P = 1) it holds at least "
            "half of it",
            steps,
            steps["cliff"] < 0.5 * steps["cliff-exact"]
            and steps["certain"] >= 0.5 * steps["certain-exact"],
            f"drops {steps['cliff']:.1f} of {steps['cliff-exact']:.1f} at the Car's P, "
            f"{steps['certain']:.1f} of {steps['certain-exact']:.1f} at P = 1",
        ),  # fmt: skip
        claim(
            "study-step-without-bootstrap",
            "Without bootstrapping (γ = 0) the critic with the small κ holds at least half of the "
            "exact step in its CVaR_0.1, and with κ = 1 less than half",
            immediate,
            immediate["small"] >= 0.5 * immediate["exact"]
            and immediate["kappa1"] < 0.5 * immediate["exact"],
            f"drops {immediate['small']:.1f} (small κ) and {immediate['kappa1']:.1f} (κ 1) of "
            f"{immediate['exact']:.1f}",
        ),  # fmt: skip
        claim(
            "study-fines-leak",
            "Trained on transitions with fines, the critic values the fine-free cruise below its "
            "exact value, and further below it than when trained on the same transitions without",
            {"with-fines": with_fines, "without": without, "exact": exact_cruise},
            with_fines < exact_cruise and exact_cruise - with_fines > abs(exact_cruise - without),
            f"{with_fines:.1f} with the fines, {without:.1f} without, exact {exact_cruise:.1f}",
        ),
    ]
