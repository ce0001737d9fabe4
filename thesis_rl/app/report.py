"""The README's generated parts: the results table from ``results/car.json`` and
``results/halfcheetah.json``, and what holds and what is open from ``results/claims.json``.

:func:`results_section` turns the two results files into the markdown the README shows between its
results markers, :func:`claims_section` the chapters' claims into the part between its claims
markers; :func:`update_readme` writes both (``thesis-rl readme``) and ``tests/test_readme.py``
fails when the README and the files disagree.

The Car rows read the chapter's own targets, checks, exact optima and the thesis's numbers from the
Car wing; the HalfCheetah rows are the offline wing's own summary rows. What this module adds is how
a Car row describes its seeds. A trained Car policy is deterministic, so each seed's outcome is one
arrival time T with n speeding steps, or no arrival at all (about −4000 at the 400-step limit); a
mean ± std over seeds of which one never arrives describes no seed. A row therefore groups the seeds
by outcome (arrive speeding, arrive without speeding, never arrive) and gives each group's own count,
T and n and return.

Every ± is the sample standard deviation over seeds (``ddof = 1``, :mod:`thesis_rl.stats`). Beside
it, as the field reports it (Agarwal et al. 2021, :mod:`thesis_rl.stats`): each agent's aggregate over
all its seeds with the 95% stratified-bootstrap confidence interval of its mean and its interquartile
mean (IQM), and for each HalfCheetah comparison the probability of improvement P(X > Y) with its
interval; a comparison whose interval contains 0.5 is not resolved at this profile.
"""

from __future__ import annotations

import functools
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

# The Car and offline wings (one block: the wings' module names may move).
from thesis_rl.car.checks import TARGETS, exact_optimum, reproduction_checks, target_case
from thesis_rl.car.checks import THESIS_REPORTED as CAR_THESIS_REPORTED
from thesis_rl.car.records import load_results as load_car_results
from thesis_rl.car.records import results_path as car_results_path
from thesis_rl.car.records import select
from thesis_rl.offline.halfcheetah import BASELINES
from thesis_rl.offline.halfcheetah import THESIS_REPORTED as HALFCHEETAH_THESIS_REPORTED
from thesis_rl.offline.halfcheetah import by_agent as halfcheetah_by_agent
from thesis_rl.offline.halfcheetah import load_results as load_halfcheetah_results
from thesis_rl.offline.halfcheetah import reproduction_checks as halfcheetah_checks
from thesis_rl.offline.halfcheetah import results_path as halfcheetah_results_path

from .._io import atomic_write_text
from ..claims import CLAIMS_FILE, read_claims
from ..paths import project_root
from ..stats import Aggregate, Improvement, aggregate, mean_std_text, probability_of_improvement

#: The marker comments around the generated results table of README.md (everything between is
#: replaced).
START = "<!-- results: generated from results/*.json by `thesis-rl readme`; do not edit by hand -->"
END = "<!-- /results -->"
#: The marker comments around the generated "What holds" / "What is open" of README.md.
CLAIMS_START = (
    "<!-- claims: generated from results/claims.json by `thesis-rl readme`; do not edit by hand -->"
)
CLAIMS_END = "<!-- /claims -->"

#: The profile whose results the README reports (the committed files under results/).
README_PROFILE = "quick"

_EPS = 1e-6
#: Speeding steps per episode from which a Car policy counts as speeding (a deterministic policy
#: speeds a whole number of steps; the same threshold as the chapter's "never speeds" targets).
SPEEDING_FROM = 0.5

#: The outcomes of a Car seed, in the order a row lists groups of equal size.
OUTCOMES = ("arrive, speeding", "arrive, no speeding", "arrive sometimes", "never arrive")

HEADER = (
    "| case | exact optimum | thesis | this project, seeds grouped by outcome | target met |",
    "|---|---|---|---|---|",
)


# --------------------------------------------------------------------------------------------------
# The Car: seeds grouped by outcome
# --------------------------------------------------------------------------------------------------


def car_outcome(record: Mapping[str, Any]) -> str:
    """A Car record's outcome (one of :data:`OUTCOMES`): whether its policy reaches the goal in every
    evaluation episode, in some, or never, and whether it speeds on the way."""
    reached = float(record["reached"])
    if reached <= _EPS:
        return "never arrive"
    if reached < 1.0 - _EPS:
        return "arrive sometimes"
    return (
        "arrive, speeding" if record["speeding_steps"] >= SPEEDING_FROM else "arrive, no speeding"
    )


