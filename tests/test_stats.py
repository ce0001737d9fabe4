"""The seed summaries against closed forms: the sample std over seeds (ddof = 1), never the
population std, and no ± or band from a single seed."""

from __future__ import annotations

import math

import numpy as np
import pytest

from thesis_rl.stats import align_metric, mean_std_over_seeds, mean_std_text


def test_mean_std_text_is_the_sample_std():
    # 1, 2, 3, 4: mean 2.5; squared deviations 2.25 + 0.25 + 0.25 + 2.25 = 5; 5 / (4 - 1) = 5/3
    assert mean_std_text([1.0, 2.0, 3.0, 4.0]) == f"2.5 ± {math.sqrt(5 / 3):.1f}"
    assert mean_std_text([1.0, 2.0, 3.0, 4.0]) == "2.5 ± 1.3"  # the population std would be 1.1
    assert mean_std_text([60.0, 60.0, 70.0]) == "63.3 ± 5.8"  # sqrt(200 / 6) = 5.77


def test_one_seed_shows_no_spread_and_no_seed_is_an_error():
    assert mean_std_text([61.25]) == "61.2"
    assert mean_std_text(np.array([[3.0]])) == "3.0"
    with pytest.raises(ValueError, match="at least one value"):
        mean_std_text([])


def test_mean_std_over_seeds_is_the_sample_std_per_grid_point():
    values = np.array([[0.0, 1.0, np.nan], [2.0, 5.0, 4.0], [4.0, np.nan, np.nan]])  # (S=3, G=3)
    mean, std, count = mean_std_over_seeds(values)
    assert count.tolist() == [3, 2, 1]
    assert np.allclose(mean, [2.0, 3.0, 4.0])
    # column 0: deviations -2, 0, 2 → 8 / 2 = 4; column 1: -2, 2 → 8 / 1 = 8; column 2: one seed
    assert np.allclose(std[:2], [2.0, math.sqrt(8.0)]) and np.isnan(std[2])
    assert np.allclose(std[0], np.std(values[:, 0], ddof=1))


def test_mean_std_over_seeds_of_an_empty_column_is_nan():
    mean, std, count = mean_std_over_seeds(np.full((2, 1), np.nan))
    assert count.tolist() == [0] and np.isnan(mean).all() and np.isnan(std).all()


def test_aligned_curves_feed_the_band():
    rows = [[{"step": 0, "m": 1.0}], [{"step": 0, "m": 3.0}]]
    mean, std, _ = mean_std_over_seeds(align_metric(rows, "m", np.array([0.0, 1.0])))
    assert np.allclose(mean, [2.0, 2.0]) and np.allclose(std, [math.sqrt(2.0)] * 2)
