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
# every result beside the exact answer. The Car is small enough to be solved exactly, so each
# trained policy can be compared with the best policy there is, not only with the thesis's numbers.
# We
#
# 1. recall the task and compute its exact answers: the return law of any deterministic policy and
#    the risk–return frontier of the optimal arrivals;
# 2. train the grid: three penalty cases P = 0, 1, 0.2 on the draft's Car and the risk case on the
#    finished thesis's Car, each for the risk-neutral **Mean** agent (α = 1) and the **CVaR** agent
#    (α = 0.1), over several seeds; the final policies' evaluations go to `results/car.json`;
# 3. look at the final policies' trajectories: `car-trajectory-p0` (thesis 6.1 [5.1]),
#    `car-trajectory-p1` (6.2, 6.3 [5.2]) and `car-trajectory-p02` (6.4, 6.5 [5.6]);
# 4. follow training in the risk case: `car-training-return` ([5.3]), `car-training-cvar` ([5.4])
#    and `car-training-speeding` ([5.5]), and the return histogram of the final policies,
#    `car-return-histogram` (6.6 [5.7]);
# 5. look inside the critic: its own CVaR estimate at the start state during training,
#    `car-critic-tail` (6.7), and its whole quantile function against the exact return law of its
#    policy, `car-critic-quantiles` (new);
# 6. place every trained agent on the exact frontier, `car-frontier` (new), check the reproduction
#    targets, and repeat the risk case on the finished thesis's Car, `car-frontier-final` (new);
# 7. explain why the CVaR agent needs more than the plain recipe;
# 8. take the actor out of the loop and test the critic alone: `car-critic-evaluation` and
#    `car-critic-cliff` (new);
# 9. put the trained agents' critics beside the exact value of every one-step deviation from
#    their own policies, to tell a blind critic from an actor that does not follow a right one.
#
# Training, evaluation and the agents live in `thesis_rl.train`, `thesis_rl.evaluate` and
# `thesis_rl.agents`; the grid, the records, the checks and the plots in `thesis_rl.car_results`.
# Finished runs are cached under `runs/` by a hash of their config, so running this chapter a second
# time only re-plots.

# %% tags=["parameters"]
import os

PROFILE = os.environ.get("THESIS_RL_PROFILE", "quick")
SEED = 0

# %%
import dataclasses
import inspect

import numpy as np
import torch
from IPython.display import Code, Markdown, display

from thesis_rl import car_results as cr
from thesis_rl import critic_study as cs
from thesis_rl.envs.car import (
    exact_stats,
    frontier,
    plan_policy,
    return_distribution,
    trajectory,
)
from thesis_rl.evaluate import critic_cvar_at_start
from thesis_rl.paths import project_root
from thesis_rl.plots import COLORS, save_figure, use_style
from thesis_rl.train import load_agent, run_car_grid

use_style()
torch.set_num_threads(1)  # the runs are single-threaded; leave the other core to the second worker

# Every budget (seeds, steps, evaluation episodes) comes from one table in the package.
BUDGET = cr.budget(PROFILE)
GRID = cr.car_grid(PROFILE, seed=SEED)
GAMMA = GRID[0].agent_config.gamma
print(BUDGET)
print(f"{len(GRID)} runs: {len(cr.CASES)} cases × {len(cr.ALPHAS)} agents × {BUDGET.n_seeds} seeds")


def show(fn):
    """Display the source of a package function."""
    return Code(inspect.getsource(fn), language="python")


# %% [markdown]
# ## 1. The task and its exact answers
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
show(return_distribution)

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
show(frontier)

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
# ## 2. Training the grid
#
# Every run is DDACVaR (an IQN critic with a deterministic actor that ascends the sampled CVaR of
# the critic; chapter 3) with the same settings, `thesis_rl.train.CAR_AGENT_CONFIG`, printed below;
# only the actor's level differs: $\tau_k \sim U[0, 1]$ for the Mean agent and
# $\tau_k \sim U[0, 0.1]$ for the CVaR agent. `run_car_grid` trains the runs that are not cached
# yet in two single-threaded processes; at profile `quick` the 40 runs take about 21 minutes on
# two cores. Each run ends with an evaluation of its final policy on `final_eval_episodes`
# noise-free episodes (5000, as in the draft's histogram); one record per run from that evaluation
# goes to the results file.

# %%
print(GRID[0].agent_config)
print({k: v for k, v in vars(GRID[0]).items() if k != "agent_config"})

# %%
RUNS = run_car_grid(GRID, workers=BUDGET.workers, root=cr.runs_root(PROFILE))
GROUPS = cr.group_runs(RUNS)
AGENTS = {run.path.name: load_agent(run, device="cpu") for run in RUNS}
RESULTS = cr.results_from_runs(RUNS, PROFILE)
RESULTS_FILE = cr.write_results(RESULTS)
print(f"{len(RESULTS['records'])} records written to {RESULTS_FILE.relative_to(project_root())}")
seconds = [r["train_seconds"] for r in RESULTS["records"] if r["train_seconds"] is not None]
print(f"training time per run: {np.mean(seconds):.1f} s on average, {np.sum(seconds):.0f} s in all")


# %%
def trajectories(key):
    """The final policy's trajectory of every seed of one (preset, P, agent) group."""
    return [trajectory(AGENTS[run.path.name].act, cr.run_params(run)) for run in GROUPS[key]]


def plan_trajectory(preset, prob, agent):
    """The trajectory of the exact optimum of one case and agent."""
    params = cr.case_params(preset, prob)
    return trajectory(plan_policy(OPTIMA[(preset, prob, agent)]["actions"]), params)


# %% [markdown]
# ## 3. Trajectories of the final policies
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
# ## 4. Training in the risk case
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
# ## 5. Inside the critic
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
show(critic_cvar_at_start)

# %% [markdown]
# One thing to keep in mind when reading the critic: it learns the **discounted** return
# $\sum_t \gamma^t r_t$ with $\gamma = 0.99$, not the plain sum the evaluations report. Over 20 to
# 25 transitions the discount matters (the goal reward of 270 is worth about 223 after 20 steps), so
# the critic's numbers must be compared with the discounted law of the same policy. For a
# deterministic policy that law is exact too: the trajectory fixes when each fine can fall, and each
# fast transition $t$ adds $\gamma^t R_v$ with probability $P$:

