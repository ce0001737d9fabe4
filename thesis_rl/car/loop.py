"""Online training on the Car: the loop, its evaluation schedule, checkpoints, resume and a run grid.

The loop (thesis §3.3, DDPG's Algorithm 1 with the thesis's exploration):

    for each environment step:
        act: uniform random during the warm-up, else clip(μ(x) + OU noise, −1, 1)
        step the Car, store (x, a, r, x', terminated) in the replay buffer
        after the warm-up: one agent update on a replay minibatch
        at the end of an episode: reset the env and the OU noise (whose scale decays per episode);
            every ``eval_every`` episodes: evaluate μ noise-free and log a metrics row;
            every ``checkpoint_every`` episodes: save a checkpoint

A run is a pure function of its :class:`CarRunConfig` (seed included). It lives in a run folder keyed
by the config's hash (:mod:`thesis_rl.runs`); a finished run is returned without retraining, and an
interrupted one resumes from its last checkpoint and ends with the same metrics as an uninterrupted
one. The checkpoint holds the networks, targets, optimisers, replay buffer, noise, environment and
every generator.
"""

from __future__ import annotations

import copy
import dataclasses
import pickle
import random
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch

from ..agents.common import (
    OUNoise,
    default_device,
    first_nonfinite,
    loss_floats,
    speed_setup,
    torch_threads,
)
from ..agents.ddacvar import DDACVaRConfig
from ..agents.ddpg import DDPGConfig
from ..agents.factory import build_agent, config_from_data
from ..compiled import compile_seconds, compiled_update
from ..envs.car import CarEnv, car_params
from ..executors import config_device, train_runs
from ..identity import added
from ..replay import ReplayBuffer
from ..runs import (
    NonFiniteLossError,
    Run,
    TrainingInterrupted,
    find_run,
    get_run,
)
from ..validate import check_choice, check_positive_int, check_positive_ints, check_unit_interval
from .evaluate import evaluate_agent, start_obs

#: The agents by name and the config type each takes (its subclasses included: this project's
#: options and the static objective are DDACVaR configs; :func:`build_agent` picks the class).
AGENTS = {"ddacvar": DDACVaRConfig, "ddpg": DDPGConfig}
#: The selected checkpoint of a run with ``select_metric`` (the agent's state, as ``agent.pt``).
BEST = "best.pt"
#: Metrics the thesis's model selection may score (None: no selection).
SELECT_METRICS = (None, "eval_mean", "eval_cvar")


