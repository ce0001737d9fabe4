"""The offline training loop: O-DDACVaR, or a baseline (behaviour cloning, or DDACVaR without the
behaviour model), on a fixed dataset.

The loop (thesis §5 and §6.2; the O-RAAC code's schedule):

    load the dataset (a Minari id or a D4RL file); relabel its rewards with the stochastic
        speeding fine (seeded), so the data carries the risk the agent is asked to avoid
    O-DDACVaR with ``vae_pretrain_updates = n > 0``: fetch (or train) the VAE of this dataset and
        seed (:func:`train_vae`) and freeze it
    for each update:
        one agent update on a minibatch drawn uniformly from the dataset
        every ``eval_every`` updates: run the policy noise-free on the risky env for
            ``eval_episodes`` episodes of ``episode_steps`` steps and log a metrics row; stop if the
            critic has exploded; save a checkpoint
        (model selection, ``selection=True``: keep a copy of the agent at its best evaluation so
        far by its own objective, :func:`selection_key`)
    final evaluation: ``final_eval_episodes`` episodes (the thesis's 500 of 200 steps), the return
        histogram, and the critic's estimate at start states beside the discounted return actually
        obtained from them (the extrapolation check); with selection, the selected agent is
        evaluated on the same test episodes beside the final one

Model selection follows the thesis and O-RAAC (the best evaluation during training), with one
safeguard: the policy is selected on the training evaluations' episodes, whose fines and start
states are drawn apart from the final test's, so the test that reports the selected policy is not
the one that chose it. An evaluation of 5 episodes is noisy (its CVaR_0.1 is its worst episode),
so the selected policy's test result is typically below the evaluation that chose it.

A run is a pure function of its :class:`OfflineRunConfig` (the dataset's fingerprint and the seed
included) and lives in a run folder keyed by its hash (:mod:`thesis_rl.runs`): a finished run is
returned without retraining, an interrupted one resumes from its last checkpoint and ends with the same
metrics as an uninterrupted one, and a run whose losses become NaN or whose critic explodes stops with
:class:`~thesis_rl.runs.NonFiniteLossError`, keeping its last good checkpoint.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch
from tqdm import tqdm

from ..agents.bc import BCConfig
from ..agents.common import default_device, gradient_step, make_adam, speed_setup, torch_threads
from ..agents.ddacvar import DDACVaRConfig
from ..agents.factory import build_agent, config_from_data
from ..agents.offline import ODDACVaRConfig, vae_loss
from ..envs.relabel import relabel_rewards
from ..envs.risky import rollout_risky
from ..executors import config_device, train_runs
from ..identity import ABSENT, added
from ..nets import VAE
from ..offline_data import DatasetSampler, OfflineDataset
from ..quantile import quantile_midpoints
from ..risk import cvar
from ..runs import (
    NonFiniteLossError,
    Run,
    TrainingInterrupted,
    find_run,
    get_run,
)
from ..validate import check_choice, check_positive_ints, check_unit_interval
from .datasets import load_dataset

#: The agents by name, each with the config type it takes (:func:`build_agent` picks the agent
#: class): O-DDACVaR (VAE + perturbation actor + IQN critic); DDACVaR without a behaviour model (its
#: IQN critic and tanh actor trained on the data alone, the ablation of the VAE); and behaviour
#: cloning (a policy regressed onto the data's actions, no reward used).
AGENTS = {"oddacvar": ODDACVaRConfig, "ddacvar-no-vae": DDACVaRConfig, "bc": BCConfig}
RISKY_ENV = "thesis_rl/RiskyHalfCheetah-v0"
#: The agent of the best training evaluation (model selection), beside the final ``agent.pt``.
SELECTED = "selected.pt"
#: A critic whose estimate at the start states exceeds this many times the largest value any return
#: can have, max|r|/(1 − γ), has exploded: the run stops.
EXPLODE_FACTOR = 10.0


@dataclass(frozen=True)
class OfflineRunConfig:
    """One offline run; each field names the source of its default."""

    dataset: str = "thesis_rl/halfcheetah/medium-200k-v1"
    """A Minari dataset id (installed locally or generated here) or the path of a D4RL HDF5 file."""
    dataset_hash: str = ""
    """Fingerprint of the dataset's arrays (:func:`dataset_fingerprint`); "" = filled in when the
    run starts, so runs on a regenerated dataset never reuse runs on the old one."""
    variant: str = "thesis"
    """The stochastic fine: "thesis" (−100) or "oraac" (−70, forward reward removed) (thesis §6.2; the O-RAAC code, Urpí et al. 2021)."""
    penalty_prob: float = 0.05
    """Probability of the fine per step above the speed limit (thesis)."""
    penalty: float | None = None
    """The fine; None = the variant's (−100 thesis, −70 oraac)."""
    speed_limit: float = 4.0
    """Forward velocity above which steps are fined (thesis)."""
    relabel_seed: int = 0
    """Seed of the fines drawn onto the dataset's rewards (this project; the chapter's grid gives
    each seed its own draw, ``relabel_seed = seed``)."""
    agent: str = "oddacvar"
    """oddacvar (thesis), ddacvar-no-vae (the same critic and a plain actor, no behaviour model) or
    bc (behaviour cloning)."""
    seed: int = 0
    """Seed of everything in the run (this project)."""
    total_updates: int = 200_000
    """Gradient updates (O-RAAC halfcheetah: 200k)."""
    eval_every: int = 1000
    """Evaluate every this many updates (thesis)."""
    eval_episodes: int = 5
    """Noise-free episodes per evaluation during training (thesis)."""
    episode_steps: int = 200
    """Steps of an evaluation episode (thesis, O-RAAC)."""
    final_eval_episodes: int = 500
    """Episodes of the final policy's evaluation (finished thesis)."""
    eval_alpha: float = 0.1
    """CVaR level reported by the evaluations (thesis)."""
    value_episodes: int = 10
    """Episodes of 1000 steps from whose start states the critic's estimate is compared with the
    discounted return obtained (this project; 0 = skip)."""
    selection: bool = True
    """Keep the agent of the best training evaluation by its objective (:func:`selection_key`) and
    evaluate it beside the final one (thesis, O-RAAC: the best evaluation during training)."""
    agent_config: ODDACVaRConfig | DDACVaRConfig | BCConfig | None = field(default=None)
    """The agent's hyperparameters, its CVaR level α and distortion included; None = the agent's
    defaults (α = 1: the risk-neutral Mean agent, thesis; the DDACVaR baseline uses α = 1)."""
    device: str = added("cpu")
    """The device the run (and its VAE) trains on: cpu, cuda or cuda:N (this project: cpu, on
    which every recorded result was made); a run of its own on another device. Added after the
    first runs, which trained on the CPU: their hashes leave it out."""

    #: Offline run hashes were first taken when the run's config held α and the distortion beside
    #: agent_config (equal to the agent's): they still count there. Behaviour cloning has neither.
    RETIRED_FIELDS: ClassVar[dict[str, Any]] = {
        "alpha": lambda c: getattr(c.agent_config, "alpha", ABSENT),
        "distortion": lambda c: getattr(c.agent_config, "distortion", ABSENT),
    }

    def __post_init__(self):
        check_choice("agent", self.agent, sorted(AGENTS))
        check_choice("variant", self.variant, ("thesis", "oraac"))
        check_unit_interval("penalty_prob", self.penalty_prob)
        check_positive_ints(
            self,
            (
                "total_updates",
                "eval_every",
                "eval_episodes",
                "episode_steps",
                "final_eval_episodes",
            ),
        )
        if self.value_episodes < 0:
            raise ValueError(f"value_episodes must be ≥ 0, got {self.value_episodes}")
        object.__setattr__(self, "device", config_device(self.device))
        cls = AGENTS[self.agent]
        cfg = self.agent_config if self.agent_config is not None else cls()
        if not isinstance(cfg, cls):
            raise ValueError(
                f"agent {self.agent!r} needs agent_config of type {cls.__name__}, "
                f"got {type(cfg).__name__}"
            )
        object.__setattr__(self, "agent_config", cfg)

    @property
    def kind(self) -> str:
        """The run-folder prefix, e.g. ``offline-oddacvar``."""
        return f"offline-{self.agent}"

    @property
    def env_kwargs(self) -> dict[str, Any]:
        """Arguments of the risky env the policy is evaluated on (the relabelling's settings)."""
        return {
            "variant": self.variant, "penalty_prob": self.penalty_prob, "penalty": self.penalty,
            "speed_limit": self.speed_limit,
        }  # fmt: skip


