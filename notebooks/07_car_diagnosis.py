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
# # Diagnosis: why the CVaR agent can stay risk-neutral on the Car
#
# Chapter 04 asks whether the thesis's CVaR agent drives like the Mean agent in the Car's risk case
# (its claim `04-cvar-not-risk-averse`) and gives the short answer to why it can, in a page. This
# chapter is this project's own work beyond the thesis: it takes that answer apart on the same runs,
# with every claim checked against an exact computation wherever the Car allows one.
#
# 1. Time consistency: three readings of "maximise the CVaR of the return", and what each makes of
#    full throttle and of the cruise.
# 2. The other two readings trained: the iterated-CVaR target and this project's static-CVaR
#    agent.
# 3. Resting points: exact one-step deviations along a policy, and the landscape of whole plans.
# 4. The critic alone, on fixed replays where the answer is known
#    (`car-critic-evaluation`, `car-critic-cliff`).
# 5. Critic or actor? The trained agents' critics against exact one-step deviations.
# 6. The cruise option at $P = 1$, where the fine is certain and risk plays no part.
# 7. What a fix would need.
#
# The runs are those of chapter 04 (the thesis's grid and this project's `static`, `nested` and
# `cruise` runs), fetched from the run cache; run this chapter after chapter 04, or it trains them
# itself. The exact checks live in `thesis_rl.car.diagnosis`, the critic studies in
# `thesis_rl.car.critic_study`, the chapter's claims in `thesis_rl.car.claims`. The exploratory runs
# that led here are listed in `docs/car-runs.md`, each marked with the command that reruns it or as
# a one-off; the chapter's conclusions rest only on its own runs and exact checks.

# %% tags=["parameters"]
import os

PROFILE = os.environ.get("THESIS_RL_PROFILE", "quick")
SEED = 0

# %%

import torch
from IPython.display import Markdown, display

from thesis_rl.agents import static
from thesis_rl.car import checks, critic_study, diagnosis, grid, plots, records
from thesis_rl.car.claims import claims_table, critic_study_claims, diagnosis_claims
from thesis_rl.car.loop import load_agent
from thesis_rl.claims import write_claims
from thesis_rl.display import glue, glue_claim, show_source
from thesis_rl.envs.car import full_throttle, safe_policy
from thesis_rl.plots import save_figure, use_style

use_style()
torch.set_num_threads(1)

RUNS = grid.train_chapter_runs(PROFILE, seed=SEED)  # cached by chapter 04
RESULTS = records.results_from_runs([run for runs in RUNS.values() for run in runs], PROFILE)
GROUPS = records.group_runs(RUNS["grid"])
GAMMA = grid.CAR_AGENT_CONFIG.gamma
RISK_CASE = grid.case_params("draft", 0.2)
CERTAIN = grid.case_params("draft", 1.0)
print(", ".join(f"{len(runs)} runs '{name}'" for name, runs in RUNS.items()))

# %% [markdown]
# ## 1. Time consistency: three CVaR objectives
#
# On a sequential task "maximise the CVaR of the return" has three readings, and the thesis's
# agent implements one of them.
#
# - **The thesis's actor** ascends, at every replayed state, the $\mathrm{CVaR}_\alpha$ of "this
#   action now, then the current policy" (thesis eq. 3.12). CVaR is not time-consistent: the plan
#   that is best from $x_0$ need not be best from the states it passes through, so a policy can be
#   a best response to itself at every state it visits without being best from the start.
# - **The iterated target** (`target="nested"`, in `thesis_rl.agents.options`) makes the objective
#   time-consistent by definition, $V(x) = \mathrm{CVaR}_\alpha[r + \gamma V(x')]$
#   ({cite:t}`ruszczynski2010risk`): the critic's target takes the CVaR of the next state's law before adding the reward. It
#   is a different and more cautious objective. With $\alpha = 0.1 < P = 0.2$ the CVaR of a single
#   fine is the whole fine, so it values every plan as if each fast transition were fined for sure,
#   and its best plan is the one that is best at $P = 1$: the cruise.
# - **The static agent** (`StaticCVaRConfig` in `thesis_rl.agents.static`, this project, after
#   {cite:t}`bauerle2011avar`; {cite:t}`lim2022risk`) optimises the CVaR of the whole return from $x_0$, the
#   quantity the thesis reports. Actor and critic see the state augmented with the remaining
#   threshold $c$, which starts at $b$ and becomes $c' = (c - r)/\gamma$ after each reward. The
#   critic learns the return-to-go law of the augmented state, and the actor minimises the expected
#   shortfall of that law below $c$, read from the critic's quantiles. Since $c$ moves
#   deterministically, a stored transition is a transition of the augmented state for every $c$, so
#   each replayed transition gets a fresh threshold drawn from a range (`threshold_low`,
#   `threshold_high`). Before each evaluation $b$ is set to the critic's $\mathrm{VaR}_\alpha$ at
#   the start state, the outer step of Bäuerle and Ott's alternating maximisation.

