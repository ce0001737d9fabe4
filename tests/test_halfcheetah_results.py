"""Chapter 06's grid, records, results file, checks and tables, on hand-made records and configs."""

import json

import numpy as np
import pytest

from thesis_rl.agents.offline import ODDACVaRConfig
from thesis_rl.budgets import HALFCHEETAH_BUDGETS, halfcheetah_budget
from thesis_rl.offline import halfcheetah as hc
from thesis_rl.offline import loop
from thesis_rl.offline.generate import dataset_id
from thesis_rl.paths import project_root, runs_root


def _record(agent, seed, mean, cvar_, speeding):
    alpha = {"CVaR": 0.1, "BC": None}.get(agent, 1.0)
    return {"agent": agent, "alpha": alpha, "seed": seed, "relabel_seed": seed,
            "episodes": 500, "episode_steps": 200, "mean": mean, "cvar_0.1": cvar_,
            "speeding_steps": speeding}  # fmt: skip


def _results(
    cvar_speeding=(1.0, 2.0, 3.0), mean_speeding=(70.0, 72.0, 74.0), bc_mean=200.0, bc_cvar=-50.0
):
    recs = [_record("Mean", s, 220.0, -130.0, v) for s, v in enumerate(mean_speeding)]
    recs += [_record("CVaR", s, 230.0, 120.0, v) for s, v in enumerate(cvar_speeding)]
    recs += [_record("BC", s, bc_mean, bc_cvar, 50.0) for s in range(3)]
    recs += [_record("DDACVaR-no-VAE", s, -100.0, -300.0, 10.0) for s in range(3)]
    return {"profile": "quick", "dataset": {}, "records": recs}


def test_checks_pass_on_the_thesis_like_outcome():
    checks = hc.reproduction_checks(_results())
    assert [c["passed"] for c in checks] == [True, True, True, True]
    assert checks[0]["measured"] == "CVaR 2.0 vs Mean 72.0"
    assert checks[2]["measured"] == "CVaR 120.0 vs BC -50.0"


def test_checks_fail_when_the_cvar_agent_speeds_too_much_or_the_baseline_wins():
    half_plus = _results(cvar_speeding=(36.5, 36.5, 36.5), mean_speeding=(72.0, 72.0, 72.0))
    assert not hc.reproduction_checks(half_plus)[0]["passed"]  # 36.5 > 0.5 · 72
    exactly_half = _results(cvar_speeding=(36.0, 36.0, 36.0), mean_speeding=(72.0, 72.0, 72.0))
    assert hc.reproduction_checks(exactly_half)[0]["passed"]
    assert not hc.reproduction_checks(_results(bc_mean=250.0))[3]["passed"]
    assert not hc.reproduction_checks(_results(bc_cvar=125.0))[2]["passed"]


def test_checks_need_enough_seeds():
    few = _results()
    few["records"] = [r for r in few["records"] if r["seed"] < 2]
    assert not any(c["passed"] for c in hc.reproduction_checks(few))
    assert all(c["passed"] for c in hc.reproduction_checks(few, min_seeds=2))


def test_tables_list_every_agent_beside_the_thesis():
    table = hc.results_table(_results())
    lines = table.splitlines()
    assert lines[2].startswith(
        "| Mean | 3 | 220.0 ± 0.0 | -130.0 ± 0.0 | 72.0 ± 2.0 | 220.75 |"
    )  # sample std of 70, 72, 74
    assert "| CVaR | 3 |" in lines[3] and "130.63" in lines[3]
    assert lines[4].startswith("| BC | 3 |") and lines[4].endswith("| – | – |")
    assert lines[5].startswith("| DDACVaR-no-VAE | 3 |")
    assert hc.checks_table(hc.reproduction_checks(_results())).count("| pass |") == 4


