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
# This chapter runs the online experiments of the thesis (draft §6.1, finished thesis §5.1) and
# sets every result beside the exact answer. The Car is small enough to be solved exactly, so a
# trained policy can be compared with the best policy there is, not only with the numbers the
# thesis reports.
#
# 1. **The results**: each case against its exact optimum and the thesis.
# 2. The task and its exact answers, including the best static CVaR over every policy.
# 3. The runs: the thesis's recipe.
# 4. Trajectories of the final policies (`car-trajectory-p0`, `car-trajectory-p1`,
#    `car-trajectory-p02`; draft Figs. 6.1–6.5).
# 5. Training in the risk case (`car-training-return`, `car-training-cvar`,
#    `car-training-speeding`; finished thesis Figs. 5.3–5.5) and the return histogram
#    (`car-return-histogram`; draft Fig. 6.6).
# 6. Inside the critic: its tail estimate at the start state (`car-critic-tail`; draft Fig. 6.7)
#    and its whole quantile function (`car-critic-quantiles`).
# 7. The agents on the exact risk–return frontier (`car-frontier`, `car-frontier-final`).
# 8. The thesis's model selection.
# 9. **Why the CVaR agent can stay risk-neutral**, in a page.
#
# Chapter 07 takes the answer of section 9 apart: the three readings of a CVaR objective, this
# project's static-CVaR agent, the critic trained alone on fixed replays, exact one-step
# deviations, and a cruise option at $P = 1$. The exploratory runs behind it are listed in
# `docs/car-runs.md`.
#
# The training loop, the evaluation and the agents live in `thesis_rl.car.loop`,
# `thesis_rl.car.evaluate` and `thesis_rl.agents`; the grid in `thesis_rl.car.grid`, the records in
# `thesis_rl.car.records`, the checks and tables in `thesis_rl.car.checks` and the figures in
# `thesis_rl.car.plots`. Finished runs are cached under `runs/` by a hash of their config, so a
# second run of this chapter only re-plots.

# %% tags=["parameters"]
import os

PROFILE = os.environ.get("THESIS_RL_PROFILE", "quick")
SEED = 0

# %%
import torch
from IPython.display import Markdown, display

from thesis_rl.car import checks, grid, plots, records
from thesis_rl.car.claims import car_claims, claims_table
from thesis_rl.car.diagnosis import (
    critic_quantile_data,
    discounted_plan_cvar,
    discounted_return_distribution,
    one_step_deviations,
    plan_landscape,
)
from thesis_rl.car.evaluate import critic_cvar_at_start
from thesis_rl.car.loop import load_agent
from thesis_rl.claims import write_claims
from thesis_rl.display import glue, glue_claim, glue_many, show_source
from thesis_rl.envs.car import full_throttle, safe_policy
from thesis_rl.envs.car_exact import exact_stats, frontier, return_distribution, static_cvar_optimum
from thesis_rl.paths import project_root
from thesis_rl.plots import save_figure, use_style

use_style()
torch.set_num_threads(1)  # the runs are single-threaded; leave the other core to the second worker

# Every budget (seeds, steps, evaluation episodes) comes from thesis_rl.budgets.
BUDGET = grid.budget(PROFILE)
GRIDS = grid.chapter_grids(PROFILE, seed=SEED)
print(BUDGET)
print(", ".join(f"{len(configs)} runs '{name}'" for name, configs in GRIDS.items()))
_ = glue_many("budget", {k.replace("_", "-"): v for k, v in vars(BUDGET).items()})

# %% [markdown]
# Every run is trained here unless it is cached, two single-threaded processes at a time. The
# thesis's grid is its four cases × two agents × seeds; beside it this project trains three
# variants that chapter 07 reads (`static`, `nested`, `cruise`), and the results file holds them
# all. Each run ends with an evaluation of its final policy on `final_eval_episodes` noise-free
# episodes ({glue:text}`budget.final-eval-episodes` at this profile; the thesis's histogram used
# 5000) and of the checkpoint the thesis's model selection kept (section 8) on as many fresh
# episodes: one record each, with the run's `objective`, `recipe` and `selection`.

