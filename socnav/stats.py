"""Statistics of episode results: means with bootstrap intervals, rates with Wilson intervals, paired differences.

Pure functions of arrays; randomness only through an explicit seed. Intervals are two-sided at `level`
(default 0.95).

- `bootstrap_ci`: percentile bootstrap of the mean (B resamples of the n values with replacement; the interval is
  the (1 - level)/2 and (1 + level)/2 quantiles of the B resampled means). A constant sample has a zero-width
  interval; n = 1 gives the value itself; n = 0 gives NaN.
- `wilson_interval`: Wilson score interval for k successes in n trials (Wilson 1927), which stays inside [0, 1]
  and is sensible at k = 0 and k = n, unlike the normal (Wald) interval:
  centre = (p + z^2 / 2n) / (1 + z^2 / n), half-width = z sqrt(p (1 - p) / n + z^2 / 4n^2) / (1 + z^2 / n).
- `paired_difference`: mean of a_i - b_i over pairs (the same scenario and seed run by two planners) with the
  bootstrap interval of that mean (resampling pairs, which keeps the pairing).
- `cluster_bootstrap_ci`: the same mean with the interval of a cluster bootstrap: resample whole clusters (e.g.
  scenarios) with replacement and take the mean over all values of the drawn clusters. It answers "would the
  difference hold on other scenarios like these?", where resampling pairs answers "on other seeds of these
  scenarios?"; with few scenarios it is the wider and more honest of the two. One cluster gives a zero-width interval
  (there is nothing to resample: the report says n_clusters).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.stats import norm

DEFAULT_RESAMPLES = 2000
"""Bootstrap resamples B."""


@dataclass(frozen=True)
class Estimate:
    """A point estimate with its interval [lo, hi] and the sample size n it came from."""

    value: float
    lo: float
    hi: float
    n: int

    def format(self, digits: int = 3) -> str:
        """'value [lo, hi]' with `digits` significant digits ('-' when n = 0)."""
        if self.n == 0 or not np.isfinite(self.value):
            return "-" if self.n == 0 else f"{self.value:.{digits}g}"
        return f"{self.value:.{digits}g} [{self.lo:.{digits}g}, {self.hi:.{digits}g}]"


def _z(level: float) -> float:
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must be in (0, 1), got {level}")
    return float(norm.ppf(0.5 + level / 2.0))


def wilson_interval(k: int, n: int, level: float = 0.95) -> Estimate:
    """Rate k / n with its Wilson score interval. n = 0 gives NaN."""
    if n < 0 or not 0 <= k <= n:
        raise ValueError(f"need 0 <= k <= n, got k={k}, n={n}")
    if n == 0:
        return Estimate(float("nan"), float("nan"), float("nan"), 0)
    z = _z(level)
    p = k / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * np.sqrt(p * (1.0 - p) / n + z * z / (4 * n * n)) / denom
    return Estimate(p, max(0.0, centre - half), min(1.0, centre + half), n)


def bootstrap_ci(values: np.ndarray, level: float = 0.95, resamples: int = DEFAULT_RESAMPLES,
                 seed: int = 0) -> Estimate:
    """Mean of `values` (n,) with its percentile bootstrap interval (seeded: the same input gives the same
    interval). Non-finite values must be removed by the caller."""
    x = np.asarray(values, dtype=float).ravel()
    n = x.size
    if n == 0:
        return Estimate(float("nan"), float("nan"), float("nan"), 0)
    if not np.all(np.isfinite(x)):
        raise ValueError("bootstrap_ci: values must be finite (drop NaN and inf first)")
    mean = float(x.mean())
    if n == 1 or np.all(x == x[0]):
        return Estimate(mean, mean, mean, n)
    _z(level)
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, n, size=(resamples, n))  # (B, n)
    means = x[idx].mean(axis=1)  # (B,)
    lo, hi = np.quantile(means, [0.5 - level / 2.0, 0.5 + level / 2.0])
    return Estimate(mean, float(lo), float(hi), n)


def paired_difference(a: np.ndarray, b: np.ndarray, level: float = 0.95, resamples: int = DEFAULT_RESAMPLES,
                      seed: int = 0) -> Estimate:
    """Mean of a - b over pairs (a[i], b[i]) (both (n,), finite) with the bootstrap interval of that mean.
    Identical inputs give exactly 0 [0, 0]."""
    a, b = np.asarray(a, dtype=float).ravel(), np.asarray(b, dtype=float).ravel()
    if a.shape != b.shape:
        raise ValueError(f"paired_difference: a and b must have the same length, got {a.size} and {b.size}")
    return bootstrap_ci(a - b, level, resamples, seed)


def cluster_bootstrap_ci(values: np.ndarray, clusters: np.ndarray, level: float = 0.95,
                         resamples: int = DEFAULT_RESAMPLES, seed: int = 0) -> Estimate:
    """Mean of `values` (n,) with a cluster-bootstrap interval: B times, draw as many clusters as there are, with
    replacement, and take the mean of all values in the drawn clusters (a cluster drawn twice counts twice).
    `clusters` (n,) labels each value's cluster. The returned n is the number of values; values must be finite."""
    x = np.asarray(values, dtype=float).ravel()
    labels = np.asarray(clusters).ravel()
    if labels.shape != x.shape:
        raise ValueError(f"cluster_bootstrap_ci: values and clusters must have the same length, got {x.size} and "
                         f"{labels.size}")
    if x.size == 0:
        return Estimate(float("nan"), float("nan"), float("nan"), 0)
    if not np.all(np.isfinite(x)):
        raise ValueError("cluster_bootstrap_ci: values must be finite (drop NaN and inf first)")
    _z(level)
    _, inverse = np.unique(labels, return_inverse=True)
    k = int(inverse.max()) + 1
    sums = np.bincount(inverse, weights=x, minlength=k)  # (k,)
    counts = np.bincount(inverse, minlength=k).astype(float)  # (k,)
    mean = float(x.mean())
    if k == 1 or np.all(x == x[0]):
        return Estimate(mean, mean, mean, x.size)
    rng = np.random.default_rng(seed)
    draws = np.stack([np.bincount(row, minlength=k) for row in rng.integers(0, k, size=(resamples, k))])  # (B, k)
    means = (draws @ sums) / (draws @ counts)  # (B,)
    lo, hi = np.quantile(means, [0.5 - level / 2.0, 0.5 + level / 2.0])
    return Estimate(mean, float(lo), float(hi), x.size)


def empirical_cdf(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sorted finite values x (m,) and F(x) = (1..m) / m."""
    x = np.sort(np.asarray(values, dtype=float)[np.isfinite(values)])
    return x, np.arange(1, x.size + 1) / max(x.size, 1)
