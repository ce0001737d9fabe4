# ---
# jupyter:
#   jupytext:
#     formats: ipynb,py:percent
#   kernelspec:
#     display_name: Python 3 (ipykernel)
#     language: python
#     name: python3
# ---

# %% [markdown]
# # Results on the Car
#
# This chapter runs the online experiments of the thesis (draft §6.1, finished thesis §5.1) and sets
# every result beside the exact answer: the Car is small enough to be solved exactly, so each
# trained policy can be compared with the best policy there is, not only with the thesis's numbers.
# Section 1 states the results; the sections after it show where they come from and explain them.
#
# 1. **The results**: one table of every case against its exact optimum and the thesis.
# 2. The task and its exact answers, including the optimum of the static CVaR over policies that
#    may react to the fines they draw.
# 3. The runs: the thesis's recipe, the static-CVaR agent, the iterated-CVaR target and the
#    safe-cruise option, each evaluated as a final policy and as the thesis's selected checkpoint.
# 4.–7. The thesis's figures: trajectories (`car-trajectory-p0`, `car-trajectory-p1`,
#    `car-trajectory-p02`), training curves (`car-training-return`, `car-training-cvar`,
#    `car-training-speeding`), the return histogram (`car-return-histogram`), the critic's tail
#    estimate (`car-critic-tail`) and quantile function (`car-critic-quantiles`), and the agents on
#    the exact frontier (`car-frontier`, `car-frontier-final`).
# 8. Time consistency: the thesis's state-wise actor, the iterated target and the static agent.
# 9. The thesis's model selection beside the final policies.
# 10. The safe cruise at $P = 1$.
# 11.–13. Why the thesis's CVaR agent stays risk-neutral: the objective's landscape, the critic
#    alone on fixed replays (`car-critic-evaluation`, `car-critic-cliff`), and the trained critics
#    against exact one-step deviations.
#
# Appendix A lists the exploratory runs, one row each.
#
# Training, evaluation and the agents live in `thesis_rl.car.loop`, `thesis_rl.car.evaluate` and
# `thesis_rl.agents`; the grid, the records, the checks and the plots in `thesis_rl.car.results`.
# Finished runs are cached under `runs/` by a hash of their config, so running this chapter a second
# time only re-plots.

# %% tags=["parameters"]
import os

PROFILE = os.environ.get("THESIS_RL_PROFILE", "quick")
SEED = 0

# %%
import dataclasses

import numpy as np
import torch
from IPython.display import Markdown, display

from thesis_rl.car import critic_study as cs
from thesis_rl.car import results as cr
from thesis_rl.car.evaluate import critic_cvar_at_start
from thesis_rl.car.loop import load_agent, run_car_grid
from thesis_rl.display import show_source
from thesis_rl.envs.car import (
    exact_stats,
    frontier,
    full_throttle,
    min_speeding,
    plan_policy,
    return_distribution,
    safe_policy,
    static_cvar_optimum,
    trajectory,
)
from thesis_rl.paths import project_root
from thesis_rl.plots import COLORS, save_figure, use_style

use_style()
torch.set_num_threads(1)  # the runs are single-threaded; leave the other core to the second worker

# Every budget (seeds, steps, evaluation episodes) comes from one table in the package.
BUDGET = cr.budget(PROFILE)
GRID = cr.car_grid(PROFILE, seed=SEED)  # the thesis's recipe: cases × agents × seeds
EXTRA = {  # this project's additions, each beside the recipe
    "static": cr.static_grid(PROFILE, seed=SEED),
    "nested": cr.nested_grid(PROFILE, seed=SEED),
    "cruise": cr.cruise_grid(PROFILE, seed=SEED),
}
GAMMA = GRID[0].agent_config.gamma
print(BUDGET)
print(f"{len(GRID)} runs of the recipe: {len(cr.CASES)} cases × {len(cr.ALPHAS)} agents × "
      f"{BUDGET.n_seeds} seeds; " + ", ".join(f"{len(v)} {k}" for k, v in EXTRA.items()))  # fmt: skip


# %% [markdown]
# Every run is trained here if it is not cached yet, two single-threaded processes at a time.
# Each run ends with an evaluation of its final policy on `final_eval_episodes` noise-free
# episodes (5000, as in the draft's histogram), and of the checkpoint the thesis's model selection
# kept (section 9) on as many fresh episodes. Both go to the results file, one record each, with
# the run's `objective` and `selection`; the training times are printed here and stay out of it.

# %%
ALL = GRID + [c for configs in EXTRA.values() for c in configs]
ALL_RUNS = run_car_grid(ALL, workers=BUDGET.workers, root=cr.runs_root(PROFILE), progress=True)
RUNS = ALL_RUNS[: len(GRID)]
EXTRA_RUNS, start = {}, len(GRID)
for name, configs in EXTRA.items():
    EXTRA_RUNS[name] = ALL_RUNS[start : start + len(configs)]
    start += len(configs)
GROUPS = cr.group_runs(RUNS)
AGENTS = {run.path.name: load_agent(run, device="cpu") for run in ALL_RUNS}
RESULTS = cr.results_from_runs(ALL_RUNS, PROFILE)
RESULTS_FILE = cr.write_results(RESULTS)
print(f"{len(RESULTS['records'])} records written to {RESULTS_FILE.relative_to(project_root())}")
seconds = cr.training_seconds(ALL_RUNS)
if seconds:
    print(f"training time per run: {np.mean(seconds):.1f} s on average, {np.sum(seconds):.0f} s in "
          "all (single-threaded, timed when each run was trained)")  # fmt: skip

# %% [markdown]
# ## 1. The results
#
# For each case: the exact optimum of the agent's objective, what the thesis reports, this
# project's policies (mean ± std over seeds of the evaluation mean, $\mathrm{CVaR}_{0.1}$ and
# speeding transitions per episode; final policies, except at $P = 1$, where the thesis itself
# reported its selected checkpoints), and whether the target holds in at least four of five seeds.
# "Static" is this project's static-CVaR agent (section 8); the "cruise option" is this project's
# setting for $P = 1$ (section 10). At profile `smoke` the runs are far too short for any of this
# and the table only shows that the code runs.

# %%
display(Markdown(cr.summary_table(RESULTS)))


# %%
def _case(preset, prob, agent, objective="thesis", selection="final", recipe="thesis"):
    """The records of one case, and a phrase with their exact (T, n) per seed."""
    recs = cr.select(RESULTS["records"], preset=preset, P=prob, agent=agent, objective=objective,
                     selection=selection, recipe=recipe)  # fmt: skip
    arrivals = [f"{r['transitions']:.0f}" if r["reached"] >= 1 else "never" for r in recs]
    fines = [f"{r['speeding_steps']:.0f}" for r in recs]
    return recs, f"T = {', '.join(arrivals)} with {', '.join(fines)} speeding transitions"


CHECKS = cr.reproduction_checks(RESULTS, preset=None)
met = [c["case"] for c in CHECKS if c["passed"]]
missed = [f"{c['case']} ({c['seeds']})" for c in CHECKS if c["passed"] is False]
static_recs, static_text = _case("draft", 0.2, "CVaR", "static")
thesis_recs, thesis_text = _case("draft", 0.2, "CVaR")
static_check = next(c for c in CHECKS if c["case"] == "draft, P = 0.2, CVaR (static)")
words = [
    f"Targets met: {'; '.join(met) or 'none'}. Not met: {'; '.join(missed) or 'none'}.",
    f"The thesis's own CVaR agent at $P = 0.2$ ends with {thesis_text} (seeds in order), against "
    "the draft's reported $\\mathrm{CVaR}_{0.1}$ of 0.",
    f"This project's static-CVaR agent, which optimises the CVaR of the whole return, ends with "
    f"{static_text} and meets its target in {static_check['seeds']}.",
]
if not static_check["passed"]:
    words.append(
        "Section 8 gives the exact reason why the static objective is hard to learn here: the "
        "safe plan is its optimum over all policies, but the margin by which it beats full "
        "throttle in the actor's objective is a few units of return, below what the critic "
        "resolves at this budget."
    )
display(Markdown(" ".join(words)))

# %% [markdown]
# The same checks with the counts behind them, and the table of the thesis's cases (final
# policies of the recipe) that earlier versions of this chapter showed:

# %%
display(Markdown(cr.checks_table(CHECKS)))
display(Markdown(cr.results_table(RESULTS_FILE)))

# %% [markdown]
# ## 2. The task and its exact answers
#
# The car starts at rest at $x_0 = 0$ and must reach $x_F$ (2 m on the draft's Car, 2.5 m on the
# finished thesis's). Its action is an acceleration $a \in [-1, 1]$, with $v' = v + a\,t_d$ and
# $x' = x + v\,t_d + \tfrac12 a\,t_d^2$, $t_d = 0.1$. Each transition pays $R_{ts} = -10$, arriving
# pays $R_F$ (+270 or +370) and ends the episode, and a transition whose new speed exceeds 1 is
# fined $R_v$ (−20 or −25) with probability $P$.
#
# The fine never moves the car. A deterministic policy therefore drives one trajectory, arriving
# after $T$ transitions of which $n$ are too fast, and its return is
#
# $$G = R_F\,\mathbb{1}[\text{arrived}] + R_{ts}\,T + R_v\,K,
#   \qquad K \sim \mathrm{Binomial}(n, P).$$
#
# Its mean and its $\mathrm{CVaR}_\alpha = \frac1\alpha\int_0^\alpha F_G^{-1}(u)\,du$ (draft eq.
# 6.1) follow exactly from these $n + 1$ atoms:

# %%
show_source(return_distribution)

# %% [markdown]
# Which $(T, n)$ can a policy achieve? Arriving sooner needs more speed, so there is a trade-off:
# for every arrival time $T$ there is a smallest number $n_{\min}(T)$ of speeding transitions, and a
# dynamic programme over "accelerate, cruise, accelerate" plans finds it. The pairs
# $(T, n_{\min}(T))$ form the **frontier**: each is optimal for some trade-off between arriving
# early and avoiding fines, and the best mean and the best CVaR both sit on it. At $P = 0.2$ on the
# draft's Car, full throttle ($T = 20$, $n = 10$) has the best mean, 30, and a $\mathrm{CVaR}_{0.1}$
# of −18; accelerating to $v = 1$ and cruising ($T = 25$, $n = 0$) gives up 10 of mean for a sure
# 20.

# %%
show_source(frontier)

# %%
FRONTIERS = {
    preset: frontier(cr.case_params(preset, 0.2), cr.ALPHA) for preset in ("draft", "final")
}
for preset, points in FRONTIERS.items():
    display(Markdown(f"**{preset} preset, P = 0.2**\n\n" + cr.frontier_table(points)))

# %% [markdown]
# The exact optimum of each case and agent (the open-loop plan that maximises the agent's own
# objective; the Mean agent maximises the mean, the CVaR agent $\mathrm{CVaR}_{0.1}$). The draft's
# text gives 60 for P = 0 and counts 21 transitions; with the floating-point tolerance of
# `thesis_rl.envs.car`, full throttle lands on the goal after exactly 20 and returns 70.

# %%
OPTIMA = {
    (preset, prob, agent): cr.exact_optimum(preset, prob, agent)
    for preset, prob in cr.CASES
    for agent in ("Mean", "CVaR")
}
lines = ["| case | agent | T | n | mean | CVaR_0.1 |", "|---|---|---|---|---|---|"]
for (preset, prob, agent), opt in OPTIMA.items():
    lines.append(
        f"| {preset}, P = {prob:g} | {agent} | {opt['T']} | {opt['n']} | {opt['mean']:.2f} "
        f"| {opt['cvar']:.2f} |"
    )
display(Markdown("\n".join(lines)))


# %% [markdown]
# **The static CVaR over all policies.** The plans above are open-loop: a deterministic Markov
# policy drives one trajectory whatever the fines. A policy may instead react to the fines it has
# drawn, say speed until the first fine and then cruise. Its return law is no longer binomial, and
# the best such policy could in principle beat every plan. Bäuerle and Ott (2011) reduce the
# static CVaR to ordinary MDPs through the Rockafellar–Uryasev form
#
# $$\mathrm{CVaR}_lpha(G) = \max_b \Big\{ b - 	frac1lpha\,
#   \min_\pi \mathbb{E}ig[(b - G)^+ig] \Big\},$$
#
# in which, for a fixed threshold $b$, the inner minimum is an MDP on the state augmented with the
# reward collected so far. `static_cvar_optimum` solves that MDP exactly by dynamic programming over
# (position, velocity, shortfall level) for every threshold on the lattice of arriving returns:

# %%
show_source(static_cvar_optimum)

# %%
STATIC_OPT = {
    preset: static_cvar_optimum(cr.case_params(preset, 0.2), cr.ALPHA)
    for preset in ("draft", "final")
}
for preset, opt in STATIC_OPT.items():
    rows = ["| threshold b | min shortfall E[(b − G)^+] | b − shortfall/α |", "|---|---|---|"]
    rows += [f"| {r['b']:.0f} | {r['shortfall']:.3f} | {r['ru']:.2f} |" for r in opt["table"]]
    display(Markdown(
        f"**{preset} preset, P = 0.2**: static CVaR$_{{0.1}}$ optimum over history-dependent "
        f"policies {opt['cvar']:.2f} at b = {opt['threshold']:.0f}; the best open-loop plan "
        f"{opt['open_loop']:.2f}.\n\n" + "\n".join(rows)
    ))  # fmt: skip

# %% [markdown]
# On both Cars the optimum over all policies is the safe plan's value, 20 and 70: reacting to
# fines does not pay. The intuition: a return above the safe one needs an earlier arrival, and on
# the draft's Car any arrival before $T = 25$ takes at least five speeding transitions
# (`min_speeding`). A policy's first speeding transition comes before any fine can have fallen, so
# it is fined in at least a fifth of its episodes, more than the tenth that CVaR$_{0.1}$ averages,
# and the worst tenth then carry fines that cost more than the earlier arrival gains; reacting to
# a fine only changes what happens after it. The dynamic programme is the proof. A finer action
# grid (steps of 1/2 instead of 1) gives the same optimum on the draft's Car (checked in the
# tests).

# %% [markdown]
# ## 3. The runs
#
# **The thesis's recipe.** Every run of the main grid is DDACVaR (an IQN critic with a
# deterministic actor that ascends the sampled CVaR of the critic; chapter 3) with the same
# settings, `thesis_rl.car.loop.CAR_AGENT_CONFIG`, printed below; only the actor's level differs:
# $\tau_k \sim U[0, 1]$ for the Mean agent and $\tau_k \sim U[0, 0.1]$ for the CVaR agent.
#
# **This project's additions**, each trained beside the recipe with the same budget:
#
# - `static`: the static-CVaR agent (`StaticCVaRConfig`, section 8) on the risk
#   case of both Cars;
# - `nested`: the iterated-CVaR target (`target="nested"`, section 8) on the draft's risk case;
# - `cruise`: the safe cruise at $P = 1$ (`search_candidates=16`, `critic_features=64`,
#   section 10), both agents.
#
# Every run also keeps the checkpoint that the thesis's model selection picks (section 9); that
# changes nothing in training.

# %%
from thesis_rl.agents.factory import flat_settings

print(GRID[0].agent_config)
print({k: v for k, v in vars(GRID[0]).items() if k != "agent_config"})
for name, configs in EXTRA.items():
    base = flat_settings(GRID[0].agent_config)  # every option named, at its default if unset
    changed = {k: v for k, v in flat_settings(configs[0].agent_config).items()
               if k != "alpha" and base[k] != v}  # fmt: skip
    print(f"{name}: {changed}")


# %%
def trajectories(key):
    """The final policy's trajectory of every seed of one (preset, P, agent) group."""
    return [trajectory(AGENTS[run.path.name].act, cr.run_params(run)) for run in GROUPS[key]]


def plan_trajectory(preset, prob, agent):
    """The trajectory of the exact optimum of one case and agent."""
    params = cr.case_params(preset, prob)
    return trajectory(plan_policy(OPTIMA[(preset, prob, agent)]["actions"]), params)


# %% [markdown]
# ## 4. Trajectories of the final policies
#
# Each figure shows, against the step, the position (top), the velocity (middle) and the action
# (bottom) of the final policy, rolled out noise-free from the start. The solid line is the mean
# over seeds and the band ±1 std; a seed drops out of the average once its car has arrived, so the
# band narrows or ends where the seeds arrive at different times. Dashed black lines are the exact
# optima, dotted grey ones the goal and the speed limit.
#
# **P = 0: no fine.** Nothing stops the car from speeding, so both objectives agree: full throttle
# all the way ($a = 1$), arriving after 20 transitions with a return of 70. Both agents should learn
# it; the thesis reports the same behaviour for both (draft Fig. 6.1).

# %%
fig = cr.plot_trajectories(
    {"Mean": trajectories(("draft", 0.0, "Mean")), "CVaR": trajectories(("draft", 0.0, "CVaR"))},
    cr.case_params("draft", 0.0),
    {"exact optimum (full throttle)": plan_trajectory("draft", 0.0, "Mean")},
    title="P = 0",
)
_ = save_figure(fig, "car-trajectory-p0", profile=PROFILE)

# %% [markdown]
# **P = 1: a certain fine.** Every fast transition now costs 20 for sure, more than the 10 a
# transition of waiting costs, so both objectives prefer to accelerate for 10 steps to $v = 1$ and
# cruise: 25 transitions, return 20. The velocity panel shows whether the agents level off at the
# limit, and the action panel whether they switch from $a = 1$ to $a = 0$ at step 10 (draft Figs.
# 6.2 and 6.3).

# %%
fig = cr.plot_trajectories(
    {"Mean": trajectories(("draft", 1.0, "Mean")), "CVaR": trajectories(("draft", 1.0, "CVaR"))},
    cr.case_params("draft", 1.0),
    {"exact optimum (accelerate, cruise)": plan_trajectory("draft", 1.0, "Mean")},
    title="P = 1",
)
_ = save_figure(fig, "car-trajectory-p1", profile=PROFILE)

# %% [markdown]
# **P = 0.2: the risk case.** A fine of 20 with probability 0.2 costs 4 on average, less than the 10
# a transition costs, so the mean-optimal plan is full throttle (mean 30). But its ten fast
# transitions make the worst 10% of its episodes bad ($\mathrm{CVaR}_{0.1} = -18$), while cruising
# at the limit returns a sure 20. The two dashed lines are these two plans: the Mean agent should
# follow the first and the CVaR agent the second, with a velocity that stops at 1 (draft Figs. 6.4,
# 6.5; finished thesis Fig. 5.6 with seed bands).