# %%
show_source(static.shortfall_actor_loss, static.StaticCVaR.update)

# %% [markdown]
# What the two plans that matter are worth under each reading (draft Car, $P = 0.2$): the static
# $\mathrm{CVaR}_{0.1}$ of the plain return, the iterated $\mathrm{CVaR}_{0.1}$ of the discounted
# return, and the largest gain of a one-step deviation along each plan under the state-wise
# reading, all exact.

# %%
READINGS = diagnosis.objective_readings(RISK_CASE, GAMMA)
display(Markdown(diagnosis.objective_readings_table(READINGS, GAMMA)))

# %% [markdown]
# Every reading ranks the cruise first, yet under the state-wise reading both plans are resting
# points: no single action along either improves it. The iterated and the static objectives have
# no second resting point in exact arithmetic (the first is time-consistent by construction, the
# second is an ordinary MDP for each $b$). What decides them in training is how much a learned
# critic must resolve. For the static agent that is the margin between the two plans in the
# shortfall $\mathbb{E}[(b - G)^+]$ its actor minimises:

# %%
MARGINS = diagnosis.shortfall_margins(RISK_CASE, GAMMA, (-40.0, -30.0, -20.0, -10.0, 0.0, 20.0))
display(Markdown(diagnosis.shortfall_table(MARGINS)))
SAFE_VALUE = float(
    diagnosis.discounted_return_distribution(safe_policy(RISK_CASE), RISK_CASE, GAMMA)[0][0]
)
AT_BEST = min(MARGINS, key=lambda m: abs(m["b"] - SAFE_VALUE))
glue("safe-value", SAFE_VALUE, digits=2)
glue("margin", AT_BEST["margin"], digits=2)
glue("margin-b", AT_BEST["b"], digits=0)
glue("margin-scaled", AT_BEST["margin"] * grid.CAR_AGENT_CONFIG.reward_scale, digits=3)

# %% [markdown]
# The cruise's discounted return, {glue:text}`safe-value`, is the best threshold. The cruise has the
# smaller shortfall only for thresholds up to about that value, and there by little:
# {glue:text}`margin` units of return per episode at $b$ = {glue:text}`margin-b`
# ({glue:text}`margin-scaled` in the critic's scaled units). Above it full throttle has the smaller
# shortfall; far below it both are near zero. A static agent has to get the lower part of a
# speeding plan's law right to within a few units at every state of the cruise (all exact).

# %% [markdown]
# ## 2. The other two readings, trained
#
# The iterated target on the draft's risk case and the static agent on the risk cases of both
# Cars, with the grid's budget and every other setting of the recipe. The targets, then the runs
# one by one (the static agent's last threshold $b$ in the last column):

# %%
OBJECTIVE_TARGETS = tuple(t for t in checks.PROJECT_TARGETS if t.objective != "thesis")
display(Markdown(checks.summary_table(RESULTS, targets=OBJECTIVE_TARGETS)))
display(
    Markdown(diagnosis.objective_runs_table({"nested": RUNS["nested"], "static": RUNS["static"]}))
)

# %%
NESTED = records.select(RESULTS["records"], objective="nested", selection="final")
STATIC = records.select(RESULTS["records"], objective="static", selection="final")
B_FINAL = diagnosis.final_thresholds(RUNS["static"])
CHECKS = checks.reproduction_checks(RESULTS, preset=None, targets=checks.PROJECT_TARGETS)
CLAIMS = {c.name: c for c in diagnosis_claims(RESULTS, CHECKS, B_FINAL, SAFE_VALUE, PROFILE)}
glue("nested", checks.seed_outcomes(NESTED))
glue("static", checks.seed_outcomes(STATIC))
glue("thresholds", ", ".join(f"{b:.1f}" for b in B_FINAL).replace("-", "−") or "none")
glue("threshold-low", RUNS["static"][0].config["agent_config"]["threshold_low"])
for claim in CLAIMS.values():
    glue_claim(claim, digits=2 if "p" in claim.values else 1)
