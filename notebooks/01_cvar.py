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
# # Risk and the Conditional Value-at-Risk
#
# This chapter follows §2.2 of the thesis. An agent that maximises the expected return is blind to the
# shape of the return distribution; the thesis replaces the expectation by the Conditional
# Value-at-Risk (CVaR), the mean of the worst $\alpha$-fraction of outcomes. We
#
# 1. compute the mean, VaR and CVaR of the thesis's two small games (two doors, a dice roll);
# 2. define VaR and CVaR (eq. 2.2) and draw why the tail matters (figure `cvar-why`, thesis [2.1]);
# 3. check that three ways of writing CVaR agree: the tail expectation, the integral of the quantile
#    function, and the Rockafellar–Uryasev maximisation (eq. 2.3, figure `cvar-rockafellar-uryasev`);
# 4. solve the dual "risk envelope" linear program (eqs. 2.4–2.5, figure `cvar-dual-envelope`);
# 5. see coherence at work, with a portfolio where VaR penalises diversification and CVaR does not;
# 6. meet the distortion risk measures the actor can use instead of CVaR, as weightings of the
#    quantile function (figure `distortion-weights`).
#
# All numbers come from `thesis_rl.risk`, whose source is shown next to each equation. Rewards are
# "larger is better" throughout, so risk lives in the **lower** tail.

# %% tags=["parameters"]
import os

PROFILE = os.environ.get("THESIS_RL_PROFILE", "quick")
SEED = 0

# %%

import numpy as np
from IPython.display import display

from thesis_rl import risk
from thesis_rl.display import show_source, show_table
from thesis_rl.plots import save_figure, use_style
from thesis_rl.toys import cvar as examples

use_style()

# Sample sizes only: this chapter trains nothing, so the profiles differ only in Monte Carlo error.
N_SAMPLES = {"smoke": 1_000, "quick": 100_000, "full": 500_000}[PROFILE]
N_MC_LEVELS = {"smoke": 2_000, "quick": 200_000, "full": 1_000_000}[PROFILE]
rng = np.random.default_rng(SEED)


# %% [markdown]
# ## 1. Risk in decision making
#
# **Two doors.** A contestant may open one of two doors, one hiding 1000 CHF and the other nothing, or
# walk away with a sure 500 CHF. Both options are worth 500 CHF on average, so an agent that only
# looks at the mean cannot tell them apart. A *risk-seeking* contestant gambles on a door, a
# *risk-averse* one takes the money. The risk measures below separate the two options: the lower
# tail of the door game is 0 CHF, that of the sure option is 500 CHF.

# %%
options = {
    "a door (1000 or 0)": (np.array([1000.0, 0.0]), np.array([0.5, 0.5])),
    "the sure 500": (np.array([500.0]), np.array([1.0])),
}
show_table(
    [
        (name, *(f"{v:.1f}" for v in (risk.expectation(z, p), risk.var(z, 0.1, p),
                                       risk.cvar(z, 0.1, p), risk.cvar(z, 0.5, p))))
        for name, (z, p) in options.items()
    ],
    ("option", "mean", "VaR_0.1", "CVaR_0.1", "CVaR_0.5"),
    "lrrrr",
)  # fmt: skip

# %% [markdown]
# **A dice game** (thesis §4.1.1). Two dice are rolled; on a "3" the player goes to prison and pays
# 2000 CHF, otherwise collects a salary of 200 CHF. The thesis gives the bad event probability
# $1/36$, which is the chance of one particular pair of faces; we take the double three
# (a *sum* of three has two pairs, $(1,2)$ and $(2,1)$, and would give a mean of 77.78 CHF instead).
# We list all 36 equally likely rolls, so the package sees 36 equally weighted samples:
#
# $$\mathbb{E}[R] = \tfrac{1}{36}(-2000) + \tfrac{35}{36}(200) = 138.89 \text{ CHF}. \tag{4.2}$$
#
# The mean is comfortably positive, yet no single roll ever pays 138.89 CHF, and in the worst
# 2.8% of cases the player loses 2000 CHF. The mean hides this; a CVaR at a level below $1/36$ sees
# nothing but the prison.

