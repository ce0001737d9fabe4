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
# faster than 4 m/s is fined 100 with probability 0.05 at every such step, so the fastest gait is
# also the riskiest. The agent sees only a fixed dataset logged by a "medium" policy, one that runs
# well but does not know about the fine, and must learn from it a policy whose worst episodes are
# as good as possible. This chapter
#
# 1. defines the risky task and draws its fines onto chapter 05's dataset, a new draw per seed;
# 2. trains four agents over several seeds: O-DDACVaR with α = 1 (**Mean**) and α = 0.1
#    (**CVaR**), behaviour cloning (**BC**), the bar offline RL is judged against, and DDACVaR
#    without its behaviour model (**DDACVaR-no-VAE**), the VAE's ablation;
# 3. follows training: `halfcheetah-training-cvar` (thesis 6.8 [5.8]), `halfcheetah-training-return`
#    (6.9 [5.9]) and `halfcheetah-training-speeding` (6.10 [5.10]);
# 4. evaluates the final policies on 500 episodes of 200 steps, `halfcheetah-return-histogram`
#    (6.11 [5.11]), and sets them beside the finished thesis's numbers;
# 5. compares what each critic believes with what its policy obtains, `offline-critic-estimates`;
# 6. checks the reproduction targets, writes `results/halfcheetah.json`, and sums up.
#
# The task lives in `thesis_rl.envs.risky`, the loop in `thesis_rl.offline.loop`, and this
# chapter's grid, records, checks and plots in `thesis_rl.offline.halfcheetah`. Runs are cached
# under `runs/`, so a second run of the chapter only re-plots. Every ± below is the sample standard
# deviation over seeds (ddof = 1).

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
from thesis_rl.display import show_source, show_table
from thesis_rl.envs.relabel import relabel_rewards
from thesis_rl.envs.risky import RiskyVelocity, penalty_draws
from thesis_rl.offline import halfcheetah as hc
from thesis_rl.offline import loop
from thesis_rl.paths import runs_root
from thesis_rl.plots import save_figure, use_style
from thesis_rl.risk import cvar

torch.set_num_threads(1)  # the runs are single-threaded; the second worker uses the other core
use_style()
BUDGET = halfcheetah_budget(PROFILE)
print(BUDGET)


# %% [markdown]
# ## 1. The risky task and the relabelled data
#
# HalfCheetah-v5 rewards forward speed and charges a little for effort:
# $r_t = v_t - 0.1\,\lVert a_t \rVert^2$, with $v_t$ the forward velocity over the step. The thesis
# adds a random fine: when $v_t > 4$, the step's reward drops by 100 with probability 0.05. In
# expectation a step above the limit costs $100 \cdot 0.05 = 5$, and it gains at most $v_t - 4$
# over a step at the limit, so unless the cheetah can run faster than 9 m/s, speeding does not
# pay even for a risk-neutral agent: the mean-optimal policy hardly speeds either. What the fine
# changes for the tail is larger still: ten steps above the limit in a 200-step episode are fined
# at least once with probability $1 - 0.95^{10} \approx 40\%$. The wrapper draws one uniform number
# per step, fined or not, so the fines of a seeded episode do not depend on the policy's speed
# elsewhere.

# %%
display(show_source(penalty_draws))
show_source(RiskyVelocity.step)

# %% [markdown]
# The dataset is chapter 05's: 1000-step episodes of a medium SAC policy's sampled actions, with
# the plain rewards and each step's forward velocity. The fines are drawn onto its rewards from the
# stored velocities with the env's own law (O-RAAC re-simulated each step in MuJoCo;
# `relabel_rewards` does so when a dataset stores no velocity). Each seed of the grid draws its own
# fines (`relabel_seed = seed`), so the spread over seeds includes the luck of the draw.

# %%
DATA_ID, BASE, REPORT = hc.chapter_dataset(PROFILE)
display(Markdown(hc.dataset_table(DATA_ID, REPORT)))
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
# 0.005, the actor every second step, λ = 0.5, the VAE trained first and frozen (chapter 05).
# DDACVaR-no-VAE has the same IQN critic and a plain tanh actor with TD3's target smoothing,
# risk-neutral. Behaviour cloning regresses a tanh policy of the actor's size onto the data's
# actions and ignores the rewards:

# %%
show_source(bc_loss)

# %% [markdown]
# Every agent sees the same number of minibatches of 128 and is evaluated on the same schedule.
# The budget is the profile's; at quick that is 20,000 updates per run, a tenth of O-RAAC's
# 200,000, which is what fits on two cores.

# %%
print(f"{len(GRID)} runs:", [(hc.agent_label(c), c.seed) for c in GRID])
RUNS = loop.run_offline_grid(GRID, workers=BUDGET.workers, root=runs_root(PROFILE), progress=True)
groups = hc.metrics_by_agent(RUNS)