def selection_key(config: OfflineRunConfig) -> str:
    """The evaluation statistic a run's model selection maximises: its agent's objective, the
    CVaR_α of the evaluation returns for a risk-averse agent (α < 1) and their mean for a
    risk-neutral one (α = 1) and for behaviour cloning (no objective of returns; its mean is the
    bar it is compared on)."""
    alpha = getattr(config.agent_config, "alpha", 1.0)
    return "eval_cvar" if alpha < 1.0 else "eval_mean"


# --- the dataset ---------------------------------------------------------------------------------


def dataset_fingerprint(dataset: OfflineDataset) -> str:
    """A short SHA-256 of the transitions (observations, actions, rewards, next observations,
    terminals): equal datasets have equal fingerprints, and a regenerated one almost surely not."""
    h = hashlib.sha256()
    for a in (dataset.observations, dataset.actions, dataset.rewards, dataset.next_observations,
              dataset.terminals):  # fmt: skip
        h.update(np.ascontiguousarray(a, dtype=np.float32).tobytes())
    return h.hexdigest()[:16]


_LOADED: dict[tuple, tuple[OfflineDataset, str]] = {}


def load_base_dataset(source: str) -> tuple[OfflineDataset, str]:
    """The dataset ``source`` (a Minari id or a D4RL path) and its fingerprint, loaded once per process."""
    key = ("base", source)
    if key not in _LOADED:
        data = load_dataset(source)
        _LOADED.clear()  # one dataset at a time: they are large
        _LOADED[key] = (data, dataset_fingerprint(data))
    return _LOADED[key]