# %%
rolls = np.array([(a, b) for a in range(1, 7) for b in range(1, 7)])  # (36, 2)
prison = (rolls == 3).all(axis=1)  # the double three: 1 of 36 rolls
dice = np.where(prison, -2000.0, 200.0)  # (36,)
sum_three = np.where(rolls.sum(axis=1) == 3, -2000.0, 200.0)
print(f"mean (double three) = {risk.expectation(dice):.2f} CHF")
print(f"mean (sum of three) = {risk.expectation(sum_three):.2f} CHF")
dice_mean = risk.expectation(dice)
dice_var, dice_cvar = risk.var(dice, 0.1), risk.cvar(dice, 0.1)
show_table(
    [
        (f"{alpha:.3f}", f"{risk.var(dice, alpha):.1f}", f"{risk.cvar(dice, alpha):.2f}")
        for alpha in [0.01, 1 / 36, 0.05, 0.1, 0.5, 1.0]
    ],
    ("alpha", "VaR", "CVaR"),
    "rrr",
)

# %% [markdown]
# ## 2. VaR and CVaR
#
# Let $Z$ be a reward with CDF $F(z) = P(Z \le z)$ and $\mathbb{E}|Z| < \infty$. The value-at-risk at
# level $\alpha \in (0, 1]$ is the $\alpha$-quantile,
# $\mathrm{VaR}_\alpha(Z) = \inf\{z : F(z) \ge \alpha\} = F^{-1}(\alpha)$, and the conditional
# value-at-risk is the mean of the quantile function over the worst $\alpha$ of probability:
#
# $$\mathrm{CVaR}_\alpha(Z) = \mathbb{E}[Z \mid Z \le \mathrm{VaR}_\alpha(Z)]
#   = \frac{1}{\alpha}\int_0^\alpha F^{-1}(u)\,du
#   = \frac{1}{\alpha}\int_0^\alpha \mathrm{VaR}_u(Z)\,du. \tag{2.2}$$
#
# The first equality holds when $F(\mathrm{VaR}_\alpha) = \alpha$, e.g. for a continuous law. For
# samples (or any law with atoms) the integral is the definition to use, and it is easy to compute
# exactly: sort the samples; each atom occupies an interval of levels of length equal to its
# probability, and it enters the tail with the part of that interval lying below $\alpha$. An atom
# that straddles $\alpha$ enters with a fraction of its mass.

# %%
show_source(risk.var)

# %%
show_source(risk.tail_weights)

# %%
show_source(risk.cvar)

# %% [markdown]
# Five zeros and 95 ones make the point: $\mathrm{VaR}_{0.1} = 1$, and the tail of mass 0.1 holds the
# five zeros and half a unit of mass at one, so $\mathrm{CVaR}_{0.1} = 0.5$. The naive tail mean
# $\mathbb{E}[Z \mid Z \le \mathrm{VaR}_{0.1}]$ averages all 100 samples below or at 1, and gives 0.95.

# %%
atoms = np.r_[np.zeros(5), np.ones(95)]
print(f"VaR_0.1  = {risk.var(atoms, 0.1):.4f}")
print(f"CVaR_0.1 = {risk.cvar(atoms, 0.1):.4f}   (the integral in eq. 2.2)")
print(
    f"E[Z | Z <= VaR_0.1] = {risk.conditional_tail_mean(atoms, 0.1):.4f}   (naive; atoms break it)"
)

# %% [markdown]
# ### Why CVaR: a reward with a heavy left tail
#
# Our running example is a skewed reward, $Z = 4 - Y$ with $Y$ log-normal ($\ln Y \sim
# \mathcal{N}(0, 0.8^2)$): most outcomes are good, a few are very bad. Its quantile function is
# $F^{-1}(u) = 4 - \exp(-0.8\,\Phi^{-1}(u))$, and everything below has a closed form:
# $\mathbb{E}Z = 4 - e^{0.32}$ and $\mathrm{CVaR}_\alpha(Z) = 4 - e^{0.32}\,\Phi(0.8 +
# \Phi^{-1}(\alpha))/\alpha$. The package computes CVaR from the quantile function by quadrature
# (a tanh-sinh rule, which copes with $F^{-1}(u) \to -\infty$ as $u \to 0$).