# %%
RUNS = grid.train_chapter_runs(PROFILE, seed=SEED)
ALL_RUNS = [run for runs in RUNS.values() for run in runs]
GROUPS = records.group_runs(RUNS["grid"])  # (preset, P, agent) → runs of the thesis's recipe
AGENTS = {run.path.name: load_agent(run, device="cpu") for run in RUNS["grid"]}
RESULTS = records.results_from_runs(ALL_RUNS, PROFILE)
RESULTS_FILE = records.write_results(RESULTS)
print(f"{len(RESULTS['records'])} records written to {RESULTS_FILE.relative_to(project_root())}")

# %% [markdown]
# ## 1. The results
#
# One row per case and agent of the thesis: the exact optimum of the agent's own objective (the Mean
# agent maximises the mean, the CVaR agent $\mathrm{CVaR}_{0.1}$), what the thesis reports, and what
# this project's seeds do. The last column counts the seeds by outcome (arrival step $T$ and
# speeding transitions per episode), then gives the mean ± std over seeds of the evaluation mean and
# $\mathrm{CVaR}_{0.1}$ of the seeds that arrive; a seed that never arrives is counted, not
# averaged. The rows at $P = 1$ read the thesis's selected checkpoints, as the draft did (§6.1.2);
# the others read final policies. A target holds when at least four fifths of the seeds meet it; the
# thesis's CVaR agent at $P = 0.2$ is reported as measured, since the thesis's own numbers for it
# are the point in question. At profile `smoke` the runs are far too short for any of this and the
# table only shows that the code runs.

# %%
display(Markdown(checks.summary_table(RESULTS, targets=checks.THESIS_TARGETS)))

# %%
CHECKS = checks.reproduction_checks(RESULTS, preset=None, targets=checks.THESIS_TARGETS)
MET = [c["case"] for c in CHECKS if c["passed"]]
MISSED = [f"{c['case']} ({c['seeds']})" for c in CHECKS if c["passed"] is False]
RISK = dict(preset="draft", P=0.2, objective="thesis", recipe="thesis", selection="final")
CVAR_RISK = records.select(RESULTS["records"], agent="CVaR", **RISK)
MEAN_RISK = records.select(RESULTS["records"], agent="Mean", **RISK)
CLAIMS = {c.name: c for c in car_claims(RESULTS, CHECKS, PROFILE)}
for claim in CLAIMS.values():
    glue_claim(claim, digits=2 if "p" in claim.values else 1)
CLAIMS_FILE = write_claims(CLAIMS.values(), PROFILE)
glue("met", "; ".join(MET) or "none")
glue("missed", "; ".join(MISSED) or "none")
glue("cvar-risk", checks.seed_outcomes(CVAR_RISK))
glue("mean-risk", checks.seed_outcomes(MEAN_RISK))
display(Markdown(claims_table(CLAIMS.values())))

# %% [markdown]
# Targets met at this profile: {glue:text}`met`. Not met: {glue:text}`missed`. In the risk case of
# the draft's Car the final policies of the thesis's CVaR agent do this: {glue:text}`cvar-risk`;
# those of the Mean agent: {glue:text}`mean-risk`. The draft reports $\mu = 0$,
# $\mathrm{CVaR}_{0.1} = 0$ for the first.
#
# The chapter's claims about these runs are in the table above, each evaluated from the records
# (and written to `claims.json` with the profile that ran). That the thesis's CVaR agent is not
# risk-averse at $P = 0.2$, its final policy staying at full throttle in at least four fifths of the
# seeds, {glue:text}`04-cvar-not-risk-averse`
# ({glue:text}`04-cvar-not-risk-averse.passing` of {glue:text}`04-cvar-not-risk-averse.seeds`
# seeds). Compared over seeds, that the CVaR agent speeds less often than the Mean agent
# {glue:text}`04-cvar-speeds-less`: the probability that a CVaR seed speeds less than a Mean seed
# is {glue:text}`04-cvar-speeds-less.p` ({cite:t}`agarwal2021precipice`'s probability of
# improvement; 95% stratified-bootstrap interval {glue:text}`04-cvar-speeds-less.p-lo` to
# {glue:text}`04-cvar-speeds-less.p-hi`); the CVaR agent speeds
# {glue:text}`04-cvar-speeds-less.y-mean` times per episode on average over seeds (interval
# {glue:text}`04-cvar-speeds-less.y-mean-lo` to {glue:text}`04-cvar-speeds-less.y-mean-hi`), the
# Mean agent {glue:text}`04-cvar-speeds-less.x-mean`. That its
# $\mathrm{CVaR}_{0.1}$ is the higher {glue:text}`04-cvar-higher-tail` (probability of improvement
# {glue:text}`04-cvar-higher-tail.p`, interval {glue:text}`04-cvar-higher-tail.p-lo` to
# {glue:text}`04-cvar-higher-tail.p-hi`; interquartile means {glue:text}`04-cvar-higher-tail.x-iqm`
# against {glue:text}`04-cvar-higher-tail.y-iqm`). A comparison whose interval contains one half is
# not resolved by these seeds. Section 9 explains why the two agents can end alike.
#
# The checks with the counts behind them ("also" counts the seeds that reach the exact optimum):

