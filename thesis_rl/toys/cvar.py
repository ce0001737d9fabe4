"""Chapter 01's worked examples: a reward with a heavy left tail, whose mean and CVaR have closed
forms, and the chapter's figures of VaR, CVaR and the distortion risk measures (thesis §2.2).

The running example is Z = shift − Y with ln Y ~ N(0, σ²): most outcomes are good, a few very bad.
Its quantile function is F⁻¹(u) = shift − exp(−σ·Φ⁻¹(u)), its mean shift − e^{σ²/2} and its
lower-tail CVaR_α = shift − e^{σ²/2}·Φ(σ + Φ⁻¹(α))/α, against which :mod:`thesis_rl.risk`'s sample,
quantile-function and optimisation forms of CVaR are checked. Each plotting function returns a
matplotlib Figure and writes nothing.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import matplotlib.pyplot as plt
import numpy as np
from scipy import integrate, special, stats

from .. import risk
from ..plots import COLORS


@dataclass(frozen=True)
class SkewedReward:
    """Z = shift − LogNormal(0, σ²): a reward with a heavy left tail and closed-form risk measures."""

    shift: float = 4.0
    """The largest reward, approached as Y → 0."""
    sigma: float = 0.8
    """Standard deviation σ of ln Y."""

    def quantile(self, u):
        """F⁻¹(u) = shift − exp(−σ·Φ⁻¹(u))."""
        return self.shift - np.exp(-self.sigma * special.ndtri(u))

    def density(self, z):
        """The density of Z at ``z`` (that of the log-normal at shift − z)."""
        return stats.lognorm.pdf(self.shift - np.asarray(z, dtype=float), s=self.sigma)

    def mean(self) -> float:
        """E[Z] = shift − e^{σ²/2}."""
        return float(self.shift - np.exp(self.sigma**2 / 2))

    def cvar(self, alpha):
        """The closed-form lower-tail CVaR_α = shift − e^{σ²/2}·Φ(σ + Φ⁻¹(α))/α."""
        alpha = np.asarray(alpha, dtype=float)
        return (
            self.shift
            - np.exp(self.sigma**2 / 2) * special.ndtr(self.sigma + special.ndtri(alpha)) / alpha
        )

    def tail_expectation(self, alpha: float) -> float:
        """E[Z | Z ≤ VaR_α] by integrating z·f(z) up to VaR_α numerically (eq. 2.2, first form)."""
        value, _ = integrate.quad(
            lambda z: z * self.density(z), -np.inf, self.quantile(alpha), limit=200
        )
        return float(value / alpha)


def cvar_six_ways(example: SkewedReward, samples: np.ndarray, alpha: float) -> dict[str, float]:
    """CVaR_α of ``example`` three ways on the distribution (closed form, tail expectation, quantile
    integral) and three ways on ``samples`` (tail weights, Rockafellar–Uryasev, the dual LP)."""
    return {
        "closed form": float(example.cvar(alpha)),
        "tail expectation": example.tail_expectation(alpha),
        "quantile integral": float(risk.cvar_of_quantile_fn(example.quantile, alpha)),
        "tail weights": float(risk.cvar(samples, alpha)),
        "Rockafellar–Uryasev": float(risk.cvar_rockafellar_uryasev(samples, alpha)),
        "dual LP": float(risk.cvar_dual_lp(samples, alpha)[0]),
    }


# --------------------------------------------------------------------------------------------------
# Figures (one function each; only plots.save_figure writes files)
# --------------------------------------------------------------------------------------------------


def plot_cvar_why(example: SkewedReward, alpha: float = 0.1) -> plt.Figure:
    """The density of ``example`` with its worst α shaded and its mean, VaR_α and CVaR_α marked."""
    z_mean = risk.distorted_expectation_of_quantile_fn(example.quantile, "neutral")
    z_var = example.quantile(alpha)
    z_cvar = risk.cvar_of_quantile_fn(example.quantile, alpha)
    fig, ax = plt.subplots(figsize=(6.0, 3.4))
    grid = np.linspace(example.quantile(0.003), example.shift, 800)
    ax.plot(grid, example.density(grid), color="0.2", lw=1.4, label="density of $Z$")
    tail = grid[grid <= z_var]
    ax.fill_between(tail, example.density(tail), color=COLORS["cvar"], alpha=0.25,
                    label=f"worst {100 * alpha:g}%")  # fmt: skip
    top = example.density(grid).max() * 1.08
    for x, name, color, style in [
        (z_mean, "mean", COLORS["mean"], "-"),
        (z_var, rf"VaR$_{{{alpha:g}}}$", COLORS["var"], "--"),
        (z_cvar, rf"CVaR$_{{{alpha:g}}}$", COLORS["cvar"], "-."),
    ]:
        ax.axvline(x, color=color, ls=style, lw=1.6, label=f"{name} = {x:.2f}")
    ax.set_ylim(0, top)
    ax.set_xlabel("reward $z$")
    ax.set_ylabel("density")
    ax.set_title(
        rf"The mean looks fine; CVaR$_{{{alpha:g}}}$ reports the average of the worst "
        f"{100 * alpha:g}%"
    )
    ax.legend(loc="upper left")
    return fig


def plot_rockafellar_uryasev(
    example: SkewedReward, samples: np.ndarray, dice: np.ndarray
) -> plt.Figure:
    """The Rockafellar–Uryasev objective ν ↦ ν + E[(Z − ν)⁻]/α (eq. 2.3) of the seeded sample of
    ``example`` (α = 0.1, 0.3) and of the dice game (α = 0.1, 0.05), with VaR and the maximum."""
    fig, axes = plt.subplots(1, 2, figsize=(8.0, 3.3))
    low = example.quantile(0.002)
    nus = np.linspace(low, example.shift, 600)
    for alpha, color in [(0.1, COLORS["cvar"]), (0.3, COLORS["mean"])]:
        value, nu_star = risk.cvar_rockafellar_uryasev(samples, alpha, return_nu=True)
        axes[0].plot(nus, risk.ru_objective(samples, nus, alpha), color=color,
                     label=f"alpha = {alpha}")  # fmt: skip
        axes[0].axvline(risk.var(samples, alpha), color=color, ls=":", lw=1.2)
        axes[0].plot([nu_star], [value], "o", color=color, ms=5)
    axes[0].set_ylim(low, example.shift)
    axes[0].set_xlabel(r"$\nu$")
    axes[0].set_ylabel(r"$\nu + \alpha^{-1}\,\mathbb{E}[(Z-\nu)^-]$")
    axes[0].set_title("running example (seeded sample)")
    axes[0].legend(title="dotted: VaR; dot: max = CVaR", loc="upper left")
    nus_dice = np.linspace(-2600.0, 600.0, 641)
    for alpha, color in [(0.1, COLORS["cvar"]), (0.05, COLORS["mean"])]:
        axes[1].plot(nus_dice, risk.ru_objective(dice, nus_dice, alpha), color=color,
                     label=f"{alpha}")  # fmt: skip
        axes[1].plot([risk.var(dice, alpha)], [risk.cvar(dice, alpha)], "o", color=color, ms=5)
    axes[1].set_ylim(-2700, 300)
    axes[1].set_xlabel(r"$\nu$ (CHF)")
    axes[1].set_title("dice game: maximum at VaR = 200")
    axes[1].legend(title="alpha", loc="upper left")
    fig.tight_layout()
    return fig


def plot_dual_envelope(values: np.ndarray, probs: np.ndarray, alpha: float) -> plt.Figure:
    """The worst-case density ξ of the dual LP (eqs. 2.4–2.5) on sorted outcomes ``values`` with
    probabilities ``probs``, and the reweighted probabilities ξP beside P."""
    lp_value, xi = risk.cvar_dual_lp(values, alpha, probs)
    fig, axes = plt.subplots(1, 2, figsize=(8.0, 3.2))
    idx = np.arange(len(values))
    ticks = [f"{v:.1f}" for v in values]
    axes[0].bar(idx, xi, color=COLORS["cvar"], alpha=0.8)
    axes[0].axhline(1 / alpha, color="0.3", ls="--", lw=1.2, label=r"$1/\alpha$")
    axes[0].set_xticks(idx, ticks, rotation=60)
    axes[0].set_xlabel("outcome $z$ (sorted)")
    axes[0].set_ylabel(r"worst-case density $\xi$")
    axes[0].set_title(rf"worst-case density, $\alpha$ = {alpha}")
    axes[0].legend(loc="center right")
    axes[1].bar(idx - 0.2, probs, width=0.4, color="0.6", label=r"$P$")
    axes[1].bar(idx + 0.2, xi * probs, width=0.4, color=COLORS["cvar"], label=r"$\xi P$")
    axes[1].set_xticks(idx, ticks, rotation=60)
    axes[1].set_xlabel("outcome $z$ (sorted)")
    axes[1].set_ylabel("probability")
    axes[1].set_title(rf"$\mathbb{{E}}_{{\xi P}}[Z]$ = {lp_value:.3f} = CVaR$_{{{alpha}}}$")
    axes[1].legend(loc="upper right")
    fig.tight_layout()
    return fig


#: The colour of each distortion in chapter 01's figures.
DISTORTION_COLORS = {
    "neutral": "0.5", "cvar": COLORS["cvar"], "wang": COLORS["mean"], "cpw": COLORS["learned"],
    "power": COLORS["var"],
}  # fmt: skip


def plot_distortion_weights(distortions: Sequence[risk.Distortion]) -> plt.Figure:
    """Each distortion's g = β⁻¹ on the probability axis, and its weight g'(u) on the quantile at
    level u (the risk-neutral one dotted)."""
    u = np.linspace(1e-4, 1 - 1e-4, 2001)
    fig, axes = plt.subplots(1, 2, figsize=(8.0, 3.3))
    for d in distortions:
        style = ":" if d.name == "neutral" else "-"
        color = DISTORTION_COLORS.get(d.name, "0.2")
        axes[0].plot(u, risk.distortion_fn(d, u), color=color, ls=style, label=d.label)
        axes[1].plot(u, risk.distortion_weight(d, u), color=color, ls=style, label=d.label)
    axes[0].set_xlabel("probability level $u$")
    axes[0].set_ylabel(r"$g(u) = \beta^{-1}(u)$")
    axes[0].set_title("distortion of the probability axis")
    axes[0].legend(loc="lower right")
    axes[1].set_ylim(0, 10.8)
    axes[1].set_xlabel("probability level $u$")
    axes[1].set_ylabel(r"weight $g'(u)$ on $F^{-1}(u)$")
    axes[1].set_title("weight on each quantile")
    fig.tight_layout()
    return fig