display(Markdown(claims_table(CLAIMS.values())))

# %% [markdown]
# The iterated target ends as {glue:text}`nested`. The static agent ends as {glue:text}`static`
# (both presets). Its final thresholds are {glue:text}`thresholds`, against the best threshold
# {glue:text}`safe-value` (the range of relabelled thresholds ends at {glue:text}`threshold-low`).
# That every static agent's last threshold lies below the best one
# {glue:text}`07-static-threshold-low`; that neither the iterated target nor the
# static agent reaches a cautious policy in any seed {glue:text}`07-no-objective-escapes`.

# %% [markdown]
# How to read this. The iterated target's exact optimum is the cruise, but it values every fine
# as certain, so it learns as the recipe does at $P = 1$ (section 6), where a learner that meets
# the fines before the goal can drive backwards, the one direction that is never fined
# (section 5); and to prefer the cruise it must see each fine in the lowest tenth of a
# bootstrapped law, which section 4 tests. The static agent reads its threshold from the critic's
# $\mathrm{VaR}_{0.1}$ at $x_0$; where the critic's law there lies below the true one (chapter 04,
# `car-critic-quantiles`), so does $b$, and at a threshold far below every plan's return the
# shortfall of any plan is about zero, so nothing pulls the actor off full throttle. With $b$ held
# at the best threshold the actor would face the margin of the table above, a few units of return.
# One exploratory run tried that (seed 0, `thesis-rl car --objective static --seeds 0 --set
# threshold_update=False threshold_init=-10.05`, listed in `docs/car-runs.md`); one seed is a
# pointer, not a claim of this chapter.

# %% [markdown]
# ## 3. Resting points
#
# On the Car everything an exact critic would say about a deterministic policy can be computed.
# At each state $(x_t, v_t)$ a policy visits, the exact $\mathrm{CVaR}_{0.1}$ of the discounted
# return-to-go of "action $a$ now, then the policy" is compared for 21 actions $a$ and for the
# policy's own action: the quantity the DDACVaR actor ascends, had it an exact critic. A positive
# gain means a one-step deviation improves it at that state.

# %%
show_source(diagnosis.one_step_deviations)

# %%
RESTING = diagnosis.resting_points({
    "full throttle, P = 0.2": (full_throttle, RISK_CASE),
    "the cruise, P = 0.2": (safe_policy(RISK_CASE), RISK_CASE),
    "full throttle, P = 1": (full_throttle, CERTAIN),
})  # fmt: skip
display(Markdown(diagnosis.resting_points_table(RESTING)))

# %% [markdown]
# Along both plans at $P = 0.2$ no single-step change gains: once the later steps speed anyway,
# braking for one step costs a transition and removes little of the risk, and along the cruise
# there is nothing to remove. At $P = 1$ full throttle is a resting point as well, although every
# fine is certain: braking for one step only postpones the crossing of the limit, since the policy
# throttles again on the next step. A state-wise improvement cannot leave full throttle in either
# case, which is why the same trap appears without any risk (section 6).
#
# **The landscape of whole plans.** Does a learner that judged whole plans do better, one small
# change of plan at a time? For each arrival step $T$, the plan with the fewest fast transitions
# and the exact mean and CVaR of its return at four levels:

# %%
LANDSCAPE = diagnosis.plan_landscape(RISK_CASE)
display(Markdown(diagnosis.landscape_table(LANDSCAPE)))
CV = {r["T"]: r["cvar"][0.1] for r in LANDSCAPE}
glue("cv-throttle", CV[20])
glue("cv-between", "; ".join(f"{CV[t]:.1f} at T = {t}" for t in range(21, 25)).replace("-", "−"))
glue("cv-cruise", CV[25])

# %% [markdown]
# From full throttle ($T = 20$, $\mathrm{CVaR}_{0.1}$ {glue:text}`cv-throttle`) every plan that
# arrives a little later with a little less speeding has a lower $\mathrm{CVaR}_{0.1}$
# ({glue:text}`cv-between`); only the plan without speeding jumps up, to {glue:text}`cv-cruise` at
# $T = 25$ (all exact).

