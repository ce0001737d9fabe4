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
# # The algorithm: deterministic policy gradients with a distributional critic
#
# Chapter 3 of the thesis (§3.1–3.3). DDACVaR is an off-policy actor-critic method: a deterministic
# actor $\mu(x)$ is trained by the deterministic policy gradient, but its critic is an implicit
# quantile network (IQN) that learns the whole return distribution $Z(x, a)$, and the actor climbs a
# *risk measure* of that distribution instead of its mean. This chapter takes the algorithm apart,
# one ingredient at a time, and runs each piece on the Car task of the thesis (§6.1):
#
# 1. the deterministic policy gradient (eq. 3.1), on a hand-made critic whose argmax is known
#    (figure `dpg-quadratic-critic`);
# 2. what DDPG adds around it: the critic's TD target, replay, target networks and soft updates;
# 3. Ornstein–Uhlenbeck exploration noise and its decay from episode to episode (figure `ou-noise`);
# 4. the IQN critic for continuous actions (eqs. 3.2–3.3), trained on Car transitions to evaluate
#    three fixed policies and compared with their exact return distributions (figure
#    `iqn-car-quantiles`);
# 5. the distributional policy gradient (eqs. 3.4–3.6) and risk through distorted levels
#    (eqs. 3.7–3.13): where the actor's levels $\tau$ fall for CVaR and the Wang, CPW and power
#    distortions (figure `actor-tau-samples`), how noisy the sampled objective (3.12) is (figure
#    `risk-estimate-samples`), and which Car policy each risk measure prefers;
# 6. the TD3 ingredients: delayed actor and target updates, soft target updates, and target policy
#    smoothing, with a computed warning about what smoothing does at the Car's speed limit.
#
# Every loss, target and update shown here is a top-level function of `thesis_rl.agents`, shown as
# the formula it computes; the small helpers behind the demos live in `thesis_rl.toys.ddpg_iqn`. A function
# marked `@speed.optimised` is computed during training by a kernel in `thesis_rl.speed` that gives
# the same numbers bit for bit with less work (inside `speed.reference()` the formula itself runs).

# %% tags=["parameters"]
import os

PROFILE = os.environ.get("THESIS_RL_PROFILE", "quick")
SEED = 0

# %%
import dataclasses

import numpy as np
import torch
from IPython.display import display
from torch.nn.utils import parameters_to_vector

from thesis_rl import risk
from thesis_rl.agents import DDACVaR, DDACVaRConfig, OUNoise
from thesis_rl.agents.common import make_target, smoothed_target_action, soft_update, speed_setup
from thesis_rl.agents.ddacvar import (
    actor_taus,
    iqn_critic_loss,
    iqn_td_target,
    risk_actor_loss,
    uniform_taus,
)
from thesis_rl.agents.ddpg import q_actor_loss, q_critic_loss, q_td_target
from thesis_rl.car.loop import CarRunConfig
from thesis_rl.display import show_source
from thesis_rl.envs.car import car_params, full_throttle, rollout_policy, safe_policy
from thesis_rl.envs.car_exact import exact_stats, policy_return_distribution, trajectory
from thesis_rl.nets import Actor, IQNCritic
from thesis_rl.plots import save_figure, use_style
from thesis_rl.quantile import quantile_function, quantile_midpoints
from thesis_rl.toys import ddpg_iqn as demos

torch.set_num_threads(1)  # reproducible CPU results, and room for other work on the machine
speed_setup()
use_style()

DPG_STEPS = {"smoke": 20, "quick": 600, "full": 2_000}[PROFILE]
OU_PATHS = {"smoke": 200, "quick": 5_000, "full": 20_000}[PROFILE]
IQN_TRANSITIONS = {"smoke": 1_000, "quick": 20_000, "full": 50_000}[PROFILE]
IQN_UPDATES = {"smoke": 20, "quick": 5_000, "full": 30_000}[PROFILE]
ACTOR_BATCHES = {"smoke": 2, "quick": 50, "full": 200}[PROFILE]
ESTIMATE_REPS = {"smoke": 500, "quick": 20_000, "full": 100_000}[PROFILE]
SMOOTH_DRAWS = {"smoke": 2_000, "quick": 100_000, "full": 1_000_000}[PROFILE]
MC_EPISODES = {"smoke": 500, "quick": 20_000, "full": 100_000}[PROFILE]


# %% [markdown]
# ## The Car and two reference policies
#
# The Car (thesis §6.1, preset `draft`) starts at rest at $x = 0$ and must reach $x = 2$; its action
# is an acceleration $a \in [-1, 1]$, each transition costs 10, arriving pays 270, and every
# transition that ends above the speed limit $v = 1$ is fined 20 with probability $P = 0.2$. Two
# deterministic policies recur below. *Full throttle* ($a = 1$) arrives after $T = 20$ transitions,
# 10 of them too fast; the *safe* policy accelerates to $v = 1$ and cruises, arriving after 25
# transitions without ever speeding. A deterministic policy drives one trajectory, and its return
# $270 - 10T - 20K$ with $K \sim \mathrm{Binomial}(n, P)$ is known exactly:

