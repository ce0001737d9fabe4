"""The HalfCheetah results chapter (notebook 06): the run grid, the results file, checks and figures.

What lives here, in the order the chapter uses it:

- the experiment grid: O-DDACVaR with α = 1 ("Mean") and α = 0.1 ("CVaR"), and the plain offline
  baseline ("offline-td3"), × seeds, on the profile's generated dataset (:func:`halfcheetah_grid`);
- one record per finished run from its final evaluation (500 episodes of 200 steps at quick and
  full), the results file ``results/halfcheetah.json`` (``build/results/`` at smoke) and its loader;
- the reproduction checks and the table beside the finished thesis's numbers;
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

import matplotlib.pyplot as plt
import numpy as np

from .._io import read_results_file, write_results_file
from ..agents.ddacvar import DDACVaRConfig
from ..agents.offline import ODDACVaRConfig
from ..budgets import halfcheetah_budget
from ..display import markdown_table
from ..paths import check_profile, results_dir, runs_root
from ..plots import COLORS
from ..runs import canonical_config
from ..stats import mean_std_text
from .generate import dataset_id
from .loop import OfflineRunConfig, with_fingerprint

#: The CVaR level of the CVaR agent and of every reported statistic (thesis).
ALPHA = 0.1
#: O-DDACVaR's settings for the chapter: the thesis's (O-RAAC's halfcheetah-medium settings, λ = 0.5).
#: The grid trains the VAE first, alone, for the budget's ``vae_updates`` and freezes it (this
#: project): its loss involves neither the critic nor the actor, so one VAE per seed serves the Mean
#: and the CVaR agent, and each later update is about three times cheaper than one that also trains
#: the 750-750 VAE.
AGENT_CONFIG = ODDACVaRConfig()
#: The plain offline baseline: DDACVaR's IQN critic and tanh actor with TD3's target smoothing,
#: risk-neutral, and no behaviour model.
BASELINE_CONFIG = DDACVaRConfig()
#: The agents of the grid: label → (agent kind, α).
AGENTS: dict[str, tuple[str, float]] = {
    "Mean": ("oddacvar", 1.0),
    "CVaR": ("oddacvar", ALPHA),
    "offline-td3": ("offline-td3", 1.0),
}
AGENT_COLORS = {
    "Mean": COLORS["risk_neutral"], "CVaR": COLORS["risk_averse"], "offline-td3": "#7F7F7F",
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
        cfg = AGENT_CONFIG if kind == "oddacvar" else BASELINE_CONFIG
        if kind == "oddacvar":
            cfg = dataclasses.replace(cfg, vae_pretrain_updates=b.vae_updates)
        for s in range(b.n_seeds) if seeds is None else seeds:
            configs.append(
                OfflineRunConfig(
                    dataset=source, agent=kind, seed=s,
                    total_updates=b.total_updates, eval_every=b.eval_every,
                    eval_episodes=b.eval_episodes, episode_steps=b.episode_steps,
                    final_eval_episodes=b.final_eval_episodes, eval_alpha=ALPHA,
                    value_episodes=b.value_episodes,
                    agent_config=dataclasses.replace(cfg, alpha=alpha),
                )
            )  # fmt: skip
    if not configs:
        return configs
    first = with_fingerprint(configs[0], base)
    return [dataclasses.replace(c, dataset_hash=first.dataset_hash) for c in configs]


def chapter_dataset(profile: str, seed: int = 0, progress: bool = True) -> tuple[str, Any, dict]:
    """The profile's generated medium dataset: made (or reused) under ``datasets/``, as one task on
    the grids' executor (:func:`~.generate.submit_medium_dataset`), loaded here as an
    :class:`~thesis_rl.offline.datasets.OfflineDataset` (plain rewards) and reported as D4RL does.
    Returns (dataset id, dataset, report)."""
    from .datasets import dataset_report
    from .generate import submit_medium_dataset
    from .loop import load_base_dataset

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
        f"{behaviour.get('steps', 0):,} TD3 steps",
    )  # fmt: skip
    header = ("dataset", "transitions", "episodes", "mean return", "normalised score",
              "steps above 4 m/s", "behaviour policy")  # fmt: skip
    return markdown_table([row], header)


# --------------------------------------------------------------------------------------------------
# Records and the results file
# --------------------------------------------------------------------------------------------------


def agent_alpha(config: OfflineRunConfig | Mapping[str, Any]) -> float:
    """The actor's CVaR level α of a run (its config, or the config's data as a run folder keeps it)."""
    return float(canonical_config(config)["agent_config"]["alpha"])


def agent_label(config: OfflineRunConfig | Mapping[str, Any]) -> str:
    """The chapter's name of a run's agent: "Mean" / "CVaR" (O-DDACVaR with α = 1 / α < 1) or
    "offline-td3"."""
    if canonical_config(config)["agent"] == "offline-td3":
        return "offline-td3"
    return "Mean" if agent_alpha(config) == 1.0 else "CVaR"


def run_record(run) -> dict:
    """One record of the results file: a finished run's final evaluation."""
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
        "episodes": cfg["final_eval_episodes"],
        "episode_steps": cfg["episode_steps"],
        "mean": final["eval_mean"],
        "cvar_0.1": final["eval_cvar"],
        "speeding_steps": final["eval_speeding"],
        "fines": final["eval_fines"],
        "updates": cfg["total_updates"],
        "run": run.path.name,
    }
    check = final.get("value_check")
    if check:
        record["critic_estimate"] = float(np.mean(check["critic_mean"]))
        record["discounted_return"] = float(np.mean(check["discounted_return"]))
    return record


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