# %%
display(Markdown(checks.checks_table(CHECKS)))

# %% [markdown]
# ## 2. The task and its exact answers
#
# The car starts at rest at $x_0 = 0$ and must reach $x_F$ (2 m on the draft's Car, $x_F = 2.5$ m on
# the finished thesis's). Its action is an acceleration $a \in [-1, 1]$, with $v' = v + a\,t_d$ and
# $x' = x + v\,t_d + \tfrac12 a\,t_d^2$, $t_d = 0.1$. Each transition pays $R_{ts} = -10$,
# arriving pays $R_F$ (+270 or +370) and ends the episode, and a transition whose new speed
# exceeds 1 is fined $R_v$ (−20 or −25) with probability $P$.
#
# The fine never moves the car. A deterministic policy therefore drives one trajectory, arriving
# after $T$ transitions of which $n$ are too fast, and its return is
#
# $$G = R_F\,\mathbb{1}[\text{arrived}] + R_{ts}\,T + R_v\,K,
#   \qquad K \sim \mathrm{Binomial}(n, P).$$
#
# Its mean and its $\mathrm{CVaR}_\alpha = \frac1\alpha\int_0^\alpha F_G^{-1}(u)\,du$
# (draft eq. 6.1) follow exactly from these $n + 1$ atoms:

# %%
show_source(return_distribution)

# %% [markdown]
# Which $(T, n)$ can a policy reach? Arriving sooner needs more speed: for every arrival time $T$
# there is a smallest number $n_{\min}(T)$ of speeding transitions, and a dynamic programme over
# "accelerate, cruise, accelerate" plans finds it. The pairs $(T, n_{\min}(T))$ form the
# **frontier**: each is best for some trade-off between arriving early and avoiding fines, and
# the best mean and the best CVaR both lie on it. At $P = 0.2$ on the draft's Car, full throttle
# ($T = 20$, $n = 10$) has the best mean, 30, and a $\mathrm{CVaR}_{0.1}$ of −18; accelerating to
# $v = 1$ and cruising ($T = 25$, $n = 0$) gives up 10 of mean for a sure 20.

# %%
show_source(frontier)

# %%
FRONTIERS = {
    preset: frontier(grid.case_params(preset, 0.2), grid.ALPHA) for preset in ("draft", "final")
}
for preset, points in FRONTIERS.items():
    display(Markdown(f"**{preset} preset, P = 0.2**\n\n" + checks.frontier_table(points)))

# %% [markdown]
# The exact optimum of each case and agent (the open-loop plan that maximises the agent's own
# objective). The draft gives 60 for $P = 0$ and counts 21 transitions; with the floating-point
# tolerance of `thesis_rl.envs.car`, full throttle lands on the goal after exactly 20 and
# returns 70.

# %%
display(Markdown(checks.optima_table()))
OPTIMA = {
    (preset, prob, agent): checks.exact_optimum(preset, prob, agent)
    for preset, prob in grid.CASES
    for agent in ("Mean", "CVaR")
}

