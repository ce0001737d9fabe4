"""Why the O-DDACVaR critics sit below what their policies obtain: three cheap diagnostics.

Chapter 06 finds the critics' estimate at the start states below the discounted return their final
policies obtain. Three explanations, each with its test:

(a) **The data's value.** The critic bootstraps only along the dataset's transitions, so at a
    policy's action it may inherit the relabelled data's value rather than the policy's:
    :func:`data_values_by_speed` sets the data's discounted return-to-go beside the critic at
    (s, a_data) and at (s, π(s)), binned by the step's speed, and :func:`rollout_values` the
    Monte-Carlo return-to-go along the policy's own rollouts beside the critic there, with each
    state's distance to the data (:func:`distance_to_data`).
(b) **A narrow law.** The actor may settle where the critic's law is narrow and near its initial
    constant (ψ → 0): :func:`law_at_actions` gives Z at τ = 0.05 / 0.5 / 0.95 and ‖ψ‖ at the data's
    actions, the behaviour model's D(s, 0) and the policies' actions, and how often the
    perturbation |π − D(s, 0)| sits at its bound λ.
(c) **The soft targets' time constant.** :func:`train_critic_only` trains a fresh critic alone,
    the actor frozen at the final policy, at a given polyak rate: a plateau well below the value
    obtained rules out the time constant as the cause.

:func:`which_explanation` reads the three tests' numbers and names the explanation they support.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path

import gymnasium
import numpy as np
import torch

from ..agents.common import gradient_step, make_adam, make_target, soft_update, torch_threads
from ..agents.ddacvar import iqn_critic_loss, iqn_td_target, uniform_taus
from ..agents.offline import behaviour_target_action
from ..envs.risky import episode_seed
from ..quantile import quantile_midpoints
from ..runs import NonFiniteLossError, find_run, get_run
from .loop import (
    RISKY_ENV,
    DatasetSampler,
    _eval_seed,
    load_agent,
    load_base_dataset,
    make_agent,
    training_dataset,
)

#: The levels at which :func:`law_at_actions` reads the critic's law.
LAW_TAUS = (0.05, 0.5, 0.95)
#: Speed bins (m/s) of :func:`data_values_by_speed`: standing, slow, up to the limit, above it.
SPEED_BINS = (-math.inf, 1.0, 2.0, 3.0, 4.0, 5.0, math.inf)


def critic_quantiles(agent, obs: np.ndarray, act: np.ndarray, taus) -> np.ndarray:
    """The agent's critic Z(s, a; τ) in return units at the given actions: (n, ·), (n, A), (m,) →
    (n, m)."""
    obs_t = torch.as_tensor(np.asarray(obs, np.float32))
    act_t = torch.as_tensor(np.asarray(act, np.float32)).reshape(obs_t.shape[0], -1)
    taus_t = torch.as_tensor(np.asarray(taus, np.float32)).reshape(1, -1).expand(len(obs_t), -1)
    with torch.no_grad():
        z = agent.critic(obs_t, act_t, taus_t)
    return z.numpy() / agent.config.reward_scale


def critic_mean(agent, obs: np.ndarray, act: np.ndarray, n_levels: int = 32) -> np.ndarray:
    """The critic's mean of Z(s, a) by the midpoint rule on ``n_levels`` levels: (n,)."""
    return critic_quantiles(agent, obs, act, quantile_midpoints(n_levels)).mean(axis=1)


def return_to_go(rewards: np.ndarray, episode_ids: np.ndarray, gamma: float) -> tuple:
    """Each transition's discounted return-to-go within its episode, Σ_k γ^k r_{t+k}, and the
    number of steps left in the episode after it: (N,) float64, (N,) int64."""
    rewards, ids = np.asarray(rewards, np.float64).reshape(-1), np.asarray(episode_ids)
    out, left = np.zeros_like(rewards), np.zeros(len(rewards), np.int64)
    acc, count = 0.0, 0
    for i in range(len(rewards) - 1, -1, -1):
        if i == len(rewards) - 1 or ids[i + 1] != ids[i]:
            acc, count = 0.0, 0
        else:
            count += 1
        acc = rewards[i] + gamma * acc
        out[i], left[i] = acc, count
    return out, left