def final_returns(runs: Iterable) -> dict[str, np.ndarray]:
    """Each agent's returns of the final evaluation, pooled over its seeds."""
    out: dict[str, list[float]] = {}
    for run in runs:
        out.setdefault(agent_label(run.config), []).extend(run.summary()["final"]["returns"])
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


def reproduction_checks(results: Mapping[str, Any], min_seeds: int = 3) -> list[dict]:
    """The chapter's targets on the means over seeds: the CVaR agent speeds in at most half as many
    steps as the Mean agent; its CVaR_0.1 is higher; the Mean agent's mean return is at least the
    plain offline baseline's. Each needs ``min_seeds`` seeds of both agents to pass."""
    groups = by_agent(results["records"])
    mean, cv, td3 = (groups.get(k, []) for k in ("Mean", "CVaR", "offline-td3"))
    checks = []

    def add(text: str, left: str, lv: float, right: str, rv: float, ok: bool, n: int) -> None:
        enough = n >= min_seeds
        checks.append({
            "target": text, "measured": f"{left} {lv:.1f} vs {right} {rv:.1f}",
            "seeds": n, "passed": bool(ok and enough),
        })  # fmt: skip

    n = min(len(mean), len(cv))
    s_mean, s_cvar = _seed_mean(mean, "speeding_steps"), _seed_mean(cv, "speeding_steps")
    add("CVaR agent speeds in ≤ half the steps of the Mean agent", "CVaR", s_cvar, "Mean",
        s_mean, s_cvar <= 0.5 * s_mean, n)  # fmt: skip
    c_mean, c_cvar = _seed_mean(mean, "cvar_0.1"), _seed_mean(cv, "cvar_0.1")
    add("CVaR agent's CVaR_0.1 above the Mean agent's", "CVaR", c_cvar, "Mean", c_mean,
        c_cvar > c_mean, n)  # fmt: skip
    m_mean, m_td3 = _seed_mean(mean, "mean"), _seed_mean(td3, "mean")
    add("Mean agent's mean return ≥ the offline baseline's", "Mean", m_mean, "offline-td3", m_td3,
        m_mean >= m_td3, min(len(mean), len(td3)))  # fmt: skip
    return checks


def checks_table(checks: Sequence[Mapping]) -> str:
    """The checks as a markdown table: target | measured (means over seeds) | seeds | result."""
    rows = [
        (c["target"], c["measured"], c["seeds"], "pass" if c["passed"] else "FAIL") for c in checks
    ]
    return markdown_table(rows, ("target", "measured (mean over seeds)", "seeds", "result"))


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


def summary_rows(results: Mapping[str, Any]) -> list[str]:
    """Rows for the README's results table, in the Car's columns (case | exact optimum | thesis |
    this project | target met): one per agent, the exact optimum unknown ("–"), each agent's
    targets from :func:`reproduction_checks` (the offline baseline's reported as measured)."""
    checks = reproduction_checks(results)
    verdicts = {
        "CVaR": [checks[0], checks[1]],  # speeds half as often, higher CVaR_0.1
        "Mean": [checks[2]],  # at least the offline baseline's mean
    }
    rows = []
    for label, recs in by_agent(results["records"]).items():
        t = THESIS_REPORTED.get(label)
        thesis = f"μ {t['mean']}, CVaR {t['cvar_0.1']}" if t else "–"
        ours = ", ".join(
            f"{name} {mean_std_text([r[key] for r in recs])}"
            for name, key in (("μ", "mean"), ("CVaR", "cvar_0.1"), ("speeding", "speeding_steps"))
        )
        mine = verdicts.get(label)
        if mine:
            ok = all(c["passed"] for c in mine)
            met = f"{'yes' if ok else 'no'}: {len(recs)} seeds, " + "; ".join(
                f"{c['target']} ({c['measured']})" for c in mine
            )
        else:
            met = "reported as measured"
        rows.append(f"| HalfCheetah, {label} | – | {thesis} | {ours} | {met} |")
    return rows