# %% [markdown]
# **The static CVaR over all policies.** The plans above are open-loop: a deterministic Markov
# policy drives one trajectory whatever the fines. A policy may instead react to the fines it has
# drawn, say speed until the first fine and then cruise; its return is no longer binomial, and the
# best such policy might beat every plan. {cite:t}`bauerle2011avar` reduce the static CVaR to
# ordinary MDPs through the Rockafellar–Uryasev form (thesis eq. 2.3)
#
# $$\mathrm{CVaR}_\alpha(G) = \max_b \Big\{ b - \frac1\alpha\,
#   \min_\pi \mathbb{E}\big[(b - G)^+\big] \Big\},$$
#
# in which, for a fixed threshold $b$, the inner minimum is an MDP on the state augmented with the
# reward collected so far. `static_cvar_optimum` solves that MDP exactly by dynamic programming
# over (position, velocity, shortfall level) for every threshold on the lattice of arriving
# returns:

# %%
show_source(static_cvar_optimum)

# %%
STATIC_OPT = {
    preset: static_cvar_optimum(grid.case_params(preset, 0.2), grid.ALPHA)
    for preset in ("draft", "final")
}
for preset, opt in STATIC_OPT.items():
    display(Markdown(
        f"**{preset} preset, P = 0.2**: static CVaR$_{{0.1}}$ optimum over history-dependent "
        f"policies {opt['cvar']:.2f} at b = {opt['threshold']:.0f}; the best open-loop plan "
        f"{opt['open_loop']:.2f}.\n\n" + checks.static_optimum_table(opt)
    ))  # fmt: skip

# %% [markdown]
# On both Cars the best policy of all is the safe plan, at 20 and 70: reacting to fines does not
# pay. A return above the safe one needs an earlier arrival, and on the draft's Car any arrival
# before $T = 25$ takes at least five speeding transitions. The first of them comes before any
# fine can have fallen, so it is fined in a fifth of the episodes, more than the tenth that
# $\mathrm{CVaR}_{0.1}$ averages, and what the worst tenth then loses outweighs the earlier
# arrival; reacting to a fine only changes what comes after it. The dynamic programme is the
# proof (a finer action grid gives the same optimum; see the tests). So the thesis's question has
# a clean answer on the Car: a risk-averse agent should accelerate to the limit and cruise.

# %% [markdown]
# ## 3. The runs
#
# Every run of the thesis's grid is DDACVaR (an IQN critic with a deterministic actor that ascends
# the critic's sampled CVaR; chapter 03) with the same settings,
# `thesis_rl.car.grid.CAR_AGENT_CONFIG`, printed below; only the actor's level differs:
# $\tau_k \sim U[0, 1]$ for the Mean agent and $\tau_k \sim U[0, \alpha]$, $\alpha = 0.1$, for the CVaR agent.
# The one departure from the thesis is a reward scale (`reward_scale` = 0.01) inside the critic
# (returns span about −4000 to +70, and an IQN output moves by about the learning rate per step).
# Every run also keeps the checkpoint that the thesis's model selection picks (section 8), which
# changes nothing in training.

# %%
print(GRIDS["grid"][0].agent_config)
print({k: v for k, v in vars(GRIDS["grid"][0]).items() if k != "agent_config"})

# %% [markdown]
# ## 4. Trajectories of the final policies
#
# Each figure shows, against the step, the position (top), the velocity (middle) and the action
# (bottom) of the final policy, rolled out noise-free from the start: the mean over seeds and a
# band of ±1 std. A seed drops out of the average once its car has arrived, so the band narrows or
# ends where seeds arrive at different times. Dashed black lines are the exact optima, dotted grey
# ones the goal and the speed limit.
#
# **P = 0: no fine.** Both objectives agree on full throttle ($a = 1$ throughout), arriving after
# 20 transitions with a return of 70; the thesis reports the same behaviour for both agents (draft
# Fig. 6.1).

# %%
fig = plots.case_trajectory_figure(GROUPS, AGENTS, "draft", 0.0)
_ = save_figure(fig, "car-trajectory-p0", profile=PROFILE)

# %% [markdown]
# **P = 1: a certain fine.** Every fast transition now costs 20 for sure, more than the 10 a
# transition of waiting costs, so both objectives prefer to accelerate for 10 steps to $v = 1$ and
# cruise: 25 transitions, return 20 (draft Figs. 6.2–6.3). The velocity panel shows whether the
# agents level off at the limit, the action panel whether they switch from $a = 1$ to $a = 0$ at
# step 10.

