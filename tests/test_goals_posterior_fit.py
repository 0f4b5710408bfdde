"""The goal posterior's multi-start fit (issue 15, fourth pass): exact gradient, best of all starts, determinism."""

import numpy as np
import pytest

from mairl.predictors.goals import (
    POSTERIOR_BOUNDS,
    POSTERIOR_TOLERANCE,
    SelectionData,
    fit_posterior,
    posterior_nll,
    posterior_starts,
)


def synthetic_data(seed: int = 0, a: int = 60, g: int = 4, h: int = 6) -> SelectionData:
    """A agents with g goals each (the last goal missing for a third of them), a few standing."""
    rng = np.random.default_rng(seed)
    terms = rng.normal(size=(6, a, g))
    terms[2:4] = -np.abs(terms[2:4])  # log share / log distance style terms
    valid = np.ones((a, g + 1), bool)
    valid[: a // 3, -1] = False
    moving = rng.random(a) > 0.1
    m2 = rng.gamma(2.0, 1.5, size=(a, g + 1, h))
    logdet = rng.normal(-1.0, 0.3, size=(a, h))
    resid = rng.normal(size=(a, g + 1, h, 2))
    return SelectionData(terms, valid, moving, m2, logdet, resid, np.arange(a) // 3)


def test_posterior_nll_gradient_matches_finite_differences():
    data = synthetic_data()
    rng = np.random.default_rng(1)
    for _ in range(3):
        x = np.array([rng.uniform(max(lo, -3), min(hi, 3)) for lo, hi in POSTERIOR_BOUNDS])
        _, grad = posterior_nll(x, data, gradient=True)
        num = np.zeros(8)
        for i in range(8):
            e = np.zeros(8)
            e[i] = 1e-6
            num[i] = (posterior_nll(x + e, data) - posterior_nll(x - e, data)) / 2e-6
        np.testing.assert_allclose(grad, num, rtol=1e-5, atol=1e-7)


def test_fit_keeps_the_best_start_and_reports_every_start():
    data = synthetic_data(2)
    starts = posterior_starts("grid")
    post, scale, nll, grad, report = fit_posterior(data, "nll", starts)
    finals = np.array(report["posterior_start_objectives"])
    assert report["posterior_n_starts"] == len(starts) == finals.size == len(report["posterior_start_gradient_norms"])
    assert nll <= finals.min() + 1e-12  # the chosen optimum is no worse than any start's end
    assert nll == pytest.approx(finals[report["posterior_best_start"]])
    assert report["posterior_starts_at_best"] == int(np.sum(finals <= finals.min() + POSTERIOR_TOLERANCE)) >= 1
    assert np.linalg.norm(grad) < 1e-3  # a box-constrained stationary point
    assert scale == pytest.approx(np.exp(np.log(scale)))
    # no start is better than the optimum when restarted from it
    x = np.array([post.kappa, post.kappa_last, post.prior_power, post.dist_power, post.keep_bias, post.turn_weight,
                  post.local_power, np.log(scale)])
    _, _, again, _, _ = fit_posterior(data, "nll", [x])
    assert again >= nll - 1e-9


def test_fit_is_deterministic():
    data = synthetic_data(3)
    a = fit_posterior(data, "nll", posterior_starts("grid"))
    b = fit_posterior(data, "nll", posterior_starts("grid"))
    assert a[0] == b[0] and a[1] == b[1] and a[2] == b[2]
    assert a[4] == b[4]
    np.testing.assert_array_equal(a[3], b[3])


def test_grid_design_does_not_depend_on_the_seed_and_random_does():
    assert all(np.array_equal(x, y) for x, y in zip(posterior_starts("grid", 6, 0), posterior_starts("grid", 6, 9),
                                                     strict=True))
    assert not np.array_equal(posterior_starts("random", 6, 0)[-1], posterior_starts("random", 6, 9)[-1])
    assert len(posterior_starts("random", 6, 0)) == 9
    for x in posterior_starts("grid"):
        assert all(lo <= v <= hi for v, (lo, hi) in zip(x, POSTERIOR_BOUNDS, strict=True))
    with pytest.raises(ValueError, match="design"):
        posterior_starts("sobol")


def test_rows_subsample_by_window():
    data = synthetic_data()
    sub = data.rows(np.array([0, 2]))
    assert sub.valid.shape[0] == 6 and set(sub.window.tolist()) == {0, 2}
    assert sub.terms.shape == (6, 6, data.terms.shape[2])