def _bin_label(lo: float, hi: float) -> str:
    if lo == -math.inf:
        return f"< {hi:g}"
    return f"≥ {lo:g}" if hi == math.inf else f"{lo:g}–{hi:g}"


def data_values_by_speed(
    agent,
    data,
    gamma: float,
    n_states: int = 5000,
    horizon: int = 500,
    seed: int = 0,
    bins=SPEED_BINS,
) -> list[dict]:
    """Test (a) on the data: for up to ``n_states`` transitions with at least ``horizon`` steps
    left in their episode (so the truncated return-to-go misses at most γ^horizon of the tail),
    binned by the step's forward speed: the data's discounted return-to-go (relabelled rewards),
    the critic at (s, a_data) and at (s, π(s)). One row per non-empty bin."""  # fmt: skip
    rtg, left = return_to_go(data.rewards, data.episode_ids, gamma)
    keep = np.flatnonzero(left >= horizon)
    if len(keep) == 0:
        raise ValueError(f"no transition has {horizon} steps left in its episode: lower horizon")
    rng = np.random.default_rng(seed)
    idx = np.sort(rng.choice(keep, size=min(n_states, len(keep)), replace=False))
    obs, act = data.observations[idx], data.actions[idx]
    speed = np.asarray(data.extras["x_velocity"], float)[idx]
    q_data, q_pi = critic_mean(agent, obs, act), critic_mean(agent, obs, agent.act(obs))
    rows = []
    for lo, hi in zip(bins[:-1], bins[1:], strict=True):
        m = (speed >= lo) & (speed < hi)
        if m.any():
            rows.append({
                "speed": _bin_label(lo, hi), "states": int(m.sum()),
                "return_to_go": float(rtg[idx][m].mean()), "critic_data": float(q_data[m].mean()),
                "critic_policy": float(q_pi[m].mean()),
            })  # fmt: skip
    return rows


