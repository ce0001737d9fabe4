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
# # Distributional reinforcement learning
#
# Chapter 4 of the thesis. Classical RL learns the *expected* return; distributional RL learns the
# whole law of the return, which is what a risk measure such as CVaR needs. This chapter builds the
# pieces the DDACVaR critic rests on, each one a tested function of `thesis_rl.quantile`:
#
# 1. the return distribution and the distributional Bellman equation (eqs. 4.4–4.7), computed exactly
#    on tiny examples;
# 2. the Wasserstein-1 metric (eq. 4.8), drawn as the area between two CDFs (figure
#    `wasserstein-area`);
# 3. the quantile projection onto $N$ equally weighted atoms at the midpoint levels $\hat\tau_i$
#    (eqs. 4.14–4.16; figure `quantile-projection`);
# 4. the quantile-regression loss and its Huber variant (eq. 4.17; figure `quantile-loss`, thesis
#    figure 4.1 [A.2]);
# 5. quantile-regression TD on a small chain with random rewards (eqs. 4.19–4.21), against the exact
#    return distribution (figures `qrtd-chain` and `qrtd-w1`);
# 6. an implicit quantile network (IQN) fitted by quantile regression to samples of a bimodal mixture
#    (figure `iqn-bimodal`).

# %% tags=["parameters"]
import os

PROFILE = os.environ.get("THESIS_RL_PROFILE", "quick")
SEED = 0

# %%

import numpy as np
import torch
from IPython.display import display

from thesis_rl import quantile as q
from thesis_rl.display import show_source, show_table
from thesis_rl.plots import save_figure, use_style
from thesis_rl.toys import distributional as dist

torch.set_num_threads(1)  # reproducible CPU results, and room for other work on the machine
use_style()

QRTD_EPISODES = {"smoke": 200, "quick": 10_000, "full": 50_000}[PROFILE]
IQN_STEPS = {"smoke": 30, "quick": 3_000, "full": 10_000}[PROFILE]
IQN_SAMPLES = {"smoke": 2_000, "quick": 20_000, "full": 100_000}[PROFILE]


# %% [markdown]
# ## 4.1 The return distribution
#
# A board game: two dice are rolled; one unlucky total sends you to prison at a cost of 2000 CHF,
# any other total pays a salary of 200 CHF. The thesis takes the prison total to have probability
# 1/36, so its expected reward (eq. 4.2) is
# $\mathbb E[R] = \tfrac{1}{36}(-2000) + \tfrac{35}{36}(200) \approx 138.89$ CHF, a number that no
# roll ever pays. (The draft names the total 3, which two of the 36 rolls give, 1+2 and 2+1; a total
# of 2 is the one with probability 1/36, so we use that.) The reward itself has two outcomes, and
# only its distribution shows the rare large loss. We enumerate the 36 equally likely rolls:

# %%
rolls = np.add.outer(np.arange(1, 7), np.arange(1, 7)).ravel()  # (36,) totals of two dice
PRISON_TOTAL = 2
dice_rewards = np.where(rolls == PRISON_TOTAL, -2000.0, 200.0)  # (36,)
dice_values, dice_probs = q.merge_atoms(dice_rewards, np.full(36, 1 / 36))
print("outcomes", dice_values, "with probabilities", dice_probs.round(4))
print("P(total = 3) =", round(float(np.mean(rolls == 3)), 4), "= 2/36")
print("expected reward", round(float(dice_rewards.mean()), 2))

