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
# # Batch RL: extrapolation error, the VAE and the perturbation actor
#
# Chapter 5 of the thesis. So far the agent collected its own data: it acted, stored what happened
# in a replay buffer and learned from it, and the buffer kept following the policy as it changed.
# In *batch* (offline) RL the data are fixed beforehand, collected by someone else's policy, and
# the agent may not interact with the environment at all while it learns. That is the situation
# of a robot or a car whose trial and error would be expensive or dangerous: learn from the logs,
# deploy once. The thesis's offline agent, **O-DDACVaR**, keeps the distributional critic and the
# risk-averse actor of the previous chapters and adds a behaviour model. This chapter
#
# 1. draws the agent as a diagram (figure `oddacvar-diagram`, thesis [4.1]);
# 2. shows on a task small enough to solve by hand why a plain off-policy actor-critic goes wrong
#    on fixed data (extrapolation error, figure `offline-extrapolation-toy`);
# 3. builds the behaviour model, a conditional variational auto-encoder (eqs. 5.1–5.2), and trains
#    it on the HalfCheetah dataset (figures `vae-training` and `vae-decoded-actions`);
# 4. adds the perturbation actor that moves the VAE's proposals by at most λ;
# 5. and puts the two agents side by side on HalfCheetah: the critic's estimate against the return
#    the policy actually obtains (figure `offline-critic-estimates`).
#
# The dataset is made by this project (chapter 06 tells how), since no dataset is downloaded here;
# a D4RL file or a Minari dataset can take its place. Networks and losses live in
# `thesis_rl.nets` and `thesis_rl.agents.offline`, the training loop in `thesis_rl.offline.loop`,
# this chapter's figures in `thesis_rl.offline.batch_rl` and its one-state task in
# `thesis_rl.toys.batch_rl`. The HalfCheetah runs it trains are the same as chapter 06's and are
# cached under `runs/`.

# %% tags=["parameters"]
import os

PROFILE = os.environ.get("THESIS_RL_PROFILE", "quick")
SEED = 0

# %%

import numpy as np
import torch
from IPython.display import display

from thesis_rl.agents import DDACVaR, DDACVaRConfig, ODDACVaR, ODDACVaRConfig
from thesis_rl.agents.common import speed_setup
from thesis_rl.agents.offline import (
    behaviour_target_action,
    gaussian_kl,
    perturbation_actor_loss,
    vae_loss,
)
from thesis_rl.budgets import halfcheetah_budget
from thesis_rl.display import show_source, show_table
from thesis_rl.nets import VAE, PerturbationActor
from thesis_rl.offline import batch_rl as br
from thesis_rl.offline import halfcheetah as hc
from thesis_rl.offline import loop
from thesis_rl.paths import runs_root
from thesis_rl.plots import save_figure, use_style
from thesis_rl.toys import batch_rl as toy

torch.set_num_threads(1)  # the runs are single-threaded; the second worker uses the other core
speed_setup()
use_style()

TOY_UPDATES = {"smoke": 40, "quick": 4000, "full": 10_000}[PROFILE]
TOY_SEEDS = {"smoke": 1, "quick": 3, "full": 5}[PROFILE]
DECODE_STATES = {"smoke": 200, "quick": 5000, "full": 20_000}[PROFILE]


# %% [markdown]
# ## 1. O-DDACVaR at a glance
#
# Three networks learn from the same minibatches of the dataset. The VAE learns which actions the
# data contain in each state. The actor does not choose actions from scratch: it takes the VAE's
# proposal $\hat a$ and shifts it by at most $\lambda$ towards a higher CVaR of the critic. The IQN
# critic learns the return distribution as in chapter 03, except that the next action in its
# target is also a perturbed VAE proposal, so the target never asks about actions far from the
# data. Target copies of the critic and the actor follow by soft updates.

# %%
fig = br.plot_oddacvar_diagram()
save_figure(fig, "oddacvar-diagram", profile=PROFILE)

