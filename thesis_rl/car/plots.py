"""Every figure of the Car chapters (04 and 07), one function each; only ``save_figure`` writes files.

The primitives (:func:`plot_trajectories`, :func:`plot_training_curve`,
:func:`plot_return_histogram`, :func:`plot_frontier`, :func:`plot_critic_quantiles`,
:func:`plot_throttle_evaluation`, :func:`plot_cliff`) take plain data; the builders
(:func:`case_trajectory_figure`, :func:`risk_training_figure`, :func:`case_histogram_figure`,
:func:`frontier_figure`) take a chapter's runs and agents and return the chapter's figure.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import matplotlib.pyplot as plt
import numpy as np

from ..envs.car import CarParams, plan_policy
from ..envs.car_exact import frontier, trajectory
from ..plots import COLORS
from ..risk import cvar
from ..stats import align_metric, mean_std_over_seeds
from .checks import THESIS_REPORTED, exact_optimum
from .diagnosis import discounted_plan_cvar
from .grid import ALPHA, case_params
from .records import agent_points, final_returns, run_params

AGENT_COLORS = {
    "Mean": COLORS["risk_neutral"],
    "CVaR": COLORS["risk_averse"],
    "static": COLORS["learned"],
    "nested": COLORS["var"],
}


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


# --------------------------------------------------------------------------------------------------
# The chapter's figures from its runs
# --------------------------------------------------------------------------------------------------


def _plan_name(opt: Mapping[str, Any]) -> str:
    """A plan by what it does: full throttle, accelerate then cruise, or its (T, n)."""
    if opt["n"] == 0:
        return "accelerate, cruise"
    if np.all(np.asarray(opt["actions"]) == 1.0):
        return "full throttle"
    return f"T {opt['T']}, n {opt['n']}"


def case_trajectory_figure(
    groups: Mapping[tuple, Sequence], agents: Mapping[str, Any], preset: str, prob: float
) -> plt.Figure:
    """Both agents' final policies in one case (mean ± std over seeds; ``groups`` from
    :func:`thesis_rl.car.records.group_runs`, ``agents``: run name → agent) with the exact optima
    dashed: one plan where the two objectives agree, the mean- and the CVaR-optimal plan where not."""
    params = case_params(preset, prob)
    trajs = {
        agent: [trajectory(agents[r.path.name].act, run_params(r))
                for r in groups.get((preset, prob, agent), [])]
        for agent in ("Mean", "CVaR")
    }  # fmt: skip
    opts = {agent: exact_optimum(preset, prob, agent) for agent in ("Mean", "CVaR")}
    plans = {agent: trajectory(plan_policy(o["actions"]), params) for agent, o in opts.items()}
    if (opts["Mean"]["T"], opts["Mean"]["n"]) == (opts["CVaR"]["T"], opts["CVaR"]["n"]):
        references = {f"exact optimum ({_plan_name(opts['Mean'])})": plans["Mean"]}
    else:
        references = {
            f"{name}-optimal ({_plan_name(opts[agent])})": plans[agent]
            for name, agent in (("mean", "Mean"), ("CVaR", "CVaR"))
        }
    return plot_trajectories(trajs, params, references, title=f"P = {prob:g}")


#: The training metrics of :func:`risk_training_figure`: axis label, title, and the statistic of
#: the exact optima drawn as reference lines (None: the discounted CVaR an exact critic gives).
TRAINING_METRICS = {
    "eval_mean": ("mean evaluation return", "mean return", "mean"),
    "eval_cvar": (r"CVaR$_{0.1}$ of the evaluation returns", r"CVaR$_{0.1}$", "cvar"),
    "eval_speeding": ("speeding transitions per episode", "speeding", "n"),
    "critic_cvar": (r"critic's CVaR$_{0.1}$ at $x_0$ (discounted)", "the critic's tail mean", None),
}


def risk_training_figure(
    groups: Mapping[tuple, Sequence],
    metric: str,
    total_steps: int,
    warmup_steps: int,
    preset: str = "draft",
    prob: float = 0.2,
    gamma: float = 0.99,
) -> plt.Figure:
    """One training metric of both agents in one case (mean ± 1 std over seeds), with the value of
    the mean-optimal and the CVaR-optimal plans dashed: their undiscounted statistic for the
    evaluations, their discounted CVaR_0.1 (what an exact critic reports) for ``critic_cvar``."""
    if metric not in TRAINING_METRICS:
        raise ValueError(f"metric must be one of {sorted(TRAINING_METRICS)}, got {metric!r}")
    ylabel, title, stat = TRAINING_METRICS[metric]
    params = case_params(preset, prob)
    lines = []
    for name, agent, color in (("mean-optimal", "Mean", COLORS["risk_neutral"]),
                               ("CVaR-optimal", "CVaR", COLORS["risk_averse"])):  # fmt: skip
        opt = exact_optimum(preset, prob, agent)
        if stat is None:
            value = discounted_plan_cvar(opt["actions"], params, gamma)
            lines.append((value, f"exact, {_plan_name(opt)}: {value:.1f}", color))
        else:
            lines.append((opt[stat], f"{name} plan: {opt[stat]:.1f}", color))
    rows = {a: [r.metrics() for r in groups.get((preset, prob, a), [])] for a in ("Mean", "CVaR")}
    return plot_training_curve(
        rows, metric, ylabel, total_steps, title=f"P = {prob:g}: {title}", hlines=lines,
        warmup_steps=warmup_steps,
    )  # fmt: skip


def case_histogram_figure(
    groups: Mapping[tuple, Sequence], agents: Mapping[str, Any], preset: str, prob: float
) -> plt.Figure:
    """The final policies' returns of both agents in one case, pooled over seeds, each run rolled
    out on its own final evaluation's number of episodes (:func:`thesis_rl.car.records.final_returns`)."""
    returns, n_seeds, n_episodes = {}, 0, 0
    for agent, alpha in (("Mean", 1.0), ("CVaR", ALPHA)):
        runs = groups.get((preset, prob, agent), [])
        if runs:
            returns[f"{agent} (α = {alpha:g})"] = np.concatenate(
                [final_returns(r, agents[r.path.name]) for r in runs]
            )
            n_seeds, n_episodes = len(runs), runs[0].config["final_eval_episodes"]
    title = f"P = {prob:g}: final policies, {n_seeds} seeds × {n_episodes} episodes"
    return plot_return_histogram(returns, title=title)


