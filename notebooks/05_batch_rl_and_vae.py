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
# 1. draws the agent as a diagram (figure `oddacvar-diagram`, thesis Fig. 4.1);
# 2. shows on a task small enough to solve by hand why a plain off-policy actor-critic goes wrong
#    on fixed data (extrapolation error, figure `offline-extrapolation-toy`);
# 3. makes the HalfCheetah dataset that chapter 06 learns from, and describes it (figure
#    `halfcheetah-dataset`);
# 4. builds the behaviour model, a conditional variational auto-encoder (eqs. 5.1–5.2), trains it on
#    that dataset and asks whether it uses its latent (figures `vae-training`, `vae-decoded-actions`);
# 5. adds the perturbation actor, with the actor's objective and the critic's target written next to
#    the functions that compute them;
# 6. and reads `ODDACVaR.update`, the whole update, step by step.
#
# Chapter 06 trains the agents on the dataset and reads their results. Networks and losses live in
# `thesis_rl.nets` and `thesis_rl.agents.offline`, the dataset's generator in
# `thesis_rl.offline.generate`, the training loop in `thesis_rl.offline.loop`, this chapter's
# figures in `thesis_rl.offline.plots` and its one-state task in `thesis_rl.toys.extrapolation`. The
# dataset and the VAE are cached under `datasets/` and `runs/`.

# %% tags=["parameters"]
import os

PROFILE = os.environ.get("THESIS_RL_PROFILE", "quick")
SEED = 0

# %%

import numpy as np
import torch
from IPython.display import Markdown, display

from thesis_rl.agents import DDACVaR, DDACVaRConfig, ODDACVaR, ODDACVaRConfig
from thesis_rl.agents.common import speed_setup
from thesis_rl.agents.ddacvar import iqn_td_target
from thesis_rl.agents.offline import (
    behaviour_target_action,
    gaussian_kl,
    perturbation_actor_loss,
    vae_loss,
)
from thesis_rl.claims import write_claims
from thesis_rl.display import glue, glue_claim, show_source, show_table
from thesis_rl.nets import VAE, PerturbationActor
from thesis_rl.offline import generate, loop
from thesis_rl.offline import halfcheetah as hc
from thesis_rl.offline import plots as offline_plots
from thesis_rl.offline.behaviour import finished_behaviour_run, load_behaviour_agent
from thesis_rl.paths import runs_root
from thesis_rl.plots import save_figure, use_style
from thesis_rl.toys import extrapolation

torch.set_num_threads(1)  # the VAE trains single-threaded, as every run of the grid does
speed_setup()
use_style()

TOY_UPDATES = {"smoke": 40, "quick": 4000, "full": 10_000}[PROFILE]
TOY_SEEDS = {"smoke": 1, "quick": 3, "full": 5}[PROFILE]
DECODE_STATES = {"smoke": 200, "quick": 5000, "full": 20_000}[PROFILE]
SPREAD_STATES = {"smoke": 100, "quick": 2000, "full": 5000}[PROFILE]


# %% [markdown]
# ## 1. O-DDACVaR at a glance
#
# Three networks learn from minibatches of the dataset. The VAE learns which actions the data
# contain in each state. The actor does not choose actions from scratch: it takes the VAE's
# proposal $\hat a$ and shifts it by at most $\lambda$ towards a higher CVaR of the critic. The IQN
# critic learns the return distribution as in chapter 03, except that the next action in its
# target is a perturbed VAE proposal too, so the target never asks about actions far from the
# data. Target copies of the critic and the actor follow by soft updates. In the diagram every
# arrow means "is an input of"; each box names the loss its network is trained on.

# %%
fig = offline_plots.plot_oddacvar_diagram()
_ = save_figure(fig, "oddacvar-diagram", profile=PROFILE)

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
# actions the data do contain, and the error compounds through the discount ({cite:t}`fujimoto2019bcq`
# call it extrapolation error; {cite:t}`kumar2019bear`, bootstrapping error).
#
# A task small enough to check by hand shows it. There is one state, which always returns to
# itself, and an action $a \in [-1, 1]$ with reward $r(a) = 1 - 2a^2 + \varepsilon$. A policy that
# always plays $a$ is worth exactly $Q(a) = (1 - 2a^2)/(1 - \gamma)$; the best action is 0. The
# dataset was logged by a narrow behaviour policy around $a = -0.6$:

