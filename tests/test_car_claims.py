"""The Car chapters' claims (chapters 04 and 07): built from the same checks and records as their
tables, with verdicts that follow the seeds' counts and the probability of improvement."""

import numpy as np
import pytest

from thesis_rl.car import checks as cc
from thesis_rl.car import claims as ccl


def _rec(prob, agent, seed, mean, cvar, speeding, transitions, **kw):
    rec = {
        "preset": "draft", "P": prob, "agent": agent, "seed": seed, "mean": mean,
        "cvar_0.1": cvar, "speeding_steps": speeding, "transitions": transitions, "reached": 1.0,
    }  # fmt: skip
    return {**rec, **kw}


def _results(cvar_speeding=(10, 10, 10, 10, 10), nested_safe=0):
    recs = []
    for s in range(5):
        recs.append(_rec(0.2, "Mean", s, 30.0, -18.0, 10.0, 20))
        sp = cvar_speeding[s]
        recs.append(_rec(0.2, "CVaR", s, 20.0 if sp == 0 else 30.0, 20.0 if sp == 0 else -18.0,
                         sp, 25 if sp == 0 else 20))  # fmt: skip
        # the selected checkpoints: seed 4 kept none
        if s < 4:
            recs.append(_rec(0.2, "CVaR", s, 20.0, 20.0, 0.0, 25, selection="best"))
        # the static agent at full throttle, the iterated target cautious in `nested_safe` seeds
        recs.append(_rec(0.2, "CVaR", s, 30.0, -18.0, 10.0, 20, objective="static"))
        safe = s < nested_safe
        recs.append(_rec(0.2, "CVaR", s, 20.0 if safe else -4000.0, 20.0 if safe else -4000.0,
                         0.0, 25 if safe else 400, objective="nested",
                         reached=1.0 if safe else 0.0))  # fmt: skip
        # P = 1, selected: the recipe's checkpoints speed, the cruise option's arrive unfined
        for agent in ("Mean", "CVaR"):
            recs.append(_rec(1.0, agent, s, -160.0, -160.0, 11.0, 21, selection="best"))
            recs.append(_rec(1.0, agent, s, 10.0 - s, 10.0 - s, 0.0, 26, selection="best",
                             recipe="cruise"))  # fmt: skip
    return {"profile": "quick", "records": recs}


def test_target_names_are_unique_claim_names():
    names = [cc.target_name(t) for t in cc.TARGETS]
    assert len(set(names)) == len(names)
    assert "target-draft-p02-cvar-static" in names
    assert "target-draft-p1-mean-cruise-selected" in names
    assert "target-final-p02-mean" in names


def test_target_claims_follow_the_checks():
    results = _results(cvar_speeding=(0, 0, 0, 0, 10))
    checks = cc.reproduction_checks(results, preset="draft")
    claims = {c.name: c for c in ccl.target_claims(checks, "04", "quick")}
    assert claims["target-draft-p02-mean"].holds is True
    # reported as measured in the tables, but a claim all the same: the thesis's cautious agent
    measured = claims["target-draft-p02-cvar"]
    assert measured.holds is True and measured.values == {"passing": 4, "seeds": 5, "need": 4}
    assert "cautious as the thesis reports" in measured.sentence
    assert claims["target-draft-p1-mean-selected"].holds is False
    assert claims["target-draft-p1-cvar-cruise-selected"].holds is False  # return 10 − s < 10
    assert claims["target-draft-p0-mean"].holds is None  # no records: not resolved
    assert claims["target-draft-p02-cvar-static"].holds is False


def test_count_claim_needs_four_of_five_and_no_records_is_unresolved():
    recs = [{"x": v} for v in (1, 1, 1, 1, 0)]
    claim = ccl.count_claim(recs, lambda r: r["x"] == 1, "04", "x", "x is one", "quick")
    assert claim.holds is True and claim.values["passing"] == 4
    strict = ccl.count_claim(recs, lambda r: r["x"] == 1, "04", "x", "x", "quick", min_fraction=1)
    assert strict.holds is False
    assert ccl.count_claim([], bool, "04", "x", "x", "quick").holds is None


def test_comparison_claim_reads_the_probability_of_improvement():
    up = ccl.comparison_claim([5, 6, 7, 8, 9], [0, 1, 2, 3, 4], "04", "a-above-b", "a > b", "quick")
    assert up.holds is True and up.values["p"] == pytest.approx(1.0)
    assert up.values["x-mean"] == pytest.approx(7.0) and up.values["y-iqm"] == pytest.approx(2.0)
    assert up.values["x-mean-lo"] <= 7.0 <= up.values["x-mean-hi"]
    down = ccl.comparison_claim([0, 1, 2, 3, 4], [5, 6, 7, 8, 9], "04", "a", "a > b", "quick")
    assert down.holds is False and down.values["p"] == pytest.approx(0.0)
    tie = ccl.comparison_claim([10.0] * 5, [10.0] * 5, "04", "a", "a > b", "quick")
    assert tie.holds is None and tie.values["p"] == pytest.approx(0.5)
    assert tie.verdict == "is not resolved at this profile"
    few = ccl.comparison_claim([5, 6, 7, 8], [0, 1, 2, 3], "04", "a", "a > b", "quick")
    assert few.holds is None and few.values["p"] == pytest.approx(1.0) and "fewer" in few.detail
    uneven = ccl.comparison_claim([5, 6, 7, 8, 9], [0, 1, 2, 3], "04", "a", "a > b", "quick")
    assert uneven.holds is None and uneven.values["p"] is None and uneven.seeds == 4
    assert uneven.values["x-mean"] == pytest.approx(7.0)