# %%
show(cr.discounted_return_distribution)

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
show(cr.critic_quantile_data)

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
# ## 6. The agents on the frontier, and the reproduction checks
#
# The frontier of §1 drawn in the (mean, CVaR) plane, with each trained agent's final policy placed
# by its exact mean and $\mathrm{CVaR}_{0.1}$ (from its trajectory's $(T, n)$; the 5000-episode
# estimates in the tables below scatter around these by sampling error) and the thesis's reported
# points as stars. Seeds that found the same policy share a marker, labelled with their count. The
# labels are $(T, n)$. Every deterministic policy is matched or beaten in both mean and CVaR by
# some frontier point (one that arrives no later and speeds no more), and the dotted line only
# guides the eye: the frontier is these points, not the segments between them. A Mean agent that
# found the mean-optimal plan sits on the rightmost point, a CVaR agent that found the CVaR-optimal
# one on the topmost. Points far outside (a policy that never arrives returns −4000) are drawn
# hollow in the lower-left corner.

# %%
AGENT_POINTS = cr.agent_points(RESULTS, "draft", 0.2)
THESIS_DRAFT = {a: cr.THESIS_REPORTED[("draft", 0.2, a)]["point"] for a in ("Mean", "CVaR")}
fig = cr.plot_frontier(
    FRONTIERS["draft"], AGENT_POINTS, THESIS_DRAFT, title="Draft Car, P = 0.2: the frontier"
)
_ = save_figure(fig, "car-frontier", profile=PROFILE)

# %% [markdown]
# **Reproduction targets.** What the thesis claims, turned into checks on the final policies, each
# to hold in at least 4 of 5 seeds: at P = 0 both agents reach the goal within 21 transitions
# (return ≥ 60; the count of seeds that reach the optimum 70 is reported beside it); at P = 1 both
# never speed and return at least 10 (how many reach the optimum 20); at P = 0.2 the Mean agent
# speeds at least 8 transitions per episode with a mean of at least 15, and the CVaR agent speeds
# less than 0.5 transitions per episode with a $\mathrm{CVaR}_{0.1}$ of at least 10. At profile
# `smoke` the runs are far too short for any of this and the table only shows that the code runs.

# %%
display(Markdown(cr.checks_table(cr.reproduction_checks(RESULTS))))

# %% [markdown]
# The table the README shows, built from the results file: for each case and agent, the exact
# optimum of the agent's objective, what the thesis reports, and this project's final policies (mean
# ± std over seeds of the mean return, the $\mathrm{CVaR}_{0.1}$ and the speeding transitions).

# %%
display(Markdown(cr.results_table(RESULTS_FILE)))

# %% [markdown]
# ## 7. The finished thesis's Car
#
# The finished thesis moved the goal to 2.5 m, raised the goal reward to +370 and the fine to −25,
# and reported the risk case over 500 evaluation episodes: the Mean agent at $\mu = 78.1$,
# $\mathrm{CVaR}_{0.1} = 12$, the CVaR agent at $\mu = 60$, $\mathrm{CVaR}_{0.1} = 60$. The exact
# answers on this Car are 80.0 and 15.9 for the mean-optimal plan ($T = 23$, $n = 12$) and a sure 70
# for the CVaR-optimal one ($T = 30$, $n = 0$). The same grid, on this preset:

# %%
FINAL_POINTS = cr.agent_points(RESULTS, "final", 0.2)
THESIS_FINAL = {a: cr.THESIS_REPORTED[("final", 0.2, a)]["point"] for a in ("Mean", "CVaR")}
fig = cr.plot_frontier(
    FRONTIERS["final"], FINAL_POINTS, THESIS_FINAL, title="Finished thesis's Car, P = 0.2"
)
_ = save_figure(fig, "car-frontier-final", profile=PROFILE)
display(Markdown(cr.results_table(RESULTS, cases=[("final", 0.2)])))

# %% [markdown]
# ## 8. Why the CVaR agent needs more than the plain recipe
#
# **Status: open.** With the recipe of section 2 the check table above shows the Mean agent behaving
# as the risk-neutral optimum predicts, while at $P = 1$ and for the CVaR agent at $P = 0.2$ the final
# policies still speed. The thesis draft saw the same drift back towards speeding. What follows is
# what we understand of the cause so far; the fix is still to be found.
#
# *Two self-consistent policies.* The actor does not optimise the CVaR of the whole return from
# $x_0$ directly. At each replayed state it moves its action towards the one whose return-to-go law,
# "this action now, then the current policy", has the highest CVaR. Because CVaR of a sum is not
# time-consistent, a policy that is a best response to itself at every state it visits is a resting
# point of this update even if it is not CVaR-optimal. On the Car this can be checked exactly with
# the return laws of `thesis_rl.envs.car`: along the full-throttle trajectory, no single-step
# deviation improves the CVaR of the return-to-go (once the later steps speed anyway, slowing down
# once costs a transition and removes little of the risk), and along the safe plan cruising is the
# best response as well. In an exploratory computation (not part of this chapter), exact policy
# iteration on a lattice of states, improving *every* state at once, did travel from full throttle
# to the safe plan, starting near the goal at $v \approx 1$ and working backwards; but a speeding
# agent and its decaying exploration never visit those states.
#
# The next cell does this check with `one_step_deviations`: at every state on a policy's own
# trajectory it compares the exact CVaR$_{0.1}$ of the discounted return-to-go of each action in
# $\{-1, -0.9, \dots, 1\}$ followed by the policy with that of the policy's own action.

# %%
show(cr.one_step_deviations)

# %%
from thesis_rl.envs.car import full_throttle, safe_policy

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
# *The whole-plan objective has two basins as well.* Time inconsistency is not the only obstacle.
# The next cell lists, for each arrival step $T$, the plan with the fewest speeding transitions
# (`min_speeding`) and the exact mean and CVaR$_{0.1}$ of its return at $P = 0.2$.

# %%
from thesis_rl.envs.car import min_speeding

DRAFT_RISK = cr.case_params("draft", 0.2)
LEVELS = (0.2, 0.1, 0.05, 0.01)
landscape = [
    "| arrival T | fewest speeding transitions n | mean | "
    + " | ".join(f"CVaR$_{{{a:g}}}$" for a in LEVELS)
    + " |",
    "|---" * (3 + len(LEVELS)) + "|",
]
for arrival, n_fast in sorted(min_speeding(DRAFT_RISK).items()):
    if arrival > 27:
        break
    law = return_distribution(arrival, n_fast, DRAFT_RISK)
    cells = [exact_stats(*law, 0.1)[0]] + [exact_stats(*law, a)[1] for a in LEVELS]
    landscape.append(f"| {arrival} | {n_fast} | " + " | ".join(f"{c:.1f}" for c in cells) + " |")