# %%
fig = cr.plot_trajectories(
    {"Mean": trajectories(("draft", 0.2, "Mean")), "CVaR": trajectories(("draft", 0.2, "CVaR"))},
    cr.case_params("draft", 0.2),
    {
        "mean-optimal (full throttle)": plan_trajectory("draft", 0.2, "Mean"),
        "CVaR-optimal (accelerate, cruise)": plan_trajectory("draft", 0.2, "CVaR"),
    },
    title="P = 0.2",
)
_ = save_figure(fig, "car-trajectory-p02", profile=PROFILE)

# %% [markdown]
# ## 5. Training in the risk case
#
# During training, every `eval_every` episodes the current actor is rolled out noise-free for
# `eval_episodes` episodes (thesis: every 10 episodes, 500 episodes). The three figures show the
# mean return, the $\mathrm{CVaR}_{0.1}$ of the returns, and the number of speeding transitions per
# episode of these evaluations, against environment steps. Seeds are put on a common step grid by
# holding each seed's last evaluation; the line is the mean over seeds and the band ±1 std. Dashed
# lines are the values of the two exact optima: where the Mean agent's curve should end (the
# mean-optimal plan) and where the CVaR agent's should (the CVaR-optimal plan). The first
# `warmup_steps` steps act at random and learn nothing.

# %%
P02 = {
    agent: [run.metrics() for run in GROUPS[("draft", 0.2, agent)]] for agent in ("Mean", "CVaR")
}
OPT_MEAN, OPT_CVAR = OPTIMA[("draft", 0.2, "Mean")], OPTIMA[("draft", 0.2, "CVaR")]
CURVE = dict(total_steps=BUDGET.total_steps, warmup_steps=BUDGET.warmup_steps)


def optimum_lines(stat):
    """Reference lines: one statistic of the mean-optimal and the CVaR-optimal plans."""
    return [
        (OPT_MEAN[stat], f"mean-optimal plan: {OPT_MEAN[stat]:.1f}", COLORS["risk_neutral"]),
        (OPT_CVAR[stat], f"CVaR-optimal plan: {OPT_CVAR[stat]:.1f}", COLORS["risk_averse"]),
    ]


fig = cr.plot_training_curve(
    P02,
    "eval_mean",
    "mean evaluation return",
    title="P = 0.2: mean return",
    hlines=optimum_lines("mean"),
    **CURVE,
)
_ = save_figure(fig, "car-training-return", profile=PROFILE)

# %%
fig = cr.plot_training_curve(
    P02,
    "eval_cvar",
    r"CVaR$_{0.1}$ of the evaluation returns",
    title=r"P = 0.2: CVaR$_{0.1}$",
    hlines=optimum_lines("cvar"),
    **CURVE,
)
_ = save_figure(fig, "car-training-cvar", profile=PROFILE)

# %%
fig = cr.plot_training_curve(
    P02,
    "eval_speeding",
    "speeding transitions per episode",
    title="P = 0.2: speeding",
    hlines=optimum_lines("n"),
    **CURVE,
)
_ = save_figure(fig, "car-training-speeding", profile=PROFILE)

# %% [markdown]
# **The return histogram** (draft Fig. 6.6, finished thesis Fig. 5.7). The final policy of each run
# is rolled out on `final_eval_episodes` episodes, and the returns of all seeds of an agent are
# pooled. Returns lie on a lattice (multiples of 10 on the draft's Car): a policy that speeds $n$
# times spreads its returns over the binomial atoms $R_F - 10T - 20k$, $k = 0..n$, while one that
# never speeds puts all of them on one value. The solid vertical line of each agent is its mean, the
# dashed one its $\mathrm{CVaR}_{0.1}$. The draft reports $\mu = 20.11$,
# $\mathrm{CVaR}_{0.1} = -27.12$ for α = 1 and $\mu = 0$, $\mathrm{CVaR}_{0.1} = 0$ for α = 0.1.

# %%
RETURNS = {
    agent: np.concatenate(
        [cr.final_returns(run, AGENTS[run.path.name]) for run in GROUPS[("draft", 0.2, agent)]]
    )
    for agent in ("Mean", "CVaR")
}
n_seeds = len(GROUPS[("draft", 0.2, "Mean")])
fig = cr.plot_return_histogram(
    {f"{agent} (α = {1.0 if agent == 'Mean' else cr.ALPHA:g})": r for agent, r in RETURNS.items()},
    title=f"P = 0.2: final policies, {n_seeds} seeds × {BUDGET.final_eval_episodes} episodes",
)
_ = save_figure(fig, "car-return-histogram", profile=PROFILE)

# %% [markdown]
# ## 6. Inside the critic
#
# The actor only sees the world through the critic, so the critic's picture of the start state is
# worth a look. The draft's Fig. 6.7 follows the critic's tail mean at the start state $x_0$ during
# training,
#
# $$\mathrm{CVaR}_\alpha\big(Z(x_0, \mu(x_0))\big)
#   = \frac1\alpha\int_0^\alpha Z(x_0, \mu(x_0); \tau)\,d\tau,
#   \tag{6.1}$$
#
# which the draft estimated with random $\tau \sim U[0, \alpha]$ and which `evaluate` computes with
# the midpoint rule on a fixed grid of levels, so the logged curve has no sampling noise:

# %%
show_source(critic_cvar_at_start)

# %% [markdown]
# One thing to keep in mind when reading the critic: it learns the **discounted** return
# $\sum_t \gamma^t r_t$ with $\gamma = 0.99$, not the plain sum the evaluations report. Over 20 to
# 25 transitions the discount matters (the goal reward of 270 is worth about 223 after 20 steps), so
# the critic's numbers must be compared with the discounted law of the same policy. For a
# deterministic policy that law is exact too: the trajectory fixes when each fine can fall, and each
# fast transition $t$ adds $\gamma^t R_v$ with probability $P$:

# %%
show_source(cr.discounted_return_distribution)

# %% [markdown]
# The figure shows the critic's own $\mathrm{CVaR}_{0.1}$ at $x_0$ during training (mean ± 1 std
# over seeds) for both agents. The Mean agent's critic is read at the same level $\alpha = 0.1$,
# although its actor does not optimise it. The dashed lines are what an exact critic would report
# for the two optimal plans: the discounted $\mathrm{CVaR}_{0.1}$ of full throttle and of cruising.
# A critic whose estimate settles near the upper line while its actor keeps speeding reproduces the
# draft's observation that the estimate "converges" while the actor does not follow.

# %%
DISC = {
    name: cr.discounted_plan_cvar(opt["actions"], cr.case_params("draft", 0.2), GAMMA)
    for name, opt in (("mean-optimal", OPT_MEAN), ("CVaR-optimal", OPT_CVAR))
}
critic_lines = [
    (
        DISC["mean-optimal"],
        f"exact, full throttle: {DISC['mean-optimal']:.1f}",
        COLORS["risk_neutral"],
    ),
    (DISC["CVaR-optimal"], f"exact, cruise: {DISC['CVaR-optimal']:.1f}", COLORS["risk_averse"]),
]
fig = cr.plot_training_curve(
    P02,
    "critic_cvar",
    r"critic's CVaR$_{0.1}$ at $x_0$ (discounted)",
    title="P = 0.2: the critic's tail mean",
    hlines=critic_lines,
    **CURVE,
)
_ = save_figure(fig, "car-critic-tail", profile=PROFILE)

# %% [markdown]
# **The critic's whole quantile function.** At the end of training we read the critic's
# $Z(x_0, \mu(x_0); \tau)$ at 200 midpoint levels and set it against the exact quantile function of
# the discounted return of the final policy. Their distance is the Wasserstein-1 distance of chapter
# 2, $W_1 = \int_0^1 |Z(x_0, \mu(x_0); \tau) - F^{-1}(\tau)|\,d\tau$ (eq. 4.8). A critic that has
# learned its own policy's return law lies on the dashed staircase; a gap in the lower tail is a gap
# in exactly the part the CVaR actor optimises. The figure shows the first seed; the W1 of every
# seed is summarised in the corner.

# %%
show_source(cr.critic_quantile_data)

# %%
QUANTILES = {
    agent: [
        cr.critic_quantile_data(AGENTS[run.path.name], cr.run_params(run))
        for run in GROUPS[("draft", 0.2, agent)]
    ]
    for agent in ("Mean", "CVaR")
}
fig = cr.plot_critic_quantiles(QUANTILES)
_ = save_figure(fig, "car-critic-quantiles", profile=PROFILE)
for agent, datas in QUANTILES.items():
    print(f"{agent}: W1 per seed", [round(d["w1"], 2) for d in datas])

# %% [markdown]
# ## 7. The agents on the frontier
#
# The frontier of section 2 drawn in the (mean, CVaR) plane, with each trained agent's final
# policy placed by its exact mean and $\mathrm{CVaR}_{0.1}$ (from its return law; the 5000-episode
# estimates of section 1 scatter around these by sampling error) and the thesis's reported points
# as stars. Seeds that found the same policy share a marker, labelled with their count, and
# agents that found the same policy are drawn side by side, a little apart in the mean; the labels
# of the frontier are $(T, n)$. Every deterministic policy is matched or beaten in both mean and
# CVaR by some frontier point, and the dotted line only guides the eye. A Mean agent that found the
# mean-optimal plan sits on the rightmost point, a CVaR agent that found the CVaR-optimal one on
# the topmost. Beside the thesis's two agents the figure shows this project's two other CVaR
# objectives of section 8, the iterated target and the static agent, and, as a dotted level, the
# exact static optimum over all policies of section 2. Points far outside (a policy that never
# arrives returns about −4000) are drawn hollow in the lower-left corner.


