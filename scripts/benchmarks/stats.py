"""The intervals every experiment script reports: Student-t for a mean, Wilson for a rate.

``t_interval`` and ``wilson`` return the dicts written into the scripts' JSON
(``reproduce_dubins``, ``compare_algorithms``, ``compare_robust``, ``spline_table``,
``scenes_table``). ``scripts/reproduce_lqr.py`` keeps its own array version (a mean curve over
seeds per iteration, NaN-aware), which these scalar summaries do not replace.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.stats import t as student_t

Z95 = 1.959963984540054  # the standard normal's 0.975 quantile


def t_interval(values) -> dict:
    """Mean, sample std and the 95 % t-interval of ``values`` (1-D); std, lo and hi are None
    for fewer than 2 values."""
    v = np.asarray(values, np.float64)
    n = len(v)
    mean = float(v.mean())
    if n < 2:
        return dict(mean=mean, std=None, lo=None, hi=None, n=n)
    std = float(v.std(ddof=1))
    half = float(student_t.ppf(0.975, n - 1)) * std / math.sqrt(n)
    return dict(mean=mean, std=std, lo=mean - half, hi=mean + half, n=n)


def wilson(k: int, n: int) -> dict:
    """The rate k / n with its 95 % Wilson score interval (rate, lo and hi NaN for n = 0)."""
    if n == 0:
        return dict(k=k, n=n, rate=math.nan, lo=math.nan, hi=math.nan)
    p = k / n
    denom = 1 + Z95**2 / n
    centre = (p + Z95**2 / (2 * n)) / denom
    half = Z95 * math.sqrt(p * (1 - p) / n + Z95**2 / (4 * n * n)) / denom
    return dict(k=k, n=n, rate=p, lo=max(0.0, centre - half), hi=min(1.0, centre + half))