# %% [markdown]
# Written as $270 - 10T - 20\,\mathbb{E}[K \mid \text{tail}]$, with $K$ the number of fines, the
# reason shows: each fast transition given up removes only part of a fine from the worst tenth of
# the episodes, while the extra transition always costs 10, and the tail empties only when the last
# fast transition goes. The dip is there at every level of the table, from $\alpha = 0.2$ down to
# $\alpha = 0.01$ (exact). Full throttle is a local optimum among plans as well as a resting point
# of the state-wise actor. At $P = 1$ each fast transition given up saves a whole fine and the same
# list rises steadily to the cruise. (The static agent is not bound to small changes of plan, since
# for a fixed threshold it solves an ordinary MDP; what it needs instead is the margin of
# section 1.)

# %% [markdown]
# ## 4. The critic alone
#
# To separate the critic from the actor and from exploration, the critic half of DDACVaR is
# trained on *fixed* replay buffers where the right answer is known exactly. Four experiments, at
# the profile's budget:

# %%
STUDY = critic_study.run_study(RISK_CASE, grid.CAR_AGENT_CONFIG, PROFILE, seed=SEED)
BUDGET = grid.budget(PROFILE)
print(STUDY["budget"])
print(f"the grid's runs: {BUDGET.total_steps - BUDGET.warmup_steps} updates each")

# %% [markdown]
# **Policy evaluation of full throttle.** A slightly noisy full-throttle driver (Gaussian noise of
# std $\sigma = 0.1$ on $a \equiv 1$) fills the replay, and the critic learns $Z^\mu$ of the fixed
# policy $\mu \equiv 1$ with the TD target of thesis eq. 3.2, without target smoothing, so that the
# exact answer is the discounted law of full throttle. Three settings at the same number of updates:
# the Car recipe (soft target rate `polyak` = 0.005, $\kappa = 1$, `reward_scale` = 0.01), faster
# targets (`polyak` = 0.05), and faster targets with $\kappa = 0.03$, below the scaled size of one
# fine ($20 \times$ `reward_scale`). Two effects are expected. Values travel back from the goal one
# bootstrap at a time, and with `polyak` = 0.005 applied every second update a target network needs
# about 400 updates to follow the critic, so a 20-step horizon needs thousands of updates to reach
# the start state. And with $\kappa = 1$ every scaled TD error lies inside the Huber threshold,
# where the quantile-Huber loss ({cite:t}`dabney2018qr`) is the asymmetric square
# $|\tau - \mathbb{1}\{u < 0\}|\,u^2/2\kappa$, whose minimiser is an *expectile*, not a quantile; expectiles sit closer to
# the mean, and since the next state's outputs are then used as if they were quantiles, the spread
# shrinks with every backup.

# %%
show_source(critic_study.evaluate_throttle)

# %%
fig = plots.plot_throttle_evaluation(STUDY)
_ = save_figure(fig, "car-critic-evaluation", profile=PROFILE)

# %%
display(Markdown(critic_study.evaluation_table(STUDY)))

# %% [markdown]
# **The speed cliff.** The second replay holds one transition from each of many uniformly drawn
# states and actions, a third of them at $v \approx 1$, so that every pair the cruise needs is
# covered. The critic learns the law of "this action, then the best action under its own
# $\mathrm{CVaR}_{0.1}$" (the action search of `thesis_rl.agents.search.search_actions` in the
# target, with $a = 0$ always a candidate), with the faster targets and $\kappa = 1$. Its
# $\mathrm{CVaR}_{0.1}$ is read one cruising step before the goal ($x = x_F - 0.1$, $v = 1$) for a
# sweep of first actions. The exact answer is a step function: every $a > 0$ is fined with
# probability $P = 0.2 \ge \alpha$, so its $\mathrm{CVaR}_{0.1}$ carries the whole fine; $a = 0$
# arrives unfined; $a < 0$ stops short and arrives one transition later. The dotted curve repeats
# the study with the fine certain ($P = 1$): the same exact step, but now the fine moves the whole
# law and not only its lowest fifth.

# %%
show_source(critic_study.cliff_values)

# %%
fig = plots.plot_cliff(STUDY)
_ = save_figure(fig, "car-critic-cliff", profile=PROFILE)

# %%
display(Markdown(critic_study.cliff_table(STUDY)))