def training_dataset(
    config: OfflineRunConfig, base: OfflineDataset | None = None
) -> OfflineDataset:
    """The dataset of ``config`` with its rewards relabelled by the run's stochastic fine."""
    if base is None:
        base, _ = load_base_dataset(config.dataset)
    return relabel_rewards(
        base, variant=config.variant, penalty_prob=config.penalty_prob, penalty=config.penalty,
        speed_limit=config.speed_limit, seed=config.relabel_seed,
    )  # fmt: skip


def with_fingerprint(
    config: OfflineRunConfig, base: OfflineDataset | None = None
) -> OfflineRunConfig:
    """``config`` with ``dataset_hash`` filled in from its dataset (checked if already set)."""
    fp = dataset_fingerprint(base) if base is not None else load_base_dataset(config.dataset)[1]
    if config.dataset_hash and config.dataset_hash != fp:
        raise ValueError(
            f"dataset {config.dataset!r} has fingerprint {fp}, the config was made for "
            f"{config.dataset_hash}: the dataset changed; rebuild the configs from it"
        )
    return dataclasses.replace(config, dataset_hash=fp)


# --- the VAE, trained once per dataset and seed -------------------------------------------------------


@dataclass(frozen=True)
class VAERunConfig:
    """A VAE trained alone on a dataset's (state, action) pairs (thesis §5.1; BCQ's loss and sizes)."""

    dataset: str
    """The dataset's source (see :class:`OfflineRunConfig`)."""
    dataset_hash: str
    """Its fingerprint (:func:`dataset_fingerprint`)."""
    seed: int = 0
    """Seed of the initialisation, the minibatches and the latent draws (this project)."""
    updates: int = 10_000
    """Gradient steps (this project)."""
    batch_size: int = 128
    """Minibatch size (O-RAAC)."""
    vae_lr: float = 1e-3
    """Adam learning rate (BCQ, O-RAAC)."""
    kl_weight: float = 0.5
    """Weight of the KL term (BCQ, O-RAAC)."""
    latent_dim: int | None = None
    """Latent size; None = 2·act_dim (BCQ)."""
    vae_hidden: tuple[int, ...] = (750, 750)
    """Hidden sizes of encoder and decoder (BCQ)."""
    log_every: int = 100
    """Log the losses every this many steps (this project)."""
    device: str = added("cpu")
    """The device it trains on (this project: cpu); added after the first VAEs, which trained on
    the CPU: their hashes leave it out."""

    def __post_init__(self):
        object.__setattr__(self, "device", config_device(self.device))

    @classmethod
    def of(cls, config: OfflineRunConfig) -> VAERunConfig:
        """The VAE an O-DDACVaR run with ``vae_pretrain_updates > 0`` uses."""
        a = config.agent_config
        return cls(
            dataset=config.dataset, dataset_hash=config.dataset_hash, seed=config.seed,
            updates=a.vae_pretrain_updates, batch_size=a.batch_size, vae_lr=a.vae_lr,
            kl_weight=a.kl_weight, latent_dim=a.latent_dim, vae_hidden=tuple(a.vae_hidden),
            device=config.device,
        )  # fmt: skip


