"""The ``thesis-rl car`` command: overrides, the variant's runs, and the report."""

import json

import pytest

from thesis_rl.agents.ddacvar import DDACVaRConfig
from thesis_rl.agents.static import StaticCVaRConfig
from thesis_rl.app.cli import main
from thesis_rl.car import variants as cv
from thesis_rl.car.grid import CAR_AGENT_CONFIG, budget, car_grid
from thesis_rl.car.loop import CarRunConfig


def test_overrides_are_typed_by_the_fields_default():
    got = cv.parse_overrides(
        ["search_candidates=16", "kappa=1", "target=nested", "actor_hidden=64,32", "eta=None"],
        DDACVaRConfig,
    )
    assert got == {
        "search_candidates": 16,
        "kappa": 1.0,
        "target": "nested",
        "actor_hidden": (64, 32),
        "eta": None,
    }
    assert isinstance(got["kappa"], float)
    assert cv.parse_overrides(["random_start_prob=0.3"], CarRunConfig) == {"random_start_prob": 0.3}


@pytest.mark.parametrize(
    ("item", "message"),
    [
        ("kappa", "key=value"),
        ("kappa=abc", "expected float"),
        ("search_candidates=1.5", "expected int"),
        ("actor_hidden=a,b", "expected tuple"),
        ("alpha=0.5", "set by the grid"),
        ("distortion=wang", "set by the grid"),
        ("warmup_steps=10", "budget"),
        ("no_such=1", "has no field 'no_such'"),
    ],
)
def test_bad_overrides_name_what_is_wrong(item, message):
    with pytest.raises(ValueError, match=message):
        cv.parse_overrides([item], DDACVaRConfig)


def test_cases_and_seeds_parse_or_fail_clearly():
    assert cv.parse_case("final:0.2") == ("final", 0.2)
    assert cv.parse_seeds("2-4") == [2, 3, 4]
    assert cv.parse_seeds("0,5") == [0, 5]
    for bad in ("draft", "draft:1.5", "other:0.2", "draft:x"):
        with pytest.raises(ValueError, match="PRESET:P"):
            cv.parse_case(bad)
    for bad in ("", "a-b", "1,1", "-1"):
        with pytest.raises(ValueError, match="seeds"):
            cv.parse_seeds(bad)


def test_variant_is_the_chapters_grid_with_the_changes_applied():
    cases = [("draft", 1.0), ("draft", 0.2)]
    configs = cv.Variant(
        "quick", cases, ("CVaR",), (3, 1), {"search_candidates": 16}, {"ou_sigma_min": 0.1}, 22_000
    ).configs()
    assert [(c.penalty_prob, c.seed) for c in configs] == [(1.0, 3), (1.0, 1), (0.2, 3), (0.2, 1)]
    assert all(c.agent_config.alpha == 0.1 for c in configs)
    assert all(c.agent_config.search_candidates == 16 and c.ou_sigma_min == 0.1 for c in configs)
    assert all(c.total_steps == 22_000 for c in configs)
    # without changes a variant is exactly the chapter's run (so its cached run is reused)
    plain = cv.Variant("quick", (("draft", 0.2),)).configs()
    grid = [c for c in car_grid("quick") if (c.preset, c.penalty_prob) == ("draft", 0.2)]
    assert sorted(map(repr, plain)) == sorted(map(repr, grid))
    assert plain[0].agent_config == CAR_AGENT_CONFIG
    assert len(plain) == 2 * budget("quick").n_seeds


def test_variant_refuses_unknown_agents_empty_cases_and_short_runs():
    with pytest.raises(ValueError, match="agents"):
        cv.Variant("quick", (("draft", 0.2),), ("Median",)).configs()
    with pytest.raises(ValueError, match="case"):
        cv.Variant("quick", ()).configs()
    with pytest.raises(ValueError, match="warm-up"):
        cv.Variant("quick", (("draft", 0.2),), total_steps=100).configs()


def test_car_command_trains_reports_and_writes_the_results(tmp_path, capsys):
    out = tmp_path / "variant.json"
    argv = [
        "car", "--profile", "smoke", "--case", "draft:1", "--agent", "CVaR", "--seeds", "0",
        "--set", "search_candidates=4", "--workers", "1", "--runs", str(tmp_path / "runs"),
        "--out", str(out),
    ]  # fmt: skip
    assert main(argv) == 0
    printed = capsys.readouterr().out
    results = json.loads(out.read_text())
    assert results["profile"] == "smoke"
    assert results["variant"] == {
        "objective": "thesis",
        "agent": {"search_candidates": 4},
        "run": {},
        "total_steps": budget("smoke").total_steps,
    }
    final, best = results["records"]  # the final policy and the thesis's selected checkpoint
    assert (final["preset"], final["P"], final["agent"], final["seed"]) == ("draft", 1.0, "CVaR", 0)
    assert (final["selection"], best["selection"]) == ("final", "best")
    assert final["recipe"] == "variant" and final["objective"] == "thesis"
    assert "| draft, P = 1 | CVaR | thesis | final | 0 |" in printed
    assert "| draft, P = 1 | CVaR | thesis | best | 0 |" in printed
    assert "never speeds, return ≥ 10" in printed and "/1 seeds" in printed
    # a second call reuses the finished run and reports the same numbers
    assert main(argv) == 0
    assert json.loads(out.read_text())["records"] == results["records"]
    assert capsys.readouterr().out == printed


def test_car_command_rejects_bad_settings_before_training(tmp_path, capsys):
    runs = tmp_path / "runs"
    assert main(["car", "--set", "kappa=abc", "--runs", str(runs)]) == 2
    assert "kappa='abc'" in capsys.readouterr().err
    assert main(["car", "--workers", "0", "--runs", str(runs)]) == 2
    assert "--workers" in capsys.readouterr().err
    # compiled updates exist for the thesis's agent only: an option's update is refused
    assert main(["car", "--set", "search_candidates=16", "--compile", "--runs", str(runs)]) == 2
    assert "DDACVaR update only" in capsys.readouterr().err
    assert not runs.exists()


def test_car_command_trains_the_static_agent_and_lists_one_selection(tmp_path, capsys):
    argv = [
        "car", "--profile", "smoke", "--case", "draft:0.2", "--seeds", "0", "--objective",
        "static", "--selection", "final", "--workers", "1", "--runs", str(tmp_path / "runs"),
    ]  # fmt: skip
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "| draft, P = 0.2 | CVaR | static | final | 0 |" in printed
    assert "| best |" not in printed.split("\n\n")[0]  # only the final policies are listed
    assert "draft, P = 0.2, CVaR (static)" in printed  # scored against the static target
    configs = cv.Variant("smoke", (("draft", 0.2),), ("CVaR",), objective="static").configs()
    assert all(isinstance(c.agent_config, StaticCVaRConfig) for c in configs)
    with pytest.raises(ValueError, match="CVaR agent"):
        cv.Variant("smoke", (("draft", 0.2),), objective="static").configs()
    with pytest.raises(ValueError, match="objective"):
        cv.Variant("smoke", (("draft", 0.2),), ("CVaR",), objective="dynamic").configs()