@dataclass(frozen=True)
class CarRunConfig:
    """One online Car run; each field names the source of its default."""

    preset: str = "draft"
    """Car preset: draft (the thesis draft) or final (the finished thesis) (draft §6.1, finished thesis §5.1)."""
    penalty_prob: float = 0.2
    """P: probability of the speeding penalty per transition above v = 1 (thesis; 0.2 = risk case)."""
    max_steps: int = 400
    """Time limit of an episode in transitions (thesis); tests shorten it."""
    agent: str = "ddacvar"
    """ddacvar (IQN critic, risk-distorted actor) or ddpg (scalar critic) (thesis). The actor's
    risk level α and distortion are the agent's (``agent_config.alpha``, ``.distortion``)."""
    seed: int = 0
    """Seed of everything in the run (this project)."""
    total_steps: int = 20_000
    """Environment steps in the run, warm-up included (this project: about 2 minutes on one core)."""
    warmup_steps: int = 2_000
    """Uniform random steps before learning (thesis: 25,000 on long tasks; scaled to the Car)."""
    eval_every: int = 10
    """Evaluate every this many training episodes (thesis)."""
    eval_episodes: int = 500
    """Noise-free episodes per evaluation during training (thesis)."""
    final_eval_episodes: int = 5000
    """Noise-free episodes in the final policy's evaluation (thesis draft)."""
    eval_alpha: float = 0.1
    """CVaR level reported by the evaluations (thesis)."""
    replay_capacity: int = 1_000_000
    """Replay buffer capacity (thesis)."""
    ou_theta: float = 0.15
    """Mean reversion θ of the Ornstein–Uhlenbeck exploration noise (thesis)."""
    ou_sigma: float = 0.3
    """Scale σ of the Ornstein–Uhlenbeck noise (thesis)."""
    ou_decay: float = 0.99
    """Per-episode decay factor of σ (thesis: exponential decay; rate: this project)."""
    ou_sigma_min: float = 0.0
    """Floor of the decayed σ (this project)."""
    explore_random_prob: float = 0.0
    """Probability that a training step after the warm-up takes a uniform random action instead of
    clip(μ(x) + OU noise) (ε-uniform exploration; 0 = thesis; this project)."""
    random_start_prob: float = 0.0
    """Probability that a training episode after the warm-up starts at a random state, x uniform in
    [x0, x_goal) and v uniform in [0, random_start_vmax] ("exploring starts"); evaluation always
    starts at x0 (0 = thesis; this project: under study, not shown to fix the Car)."""
    random_start_vmax: float = 1.5
    """Upper end of the random start velocity (this project)."""
    agent_config: DDACVaRConfig | DDPGConfig | None = field(default=None)
    """The agent's hyperparameters, its risk level and distortion included; None = the agent's
    defaults (for DDACVaR: α = 1, the risk-neutral Mean agent)."""
    select_metric: str | None = None
    """The thesis's model selection: also keep the checkpoint whose evaluations score best on this
    metric, "eval_mean" (P = 1) or "eval_cvar" (P = 0.2), and re-evaluate it on fresh episodes at
    the end (draft §6.1.2–6.1.3); None = the final policy only."""
    select_window: int = 1
    """Evaluations averaged into the selection score, the checkpoint being the window's last one
    (thesis: a window of 10 at P = 0.2, the single evaluation at P = 1)."""
    select_patience: int | None = None
    """Episodes without a better score after which the selection stops looking, as early stopping
    would (thesis, P = 1: 100); None = the whole run. Training itself runs on to total_steps."""
    train_max_steps: int | None = None
    """Time limit of a training episode in transitions, a bootstrapped truncation like the task's
    own; evaluations keep max_steps (None = max_steps, the thesis; this project: an agent that
    drives away from the goal then wastes fewer steps per episode)."""
    curriculum_steps: int = 0
    """Environment steps at the start of the run during which every speeding transition is fined
    (P = 1) before the run's penalty_prob applies; evaluations always use penalty_prob (0 = thesis;
    this project)."""
    compile: bool = added(False)
    """Run the update's losses through ``torch.compile`` (:mod:`thesis_rl.compiled`), compiled once
    per worker process: the same draws, floats that differ in the last bits, so a run of its own
    (False = eager, the bit-for-bit reference; this project). The thesis's DDACVaR agent only.
    Added after the first runs: their hashes leave it out while False."""
    device: str = added("cpu")
    """The device the run trains on: cpu, cuda or cuda:N (this project: cpu, on which every
    recorded result was made). A run on another device rounds differently, so it is a run of its
    own; added after the first runs, which trained on the CPU: their hashes leave it out."""

    #: The run hashes were first taken when a CarRunConfig also held the actor's ``alpha`` and
    #: ``distortion`` (the DDACVaR config's; 1 and "cvar" for DDPG): they still count there.
    RETIRED_FIELDS: ClassVar[dict[str, Any]] = {
        "alpha": lambda c: c.agent_config.alpha if c.agent == "ddacvar" else 1.0,
        "distortion": lambda c: c.agent_config.distortion if c.agent == "ddacvar" else "cvar",
    }

    def __post_init__(self):
        check_choice("agent", self.agent, sorted(AGENTS))
        check_choice("preset", self.preset, ("draft", "final"))
        for name in ("penalty_prob", "explore_random_prob", "random_start_prob"):
            check_unit_interval(name, getattr(self, name))
        check_positive_ints(
            self, ("max_steps", "total_steps", "eval_every", "eval_episodes", "final_eval_episodes")
        )
        if self.warmup_steps < 0:
            raise ValueError(f"warmup_steps must be ≥ 0, got {self.warmup_steps}")
        check_choice("select_metric", self.select_metric, SELECT_METRICS)
        if self.select_window < 1 or (
            self.select_patience is not None and self.select_patience < 1
        ):
            raise ValueError(
                f"select_window and select_patience must be positive, got {self.select_window}, "
                f"{self.select_patience}"
            )
        if self.train_max_steps is not None:
            check_positive_int("train_max_steps", self.train_max_steps)
        if self.curriculum_steps < 0:
            raise ValueError(f"curriculum_steps must be ≥ 0, got {self.curriculum_steps}")
        object.__setattr__(self, "device", config_device(self.device))
        cls = AGENTS[self.agent]
        cfg = self.agent_config
        if cfg is None:
            cfg = cls()
        if not isinstance(cfg, cls):
            raise ValueError(
                f"agent {self.agent!r} needs agent_config of type {cls.__name__}, "
                f"got {type(cfg).__name__}"
            )
        object.__setattr__(self, "agent_config", cfg)
        if self.compile and type(cfg) is not DDACVaRConfig:
            raise ValueError(
                "compile=True compiles the thesis's DDACVaR update only, not the update of "
                f"{type(cfg).__name__} (agent {self.agent!r}); train it with compile=False"
            )

    @property
    def kind(self) -> str:
        """The run-folder prefix, e.g. ``car-ddacvar``."""
        return f"car-{self.agent}"