def frontier_figure(
    results: Mapping[str, Any], preset: str, static_optimum: float | None = None, title: str = ""
) -> plt.Figure:
    """The exact frontier of one preset at P = 0.2 with the final policies of every objective (the
    thesis's agents, the iterated target, the static agent), the thesis's reported points, and the
    static optimum over all policies as a dotted level."""
    points = agent_points(results, preset, 0.2)
    for objective in ("nested", "static"):
        cvar_points = agent_points(results, preset, 0.2, objective=objective)["CVaR"]
        if cvar_points:
            points[f"CVaR ({objective})"] = cvar_points
    thesis = {a: THESIS_REPORTED[(preset, 0.2, a)]["point"] for a in ("Mean", "CVaR")}
    level = [] if static_optimum is None else [(static_optimum, "static optimum over all policies")]
    return plot_frontier(
        frontier(case_params(preset, 0.2), ALPHA), points, thesis, title=title, hlines=level
    )


# --------------------------------------------------------------------------------------------------
# The critic alone (chapter 07)
# --------------------------------------------------------------------------------------------------


_STUDY_COLORS = ("#CC79A7", "#0072B2", "#009E73")


def _study_axes():
    """A figure and axes of the study's size, and the colour of exact references."""
    fig, ax = plt.subplots(figsize=(5.6, 3.4))
    return fig, ax, COLORS["exact"]


def _finish(fig, ax, xlabel: str, ylabel: str, title: str):
    """Label the study's axes, add the legend and tighten the layout; returns the figure."""
    ax.set(xlabel=xlabel, ylabel=ylabel, title=title)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    return fig


def plot_throttle_evaluation(study: dict):
    """The critic's quantile function of full throttle at x0 for each setting, against the exact
    law of the discounted return."""
    fig, ax, exact_color = _study_axes()
    for color, (name, q) in zip(_STUDY_COLORS, study["evaluation"].items(), strict=False):
        ax.plot(study["levels"], q, color=color, label=name)
    ax.step(
        study["levels"], study["exact_quantiles"], where="mid", color=exact_color, lw=1.0,
        ls="--", label="exact, discounted",
    )  # fmt: skip
    n = study["budget"].evaluation_updates
    return _finish(
        fig, ax, "level τ", "return of full throttle from x0",
        f"Policy evaluation from a fixed replay, {n} updates",
    )  # fmt: skip


def plot_cliff(study: dict):
    """The critic's CVaR_0.1 over the first action at the cliff state, against the exact step."""
    fig, ax, exact_color = _study_axes()
    for color, (name, z) in zip(_STUDY_COLORS[1:], study["cliff"].items(), strict=False):
        ax.plot(study["actions"], z, color=color, marker=".", ms=3, label=f"critic, {name}")
    for name, z in study.get("cliff_certain", {}).items():
        ax.plot(study["actions"], z, color=_STUDY_COLORS[1], ls=":", label=f"critic, {name}")
    a, exact = study["actions"], study["exact_cliff"]
    for part in (a < 0, a == 0, a > 0):
        ax.plot(
            a[part],
            exact[part],
            color=exact_color,
            ls="--",
            lw=1.2,
            marker="o" if part.sum() == 1 else None,
        )
    ax.plot([], [], color=exact_color, ls="--", label="exact")
    x, v = study["state"]
    n = study["budget"].cliff_updates
    return _finish(
        fig, ax, "first action a", "CVaR$_{0.1}$ of the return",
        f"At x = {x:.2f}, v = {v:.2f}: a > 0 is fined ({n} updates)",
    )  # fmt: skip
