"""Statistics of results: Wilson intervals against known values, bootstrap intervals of constants and of means,
paired differences."""

from __future__ import annotations

import numpy as np
import pytest

from socnav.stats import bootstrap_ci, cluster_bootstrap_ci, empirical_cdf, paired_difference, wilson_interval


def test_wilson_interval_of_8_in_10_is_the_textbook_value() -> None:
    e = wilson_interval(8, 10)
    assert e.value == 0.8 and e.n == 10
    assert e.lo == pytest.approx(0.4902, abs=5e-4) and e.hi == pytest.approx(0.9433, abs=5e-4)


def test_wilson_interval_stays_in_the_unit_interval_at_zero_and_all() -> None:
    none, every = wilson_interval(0, 20), wilson_interval(20, 20)
    assert none.lo == 0.0 and 0.0 < none.hi < 0.2 and every.hi == 1.0 and 0.8 < every.lo < 1.0
    assert none.hi == pytest.approx(1.0 - every.lo)  # symmetric
    assert wilson_interval(1, 2, level=0.5).hi < wilson_interval(1, 2, level=0.99).hi  # wider at higher level
    with pytest.raises(ValueError, match="0 <= k <= n"):
        wilson_interval(3, 2)


def test_bootstrap_of_a_constant_has_zero_width_and_is_reproducible_from_its_seed() -> None:
    e = bootstrap_ci(np.full(30, 2.5))
    assert (e.value, e.lo, e.hi) == (2.5, 2.5, 2.5)
    x = np.random.default_rng(3).normal(10.0, 2.0, 200)
    a, b, c = bootstrap_ci(x, seed=1), bootstrap_ci(x, seed=1), bootstrap_ci(x, seed=2)
    assert (a.lo, a.hi) == (b.lo, b.hi) and (a.lo, a.hi) != (c.lo, c.hi)
    # the mean's interval: about +-1.96 sigma / sqrt(n) around the sample mean
    assert a.lo < x.mean() < a.hi
    assert a.hi - a.lo == pytest.approx(2 * 1.96 * x.std() / np.sqrt(x.size), rel=0.15)
    assert np.isnan(bootstrap_ci(np.array([])).value)
    with pytest.raises(ValueError, match="finite"):
        bootstrap_ci(np.array([1.0, np.inf]))


def test_paired_difference_of_identical_runs_is_exactly_zero_and_of_a_shift_is_the_shift() -> None:
    a = np.random.default_rng(0).uniform(0.0, 5.0, 40)
    same = paired_difference(a, a.copy())
    assert (same.value, same.lo, same.hi, same.n) == (0.0, 0.0, 0.0, 40)
    shifted = paired_difference(a + 0.5, a)
    assert shifted.value == pytest.approx(0.5) and shifted.hi - shifted.lo < 1e-9
    # pairing removes the between-episode spread that an unpaired comparison would keep
    noisy = a + 0.5 + np.random.default_rng(1).normal(0.0, 0.05, a.size)
    d = paired_difference(noisy, a)
    assert d.lo < 0.5 < d.hi and d.hi - d.lo < 0.1
    with pytest.raises(ValueError, match="same length"):
        paired_difference(a, a[:3])


def test_empirical_cdf_ignores_non_finite_values() -> None:
    x, f = empirical_cdf(np.array([3.0, np.nan, 1.0, 2.0]))
    assert x.tolist() == [1.0, 2.0, 3.0] and f.tolist() == pytest.approx([1 / 3, 2 / 3, 1.0])


def test_cluster_bootstrap_resamples_whole_clusters() -> None:
    # Two equal clusters with means 0 and 1: the resampled mean is 0, 1/2 or 1 with probabilities 1/4, 1/2, 1/4.
    values = np.array([0.0, 0.0, 0.0, 1.0, 1.0, 1.0])
    clusters = np.array(["a", "a", "a", "b", "b", "b"])
    e = cluster_bootstrap_ci(values, clusters, resamples=4000, seed=3)
    assert (e.value, e.lo, e.hi, e.n) == (0.5, 0.0, 1.0, 6)
    # Clusters with the same mean give a zero-width interval although the values vary; one cluster as well.
    same = cluster_bootstrap_ci(np.array([0.0, 1.0, 0.0, 1.0]), np.array([1, 1, 2, 2]), resamples=500)
    assert (same.lo, same.hi) == (0.5, 0.5)
    one = cluster_bootstrap_ci(np.array([0.0, 1.0]), np.array([7, 7]))
    assert (one.value, one.lo, one.hi) == (0.5, 0.5, 0.5)
    with pytest.raises(ValueError, match="values and clusters must have the same length"):
        cluster_bootstrap_ci(values, clusters[:2])
