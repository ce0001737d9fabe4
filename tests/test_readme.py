"""The README: a page, its results table generated from results/*.json, and rows that say what the
seeds did instead of a mean ± std over seeds that disagree."""

from __future__ import annotations

import shutil

import pytest

from thesis_rl.app import batch, report
from thesis_rl.app.cli import main
from thesis_rl.claims import Claim
from thesis_rl.paths import project_root
from thesis_rl.stats import Improvement, aggregate, mean_std_text

ROOT = project_root()
README = ROOT / "README.md"


def test_readme_results_table_is_generated_from_the_results_files():
    assert (
        report.generated_part(README.read_text(encoding="utf-8")) == report.committed_section()
    ), (
        "README.md's results table differs from results/car.json and results/halfcheetah.json: "
        "run `thesis-rl readme` and commit the README"
    )


def test_readme_claims_are_generated_from_the_claims_file():
    text = README.read_text(encoding="utf-8")
    part = report.generated_part(text, report.CLAIMS_START, report.CLAIMS_END)
    assert part == report.claims_section(), (
        "README.md's What holds / What is open differs from results/claims.json: "
        "run `thesis-rl readme` and commit the README"
    )
    assert "**What holds" in text and "is open" in text


def test_readme_is_a_page_and_names_every_chapter():
    text = README.read_text(encoding="utf-8")
    assert len(text.splitlines()) <= 200
    for chapter in sorted((ROOT / "notebooks").glob("[0-9][0-9]_*.py")):
        assert f"| `{chapter.stem}` |" in text, f"the chapters table lacks {chapter.stem}"
    assert "sample standard deviation over seeds (ddof = 1)" in text


def _car(seed, mean, cvar=None, T=21, n=11, reached=1.0):
    return {"seed": seed, "mean": mean, "cvar_0.1": mean if cvar is None else cvar,
            "transitions": T, "speeding_steps": n, "reached": reached}  # fmt: skip


def test_a_seed_that_never_arrives_is_its_own_group():
    recs = [_car(s, 60.0) for s in range(4)] + [_car(4, -4000.0, T=400, n=0, reached=0.0)]
    assert report.car_seeds_text(recs) == (
        "4/5 arrive in T 21, speeding 11 steps: return 60.0 ± 0.0; 1/5 never arrives: return -4000.0"
    )


def test_seeds_that_speed_and_seeds_that_do_not_are_told_apart():
    recs = [
        _car(0, -160.0, T=21, n=11),
        _car(1, -190.0, T=44, n=1),
        _car(2, 10.0, T=26, n=0),
        _car(3, -220.0, T=49, n=0),
        _car(4, 30.0, cvar=-18.0, T=20, n=10),
    ]
    # the group that speeds has random returns at this P (seed 4), so it shows mean and CVaR;
    # the sample std of -160, -190, 30 is sqrt(28466.7 / 2) = 119.3, of -160, -190, -18 is 91.9
    assert report.car_seeds_text(recs) == (
        "3/5 arrive in T 20–44, speeding 1–11 steps: μ -106.7 ± 119.3, CVaR -122.7 ± 91.9; "
        "2/5 arrive in T 26–49 without speeding: return -105.0 ± 162.6"
    )


def test_a_group_of_one_shows_no_spread_and_no_records_say_not_run():
    text = report.car_seeds_text([_car(0, 16.4, cvar=-31.4), _car(1, -4000.0, reached=0.0, n=0)])
    assert text == (
        "1/2 arrives in T 21, speeding 11 steps: μ 16.4, CVaR -31.4; "
        "1/2 never arrives: return -4000.0"
    )
    assert "±" not in text
    assert report.car_seeds_text([]) == "not run"
    assert report.car_outcome(_car(0, 0.0, reached=0.5)) == "arrive sometimes"


def test_no_committed_row_averages_seeds_with_different_outcomes():
    car = report.load_car_results(report.car_results_path(report.README_PROFILE))
    rows = report.car_rows(car)
    mixed = 0
    for target, row in zip(report.TARGETS, rows, strict=True):
        recs = report.select(car["records"], preset=target.preset, P=target.P,
                             agent=target.agent, objective=target.objective,
                             selection=target.selection, recipe=target.recipe)  # fmt: skip
        outcomes = {(r["reached"] >= 1.0, r["speeding_steps"] >= 0.5) for r in recs}
        if len(outcomes) > 1:
            mixed += 1
            pooled = mean_std_text([r["mean"] for r in recs])
            assert pooled not in row, f"{row} shows the mean over seeds that did different things"
        if any(r["reached"] == 0.0 for r in recs):
            assert "never arrive" in row, row
    assert mixed > 0  # the committed results do hold such cases (a seed that never arrives)


