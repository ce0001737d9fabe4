"""The Car results chapter's machinery: grid, records, results file, checks, table, exact discounted
laws and the plot helpers, on hand-made records and fake (untrained) runs."""

import dataclasses
import json
import math

import matplotlib
import numpy as np
import pytest

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from thesis_rl import paths, stats  # noqa: E402
from thesis_rl.car import checks as cc  # noqa: E402
from thesis_rl.car import diagnosis as cd  # noqa: E402
from thesis_rl.car import grid as cg  # noqa: E402
from thesis_rl.car import plots as cp  # noqa: E402
from thesis_rl.car import records as crec  # noqa: E402
from thesis_rl.car.loop import CarRunConfig  # noqa: E402
from thesis_rl.envs.car import car_params, full_throttle, plan_policy, safe_policy
from thesis_rl.envs.car_exact import frontier, optimal_plan, return_distribution, trajectory
from thesis_rl.runs import config_hash, get_run  # noqa: E402

GAMMA = 0.99


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


# --- the grid ------------------------------------------------------------------------------------


def test_smoke_grid_covers_every_case_agent_and_seed():
    grid = cg.car_grid("smoke")
    b = cg.budget("smoke")
    assert len(grid) == len(cg.CASES) * len(cg.ALPHAS) * b.n_seeds
    keys = {(c.preset, c.penalty_prob, c.agent_config.alpha, c.seed) for c in grid}
    assert len(keys) == len(grid)
    assert {(c.preset, c.penalty_prob) for c in grid} == set(cg.CASES)
    assert {c.agent_config.alpha for c in grid} == {1.0, 0.1}
    assert all(c.total_steps == b.total_steps and c.eval_alpha == 0.1 for c in grid)
    assert len({config_hash(c) for c in grid}) == len(grid)


def test_quick_grid_is_five_seeds_at_the_train_budget_and_agent_config():
    from thesis_rl.budgets import CAR_BUDGETS
    from thesis_rl.car.grid import CAR_AGENT_CONFIG

    grid = cg.car_grid("quick", seed=3)
    assert sorted({c.seed for c in grid}) == [3, 4, 5, 6, 7]
    assert {c.total_steps for c in grid} == {CAR_BUDGETS["quick"].total_steps}
    assert {c.max_steps for c in grid} == {400}
    assert {c.final_eval_episodes for c in grid} == {5000}
    for c in grid:
        assert c.agent_config.alpha in cg.ALPHAS
        assert c.agent_config == dataclasses.replace(CAR_AGENT_CONFIG, alpha=c.agent_config.alpha)


def test_recipe_reaches_every_run_and_cannot_override_the_grid():
    from thesis_rl.agents import DDACVaRConfig

    grid = cg.car_grid(
        "smoke", agent_config=DDACVaRConfig(batch_size=64), run_recipe={"ou_decay": 0.95}
    )
    assert {c.agent_config.batch_size for c in grid} == {64}
    assert {c.ou_decay for c in grid} == {0.95}
    assert {c.agent_config.alpha for c in grid} == {1.0, 0.1}
    with pytest.raises(ValueError, match="recipe may not set"):
        cg.car_grid("smoke", run_recipe={"seed": 1})
    with pytest.raises(ValueError, match="BUDGETS"):
        cg.car_grid("smoke", run_recipe={"total_steps": 10})
    with pytest.raises(ValueError, match="unknown CarRunConfig field"):
        cg.car_grid("smoke", run_recipe={"learning_rate": 1.0})
    with pytest.raises(ValueError, match="DDACVaRConfig"):
        cg.car_grid("smoke", agent_config={"batch_size": 64})
    with pytest.raises(ValueError, match="unknown profile"):
        cg.car_grid("huge")


def test_smoke_outputs_stay_under_build(tmp_path, monkeypatch):
    monkeypatch.setenv("THESIS_RL_ROOT", str(tmp_path))
    assert crec.results_path("smoke") == tmp_path / "build" / "results" / "car.json"
    assert crec.results_path("quick") == tmp_path / "results" / "car.json"
    assert paths.runs_root("smoke") == tmp_path / "build" / "runs"
    assert paths.runs_root("full") is None


# --- records and the results file ----------------------------------------------------------------


def _final(mean, cvar, speeding, transitions, reached=1.0):
    return {
        "eval_mean": mean,
        "eval_cvar": cvar,
        "eval_speeding": speeding,
        "eval_transitions": transitions,
        "eval_reached": reached,
        "exact_mean": mean,
        "exact_cvar": cvar,
    }


def _fake_run(root, preset="draft", prob=0.2, alpha=0.1, seed=0, final=None, rows=(), **kw):
    from thesis_rl.car.grid import CAR_AGENT_CONFIG

    agent_config = dataclasses.replace(kw.pop("agent_config", CAR_AGENT_CONFIG), alpha=alpha)
    cfg = CarRunConfig(preset=preset, penalty_prob=prob, seed=seed, agent_config=agent_config, **kw)
    run = get_run(cfg.kind, cfg, root)
    run.write_metrics(list(rows))
    run.finish({"final": final or _final(20.0, 20.0, 0.0, 25.0), "train_seconds": 1.5})
    return run


