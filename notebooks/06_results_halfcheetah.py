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
# 1. makes the risky task and the dataset: a TD3 behaviour policy trained here to D4RL's medium
#    level, rolled out into a local Minari dataset and relabelled with the fine; its returns and
#    forward velocities, `halfcheetah-dataset`;
# 2. trains O-DDACVaR with α = 1 (**Mean**) and α = 0.1 (**CVaR**) and the plain offline baseline
#    (**offline-td3**) over several seeds;
# 3. follows training: `halfcheetah-training-cvar` (thesis 6.8 [5.8]), `halfcheetah-training-return`
#    (6.9 [5.9]) and `halfcheetah-training-speeding` (6.10 [5.10]);
# 4. evaluates the final policies on 500 episodes of 200 steps, `halfcheetah-return-histogram`
#    (6.11 [5.11]), sets them beside the finished thesis's numbers, checks the reproduction targets
#    and writes `results/halfcheetah.json`.
#
# The task lives in `thesis_rl.envs.risky`, the datasets in `thesis_rl.offline.datasets` and
# `thesis_rl.offline.generate`, the loop in `thesis_rl.offline.loop`, and this chapter's grid,
# records, checks and plots in `thesis_rl.offline.halfcheetah`. Datasets are cached under `datasets/` and runs under
# `runs/`, so a second run of the chapter only re-plots.

# %% tags=["parameters"]
import os

PROFILE = os.environ.get("THESIS_RL_PROFILE", "quick")
SEED = 0

# %%

import torch
from IPython.display import Markdown, display

from thesis_rl.budgets import halfcheetah_budget
from thesis_rl.display import show_source
from thesis_rl.envs.risky import RiskyVelocity, penalty_draws
from thesis_rl.offline import generate, loop
from thesis_rl.offline import halfcheetah as hc
from thesis_rl.offline.datasets import relabel_rewards
from thesis_rl.paths import runs_root
from thesis_rl.plots import save_figure, use_style

torch.set_num_threads(1)  # the runs are single-threaded; the second worker uses the other core
use_style()
BUDGET = halfcheetah_budget(PROFILE)
print(BUDGET)


# %% [markdown]
# ## 1. The risky task
#
# HalfCheetah-v5 rewards forward speed and charges a little for effort:
# $r_t = v_t - 0.1\,\lVert a_t \rVert^2$, with $v_t$ the forward velocity over the step. The thesis
# adds a random fine: when $v_t > 4$, the step's reward drops by 100 with probability 0.05. A step
# at speed 5 then pays about $5 - 100 \cdot 0.05 = 0$ in expectation, no more than a step at speed
# 0, and its lower tail is far worse. Whether running fast pays depends on how many fines an
# episode can afford, which is a question about the tail of the return. The wrapper draws one uniform
# number per step, fined or not, so the fines of a seeded episode do not depend on the policy's
# speed elsewhere; the same law labels the dataset.

# %%
display(show_source(penalty_draws))
show_source(RiskyVelocity.step)

# %% [markdown]
# ## 2. The dataset
#
# The thesis trains on D4RL's `halfcheetah-medium`: a million transitions of a SAC policy trained
# to about a third of expert level (return about 4770). Nothing is downloaded here, so the project
# makes its own counterpart. A TD3 agent is trained online on the plain HalfCheetah until a
# noise-free 1000-step evaluation lands in [3500, 5500]. It is then rolled out with Gaussian action
# noise (σ = 0.1) in 1000-step episodes, storing the MuJoCo state and the forward velocity of every
# step. The quick profile keeps 200,000 transitions, full a million. A D4RL file or a Minari dataset
# can be used instead (`thesis_rl.offline.datasets.load_dataset`).

# %%
display(show_source(generate.generate_medium_dataset))
DATA_ID, BASE, REPORT = hc.chapter_dataset(PROFILE)
display(Markdown(hc.dataset_table(DATA_ID, REPORT)))

# %%
fig = hc.plot_dataset(BASE)
save_figure(fig, "halfcheetah-dataset", profile=PROFILE)

# %% [markdown]
# The policy stops at the first evaluation in the range, so it is a fragile one: rolled out with
# noise, some episodes stumble, and the dataset's mean return falls below the stopping
# evaluation (compare the table's two returns). The data are therefore a little weaker than
# D4RL's medium data, whose normalised score is about 40. More than half of the logged steps are
# faster than 4 m/s: the behaviour policy knows nothing of the fine.
#
# The scores follow D4RL's normalisation, $100\,(R - R_{\text{random}})/(R_{\text{expert}} -
# R_{\text{random}})$ with $R_{\text{random}} = -280.2$ and $R_{\text{expert}} = 12135$.
#
# The logged rewards are the plain ones. The thesis's fines are drawn onto them afterwards, from
# each step's stored forward velocity, with the env's own law and a fixed seed (O-RAAC re-simulated
# each step in MuJoCo; `relabel_rewards` does so when a dataset stores no velocity):