# %% [markdown]
# ## 2. Why fixed data break an off-policy critic
#
# An off-policy critic learns $Q(x, a)$ from the target $r + \gamma\,Q'(x', \mu'(x'))$: the value of
# the *next* action is the critic's own guess at the action the current policy would take. Online,
# a wrong guess is harmless for long. The policy goes where the critic is too optimistic, the data
# from there come back into the buffer, and the critic is corrected. Offline nothing comes back.
# Where the dataset has no actions, the critic's value is whatever its network extrapolates. An
# actor that maximises the critic seeks out exactly those actions, because that is where an
# optimistic error can sit uncorrected. The TD target then copies that error into the values of the
# actions the data do contain, and the error compounds through the discount (Fujimoto et al.
# 2019 call it extrapolation error; Kumar et al. 2019, bootstrapping error).
#
# A task small enough to check by hand shows it. There is one state, which always returns to
# itself, and an action $a \in [-1, 1]$ with reward $r(a) = 1 - 2a^2 + \varepsilon$. A policy that
# always plays $a$ is worth exactly $Q(a) = (1 - 2a^2)/(1 - \gamma)$; the best action is 0. The
# dataset was logged by a narrow behaviour policy around $a = -0.6$:

# %%
display(show_source(toy.bandit_dataset))
GAMMA_TOY = 0.9
TOY = dict(behaviour_mean=-0.6, behaviour_std=0.05)
toy_data = toy.bandit_dataset(n=2000, **TOY, seed=SEED)
print(
    f"{len(toy_data)} transitions; actions {toy_data.actions.mean():.3f} ± "
    f"{toy_data.actions.std():.3f}; exact value of the data's action: "
    f"{toy.bandit_value(TOY['behaviour_mean'], GAMMA_TOY):.2f}, of the best action: "
    f"{toy.bandit_value(0.0, GAMMA_TOY):.2f}"
)

# %% [markdown]
# We train two agents on it, both with the same IQN critic: the plain offline baseline (DDACVaR's
# tanh actor with TD3's target smoothing, risk-neutral) and O-DDACVaR with α = 1. The networks are
# small (the task has one state), and O-DDACVaR uses BCQ's perturbation λ = 0.05: this dataset's
# actions span a band of about ±0.1, far narrower than HalfCheetah's, where the thesis uses 0.5.
# Every few updates we record the action each policy plays, its critic's estimate of that
# action's value, and the exact value.