def test_records_and_the_results_file_round_trip(tmp_path):
    runs = [
        _fake_run(tmp_path, alpha=1.0, seed=0, final=_final(30.0, -18.0, 10.0, 20.0)),
        _fake_run(tmp_path, alpha=0.1, seed=1, final=_final(20.0, 20.0, 0.0, 25.0)),
    ]
    results = crec.results_from_runs(runs, "quick")
    rec = results["records"][0]
    for key in ("preset", "P", "agent", "alpha", "seed", "episodes", "mean", "cvar_0.1"):
        assert key in rec
    assert (rec["agent"], rec["P"], rec["episodes"], rec["mean"], rec["cvar_0.1"]) == (
        "Mean",
        0.2,
        5000,
        30.0,
        -18.0,
    )
    assert (rec["speeding_steps"], rec["transitions"]) == (10.0, 20.0)
    assert (rec["objective"], rec["selection"]) == ("thesis", "final")
    assert "train_seconds" not in rec  # timings stay out of the results file
    assert results["records"][1]["agent"] == "CVaR"
    assert crec.training_seconds(runs) == [1.5, 1.5]
    path = crec.write_results(results, tmp_path / "out" / "car.json")
    assert json.loads(path.read_text()) == results
    assert crec.load_results(path) == results
    assert not list((tmp_path / "out").glob(".*tmp"))  # atomic: no temporary left behind
    with pytest.raises(FileNotFoundError, match="04_results_car"):
        crec.load_results(tmp_path / "missing.json")


def test_a_run_with_a_selected_checkpoint_gives_two_records(tmp_path):
    from thesis_rl.agents import StaticCVaRConfig

    cfg = CarRunConfig(
        penalty_prob=1.0, select_metric="eval_mean", agent_config=StaticCVaRConfig()
    )  # fmt: skip
    run = get_run(cfg.kind, cfg, tmp_path)
    best = {**_final(10.0, 10.0, 0.0, 26.0), "episode": 40, "step": 3000, "score": 10.0}
    run.finish({"final": _final(-160.0, -160.0, 11.0, 21.0), "best": best})
    records = crec.results_from_runs([run], "quick")["records"]
    assert [(r["selection"], r["mean"]) for r in records] == [("final", -160.0), ("best", 10.0)]
    assert {r["objective"] for r in records} == {"static"}
    assert crec.select(records, selection="best")[0]["transitions"] == 26.0
    with pytest.raises(ValueError, match="no 'best'"):
        crec.run_record(_fake_run(tmp_path), "best")
    with pytest.raises(ValueError, match="selection must be"):
        crec.run_record(run, "last")
    nested = {"agent_config": {"target": "nested"}}
    assert crec.run_objective(nested) == "nested" and crec.run_objective({}) == "thesis"


def test_a_run_reporting_another_cvar_level_is_refused(tmp_path):
    run = _fake_run(tmp_path, eval_alpha=0.2)
    with pytest.raises(ValueError, match="eval_alpha=0.1"):
        crec.run_record(run)


def test_agent_points_pick_exact_or_sampled_statistics(tmp_path):
    final = _final(30.0, -18.0, 10.0, 20.0)
    final["exact_cvar"] = -18.0219
    results = crec.results_from_runs([_fake_run(tmp_path, alpha=1.0, final=final)], "quick")
    assert crec.agent_points(results, "draft", 0.2) == {"Mean": [(30.0, -18.0219)], "CVaR": []}
    assert crec.agent_points(results, "draft", 0.2, exact=False)["Mean"] == [(30.0, -18.0)]
    assert crec.agent_points(results, "final", 0.2) == {"Mean": [], "CVaR": []}


def test_group_runs_by_case_and_agent(tmp_path):
    runs = [_fake_run(tmp_path, alpha=a, seed=s) for s in (1, 0) for a in (1.0, 0.1)]
    groups = crec.group_runs(runs)
    assert sorted(groups) == [("draft", 0.2, "CVaR"), ("draft", 0.2, "Mean")]
    assert [r.config["seed"] for r in groups[("draft", 0.2, "Mean")]] == [0, 1]


# --- checks and the table ------------------------------------------------------------------------


def _rec(prob, agent, seed, mean, cvar, speeding, transitions, **kw):
    rec = {
        "preset": "draft",
        "P": prob,
        "agent": agent,
        "alpha": 1.0 if agent == "Mean" else 0.1,
        "seed": seed,
        "episodes": 5000,
        "mean": mean,
        "cvar_0.1": cvar,
        "speeding_steps": speeding,
        "transitions": transitions,
        "reached": 1.0,
    }
    return {**rec, **kw}


def _records():
    recs = []
    for s in range(5):
        # P = 0: seeds 0-3 full throttle-ish (T 20 or 21), seed 4 too slow (T 23).
        t0 = [20, 21, 20, 20, 23][s]
        recs += [_rec(0.0, a, s, 270 - 10 * t0, 270 - 10 * t0, 10, t0) for a in ("Mean", "CVaR")]
        # P = 1, selected checkpoints: Mean agent 3/5 never speeds, CVaR agent 5/5 (one slow).
        recs.append(
            _rec(1.0, "Mean", s, 20 if s < 3 else -80, 20 if s < 3 else -80, 0 if s < 3 else 5, 25,
                 selection="best")
        )  # fmt: skip
        t1 = 26 if s == 0 else 25
        recs.append(_rec(1.0, "CVaR", s, 270 - 10 * t1, 270 - 10 * t1, 0, t1, selection="best"))
        recs.append(_rec(1.0, "CVaR", s, -160, -160, 11, 21))  # their final policies speed
        # P = 0.2: Mean agent full throttle in every seed; the thesis's CVaR agent too; the
        # static agent safe in 4/5 seeds.
        recs.append(_rec(0.2, "Mean", s, 30.0, -18.0, 10.0, 20))
        recs.append(_rec(0.2, "CVaR", s, 30.0, -18.0, 10.0, 20))
        safe = s != 2
        recs.append(
            _rec(0.2, "CVaR", s, 20 if safe else 30, 20 if safe else -18, 0 if safe else 10, 25,
                 objective="static")
        )  # fmt: skip
    return {"profile": "quick", "records": recs}