# %% [markdown]
# The *return* $Z^\pi(x, a)$ is the random discounted sum of rewards from $(x, a)$ onward under $\pi$;
# its mean is the usual action value, $Q^\pi(x,a) = \mathbb E[Z^\pi(x,a)]$ (eq. 4.3). It obeys a
# recursion in distribution,
#
# $$Z^\pi(x,a) \overset{D}{=} R(x,a) + \gamma Z^\pi(X', A'), \qquad X' \sim P(\cdot\mid x,a),\;
# A' \sim \pi(\cdot\mid X'), \tag{4.4}$$
#
# where $\overset{D}{=}$ means "has the same law as". Writing $P^\pi Z(x,a) \overset{D}{=} Z(X', A')$
# (eqs. 4.5–4.6), the distributional Bellman operator is
#
# $$\mathcal T^\pi Z(x,a) \overset{D}{=} R(x,a) + \gamma P^\pi Z(x,a). \tag{4.7}$$
#
# Under a fixed policy an MDP is a Markov reward process; `FiniteMDP` stores it with a reward
# distribution on every transition. `bellman_target` applies eq. 4.7 to one state exactly: it mixes,
# over next states and reward atoms, the shifted and scaled atoms of the successor's distribution.

# %%
show_source(dist.bellman_target)

# %% [markdown]
# On an episodic chain without cycles the return takes finitely many values, so dynamic programming
# from the terminal state gives $Z^\pi$ exactly. A two-step chain $0 \to 1 \to 2$ (terminal) with
# $\gamma = 0.5$: the first step pays 0 or 1 with probability ½ each, the final step pays −6 with
# probability ¼ and +4 otherwise.

# %%
two_step = dist.chain_mdp(n_states=3, p_skip=0.0, gamma=0.5)
z_two = dist.exact_return_distribution(two_step)
# the exact return is a fixed point of the operator: T Z(0) has the law of Z(0)
tz0 = dist.bellman_target(two_step, 0, z_two)
print("W1(T Z(0), Z(0)) =", q.wasserstein1(tz0[0], z_two[0][0], tz0[1], z_two[0][1]))
show_table(
    [(f"Z({x})", z_two[x][0].tolist(), z_two[x][1].tolist()) for x in range(2)],
    ("state", "values", "probabilities"),
)

# %% [markdown]
# ## The Wasserstein-1 metric
#
# {cite:t}`bellemare2017distributional` showed that $\mathcal T^\pi$ is a $\gamma$-contraction in the maximal
# Wasserstein metric $\bar d_p(Z_1, Z_2) = \sup_{x,a} W_p(Z_1(x,a), Z_2(x,a))$ (eqs. 4.12–4.13), so
# iterating it converges to $Z^\pi$. For distributions on the real line,
#
# $$W_p(U, Y) = \Big(\int_0^1 \big|F_Y^{-1}(w) - F_U^{-1}(w)\big|^p\, dw\Big)^{1/p}, \tag{4.8}$$
#
# with the quantile function $F_Y^{-1}(w) = \inf\{y : w \le F_Y(y)\}$ (eq. 4.9). For $p = 1$ the
# integral is the area between the two quantile functions, which is also the area between the two
# CDFs, $W_1 = \int |F_U(z) - F_Y(z)|\,dz$. Both forms are exact finite sums on atoms:

# %%
show_source(q.wasserstein1)

# %%
u_vals, u_probs = np.array([0.0, 1.0, 3.0]), np.array([0.2, 0.5, 0.3])
y_vals, y_probs = np.array([0.5, 2.0, 4.0]), np.array([0.4, 0.4, 0.2])
w1_cdf = q.wasserstein1(u_vals, y_vals, u_probs, y_probs)
w1_qf = q.wasserstein1_quantile_form(u_vals, y_vals, u_probs, y_probs)
print(f"W1 as area between CDFs {w1_cdf:.4f}, as area between quantile functions {w1_qf:.4f}")

# %%
fig = dist.plot_wasserstein_area(u_vals, u_probs, y_vals, y_probs)
_ = save_figure(fig, "wasserstein-area", profile=PROFILE)