def _span(values: Sequence[float]) -> str:
    """``"20"`` or ``"20–21"``: the range of whole-numbered values (one decimal otherwise)."""
    lo, hi = min(values), max(values)
    text = [f"{v:.0f}" if abs(v - round(v)) < _EPS else f"{v:.1f}" for v in (lo, hi)]
    return text[0] if text[0] == text[1] else f"{text[0]}–{text[1]}"


def _returns_text(records: Sequence[Mapping[str, Any]], intervals: bool = False) -> str:
    """``"return 60.0 ± 0.0"`` where every episode of every seed returns the same (no random fine on
    the way), else ``"μ …, CVaR …"`` (mean and CVaR_0.1 of the return, each mean ± std over seeds);
    with ``intervals``, each followed by ``[lo, hi] IQM x`` (:func:`interval_text`)."""
    means = [float(r["mean"]) for r in records]
    cvars = [float(r["cvar_0.1"]) for r in records]

    def text(values: list[float]) -> str:
        return mean_std_text(values) + (f" {interval_text(values)}" if intervals else "")

    if all(abs(m - c) < 1e-6 * max(1.0, abs(m)) for m, c in zip(means, cvars, strict=True)):
        return f"return {text(means)}"
    return f"μ {text(means)}, CVaR {text(cvars)}"


def car_seeds_text(records: Sequence[Mapping[str, Any]], intervals: bool = False) -> str:
    """What a case's seeds did, grouped by outcome, largest group first, e.g.
    ``"4/5 arrive in T 23, speeding 13 steps: μ 75.0 ± 0.2, CVaR 6.1 ± 1.7; 1/5 never arrives:
    return -4000.0"``. A group of one seed shows its value alone (no ±); with ``intervals`` each ±
    is followed by the group's 95% interval and IQM."""
    if not records:
        return "not run"
    n = len(records)
    groups: dict[str, list[Mapping[str, Any]]] = {}
    for rec in records:
        groups.setdefault(car_outcome(rec), []).append(rec)
    order = sorted(groups, key=lambda o: (-len(groups[o]), OUTCOMES.index(o)))
    parts = []
    for outcome in order:
        recs = groups[outcome]
        verb = outcome.split(",")[0].replace("arrive", "arrives" if len(recs) == 1 else "arrive")
        head = f"{len(recs)}/{n} {verb}"
        if outcome != "never arrive":
            head += f" in T {_span([float(r['transitions']) for r in recs])}"
            if outcome == "arrive, speeding":
                head += f", speeding {_span([float(r['speeding_steps']) for r in recs])} steps"
            elif outcome == "arrive, no speeding":
                head += " without speeding"
        parts.append(f"{head}: {_returns_text(recs, intervals)}")
    return "; ".join(parts)


@functools.lru_cache(maxsize=512)
def _aggregate(values: tuple[float, ...]) -> Aggregate:
    # the README's aggregates are recomputed by each check of the README: one bootstrap per list
    return aggregate(values)


@functools.lru_cache(maxsize=128)
def _improvement(x: tuple[float, ...], y: tuple[float, ...]) -> Improvement:
    return probability_of_improvement(x, y)


def interval_text(values: Sequence[float]) -> str:
    """``"[14.5, 24.0] IQM 19.1"``: the 95% stratified-bootstrap confidence interval of the mean
    over seeds and the interquartile mean (:func:`thesis_rl.stats.aggregate`)."""
    agg = _aggregate(tuple(float(v) for v in values))
    return f"[{agg.mean_ci[0]:.1f}, {agg.mean_ci[1]:.1f}] IQM {agg.iqm:.1f}"


def aggregate_text(values: Sequence[float]) -> str:
    """``"19.2 [14.5, 24.0] IQM 19.1"``: the mean over seeds, its interval and the IQM."""
    return f"{_aggregate(tuple(float(v) for v in values)).mean:.1f} {interval_text(values)}"


def car_aggregate_text(records: Sequence[Mapping[str, Any]]) -> str:
    """The aggregate of a case over all its seeds, whatever each did: ``"all 5: μ … [lo, hi] IQM …,
    CVaR … [lo, hi] IQM …"`` (one ``return`` where every seed's mean equals its CVaR)."""
    if not records:
        return ""
    means = [float(r["mean"]) for r in records]
    cvars = [float(r["cvar_0.1"]) for r in records]
    head = f"all {len(records)}: "
    if all(abs(m - c) < 1e-6 * max(1.0, abs(m)) for m, c in zip(means, cvars, strict=True)):
        return head + f"return {aggregate_text(means)}"
    return head + f"μ {aggregate_text(means)}, CVaR {aggregate_text(cvars)}"