def test_reproduction_checks_count_seeds_and_need_four_of_five():
    checks = {c["case"]: c for c in cc.reproduction_checks(_records())}
    assert list(checks) == [
        "draft, P = 0, Mean",
        "draft, P = 0, CVaR",
        "draft, P = 1, Mean (selected checkpoint)",
        "draft, P = 1, CVaR (selected checkpoint)",
        "draft, P = 1, Mean (cruise option, selected checkpoint)",
        "draft, P = 1, CVaR (cruise option, selected checkpoint)",
        "draft, P = 0.2, Mean",
        "draft, P = 0.2, CVaR",
        "draft, P = 0.2, CVaR (static)",
    ]
    p0 = checks["draft, P = 0, Mean"]
    assert (p0["seeds"], p0["passed"], p0["extra"]) == (
        "4/5 seeds",
        True,
        "3/5: return 70 (T = 20)",
    )
    p1m = checks["draft, P = 1, Mean (selected checkpoint)"]
    assert p1m["seeds"] == "3/5 seeds" and not p1m["passed"]
    p1 = checks["draft, P = 1, CVaR (selected checkpoint)"]
    assert (p1["seeds"], p1["passed"], p1["extra"][:3]) == ("5/5 seeds", True, "4/5")
    assert checks["draft, P = 0.2, Mean"]["seeds"] == "5/5 seeds"
    thesis = checks["draft, P = 0.2, CVaR"]
    assert thesis["passed"] is None and thesis["seeds"] == "0/5 seeds"  # reported, not scored
    cv = checks["draft, P = 0.2, CVaR (static)"]
    assert (cv["seeds"], cv["passed"], cv["extra"][:3]) == ("4/5 seeds", True, "4/5")
    strict = {c["case"]: c for c in cc.reproduction_checks(_records(), min_fraction=1.0)}
    assert not strict["draft, P = 0.2, CVaR (static)"]["passed"]
    table = cc.checks_table(cc.reproduction_checks(_records()))
    assert checks["draft, P = 1, CVaR (cruise option, selected checkpoint)"]["seeds"] == "0/0 seeds"
    assert table.count("\n") == 10 and "| FAIL |" in table and "| pass |" in table
    assert "| reported |" in table
    every = cc.reproduction_checks(_records(), preset=None)
    assert [c["case"] for c in every][-3:] == [
        "final, P = 0.2, Mean", "final, P = 0.2, CVaR", "final, P = 0.2, CVaR (static)"
    ]  # fmt: skip


def test_checks_without_records_fail_with_zero_of_zero():
    checks = cc.reproduction_checks({"profile": "quick", "records": []})
    assert all(c["passed"] in (False, None) and c["seeds"] == "0/0 seeds" for c in checks)


def test_results_table_puts_exact_optimum_thesis_and_ours_side_by_side(tmp_path):
    path = crec.write_results(_records(), tmp_path / "car.json")
    table = cc.results_table(path)
    lines = table.splitlines()
    assert lines[0] == "| case | exact optimum | thesis | this project |"
    assert len(lines) == 2 + 2 * len(cg.CASES)
    row = next(line for line in lines if line.startswith("| draft, P = 0.2, Mean"))
    assert "μ 30.0, CVaR -18.0 (T 20, n 10)" in row and "μ 20.11, CVaR −27.12" in row
    assert row.endswith("| 5/5: T 20, 10 fines; μ 30.0 ± 0.0, CVaR -18.0 ± 0.0 |")
    row = next(line for line in lines if line.startswith("| draft, P = 0.2, CVaR"))
    # the thesis's CVaR agent only (the static agent's records are left out): full throttle
    assert "μ 20.0, CVaR 20.0 (T 25, n 0)" in row and "5/5: T 20, 10 fines; μ 30.0 ± 0.0" in row
    row = next(line for line in lines if line.startswith("| final, P = 0.2, CVaR"))
    assert "μ 70.0, CVaR 70.0 (T 30, n 0)" in row and row.endswith("| not run |")


def test_seed_outcomes_count_what_the_seeds_do_and_average_only_the_arriving():
    recs = [_rec(0.2, "Mean", s, 16.0 + s, -24.0, 11, 21) for s in range(3)]
    recs.append(_rec(0.2, "Mean", 3, 31.0, -18.0, 10, 20))
    recs.append({**_rec(0.2, "Mean", 4, -4000.0, -4000.0, 0, 400), "reached": 0.0})
    text = cc.seed_outcomes(recs)
    mean = stats.mean_std_text([16.0, 17.0, 18.0, 31.0])
    tail = stats.mean_std_text([-24.0, -24.0, -24.0, -18.0])
    assert text == (
        f"3/5: T 21, 11 fines; 1/5: T 20, 10 fines; 1/5: never arrives; "
        f"arriving: μ {mean}, CVaR {tail}"
    )
    assert mean.startswith("20.5 ± ")
    # one seed that never arrives is not averaged into the others
    assert "-4000" not in text and "-783" not in text
    assert cc.seed_outcomes([]) == "not run"
    one = cc.seed_outcomes([_rec(1.0, "CVaR", 0, 10.0, 10.0, 0.0, 26, reached=1.0)])
    assert one == "1/1: T 26, 0 fines; μ 10.0, CVaR 10.0"
    assert cc.arrival_text({"reached": 0.6, "transitions": 30, "speeding_steps": 1}) == (
        "arrives in 60%"
    )
    assert cc.arrival_text(_rec(0.2, "CVaR", 0, 0, 0, 1.4, 25.0)) == "T 25, 1.4 fines"


