"""The registry of every figure the project makes: slug, thesis figure, notebook and caption.

Every figure is listed once in :data:`FIGURES`: its stable slug, the thesis figure it reproduces
(draft numbering, finished-thesis number in brackets, or ``None`` for figures the thesis lacks), the
notebook whose cell produces it, and a caption. :func:`thesis_rl.plots.save_figure` refuses
unregistered slugs, the batch (:mod:`thesis_rl.app.batch`) checks that every registered slug was
produced, and ``figures/INDEX.md`` is written from this list.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class FigureSpec:
    """One figure: slug (file name), thesis number, producing notebook (stem) and caption."""

    slug: str
    thesis: str | None
    notebook: str
    caption: str


FIGURES: tuple[FigureSpec, ...] = (
    # --- 01_cvar ---------------------------------------------------------------------------------
    FigureSpec(
        "cvar-why",
        "[2.1]",
        "01_cvar",
        "A skewed reward with a heavy left tail: its mean, VaR_0.1 and CVaR_0.1, and the worst 10%.",
    ),
    FigureSpec(
        "cvar-rockafellar-uryasev",
        None,
        "01_cvar",
        "The Rockafellar-Uryasev objective (eq. 2.3) against nu: its maximum is CVaR, reached at VaR.",
    ),
    FigureSpec(
        "cvar-dual-envelope",
        None,
        "01_cvar",
        "The dual form (eq. 2.4): the worst-case density xi <= 1/alpha found by the linear program.",
    ),
    FigureSpec(
        "distortion-weights",
        None,
        "01_cvar",
        "Distortion risk measures: g(u) and the weight g'(u) each puts on the quantile at level u.",
    ),
    # --- 02_distributional_rl ----------------------------------------------------------------------
    FigureSpec(
        "wasserstein-area",
        None,
        "02_distributional_rl",
        "W1 between two discrete distributions: the area between their CDFs equals the area "
        "between their quantile functions (eq. 4.8).",
    ),
    FigureSpec(
        "quantile-projection",
        None,
        "02_distributional_rl",
        "Quantile projection of a bimodal mixture onto N = 5 atoms at the midpoint levels, and W1 "
        "of the projection as the levels are shifted: smallest at the midpoints (eqs. 4.14-4.16).",
    ),
    FigureSpec(
        "quantile-loss",
        "4.1 [A.2]",
        "02_distributional_rl",
        "Quantile loss rho_tau(u) for tau in {0.25, 0.5, 0.75, 0.9} (eq. 4.17), and its Huber "
        "variant with kappa = 0.5.",
    ),
    FigureSpec(
        "qrtd-chain",
        None,
        "02_distributional_rl",
        "Quantile-regression TD on a 5-state chain with random rewards: learned atoms against the "
        "exact return quantiles, their projection and the fixed point of the projected operator.",
    ),
    FigureSpec(
        "qrtd-w1",
        None,
        "02_distributional_rl",
        "W1 between the QR-TD estimate and the exact return distribution over training, per "
        "state; dashed: the projected operator's fixed point.",
    ),
    FigureSpec(
        "iqn-bimodal",
        None,
        "02_distributional_rl",
        "An IQN quantile function fitted by quantile regression to samples of a bimodal Gaussian "
        "mixture, against the exact quantile function and density.",
    ),
    # --- 03_ddpg_and_iqn ------------------------------------------------------------------------
    FigureSpec(
        "dpg-quadratic-critic",
        None,
        "03_ddpg_and_iqn",
        "The deterministic policy gradient (eq. 3.1) on a hand-made critic Q(x, a) = -(a - a*(x))^2/2: "
        "the action gradients at mu(x), and a tanh actor pulled onto the argmax by Adam.",
    ),
    FigureSpec(
        "ou-noise",
        None,
        "03_ddpg_and_iqn",
        "Ornstein-Uhlenbeck exploration noise (theta 0.15, sigma 0.3) decayed by 0.99 per episode: "
        "sample paths and their spread against the closed form.",
    ),
    FigureSpec(
        "iqn-car-quantiles",
        None,
        "03_ddpg_and_iqn",
        "An IQN critic trained by TD (eqs. 3.2-3.3) on noisy Car transitions to evaluate fixed "
        "policies: its quantile function at the start state against the exact return law.",
    ),
    FigureSpec(
        "actor-tau-samples",
        None,
        "03_ddpg_and_iqn",
        "The levels tau the actor samples for each distortion (neutral, CVaR_0.1, Wang, CPW, power) "
        "against their exact densities g'(u).",
    ),
    FigureSpec(
        "risk-estimate-samples",
        None,
        "03_ddpg_and_iqn",
        "The actor's sampled objective (eq. 3.12) on the full-throttle return: its spread for K = 8 "
        "levels against the exact CVaR_0.1, and its std against K for each distortion.",
    ),
    # --- 04_results_car ---------------------------------------------------------------------------
    FigureSpec(
        "car-trajectory-p0",
        "6.1 [5.1]",
        "04_results_car",
        "Car, P = 0: position, velocity and acceleration of the final policies of the Mean and CVaR "
        "agents (mean ± std over seeds), with the exact optimum (full throttle) dashed.",
    ),
    FigureSpec(
        "car-trajectory-p1",
        "6.2, 6.3 [5.2]",
        "04_results_car",
        "Car, P = 1: trajectories of both agents' final policies (mean ± std over seeds), with the "
        "exact optimum (accelerate to v = 1, cruise) dashed.",
    ),
    FigureSpec(
        "car-trajectory-p02",
        "6.4, 6.5 [5.6]",
        "04_results_car",
        "Car, P = 0.2: trajectories of the Mean and CVaR agents (mean ± std over seeds), with the "
        "risk-neutral and the CVaR-optimal plans dashed.",
    ),
    FigureSpec(
        "car-training-return",
        "[5.3]",
        "04_results_car",
        "Car, P = 0.2: mean evaluation return during training, mean ± 1 std over seeds, with the "
        "exact optima of both objectives.",
    ),
    FigureSpec(
        "car-training-cvar",
        "[5.4]",
        "04_results_car",
        "Car, P = 0.2: CVaR_0.1 of the evaluation returns during training, mean ± 1 std over seeds.",
    ),
    FigureSpec(
        "car-training-speeding",
        "[5.5]",
        "04_results_car",
        "Car, P = 0.2: speeding steps per evaluation episode during training, mean ± 1 std over "
        "seeds.",
    ),
    FigureSpec(
        "car-return-histogram",
        "6.6 [5.7]",
        "04_results_car",
        "Car, P = 0.2: returns of the final policies (alpha = 1 vs alpha = 0.1), pooled over "
        "seeds, with each agent's mean and CVaR_0.1.",
    ),
    FigureSpec(
        "car-critic-tail",
        "6.7",
        "04_results_car",
        "Car, P = 0.2: the critic's own CVaR_0.1 at the start state during training, against the "
        "discounted CVaR_0.1 an exact critic gives the two optimal plans.",
    ),
    FigureSpec(
        "car-frontier",
        None,
        "04_results_car",
        "The exact risk-return frontier of the Car (draft preset, P = 0.2): mean vs CVaR_0.1 of "
        "every optimal arrival (T, n), with each trained agent's final point and the thesis's.",
    ),
    FigureSpec(
        "car-critic-quantiles",
        None,
        "04_results_car",
        "Car, P = 0.2: the critic's quantile function at the start state against the exact "
        "(discounted) return distribution of its own policy, with the W1 distance.",
    ),
    FigureSpec(
        "car-frontier-final",
        None,
        "04_results_car",
        "The exact frontier of the finished thesis's Car preset (P = 0.2) with the trained agents' "
        "final points and the finished thesis's reported ones.",
    ),
    # --- 05_batch_rl_and_vae ------------------------------------------------------------------------
    FigureSpec(
        "oddacvar-diagram",
        "[4.1]",
        "05_batch_rl_and_vae",
        "O-DDACVaR as a diagram: the VAE proposes dataset-like actions, the actor perturbs them by at "
        "most lambda, the IQN critic's target follows the perturbed proposal at the next state.",
    ),
    FigureSpec(
        "offline-extrapolation-toy",
        None,
        "05_batch_rl_and_vae",
        "Extrapolation error on a one-state task with a narrow dataset: the critic's estimate and "
        "the exact value of the policy's action, for DDACVaR without a behaviour model and "
        "O-DDACVaR.",
    ),
    FigureSpec(
        "halfcheetah-dataset",
        None,
        "05_batch_rl_and_vae",
        "The generated medium dataset (a SAC policy's sampled actions): its episode returns and the "
        "forward velocity of its steps, with the speed limit above which the relabelled rewards are "
        "fined.",
    ),
    FigureSpec(
        "vae-training",
        None,
        "05_batch_rl_and_vae",
        "The VAE trained alone on the HalfCheetah dataset: reconstruction error, KL term and loss "
        "(eqs. 5.1-5.2) against its updates.",
    ),
    FigureSpec(
        "vae-decoded-actions",
        None,
        "05_batch_rl_and_vae",
        "Dataset actions against the VAE's samples D(s, z) and its mode D(s, 0) for the same "
        "states, per action coordinate.",
    ),
    # --- 06_results_halfcheetah ---------------------------------------------------------------------
    FigureSpec(
        "halfcheetah-training-cvar",
        "6.8 [5.8]",
        "06_results_halfcheetah",
        "HalfCheetah: CVaR_0.1 of the 5 evaluation returns during training, mean +- 1 std over "
        "seeds, for O-DDACVaR (Mean, CVaR), behaviour cloning and DDACVaR without the VAE, with "
        "the finished thesis's final levels.",
    ),
    FigureSpec(
        "halfcheetah-training-return",
        "6.9 [5.9]",
        "06_results_halfcheetah",
        "HalfCheetah: mean of the 5 evaluation returns during training, mean +- 1 std over seeds, "
        "with the finished thesis's final levels.",
    ),
    FigureSpec(
        "halfcheetah-training-speeding",
        "6.10 [5.10]",
        "06_results_halfcheetah",
        "HalfCheetah: steps above the speed limit per 200-step evaluation episode during training, "
        "mean +- 1 std over seeds (clipped at 0), with the dataset's rate over the first 200 steps "
        "of its episodes from rest.",
    ),
    FigureSpec(
        "halfcheetah-return-histogram",
        "6.11 [5.11]",
        "06_results_halfcheetah",
        "HalfCheetah: returns of the final policies over 500 episodes of 200 steps, pooled over "
        "seeds, with each agent's pooled mean and CVaR_0.1; the baselines in panels of their own.",
    ),
    FigureSpec(
        "offline-critic-estimates",
        None,
        "06_results_halfcheetah",
        "HalfCheetah: each critic's estimate of the discounted return at the evaluation start "
        "states during training, against the discounted return its final policy obtains in "
        "1000-step episodes and the approach the soft targets' time constant predicts.",
    ),
    FigureSpec(
        "offline-critic-gap",
        None,
        "06_results_halfcheetah",
        "HalfCheetah, the CVaR agent's critic gap: a fresh critic trained alone with the final "
        "actor frozen at two soft-target rates, against the value the policy obtains; and the "
        "data's discounted return-to-go beside the critic at the data's and the policy's actions, "
        "binned by speed.",
    ),
    # --- 07_car_diagnosis ---------------------------------------------------------------------------
    FigureSpec(
        "car-critic-evaluation",
        None,
        "07_car_diagnosis",
        "The IQN critic alone, learning full throttle's return law at the start state from a fixed "
        "replay (draft Car, P = 0.2): the Car recipe, faster target networks, and faster targets "
        "with a smaller Huber threshold, against the exact law.",
    ),
    FigureSpec(
        "car-critic-cliff",
        None,
        "07_car_diagnosis",
        "The IQN critic alone, trained on uniformly covering transitions with a searched target "
        "action: its CVaR_0.1 over the first action one cruising step before the goal, at P = 0.2 "
        "and with the fine certain (P = 1), against the exact step function of the fine.",
    ),
)


def figure_spec(slug: str) -> FigureSpec:
    """The registered :class:`FigureSpec` for ``slug``; ``KeyError`` naming the known slugs otherwise."""
    for spec in FIGURES:
        if spec.slug == slug:
            return spec
    known = ", ".join(s.slug for s in FIGURES) or "(none)"
    raise KeyError(
        f"figure slug {slug!r} is not registered; add it to thesis_rl.figure_registry.FIGURES (known: {known})"
    )


def slugs_for(notebook_stem: str) -> list[str]:
    """The slugs a chapter notebook produces."""
    return [s.slug for s in FIGURES if s.notebook == notebook_stem]