# %%
display(show_source(toy.extrapolation_study))
small = dict(gamma=GAMMA_TOY, critic_hidden=64, actor_hidden=(64, 64))
toy_agents = {
    "offline-td3": lambda s: DDACVaR(1, 1, DDACVaRConfig(**small), seed=s, device="cpu"),
    "O-DDACVaR": lambda s: ODDACVaR(
        1, 1, ODDACVaRConfig(**small, vae_hidden=(64, 64), perturbation=0.05), seed=s, device="cpu"
    ),
}
studies = {
    label: [
        toy.extrapolation_study(make(s), toy_data, TOY_UPDATES, max(TOY_UPDATES // 40, 1), s)
        for s in range(SEED, SEED + TOY_SEEDS)
    ]
    for label, make in toy_agents.items()
}
show_table(
    [(label, s, f"{r['action'][-1]:+.2f}", f"{r['estimate'][-1]:.2f}", f"{r['true'][-1]:.2f}")
     for label, runs in studies.items()
     for s, r in zip(range(SEED, SEED + TOY_SEEDS), runs, strict=True)],
    ("agent", "seed", "action played", "critic's estimate", "exact value"),
    "lrrrr",
)  # fmt: skip

# %%
colors = {"offline-td3": hc.AGENT_COLORS["offline-td3"], "O-DDACVaR": hc.AGENT_COLORS["Mean"]}
fig = toy.plot_extrapolation_toy(studies, GAMMA_TOY, **TOY, colors=colors)
save_figure(fig, "offline-extrapolation-toy", profile=PROFILE)

# %% [markdown]
# At profile quick (three seeds, 4000 updates) the baseline's actor left the data within a few
# hundred updates and ended at the edge of the action box, $a \approx 1$, worth −10 exactly. Its
# critic rated that action higher the longer it trained. Nothing in the data says what $a = 1$ is
# worth, and each TD target feeds the optimistic guess back in. O-DDACVaR's actor stayed within
# λ of the data, near $a = -0.55$, worth about 3.9. Its critic's estimate rose towards that
# value from below: it starts near zero, and the soft targets close the gap slowly at
# $\gamma = 0.9$. The baseline's error has a sign: it overestimates. O-DDACVaR gives up the
# better actions that lie outside the data, since it cannot know they are better.
#
# ## 3. The behaviour model: a conditional VAE
#
# To stay near the data the agent needs a model of $\pi_\beta(a \mid s)$, the behaviour policy that
# logged it. The thesis follows BCQ (Fujimoto et al. 2019) and uses a conditional variational
# auto-encoder (Kingma & Welling 2014). An encoder maps a pair $(s, a)$ to a Gaussian over a latent
# $z$, $q_\phi(z \mid s, a) = \mathcal N(\mu_\phi(s, a), \sigma_\phi(s, a)^2)$, and a decoder maps
# $(s, z)$ back to an action $D_\theta(s, z)$. Training maximises the evidence lower bound
#
# $$\log p_\theta(a \mid s) \ \ge\ \mathbb E_{q_\phi(z\mid s,a)}\big[\log p_\theta(a \mid s, z)\big]
#   - D_{KL}\big(q_\phi(z \mid s, a)\,\|\,\mathcal N(0, I)\big), \tag{5.1}$$
#
# with a Gaussian decoder, so the first term is a squared reconstruction error, and the KL term of
# two Gaussians in closed form,
#
# $$D_{KL} = \tfrac12 \sum_j \big(\mu_j^2 + \sigma_j^2 - 1 - \log \sigma_j^2\big). \tag{5.2}$$
#
# Sampling $z = \mu + \sigma \odot \varepsilon$, $\varepsilon \sim \mathcal N(0, I)$, keeps the
# reconstruction differentiable in $\phi$ (the reparameterisation trick). BCQ's choices, used here:
# 750-750 networks, a latent of twice the action's size, $\log\sigma$ clamped to $[-4, 15]$, the
# loss MSE + ½·KL, and at decoding time $z \sim \mathcal N(0, I)$ clipped to $\pm 0.5$, which keeps
# proposals near the likely actions. At evaluation the thesis decodes at $z = 0$.

# %%
display(show_source(VAE))
display(show_source(gaussian_kl))
show_source(vae_loss)

# %% [markdown]
# The closed form (5.2) is the KL of `torch.distributions`, coordinate by coordinate:

# %%
g = torch.Generator().manual_seed(SEED)
mu, log_sigma = torch.randn(1000, 12, generator=g), torch.randn(1000, 12, generator=g)
q = torch.distributions.Normal(mu, log_sigma.exp())
p = torch.distributions.Normal(torch.zeros_like(mu), torch.ones_like(mu))
exact = torch.distributions.kl_divergence(q, p)
gap = ((gaussian_kl(mu, log_sigma) - exact).abs() / exact.abs().clamp_min(1.0)).max().item()
print(f"largest relative difference from torch.distributions over 12,000 coordinates: {gap:.1e}")

# %% [markdown]
# ### The VAE on the HalfCheetah dataset
#
# The dataset of this profile is generated (or reused) by `hc.chapter_dataset`; chapter 06 describes
# it. O-RAAC trains the VAE together with the critic and freezes it once its loss has settled. The
# VAE's loss involves neither the critic nor the actor, so this project trains it first, alone,
# and freezes it for the agent's whole run (`vae_pretrain_updates`): one VAE per seed then serves
# both risk levels, and each later update costs a third of a joint one. Its curves:

# %%
DATA_ID, BASE, REPORT = hc.chapter_dataset(PROFILE)
GRID = hc.halfcheetah_grid(PROFILE, DATA_ID, base=BASE)
BUDGET = halfcheetah_budget(PROFILE)
vae_cfg = loop.VAERunConfig.of(next(c for c in GRID if c.agent == "oddacvar" and c.seed == SEED))
vae_run = loop.train_vae(vae_cfg, BASE, root=runs_root(PROFILE), progress=False)
print(f"dataset {DATA_ID}: {len(BASE)} transitions; VAE run {vae_run.path.name}")
last = vae_run.metrics()[-1]
print(
    f"after {last['update']} updates: reconstruction {last['recon_loss']:.4f}, KL {last['kl']:.3f}"
)

# %%
fig = br.plot_vae_training(vae_run.metrics())
save_figure(fig, "vae-training", profile=PROFILE)

# %% [markdown]
# The KL term falls to almost nothing within a few thousand updates. Its encoder has learned to
# put every $(s, a)$ at the prior, and the decoder to ignore $z$. The state alone predicts the
# action well enough (the reconstruction error is a few hundredths per coordinate) that half a
# unit of KL buys less than it costs. So on this dataset the VAE acts as a deterministic behaviour
# clone $D(s)$, and its samples and its mode coincide. BCQ's latent clipping and the thesis's
# $z = 0$ at evaluation then make no difference.
#
# Are the decoded actions like the dataset's? For a sample of the dataset's states we compare, per
# action coordinate, the actions in the data with the VAE's samples $D(s, z)$ and its mode
# $D(s, 0)$. The samples should spread like the data; the mode sits in the middle of each
# state's actions, so its histogram is the narrower one.

# %%
vae = loop.load_vae(vae_run, BASE.obs_dim, BASE.act_dim)
data_actions, decoded, mode = br.decoded_actions(vae, BASE, DECODE_STATES, SEED)
err = np.abs(mode - data_actions).mean(axis=0)
print("mean |D(s, 0) − a| per coordinate:", np.round(err, 3))

# %%
fig = br.plot_decoded_actions(data_actions, decoded, mode)
save_figure(fig, "vae-decoded-actions", profile=PROFILE)

# %% [markdown]
# ## 4. The perturbation actor
#
# A VAE proposal is an action the data would plausibly contain, but it knows nothing of reward or
# risk. The actor adds a bounded correction,
#
# $$\pi(s) = \mathrm{clip}\big(\hat a + \lambda\,\tanh f_\omega(s, \hat a),\, -1,\, 1\big),
#   \qquad \hat a = D(s, z),$$
#
# and $f_\omega$ is trained exactly like the DDACVaR actor: ascend the sampled distorted
# expectation $\frac1K \sum_k Z(s, \pi(s); \tau_k)$, with $\tau_k \sim U[0, \alpha]$ for CVaR
# (thesis eq. 3.13). The critic's next action is the target actor's perturbation of a proposal at
# $s'$. With λ = 0 the agent imitates the data; with λ = 2 it can reach any action, and the
# constraint is gone. The thesis and O-RAAC use λ = 0.5 on HalfCheetah (BCQ's default is 0.05).

# %%
display(show_source(PerturbationActor))
display(show_source(behaviour_target_action))
show_source(perturbation_actor_loss)

# %% [markdown]
# ## 5. On HalfCheetah: what each critic believes, and what it gets
#
# The chapter's grid (the same runs as chapter 06, cached) trains O-DDACVaR at α = 1 and α = 0.1
# and the baseline without a behaviour model on the relabelled dataset. At every evaluation the loop
# records the critic's mean of $Z(s_0, \pi(s_0))$ at the start states of the evaluation episodes,
# and the discounted return those episodes actually collected. The two measure the same thing,
# except that an evaluation episode stops after 200 steps: the obtained value misses
# $\gamma^{200} V(s_{200})$, about 13% of a stationary value. At the end each run also compares
# the estimate with 1000-step episodes, where the missing tail is below 0.005%.

# %%
RUNS = loop.run_offline_grid(GRID, workers=BUDGET.workers, root=runs_root(PROFILE), progress=True)
groups = hc.metrics_by_agent(RUNS)
show_table(
    br.value_check_rows(RUNS),
    ("agent", "seed", "critic's estimate at the start", "discounted return of 1000 steps"),
)

# %%
shown = {k: v for k, v in groups.items() if k in ("offline-td3", "Mean")}
fig = br.plot_critic_estimates(shown, hc.AGENT_COLORS)
save_figure(fig, "offline-critic-estimates", profile=PROFILE)

# %% [markdown]
# Both critics start near zero and are still rising at the end of the quick budget, a tenth of
# O-RAAC's 200,000 updates: the soft targets close the gap to the true value slowly. What
# separates them is the sign of the error. O-DDACVaR's estimates stay below what its policies
# obtain, and with more updates they would keep rising towards it. The baseline's estimates sit
# above a return that is negative. At profile quick (seeds 0–2) its actors ended pressing every
# joint to the limit: the control cost of about 0.58 per step is close to the largest possible,
# 0.6, the cheetah does not move forward, and 200 steps return about −115. Their critics value
# that as highly as O-DDACVaR's critics value a running cheetah. Which joint combinations the
# dataset shows in a given state, the baseline never asks.
#
# Chapter 06 reads the results of these runs.
#
# ## What to take from this chapter
#
# - Offline, an actor that maximises its critic finds the critic's extrapolation errors, and
#   bootstrapping spreads them; the one-state task shows it against exact values.
# - A behaviour model that proposes in-distribution actions, and a bounded perturbation of its
#   proposals, keep the critic's targets on the data. The price is that actions the data never
#   tried stay out of reach.
# - The risk-averse part is unchanged from the online agent: the same IQN critic and the same
#   distorted-expectation actor loss, applied to the perturbed proposal.

# %%
# NBVAL_CHECK_OUTPUT
print("toy dataset:", len(toy_data), "transitions, behaviour", TOY)
print("exact values:", toy.bandit_value(np.array([-0.6, 0.0, 1.0]), GAMMA_TOY).round(3).tolist())
print("grid:", len(GRID), "runs", sorted({hc.agent_label(c) for c in GRID}))
print("KL closed form matches torch.distributions:", gap < 1e-5)