def test_the_exact_tables_are_built_from_the_exact_solvers():
    table = cc.optima_table([("draft", 0.2)])
    assert table.splitlines()[0] == "| case | agent | T | n | mean | CVaR_0.1 |"
    assert "| draft, P = 0.2 | Mean | 20 | 10 | 30.00 | -18.02 |" in table
    assert "| draft, P = 0.2 | CVaR | 25 | 0 | 20.00 | 20.00 |" in table
    opt = {"table": [{"b": 20.0, "shortfall": 0.0, "ru": 20.0}, {"b": 30.0, "shortfall": 2.5,
                                                                "ru": 5.0}]}  # fmt: skip
    lines = cc.static_optimum_table(opt).splitlines()
    assert lines[1] == "|---:|---:|---:|" and lines[3] == "| 30 | 2.500 | 5.00 |"


def test_selection_and_cruise_tables_pair_the_records_by_seed():
    recs = [
        _rec(1.0, "Mean", 0, -160.0, -160.0, 11, 21),
        _rec(1.0, "Mean", 0, 10.0, 10.0, 0, 26, selection="best"),
        _rec(1.0, "Mean", 1, 10.0, 10.0, 0, 26),
        _rec(1.0, "Mean", 1, 10.0, 10.0, 0, 26, selection="best"),
        _rec(1.0, "Mean", 0, 0.0, 0.0, 0, 27, recipe="cruise"),
    ]
    results = {"profile": "quick", "records": recs}
    table = cc.selection_table(results)
    row = next(line for line in table.splitlines() if "| thesis | thesis |" in line)
    assert (
        row
        == "| draft, P = 1 | Mean | thesis | thesis | -75.0, -75.0, 5.5 | 10.0, 10.0, 0.0 | 1/2 |"
    )
    assert "| draft, P = 1 | Mean | thesis | cruise | 0.0, 0.0, 0.0 | – | 0/0 |" in table
    cruise = cc.cruise_recipe_table(results).splitlines()
    assert cruise[2] == (
        "| Mean | 0 | T 21, 11 fines, return -160 | T 26, 0 fines, return 10 | "
        "T 27, 0 fines, return 0 | – |"
    )
    assert cruise[3].startswith("| Mean | 1 | T 26, 0 fines, return 10 |") and len(cruise) == 4


def test_exact_optimum_names_the_objective():
    assert cc.exact_optimum("final", 0.2, "Mean")["T"] == 23
    with pytest.raises(ValueError, match="'Mean' or 'CVaR'"):
        cc.exact_optimum("draft", 0.2, "DDPG")


# --- the discounted return law the critic learns -------------------------------------------------


def test_undiscounted_law_is_the_binomial_return():
    params = car_params("draft", penalty_prob=0.2)
    values, probs, exact = cd.discounted_return_distribution(full_throttle, params, 1.0)
    ref_v, ref_p = return_distribution(20, 10, params)
    assert exact and np.allclose(values, ref_v) and np.allclose(probs, ref_p)


def test_discounted_law_matches_the_closed_form_mean_and_atoms():
    params = car_params("draft", penalty_prob=0.2)
    values, probs, exact = cd.discounted_return_distribution(full_throttle, params, GAMMA)
    g = GAMMA ** np.arange(20)
    # full throttle speeds on transitions 11..20 (t = 10..19): every subset gives its own value
    mean = -10 * g.sum() + 270 * g[19] + 0.2 * (-20) * g[10:].sum()
    assert exact and values.size == 2**10 and math.isclose(probs.sum(), 1.0)
    assert float(values @ probs) == pytest.approx(mean, abs=1e-8)  # atoms rounded to 1e-9
    assert values.max() == pytest.approx(-10 * g.sum() + 270 * g[19], abs=1e-8)
    assert values.min() == pytest.approx(-10 * g.sum() + 270 * g[19] - 20 * g[10:].sum(), abs=1e-8)
    # the Monte Carlo stand-in agrees with the enumeration
    mc, mc_p, mc_exact = cd.discounted_return_distribution(
        full_throttle, params, GAMMA, max_exact=4
    )
    assert not mc_exact and abs(float(mc @ mc_p) - mean) < 0.05


def test_a_plan_that_never_speeds_has_one_discounted_value():
    params = car_params("draft", penalty_prob=0.2)
    values, probs, _ = cd.discounted_return_distribution(safe_policy(params), params, GAMMA)
    g = GAMMA ** np.arange(25)
    assert values.size == 1 and math.isclose(values[0], -10 * g.sum() + 270 * g[24])
    safe = optimal_plan(params, "cvar")["actions"]
    assert math.isclose(cd.discounted_plan_cvar(safe, params, GAMMA), values[0])
    fast = optimal_plan(params, "mean")["actions"]
    assert cd.discounted_plan_cvar(fast, params, 1.0) == pytest.approx(-18.0219, abs=1e-4)
    with pytest.raises(ValueError, match="gamma"):
        cd.discounted_return_distribution(full_throttle, params, 0.0)