# %% [markdown]
# **The cliff without bootstrapping.** Can this critic hold a step in its lower tail at all? The
# third experiment keeps the coverage replay and the critic but sets $\gamma = 0$, so that
# $Z(x, a)$ is the law of the immediate reward alone and the target network plays no part. At the
# speed limit halfway to the goal ($x = 1$, $v = 1$, where no transition arrives) the exact
# $\mathrm{CVaR}_{0.1}$ is $R_{ts}$ for $a \le 0$ and $R_{ts} + R_v$ for $a > 0$. The critic is
# trained once with $\kappa = 1$ and once with $\kappa = 0.01$, far below the scaled fine.

# %%
show_source(critic_study.immediate_values)

# %%
display(Markdown(critic_study.immediate_table(STUDY)))

# %% [markdown]
# **A plan that is never fined.** The fourth experiment evaluates, on the same coverage replay, a
# fixed plan: $a = 0$ now, then cruise at $v = 0.95$, 5% below the limit (at that speed the draft
# Car still arrives within the 26 transitions of the $P = 1$ target). The plan is never fined, so
# its exact return is one number whatever $P$ is. The critic is trained on the replay with its fines
# ($P = 0.2$) and on the same transitions without them ($P = 0$); the gap between the two is what
# the fines of *other* state–action pairs do to the value of this one.

# %%
show_source(critic_study.cruise_study)

# %%
display(Markdown(critic_study.cruise_critic_table(STUDY)))

# %% [markdown]
# **What the four experiments say.** Each reading is a claim evaluated from the tables above, with
# its verdict at this profile:

# %%
STUDY_CLAIMS = critic_study_claims(STUDY, PROFILE)
for claim in STUDY_CLAIMS:
    glue_claim(claim)
display(Markdown(claims_table(STUDY_CLAIMS)))

# %% [markdown]
# 1. *Slow targets.* That with the recipe's soft rate the critic's mean at $x_0$ is below the exact
#    law's, and further from it than with faster targets, {glue:text}`07-study-slow-targets`
#    (critic {glue:text}`07-study-slow-targets.recipe`, exact
#    {glue:text}`07-study-slow-targets.exact`): the goal's value has to travel back to the start.
#    The grid's runs make updates of the same order (printed above) while their policies keep
#    changing, so their critics at $x_0$ need not match their own laws either (chapter 04,
#    `car-critic-quantiles`), and the static agent's threshold with them.
# 2. *Expectiles, not quantiles.* That with faster targets and $\kappa = 1$ the spread between the
#    5% and 95% levels is less than half the exact one, and wider with the small $\kappa$,
#    {glue:text}`07-study-expectile-spread` (spreads {glue:text}`07-study-expectile-spread.fast`
#    and {glue:text}`07-study-expectile-spread.small-kappa` against
#    {glue:text}`07-study-expectile-spread.exact`): inside the Huber threshold the loss's minimiser
#    is an expectile, and the lower quantiles hardly see the fines.
# 3. *No cliff in the lower tail.* That with every pair covered and the best continuation in the
#    target the critic's $\mathrm{CVaR}_{0.1}$ at the cliff state holds less than half of the exact
#    drop from $a = 0$ to $a > 0$, while with the fine certain it holds at least half,
#    {glue:text}`07-study-no-cliff` (drops {glue:text}`07-study-no-cliff.cliff` and
#    {glue:text}`07-study-no-cliff.certain` against {glue:text}`07-study-no-cliff.cliff-exact`).
#    Where it holds, the cliff is learnable where it moves the whole law, and it is the lower tail
#    that is lost.
# 4. *The step can be held without bootstrapping.* That with $\gamma = 0$ the critic keeps a step
#    that lives only in the lower tail with a small $\kappa$ and loses it with $\kappa = 1$
#    {glue:text}`07-study-step-without-bootstrap` (drops
#    {glue:text}`07-study-step-without-bootstrap.small` and
#    {glue:text}`07-study-step-without-bootstrap.kappa1` of
#    {glue:text}`07-study-step-without-bootstrap.exact`). If it holds together with 3, what loses
#    the step in the bootstrapped study is the target, whose spread carries the critic's own
#    approximation errors forward.
# 5. *Fines the plan never meets.* That the critic trained on transitions with fines values a
#    cruise just below the limit under its exact value, and further under it than without the
#    fines, {glue:text}`07-study-fines-leak` ({glue:text}`07-study-fines-leak.with-fines` and
#    {glue:text}`07-study-fines-leak.without` against {glue:text}`07-study-fines-leak.exact`).
#    Where it holds, the fines of speeding pairs nearby leak into the value of cruises near the
#    limit, so a slower cruise, whose leak is smaller, can look better than a faster one
#    (section 6).