def distance_to_data(states: np.ndarray, data_obs: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """Each state's Euclidean distance to its nearest data observation, the coordinates divided by
    ``scale`` (the data's standard deviation): (n,)."""
    a = torch.as_tensor(np.asarray(states, np.float32) / scale)
    b = torch.as_tensor(np.asarray(data_obs, np.float32) / scale)
    return torch.cat([torch.cdist(chunk, b).min(dim=1).values for chunk in a.split(512)]).numpy()


def rollout_values(
    agent,
    config,
    data,
    n_episodes: int = 5,
    steps: int = 1000,
    horizon: int = 500,
    seed: int = 0,
    n_reference: int = 20_000,
) -> dict:
    """Test (a) along the policy's own rollouts on the risky env: at every state with at least
    ``horizon`` steps left, the Monte-Carlo discounted return-to-go and the critic at (s, π(s)),
    and the state's distance to the data (:func:`distance_to_data` to ``n_reference`` data states;
    ``data_distance`` is the same for held-out data states, the scale of "near"). Means over the
    states, and the correlation of the critic's error with the distance."""  # fmt: skip

    gamma = config.agent_config.gamma
    env = gymnasium.make(RISKY_ENV, **config.env_kwargs)
    states, rtgs = [], []
    try:
        for e in range(n_episodes):
            obs, _ = env.reset(seed=episode_seed(seed, e))
            ep_obs, ep_rew = [], []
            for _ in range(steps):
                ep_obs.append(obs)
                obs, r, term, trunc, _ = env.step(agent.act(obs[None])[0])
                ep_rew.append(r)
                if term or trunc:
                    break
            rtg, left = return_to_go(np.asarray(ep_rew), np.zeros(len(ep_rew), int), gamma)
            keep = left >= min(horizon, len(ep_rew) - 1)
            states.append(np.asarray(ep_obs)[keep])
            rtgs.append(rtg[keep])
    finally:
        env.close()
    states, rtg = np.concatenate(states), np.concatenate(rtgs)
    critic = critic_mean(agent, states, agent.act(states))
    rng = np.random.default_rng(seed)
    perm = rng.permutation(len(data))
    ref, held = data.observations[perm[:n_reference]], data.observations[perm[-500:]]
    scale = np.asarray(data.observations.std(axis=0), np.float32) + 1e-6
    dist = distance_to_data(states, ref, scale)
    err = critic - rtg
    corr = float(np.corrcoef(err, dist)[0, 1]) if len(err) > 2 and dist.std() > 0 else math.nan
    return {
        "states": int(len(states)), "return_to_go": float(rtg.mean()),
        "critic": float(critic.mean()), "distance": float(dist.mean()),
        "data_distance": float(distance_to_data(held, ref, scale).mean()),
        "error_distance_correlation": corr,
    }  # fmt: skip


def law_at_actions(agent, obs: np.ndarray, actions: dict[str, np.ndarray]) -> list[dict]:
    """Test (b): the critic's Z(s, a; τ) at τ = 0.05 / 0.5 / 0.95 and ‖ψ(s, a)‖ (the features the
    quantile head multiplies; ψ → 0 leaves the head's constant), means over the states, for each
    named set of ``actions`` (n, A) at the states ``obs`` (n, ·)."""
    rows = []
    for name, act in actions.items():
        z = critic_quantiles(agent, obs, act, LAW_TAUS)  # (n, 3)
        with torch.no_grad():
            psi = agent.critic.features(
                torch.as_tensor(np.asarray(obs, np.float32)),
                torch.as_tensor(np.asarray(act, np.float32)),
            )
        rows.append({
            "actions": name, "z05": float(z[:, 0].mean()), "z50": float(z[:, 1].mean()),
            "z95": float(z[:, 2].mean()), "width": float((z[:, 2] - z[:, 0]).mean()),
            "psi_norm": float(psi.norm(dim=-1).mean()),
        })  # fmt: skip
    return rows


def behaviour_mode(agent, obs: np.ndarray) -> np.ndarray:
    """D(s, 0), the behaviour model's proposal the O-DDACVaR actor perturbs: (n, A)."""
    with torch.no_grad():
        return agent.vae.decode_mode(torch.as_tensor(np.asarray(obs, np.float32))).numpy()


def share_at_bound(agent, obs: np.ndarray, tol: float = 0.01) -> float:
    """The share of action coordinates whose perturbation |π(s) − D(s, 0)| lies within ``tol``·λ of
    its bound λ·max_action, or where the action is clipped at ±max_action (the actor pushes as far
    as it may)."""
    actor = agent.actor
    bound = actor.perturbation * actor.max_action
    proposal = behaviour_mode(agent, obs)
    gap = np.abs(agent.act(obs) - proposal)
    clipped = np.abs(agent.act(obs)) >= actor.max_action * (1 - 1e-6)
    return float(np.mean((gap >= bound * (1.0 - tol)) | clipped))


# --- (c) the critic alone, the actor frozen --------------------------------------------------------


@dataclass(frozen=True)
class CriticOnlyConfig:
    """A fresh critic trained alone on the run's relabelled data with the run's final actor (and
    behaviour model) frozen: the critic half of an O-DDACVaR update, the soft target update every
    ``policy_delay`` updates at ``polyak`` (this project's test of the time constant)."""

    source: object
    """The finished O-DDACVaR run's :class:`~thesis_rl.offline.loop.OfflineRunConfig`."""
    polyak: float = 0.005
    """The soft target rate τ (O-RAAC: 0.005)."""
    updates: int = 60_000
    """Critic updates."""
    eval_every: int = 1000
    """Record the critic's estimate at the start states every this many updates."""
    seed: int = 0
    """Seed of the fresh critic and the minibatches."""

    kind = "offline-critic-only"

    def __post_init__(self):
        if not 0.0 < self.polyak <= 1.0:
            raise ValueError(f"polyak must lie in (0, 1], got {self.polyak}")
        if self.updates < 1 or self.eval_every < 1:
            raise ValueError("updates and eval_every must be positive integers")
        if getattr(self.source, "agent", None) != "oddacvar":
            raise ValueError("the critic-only test needs an O-DDACVaR run's config as source")


def value_check_start_states(source, n: int) -> np.ndarray:
    """The start observations of a run's value check (its 1000-step episodes): (n, obs_dim)."""

    env = gymnasium.make(RISKY_ENV, **source.env_kwargs)
    try:
        seed = _eval_seed(source, 10**6) + 1
        return np.stack([env.reset(seed=episode_seed(seed, i))[0] for i in range(n)])
    finally:
        env.close()


def train_critic_only(
    config: CriticOnlyConfig,
    root: str | Path | None = None,
    progress: bool = False,
    device=None,
    base=None,
):
    """Train (or fetch the finished) critic-only run of ``config`` on the CPU (``device`` is
    accepted for the grids' executor and ignored): its metrics rows hold the critic's mean
    estimate at the source run's value-check start states every ``eval_every`` updates; its
    summary the value the source's final policy obtained from them. ``base``: the source's
    dataset already loaded."""
    finished = find_run(config.kind, config, root)
    if finished is not None:
        return finished

    src = config.source
    if base is None:
        base, _ = load_base_dataset(src.dataset)
    with torch_threads(1):
        return _train_critic_only(config, root, base)


def _train_critic_only(config, root, base):

    src = config.source
    source_run = find_run(src.kind, src, root)
    if source_run is None:
        raise FileNotFoundError("the critic-only test needs its source run finished first")
    data = training_dataset(src, base)
    agent = load_agent(source_run, data.obs_dim, data.act_dim)
    fresh = make_agent(dataclasses.replace(src, seed=config.seed + 1000), data.obs_dim,
                       data.act_dim)  # fmt: skip
    agent.critic.load_state_dict(fresh.critic.state_dict())
    agent.critic_targ = make_target(agent.critic)
    agent.actor_targ.load_state_dict(agent.actor.state_dict())  # the frozen actor is its target
    opt = make_adam(agent.critic.parameters(), agent.config.critic_lr)
    c, g = agent.config, torch.Generator()
    g.manual_seed(config.seed + 21)
    sampler = DatasetSampler(data, config.seed + 22)
    check = source_run.summary()["final"].get("value_check") or {}
    n_start = max(len(check.get("discounted_return", [])), 1)
    starts = value_check_start_states(src, n_start)
    run = get_run(config.kind, config, root)
    rows = []
    for n in range(1, config.updates + 1):
        batch = sampler.sample(c.batch_size)
        b = len(batch)
        taus = uniform_taus(b, c.n_taus, g, "cpu")
        tau_primes = uniform_taus(b, c.n_tau_primes, g, "cpu")
        next_act = behaviour_target_action(agent.actor_targ, agent.vae, batch.next_obs, g)
        target = iqn_td_target(agent.critic_targ, agent.actor_targ, batch, tau_primes, c.gamma,
                               reward_scale=c.reward_scale, next_act=next_act)  # fmt: skip
        loss = iqn_critic_loss(agent.critic, batch, taus, target, c.kappa)
        gradient_step(opt, loss)
        if n % c.policy_delay == 0:
            soft_update(agent.critic, agent.critic_targ, config.polyak)
        if n % config.eval_every == 0 or n == config.updates:
            value = float(critic_mean(agent, starts, agent.act(starts)).mean())
            if not math.isfinite(value):
                raise NonFiniteLossError(f"the critic-only estimate became {value} at update {n}")
            rows.append({"update": n, "critic_value": value, "critic_loss": loss.item()})
    run.write_metrics(rows)
    obtained = check.get("discounted_return")
    run.finish({
        "obtained": float(np.mean(obtained)) if obtained else None,
        "final_estimate": rows[-1]["critic_value"], "polyak": config.polyak,
    })  # fmt: skip
    return run


def plateau(rows: list[dict], fraction: float = 0.2) -> float:
    """The critic's estimate over the last ``fraction`` of a critic-only run (mean of its rows)."""
    values = [r["critic_value"] for r in rows]
    k = max(1, int(round(fraction * len(values))))
    return float(np.mean(values[-k:]))


def still_rising(rows: list[dict], fraction: float = 0.2, tol: float = 0.1) -> bool:
    """Whether a critic-only run had not settled when its updates ended: its mean estimate over the
    last ``fraction`` of its rows exceeds that over the ``fraction`` before by more than ``tol`` of
    its size (a run with fewer than two such windows counts as settled)."""
    values = [r["critic_value"] for r in rows]
    k = max(1, int(round(fraction * len(values))))
    if len(values) < 2 * k:
        return False
    last, before = float(np.mean(values[-k:])), float(np.mean(values[-2 * k : -k]))
    return last - before > tol * max(abs(last), 1.0)


#: The stated outcomes :func:`which_explanation` chooses among.
EXPLANATIONS = {
    "time-constant": "the soft targets' time constant: with the actor frozen, the faster targets "
    "bring the critic to the value obtained",
    "data-value": "the data's value: the critic at the policy's actions stays near the data's own "
    "return-to-go, while the policy's own rollouts earn more, in states away from the data",
    "narrow-law": "a narrow law: at the policy's actions the critic's features are small and its "
    "law narrow, near the quantile head's constant",
    "unsettled": "none yet: the critic trained alone is still rising when its updates end, so the "
    "soft targets' time constant is not ruled out, and the other two tests, read from critics that "
    "have not converged, cannot tell it apart",
    "none": "none of the three: each test's numbers fall outside the outcome it predicts",
}


def which_explanation(
    obtained: float,
    plateaus: dict[float, float],
    rollout: dict,
    law: list[dict],
    close: float = 0.2,
    rising: dict[float, bool] | None = None,
) -> tuple[str, dict]:
    """Read the tests: (c) "time-constant" when the fastest targets' plateau comes within
    ``close`` (a fraction of |obtained|) of the value obtained, while the slowest do not; (a)
    "data-value" when along the policy's rollouts the critic falls short of the Monte-Carlo
    return-to-go by more than ``close`` and the rollout states lie farther from the data than
    the data's own states do; (b) "narrow-law" when ‖ψ‖ at the policy's actions is below half of
    ‖ψ‖ at the data's actions. The first that holds in that order is named ("none" if none),
    except that when (c) does not hold and a critic-only run was ``rising`` at its end
    (:func:`still_rising`, per polyak rate) the answer is "unsettled": the time constant is not
    ruled out. Returns (key, the numbers each test rests on)."""
    tol = close * max(abs(obtained), 1.0)
    fast, slow = max(plateaus), min(plateaus)
    c_holds = abs(plateaus[fast] - obtained) <= tol and abs(plateaus[slow] - obtained) > tol
    short = rollout["return_to_go"] - rollout["critic"]
    a_holds = short > close * max(abs(rollout["return_to_go"]), 1.0) and (
        rollout["distance"] > rollout["data_distance"]
    )
    by = {r["actions"]: r for r in law}
    psi_data, psi_pi = by["data"]["psi_norm"], by["policy"]["psi_norm"]
    b_holds = psi_pi < 0.5 * psi_data
    numbers = {
        "obtained": obtained, "plateau-fast": plateaus[fast], "plateau-slow": plateaus[slow],
        "rollout-short": short, "distance": rollout["distance"],
        "data-distance": rollout["data_distance"], "psi-data": psi_data, "psi-policy": psi_pi,
        "time-constant": c_holds, "data-value": a_holds, "narrow-law": b_holds,
        "still-rising": any((rising or {}).values()),
    }  # fmt: skip
    if not c_holds and numbers["still-rising"]:
        return "unsettled", numbers
    for key, ok in (("time-constant", c_holds), ("data-value", a_holds), ("narrow-law", b_holds)):
        if ok:
            return key, numbers
    return "none", numbers
