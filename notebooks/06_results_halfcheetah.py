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
# # Results on HalfCheetah: learning to avoid risk from a fixed dataset
#
# The offline experiment of the thesis (draft §6.2, finished thesis §5.2). A HalfCheetah that runs
# faster than 4 m/s is fined 100 with probability $p = 0.05$ at every such step, so the fastest gait is
# also the riskiest. The agent sees only a fixed dataset logged by a "medium" policy, one that runs
# well but does not know about the fine, and must learn from it a policy whose worst episodes are
# as good as possible. This chapter
#
# 1. defines the risky task and draws its fines onto chapter 05's dataset, a new draw per seed;
# 2. trains four agents over several seeds: O-DDACVaR with α = 1 (**Mean**) and α = 0.1
#    (**CVaR**), behaviour cloning (**BC**), the bar offline RL is judged against, and DDACVaR
#    without its behaviour model (**DDACVaR-no-VAE**), the VAE's ablation;
# 3. follows training: `halfcheetah-training-cvar` (thesis figure 6.8, figure 5.8 of the finished
#    thesis), `halfcheetah-training-return` (figures 6.9 [figure 5.9]) and
#    `halfcheetah-training-speeding` (figures 6.10 [figure 5.10]);
# 4. evaluates the final policies on 500 episodes of 200 steps, `halfcheetah-return-histogram`
#    (thesis figure 6.11 [figure 5.11]), and sets them beside the finished thesis's numbers;
#    and the policy that model selection keeps beside the final one;
# 5. compares what each critic believes with what its policy obtains, `offline-critic-estimates`;
# 6. states the chapter's comparisons as claims with their uncertainty, writes
#    `results/halfcheetah.json` and the claims, and sums up;
# 7. tests three explanations of the O-DDACVaR critics' gap, `offline-critic-gap`.
#
# The task lives in `thesis_rl.envs.risky`, the loop in `thesis_rl.offline.loop`, and this
# chapter's grid, records, checks and plots in `thesis_rl.offline.halfcheetah`. Runs are cached
# under `runs/`, so a second run of the chapter only re-plots. Every ± below is the sample standard
# deviation over seeds (ddof = 1); every bracket a 95% stratified-bootstrap confidence interval over
# seeds ({cite:t}`agarwal2021precipice`). The numbers in the prose are computed by the cells above them at the
# profile that ran; a sentence about a comparison cites its claim's verdict.

# %% tags=["parameters"]
import os

PROFILE = os.environ.get("THESIS_RL_PROFILE", "quick")
SEED = 0

# %%

import numpy as np
import torch
from IPython.display import Markdown, display

from thesis_rl.agents.bc import bc_loss
from thesis_rl.budgets import halfcheetah_budget
from thesis_rl.claims import Claim, write_claims
from thesis_rl.display import glue, glue_claim, glue_many, show_source, show_table
from thesis_rl.envs.relabel import relabel_rewards
from thesis_rl.envs.risky import RiskyVelocity, penalty_draws
from thesis_rl.executors import train_runs
from thesis_rl.offline import critic_gap as gap
from thesis_rl.offline import halfcheetah as hc
from thesis_rl.offline import loop
from thesis_rl.offline import plots as offline_plots
from thesis_rl.paths import runs_root
from thesis_rl.plots import save_figure, use_style
from thesis_rl.risk import cvar

torch.set_num_threads(1)  # the runs are single-threaded; the second worker uses the other core
use_style()
BUDGET = halfcheetah_budget(PROFILE)
print(BUDGET)
glue("06-profile", PROFILE)
glue("06-updates", f"{BUDGET.total_updates:,}")
glue("06-seeds", BUDGET.n_seeds)