def test_car_claims_of_chapter_04():
    checks = cc.reproduction_checks(_results(), preset=None, targets=cc.THESIS_TARGETS)
    claims = {c.name: c for c in ccl.car_claims(_results(), checks, "quick")}
    assert all(c.chapter == "04" and c.profile == "quick" for c in claims.values())
    assert claims["risk-every-seed-arrives"].holds is True
    assert claims["cvar-not-risk-averse"].holds is True
    assert claims["cvar-speeds-less"].holds is None  # both agents speed 10 times in every seed
    assert claims["selection-cautious"].holds is True  # 4/4 selected checkpoints cruise
    assert claims["selection-cautious"].seeds == 4
    cautious = _results(cvar_speeding=(0, 0, 0, 0, 0))
    checks = cc.reproduction_checks(cautious, preset=None, targets=cc.THESIS_TARGETS)
    claims = {c.name: c for c in ccl.car_claims(cautious, checks, "quick")}
    assert claims["cvar-not-risk-averse"].holds is False
    assert claims["cvar-speeds-less"].holds is True
    assert claims["cvar-higher-tail"].holds is True
    table = ccl.claims_table(claims.values())
    assert table.count("\n") == len(claims) + 1 and "| does not hold |" in table


def test_diagnosis_claims_of_chapter_07():
    checks = cc.reproduction_checks(_results(), preset=None, targets=cc.PROJECT_TARGETS)
    claims = {
        c.name: c for c in ccl.diagnosis_claims(_results(), checks, [-100.0, -50.0], -10.0, "quick")
    }
    assert all(c.chapter == "07" for c in claims.values())
    assert claims["nested-cautious"].holds is False
    assert claims["no-objective-escapes"].holds is True
    assert claims["static-threshold-low"].holds is True
    assert claims["static-threshold-low"].values["highest"] == -50.0
    assert claims["cruise-no-fines"].holds is True
    assert claims["cruise-beats-recipe-mean"].holds is True
    assert claims["cruise-beats-recipe-cvar"].holds is True
    one = _results(nested_safe=1)
    claims = {c.name: c for c in ccl.diagnosis_claims(one, checks, [0.0], -10.0, "quick")}
    assert claims["no-objective-escapes"].holds is False  # one iterated-target seed cruises
    assert claims["static-threshold-low"].holds is False
    assert ccl.diagnosis_claims(one, checks, [], -10.0, "quick")[-4].holds is None


def _study(cliff_drop=2.0, certain_drop=15.0, small_drop=18.0, kappa1_drop=5.0):
    levels = (np.arange(100) + 0.5) / 100
    exact_q = np.where(levels < 0.2, 100.0, 150.0)  # (100,) exact 5-95% spread 50
    a = np.linspace(-1.0, 1.0, 41)

    def step(drop):  # (41,) 0 for a <= 0, -drop for a > 0
        return np.where(a > 1e-9, -drop, 0.0)

    return {
        "levels": levels,
        "exact_quantiles": exact_q,
        "evaluation": {
            "recipe": np.full(100, 60.0),
            "fast": np.linspace(130, 145, 100),
            "small kappa": exact_q - 1.0,
        },  # fmt: skip
        "actions": a,
        "cliff": {"fast": step(cliff_drop)},
        "exact_cliff": step(20.0),
        "cliff_certain": {"fast, P = 1": step(certain_drop)},
        "exact_cliff_certain": step(20.0),
        "immediate": {"κ 1": step(kappa1_drop), "κ 0.01": step(small_drop)},
        "exact_immediate": step(20.0),
        "cruise": {"P = 0.2": 5.0, "P = 0": 19.0},
        "exact_cruise": 20.0,
    }


def test_critic_study_claims_read_the_studies_against_the_exact_answers():
    claims = {c.name: c for c in ccl.critic_study_claims(_study(), "quick")}
    assert set(claims) == {
        "study-slow-targets", "study-expectile-spread", "study-no-cliff",
        "study-step-without-bootstrap", "study-fines-leak",
    }  # fmt: skip
    assert all(c.holds is True for c in claims.values()), {k: c.detail for k, c in claims.items()}
    assert claims["study-no-cliff"].values["cliff-exact"] == pytest.approx(20.0)
    assert claims["study-expectile-spread"].values["exact"] == pytest.approx(50.0)
    other = {c.name: c for c in ccl.critic_study_claims(
        _study(cliff_drop=15.0, small_drop=5.0), "quick")}  # fmt: skip
    assert other["study-no-cliff"].holds is False
    assert other["study-step-without-bootstrap"].holds is False
    assert other["study-slow-targets"].holds is True
