"""The HalfCheetah results chapter (notebook 06): the run grid, the results file, checks and figures.

What lives here, in the order the chapter uses it:

- the experiment grid: O-DDACVaR with α = 1 ("Mean") and α = 0.1 ("CVaR"), behaviour cloning
  ("BC", the bar offline RL is judged against) and DDACVaR without its behaviour model
  ("DDACVaR-no-VAE", the VAE's ablation), × seeds, on the profile's generated dataset
  (:func:`halfcheetah_grid`); each seed draws its own fines onto the data (``relabel_seed = seed``);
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
from ..agents.bc import BCConfig
from ..agents.ddacvar import DDACVaRConfig
from ..agents.offline import ODDACVaRConfig
from ..budgets import halfcheetah_budget
from ..display import markdown_table
from ..paths import check_profile, results_dir, runs_root
from ..plots import COLORS
from ..risk import cvar
from ..runs import canonical_config
from ..stats import align_metric, mean_std_over_seeds, mean_std_text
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
    steps as the Mean agent; its CVaR_0.1 is above the Mean agent's and above behaviour cloning's;
    the Mean agent's mean return is at least behaviour cloning's. Each needs ``min_seeds`` seeds of
    both sides to pass."""
    groups = by_agent(results["records"])
    mean, cv, bc = (groups.get(k, []) for k in ("Mean", "CVaR", "BC"))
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
    c_bc = _seed_mean(bc, "cvar_0.1")
    add("CVaR agent's CVaR_0.1 above behaviour cloning's", "CVaR", c_cvar, "BC", c_bc,
        c_cvar > c_bc, min(len(cv), len(bc)))  # fmt: skip
    m_mean, m_bc = _seed_mean(mean, "mean"), _seed_mean(bc, "mean")
    add("Mean agent's mean return ≥ behaviour cloning's", "Mean", m_mean, "BC", m_bc,
        m_mean >= m_bc, min(len(mean), len(bc)))  # fmt: skip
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
    targets from :func:`reproduction_checks` (the baselines' reported as measured)."""
    checks = reproduction_checks(results)
    verdicts = {
        "CVaR": checks[:3],  # speeds half as often; CVaR_0.1 above the Mean agent's and BC's
        "Mean": [checks[3]],  # at least behaviour cloning's mean return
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
    floor: float | None = None,
) -> plt.Figure:
    """A metric against gradient updates per agent: mean ± 1 sample std over seeds (each seed held
    at its last evaluation), with horizontal reference lines ``(y, label, colour)`` (dotted) and,
    for a metric that cannot be negative such as a count, the bands clipped at ``floor``."""
    fig, ax = plt.subplots(figsize=(7.0, 3.8))
    grid = np.linspace(0.0, float(total_updates), 200)  # (G,)
    for y, text, color in hlines:
        ax.axhline(y, color=color, lw=1.0, ls=":", label=text)
    for label, rows_per_seed in groups.items():
        mean, std, _ = mean_std_over_seeds(align_metric(rows_per_seed, key, grid, x="update"))
        color = AGENT_COLORS.get(label, COLORS["learned"])
        n = len(rows_per_seed)
        low = mean - std if floor is None else np.maximum(mean - std, floor)
        ax.plot(grid, mean, color=color, label=f"{label} ({n} seed{'s' if n != 1 else ''})")
        ax.fill_between(grid, low, mean + std, color=color, alpha=0.2, lw=0)
    ax.set(xlabel="gradient updates", ylabel=ylabel, title=title)
    ax.legend(loc="center left", bbox_to_anchor=(1.01, 0.5), fontsize=8)
    fig.tight_layout()
    return fig


def training_reference_lines(key: str, dataset: Mapping[str, Any], episode_steps: int) -> list:
    """The reference lines of a training curve: the finished thesis's final levels of the two agents
    (mean return, CVaR_0.1) or, for speeding, the dataset's rate of steps above the limit in an
    episode of ``episode_steps`` steps."""
    if key == "eval_speeding":
        rate = float(dataset["speeding_share"]) * episode_steps
        return [(rate, f"dataset: {rate:.0f} of {episode_steps} steps", "#555555")]
    stat = {"eval_mean": "mean", "eval_cvar": "cvar_0.1"}[key]
    return [
        (THESIS_REPORTED[label][stat], f"thesis, {label}: {THESIS_REPORTED[label][stat]:g}",
         AGENT_COLORS[label])
        for label in ("Mean", "CVaR")
    ]  # fmt: skip


def plot_final_histogram(returns: Mapping[str, np.ndarray], alpha: float = ALPHA) -> plt.Figure:
    """Histograms of the final policies' returns, pooled over each agent's seeds: the two O-DDACVaR
    agents in the left panel, the baselines (:data:`BASELINES`) each in a panel of its own scale,
    each with its pooled mean (solid) and pooled CVaR_α (dashed) in the legend below it."""
    arrays = {k: np.asarray(v, dtype=float).reshape(-1) for k, v in returns.items()}
    panels = [[k for k in arrays if k not in BASELINES]] + [[k] for k in arrays if k in BASELINES]
    panels = [p for p in panels if p]
    widths = [2.0] + [1.0] * (len(panels) - 1)
    fig, axes = plt.subplots(
        1, len(panels), figsize=(3.0 + 2.6 * len(panels), 4.0), squeeze=False,
        gridspec_kw={"width_ratios": widths},
    )  # fmt: skip
    for ax, labels in zip(axes[0], panels, strict=True):
        pooled = np.concatenate([arrays[k] for k in labels])
        lo, hi = float(pooled.min()), float(pooled.max())
        bins = np.linspace(lo, hi if hi > lo else lo + 1.0, 41)
        for label in labels:
            r, color = arrays[label], AGENT_COLORS.get(label, COLORS["learned"])
            mean, tail = float(r.mean()), float(cvar(r, alpha))
            ax.hist(r, bins=bins, color=color, alpha=0.5,
                    label=f"{label}: μ {mean:.1f}, CVaR$_{{{alpha:g}}}$ {tail:.1f}")  # fmt: skip
            ax.axvline(mean, color=color, lw=1.2)
            ax.axvline(tail, color=color, lw=1.2, ls="--")
        ax.set(xlabel="return of a 200-step episode")
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.2), fontsize=8, frameon=False)
    axes[0][0].set(ylabel="episodes (pooled over seeds)")
    fig.suptitle("final policies; solid line: pooled mean, dashed: pooled CVaR", fontsize=9)
    fig.tight_layout()
    return fig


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


