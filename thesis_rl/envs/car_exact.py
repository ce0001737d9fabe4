"""The Car's exact answers (draft §6.1, finished thesis §5.1): return laws and optima, no sampling.

A deterministic policy drives one trajectory of the Car (:mod:`thesis_rl.envs.car`): ``T``
transitions, ``n`` of them speeding, and the return ``R_F·[reached] + step_reward·T + R_v·K`` with
``K ~ Binomial(n, P)``. From that:

- :func:`trajectory`, :func:`return_distribution` and :func:`policy_return_distribution` give the
  exact return distribution of any deterministic policy, :func:`exact_stats` its mean and CVaR;
- :func:`arrival_frontier`, :func:`frontier` and :func:`optimal_plan` find, by dynamic programming
  over open-loop plans, the fewest speeding transitions with which the goal can be reached in ``T``
  transitions, and from that the risk-neutral and the CVaR-optimal behaviour;
- :func:`threshold_return_distribution` and :func:`static_cvar_optimum` give the exact law of a
  :class:`~thesis_rl.envs.car.ThresholdPolicy` and the static CVaR's optimum (Bäuerle & Ott 2011).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from ..risk import cvar
from .car import CarParams, PolicyFn, ThresholdPolicy, _clean_actions, car_step, rollout_policy

__all__ = [
    "trajectory",
    "return_distribution",
    "policy_return_distribution",
    "exact_stats",
    "arrival_frontier",
    "min_speeding",
    "frontier",
    "optimal_plan",
    "threshold_return_distribution",
    "static_cvar_optimum",
]


# --------------------------------------------------------------------------------------------------
# Exact return distributions
# --------------------------------------------------------------------------------------------------


def trajectory(policy_fn: PolicyFn, params: CarParams) -> dict[str, Any]:
    """The one trajectory of a deterministic policy: x, v (T+1,), a (T,), T, n speeding, reached."""
    quiet = dataclasses.replace(params, penalty_prob=0.0)  # the fine never moves the car
    out = rollout_policy(policy_fn, quiet, 1, seed=0)
    traj = out["trajectory"]
    return {
        "x": traj["x"],
        "v": traj["v"],
        "a": traj["a"],
        "T": int(out["transitions"][0]),
        "n": int(out["speeding_steps"][0]),
        "reached": bool(out["reached_goal"][0]),
    }


def return_distribution(
    T: int, n: int, params: CarParams, reached: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """Atoms of ``R_F·[reached] + R_ts·T + R_v·K``, ``K ~ Binomial(n, P)``, sorted by value.

    The draft (Fig. 6.4) remarks on this binomial shape. Returns (values, probs),
    both float64 (n + 1,), with probs summing to one.
    """
    for name, value in (("T", T), ("n", n)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
            raise ValueError(f"return_distribution: {name} must be an integer ≥ 0, got {value!r}")
    if n > T:
        raise ValueError(
            f"return_distribution: n={n} speeding transitions exceed T={T} transitions"
        )
    if T > params.max_steps:
        raise ValueError(f"return_distribution: T={T} exceeds max_steps={params.max_steps}")
    p = params.penalty_prob
    ks = np.arange(n + 1)  # (n + 1,)
    probs = np.array([math.comb(n, int(k)) * p**k * (1.0 - p) ** (n - k) for k in ks])
    base = params.goal_reward * bool(reached) + params.step_reward * T
    values = base + params.speed_penalty * ks.astype(np.float64)
    order = np.argsort(values, kind="stable")
    return values[order], probs[order]


def policy_return_distribution(
    policy_fn: PolicyFn, params: CarParams
) -> tuple[np.ndarray, np.ndarray]:
    """The exact return distribution of a deterministic policy: :func:`trajectory` + binomial fines.

    A :class:`ThresholdPolicy` reacts to the fines it has drawn, so its law comes from
    :func:`threshold_return_distribution` instead (ValueError if that needs too many branches)."""
    if isinstance(policy_fn, ThresholdPolicy):
        law = threshold_return_distribution(policy_fn, params)
        if law is None:
            raise ValueError("the threshold policy's fine tree has too many branches to enumerate")
        return law
    traj = trajectory(policy_fn, params)
    return return_distribution(traj["T"], traj["n"], params, reached=traj["reached"])


def exact_stats(values: Any, probs: Any, alpha: float) -> tuple[float, float]:
    """Mean and lower-tail CVaR_α = (1/α)∫_0^α F⁻¹(u) du (draft eq. 6.1) of a discrete law, exactly."""
    values = np.asarray(values, dtype=np.float64).reshape(-1)
    probs = np.asarray(probs, dtype=np.float64).reshape(-1)
    if values.shape != probs.shape or values.size == 0:
        raise ValueError(
            f"exact_stats: values and probs must be non-empty and of equal length, "
            f"got {values.shape} and {probs.shape}"
        )
    if not (np.all(np.isfinite(values)) and np.all(np.isfinite(probs))):
        raise ValueError("exact_stats: values and probs must be finite")
    if np.any(probs < 0.0) or abs(probs.sum() - 1.0) > 1e-9:
        raise ValueError(f"exact_stats: probs must be ≥ 0 and sum to 1, got sum {probs.sum()!r}")
    if not (isinstance(alpha, (int, float, np.floating)) and 0.0 < float(alpha) <= 1.0):
        raise ValueError(f"exact_stats: alpha must lie in (0, 1], got {alpha!r}")
    # Imported here so that `import thesis_rl` (which registers the env) does not pull in torch.

    mean = float(np.dot(values, probs))
    # risk.cvar is exact on atoms: the atom that straddles alpha enters with its part below alpha.
    return mean, float(cvar(values, float(alpha), weights=probs))


# --------------------------------------------------------------------------------------------------
# Exact optima over open-loop plans
# --------------------------------------------------------------------------------------------------


def _grid_units(params: CarParams, levels: int) -> tuple[int, int, int]:
    """Integer units of the plan grid: start velocity, speed limit and goal distance.

    With actions in multiples of 1/levels, velocities live on multiples of ``du = dt/levels`` and
    positions on multiples of ``dt²/(2·levels)``: ``x' - x = dt·(v + v')/2`` becomes ``X' = X + u + u'``.
    """
    du = params.dt / levels
    unit = params.dt * params.dt / (2 * levels)
    u0, ulim = params.v0 / du, params.speed_limit / du
    for name, value in (("v0", u0), ("speed_limit", ulim)):
        if abs(value - round(value)) > 1e-9 * max(1.0, abs(value)):
            raise ValueError(
                f"exact Car references need {name} to be a multiple of dt/{levels} "
                f"(= {du}); got {getattr(params, name)}"
            )
    if params.tol >= du / 2:
        raise ValueError(f"exact Car references need tol < dt/(2·{levels}); got tol={params.tol}")
    # Speeds up to speed_limit + tol and the goal slack tol may gain this much distance off the grid.
    off_grid = params.max_steps * params.tol * params.dt + params.tol
    if off_grid >= unit / 2:
        raise ValueError(
            f"exact Car references need max_steps·tol·dt + tol < dt²/(4·{levels}); got "
            f"{off_grid:.3g} (lower tol or max_steps)"
        )
    # Arrival test x0 + X·unit ≥ x_goal - tol; the small slack absorbs the float error of the ratio.
    goal = math.ceil((params.x_goal - params.tol - params.x0) / unit - 1e-9)
    return int(round(u0)), int(round(ulim)), goal


def arrival_frontier(params: CarParams, levels: int = 1) -> list[dict[str, Any]]:
    """Pareto set of first arrivals (T, n): for each, the fewest speeding transitions and a plan.

    Dynamic programming over open-loop plans with actions in {j/levels : j = -levels..levels}: the
    state after k transitions is (velocity, speeding count) on the plan grid, and for each state only
    the farthest position matters (from the same state, going farther never arrives later nor speeds
    more). An arrival (T, n) enters the list when n is below every earlier arrival's count.

    levels = 1 (actions -1, 0, 1) is already exact for continuous actions: for a fixed set of
    speeding transitions, the farthest plan follows the largest velocity profile that changes by at
    most dt per step and stays under the caps (speed_limit off the set, dt·k after k steps), and that
    profile lies on the dt grid; the tolerance ``tol`` adds at most ``max_steps·tol·dt + tol`` of
    distance, far below one grid unit (checked). Larger ``levels`` re-derive the same frontier on finer grids.
    Returns dicts (T, n, actions) with T increasing and n decreasing.
    """
    if isinstance(levels, bool) or not isinstance(levels, (int, np.integer)) or levels < 1:
        raise ValueError(f"arrival_frontier: levels must be an integer ≥ 1, got {levels!r}")
    levels = int(levels)
    u0, ulim, goal = _grid_units(params, levels)
    kmax = _cruise_arrival(u0, ulim, goal, levels, params.max_steps)
    u_lo = min(u0, 0)  # reversing never helps, so velocities below min(v0, 0) are not needed
    n_u = u0 - u_lo + levels * kmax + 1
    n_s = kmax + 1
    neg = np.iinfo(np.int64).min // 4
    best = np.full((n_u, n_s), neg, dtype=np.int64)  # (U, S) farthest X for (velocity, speeding)
    best[u0 - u_lo, 0] = 0
    u_grid = np.arange(n_u)[:, None] + u_lo  # (U, 1) velocity in grid units
    parents: list[np.ndarray] = []  # per step: the action index that led to each state
    frontier: list[dict[str, Any]] = []
    s_cap = n_s  # only counts below the best arrival so far can still improve the frontier
    js = np.arange(levels, -levels - 1, -1)  # throttle first, so ties prefer accelerating
    speeds = u_grid[:, 0] > ulim  # (U,) whether a transition into each velocity speeds
    for k in range(1, kmax + 1):
        new_best = np.full_like(best, neg)
        new_parent = np.zeros((n_u, n_s), dtype=np.int16)
        for idx, j in enumerate(js):
            # Previous state (u - j, s_prev) → (u, s); reads shifted views of `best`.
            lo, hi = max(0, j), n_u + min(0, j)
            prev = np.full_like(best, neg)
            prev[lo:hi] = best[lo - j : hi - j]  # (U, S) indexed by the new velocity
            shifted = np.full_like(best, neg)
            shifted[~speeds] = prev[~speeds]
            shifted[speeds, 1:] = prev[speeds, :-1]  # a speeding transition adds one to s
            valid = shifted > neg
            cand = np.where(valid, shifted + (u_grid - j) + u_grid, neg)  # X + u_prev + u_new
            better = cand > new_best
            new_best = np.where(better, cand, new_best)
            new_parent = np.where(better, idx, new_parent).astype(np.int16)
        new_best[:, s_cap:] = neg
        parents.append(new_parent)
        arrived = new_best >= goal  # (U, S)
        if arrived.any():
            s_idx = np.nonzero(arrived.any(axis=0))[0]
            s_min = int(s_idx.min())
            # Of the arrivals with the fewest fines, back-track the one that got farthest.
            u_idx = int(np.argmax(np.where(arrived[:, s_min], new_best[:, s_min], neg)))
            frontier.append(
                {
                    "T": k,
                    "n": s_min,
                    "actions": _backtrack(parents, js, u_idx, s_min, u_lo, ulim, levels),
                }
            )
            s_cap = s_min
            new_best[arrived] = neg  # arrived episodes have ended
            if s_min == 0:
                break
        best = new_best
        if not (best > neg).any():
            break
    return frontier


def _cruise_arrival(u0: int, ulim: int, goal: int, levels: int, max_steps: int) -> int:
    """Steps after which the DP may stop: when "accelerate to the limit, cruise" arrives unfined.

    Once a plan without speeding has arrived, no later arrival can join the frontier. Without such
    a plan (a start above the limit, or a goal too far), the DP runs to ``max_steps``.
    """
    if u0 > ulim:
        return max_steps
    u, x = u0, 0
    for k in range(1, max_steps + 1):
        nu = min(u + levels, ulim)
        x += u + nu
        u = nu
        if x >= goal:
            return k
    return max_steps


def _backtrack(
    parents: list[np.ndarray], js: np.ndarray, u_idx: int, s: int, u_lo: int, ulim: int, levels: int
) -> np.ndarray:
    """Recover the actions of the plan that ends in state (u_idx, s) after len(parents) steps."""
    actions = []
    for parent in reversed(parents):
        j = int(js[parent[u_idx, s]])
        actions.append(j / levels)
        if u_idx + u_lo > ulim:
            s -= 1
        u_idx -= j
    return np.array(actions[::-1], dtype=np.float64)


def min_speeding(params: CarParams) -> dict[int, int]:
    """For every T the goal can be reached in, the fewest speeding transitions n_min(T).

    Waiting at rest before a plan delays its arrival without new speeding, so n_min is the frontier
    of :func:`arrival_frontier` extended as a step function up to ``max_steps``; an arrival in
    exactly T transitions with n speeding ones is possible only if n ≥ n_min(T).
    """
    points = arrival_frontier(params)
    table: dict[int, int] = {}
    for i, point in enumerate(points):
        end = points[i + 1]["T"] if i + 1 < len(points) else params.max_steps + 1
        for T in range(point["T"], end):
            table[T] = point["n"]
    return table


def frontier(params: CarParams, alpha: float = 0.1) -> list[dict[str, Any]]:
    """The risk–return frontier: every Pareto-optimal arrival (T, n) with its exact mean and CVaR_α."""
    out = []
    for point in arrival_frontier(params):
        values, probs = return_distribution(point["T"], point["n"], params)
        mean, cvar = exact_stats(values, probs, alpha)
        out.append({"T": point["T"], "n": point["n"], "mean": mean, "cvar": cvar})
    return out


def optimal_plan(params: CarParams, objective: str = "mean", alpha: float = 0.1) -> dict[str, Any]:
    """The open-loop plan maximising the mean or the CVaR_α of the return, with its actions.

    Candidates are the frontier of :func:`arrival_frontier` and, for completeness, standing still
    until truncation. Ties are broken by the other statistic, then fewer speeding transitions, then
    fewer transitions. Returns dict(T, n, mean, cvar, reached, actions); the actions, fed to
    :func:`plan_policy`, reproduce T and n in :class:`CarEnv` and :class:`BatchedCar`.
    """
    if objective not in ("mean", "cvar"):
        raise ValueError(f"optimal_plan: objective must be 'mean' or 'cvar', got {objective!r}")
    candidates = []
    for point in arrival_frontier(params):
        candidates.append({**point, "reached": True})
    candidates.append(
        {"T": params.max_steps, "n": 0, "reached": False, "actions": np.zeros(params.max_steps)}
    )
    for cand in candidates:
        values, probs = return_distribution(cand["T"], cand["n"], params, reached=cand["reached"])
        cand["mean"], cand["cvar"] = exact_stats(values, probs, alpha)
    other = "cvar" if objective == "mean" else "mean"

    def key(c: dict[str, Any]) -> tuple[float, float, int, int]:
        # Rounding makes ties robust to float noise in the statistics.
        return (round(c[objective], 9), round(c[other], 9), -c["n"], -c["T"])

    best = max(candidates, key=key)
    return {k: best[k] for k in ("T", "n", "mean", "cvar", "reached", "actions")}


# --------------------------------------------------------------------------------------------------
# The static CVaR's exact law and optimum (Bäuerle & Ott 2011)
# --------------------------------------------------------------------------------------------------


def threshold_return_distribution(
    policy: ThresholdPolicy, params: CarParams, max_branches: int = 1 << 16, gamma: float = 1.0
) -> tuple[np.ndarray, np.ndarray] | None:
    """The exact law of the return Σ_t γ^t r_t (default γ = 1) of a :class:`ThresholdPolicy`.

    Such a policy may react to the fines it has drawn, so every speeding transition splits each
    running episode into a fined branch (probability P) and an unfined one; branches that meet
    again in the same (x, v, c, return so far) are merged. Returns (values, probs) sorted by value,
    or None when more than ``max_branches`` branches would run at once.
    """
    if not isinstance(policy, ThresholdPolicy):
        raise ValueError(f"threshold_return_distribution needs a ThresholdPolicy, got {policy!r}")
    if not 0.0 < gamma <= 1.0:
        raise ValueError(f"gamma must lie in (0, 1], got {gamma}")
    p, prob = params, params.penalty_prob
    x, v = np.array([p.x0]), np.array([p.v0])  # (m,) each, m running branches
    c, g, w = policy.start(1), np.zeros(1), np.ones(1)  # threshold, return so far, probability
    ended_g, ended_w = [], []
    for t in range(p.max_steps):
        act = policy.act_fn(policy.augment(np.column_stack([x, v]), c))
        a = _clean_actions(act, len(x), "threshold_return_distribution")  # (m,)
        x, v = car_step(x, v, a, p.dt)
        speeding = v > p.speed_limit + p.tol  # (m,)
        fined = np.zeros(len(x), dtype=bool)
        if prob >= 1.0:
            fined = speeding
        elif prob > 0.0 and speeding.any():
            idx = np.nonzero(speeding)[0]  # the fined copies of the speeding branches
            x, v, c, g = (np.concatenate([arr, arr[idx]]) for arr in (x, v, c, g))
            w = np.concatenate([np.where(speeding, w * (1.0 - prob), w), w[idx] * prob])
            fined = np.concatenate([fined, np.ones(len(idx), dtype=bool)])  # (m',)
        reached = x >= p.x_goal - p.tol
        rew = p.step_reward + p.goal_reward * reached + p.speed_penalty * fined  # (m',)
        g = g + gamma**t * rew
        c = policy.next_threshold(c, rew)
        ended = reached | (t + 1 >= p.max_steps)
        ended_g.append(g[ended])
        ended_w.append(w[ended])
        keep = ~ended
        if not keep.any():
            break
        rows = np.round(np.column_stack([x[keep], v[keep], c[keep], g[keep]]), 9)  # (m, 4)
        rows, inverse = np.unique(rows, axis=0, return_inverse=True)
        w = np.bincount(inverse.reshape(-1), weights=w[keep])
        x, v, c, g = rows.T
        if len(x) > max_branches:
            return None
    values, inverse = np.unique(np.round(np.concatenate(ended_g), 9), return_inverse=True)
    probs = np.bincount(inverse.reshape(-1), weights=np.concatenate(ended_w))
    return values, probs / probs.sum()


def _integer_rewards(params: CarParams) -> tuple[int, int, int, int]:
    """|R_ts|, |R_v|, R_F and their lattice step gcd(|R_ts|, |R_v|); ValueError if not integers."""
    values = (-params.step_reward, -params.speed_penalty, params.goal_reward)
    if any(abs(r - round(r)) > 1e-9 for r in values) or values[0] <= 0:
        raise ValueError(
            "the exact static-CVaR optimum needs integer rewards and step_reward < 0, got "
            f"step_reward={params.step_reward}, speed_penalty={params.speed_penalty}, "
            f"goal_reward={params.goal_reward}"
        )
    cost, fine, goal_reward = (int(round(r)) for r in values)
    return cost, fine, goal_reward, math.gcd(cost, fine)


def _shortfall_tables(params: CarParams, levels: int):
    """The grid of :func:`static_cvar_optimum`: units, the moves, and W(X, U), the least expected
    cost Σ(|R_ts| + |R_v|·fine) still to pay until arrival (the risk-neutral problem)."""
    cost, fine, _, _ = _integer_rewards(params)
    u0, ulim, goal = _grid_units(params, levels)
    if u0 < 0:
        raise ValueError("the exact static-CVaR optimum needs v0 ≥ 0")
    # Any move into a velocity above u_cap arrives: X' ≥ 2U' − levels ≥ goal.
    u_cap = max(u0, (goal + levels + 1) // 2)
    us = np.arange(u_cap + 1)  # (U,)
    moves = []  # per action j: new velocity, whether it speeds, and validity, over U
    for j in range(-levels, levels + 1):
        new_u = us + j  # (U,)
        moves.append((new_u, new_u > ulim, new_u >= 0))
    prob = params.penalty_prob
    big = np.inf
    W = np.full((goal, u_cap + 1), big)  # (X, U)
    for X in range(goal - 1, -1, -1):
        best = np.full(u_cap + 1, big)
        for j, (new_u, speeds, valid) in zip(range(-levels, levels + 1), moves, strict=True):
            new_x = X + us + new_u  # (U,)
            arrives = (new_x >= goal) | (new_u > u_cap)
            step_cost = cost + fine * prob * speeds
            later = np.where(arrives, 0.0, W[np.minimum(new_x, goal - 1), np.clip(new_u, 0, u_cap)])
            total = np.where(valid & ~((us == 0) & (j == 0)), step_cost + later, big)
            best = np.minimum(best, total)
        W[X] = best
    return u0, ulim, goal, u_cap, us, moves, W


def _min_shortfall(params: CarParams, b: float, tables) -> float:
    """min over history-dependent policies (grid actions) of E[(b − G)^+] from the start state.

    The augmented state is (X, U, s) with s = b − (reward so far, R_F excluded) on the lattice
    b + step·k; s only grows, by |R_ts| per transition and |R_v| per fine, so the levels are
    solved from the top down. Once s ≥ R_F every outcome falls short, the shortfall is linear,
    E[(b − G)^+] = s − R_F + W(X, U), and the recursion closes exactly.
    """
    u0, ulim, goal, u_cap, _, _, W = tables
    cost, fine, goal_reward, step = _integer_rewards(params)
    levels = (len(tables[5]) - 1) // 2
    prob = params.penalty_prob
    k_lin = max(0, math.ceil((goal_reward - b) / step - 1e-9))  # first level with s ≥ R_F
    # Below k_lin at most k_lin·step/|R_ts| transitions have run, which bounds the velocity.
    n_u = min(u_cap, u0 + levels * (k_lin * step // cost + 1)) + 1
    xs, us = np.arange(goal)[:, None], np.arange(n_u)  # (X, 1), (U,)
    V: dict[int, np.ndarray] = {}

    def level(k: int, ix: np.ndarray, iu: np.ndarray) -> np.ndarray:
        if k >= k_lin:
            return b + step * k - goal_reward + W[ix, iu]
        return V[k][ix, np.minimum(iu, n_u - 1)]

    for k in range(k_lin - 1, -1, -1):
        s = b + step * k
        best = np.full((goal, n_u), np.inf)
        for j in range(-levels, levels + 1):
            new_u = us + j  # (U,)
            speeds, valid = new_u > ulim, new_u >= 0
            new_x = xs + us + new_u  # (X, U)
            arrives = (new_x >= goal) | (new_u > u_cap)[None, :]
            ix = np.minimum(new_x, goal - 1)
            iu = np.broadcast_to(np.clip(new_u, 0, u_cap), new_x.shape)
            total = np.zeros((goal, n_u))
            for fined in (False, True):
                spd = speeds[None, :] & fined  # only a speeding transition can be fined
                arrive_cost = np.maximum(s + cost + fine * spd - goal_reward, 0.0)  # (X, U)
                later = np.where(
                    spd, level(k + (cost + fine) // step, ix, iu), level(k + cost // step, ix, iu)
                )
                # the unfined outcome of a speeding move has weight 1 − P, of any other move 1
                weight = np.where(speeds, prob, 0.0) if fined else np.where(speeds, 1 - prob, 1.0)
                total = total + weight[None, :] * np.where(arrives, arrive_cost, later)
            best = np.minimum(best, np.where(valid[None, :], total, np.inf))
        V[k] = best
    return float(level(0, np.array(0), np.array(u0)))


def static_cvar_optimum(params: CarParams, alpha: float = 0.1, levels: int = 1) -> dict[str, Any]:
    """The static CVaR_α of the (undiscounted) return, maximised over history-dependent policies.

    CVaR_α(G) = max_b {b − min_π E[(b − G)^+]/α} (Rockafellar & Uryasev 2000; Bäuerle & Ott 2011):
    for each threshold b the inner minimum is an MDP on the state augmented with the reward so far,
    solved exactly by dynamic programming over (position, velocity, shortfall level) with actions
    on the grid {j/levels}. For a fixed policy the outer maximum sits at an atom of its return,
    and atoms of arriving returns lie on R_F − step·m (step = gcd(|R_ts|, |R_v|)), so b runs over
    that lattice from the largest arriving return down until b falls below the best value found
    (the objective never exceeds b); returns without arriving (−|R_ts|·max_steps and below) lie
    far beneath any arriving plan's and are not candidates. Returns dict(cvar, threshold, table) with ``table`` the rows
    (b, min shortfall, b − shortfall/α), and ``open_loop``, the best open-loop plan's CVaR_α
    (:func:`optimal_plan`) for comparison.
    """
    if not (isinstance(alpha, (int, float)) and 0.0 < float(alpha) <= 1.0):
        raise ValueError(f"static_cvar_optimum: alpha must lie in (0, 1], got {alpha!r}")
    if isinstance(levels, bool) or not isinstance(levels, (int, np.integer)) or levels < 1:
        raise ValueError(f"static_cvar_optimum: levels must be an integer ≥ 1, got {levels!r}")
    cost, _, goal_reward, step = _integer_rewards(params)
    tables = _shortfall_tables(params, int(levels))
    table, best, best_b = [], -math.inf, None
    fastest = arrival_frontier(params, int(levels))[0]["T"]
    b = float(goal_reward - cost * fastest)  # the fastest arrival unfined: the largest return
    while b > best:
        shortfall = _min_shortfall(params, b, tables)
        value = b - shortfall / alpha
        table.append({"b": b, "shortfall": shortfall, "ru": value})
        if value > best + 1e-9:
            best, best_b = value, b
        b -= step
    open_loop = optimal_plan(params, "cvar", alpha)["cvar"]
    return {"cvar": best, "threshold": best_b, "table": table, "open_loop": open_loop}