# %%
PARAMS = car_params("draft", penalty_prob=0.2)
ALPHA = 0.1
POLICIES = {"full throttle": full_throttle, "safe": safe_policy(PARAMS)}
LAWS = {name: policy_return_distribution(fn, PARAMS) for name, fn in POLICIES.items()}
for name, fn in POLICIES.items():
    traj = trajectory(fn, PARAMS)
    mean, tail = exact_stats(*LAWS[name], ALPHA)
    print(
        f"{name:13s}: T = {traj['T']}, speeding transitions n = {traj['n']}, "
        f"mean {mean:.2f}, CVaR_0.1 {tail:.2f}"
    )

# %% [markdown]
# ## 3.1.1 The deterministic policy gradient
#
# With a deterministic policy $a = \mu_\theta(x)$ the performance of the target policy, averaged over
# the states a behaviour policy $\beta$ visits, is
# $J_\beta(\mu_\theta) = \int \rho^\beta(x)\, Q^\mu(x, \mu_\theta(x))\, dx$, and its gradient
# ({cite:t}`silver2014dpg`, dropping the term in $\nabla_\theta Q^{\mu_\theta}$ as {cite:t}`degris2012offpac`
# justify) is
#
# $$\nabla_\theta J_\beta(\mu_\theta) \approx \mathbb E_{x\sim\rho^\beta}\Big[\nabla_\theta
# \mu_\theta(x)\, \nabla_a Q^\mu(x, a)\big|_{a=\mu_\theta(x)}\Big]. \tag{3.1}$$
#
# Two factors: how the critic's value changes with the action at the actor's choice, and how the
# actor's choice changes with its weights. No integral over actions is needed, which is why a
# deterministic actor needs fewer samples than a stochastic one, and because $\mu$ is deterministic
# the critic can be learned off-policy without importance weights. In code the whole of eq. 3.1 is
# one line, the DDPG actor loss $-\mathrm{mean}_x\, Q(x, \mu(x))$, whose autograd gradient is the
# product of the two factors:

# %%
display(show_source(q_actor_loss))
show_source(demos.dpg_gradient)

# %% [markdown]
# A critic with a known answer makes the gradient visible. `QuadraticCritic` scores an action by
# $Q(x, a) = -\tfrac12 (a - a^*(x))^2$ with $a^*(x) = \tfrac12(1 - v)$ ("accelerate in proportion to
# the gap to the speed limit"), so $\nabla_a Q = -(a - a^*(x))$. We check that the gradient built
# from the two factors of eq. 3.1 is the autograd gradient of the actor loss, then let Adam climb it
# with a small tanh actor on 256 Car states.

# %%
show_source(demos.QuadraticCritic)

# %%
torch.manual_seed(SEED)
quad = demos.QuadraticCritic(gain=0.5)
rng = np.random.default_rng(SEED)
dpg_obs = torch.as_tensor(
    np.stack([rng.uniform(0, 2, 256), rng.uniform(0, 1.5, 256)], axis=1), dtype=torch.float32
)  # (256, 2)
dpg_actor = Actor(2, 1, hidden=(32,))
two_factors = demos.dpg_gradient(dpg_actor, quad, dpg_obs)
dpg_actor.zero_grad()
q_actor_loss(dpg_actor, quad, dpg_obs).backward()
dpg_gap = max(
    float((g + p.grad).abs().max())
    for g, p in zip(two_factors, dpg_actor.parameters(), strict=True)
)
print(f"largest difference between eq. 3.1 and autograd of the actor loss: {dpg_gap:.1e}")

v_grid = torch.linspace(0.0, 1.5, 61)
line_obs = torch.stack([torch.ones_like(v_grid), v_grid], dim=1)  # (61, 2) at x = 1
with torch.no_grad():
    mu_before = dpg_actor(line_obs)[:, 0].numpy()
    grad_before = quad.action_gradient(line_obs, dpg_actor(line_obs))[:, 0].numpy()
probe_obs = torch.tensor([[1.0, 0.0], [1.0, 0.5], [1.0, 1.2]])
dpg_run = demos.train_actor_dpg(dpg_actor, quad, dpg_obs, probe_obs, n_steps=DPG_STEPS, lr=3e-3)
with torch.no_grad():
    mu_after = dpg_actor(line_obs)[:, 0].numpy()
print(
    f"mean Q(x, mu(x)) before {dpg_run['objective'][0]:.4f}, after {dpg_run['objective'][-1]:.4f}"
)

# %%
fig = demos.plot_dpg_quadratic_critic(
    v_grid, mu_before, mu_after, grad_before, quad, probe_obs, dpg_run
)
_ = save_figure(fig, "dpg-quadratic-critic", profile=PROFILE)