display(Markdown("\n".join(landscape)))

# %% [markdown]
# From full throttle ($T = 20$, ten speeding transitions, CVaR$_{0.1}$ $-18$), every plan that
# arrives a little later with a little less speeding has a *lower* CVaR$_{0.1}$: $-21.7$, $-23.6$
# and $-27.7$ at $T$ = 21, 22 and 23, and $-23.0$ at $T = 24$ with five. Only the plan without any
# speeding jumps up, to 20 at $T = 25$. Written as $270 - 10T - 20\,\mathbb{E}[K \mid \text{tail}]$,
# with $K$ the number of fines, the reason is visible: each speeding transition given up removes
# only about 0.3 to 0.4 fines from the worst 10% of episodes (4.4 of them at $n = 10$, 3.4 at
# $n = 7$), which is worth 6 to 8, while the extra transition costs 10. The tail only empties
# when the last speeding transition goes. So even a learner that climbed the static CVaR of the
# whole return from $x_0$, one small change of plan at a time, would find full throttle a local
# optimum: the safe plan is reached only by giving up all the speeding at once. At $P = 1$ every
# fine is certain, each speeding transition given up saves 20, and the same list rises steadily
# to the safe plan. A more risk-averse level does not remove the dip: in the other columns, for
# levels from 0.2 down to 0.01, the plan one transition slower than full throttle is always worse
# than full throttle, and no plan between them comes near the safe one. The iterated CVaR of
# `DDACVaRConfig.target = "nested"` sees the Car at $P = 0.2$ the same way, since the
# CVaR$_{0.1}$ of a single fine drawn with probability 0.2 is the
# whole fine; its best plan is the safe one too.

# %% [markdown]
# *The same trap without risk.* At $P = 1$ the fine is certain, the return is deterministic and the
# mean, the CVaR and every distortion agree, yet most final policies above still speed or never
# reach the goal. So the
# failure is not only about the risk measure or the distributional critic: the deterministic-gradient
# learner locks into the first policy that reaches the goal, which is full throttle, and its tanh
# output is then saturated (pre-activations of 4–5 were measured), so the critic's later preference
# for smaller actions near $v = 1$ barely moves it.
#
# *A narrow target.* Reaching the goal within 26 transitions without a fine requires cruising at a
# speed between about 0.95 and $1 + 10^{-6}$; just above that window the car is fined on some fifteen
# transitions. A smooth critic has to learn a cliff there.
#
# *What did not help.* Exploratory runs of one or two seeds each (not part of this chapter's grid,
# not claimed as results) tried: scaling the Huber threshold $\kappa$ with the rewards; no target
# smoothing; an iterated CVaR target; exploring starts; an actor initialised on the safe plan; a
# straight-through gradient past the tanh; faster target networks; ε-uniform exploration; and an
# *action search* (`DDACVaRConfig.search_candidates`, `thesis_rl.agents.ddacvar.search_actions`):
# the critic's target action is the best of the target actor's action and 16 stratified actions at
# $x'$ under the agent's own risk measure, and the actor is pulled toward the best such action at
# $x$ as well as along the policy gradient. The search is the one change that moved a case: at
# $P = 1$, with the recipe's $\kappa$ and soft target rate, five of six runs ended with no fine, but
# slower than needed ($T$ = 27 to 37, returns between −100 and 0, short of the target's 10); with
# $\kappa = 0.01$ or a soft rate of 0.05 added, three of three sped again. At $P = 0.2$ every
# one of the ten CVaR-agent runs with these changes ended at $T = 21$ with eleven speeding
# transitions, like the recipe. Later exploratory runs added three times the steps (36,000, with the
# search and $\kappa = 0.01$: both seeds kept speeding to the end), critic inputs scaled up ten times,
# a ten times larger actor learning rate, and a prototype of the state augmentation of Bäuerle and
# Ott (2011), in which the state carries the running CVaR threshold and the actor minimises the
# expected shortfall below it. None made the CVaR agent safe at $P = 0.2$. In four prototype runs
# the final policies sped (three) or did not reach the goal (one) whatever the threshold, and the
# critic's lower tail at the start state was so pessimistic that the threshold it chose was always
# the lowest one offered. At $P = 1$, the search with exploring starts or with the larger actor
# learning rate ended without fines in three of five runs, one of them within 26 transitions.
#
# One change did move the CVaR agent at $P = 0.2$, though not far enough: a finer input encoding
# for the critic. Random Fourier features (128 cosines of random projections of the input, scale
# 10) were put in front of its state and action layers, together with $\kappa = 0.01$ and the
# action search. With 22,000 steps, twice the quick budget, both seeds (0 and 1) ended without a
# single speeding transition. They are the first CVaR runs to do so, but they cruised well below
# the limit and arrived after 37 and 32 transitions (returns −100 and −50). Seed 0 run for 42,000
# steps ended the same way ($T = 33$, $n = 0$). The result is fragile, though. With scale 15 or
# 20 instead, or with 256 features at scale 10, seed 0 ended speeding ($T = 24$, 24 and 21, with
# 11 speeding transitions each; one run per setting). So did seeds 0 and 2 with a different draw
# of the random projections at scale 10 ($T = 22$ and 21). All three safe runs shared one draw.
#
# A further round of exploratory runs (draft preset, one or two seeds each, not part of the grid)
# moved nothing either:
#
# - *Five-step targets.* The critic's target sums five rewards and bootstraps once with $\gamma^5$,
#   as distributional variants of DDPG do, so that its errors travel along a chain a fifth as
#   long. The CVaR agent at $P = 0.2$ (seeds 0 and 1, quick budget) was at $T = 20$ or 21 with
#   10–11 speeding transitions from episode 70 on, with and without the search and $\kappa = 0.01$.
# - *A shared location output.* $Z(x, a; \tau) = g(\psi \odot \phi(\tau)) + \ell(\psi)$ adds a
#   τ-free path that moves all levels together, so that the lowest levels need not be pulled up
#   one by one. As an agent (quick budget, seeds 0 and 1) the CVaR agent at $P = 0.2$ with
#   $\kappa = 0.01$ ended at $T = 21$, $n = 11$ twice, and at $P = 1$ it did not arrive or arrived
#   after 36 transitions; with the recipe the Mean agent at $P = 0.2$ and $P = 1$ sped as before.
#   In the critic-only study of §9 at $P = 0$ it removed the false lower tail of seed 0, but
#   collapsed to a constant output for seeds 1 and 3.
# - *The location output with the Fourier features*, $\kappa = 0.01$ and the search. On the
#   coverage replay of §9 (20,000 updates, seed 0) this critic learned a cliff that moves with the
#   speed as the exact one does: at $x = 1$ its CVaR$_{0.1}$ was flat over the safe actions and fell
#   by about 19 past $a = 0$ at $v = 1$, past $a = 0.5$ at $v = 0.95$, by about 12 just before
#   $a = 1$ at $v = 0.9$, and not at all at $v = 0.8$. With seed 1 the drops were only 5 to 9. As an
#   agent (22,000 steps) it ended at $T = 28$, $n = 4$ (seed 0) and $T = 39$, $n = 0$ (seed 1), and
#   the second critic was far off away from its trajectory (its start-state quantiles ran from −93 to
#   501): high-frequency input features generalise poorly where the replay holds no data.
# - At $P = 1$, the Fourier features with the search, $\kappa = 0.01$ and exploring starts (0.3):
#   two of four runs never arrived, the other two sped ($T = 26$, $n = 6$ and $T = 62$, $n = 5$).
# - At $P = 0.2$, the Fourier features with the search, exploring starts (0.3) and $\kappa = 1$,
#   where the leak of §9 point 6 is smaller than with $\kappa = 0.01$. The CVaR agent, seed 0, at
#   22,000 steps ended without a fine but slowly ($T = 31$; with $\kappa = 0.1$, $T = 43$). At
#   44,000 steps seeds 0 and 1 ended not arriving at all; seed 0 had passed $T = 30$ on the way.
# - *A rising discount* (point 5 of §9), from 0.5 to 0.99 over the first 6,000 of about 9,000
#   updates, with $\kappa = 0.01$ and the quick budget, seeds 0 and 1. The idea: with a short horizon
#   the first thing learned is the fine, not the goal, so that the agent would approach the limit
#   from below. At $P = 1$ the Mean agent ended at $T = 28$, $n = 0$ (return −10) and at $T = 25$,
#   $n = 9$; the CVaR agent at $P = 0.2$ sped ($T = 22$, $n = 11$) or never arrived.
#
# The next section shows why the CVaR agent cannot see the risk: the critic itself misses the cliff.

