"""One best-of-k convention for every forecast (issue 15, fourth pass): independent draws (the headline
``min_ade_20``) and lattice draws (``min_ade_20_lattice``), a Gaussian scored as its K = 1 mixture."""

import numpy as np

from mairl.evaluate import evaluate, independent_samples, lattice_samples, score_forecast
from mairl.types import GaussianForecast, GaussianMixtureForecast
from tests.test_evaluate import straight_walkers_window, toy_scene, turning_window


def _gaussian(rng, n=50, h=12):
    mean = np.cumsum(rng.normal(0.4, 0.2, size=(n, h, 2)), axis=1)
    a = rng.normal(size=(n, 1, 2, 2)) * 0.3
    grow = (1 + np.arange(h))[None, :, None, None] ** 2 * 0.01  # uncertainty growing with lead time
    return GaussianForecast(mean, (a @ np.swapaxes(a, -1, -2) + 0.05 * np.eye(2)) * grow * 10, 0.4)


def test_gaussian_and_its_one_mode_mixture_get_identical_best_of_k_under_both_conventions():
    rng = np.random.default_rng(0)
    g = _gaussian(rng)
    m = GaussianMixtureForecast.from_gaussian(g)
    truth = g.sample(1, rng)[0]
    a = score_forecast(g, truth, np.random.default_rng(7))
    b = score_forecast(m, truth, np.random.default_rng(7))
    for field in ("min_ade", "min_fde", "min_ade_lattice", "min_fde_lattice"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
    c = score_forecast(g, truth, np.random.default_rng(7), lattice_rng=np.random.default_rng(8))
    d = score_forecast(m, truth, np.random.default_rng(7), lattice_rng=np.random.default_rng(8))
    np.testing.assert_array_equal(c.min_ade_lattice, d.min_ade_lattice)
    np.testing.assert_array_equal(c.min_ade, a.min_ade)  # the lattice stream does not touch the independent one


def test_independent_draws_of_a_gaussian_are_its_own_samples():
    g = _gaussian(np.random.default_rng(1))
    np.testing.assert_array_equal(independent_samples(GaussianMixtureForecast.from_gaussian(g), 20,
                                                      np.random.default_rng(3)),
                                  g.sample(20, np.random.default_rng(3)))


def test_independent_draws_of_a_mixture_pick_modes_independently():
    # multinomial mode counts: mean k w, variance k w (1 - w); systematic sampling would give a variance < 1/4
    n, k, w = 4000, 20, 0.3
    f = GaussianMixtureForecast(np.tile([w, 1 - w], (n, 1)), np.stack([np.zeros((n, 1, 2)), np.full((n, 1, 2), 50.0)],
                                axis=1), np.broadcast_to(np.eye(2) * 1e-4, (n, 2, 1, 2, 2)), 0.4)
    count = (independent_samples(f, k, np.random.default_rng(4))[:, :, 0, 0] < 25).sum(axis=0)  # (N,)
    assert abs(count.mean() - k * w) < 5 * np.sqrt(k * w * (1 - w) / n)
    assert abs(count.var() / (k * w * (1 - w)) - 1) < 0.1
    lat = (lattice_samples(f, k, np.random.default_rng(4))[:, :, 0, 0] < 25).sum(axis=0)
    assert set(np.unique(lat)) <= {6}  # k w = 6 exactly: systematic sampling gives every agent 6


def test_lattice_draws_are_never_worse_in_expectation_on_a_gaussian():
    # Truth drawn from the forecast (calibrated) and from a biased, too narrow version of it; 30 repetitions of
    # 50 agents with fixed seeds. The lattice must be better on average by more than 3 standard errors of the
    # paired difference (the margin stated: a one-sided 3-sigma test, error probability ~1e-3 if it were not).
    rng = np.random.default_rng(11)
    for bias, narrow in ((0.0, 1.0), (0.5, 0.5)):
        diff_ade, diff_fde = [], []
        for _ in range(30):
            g = _gaussian(rng)
            truth = GaussianForecast(g.mean + bias, g.cov / narrow, g.dt).sample(1, rng)[0]
            s = score_forecast(g, truth, rng)
            diff_ade.append(np.mean(s.min_ade_lattice - s.min_ade))
            diff_fde.append(np.mean(s.min_fde_lattice - s.min_fde))
        for diff in (np.array(diff_ade), np.array(diff_fde)):
            assert diff.mean() + 3 * diff.std(ddof=1) / np.sqrt(diff.size) < 0


def test_best_of_k_is_deterministic_and_both_columns_reported():
    scenes = [toy_scene("straight", [straight_walkers_window(3)]), toy_scene("turn", [turning_window()])]
    a = evaluate(["cv"], scenes, seed=2).results()
    b = evaluate(["cv"], scenes, seed=2).results()
    assert a == b
    for scene in ("straight", "turn", "mean"):
        row = a["cv"][scene]
        assert {"min_ade_20", "min_fde_20", "min_ade_20_lattice", "min_fde_20_lattice"} <= set(row)
        assert 0 <= row["min_ade_20_lattice"] < np.inf and 0 <= row["min_fde_20_lattice"] < np.inf