def train_vae(
    config: VAERunConfig,
    dataset: OfflineDataset | None = None,
    root: str | Path | None = None,
    progress: bool = True,
    device=None,
    num_threads: int | None = 1,
) -> Run:
    """Train (or fetch the finished) VAE of ``config``; its weights are ``vae.pt`` in the run folder
    and its metrics rows hold the loss, reconstruction and KL terms every ``log_every`` steps.
    ``num_threads``: torch's intra-op threads while training (see :func:`train_offline`);
    ``device``: ``config.device`` set to this one (see :func:`train_offline`)."""
    if device is not None:
        config = dataclasses.replace(config, device=str(device))
    finished = find_run("vae", config, root)
    if finished is not None:
        return finished
    with torch_threads(num_threads):
        return _train_vae(config, dataset, root, progress)


def _train_vae(config: VAERunConfig, dataset, root, progress) -> Run:
    speed_setup()
    if dataset is None:
        dataset, _ = load_base_dataset(config.dataset)
    fp = dataset_fingerprint(dataset)
    if fp != config.dataset_hash:
        raise ValueError(
            f"the dataset's fingerprint is {fp}, the VAE config says {config.dataset_hash}"
        )
    device = torch.device(config.device)
    run = get_run("vae", config, root)
    torch.manual_seed(config.seed)
    vae = VAE(dataset.obs_dim, dataset.act_dim, config.latent_dim, config.vae_hidden).to(device)

    opt = make_adam(vae.parameters(), config.vae_lr)
    gen = torch.Generator()  # on the CPU: the same draws on any device
    gen.manual_seed(config.seed + 11)
    sampler = DatasetSampler(dataset, config.seed + 12, device)
    rows, start = [], time.perf_counter()
    for step in tqdm(range(1, config.updates + 1), disable=not progress, desc=run.path.name,
                     unit="update", mininterval=1.0):  # fmt: skip
        batch = sampler.sample(config.batch_size)
        loss, recon, kl = vae_loss(vae, batch.obs, batch.act, config.kl_weight, gen)
        gradient_step(opt, loss)
        if step % config.log_every == 0 or step == config.updates:
            row = {"update": step, "vae_loss": loss.item(), "recon_loss": recon.item(),
                   "kl": kl.item()}  # fmt: skip
            if not all(math.isfinite(v) for v in row.values()):
                raise NonFiniteLossError(f"the VAE's loss became {row} at step {step}")
            rows.append(row)
    run.write_metrics(rows)
    run.save_torch("vae.pt", vae.state_dict())
    run.finish(
        {"updates": config.updates, "final": rows[-1], "seconds": time.perf_counter() - start},
        device=device,
    )
    return run


def load_vae(run: Run, obs_dim: int, act_dim: int, device=None) -> VAE:
    """The trained VAE of a finished :func:`train_vae` run, on ``device`` (default: the CPU)."""
    cfg = run.config
    vae = VAE(obs_dim, act_dim, cfg["latent_dim"], cfg["vae_hidden"])
    vae.load_state_dict(run.load_torch("vae.pt"))
    return vae.to(device or "cpu")


# --- evaluation ------------------------------------------------------------------------------------


