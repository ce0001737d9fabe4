"""The HalfCheetah results chapter (notebook 06): the run grid, the results file, checks and figures.

What lives here, in the order the chapter uses it:

- the experiment grid: O-DDACVaR with α = 1 ("Mean") and α = 0.1 ("CVaR"), behaviour cloning
  ("BC", the bar offline RL is judged against) and DDACVaR without its behaviour model
  ("DDACVaR-no-VAE", the VAE's ablation), × seeds, on the profile's generated dataset
  (:func:`halfcheetah_grid`); each seed draws its own fines onto the data (``relabel_seed = seed``);
- one record per finished run from its final evaluation (500 episodes of 200 steps at quick and
  full), the results file ``results/halfcheetah.json`` (``build/results/`` at smoke) and its loader;
- the selected policy (the best training evaluation, :func:`~.loop.selection_key`) beside the
  final one in every record (``selected_*``);
- the chapter's comparisons as claims (:func:`chapter_claims`: the reproduction checks and what the
  prose states, each with bootstrap intervals and the probability of improvement), the reproduction
  checks read from them, and the table beside the finished thesis's numbers;
- what the task allows (:func:`fine_free_bound`) and the data's speeding from rest;
- one plotting function per figure; each returns a matplotlib Figure and writes nothing.

The algorithm's settings are :data:`AGENT_CONFIG` (α set per agent) at every profile; profiles
change only the budget (:func:`thesis_rl.budgets.halfcheetah_budget`), the dataset's size included.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .._io import read_results_file, write_results_file
from ..agents.bc import BCConfig
from ..agents.ddacvar import DDACVaRConfig
from ..agents.offline import ODDACVaRConfig
from ..budgets import halfcheetah_budget
from ..claims import VERDICT_WORDS, Claim
from ..display import markdown_table
from ..paths import check_profile, results_dir, runs_root
from ..plots import COLORS
from ..runs import canonical_config
from ..stats import (
    aggregate,
    align_metric,
    mean_std_over_seeds,
    mean_std_text,
    probability_of_improvement,
)
from .datasets import dataset_report
from .generate import dataset_id, submit_medium_dataset
from .loop import OfflineRunConfig, load_base_dataset, with_fingerprint

#: The CVaR level of the CVaR agent and of every reported statistic (thesis).
ALPHA = 0.1
#: O-DDACVaR's settings for the chapter: the thesis's (O-RAAC's halfcheetah-medium settings, λ = 0.5).
#: The grid trains the VAE first, alone, for the budget's ``vae_updates`` and freezes it (this
#: project): its loss involves neither the critic nor the actor, so one VAE per seed serves the Mean
#: and the CVaR agent, and each later update is about three times cheaper than one that also trains
#: the 750-750 VAE.
AGENT_CONFIG = ODDACVaRConfig()
#: The VAE's ablation: DDACVaR's IQN critic and tanh actor with TD3's target smoothing,
#: risk-neutral, trained on the data with no behaviour model (this project).
BASELINE_CONFIG = DDACVaRConfig()
#: Behaviour cloning, trained and evaluated like the others (same batches, updates, evaluations).
BC_CONFIG = BCConfig()
#: The agents of the grid: label → (agent kind, α); behaviour cloning has no α.
AGENTS: dict[str, tuple[str, float | None]] = {
    "Mean": ("oddacvar", 1.0),
    "CVaR": ("oddacvar", ALPHA),
    "BC": ("bc", None),
    "DDACVaR-no-VAE": ("ddacvar-no-vae", 1.0),
}
#: The baselines, drawn apart from the two agents where their scales differ.
BASELINES = ("BC", "DDACVaR-no-VAE")
AGENT_COLORS = {
    "Mean": COLORS["risk_neutral"], "CVaR": COLORS["risk_averse"], "BC": "#2CA02C",
    "DDACVaR-no-VAE": "#7F7F7F",
}  # fmt: skip
#: The finished thesis's HalfCheetah numbers (its §5.2: 500 evaluation episodes of 200 steps).
THESIS_REPORTED: dict[str, dict[str, float]] = {
    "Mean": {"mean": 220.75, "cvar_0.1": -131.77},
    "CVaR": {"mean": 238.18, "cvar_0.1": 130.63},
}


def halfcheetah_grid(
    profile: str,
    dataset: str | None = None,
    seeds: Sequence[int] | None = None,
    agents: Sequence[str] = tuple(AGENTS),
    base=None,
) -> list[OfflineRunConfig]:
    """Every run of the chapter at ``profile``: the agents × seeds 0 … n_seeds − 1 on ``dataset``
    (default: the profile's generated dataset). ``base``: the dataset already loaded, to compute its
    fingerprint without reading it again."""
    b = halfcheetah_budget(profile)
    unknown = sorted(set(agents) - set(AGENTS))
    if unknown:
        raise ValueError(f"unknown agents {unknown}: choose from {sorted(AGENTS)}")
    source = dataset or dataset_id(profile)
    configs = []
    for label in agents:
        kind, alpha = AGENTS[label]
        cfg = {"oddacvar": AGENT_CONFIG, "bc": BC_CONFIG}.get(kind, BASELINE_CONFIG)
        if kind == "oddacvar":
            cfg = dataclasses.replace(cfg, vae_pretrain_updates=b.vae_updates)
        if alpha is not None:
            cfg = dataclasses.replace(cfg, alpha=alpha)
        for s in range(b.n_seeds) if seeds is None else seeds:
            configs.append(
                OfflineRunConfig(
                    dataset=source, agent=kind, seed=s, relabel_seed=s,
                    total_updates=b.total_updates, eval_every=b.eval_every,
                    eval_episodes=b.eval_episodes, episode_steps=b.episode_steps,
                    final_eval_episodes=b.final_eval_episodes, eval_alpha=ALPHA,
                    value_episodes=b.value_episodes, agent_config=cfg,
                )
            )  # fmt: skip
    if not configs:
        return configs
    first = with_fingerprint(configs[0], base)
    return [dataclasses.replace(c, dataset_hash=first.dataset_hash) for c in configs]


def chapter_dataset(profile: str, seed: int = 0, progress: bool = True) -> tuple[str, Any, dict]:
    """The profile's generated medium dataset: made (or reused) under ``datasets/``, as one task on
    the grids' executor (:func:`~.generate.submit_medium_dataset`), loaded here as an
    :class:`~thesis_rl.offline_data.OfflineDataset` (plain rewards) and reported as D4RL does.
    Returns (dataset id, dataset, report)."""
    made_id = submit_medium_dataset(
        profile, seed=seed, runs_root=runs_root(profile), progress=progress
    )
    base, fingerprint = load_base_dataset(made_id)
    report = {"id": made_id, "fingerprint": fingerprint, **dataset_report(base)}
    stored = base.metadata.get("minari", {}).get("thesis_rl", {})  # what the generator recorded
    behaviour = stored.get("behaviour") or {}
    # timings stay out: the results file must not change when nothing but the clock did
    report["behaviour"] = {k: v for k, v in behaviour.items() if not k.endswith("seconds")}
    report["generation"] = stored.get("settings")
    steps = halfcheetah_budget(profile).episode_steps
    report["speeding_from_rest"] = speeding_from_rest(base, steps)
    report["max_speed"] = float(np.max(base.extras["x_velocity"]))
    return made_id, base, report


def dataset_table(data_id: str, report: Mapping[str, Any]) -> str:
    """The dataset as one markdown row: its size, mean return, D4RL-normalised score, share of steps
    above the speed limit, and the behaviour policy's evaluation return (:func:`chapter_dataset`)."""
    behaviour = report.get("behaviour") or {}
    row = (
        f"`{data_id}`", f"{report['transitions']:,}", report["episodes"],
        f"{report['mean_return']:.0f}", f"{report['normalized_score']:.1f}",
        f"{100 * report['speeding_share']:.0f}%",
        f"evaluation return {behaviour.get('final_eval_return', math.nan):.0f} after "
        f"{behaviour.get('steps', 0):,} {behaviour.get('learner', 'td3').upper()} steps",
    )  # fmt: skip
    header = ("dataset", "transitions", "episodes", "mean return", "normalised score",
              "steps above 4 m/s", "behaviour policy")  # fmt: skip
    return markdown_table([row], header)


# --------------------------------------------------------------------------------------------------
# Records and the results file
# --------------------------------------------------------------------------------------------------


def agent_alpha(config: OfflineRunConfig | Mapping[str, Any]) -> float | None:
    """The actor's CVaR level α of a run (its config, or the config's data as a run folder keeps
    it); None for behaviour cloning, which has none."""
    alpha = canonical_config(config)["agent_config"].get("alpha")
    return None if alpha is None else float(alpha)


def agent_label(config: OfflineRunConfig | Mapping[str, Any]) -> str:
    """The chapter's name of a run's agent: "Mean" / "CVaR" (O-DDACVaR with α = 1 / α < 1), "BC"
    or "DDACVaR-no-VAE"."""
    kind = canonical_config(config)["agent"]
    if kind != "oddacvar":
        return {"bc": "BC", "ddacvar-no-vae": "DDACVaR-no-VAE"}[kind]
    return "Mean" if agent_alpha(config) == 1.0 else "CVaR"


def run_record(run) -> dict:
    """One record of the results file: a finished run's final evaluation (the final policy's, under
    the keys ``mean``, ``cvar_0.1``, …) and, for a run with model selection, the selected policy's
    on the same test episodes (the same keys prefixed ``selected_``, with the update it was taken
    at, the statistic that chose it and that statistic's value on the selection's episodes)."""
    cfg, final = run.config, run.summary()["final"]
    if cfg.get("eval_alpha") != ALPHA:
        raise ValueError(
            f"run {run.path.name} reports CVaR at level {cfg.get('eval_alpha')}, the results file "
            f"needs {ALPHA}"
        )
    record = {
        "agent": agent_label(cfg),
        "alpha": agent_alpha(cfg),
        "seed": cfg["seed"],
        "relabel_seed": cfg["relabel_seed"],
        "episodes": cfg["final_eval_episodes"],
        "episode_steps": cfg["episode_steps"],
        "mean": final["eval_mean"],
        "cvar_0.1": final["eval_cvar"],
        "speeding_steps": final["eval_speeding"],
        "fines": final["eval_fines"],
        "updates": cfg["total_updates"],
        "run": run.path.name,
    }
    record.update(_value_fields(final, ""))
    selected = run.summary().get("selected")
    if selected:  # the model selection's agent, on the same test episodes
        record.update({
            "selected_update": selected["update"], "selected_by": selected["selection_key"],
            "selected_score": selected["selection_score"], "selected_mean": selected["eval_mean"],
            "selected_cvar_0.1": selected["eval_cvar"],
            "selected_speeding_steps": selected["eval_speeding"],
            "selected_fines": selected["eval_fines"], **_value_fields(selected, "selected_"),
        })  # fmt: skip
    return record


def _value_fields(evaluation: Mapping[str, Any], prefix: str) -> dict[str, float]:
    check = evaluation.get("value_check")
    if not check:
        return {}
    return {
        f"{prefix}critic_estimate": float(np.mean(check["critic_mean"])),
        f"{prefix}discounted_return": float(np.mean(check["discounted_return"])),
    }


def results_from_runs(runs: Iterable, profile: str, dataset: Mapping[str, Any]) -> dict:
    """The results file's content: ``{"profile", "dataset", "records"}``."""
    records = sorted((run_record(r) for r in runs), key=lambda r: (list(AGENTS).index(r["agent"]),
                     r["seed"]))  # fmt: skip
    return {"profile": check_profile(profile), "dataset": dict(dataset), "records": records}


def results_path(profile: str) -> Path:
    """``results/halfcheetah.json`` at quick and full; ``build/results/`` at smoke (tests)."""
    return results_dir(profile) / "halfcheetah.json"


def write_results(results: Mapping[str, Any], path: str | Path | None = None) -> Path:
    """Write the results atomically to ``path`` (default: :func:`results_path` of their profile)."""
    target = Path(path) if path is not None else results_path(results.get("profile", "quick"))
    return write_results_file(results, target, required=("profile", "dataset", "records"))


def load_results(path: str | Path) -> dict:
    """Read a results file written by :func:`write_results`."""
    return read_results_file(
        path, "HalfCheetah", "run notebooks/06_results_halfcheetah.ipynb first"
    )


def metrics_by_agent(runs: Iterable) -> dict[str, list[list[dict]]]:
    """Each agent's runs' metrics tables (one list of rows per seed), in the order of ``runs``."""
    out: dict[str, list[list[dict]]] = {}
    for run in runs:
        out.setdefault(agent_label(run.config), []).append(run.metrics())
    return out


def final_returns(runs: Iterable, policy: str = "final") -> dict[str, np.ndarray]:
    """Each agent's returns of the final evaluation, pooled over its seeds: of the final policies,
    or of the selected ones (``policy="selected"``; runs without selection are left out)."""
    if policy not in ("final", "selected"):
        raise ValueError(f"policy must be 'final' or 'selected', got {policy!r}")
    out: dict[str, list[float]] = {}
    for run in runs:
        evaluation = run.summary().get(policy)
        if evaluation:
            out.setdefault(agent_label(run.config), []).extend(evaluation["returns"])
    return {label: np.asarray(r, dtype=float) for label, r in out.items()}


def by_agent(records: Iterable[Mapping]) -> dict[str, list[dict]]:
    """Records grouped by agent label, in the grid's order, each sorted by seed."""
    out: dict[str, list[dict]] = {}
    for label in AGENTS:
        rows = sorted((dict(r) for r in records if r["agent"] == label), key=lambda r: r["seed"])
        if rows:
            out[label] = rows
    return out


# --------------------------------------------------------------------------------------------------
# Reproduction checks and the table
# --------------------------------------------------------------------------------------------------


def _seed_mean(rows: Sequence[Mapping], key: str) -> float:
    return float(np.mean([r[key] for r in rows])) if rows else math.nan


def _paired(left: Sequence[Mapping], right: Sequence[Mapping]) -> tuple[list, list]:
    """The records of the seeds both sides have, in seed order."""
    seeds = sorted({r["seed"] for r in left} & {r["seed"] for r in right})
    pick = lambda rows: [next(r for r in rows if r["seed"] == s) for s in seeds]  # noqa: E731
    return pick(left), pick(right)


def compare_claim(
    name: str,
    sentence: str,
    x: Sequence[float],
    y: Sequence[float],
    profile: str,
    min_seeds: int = 3,
    x_name: str = "x",
    y_name: str = "y",
    mean_holds: bool | None = None,
    extra_values: Mapping[str, Any] | None = None,
) -> Claim:
    """A chapter-06 claim "X is larger than Y" on per-seed scores ``x`` and ``y``: the means and
    their 95% stratified-bootstrap intervals and IQMs (:func:`~thesis_rl.stats.aggregate`) and the
    probability of improvement P(X > Y) with its interval. It holds when the interval lies above
    0.5 and the means agree (``mean_holds``, default mean(x) > mean(y)), does not hold when the
    interval lies below 0.5 and the means agree with that, and is not resolved otherwise or with
    fewer than ``min_seeds`` seeds."""

    x, y = [float(v) for v in x], [float(v) for v in y]
    n = min(len(x), len(y))
    values: dict[str, Any] = {"seeds": n}
    if n == 0:
        return Claim("06", name, sentence, values, None, profile, "no seeds on one side", 0)
    ax, ay = aggregate(x), aggregate(y)
    ok = (ax.mean > ay.mean) if mean_holds is None else mean_holds
    for label, a in ((x_name, ax), (y_name, ay)):
        values.update({
            label: a.mean, f"{label}-low": a.mean_ci[0], f"{label}-high": a.mean_ci[1],
            f"{label}-ci": a.text().replace("-", "−"), f"{label}-iqm": a.iqm,
            f"{label}-iqm-ci": a.iqm_text().replace("-", "−"),
        })  # fmt: skip
    values["on-the-means"] = "yes" if ok else "no"
    if len(x) == len(y):
        imp = probability_of_improvement(x, y)
        values.update({"p": imp.p, "p-low": imp.ci[0], "p-high": imp.ci[1],
                       "p-text": imp.text()})  # fmt: skip
        verdict = imp.verdict
    else:
        verdict = None
    if n < min_seeds or verdict is None or verdict != ok:
        holds = None
    else:
        holds = verdict
    detail = (
        f"P({x_name} > {y_name}) over {n} seeds with its 95% stratified-bootstrap interval; "
        f"holds if the interval lies above 0.5 and the means agree, fails if below and they "
        f"agree; needs {min_seeds} seeds"
    )
    values.update(extra_values or {})
    return Claim("06", name, sentence, values, holds, profile, detail, n)


#: The four reproduction checks: (claim name, the target as the checks table states it).
REPRODUCTION_TARGETS = (
    ("cvar-speeds-less", "CVaR agent speeds in ≤ half the steps of the Mean agent"),
    ("cvar-tail-above-mean", "CVaR agent's CVaR_0.1 above the Mean agent's"),
    ("cvar-tail-above-bc", "CVaR agent's CVaR_0.1 above behaviour cloning's"),
    ("mean-above-bc", "Mean agent's mean return ≥ behaviour cloning's"),
)


def reproduction_claims(results: Mapping[str, Any], min_seeds: int = 3) -> list[Claim]:
    """The thesis's offline result as four claims on the final policies (:func:`compare_claim`):
    the CVaR agent speeds in at most half the steps of the Mean agent (X: half the Mean agent's
    speeding, Y: the CVaR agent's); its CVaR_0.1 is above the Mean agent's and above behaviour
    cloning's; the Mean agent's mean return is at least behaviour cloning's."""
    groups, profile = by_agent(results["records"]), results["profile"]
    mean, cv, bc = (groups.get(k, []) for k in ("Mean", "CVaR", "BC"))
    (n1, t1), (n2, t2), (n3, t3), (n4, t4) = REPRODUCTION_TARGETS
    m, c = _paired(mean, cv)
    half = [0.5 * r["speeding_steps"] for r in m]
    speeds = [r["speeding_steps"] for r in c]
    claims = [compare_claim(
        n1, t1, half, speeds, profile, min_seeds, "half-mean", "cvar",
        mean_holds=bool(np.mean(speeds) <= np.mean(half)) if speeds else False,
        extra_values={"mean": float(np.mean([r["speeding_steps"] for r in m])) if m else None},
    )]  # fmt: skip
    claims.append(compare_claim(n2, t2, [r["cvar_0.1"] for r in c], [r["cvar_0.1"] for r in m],
                                profile, min_seeds, "cvar", "mean"))  # fmt: skip
    c3, b3 = _paired(cv, bc)
    claims.append(compare_claim(n3, t3, [r["cvar_0.1"] for r in c3], [r["cvar_0.1"] for r in b3],
                                profile, min_seeds, "cvar", "bc"))  # fmt: skip
    m4, b4 = _paired(mean, bc)
    x4, y4 = [r["mean"] for r in m4], [r["mean"] for r in b4]
    claims.append(compare_claim(
        n4, t4, x4, y4, profile, min_seeds, "mean", "bc",
        mean_holds=bool(np.mean(x4) >= np.mean(y4)) if x4 else False,
    ))  # fmt: skip
    return claims


#: Each check's two sides as its "measured" column prints them: (label, claim value) each.
_SIDES = {
    "cvar-speeds-less": (("CVaR", "cvar"), ("Mean", "mean")),
    "cvar-tail-above-mean": (("CVaR", "cvar"), ("Mean", "mean")),
    "cvar-tail-above-bc": (("CVaR", "cvar"), ("BC", "bc")),
    "mean-above-bc": (("Mean", "mean"), ("BC", "bc")),
}


def reproduction_checks(results: Mapping[str, Any], min_seeds: int = 3) -> list[dict]:
    """The chapter's targets (:data:`REPRODUCTION_TARGETS`) read from :func:`reproduction_claims`:
    ``passed`` on the means over seeds (the thesis's reading; it needs ``min_seeds`` seeds of both
    sides), ``holds`` the claim's verdict with its uncertainty (True, False or None: not
    resolved), ``claim`` its key."""
    checks = []
    for claim in reproduction_claims(results, min_seeds):
        v = claim.values
        (left, lk), (right, rk) = _SIDES[claim.name]
        lv, rv = (math.nan if v.get(k) is None else v[k] for k in (lk, rk))
        checks.append({
            "target": claim.sentence, "measured": f"{left} {lv:.1f} vs {right} {rv:.1f}",
            "seeds": claim.seeds, "passed": bool(v["on-the-means"] == "yes"
                                                 and claim.seeds >= min_seeds),
            "holds": claim.holds, "claim": claim.key, "p": v.get("p-text", "–"),
        })  # fmt: skip
    return checks


def fine_free_bound(episode_steps: int, speed_limit: float = 4.0) -> float:
    """An upper bound on the return of an episode that is never fined: the reward of a step is
    the forward velocity less a control cost, v − 0.1‖a‖² ≤ v, and without a fine v ≤ the speed
    limit, so the return is at most ``speed_limit · episode_steps`` (loose: it counts no control
    cost and no acceleration from rest)."""
    return float(speed_limit) * int(episode_steps)


def speeding_pays_above(
    speed_limit: float = 4.0, penalty: float = 100.0, prob: float = 0.05
) -> float:
    """The speed above which a step beats a step at the limit in expectation: a step at v > limit
    gains at most v − limit and loses ``prob · penalty`` on average, so v > limit + prob·penalty."""
    return float(speed_limit) + float(prob) * abs(float(penalty))


def speeding_from_rest(base, episode_steps: int, speed_limit: float = 4.0) -> float:
    """The dataset's speeding steps in the first ``episode_steps`` steps of its episodes (each
    starts at rest, from the env's reset), averaged over the episodes that long: the rate an
    evaluation episode of ``episode_steps`` steps from rest would show if it behaved like the data."""
    speed = np.asarray(base.extras["x_velocity"], dtype=float)
    ids = np.asarray(base.episode_ids)
    counts = []
    for e in np.unique(ids):
        v = speed[ids == e]
        if len(v) >= episode_steps:
            counts.append(float(np.sum(v[:episode_steps] > speed_limit)))
    if not counts:
        raise ValueError(f"no episode of the dataset has {episode_steps} steps")
    return float(np.mean(counts))


def chapter_claims(
    results: Mapping[str, Any], bound: float | None = None, min_seeds: int = 3
) -> list[Claim]:
    """Every comparison chapter 06 states about its final policies: the four reproduction claims
    (:func:`reproduction_claims`), the CVaR agent's mean return against the Mean agent's, each
    O-DDACVaR agent's selected policy against its final one (on its objective), the critics'
    errors (DDACVaR-no-VAE's estimate above what its policy obtains, O-DDACVaR's below), and, with
    ``bound`` (:func:`fine_free_bound`), every agent's mean return below half of it."""
    profile, groups = results["profile"], by_agent(results["records"])
    claims = reproduction_claims(results, min_seeds)
    m, c = _paired(groups.get("Mean", []), groups.get("CVaR", []))
    claims.append(compare_claim(
        "cvar-mean-above-mean-agent", "the CVaR agent's mean return is above the Mean agent's",
        [r["mean"] for r in c], [r["mean"] for r in m], profile, min_seeds, "cvar", "mean",
    ))  # fmt: skip
    for label, key, stat in (("CVaR", "cvar_0.1", "CVaR_0.1"), ("Mean", "mean", "mean return")):
        rows = [r for r in groups.get(label, []) if f"selected_{key}" in r]
        claims.append(compare_claim(
            f"{label.lower()}-selected-above-final",
            f"the {label} agent's selected policy has a higher test {stat} than its final policy",
            [r[f"selected_{key}"] for r in rows], [r[key] for r in rows], profile, min_seeds,
            "selected", "final",
            extra_values={"update": float(np.mean([r["selected_update"] for r in rows]))
                          if rows else None},
        ))  # fmt: skip
    for label, name, over in (("DDACVaR-no-VAE", "no-vae-critic-overestimates", True),
                              ("Mean", "mean-critic-underestimates", False),
                              ("CVaR", "cvar-critic-underestimates", False)):  # fmt: skip
        rows = [r for r in groups.get(label, []) if "critic_estimate" in r]
        est, got = [r["critic_estimate"] for r in rows], [r["discounted_return"] for r in rows]
        word = "above" if over else "below"
        sentence = (f"the {label} agent's critic estimates the discounted return from the start "
                    f"states {word} what its final policy obtains")  # fmt: skip
        x, y, xn, yn = (
            (est, got, "estimate", "obtained") if over else (got, est, "obtained", "estimate")
        )
        claims.append(compare_claim(name, sentence, x, y, profile, min_seeds, xn, yn))
    if bound is not None:
        highs = {label: aggregate([r["mean"] for r in rows]).mean_ci[1]
                 for label, rows in groups.items()}  # fmt: skip
        enough = min((len(r) for r in groups.values()), default=0) >= min_seeds
        values = {"bound": bound, "half": 0.5 * bound,
                  **{f"{k.lower()}-high": v for k, v in highs.items()}}  # fmt: skip
        ok = all(v < 0.5 * bound for v in highs.values())
        claims.append(Claim(
            "06", "agents-below-half-the-bound",
            "every agent's mean return lies below half of the fine-free bound",
            values, (ok if enough else None) if ok else False, profile,
            "the upper end of each agent's 95% interval of the mean against half the bound",
            min((len(r) for r in groups.values()), default=0),
        ))  # fmt: skip
    return claims


def checks_table(checks: Sequence[Mapping]) -> str:
    """The checks as a markdown table: target | measured (means over seeds) | seeds | result on
    the means | probability of improvement [95% interval] | verdict with its uncertainty."""
    rows = [
        (c["target"], c["measured"], c["seeds"], "pass" if c["passed"] else "FAIL", c.get("p", "–"),
         VERDICT_WORDS[c.get("holds")])
        for c in checks
    ]  # fmt: skip
    header = ("target", "measured (mean over seeds)", "seeds", "result", "P(improvement)",
              "verdict")  # fmt: skip
    return markdown_table(rows, header)


def results_table(results: Mapping[str, Any]) -> str:
    """Per agent: mean return, CVaR_0.1 and speeding steps (mean ± std over seeds) beside the
    finished thesis's numbers, as a markdown table."""

    def ms(rows: Sequence[Mapping], key: str) -> str:
        return mean_std_text([r[key] for r in rows])

    rows = []
    for label, recs in by_agent(results["records"]).items():
        t = THESIS_REPORTED.get(label, {})
        rows.append((
            label, len(recs), ms(recs, "mean"), ms(recs, "cvar_0.1"), ms(recs, "speeding_steps"),
            t.get("mean"), t.get("cvar_0.1"),
        ))  # fmt: skip
    header = ("agent", "seeds", "mean return", "CVaR_0.1", "speeding steps / episode",
              "thesis mean", "thesis CVaR_0.1")  # fmt: skip
    return markdown_table(rows, header)


# --------------------------------------------------------------------------------------------------
# Figures (one function each; only plots.save_figure writes files)
# --------------------------------------------------------------------------------------------------


def soft_target_time_constant(config) -> float:
    """Updates for the critic's estimate to close a fraction 1 − 1/e of its gap to the fixed point,
    d / (τ·(1 − γ)): the targets move a fraction τ every d = ``policy_delay`` updates, and each of
    their moves carries only (1 − γ) of the gap into the estimate (a critic that fits its target
    at once; this project's approximation)."""
    return config.policy_delay / (config.polyak * (1.0 - config.gamma))


def value_check_rows(runs: Iterable) -> list[tuple]:
    """Per finished run with a value check: agent, seed, the critic's estimate at the start states of
    the 1000-step episodes and the discounted return they obtained (means over the episodes)."""
    rows = []
    for run in runs:
        check = run.summary()["final"].get("value_check")
        if check:
            rows.append((
                agent_label(run.config), run.config["seed"],
                f"{np.mean(check['critic_mean']):.1f}", f"{np.mean(check['discounted_return']):.1f}",
            ))  # fmt: skip
    return rows


def true_values(runs: Iterable) -> dict[str, float]:
    """Per agent: the discounted return of the final policies' 1000-step episodes (mean over the
    episodes, then over seeds), the value its critic should converge to."""
    out: dict[str, list[float]] = {}
    for run in runs:
        check = run.summary()["final"].get("value_check")
        if check:
            out.setdefault(agent_label(run.config), []).append(
                float(np.mean(check["discounted_return"]))
            )
    return {label: float(np.mean(v)) for label, v in out.items()}


def selection_table(results: Mapping[str, Any]) -> str:
    """Per agent with model selection: the update its selected policies were taken at, and the test
    mean return and CVaR_0.1 of the final and the selected policies (mean ± std over seeds), on
    the same 500 test episodes."""
    rows = []
    for label, recs in by_agent(results["records"]).items():
        recs = [r for r in recs if "selected_mean" in r]
        if recs:
            rows.append((
                label, len(recs), mean_std_text([r["selected_update"] for r in recs]),
                mean_std_text([r["mean"] for r in recs]),
                mean_std_text([r["selected_mean"] for r in recs]),
                mean_std_text([r["cvar_0.1"] for r in recs]),
                mean_std_text([r["selected_cvar_0.1"] for r in recs]),
            ))  # fmt: skip
    header = ("agent", "seeds", "selected at update", "final mean", "selected mean",
              "final CVaR_0.1", "selected CVaR_0.1")  # fmt: skip
    return markdown_table(rows, header)


def curve_summary(groups: Mapping[str, Sequence[Sequence[Mapping]]], key: str) -> dict:
    """Per agent, the training curve ``key`` as the figures draw it (the mean over seeds at each
    evaluation, each seed held at its last): its lowest and highest value, its last, and its
    highest before the last 10% of training, ``{label: {"low", "high", "last", "peak"}}``."""

    out = {}
    for label, runs in groups.items():
        updates = sorted({r["update"] for run in runs for r in run})
        if not updates:
            continue
        grid = np.asarray(updates, dtype=float)
        mean, _, _ = mean_std_over_seeds(align_metric(runs, key, grid, x="update"))
        early = mean[grid <= 0.9 * grid[-1]]
        out[label] = {
            "low": float(np.min(mean)), "high": float(np.max(mean)), "last": float(mean[-1]),
            "peak": float(np.max(early)) if len(early) else float(mean[0]),
        }  # fmt: skip
    return out


def interval_rows(claims: Iterable[Claim]) -> list[tuple]:
    """Per claim of :func:`compare_claim`: its sentence, each side's mean and IQM with their 95%
    intervals (X first), as table rows."""
    rows = []
    for c in claims:
        sides = [k[: -len("-iqm-ci")] for k in c.values if k.endswith("-iqm-ci")]
        if len(sides) == 2:
            rows.append((c.sentence, *(c.values[f"{s}-ci"] for s in sides),
                         *(c.values[f"{s}-iqm-ci"] for s in sides)))  # fmt: skip
    return rows