# %% [markdown]
# ## 3. Training
#
# Every 1000 updates each policy runs 5 noise-free episodes of 200 steps on the risky task (the
# thesis's schedule). The curves show the mean over seeds ± 1 std; with only 5 episodes an
# evaluation's CVaR_0.1 is its worst episode, so that curve is noisy. Dotted lines mark the
# finished thesis's final levels (on D4RL's data, after 200,000 updates) and, for speeding, the
# dataset's own rate.

# %%
fig = hc.plot_training_curves(
    groups, "eval_cvar", "CVaR$_{0.1}$ of 5 evaluation returns", BUDGET.total_updates,
    hlines=hc.training_reference_lines("eval_cvar", REPORT, BUDGET.episode_steps),
)  # fmt: skip
_ = save_figure(fig, "halfcheetah-training-cvar", profile=PROFILE)

# %% [markdown]
# The CVaR agent's tail separates from the rest within 2000 updates: at profile quick (seeds 0–2)
# its CVaR_0.1 of the evaluation episodes sits between about 330 and 400 for most of training and
# ends near 250, above the thesis's final 130.63. The Mean agent's stays between about −150 and
# 70, around the thesis's −131.77; behaviour cloning's swings between −600 and 180, and the
# VAE-free agent's drifts down to −120 as its cheetah stops moving.

# %%
fig = hc.plot_training_curves(
    groups, "eval_mean", "mean of 5 evaluation returns", BUDGET.total_updates,
    hlines=hc.training_reference_lines("eval_mean", REPORT, BUDGET.episode_steps),
)  # fmt: skip
_ = save_figure(fig, "halfcheetah-training-return", profile=PROFILE)

# %% [markdown]
# The mean returns tell the same story: the CVaR agent runs at about 400 to 430 for most of
# training, then falls to about 290 in the last 2000 updates (seeds 0 and 1 end lower, seed 2
# holds); the Mean agent and behaviour cloning stay between about 30 and 330, mostly below the
# thesis's 220.75; DDACVaR-no-VAE ends near −117.

# %%
fig = hc.plot_training_curves(
    groups, "eval_speeding", "steps above 4 m/s per episode", BUDGET.total_updates,
    hlines=hc.training_reference_lines("eval_speeding", REPORT, BUDGET.episode_steps), floor=0.0,
)  # fmt: skip
_ = save_figure(fig, "halfcheetah-training-speeding", profile=PROFILE)

# %% [markdown]
# Behaviour cloning speeds like the data: about 155 of 200 steps against the dataset's 168, and
# the fines that come with them (at 5% per step, about 8 per episode) are why its returns swing so
# widely. The CVaR agent stops speeding within 3000 updates and stays at about 0. The Mean agent
# starts near 8 steps and drifts up to about 30, with a band that spans 0 to 70 over its seeds: its
# actor may move at most λ = 0.5 from the proposals of a behaviour model of data that speed in 84%
# of their steps, and nothing in its objective pushes it away from the fast ones faster than the
# fines in its critic's targets do. The VAE-free agent never reaches 4 m/s.
#
# ## 4. The final policies
#
# Each final policy runs the thesis's final evaluation, 500 noise-free episodes of 200 steps on the
# risky task (seeds apart from those of training). The table gives, per agent, the mean over seeds
# of each seed's statistic; the results file keeps every seed's record.

# %%
RESULTS = hc.results_from_runs(RUNS, PROFILE, REPORT)
path = hc.write_results(RESULTS)
print("results written to", path.relative_to(path.parents[1]))
display(Markdown(hc.results_table(RESULTS)))

# %%
RETURNS = hc.final_returns(RUNS)
fig = hc.plot_final_histogram(RETURNS)
_ = save_figure(fig, "halfcheetah-return-histogram", profile=PROFILE)

# %% [markdown]
# The histogram pools the 500 episodes of every seed, so its legend gives the mean and the CVaR of
# the pooled returns. The mean of the pooled returns equals the mean over seeds of the seeds'
# means, but the CVaR does not: the worst 10% of the pooled episodes come mostly from the seeds
# with the worse tails, so the pooled CVaR lies below the mean of the per-seed CVaRs whenever the
# seeds differ. Both are printed here:

# %%
show_table(
    [(label, f"{r.mean():.1f}", f"{cvar(r, hc.ALPHA):.1f}",
      f"{np.mean([x['cvar_0.1'] for x in RESULTS['records'] if x['agent'] == label]):.1f}")
     for label, r in RETURNS.items()],
    ("agent", "pooled mean", "pooled CVaR_0.1", "mean of the per-seed CVaR_0.1"),
)  # fmt: skip