class _PerfectCritic:
    """A stand-in agent: full throttle, and a critic that knows its exact discounted quantiles."""

    class config:  # noqa: N801 - mimics an agent's config attribute
        gamma = GAMMA

    def __init__(self, params, shift=0.0):
        self.values, self.probs, _ = cd.discounted_return_distribution(full_throttle, params, GAMMA)
        self.shift = shift

    def act(self, obs):
        return np.ones((np.atleast_2d(obs).shape[0], 1))

    def quantiles(self, obs, taus):
        from thesis_rl.quantile import quantile_function

        return quantile_function(self.values, self.probs, taus)[None] + self.shift


def test_critic_quantile_data_gives_zero_w1_to_an_exact_critic():
    params = car_params("draft", penalty_prob=0.2)
    perfect = cd.critic_quantile_data(_PerfectCritic(params), params, n_levels=100)
    assert perfect["w1"] == pytest.approx(0.0, abs=1e-9) and perfect["exact_law"]
    shifted = cd.critic_quantile_data(_PerfectCritic(params, shift=3.0), params, n_levels=100)
    assert shifted["w1"] == pytest.approx(3.0)


def test_final_returns_lie_on_the_binomial_lattice(tmp_path):
    run = _fake_run(tmp_path, prob=0.2, final_eval_episodes=400)
    returns = crec.final_returns(run, _PerfectCritic(car_params("draft", penalty_prob=0.2)))
    assert returns.shape == (400,)
    k = (70.0 - returns) / 20.0
    assert np.allclose(k, np.round(k)) and 0 <= k.min() and k.max() <= 10
    assert abs(returns.mean() - 30.0) < 3.0


# --- aggregation over seeds ----------------------------------------------------------------------


def test_trajectory_bands_average_the_seeds_still_running():
    short = {
        "x": np.array([0.0, 1.0, 2.0]),
        "v": np.array([0.0, 1.0, 1.0]),
        "a": np.array([1.0, 0.0]),
    }
    long = {
        "x": np.array([0.0, 3.0, 4.0, 5.0]),
        "v": np.array([0.0, 3.0, 3.0, 3.0]),
        "a": np.array([1.0, 1.0, -1.0]),
    }
    bands = cp.trajectory_bands([short, long])
    assert np.allclose(bands["x"]["mean"], [0.0, 2.0, 3.0, 5.0])
    assert np.allclose(bands["x"]["std"], [0.0, 1.0, 1.0, 0.0])
    assert bands["x"]["count"].tolist() == [2, 2, 2, 1]
    assert np.allclose(bands["a"]["mean"], [1.0, 0.5, -1.0])
    with pytest.raises(ValueError):
        cp.trajectory_bands([])


def test_align_metric_holds_the_last_evaluation():
    rows_a = [{"step": 10, "m": 1.0}, {"step": 30, "m": 3.0}]
    rows_b = [{"step": 20, "m": None}, {"step": 25, "m": 5.0}]
    grid = np.array([0.0, 10.0, 20.0, 29.0, 30.0, 40.0])
    out = stats.align_metric([rows_a, rows_b, []], "m", grid)
    assert np.allclose(out[0], [np.nan, 1, 1, 1, 3, 3], equal_nan=True)
    assert np.allclose(out[1], [np.nan, np.nan, np.nan, 5, 5, 5], equal_nan=True)
    assert np.isnan(out[2]).all()
    mean, std, count = stats.mean_std_over_seeds(out)
    assert np.allclose(mean, [np.nan, 1, 1, 3, 4, 4], equal_nan=True)
    # sample std (ddof = 1): sqrt(((1-3)² + (5-3)²) / 1) = √8, sqrt(((3-4)² + (5-4)²) / 1) = √2;
    # no std where fewer than two seeds have a value
    assert np.isnan(std[:3]).all() and np.allclose(std[3:], [np.sqrt(8), np.sqrt(2), np.sqrt(2)])
    assert count.tolist() == [0, 1, 1, 2, 2, 2]


def test_histogram_bins_centre_the_return_lattice():
    assert cp.lattice_step(np.array([70.0, 50.0, -130.0, 20.0])) == 10.0
    assert cp.lattice_step(np.array([140.0, 115.0, 70.0])) == 5.0
    assert cp.lattice_step(np.array([20.0, 20.0])) == 10.0
    bins = cp.histogram_bins([np.array([-18.0, 30.0]), np.array([20.0])], width=5.0)
    assert np.allclose(np.diff(bins), 5.0)
    centres = (bins[:-1] + bins[1:]) / 2
    assert np.allclose(centres % 5.0, 0.0) and bins[0] < -18 and bins[-1] > 30
    lattice = cp.histogram_bins([70 - 20 * np.arange(11.0), np.array([20.0])])
    assert np.allclose(np.diff(lattice), 10.0) and np.allclose(((lattice + 5) % 10), 0.0)
    wide = cp.histogram_bins([np.array([-4000.0, 70.0])], max_bins=80)
    assert len(wide) - 1 <= 81


# --- figures -------------------------------------------------------------------------------------