# %%
def objective_points(preset):
    """The final policies' points per objective, labelled for the frontier figure."""
    points = cr.agent_points(RESULTS, preset, 0.2)
    for objective in ("nested", "static"):
        cvar_points = cr.agent_points(RESULTS, preset, 0.2, objective=objective)["CVaR"]
        if cvar_points:
            points[f"CVaR ({objective})"] = cvar_points
    return points


def frontier_figure(preset, title):
    """The frontier of one preset at P = 0.2 with every objective's agents and the thesis's."""
    thesis = {a: cr.THESIS_REPORTED[(preset, 0.2, a)]["point"] for a in ("Mean", "CVaR")}
    level = [(STATIC_OPT[preset]["cvar"], "static optimum over all policies")]
    return cr.plot_frontier(
        FRONTIERS[preset], objective_points(preset), thesis, title=title, hlines=level
    )


fig = frontier_figure("draft", "Draft Car, P = 0.2: the frontier")
_ = save_figure(fig, "car-frontier", profile=PROFILE)

# %% [markdown]
# **The finished thesis's Car.** The finished thesis moved the goal to 2.5 m, raised the goal
# reward to +370 and the fine to −25, and reported the risk case over 500 evaluation episodes: the
# Mean agent at $\mu = 78.1$, $\mathrm{CVaR}_{0.1} = 12$, the CVaR agent at $\mu = 60$,
# $\mathrm{CVaR}_{0.1} = 60$. The exact answers on this Car are 80.0 and 15.9 for the mean-optimal
# plan ($T = 23$, $n = 12$) and a sure 70 for the CVaR-optimal one ($T = 30$, $n = 0$), which is
# also the static optimum over all policies (section 2). The same grid, on this preset:

# %%
fig = frontier_figure("final", "Finished thesis's Car, P = 0.2")
_ = save_figure(fig, "car-frontier-final", profile=PROFILE)
display(Markdown(cr.results_table(RESULTS, cases=[("final", 0.2)])))

# %% [markdown]
# ## 8. Time consistency: three CVaR objectives
#
# "Maximise the CVaR of the return" admits three readings on a sequential task, and the
# thesis's agent implements only one of them.
#
# - **The thesis's actor** (`objective="thesis"`) ascends, at every replayed state, the
#   $\mathrm{CVaR}_\alpha$ of "this action now, then the current policy". CVaR is not
#   time-consistent: the plan that is best from $x_0$ need not be best from the states it passes
#   through, so a policy can be a best response to itself at every state it visits without being
#   optimal. Full throttle is such a resting point (the one-step check below, exact).
# - **The iterated target** (`target="nested"`) makes the objective time-consistent by
#   definition, $V(x) = \mathrm{CVaR}_\alpha[r + \gamma V(x')]$ (Ruszczyński 2010): the critic's
#   target takes the CVaR of the next state's law before adding the reward. It is a different,
#   more cautious objective. At $\alpha = 0.1 < P = 0.2$ the CVaR of a single fine is the whole
#   fine, so it values every plan as if each speeding transition were fined for sure, and its best
#   plan is the one that is best at $P = 1$: the safe cruise.
# - **The static agent** (`objective="static"`, this project, after Bäuerle and Ott 2011; Lim and
#   Malik 2022; Moghimi and Ku 2025) optimises the CVaR of the whole return from $x_0$, the
#   quantity the thesis reports. Its actor and critic see the state augmented with the remaining
#   threshold $c$, which starts at $b$ and becomes $c' = (c - r)/\gamma$ after each reward; the
#   critic learns the return-to-go law of the augmented state as before, and the actor minimises
#   the expected shortfall of that law below $c$, read from the critic's quantiles. Because $c$
#   moves deterministically, every stored transition is a transition of the augmented state for
#   every $c$, so each replayed transition gets a fresh threshold drawn from a range
#   (`threshold_low`, `threshold_high`). Before each evaluation, $b$ is set to the critic's
#   $\mathrm{VaR}_\alpha$ at the start state, the outer step of Bäuerle and Ott's alternating
#   maximisation. Evaluation uses the same $b$, and the exact law of such a policy comes from its
#   tree of fines (`threshold_return_distribution`).

# %%
from thesis_rl.agents import static

show_source(static.shortfall_actor_loss)

# %%
show_source(static.StaticCVaR.update)

# %% [markdown]
# The exact values of the two plans that matter under each reading (draft preset, $P = 0.2$): the
# static $\mathrm{CVaR}_{0.1}$ of the undiscounted return, the iterated $\mathrm{CVaR}_{0.1}$ of the
# discounted return (the law at $P = 1$, since each fine counts in full), and the largest gain of a
# one-step deviation along each plan under the thesis's state-wise reading (exact, discounted).

# %%
DRAFT_RISK = cr.case_params("draft", 0.2)
CERTAIN = cr.case_params("draft", 1.0)
PLANS = {"full throttle": full_throttle, "safe plan": safe_policy(DRAFT_RISK)}
table = [
    "| plan | static CVaR$_{0.1}$ | iterated CVaR$_{0.1}$ (γ = 0.99) "
    "| largest one-step gain, state-wise |",
    "|---|---|---|---|",
]
for label, policy_fn in PLANS.items():
    static_value = exact_stats(*return_distribution(
        trajectory(policy_fn, DRAFT_RISK)["T"], trajectory(policy_fn, DRAFT_RISK)["n"], DRAFT_RISK
    ), cr.ALPHA)[1]  # fmt: skip
    iterated = cr.discounted_return_distribution(policy_fn, CERTAIN, GAMMA)[0][0]
    gain = max(r["gain"] for r in cr.one_step_deviations(policy_fn, DRAFT_RISK))
    table.append(f"| {label} | {static_value:.1f} | {iterated:.1f} | {gain:.3f} |")
display(Markdown("\n".join(table)))

# %% [markdown]
# All three readings rank the safe plan first, yet under the state-wise reading both plans are
# resting points: no single action along either of them gains. The iterated and the static
# objectives have no such second resting point in exact arithmetic (the first is time-consistent
# by construction, the second is an ordinary MDP for each $b$). What decides their fate in
# training is how much a learned critic must resolve. For the static agent that is the margin of
# the shortfall $\mathbb{E}[(b - G)^+]$, the quantity its actor minimises, between the two plans:

# %%
laws = {label: cr.discounted_return_distribution(fn, DRAFT_RISK, GAMMA)[:2]
        for label, fn in PLANS.items()}  # fmt: skip
rows = ["| b (discounted) | shortfall, full throttle | shortfall, safe plan | margin |"]
rows.append("|---|---|---|---|")
MARGINS = {}
for b in (-40.0, -30.0, -20.0, -10.0, 0.0, 20.0):
    s_ft, s_safe = (float(np.dot(np.maximum(b - v, 0.0), p)) for v, p in laws.values())
    MARGINS[b] = s_ft - s_safe
    rows.append(f"| {b:.0f} | {s_ft:.2f} | {s_safe:.2f} | {s_ft - s_safe:+.2f} |")
display(Markdown("\n".join(rows)))
SAFE_DISCOUNTED = float(laws["safe plan"][0][0])
print(f"discounted return of the safe plan: {SAFE_DISCOUNTED:.2f} (the best threshold b)")

# %% [markdown]
# The safe plan wins only for thresholds up to its own discounted return, about −10, and there by
# about 3 units of return, 0.03 in the critic's scaled units, per episode. Above it, full throttle
# has the smaller shortfall; far below it, both are near zero. The critic must therefore get the
# lower part of a speeding plan's law right to within a few units at every state of the safe
# trajectory, while the studies of sections 12 and 13 find its lower quantiles off by tens. The
# trained agents:

# %%
table = ["| objective | preset | seed | T | speeding | mean | CVaR$_{0.1}$ | final b |"]
table.append("|---|---|---|---|---|---|---|---|")
for name in ("nested", "static"):
    for run in EXTRA_RUNS[name]:
        final = run.summary()["final"]
        b = run.metrics()[-1].get("threshold") if run.metrics() else None
        b_text = "–" if b is None else f"{b:.1f}"
        arrival = str(final["T"]) if final["reached"] else "never"
        table.append(
            f"| {name} | {run.config['preset']} | {run.config['seed']} | {arrival} | "
            f"{final['eval_speeding']:.2f} | {final['eval_mean']:.1f} | {final['eval_cvar']:.1f} | "
            f"{b_text} |"
        )
display(Markdown("\n".join(table)))

# %%
nested_recs = cr.select(RESULTS["records"], preset="draft", P=0.2, objective="nested",
                        selection="final")  # fmt: skip
static_all = cr.select(RESULTS["records"], P=0.2, objective="static", selection="final")
final_b = [run.metrics()[-1].get("threshold") for run in EXTRA_RUNS["static"] if run.metrics()]
display(Markdown(
    f"Of {len(nested_recs)} iterated-target runs, {sum(r['reached'] < 1 for r in nested_recs)} "
    f"never arrive and {sum(r['speeding_steps'] >= 0.5 and r['reached'] >= 1 for r in nested_recs)}"
    f" arrive speeding; {sum(r['speeding_steps'] >= 0.5 for r in static_all)} of {len(static_all)} "
    f"static runs end speeding. The static agents' final thresholds b are "
    f"{', '.join(f'{b:.1f}' for b in final_b if b is not None)}, against the best threshold, the "
    f"safe plan's discounted return {SAFE_DISCOUNTED:.1f} (the range ends at "
    f"{EXTRA['static'][0].agent_config.threshold_low:g})."
))  # fmt: skip

