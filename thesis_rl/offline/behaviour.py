"""The behaviour agent of the offline chapter's dataset, trained online (thesis draft §6.2).

D4RL's ``halfcheetah-medium`` holds 1M transitions of a SAC policy trained to about a third of expert
level (return about 4770, normalised score about 40; Fu et al. 2020), recorded with actions sampled
from its stochastic policy. These machines reach no dataset hub, so the offline chapter makes its own
counterpart the same way; this module is its first stage, the **behaviour agent**
(:func:`train_behaviour`): the package's SAC (:class:`~thesis_rl.agents.sac.SAC`, D4RL's learner)
trained online on gymnasium's ``HalfCheetah-v5`` with its original reward, risk-neutral, until an
evaluation *of the policy as it will collect the data* (actions sampled from it) lands in a target
range of returns (default: normalised scores 38 to 42, the middle of D4RL medium's neighbourhood);
training stops at the first such evaluation. TD3 (``DDPG`` with ``td3=True``, Gaussian action
noise) is the other learner this module can train. The loop:

    for each environment step:
        act: uniform random for the first ``start_steps`` steps, else the learner's exploration
            (SAC: a ~ π(· | x); TD3: clip(μ(x) + N(0, σ²), −1, 1))
        step the env, store (x, a, r, x', terminated) in the replay buffer
        after the start steps: one update on a replay minibatch
        every ``eval_every`` steps: K episodes of the behaviour policy (and K noise-free ones, for
            the record); stop once the behaviour episodes' mean return is in the range
        at the end of an episode: reset (seed derived from (seed, episode)); every
            ``checkpoint_every`` episodes a checkpoint

The rollout into a dataset is :mod:`thesis_rl.offline.generate`'s; :func:`run_episode` here is the
episode both stages step, in the info convention that module describes.
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np

from ..agents.common import speed_setup, torch_threads
from ..agents.ddpg import DDPG, DDPGConfig
from ..agents.sac import SAC, SACConfig
from ..executors import config_device, run_device
from ..identity import added, identity
from ..paths import check_profile
from ..replay import ReplayBuffer
from ..runs import (
    NonFiniteLossError,
    Run,
    TrainingInterrupted,
    find_run,
    get_run,
)
from ..validate import check_positive_ints
from .datasets import D4RL_REF_SCORES

ENV_ID = "HalfCheetah-v5"
#: Run-folder prefix of a behaviour run, by learner.
KINDS = {"sac": "behaviour-sac", "td3": "behaviour-td3"}
AGENT_FILE = "agent.pt"

#: The thesis's speed limit on HalfCheetah: the penalty applies above this forward velocity (§4).
SPEED_LIMIT = 4.0

#: TD3 as in the authors' reference code (github sfujim/TD3, TD3.py and main.py, revised after the
#: paper): actor and twin critics 256-256 ReLU, Adam 3e-4 for both, batch 256, γ 0.99, soft update
#: 0.005, actor and targets every 2 critic steps, target smoothing N(0, 0.2²) clipped at 0.5. The
#: paper itself (Fujimoto et al. 2018, §6 and appendix) used 400-300 networks, Adam 1e-3 and
#: batches of 100; its code was later changed to these settings, which the README says improve
#: performance.
TD3_AGENT = DDPGConfig(
    td3=True, gamma=0.99, batch_size=256, actor_lr=3e-4, critic_lr=3e-4, polyak=0.005,
    policy_delay=2, target_noise=0.2, target_noise_clip=0.5,
    critic_hidden=(256, 256), actor_hidden=(256, 256),
)  # fmt: skip

#: SAC with Haarnoja et al.'s (2018b, Table 1) settings (Adam 3e-4, batch 256, γ 0.99, soft update
#: 0.005, learned temperature with target entropy −|A|) except the networks: 128-128 instead of
#: 256-256, about a third of the arithmetic per update, which keeps the quick profile's dataset
#: within half an hour on two cores (this project; D4RL's SAC used 256-256).
SAC_AGENT = SACConfig(critic_hidden=(128, 128), actor_hidden=(128, 128))


def _normalised_return(score: float, env: str = "halfcheetah") -> float:
    """The return whose D4RL-normalised score is ``score`` (Fu et al. 2020: 100·(R − random)/(expert − random))."""
    low, high = D4RL_REF_SCORES[env]
    return low + score / 100.0 * (high - low)


#: The stopping range of the behaviour run: normalised scores 38 to 42 (returns about 4438 to
#: 4934), the middle of the 35 to 45 that makes a dataset "medium" like D4RL's (about 40).
TARGET_RETURN = (round(_normalised_return(38.0), 1), round(_normalised_return(42.0), 1))

# Streams of derived seeds: every random draw of a run comes from (seed, stream, index).
_TRAIN_RESET, _TRAIN_NOISE, _EVAL, _ROLLOUT_RESET, _ROLLOUT_NOISE, _EVAL_NOISE = range(6)

PolicyFn = Callable[[np.ndarray], np.ndarray]
#: A stochastic policy: (observations (n, obs_dim), numpy generator) → sampled actions (n, act_dim).
SamplerFn = Callable[[np.ndarray, np.random.Generator], np.ndarray]


class BehaviourTargetMissed(RuntimeError):
    """The step cap was reached before a noise-free evaluation landed in the target range."""


def derived_seed(seed: int, stream: int, *index: int) -> int:
    """A 32-bit seed for draw ``index`` of ``stream`` in the run seeded ``seed`` (independent streams)."""
    return int(np.random.SeedSequence([seed, stream, *index]).generate_state(1)[0])


@dataclass(frozen=True)
class BehaviourConfig:
    """The behaviour agent's online run; each field names the source of its default."""

    env_id: str = ENV_ID
    """Gymnasium env, original reward (D4RL's halfcheetah, here in gymnasium's v5 version)."""
    seed: int = 0
    """Seed of everything in the run (this project)."""
    agent: SACConfig | DDPGConfig = field(default_factory=lambda: SAC_AGENT)
    """The learner: SAC (``SAC_AGENT``, D4RL's) or TD3 (a ``DDPGConfig`` with ``td3=True``, e.g.
    ``TD3_AGENT``)."""
    start_steps: int = 5_000
    """Uniform random steps before learning (this project, as CleanRL's SAC; Haarnoja et al.'s code
    uses 10,000, TD3's reference code 25,000)."""
    exploration_noise: float | None = None
    """TD3 only: std of the Gaussian exploration noise on μ(x) (None = TD3's 0.1). SAC explores by
    sampling its policy and takes None."""
    behaviour_noise: float | None = None
    """TD3 only: std of the Gaussian noise on μ(x) with which the dataset is collected and the
    stopping evaluation is run (None = 0.1, this project's earlier datasets). SAC samples its policy
    and takes None."""
    episode_steps: int = 1000
    """Time limit of an episode, training and evaluation (gymnasium's HalfCheetah, D4RL)."""
    eval_every: int = 5_000
    """Evaluate every this many environment steps (TD3 code ``eval_freq``)."""
    eval_episodes: int = 10
    """Episodes per evaluation, of the behaviour policy and of the noise-free one (TD3 code)."""
    target_return: tuple[float, float] | None = TARGET_RETURN
    """Stop at the first evaluation whose behaviour episodes' mean return lies in [low, high] (this
    project: normalised 38 to 42, see ``TARGET_RETURN``). None: no target, train for exactly
    ``max_steps`` (the smoke profile)."""
    max_steps: int = 300_000
    """Step cap: with a target, give up here (this project); without a target, the length of the
    run."""
    checkpoint_every: int = 10
    """Checkpoint every this many episodes (this project)."""
    replay_capacity: int = 1_000_000
    """Replay buffer capacity (TD3 code)."""
    device: str = added("cpu")
    """The device the learner trains and rolls out on (this project: cpu, on which the pinned
    datasets were made); added after the first runs, which trained on the CPU."""

    def __post_init__(self):
        object.__setattr__(self, "device", config_device(self.device))
        if not isinstance(self.agent, SACConfig | DDPGConfig):
            raise ValueError(
                "agent must be a SACConfig (e.g. SAC_AGENT) or a DDPGConfig (e.g. TD3_AGENT), got "
                f"{type(self.agent).__name__}"
            )
        if isinstance(self.agent, SACConfig):
            for name in ("exploration_noise", "behaviour_noise"):
                if getattr(self, name) is not None:
                    raise ValueError(
                        f"{name} is TD3's: SAC explores and collects by sampling its policy; "
                        "leave it None"
                    )
        else:
            for name in ("exploration_noise", "behaviour_noise"):
                if getattr(self, name) is None:
                    object.__setattr__(self, name, 0.1)
        if not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {self.seed!r}")
        check_positive_ints(self, ("episode_steps", "eval_every", "eval_episodes", "max_steps"))
        if self.checkpoint_every < 1:
            raise ValueError(
                f"checkpoint_every must be a positive number of episodes, got {self.checkpoint_every}"
            )
        if self.start_steps < 0:
            raise ValueError(f"start_steps must be ≥ 0, got {self.start_steps}")
        if self.start_steps >= self.max_steps:
            raise ValueError(
                f"start_steps ({self.start_steps}) must be below max_steps ({self.max_steps}), "
                "or the agent never learns"
            )
        if self.replay_capacity < self.agent.batch_size:
            raise ValueError(
                f"replay_capacity ({self.replay_capacity}) must hold at least one batch "
                f"({self.agent.batch_size})"
            )
        for name in ("exploration_noise", "behaviour_noise"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be ≥ 0, got {value}")
        if self.target_return is not None:
            low, high = (float(v) for v in self.target_return)
            if not low <= high or math.isnan(low) or math.isnan(high):
                raise ValueError(
                    f"target_return must be (low, high) with low ≤ high, got {self.target_return}"
                )
            if self.eval_every > self.max_steps:
                raise ValueError(
                    f"eval_every ({self.eval_every}) exceeds max_steps ({self.max_steps}): no "
                    "evaluation could reach the target; evaluate more often"
                )
            object.__setattr__(self, "target_return", (low, high))

    @property
    def learner(self) -> str:
        """``"sac"`` or ``"td3"``."""
        return "sac" if isinstance(self.agent, SACConfig) else "td3"

    @property
    def kind(self) -> str:
        """The run folder's prefix (``behaviour-sac`` or ``behaviour-td3``)."""
        return KINDS[self.learner]

    def run_key(self) -> dict:
        """What the run folder is keyed by: every field except those that cannot change the result.

        ``checkpoint_every`` never does (resume is exact). With a target, ``max_steps`` only decides
        when to give up, so it is left out too: a run that missed can be resumed with a higher cap.
        """
        data = identity(self)  # the device at cpu left out (thesis_rl.identity)
        data.pop("checkpoint_every")
        if self.target_return is not None:
            data.pop("max_steps")
        return data


def behaviour_config(profile: str, seed: int = 0) -> BehaviourConfig:
    """The behaviour run of a profile: quick and full share the recipe (SAC to normalised 38–42);
    smoke trains one episode (900 random steps, then 100 updates) without a target, which proves the
    code paths and means nothing."""
    check_profile(profile)
    if profile == "smoke":
        return BehaviourConfig(
            seed=seed, start_steps=900, max_steps=1000, eval_every=1000, eval_episodes=1,
            target_return=None,
        )  # fmt: skip
    return BehaviourConfig(seed=seed)


def make_env(env_id: str, episode_steps: int):
    """``gymnasium.make(env_id)`` with a time limit of ``episode_steps``, checked to have a flat
    observation and actions in [−1, 1] (the range of the package's tanh actors)."""
    try:
        env = gym.make(env_id, max_episode_steps=episode_steps)
    except gym.error.Error as exc:
        raise ValueError(f"cannot make env {env_id!r}: {exc}") from exc
    act_space, obs_space = env.action_space, env.observation_space
    if not isinstance(act_space, gym.spaces.Box) or not (
        np.all(act_space.low == -1.0) and np.all(act_space.high == 1.0)
    ):
        env.close()
        raise ValueError(
            f"{env_id} needs a Box action space on [-1, 1], got {act_space}: wrap it with "
            "gymnasium.wrappers.RescaleAction and register the wrapped env"
        )
    if not isinstance(obs_space, gym.spaces.Box) or len(obs_space.shape) != 1:
        env.close()
        raise ValueError(f"{env_id} needs a flat Box observation space, got {obs_space}")
    return env


def _mujoco_state(env) -> tuple[np.ndarray, np.ndarray]:
    data = env.unwrapped.data
    return data.qpos.copy(), data.qvel.copy()


def run_episode(
    env,
    policy: PolicyFn,
    reset_seed: int,
    max_steps: int,
    action_noise: float = 0.0,
    noise_rng: np.random.Generator | None = None,
    record: bool = False,
    sampler: SamplerFn | None = None,
) -> dict:
    """One episode of ``policy`` (plus N(0, action_noise²) on each action, clipped to [−1, 1]), or,
    with ``sampler``, of actions ``sampler(obs, noise_rng)`` drawn from a stochastic policy.

    Returns the return, steps, mean forward speed and the share of steps above ``SPEED_LIMIT``; with
    ``record`` also the episode's arrays in the info convention of this module: ``observations``
    (T + 1, obs_dim), ``actions`` (T, act_dim), ``rewards``, ``terminations``, ``truncations`` (T,)
    and ``infos`` with ``qpos``, ``qvel`` (T + 1, nq | nv) and ``x_velocity`` (T + 1,). The episode
    ends at a termination, the env's time limit, or after ``max_steps`` steps (then it is marked
    truncated).
    """
    if (action_noise > 0.0 or sampler is not None) and noise_rng is None:
        raise ValueError("action noise or a sampled policy needs a noise_rng")
    if sampler is not None and action_noise > 0.0:
        raise ValueError("a sampled policy takes no extra action_noise")
    obs, _ = env.reset(seed=int(reset_seed))
    observations, actions, rewards, terms, truncs = [obs], [], [], [], []
    qpos, qvel = _mujoco_state(env) if record else (None, None)
    qposs, qvels, speeds = [qpos], [qvel], [0.0]
    for t in range(max_steps):
        if sampler is not None:
            act = np.asarray(sampler(obs[None], noise_rng), dtype=np.float64).reshape(-1)
        else:
            act = np.asarray(policy(obs[None]), dtype=np.float64).reshape(-1)  # (act_dim,)
        if action_noise > 0.0:
            act = act + noise_rng.normal(0.0, action_noise, size=act.shape)
        act = np.clip(act, -1.0, 1.0).astype(np.float32)
        obs, rew, terminated, truncated, info = env.step(act)
        if "x_velocity" not in info:
            raise ValueError(
                f"{env.spec.id} reports no info['x_velocity']: the generated datasets need it"
            )
        truncated = bool(truncated) or (t == max_steps - 1 and not terminated)
        actions.append(act)
        rewards.append(float(rew))
        terms.append(bool(terminated))
        truncs.append(truncated)
        speeds.append(float(info["x_velocity"]))
        if record:
            observations.append(obs)
            qpos, qvel = _mujoco_state(env)
            qposs.append(qpos)
            qvels.append(qvel)
        if terminated or truncated:
            break
    step_speeds = np.asarray(speeds[1:])  # (T,)
    out = {
        "return": float(np.sum(rewards)),
        "steps": len(rewards),
        "x_velocity": float(step_speeds.mean()),
        "above_limit": float(np.mean(step_speeds > SPEED_LIMIT)),
    }
    if record:
        out.update(
            observations=np.stack(observations),  # (T + 1, obs_dim)
            actions=np.stack(actions),  # (T, act_dim)
            rewards=np.asarray(rewards),  # (T,)
            terminations=np.asarray(terms),
            truncations=np.asarray(truncs),
            infos={
                "qpos": np.stack(qposs),  # (T + 1, nq)
                "qvel": np.stack(qvels),  # (T + 1, nv)
                "x_velocity": np.asarray(speeds),  # (T + 1,)
            },
        )
    return out


def evaluate_gym_policy(
    env,
    policy: PolicyFn,
    n_episodes: int,
    seed: int,
    episode_steps: int,
    index: int = 0,
    action_noise: float = 0.0,
    sampler: SamplerFn | None = None,
    prefix: str = "eval",
) -> dict:
    """Episodes of ``policy`` (reset seeds from (seed, index, k); noise-free unless ``action_noise``
    or ``sampler`` is given, see :func:`run_episode`): mean, std, min, max of the return, mean
    forward speed and share of steps above the speed limit, keyed ``{prefix}_mean`` etc."""
    eps = []
    for k in range(n_episodes):
        rng = np.random.default_rng(derived_seed(seed, _EVAL_NOISE, index, k))
        eps.append(
            run_episode(
                env, policy, derived_seed(seed, _EVAL, index, k), episode_steps, action_noise,
                rng, sampler=sampler,
            )
        )  # fmt: skip
    returns = np.array([e["return"] for e in eps])  # (n_episodes,)
    return {
        f"{prefix}_mean": float(returns.mean()),
        f"{prefix}_std": float(returns.std()),
        f"{prefix}_min": float(returns.min()),
        f"{prefix}_max": float(returns.max()),
        f"{prefix}_x_velocity": float(np.mean([e["x_velocity"] for e in eps])),
        f"{prefix}_above_limit": float(np.mean([e["above_limit"] for e in eps])),
    }


# --- the behaviour run ---------------------------------------------------------------------------


def _check_finite(losses: dict[str, float], step: int, n_updates: int) -> None:
    for name, value in losses.items():
        if not math.isfinite(value):
            raise NonFiniteLossError(
                f"{name} became {value} at environment step {step} (update {n_updates}); the run "
                "stopped and kept its last good checkpoint. Lower the learning rates or scale the "
                "rewards (agent.reward_scale)."
            )


def make_learner(config: BehaviourConfig, obs_dim: int, act_dim: int) -> SAC | DDPG:
    """The behaviour run's learner (SAC or TD3) on the run's device, initialised from its seed."""
    cls = SAC if config.learner == "sac" else DDPG
    return cls(obs_dim, act_dim, config.agent, seed=config.seed, device=config.device)


def behaviour_noise(config: BehaviourConfig, agent) -> dict:
    """How the behaviour policy acts, as keywords of :func:`run_episode`: SAC samples its policy,
    TD3 adds N(0, behaviour_noise²) to μ(x)."""
    if config.learner == "sac":
        return {"sampler": agent.sample_act}
    return {"action_noise": float(config.behaviour_noise)}


class _BehaviourLoop:
    """The mutable state of one behaviour run. Checkpoints are taken between episodes, and every
    episode draws its reset and noise from (seed, episode), so a checkpoint needs no env state."""

    def __init__(self, config: BehaviourConfig):
        c = config
        self.config = c
        self.env = make_env(c.env_id, c.episode_steps)
        self.eval_env = make_env(c.env_id, c.episode_steps)
        self.obs_dim = int(self.env.observation_space.shape[0])
        self.act_dim = int(self.env.action_space.shape[0])
        self.agent = make_learner(c, self.obs_dim, self.act_dim)
        self.buffer = ReplayBuffer(self.obs_dim, self.act_dim, c.replay_capacity, seed=c.seed + 1)
        self.step = 0
        self.episode = 0
        self.n_rows = 0
        self.seconds = 0.0
        self.last_losses: dict[str, float | None] = {"critic_loss": None, "actor_loss": None}
        self.train_returns: list[float] = []

    def state_dict(self) -> dict:
        """Agent, replay buffer, counters, training returns (the env restarts from its seed)."""
        return {
            "agent": self.agent.state_dict(),
            "buffer": self.buffer.state_dict(),
            "counters": {
                "step": self.step,
                "episode": self.episode,
                "n_rows": self.n_rows,
                "seconds": self.seconds,
            },
            "last_losses": dict(self.last_losses),
            "train_returns": list(self.train_returns),
        }

    def load_state_dict(self, state: dict) -> None:
        """Restore a checkpoint written from :meth:`state_dict`."""
        self.agent.load_state_dict(state["agent"])
        self.buffer.load_state_dict(state["buffer"])
        for name, value in state["counters"].items():
            setattr(self, name, value)
        self.last_losses = dict(state["last_losses"])
        self.train_returns = list(state["train_returns"])

    def start_episode(self) -> None:
        """Reset the env and the exploration noise from (seed, episode)."""
        c = self.config
        self.obs, _ = self.env.reset(seed=derived_seed(c.seed, _TRAIN_RESET, self.episode))
        self.noise_rng = np.random.default_rng(derived_seed(c.seed, _TRAIN_NOISE, self.episode))
        self.ep_return = 0.0

    def select_action(self) -> np.ndarray:
        """Uniform random for the start steps, else a ~ π(· | x) (SAC) or clip(μ(x) + N(0, σ²), −1, 1)
        (TD3)."""
        c = self.config
        if self.step < c.start_steps:
            return self.noise_rng.uniform(-1.0, 1.0, size=self.act_dim).astype(np.float32)
        if c.learner == "sac":
            return self.agent.sample_act(self.obs[None], self.noise_rng)[0].astype(np.float32)
        act = self.agent.act(self.obs[None])[0]  # (act_dim,)
        act = act + self.noise_rng.normal(0.0, c.exploration_noise, size=self.act_dim)
        return np.clip(act, -1.0, 1.0).astype(np.float32)

    def env_step(self) -> bool:
        """One environment step and (after the start steps) one update; True when an episode ended."""
        c = self.config
        act = self.select_action()
        next_obs, rew, terminated, truncated, _ = self.env.step(act)
        self.buffer.add(self.obs, act, rew, next_obs, float(terminated))
        self.ep_return += float(rew)
        self.obs = next_obs
        self.step += 1
        if self.step > c.start_steps and len(self.buffer) >= c.agent.batch_size:
            losses = self.agent.update(self.buffer.sample(c.agent.batch_size, self.agent.device))
            _check_finite(losses, self.step, self.agent.n_updates)
            self.last_losses.update(losses)
        if terminated or truncated:
            self.episode += 1
            self.train_returns.append(self.ep_return)
            return True
        return False

    def metrics_row(self) -> dict:
        """Counters, last losses, recent training returns, an evaluation of the behaviour policy (the
        stopping criterion) and a noise-free one."""
        c = self.config
        recent = self.train_returns[-5:]
        row = {
            "step": self.step,
            "episode": self.episode,
            "updates": self.agent.n_updates,
            "train_return": float(np.mean(recent)) if recent else None,
            **self.last_losses,
        }
        index = self.step // c.eval_every
        row.update(
            evaluate_gym_policy(
                self.eval_env, self.agent.act, c.eval_episodes, c.seed, c.episode_steps, index,
            )
        )  # fmt: skip
        row.update(
            evaluate_gym_policy(
                self.eval_env, self.agent.act, c.eval_episodes, c.seed, c.episode_steps, index,
                **behaviour_noise(c, self.agent), prefix="behaviour",
            )
        )  # fmt: skip
        return row


def train_behaviour(
    config: BehaviourConfig,
    root: str | os.PathLike | None = None,
    progress: bool = True,
    interrupt_after: int | None = None,
    num_threads: int | None = 1,
) -> Run:
    """Train (or resume, or fetch the finished) behaviour run of ``config``; returns its :class:`Run`.

    The run folder (kind ``behaviour-sac`` or ``behaviour-td3``) holds ``metrics.jsonl`` (one row per evaluation),
    ``checkpoint.pt`` while it runs, and once finished ``agent.pt`` and ``summary.json``. With a
    target range the run finishes at the first evaluation in it and raises
    :class:`BehaviourTargetMissed` at the step cap (the run is kept; a higher ``max_steps`` resumes
    it). ``interrupt_after=n`` stops with ``TrainingInterrupted`` after n episodes in this call (a
    stand-in for a killed process, for tests). ``num_threads``: torch's threads while training.
    """
    if not isinstance(config, BehaviourConfig):
        raise ValueError(f"train_behaviour needs a BehaviourConfig, got {type(config).__name__}")
    finished = find_run(config.kind, config.run_key(), root)
    if finished is not None:
        return finished
    with torch_threads(num_threads):
        return _train_behaviour(config, root, progress, interrupt_after)


def _in_range(value: float, target: tuple[float, float]) -> bool:
    return target[0] <= value <= target[1]


def _train_behaviour(config: BehaviourConfig, root, progress: bool, interrupt_after) -> Run:
    speed_setup()
    c = config
    run = get_run(c.kind, c.run_key(), root)
    loop = _BehaviourLoop(c)

    def restore(state) -> int:
        loop.load_state_dict(state)
        return loop.n_rows

    run.resume(restore)
    loop.start_episode()
    base, t0 = loop.seconds, time.perf_counter()

    def elapsed() -> float:
        return base + time.perf_counter() - t0

    episodes_here, last, reached = 0, None, False
    with run.progress_bar(c.max_steps, loop.step, progress) as bar:
        while loop.step < c.max_steps:
            ended = loop.env_step()
            bar.update(1)
            if loop.step % c.eval_every == 0:
                last = {**loop.metrics_row(), "wall_s": elapsed()}
                run.log(last)
                loop.n_rows += 1
                bar.set_postfix(ret=f"{last['behaviour_mean']:.0f}")
                if c.target_return is not None and _in_range(
                    last["behaviour_mean"], c.target_return
                ):
                    reached = True
                    break
            if not ended:
                continue
            episodes_here += 1
            if loop.episode % c.checkpoint_every == 0 or loop.step >= c.max_steps:
                loop.seconds = elapsed()
                run.checkpoint(loop.state_dict())
            loop.start_episode()
            if interrupt_after is not None and episodes_here >= interrupt_after:
                raise TrainingInterrupted(
                    f"stopped after {episodes_here} episodes on request (step {loop.step})"
                )
    loop.seconds = elapsed()
    if c.target_return is not None and not reached:
        evals = [r["behaviour_mean"] for r in run.metrics()]
        seen = f"last {evals[-1]:.1f}, best {max(evals):.1f}" if evals else "no evaluation yet"
        raise BehaviourTargetMissed(
            f"no evaluation of {run.path} reached the target {list(c.target_return)} within "
            f"max_steps={c.max_steps} ({seen}). The run is kept: raise max_steps to resume it "
            "from its last checkpoint, or, if the returns jumped over the range, evaluate more "
            "often (eval_every); metrics.jsonl in the run folder has every evaluation."
        )
    if last is None or last["step"] != loop.step:  # no target: evaluate the final policy
        last = {**loop.metrics_row(), "wall_s": loop.seconds}
        run.log(last)
    run.save_torch(AGENT_FILE, loop.agent.state_dict())
    run.finish(
        {
            "reached_target": reached if c.target_return is not None else None,
            "final_eval": {k: v for k, v in last.items() if k.startswith("eval_")},
            "final_behaviour": {k: v for k, v in last.items() if k.startswith("behaviour_")},
            "steps": loop.step,
            "episodes": loop.episode,
            "updates": loop.agent.n_updates,
            "train_seconds": loop.seconds,
            "max_steps": c.max_steps,
        },
        device=loop.agent.device,
    )
    run.drop_checkpoint()  # the finished run keeps only agent.pt
    return run


def finished_behaviour_run(
    profile: str, seed: int = 0, root: str | os.PathLike | None = None, device: str | None = None
) -> Run:
    """The finished behaviour run of a profile's dataset (under the runs root ``root``), trained
    on ``device`` (default ``$THESIS_RL_DEVICE``, else the CPU, as ``generate_medium_dataset``)."""
    config = dataclasses.replace(behaviour_config(profile, seed), device=run_device(device))
    run = find_run(config.kind, config.run_key(), root)
    if run is None:
        raise FileNotFoundError(
            f"no finished behaviour run for profile {profile!r} (seed {seed}) under "
            f"{root or 'runs/'}: make the dataset first (generate_medium_dataset)"
        )
    return run


def behaviour_run_config(run: Run) -> BehaviourConfig:
    """Rebuild the :class:`BehaviourConfig` of a run folder (fields left out of its key take
    their defaults)."""
    data = dict(run.config)
    learner = run.path.name.rsplit("-", 1)[0].removeprefix("behaviour-")
    agent = (SACConfig if learner == "sac" else DDPGConfig)(**data.pop("agent"))
    if data.get("target_return") is not None:
        data["target_return"] = tuple(data["target_return"])
    return BehaviourConfig(**data, agent=agent)


def load_behaviour_agent(run: Run) -> SAC | DDPG:
    """The final agent (SAC or TD3) of a finished behaviour run (restored from ``agent.pt``)."""
    if not run.done:
        raise FileNotFoundError(f"behaviour run {run.path} has not finished: train it first")
    config = behaviour_run_config(run)
    env = make_env(config.env_id, config.episode_steps)
    obs_dim, act_dim = env.observation_space.shape[0], env.action_space.shape[0]
    env.close()
    agent = make_learner(config, obs_dim, act_dim)
    agent.load_state_dict(run.load_torch(AGENT_FILE))
    return agent