# %% [markdown]
# ## 9. The critic alone
#
# To separate the critic from the actor and from exploration, we train the critic half of DDACVaR on
# *fixed* replay buffers, where the right answer is known exactly (`thesis_rl.critic_study`).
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
show(cs.evaluate_throttle)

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
show(cs.cliff_values)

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
show(cs.immediate_values)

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
show(cs.cruise_study)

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
#    travelled back to the start. The grid's runs make about 9,000 updates in all, while the policy
#    keeps changing, so their critics at $x_0$ are far from their policies' laws too (the W1 of §5).
# 2. *Expectiles, not quantiles.* With faster targets and $\kappa = 1$ the level is much closer, but
#    the spread between the 5% and the 95% levels is a small fraction of the exact one: the lower
#    quantiles, which are all the CVaR actor looks at, hardly see the fines. With $\kappa = 0.03$ the
#    spread comes back (with an unstable top level, which CVaR$_{0.1}$ never reads).
# 3. *No cliff.* Even with every state and action covered and the best continuation in the target,
#    the critic's CVaR$_{0.1}$ at the cliff state is nearly flat in the action, with none of the
#    exact 20-point step between $a = 0$ and $a > 0$. With the fine certain the same critic does learn a drop of about 10 between
#    $a = 0$ and $a = 0.1$ (without the exact peak at $a = 0$, and sliding on toward $a = 1$); so
#    the cliff can be learned where it moves the whole law, and it is the lower tail that the
#    critic misses. An actor that follows such a
#    critic has nothing that tells it to stop accelerating at $v = 1$, which is what the grid shows
#    at $P = 0.2$; at $P = 1$ the critic's drop is there, and the trap of §8 is what remains.
# 4. *The step can be represented, but only without bootstrapping.* With $\gamma = 0$ and
#    $\kappa = 0.01$ the critic's CVaR$_{0.1}$ falls from the exact $-10$ to about $-30$ between
#    $a = -0.3$ and $a = 0.1$: the architecture can hold a step that lives only in the lower tail,
#    about 0.04 wide in $v'$ and centred a little below the limit (so at $a = 0$ itself it already
#    reads most of the fine). With $\kappa = 1$ the same critic slides evenly between the two
#    levels, the expectile smear of point 2. What loses the step in the
#    bootstrapped study is therefore the target. In exploratory runs of that study with
#    $\kappa = 0.01$ (quick sizes, seed 0, not part of this chapter) the step did not appear after
#    6,000 or 20,000 updates, and even at $P = 0$, where every return is deterministic, the critic's
#    0.02-quantile at $x = 1$, $v = 1$, $a = 0$ lay at 61 with its median at 177. The quantile loss
#    reads the network's approximation errors as spread, the targets carry that spread from state
#    to state, and against a wide false lower tail a fine of 20 with probability 0.2 moves the
#    CVaR$_{0.1}$ by much less than 20. That false tail is not a steady feature, though: over seeds
#    0–4 (4,000 updates each) the same $P = 0$ run gave a tight law for seed 1 (0.02-quantile 176,
#    median 179), tails down to 41, 12 and −62 for seeds 0, 2 and 4 (with 95% levels up to about
#    800), and a critic collapsed to one constant output for seed 3; with 64 features in $\psi$
#    instead of 16 none collapsed, but three of five still had such tails. With $\kappa = 1$ (seed 0)
#    all levels lay within 3 of each other. So with the threshold below the fine, which the tail
#    needs, this bootstrapped critic is also unstable, and which of the two one sees depends on the
#    seed. Without bootstrapping it is not: the $\gamma = 0$ step of the table above came out the
#    same, smeared a little below the limit, for seeds 1 and 2 as well.
# 5. *A short horizon keeps the step; a long one loses it.* In further exploratory runs of the
#    bootstrapped cliff study ($P = 0.2$, $\kappa = 0.01$, 6,000 updates, read at $x = 1$), a
#    discount of $\gamma = 0.5$ gave the step for seeds 0 and 1: flat over the lower actions, then
#    a fall of about 20 that moves with the speed as the exact one does (at $v$ = 1, 0.95 and 0.9
#    the exact step sits at $a$ = 0, 0.5 and 1; the critic's began up to 0.4 lower in $a$, that is
#    up to 0.04 below the limit in $v'$), and none at $v = 0.8$. With $\gamma = 0.9$ (seed 0)
#    there was none. A discount that starts at 0.5 and rises to 0.99 over the first 70% of the
#    updates lost the step again by the end, and so did a state-value stream added to the critic
#    ($Z = V(x) + g(\psi \odot \phi(\tau))$, so that $\psi$ need only carry what the action changes)
#    and the iterated-CVaR target. Only layers of 512 with 128 features in $\psi$, together with the
#    rising discount, kept a partial step (a fall of 11 to 17) in one of two seeds. A small
#    discount is not a remedy in itself: it changes the objective. Already at $\gamma = 0.9$ the
#    discounted CVaR$_{0.1}$ of full throttle ($-72.1$) is within one point of that of the safe plan
#    ($-71.3$), against $-35.4$ and $-10.0$ at $\gamma = 0.99$ (exact, draft preset).
# 6. *Fines the plan never meets.* In the fourth experiment (table above, quick, seed 0) the plan
#    "$a = 0$, then cruise at 0.95" has the exact value 139.5 from $x = 1$, $v = 0.95$. Trained on
#    the transitions without their fines, the critic reads 138.9; on the same transitions with
#    them, 104.1, although the plan itself is never fined. The fines of speeding pairs elsewhere in
#    the replay leak into its value: a smooth critic cannot keep them on their side of a band only
#    0.05 wide, and each bootstrapped step of the cruise passes the leak on. In exploratory runs of
#    the same evaluation (seed 0, not part of the chapter) the leak grew as the cruise speed neared
#    the limit: about −14 for a cruise at 0.8 (exact 116.8), −35 at 0.95 and −47 at 1.0 (exact
#    151.0), against −1, −1 and −10 without fines. For an agent this means that the critic values
#    a cruise close to the limit as if it were fined on a share of its steps, and that a slower
#    cruise, whose leak is smaller, can look better than a faster one although it is worse. That
#    fits the exploratory runs of §8 that stopped speeding but arrived after 32 to 39 transitions.
#    The same evaluation makes a cheap screen for critic designs (exploratory, seed 0, the cruise at
#    0.95 with fines, error against 139.5): −35 for this critic at 6,000 updates and −29 at 20,000;
#    −33 with 512-wide layers and 128 features in $\psi$; −64 with $\kappa = 0.01$; −20 with the
#    random Fourier features of §8 (scale 10) at 6,000 updates, −27 with scale 20, and −7 with
#    scale 10 at 20,000 updates. Only the finer input encoding with several times the grid's
#    updates comes close, and it needs a replay that covers the states near the limit, which an
#    agent's own replay does not.
#
# So the CVaR agent's failure on the Car is, first of all, a failure of the critic to represent the
# risk it is meant to expose, and only then one of the actor. Fixing it needs a critic whose lower
# quantiles stay accurate through bootstrapping, with a loss in the quantile rather than the
# expectile regime, fast enough value propagation, a resolution near the limit fine enough that
# the fines of speeding pairs do not leak into cruises just below it, and the action search or
# another way past the one-step resting points of §8. This chapter does not claim that fix.
#
# The finer input encoding of §8 is the most promising lead so far, fragile as it is. On this
# coverage replay (an exploratory run, seed 0, not part of the chapter), the critic with random
# Fourier features, $\kappa = 0.01$ and 20,000 updates learned a drop of 20 to 27 in its
# CVaR$_{0.1}$ between $a = 0$ and $a = 1$ at $v = 1$ and $x$ = 1, 1.5 and 1.9, flat for
# $a \le 0$. The drop was still spread
# over most positive actions. Without the features the same run learned none: its values at these
# three states moved by at most 6 over the actions.