def _optimum_text(opt: Mapping[str, Any]) -> str:
    if abs(opt["mean"] - opt["cvar"]) < _EPS:
        return f"return {opt['mean']:.1f} (T {opt['T']}, n {opt['n']})"
    return f"μ {opt['mean']:.1f}, CVaR {opt['cvar']:.1f} (T {opt['T']}, n {opt['n']})"


def car_rows(results: Mapping[str, Any], min_fraction: float = 0.8) -> list[str]:
    """One row per Car target (the chapter's targets, in their order): case | exact optimum (the
    open-loop plan the agent's objective prefers) | thesis | this project (:func:`car_seeds_text`) |
    target met (the chapter's check: k of n seeds, passed when k ≥ ⌈min_fraction·n⌉)."""
    checks = reproduction_checks(results, preset=None, min_fraction=min_fraction)
    rows = []
    for target, check in zip(TARGETS, checks, strict=True):
        if check["case"] != target_case(target):
            raise RuntimeError("the Car checks are not in the order of the Car targets")
        optimum = _optimum_text(exact_optimum(target.preset, target.P, target.agent))
        thesis = "–"
        if target.objective == "thesis":
            thesis = CAR_THESIS_REPORTED.get((target.preset, target.P, target.agent), {}).get(
                "text", "–"
            )
        recs = select(results["records"], preset=target.preset, P=target.P, agent=target.agent,
                      objective=target.objective, selection=target.selection,
                      recipe=target.recipe)  # fmt: skip
        if check["passed"] is None:
            met = "reported as measured"
        else:
            verdict = "yes" if check["passed"] else "no"
            met = f"{verdict} ({check['passing']}/{check['n']} seeds): {target.text}"
        seeds = car_seeds_text(recs)
        if recs:
            agg = car_aggregate_text(recs)
            if len({car_outcome(r) for r in recs}) == 1:  # one group: the intervals beside its ±
                seeds = car_seeds_text(recs, intervals=True)
            else:
                seeds += f"; {agg}"
        rows.append(f"| {check['case']} | {optimum} | {thesis} | {seeds} | {met} |")
    return rows


# --------------------------------------------------------------------------------------------------
# HalfCheetah: each agent's aggregate and each comparison's probability of improvement
# --------------------------------------------------------------------------------------------------

#: The HalfCheetah comparisons of chapter 06's targets, in the order of its checks: the agent whose
#: row states it, the two sides (agent, metric, factor) of P(X > Y), and how the P is written.
HALFCHEETAH_COMPARISONS = (
    ("CVaR", ("Mean", "speeding_steps", 0.5), ("CVaR", "speeding_steps", 1.0), "P(½·Mean > CVaR)"),
    ("CVaR", ("CVaR", "cvar_0.1", 1.0), ("Mean", "cvar_0.1", 1.0), "P(CVaR > Mean)"),
    ("CVaR", ("CVaR", "cvar_0.1", 1.0), ("BC", "cvar_0.1", 1.0), "P(CVaR > BC)"),
    ("Mean", ("Mean", "mean", 1.0), ("BC", "mean", 1.0), "P(Mean > BC)"),
)

#: What the table says of a comparison with each verdict.
MET_WORDS = {True: "yes", False: "no", None: "not resolved at this profile"}


def comparison_verdict(passed: bool, improvement: Improvement | None, seeds: int,
                       min_seeds: int = 3) -> bool | None:  # fmt: skip
    """A comparison's verdict: ``None`` (not resolved) with fewer than ``min_seeds`` seeds a side,
    without a probability of improvement, or where its interval contains 0.5; else ``True`` when
    both the means' check passed and the interval lies above 0.5, ``False`` otherwise."""
    if seeds < min_seeds or improvement is None or improvement.verdict is None:
        return None
    return bool(passed and improvement.verdict)