# %% [markdown]
# ## DDPG: a learned critic, replay and target networks
#
# In DDPG ({cite:t}`lillicrap2016ddpg`) the critic is learned too, by regression on a bootstrapped target
# $y = r + \gamma (1 - d)\, Q'(x', \mu'(x'))$ built with slowly moving copies $Q'$, $\mu'$ of the two
# networks. The copies follow the online networks by Polyak averaging,
# $\theta' \leftarrow \text{polyak}\cdot\theta + (1 - \text{polyak})\,\theta'$, so the target changes
# a little per update instead of jumping with every gradient step. Minibatches come from a replay
# buffer of past transitions $(x, a, r, x', d)$ drawn uniformly, which breaks the correlation of
# consecutive steps and lets every transition be reused (our `ReplayBuffer` is a seeded ring buffer).

# %%
display(show_source(q_td_target))
display(show_source(q_critic_loss))
show_source(soft_update)

# %% [markdown]
# With the online network held fixed, each soft update shrinks the distance from target to online
# weights by exactly the factor $1 - \text{polyak}$, so after $k$ updates it is $(1-\text{polyak})^k$
# of what it was: at the agent's rate 0.005 (from the O-RAAC code) a target needs about 140 updates
# to close half the gap and about 920 to close 99% of it.

# %%
POLYAK = DDACVaRConfig().polyak
torch.manual_seed(SEED)
online, target_net = Actor(2, 1, (16,)), Actor(2, 1, (16,))


def weight_distance(a, b):
    """Euclidean distance between two networks' weight vectors."""
    with torch.no_grad():
        return float(
            (parameters_to_vector(a.parameters()) - parameters_to_vector(b.parameters())).norm()
        )


d0 = weight_distance(online, target_net)
for _ in range(100):
    soft_update(online, target_net, POLYAK)
soft_ratio = weight_distance(online, target_net) / d0
print(
    f"after 100 soft updates: distance ratio {soft_ratio:.6f}, (1 - polyak)^100 = {(1 - POLYAK) ** 100:.6f}"
)
print(
    f"half-life {np.log(0.5) / np.log(1 - POLYAK):.0f} updates, 99% after {np.log(0.01) / np.log(1 - POLYAK):.0f}"
)

# %% [markdown]
# ## Exploration: Ornstein–Uhlenbeck noise with a per-episode decay
#
# A deterministic actor does not explore by itself, so the behaviour policy adds noise:
# $a = \mathrm{clip}(\mu(x) + \epsilon_t, -1, 1)$. DDPG and the thesis use an Ornstein–Uhlenbeck
# process, a mean-reverting random walk whose samples are correlated in time (useful for
# momentum-like tasks such as the Car), $\epsilon_{t+1} = \epsilon_t - \theta\,\epsilon_t + \sigma_e\,
# \xi_t$ with $\xi_t \sim \mathcal N(0, 1)$, $\theta = 0.15$ and $\sigma = 0.3$. The thesis shrinks
# the noise exponentially over training; here its scale is $\sigma_e = \sigma\cdot
# \text{decay}^{e}$ in episode $e$ (`CarRunConfig.ou_decay`), and the process restarts at zero with
# every episode.

# %%
display(show_source(OUNoise))
show_source(demos.ou_marginal_std)

# %% [markdown]
# Started at zero, its state after $k$ steps is a sum of $k$ independent Gaussians, with standard
# deviation $\sigma_e\sqrt{(1 - \rho^{2k})/(1 - \rho^2)}$, $\rho = 1 - \theta$; it approaches
# $\sigma_e/\sqrt{1-\rho^2} \approx 1.90\,\sigma_e$ within about ten steps. The Car's episodes
# last 20–40 steps under sensible policies, so early in training, at $\sigma = 0.3$, the noise has a
# standard deviation of about 0.57 for most of every episode, on actions that live in $[-1, 1]$.

# %%
RUN = CarRunConfig()
OU_EPISODES = [0, 100, 300]
OU_STEPS = 40
ou = demos.ou_episode_paths(
    OU_EPISODES, OU_STEPS, OU_PATHS, RUN.ou_theta, RUN.ou_sigma, RUN.ou_decay, seed=SEED
)  # (3, 40, OU_PATHS)
ou_std = ou.std(axis=2)  # (3, 40)
k_steps = np.arange(1, OU_STEPS + 1)
ou_closed = {
    e: RUN.ou_sigma * RUN.ou_decay**e * demos.ou_marginal_std(RUN.ou_theta, 1.0, k_steps)
    for e in OU_EPISODES
}
print("std after 40 steps, sampled vs closed form:")
for i, e in enumerate(OU_EPISODES):
    print(f"  episode {e:3d}: {ou_std[i, -1]:.3f} vs {ou_closed[e][-1]:.3f}")

# %%
fig = demos.plot_ou_noise(ou, OU_EPISODES, ou_closed)
_ = save_figure(fig, "ou-noise", profile=PROFILE)

