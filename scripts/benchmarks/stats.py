"""The intervals every experiment script reports: a percentile bootstrap for the mean of a
bounded or skewed quantity (a cost, an ESS, a rate, a time), Student-t for a paired difference,
Wilson for a success rate.

A t-interval is symmetric about the mean, so on a bounded or skewed quantity it can leave the
quantity's range (an ESS "6.1 [-4.3, 16.6]"); the bootstrap interval of a mean always lies
between the smallest and the largest value, so it respects every bound the values do.

``mean_interval``, ``t_interval`` and ``wilson`` return the dicts written into the scripts' JSON
(``reproduce_dubins``, ``compare_algorithms``, ``compare_robust``, ``spline_table``,
``scenes_table``). ``scripts/reproduce_lqr.py`` keeps its own array version (a mean curve over
seeds per iteration, NaN-aware), which these scalar summaries do not replace.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.stats import t as student_t

Z95 = 1.959963984540054  # the standard normal's 0.975 quantile


def mean_interval(values, *, resamples: int = 10_000, seed: int = 0) -> dict:
    """Mean and 95 % percentile-bootstrap interval of the mean of ``values`` (1-D), for bounded
    or skewed quantities. Non-finite values (an episode that stopped before its first step has
    no mean ESS) are left out and counted in ``missing``; with no value left the mean is None,
    with one, lo and hi are None. ``seed`` fixes the resamples, so a table is reproducible."""
    v = np.asarray(values, np.float64)
    finite = v[np.isfinite(v)]
    n, missing = len(finite), int(len(v) - len(finite))
    out = dict(mean=None, std=None, lo=None, hi=None, n=n, missing=missing, method="bootstrap")
    if n == 0:
        return out
    out["mean"] = float(finite.mean())
    if n < 2:
        return out
    rng = np.random.default_rng(seed)
    means = finite[rng.integers(0, n, size=(resamples, n))].mean(axis=1)
    lo, hi = np.quantile(means, [0.025, 0.975])
    out.update(std=float(finite.std(ddof=1)), lo=float(lo), hi=float(hi))
    return out


def difference_verdict(entry: dict, lower: str = "lower", higher: str = "higher") -> str:
    """The sentence a paired difference's t-interval supports: ``lower`` or ``higher`` where
    the interval excludes 0, else "no difference shown"."""
    if entry.get("lo") is None:
        return "too few pairs"
    if entry["hi"] < 0:
        return lower
    if entry["lo"] > 0:
        return higher
    return "no difference shown"


def t_interval(values) -> dict:
    """Mean, sample std and the 95 % t-interval of ``values`` (1-D), for paired differences
    (unbounded, roughly symmetric); std, lo and hi are None for fewer than 2 values."""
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