def halfcheetah_comparisons(results: Mapping[str, Any]) -> list[dict[str, Any]]:
    """Chapter 06's target comparisons with their probability of improvement: for each, the row's
    agent, the check on the means (:func:`thesis_rl.offline.halfcheetah.reproduction_checks`), the
    :class:`~thesis_rl.stats.Improvement` (None where the sides' seeds differ in number) and the
    verdict (:func:`comparison_verdict`)."""
    groups = halfcheetah_by_agent(results["records"])
    checks = halfcheetah_checks(results)
    out = []
    for (agent, xs, ys, label), check in zip(HALFCHEETAH_COMPARISONS, checks, strict=True):
        sides = []
        for who, key, factor in (xs, ys):
            sides.append(tuple(factor * float(r[key]) for r in groups.get(who, [])))
        x, y = sides
        improvement = _improvement(x, y) if x and y and len(x) == len(y) else None
        out.append({
            "agent": agent, "check": check, "label": label, "improvement": improvement,
            "verdict": comparison_verdict(check["passed"], improvement, check["seeds"]),
        })  # fmt: skip
    return out


def _improvement_text(comparison: Mapping[str, Any]) -> str:
    imp = comparison["improvement"]
    if imp is None:
        return "no P(X > Y): the sides' seeds differ in number"
    return f"{comparison['label']} = {imp.p:.2f} [{imp.ci[0]:.2f}, {imp.ci[1]:.2f}]"


def halfcheetah_rows(results: Mapping[str, Any]) -> list[str]:
    """One row per HalfCheetah agent in the Car's columns: the exact optimum unknown ("–"), the
    thesis's numbers, each metric as mean ± std [95% CI] IQM over seeds, and the agent's target
    comparisons, each with its probability of improvement and its own verdict; then, where the runs
    kept one, a row for the policy each run's model selection kept, tested on the same episodes."""
    comparisons = halfcheetah_comparisons(results)
    rows = []
    for label, recs in halfcheetah_by_agent(results["records"]).items():
        t = HALFCHEETAH_THESIS_REPORTED.get(label)
        thesis = f"μ {t['mean']}, CVaR {t['cvar_0.1']}" if t else "–"
        ours = ", ".join(
            f"{name} {mean_std_text([r[key] for r in recs])} {interval_text([r[key] for r in recs])}"
            for name, key in (("μ", "mean"), ("CVaR", "cvar_0.1"), ("speeding", "speeding_steps"))
        )
        mine = [c for c in comparisons if c["agent"] == label]
        if mine:
            met = f"{len(recs)} seeds: " + "; ".join(
                f"{c['check']['target']} ({c['check']['measured']}; {_improvement_text(c)}): "
                f"{MET_WORDS[c['verdict']]}"
                for c in mine
            )
        else:
            met = "reported as measured"
        rows.append(f"| HalfCheetah, {label} | – | {thesis} | {ours} | {met} |")
        if label not in BASELINES and all("selected_mean" in r for r in recs):  # selection's pick
            chosen = ", ".join(
                f"{name} {mean_std_text([r['selected_' + key] for r in recs])} "
                f"{interval_text([r['selected_' + key] for r in recs])}"
                for name, key in (
                    ("μ", "mean"),
                    ("CVaR", "cvar_0.1"),
                    ("speeding", "speeding_steps"),
                )
            )
            by = "CVaR_0.1" if recs[0]["selected_by"] == "eval_cvar" else "mean return"
            how = f"reported as measured (the best training evaluation's {by})"
            rows.append(f"| HalfCheetah, {label} (selected) | – | – | {chosen} | {how} |")
    return rows


# --------------------------------------------------------------------------------------------------
# The section: what was run, the std convention, the table
# --------------------------------------------------------------------------------------------------


def _values(records: Sequence[Mapping[str, Any]], key: str) -> str:
    """The distinct values of ``key`` over records, e.g. ``"11,000"`` or ``"5000 and 500"``."""
    seen = sorted({r[key] for r in records if key in r}, reverse=True)
    return " and ".join(f"{v:,}" if isinstance(v, int) and v >= 10_000 else f"{v}" for v in seen)


def _seeds(records: Sequence[Mapping[str, Any]]) -> str:
    seeds = sorted({int(r["seed"]) for r in records})
    if seeds == list(range(seeds[0], seeds[-1] + 1)) and len(seeds) > 2:
        return f"seeds {seeds[0]}–{seeds[-1]}"
    return "seeds " + ", ".join(str(s) for s in seeds)


