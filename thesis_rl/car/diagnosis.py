"""Why the thesis's CVaR agent stays risk-neutral on the Car: the exact checks behind chapter 07.

Everything here is exact, because a deterministic Car policy drives one trajectory and the fines
never move the car:

- :func:`discounted_return_distribution`: the law of the discounted return Σ γ^t r_t of a
  deterministic policy, the quantity the critic learns (γ < 1), and :func:`critic_quantile_data`,
  the critic's quantile function at the start state against it;
- :func:`one_step_deviations`: at each state a policy visits, the exact CVaR of "another action
  now, then the policy" (is the policy a resting point of the state-wise CVaR-greedy actor?), and
  :func:`critic_deviations`, the same beside a trained agent's critic;
- :func:`objective_readings`, :func:`shortfall_margins` and :func:`plan_landscape`: the two plans
  that matter under each reading of "maximise CVaR", the margin the static agent's critic must
  resolve, and the exact CVaR of the best plan for each arrival time;
- tables of trained runs for the chapter (:func:`objective_runs_table`,
  :func:`critic_deviation_table`, :func:`where_table`) and of the cruise rules
  (:func:`cruise_resting_points`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from ..display import markdown_table
from ..envs.car import BatchedCar, CarParams, _reset_policy, full_throttle, plan_policy, safe_policy
from ..envs.car_exact import exact_stats, min_speeding, return_distribution, trajectory
from ..quantile import quantile_function, quantile_midpoints
from .evaluate import critic_quantiles_at_start
from .grid import ALPHA
from .records import agent_name, run_alpha, run_params

PolicyFn = Callable[[np.ndarray], np.ndarray]


# --------------------------------------------------------------------------------------------------
# What the critic learns: the discounted return distribution
# --------------------------------------------------------------------------------------------------


#: Up to this many speeding steps the discounted return's atoms are enumerated; beyond it,
#: ``LAW_SAMPLES`` seeded draws stand in for them.
EXACT_FINES = 16
LAW_SAMPLES = 200_000


def discounted_return_distribution(
    policy_fn: PolicyFn,
    params: CarParams,
    gamma: float,
    max_exact: int = EXACT_FINES,
    n_samples: int = LAW_SAMPLES,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray, bool]:
    """Law of G = Σ_t γ^t r_t from x0 under a deterministic policy: values, probs and whether exact.

    The trajectory fixes the arrival T and the speeding transitions S; the return is
    Σ_{t<T} γ^t R_ts + γ^{T−1} R_F [reached] + Σ_{t∈S} γ^t R_v B_t, independent B_t ~ Bernoulli(P)
    (the discounted form of the draft's binomial return, §6.1.3; for γ = 1 it is R_F − 10T + R_v·K).
    The 2^|S| atoms are enumerated (equal values merged) when |S| ≤ ``max_exact`` or P ∈ {0, 1};
    otherwise ``n_samples`` seeded Monte Carlo draws stand in for them.
    """
    if not 0.0 < gamma <= 1.0:
        raise ValueError(f"gamma must lie in (0, 1], got {gamma}")
    traj = trajectory(policy_fn, params)
    speeding = traj["v"][1:] > params.speed_limit + params.tol  # (T,) v' after each transition
    return _discounted_law(
        traj["T"], traj["reached"], speeding, params, gamma, max_exact, n_samples, seed
    )


def _discounted_law(
    T: int,
    reached: bool,
    speeding: np.ndarray,
    params: CarParams,
    gamma: float,
    max_exact: int,
    n_samples: int,
    seed: int,
) -> tuple[np.ndarray, np.ndarray, bool]:
    """The law of :func:`discounted_return_distribution` from a trajectory's arrival ``T``,
    ``reached`` and speeding flags per transition ``speeding`` (T,)."""
    discounts = gamma ** np.arange(T)  # (T,)
    base = params.step_reward * discounts.sum()
    if reached:
        base += params.goal_reward * discounts[T - 1]
    fines = params.speed_penalty * discounts[np.asarray(speeding, dtype=bool)]  # (n,)
    p = params.penalty_prob
    if p in (0.0, 1.0) or fines.size == 0:
        return np.array([base + p * fines.sum()]), np.array([1.0]), True
    if fines.size <= max_exact:
        values, probs = np.array([base]), np.array([1.0])
        for fine in fines:
            values = np.concatenate([values, values + fine])  # (2m,)
            probs = np.concatenate([probs * (1.0 - p), probs * p])  # (2m,)
            values, inverse = np.unique(np.round(values, 9), return_inverse=True)
            probs = np.bincount(inverse, weights=probs)
        return values, probs, True
    rng = np.random.default_rng(seed)
    samples = np.full(n_samples, base)  # (M,)
    for fine in fines:  # one column at a time: a never-arriving policy may speed 400 times
        samples += fine * (rng.random(n_samples) < p)
    return np.sort(samples), np.full(n_samples, 1.0 / n_samples), False


def discounted_plan_cvar(
    actions: np.ndarray, params: CarParams, gamma: float, alpha: float = ALPHA
) -> float:
    """CVaR_α of the discounted return of an open-loop plan from x0 (what an exact critic gives)."""
    values, probs, _ = discounted_return_distribution(plan_policy(actions), params, gamma)
    return exact_stats(values, probs, alpha)[1]


def critic_quantile_data(agent, params: CarParams, n_levels: int = 200) -> dict:
    """The critic's Z(x0, μ(x0); τ) on midpoint levels against the exact discounted law of μ; W1.

    W1 = ∫_0^1 |Z(x0, μ(x0); τ) − F^{-1}(τ)| dτ by the midpoint rule (thesis eq. 4.8), with F the
    law of the discounted return (γ of the agent), the quantity the critic is trained on.
    """
    gamma = float(agent.config.gamma)
    values, probs, exact = discounted_return_distribution(agent.act, params, gamma)
    taus = quantile_midpoints(n_levels)  # (n_levels,)
    learned = np.asarray(critic_quantiles_at_start(agent, params, taus), dtype=float)  # (n_levels,)
    target = quantile_function(values, probs, taus)  # (n_levels,)
    return {
        "taus": taus,
        "learned": learned,
        "exact": target,
        "values": values,
        "probs": probs,
        "exact_law": exact,
        "gamma": gamma,
        "w1": float(np.mean(np.abs(learned - target))),
    }


# --------------------------------------------------------------------------------------------------
# One-step deviations along a policy's trajectory
# --------------------------------------------------------------------------------------------------


def _first_then_laws(
    policy_fn: PolicyFn, params: CarParams, first: np.ndarray, gamma: float
) -> list[tuple[np.ndarray, np.ndarray, bool]]:
    """The discounted return law from (x0, v0) of "action ``first[i]`` now, then ``policy_fn``" for
    every i, from one batched noise-free rollout (the fines never move the car)."""
    m = len(first)
    env = BatchedCar(dataclasses.replace(params, penalty_prob=0.0), m, seed=0)
    _reset_policy(policy_fn)
    obs = env.reset()
    speeding = np.zeros((params.max_steps, m), dtype=bool)  # (max_steps, m)
    reached = np.zeros(m, dtype=bool)
    t = 0
    while not env.all_done:
        act = first if t == 0 else np.asarray(policy_fn(obs), dtype=np.float64).reshape(m)
        obs, _, terminated, _, info = env.step(act)
        speeding[t] = info["speeding"]
        reached |= terminated
        t += 1
    return [
        _discounted_law(int(env.steps[i]), bool(reached[i]), speeding[: env.steps[i], i], params,
                        gamma, EXACT_FINES, LAW_SAMPLES, 0)
        for i in range(m)
    ]  # fmt: skip


def _deviation_scores(
    policy_fn: PolicyFn,
    params: CarParams,
    alpha: float,
    gamma: float,
    actions: Sequence[float],
    max_states: int | None = None,
):
    """For each state (x_t, v_t) on the trajectory of ``policy_fn`` (the first ``max_states``): t,
    x, v, the policy's action, the exact CVaR_α of the discounted return-to-go of that action then
    the policy, and the same for each of ``actions`` (len(actions),)."""
    traj = trajectory(policy_fn, params)
    acts = np.asarray(actions, dtype=np.float64).reshape(-1)  # (m,)
    n_states = traj["T"] if max_states is None else min(traj["T"], max_states)
    for t in range(n_states):
        x, v = float(traj["x"][t]), float(traj["v"][t])
        start = dataclasses.replace(params, x0=x, v0=v, max_steps=params.max_steps - t)
        own = float(traj["a"][t])
        laws = _first_then_laws(policy_fn, start, np.concatenate([[own], acts]), gamma)
        cvars = np.array([exact_stats(values, probs, alpha)[1] for values, probs, _ in laws])
        yield t, x, v, own, float(cvars[0]), cvars[1:]


def one_step_deviations(
    policy_fn: PolicyFn,
    params: CarParams,
    alpha: float = ALPHA,
    gamma: float = 0.99,
    actions: Sequence[float] = tuple(np.linspace(-1.0, 1.0, 21)),
) -> list[dict[str, float]]:
    """Is ``policy_fn`` a resting point of the state-wise CVaR-greedy actor along its own trajectory?

    At every state (x_t, v_t) the policy visits, the exact CVaR_α of the discounted return-to-go of
    "action a now, then the policy" is computed for each a in ``actions`` and for the policy's own
    action μ(x_t) (the quantity the DDACVaR actor ascends, with an exact critic). Rows: t, x, v, the
    policy's action and its CVaR, the best deviation and its CVaR; ``gain`` > 0 means a one-step
    deviation would improve the CVaR of the return-to-go at that state.
    """
    rows = []
    for t, x, v, own, own_cvar, scores in _deviation_scores(
        policy_fn, params, alpha, gamma, actions
    ):
        best = int(np.argmax(scores))
        rows.append(
            {"t": t, "x": x, "v": v, "action": own, "cvar": own_cvar,
             "best_action": float(actions[best]), "best_cvar": float(scores[best]),
             "gain": float(scores[best]) - own_cvar}
        )  # fmt: skip
    return rows


def critic_deviations(
    agent,
    params: CarParams,
    alpha: float | None = None,
    actions: Sequence[float] = tuple(np.linspace(-1.0, 1.0, 11)),
    n_levels: int = 16,
    max_states: int = 30,
) -> list[dict[str, float]]:
    """Does a trained agent's critic see what one-step deviations from its own policy are worth?

    Along the agent's noise-free trajectory, at each state the critic's CVaR_α of "action a now,
    then μ" (``n_levels`` midpoints of [0, α], return units) is set beside the exact CVaR_α of the
    discounted return-to-go of the same, for the agent's own action and for each a in ``actions``.
    ``alpha`` defaults to the agent's own (1 for the Mean agent: the mean); γ is the agent's. Only
    the first ``max_states`` states are visited (a policy that never arrives has 400).
    Rows: t, x, v, ``action`` = μ(x_t), ``cvar`` and ``critic_cvar`` of it, the exact best deviation
    ``best_action`` and its ``gain`` over μ(x_t), and the critic's ``critic_best_action`` and
    ``critic_gain``. A learner whose critic is right gets its gains from the critic; one whose
    critic is right but whose policy does not follow it has an actor problem.
    """
    if not hasattr(agent, "action_quantiles"):
        raise ValueError("critic_deviations needs a distributional agent (DDACVaR)")
    alpha = float(agent.config.alpha if alpha is None else alpha)
    if not 0.0 < alpha <= 1.0:
        raise ValueError(f"alpha must lie in (0, 1], got {alpha}")
    if n_levels < 1 or max_states < 1:
        raise ValueError(f"n_levels and max_states must be positive, got {n_levels}, {max_states}")
    gamma = float(agent.config.gamma)
    levels = alpha * quantile_midpoints(n_levels)  # (n_levels,)
    acts = np.asarray(actions, dtype=np.float64).reshape(-1)  # (m,)
    rows = []
    for t, x, v, own, own_cvar, scores in _deviation_scores(
        agent.act, params, alpha, gamma, acts, max_states
    ):
        tried = np.concatenate([[own], acts])[:, None]  # (m + 1, 1)
        obs = np.tile([x, v], (len(tried), 1))  # (m + 1, 2)
        critic = agent.action_quantiles(obs, tried, levels).mean(axis=1)  # (m + 1,)
        best, critic_best = int(np.argmax(scores)), int(np.argmax(critic[1:]))
        rows.append(
            {"t": t, "x": x, "v": v, "action": own, "cvar": own_cvar,
             "critic_cvar": float(critic[0]), "best_action": float(acts[best]),
             "gain": float(scores[best]) - own_cvar, "critic_best_action": float(acts[critic_best]),
             "critic_gain": float(critic[1 + critic_best] - critic[0])}
        )  # fmt: skip
    return rows


def deviation_summary(rows: Sequence[Mapping[str, float]], threshold: float = 1.0) -> dict:
    """Counts over the rows of :func:`critic_deviations`: the states, the critic's mean absolute and
    mean signed error at the policy's own action, the states where a one-step deviation gains more
    than ``threshold`` exactly (``improvable``), those of them where the critic also shows a gain
    above ``threshold`` (``seen``), and the states where the critic shows such a gain that is not
    there (``false``)."""
    if not rows:
        raise ValueError("deviation_summary needs at least one row")
    err = np.array([r["critic_cvar"] - r["cvar"] for r in rows])  # (n,)
    gain = np.array([r["gain"] for r in rows]) > threshold  # (n,)
    seen = np.array([r["critic_gain"] for r in rows]) > threshold  # (n,)
    return {
        "states": len(rows),
        "mean_abs_error": float(np.abs(err).mean()),
        "mean_error": float(err.mean()),
        "improvable": int(gain.sum()),
        "seen": int((gain & seen).sum()),
        "false": int((~gain & seen).sum()),
    }


def resting_points(
    policies: Mapping[str, tuple[PolicyFn, CarParams]], at_x: float = 0.5, alpha: float = ALPHA
) -> list[dict[str, Any]]:
    """For each named (policy, Car): the states of its trajectory, the largest gain of a one-step
    deviation (exact, γ = 0.99), and at the first state with x ≥ ``at_x`` the policy's own action
    and the CVaR_α of its return-to-go."""
    out = []
    for name, (policy_fn, params) in policies.items():
        rows = one_step_deviations(policy_fn, params, alpha)
        at = next((r for r in rows if r["x"] >= at_x - 1e-9), rows[-1])
        out.append(
            {"policy": name, "states": len(rows), "gain": max(r["gain"] for r in rows),
             "x": at["x"], "v": at["v"], "action": at["action"], "cvar": at["cvar"]}
        )  # fmt: skip
    return out


def resting_points_table(rows: Sequence[Mapping[str, Any]]) -> str:
    """:func:`resting_points` as a table."""
    body = [
        (r["policy"], r["states"], f"{r['gain']:.3f}", f"({r['x']:.2f}, {r['v']:.2f})",
         f"{r['action']:+.1f}", f"{r['cvar']:.2f}")
        for r in rows
    ]  # fmt: skip
    header = ("policy", "states", "largest one-step gain", "state (x, v)", "its action",
              "CVaR_0.1 of the return-to-go")  # fmt: skip
    return markdown_table(body, header, "lrrlrr")


# --------------------------------------------------------------------------------------------------
# The three readings of "maximise CVaR" and the plans between them
# --------------------------------------------------------------------------------------------------


def objective_readings(
    params: CarParams, gamma: float, alpha: float = ALPHA
) -> list[dict[str, Any]]:
    """Full throttle and the cruise (:func:`thesis_rl.envs.car.safe_policy`) under each reading of "maximise CVaR_α" (Car ``params``):
    the static CVaR_α of the undiscounted return, the iterated CVaR_α of the discounted return
    (each fine counted in full, as at P = 1, when α ≤ P), and the largest one-step gain under the
    thesis's state-wise reading (exact, discounted)."""
    if not alpha <= params.penalty_prob:
        raise ValueError(
            f"objective_readings values each fine in full, which needs α ≤ P; got α = {alpha}, "
            f"P = {params.penalty_prob}"
        )
    certain = dataclasses.replace(params, penalty_prob=1.0)
    out = []
    for name, policy_fn in (("full throttle", full_throttle), ("the cruise", safe_policy(params))):
        traj = trajectory(policy_fn, params)
        static = exact_stats(*return_distribution(traj["T"], traj["n"], params), alpha)[1]
        iterated = float(discounted_return_distribution(policy_fn, certain, gamma)[0][0])
        gain = max(r["gain"] for r in one_step_deviations(policy_fn, params, alpha, gamma))
        out.append({"plan": name, "static": static, "iterated": iterated, "state_gain": gain})
    return out


def objective_readings_table(rows: Sequence[Mapping[str, Any]], gamma: float) -> str:
    """:func:`objective_readings` as a table."""
    body = [
        (r["plan"], f"{r['static']:.1f}", f"{r['iterated']:.1f}", f"{r['state_gain']:.3f}")
        for r in rows
    ]
    header = ("plan", "static CVaR_0.1", f"iterated CVaR_0.1 (γ = {gamma:g})",
              "largest one-step gain, state-wise")  # fmt: skip
    return markdown_table(body, header, "lrrr")


def shortfall_margins(
    params: CarParams, gamma: float, thresholds: Sequence[float]
) -> list[dict[str, float]]:
    """The static agent's inner objective E[(b − G)^+] (G the discounted return) of full throttle and
    of the cruise at each threshold b, and the margin by which the cruise's is smaller."""
    laws = {
        name: discounted_return_distribution(fn, params, gamma)[:2]
        for name, fn in (("throttle", full_throttle), ("safe", safe_policy(params)))
    }
    out = []
    for b in thresholds:
        s = {k: float(np.dot(np.maximum(b - v, 0.0), p)) for k, (v, p) in laws.items()}
        out.append({"b": float(b), **s, "margin": s["throttle"] - s["safe"]})
    return out


def shortfall_table(rows: Sequence[Mapping[str, float]]) -> str:
    """:func:`shortfall_margins` as a table."""
    body = [
        (f"{r['b']:.0f}", f"{r['throttle']:.2f}", f"{r['safe']:.2f}", f"{r['margin']:+.2f}")
        for r in rows
    ]
    header = ("b (discounted)", "shortfall, full throttle", "shortfall, the cruise", "margin")
    return markdown_table(body, header, "rrrr")


def plan_landscape(
    params: CarParams, levels: Sequence[float] = (0.2, 0.1, 0.05, 0.01), max_arrival: int = 27
) -> list[dict[str, Any]]:
    """For each arrival step T up to ``max_arrival``: the fewest speeding transitions n with which a
    plan arrives then (:func:`thesis_rl.envs.car_exact.min_speeding`), and the exact mean and CVaR at
    each of ``levels`` of that plan's (undiscounted) return."""
    out = []
    for arrival, n_fast in sorted(min_speeding(params).items()):
        if arrival > max_arrival:
            break
        law = return_distribution(arrival, n_fast, params)
        cvars = {a: exact_stats(*law, a)[1] for a in levels}
        out.append({"T": arrival, "n": n_fast, "mean": exact_stats(*law, 0.1)[0], "cvar": cvars})
    return out


def landscape_table(rows: Sequence[Mapping[str, Any]]) -> str:
    """:func:`plan_landscape` as a table."""
    levels = list(rows[0]["cvar"]) if rows else []
    body = [
        (r["T"], r["n"], f"{r['mean']:.1f}", *(f"{r['cvar'][a]:.1f}" for a in levels)) for r in rows
    ]
    header = ("arrival T", "fewest speeding transitions n", "mean",
              *(f"CVaR_{a:g}" for a in levels))  # fmt: skip
    return markdown_table(body, header, "r" * len(header))


def cruise_resting_points(
    params: CarParams, speeds: Sequence[float] = (0.6, 0.7, 0.8, 0.85, 0.9, 0.95, 1.0)
) -> list[dict[str, Any]]:
    """The cruise rule a = clip((c − v)/Δt, −1, 1) at each set speed c on the Car ``params``: its
    arrival, the largest gain of a one-step deviation along it (exact) and the states where one
    gains more than 1."""
    out = []
    for speed in speeds:
        rule = safe_policy(dataclasses.replace(params, speed_limit=speed))
        gains = [r["gain"] for r in one_step_deviations(rule, params)]
        out.append({"speed": speed, "T": len(gains), "gain": max(gains),
                    "improvable": sum(g > 1.0 for g in gains)})  # fmt: skip
    return out


def cruise_resting_table(rows: Sequence[Mapping[str, Any]]) -> str:
    """:func:`cruise_resting_points` as a table."""
    body = [(f"{r['speed']:g}", r["T"], f"{r['gain']:.1f}", r["improvable"]) for r in rows]
    header = ("cruise speed", "T", "largest one-step gain", "states where a deviation gains > 1")
    return markdown_table(body, header, "rrrr")


# --------------------------------------------------------------------------------------------------
# The trained runs, read for the diagnosis
# --------------------------------------------------------------------------------------------------


def _arrival(final: Mapping[str, Any]) -> str:
    return str(final["T"]) if final["reached"] else "never"


def objective_runs_table(runs_by_objective: Mapping[str, Sequence]) -> str:
    """One row per run of this project's objectives: objective | preset | seed | T | speeding |
    mean | CVaR_0.1 | final threshold b (the static agent's)."""
    body = []
    for name, runs in runs_by_objective.items():
        for run in runs:
            final = run.summary()["final"]
            rows = run.metrics()
            b = rows[-1].get("threshold") if rows else None
            body.append(
                (name, run.config["preset"], run.config["seed"], _arrival(final),
                 f"{final['eval_speeding']:.2f}", f"{final['eval_mean']:.1f}",
                 f"{final['eval_cvar']:.1f}", None if b is None else f"{b:.1f}")
            )  # fmt: skip
    header = ("objective", "preset", "seed", "T", "speeding", "mean", "CVaR_0.1", "final b")
    return markdown_table(body, header, "llrrrrrr")


def final_thresholds(runs: Sequence) -> list[float]:
    """The static agents' last threshold b (the critic's VaR_α at x0 before the last evaluation)."""
    out = []
    for run in runs:
        rows = run.metrics()
        if rows and rows[-1].get("threshold") is not None:
            out.append(float(rows[-1]["threshold"]))
    return out


def critic_deviation_table(
    groups: Mapping[tuple, Sequence], agents: Mapping[str, Any], cases: Sequence[tuple]
) -> str:
    """For each run of ``cases`` (keys of ``groups``, e.g. ("draft", 1.0, "Mean")): its arrival
    and fines, and :func:`deviation_summary` of :func:`critic_deviations` along its own trajectory
    (a run that never arrives is read on its first 20 states). ``agents``: run name → agent."""
    body = []
    for key in cases:
        for run in groups.get(key, []):
            final = run.summary()["final"]
            states = final["T"] if final["reached"] else 20
            rows = critic_deviations(agents[run.path.name], run_params(run), max_states=states)
            s = deviation_summary(rows)
            body.append(
                (f"P = {key[1]:g}, {key[2]}", run.config["seed"], _arrival(final),
                 final["n_speeding"], s["states"],
                 f"{s['mean_abs_error']:.1f} ({s['mean_error']:+.1f})", s["improvable"], s["seen"],
                 s["false"])
            )  # fmt: skip
    header = ("case", "seed", "T", "n", "states", "critic error at μ, mean abs (signed)",
              "states where a deviation gains > 1", "of them seen by the critic", "false gains")  # fmt: skip
    return markdown_table(body, header, "lrrrrrrrr")


def where_table(runs: Sequence, agents: Mapping[str, Any]) -> str:
    """Where each run's final policy is when its episode ends: agent | seed | arrival | position
    after the time limit | training episodes the run completed."""
    body = []
    for run in runs:
        final = run.summary()["final"]
        path = trajectory(agents[run.path.name].act, run_params(run))
        end = "at the goal" if final["reached"] else f"x = {path['x'][-1]:.1f}"
        arrives = f"{final['T']} transitions" if final["reached"] else "never"
        rows = run.metrics()
        body.append(
            (agent_name(run_alpha(run.config)), run.config["seed"], arrives, end,
             rows[-1]["episode"] if rows else 0)
        )  # fmt: skip
    header = ("agent", "seed", "arrives after", "position after the time limit",
              "training episodes")  # fmt: skip
    return markdown_table(body, header, "lrllr")


def discount_effect(
    params: CarParams, gammas: Sequence[float] = (0.9, 0.95, 0.99), alpha: float = ALPHA
) -> list[dict[str, float]]:
    """The discounted CVaR_α from x0 of full throttle and of the cruise for each γ: how much a
    smaller discount changes the objective itself."""
    out = []
    for g in gammas:
        row = {"gamma": float(g)}
        for name, fn in (("throttle", full_throttle), ("safe", safe_policy(params))):
            values, probs, _ = discounted_return_distribution(fn, params, g)
            row[name] = exact_stats(values, probs, alpha)[1]
        out.append(row)
    return out
