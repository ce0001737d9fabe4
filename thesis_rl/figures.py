"""The figure registry and the papermill batch behind ``thesis-rl figures``.

Every figure the project makes is listed once in :data:`FIGURES`: its stable slug, the thesis figure it
reproduces (draft numbering, finished-thesis number in brackets, or ``None`` for figures the thesis lacks),
the notebook whose cell produces it, and a caption. ``save_figure`` refuses unregistered slugs, the batch
checks that every registered slug was produced, and ``figures/INDEX.md`` is written from this list.
"""

from __future__ import annotations

import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from ._io import atomic_write_text
from .paths import build_dir, check_profile, figures_dir, project_root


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
        "the exact value of the policy's action, for the plain offline baseline and O-DDACVaR.",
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
    FigureSpec(
        "offline-critic-estimates",
        None,
        "05_batch_rl_and_vae",
        "HalfCheetah: each critic's estimate of the discounted return at the evaluation start "
        "states against the discounted return obtained, for the offline baseline and O-DDACVaR.",
    ),
    # --- 06_results_halfcheetah ---------------------------------------------------------------------
    FigureSpec(
        "halfcheetah-dataset",
        None,
        "06_results_halfcheetah",
        "The generated medium dataset: its episode returns and the forward velocity of its steps, "
        "with the speed limit above which the relabelled rewards are fined.",
    ),
    FigureSpec(
        "halfcheetah-training-cvar",
        "6.8 [5.8]",
        "06_results_halfcheetah",
        "HalfCheetah: CVaR_0.1 of the 5 evaluation returns during training, mean +- 1 std over "
        "seeds, for O-DDACVaR (Mean, CVaR) and the offline baseline.",
    ),
    FigureSpec(
        "halfcheetah-training-return",
        "6.9 [5.9]",
        "06_results_halfcheetah",
        "HalfCheetah: mean of the 5 evaluation returns during training, mean +- 1 std over seeds.",
    ),
    FigureSpec(
        "halfcheetah-training-speeding",
        "6.10 [5.10]",
        "06_results_halfcheetah",
        "HalfCheetah: steps above the speed limit per 200-step evaluation episode during training, "
        "mean +- 1 std over seeds.",
    ),
    FigureSpec(
        "halfcheetah-return-histogram",
        "6.11 [5.11]",
        "06_results_halfcheetah",
        "HalfCheetah: returns of the final policies over 500 episodes of 200 steps, pooled over "
        "seeds, with each agent's mean and CVaR_0.1.",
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
        f"figure slug {slug!r} is not registered; add it to thesis_rl.figures.FIGURES (known: {known})"
    )


def notebooks_dir() -> Path:
    """The folder holding the chapter notebooks."""
    return project_root() / "notebooks"


def chapter_notebooks() -> list[Path]:
    """The paired ``.ipynb`` chapters in reading order (by file name)."""
    return sorted(notebooks_dir().glob("[0-9][0-9]_*.ipynb"))


def slugs_for(notebook_stem: str) -> list[str]:
    """The slugs a chapter notebook produces."""
    return [s.slug for s in FIGURES if s.notebook == notebook_stem]


def write_index(profile: str) -> Path:
    """Write ``INDEX.md`` (slug → thesis figure → notebook → caption) beside the figures of ``profile``."""
    out = figures_dir(profile)
    lines = [
        "# Figure index",
        "",
        "Regenerate with `thesis-rl figures` (profile `quick`). Thesis numbers use the draft's numbering,",
        "with the finished thesis's number in brackets; a dash marks a figure the thesis does not have.",
        "",
        "| figure | thesis | notebook | caption |",
        "|---|---|---|---|",
    ]
    for s in FIGURES:
        lines.append(
            f"| [`{s.slug}`]({s.slug}.png) | {s.thesis or '–'} | "
            f"`notebooks/{s.notebook}.ipynb` | {s.caption} |"
        )
    return atomic_write_text(out / "INDEX.md", "\n".join(lines) + "\n")


class NotebookFailed(RuntimeError):
    """A chapter notebook raised while the batch executed it."""


def _describe_failure(nb_path: Path, executed: Path, exc: Exception) -> str:
    index = getattr(exc, "cell_index", None)
    ename = getattr(exc, "ename", type(exc).__name__)
    evalue = getattr(exc, "evalue", str(exc))
    source = (getattr(exc, "source", "") or "").strip().splitlines()
    first = next((line for line in source if line.strip() and not line.startswith("#")), "")
    where = f"cell {index} of {executed}" if index is not None else f"{executed}"
    if first:
        where += f" (the cell starting `{first[:80]}`)"
    return f"notebook {nb_path.name} failed in {where}: {ename}: {evalue}"


#: Arguments of the kernels the batch starts: ipykernel's start-up notice about its TCP transport
#: (local kernels, nothing crosses a network) says nothing about the chapter, so it is silenced.
KERNEL_ARGUMENTS = ["--IPKernelApp.log_level=ERROR"]
#: The matplotlib backend of the batch's kernels (JupyterLab's): figures become cell outputs.
INLINE_BACKEND = "module://matplotlib_inline.backend_inline"