# --- the pieces of a run -------------------------------------------------------------------------


def make_agent(config: CarRunConfig, obs_dim: int = 2, act_dim: int = 1, device=None):
    """The run's agent on ``device`` (default: the run's), its networks initialised from the run's
    seed; with ``config.compile`` its update runs compiled
    (:func:`thesis_rl.compiled.compiled_update`)."""
    device = config.device if device is None else device
    agent = build_agent(config.agent_config, obs_dim, act_dim, seed=config.seed, device=device)
    if config.compile:
        agent.update = compiled_update(agent)
    return agent


def _eval_seed(config: CarRunConfig, index: int) -> int:
    """An evaluation seed independent of the training generators (so evaluating changes nothing)."""
    return int(np.random.SeedSequence([config.seed, 7, index]).generate_state(1)[0])


class _Loop:
    """The mutable state of one training run (everything a checkpoint holds), on ``device``
    (default: the run's)."""

    def __init__(self, config: CarRunConfig, device=None):
        c = config
        self.config = c
        self.params = car_params(c.preset, penalty_prob=c.penalty_prob, max_steps=c.max_steps)
        self.env = CarEnv.from_params(self.params)
        if c.train_max_steps is not None:  # training episodes end sooner; evaluations do not
            self.env.params = dataclasses.replace(self.params, max_steps=c.train_max_steps)
        self.train_params = self.env.params
        if c.curriculum_steps > 0:  # the fine is certain first (the env's draws do not depend on P)
            self.env.params = dataclasses.replace(self.train_params, penalty_prob=1.0)
        self.agent = make_agent(c, device=device)
        self.buffer = ReplayBuffer(2, 1, c.replay_capacity, seed=c.seed + 2)
        self.noise = OUNoise(
            1, c.ou_theta, c.ou_sigma, c.ou_decay, c.ou_sigma_min, seed=c.seed + 3
        )  # fmt: skip
        self.warmup_rng = np.random.default_rng(c.seed + 4)
        self.start_rng = np.random.default_rng(c.seed + 6)
        self.obs, _ = self.env.reset(seed=c.seed + 5)
        self.step = 0
        self.episode = 0
        self.n_evals = 0
        self.n_rows = 0
        self.ep_return = 0.0
        self.last_losses: dict[str, float | None] = {"critic_loss": None, "actor_loss": None}
        self.train_returns: list[float] = []
        # the static objective's remaining threshold c of the running episode (None otherwise)
        self.threshold = self.agent.threshold if getattr(self.agent, "static", False) else None
        self.selection = {"scores": [], "best": None, "episode": None, "step": None, "state": None}

    def state_dict(self) -> dict:
        """The whole loop: agent, buffer, noise, env (pickled), counters and every generator."""
        return {
            "agent": self.agent.state_dict(),
            "buffer": self.buffer.state_dict(),
            "noise": self.noise.state_dict(),
            "env": pickle.dumps(self.env),
            "obs": self.obs,
            "warmup_rng": self.warmup_rng.bit_generator.state,
            "start_rng": self.start_rng.bit_generator.state,
            "torch_rng": torch.get_rng_state(),
            "numpy_rng": np.random.get_state(),
            "python_rng": random.getstate(),
            "counters": {
                "step": self.step,
                "episode": self.episode,
                "n_evals": self.n_evals,
                "n_rows": self.n_rows,
                "ep_return": self.ep_return,
            },
            "last_losses": loss_floats(self.last_losses),
            "train_returns": list(self.train_returns),
            "threshold": self.threshold,
            "selection": dict(self.selection),
        }

    def load_state_dict(self, state: dict) -> None:
        """Restore a checkpoint written from :meth:`state_dict`."""
        self.agent.load_state_dict(state["agent"])
        self.buffer.load_state_dict(state["buffer"])
        self.noise.load_state_dict(state["noise"])
        self.env = pickle.loads(state["env"])
        self.obs = state["obs"]
        self.warmup_rng.bit_generator.state = state["warmup_rng"]
        self.start_rng.bit_generator.state = state["start_rng"]
        torch.set_rng_state(state["torch_rng"])
        np.random.set_state(state["numpy_rng"])
        random.setstate(state["python_rng"])
        for name, value in state["counters"].items():
            setattr(self, name, value)
        self.last_losses = dict(state["last_losses"])
        self.train_returns = list(state["train_returns"])
        self.threshold = state.get("threshold", self.threshold)
        self.selection = dict(state.get("selection", self.selection))

    def select_action(self) -> np.ndarray:
        """Uniform random in the warm-up, else clip(μ(x) + OU noise, −1, 1)."""
        c = self.config
        if self.step < c.warmup_steps:
            return self.warmup_rng.uniform(-1.0, 1.0, size=1).astype(np.float32)
        if c.explore_random_prob > 0.0 and self.warmup_rng.random() < c.explore_random_prob:
            return self.warmup_rng.uniform(-1.0, 1.0, size=1).astype(np.float32)
        obs = self.obs if self.threshold is None else np.append(self.obs, self.threshold)
        act = self.agent.act(obs[None])[0] + self.noise.sample()  # (1,)
        return np.clip(act, -1.0, 1.0).astype(np.float32)

    def start_state(self) -> dict | None:
        """Where the next training episode starts: x0, or (exploring starts) a random state."""
        c, p = self.config, self.params
        if c.random_start_prob <= 0.0 or self.step < c.warmup_steps:
            return None
        u = self.start_rng.random(3)  # one fixed-size draw per episode keeps the stream simple
        if u[0] >= c.random_start_prob:
            return None
        return {"x": p.x0 + u[1] * (p.x_goal - p.x0), "v": u[2] * c.random_start_vmax}

    def env_step(self) -> bool:
        """One environment step and (after the warm-up) one update; True when an episode ended."""
        c = self.config
        if c.curriculum_steps > 0 and self.step == c.curriculum_steps:
            self.env.params = self.train_params  # the curriculum ends: the run's own P from here on
        act = self.select_action()
        next_obs, rew, terminated, truncated, _ = self.env.step(act)
        if self.threshold is not None:
            self.threshold = (self.threshold - float(rew)) / c.agent_config.gamma
        self.buffer.add(self.obs, act, rew, next_obs, float(terminated))
        self.ep_return += float(rew)
        self.obs = next_obs
        self.step += 1
        if self.step > c.warmup_steps and len(self.buffer) >= c.agent_config.batch_size:
            batch = self.buffer.sample(c.agent_config.batch_size, self.agent.device)
            losses = self.agent.update(batch)
            bad = first_nonfinite(losses)  # 0-d tensors: one read for all of them
            if bad is not None:
                name, value = bad
                raise NonFiniteLossError(
                    f"{name} became {value} at environment step {self.step} "
                    f"(update {self.agent.n_updates}); the run stopped and kept its last good "
                    "checkpoint. Lower the learning rates or scale the rewards (reward_scale)."
                )
            self.last_losses.update(losses)
        if terminated or truncated:
            self.episode += 1
            self.train_returns.append(self.ep_return)
            self.ep_return = 0.0
            self.obs, _ = self.env.reset(options=self.start_state())
            self.noise.reset()
            if self.threshold is not None:
                self.threshold = self.agent.threshold
            return True
        return False

    def evaluate(self, n_episodes: int, detailed: bool = False) -> dict:
        """Evaluate the current policy noise-free (seeded apart from training)."""
        c = self.config
        row = evaluate_agent(
            self.agent, self.params, n_episodes, _eval_seed(c, self.n_evals), c.eval_alpha,
            detailed=detailed,
        )  # fmt: skip
        self.n_evals += 1
        return row

    def select(self, row: dict) -> bool:
        """The thesis's model selection after an evaluation ``row``: score the last
        ``select_window`` evaluations of ``select_metric``; True (and the agent's state kept) when
        the score beats the best so far, within ``select_patience`` episodes of that best."""
        c, sel = self.config, self.selection
        if c.select_metric is None:
            return False
        sel["scores"] = [*sel["scores"], float(row[c.select_metric])]
        if len(sel["scores"]) < c.select_window:
            return False
        if sel["best"] is not None and c.select_patience is not None:
            if self.episode - sel["episode"] > c.select_patience:
                return False  # early stopping would have ended the run by now
        score = float(np.mean(sel["scores"][-c.select_window :]))
        if sel["best"] is not None and score <= sel["best"]:
            return False
        sel.update(best=score, episode=self.episode, step=self.step)
        sel["state"] = copy.deepcopy(self.agent.state_dict())
        return True

    def metrics_row(self) -> dict:
        """A metrics row: counters, the last losses, recent training returns and an evaluation."""
        if self.threshold is not None:  # the static objective: b ← VaR_α of the critic at x0
            self.agent.update_threshold(start_obs(self.params))
        row = {
            "step": self.step,
            "episode": self.episode,
            "updates": self.agent.n_updates,
            "noise_scale": self.noise.scale,
            "train_return": float(np.mean(self.train_returns[-self.config.eval_every :])),
        }
        row.update(loss_floats(self.last_losses))  # None until learning starts
        row.update(self.evaluate(self.config.eval_episodes))
        if self.threshold is not None:
            row["threshold"] = self.agent.threshold
        return row


