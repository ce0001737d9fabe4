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


# --- uncertainty as Agarwal et al. (2021) report it, through rliable --------------------------------


def test_aggregate_point_estimates_are_the_mean_and_the_interquartile_mean():
    from thesis_rl.stats import aggregate

    agg = aggregate([4.0, 1.0, 3.0, 2.0, 100.0, 5.0, 6.0, 7.0])
    assert agg.n == 8
    assert agg.mean == pytest.approx(16.0)
    assert agg.iqm == pytest.approx(np.mean([3.0, 4.0, 5.0, 6.0]))  # the middle half of 8 seeds
    assert agg.mean_ci[0] <= agg.mean <= agg.mean_ci[1]
    assert agg.iqm_ci[0] <= agg.iqm <= agg.iqm_ci[1]
    # the bootstrap of a mean never leaves the range of the data; one outlier widens it upward
    assert 1.0 <= agg.mean_ci[0] < agg.mean_ci[1] <= 100.0
    assert agg == aggregate([4.0, 1.0, 3.0, 2.0, 100.0, 5.0, 6.0, 7.0])  # seeded: reproducible
    one = aggregate([3.5])
    assert one.mean_ci == (3.5, 3.5) and one.iqm == 3.5
    assert aggregate([2.0] * 5).mean_ci == (2.0, 2.0)


def test_probability_of_improvement_is_the_mann_whitney_statistic():
    from thesis_rl.stats import probability_of_improvement

    x, y = [1.0, 2.0, 3.0, 4.0, 5.0], [0.0, 2.0, 2.5, 6.0, 7.0]
    # pairs with x > y, ties counted half, over all 25 pairs
    wins = sum((a > b) + 0.5 * (a == b) for a in x for b in y)
    imp = probability_of_improvement(x, y)
    assert imp.p == pytest.approx(wins / 25)
    assert imp.ci[0] <= imp.p <= imp.ci[1]
    assert imp.verdict is None  # overlapping seeds: not resolved
    apart = probability_of_improvement([10.0, 11, 12, 13, 14], [0.0, 1, 2, 3, 4])
    assert apart.p == 1.0 and apart.verdict is True and apart.ci == (1.0, 1.0)
    assert probability_of_improvement([0.0, 1, 2, 3, 4], [10.0, 11, 12, 13, 14]).verdict is False


def test_uncertainty_refuses_bad_input():
    from thesis_rl.stats import aggregate, probability_of_improvement

    with pytest.raises(ValueError, match="at least one"):
        aggregate([])
    with pytest.raises(ValueError, match="finite"):
        aggregate([1.0, float("nan")])
    with pytest.raises(ValueError, match="at least one"):
        probability_of_improvement([1.0, 2.0], [])


def test_intervals_are_seeded_and_leave_numpys_global_state_alone():
    from thesis_rl.stats import aggregate, probability_of_improvement

    np.random.seed(123)
    expected = np.random.random_sample()
    np.random.seed(123)
    a = aggregate([1.0, 5.0, 2.0, 9.0, 4.0])
    b = probability_of_improvement([1.0, 5.0, 2.0], [3.0, 4.0, 0.0, 6.0])
    assert np.random.random_sample() == expected
    assert a == aggregate([1.0, 5.0, 2.0, 9.0, 4.0]) and a != aggregate(
        [1.0, 5.0, 2.0, 9.0, 4.0], seed=1
    )
    assert b == probability_of_improvement([1.0, 5.0, 2.0], [3.0, 4.0, 0.0, 6.0])