# %% [markdown]
# ## 3.1.2 The distributional critic
#
# DDACVaR replaces $Q(x, a)$ by an implicit quantile network $Z(x, a; \tau)$: for a level
# $\tau \in [0, 1]$ it outputs the $\tau$-quantile $F^{-1}_{Z(x,a)}(\tau)$ of the return, so feeding
# it $\tau \sim U[0, 1]$ produces samples of the return distribution. For continuous actions the
# network embeds state and action into a feature $\psi(x, a)$, embeds the level with cosines,
# $\phi(\tau) = \mathrm{ReLU}(W[\cos(\pi i \tau)]_{i=0}^{15} + b)$, and reads the quantile off their
# product, $Z(x, a; \tau) = f(\psi(x, a) \odot \phi(\tau))$; $\psi$ is computed once per sample and
# shared by all its levels. For two sets of levels $\tau_i, \tau'_j \sim U[0, 1]$ the sampled TD error
# (target policy $\mu'$, target critic $Z'$) is
#
# $$\delta^{\tau_i, \tau'_j} = r + \gamma\, Z'(x', \mu'(x'); \tau'_j) - Z(x, a; \tau_i), \tag{3.2}$$
#
# and the critic minimises the quantile-regression loss of chapter 4 (eq. 4.17, with the Huber
# smoothing $\rho^\kappa$) over all $N \times N'$ pairs,
#
# $$\mathcal L(x, a, r, x') = \frac{1}{N'} \sum_{i=1}^{N} \sum_{j=1}^{N'}
# \rho^\kappa_{\tau_i}\big(\delta^{\tau_i, \tau'_j}\big). \tag{3.3}$$
#
# (The draft writes the normalisation as $1/N$; with $N = N' = 32$ the two agree, and the code
# follows the IQN paper: sum over $i$, mean over $j$ and over the batch.)

# %%
display(show_source(IQNCritic))
display(show_source(iqn_td_target))
show_source(iqn_critic_loss)

# %% [markdown]
# The shapes on a minibatch of $B = 4$ Car transitions, with the agent's $N = N' = 32$:

# %%
cfg = DDACVaRConfig()
torch.manual_seed(SEED)
gen = torch.Generator().manual_seed(SEED)
small_buffer = demos.collect_transitions(
    demos.noisy_policy(POLICIES["safe"], 0.3, seed=SEED), PARAMS, 200, seed=SEED
)
batch = small_buffer.sample(4)
critic, actor = IQNCritic(2, 1), Actor(2, 1)
taus = uniform_taus(4, cfg.n_taus, gen)  # (B, N)
tau_primes = uniform_taus(4, cfg.n_tau_primes, gen)  # (B, N')
td_target = iqn_td_target(make_target(critic), make_target(actor), batch, tau_primes, cfg.gamma)
pred = critic(batch.obs, batch.act, taus)  # (B, N)
pairwise = td_target.unsqueeze(1) - pred.unsqueeze(2)  # (B, N, N'): delta of eq. 3.2
shape_report = {
    "obs": tuple(batch.obs.shape),
    "taus": tuple(taus.shape),
    "Z(x,a;taus)": tuple(pred.shape),
    "targets": tuple(td_target.shape),
    "TD errors": tuple(pairwise.shape),
}
print(shape_report, "loss", f"{float(iqn_critic_loss(critic, batch, taus, td_target)):.2f}")

# %% [markdown]
# ### The critic on the Car: learning the return distribution of a fixed policy
#
# To see the critic alone, freeze the actor: give the TD target a fixed policy $\mu$ and the critic
# learns $Z^\mu$ by exactly the updates DDACVaR makes (`evaluate_policy_iqn`). The data come from a
# behaviour policy, $\mu$ plus Gaussian noise of std 0.3 (the OU noise's $\sigma$), so the learning is
# off-policy as in the agent. We do this for the two reference policies and for a third, *cautious*
# one that cruises at $v = 0.9$, just under the limit (27 transitions, never fined, return 0), and
# compare the learned quantile function at the start state, $Z(x_0, \mu(x_0); \tau)$, with the exact
# one.
#
# The choices of this demo, each for a reason:
#
# - $\gamma = 1$: the Car is episodic, the thesis reports undiscounted returns, and the exact laws
#   above are undiscounted.
# - Rewards scaled by 0.01 inside the target (the agent's `reward_scale`), and $\kappa = 0.01$ in
#   those units: the thesis's $\kappa = 1$ in return units, far below the gap of 20 between the atoms
#   of the return, so the loss stays in its quantile regime and not in its quadratic core, whose
#   minimiser is an expectile.
# - Faster target tracking (polyak 0.05) than the agent's 0.005, so that values propagate back along
#   the 20–27 transitions of an episode within a short run.
# - The goal moved from 2.0 to 1.95. In the draft preset full throttle and the safe policy arrive
#   *exactly* at $x = 2$, a knife edge: any slightly smaller action costs a whole extra transition
#   (−10), and a smooth critic that averages across the edge is biased low. With 5 cm of slack all
#   three policies keep their arrival times, speeding counts and exact return laws.