# --- the public entry points ---------------------------------------------------------------------


def train_car(
    config: CarRunConfig,
    progress: bool = True,
    root: str | Path | None = None,
    checkpoint_every: int = 50,
    interrupt_after: int | None = None,
    device=None,
    num_threads: int | None = 1,
) -> Run:
    """Train (or resume, or fetch the finished) run of ``config`` and return its :class:`Run`.

    ``checkpoint_every`` is in episodes. ``interrupt_after=n`` stops with :class:`TrainingInterrupted`
    once n episodes have run in this call (a stand-in for a killed process, for tests).
    ``num_threads`` sets torch's intra-op threads while training (1: these small networks run
    fastest single-threaded, and a second run can use the other core); None leaves it alone.
    ``device``: the run's device (``config.device``, the CPU unless asked) set to this one: a run
    on another device is a run of its own, in a folder of its own.
    """
    if not isinstance(config, CarRunConfig):
        raise ValueError(f"train_car needs a CarRunConfig, got {type(config).__name__}")
    if device is not None:
        config = dataclasses.replace(config, device=str(device))
    if checkpoint_every < 1:
        raise ValueError(
            f"checkpoint_every must be a positive number of episodes, got {checkpoint_every}"
        )
    finished = find_run(config.kind, config, root)
    if finished is not None:
        return finished
    with torch_threads(num_threads):
        return _train(config, progress, root, checkpoint_every, interrupt_after)