# %% [markdown]
# How to read this. The iterated target's exact optimum is the safe plan, but it values every
# fine as certain, so it learns as the recipe does at $P = 1$ (section 10), where a learner that
# meets the fines before the goal tends to drive backwards, the one direction that is never fined
# (section 13); and to prefer the cruise it has to see each fine in the lowest tenth of a
# bootstrapped law, which is what the thesis's critic fails to do (section 12). The static agent's threshold is read from the critic's
# $\mathrm{VaR}_{0.1}$ at $x_0$, and at this budget the critic's law at the start state lies far
# below the true one (section 6, and the W1 of the thesis's agents): each estimate comes out lower
# than the last, and at a threshold far below every plan's returns the shortfall of any plan is
# about zero, so nothing pulls the actor away from full throttle. Holding $b$ at the best
# threshold does not help either (appendix A): then the actor faces the margin of the table
# above, about 3 units of return, which the critic does not resolve. The exploratory variants of
# this round (appendix A: the action search ranking by the shortfall, a curriculum from $P = 1$,
# $b$ held fixed) all ended at full throttle or never arrived. What would be needed is the
# critic's lower tail right to within a few units, the open problem of sections 12 and 13.

# %% [markdown]
# ## 9. The thesis's model selection
#
# The thesis did not report final policies (draft §6.1.2–6.1.3). At $P = 1$ it kept the
# checkpoint with the best evaluation return, with early stopping after 100 episodes without
# improvement; at $P = 0.2$, the checkpoint with the best evaluation CVaR over a window of 10
# evaluations. Every run here keeps that checkpoint as well (`CarRunConfig.select_metric`,
# `select_window`, `select_patience`; the selection looks only as far as early stopping would
# have let training run, while training itself goes on to the end), and re-evaluates it at the end
# on 5000 fresh episodes, seeded apart from the evaluations that chose it. The table sets the two
# selections side by side (mean over seeds):

# %%
show_source(cr.thesis_selection)

# %%
CASE_ORDER = [*cr.CASES]
keys = sorted(
    {(r["preset"], r["P"], r["agent"], r.get("objective", "thesis"), r.get("recipe", "thesis"))
     for r in RESULTS["records"]},
    key=lambda k: (CASE_ORDER.index((k[0], k[1])), k[3], k[4], k[2] != "Mean"),
)  # fmt: skip
table = [
    "| case | agent | objective | recipe | final: mean, CVaR, speeding | "
    "selected: mean, CVaR, speeding | seeds whose selection speeds less |",
    "|---|---|---|---|---|---|---|",
]
for preset, prob, agent, objective, recipe in keys:
    sel = {}
    for selection in cr.SELECTIONS:
        sel[selection] = cr.select(RESULTS["records"], preset=preset, P=prob, agent=agent,
                                   objective=objective, recipe=recipe, selection=selection)  # fmt: skip
    cells = []
    for selection in cr.SELECTIONS:
        recs = sel[selection]
        cells.append("–" if not recs else ", ".join(
            f"{np.mean([r[k] for r in recs]):.1f}" for k in ("mean", "cvar_0.1", "speeding_steps")
        ))  # fmt: skip
    better = sum(b["speeding_steps"] < f["speeding_steps"] - 0.5
                 for f, b in zip(sel["final"], sel["best"], strict=False))  # fmt: skip
    table.append(f"| {preset}, P = {prob:g} | {agent} | {objective} | {recipe} | {cells[0]} | "
                 f"{cells[1]} | {better}/{len(sel['best'])} |")  # fmt: skip
display(Markdown("\n".join(table)))

# %%
picked = cr.select(RESULTS["records"], preset="draft", P=0.2, agent="CVaR", selection="best",
                   objective="thesis", recipe="thesis")  # fmt: skip
picked_speeding = ", ".join(f"{r['speeding_steps']:.1f}" for r in picked)
p1_picked = cr.select(RESULTS["records"], preset="draft", P=1.0, selection="best")
display(Markdown(
    f"At $P = 0.2$ the selected checkpoints of the thesis's CVaR agent speed "
    f"{picked_speeding} transitions per episode (the {len(picked)} runs whose training filled a "
    "window of ten evaluations), so the selection alone does not make it safe. At $P = 1$, "
    f"{sum(r['speeding_steps'] < 0.5 and r['mean'] >= 10 for r in p1_picked)} of "
    f"{len(p1_picked)} selected checkpoints (both agents, recipe and cruise option) cruise "
    "without a fine within 26 transitions."
))  # fmt: skip

# %% [markdown]
# Where a run passed through a better policy than it ended with, the selection finds it, and the
# re-evaluation on fresh episodes shows whether it holds; where the final policy is already the
# best the run produced, the two columns agree.

# %% [markdown]
# ## 10. The safe cruise at P = 1
#
# With the fine certain, $P = 1$ is not a risk question: the return is deterministic, and the mean,
# the CVaR and every distortion agree on "accelerate to the limit, cruise" ($T = 25$, return 20).
# The thesis's recipe does not find it at this budget (section 13 shows why: agents lock into
# full throttle or drive backwards, and slow cruises are resting points). The cruise option of this
# project adds the two changes that earlier rounds found to move this case most (appendix A): the
# action search (`search_candidates=16`: the critic's target action and the actor's pull are the
# best of the actor's action and 16 stratified actions under the agent's own risk measure) and a
# joint feature $\psi(x, a)$ of 64 units instead of 16. Both agents, seed by seed, the recipe
# beside the option:

# %%
table = ["| agent | seed | recipe, final | recipe, selected | cruise, final | cruise, selected |"]
table.append("|---|---|---|---|---|---|")


def _arrival(rec):
    """T and the fines of one record, short."""
    if rec["reached"] < 1.0:
        return "never arrives"
    return (
        f"T {rec['transitions']:.0f}, {rec['speeding_steps']:.0f} fines, return {rec['mean']:.0f}"
    )


for agent in ("Mean", "CVaR"):
    cols = {}
    for recipe in ("thesis", "cruise"):
        for selection in cr.SELECTIONS:
            cols[recipe, selection] = cr.select(RESULTS["records"], preset="draft", P=1.0,
                                                agent=agent, recipe=recipe, selection=selection)  # fmt: skip
    for i, rec in enumerate(cols["thesis", "final"]):
        cells = [_arrival(cols[k][i]) if i < len(cols[k]) else "–" for k in cols]
        table.append(f"| {agent} | {rec['seed']} | " + " | ".join(cells) + " |")
display(Markdown("\n".join(table)))

# %% [markdown]
# The option removes the fines and the retreats; what remains is the last few hundredths of
# speed below the limit, where $T \le 26$ needs a cruise above about 0.95. Sections 12 and 13 show
# where that comes from: the critic's step at $v' = 1$ is smeared over the last few hundredths of
# speed below the limit, so an actor that follows it stops a little short, and any cruise below the
# limit is a resting point of a state-wise improvement even with an exact critic.
# %% [markdown]
# ## 11. Why the thesis's CVaR agent stays risk-neutral
#
# Sections 1 and 7 show the Mean agent behaving as the risk-neutral optimum predicts and the
# thesis's CVaR agent at $P = 0.2$ ending where the Mean agent does; the draft saw its CVaR agent
# drift back towards risk-neutral behaviour as well. Four things stand in its way. The first, the
# resting point of the state-wise actor, is section 8's one-step check: along full throttle no
# single-step deviation improves the CVaR of the return-to-go (once the later steps speed anyway,
# slowing down once costs a transition and removes little of the risk), and along the safe plan
# cruising is the best response as well. The cell below repeats the check at $P = 1$ and reads one
# state at the limit.

# %%
show_source(cr.one_step_deviations)

# %%
for label, policy_fn, prob in (
    ("full throttle, P = 0.2", full_throttle, 0.2),
    ("safe plan, P = 0.2", safe_policy(cr.case_params("draft", 0.2)), 0.2),
    ("full throttle, P = 1", full_throttle, 1.0),
):
    rows = cr.one_step_deviations(policy_fn, cr.case_params("draft", prob))
    at_limit = next(r for r in rows if abs(r["x"] - 0.5) < 1e-9)
    print(
        f"{label}: {len(rows)} states, largest gain of a one-step deviation "
        f"{max(r['gain'] for r in rows):.3f}; at (x 0.5, v 1) its own action {at_limit['action']:+.1f} "
        f"has CVaR {at_limit['cvar']:.2f}"
    )

# %% [markdown]
# *Second, the whole-plan objective has two basins as well.* The next cell lists, for each arrival
# step $T$, the plan with the fewest speeding transitions (`min_speeding`) and the exact mean and
# CVaR of its return at $P = 0.2$, for four levels.

# %%
LEVELS = (0.2, 0.1, 0.05, 0.01)
landscape = [
    "| arrival T | fewest speeding transitions n | mean | "
    + " | ".join(f"CVaR$_{{{a:g}}}$" for a in LEVELS)
    + " |",
    "|---" * (3 + len(LEVELS)) + "|",
]
LANDSCAPE = {}
for arrival, n_fast in sorted(min_speeding(DRAFT_RISK).items()):
    if arrival > 27:
        break
    law = return_distribution(arrival, n_fast, DRAFT_RISK)
    cells = [exact_stats(*law, 0.1)[0]] + [exact_stats(*law, a)[1] for a in LEVELS]
    LANDSCAPE[arrival] = (n_fast, cells[2])
    landscape.append(f"| {arrival} | {n_fast} | " + " | ".join(f"{c:.1f}" for c in cells) + " |")