# %% [markdown]
# The discount's effect on the objective, point 5 above, is exact and cheap to check: the discounted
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
# ## 10. Critic or actor? The trained agents against exact one-step deviations
#
# The studies of §9 train a critic on buffers we chose. The grid's own final agents can be put to
# a sharper test, because on the Car everything an exact critic would say about a deterministic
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
show(cr.critic_deviations)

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
# **What the grid's agents show** (profile `quick`, seeds 0–4, the runs of §2; an agent that
# never arrives is read on the first 20 states of its trajectory). The numbers below are those of
# the table at the time of writing.
#
# - *At $P = 1$, a speeding agent can have a critic that is right.* The Mean agent of seed 0 and
#   the CVaR agent of seed 2 both drive like full throttle ($T = 21$, eleven fines). Their critics
#   are within about 12 to 20 of the exact value of their own policies along the way, and at 5 or
#   6 of the 10 or 11 states where braking for one step would gain about 20 (exactly: one fine
#   fewer) the critic shows that gain too. The actor keeps its action at about 0.99 all the same:
#   a saturated tanh output and a gradient taken at $a \approx 1$, where the critic's slope is
#   flat, leave the better action unseen by the policy. This is the trap of §8, and it is the
#   actor's.
# - *An agent that never arrives has a critic that does not know what that costs.* These agents
#   do not stand still: they drive backwards, where no speed is ever fined, and are between
#   $x \approx -11$ and $x \approx -742$ when the time limit ends (second table). Each of their
#   training episodes runs the full 400 transitions, so their runs complete only 30 to 50
#   episodes, against 100 to 280 for five of the six agents that arrive. Never arriving
#   is worth $-10 \sum_{t<400} 0.99^t \approx -982$ in discounted terms, and the critics of the
#   four such agents at $P = 1$ put it about 800 higher, near $-190$, and flat in the action.
#   With $\gamma = 0.99$ the cost of 400 transitions away from the goal is a sum that the soft
#   targets assemble one
#   bootstrap at a time; 9,000 updates at a rate of 0.005 build only the first couple of dozen
#   terms. So driving away looks about as bad as speeding to the goal, and once the policy drives
#   away, no single action at $x_0$ looks better than another: what follows it is the same retreat.
# - *At $P = 0.2$ the CVaR agent's critic is blind.* In four of the five seeds a one-step
#   deviation from the learned $T = 21$ plan would raise the exact CVaR$_{0.1}$ of the return-to-go
#   (by about 5, at 11 of the 21 states). The critics show none of these gains. Read state by
#   state (seeds 0 and 1), their CVaR$_{0.1}$ is too high by 30 to 50 along most of the trajectory
#   (the lower tail is too thin to hold the fines to come, the expectile effect of §9) and too low
#   at $x_0$, by 100 to 160.
#
# So the two failing cases fail in different places. At $P = 0.2$ it is the critic's lower tail,
# as §9 found on fixed buffers; at $P = 1$, where the fine moves the whole law, the critic is often
# good enough and the policy does not follow it, or the policy drives away from the goal because
# the cost of never arriving is not yet in the critic.
#
# Exploratory runs of this round (quick budget, draft preset, $P = 1$ unless stated, one to five
# seeds each; not part of the grid) tried a fix for each of these:
#
# - *No target smoothing* (Mean agent, seeds 0–4): $T$ = 21, 38, 27, 28 and 22 with 11, 2, 1, 13
#   and 10 fines; no run met the target.
# - *A pessimistic critic.* The critic's output starts at the exact value of never arriving
#   ($-10$ in scaled units) instead of 0. No Mean agent failed to arrive, but all of them
#   locked into speeding: seeds 0–2 of both agents ended at $T = 21$ with 11 fines, except one
#   CVaR run that never arrived. With the action search added, all six sped ($T$ = 21–25, 9–12
#   fines).
# - *The action search in the actor only* (the critic's target keeps the smoothed target action):
#   Mean agent seeds 0 and 1 never arrived, seed 2 ended at $T = 28$ with no fine.
# - *Temporally extended random actions* (εz-greedy: with probability 0.05 per step a uniform
#   action is repeated for a zeta(2)-distributed number of steps, at most 40), with the action
#   search, Mean agent, seeds 0 and 1, with and without exploring starts: no fines, but
#   $T$ = 32, 32, 27 and 33. With exploring starts and a soft rate of 0.02, $T$ = 35 and 37 without
#   fines; with 0.05, both sped ($T$ = 26 and 21 with 10 and 11 fines).
# - *The search, a soft rate of 0.05, exploring starts and a 64–64 actor*: the Mean agent sped in
#   three of three seeds ($T$ = 22–23, 10–11 fines), and so did the CVaR agent at $P = 0.2$.
#
# The slow runs with the search are instructive when read with the comparison above: their
# critics were close to the exact values of their own slow policies near the goal, but the values
# fell ever further below the exact ones towards $x_0$ (in one run by about 25 at $x = 1.2$, 100
# at $x = 0.5$ and more than 100 at $x_0$, where the critic was flat in the action): the value of
# the goal was still travelling back. Faster targets bring it back in time, but then the agents lock
# into speeding before the penalty is learned. Between those two failures this round found no
# setting that met the $P = 1$ target in the quick budget.
#
# Given three times the quick budget, though, the action search alone does meet it. With 33,000
# steps (about 31,000 updates, some 320 s per run on one core) and the recipe otherwise, the Mean
# agent at $P = 1$ ended at $T = 26$ without a fine (return 10) for seeds 0 and 1, and so did the
# CVaR agent for seed 0. They got there slowly: the Mean agent's evaluations first reached
# $T = 26$ after about 14,500 (seed 0) and 24,000 steps (seed 1), and all three runs went on moving
# between $T = 26$ and 27 (and the CVaR run once back to two or three fines) until the end, so the
# final policy sits on the edge of the target. Read as in the table above, their critics were
# within 4 to 7 of the exact values of their final policies on average, and no one-step deviation
# was left that gains. Run for all five seeds in a later exploratory round, this setting met the
# $P = 1$ target for the Mean agent in four of five seeds ($T$ = 26, 26, 27, 26, 26). It met it for
# the CVaR agent in one ($T$ = 26, 27, 27, 35, 29). None of the ten final policies was fined. So at
# three times the quick budget, with the search, the $P = 1$ check would pass for the Mean agent
# and still fail for the CVaR agent. At $P = 0.2$ the same 33,000 steps did not move the CVaR
# agent (seed 0): it drove the $T = 21$ plan with eleven fines from episode 70 to the end, and
# its critic was still
# blind, too high by 26 on average, with none of the 11 improving deviations seen. More updates
# close the gap that is about the speed of learning; they do not close the one about the lower
# tail.
#
# With the Huber threshold lowered as well, the lower tail does come right, and that exposes the
# last obstacle. The same 33,000-step CVaR run at $P = 0.2$ with $\kappa = 0.02$ (seed 0) also ended
# at $T = 21$ with eleven fines, but its critic was accurate: within 6.3 on average of the exact
# CVaR$_{0.1}$ of its own policy along the whole trajectory (from $-40$ against $-50$ at $x_0$ to
# 57 against 51 at the limit). It still saw none of the nine improving deviations, because each
# is worth only about 5 (delaying the speeding by a step at $v$ = 0.2 to 1 spares the tail a
# part of one fine), and at those states no first action raised its CVaR$_{0.1}$ by more than
# about 0.1 over its own. The plan that is much better, the safe cruise (CVaR$_{0.1}$ 20 against
# $-33$), differs from the speeding one at every state from $v = 1$ on, and no single state's
# action can reach it: for CVaR, which is not time-consistent, the state-wise actor of DDACVaR optimises each
# state's return-to-go, and from inside the speeding plan the return-to-go barely rewards a
# lone change. With $\kappa = 0.05$ the run sped as well, with a critic too low by 28 on average.
# A more risk-averse actor, in which each avoided speeding step weighs more, did not help either
# (same 33,000 steps, search and $\kappa = 0.02$, seed 0): with $\alpha = 0.02$ the agent ended at
# $T = 21$ with eleven fines (its critic's CVaR$_{0.02}$ 19 too high on average, 10 improving
# deviations, none seen); with $\alpha = 0.01$ it was without fines at episode 70 and then drifted
# into speeding, ending at $T = 24$ with ten (its critic 120 too low).
#
# Nor does it help to start on the safe side. With the actor first regressed onto the safe plan
# before any critic update (seed 0's then arrived after 26 transitions with two fines, seed 1's
# came out poorly and sped on twelve) and the same 33,000 steps, search and $\kappa = 0.02$, both seeds (0 and 1) were without fines
# at the first evaluation (episode 10) and speeding by episode 70, and they ended at $T = 21$ with
# eleven fines. This is the drift the draft reports, back from the safe plan to the risk-neutral
# one. A likely reason: a policy that keeps below the limit produces no fines, so early on the
# critic has almost no evidence of them near the safe trajectory, and the actor, following it,
# speeds up into the plan that then holds it.
#
# One run supports that reading, and two more qualify it. With the same start on the safe side,
# but the actor held fixed for the first 10,000 updates while the critic learned (its targets and
# the search as before), seed 0 ended at $T = 26$ without a fine: mean return 10 and CVaR$_{0.1}$ 10, the first CVaR run
# at $P = 0.2$ to meet the target, at three times the quick budget and with an answer-informed
# start, so not a result of the recipe. Its actor had started at 26 transitions with two fines,
# stayed there through the hold, and then moved (with excursions to five and ten fines) to the
# cruise; its final critic was within 9.7 of the exact values along the way, with no improving
# deviation left. Seed 1, whose regression onto the safe plan had come out poorly, ended at
# $T = 21$ with eleven fines. With a regression onto a cruise at 0.98 instead, which gave seeds 1
# and 2 a start at $T = 26$ without fines, both stayed safe through the hold but left the plan
# within 50 to 150 episodes of its end, and then moved back and forth between eleven or twelve
# fines and none until the end. They ended at $T = 22$ with twelve fines (seed 1) and at $T = 30$
# without (seed 2, return $-30$). So the hold kept the safe plan in one seed of three: the
# plan is a resting point of the exact state-wise CVaR actor, but not a stable one for this
# learner. Held the same way but from its random initialisation (seeds 0 and 1), the actor ended
# at $T = 21$ with eleven fines in both runs: the hold does not find a safe plan either.
#
# So a critic that is right about the policy is not enough at $P = 0.2$: the learner must not
# settle into the speeding plan in the first place, or it must be given a way to change the plan
# as a whole (the augmented state of Bäuerle and Ott, 2011, or a search over whole plans).
#
# The list of plans in §8 explains why a change of plan as a whole is needed: from full throttle,
# every plan that speeds a little less has a lower CVaR$_{0.1}$ until the speeding is gone. The
# iterated CVaR target (`target="nested"`) sees every fine as certain at this level, so its
# list rises all the way to the safe plan, as at $P = 1$. In exploratory runs (three times the
# quick budget, the action search, draft preset, $P = 0.2$, CVaR agent) it did not help. With
# $\kappa = 1$, seeds 0 and 1 sped from episode 70 and 130 to the end ($T = 21$ with eleven fines,
# $T = 23$ with thirteen). With $\kappa = 0.02$, seed 0 sped from episode 70 on ($T = 21$, eleven
# fines), and seed 1 stopped arriving at about episode 200 (its final policy halts near
# $x = 0.3$) and never arrived again. Read at
# $x = 0.5$, $v = 1$, the first of these critics ranks $a = 1$ above $a = 0$ and $a = -1$ at every
# level from 0.02 to 0.9, by about 7 at the 0.1 level. Yet $a = 0$ is never fined there, while
# every $a > 0$ is. Late in training the replay holds hardly any braking at such states, so the
# critic extrapolates from full throttle there, and the search, which ranks actions by that
# critic, cannot find what the data do not show. Adding ε-uniform exploration (ε = 0.1) at the
# quick budget did not help either: seed 0 drove backwards and never arrived, and seed 1 ended at
# $T = 28$ with ten fines.
# At three times the budget, with ε = 0.1 and exploring starts (a share of 0.3), seeds 0 and 1
# ended at $T = 21$ with eleven fines. The critic of seed 0 read about $-330$ at $x = 0.5$,
# $v = 1$, where those of the runs without the extra exploration read $-30$ to $-90$.
#
# Five more sets of exploratory runs bear on the budget, the exploration and the actor.
#
# - *Updates, not data.* One update every three steps over 33,000 steps gives the quick budget's
#   updates with three times its data. With the search at $P = 1$ (seed 0), the Mean agent ended
#   at $T = 28$ with two fines, and the CVaR agent at $T = 28$ without. The three-times result
#   above needs the updates.
# - *Shorter training episodes.* Training episodes capped at 100 transitions (a bootstrapped
#   truncation; evaluation keeps the limit of 400) give a backward-driving agent four times as
#   many starts. With the recipe at $P = 1$, seeds 0–4, the Mean agent ended at $T$ = 34, 24, 26,
#   25 and 22 with 0, 10, 0, 10 and 11 fines (one pass). Two CVaR runs never arrived, and the others
#   ended at $T$ = 57 and 31 without fines and at $T = 26$ with eleven (no pass).
# - *Five-step targets with the search* at $P = 1$ (quick, seeds 0–2 of both agents). Five of the
#   six runs ended without a fine and one with a single fine, but all of them late: $T$ = 28, 36
#   and 29 (Mean), and 30, 32 and 30 (CVaR). Faster propagation removes the speeding, not the
#   slowness near the limit of §9.
# - *A faster actor.* The search with a 64–64 actor and an actor learning rate of $10^{-3}$
#   ($P = 1$, quick, seeds 0–2 of both agents): two runs never arrived, three arrived late
#   without fines ($T$ = 27, 36 and 32), and one sped ($T = 21$, eleven fines).
# - *Parameter-space exploration* (Plappert et al., 2018) instead of OU noise, with the search
#   ($P = 1$, quick, seeds 0–2 of both agents). Each training episode acts with a copy of the actor
#   whose weights carry Gaussian noise, scaled so that its actions differ from the actor's by
#   about 0.2 (decaying like the OU scale, to 0.05). Perturbing the weights changes the plan for a
#   whole episode rather than step by step. One run never arrived, two were late without fines
#   ($T$ = 37 and 32), and three sped ($T$ = 25, 27 and 27, with 10 to 12 fines).
#
# Why do slow cruises stay slow, when arriving one transition earlier is worth 10? The next cell
# applies the exact check of §8 to the cruise rule $a = \mathrm{clip}((c - v)/\Delta t, -1, 1)$ at
# set speeds $c$ below the limit, at $P = 1$.