# %% [markdown]
# ## 1. The risky task and the relabelled data
#
# HalfCheetah-v5 rewards forward speed and charges a little for effort:
# $r_t = v_t - 0.1\,\lVert a_t \rVert^2$, with $v_t$ the forward velocity over the step. The thesis
# adds a random fine: when $v_t > 4$, the step's reward drops by 100 with probability $p = 0.05$. In
# expectation a step above the limit costs $100 p = 5$, and it gains at most $v_t - 4$
# over a step at the limit, so unless the cheetah runs faster than 4 + 5 = 9 m/s, speeding does not
# pay even for a risk-neutral agent. That also bounds what the task allows: a policy that never
# exceeds the limit earns at most 4 per step, at most 4 · 200 = 800 in a 200-step evaluation
# episode, less its control costs and the steps it needs to accelerate from rest (the bound
# `fine_free_bound`, against which section 4 sets the agents). What the fine changes for the tail
# is larger still: ten steps above the limit in a 200-step episode are fined
# at least once with probability $1 - 0.95^{10} \approx 40\%$. The wrapper draws one uniform number
# per step, fined or not, so the fines of a seeded episode do not depend on the policy's speed
# elsewhere.

# %%
display(show_source(penalty_draws))
show_source(RiskyVelocity.step)

# %% [markdown]
# The dataset is chapter 05's: 1000-step episodes of a medium SAC policy's sampled actions, with
# the plain rewards and each step's forward velocity. The fines are drawn onto its rewards from the
# stored velocities with the env's own law (O-RAAC, {cite:t}`urpi2021oraac`, re-simulated each step in MuJoCo;
# `relabel_rewards` does so when a dataset stores no velocity). Each seed of the grid draws its own
# fines (`relabel_seed = seed`), so the spread over seeds includes the luck of the draw. The data's
# fastest step runs at {glue:text}`06-data.max-speed` m/s; over the first
# {glue:text}`06-data.episode-steps` steps of its episodes, which start at rest like the evaluation
# episodes, it speeds in {glue:text}`06-data.from-rest` of them on average (over whole episodes
# {glue:text}`06-data.share` % of its steps).

# %%
DATA_ID, BASE, REPORT = hc.chapter_dataset(PROFILE)
display(Markdown(hc.dataset_table(DATA_ID, REPORT)))
BOUND = hc.fine_free_bound(BUDGET.episode_steps)
glue_many("06-data", {
    "max-speed": REPORT["max_speed"], "from-rest": REPORT["speeding_from_rest"],
    "episode-steps": BUDGET.episode_steps, "share": 100 * REPORT["speeding_share"],
    "score": REPORT["normalized_score"], "bound": BOUND,
})  # fmt: skip
print(f"data: fastest step {REPORT['max_speed']:.2f} m/s; speeding steps in the first "
      f"{BUDGET.episode_steps} from rest {REPORT['speeding_from_rest']:.1f}; fine-free bound "
      f"{BOUND:.0f}")  # fmt: skip
display(show_source(relabel_rewards))
GRID = hc.halfcheetah_grid(PROFILE, DATA_ID, base=BASE)
rows = []
for relabel_seed in sorted({c.relabel_seed for c in GRID}):
    cfg = next(c for c in GRID if c.relabel_seed == relabel_seed)
    data = loop.training_dataset(cfg, BASE)
    fined, speeding = data.extras["fined"], data.extras["speeding"]
    among = f"{fined[speeding].mean():.2%}" if speeding.any() else "–"
    rows.append((relabel_seed, f"{speeding.mean():.1%}", f"{fined.mean():.2%}", among,
                 f"{data.rewards.mean():.3f}"))  # fmt: skip
show_table(rows, ("relabel seed", "speeding steps", "fined steps", "fined among speeding (law: 5%)",
                  "mean reward"))  # fmt: skip

# %% [markdown]
# ## 2. The agents and the grid
#
# The O-DDACVaR runs use O-RAAC's halfcheetah-medium settings: batch 128, γ = 0.99, N = N' = 32
# levels for the critic and K = 8 for the actor, Adam 1e-3 (critic) and 1e-4 (actor), soft updates
# $\tau = 0.005$, the actor every second step, λ = 0.5, the VAE trained first and frozen (chapter 05).
# DDACVaR-no-VAE has the same IQN critic and a plain tanh actor with TD3's target smoothing,
# risk-neutral. Behaviour cloning regresses a tanh policy of the actor's size onto the data's
# actions and ignores the rewards:

# %%
show_source(bc_loss)

# %% [markdown]
# Every agent sees the same number of minibatches of 128 and is evaluated on the same schedule.
# The budget is the profile's: {glue:text}`06-updates` updates per run and
# {glue:text}`06-seeds` seeds per agent at profile {glue:text}`06-profile`, against O-RAAC's
# 200,000 updates (quick spends a tenth of them, what fits on two cores, and the thesis's 5 seeds).