# %%
display(show_source(relabel_rewards))
TRAIN_DATA = loop.training_dataset(hc.halfcheetah_grid(PROFILE, DATA_ID, base=BASE)[0], BASE)
fined = TRAIN_DATA.extras["fined"]
speeding = TRAIN_DATA.extras["speeding"]
print(
    f"speeding steps: {speeding.mean():.1%} of the dataset; fined: {fined.mean():.2%} of all "
    f"steps, {fined[speeding].mean():.2%} of the speeding ones (the law says 5%)"
)

# %% [markdown]
# ## 3. The agents and the grid
#
# Every run uses O-RAAC's halfcheetah-medium settings: batch 128, γ = 0.99, N = N' = 32 levels for
# the critic and K = 8 for the actor, Adam 1e-3 (critic) and 1e-4 (actor), soft updates 0.005,
# the actor every second step, λ = 0.5. The VAE is trained first and frozen (chapter 05). The
# budget is the profile's; at quick that is 20,000 updates per run, a tenth of O-RAAC's 200,000,
# which is what fits on two cores.

# %%
GRID = hc.halfcheetah_grid(PROFILE, DATA_ID, base=BASE)
print(f"{len(GRID)} runs:", [(hc.agent_label(c), c.seed) for c in GRID])
print(GRID[0].agent_config)
RUNS = loop.run_offline_grid(GRID, workers=BUDGET.workers, root=runs_root(PROFILE), progress=True)
groups = hc.metrics_by_agent(RUNS)

# %% [markdown]
# ## 4. Training
#
# Every 1000 updates each policy runs 5 noise-free episodes of 200 steps on the risky task (the
# thesis's schedule). The curves show the mean over seeds ± 1 std; with only 5 episodes an
# evaluation's CVaR_0.1 is its worst episode, so that curve is noisy.

# %%
for key, slug, ylabel in (
    ("eval_cvar", "halfcheetah-training-cvar", "CVaR$_{0.1}$ of 5 evaluation returns"),
    ("eval_mean", "halfcheetah-training-return", "mean of 5 evaluation returns"),
    ("eval_speeding", "halfcheetah-training-speeding", "steps above 4 m/s per episode"),
):
    fig = hc.plot_training_curves(groups, key, ylabel, BUDGET.total_updates)
    save_figure(fig, slug, profile=PROFILE)

# %% [markdown]
# ## 5. The final policies
#
# Each final policy runs the thesis's final evaluation, 500 noise-free episodes of 200 steps on the
# risky task (seeds apart from those of training). The histogram pools the episodes of all seeds.

# %%
RESULTS = hc.results_from_runs(RUNS, PROFILE, REPORT)
path = hc.write_results(RESULTS)
print("results written to", path.relative_to(path.parents[1]))
display(Markdown(hc.results_table(RESULTS)))

# %%
fig = hc.plot_final_histogram(hc.final_returns(RUNS))
save_figure(fig, "halfcheetah-return-histogram", profile=PROFILE)

# %% [markdown]
# ## 6. Reproduction targets
#
# The thesis's claim, read as three checks on the means over seeds: the CVaR agent speeds in at
# most half as many steps as the Mean agent; its CVaR_0.1 is higher than the Mean agent's; and
# O-DDACVaR's Mean agent returns at least as much as the plain offline baseline.

# %%
CHECKS = hc.reproduction_checks(RESULTS)
display(Markdown(hc.checks_table(CHECKS)))

# %% [markdown]
# The finished thesis reports 220.75 / −131.77 (mean / CVaR_0.1) for the Mean agent and 238.18 /
# 130.63 for the CVaR agent on D4RL's dataset, after 200,000 updates. The tables above are this
# profile's measurement on this project's dataset; the README quotes the quick profile's.

# %%
# NBVAL_CHECK_OUTPUT
print("dataset:", DATA_ID, len(BASE) > 0, BASE.obs_dim, BASE.act_dim)
print("grid:", len(GRID), "runs; records:", len(RESULTS["records"]))
print("agents:", sorted({r["agent"] for r in RESULTS["records"]}))
print("checks:", [c["target"] for c in CHECKS])