# %%
fig = plots.case_trajectory_figure(GROUPS, AGENTS, "draft", 1.0)
_ = save_figure(fig, "car-trajectory-p1", profile=PROFILE)

# %% [markdown]
# **P = 0.2: the risk case.** A fine of 20 with probability $P = 0.2$ costs 4 on average, less than
# the 10 a transition costs, so the mean-optimal plan is full throttle (mean 30). But its ten fast
# transitions make the worst tenth of its episodes bad ($\mathrm{CVaR}_{0.1} = -18$), while cruising
# at the limit returns a sure 20. The two dashed lines are these plans: the Mean agent should follow
# the first and the CVaR agent the second, with a velocity that stops at 1 (draft Figs. 6.4–6.5;
# finished thesis Fig. 5.6).

# %%
fig = plots.case_trajectory_figure(GROUPS, AGENTS, "draft", 0.2)
_ = save_figure(fig, "car-trajectory-p02", profile=PROFILE)

# %% [markdown]
# ## 5. Training in the risk case
#
# Every `eval_every` episodes the current actor is rolled out noise-free for `eval_episodes`
# episodes (thesis: every 10 episodes, 500 episodes). The three figures follow the mean return,
# the $\mathrm{CVaR}_{0.1}$ of the returns and the speeding transitions per episode of these
# evaluations against environment steps: each seed is held at its last evaluation on a common step
# grid, the line is the mean over seeds and the band ±1 std. The dashed lines are the two exact
# optima, where the Mean agent's curve should end and where the CVaR agent's should. The first
# `warmup_steps` steps act at random and learn nothing.

# %%
CURVE = dict(total_steps=BUDGET.total_steps, warmup_steps=BUDGET.warmup_steps)
fig = plots.risk_training_figure(GROUPS, "eval_mean", **CURVE)
_ = save_figure(fig, "car-training-return", profile=PROFILE)

# %%
fig = plots.risk_training_figure(GROUPS, "eval_cvar", **CURVE)
_ = save_figure(fig, "car-training-cvar", profile=PROFILE)

# %%
fig = plots.risk_training_figure(GROUPS, "eval_speeding", **CURVE)
_ = save_figure(fig, "car-training-speeding", profile=PROFILE)

# %% [markdown]
# **The return histogram** (draft Fig. 6.6, finished thesis Fig. 5.7). Each run's final policy is
# rolled out on `final_eval_episodes` episodes and the returns of an agent's seeds are pooled.
# Returns lie on a lattice (multiples of 10 on the draft's Car): a policy that speeds $n$ times
# spreads its returns over the binomial atoms $R_F - 10T - 20k$, $k = 0..n$, while one that never
# speeds puts them all on one value. The solid line of each agent is its mean, the dashed one its
# $\mathrm{CVaR}_{0.1}$. The draft reports $\mu = 20.11$, $\mathrm{CVaR}_{0.1} = -27.12$ for α = 1
# and $\mu = 0$, $\mathrm{CVaR}_{0.1} = 0$ for α = 0.1.

# %%
fig = plots.case_histogram_figure(GROUPS, AGENTS, "draft", 0.2)
_ = save_figure(fig, "car-return-histogram", profile=PROFILE)

# %% [markdown]
# ## 6. Inside the critic
#
# The actor sees the world only through the critic. The draft's Fig. 6.7 follows the critic's
# tail mean at the start state during training,
#
# $$\mathrm{CVaR}_\alpha\big(Z(x_0, \mu(x_0))\big)
#   = \frac1\alpha\int_0^\alpha Z(x_0, \mu(x_0); \tau)\,d\tau,
#   \tag{6.1}$$
#
# which the draft estimated with random $\tau \sim U[0, \alpha]$ and which this project computes
# with the midpoint rule on a fixed grid of levels, so the logged curve has no sampling noise:

# %%
show_source(critic_cvar_at_start)

# %% [markdown]
# The critic learns the **discounted** return $\sum_t \gamma^t r_t$ with $\gamma = 0.99$, not the
# plain sum the evaluations report; over 20 to 25 transitions the difference matters (the goal
# reward of 270 is worth about 223 after 20 steps). For a deterministic policy the discounted law
# is exact too: the trajectory fixes when each fine can fall, and a fast transition $t$ adds
# $\gamma^t R_v$ with probability $P$.