def test_trajectory_figure_has_three_panels_and_references():
    params = car_params("draft", penalty_prob=0.2)

    fast = trajectory(full_throttle, params)
    safe = trajectory(plan_policy(optimal_plan(params, "cvar")["actions"]), params)
    fig = cp.plot_trajectories(
        {"Mean": [fast, fast], "CVaR": [safe]}, params, {"mean-optimal": fast}, title="P = 0.2"
    )
    assert len(fig.axes) == 3
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert "Mean (2 seeds)" in labels and "CVaR (1 seed)" in labels and "mean-optimal" in labels


def test_training_curve_figure_draws_each_agent_and_reference():
    rows = [[{"step": 100 * i, "eval_mean": float(i)} for i in range(1, 6)] for _ in range(2)]
    fig = cp.plot_training_curve(
        {"Mean": rows, "CVaR": rows[:1]}, "eval_mean", "mean return", 500,
        hlines=[(30.0, "optimum", "k")], warmup_steps=100,
    )  # fmt: skip
    labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert labels == ["optimum", "Mean (2 seeds)", "CVaR (1 seed)"]


def test_histogram_and_critic_figures():
    rng = np.random.default_rng(0)
    fig = cp.plot_return_histogram(
        {"Mean": 70 - 20 * rng.binomial(10, 0.2, 500), "CVaR": np.full(500, 20.0)}
    )
    labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert labels[1] == "CVaR: μ = 20.0, CVaR$_{0.1}$ = 20.0"
    params = car_params("draft", penalty_prob=0.2)
    data = cd.critic_quantile_data(_PerfectCritic(params, shift=1.0), params, n_levels=50)
    fig = cp.plot_critic_quantiles({"Mean": [data], "CVaR": [data, data]})
    assert len(fig.axes) == 2
    assert "W1 = 1.00" in fig.axes[1].get_legend().get_title().get_text()


def test_frontier_figure_keeps_the_frontier_and_pins_far_points_to_the_edge():
    points = frontier(car_params("draft", penalty_prob=0.2), 0.1)
    fig = cp.plot_frontier(
        points,
        {"Mean": [(30.0, -18.0), (-4000.0, -4000.0)], "CVaR": [(20.0, 20.0)]},
        thesis={"Mean": (20.11, -27.12)},
    )
    ax = fig.axes[0]
    x0, x1 = ax.get_xlim()
    assert x0 > -100 and x1 > 30 and ax.get_ylim()[0] > -100
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert "Mean agents (2 seeds): 1 off the axes, drawn at the corner" in labels
    assert "CVaR agents (1 seed)" in labels
    table = cc.frontier_table(points)
    assert "| 20 | 10 | 30.00 | -18.02 |" in table and "| 25 | 0 | 20.00 | 20.00 |" in table


def test_full_throttle_and_safe_plan_are_both_resting_points_of_the_cvar_greedy_actor():
    from thesis_rl.envs.car import full_throttle, safe_policy

    params = cg.case_params("draft", 0.2)
    throttle = cd.one_step_deviations(full_throttle, params)
    safe = cd.one_step_deviations(safe_policy(params), params)
    assert len(throttle) == 20 and len(safe) == 25  # one row per state on each trajectory
    assert max(r["gain"] for r in throttle) <= 1e-9
    assert max(r["gain"] for r in safe) <= 1e-9
    at_limit = next(
        r for r in throttle if abs(r["x"] - 0.5) < 1e-9
    )  # (0.5, 1): where cruising starts
    assert at_limit["v"] == pytest.approx(1.0) and at_limit["best_action"] == 1.0
    # cruising one step at the limit, then throttling again, has a lower CVaR than throttling on
    cruise_then_throttle = cd.one_step_deviations(full_throttle, params, actions=(0.0,))
    row = next(r for r in cruise_then_throttle if abs(r["x"] - 0.5) < 1e-9)
    assert row["best_cvar"] < row["cvar"]


def test_a_policy_with_an_improving_deviation_is_detected():
    params = cg.case_params("draft", 1.0)

    def half(obs):
        return np.full(len(obs), 0.5)

    rows = cd.one_step_deviations(half, params)
    assert max(r["gain"] for r in rows) > 1.0


class _SlopeCritic:
    """A stand-in agent: full throttle, and a "critic" whose every level is slope·a (records τ)."""

    def __init__(self, slope: float, alpha: float):
        self.slope = slope
        self.config = type("Config", (), {"alpha": alpha, "gamma": GAMMA})()
        self.taus = []

    def act(self, obs):
        return full_throttle(obs)[:, None]

    def action_quantiles(self, obs, act, taus):
        self.taus.append(np.asarray(taus))
        return np.repeat(self.slope * np.asarray(act, dtype=float).reshape(-1, 1), len(taus), 1)


def test_critic_deviations_set_the_critic_beside_the_exact_one_step_deviations():
    params = cg.case_params("draft", 0.2)
    actions = (-1.0, 0.0, 1.0)
    agent = _SlopeCritic(slope=-100.0, alpha=0.1)
    rows = cd.critic_deviations(agent, params, actions=actions, n_levels=4)
    exact = cd.one_step_deviations(full_throttle, params, alpha=0.1, gamma=GAMMA, actions=actions)
    assert len(rows) == len(exact) == 20
    for row, ex in zip(rows, exact, strict=True):
        # the exact side is the one of one_step_deviations for the same policy
        assert row["cvar"] == pytest.approx(ex["cvar"]) and row["gain"] == pytest.approx(ex["gain"])
        assert row["best_action"] == ex["best_action"]
        # the critic side: own action 1 is worth −100, braking (a = −1) +100, a gain of 200
        assert row["action"] == 1.0 and row["critic_cvar"] == pytest.approx(-100.0)
        assert row["critic_best_action"] == -1.0 and row["critic_gain"] == pytest.approx(200.0)
    # the critic was read on midpoints of [0, α]
    np.testing.assert_allclose(agent.taus[0], 0.1 * (np.arange(4) + 0.5) / 4)
    summary = cd.deviation_summary(rows)
    assert summary["states"] == 20 and summary["mean_error"] == pytest.approx(
        np.mean([-100.0 - r["cvar"] for r in rows])
    )
    # along full throttle no deviation pays (see above), so every gain the critic shows is false
    assert summary["improvable"] == 0 and summary["seen"] == 0 and summary["false"] == 20