def test_rows_have_the_five_columns_and_the_chapters_verdicts():
    car = report.load_car_results(report.car_results_path(report.README_PROFILE))
    checks = report.reproduction_checks(car, preset=None)
    for row, check in zip(report.car_rows(car), checks, strict=True):
        assert row.startswith(f"| {check['case']} |") and row.count(" | ") == 4
        if check["passed"] is None:
            assert row.endswith("| reported as measured |")
        else:
            verdict = "yes" if check["passed"] else "no"
            assert f"| {verdict} ({check['passing']}/{check['n']} seeds): " in row


TEMPLATE = (
    f"# title\n\nbefore\n\n{report.START}\nold table\n{report.END}\n\n"
    f"{report.CLAIMS_START}\nold claims\n{report.CLAIMS_END}\n\nafter\n"
)


def test_update_replaces_only_the_part_between_the_markers(tmp_path):
    path = tmp_path / "README.md"
    path.write_text(TEMPLATE, encoding="utf-8")
    assert report.update_readme(path, section="| new |")
    assert path.read_text(encoding="utf-8") == TEMPLATE.replace("old table", "| new |")
    assert not report.update_readme(path, section="| new |")  # already current
    assert report.readme_is_current(path, section="| new |")
    assert not report.readme_is_current(path, section="| newer |")


@pytest.mark.parametrize(
    "text",
    [
        "no markers at all\n",
        TEMPLATE + report.START + "\n",
        TEMPLATE.replace(f"{report.START}\n", report.START),
    ],
    ids=["missing", "twice", "not on its own line"],
)
def test_bad_markers_are_refused(tmp_path, text):
    path = tmp_path / "README.md"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ValueError, match="marker"):
        report.update_readme(path, section="x")
    assert path.read_text(encoding="utf-8") == text


def test_cli_checks_and_rewrites_the_table(tmp_path, monkeypatch, capsys):
    shutil.copytree(ROOT / "results", tmp_path / "results")
    (tmp_path / "README.md").write_text(TEMPLATE, encoding="utf-8")
    monkeypatch.setenv("THESIS_RL_ROOT", str(tmp_path))
    assert main(["readme", "--check"]) == 1
    assert "differs from results" in capsys.readouterr().err
    assert main(["readme"]) == 0
    assert main(["readme", "--check"]) == 0
    text = (tmp_path / "README.md").read_text(encoding="utf-8")
    assert text.startswith("# title\n\nbefore\n") and text.endswith("\nafter\n")
    assert report.generated_part(text) == report.committed_section()
    claims = report.generated_part(text, report.CLAIMS_START, report.CLAIMS_END)
    assert claims == report.claims_section()
    (tmp_path / "results" / "car.json").unlink()
    assert main(["readme"]) == 2
    assert "no Car results" in capsys.readouterr().err


def test_the_figure_index_lists_every_figure():
    index = (ROOT / "figures" / "INDEX.md").read_text(encoding="utf-8")
    for spec in batch.FIGURES:
        assert f"[`{spec.slug}`]({spec.slug}.png)" in index, f"figures/INDEX.md lacks {spec.slug}"
    assert "(figures/INDEX.md)" in README.read_text(encoding="utf-8")


def test_update_replaces_the_claims_part_alone_when_only_it_is_given(tmp_path):
    path = tmp_path / "README.md"
    path.write_text(TEMPLATE, encoding="utf-8")
    assert report.update_readme(path, claims="new claims")
    assert path.read_text(encoding="utf-8") == TEMPLATE.replace("old claims", "new claims")
    assert report.readme_is_current(path, claims="new claims")
    assert not report.readme_is_current(path, section="| new |", claims="new claims")


# --------------------------------------------------------------------------------------------------
# Uncertainty: intervals and IQM beside each aggregate, P(X > Y) beside each comparison
# --------------------------------------------------------------------------------------------------


def test_a_one_outcome_case_shows_its_interval_and_iqm_beside_its_spread():
    recs = [_car(s, 19.0 + s, cvar=-29.0 + s) for s in range(5)]
    agg, cagg = aggregate([19.0 + s for s in range(5)]), aggregate([-29.0 + s for s in range(5)])
    assert report.car_seeds_text(recs, intervals=True) == (
        f"5/5 arrive in T 21, speeding 11 steps: μ 21.0 ± 1.6 [{agg.mean_ci[0]:.1f}, "
        f"{agg.mean_ci[1]:.1f}] IQM {agg.iqm:.1f}, CVaR -27.0 ± 1.6 [{cagg.mean_ci[0]:.1f}, "
        f"{cagg.mean_ci[1]:.1f}] IQM {cagg.iqm:.1f}"
    )
    # the IQM of five seeds drops the lowest and the highest: mean of 20, 21, 22 (rliable's
    # trimmed mean at 25%, which trims one seed of five at each end)
    assert agg.iqm == pytest.approx(21.0)


