"""Every claim verdict that chapters 04, 05 and 07 cite in their markdown ({glue:text}`NN-name`)
is a claim their builders make, so that renaming a claim cannot leave a sentence citing nothing."""

import re
from pathlib import Path

import numpy as np
import pytest

from thesis_rl.car import checks, claims
from thesis_rl.offline import plots as offline_plots
from thesis_rl.toys import extrapolation

NOTEBOOKS = Path(__file__).resolve().parents[1] / "notebooks"
VERDICT = re.compile(r"\{glue:text\}`(0\d-[a-z0-9-]+)(?:\.[a-z0-9-]+)?`")


def _cited(name: str) -> set[str]:
    """The claim keys a chapter's markdown cells cite (verdicts and values)."""
    keys, markdown = set(), False
    for line in (NOTEBOOKS / name).read_text().splitlines():
        if line.startswith("# %%"):
            markdown = "[markdown]" in line
        elif markdown:
            keys |= set(VERDICT.findall(line))
    return keys


def _built() -> set[str]:
    results = {"profile": "quick", "records": []}
    car = checks.reproduction_checks(results, None, targets=checks.THESIS_TARGETS)
    project = checks.reproduction_checks(results, None, targets=checks.PROJECT_TARGETS)
    a = np.linspace(-1.0, 1.0, 41)
    levels = (np.arange(100) + 0.5) / 100
    study = {
        "levels": levels, "exact_quantiles": levels, "actions": a,
        "evaluation": {k: levels for k in "abc"}, "cliff": {"a": a}, "exact_cliff": a,
        "cliff_certain": {"a": a}, "exact_cliff_certain": a, "immediate": {"a": a, "b": a},
        "exact_immediate": a, "cruise": {"a": 0.0, "b": 0.0}, "exact_cruise": 0.0,
    }  # fmt: skip
    run = {k: np.zeros(2) for k in ("update", "action", "estimate", "true")}
    studies = {"DDACVaR-no-VAE": [run], "O-DDACVaR": [run]}
    built = [
        *claims.car_claims(results, car, "quick"),
        *claims.diagnosis_claims(results, project, [], 0.0, "quick"),
        *claims.critic_study_claims(study, "quick"),
        *extrapolation.extrapolation_claims(studies, -0.6, 0.05, 0.05, "quick"),
        *offline_plots.vae_claims({"normalized_score": 40.0}, np.zeros((2, 6)), 0.0, np.zeros(6),
                       np.zeros(6), "quick"),
    ]  # fmt: skip
    return {c.key for c in built}


@pytest.mark.parametrize(
    "notebook", ["04_results_car.py", "05_batch_rl_and_vae.py", "07_car_diagnosis.py"]
)
def test_every_cited_claim_is_built(notebook):
    cited = _cited(notebook)
    assert cited, f"{notebook} cites no claim"
    assert cited <= _built(), sorted(cited - _built())
