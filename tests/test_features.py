"""Cost features: finite-difference gradients, exact Hessians, PSD Gauss-Newton Hessians, vectorization."""

import numpy as np
import pytest

from mairl.features import FEATURES, FeatureParams, get_feature, register_feature


def _params(rng, n=3):
    return FeatureParams.create(rng.normal(size=(n, 2)) * 3, rng.uniform(1.0, 1.5, n), rng.uniform(0.2, 0.4, n))


def _inputs(rng, n=3, lead=(4,)):
    x = rng.normal(size=lead + (n, 4)) * np.array([2.0, 2.0, 1.0, 1.0])
    u = rng.normal(size=lead + (n, 2))
    return x, u


def _numeric_grad(fun, arr, eps=1e-6):
    """Central differences of fun(arr) (..., N) with respect to arr (..., N, k) -> (..., N, N, k)."""
    out = np.zeros(fun(arr).shape + arr.shape[-2:])
    for k in range(arr.shape[-2]):
        for a in range(arr.shape[-1]):
            hi, lo = arr.copy(), arr.copy()
            hi[..., k, a] += eps
            lo[..., k, a] -= eps
            out[..., k, a] = (fun(hi) - fun(lo)) / (2 * eps)
    return out


@pytest.mark.parametrize("name", sorted(FEATURES))
def test_gradient_matches_finite_differences(name):
    rng = np.random.default_rng(1)
    feat, params = get_feature(name), _params(rng)
    x, u = _inputs(rng)
    terms = feat(x, u, params)
    if feat.kind == "state":
        num = _numeric_grad(lambda z: feat(z, u, params).value, x)
        np.testing.assert_allclose(terms.grad_x, num, atol=1e-6)
    else:
        num = _numeric_grad(lambda z: feat(x, z, params).value, u)
        np.testing.assert_allclose(terms.grad_u, num, atol=1e-6)


@pytest.mark.parametrize("name", sorted(FEATURES))
def test_exact_hessian_matches_finite_differences_of_the_gradient(name):
    rng = np.random.default_rng(2)
    feat, params = get_feature(name), _params(rng)
    x, u = _inputs(rng)
    terms = feat(x, u, params, exact_hessian=True)
    n = x.shape[-2]
    if feat.kind == "state":
        num = np.stack([_numeric_grad(lambda z, k=k, a=a: feat(z, u, params).grad_x[..., k, a], x)
                        for k in range(n) for a in range(4)], axis=-3)  # (..., N, N*4, N, 4)
        np.testing.assert_allclose(terms.hess_x.reshape(num.shape), num, atol=1e-5)
    else:
        num = np.stack([_numeric_grad(lambda z, j=j, a=a: feat(x, z, params).grad_u[..., j, a], u)
                        for j in range(n) for a in range(2)], axis=-3)  # (..., N, N*2, N, 2)
        num = num.reshape(num.shape[:-3] + (n, 2, n, 2))  # (..., i, j, a, k, b)
        np.testing.assert_allclose(terms.hess_u, np.einsum("...ijajb->...ijab", num), atol=1e-5)


@pytest.mark.parametrize("name", sorted(FEATURES))
def test_gauss_newton_hessian_is_positive_semidefinite(name):
    rng = np.random.default_rng(3)
    feat, params = get_feature(name), _params(rng, n=4)
    x, u = _inputs(rng, n=4, lead=(6,))
    terms = feat(x, u, params)
    if feat.kind == "state":
        hess = terms.hess_x.reshape(6, 4, 16, 16)
    else:
        hess = terms.hess_u
    np.testing.assert_allclose(hess, np.swapaxes(hess, -1, -2), atol=1e-12)
    assert np.linalg.eigvalsh(hess).min() >= -1e-10


def test_exact_proximity_hessian_is_indefinite_where_gauss_newton_is_not():
    params = FeatureParams.create([[5.0, 0.0], [-5.0, 0.0]], 1.3, 0.3)
    x = np.array([[0.0, 0.0, 1.0, 0.0], [1.0, 0.2, -1.0, 0.0]])
    feat = get_feature("proximity")
    exact = feat(x, None, params, exact_hessian=True).hess_x.reshape(2, 8, 8)
    gn = feat(x, None, params).hess_x.reshape(2, 8, 8)
    assert np.linalg.eigvalsh(exact[0]).min() < -1e-3
    assert np.linalg.eigvalsh(gn[0]).min() >= -1e-12


@pytest.mark.parametrize("name", sorted(FEATURES))
def test_features_vectorize_over_leading_axes(name):
    rng = np.random.default_rng(4)
    feat, params = get_feature(name), _params(rng)
    x, u = _inputs(rng, lead=(2, 3))
    batched = feat(x, u, params)
    for a in range(2):
        for b in range(3):
            single = feat(x[a, b], u[a, b], params)
            np.testing.assert_allclose(batched.value[a, b], single.value, atol=1e-14)
            if feat.kind == "state":
                np.testing.assert_allclose(batched.hess_x[a, b], single.hess_x, atol=1e-14)