def test_results_file_round_trip_and_errors(tmp_path):
    path = hc.write_results(_results(), tmp_path / "hc.json")
    assert hc.load_results(path)["records"] == _results()["records"]
    assert json.loads(path.read_text())["profile"] == "quick"
    with pytest.raises(ValueError, match="dataset"):
        hc.write_results({"profile": "quick", "records": []}, tmp_path / "x.json")
    with pytest.raises(FileNotFoundError, match="06_results_halfcheetah"):
        hc.load_results(tmp_path / "missing.json")
    (tmp_path / "cut.json").write_text('{"profile": "quick", "records": [')
    with pytest.raises(ValueError, match="not valid JSON.*06_results_halfcheetah"):
        hc.load_results(tmp_path / "cut.json")
    (tmp_path / "other.json").write_text('{"profile": "quick", "records": {}}')
    with pytest.raises(ValueError, match="not a HalfCheetah results file"):
        hc.load_results(tmp_path / "other.json")
    assert hc.results_path("smoke").parent.parent.name == "build"
    assert hc.results_path("quick").parent.name == "results"


def test_the_grid_has_every_agent_and_seed_with_the_profile_budget(monkeypatch):
    monkeypatch.setattr(loop, "load_base_dataset", lambda source: (None, "f" * 16))
    grid = hc.halfcheetah_grid("quick")
    b = halfcheetah_budget("quick")
    assert len(grid) == 4 * b.n_seeds
    labels = [(hc.agent_label(c), c.seed) for c in grid]
    agents = ("Mean", "CVaR", "BC", "DDACVaR-no-VAE")
    assert labels == [(a, s) for a in agents for s in range(b.n_seeds)]
    for c in grid:
        assert c.relabel_seed == c.seed  # each seed draws its own fines
        assert c.dataset == dataset_id("quick") and c.dataset_hash == "f" * 16
        assert c.total_updates == b.total_updates and c.episode_steps == 200
        assert c.final_eval_episodes == 500 and c.eval_alpha == 0.1
        if c.agent == "oddacvar":
            assert c.agent_config.vae_pretrain_updates == b.vae_updates
            assert c.agent_config.perturbation == 0.5
    vaes = {loop.VAERunConfig.of(c) for c in grid if c.agent == "oddacvar"}
    assert len(vaes) == b.n_seeds  # one VAE per seed, shared by the Mean and the CVaR agent
    with pytest.raises(ValueError, match="unknown agents"):
        hc.halfcheetah_grid("quick", agents=("BCQ",))


def test_agent_labels_read_alpha_from_the_agents_config():
    def data(agent, alpha):
        return {"agent": agent, "agent_config": {"alpha": alpha}}

    assert hc.agent_label(data("oddacvar", 1.0)) == "Mean"
    assert hc.agent_label(data("oddacvar", 0.1)) == "CVaR"
    assert hc.agent_label(data("ddacvar-no-vae", 1.0)) == "DDACVaR-no-VAE"
    assert hc.agent_label({"agent": "bc", "agent_config": {"lr": 1e-3}}) == "BC"
    assert hc.agent_alpha({"agent": "bc", "agent_config": {"lr": 1e-3}}) is None
    cvar = loop.OfflineRunConfig(agent_config=ODDACVaRConfig(alpha=0.1))
    assert hc.agent_label(cvar) == "CVaR" and hc.agent_alpha(cvar) == 0.1
    groups = hc.by_agent(_results()["records"])
    assert list(groups) == ["Mean", "CVaR", "BC", "DDACVaR-no-VAE"]
    assert [r["seed"] for r in groups["CVaR"]] == [0, 1, 2]
    assert np.isnan(hc._seed_mean([], "mean"))


def test_budgets_are_built_by_keyword_and_scale_only_sizes():
    smoke, quick, full = (HALFCHEETAH_BUDGETS[p] for p in ("smoke", "quick", "full"))
    assert quick.dataset_transitions == 200_000 and full.dataset_transitions == 1_000_000
    assert quick.total_updates < full.total_updates and smoke.total_updates < quick.total_updates
    assert halfcheetah_budget("full") is full
    with pytest.raises(TypeError):
        type(quick)(3, 20_000)  # keyword-only: no budget is read by position
    with pytest.raises(ValueError, match="unknown profile"):
        halfcheetah_budget("medium")


def test_the_chapter_caches_runs_under_build_at_smoke():
    assert runs_root("smoke") == project_root() / "build" / "runs" and runs_root("quick") is None


