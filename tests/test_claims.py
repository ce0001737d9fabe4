"""Claims as data (thesis_rl.claims) and the glue of the chapters' numbers (thesis_rl.display)."""

from __future__ import annotations

import json

import pytest

from thesis_rl.claims import Claim, claims_by_key, claims_path, read_claims, write_claims
from thesis_rl.display import glue, glue_claim, number_text


@pytest.fixture
def root(tmp_path, monkeypatch):
    monkeypatch.setenv("THESIS_RL_ROOT", str(tmp_path))
    return tmp_path


def claim(chapter="06", name="cvar-speeds-less", holds=True, profile="smoke", **values):
    return Claim(
        chapter, name, "the CVaR agent speeds less", values or {"cvar": 0.5}, holds, profile
    )


def test_claim_checks_its_fields():
    with pytest.raises(ValueError, match="two-digit"):
        claim(chapter="6")
    with pytest.raises(ValueError, match="lowercase"):
        claim(name="Cvar speeds")
    with pytest.raises(ValueError, match="True, False or None"):
        claim(holds="yes")
    with pytest.raises(ValueError, match="unknown profile"):
        claim(profile="medium")
    assert claim(holds=None).verdict == "is not resolved at this profile"
    assert claim(holds=False).verdict == "does not hold"
    assert claim().key == "06-cvar-speeds-less"


def test_write_claims_replaces_one_chapter_and_keeps_the_others(root):
    write_claims([claim("04", "a"), claim("04", "b", holds=False)], "smoke")
    write_claims([claim("06", "c", x=float("nan"))], "smoke")
    write_claims([claim("04", "a", holds=None)], "smoke")
    data = json.loads(claims_path("smoke").read_text())
    assert claims_path("smoke") == root / "build" / "results" / "claims.json"
    assert data["profile"] == "smoke"
    by = claims_by_key(read_claims("smoke"))
    assert sorted(by) == ["04-a", "06-c"]
    assert (
        by["04-a"]["holds"] is None and by["04-a"]["verdict"] == "is not resolved at this profile"
    )
    assert by["06-c"]["values"] == {"x": None}


def test_write_claims_refuses_mixed_or_repeated(root):
    with pytest.raises(ValueError, match="one chapter"):
        write_claims([claim("04", "a"), claim("06", "a")], "smoke")
    with pytest.raises(ValueError, match="unique"):
        write_claims([claim("04", "a"), claim("04", "a")], "smoke")
    with pytest.raises(ValueError, match="another profile"):
        write_claims([claim("04", "a", profile="quick")], "smoke")
    with pytest.raises(ValueError, match="at least one"):
        write_claims([], "smoke")


def test_read_claims_of_another_profile_is_an_error(root):
    path = claims_path("smoke")
    path.parent.mkdir(parents=True)
    path.write_text(json.dumps({"profile": "quick", "claims": []}))
    with pytest.raises(ValueError, match="profile 'quick'"):
        read_claims("smoke")


def test_number_text():
    assert number_text(-88.94) == "−88.9"
    assert number_text(3, 2) == "3"
    assert number_text(0.0625, 3) == "0.062"
    assert number_text(float("nan")) == "–" and number_text(None) == "–"
    assert number_text("holds") == "holds"


def test_glue_writes_hidden_outputs_myst_nb_reads(monkeypatch):
    shown = []
    monkeypatch.setattr(
        "myst_nb.ext.glue.ipy_display", lambda obj, raw, metadata: shown.append((obj, metadata))
    )
    assert glue("mean.cvar", -88.94) == "−88.9"
    assert glue_claim(claim(x=0.61)) == "holds"
    names = [m["scrapbook"]["name"] for _, m in shown]
    assert names == ["mean.cvar", "06-cvar-speeds-less", "06-cvar-speeds-less.x"]
    assert list(shown[0][0].values()) == ["'−88.9'"]
    with pytest.raises(ValueError, match="glue name"):
        glue("Mean CVaR", 1.0)