# %%
SHIFT, SIGMA = 4.0, 0.8
example = examples.SkewedReward(SHIFT, SIGMA)
quantile = example.quantile
samples = SHIFT - rng.lognormal(0.0, SIGMA, size=N_SAMPLES)  # the seeded sample used below
display(show_source(examples.SkewedReward))
show_source(risk.cvar_of_quantile_fn)

# %%
ALPHA = 0.1
z_mean = risk.distorted_expectation_of_quantile_fn(quantile, "neutral")
z_var = quantile(ALPHA)
z_cvar = risk.cvar_of_quantile_fn(quantile, ALPHA)
print(f"mean     = {z_mean:.4f}  (closed form {example.mean():.4f})")
print(f"VaR_0.1  = {z_var:.4f}")
print(f"CVaR_0.1 = {z_cvar:.4f}  (closed form {example.cvar(ALPHA):.4f})")

# %%
fig = examples.plot_cvar_why(example, ALPHA)
_ = save_figure(fig, "cvar-why", profile=PROFILE)

# %% [markdown]
# ## 3. Three forms of the same number
#
# {cite:t}`rockafellar2000cvar` showed that CVaR is also the value of a one-dimensional concave
# maximisation, with $(x)^- = \min(x, 0)$:
#
# $$\mathrm{CVaR}_\alpha(Z) = \max_{\nu \in \mathbb{R}}
#   \Big\{\nu + \frac{1}{\alpha}\,\mathbb{E}\big[(Z - \nu)^-\big]\Big\}, \tag{2.3}$$
#
# and the maximum is attained at $\nu^\star = \mathrm{VaR}_\alpha(Z)$. On samples the objective is
# piecewise linear with kinks at the samples, so the package evaluates it exactly at every sample
# (two cumulative sums) instead of calling an optimiser.

# %%
show_source(risk.ru_objective)

# %%
show_source(risk.cvar_rockafellar_uryasev)

# %% [markdown]
# The table compares, for several $\alpha$, the closed form with the tail expectation
# $\mathbb{E}[Z \mid Z \le \mathrm{VaR}_\alpha]$ (the density integrated numerically up to VaR),
# the quantile integral (quadrature), and, on one seeded sample, the exact tail-weight formula, the
# Rockafellar–Uryasev maximum and the dual linear program of §4. The three distribution columns agree
# to quadrature accuracy; the three sample columns agree with each other to rounding, and with the
# distribution up to sampling error.

# %%
display(show_source(examples.cvar_six_ways))
ALPHAS = [0.01, 0.05, 0.1, 0.25, 0.5, 1.0]
forms = {alpha: examples.cvar_six_ways(example, samples, alpha) for alpha in ALPHAS}
SAMPLE_FORMS = ("tail weights", "Rockafellar–Uryasev", "dual LP")
forms_gap = max(np.ptp([f[k] for k in SAMPLE_FORMS]) for f in forms.values())
print(f"largest disagreement between the three sample forms: {forms_gap:.1e}")
show_table(
    [(f"{alpha:.2f}", *(f"{v:.4f}" for v in f.values())) for alpha, f in forms.items()],
    ("alpha", *forms[ALPHAS[0]]),
    "r" * 7,
)
forms_01 = [
    risk.cvar(samples, 0.1),
    risk.cvar_rockafellar_uryasev(samples, 0.1),
    risk.cvar_dual_lp(samples, 0.1)[0],
]

# %% [markdown]
# The objective of eq. 2.3 as a function of $\nu$: it rises with slope 1 while $\nu$ is below almost
# all outcomes, bends down as $\nu$ passes through the tail (slope $1 - F(\nu)/\alpha$), and its top
# is CVaR, reached at VaR. For the dice game (right) it is made of three straight pieces, with the
# kinks at the two outcomes.

# %%
fig = examples.plot_rockafellar_uryasev(example, samples, dice)
_ = save_figure(fig, "cvar-rockafellar-uryasev", profile=PROFILE)