# %%
display(show_source(extrapolation.bandit_dataset))
GAMMA_TOY = 0.9
TOY = dict(behaviour_mean=-0.6, behaviour_std=0.05)
toy_data = extrapolation.bandit_dataset(n=2000, **TOY, seed=SEED)
print(
    f"{len(toy_data)} transitions; actions {toy_data.actions.mean():.3f} ± "
    f"{toy_data.actions.std():.3f}; exact value of the data's action: "
    f"{extrapolation.bandit_value(TOY['behaviour_mean'], GAMMA_TOY):.2f}, of the best action: "
    f"{extrapolation.bandit_value(0.0, GAMMA_TOY):.2f}"
)

# %% [markdown]
# We train two agents on it, both with the same IQN critic: DDACVaR without a behaviour model
# (its tanh actor with TD3's target smoothing, risk-neutral; chapter 06's "DDACVaR-no-VAE") and
# O-DDACVaR with α = 1. The networks are
# small (the task has one state), and O-DDACVaR uses BCQ's perturbation λ = 0.05: this dataset's
# actions span a band of about two behaviour stds either side of their mean ($2\sigma = 0.1$), far
# narrower than HalfCheetah's, where the thesis uses λ = 0.5.
# Every few updates we record the action each policy plays, its critic's estimate of that
# action's value, and the exact value.