def test_critic_deviations_stop_after_max_states_and_reject_bad_input():
    params = cg.case_params("draft", 1.0)
    agent = _SlopeCritic(slope=1.0, alpha=1.0)
    assert len(cd.critic_deviations(agent, params, actions=(0.0,), max_states=3)) == 3
    with pytest.raises(ValueError, match="distributional"):
        cd.critic_deviations(object(), params)
    with pytest.raises(ValueError, match="alpha"):
        cd.critic_deviations(agent, params, alpha=0.0)
    with pytest.raises(ValueError, match="positive"):
        cd.critic_deviations(agent, params, max_states=0)
    with pytest.raises(ValueError, match="at least one row"):
        cd.deviation_summary([])


def test_deviation_summary_counts_seen_missed_and_false_gains():
    rows = [
        {"cvar": 10.0, "critic_cvar": 12.0, "gain": 5.0, "critic_gain": 3.0},  # seen
        {"cvar": 10.0, "critic_cvar": 4.0, "gain": 5.0, "critic_gain": 0.0},  # missed
        {"cvar": 10.0, "critic_cvar": 10.0, "gain": 0.0, "critic_gain": 2.0},  # false
        {"cvar": 10.0, "critic_cvar": 10.0, "gain": 0.5, "critic_gain": 0.5},  # neither
    ]
    s = cd.deviation_summary(rows, threshold=1.0)
    assert s == {
        "states": 4, "mean_abs_error": 2.0, "mean_error": -1.0,
        "improvable": 2, "seen": 1, "false": 1,
    }  # fmt: skip


def test_summary_table_has_one_row_per_target():
    table = cc.summary_table(_records())
    lines = table.splitlines()
    assert lines[0] == "| case | exact optimum | thesis | this project | target met |"
    assert len(lines) == 2 + len(cc.TARGETS)
    row = next(line for line in lines if line.startswith("| draft, P = 0.2, CVaR (static)"))
    assert "μ 20, CVaR 20.0 (T 25, n 0)" in row and row.endswith(
        "yes: 4/5 seeds, speeds < 0.5 steps/episode, CVaR_0.1 ≥ 0 |"
    )
    thesis = next(line for line in lines if line.startswith("| draft, P = 0.2, CVaR |"))
    assert "μ 0, CVaR 0" in thesis and thesis.endswith("| reported as measured |")
    assert "not run" in next(line for line in lines if line.startswith("| final, P = 0.2, Mean"))


def test_runs_are_labelled_by_objective_and_recipe():
    from thesis_rl.runs import canonical_config

    def labels(configs):
        return {(crec.run_objective(c), crec.run_recipe(c)) for c in map(canonical_config, configs)}

    assert labels(cg.car_grid("smoke")) == {("thesis", "thesis")}
    assert labels(cg.static_grid("smoke")) == {("static", "thesis")}
    assert labels(cg.nested_grid("smoke")) == {("nested", "thesis")}
    assert labels(cg.cruise_grid("smoke")) == {("thesis", "cruise")}
    other = [dataclasses.replace(c, ou_sigma_min=0.1) for c in cg.car_grid("smoke")[:1]]
    assert labels(other) == {("thesis", "variant")}
    assert all(c.select_metric for c in cg.car_grid("smoke"))
    assert not any(c.select_metric for c in cg.car_grid("smoke", selection=False))


# --- the diagnosis's exact tables ----------------------------------------------------------------


def test_the_three_readings_of_cvar_on_full_throttle_and_the_safe_plan():
    params = cg.case_params("draft", 0.2)
    rows = {r["plan"]: r for r in cd.objective_readings(params, GAMMA)}
    assert rows["full throttle"]["static"] == pytest.approx(-18.0219, abs=1e-4)
    assert rows["the cruise"]["static"] == pytest.approx(20.0)
    g = GAMMA ** np.arange(25)
    assert rows["the cruise"]["iterated"] == pytest.approx(-10 * g.sum() + 270 * g[24])
    g = GAMMA ** np.arange(20)  # every fine of full throttle counted in full
    assert rows["full throttle"]["iterated"] == pytest.approx(
        -10 * g.sum() + 270 * g[19] - 20 * g[10:].sum()
    )
    assert all(abs(r["state_gain"]) <= 1e-9 for r in rows.values())  # both are resting points
    table = cd.objective_readings_table(list(rows.values()), GAMMA)
    assert "| full throttle | -18.0 |" in table and "iterated CVaR_0.1 (γ = 0.99)" in table
    with pytest.raises(ValueError, match="α ≤ P"):
        cd.objective_readings(cg.case_params("draft", 0.05), GAMMA)


