"""Chapter 05's claims: the one-state extrapolation study and the dataset and VAE, each verdict
read from the numbers the chapter computes."""

import numpy as np
import pytest

from thesis_rl.offline import plots as offline_plots
from thesis_rl.toys import extrapolation


def _run(action, estimate, gamma=0.9):
    true = float(extrapolation.bandit_value(action, gamma))
    return {
        "update": np.array([0, 10]),
        "action": np.array([-0.6, action]),
        "estimate": np.array([0.0, estimate]),
        "true": np.array([0.0, true]),
    }


def test_extrapolation_claims_follow_every_seed():
    # the free actor walks to the box's edge and its critic rates it far above −10; the
    # constrained one stays near −0.6 with an estimate below the exact value
    studies = {
        "DDACVaR-no-VAE": [_run(1.0, 25.0), _run(0.99, 30.0)],
        "O-DDACVaR": [_run(-0.55, 2.0), _run(-0.58, 3.0)],
    }
    claims = {
        c.name: c for c in extrapolation.extrapolation_claims(studies, -0.6, 0.05, 0.05, "quick")
    }
    assert all(c.chapter == "05" and c.holds is True for c in claims.values())
    assert claims["no-vae-overestimates"].values["true-min"] == pytest.approx(-10.0)
    assert claims["constrained-stays-near-data"].values["action-max"] == pytest.approx(-0.55)
    # one free seed that stayed on the data, one constrained seed that overestimates
    studies["DDACVaR-no-VAE"][1] = _run(-0.62, 0.0)
    studies["O-DDACVaR"][0] = _run(-0.55, 9.0)
    claims = {
        c.name: c for c in extrapolation.extrapolation_claims(studies, -0.6, 0.05, 0.05, "quick")
    }
    assert claims["no-vae-leaves-data"].holds is False
    assert claims["no-vae-overestimates"].holds is False
    assert claims["constrained-no-overestimate"].holds is False
    assert claims["constrained-stays-near-data"].holds is True
    # beyond λ plus three stds of the behaviour mean is off the data
    studies["O-DDACVaR"][1] = _run(-0.39, 1.0)
    claims = {
        c.name: c for c in extrapolation.extrapolation_claims(studies, -0.6, 0.05, 0.05, "quick")
    }
    assert claims["constrained-stays-near-data"].holds is False


def test_vae_claims_read_the_dataset_and_the_decoder_variance():
    spread = np.full((10, 6), 0.2)  # variance 0.04 < 0.125 everywhere
    spread[0, :3] = 0.5  # 3 of 60 pairs above
    report = {"normalized_score": 39.0}
    residual = np.full(6, 0.3)  # variance 0.09
    claims = {
        c.name: c
        for c in offline_plots.vae_claims(
            report, spread, 1.6e-6, residual, np.full(6, 0.01), "quick"
        )
    }
    assert all(c.chapter == "05" and c.holds is True for c in claims.values())
    assert claims["spread-mostly-below-decoder-variance"].values["share"] == pytest.approx(5.0)
    assert claims["residual-below-decoder-variance"].values["max"] == pytest.approx(0.09)
    used = {
        c.name: c
        for c in offline_plots.vae_claims(
            {"normalized_score": 50.0}, np.full((4, 6), 0.5), 0.2, np.full(6, 0.4),
            np.full(6, 0.2), "quick",
        )
    }  # fmt: skip
    assert not any(c.holds for c in used.values())