# --------------------------------------------------------------------------------------------------
# Figures (one function each; only plots.save_figure writes files)
# --------------------------------------------------------------------------------------------------


def plot_training_curves(
    groups: Mapping[str, Sequence[Sequence[Mapping]]],
    key: str,
    ylabel: str,
    total_updates: int,
    title: str = "",
    hlines: Sequence[tuple[float, str, str]] = (),
) -> plt.Figure:
    """A metric against gradient updates per agent: mean ± 1 std over seeds (each seed held at its
    last evaluation), with horizontal reference lines ``(y, label, colour)``."""
    from ..stats import align_metric, mean_std_over_seeds

    fig, ax = plt.subplots()
    grid = np.linspace(0.0, float(total_updates), 200)  # (G,)
    for y, text, color in hlines:
        ax.axhline(y, color=color, lw=1.0, ls="--", label=text)
    for label, rows_per_seed in groups.items():
        mean, std, _ = mean_std_over_seeds(align_metric(rows_per_seed, key, grid, x="update"))
        color = AGENT_COLORS.get(label, COLORS["learned"])
        n = len(rows_per_seed)
        ax.plot(grid, mean, color=color, label=f"{label} ({n} seed{'s' if n != 1 else ''})")
        ax.fill_between(grid, mean - std, mean + std, color=color, alpha=0.2, lw=0)
    ax.set(xlabel="gradient updates", ylabel=ylabel, title=title)
    ax.legend(loc="best")
    fig.tight_layout()
    return fig


def plot_final_histogram(returns: Mapping[str, np.ndarray], alpha: float = ALPHA) -> plt.Figure:
    """Histograms of the final policies' returns per agent (pooled over seeds), with each agent's
    mean (solid) and CVaR_α (dashed)."""
    from ..risk import cvar

    fig, ax = plt.subplots()
    arrays = {k: np.asarray(v, dtype=float).reshape(-1) for k, v in returns.items()}
    pooled = np.concatenate(list(arrays.values()))
    bins = np.linspace(pooled.min(), pooled.max(), 41)
    for label, r in arrays.items():
        color = AGENT_COLORS.get(label, COLORS["learned"])
        mean, tail = float(r.mean()), float(cvar(r, alpha))
        ax.hist(r, bins=bins, color=color, alpha=0.5,
                label=f"{label}: μ = {mean:.1f}, CVaR$_{{{alpha:g}}}$ = {tail:.1f}")  # fmt: skip
        ax.axvline(mean, color=color, lw=1.2)
        ax.axvline(tail, color=color, lw=1.2, ls="--")
    ax.set(xlabel="return of a 200-step episode", ylabel="episodes")
    ax.legend(loc="upper left", title="solid: mean, dashed: CVaR", title_fontsize=8)
    fig.tight_layout()
    return fig


def plot_dataset(base, speed_limit: float = 4.0) -> plt.Figure:
    """The dataset's episode returns (plain reward) and the forward velocity of its steps, with the
    speed limit above which the relabelled rewards are fined."""
    fig, (ax_r, ax_v) = plt.subplots(1, 2, figsize=(8.5, 3.2))
    returns = base.episode_returns()
    ax_r.hist(returns, bins=30, color=COLORS["mean"])
    ax_r.axvline(float(np.mean(returns)), color=COLORS["exact"], lw=1.2,
                 label=f"mean {np.mean(returns):.0f}")  # fmt: skip
    ax_r.set(xlabel="episode return (plain reward)", ylabel="episodes")
    ax_r.legend()
    speed = np.asarray(base.extras["x_velocity"], dtype=float)
    share = float(np.mean(speed > speed_limit))
    ax_v.hist(speed, bins=60, color=COLORS["learned"])
    ax_v.axvline(speed_limit, color=COLORS["cvar"], lw=1.2, ls="--",
                 label=f"speed limit {speed_limit:g} ({100 * share:.0f}% of steps above)")  # fmt: skip
    ax_v.set(xlabel="forward velocity of a step", ylabel="steps")
    ax_v.legend(fontsize=7)
    fig.tight_layout()
    return fig