def _train(config, progress, root, checkpoint_every, interrupt_after) -> Run:
    speed_setup()
    run = get_run(config.kind, config, root)
    loop = _Loop(config)

    def restore(state) -> int:
        loop.load_state_dict(state)
        return loop.n_rows

    resumed_at = loop.step if run.resume(restore) else 0

    start, episodes_here, compiled_before = time.perf_counter(), 0, compile_seconds()
    with run.progress_bar(config.total_steps, loop.step, progress) as bar:
        while loop.step < config.total_steps:
            ended = loop.env_step()
            bar.update(1)
            if not ended:
                continue
            episodes_here += 1
            if loop.episode % config.eval_every == 0:
                row = loop.metrics_row()
                loop.select(row)
                run.log(row)
                loop.n_rows += 1
                bar.set_postfix(ret=f"{row['eval_mean']:.1f}", cvar=f"{row['eval_cvar']:.1f}")
            if loop.episode % checkpoint_every == 0:
                run.checkpoint(loop.state_dict())
            if interrupt_after is not None and episodes_here >= interrupt_after:
                raise TrainingInterrupted(
                    f"stopped after {episodes_here} episodes on request (step {loop.step})"
                )
    seconds = time.perf_counter() - start
    final = loop.evaluate(config.final_eval_episodes, detailed=True)
    torch.save(loop.agent.state_dict(), run.file("agent.pt"))
    best = _evaluate_selected(loop, run)
    updates_here = loop.agent.n_updates - max(0, resumed_at - config.warmup_steps)
    run.finish(
        {
            "final": final,
            **({} if best is None else {"best": best}),
            "steps": loop.step,
            "episodes": loop.episode,
            "updates": loop.agent.n_updates,
            "train_seconds": seconds,
            "updates_per_second": updates_here / seconds if seconds > 0 else float("nan"),
            **({"compile_seconds": compile_seconds() - compiled_before} if config.compile else {}),
        },
        device=loop.agent.device,
    )
    run.drop_checkpoint()  # the finished run keeps only agent.pt
    return run