# %%
show_source(discounted_return_distribution)

# %% [markdown]
# The figure shows the critic's own $\mathrm{CVaR}_{0.1}$ at $x_0$ during training for both agents
# (the Mean agent's critic read at the same level, although its actor does not use it). The
# dashed lines are what an exact critic reports for the two optimal plans: the discounted
# $\mathrm{CVaR}_{0.1}$ of full throttle and of the cruise. The draft observed that the estimate
# "converges" while the actor does not follow it.

# %%
fig = plots.risk_training_figure(GROUPS, "critic_cvar", **CURVE)
_ = save_figure(fig, "car-critic-tail", profile=PROFILE)

# %% [markdown]
# **The critic's whole quantile function.** At the end of training the critic's
# $Z(x_0, \mu(x_0); \tau)$ is read at 200 midpoint levels and set against the exact quantile
# function of the discounted return of the final policy. Their distance is the Wasserstein-1
# distance of chapter 02, $W_1 = \int_0^1 |Z(x_0, \mu(x_0); \tau) - F^{-1}(\tau)|\,d\tau$ (thesis
# eq. 4.8). A critic that has learned its own policy's law lies on the dashed staircase; a gap in
# the lower tail is a gap in exactly the part the CVaR actor optimises. The figure shows the first
# seed, the corner the W1 of every seed.

# %%
show_source(critic_quantile_data)

# %%
QUANTILES = {
    agent: [
        critic_quantile_data(AGENTS[run.path.name], records.run_params(run))
        for run in GROUPS[("draft", 0.2, agent)]
    ]
    for agent in ("Mean", "CVaR")
}
W1 = {agent: [d["w1"] for d in datas] for agent, datas in QUANTILES.items()}
print("W1 per seed:", {agent: [round(w, 1) for w in ws] for agent, ws in W1.items()})

# %%
fig = plots.plot_critic_quantiles(QUANTILES)
_ = save_figure(fig, "car-critic-quantiles", profile=PROFILE)

# %% [markdown]
# ## 7. The agents on the frontier
#
# The frontier of section 2 in the (mean, CVaR) plane, with each final policy placed by its exact
# mean and $\mathrm{CVaR}_{0.1}$ (from its return law; the 5000-episode estimates of section 1
# scatter around these by sampling error) and the thesis's reported points as stars. Seeds that
# found the same policy share a marker labelled with their count, agents that found the same
# policy are set a little apart, and the frontier's labels are $(T, n)$. A Mean agent that found
# the mean-optimal plan sits on the rightmost point, a CVaR agent that found the CVaR-optimal plan
# on the topmost. The figure also shows this project's two other CVaR objectives (chapter 07) and,
# dotted, the static optimum over all policies. A policy that never arrives (return about −4000)
# is drawn hollow in the lower-left corner.

# %%
fig = plots.frontier_figure(
    RESULTS, "draft", STATIC_OPT["draft"]["cvar"], "Draft Car, P = 0.2: the frontier"
)
_ = save_figure(fig, "car-frontier", profile=PROFILE)

# %% [markdown]
# **The finished thesis's Car.** The finished thesis moved the goal to $x_F = 2.5$ m, raised the
# goal reward to +370 and the fine to −25, and reported the risk case over 500 evaluation episodes:
# the Mean agent at $\mu = 78.1$, $\mathrm{CVaR}_{0.1} = 12$, the CVaR agent at $\mu = 60$,
# $\mathrm{CVaR}_{0.1} = 60$. On this Car the mean-optimal plan has $\mu = 80$ and
# $\mathrm{CVaR}_{0.1} = 15.9$ ($T = 23$, $n = 12$) and the CVaR-optimal one a sure 70 ($T = 30$,
# $n = 0$), also the static optimum over all policies. The same grid on this preset:

# %%
fig = plots.frontier_figure(
    RESULTS, "final", STATIC_OPT["final"]["cvar"], "Finished thesis's Car, P = 0.2"
)
_ = save_figure(fig, "car-frontier-final", profile=PROFILE)

