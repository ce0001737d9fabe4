"""Summaries over seeds that both results wings use: mean ± std text, curves aligned on a grid, and
the uncertainty of aggregates and comparisons as the field reports it.

The chapters report a result over seeds as mean ± std; these are the only functions that compute
them, so the Car (chapter 04) and HalfCheetah (chapter 06) tables and curves agree on conventions.

Uncertainty follows Agarwal et al. (NeurIPS 2021) through their library ``rliable``: each agent's
aggregate carries a 95% stratified-bootstrap confidence interval of its mean and of its interquartile
mean (:func:`aggregate`), and each comparison the probability of improvement with its interval
(:func:`probability_of_improvement`). With one task per table row the stratified bootstrap resamples
the seeds. A comparison whose interval contains 0.5 is not resolved (:attr:`Improvement.verdict`).

The convention: the std is the sample standard deviation over seeds (``ddof = 1``, the n − 1
denominator), the estimate of the spread of a new seed's result. One seed has no spread to estimate:
its text shows the value alone and its curve has no band (std NaN).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from rliable import library as rly
from rliable import metrics as rly_metrics

#: Delta degrees of freedom of every std over seeds: the sample std (n − 1 in the denominator).
DDOF = 1
#: Bootstrap resamples of every interval (Agarwal et al. use 2,000 for the probability of
#: improvement; at five seeds the intervals' ends move by well under 1% of their width beyond it).
BOOTSTRAP_REPS = 2000
#: Size of every confidence interval.
CONFIDENCE = 0.95


def mean_std_text(values: Sequence[float]) -> str:
    """``"mean ± std"`` of ``values`` with one decimal, the std the sample std over seeds
    (``ddof = 1``); a single value shows no ± (one seed has no spread to estimate)."""
    arr = np.asarray(values, dtype=float).reshape(-1)
    if arr.size == 0:
        raise ValueError("mean_std_text needs at least one value")
    if arr.size == 1:
        return f"{arr[0]:.1f}"
    return f"{arr.mean():.1f} ± {arr.std(ddof=DDOF):.1f}"


def align_metric(
    rows_per_seed: Sequence[Sequence[Mapping]], key: str, grid: np.ndarray, x: str = "step"
) -> np.ndarray:
    """Each seed's metric ``key`` on a common ``grid`` of ``x`` values (S, G): the last evaluation
    at or before each grid point (zero-order hold), NaN before a seed's first evaluation."""
    grid = np.asarray(grid, dtype=float)
    out = np.full((len(rows_per_seed), grid.size), np.nan)  # (S, G)
    for i, rows in enumerate(rows_per_seed):
        pts = [(float(r[x]), r.get(key)) for r in rows if r.get(key) is not None]
        if not pts:
            continue
        xs = np.array([p[0] for p in pts])  # (R,)
        ys = np.array([float(p[1]) for p in pts])  # (R,)
        order = np.argsort(xs, kind="stable")
        xs, ys = xs[order], ys[order]
        idx = np.searchsorted(xs, grid, side="right") - 1  # (G,) last row at or before
        valid = idx >= 0
        out[i, valid] = ys[idx[valid]]
    return out