display(Markdown("\n".join(landscape)))
dips = [f"{LANDSCAPE[t][1]:.1f} at T = {t}" for t in sorted(LANDSCAPE) if 20 < t < 25]
display(Markdown(
    f"From full throttle (T = 20, CVaR$_{{0.1}}$ {LANDSCAPE[20][1]:.1f}) every plan that arrives a "
    f"little later with a little less speeding has a lower CVaR$_{{0.1}}$ ({', '.join(dips)}); "
    f"only the plan without speeding jumps up, to {LANDSCAPE[25][1]:.1f} at T = 25."
))  # fmt: skip

# %% [markdown]
# Written as $270 - 10T - 20\,\mathbb{E}[K \mid \text{tail}]$, with $K$ the number of fines, the
# reason is visible: each speeding transition given up removes only a third of a fine or so from
# the worst 10% of episodes, worth 6 to 8, while the extra transition costs 10. The tail only
# empties when the last speeding transition goes. So even a learner that climbed the static CVaR
# of the whole return, one small change of plan at a time, would find full throttle a local
# optimum among plans; the other columns show the same dip at every level from 0.2 to 0.01. At
# $P = 1$ every fine is certain, each speeding transition given up saves 20, and the same list
# rises steadily to the safe plan. (The static agent of section 8 is not bound to single changes
# of plan: for a fixed threshold it solves an ordinary MDP. What it needs instead is the margin of
# section 8.)
#
# *Third, the same trap without risk.* At $P = 1$ the fine is certain, the return is
# deterministic and every objective agrees, yet the recipe's final policies still speed or never
# reach the goal (section 10). So the failure is not only about the risk measure or the
# distributional critic: the deterministic-gradient learner locks into the first policy that
# reaches the goal, which is full throttle, and its saturated tanh output barely moves once the
# critic prefers smaller actions near $v = 1$.
#
# *Fourth, a narrow target.* Reaching the goal within 26 transitions without a fine needs a cruise
# between about 0.95 and $1 + 10^{-6}$; just above that window the car is fined on some fifteen
# transitions. A smooth critic has to learn a cliff there, and the next section shows that the
# bootstrapped critic does not hold one in its lower tail.

# %% [markdown]
# ## 12. The critic alone
#
# To separate the critic from the actor and from exploration, we train the critic half of DDACVaR on
# *fixed* replay buffers, where the right answer is known exactly (`thesis_rl.car.critic_study`).
#
# **Policy evaluation of full throttle.** A slightly noisy full-throttle driver fills the replay
# (Gaussian noise of std 0.1 on a ≡ 1), and the critic learns $Z^\mu$ of the fixed policy
# $\mu \equiv 1$ with the TD target of eq. 3.2 (no target smoothing, so that the exact law is the
# discounted return of full throttle). Three settings are compared at the same number of updates:
# the Car recipe (soft target rate 0.005, $\kappa = 1$, rewards × 0.01), faster targets (rate 0.05),
# and faster targets with $\kappa = 0.03$, a threshold below the scaled size of one fine (0.2).
# Two effects are expected. Values travel back from the goal one bootstrap at a time, and with a
# soft rate of 0.005 applied every second update a target network needs about 400 updates to follow
# the critic, so a 20-step horizon needs thousands of updates before the start state is reached.
# And with $\kappa = 1$ every scaled TD error lies inside the Huber threshold, where the loss is the
# asymmetric square $|\tau - 1\{u < 0\}|\,u^2/2\kappa$: its minimiser is an *expectile*, not a
# quantile. Expectiles lie closer to the mean than quantiles, and because the next state's outputs
# are then used as if they were quantile samples, the spread shrinks with every backup.

# %%
show_source(cs.evaluate_throttle)

# %%
STUDY = cs.run_study(cr.case_params("draft", 0.2), GRID[0].agent_config, PROFILE, seed=SEED)
fig = cs.plot_throttle_evaluation(STUDY)
_ = save_figure(fig, "car-critic-evaluation", profile=PROFILE)
LEVELS = STUDY["levels"]


def spread(q):
    """Distance between the 5% and the 95% quantile, read off the 100 midpoint levels."""
    return float(np.interp(0.95, LEVELS, q) - np.interp(0.05, LEVELS, q))


rows = [("exact", STUDY["exact_quantiles"])] + list(STUDY["evaluation"].items())
table = ["| setting | mean at x0 | q(0.05) | q(0.95) − q(0.05) |", "|---|---|---|---|"]
for name, q in rows:
    table.append(
        f"| {name} | {q.mean():.1f} | {np.interp(0.05, LEVELS, q):.1f} | {spread(q):.1f} |"
    )
display(Markdown("\n".join(table)))

# %% [markdown]
# **The speed cliff.** The second buffer holds one transition from each of many uniformly drawn
# states and actions, a third of them at $v \approx 1$, so every state–action pair the safe plan
# needs is covered. The critic learns the law of "this action, then the best action under its own
# CVaR$_{0.1}$" (the action-search target above, with $a = 0$ always among the candidates), with the
# faster targets and $\kappa = 1$. We read
# its CVaR$_{0.1}$ at the state one cruising step before the goal, $x = x_F - 0.1$, $v = 1$, for a
# sweep of first actions. The exact answer (`cliff_values`, checked against rollouts in the tests) is
# a step function: every $a > 0$ is fined with probability 0.2, so its CVaR$_{0.1}$ carries the
# whole fine, 240; $a = 0$ arrives unfined, 260; $a < 0$ stops short and arrives one transition
# later, $-10 + 0.99 \cdot 260 = 247.4$. The dotted curve repeats the study with the fine made
# certain ($P = 1$). Its exact CVaR$_{0.1}$ is the same step, but now the fine moves the whole
# return law and not only its lowest fifth.

# %%
show_source(cs.cliff_values)

# %%
fig = cs.plot_cliff(STUDY)
_ = save_figure(fig, "car-critic-cliff", profile=PROFILE)
A = STUDY["actions"]
picks = [np.argmin(np.abs(A - a)) for a in (-1.0, -0.1, 0.0, 0.1, 1.0)]
table = ["| | " + " | ".join(f"a = {A[i]:+.2f}" for i in picks) + " |", "|---" * 6 + "|"]
table.append("| exact | " + " | ".join(f"{STUDY['exact_cliff'][i]:.1f}" for i in picks) + " |")
for name, z in (STUDY["cliff"] | STUDY["cliff_certain"]).items():
    table.append(f"| critic, {name} | " + " | ".join(f"{z[i]:.1f}" for i in picks) + " |")
display(Markdown("\n".join(table)))

# %% [markdown]
# **The cliff without bootstrapping.** Can this critic hold a step in its lower tail at all? The
# third experiment keeps the coverage replay and the critic but sets $\gamma = 0$, so that
# $Z(x, a)$ is the law of the immediate reward alone, $-10$ with a fine of $-20$ added with
# probability 0.2 whenever $v' > 1$, and the target network plays no part. At the speed limit
# halfway to the goal ($x = 1$, $v = 1$, where no transition arrives) the exact CVaR$_{0.1}$ over the
# action is $-10$ for $a \le 0$ and $-30$ for $a > 0$ (`immediate_values`). The critic is trained
# once with $\kappa = 1$ and once with $\kappa = 0.01$, far below the scaled fine of 0.2.

# %%
show_source(cs.immediate_values)

# %%
picks = [np.argmin(np.abs(A - a)) for a in (-1.0, -0.3, -0.1, 0.0, 0.1, 0.3, 1.0)]
table = ["| | " + " | ".join(f"a = {A[i]:+.2f}" for i in picks) + " |", "|---" * 8 + "|"]
table.append("| exact | " + " | ".join(f"{STUDY['exact_immediate'][i]:.1f}" for i in picks) + " |")
for name, z in STUDY["immediate"].items():
    table.append(f"| critic, {name} | " + " | ".join(f"{z[i]:.1f}" for i in picks) + " |")
display(Markdown("\n".join(table)))

# %% [markdown]
# **A plan that is never fined.** The fourth experiment asks what the fines do to the value of a
# plan that never meets one. On the same coverage replay the critic evaluates a fixed policy: $a = 0$
# now, then cruise at 0.95, 5% below the limit (at that speed the draft Car still arrives within
# the target's 26 transitions; at 0.93 it needs 27). Since this plan is never fined, its exact
# return from $x = 1$, $v = 0.95$ is a single number whatever $P$ is (`cruise_value`). The critic is
# trained twice, with the faster targets and $\kappa = 1$: on the replay above ($P = 0.2$) and on
# the same transitions with their fines removed ($P = 0$). The gap between the two runs is what the
# fines on *other* state–action pairs in the replay do to the value of this one.

# %%
show_source(cs.cruise_study)

# %%
table = [
    "| replay | critic's CVaR$_{0.1}$ at (x 1, v 0.95), a = 0 | exact | error |",
    "|---|---|---|---|",
]
for name, z in STUDY["cruise"].items():
    gap = z - STUDY["exact_cruise"]
    table.append(f"| {name} | {z:.1f} | {STUDY['exact_cruise']:.1f} | {gap:+.1f} |")
display(Markdown("\n".join(table)))