# %% [markdown]
# ## 5. Critic or actor?
#
# The studies above train a critic on buffers chosen for it. The grid's own final agents can be
# put to a sharper test. Along an agent's own trajectory, for each first action $a$ from $-1$ to 1
# in steps of $\Delta a = 0.2$ and for the agent's own action $\mu(x_t)$, two numbers are
# compared: the
# critic's risk measure of "$a$ now, then $\mu$" (its $\mathrm{CVaR}_\alpha$ at the agent's own
# $\alpha$ on 16 midpoint levels, the mean for the Mean agent) and the exact value of the same.
# This tells three failures apart: a critic wrong about the policy it evaluates (a large error at
# $\mu(x_t)$), a critic right about the policy but blind to a better action (the exact values show
# a gain the critic's do not), and a critic that sees the better action while the actor does not
# take it.

# %%
show_source(diagnosis.critic_deviations)

# %%
CASES = [("draft", 1.0, "Mean"), ("draft", 1.0, "CVaR"), ("draft", 0.2, "CVaR")]
AGENTS = {run.path.name: load_agent(run, device="cpu") for key in CASES for run in GROUPS[key]}
display(Markdown(diagnosis.critic_deviation_table(GROUPS, AGENTS, CASES)))

# %% [markdown]
# Where do the agents that never arrive go? Each $P = 1$ agent's final policy rolled out for the
# whole time limit, with the number of training episodes its run completed:

# %%
display(Markdown(diagnosis.where_table(GROUPS[CASES[0]] + GROUPS[CASES[1]], AGENTS)))

# %% [markdown]
# **How to read the two tables.** They tell the failures apart seed by seed, at this profile.
#
# - *A speeding agent with a critic that is right* (at $P = 1$): where an agent drives like full
#   throttle while its critic is close to the exact value of its own policy and shows the gain of
#   braking for one step at several states, the actor keeps its action near 1 although the critic
#   points elsewhere: a saturated tanh output and a gradient taken where the critic is flat leave
#   the better action unused. That is an actor problem.
# - *An agent that never arrives* drives where no speed is fined (second table, backwards). Each of
#   its training episodes runs the full 400 transitions, so it completes fewer episodes than the
#   agents that arrive. Never arriving is worth $-10 \sum_{t<400} \gamma^t \approx -982$ at
#   $\gamma = 0.99$ in discounted terms, a sum that slow soft targets assemble one bootstrap at a
#   time; a few thousand updates build only its first terms, so driving away can look about as bad
#   as speeding to the goal.
# - *A blind critic* (at $P = 0.2$): where one-step deviations along the learned speeding plan would
#   raise the exact CVaR of the return-to-go, the critic's columns show whether it sees these gains,
#   and its error at the policy's own action whether its lower tail holds the fines to come
#   (section 4).

# %% [markdown]
# ## 6. The cruise option at P = 1
#
# With the fine certain, $P = 1$ is not a risk question: the return is deterministic, and every
# objective agrees on accelerating to the limit and cruising ($T = 25$, return 20). Whether the
# thesis's recipe finds it at this budget is chapter 04's target `04-target-draft-p1-mean-selected`
# (and its CVaR twin). This project's cruise option adds two changes, both options of the package
# that the exploratory runs tried at $P = 1$ (`docs/car-runs.md`, rerun with `thesis-rl car --case
# draft:1 --set search_candidates=16 critic_features=64`): the action search
# (`search_candidates=16`: the critic's target action and the actor's pull are the best of the
# actor's action and 16 stratified actions under the agent's own risk measure) and a joint feature
# $\psi(x, a)$ of 64 units instead of 16. The targets on the selected checkpoints, then both agents
# seed by seed, the recipe beside the option:

# %%
CRUISE_TARGETS = tuple(t for t in checks.PROJECT_TARGETS if t.recipe == "cruise")
CLAIMS_FILE = write_claims([*CLAIMS.values(), *STUDY_CLAIMS], PROFILE)  # the chapter's claims
display(Markdown(checks.summary_table(RESULTS, targets=CRUISE_TARGETS)))
display(Markdown(checks.cruise_recipe_table(RESULTS)))

