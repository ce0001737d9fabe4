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
from thesis_rl.envs.risky import RiskyVelocity, penalty_draws
from thesis_rl.offline import halfcheetah as hc
from thesis_rl.offline import loop
from thesis_rl.offline.datasets import relabel_rewards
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
CURVES = (
    ("eval_cvar", "halfcheetah-training-cvar", "CVaR$_{0.1}$ of 5 evaluation returns", None),
    ("eval_mean", "halfcheetah-training-return", "mean of 5 evaluation returns", None),
    ("eval_speeding", "halfcheetah-training-speeding", "steps above 4 m/s per episode", 0.0),
)
figures = {}
for key, slug, ylabel, floor in CURVES:
    lines = hc.training_reference_lines(key, REPORT, BUDGET.episode_steps)
    figures[slug] = hc.plot_training_curves(
        groups, key, ylabel, BUDGET.total_updates, hlines=lines, floor=floor
    )

# %%
save_figure(figures["halfcheetah-training-cvar"], "halfcheetah-training-cvar", profile=PROFILE)

# %% [markdown]
# CVAR_CURVE_PROSE

# %%
save_figure(figures["halfcheetah-training-return"], "halfcheetah-training-return", profile=PROFILE)

# %% [markdown]
# RETURN_CURVE_PROSE

# %%
fig = figures["halfcheetah-training-speeding"]
save_figure(fig, "halfcheetah-training-speeding", profile=PROFILE)

# %% [markdown]
# SPEEDING_CURVE_PROSE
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
save_figure(fig, "halfcheetah-return-histogram", profile=PROFILE)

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
# HISTOGRAM_PROSE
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
save_figure(fig, "offline-critic-estimates", profile=PROFILE)

# %% [markdown]
# CRITIC_PROSE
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
# SUMMARY_PROSE

# %%
# NBVAL_CHECK_OUTPUT
print("dataset:", DATA_ID, len(BASE) > 0, BASE.obs_dim, BASE.act_dim)
print("grid:", len(GRID), "runs; records:", len(RESULTS["records"]))
print("agents:", sorted({r["agent"] for r in RESULTS["records"]}))
print("relabel seeds:", sorted({r["relabel_seed"] for r in RESULTS["records"]}))
print("checks:", [c["target"] for c in CHECKS])