# %% [markdown]
# ## Quantile approximation and the quantile projection
#
# A *quantile distribution* puts mass $1/N$ on each of $N$ learnable atoms,
#
# $$Z_\theta(x,a) = \frac1N \sum_{i=1}^N \delta_{\theta_i(x,a)}, \tag{4.14}$$
#
# and the quantile projection $\Pi_{W_1} Z = \arg\min_{Z_\theta} W_1(Z, Z_\theta)$ (eq. 4.15) picks the
# $W_1$-closest such distribution. With $\tau_i = i/N$, the distance splits over the $N$ bins,
#
# $$W_1(Y, U) = \sum_{i=1}^N \int_{\tau_{i-1}}^{\tau_i} \big|F_Y^{-1}(w) - \theta_i\big|\, dw,
# \tag{4.16}$$
#
# and each term is smallest at the median of its bin: $\theta_i = F_Y^{-1}(\hat\tau_i)$ with
# $\hat\tau_i = (\tau_{i-1} + \tau_i)/2 = (2i-1)/(2N)$ ({cite:t}`dabney2018qr`, Lemma 2).

# %%
display(show_source(q.quantile_midpoints))
show_source(q.quantile_projection)

# %% [markdown]
# The bimodal Gaussian mixture used again for the IQN below, $0.3\,\mathcal N(-2, 0.5^2) +
# 0.7\,\mathcal N(1.5, 0.7^2)$, stands in for a continuous return distribution; for exact $W_1$
# sums we represent it by 4000 atoms at its own midpoint quantiles. The right panel moves every
# level by the same offset, $\tau_i = (i - 1 + s)/N$: the distance is smallest at $s = ½$, the
# midpoints.

# %%
MIX = dict(weights=(0.3, 0.7), means=(-2.0, 1.5), stds=(0.5, 0.7))
mix_atoms = dist.gaussian_mixture_quantile(q.quantile_midpoints(4000), **MIX)  # (4000,)
N_PROJ = 5
theta_proj = q.quantile_projection(mix_atoms, None, N_PROJ)
offsets = np.linspace(0.0, 1.0, 101)
w1_by_offset = {n: dist.w1_of_shifted_levels(mix_atoms, n, offsets) for n in (N_PROJ, 2 * N_PROJ)}

# %%
fig = dist.plot_quantile_projection(MIX, theta_proj, offsets, w1_by_offset)
_ = save_figure(fig, "quantile-projection", profile=PROFILE)

# %% [markdown]
# ## Quantile regression
#
# $W_1$ itself cannot be minimised from samples by stochastic gradients (its sample gradients are
# biased), but each quantile can: $F_Z^{-1}(\tau)$ minimises the expected *quantile (pinball) loss*
#
# $$\mathcal L^\tau_{QR}(\theta) = \mathbb E_{\hat Z\sim Z}\big[\rho_\tau(\hat Z - \theta)\big], \qquad
# \rho_\tau(u) = u\,(\tau - \mathbb 1\{u < 0\}), \tag{4.17}$$
#
# which charges under-estimates ($u > 0$) with weight $\tau$ and over-estimates with $1 - \tau$. Its
# derivative in $\theta$ is $F_Z(\theta) - \tau$: negative below the quantile, positive above. Summing
# over the midpoint levels, $\sum_i \mathbb E[\rho_{\hat\tau_i}(\hat Z - \theta_i)]$ (eq. 4.18) has the
# quantile projection as its minimiser and unbiased sample gradients.
#
# The pinball loss has a kink at 0; QR-DQN and IQN smooth it with the Huber loss
# $\mathcal H_\kappa(u) = \tfrac12 u^2$ for $|u| \le \kappa$, $\kappa(|u| - \tfrac12\kappa)$ otherwise:
#
# $$\rho^\kappa_\tau(u) = |\tau - \mathbb 1\{u<0\}|\,\frac{\mathcal H_\kappa(u)}{\kappa}
# \qquad \text{(Dabney et al. 2018b, eq. 10)}.$$
#
# Dividing by $\kappa$ makes $\rho^\kappa_\tau \to \rho_\tau$ as $\kappa \to 0$. Inside $[-\kappa,
# \kappa]$ it is an asymmetric square, whose minimiser is an expectile rather than a quantile, so
# $\kappa$ should be small next to the spread of the TD errors.