# %%
display(show_source(extrapolation.extrapolation_study))
small = dict(gamma=GAMMA_TOY, critic_hidden=64, actor_hidden=(64, 64))
toy_agents = {
    "DDACVaR-no-VAE": lambda s: DDACVaR(1, 1, DDACVaRConfig(**small), seed=s, device="cpu"),
    "O-DDACVaR": lambda s: ODDACVaR(
        1, 1, ODDACVaRConfig(**small, vae_hidden=(64, 64), perturbation=0.05), seed=s, device="cpu"
    ),
}
studies = {
    label: [
        extrapolation.extrapolation_study(
            make(s), toy_data, TOY_UPDATES, max(TOY_UPDATES // 40, 1), s
        )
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
colors = {
    "DDACVaR-no-VAE": hc.AGENT_COLORS["DDACVaR-no-VAE"], "O-DDACVaR": hc.AGENT_COLORS["Mean"],
}  # fmt: skip
fig = extrapolation.plot_extrapolation_toy(studies, GAMMA_TOY, **TOY, colors=colors)
_ = save_figure(fig, "offline-extrapolation-toy", profile=PROFILE)

# %%
CLAIMS = extrapolation.extrapolation_claims(studies, **TOY, perturbation=0.05, profile=PROFILE)
for claim in CLAIMS:
    glue_claim(claim, digits=2)
glue("toy-seeds", TOY_SEEDS)
glue("toy-updates", TOY_UPDATES)
glue("toy-edge", extrapolation.bandit_value(1.0, GAMMA_TOY))
show_table([(c.sentence, c.verdict, c.detail) for c in CLAIMS], ("claim", "verdict", "seeds"))

# %% [markdown]
# At this profile ({glue:text}`toy-seeds` seeds, {glue:text}`toy-updates` updates) the VAE-free
# actor's final actions lie between {glue:text}`05-no-vae-leaves-data.action-min` and
# {glue:text}`05-no-vae-leaves-data.action-max`; that it leaves the data in every seed
# {glue:text}`05-no-vae-leaves-data`. The edge of the action box, $a = 1$, is worth exactly
# {glue:text}`toy-edge`. That its critic overestimates the value of the action it plays in every
# seed {glue:text}`05-no-vae-overestimates` (final estimates
# {glue:text}`05-no-vae-overestimates.estimate-min` to
# {glue:text}`05-no-vae-overestimates.estimate-max` against exact values
# {glue:text}`05-no-vae-overestimates.true-min` to {glue:text}`05-no-vae-overestimates.true-max`):
# nothing in the data says what an action far from them is worth, and each TD target feeds an
# optimistic guess back in. That O-DDACVaR's actor stays within λ of the data
# {glue:text}`05-constrained-stays-near-data` (final actions
# {glue:text}`05-constrained-stays-near-data.action-min` to
# {glue:text}`05-constrained-stays-near-data.action-max`, worth
# {glue:text}`05-constrained-stays-near-data.true-min` to
# {glue:text}`05-constrained-stays-near-data.true-max` exactly), and that its critic does not
# overestimate {glue:text}`05-constrained-no-overestimate` (estimates
# {glue:text}`05-constrained-no-overestimate.estimate-min` to
# {glue:text}`05-constrained-no-overestimate.estimate-max`): its critic starts near zero, and the
# soft targets close the gap slowly at $\gamma = 0.9$. O-DDACVaR gives up the better actions that
# lie outside the data, since it cannot know they are better.
#
# ## 3. The dataset: a medium SAC policy's sampled actions
#
# The thesis trains on D4RL's `halfcheetah-medium` ({cite:t}`fu2020d4rl`): a million transitions logged by
# a SAC agent ({cite:t}`haarnoja2018sac`) that was stopped at about a third of expert level, with
# actions *sampled* from its stochastic policy. Its mean return is about 4770, a D4RL-normalised
# score of about 40, where the score is $100\,(R - R_{\text{random}})/(R_{\text{expert}} -
# R_{\text{random}})$ with $R_{\text{random}} = -280.2$ and $R_{\text{expert}} = 12135$. Nothing is
# downloaded here, so this project makes its counterpart by the same recipe:
#
# - a SAC agent (`thesis_rl.agents.sac`, learned temperature, twin critics) is trained online on
#   the plain HalfCheetah-v5;
# - every 5000 steps, ten 1000-step episodes of the policy *as it will collect the data*, actions
#   sampled, are scored; training stops at the first evaluation whose mean return lies within
#   normalised scores 38 to 42, the middle of the 35–45 that makes a dataset "medium";
# - the stopped policy is rolled out, actions sampled, in 1000-step episodes, storing the MuJoCo
#   state and the forward velocity of every step; 200,000 transitions at profile quick, a million at
#   full, in a local Minari dataset.
#
# A D4RL file or a Minari dataset can take its place (`thesis_rl.offline.datasets.load_dataset`).

# %%
display(show_source(generate.generate_medium_dataset))
DATA_ID, BASE, REPORT = hc.chapter_dataset(PROFILE)
display(Markdown(hc.dataset_table(DATA_ID, REPORT)))
BEHAVIOUR = REPORT.get("behaviour") or {}
glue("data-episodes", REPORT["episodes"])
glue("data-mean-return", REPORT["mean_return"], digits=0)
glue("data-speeding", 100 * REPORT["speeding_share"], digits=0)
glue("behaviour-return", BEHAVIOUR.get("final_eval_return"), digits=0)
glue("behaviour-steps", f"{BEHAVIOUR.get('steps', 0):,}")

# %%
fig = offline_plots.plot_dataset(BASE)
_ = save_figure(fig, "halfcheetah-dataset", profile=PROFILE)

# %% [markdown]
# The left panel holds the episode returns of the data, the right the forward velocity of each
# logged step with the speed limit of chapter 06's risky task. The behaviour policy knows nothing
# of the fine that chapter 06 adds, so a large share of its steps is above 4 m/s.
#
# How widely does the behaviour policy spread its actions in one state? That spread decides how
# much room the data leave an offline agent, and whether a behaviour model has anything to model
# beyond the mean action. For the SAC policy it can be measured directly: draw many actions in
# each of a sample of the data's states and take their standard deviation per coordinate.

# %%
behaviour = load_behaviour_agent(finished_behaviour_run(PROFILE, root=runs_root(PROFILE)))
spread = offline_plots.behaviour_action_spread(behaviour.sample_act, BASE, SPREAD_STATES, seed=SEED)
print("behaviour policy's std of the actions in a state, per coordinate (mean over states):")
print(np.round(spread.mean(axis=0), 3), "- overall", round(float(spread.mean()), 3))
print(
    f"(state, coordinate) pairs whose action variance exceeds 0.125: {np.mean(spread**2 > 0.125):.1%}"
)
per_coordinate = spread.mean(axis=0)
glue("spread-mean", float(spread.mean()), digits=2)
glue("spread-min", float(per_coordinate.min()), digits=2)
glue("spread-max", float(per_coordinate.max()), digits=2)

# %% [markdown]
# At this profile the dataset holds {glue:text}`data-episodes` episodes with a mean return of
# {glue:text}`data-mean-return`, a normalised score of {glue:text}`05-dataset-medium.score` against
# D4RL medium's 40; that it is a medium dataset {glue:text}`05-dataset-medium`. Of its steps,
# {glue:text}`data-speeding`% run faster than 4 m/s. The stopped policy's own evaluation returned
# {glue:text}`behaviour-return` after {glue:text}`behaviour-steps` steps; where the dataset's mean
# is lower, a few of its episodes stumble (the left tail of the histogram). In a state, the SAC
# policy spreads its actions by {glue:text}`spread-mean` per coordinate on average
# ({glue:text}`spread-min` to {glue:text}`spread-max` by coordinate), to be set against the noise
# of $\sigma = 0.1$ that this project's earlier TD3 dataset added. SAC's learned temperature holds
# the policy's entropy at its target $-|A| = -6$, so a medium SAC policy can be nearly
# deterministic too. D4RL's files cannot be read here, so its spread is not measured; this dataset
# was made by the same kind of learner and stopped at the same level.
#
# ## 4. The behaviour model: a conditional VAE
#
# To stay near the data the agent needs a model of $\pi_\beta(a \mid s)$, the behaviour policy that
# logged it. The thesis follows BCQ ({cite:t}`fujimoto2019bcq`) and uses a conditional variational
# auto-encoder ({cite:t}`kingma2014vae`). An encoder maps a pair $(s, a)$ to a Gaussian over a latent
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
# loss MSE + ½·KL, and at decoding time $z \sim \mathcal N(0, I)$ clipped to $[-c, c]$, $c = 0.5$,
# which keeps proposals near the likely actions. At evaluation the thesis decodes at $z = 0$.

# %%
display(show_source(VAE))
display(show_source(gaussian_kl))
show_source(vae_loss)

# %% [markdown]
# The closed form of eq. 5.2 is the KL of `torch.distributions`, coordinate by coordinate:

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
# O-RAAC trains the VAE together with the critic and freezes it once its loss has settled. The
# VAE's loss involves neither the critic nor the actor, so this project trains it first, alone, and
# freezes it for the agent's whole run (`vae_pretrain_updates`): one VAE per seed then serves every
# agent of that seed, and each later update costs a third of a joint one. Its curves:

# %%
GRID = hc.halfcheetah_grid(PROFILE, DATA_ID, base=BASE)
SOFT_T = hc.soft_target_time_constant(hc.AGENT_CONFIG)
RUN_UPDATES = max(c.total_updates for c in GRID)
glue("soft-t", f"{SOFT_T:,.0f}")
glue("run-updates", f"{RUN_UPDATES:,}")
glue("soft-share", 100 * (1 - np.exp(-RUN_UPDATES / SOFT_T)), digits=0)
vae_cfg = loop.VAERunConfig.of(next(c for c in GRID if c.agent == "oddacvar" and c.seed == SEED))
vae_run = loop.train_vae(vae_cfg, BASE, root=runs_root(PROFILE), progress=False)
print(f"dataset {DATA_ID}: {len(BASE)} transitions; VAE run {vae_run.path.name}")
last = vae_run.metrics()[-1]
print(
    f"after {last['update']} updates: reconstruction {last['recon_loss']:.4f}, KL {last['kl']:.2e}"
)
glue("vae-updates", f"{last['update']:,}")
glue("vae-kl", f"{last['kl']:.1e}".replace("-", "−"))

# %%
fig = offline_plots.plot_vae_training(vae_run.metrics())
_ = save_figure(fig, "vae-training", profile=PROFILE)

# %% [markdown]
# **When does the VAE use its latent?** Read the loss as a negative ELBO. MSE + ½·KL, each averaged
# over its coordinates (6 action coordinates, 12 latent ones), is a quarter of
# $\sum_j (a_j - D_j)^2 + \tfrac14 \sum_l \mathrm{KL}_l$, and that is, up to a constant, the
# negative ELBO of a Gaussian decoder whose variance $\sigma_D^2$ satisfies
# $1/(2\sigma_D^2) = 4$: $\sigma_D^2 = 0.125$. A latent coordinate pays for itself only if what it
# tells the decoder about the action removes more squared error, in units of $2\sigma_D^2$, than it
# costs in KL. For a linear Gaussian model the answer is exact: the latent is used in a direction
# only where the data's variance there exceeds $\sigma_D^2$, and collapses to the prior elsewhere
# ({cite:t}`lucas2019elbo`). Here the relevant variance is that of the action *given the state*: the
# spread measured above. SAC's sampled actions spread far more than the Gaussian noise of σ = 0.1
# that this project's earlier TD3 dataset added, but the printed share says how often a
# coordinate's variance in a state clears $\sigma_D^2$, and the KL curve says what the VAE made of
# it.
#
# Are the decoded actions like the dataset's? For a sample of the dataset's states we compare, per
# action coordinate, the actions in the data with the VAE's samples $D(s, z)$ and its mode
# $D(s, 0)$. Where the latent is unused, samples and mode coincide and both sit in the middle of
# each state's actions, so their histograms are narrower than the data's.

# %%
vae = loop.load_vae(vae_run, BASE.obs_dim, BASE.act_dim)
data_actions, decoded, mode = offline_plots.decoded_actions(vae, BASE, DECODE_STATES, SEED)
print("mean |D(s, 0) − a| per coordinate:", np.round(np.abs(mode - data_actions).mean(axis=0), 3))
print("std of a − D(s, 0) per coordinate:", np.round((data_actions - mode).std(axis=0), 3))
print("std of D(s, z) − D(s, 0) per coordinate:", np.round((decoded - mode).std(axis=0), 4))
residual_std = (data_actions - mode).std(axis=0)
sample_std = (decoded - mode).std(axis=0)
VAE_CLAIMS = offline_plots.vae_claims(REPORT, spread, last["kl"], residual_std, sample_std, PROFILE)
for claim in VAE_CLAIMS:
    glue_claim(claim)
CLAIMS_FILE = write_claims([*CLAIMS, *VAE_CLAIMS], PROFILE)
glue("residual-std-min", float(residual_std.min()), digits=2)
glue("residual-std-max", float(residual_std.max()), digits=2)
glue("sample-std", float(sample_std.mean()), digits=3)
show_table(
    [(c.sentence, c.verdict, c.detail) for c in VAE_CLAIMS], ("claim", "verdict", "evidence")
)

# %% [markdown]
# On this dataset {glue:text}`05-spread-mostly-below-decoder-variance.share`% of the (state,
# coordinate) pairs have an action variance above $\sigma_D^2$; that this is fewer than half
# {glue:text}`05-spread-mostly-below-decoder-variance`. The KL term ended at {glue:text}`vae-kl`
# after {glue:text}`vae-updates` updates (seed 0). The residual of the data about the VAE's mode,
# printed above, has a standard deviation of {glue:text}`residual-std-min` to
# {glue:text}`residual-std-max` per coordinate; that its variance lies below $\sigma_D^2$ in every
# coordinate {glue:text}`05-residual-below-decoder-variance`. Where it does, by the argument above
# the latent is not worth its KL. That the latent stays unused (KL below $10^{-3}$, samples within
# $\epsilon = 0.05$ of the mode) {glue:text}`05-latent-unused`. A VAE with an unused latent acts as
# a deterministic behaviour clone $D(s)$, and O-DDACVaR is that clone plus the
# actor's trust region of ±λ.

# %%
fig = offline_plots.plot_decoded_actions(data_actions, decoded, mode)
_ = save_figure(fig, "vae-decoded-actions", profile=PROFILE)

# %% [markdown]
# The histograms show how the data's actions spread in each coordinate: where a SAC policy's means
# sit deep in tanh's saturation, its sampled actions are nearly bang-bang and pile up at ±1. The
# VAE's samples differ from its mode by {glue:text}`sample-std` per coordinate on average (a
# standard deviation); where the latent is unused, samples and mode coincide, and BCQ's clipping
# of the latent and the thesis's $z = 0$ at evaluation change nothing.
#
# ## 5. The perturbation actor and the critic's target
#
# A VAE proposal is an action the data would plausibly contain, but it knows nothing of reward or
# risk. The actor adds a bounded correction,
#
# $$\pi(s, \hat a) = \mathrm{clip}\big(\hat a + \lambda\,\tanh f_\omega(s, \hat a),\, -1,\, 1\big),
#   \qquad \hat a = D(s, z),\ z \sim \mathcal N(0, I) \text{ clipped to } [-c, c],$$
#
# and $f_\omega$ is trained like the DDACVaR actor: it ascends the sampled distorted expectation
# of the critic at the perturbed proposal (thesis eq. 3.13),
#
# $$J(\omega) = \frac1K \sum_{k=1}^{K} Z\big(s, \pi(s, \hat a); \tau_k\big), \qquad
#   \tau_k \sim U[0, \alpha], \tag{actor}$$
#
# with no gradient into the VAE's proposal. With λ = 0 the agent imitates the data; with λ = 2 it
# can reach any action, and the constraint is gone. The thesis and O-RAAC use λ = 0.5 on
# HalfCheetah (BCQ's default is λ = 0.05).

# %%
display(show_source(PerturbationActor))
show_source(perturbation_actor_loss)

# %% [markdown]
# The critic's target keeps the next action on the data as well: the *target* actor perturbs a
# VAE proposal at the next state,
#
# $$y_j = r + \gamma\,(1 - d)\; Z'\big(s', \pi'(s', D(s', z')); \tau'_j\big), \qquad
#   z' \sim \mathcal N(0, I) \text{ clipped}, \quad \tau'_j \sim U[0, 1],\ j = 1..N', \tag{target}$$
#
# and the critic minimises the quantile-Huber loss between its $Z(s, a; \tau_i)$ at the data's
# action and these $N'$ targets, as online (chapter 03). `behaviour_target_action` computes the
# next action; DDACVaR's own `iqn_td_target` takes it and builds $y$.

# %%
display(show_source(behaviour_target_action))
show_source(iqn_td_target)

# %% [markdown]
# ## 6. The update, step by step
#
# `ODDACVaR.update` is one gradient step of the whole agent on a minibatch $(s, a, r, s', d)$:

# %%
show_source(ODDACVaR.update)

# %% [markdown]
# In order:
#
# 1. **VAE** (only while it trains): one step on MSE + ½·KL. In this project's runs the VAE was
#    trained beforehand and frozen, so the branch is skipped; in O-RAAC's joint schedule it runs
#    until `VAEStopper` sees the loss settle.
# 2. **Levels**: $N$ levels $\tau_i$ for the online critic and $N'$ levels $\tau'_j$ for the
#    target, uniform on [0, 1], fresh for every sample of the batch.
# 3. **Next action**: the target actor's perturbation of a VAE proposal at $s'$ (equation
#    *target*).
# 4. **Target**: $y_j$ from the target critic at that action; no gradient flows into it.
# 5. **Critic**: one Adam step on the quantile-Huber loss of $Z(s, a; \tau_i) - y_j$ over all
#    pairs $(i, j)$.
# 6. **Actor and targets**, every `policy_delay` = 2 critic steps: one Adam step on minus the
#    sampled CVaR at the perturbed proposal (equation *actor*, $K = 8$ levels in $[0, \alpha]$),
#    the critic held fixed; then the soft updates $\theta' \leftarrow \tau\theta + (1 - \tau)\theta'$
#    of the target critic and actor with $\tau = 0.005$.
#
# The slow targets set how fast the critic's estimates can move. The targets take a fraction τ of
# the way every second update, and each of their moves carries only the share $1 - \gamma$ of the
# remaining gap into the value (the rest is the discounted future the target itself supplies). A
# critic that starts at zero therefore approaches its fixed point roughly as $1 - e^{-n/T}$ with
# $T = d/(\tau(1 - \gamma))$, here with $d = 2$, $\tau = 0.005$ and $\gamma = 0.99$:
# {glue:text}`soft-t` updates. After the {glue:text}`run-updates` updates of chapter 06's runs at
# this profile it should be about {glue:text}`soft-share`% of the way there. Chapter 06 checks this
# prediction against the trained critics.
#
# ## What to take from this chapter
#
# - Offline, an actor that maximises its critic finds the critic's extrapolation errors, and
#   bootstrapping spreads them; the one-state task tests it against exact values.
# - A behaviour model that proposes in-distribution actions, and a bounded perturbation of its
#   proposals, keep the critic's targets on the data. The price is that actions the data never
#   tried stay out of reach.
# - Whether the VAE models more than the mean action depends on the data: its latent is worth using
#   only where the actions in a state vary more than its implied decoder variance,
#   $\sigma_D^2 = 0.125$.
# - The risk-averse part is unchanged from the online agent: the same IQN critic and the same
#   distorted-expectation actor loss, applied to the perturbed proposal.

# %%
# NBVAL_CHECK_OUTPUT
print("toy dataset:", len(toy_data), "transitions, behaviour", TOY)
print(
    "exact values:",
    extrapolation.bandit_value(np.array([-0.6, 0.0, 1.0]), GAMMA_TOY).round(3).tolist(),
)
print(
    "dataset:",
    DATA_ID,
    BASE.obs_dim,
    BASE.act_dim,
    "behaviour learner:",
    REPORT["behaviour"]["learner"],
)
print(f"soft-target time constant: {hc.soft_target_time_constant(hc.AGENT_CONFIG):,.0f} updates")
print("KL closed form matches torch.distributions:", gap < 1e-5)