# %% [markdown]
# ## 4. The dual form: a worst case over reweightings
#
# CVaR is also the smallest mean that $Z$ can have under a reweighted probability $\xi P$, where the
# density $\xi$ may multiply any probability by at most $1/\alpha$ ({cite:t}`artzner1999coherent`):
#
# $$\mathrm{CVaR}_\alpha(Z) = \min_{\xi \in \mathcal{U}_{\mathrm{CVaR}}(\alpha, P)}
#   \mathbb{E}_\xi[Z], \tag{2.4}$$
#
# $$\mathcal{U}_{\mathrm{CVaR}}(\alpha, P) = \Big\{\xi : \xi(\omega) \in \big[0, \tfrac{1}{\alpha}\big],
#   \ \int_\Omega \xi(\omega)\,P(d\omega) = 1\Big\}. \tag{2.5}$$
#
# For finitely many outcomes this is a linear program in $\xi$. Its solution puts the largest density,
# $1/\alpha$, on the worst outcomes until their reweighted mass reaches one, a fraction on the
# boundary outcome, and zero on the rest: exactly the tail weights of eq. 2.2.

# %%
show_source(risk.cvar_dual_lp)

# %%
ALPHA_LP = 0.3
small = np.sort(samples[:12])  # 12 outcomes, sorted for the plot
small_p = rng.dirichlet(np.ones(12))  # unequal probabilities
lp_value, xi = risk.cvar_dual_lp(small, ALPHA_LP, small_p)
print(f"LP value = {lp_value:.6f}, CVaR_{ALPHA_LP} = {risk.cvar(small, ALPHA_LP, small_p):.6f}")
print(
    f"E_P[xi] = {np.dot(small_p, xi):.6f}, max xi = {xi.max():.4f} (1/alpha = {1 / ALPHA_LP:.4f})"
)

# %%
fig = examples.plot_dual_envelope(small, small_p, ALPHA_LP)
_ = save_figure(fig, "cvar-dual-envelope", profile=PROFILE)

# %% [markdown]
# ## 5. Coherence
#
# A risk measure $\rho$ of rewards is *coherent* ({cite:t}`artzner1999coherent`, stated here for rewards, where
# larger is better) if it is monotone ($Z \le W$ almost surely gives $\rho(Z) \le \rho(W)$),
# translation equivariant ($\rho(Z + c) = \rho(Z) + c$), positively homogeneous
# ($\rho(\lambda Z) = \lambda\rho(Z)$ for $\lambda \ge 0$) and superadditive,
# $\rho(Z + W) \ge \rho(Z) + \rho(W)$: pooling two risks never looks worse than holding them apart.
# CVaR has all four; VaR has the first three but can fail the last. The dual form shows why CVaR is
# superadditive: a minimum of a sum of means is at least the sum of the minima.
#
# **Two bonds.** Each of two independent bonds loses 100 with probability 0.04 and nothing otherwise.
# At level 0.05 one bond's VaR is 0 (the loss has probability below 0.05), but the pair loses at
# least 100 with probability $1 - 0.96^2 = 0.0784$, so its VaR is $-100$: by VaR, holding both is
# worse than the sum of the parts. CVaR charges one bond $-80$ and the pair $-103.2$, above
# $-80 - 80$.

# %%
bond, bond_p = np.array([-100.0, 0.0]), np.array([0.04, 0.96])
pair = np.add.outer(bond, bond).ravel()  # (4,): the sum of two independent bonds
pair_p = np.multiply.outer(bond_p, bond_p).ravel()  # (4,)
bonds = {
    "VaR_0.05": (risk.var(bond, 0.05, bond_p), risk.var(pair, 0.05, pair_p)),
    "CVaR_0.05": (risk.cvar(bond, 0.05, bond_p), risk.cvar(pair, 0.05, pair_p)),
}
show_table(
    [(name, f"{one:.2f}", f"{2 * one:.2f}", f"{two:.2f}", two >= 2 * one)
     for name, (one, two) in bonds.items()],
    ("", "one bond", "sum of two", "two bonds", "superadditive?"),
    "lrrrl",
)  # fmt: skip

# %% [markdown]
# Translation and homogeneity, checked on the seeded sample:

# %%
print(f"CVaR(3Z + 2) = {risk.cvar(3 * samples + 2, 0.1):.6f}")
print(f"3 CVaR(Z) + 2 = {3 * risk.cvar(samples, 0.1) + 2:.6f}")