# %%
display(Markdown(checks.results_table(RESULTS, cases=[("final", 0.2)])))

# %% [markdown]
# ## 8. The thesis's model selection
#
# The thesis did not report final policies (draft §6.1.2–6.1.3). At $P = 1$ it kept the
# checkpoint with the best evaluation return, with early stopping after 100 episodes without
# improvement; at $P = 0.2$, the checkpoint with the best evaluation CVaR over a window of 10
# evaluations. Every run here keeps that checkpoint as well (`CarRunConfig.select_metric`,
# `select_window`, `select_patience`; the selection looks only as far as early stopping would
# have let training run, while training goes on to the end) and re-evaluates it at the end on
# 5000 fresh episodes, seeded apart from the evaluations that chose it.

# %%
show_source(grid.thesis_selection)

# %% [markdown]
# The two selections side by side (mean over seeds), for every group of runs:

# %%
display(Markdown(checks.selection_table(RESULTS)))
PICKED = records.select(RESULTS["records"], preset="draft", P=0.2, agent="CVaR",
                        objective="thesis", recipe="thesis", selection="best")  # fmt: skip
glue("picked-n", len(PICKED))
glue("picked", checks.seed_outcomes(PICKED))

# %% [markdown]
# In the risk case the thesis's CVaR agent's selected checkpoints (the {glue:text}`picked-n` runs
# whose training filled a window of ten evaluations) do this: {glue:text}`picked`. That the
# selection keeps a cautious checkpoint (no speeding, $\mathrm{CVaR}_{0.1}$ of at least 10, as the
# thesis reports) in at least four fifths of them {glue:text}`04-selection-cautious`. Where a run
# passed through a better policy than it ended with, the selection finds it and the fresh evaluation
# shows whether it holds; where the final policy is the best the run produced, the two columns
# agree.

# %% [markdown]
# ## 9. Why the CVaR agent can stay risk-neutral
#
# The exact answer is not in doubt: on the draft's Car at $P = 0.2$ a CVaR$_{0.1}$ agent should
# accelerate to the limit and cruise, and no policy, however it reacts to the fines, does better
# (section 2). That the thesis's CVaR agent nevertheless stays at full throttle like the Mean agent
# {glue:text}`04-cvar-not-risk-averse` (section 1). The figures show what the two
# agents do three ways: `car-trajectory-p02` whether their velocities run past the limit,
# `car-return-histogram` whether they spread their returns over the same binomial atoms, and
# `car-frontier` where on the frontier they sit. Four observations, three of them exact, explain
# why a CVaR agent can stay at full throttle.

# %%
RISK_CASE = grid.case_params("draft", 0.2)
GAINS = {
    name: max(r["gain"] for r in one_step_deviations(fn, RISK_CASE))
    for name, fn in (("throttle", full_throttle), ("cruise", safe_policy(RISK_CASE)))
}
LANDSCAPE = {r["T"]: r["cvar"][0.1] for r in plan_landscape(RISK_CASE, levels=(0.1,))}
CERTAIN = records.select(RESULTS["records"], preset="draft", P=1.0, objective="thesis",
                         recipe="thesis", selection="best")  # fmt: skip
_ = glue_many("gain", GAINS, digits=3)
_ = glue_many("landscape", {str(t): c for t, c in LANDSCAPE.items()})
glue("landscape-between", ", ".join(f"{LANDSCAPE[t]:.1f}" for t in range(21, 25)).replace("-", "−"))
glue("w1-cvar", ", ".join(f"{w:.1f}" for w in W1["CVaR"]).replace("-", "−"))
glue("certain", checks.seed_outcomes(CERTAIN))
print("largest one-step gains:", GAINS)
print("CVaR_0.1 of the best plan per arrival step:", LANDSCAPE)