def test_shortfall_margins_are_the_expected_shortfalls_of_the_two_laws():
    params = cg.case_params("draft", 0.2)
    values, probs, _ = cd.discounted_return_distribution(full_throttle, params, GAMMA)
    safe_value = cd.discounted_return_distribution(safe_policy(params), params, GAMMA)[0][0]
    rows = cd.shortfall_margins(params, GAMMA, (-1000.0, safe_value, 100.0))
    assert rows[0]["throttle"] == rows[0]["safe"] == rows[0]["margin"] == 0.0
    assert rows[1]["safe"] == pytest.approx(0.0, abs=1e-12)
    assert rows[1]["throttle"] == pytest.approx(float(np.maximum(safe_value - values, 0) @ probs))
    assert rows[2]["safe"] == pytest.approx(100.0 - safe_value)
    assert rows[2]["margin"] < 0  # far above the safe plan's value, full throttle is better
    assert cd.shortfall_table(rows).count("\n") == 4


def test_plan_landscape_is_the_binomial_return_of_the_fewest_speeding_plan():
    params = cg.case_params("draft", 0.2)
    rows = {r["T"]: r for r in cd.plan_landscape(params, levels=(0.1, 1.0))}
    assert (rows[20]["n"], rows[25]["n"]) == (10, 0)
    assert rows[20]["cvar"][0.1] == pytest.approx(-18.0219, abs=1e-4)
    assert rows[25]["cvar"][0.1] == pytest.approx(20.0)
    for t, r in rows.items():  # mean = R_F − 10 T + R_v P n, and CVaR_1 is the mean
        assert r["mean"] == pytest.approx(270 - 10 * t - 20 * 0.2 * r["n"])
        assert r["cvar"][1.0] == pytest.approx(r["mean"])
    assert max(rows) == 27
    assert cd.landscape_table(list(rows.values())).splitlines()[0] == (
        "| arrival T | fewest speeding transitions n | mean | CVaR_0.1 | CVaR_1 |"
    )


def test_discount_effect_and_cruise_rules_at_the_limit():
    params = cg.case_params("draft", 0.2)
    (plain,) = cd.discount_effect(params, gammas=(1.0,))
    assert plain["throttle"] == pytest.approx(-18.0219, abs=1e-4) and plain["safe"] == 20.0
    rows = cd.cruise_resting_points(cg.case_params("draft", 1.0), speeds=(0.5, 1.0))
    assert [r["T"] for r in rows] == [
        trajectory(safe_policy(dataclasses.replace(params, speed_limit=s)), params)["T"]
        for s in (0.5, 1.0)
    ]
    assert rows[1]["T"] == 25 and rows[0]["T"] > 25
    assert "| 1 | 25 |" in cd.cruise_resting_table(rows)
    rest = cd.resting_points({"full throttle": (full_throttle, params)})
    assert rest[0]["states"] == 20 and rest[0]["gain"] <= 1e-9
    assert rest[0]["x"] == pytest.approx(0.5) and rest[0]["action"] == 1.0
    assert "| full throttle | 20 |" in cd.resting_points_table(rest)


# --- the chapter's figures and run tables from (fake) runs ---------------------------------------


def _fake_groups(tmp_path):
    """Two seeds of each agent at P = 0.2 with full throttle "agents" and a few metric rows."""
    params = car_params("draft", penalty_prob=0.2)
    final = {**_final(30.0, -18.0, 10.0, 20.0), "T": 20, "reached": True, "n_speeding": 10}
    runs = [
        _fake_run(tmp_path, alpha=a, seed=s, final=final, final_eval_episodes=50,
                  rows=[{"step": 100 * i, "episode": 5 * i, "eval_mean": float(i),
                         "critic_cvar": -float(i)} for i in range(1, 4)])
        for a in (1.0, 0.1) for s in (0, 1)
    ]  # fmt: skip
    agents = {r.path.name: _PerfectCritic(params) for r in runs}
    return runs, crec.group_runs(runs), agents


def test_chapter_figures_are_built_from_runs_and_agents(tmp_path):
    runs, groups, agents = _fake_groups(tmp_path)
    fig = cp.case_trajectory_figure(groups, agents, "draft", 0.2)
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert (
        "mean-optimal (full throttle)" in labels and "CVaR-optimal (accelerate, cruise)" in labels
    )
    assert "Mean (2 seeds)" in labels
    fig = cp.risk_training_figure(groups, "critic_cvar", 300, 100)
    labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert labels[0].startswith("exact, full throttle: ") and labels[2] == "Mean (2 seeds)"
    with pytest.raises(ValueError, match="metric"):
        cp.risk_training_figure(groups, "eval_var", 300, 100)
    fig = cp.case_histogram_figure(groups, agents, "draft", 0.2)
    assert fig.axes[0].get_title() == "P = 0.2: final policies, 2 seeds × 50 episodes"
    results = crec.results_from_runs(runs, "quick")
    fig = cp.frontier_figure(results, "draft", static_optimum=20.0, title="draft")
    labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert "static optimum over all policies" in labels and "thesis: CVaR" in labels


def test_run_tables_of_the_diagnosis(tmp_path):
    runs, groups, agents = _fake_groups(tmp_path)
    table = cd.objective_runs_table({"static": runs[:1]})
    assert table.splitlines()[2] == "| static | draft | 0 | 20 | 10.00 | 30.0 | -18.0 | – |"
    where = cd.where_table(runs[:1], agents).splitlines()
    assert where[2] == "| Mean | 0 | 20 transitions | at the goal | 15 |"
    assert cd.final_thresholds(runs) == []