# %% [markdown]
# ## 6. Distortion risk measures
#
# Eq. 2.2 weighs the quantile function uniformly on $[0, \alpha]$ and ignores it above. Other weightings
# give other risk measures. The actor of the thesis (§3.2, following IQN, {cite:t}`dabney2018iqn`) writes
# them through a **level map** $\beta : [0, 1] \to [0, 1]$: draw $\tilde\tau \sim U[0, 1]$ and
# evaluate the critic at the level $\beta(\tilde\tau)$,
#
# $$Q_\beta(x, a) = \mathbb{E}_{\tilde\tau \sim U[0,1]}\big[Z_{\beta(\tilde\tau)}(x, a)\big]. \tag{3.8}$$
#
# The sampled levels have CDF $g = \beta^{-1}$, so the same number is
# $\int_0^1 F^{-1}(u)\,dg(u) = \int_0^1 F^{-1}(u)\,g'(u)\,du$: $g$ distorts the probability axis and
# $g'(u)$ is the weight on the quantile at level $u$. For CVaR, $\beta(\tilde\tau) = \alpha\tilde\tau$
# and $g(u) = \min(u/\alpha, 1)$, which turns eq. 3.10 into eq. 3.11 and, with $k$ samples of the
# level, into the estimator of eq. 3.12. The others (defaults of the finished thesis and O-RAAC):
#
# - Wang: $\beta(\tilde\tau) = \Phi(\Phi^{-1}(\tilde\tau) + \eta)$, $\eta = -0.75$; negative $\eta$
#   shifts the levels down, towards the bad outcomes;
# - CPW: $\beta(\tilde\tau) = \tilde\tau^\eta / (\tilde\tau^\eta + (1-\tilde\tau)^\eta)^{1/\eta}$,
#   $\eta = 0.71$ (increasing only for $\eta \gtrsim 0.279$);
# - power: $\beta(\tilde\tau) = \tilde\tau^{1/(1+|\eta|)}$ if $\eta \ge 0$, else
#   $1 - (1-\tilde\tau)^{1/(1+|\eta|)}$, $\eta = -2$ (risk-averse for negative $\eta$).

# %%
show_source(risk.wang_level)

# %%
show_source(risk.cpw_level)

# %%
show_source(risk.power_level)

# %%
show_source(risk.distorted_expectation)

# %%
show_source(risk.sample_taus)

# %% [markdown]
# The weights $g'(u)$: CVaR$_{0.1}$ puts weight 10 on the worst tenth and none elsewhere; Wang and
# power lean smoothly towards the low levels (Wang's weight grows without bound as $u \to 0$);
# CPW, in this level-map convention, pulls sampled levels away from both ends, so it *under*-weights
# both tails: for our left-skewed reward it even scores above the mean (table below).

# %%
distortions = [
    risk.Distortion("neutral"),
    risk.Distortion("cvar", alpha=0.1),
    risk.Distortion("wang"),
    risk.Distortion("cpw"),
    risk.Distortion("power"),
]

# %%
fig = examples.plot_distortion_weights(distortions)
_ = save_figure(fig, "distortion-weights", profile=PROFILE)

# %% [markdown]
# Each distorted expectation of the running example, three ways: quadrature of
# $F^{-1}(\beta(\tilde\tau))$ over $\tilde\tau$, the exact weighting of the seeded sample by
# $g(F_i) - g(F_{i-1})$, and the actor's estimator, the mean of $F^{-1}$ at levels drawn by
# `sample_taus`.

# %%
sampled = [quantile(risk.sample_taus(d, N_MC_LEVELS, np.random.default_rng(SEED))).mean()
           for d in distortions]  # fmt: skip
show_table(
    [(d.label, f"{risk.distorted_expectation_of_quantile_fn(quantile, d):.4f}",
      f"{risk.distorted_expectation(samples, d):.4f}", f"{mc:.4f}")
     for d, mc in zip(distortions, sampled, strict=True)],
    ("distortion", "quadrature", "sample", "sampled levels"),
    "lrrr",
)  # fmt: skip

# %%
# NBVAL_CHECK_OUTPUT
print(f"dice: mean {dice_mean:.4f}, VaR_0.1 {dice_var:.1f}, CVaR_0.1 {dice_cvar:.4f}")
print("three forms at alpha=0.1 (tail, RU, LP):", [round(float(v), 4) for v in forms_01])
print(f"worst-case density LP value {lp_value:.4f}")
for name, (one, two) in bonds.items():
    print(f"bonds {name}: one {one:.2f}, two {two:.2f}")