# %%
display(show_source(q.pinball_loss))
show_source(q.quantile_huber_loss)

# %%
fig = dist.plot_quantile_losses((0.25, 0.5, 0.75, 0.9), kappa=0.5)
_ = save_figure(fig, "quantile-loss", profile=PROFILE)

# %% [markdown]
# The critics of later chapters compare $N$ predicted quantiles with $N'$ target samples pairwise,
# $\delta_{ij} = y_j - Z(x, a; \tau_i)$, sum over $i$ and average over $j$ and the batch (the IQN
# convention), with the target held fixed:

# %%
show_source(q.quantile_td_loss)

# %% [markdown]
# ## Quantile-regression TD learning
#
# Proposition 2 of {cite:t}`dabney2018qr`: the projected operator $\Pi_{W_1}\mathcal T^\pi$ is a
# contraction with a unique fixed point $\hat Z^\pi$, and applying it repeatedly, or its stochastic
# approximation, converges there. The stochastic version is quantile-regression TD (QRTD): at a state
# $x$, draw $r \sim R(x, a)$, $x' \sim P(\cdot\mid x, a)$ and one target $z' \sim Z_\theta(x')$, then
# move every atom by a subgradient step of eq. 4.17,
#
# $$u = r + \gamma z' - \theta_i(x), \tag{4.19}$$
# $$\theta_i(x) \leftarrow \theta_i(x) + \alpha\,(\hat\tau_i - \mathbb 1\{u < 0\}), \tag{4.20}$$
# $$a \sim \pi(\cdot\mid x),\; r \sim R(x,a),\; x' \sim P(\cdot\mid x,a),\; z' \sim Z_\theta(x').
# \tag{4.21}$$
#
# (here $\alpha$ is the step size, not the CVaR level). The test chain has five states, the last
# terminal; each step moves one state ahead, or two with probability ¼; steps pay 0 or 1 with
# probability ½, and the step into the terminal state pays −6 with probability ¼ and +4 otherwise;
# $\gamma = 0.9$.

# %%
display(show_source(dist.projected_bellman_operator))
show_source(dist.qr_td)