def test_committed_car_rows_carry_the_aggregate_over_every_seed():
    car = report.load_car_results(report.car_results_path(report.README_PROFILE))
    for target, row in zip(report.TARGETS, report.car_rows(car), strict=True):
        recs = report.select(car["records"], preset=target.preset, P=target.P,
                             agent=target.agent, objective=target.objective,
                             selection=target.selection, recipe=target.recipe)  # fmt: skip
        assert report.interval_text([r["mean"] for r in recs]) in row, row
        if len({report.car_outcome(r) for r in recs}) > 1:
            assert f"; all {len(recs)}: " in row, row


@pytest.mark.parametrize(
    ("passed", "ci", "seeds", "verdict"),
    [
        (True, (0.6, 1.0), 3, True),
        (True, (0.0, 1.0), 3, None),  # the interval contains 0.5: not resolved
        (False, (0.0, 0.4), 3, False),
        (False, (0.6, 1.0), 3, False),  # the means disagree with the pairs
        (True, (0.6, 1.0), 2, None),  # too few seeds
    ],
)
def test_a_comparison_is_yes_only_where_means_and_interval_agree(passed, ci, seeds, verdict):
    imp = Improvement(0.5 * (ci[0] + ci[1]), ci, seeds)
    assert report.comparison_verdict(passed, imp, seeds) is verdict
    assert report.comparison_verdict(passed, None, seeds) is None


def test_committed_halfcheetah_comparisons_state_their_probability_and_verdict():
    hc = report.load_halfcheetah_results(report.halfcheetah_results_path(report.README_PROFILE))
    rows = report.halfcheetah_rows(hc)
    comparisons = report.halfcheetah_comparisons(hc)
    assert len(comparisons) == len(report.HALFCHEETAH_COMPARISONS)
    for c in comparisons:
        imp = c["improvement"]
        (row,) = [r for r in rows if r.startswith(f"| HalfCheetah, {c['agent']} |")]
        want = f"{c['label']} = {imp.p:.2f} [{imp.ci[0]:.2f}, {imp.ci[1]:.2f}]): "
        assert want + report.MET_WORDS[c["verdict"]] in row, row
        if imp.ci[0] <= 0.5 <= imp.ci[1]:
            assert c["verdict"] is None
    # the Mean agent's mean is above behaviour cloning's, but not seed by seed: not resolved
    mean_vs_bc = comparisons[-1]
    assert mean_vs_bc["check"]["passed"] and mean_vs_bc["verdict"] is None
    (mean_row,) = [r for r in rows if r.startswith("| HalfCheetah, Mean |")]
    assert mean_row.endswith(": not resolved at this profile |") and ": yes" not in mean_row


# --------------------------------------------------------------------------------------------------
# What holds and what is open, from the claims
# --------------------------------------------------------------------------------------------------


def _claim(chapter, name, holds, **values):
    return Claim(chapter=chapter, name=name, sentence=f"the {name} claim", values=values,
                 holds=holds, profile="quick").to_json()  # fmt: skip


def test_claims_are_listed_by_verdict_one_line_per_chapter():
    claims = [
        _claim("06", "a", True, cvar=0.6, mean=25.4),
        _claim("06", "b", None, p=0.33),
        _claim("04", "c", False, seeds=5),
        _claim("06", "d", False),
    ]
    text = report.claims_section_from(claims, "quick")
    holds, open_ = text.split("**What is open.**")
    assert "the a claim (holds)" in holds and "25.4" not in text  # the values are in the file
    assert "the b claim" not in holds and "the c claim" not in holds
    lines = [line for line in open_.splitlines() if line.startswith("- ")]
    assert len(lines) == 2  # chapters 04 and 06
    assert lines[0].endswith("the c claim (does not hold).")
    assert "the b claim (is not resolved at this profile); the d claim (does not hold)." in lines[1]
    assert "4 claims, 1 hold, 2 do not, 1 are not resolved" in text


def test_without_claims_the_readme_says_none_are_recorded():
    text = report.claims_section_from([], "quick")
    assert "No claims are recorded at profile quick" in text
    assert "thesis-rl figures --profile quick" in text
    assert "holds" not in text.replace("What holds", "")