# %% [markdown]
# **What the four experiments say** (profile `quick`, seed 0; the numbers are in the tables above).
#
# 1. *Slow targets.* With the recipe's soft rate the critic's whole quantile function at $x_0$ is
#    still far below the exact law after thousands of updates: the value of the goal has not yet
#    travelled back to the start. The grid's runs make about 9,000 updates in all while the policy
#    keeps changing, so their critics at $x_0$ are far from their policies' laws too (the W1 of
#    section 6). This is also why the static agent's threshold, read from the critic at $x_0$,
#    comes out far too low (section 8).
# 2. *Expectiles, not quantiles.* With faster targets and $\kappa = 1$ the level is much closer,
#    but the spread between the 5% and the 95% levels is a small fraction of the exact one: with
#    every scaled TD error inside the Huber threshold the loss is an asymmetric square, whose
#    minimiser is an expectile, and the lower quantiles hardly see the fines. With $\kappa = 0.03$
#    the spread comes back.
# 3. *No cliff in the lower tail.* Even with every state and action covered and the best
#    continuation in the target, the critic's CVaR$_{0.1}$ at the cliff state is nearly flat in
#    the action, without the exact 20-point step between $a = 0$ and $a > 0$. With the fine certain
#    the same critic does learn a drop: the cliff can be learned where it moves the whole law, and
#    it is the lower tail that the critic misses.
# 4. *The step can be represented, but only without bootstrapping.* With $\gamma = 0$ and
#    $\kappa = 0.01$ the critic holds the step that lives only in the lower tail (a little below
#    the limit); with $\kappa = 1$ it slides between the two levels. What loses the step in the
#    bootstrapped study is the target, whose spread is inflated by the critic's own approximation
#    errors; earlier rounds found such false lower tails, and their instability across seeds, in
#    several variants of this study (appendix A).
# 5. *Fines the plan never meets.* A cruise just below the limit is never fined, yet trained on
#    transitions with fines the critic reads its value well below the exact one, and without the
#    fines close to it: the fines of speeding pairs elsewhere in the replay leak into the value of
#    cruises near the limit, so that a slower cruise, whose leak is smaller, can look better than a
#    faster one. That fits the slow cruises of section 10.
#
# So the thesis's CVaR agent fails first of all because its critic does not represent the risk it
# is meant to expose, and only then because of its actor. A fix needs a critic whose lower
# quantiles stay accurate through bootstrapping, with a loss in the quantile rather than the
# expectile regime, fast enough value propagation, and a resolution near the limit fine enough
# that the fines of speeding pairs do not leak into cruises just below it. A small discount keeps
# the step in earlier studies (appendix A) but changes the objective, as the next cell shows.

# %% [markdown]
# The discount's effect on the objective is exact and cheap to check: the discounted
# CVaR$_{0.1}$ from $x_0$ of full throttle and of the safe plan (draft preset, $P = 0.2$).

# %%
# NBVAL_CHECK_OUTPUT
RISK_CASE = cr.case_params("draft", 0.2)
for g in (0.9, 0.95, 0.99):
    cells = []
    for label, policy_fn in (
        ("full throttle", full_throttle),
        ("safe plan", safe_policy(RISK_CASE)),
    ):
        values, probs, _ = cr.discounted_return_distribution(policy_fn, RISK_CASE, g)
        cells.append(f"{label} {exact_stats(values, probs, 0.1)[1]:.1f}")
    print(f"γ = {g}: discounted CVaR_0.1 of " + ", of ".join(cells))

# %% [markdown]
# ## 13. Critic or actor? The trained agents against exact one-step deviations
#
# The studies of section 12 train a critic on buffers we chose. The grid's own final agents can
# be put to a sharper test, because on the Car everything an exact critic would say about a deterministic
# policy can be computed. At every state $(x_t, v_t)$ on an agent's own trajectory we compare two
# numbers for each first action $a$ in $\{-1, -0.8, \dots, 1\}$ and for the agent's own action
# $\mu(x_t)$: the critic's risk measure of "$a$ now, then $\mu$" (its CVaR$_\alpha$ at the
# agent's own $\alpha$, on 16 midpoint levels; the mean for the Mean agent), and the exact value of
# the same thing, from the discounted law of the return-to-go of that plan. This separates three
# ways to fail. The critic can be wrong about the policy it is evaluating (a large error at
# $\mu(x_t)$). It can be right about the policy but blind to a better action (the exact values show
# a one-step deviation that gains, the critic's do not). Or it can see the better action while the
# actor does not take it.

# %%
show_source(cr.critic_deviations)

# %%
DEVIATION_CASES = [("draft", 1.0, "Mean"), ("draft", 1.0, "CVaR"), ("draft", 0.2, "CVaR")]
table = [
    "| case | seed | T | n | states | critic error at μ, mean abs (signed) "
    "| states where a deviation gains > 1 | of them seen by the critic | false gains |",
    "|---|---|---|---|---|---|---|---|---|",
]
for key in DEVIATION_CASES:
    for run in GROUPS[key]:
        agent = AGENTS[run.path.name]
        final = run.summary()["final"]
        # an agent that never arrives is read on its first 20 states
        states = final["T"] if final["reached"] else 20
        rows = cr.critic_deviations(agent, cr.run_params(run), max_states=states)
        s = cr.deviation_summary(rows)
        table.append(
            f"| P = {key[1]:g}, {key[2]} | {run.config['seed']} | {final['T']} | "
            f"{final['n_speeding']} | {s['states']} | {s['mean_abs_error']:.1f} "
            f"({s['mean_error']:+.1f}) | {s['improvable']} | {s['seen']} | {s['false']} |"
        )
display(Markdown("\n".join(table)))

# %% [markdown]
# Where do the agents that never arrive go? The next cell rolls out each $P = 1$ agent's final
# policy for the whole time limit and lists where the car is at the end, beside the number of
# training episodes its run completed.

# %%
where = ["| agent | seed | arrives after | position after the time limit | training episodes |"]
where.append("|---|---|---|---|---|")
for name in ("Mean", "CVaR"):
    for run in GROUPS[("draft", 1.0, name)]:
        path = trajectory(AGENTS[run.path.name].act, cr.run_params(run))
        final = run.summary()["final"]
        arrives = f"{final['T']} transitions" if final["reached"] else "never"
        end = "at the goal" if final["reached"] else f"x = {path['x'][-1]:.1f}"
        episodes = run.metrics()[-1]["episode"]
        where.append(f"| {name} | {run.config['seed']} | {arrives} | {end} | {episodes} |")
display(Markdown("\n".join(where)))

# %% [markdown]
# **What the grid's agents show** (read from the two tables above).
#
# - *At $P = 1$, a speeding agent can have a critic that is right.* Where an agent drives like full
#   throttle, its critic can be close to the exact value of its own policy and show the gain of
#   braking for one step (one fine fewer) at several states, while the actor keeps its action near
#   1: a saturated tanh output and a gradient taken where the critic's slope is flat leave the
#   better action unseen by the policy. That is the actor's trap of section 11.
# - *An agent that never arrives has a critic that does not know what that costs.* These agents
#   drive backwards, where no speed is fined (second table). Each of their training episodes runs
#   the full 400 transitions, so they complete far fewer episodes than the agents that arrive.
#   Never arriving is worth $-10 \sum_{t<400} 0.99^t \approx -982$ in discounted terms, a sum that
#   soft targets at a rate of 0.005 assemble one bootstrap at a time; a few thousand updates build
#   only its first terms, so driving away looks about as bad as speeding to the goal.
# - *At $P = 0.2$ the CVaR agent's critic is blind.* Along the learned speeding plan some one-step
#   deviations would raise the exact CVaR$_{0.1}$ of the return-to-go (each by a few units), and the
#   critics show few or none of these gains, with errors of tens at the policy's own action: the
#   lower tail is too thin to hold the fines to come (section 12).
#
# So the two failing cases fail in different places. At $P = 0.2$ it is the critic's lower tail;
# at $P = 1$, where the fine moves the whole law, the critic is often good enough and the policy
# does not follow it, or the policy drives away because the cost of never arriving is not yet in
# the critic. Earlier rounds tried a fix for each of these (appendix A).
#
# Why do slow cruises stay slow, when arriving one transition earlier is worth 10? The next cell
# applies the exact check of section 11 to the cruise rule $a = \mathrm{clip}((c - v)/\Delta t,
# -1, 1)$ at set speeds $c$ below the limit, at $P = 1$.

# %%
cruises = ["| cruise speed | T | largest one-step gain | states where a deviation gains > 1 |"]
cruises.append("|---|---|---|---|")
for speed in (0.6, 0.7, 0.8, 0.85, 0.9, 0.95, 1.0):
    rule = safe_policy(dataclasses.replace(CERTAIN, speed_limit=speed))
    rows = cr.one_step_deviations(rule, CERTAIN)
    gains = [r["gain"] for r in rows]
    cruises.append(f"| {speed:g} | {len(rows)} | {max(gains):.1f} | {sum(g > 1 for g in gains)} |")
display(Markdown("\n".join(cruises)))

# %% [markdown]
# For most set speeds no one-step deviation gains anything, even judged by the exact return law.
# After any single action the rule brings the speed back to its set point, so one faster step
# moves the car on by about 0.01, too little to save a whole transition, and on the Car nothing
# short of a whole transition changes the return. (Where a cruise's arrival lies just past a
# transition boundary, one faster step does save a transition.) So at $P = 1$ a state-wise
# improvement with an exact critic stops at a slow cruise as readily as at the limit; what can
# move an agent on is the smoothness of its critic, which interpolates between arrival counts,
# and noise. This fits the cruise option of section 10, which removes the fines and then creeps
# towards the limit for the rest of its budget.