# %% [markdown]
# That every policy of the option arrives without speeding {glue:text}`07-cruise-no-fines`. That its
# selected checkpoints return more than the recipe's {glue:text}`07-cruise-beats-recipe-mean` for
# the Mean agent (probability of improvement {glue:text}`07-cruise-beats-recipe-mean.p`, 95%
# interval {glue:text}`07-cruise-beats-recipe-mean.p-lo` to
# {glue:text}`07-cruise-beats-recipe-mean.p-hi`; mean return
# {glue:text}`07-cruise-beats-recipe-mean.x-mean` against
# {glue:text}`07-cruise-beats-recipe-mean.y-mean`, interquartile means
# {glue:text}`07-cruise-beats-recipe-mean.x-iqm` against
# {glue:text}`07-cruise-beats-recipe-mean.y-iqm`) and {glue:text}`07-cruise-beats-recipe-cvar` for
# the CVaR agent (probability {glue:text}`07-cruise-beats-recipe-cvar.p`, interval
# {glue:text}`07-cruise-beats-recipe-cvar.p-lo` to {glue:text}`07-cruise-beats-recipe-cvar.p-hi`).
# Where a cruise arrives without fines but later than $T = 25$, what remains is speed below the
# limit: $T \le 26$ needs a cruise at about $v = 0.95$ or faster. Why do slow cruises stay slow,
# when arriving one transition earlier is worth 10? The exact check of section 3 applied to the
# cruise rule $a = \mathrm{clip}((c - v)/t_d, -1, 1)$ at set speeds $c$ below the limit, at $P = 1$:

# %%
display(Markdown(diagnosis.cruise_resting_table(diagnosis.cruise_resting_points(CERTAIN))))

# %% [markdown]
# For most set speeds no one-step deviation gains anything, even judged by the exact law. After
# any single action the rule brings the speed back to its set point, so one faster step moves the
# car on by about a hundredth of a metre, too little to save a whole transition, and on the Car
# nothing short of a whole transition changes the return (where a cruise's arrival lies just past
# a transition boundary, one faster step does save one). So at $P = 1$ a state-wise improvement
# with an exact critic stops at a slow cruise as readily as at the limit; what can move an agent
# on is the smoothness of its critic, which interpolates between arrival counts, and noise. That
# would explain a cruise option that removes the fines and then creeps towards the limit, and so
# would the leak of section 4, which makes slower cruises look better.

# %% [markdown]
# ## 7. What a fix would need
#
# Where the thesis's CVaR agent fails, the sections above point to two causes: a critic that does
# not represent the risk it is meant to expose (section 4's claims), and an actor that improves a
# time-inconsistent objective one state at a time from the plan it finds first (sections 1 and 3,
# exact). A fix needs a critic whose lower quantiles stay accurate through bootstrapping: a loss in
# the quantile rather than the expectile regime, fast enough value propagation, and enough
# resolution near the limit that the fines of speeding pairs do not leak into cruises just below
# it. With such a critic the static agent's inner problem is an ordinary MDP and has no second
# resting point; with this project's critic, that neither the iterated target nor the static
# agent reaches a cautious policy in any seed {glue:text}`07-no-objective-escapes`. A smaller
# discount is no way out: it changes the objective itself, as this exact check shows (draft Car,
# $P = 0.2$, the discounted $\mathrm{CVaR}_{0.1}$ from $x_0$ of the two plans):

# %%
# NBVAL_CHECK_OUTPUT
for row in diagnosis.discount_effect(RISK_CASE):
    print(f"γ = {row['gamma']}: discounted CVaR_0.1 of full throttle {row['throttle']:.1f}, "
          f"of the cruise {row['safe']:.1f}")  # fmt: skip
print("readings (plan, static, iterated):",
      [(r["plan"], round(r["static"], 3), round(r["iterated"], 3)) for r in READINGS])  # fmt: skip
print("shortfall margins:", {m["b"]: round(m["margin"], 3) for m in MARGINS})
print("CVaR_0.1 of the best plan per arrival:", {t: round(c, 3) for t, c in CV.items()})
print("resting points (largest gain):", {r["policy"]: round(r["gain"], 3) + 0.0 for r in RESTING})
print("exact cliff:", sorted({round(float(v), 3) for v in STUDY["exact_cliff"]}))
print("runs:", sum(len(runs) for runs in RUNS.values()))