# %%
show_source(demos.evaluate_policy_iqn)

# %%
IQN_PARAMS = dataclasses.replace(PARAMS, x_goal=1.95)
IQN_CONFIG = DDACVaRConfig(gamma=1.0, reward_scale=0.01, kappa=0.01, polyak=0.05, target_noise=0.0)
IQN_ACTORS = {
    "full throttle": demos.ConstantActor(1.0),
    "safe (cruise at 1)": demos.SafeActor(IQN_PARAMS),
    "cautious (cruise at 0.9)": demos.SafeActor(IQN_PARAMS, cruise_speed=0.9),
}
iqn_laws, iqn_critics, iqn_losses = {}, {}, {}
for name, target_actor in IQN_ACTORS.items():
    policy = demos.torch_policy_fn(target_actor)
    iqn_laws[name] = policy_return_distribution(policy, IQN_PARAMS)
    data = demos.collect_transitions(
        demos.noisy_policy(policy, 0.3, seed=SEED), IQN_PARAMS, IQN_TRANSITIONS, seed=SEED
    )
    iqn_critics[name], iqn_losses[name] = demos.evaluate_policy_iqn(
        data, target_actor, IQN_CONFIG, IQN_UPDATES, seed=SEED
    )
levels = quantile_midpoints(200)
iqn_curves = {}
for name, target_actor in IQN_ACTORS.items():
    x0 = torch.tensor([[IQN_PARAMS.x0, IQN_PARAMS.v0]])
    a0 = target_actor(x0)[0].numpy()
    learned = demos.critic_quantiles(iqn_critics[name], x0[0].numpy(), a0, levels, 0.01)
    exact = quantile_function(*iqn_laws[name], levels)
    iqn_curves[name] = (learned, exact)
    median = float(np.median(learned))
    print(
        f"{name:24s}: median exact {np.median(exact):6.1f}, critic {median:6.1f}; "
        f"CVaR_0.1 exact {exact_stats(*iqn_laws[name], ALPHA)[1]:6.1f}, "
        f"critic {np.mean(learned[levels < ALPHA]):6.1f}; "
        f"W1 on levels 0.05-0.95: {np.mean(np.abs(learned - exact)[(levels > 0.05) & (levels < 0.95)]):.1f}"
    )

# %%
fig = demos.plot_iqn_car_quantiles(levels, iqn_curves, ALPHA)
_ = save_figure(fig, "iqn-car-quantiles", profile=PROFILE)

# %% [markdown]
# What the three panels show (numbers in the printout above):
#
# - **Full throttle.** The return is a staircase, one step per number of fines $K$, with $K = 2$
#   the most likely (probability 0.30) and $K \ge 5$ in the worst 3%. The critic never saw a
#   return, only single transitions, and bootstrapping from the goal backwards it still recovers
#   the staircase over the middle levels, smoothed because a network smooth in $\tau$ cannot make a
#   vertical step.
# - **Cautious.** A single atom at 0, and over most levels the critic is flat within a few units of
#   it: when the return does not jump under small changes of state and action, the critic gets it
#   right.
# - **Safe.** Also a single atom, at 20, but the critic sits well below it and is spread out. The
#   safe plan cruises *exactly* at the speed limit, and the behaviour noise makes half of the
#   nearby actions speed (fine −20 with probability 0.2). A smooth critic blends the fined and the
#   unfined sides of that edge at every one of the 15 cruising steps, and the blend accumulates
#   along the chain of bootstraps. This is the speed-limit version of the knife edge we removed at
#   the goal, and it cannot be removed: the CVaR-optimal plan lives on it.
#
# In all three, the most extreme levels (the first and last few per cent) drift outward: far
# below the exact lower tail and far above the upper one. The quantile loss fits the lowest level to
# the lowest of the bootstrapped targets, those targets carry the critic's own errors at the next
# state, and with $\gamma = 1$ nothing shrinks them, so each of the 20–27 bootstrap steps pushes the
# extremes a little further out. For a risk-neutral actor this hardly matters; for a CVaR$_{0.1}$
# actor, which looks *only* at the lowest 10% of levels, it matters a great deal: the critic's CVaR of
# the cautious policy, whose return is always 0, is far below zero. Chapter 04 returns to both
# effects when the agents are trained.

