"""R2, the one coefficient of determination every stage reports, and MAE.

`r2(y_true, y_pred)` is scikit-learn's `r2_score` with its default `multioutput=
"uniform_average"`: per output column j, R2_j = 1 - sum_i (y_ij - p_ij)^2 / sum_i (y_ij -
mean_i y_ij)^2, and the result is the plain mean of the R2_j. Each action component counts
equally, however much it varies. A constant column (zero spread) scores 1 when predicted exactly,
else 0 (scikit-learn's `force_finite`), so the result is always a finite number.

The distillation figures (student vs teacher), the encrypted ones (encrypted vs oracle, vs
torch), the benchmarks and the peers' outputs all go through this function. It imports numpy
alone, so that every package, `fhe` included, may use it.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike


def r2(y_true: ArrayLike, y_pred: ArrayLike) -> float:
    """Mean over output columns of each column's R2; 1-D inputs are one column.

    Raises ValueError when the shapes differ.
    """
    t, p = np.asarray(y_true, np.float64), np.asarray(y_pred, np.float64)
    if t.shape != p.shape:
        raise ValueError(f"R2 of arrays whose shapes differ: {t.shape} vs {p.shape}")
    if t.ndim == 1:
        t, p = t[:, None], p[:, None]
    ss_res = ((t - p) ** 2).sum(axis=0)
    ss_tot = ((t - t.mean(axis=0)) ** 2).sum(axis=0)
    scores = np.where(ss_tot > 0, 1.0 - ss_res / np.where(ss_tot > 0, ss_tot, 1.0),
                      np.where(ss_res == 0, 1.0, 0.0))
    return float(scores.mean())


def mae(y_true: ArrayLike, y_pred: ArrayLike) -> float:
    """Mean absolute error over all entries."""
    y_true, y_pred = np.asarray(y_true, np.float64), np.asarray(y_pred, np.float64)
    if y_true.shape != y_pred.shape:
        raise ValueError(f"shapes differ: {y_true.shape} vs {y_pred.shape}")
    return float(np.mean(np.abs(y_true - y_pred)))