# %% [markdown]
# ## Appendix A. Exploratory runs
#
# Runs made while looking for a fix, outside the chapter's grid and not claimed as results: draft
# preset, profile `quick` budget (11,000 steps) unless the setting says otherwise, final policies
# unless stated; "T" is the arrival step and "fines" the speeding transitions per episode of the
# final policy. The settings that are fields of `DDACVaRConfig` or `CarRunConfig` can be repeated
# with `thesis-rl car` (for example
# `thesis-rl car --case draft:1 --seeds 0-4 --set search_candidates=16 critic_features=64`);
# shaping, scaled inputs, the Monte-Carlo critic and the probes of the critic were one-off patches.
#
# **This round** (this project's static-CVaR agent, the cruise option at $P = 1$):
#
# | setting | case | seeds | outcome |
# |---|---|---|---|
# | static agent (`objective="static"`) | P = 0.2, CVaR | 0 | T = 21, 11 fines; b fell from −2 to the floor −100 by episode 230 |
# | static agent, P = 1 for the first 5,000 steps (`curriculum_steps=5000`) | P = 0.2, CVaR | 0 | never arrives; b at −100 from episode 30 |
# | static agent with the action search ranking by the shortfall (`search_candidates=16`) | P = 0.2, CVaR | 0 | stopped at step 7,948: 11–12 fines from episode 60, b at −100 |
# | static agent, b held at the safe plan's discounted return (`threshold_update=False`, `threshold_init=-10.05`; answer-informed) | P = 0.2, CVaR | 0 | T = 21, 11 fines, speeding from episode 30 on: the inner problem alone fails |
# | cruise option (search, ψ of 64 units) | P = 1, both | 0 | Mean T = 26 without fines (final and selected); CVaR T = 28 (final), 27 (selected) |
# | cruise option, training episodes capped at 100 transitions (`train_max_steps=100`) | P = 1, Mean | 0 | T = 27 without fines (final and selected), one transition slower than without the cap |
#
# **Earlier rounds** (as recorded when they were run):
#
# | setting | case | seeds | outcome |
# |---|---|---|---|
# | κ scaled with the rewards; no target smoothing; iterated target; exploring starts; safe-start actor; straight-through gradient past the tanh; faster targets; ε-uniform exploration | P = 0.2, CVaR | 1–2 each | all speeding (T = 21, 11 fines) |
# | action search (16 candidates) | P = 1 | 6 runs | 5 without fines, T = 27–37; with κ = 0.01 or a soft rate of 0.05, 3 of 3 sped |
# | action search with those changes | P = 0.2, CVaR | 10 runs | all T = 21, 11 fines |
# | search, κ = 0.01, 36,000 steps | P = 0.2, CVaR | 2 | both sped |
# | prototype of the augmented state (remaining threshold; b uniform half the time, else the critic's best Rockafellar–Uryasev threshold; κ = 1 or 0.1; 15,000–30,000 steps) | P = 0.2, CVaR | 0, 1 | all four at full throttle; with b held at 20, T = 21, 11 fines |
# | random Fourier input features for the critic (128, scale 10), κ = 0.01, search, 22,000 steps | P = 0.2, CVaR | 0, 1 | no fines but slow: T = 37, 32 (seed 0 at 42,000 steps: T = 33); scale 15 or 20, 256 features, or another draw of the projections: sped |
# | five-step targets (± search, κ = 0.01) | P = 0.2, CVaR | 0, 1 | T = 20–21, 10–11 fines from episode 70 |
# | a τ-free location output for the critic, κ = 0.01 | P = 0.2, CVaR; P = 1 | 0, 1 | T = 21, 11 fines twice; at P = 1 never arrived or T = 36 |
# | location output with the Fourier features, κ = 0.01, search, 22,000 steps | P = 0.2, CVaR | 0, 1 | T = 28 with 4 fines; T = 39 without |
# | Fourier features, search, κ = 0.01, exploring starts 0.3 | P = 1 | 4 runs | 2 never arrived, 2 sped |
# | Fourier features, search, exploring starts, κ = 1, 22,000 steps | P = 0.2, CVaR | 0 | T = 31 without fines (κ = 0.1: T = 43); at 44,000 steps seeds 0, 1 never arrived |
# | a discount rising from 0.5 to 0.99, κ = 0.01 | P = 1 Mean; P = 0.2 CVaR | 0, 1 | T = 28 without fines, T = 25 with 9; at P = 0.2 sped or never arrived |
# | no target smoothing | P = 1, Mean | 0–4 | T = 21, 38, 27, 28, 22 with 11, 2, 1, 13, 10 fines |
# | critic initialised at the value of never arriving (± search) | P = 1, both | 0–2 | all arrived but sped (one never arrived) |
# | search in the actor only | P = 1, Mean | 0–2 | two never arrived, one T = 28 without fines |
# | temporally extended random actions (εz-greedy) with the search (± exploring starts, soft rates 0.02, 0.05) | P = 1, Mean | 0, 1 | no fines at T = 27–37, or sped with the rate 0.05 |
# | search, soft rate 0.05, exploring starts, 64–64 actor | P = 1 Mean; P = 0.2 CVaR | 0–2 | all sped |
# | search, 33,000 steps (three times the budget) | P = 1, both | 0–4 | no fines in 10 runs; Mean T = 26, 26, 27, 26, 26 (4/5 meet the target), CVaR T = 26, 27, 27, 35, 29 (1/5) |
# | the same at P = 0.2, with κ = 1, 0.02 or 0.05 | P = 0.2, CVaR | 0 | T = 21, 11 fines in every run; with κ = 0.02 the critic was within 6.3 of its own policy's exact CVaR and still saw none of the improving deviations |
# | α = 0.02 or 0.01 (33,000 steps, search, κ = 0.02) | P = 0.2 | 0 | T = 21 with 11 fines; T = 24 with 10 |
# | actor regressed onto the safe plan first (33,000 steps, search, κ = 0.02) | P = 0.2, CVaR | 0, 1 | speeding by episode 70, T = 21, 11 fines |
# | the same with the actor held for the first 10,000 updates | P = 0.2, CVaR | 0, 1; 1, 2 (cruise-0.98 start); 0, 1 (random start) | seed 0 T = 26 without fines (the target, from an answer-informed start); the others T = 21–22 with 11–12 fines or T = 30 without |
# | iterated target, 33,000 steps, search (κ = 1, 0.02; ± ε = 0.1 and exploring starts) | P = 0.2, CVaR | 0, 1 | sped (T = 21–23, 11–13 fines), or stopped arriving |
# | one update per three steps over 33,000 steps, search | P = 1, both | 0 | T = 28 with 2 fines; T = 28 without |
# | training episodes capped at 100 transitions | P = 1, both | 0–4 | Mean 1/5 meet the target, CVaR 0/5 |
# | five-step targets with the search | P = 1, both | 0–2 | 5 of 6 without fines, T = 28–36 |
# | search, 64–64 actor, actor learning rate 10⁻³ | P = 1, both | 0–2 | none met the target |
# | parameter-space noise instead of OU noise, with the search | P = 1, both | 0–2 | none met the target |
# | safe start with an OU floor of 0.1 (33,000 steps) | P = 0.2, CVaR | 1, 2 | sped by episode 70 |
# | potential-based shaping by progress, Φ(x) = −100 (x_F − x) (± search) | P = 1 both; P = 0.2 CVaR | 0–2 | recipe: all arrived, 5 of 6 sped; with the search 10 of 12 without fines at T = 26–40; at P = 0.2 all sped |
# | joint feature ψ of 64 units with the search | P = 1, both | 0–4 | all without fines: Mean T = 26, 27, 29, 26, 30; CVaR T = 28, 33, 27, 38, 31; at P = 0.2 (seeds 0–2) sped |
# | the same at 22,000 steps | P = 1; P = 0.2 | 0–4; 0, 1 | P = 1: CVaR 3/5 meet the target, Mean 1/3; P = 0.2 sped |
# | the same with exploring starts 0.3, 22,000 steps | P = 0.2, CVaR | 0–3 | all T = 21, 11 fines |
# | inputs scaled by ten, critic learning rate 3·10⁻³, OU floor 0.2, uniform-state warm-up (each with the search) | P = 1 | 2–6 runs each | none met the target |
# | Monte-Carlo critic targets (recent episodes' discounted returns-to-go, κ = 0.01), ± a grid action search | P = 0.2, CVaR | 0, 1 | full throttle by 6,000 steps; with the search T = 21, 11 fines |
# | the Monte-Carlo critic with P = 1 for the first 6,000 steps | P = 0.2, CVaR | 0–3 | seed 0 without fines to 12,000 steps (T = 34, 29, 27, 29), then three fines at 15,000; seeds 1–3 full throttle |

# %%
# NBVAL_CHECK_OUTPUT
print("runs:", len(ALL), "; records:", len(RESULTS["records"]))
for preset, points in FRONTIERS.items():
    print(preset, "frontier (T, n, mean, CVaR_0.1):")
    print("  ", [(p["T"], p["n"], round(p["mean"], 3), round(p["cvar"], 3)) for p in points])
print(
    "exact optima (preset, P, agent): T, n, mean, CVaR:",
    [(k, v["T"], v["n"], round(v["mean"], 3), round(v["cvar"], 3)) for k, v in OPTIMA.items()],
)
print("static optimum over all policies:", {k: round(v["cvar"], 3) for k, v in STATIC_OPT.items()})
print("discounted CVaR_0.1 of the two optimal plans:", {k: round(v, 3) for k, v in DISC.items()})
print("shortfall margin at b = -10:", round(MARGINS[-10.0], 3))
print(
    "exact law of full throttle at P = 0.2:",
    [
        round(x, 4)
        for x in exact_stats(*return_distribution(20, 10, cr.case_params("draft", 0.2)), 0.1)
    ],
)