def plot_critic_estimates(
    groups: Mapping[str, Sequence[Sequence[Mapping]]],
    values: Mapping[str, float],
    time_constant: float,
) -> plt.Figure:
    """One panel per agent: its critic's estimate of the discounted return at the evaluation start
    states against gradient updates (mean ± 1 sample std over seeds), the discounted return its final
    policy obtains in 1000-step episodes (dotted), and the approach V(1 − exp(−n/T)) that the soft
    targets' time constant T predicts for a critic starting at 0 (dashed)."""
    labels = [k for k in groups if k in values]
    fig, axes = plt.subplots(1, len(labels), figsize=(3.2 * len(labels), 3.4), squeeze=False)
    for ax, label in zip(axes[0], labels, strict=True):
        runs, color, v = groups[label], AGENT_COLORS.get(label, COLORS["learned"]), values[label]
        last = max(r["update"] for run in runs for r in run)
        grid = np.linspace(0, last, 200)
        mean, std, _ = mean_std_over_seeds(align_metric(runs, "critic_value", grid, x="update"))
        ax.plot(grid, mean, color=color, label="critic's estimate")
        ax.fill_between(grid, mean - std, mean + std, color=color, alpha=0.2, lw=0)
        ax.axhline(v, color="0.3", ls=":", lw=1.2, label=f"obtained: {v:.0f}")
        ax.plot(grid, v * (1.0 - np.exp(-grid / time_constant)), color="0.3", ls="--", lw=1.0,
                label=f"predicted, T = {time_constant:,.0f}")  # fmt: skip
        ax.set(title=label, xlabel="gradient updates")
        ax.legend(fontsize=7, loc="best")
    axes[0][0].set(ylabel="discounted return from the start states")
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
    ax_r.legend(loc="upper left")
    speed = np.asarray(base.extras["x_velocity"], dtype=float)
    share = float(np.mean(speed > speed_limit))
    ax_v.hist(speed, bins=60, color=COLORS["learned"])
    ax_v.axvline(speed_limit, color=COLORS["cvar"], lw=1.2, ls="--",
                 label=f"speed limit {speed_limit:g} ({100 * share:.0f}% of steps above)")  # fmt: skip
    ax_v.set(xlabel="forward velocity of a step", ylabel="steps")
    ax_v.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    return fig