def test_feature_values_are_the_formulas():
    params = FeatureParams.create([[3.0, 4.0], [0.0, 0.0]], [1.0, 2.0], [0.25, 0.5])
    x = np.array([[0.0, 0.0, 0.6, 0.8], [3.75, 0.0, 0.0, 0.0]])
    u = np.array([[1.0, 2.0], [0.0, -3.0]])
    np.testing.assert_allclose(get_feature("goal")(x, u, params).value, [25.0, 3.75**2])
    np.testing.assert_allclose(get_feature("speed")(x, u, params).value, [0.0, 4.0], atol=1e-5)  # eps-smoothed
    np.testing.assert_allclose(get_feature("effort")(x, u, params).value, [5.0, 9.0])
    # centres 3.75 m apart, radii 0.25 + 0.5: surface distance 3 m, f = (0.2 * 3 + 1)^-10.
    np.testing.assert_allclose(get_feature("proximity")(x, u, params).value, [1.6**-10, 1.6**-10], rtol=1e-9)
    short = FeatureParams.create(params.goals, params.v_pref, params.radii, proximity_rate=1.0)  # (3 + 1)^-10
    np.testing.assert_allclose(get_feature("proximity")(x, u, short).value, [4.0**-10, 4.0**-10], rtol=1e-9)


def test_short_range_proximity_kernel_has_correct_derivatives():
    rng = np.random.default_rng(5)
    p = _params(rng)
    params = FeatureParams.create(p.goals, p.v_pref, p.radii, proximity_rate=1.0)
    x = rng.normal(size=(4, 3, 4)) * np.array([1.0, 1.0, 1.0, 1.0])  # centres ~1 m apart: the kernel's range
    feat = get_feature("proximity")
    num = _numeric_grad(lambda z: feat(z, None, params).value, x)
    np.testing.assert_allclose(feat(x, None, params).grad_x, num, atol=1e-6)
    exact = feat(x, None, params, exact_hessian=True).hess_x
    num_h = np.stack([_numeric_grad(lambda z, k=k, a=a: feat(z, None, params).grad_x[..., k, a], x)
                      for k in range(3) for a in range(4)], axis=-3)
    np.testing.assert_allclose(exact.reshape(num_h.shape), num_h, atol=1e-5)
    with pytest.raises(ValueError, match="proximity_rate"):
        FeatureParams.create(p.goals, p.v_pref, p.radii, proximity_rate=0.0)
    with pytest.raises(ValueError, match="singular for overlapping discs"):
        FeatureParams.create(p.goals, p.v_pref, 0.25, proximity_rate=2.0)  # 2 x 0.5 m = 1: pole at full overlap


def test_pair_weights_switch_avoidance_off_one_way():
    weights = np.array([[0.0, 0.0], [1.0, 0.0]])  # agent 0 ignores agent 1; agent 1 avoids agent 0
    params = FeatureParams.create([[0.0, 0.0], [0.0, 0.0]], 1.0, 0.3, pair_weights=weights)
    x = np.array([[0.0, 0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]])
    terms = get_feature("proximity")(x, None, params)
    assert terms.value[0] == 0.0 and terms.value[1] > 0.0
    assert np.all(terms.grad_x[0] == 0.0)


def test_unknown_and_duplicate_features_are_errors():
    with pytest.raises(ValueError, match="registered: effort, goal, .*proximity, speed"):
        get_feature("comfort")
    with pytest.raises(ValueError, match="already registered"):
        register_feature(get_feature("goal"))


def test_obstacles_enter_proximity_with_correct_derivatives():
    rng = np.random.default_rng(11)
    T1, n, k = 5, 2, 3
    obstacles = rng.normal(size=(T1, k, 2)) * 2
    params = FeatureParams.create(rng.normal(size=(n, 2)), 1.3, 0.3, obstacles=obstacles, obstacle_radii=0.25)
    x = rng.normal(size=(T1, n, 4)) * 2
    feat = get_feature("proximity")
    terms = feat(x, None, params, exact_hessian=True)
    num = _numeric_grad(lambda z: feat(z, None, params).value, x)
    np.testing.assert_allclose(terms.grad_x, num, atol=1e-6)
    numh = np.stack([_numeric_grad(lambda z, j=j, a=a: feat(z, None, params).grad_x[..., j, a], x)
                     for j in range(n) for a in range(4)], axis=-3)
    np.testing.assert_allclose(terms.hess_x.reshape(numh.shape), numh, atol=1e-5)
    # The obstacle value is the kernel of the surface distance.
    alone = FeatureParams.create(params.goals, 1.3, 0.3, pair_weights=np.zeros((n, n)), obstacles=obstacles[:, :1],
                                 obstacle_radii=0.25)
    d = np.linalg.norm(x[..., :2] - obstacles[:, None, 0], axis=-1) - 0.55
    np.testing.assert_allclose(feat(x, None, alone).value, (0.2 * d + 1) ** -10, rtol=1e-9)
    assert np.linalg.eigvalsh(feat(x, None, params).hess_x.reshape(T1, n, 4 * n, 4 * n)).min() >= -1e-10


def test_the_papers_kernel_constants_are_exact_at_the_default_rate():
    """At contact (d = 0) the kernel (0.2 d + 1)^-10 has f = 1, f' = -2 and f'' = 4.4 exactly: the constants the
    shipped weights were fitted with (one ulp off in f'' changes a refit's proximity weight by about 1 %)."""
    from mairl.features import _proximity_kernel

    f, df, d2f = _proximity_kernel(np.array([0.0]))
    assert (f[0], df[0], d2f[0]) == (1.0, -2.0, 4.4)