# %%
print(f"{len(GRID)} runs:", [(hc.agent_label(c), c.seed) for c in GRID])
RUNS = loop.run_offline_grid(GRID, workers=BUDGET.workers, root=runs_root(PROFILE), progress=True)
groups = hc.metrics_by_agent(RUNS)
CURVES = {k: hc.curve_summary(groups, k) for k in ("eval_cvar", "eval_mean", "eval_speeding")}
for key, name in (("eval_cvar", "tail"), ("eval_mean", "mean"), ("eval_speeding", "speeding")):
    for label, stats in CURVES[key].items():
        glue_many(f"06-curve.{name}.{label.lower()}", stats)

# %% [markdown]
# ## 3. Training
#
# Every 1000 updates each policy runs 5 noise-free episodes of 200 steps on the risky task (the
# thesis's schedule). The curves show the mean over seeds ± 1 std; with only 5 episodes an
# evaluation's CVaR_0.1 is its worst episode, so that curve is noisy. Dotted lines mark the
# finished thesis's final levels (on D4RL's data, after 200,000 updates) and, for speeding, the
# dataset's own rate over the first 200 steps of its episodes from rest, the evaluations' footing.
# These evaluations also choose the selected policy (section 4); the final test draws its own
# episodes.

# %%
fig = offline_plots.plot_training_curves(
    groups, "eval_cvar", "CVaR$_{0.1}$ of 5 evaluation returns", BUDGET.total_updates,
    hlines=offline_plots.training_reference_lines("eval_cvar", REPORT, BUDGET.episode_steps),
)  # fmt: skip
_ = save_figure(fig, "halfcheetah-training-cvar", profile=PROFILE)

# %% [markdown]
# Over training, the mean over seeds of the CVaR agent's CVaR_0.1 reaches
# {glue:text}`06-curve.tail.cvar.peak` before the last tenth of the updates and ends at
# {glue:text}`06-curve.tail.cvar.last` (its final level in the thesis 130.63). The Mean agent's ranges
# from {glue:text}`06-curve.tail.mean.low` to {glue:text}`06-curve.tail.mean.high` (in the
# thesis −131.77), behaviour cloning's from {glue:text}`06-curve.tail.bc.low` to
# {glue:text}`06-curve.tail.bc.high`, and the VAE-free agent's ends at
# {glue:text}`06-curve.tail.ddacvar-no-vae.last`.

# %%
fig = offline_plots.plot_training_curves(
    groups, "eval_mean", "mean of 5 evaluation returns", BUDGET.total_updates,
    hlines=offline_plots.training_reference_lines("eval_mean", REPORT, BUDGET.episode_steps),
)  # fmt: skip
_ = save_figure(fig, "halfcheetah-training-return", profile=PROFILE)

# %% [markdown]
# In mean return the CVaR agent's curve peaks at {glue:text}`06-curve.mean.cvar.peak` before the
# last tenth of training and ends at {glue:text}`06-curve.mean.cvar.last`; where a curve falls at
# the end, the final policy is not the best one training passed through, which is why section 4
# reports the selected policy beside the final one. The Mean agent's curve ranges from
# {glue:text}`06-curve.mean.mean.low` to {glue:text}`06-curve.mean.mean.high` (at the end of the
# thesis 220.75), behaviour cloning's from {glue:text}`06-curve.mean.bc.low` to
# {glue:text}`06-curve.mean.bc.high`, and DDACVaR-no-VAE's ends at
# {glue:text}`06-curve.mean.ddacvar-no-vae.last`.

# %%
fig = offline_plots.plot_training_curves(
    groups, "eval_speeding", "steps above 4 m/s per episode", BUDGET.total_updates,
    hlines=offline_plots.training_reference_lines("eval_speeding", REPORT, BUDGET.episode_steps), floor=0.0,
)  # fmt: skip
_ = save_figure(fig, "halfcheetah-training-speeding", profile=PROFILE)