# %% [markdown]
# The CVaR agent's pooled CVaR_0.1, 151.8, is far below the mean of its seeds' CVaRs, 224.2,
# because its seeds differ: seed 2's policy returns 422 on average, seeds 0 and 1 return 223 and
# 196, and the worst tenth of the pooled episodes comes almost all from those two. The Mean
# agent's seeds are closer (pooled −95.3, per seed −88.9 on average), behaviour cloning's closer
# still (−404.7 and −404.3). The left panel shows the thesis's picture: the CVaR agent's returns
# sit to the right of the Mean agent's, and its lower tail is cut off where the Mean agent's
# fined episodes are. Behaviour cloning's histogram is as wide as the fines make it, about 1600
# from end to end; the VAE-free agent's spans only 10, all of it negative: a cheetah that pushes every joint
# to its limit and goes nowhere.
#
# ## 5. What the critics believe
#
# At every evaluation the loop records each critic's mean of $Z(s_0, \pi(s_0))$ at the start states
# of the evaluation episodes: its estimate of the discounted return from there. At the end each run
# also plays 1000-step episodes from fresh start states and compares the critic's estimate with the
# discounted return they obtained (after 1000 steps the missing tail, $\gamma^{1000}$ of a
# stationary value, is below 0.005%). Chapter 05 predicted that a critic starting at zero closes the
# gap to its fixed point as $1 - e^{-n/T}$ with $T = d/(\tau(1 - \gamma))$ = 40,000 updates; the
# figure draws that prediction from 0 to the value obtained. Behaviour cloning has no critic.

# %%
show_table(
    hc.value_check_rows(RUNS),
    ("agent", "seed", "critic's estimate at the start", "discounted return of 1000 steps"),
)
T = hc.soft_target_time_constant(hc.AGENT_CONFIG)
fig = hc.plot_critic_estimates(groups, hc.true_values(RUNS), T)
_ = save_figure(fig, "offline-critic-estimates", profile=PROFILE)

# %% [markdown]
# At profile quick the Mean agent's critics end at 38 on average (27 to 48 over seeds 0–2)
# against the 53 their policies obtain, ahead of the 21 the time constant predicts; their
# estimates grow slowly at first and faster later, unlike the prediction's steady approach, which
# assumes a fixed policy and a critic that fits its target at once; neither holds here. The CVaR
# agent's critics end between −2 and 10 while their policies obtain 127 on average: they underestimate by far
# more than the soft targets explain, and this project has not measured why. Both O-DDACVaR
# critics err from below. The VAE-free critics err from above, and increasingly: their estimates
# reach 117 to 212 while their policies obtain −55 to −60, the extrapolation error of chapter 05's
# one-state task at the scale of HalfCheetah.
#
# ## 6. Reproduction targets
#
# The thesis's claim, read as four checks on the means over seeds: the CVaR agent speeds in at most
# half as many steps as the Mean agent; its CVaR_0.1 is above the Mean agent's and above behaviour
# cloning's; and the Mean agent returns at least as much as behaviour cloning.

# %%
CHECKS = hc.reproduction_checks(RESULTS)
display(Markdown(hc.checks_table(CHECKS)))

# %% [markdown]
# ## Summary
#
# At profile quick (seeds 0–2, 20,000 updates, this project's dataset) the thesis's offline result
# holds on every target:
#
# - the CVaR agent all but stops speeding (0.6 steps per episode against the Mean agent's 25.4)
#   and its CVaR_0.1 is far above the Mean agent's (224.2 against −88.9) and behaviour cloning's
#   (−404.3);
# - the Mean agent returns more than behaviour cloning, 118.6 against 103.4, on the means over
#   seeds; not seed by seed: its seeds 0 and 1 return less than every seed of behaviour cloning,
#   and the margin is seed 2's;
# - without its behaviour model the same critic and actor collapse (−116.9), their critics
#   overestimating as extrapolation error predicts.
#
# What differs from the thesis: its Mean agent returned 220.75 and its CVaR agent 238.18, with
# CVaR_0.1 of −131.77 and 130.63; here the CVaR agent returns more than the thesis's (280.4) and
# the Mean agent less (118.6). A step above the speed limit costs 5 in expectation and gains at
# most $v - 4$, so running fast does not pay on average either; the CVaR agent's higher mean is
# the mean-optimal choice too. The Mean agent does not find it within 20,000 updates because it
# learns from data that speed in 84% of their steps, within λ of what they do. The differences in
# scale have three sources this project cannot remove: its dataset is its own (normalised score
# 39.0 against D4RL's 40, 84% of steps above the limit), the budget is a tenth of O-RAAC's
# 200,000 updates, and three seeds give wide bands.

# %%
# NBVAL_CHECK_OUTPUT
print("dataset:", DATA_ID, len(BASE) > 0, BASE.obs_dim, BASE.act_dim)
print("grid:", len(GRID), "runs; records:", len(RESULTS["records"]))
print("agents:", sorted({r["agent"] for r in RESULTS["records"]}))
print("relabel seeds:", sorted({r["relabel_seed"] for r in RESULTS["records"]}))
print("checks:", [c["target"] for c in CHECKS])