def mean_std_over_seeds(values: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean, std and count over axis 0 of (S, G), ignoring NaN. The std is the sample std over the
    seeds that have a value (``ddof = 1``); the mean is NaN where no seed has a value and the std
    NaN where fewer than two do (a band needs two seeds)."""
    values = np.asarray(values, dtype=float)
    count = np.sum(~np.isnan(values), axis=0)  # (G,)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.nansum(values, axis=0) / count
        ss = np.nansum((values - mean) ** 2, axis=0)  # (G,) sum of squared deviations
        std = np.where(count > DDOF, np.sqrt(ss / (count - DDOF)), np.nan)
    return mean, std, count


def _scores(values: Sequence[float], what: str) -> np.ndarray:
    arr = np.asarray(values, dtype=float).reshape(-1)
    if arr.size == 0:
        raise ValueError(f"{what} needs at least one value per agent")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{what} needs finite values, got {arr.tolist()}")
    return arr[:, None]  # (runs, tasks = 1): rliable's layout


def _interval(score_dict: Mapping, func, reps: int, seed: int) -> tuple[dict, dict]:
    # rliable draws its resamples from NumPy's global generator: seed it for these draws and put
    # the caller's state back, so that an interval is reproducible and touches no other draw
    state = np.random.get_state()
    np.random.seed(seed)
    try:
        return rly.get_interval_estimates(
            score_dict, func, reps=reps, confidence_interval_size=CONFIDENCE
        )
    finally:
        np.random.set_state(state)


@dataclass(frozen=True)
class Aggregate:
    """One agent's result over ``n`` seeds: the mean and the interquartile mean (IQM), each with its
    95% stratified-bootstrap confidence interval ``(low, high)``."""

    n: int
    mean: float
    mean_ci: tuple[float, float]
    iqm: float
    iqm_ci: tuple[float, float]

    def text(self, digits: int = 1) -> str:
        """``"mean [low, high]"``: the mean and its interval, as the tables print it."""
        lo, hi = self.mean_ci
        return f"{self.mean:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]"

    def iqm_text(self, digits: int = 1) -> str:
        """``"IQM [low, high]"``."""
        lo, hi = self.iqm_ci
        return f"{self.iqm:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]"


def aggregate(values: Sequence[float], reps: int = BOOTSTRAP_REPS, seed: int = 0) -> Aggregate:
    """Mean and IQM of one agent's per-seed ``values`` with their 95% stratified-bootstrap
    confidence intervals (rliable, percentile method, ``reps`` resamples drawn from ``seed``).
    One seed has no spread: its intervals are the value itself."""
    scores = _scores(values, "aggregate")
    mean = float(rly_metrics.aggregate_mean(scores))
    iqm = float(rly_metrics.aggregate_iqm(scores))
    if scores.shape[0] == 1:
        return Aggregate(1, mean, (mean, mean), iqm, (iqm, iqm))

    def both(s: np.ndarray) -> np.ndarray:
        return np.array([rly_metrics.aggregate_mean(s), rly_metrics.aggregate_iqm(s)])

    _, cis = _interval({"x": scores}, both, reps, seed)
    ci = cis["x"]  # (2 ends, 2 statistics)
    return Aggregate(
        int(scores.shape[0]), mean, (float(ci[0, 0]), float(ci[1, 0])),
        iqm, (float(ci[0, 1]), float(ci[1, 1])),
    )  # fmt: skip


@dataclass(frozen=True)
class Improvement:
    """The probability that a seed of X scores above a seed of Y, P(X > Y) (ties count half), with
    its 95% stratified-bootstrap interval ``(low, high)``; ``n`` is the smaller side's seeds."""

    p: float
    ci: tuple[float, float]
    n: int

    @property
    def verdict(self) -> bool | None:
        """``True`` when the whole interval lies above 0.5 (X improves on Y), ``False`` when it lies
        below, ``None`` when it contains 0.5: not resolved at these seeds."""
        lo, hi = self.ci
        if lo > 0.5:
            return True
        if hi < 0.5:
            return False
        return None

    def text(self) -> str:
        """``"P(X > Y) = p [low, high]"``."""
        return f"P(X > Y) = {self.p:.2f} [{self.ci[0]:.2f}, {self.ci[1]:.2f}]"


def probability_of_improvement(
    x: Sequence[float], y: Sequence[float], reps: int = BOOTSTRAP_REPS, seed: int = 0
) -> Improvement:
    """P(X > Y) of per-seed scores ``x`` against ``y`` (Agarwal et al. 2021, the Mann–Whitney U
    statistic over all pairs of seeds) and its 95% stratified-bootstrap interval (rliable). Both
    need the same number of seeds (the bootstrap resamples them in pairs of runs); for the chapters'
    "at most" and "above" comparisons, pass the side that should be larger as ``x``."""
    sx, sy = _scores(x, "probability_of_improvement"), _scores(y, "probability_of_improvement")
    p = float(rly_metrics.probability_of_improvement(sx, sy))
    if sx.shape[0] == 1 and sy.shape[0] == 1:
        return Improvement(p, (p, p), 1)
    _, cis = _interval({"xy": (sx, sy)}, rly_metrics.probability_of_improvement, reps, seed)
    lo, hi = (float(v) for v in np.ravel(cis["xy"]))
    return Improvement(p, (lo, hi), int(min(sx.shape[0], sy.shape[0])))