def _evaluate_selected(loop: _Loop, run: Run) -> dict | None:
    """The selected checkpoint (if any) saved as ``best.pt`` and evaluated on
    ``final_eval_episodes`` fresh episodes, seeded apart from every evaluation that selected it;
    its evaluation row plus the episode, step and score it was selected at."""
    sel, c = loop.selection, loop.config
    if sel["state"] is None:
        return None
    agent = make_agent(c, device=loop.agent.device)
    agent.load_state_dict(sel["state"])
    torch.save(sel["state"], run.file(BEST))
    seed = int(np.random.SeedSequence([c.seed, 13]).generate_state(1)[0])
    row = evaluate_agent(agent, loop.params, c.final_eval_episodes, seed, c.eval_alpha, True)
    return {**row, "episode": sel["episode"], "step": sel["step"], "score": sel["best"]}


def load_agent(run: Run, device=None, selection: str = "final"):
    """The final agent of a finished run (networks restored from ``agent.pt``), or with
    ``selection="best"`` its selected checkpoint (``best.pt``; runs with ``select_metric``), on
    ``device`` (default :func:`~thesis_rl.agents.common.default_device`, whatever the run
    trained on)."""
    if selection not in ("final", "best"):
        raise ValueError(f"selection must be 'final' or 'best', got {selection!r}")
    config = run_config(run)
    agent = make_agent(config, device=default_device() if device is None else device)
    name = "agent.pt" if selection == "final" else BEST
    if not run.file(name).exists():
        raise FileNotFoundError(
            f"run {run.path.name} has no {name}: only runs with select_metric keep a selection"
        )
    agent.load_state_dict(run.load_torch(name))
    return agent


def run_config(run: Run) -> CarRunConfig:
    """Rebuild the :class:`CarRunConfig` stored in a run folder."""
    data = dict(run.config)
    agent_cfg = data.pop("agent_config")
    return CarRunConfig(**data, agent_config=config_from_data(AGENTS[data["agent"]], agent_cfg))


def run_car_grid(
    configs: list[CarRunConfig],
    workers: int = 2,
    root: str | Path | None = None,
    progress: bool = False,
    **grid,
) -> list[Run]:
    """Train the configs not finished yet as one grid of :func:`thesis_rl.executors.train_runs`
    and return every config's run in the order given. ``grid``: that function's ``executor``
    (local processes, each single-threaded, by default; ray or submitit), ``device`` (every
    run's: default ``$THESIS_RL_DEVICE``, else the CPU; a run's ``device`` field set to it) and the
    executor's options. Finished runs are reused; results do not depend on the executor or the
    number of workers. ``progress``: a bar that counts finished runs. A script that calls this
    needs the usual ``if __name__ == "__main__":`` guard (notebooks do not)."""
    return train_runs(train_car, configs, root, workers, progress, **grid)
