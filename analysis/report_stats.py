"""The two helpers every part of ``searchtrack report`` uses: :func:`mean_ci`, the mean of
some values with the half-width of its 95 % confidence interval (Student t over seeds), and
:func:`num`, a cell of runs.csv as a number (None if it is not one)."""

from __future__ import annotations

import math

import numpy as np
from scipy import stats

__all__ = ["mean_ci", "num"]


def mean_ci(values) -> tuple[float, float, int]:
    """Mean and half-width of its 95 % confidence interval (Student t), and n."""
    x = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    n = x.size
    if n == 0:
        return math.nan, math.nan, 0
    if n == 1:
        return float(x[0]), math.nan, 1
    half = stats.t.ppf(0.975, n - 1) * x.std(ddof=1) / math.sqrt(n)
    return float(x.mean()), float(half), n


def num(v: str):
    """A cell of runs.csv as a float; None if it is not a number (blank, ``None``)."""
    try:
        return float(v)
    except (TypeError, ValueError):
        return None