def legend(car: Mapping[str, Any], halfcheetah: Mapping[str, Any]) -> str:
    """The lines above the table: what each results file holds, read from the files themselves."""
    crec, hrec, ds = car["records"], halfcheetah["records"], halfcheetah.get("dataset", {})
    car_text = (
        f"**Car** (chapter 04, `results/car.json`, profile {car['profile']}): DDACVaR on the draft "
        "Car at fine probability P = 0, 1 and 0.2 and on the final Car at P = 0.2; the Mean agent "
        f"(α = 1) and the CVaR agent (α = 0.1); {_seeds(crec)}, "
        f"{_values(crec, 'total_steps')} environment steps each; each policy evaluated on "
        f"{_values(crec, 'episodes')} noise-free episodes. A trained policy is deterministic: a "
        "seed arrives after T transitions with n of them speeding, or never arrives, so each row "
        "groups its seeds by that outcome. μ is the mean return and CVaR its CVaR_0.1 (one "
        '"return" where the fine is certain or absent). *static*: this project\'s static-CVaR '
        "agent; *cruise option*: a documented change of the thesis's recipe for P = 1; *selected "
        "checkpoint*: the thesis's model selection. The exact optimum is the open-loop plan the "
        "agent's objective prefers."
    )
    dataset = ""
    if ds:
        dataset = (
            f" ({ds['transitions']:,} transitions, mean return {ds['mean_return']:.0f}, "
            f"normalised score {ds['normalized_score']:.1f}, {100 * ds['speeding_share']:.1f}% of "
            f"its steps above the speed limit {ds['speed_limit']:g})"
        )
    hc_text = (
        f"**HalfCheetah** (chapter 06, `results/halfcheetah.json`, profile "
        f"{halfcheetah['profile']}): O-DDACVaR on the generated medium dataset{dataset} with the "
        f"thesis's stochastic fine on speeding, drawn anew for each seed; {_seeds(hrec)}, "
        f"{_values(hrec, 'updates')} updates each; each final policy evaluated on "
        f"{_values(hrec, 'episodes')} episodes of {_values(hrec, 'episode_steps')} steps; *BC* is "
        "behaviour cloning, *DDACVaR-no-VAE* the same critic and actor without the behaviour "
        "model; *selected*: the policy each O-DDACVaR run's model selection kept (its best training "
        "evaluation, on fines drawn apart from the test's), tested on the same episodes; speeding "
        "is in steps per episode."
    )
    std = (
        "± is the sample standard deviation over seeds (ddof = 1); a group of one seed shows its "
        "value alone. [lo, hi] is the 95% stratified-bootstrap confidence interval of the mean "
        "over all of a case's seeds and IQM their interquartile mean (Agarwal et al. 2021, "
        "rliable). P(X > Y) is the probability that a seed of X scores above a seed of Y, with "
        "its 95% interval; a comparison whose interval contains 0.5 is not resolved at this "
        "profile, and a yes needs both the means and the interval to agree."
    )
    return "\n".join([car_text, "", hc_text, "", std])


def results_section(car: Mapping[str, Any], halfcheetah: Mapping[str, Any]) -> str:
    """The README's results section (legend and table, markdown) from the two results files'
    contents: the Car rows (:func:`car_rows`), then the HalfCheetah rows of the offline wing."""
    rows = [*HEADER, *car_rows(car), *halfcheetah_rows(halfcheetah)]
    return legend(car, halfcheetah) + "\n\n" + "\n".join(rows)


def committed_section(profile: str = README_PROFILE) -> str:
    """:func:`results_section` of the results files under ``results/`` (profile quick or full)."""
    car = load_car_results(car_results_path(profile))
    halfcheetah = load_halfcheetah_results(halfcheetah_results_path(profile))
    return results_section(car, halfcheetah)


# --------------------------------------------------------------------------------------------------
# What holds and what is open: the chapters' claims
# --------------------------------------------------------------------------------------------------


def _chapter_label(chapter: str) -> str:
    """``06_results_halfcheetah`` (the chapter's notebook) or ``chapter 06`` where none is found."""
    found = sorted((project_root() / "notebooks").glob(f"{chapter}_*.py"))
    return f"`{found[0].stem}`" if found else f"chapter {chapter}"


def claim_text(claim: Mapping[str, Any], verdict: bool = True) -> str:
    """One claim as a clause: its sentence and, unless ``verdict`` is False, its verdict, e.g.
    ``"the CVaR agent speeds less (holds)"``; its numbers are in the chapter and the table."""
    return claim["sentence"] + (f" ({claim['verdict']})" if verdict else "")