def critic_start_values(agent, start_obs: np.ndarray, alpha: float, n_levels: int = 32) -> dict:
    """The critic's mean and CVaR_α of Z(x0, π(x0)) at each start observation, by the midpoint rule
    on ``n_levels`` levels (its estimate of the discounted return from there): (n,) each."""
    taus = quantile_midpoints(n_levels).astype(np.float32)  # (L,)
    z = agent.quantiles(start_obs, taus)  # (n, L)
    tail = agent.quantiles(start_obs, (alpha * taus).astype(np.float32))  # (n, L)
    return {"mean": z.mean(axis=1), "cvar": tail.mean(axis=1)}


def _eval_seed(config: OfflineRunConfig, index: int) -> int:
    """An evaluation seed independent of the training generators."""
    return int(np.random.SeedSequence([config.seed, 17, index]).generate_state(1)[0])


def evaluate_offline(
    agent, config: OfflineRunConfig, n_episodes: int, seed: int, detailed: bool = False
) -> dict:
    """The policy noise-free on the risky env: mean return, CVaR_α, speeding steps and fines per
    episode over ``n_episodes`` episodes of ``config.episode_steps`` steps, and the critic's own
    estimate at their start states. ``detailed`` adds the returns themselves and, with
    ``config.value_episodes > 0``, the critic's estimate beside the discounted return of 1000-step
    episodes from their start states."""
    gamma = config.agent_config.gamma
    out = rollout_risky(
        agent.act, n_episodes, config.episode_steps, seed, env_id=RISKY_ENV,
        env_kwargs=config.env_kwargs, gamma=gamma,
    )  # fmt: skip
    returns = np.asarray(out["returns"], dtype=float)  # (n,)
    has_critic = hasattr(agent, "quantiles")  # behaviour cloning has none
    if has_critic:
        critic = critic_start_values(agent, np.asarray(out["start_obs"]), config.eval_alpha)
    row = {
        "eval_mean": float(returns.mean()),
        "eval_cvar": float(cvar(returns, config.eval_alpha)),
        "eval_speeding": float(np.mean(out["speeding_steps"])),
        "eval_fines": float(np.mean(out["penalties"])),
        "eval_x_velocity": float(np.mean(out["mean_x_velocity"])),
        "critic_value": float(critic["mean"].mean()) if has_critic else None,
        "critic_cvar": float(critic["cvar"].mean()) if has_critic else None,
        "discounted_return": float(np.mean(out["discounted_returns"])),
    }
    if detailed:
        row["returns"] = returns.tolist()
        row["speeding_steps"] = np.asarray(out["speeding_steps"], dtype=float).tolist()
        if config.value_episodes > 0 and has_critic:
            long = rollout_risky(
                agent.act, config.value_episodes, 1000, seed + 1, env_id=RISKY_ENV,
                env_kwargs=config.env_kwargs, gamma=gamma,
            )  # fmt: skip
            est = critic_start_values(agent, np.asarray(long["start_obs"]), config.eval_alpha)
            row["value_check"] = {
                "episode_steps": 1000,
                "critic_mean": est["mean"].tolist(),
                "discounted_return": np.asarray(long["discounted_returns"], float).tolist(),
            }
    return row


# --- the loop ------------------------------------------------------------------------------------


def make_agent(config: OfflineRunConfig, obs_dim: int, act_dim: int, device=None):
    """The run's agent on ``device`` (default: the run's), its networks initialised from the run's
    seed."""
    device = config.device if device is None else device
    return build_agent(config.agent_config, obs_dim, act_dim, seed=config.seed, device=device)


def _check_finite(losses: dict[str, float], n_updates: int) -> None:
    for name, value in losses.items():
        if not math.isfinite(value):
            raise NonFiniteLossError(
                f"{name} became {value} at update {n_updates}; the run stopped and kept its last "
                "good checkpoint. Lower the learning rates or scale the rewards (reward_scale)."
            )


def _check_critic(row: dict, limit: float, n_updates: int) -> None:
    value = row["critic_value"]
    if value is None:  # no critic (behaviour cloning)
        return
    if not math.isfinite(value) or abs(value) > limit:
        raise NonFiniteLossError(
            f"the critic exploded: its estimate at the start states is {value:.4g} at update "
            f"{n_updates}, beyond {limit:.4g} ({EXPLODE_FACTOR:g} × the largest possible |return|, "
            "max|r|/(1 − γ)); the run stopped and kept its last good checkpoint. Lower the "
            "critic's learning rate, or use O-DDACVaR's behaviour model (agent='oddacvar')."
        )


