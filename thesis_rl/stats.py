"""Summaries over seeds that both results wings use: mean ± std text and curves aligned on a grid.

The chapters report a result over seeds as mean ± std; these are the only functions that compute
them, so the Car (chapter 04) and HalfCheetah (chapter 06) tables and curves agree on conventions.

The convention: the std is the sample standard deviation over seeds (``ddof = 1``, the n − 1
denominator), the estimate of the spread of a new seed's result. One seed has no spread to estimate:
its text shows the value alone and its curve has no band (std NaN).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

#: Delta degrees of freedom of every std over seeds: the sample std (n − 1 in the denominator).
DDOF = 1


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