# %%
chain = dist.chain_mdp()
N_QR = 8
z_chain = dist.exact_return_distribution(chain)  # exact law of the return at every state
theta_star, sweeps = dist.projected_fixed_point(chain, N_QR)  # the limit of QRTD
qrtd = dist.qr_td(
    chain,
    N_QR,
    QRTD_EPISODES,
    lr=0.2,
    lr_end=0.005,
    seed=SEED,
    eval_every=max(1, QRTD_EPISODES // 100),
)
live_states = [x for x in range(chain.n_states) if not chain.terminal[x]]
w1_fixed = [q.w1_to_atoms(*z_chain[x], theta_star[x]) for x in live_states]
w1_proj = [
    q.w1_to_atoms(*z_chain[x], q.quantile_projection(*z_chain[x], N_QR)) for x in live_states
]
print(f"fixed point reached after {sweeps} sweeps; atoms of Z(0): {z_chain[0][0].size}")
show_table(
    [(x, f"{w1_fixed[i]:.4f}", f"{w1_proj[i]:.4f}", f"{qrtd.w1[-1, x]:.4f}")
     for i, x in enumerate(live_states)],
    ("state", "W1(fixed point, Z)", "W1(projection of Z, Z)", "W1(QRTD at the end, Z)"),
    "rrrr",
)  # fmt: skip

# %% [markdown]
# The fixed point $\hat Z^\pi$ is *not* in general the projection $\Pi_{W_1} Z^\pi$ of the true
# return: at the state next to the terminal one the target is the reward itself and the two agree,
# but further back the target mixes already-projected atoms, and the errors add up. The fixed point is
# never closer to $Z^\pi$ than the projection (which is $W_1$-optimal); here it is a little farther
# at the start state.

# %%
fig = dist.plot_qrtd_chain(z_chain, theta_star, qrtd.theta, live_states)
_ = save_figure(fig, "qrtd-chain", profile=PROFILE)

# %% [markdown]
# The $W_1$ error of QRTD, per state, on a log scale. At states 0–2 it levels off near the distance of
# the fixed point (dashed), not at zero: QRTD converges to $\hat Z^\pi$, not to $Z^\pi$. State 3,
# next to the terminal state, has an exact fixed point ($W_1 = 0$, so no dashed line) and its error
# keeps falling with the step size.

# %%
fig = dist.plot_qrtd_w1(qrtd, w1_fixed, live_states)
_ = save_figure(fig, "qrtd-w1", profile=PROFILE)

# %% [markdown]
# ## An implicit quantile network
#
# The IQN ({cite:t}`dabney2018iqn`) does not keep $N$ fixed atoms: it is a function of the level,
# $Z(x, a; \tau) = f\big(\psi(x,a) \odot \phi(\tau)\big)$, with the cosine embedding
# $\phi(\tau) = \mathrm{ReLU}\big(W[\cos(\pi i \tau)]_{i=0}^{n-1} + b\big)$, trained with the quantile
# loss at randomly drawn levels $\tau \sim U[0,1]$. To see it learn a distribution in isolation we
# drop the state: $\psi$ becomes a single learned vector, and the network is fitted to samples of the
# bimodal mixture above. The fit uses `quantile_td_loss` with $\kappa = 0$ (the pinball loss), the
# samples as targets.

# %%
display(show_source(dist.LearnedFeatureIQN))
show_source(dist.fit_iqn_to_samples)

# %%
mix_samples = dist.sample_gaussian_mixture(IQN_SAMPLES, **MIX, seed=SEED)
iqn = dist.fit_iqn_to_samples(mix_samples, n_steps=IQN_STEPS, kappa=0.0, seed=SEED)
levels = q.quantile_midpoints(2000)
iqn_q = dist.iqn_quantiles(iqn.model, levels)
exact_q = dist.gaussian_mixture_quantile(levels, **MIX)
print(f"W1(IQN, mixture) ≈ {np.mean(np.abs(iqn_q - exact_q)):.3f} after {IQN_STEPS} steps")

# %%
fig = dist.plot_iqn_fit(levels, iqn_q, mix_samples, MIX)
_ = save_figure(fig, "iqn-bimodal", profile=PROFILE)

# %%
# NBVAL_CHECK_OUTPUT
print("dice mean reward:", round(float(dice_rewards.mean()), 4))
print("two-step Z(0):", z_two[0][0].tolist(), z_two[0][1].tolist())
print("W1 area example:", round(w1_cdf, 4), round(w1_qf, 4))
print(
    "pinball at u=(-1,-0.5,0.5,1), tau=0.9:", np.round(q.pinball_loss([-1, -0.5, 0.5, 1], 0.9), 4)
)
print(
    "quantile Huber, kappa=0.5, same u:",
    np.round(q.quantile_huber_loss([-1, -0.5, 0.5, 1], 0.9, 0.5), 4),
)
print(
    "mixture quantiles at 0.1, 0.5, 0.9:",
    np.round(dist.gaussian_mixture_quantile([0.1, 0.5, 0.9], **MIX), 4),
)
print("projection of the mixture, N=5:", np.round(theta_proj, 4))
print("chain: exact projection of Z(0):", np.round(q.quantile_projection(*z_chain[0], N_QR), 4))
print("chain: fixed point at state 0:   ", np.round(theta_star[0], 4))
print("chain: W1 fixed point vs projection per state:", np.round(w1_fixed, 4), np.round(w1_proj, 4))
print(
    "chain: QRTD W1 at state 0, start and end:",
    round(float(qrtd.w1[0, 0]), 4),
    round(float(qrtd.w1[-1, 0]), 4),
)