# %% [markdown]
# ## The actor: a distributional policy gradient
#
# The mean of the return is the average of its quantiles, $Q(x, a) = \mathbb E[Z(x, a)] =
# \mathbb E_{\tau\sim U[0,1]}[Z(x, a; \tau)]$ (eq. 3.6), so eq. 3.1 can be written with the
# distributional critic,
#
# $$\nabla_\theta J_\beta(\mu_\theta) \approx \mathbb E_{x\sim\rho^\beta}\Big[\nabla_\theta \mu_\theta(x)
# \,\nabla_a Q(x, a)\big|_{a = \mu_\theta(x)}\Big] \tag{3.4}$$
# $$= \mathbb E_{x\sim\rho^\beta}\Big[\nabla_\theta \mu_\theta(x)\, \mathbb E_\tau\big[\nabla_a
# Z(x, a; \tau)\big]\big|_{a = \mu_\theta(x)}\Big], \tag{3.5}$$
#
# estimated with a few sampled levels per state: with $\tau \sim U[0, 1]$ this is the risk-neutral
# "Mean" agent. The gradient flows through the critic into the action only; the critic's weights are
# left alone by the actor's step.
#
# ## 3.2 Risk: distorting the levels
#
# Knowing the whole distribution, the actor can climb something other than its mean. One route is a
# concave utility, $\pi(x) = \arg\max_a \mathbb E[U(Z(x, a))]$ (eq. 3.7); the thesis takes the other
# one, a *distortion risk measure*: reweight the levels before averaging. With a level map
# $\beta: [0, 1] \to [0, 1]$,
#
# $$Q_\beta(x, a) = \mathbb E_{\tilde\tau \sim U[0,1]}\big[Z_{\beta(\tilde\tau)}(x, a)\big], \tag{3.8}$$
#
# the expectation of the distribution whose levels were pushed through $\beta$ ({cite:t}`dhaene2012quantiles`;
# chapter 01 shows the weight $g'$ each measure puts on each level). The target of the thesis is the
# CVaR at the start state,
#
# $$\max_\mu\, \mathrm{CVaR}_\alpha\big[Z(x_0, \mu(x_0))\big], \tag{3.9}$$
#
# and CVaR is the distortion $\beta(\tilde\tau) = \alpha\tilde\tau$: the levels are uniform on
# $[0, \alpha]$, and
#
# $$\mathrm{CVaR}_\alpha(Z) = \int_0^1 F_Z^{-1}(\tau)\, d g(\tau) = \frac1\alpha \int_0^\alpha
# F_Z^{-1}(\tau)\, d\tau, \qquad g(\tau) = \min(\tau/\alpha, 1). \tag{3.10–3.11}$$
#
# Sampling $k$ levels $\hat\tau_i \sim U[0, \alpha]$ turns the integral into an average,
#
# $$\mathrm{CVaR}_\alpha(Z) \approx \frac1k \sum_{i=1}^k Z(x, a; \hat\tau_i), \qquad \hat\tau_i \sim
# U[0, \alpha], \tag{3.12}$$
#
# and the actor follows its gradient,
#
# $$\nabla_\theta J(\mu_\theta) \approx \mathbb E_{x\sim\rho^\beta}\Big[\nabla_\theta \mu_\theta(x)\,
# \nabla_a \frac1k \sum_{i=1}^k Z(x, a; \hat\tau_i)\big|_{a = \mu_\theta(x)}\Big]. \tag{3.13}$$
#
# The draft writes eqs. 3.12–3.13 with an extra factor $1/\alpha$. Since $\hat\tau$ is already
# uniform on $[0, \alpha]$, the plain average is the CVaR (the $1/\alpha$ of eq. 3.11 is the density
# of $\hat\tau$); the extra factor multiplies the objective and its gradient by a constant, 10 for
# $\alpha = 0.1$, which Adam's normalisation all but removes, so the code leaves it out. The other
# distortions of the finished thesis are Wang's ({cite:t}`wang2000distortion`), $\beta(\tilde\tau) = \Phi(\Phi^{-1}(\tilde\tau) +
# \eta)$ with $\eta = -0.75$; the cumulative probability weighting (CPW) of {cite:t}`tversky1992prospect`,
# $\beta(\tilde\tau) = \tilde\tau^\eta / (\tilde\tau^\eta + (1-\tilde\tau)^\eta)^{1/\eta}$ with
# $\eta = 0.71$; and the power map $\beta(\tilde\tau) = 1 - (1 - \tilde\tau)^{1/(1+|\eta|)}$ for
# $\eta = -2 < 0$.

# %%
display(show_source(actor_taus))
display(show_source(risk.level_map))
show_source(risk_actor_loss)

# %% [markdown]
# Where do the actor's levels fall? Each actor step draws $K = 8$ levels for each of the $B = 128$
# states of its minibatch. The histograms pool the levels of several such steps; the curves are
# their exact densities $g'(u)$. CVaR looks only below $\alpha$; Wang and power lean on the lower
# tail but still see all of the distribution. CPW at $\eta = 0.71$ is different: its level map is
# steep at both ends, so the levels it produces crowd into the middle and *both* tails are thinned
# out. In this sampling convention it is not risk-averse in the CVaR sense, and on the Car it ends up
# close to the mean.