def claims_section_from(claims: Iterable[Mapping[str, Any]], profile: str) -> str:
    """ "What is open" and "what holds" from ``claims`` (as :func:`thesis_rl.claims.read_claims`
    gives them): a count per verdict, then under each one line per chapter with its claims and
    their verdicts (their values are in the file and the chapters); a claim that does not hold and
    one not resolved at this profile are both open. Without claims, a line saying so and how to
    record them."""
    claims = sorted(claims, key=lambda c: (c["chapter"], c["name"]))
    if not claims:
        return (
            f"**What holds, what is open.** No claims are recorded at profile {profile} yet: "
            f"`thesis-rl figures --profile {profile}` evaluates each chapter's claims from its "
            f"runs into `results/{CLAIMS_FILE}`, and `thesis-rl readme` lists them here with their "
            "verdicts."
        )
    counts = {v: sum(c["holds"] is v for c in claims) for v in (True, False, None)}
    lines = [
        f"Each chapter states its comparisons as claims, evaluated from its runs at profile "
        f"{profile} (`results/{CLAIMS_FILE}`, every value and interval there): {len(claims)} "
        f"claims, {counts[True]} hold, {counts[False]} do not, {counts[None]} are not resolved at "
        "this profile (too few seeds, or an interval that contains no difference)."
    ]

    for title, wanted in (("What holds", (True,)), ("What is open", (False, None))):
        mine = [c for c in claims if c["holds"] in wanted]
        lines += ["", f"**{title}.**" + ("" if mine else " Nothing.")]
        for chapter in sorted({c["chapter"] for c in mine}):
            texts = [claim_text(c) for c in mine if c["chapter"] == chapter]
            lines.append(f"- {_chapter_label(chapter)}: " + "; ".join(texts) + ".")
    return "\n".join(lines)


def claims_section(profile: str = README_PROFILE) -> str:
    """:func:`claims_section_from` the claims recorded under ``results/`` at ``profile``."""
    return claims_section_from(read_claims(profile), profile)


# --------------------------------------------------------------------------------------------------
# README.md between its markers
# --------------------------------------------------------------------------------------------------


def readme_path() -> Path:
    """``README.md`` at the project root."""
    return project_root() / "README.md"


def generated_part(text: str, start: str = START, end: str = END) -> str:
    """The text between the README's markers ``start`` and ``end`` (default: the results table's),
    without the markers and their newlines."""
    if text.count(start) != 1 or text.count(end) != 1:
        raise ValueError(
            f"the README must hold each marker exactly once: {start!r} and {end!r} "
            f"(found {text.count(start)} and {text.count(end)})"
        )
    body = text.split(start)[1].split(end)[0]
    if not body.startswith("\n") or not body.endswith("\n"):
        raise ValueError("each README marker must stand on its own line")
    return body[1:-1]


def splice(text: str, section: str, start: str = START, end: str = END) -> str:
    """``text`` with the part between the markers ``start`` and ``end`` replaced by ``section``."""
    generated_part(text, start, end)  # the markers are there, once each, on their own lines
    head, rest = text.split(start)
    _, tail = rest.split(end)
    return f"{head}{start}\n{section}\n{end}{tail}"


def _parts(section: str | None, claims: str | None) -> dict[tuple[str, str], str]:
    """The generated parts to write or check, by markers: both from the committed files when
    neither is given, else those given."""
    if section is None and claims is None:
        return {(START, END): committed_section(), (CLAIMS_START, CLAIMS_END): claims_section()}
    parts = {}
    if section is not None:
        parts[START, END] = section
    if claims is not None:
        parts[CLAIMS_START, CLAIMS_END] = claims
    return parts


def update_readme(
    path: str | Path | None = None, section: str | None = None, claims: str | None = None
) -> bool:
    """Write the results table ``section`` and the claims part ``claims`` between their markers,
    atomically (neither given: both from the committed files, :func:`committed_section` and
    :func:`claims_section`); True when the README changed."""
    target = Path(path) if path is not None else readme_path()
    text = target.read_text(encoding="utf-8")
    new = text
    for (start, end), part in _parts(section, claims).items():
        new = splice(new, part, start, end)
    if new == text:
        return False
    atomic_write_text(target, new)
    return True


def readme_is_current(
    path: str | Path | None = None, section: str | None = None, claims: str | None = None
) -> bool:
    """True when the README's generated parts equal ``section`` and ``claims`` (neither given:
    both from the committed files)."""
    target = Path(path) if path is not None else readme_path()
    text = target.read_text(encoding="utf-8")
    return all(
        generated_part(text, start, end) == part
        for (start, end), part in _parts(section, claims).items()
    )
