"""The statistics of ``eddy-gym benchmark``: intervals and paired tests on per-trial results (numpy and scipy only).

Units are whatever the samples carry (the benchmark passes RMSE in mm and counts of trials); every
function is pure and seeded where it resamples, so a table computed twice is the same table.

* :func:`wilson_interval`: the Wilson score interval of a proportion (lost trials out of trials);
* :func:`bootstrap_mean_interval`: a bootstrap interval of a mean, BCa (bias-corrected and
  accelerated), resampled with a seeded :class:`numpy.random.Generator`; :func:`bootstrap_interval`
  the same for the IQM or the median;
* :func:`interquartile_mean`: the mean of the middle 50% (``scipy.stats.trim_mean(x, 0.25)``);
* :func:`wilcoxon_p`: the two-sided Wilcoxon signed-rank p-value of paired differences;
* :func:`mcnemar_exact_p`: the exact (binomial) McNemar p-value of discordant pairs.

An empty sample gives NaN wherever a number cannot be computed.
"""

from __future__ import annotations

import inspect
import math
import warnings

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "CONFIDENCE",
    "BOOTSTRAP_RESAMPLES",
    "BOOTSTRAP_SEED",
    "wilson_interval",
    "bootstrap_mean_interval",
    "bootstrap_interval",
    "interquartile_mean",
    "median",
    "mean",
    "wilcoxon_p",
    "mcnemar_exact_p",
]

CONFIDENCE = 0.95
"""Confidence level of every interval."""
BOOTSTRAP_RESAMPLES = 9999
"""Resamples per bootstrap interval (scipy's default)."""
BOOTSTRAP_SEED = 0
"""Seed of the generator each bootstrap interval draws from (a fresh generator per interval)."""


def _finite(values: ArrayLike) -> NDArray[np.float64]:
    x = np.asarray(values, dtype=float).ravel()
    return x[np.isfinite(x)]


def wilson_interval(k: int, n: int, confidence: float = CONFIDENCE) -> tuple[float, float]:
    """The Wilson score interval of the proportion ``k / n`` (``binomtest(k, n).proportion_ci(method="wilson")``).

    :param k: successes (e.g. lost trials), 0 <= k <= n
    :param n: trials; 0 gives ``(nan, nan)``
    :returns: (low, high), fractions in [0, 1]
    """
    if n == 0:
        return (math.nan, math.nan)
    from scipy.stats import binomtest

    ci = binomtest(int(k), int(n)).proportion_ci(confidence_level=confidence, method="wilson")
    return (float(ci.low), float(ci.high))


def mean(values: ArrayLike) -> float:
    """The mean of the finite values; NaN if there are none."""
    x = _finite(values)
    return float(np.mean(x)) if x.size else math.nan


def median(values: ArrayLike) -> float:
    """The median of the finite values; NaN if there are none."""
    x = _finite(values)
    return float(np.median(x)) if x.size else math.nan


def interquartile_mean(values: ArrayLike) -> float:
    """The interquartile mean (IQM): the mean of the middle 50% of the finite values
    (``scipy.stats.trim_mean(x, 0.25)``, which cuts ``int(0.25 n)`` values from each end); NaN if none."""
    x = _finite(values)
    if not x.size:
        return math.nan
    from scipy.stats import trim_mean

    return float(trim_mean(x, 0.25))


def bootstrap_mean_interval(
    values: ArrayLike,
    seed: int = BOOTSTRAP_SEED,
    confidence: float = CONFIDENCE,
    n_resamples: int = BOOTSTRAP_RESAMPLES,
) -> tuple[float, float]:
    """A bootstrap confidence interval of the mean of the finite ``values`` (``scipy.stats.bootstrap``, BCa).

    Resampled with ``numpy.random.default_rng(seed)``, so the same values and seed give the same
    interval. Edge cases: no value gives ``(nan, nan)``; one value, or values all equal, give
    ``(value, value)`` (every resample has that mean; BCa itself is undefined there). Should the BCa
    interval still come out non-finite, the percentile interval of the same resamples is returned.

    :returns: (low, high), in the unit of ``values``
    """
    return bootstrap_interval(values, "mean", seed, confidence, n_resamples)


def _iqm(x: NDArray[np.float64], axis: int = -1) -> NDArray[np.float64]:
    from scipy.stats import trim_mean

    return trim_mean(x, 0.25, axis=axis)


def bootstrap_interval(
    values: ArrayLike,
    statistic: str = "mean",
    seed: int = BOOTSTRAP_SEED,
    confidence: float = CONFIDENCE,
    n_resamples: int = BOOTSTRAP_RESAMPLES,
) -> tuple[float, float]:
    """A seeded BCa bootstrap confidence interval of a statistic of the finite ``values``:
    ``"mean"``, ``"iqm"`` (:func:`interquartile_mean`) or ``"median"``; the edge cases as
    :func:`bootstrap_mean_interval` says.

    :returns: (low, high), in the unit of ``values``
    :raises ValueError: an unknown statistic
    """
    functions = {"mean": np.mean, "iqm": _iqm, "median": np.median}
    if statistic not in functions:
        raise ValueError(f"unknown statistic {statistic!r}; choose one of {sorted(functions)}")
    x = _finite(values)
    if not x.size:
        return (math.nan, math.nan)
    if np.all(x == x[0]):
        return (float(x[0]), float(x[0]))
    from scipy.stats import bootstrap

    def interval(method: str) -> tuple[float, float]:
        rng = np.random.default_rng(seed)
        key = "rng" if "rng" in inspect.signature(bootstrap).parameters else "random_state"  # scipy >= 1.15: rng
        res = bootstrap(
            (x,),
            functions[statistic],
            n_resamples=n_resamples,
            confidence_level=confidence,
            method=method,
            **{key: rng},
        )
        return (float(res.confidence_interval.low), float(res.confidence_interval.high))

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # scipy warns where BCa is degenerate; the fallback below handles it
        low, high = interval("BCa")
        if not (math.isfinite(low) and math.isfinite(high)):
            low, high = interval("percentile")
    return (low, high)


def wilcoxon_p(differences: ArrayLike) -> float:
    """Two-sided Wilcoxon signed-rank p-value that the paired ``differences`` are centred on zero.

    ``scipy.stats.wilcoxon`` with its defaults (zero differences dropped; exact for small samples
    without ties, else the normal approximation). No finite difference gives NaN; differences that
    are all zero give 1.0 (no evidence of any difference).
    """
    d = _finite(differences)
    if not d.size:
        return math.nan
    if np.all(d == 0.0):
        return 1.0
    from scipy.stats import wilcoxon

    return float(wilcoxon(d).pvalue)


def mcnemar_exact_p(only_first: int, only_second: int) -> float:
    """The exact McNemar p-value of paired binary outcomes (e.g. a trial lost by one policy only).

    Two-sided binomial test of ``only_first`` successes out of ``only_first + only_second``
    discordant pairs at probability 0.5 (``scipy.stats.binomtest``); 1.0 when there is no
    discordant pair. Example: 0 and 6 give 2 * 0.5**6 = 0.03125.
    """
    n = int(only_first) + int(only_second)
    if n == 0:
        return 1.0
    from scipy.stats import binomtest

    return float(binomtest(int(only_first), n, 0.5).pvalue)