def train_offline(
    config: OfflineRunConfig,
    base: OfflineDataset | None = None,
    root: str | Path | None = None,
    progress: bool = True,
    checkpoint_every: int | None = None,
    interrupt_after: int | None = None,
    device=None,
    num_threads: int | None = 1,
) -> Run:
    """Train (or resume, or fetch the finished) offline run of ``config`` and return its :class:`Run`.

    ``base``: the dataset already loaded (else it is loaded from ``config.dataset``).
    ``checkpoint_every`` (updates, a multiple of ``eval_every``; default: every evaluation).
    ``interrupt_after=n`` stops with :class:`~thesis_rl.runs.TrainingInterrupted` after n updates
    in this call (a stand-in for a killed process, for tests). ``num_threads``: torch's intra-op
    threads while training (1: a second run can use the other core); None leaves it alone.
    ``device``: the run's device (``config.device``, the CPU unless asked) set to this one: a run
    on another device is a run of its own, in a folder of its own, and so is its VAE.
    """
    if not isinstance(config, OfflineRunConfig):
        raise ValueError(f"train_offline needs an OfflineRunConfig, got {type(config).__name__}")
    if device is not None:
        config = dataclasses.replace(config, device=str(device))
    every = config.eval_every if checkpoint_every is None else checkpoint_every
    if every < 1 or every % config.eval_every:
        raise ValueError(
            f"checkpoint_every must be a positive multiple of eval_every ({config.eval_every}), "
            f"got {every}"
        )
    if base is None:
        base, _ = load_base_dataset(config.dataset)
    config = with_fingerprint(config, base)
    finished = find_run(config.kind, config, root)
    if finished is not None:
        return finished
    with torch_threads(num_threads):
        return _train(config, base, root, progress, every, interrupt_after)


def _train(config, base, root, progress, checkpoint_every, interrupt_after) -> Run:
    speed_setup()
    device = torch.device(config.device)
    data = training_dataset(config, base)
    c, a = config, config.agent_config
    limit = EXPLODE_FACTOR * float(np.abs(data.rewards).max()) / max(1.0 - a.gamma, 1e-6)
    agent = make_agent(c, data.obs_dim, data.act_dim, device)
    n_rows, vae_frozen_at = 0, None
    best: dict[str, Any] | None = None  # {"update", "score", "agent"}: the selection so far
    key = selection_key(c)
    if c.agent == "oddacvar" and a.vae_pretrain_updates > 0:
        vae_run = train_vae(VAERunConfig.of(c), base, root, progress)
        agent.vae.load_state_dict(vae_run.load_torch("vae.pt"))
        agent.freeze_vae()
        vae_frozen_at = 0
    sampler = DatasetSampler(data, c.seed + 2, device)
    run = get_run(c.kind, c, root)

    def restore(state) -> int:
        nonlocal n_rows, vae_frozen_at, best
        agent.load_state_dict(state["agent"])
        sampler.load_state_dict(state["sampler"])
        n_rows, vae_frozen_at, best = state["n_rows"], state["vae_frozen_at"], state.get("best")
        return n_rows

    run.resume(restore)
    start, done_here = time.perf_counter(), 0
    last: dict[str, float] = {}
    with run.progress_bar(c.total_updates, agent.n_updates, progress, "update") as bar:
        while agent.n_updates < c.total_updates:
            losses = agent.update(sampler.sample(a.batch_size))
            _check_finite(losses, agent.n_updates)
            last.update(losses)
            if vae_frozen_at is None and getattr(agent, "vae_trainable", True) is False:
                vae_frozen_at = agent.n_updates
            bar.update(1)
            done_here += 1
            n = agent.n_updates
            if n % c.eval_every == 0:
                row = {"update": n, **last, "vae_frozen": vae_frozen_at is not None}
                row.update(evaluate_offline(agent, c, c.eval_episodes, _eval_seed(c, n_rows)))
                _check_critic(row, limit, n)
                run.log(row)
                n_rows += 1
                if c.selection and (best is None or row[key] > best["score"]):
                    best = {"update": n, "score": row[key],
                            "agent": copy.deepcopy(agent.state_dict())}  # fmt: skip
                bar.set_postfix(
                    ret=f"{row['eval_mean']:.0f}", cvar=f"{row['eval_cvar']:.0f}",
                    speeding=f"{row['eval_speeding']:.1f}",
                )  # fmt: skip
                if n % checkpoint_every == 0 and n < c.total_updates:
                    run.checkpoint(
                        {"agent": agent.state_dict(), "sampler": sampler.state_dict(),
                         "n_rows": n_rows, "vae_frozen_at": vae_frozen_at, "best": best},
                    )  # fmt: skip
            if interrupt_after is not None and done_here >= interrupt_after:
                raise TrainingInterrupted(
                    f"stopped after {done_here} updates on request (update {n})"
                )
    seconds = time.perf_counter() - start
    test_seed = _eval_seed(c, 10**6)
    final = evaluate_offline(agent, c, c.final_eval_episodes, test_seed, detailed=True)
    _check_critic(final, limit, agent.n_updates)
    run.save_torch("agent.pt", agent.state_dict())
    summary = {
        "final": final, "updates": agent.n_updates, "vae_frozen_at": vae_frozen_at,
        "train_seconds": seconds,
    }  # fmt: skip
    if best is not None:  # the same test episodes (fines and start states) as the final policy's
        chosen = make_agent(c, data.obs_dim, data.act_dim, device)
        chosen.load_state_dict(best["agent"])
        selected = evaluate_offline(chosen, c, c.final_eval_episodes, test_seed, detailed=True)
        summary["selected"] = {**selected, "update": best["update"], "selection_key": key,
                               "selection_score": best["score"]}  # fmt: skip
        run.save_torch(SELECTED, best["agent"])
    run.finish(summary, device=device)
    run.drop_checkpoint()
    return run