# %% [markdown]
# Behaviour cloning ends at {glue:text}`06-curve.speeding.bc.last` speeding steps per episode,
# against the data's {glue:text}`06-data.from-rest` over their first
# {glue:text}`06-data.episode-steps` steps from rest; each
# speeding step is fined with probability 5%, which is what spreads its returns. The CVaR agent's
# curve ends at {glue:text}`06-curve.speeding.cvar.last` and the Mean agent's at
# {glue:text}`06-curve.speeding.mean.last` (its highest: {glue:text}`06-curve.speeding.mean.high`):
# the Mean agent's actor may move at most λ = 0.5 from the proposals of a behaviour model of data
# that speed in {glue:text}`06-data.share` % of their steps, and nothing in its objective pushes it
# away from the fast ones faster than the fines in its critic's targets do. The VAE-free agent's
# curve ends at {glue:text}`06-curve.speeding.ddacvar-no-vae.last`.
#
# ## 4. The final policies
#
# Each final policy runs the thesis's final evaluation, 500 noise-free episodes of 200 steps on the
# risky task (seeds apart from those of training). The table gives, per agent, the mean over seeds
# of each seed's statistic; the results file keeps every seed's record.
#
# Model selection, as the thesis and O-RAAC do it, keeps the policy of the best evaluation during
# training: by the agent's own objective, the CVaR_0.1 of the 5 evaluation returns for the CVaR
# agent and their mean for the Mean agent, DDACVaR-no-VAE and behaviour cloning (which has no
# objective of returns; its mean is what it is compared on). The evaluations that choose it draw
# their own start states and fines, apart from the final test's, and the selected policy is tested
# on the same 500 episodes as the final one. Five episodes are few: the best of
# {glue:text}`06-evaluations` noisy evaluations flatters the policy it picks, so only the test says
# how good it is.