# %%
DISTORTIONS = [
    risk.Distortion("neutral"),
    risk.Distortion("cvar", alpha=ALPHA),
    risk.Distortion("wang", eta=-0.75),
    risk.Distortion("cpw", eta=0.71),
    risk.Distortion("power", eta=-2.0),
]
tau_gen = torch.Generator().manual_seed(SEED)
pooled = {
    d.label: torch.cat(
        [
            actor_taus(cfg.batch_size, cfg.n_actor_taus, d, tau_gen).flatten()
            for _ in range(ACTOR_BATCHES)
        ]
    ).numpy()
    for d in DISTORTIONS
}  # label -> (ACTOR_BATCHES * B * K,)
tail_share = {label: float(np.mean(u < ALPHA)) for label, u in pooled.items()}
print("share of actor levels below 0.1:", {k: round(v, 3) for k, v in tail_share.items()})

# %%
fig = demos.plot_actor_tau_samples(pooled, DISTORTIONS)
_ = save_figure(fig, "actor-tau-samples", profile=PROFILE)

# %% [markdown]
# ### Which Car policy does each risk measure prefer?
#
# On the exact return laws the distorted expectations are exact sums over atoms
# (`risk.distorted_expectation`). Full throttle has the better mean, 30 against 20; with $P = 0.2$
# and 10 speeding transitions it is fined 40 on average, and in its worst 10% it is fined more than
# 80, so CVaR$_{0.1}$ prefers the safe policy, whose return is 20 whatever happens.

# %%
show_source(demos.distortion_table)

# %%
table = demos.distortion_table(LAWS, DISTORTIONS)
print(f"{'risk measure':16s} {'full throttle':>14s} {'safe':>8s}   prefers")
for label, row in table.items():
    best = max(row, key=row.get)
    print(f"{label:16s} {row['full throttle']:14.2f} {row['safe']:8.2f}   {best}")

# %% [markdown]
# Wang's distortion and the power map agree with CVaR here, CPW sides with the mean. The actor does
# not see these exact numbers, though: it sees the $K$-sample average of eq. 3.12, which is unbiased
# but noisy. The left panel draws that estimate many times for full throttle with $K = 8$, using the
# exact quantile function in place of a critic; the right panel shows that the spread falls like
# $1/\sqrt K$ for every distortion. CVaR's estimate is the least noisy here because all its levels
# fall where the full-throttle return takes only a few values; the distortions that look at the whole
# distribution inherit its full spread. In the agent the noise is further averaged over the 128
# states of a minibatch, and the critic's own errors come on top.

# %%
show_source(demos.sampled_distorted_expectation)

# %%
cvar_d = DISTORTIONS[1]
ft_values, ft_probs = LAWS["full throttle"]
est_k8 = demos.sampled_distorted_expectation(
    ft_values, ft_probs, cvar_d, k=8, n_reps=ESTIMATE_REPS, seed=SEED
)
ks = np.array([1, 2, 4, 8, 16, 32, 64])
spread = {
    d.label: np.array(
        [
            demos.sampled_distorted_expectation(
                ft_values, ft_probs, d, k=int(k), n_reps=ESTIMATE_REPS, seed=SEED + i
            ).std()
            for i, k in enumerate(ks)
        ]
    )
    for d in DISTORTIONS
}
exact_cvar_ft = table[cvar_d.label]["full throttle"]
above_safe = float(np.mean(est_k8 > table[cvar_d.label]["safe"]))
print(
    f"K = 8: mean estimate {est_k8.mean():.2f} (exact {exact_cvar_ft:.2f}), std {est_k8.std():.2f}"
)
print(
    f"share of K = 8 estimates of full throttle's CVaR_0.1 above the safe policy's 20: {above_safe:.3f}"
)

# %%
fig = demos.plot_risk_estimate_samples(est_k8, exact_cvar_ft, ks, spread, cvar_d.label)
_ = save_figure(fig, "risk-estimate-samples", profile=PROFILE)

# %% [markdown]
# ## 3.3 The TD3 ingredients
#
# The thesis takes two of TD3's three tricks ({cite:t}`fujimoto2018td3`) on top of DDPG's soft target
# updates, all visible in the DDACVaR update below: the critic is updated every step, but the actor
# and both target networks only every `policy_delay = 2` critic steps, so that the actor climbs a
# critic that has had time to settle; the targets follow by soft updates with polyak $= 0.005$; and
# the target action is *smoothed*,
# $a' = \mathrm{clip}(\mu'(x') + \mathrm{clip}(\epsilon, -c, c), -1, 1)$ with
# $\epsilon \sim \mathcal N(0, 0.2^2)$ and $c = 0.5$, so the critic's target averages over nearby
# actions and a sharp, spurious peak of the critic cannot be exploited. (TD3's third trick, twin
# critics, belongs to the scalar-critic baseline `DDPG(td3=True)`.)

# %%
display(show_source(DDACVaR.update))
show_source(smoothed_target_action)

# %% [markdown]
# That update is the thesis's algorithm whole. This project's own options (the static objective, the
# action search, the iterated target, the straight-through actor gradient) are agents of their own
# built from the same functions, in `thesis_rl.agents.options` and `thesis_rl.agents.static`.