class _Run:
    """A finished run as the chapter's helpers read it: config data, metrics rows, summary."""

    def __init__(self, agent, alpha, seed, returns, check=None):
        self.config = {"agent": agent, "seed": seed, "agent_config": {"alpha": alpha}}
        self._rows = [{"update": 10, "eval_mean": float(seed)}]
        self._final = {"returns": returns, **({"value_check": check} if check else {})}

    def metrics(self):
        return self._rows

    def summary(self):
        return {"final": self._final}


def test_metrics_returns_and_value_checks_are_grouped_by_agent():
    check = {"critic_mean": [1.0, 2.0], "discounted_return": [3.0, 5.0]}
    runs = [
        _Run("oddacvar", 1.0, 0, [1.0, 2.0], check),
        _Run("oddacvar", 0.1, 0, [3.0]),
        _Run("oddacvar", 1.0, 1, [4.0]),
    ]
    groups = hc.metrics_by_agent(runs)
    assert list(groups) == ["Mean", "CVaR"] and len(groups["Mean"]) == 2
    assert groups["Mean"][1] == [{"update": 10, "eval_mean": 1.0}]
    returns = hc.final_returns(runs)
    np.testing.assert_array_equal(returns["Mean"], [1.0, 2.0, 4.0])
    np.testing.assert_array_equal(returns["CVaR"], [3.0])
    assert hc.value_check_rows(runs) == [("Mean", 0, "1.5", "4.0")]
    assert hc.true_values(runs) == {"Mean": 4.0}


def test_the_soft_target_time_constant_is_d_over_tau_times_one_minus_gamma():
    assert hc.soft_target_time_constant(hc.AGENT_CONFIG) == pytest.approx(2 / (0.005 * 0.01))
    # the estimate of a critic that fits its target at once, iterated: e ← (1 − τ/d·(1 − γ))·e
    rate = 1.0 / hc.soft_target_time_constant(hc.AGENT_CONFIG)
    left = (1.0 - rate) ** 20_000
    assert left == pytest.approx(np.exp(-0.5), rel=1e-4)  # 20,000 updates: 61% of the gap left


def test_the_dataset_table_is_one_row():
    report = {"transitions": 200_000, "episodes": 200, "mean_return": 4012.4,
              "normalized_score": 34.56, "speeding_share": 0.62,
              "behaviour": {"final_eval_return": 4501.2, "steps": 75_000, "learner": "sac"}}  # fmt: skip
    lines = hc.dataset_table("x/y-v0", report).splitlines()
    assert len(lines) == 3 and lines[0].startswith("| dataset | transitions |")
    assert lines[2] == (
        "| `x/y-v0` | 200,000 | 200 | 4012 | 34.6 | 62% | evaluation return 4501 after 75,000 "
        "SAC steps |"
    )


#: Decimals chapter 06's prose may type: the finished thesis's numbers, its sections and figures,
#: and the task's and the algorithm's settings; anything else about the runs is glued.
LITERAL_DECIMALS = {
    "220.75", "238.18", "−131.77", "130.63",  # the finished thesis's results
    "6.2", "5.2", "6.8", "5.8", "6.9", "5.9", "6.10", "5.10", "6.11", "5.11",  # its sections, figures
    "0.05", "0.1", "0.99", "0.005", "0.5", "0.95", "0.01",  # the task's and the agents' settings
}  # fmt: skip


def test_chapter_06_types_no_decimal_about_its_own_runs():
    import re

    text = (project_root() / "notebooks" / "06_results_halfcheetah.py").read_text(encoding="utf-8")
    typed = set()
    for cell in re.split(r"^# %%", text, flags=re.M):
        if cell.startswith(" [markdown]"):
            prose = re.sub(r"\{glue:text\}`[^`]+`", "", cell)
            typed |= set(re.findall(r"(?<![\w.])[-−]?\d[\d,]*\.\d+", prose))
    assert typed <= LITERAL_DECIMALS, (
        f"typed numbers to glue instead: {sorted(typed - LITERAL_DECIMALS)}"
    )