# %%
RESULTS = hc.results_from_runs(RUNS, PROFILE, REPORT)
path = hc.write_results(RESULTS)
print("results written to", path.relative_to(path.parents[1]))
display(Markdown(hc.results_table(RESULTS)))
display(Markdown(hc.selection_table(RESULTS)))
glue("06-evaluations", BUDGET.total_updates // BUDGET.eval_every)
CLAIMS = hc.chapter_claims(RESULTS, bound=BOUND)
BY = {c.name: c for c in CLAIMS}
for claim in CLAIMS:
    glue_claim(claim)

# %% [markdown]
# On the same test episodes, the CVaR agent's selected policies reach a test CVaR_0.1 of
# {glue:text}`06-cvar-selected-above-final.selected` against the final policies'
# {glue:text}`06-cvar-selected-above-final.final` (means over seeds; selected on average at update
# {glue:text}`06-cvar-selected-above-final.update`): that the selected policy is better
# {glue:text}`06-cvar-selected-above-final` (P = {glue:text}`06-cvar-selected-above-final.p`). For the Mean agent's mean return, selected
# {glue:text}`06-mean-selected-above-final.selected` against final
# {glue:text}`06-mean-selected-above-final.final`, the claim
# {glue:text}`06-mean-selected-above-final`.
#
# Against what the task allows: no policy that stays below the limit can return more than
# {glue:text}`06-data.bound` in an evaluation episode of {glue:text}`06-data.episode-steps` steps.
# The CVaR agent's mean return is {glue:text}`06-cvar-mean-above-mean-agent.cvar-ci` and the Mean
# agent's {glue:text}`06-cvar-mean-above-mean-agent.mean-ci`; that every agent's interval ends
# below half the bound ({glue:text}`06-agents-below-half-the-bound.half`)
# {glue:text}`06-agents-below-half-the-bound`. Where it holds, no agent comes near the best policy
# the task allows, and no agent's mean return can be called mean-optimal.

# %%
RETURNS = hc.final_returns(RUNS)
fig = offline_plots.plot_final_histogram(RETURNS)
_ = save_figure(fig, "halfcheetah-return-histogram", profile=PROFILE)

# %% [markdown]
# The histogram pools the 500 episodes of every seed, so its legend gives the mean and the CVaR of
# the pooled returns. The mean of the pooled returns equals the mean over seeds of the seeds'
# means, but the CVaR does not: the worst 10% of the pooled episodes come mostly from the seeds
# with the worse tails, so the pooled CVaR lies at or below the mean of the per-seed CVaRs (CVaR is
# concave in the mixture), below it whenever the seeds differ. Both are printed here, with the span
# of each agent's pooled returns:

# %%
POOLED = {}
for label, r in RETURNS.items():
    per_seed = [x["cvar_0.1"] for x in RESULTS["records"] if x["agent"] == label]
    POOLED[label] = {"mean": r.mean(), "cvar": cvar(r, hc.ALPHA), "per-seed": np.mean(per_seed),
                     "low": r.min(), "high": r.max(), "span": r.max() - r.min()}  # fmt: skip
    glue_many(f"06-pooled.{label.lower()}", POOLED[label])
show_table(
    [(label, *(f"{v[k]:.1f}" for k in ("mean", "cvar", "per-seed", "low", "high")))
     for label, v in POOLED.items()],
    ("agent", "pooled mean", "pooled CVaR_0.1", "mean of the per-seed CVaR_0.1", "lowest", "highest"),
)  # fmt: skip

# %% [markdown]
# The CVaR agent's pooled CVaR_0.1 is {glue:text}`06-pooled.cvar.cvar` against a mean of its seeds'
# CVaRs of {glue:text}`06-pooled.cvar.per-seed`; the Mean agent's {glue:text}`06-pooled.mean.cvar`
# against {glue:text}`06-pooled.mean.per-seed`, behaviour cloning's {glue:text}`06-pooled.bc.cvar`
# against {glue:text}`06-pooled.bc.per-seed`: the larger the gap, the more the seeds differ. The
# left panel sets the two O-DDACVaR agents side by side, the thesis's figure. Behaviour cloning's
# pooled returns span {glue:text}`06-pooled.bc.span` from end to end, from
# {glue:text}`06-pooled.bc.low` to {glue:text}`06-pooled.bc.high`; the VAE-free agent's span
# {glue:text}`06-pooled.ddacvar-no-vae.span`, from {glue:text}`06-pooled.ddacvar-no-vae.low` to
# {glue:text}`06-pooled.ddacvar-no-vae.high`.
#
# ## 5. What the critics believe
#
# At every evaluation the loop records each critic's mean of $Z(s_0, \pi(s_0))$ at the start states
# of the evaluation episodes: its estimate of the discounted return from there. At the end each run
# also plays 1000-step episodes from fresh start states and compares the critic's estimate with the
# discounted return they obtained (after 1000 steps the missing tail, $\gamma^{1000}$ of a
# stationary value, is below five thousandths of a percent). Chapter 05 predicted that a critic starting at zero closes the
# gap to its fixed point as $1 - e^{-n/T}$ with $T = d/(\tau(1 - \gamma))$, with $d = 2$, $\tau = 0.005$ and $1 - \gamma = 0.01$, equal to
# 40,000 updates; the figure draws that prediction from 0 to the value obtained. Behaviour cloning
# has no critic.

# %%
show_table(
    hc.value_check_rows(RUNS),
    ("agent", "seed", "critic's estimate at the start", "discounted return of 1000 steps"),
)
T = hc.soft_target_time_constant(hc.AGENT_CONFIG)
fig = offline_plots.plot_critic_estimates(groups, hc.true_values(RUNS), T)
_ = save_figure(fig, "offline-critic-estimates", profile=PROFILE)
TRUE = hc.true_values(RUNS)
glue("06-predicted-mean", TRUE.get("Mean", float("nan")) * (1 - np.exp(-BUDGET.total_updates / T)))

# %% [markdown]
# The Mean agent's critics end at {glue:text}`06-mean-critic-underestimates.estimate` on average
# against the {glue:text}`06-mean-critic-underestimates.obtained` their policies obtain; the time
# constant predicts {glue:text}`06-predicted-mean` after {glue:text}`06-updates` updates, for a
# fixed policy and a critic that fits its target at once, neither of which holds here. That the
# Mean agent's critic sits below what its policy obtains
# {glue:text}`06-mean-critic-underestimates`. The CVaR agent's critics end at
# {glue:text}`06-cvar-critic-underestimates.estimate` against
# {glue:text}`06-cvar-critic-underestimates.obtained` obtained; the claim that they underestimate
# {glue:text}`06-cvar-critic-underestimates`; section 7 tests why. The VAE-free critics estimate
# {glue:text}`06-no-vae-critic-overestimates.estimate` against
# {glue:text}`06-no-vae-critic-overestimates.obtained` obtained; that they overestimate, the
# extrapolation error of chapter 05's one-state task at the scale of HalfCheetah,
# {glue:text}`06-no-vae-critic-overestimates`.
#
# ## 6. Reproduction targets
#
# The thesis's claim, read as four checks: the CVaR agent speeds in at most half as many steps as
# the Mean agent; its CVaR_0.1 is above the Mean agent's and above behaviour cloning's; and the
# Mean agent returns at least as much as behaviour cloning. Each is a claim of the chapter: the
# table gives the means over seeds ("result" compares them, the thesis's reading), the probability
# of improvement P(X > Y) over seeds with its 95% interval, and the verdict with that uncertainty:
# a claim whose interval contains one half is not resolved at this profile. The aggregates with their
# intervals and interquartile means follow.

# %%
CHECKS = hc.reproduction_checks(RESULTS)
display(Markdown(hc.checks_table(CHECKS)))
show_table(
    hc.interval_rows(CLAIMS[: len(hc.REPRODUCTION_TARGETS)]),
    ("claim", "X: mean [95% CI]", "Y: mean [95% CI]", "X: IQM [95% CI]", "Y: IQM [95% CI]"),
)

# %% [markdown]
# ## 7. The critics' gap
#
# Section 5 compared each O-DDACVaR critic with what its policy obtains. Three explanations of a
# critic that sits below, each with a cheap test, run here on seed 0's CVaR agent (the
# `thesis_rl.offline.critic_gap` module):
#
# (a) **the data's value**: the critic bootstraps only along the dataset's transitions, so at the
#     policy's action it may inherit the relabelled data's value, while the policy earns its return
#     in states the data hardly contain. The test sets the data's discounted return-to-go beside the
#     critic at (s, a_data) and at (s, π(s)), binned by speed, and along the policy's own rollouts
#     the Monte-Carlo return-to-go beside the critic, with each state's distance to the data;
# (b) **a narrow law**: the actor may settle where the critic's law is narrow and near the quantile
#     head's constant (ψ → 0). The test reads Z at the levels $\tau_1 = 0.05$, $\tau_2 = 0.5$, $\tau_3 = 0.95$ and ‖ψ‖ at the data's
#     actions, the behaviour model's D(s, 0), and both agents' policies, and how often the
#     perturbation |π − D(s, 0)| sits at its bound λ;
# (c) **the soft targets' time constant** (40,000 updates at polyak $= 0.005$): a fresh critic trained
#     alone, the final actor frozen, for {glue:text}`06-gap.updates` updates at polyak $= 0.005$ and
#     polyak $= 0.05$. If the faster targets reach the value obtained and the slower do not, the time constant
#     explains the gap; a plateau well below it at both rates rules it out.

# %%
first = {hc.agent_label(r.config): r for r in reversed(RUNS) if r.config["seed"] == 0}
CV_RUN, MEAN_RUN = first["CVaR"], first["Mean"]
CV_CFG = loop.run_config(CV_RUN)
DATA = loop.training_dataset(CV_CFG, BASE)
cv_agent = loop.load_agent(CV_RUN, DATA.obs_dim, DATA.act_dim)
mean_agent = loop.load_agent(MEAN_RUN, DATA.obs_dim, DATA.act_dim)
gamma = CV_CFG.agent_config.gamma
BY_SPEED = gap.data_values_by_speed(cv_agent, DATA, gamma, BUDGET.gap_states, BUDGET.gap_horizon)
show_table(
    [(r["speed"], r["states"], f"{r['return_to_go']:.1f}", f"{r['critic_data']:.1f}",
      f"{r['critic_policy']:.1f}") for r in BY_SPEED],
    ("speed (m/s)", "states", "data's return-to-go", "critic at (s, a_data)", "critic at (s, π(s))"),
)  # fmt: skip
ROLL = gap.rollout_values(cv_agent, CV_CFG, DATA, n_episodes=3, steps=BUDGET.gap_steps,
                          horizon=BUDGET.gap_horizon)  # fmt: skip
glue_many("06-gap.rollout", ROLL)
print({k: round(v, 3) if isinstance(v, float) else v for k, v in ROLL.items()})

# %%
rng = np.random.default_rng(SEED)
idx = rng.choice(len(DATA), size=min(BUDGET.gap_states, len(DATA)), replace=False)
obs = DATA.observations[idx]
LAW = gap.law_at_actions(cv_agent, obs, {
    "data": DATA.actions[idx], "behaviour D(s, 0)": gap.behaviour_mode(cv_agent, obs),
    "policy": cv_agent.act(obs), "Mean agent's policy": mean_agent.act(obs),
})  # fmt: skip
show_table(
    [(r["actions"], *(f"{r[k]:.2f}" for k in ("z05", "z50", "z95", "width", "psi_norm")))
     for r in LAW],
    ("actions (CVaR agent's critic)", "Z at τ = 0.05", "τ = 0.5", "τ = 0.95", "width", "‖ψ‖"),
)  # fmt: skip
AT_BOUND = {"cvar": gap.share_at_bound(cv_agent, obs), "mean": gap.share_at_bound(mean_agent, obs)}
glue_many("06-gap.at-bound", {k: 100 * v for k, v in AT_BOUND.items()})
glue_many("06-gap.psi", {"data": LAW[0]["psi_norm"], "policy": LAW[2]["psi_norm"]}, digits=2)
print("share of action coordinates at the bound λ:", AT_BOUND)

# %%
ONLY = [gap.CriticOnlyConfig(source=CV_CFG, polyak=p, updates=BUDGET.critic_only_updates,
                             eval_every=BUDGET.eval_every) for p in (0.005, 0.05)]  # fmt: skip
train_runs(gap.train_critic_only, ONLY, runs_root(PROFILE), BUDGET.workers, desc="critic alone")
ONLY_RUNS = {c.polyak: gap.find_run(c.kind, c, runs_root(PROFILE)) for c in ONLY}
OBTAINED = ONLY_RUNS[0.005].summary()["obtained"]
PLATEAUS = {p: gap.plateau(r.metrics()) for p, r in ONLY_RUNS.items()}
RISING = {p: gap.still_rising(r.metrics()) for p, r in ONLY_RUNS.items()}
glue_many("06-gap.rising", {"slow": "yes" if RISING[0.005] else "no",
                            "fast": "yes" if RISING[0.05] else "no"})  # fmt: skip
glue("06-gap.updates", f"{BUDGET.critic_only_updates:,}")
glue_many("06-gap.plateau", {"slow": PLATEAUS[0.005], "fast": PLATEAUS[0.05], "obtained": OBTAINED})
fig = offline_plots.plot_critic_gap(
    {p: r.metrics() for p, r in ONLY_RUNS.items()}, OBTAINED, BY_SPEED
)
_ = save_figure(fig, "offline-critic-gap", profile=PROFILE)
KEY, NUMBERS = gap.which_explanation(OBTAINED, PLATEAUS, ROLL, LAW, rising=RISING)
GAP = Claim(
    "06", "critic-gap-explained",
    "one of the three tested explanations accounts for the CVaR agent's critic gap",
    {k: (v if not isinstance(v, bool) else ("yes" if v else "no")) for k, v in NUMBERS.items()},
    KEY not in ("none", "unsettled"), PROFILE, f"supported: {KEY} (gap.which_explanation, seed 0)", 1,
)  # fmt: skip
glue_claim(GAP)
glue("06-gap.answer", gap.EXPLANATIONS[KEY])
print("supported:", KEY)
PATH = write_claims([*CLAIMS, GAP], PROFILE)
print("claims written to", PATH.relative_to(PATH.parents[1]), len(CLAIMS) + 1)

# %% [markdown]
# Along the data, the table sets the data's return-to-go beside the critic at the data's own
# actions and at the policy's, per speed bin. Along the policy's own rollouts the Monte-Carlo
# return-to-go is {glue:text}`06-gap.rollout.return_to_go` and the critic there
# {glue:text}`06-gap.rollout.critic`; those states lie {glue:text}`06-gap.rollout.distance` from
# the nearest data state (in units of the data's standard deviation) against
# {glue:text}`06-gap.rollout.data_distance` for data states themselves. At the policy's actions
# ‖ψ‖ is {glue:text}`06-gap.psi.policy` against {glue:text}`06-gap.psi.data` at the data's; the
# CVaR agent's perturbation sits at its bound λ in {glue:text}`06-gap.at-bound.cvar` % of the
# action coordinates (the Mean agent's: {glue:text}`06-gap.at-bound.mean` %). Over the last fifth of
# its updates the critic trained alone averages {glue:text}`06-gap.plateau.slow` with polyak
# $= 0.005$ and {glue:text}`06-gap.plateau.fast` with polyak $= 0.05$, against the
# {glue:text}`06-gap.plateau.obtained` the policy obtains; still rising at the end (more than a
# tenth over the fifth before): {glue:text}`06-gap.rising.slow` and {glue:text}`06-gap.rising.fast`.
# The figure's right panel shows whether the critic matches the data's own return-to-go even at the
# data's actions.
#
# Read in the order (c), (a), (b) with the thresholds of `which_explanation` (within 20% of the
# value obtained; a shortfall over 20% in states farther from the data than its own; ‖ψ‖ below
# half; a critic alone still rising at its end leaves (c) open), the numbers at this profile
# support: {glue:text}`06-gap.answer`. (One seed, one critic:
# the claim that one of the three explains the gap {glue:text}`06-critic-gap-explained`.)

# %% [markdown]
# ## Summary
#
# At profile {glue:text}`06-profile` ({glue:text}`06-seeds` seeds, {glue:text}`06-updates` updates,
# this project's dataset), each of the thesis's offline targets, with its uncertainty over seeds:
#
# - the CVaR agent speeds in at most half the steps of the Mean agent
#   ({glue:text}`06-cvar-speeds-less.cvar` against {glue:text}`06-cvar-speeds-less.mean` per
#   episode): {glue:text}`06-cvar-speeds-less`;
# - its CVaR_0.1 is above the Mean agent's ({glue:text}`06-cvar-tail-above-mean.cvar` against
#   {glue:text}`06-cvar-tail-above-mean.mean`): {glue:text}`06-cvar-tail-above-mean`; and above
#   behaviour cloning's ({glue:text}`06-cvar-tail-above-bc.bc`): {glue:text}`06-cvar-tail-above-bc`;
# - the Mean agent returns at least as much as behaviour cloning
#   ({glue:text}`06-mean-above-bc.mean` against {glue:text}`06-mean-above-bc.bc`,
#   P = {glue:text}`06-mean-above-bc.p` [{glue:text}`06-mean-above-bc.p-low`,
#   {glue:text}`06-mean-above-bc.p-high`]): {glue:text}`06-mean-above-bc`;
# - without its behaviour model the same critic and actor return
#   {glue:text}`06-pooled.ddacvar-no-vae.mean`, and that their critics overestimate
#   {glue:text}`06-no-vae-critic-overestimates`.
#
# The thesis's numbers (on D4RL's data, after 200,000 updates) stand beside this project's in the
# table of section 4; here the CVaR agent returns {glue:text}`06-cvar-mean-above-mean-agent.cvar`
# and the Mean agent {glue:text}`06-cvar-mean-above-mean-agent.mean` (that the CVaR agent's mean
# is the higher
# {glue:text}`06-cvar-mean-above-mean-agent`). Against the {glue:text}`06-data.bound` a policy
# holding just under 4 m/s could at most earn in {glue:text}`06-data.episode-steps` steps, that
# every agent stays below half {glue:text}`06-agents-below-half-the-bound`; the chapter calls no
# agent mean-optimal. The
# Mean agent learns from data that speed in {glue:text}`06-data.share` % of their steps, within λ
# of what they do. The differences in scale have three sources this project cannot remove: its
# dataset is its own (normalised score {glue:text}`06-data.score` against D4RL's 40), the budget
# at quick is a tenth of O-RAAC's 200,000 updates, and a few seeds give wide intervals.

# %%
# NBVAL_CHECK_OUTPUT
print("dataset:", DATA_ID, len(BASE) > 0, BASE.obs_dim, BASE.act_dim)
print("grid:", len(GRID), "runs; records:", len(RESULTS["records"]))
print("agents:", sorted({r["agent"] for r in RESULTS["records"]}))
print("relabel seeds:", sorted({r["relabel_seed"] for r in RESULTS["records"]}))
print("checks:", [c["target"] for c in CHECKS])
print("claims:", sorted(c.name for c in CLAIMS))