# %% [markdown]
# ### Target smoothing at the speed limit
#
# The Car's fine is a step in the next speed at $v' = 1$. A policy that cruises *exactly* at the
# limit, like the safe one, plays $a = 0$ at $v = 1$. Its smoothed target action is $a' =
# \mathrm{clip}(\epsilon, -0.5, 0.5)$, and the transition speeds whenever $a' > 0$ (up to the
# tolerance $10^{-6}$), i.e. with probability $1 - \Phi(10^{-6} / (0.1 \cdot 0.2)) \approx 1/2$. We
# compute it both ways, exactly and by sampling TD3's own `smoothed_target_action`, at three points
# of the safe trajectory:

# %%
show_source(demos.smoothing_speeding_probability)

# %%
safe_actor = demos.SafeActor(PARAMS)
safe_traj = trajectory(POLICIES["safe"], PARAMS)
probe_steps = [5, 9, 15]  # accelerating, the last step before the limit, cruising
probe_states = np.stack([safe_traj["x"][probe_steps], safe_traj["v"][probe_steps]], axis=1)
sampled = demos.smoothing_speeding_fraction(
    safe_actor, probe_states, PARAMS, n_draws=SMOOTH_DRAWS, seed=SEED
)
closed = [
    demos.smoothing_speeding_probability(float(safe_traj["a"][k]), float(safe_traj["v"][k]), PARAMS)
    for k in probe_steps
]
for k, frac, p in zip(probe_steps, sampled, closed, strict=True):
    print(
        f"step {k:2d}: v = {safe_traj['v'][k]:.2f}, a = {safe_traj['a'][k]:+.2f}: "
        f"P(smoothed action speeds) = {p:.5f} exact, {frac:.4f} sampled"
    )
per_step = [
    demos.smoothing_speeding_probability(float(a), float(v), PARAMS)
    for a, v in zip(safe_traj["a"], safe_traj["v"][:-1], strict=True)
]
print(
    f"expected speeding transitions the smoothed target sees along the safe plan: {sum(per_step):.2f} of {safe_traj['T']}"
)

# %% [markdown]
# So the critic's target treats the safe plan as one that speeds on about half of its 15 cruising
# transitions. Because every bootstrap step smooths again, what the critic ends up evaluating is the
# policy "safe plus clipped noise at every step". Rolling that policy out shows what it is worth:

# %%
smoothed_views = {}
for name, fn in POLICIES.items():
    noisy = demos.noisy_policy(fn, 0.2, noise_clip=0.5, seed=SEED)
    returns = rollout_policy(noisy, PARAMS, MC_EPISODES, seed=SEED)["returns"]
    smoothed_views[name] = (float(returns.mean()), float(risk.cvar(returns, ALPHA)))
print(f"{MC_EPISODES} episodes of each policy with clipped N(0, 0.2^2) noise at every step:")
for name, (m, c) in smoothed_views.items():
    exact_m, exact_c = exact_stats(*LAWS[name], ALPHA)
    print(
        f"  {name:13s}: mean {m:6.1f} (noise-free {exact_m:5.1f}), "
        f"CVaR_0.1 {c:6.1f} (noise-free {exact_c:5.1f})"
    )


# %% [markdown]
# The smoothed target evaluates each policy as if it were played with this noise from the second
# action on (the rollouts add it to the first action too, a small difference). Both plans look worse through it, but the safe plan loses far more, because every one of
# its cruising steps sits on the edge of the fine, while full throttle speeds anyway and its noise
# mostly slows it down. Through smoothed targets full throttle comes out ahead of the safe plan in
# the mean *and* in CVaR$_{0.1}$, so a critic that converges to this fixed point steers even a
# CVaR actor toward full throttle. It is one candidate, among those chapter 04 examines, for why the
# risk-averse agent does not find the cruising policy easily: the CVaR-optimal plan lies exactly on
# the edge that the smoothing noise pushes across. The same edge troubles the critic without any
# smoothing, as the IQN demo above showed.

# %%
# NBVAL_CHECK_OUTPUT
print(
    "exact laws (mean, CVaR_0.1):",
    {k: np.round(exact_stats(*v, ALPHA), 4).tolist() for k, v in LAWS.items()},
)
print("distorted expectations (full throttle, safe):")
for label, row in table.items():
    print(f"  {label}: {row['full throttle']:.4f}, {row['safe']:.4f}")
print("eq. 3.1 two factors == autograd:", dpg_gap < 1e-5)
print("soft-update ratio after 100 steps:", round(soft_ratio, 4), round((1 - POLYAK) ** 100, 4))
print(
    "OU std after 40 steps, closed form:", [round(float(ou_closed[e][-1]), 4) for e in OU_EPISODES]
)
print("IQN shapes:", shape_report)
print("smoothing at steps 5, 9, 15, exact:", [round(p, 4) for p in closed])
print("  sampled (seeded):", np.round(sampled, 4).tolist())
print("expected speeding steps seen by smoothed targets:", round(sum(per_step), 4))
print("exact CVaR_0.1 of full throttle:", round(exact_cvar_ft, 4))