# %%
CERTAIN = cr.case_params("draft", 1.0)
cruises = ["| cruise speed | T | largest one-step gain | states where a deviation gains > 1 |"]
cruises.append("|---|---|---|---|")
for speed in (0.6, 0.7, 0.8, 0.85, 0.9, 0.95, 1.0):
    rule = safe_policy(dataclasses.replace(CERTAIN, speed_limit=speed))
    rows = cr.one_step_deviations(rule, CERTAIN)
    gains = [r["gain"] for r in rows]
    cruises.append(f"| {speed:g} | {len(rows)} | {max(gains):.1f} | {sum(g > 1 for g in gains)} |")
display(Markdown("\n".join(cruises)))

# %% [markdown]
# For every set speed but one, no one-step deviation gains anything, even judged by the exact
# return law. After any single action the rule brings the speed back to its set point, so one
# faster step moves the car on by about 0.01. That is too little to save a whole transition, and
# on the Car nothing short of a whole transition changes the return. The exception, 0.7
# ($T = 33$), is a cruise whose arrival lies just past a transition boundary, where one faster
# step does save a transition. So at $P = 1$, a state-wise improvement with an exact critic would
# stop at a cruise of 0.8, 0.9 or 0.95 as readily as at the limit. What can move an agent from
# one such cruise to a faster one is the smoothness of its critic, which interpolates between
# arrival
# counts, and noise. This fits the three-times-budget runs that crept between $T$ = 27 and 26,
# and the late arrivals of the runs above. Read as in the table of this section, the Mean agent
# of seed 2 with five-step targets had a critic within 1.8 on average of the exact values along its
# $T = 29$ cruise, and no one-step deviation that gains.
#
# A safe start does not survive more exploration either. With the actor regressed onto a cruise
# at 0.98 (seeds 1 and 2), three times the budget, the search and $\kappa = 0.02$, and a floor of
# 0.1 under the decaying scale of the OU noise instead of the hold, both runs were speeding by
# episode 70 and ended at $T = 21$ with eleven fines. The floor did not slow the drift: the safe
# starts without it above were speeding by episode 70 as well.
#
# A last set of exploratory runs (quick budget, draft preset, $P = 1$ unless stated; not part of
# the grid) asked which part of the learner keeps the cruise slow once the speeding is gone.
#
# - *Shaping by progress.* A potential $\Phi(x) = -100\,(x_F - x)$, zero at the goal, adds
#   $\gamma\Phi(x') - \Phi(x)$ to every stored reward. Along an episode that ends at the goal the
#   added terms telescope to $-\Phi(x_0)$. So the law of the return from each state moves by that
#   state's constant $-\Phi(x)$, no distorted expectation ranks the actions differently, and
#   progress is paid for at once. With the recipe (seeds 0–2 of both agents) every run arrived,
#   where four of the ten grid agents at $P = 1$ never do, but five of the six sped ($T = 21$,
#   eleven fines; the sixth ended at $T = 28$ without a fine). With the search as well (twelve
#   runs, potential scales 100 and 30) all arrived, ten without a fine but late ($T$ = 26 to 40;
#   one within 26). At $P = 0.2$ the CVaR agent sped in all three seeds.
# - *Where the slow cruise comes from.* In the three of those search runs that spend more than
#   three states between $v = 0.9$ and 1, the critic rates the action that takes the car to
#   exactly $v' = 1$ 6 to 18 below the actor's own action at every such state (in CVaR$_{0.1}$
#   for the CVaR agent, in the mean for the Mean agent). From $v' = 1$ the optimal continuation
#   is never fined and arrives no later. No action on a grid of 81 is rated more than 4.2 above
#   the actor's. So the actor does follow its critic. It is the critic whose step at the limit is
#   smeared over the last few hundredths of speed below it.
# - *A wider joint feature.* With $\psi(x, a)$ of 64 units instead of 16, and the search, all ten
#   runs at $P = 1$ (seeds 0–4 of both agents) arrived without a fine, but late: $T$ = 26, 27,
#   29, 26 and 30 for the Mean agent (two meet the target) and 28, 33, 27, 38 and 31 for the CVaR
#   agent (none). Over the states between $v = 0.9$ and 1 of these runs the same gap at
#   $v' = 1$ is 1.4 to 20 (median 6.9). An update costs about 1.5 times as much. At $P = 0.2$
#   (seeds 0–2) the CVaR agent sped in all three runs with the distribution target ($T = 21$,
#   eleven fines) and in two of three with the iterated one ($T = 22$ with eleven fines, $T = 45$
#   with nine); the third never arrived. At twice the quick budget (22,000 steps, about five
#   times the time of a quick run) the same setting met the $P = 1$ target for the CVaR agent in
#   three of five seeds ($T$ = 26, 27, 26, 26 and 27) and for the Mean agent in one of three
#   ($T$ = 26, 27 and 28), all eight without a fine. At $P = 0.2$ the CVaR agent still sped at
#   that budget (seeds 0 and 1): $T = 21$ with eleven fines with the distribution target, and
#   $T = 22$ and 21 with eleven with the iterated one.
# - *Sharper inputs, more exploration.* Each of these was run with the search, two to six runs
#   apiece: velocity or state inputs scaled by ten (in the critic, or in the critic and the
#   actor), a critic learning rate of $3 \cdot 10^{-3}$, a floor of 0.2 under the OU scale, and a
#   warm-up of 20-transition episodes from uniformly drawn states. None met the target in any
#   run. The scaled inputs, the larger learning rate and the uniform warm-up left agents that
#   speed or never arrive. The OU floor gave $T$ = 29, 29 and 29 (Mean), and 24 with nine fines,
#   39 and 29 (CVaR).
#
# So at $P = 1$, once the search has removed the fines, what keeps the agents from the target at
# this budget is the critic's precision at the limit. The wider joint layer narrowed that gap,
# but not enough.
#
# The runs of this section whose settings are fields of `DDACVaRConfig` or `CarRunConfig` can be
# repeated from a terminal with `thesis-rl car`, which trains the chosen cases, agents and seeds
# with the settings changed and scores them against the targets of §6. For example
# `thesis-rl car --case draft:1 --seeds 0-4 --set search_candidates=16 critic_features=64`
# retrains the wider joint feature with the search at $P = 1$. Run that way (about 12 minutes
# for the ten runs on two cores), it gave the same arrival steps as listed above, with no fine in
# any run. Shaping, scaled inputs and the probes of the critic were one-off patches of the code,
# and the command cannot repeat them. One more run made with it: the wider joint feature with the
# search and exploring starts (a third of the training episodes from a random state), at twice the
# quick budget, `thesis-rl car --case draft:0.2 --agent CVaR --seeds 0-3 --set
# search_candidates=16 critic_features=64 --run-set random_start_prob=0.3 --steps 22000`. All four
# CVaR agents at $P = 0.2$ ended at full speed, $T = 21$ with eleven speeding transitions.

# %%
# NBVAL_CHECK_OUTPUT
print("grid:", len(GRID), "runs; records:", len(RESULTS["records"]))
for preset, points in FRONTIERS.items():
    print(preset, "frontier (T, n, mean, CVaR_0.1):")
    print("  ", [(p["T"], p["n"], round(p["mean"], 3), round(p["cvar"], 3)) for p in points])
print(
    "exact optima (preset, P, agent): T, n, mean, CVaR:",
    [(k, v["T"], v["n"], round(v["mean"], 3), round(v["cvar"], 3)) for k, v in OPTIMA.items()],
)
print("discounted CVaR_0.1 of the two optimal plans:", {k: round(v, 3) for k, v in DISC.items()})
print(
    "exact law of full throttle at P = 0.2:",
    [
        round(x, 4)
        for x in exact_stats(*return_distribution(20, 10, cr.case_params("draft", 0.2)), 0.1)
    ],
)