# %% [markdown]
# **The actor improves a different objective, and full throttle is a resting point of it.**
# DDACVaR's actor raises, at every replayed state, the CVaR of "this action now, then the current
# policy" (thesis eq. 3.12). CVaR is not time-consistent: what is best from $x_0$ need not be best
# from the states on the way, and an improvement that works one state at a time can stop short of
# the plan that is best from the start. Along full throttle, once the later steps speed anyway,
# slowing down for one step costs a transition and removes little of the risk; with an exact
# critic the largest gain of any single-step change is {glue:text}`gain.throttle` along full
# throttle and {glue:text}`gain.cruise` along the cruise. Both plans are resting points, and an
# actor stays at the one it reaches first.
#
# **Full throttle is reached first, and the road away from it runs downhill.** Full throttle is the
# fastest way to the goal, so it is the first arriving behaviour an exploring learner finds. Even
# judged by the CVaR of the whole return, the plans between it and the cruise are worse than both
# ends: the best plan arriving at $T = 20$ has $\mathrm{CVaR}_{0.1}$ {glue:text}`landscape.20`,
# those arriving at $T = 21$–$24$ {glue:text}`landscape-between`, and only the plan without any
# fast transition jumps up, to {glue:text}`landscape.25` at $T = 25$. Each fast transition given up
# removes only part of a fine from the worst tenth of the episodes but always costs a transition,
# so small changes of plan never pay until the last one.
#
# **The critic need not see the tail it is meant to expose.** The actor reads the fines through the
# critic's lowest quantiles. In `car-critic-quantiles` the CVaR agent's critic at the start state
# lies at a Wasserstein-1 distance of {glue:text}`w1-cvar` (seed by seed) from the exact law of its
# own policy, and `car-critic-tail` shows whether its tail estimate settles without the actor
# following it, as the draft saw (§6.1.3). Chapter 07 trains the critic alone on fixed replays and
# asks whether, through bootstrapping, it holds a fine in its lowest tenth at all.
#
# **The same trap can occur without any risk.** At $P = 1$ the fine is certain, the return is
# deterministic and every objective agrees on the cruise; the selected checkpoints of the thesis's
# recipe (both agents) do this: {glue:text}`certain`. That they cruise in at least four fifths of
# the seeds {glue:text}`04-target-draft-p1-mean-selected` for the Mean agent and
# {glue:text}`04-target-draft-p1-cvar-selected` for the CVaR agent. Where they do not, the failure
# is not only about the risk measure: a deterministic-gradient learner can lock into the first
# policy that reaches the goal, and its saturated tanh output barely moves once the critic prefers
# smaller actions near the limit.

# %% [markdown]
# So where the thesis's CVaR agent stays risk-neutral, it is not because CVaR$_{0.1}$ favours
# speeding (it does not, exactly), but because its learner cannot get from the plan it finds first
# to the plan its objective prefers: no single-state step improves its objective, no small change of
# plan improves the whole return's CVaR (both exact), and its critic's lower tail, where the fines
# live, has to be right for the actor to see them. Chapter 07 shows each of these in detail, tries
# the two other readings of a CVaR objective (the iterated target and this project's static-CVaR
# agent), and asks what a critic would need to learn.

# %%
# NBVAL_CHECK_OUTPUT
print("runs:", len(ALL_RUNS), "; records:", len(RESULTS["records"]))
for preset, points in FRONTIERS.items():
    print(preset, "frontier (T, n, mean, CVaR_0.1):")
    print("  ", [(p["T"], p["n"], round(p["mean"], 3), round(p["cvar"], 3)) for p in points])
print(
    "exact optima (preset, P, agent): T, n, mean, CVaR:",
    [(k, v["T"], v["n"], round(v["mean"], 3), round(v["cvar"], 3)) for k, v in OPTIMA.items()],
)
print("static optimum over all policies:", {k: round(v["cvar"], 3) for k, v in STATIC_OPT.items()})
print(
    "discounted CVaR_0.1 of the two optimal plans:",
    [
        round(discounted_plan_cvar(OPTIMA[("draft", 0.2, a)]["actions"], RISK_CASE, 0.99), 3)
        for a in ("Mean", "CVaR")
    ],
)
print("largest one-step gains:", {k: round(v, 6) + 0.0 for k, v in GAINS.items()})
print("CVaR_0.1 of the best plan per arrival:", {t: round(c, 3) for t, c in LANDSCAPE.items()})
print(
    "exact law of full throttle at P = 0.2:",
    [round(x, 4) for x in exact_stats(*return_distribution(20, 10, RISK_CASE), 0.1)],
)