def run_config(run: Run) -> OfflineRunConfig:
    """Rebuild the :class:`OfflineRunConfig` stored in a run folder."""
    data = dict(run.config)
    agent_cfg = data.pop("agent_config")
    agent_config = config_from_data(AGENTS[data["agent"]], agent_cfg)
    return OfflineRunConfig(**data, agent_config=agent_config)


def load_agent(run: Run, obs_dim: int, act_dim: int, device=None, policy: str = "final"):
    """The final agent of a finished offline run (networks restored from ``agent.pt``), or with
    ``policy="selected"`` the agent its model selection kept (``selected.pt``), on ``device``
    (default :func:`~thesis_rl.agents.common.default_device`, whatever the run trained on)."""
    files = {"final": "agent.pt", "selected": SELECTED}
    if policy not in files:
        raise ValueError(f"policy must be 'final' or 'selected', got {policy!r}")
    if not run.file(files[policy]).exists():
        raise FileNotFoundError(
            f"run {run.path.name} has no {policy} agent ({files[policy]}): it was trained "
            "without model selection; train it again with selection=True"
        )
    agent = make_agent(
        run_config(run), obs_dim, act_dim, default_device() if device is None else device
    )
    agent.load_state_dict(run.load_torch(files[policy]))
    return agent


def run_offline_grid(
    configs: list[OfflineRunConfig],
    workers: int = 2,
    root: str | Path | None = None,
    progress: bool = False,
    **grid,
) -> list[Run]:
    """Train every config (finished runs are reused) as grids of
    :func:`thesis_rl.executors.train_runs` (``grid``: its ``executor``, local processes by
    default, the executor's options and ``device``, every run's and VAE's, default
    ``$THESIS_RL_DEVICE``, else the CPU) and return the runs in the order given: first the
    distinct VAEs the O-DDACVaR runs share, then the runs themselves.
    The configs need their ``dataset_hash`` (:func:`with_fingerprint`)."""
    if any(not c.dataset_hash for c in configs):
        raise ValueError("run_offline_grid needs configs with dataset_hash set (with_fingerprint)")
    vaes = list(dict.fromkeys(
        VAERunConfig.of(c) for c in configs
        if c.agent == "oddacvar" and c.agent_config.vae_pretrain_updates > 0
    ))  # fmt: skip
    train_runs(train_vae, vaes, root, workers, progress, "VAEs", kind="vae", **grid)
    return train_runs(train_offline, configs, root, workers, progress, **grid)