def executed_dir(profile: str) -> Path:
    """Where the batch writes the executed chapters of ``profile``: ``build/notebooks/<profile>/``."""
    return build_dir() / "notebooks" / check_profile(profile)


def run_notebook(
    nb_path: Path, profile: str, out_dir: Path, seed: int | None = None, progress: bool = False
) -> Path:
    """Execute one chapter with papermill at ``profile``; return the executed copy's path.

    ``progress``: show papermill's bar over the chapter's cells and forward what the chapter writes
    to stderr (the progress bars of its training runs) to this process's stderr as it comes."""
    import papermill as pm
    from papermill.exceptions import PapermillExecutionError

    out_dir.mkdir(parents=True, exist_ok=True)
    target = out_dir / nb_path.name
    params = {"PROFILE": profile}
    if seed is not None:
        params["SEED"] = seed
    env_backup = {k: os.environ.get(k) for k in ("MPLBACKEND", "THESIS_RL_PROFILE")}
    # The inline backend, as in JupyterLab: each figure a cell leaves open becomes an image output
    # of that cell, so the executed copy shows what the chapter saved.
    os.environ["MPLBACKEND"] = INLINE_BACKEND
    os.environ["THESIS_RL_PROFILE"] = profile
    try:
        pm.execute_notebook(
            str(nb_path),
            str(target),
            parameters=params,
            kernel_name="python3",
            cwd=str(nb_path.parent),
            progress_bar=progress,
            stderr_file=sys.stderr if progress else None,
            extra_arguments=KERNEL_ARGUMENTS,
        )
    except PapermillExecutionError as exc:
        raise NotebookFailed(_describe_failure(nb_path, target, exc)) from exc
    finally:
        for k, v in env_backup.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    return target


def run_batch(
    profile: str = "quick",
    only: list[str] | None = None,
    keep_going: bool = False,
    seed: int | None = None,
    out_dir: Path | None = None,
    progress: bool = False,
) -> int:
    """Execute every chapter (or those producing ``only``) and regenerate the figures; 0 on success.
    ``progress``: see :func:`run_notebook` (the command line turns it on)."""
    check_profile(profile)
    wanted = set(only or [])
    for slug in wanted:
        figure_spec(slug)  # an unknown slug fails before anything runs
    notebooks = chapter_notebooks()
    if not notebooks:
        print(f"no chapter notebooks found in {notebooks_dir()}", file=sys.stderr)
        return 2
    if wanted:
        stems = {figure_spec(s).notebook for s in wanted}
        notebooks = [nb for nb in notebooks if nb.stem in stems]
    out_dir = out_dir or executed_dir(profile)
    failures: list[str] = []
    t_all = time.perf_counter()
    for i, nb in enumerate(notebooks, 1):
        print(f"[{i}/{len(notebooks)}] {nb.name} (profile {profile}) ...", flush=True)
        t0 = time.perf_counter()
        try:
            run_notebook(nb, profile, out_dir, seed=seed, progress=progress)
        except NotebookFailed as exc:
            print(f"  FAILED: {exc}", file=sys.stderr, flush=True)
            failures.append(str(exc))
            if not keep_going:
                break
            continue
        made = slugs_for(nb.stem)
        missing = [s for s in made if not (figures_dir(profile) / f"{s}.png").exists()]
        dt = time.perf_counter() - t0
        if missing:
            msg = f"notebook {nb.name} ran but did not produce: {', '.join(missing)}"
            print(f"  FAILED: {msg}", file=sys.stderr, flush=True)
            failures.append(msg)
            if not keep_going:
                break
        else:
            print(f"  done in {dt:.1f} s: {len(made)} figure(s)", flush=True)
    index = write_index(profile)
    total = time.perf_counter() - t_all
    print(f"figure index: {index}  (total {total:.1f} s)")
    if failures:
        print(f"{len(failures)} notebook(s) failed:", file=sys.stderr)
        for f in failures:
            print(f"  {f}", file=sys.stderr)
        return 1
    return 0


def gallery_markdown(columns: int = 3, width: int = 260) -> str:
    """HTML-in-markdown thumbnails of every registered figure, grouped by notebook (for the README)."""
    out: list[str] = []
    for stem in dict.fromkeys(s.notebook for s in FIGURES):
        specs = [s for s in FIGURES if s.notebook == stem]
        out.append(f"**{stem}**\n")
        out.append("<table>")
        for row in range(0, len(specs), columns):
            cells = "".join(
                f'<td><a href="figures/{s.slug}.png"><img src="figures/{s.slug}.png" '
                f'width="{width}" alt="{s.slug}"></a><br><code>{s.slug}</code></td>'
                for s in specs[row : row + columns]
            )
            out.append(f"<tr>{cells}</tr>")
        out.append("</table>\n")
    return "\n".join(out)
