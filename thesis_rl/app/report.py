"""The README's results table, generated from ``results/car.json`` and ``results/halfcheetah.json``.

One function, :func:`results_section`, turns the two results files into the markdown the README
shows between its two marker comments; :func:`update_readme` writes it there (``thesis-rl readme``)
and ``tests/test_readme.py`` fails when the README and the results files disagree.

The Car rows read the chapter's own targets, checks, exact optima and the thesis's numbers from the
Car wing; the HalfCheetah rows are the offline wing's own summary rows. What this module adds is how
a Car row describes its seeds. A trained Car policy is deterministic, so each seed's outcome is one
arrival time T with n speeding steps, or no arrival at all (about −4000 at the 400-step limit); a
mean ± std over seeds of which one never arrives describes no seed. A row therefore groups the seeds
by outcome (arrive speeding, arrive without speeding, never arrive) and gives each group's own count,
T and n and return.

Every ± is the sample standard deviation over seeds (``ddof = 1``, :mod:`thesis_rl.stats`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

# The Car and offline wings (one block: the wings' module names may move).
from thesis_rl.car.checks import TARGETS, exact_optimum, reproduction_checks, target_case
from thesis_rl.car.checks import THESIS_REPORTED as CAR_THESIS_REPORTED
from thesis_rl.car.records import load_results as load_car_results
from thesis_rl.car.records import results_path as car_results_path
from thesis_rl.car.records import select
from thesis_rl.offline.halfcheetah import load_results as load_halfcheetah_results
from thesis_rl.offline.halfcheetah import results_path as halfcheetah_results_path
from thesis_rl.offline.halfcheetah import summary_rows as halfcheetah_summary_rows

from .._io import atomic_write_text
from ..paths import project_root
from ..stats import mean_std_text

#: The marker comments around the generated section of README.md (everything between is replaced).
START = "<!-- results: generated from results/*.json by `thesis-rl readme`; do not edit by hand -->"
END = "<!-- /results -->"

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


def _returns_text(records: Sequence[Mapping[str, Any]]) -> str:
    """``"return 60.0 ± 0.0"`` where every episode of every seed returns the same (no random fine on
    the way), else ``"μ …, CVaR …"`` (mean and CVaR_0.1 of the return, each mean ± std over seeds)."""
    means = [float(r["mean"]) for r in records]
    cvars = [float(r["cvar_0.1"]) for r in records]
    if all(abs(m - c) < 1e-6 * max(1.0, abs(m)) for m, c in zip(means, cvars, strict=True)):
        return f"return {mean_std_text(means)}"
    return f"μ {mean_std_text(means)}, CVaR {mean_std_text(cvars)}"


def car_seeds_text(records: Sequence[Mapping[str, Any]]) -> str:
    """What a case's seeds did, grouped by outcome, largest group first, e.g.
    ``"4/5 arrive in T 23, speeding 13 steps: μ 75.0 ± 0.2, CVaR 6.1 ± 1.7; 1/5 never arrives:
    return -4000.0"``. A group of one seed shows its value alone (no ±)."""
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
        parts.append(f"{head}: {_returns_text(recs)}")
    return "; ".join(parts)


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
        rows.append(f"| {check['case']} | {optimum} | {thesis} | {car_seeds_text(recs)} | {met} |")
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
        "model; speeding is in steps per episode."
    )
    std = (
        "± is the sample standard deviation over seeds (ddof = 1); a group of one seed shows its "
        "value alone."
    )
    return "\n".join([car_text, "", hc_text, "", std])


def results_section(car: Mapping[str, Any], halfcheetah: Mapping[str, Any]) -> str:
    """The README's results section (legend and table, markdown) from the two results files'
    contents: the Car rows (:func:`car_rows`), then the HalfCheetah rows of the offline wing."""
    rows = [*HEADER, *car_rows(car), *halfcheetah_summary_rows(halfcheetah)]
    return legend(car, halfcheetah) + "\n\n" + "\n".join(rows)


def committed_section(profile: str = README_PROFILE) -> str:
    """:func:`results_section` of the results files under ``results/`` (profile quick or full)."""
    car = load_car_results(car_results_path(profile))
    halfcheetah = load_halfcheetah_results(halfcheetah_results_path(profile))
    return results_section(car, halfcheetah)


# --------------------------------------------------------------------------------------------------
# README.md between its markers
# --------------------------------------------------------------------------------------------------


def readme_path() -> Path:
    """``README.md`` at the project root."""
    return project_root() / "README.md"


def generated_part(text: str) -> str:
    """The text between the README's markers (without the markers and their newlines)."""
    if text.count(START) != 1 or text.count(END) != 1:
        raise ValueError(
            f"the README must hold each marker exactly once: {START!r} and {END!r} "
            f"(found {text.count(START)} and {text.count(END)})"
        )
    body = text.split(START)[1].split(END)[0]
    if not body.startswith("\n") or not body.endswith("\n"):
        raise ValueError("each README marker must stand on its own line")
    return body[1:-1]


def splice(text: str, section: str) -> str:
    """``text`` with the part between the markers replaced by ``section``."""
    generated_part(text)  # the markers are there, once each, on their own lines
    head, rest = text.split(START)
    _, tail = rest.split(END)
    return f"{head}{START}\n{section}\n{END}{tail}"


def update_readme(path: str | Path | None = None, section: str | None = None) -> bool:
    """Write ``section`` (default: :func:`committed_section`) between the README's markers,
    atomically; True when the README changed."""
    target = Path(path) if path is not None else readme_path()
    text = target.read_text(encoding="utf-8")
    new = splice(text, committed_section() if section is None else section)
    if new == text:
        return False
    atomic_write_text(target, new)
    return True


def readme_is_current(path: str | Path | None = None, section: str | None = None) -> bool:
    """True when the README's generated part equals ``section`` (default: :func:`committed_section`)."""
    target = Path(path) if path is not None else readme_path()
    want = committed_section() if section is None else section
    return generated_part(target.read_text(encoding="utf-8")) == want
