"""Summaries over seeds that both results wings use: mean ± std text and curves aligned on a grid.

The chapters report a result over seeds as mean ± std; these are the only functions that compute
them, so the Car (chapter 04) and HalfCheetah (chapter 06) tables and curves agree on conventions.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np


def mean_std_text(values: Sequence[float]) -> str:
    """``"mean ± std"`` of ``values`` with one decimal (just the mean for a single value)."""
    arr = np.asarray(values, dtype=float)
    return f"{arr.mean():.1f} ± {arr.std():.1f}" if arr.size > 1 else f"{arr.mean():.1f}"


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
    """Mean, std and count over axis 0 of (S, G), ignoring NaN; NaN where no seed has a value."""
    values = np.asarray(values, dtype=float)
    count = np.sum(~np.isnan(values), axis=0)  # (G,)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.nansum(values, axis=0) / count
        std = np.sqrt(np.nansum((values - mean) ** 2, axis=0) / count)
    return mean, std, count
