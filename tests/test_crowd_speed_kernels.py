"""The faster elementwise kernels of the crowd's games equal their direct forms to rounding: the proximity kernel's
powers by products, the softplus and sigmoid from one exponential, the time-to-collision parts with reciprocals, and
the direct call of numpy.linalg.solve's kernel in the batched LQ pass (NaN only where a system is singular)."""

import numpy as np

from mairl.features.base import DISTANCE_EPS
from mairl.features.standard import _proximity_kernel
from mairl.features.ttc import (
    TTC_GAP_SMOOTHING,
    TTC_SIGMA,
    TTC_TAU0,
    TTC_TAU_S,
    TTC_TIME_SMOOTHING,
    TTC_VELOCITY_EPS,
    _softplus,
    ttc_parts,
)
from mairl.lq import _batched_solve


def test_proximity_kernel_equals_float_powers():
    d = np.concatenate([np.linspace(-0.99 / 0.2, 50.0, 2001), [0.0, 1.0, 7.5]])
    for rate in (0.2, 0.13):
        base = rate * d + 1.0
        f, df, d2f = _proximity_kernel(d, rate)
        np.testing.assert_allclose(f, base**-10, rtol=1e-14, atol=0.0)
        np.testing.assert_allclose(df, -10.0 * rate * base**-11, rtol=1e-14, atol=0.0)
        np.testing.assert_allclose(d2f, 110.0 * rate * rate * base**-12, rtol=1e-14, atol=0.0)
    assert _proximity_kernel(np.array([0.0]))[2][0] == 4.4  # 110 a^2 at d = 0, a = 0.2, left to right


def test_softplus_and_sigmoid_equal_their_direct_forms():
    x = np.concatenate([np.linspace(-30.0, 30.0, 4001), [0.0, -1e-300, 1e-300]])
    for scale in (0.2, 0.1, 1.0):
        sp, sig = _softplus(x, scale)
        y = x / scale
        np.testing.assert_allclose(sp, scale * np.logaddexp(0.0, y), rtol=1e-14, atol=0.0)
        with np.errstate(over="ignore"):
            np.testing.assert_allclose(sig, 1.0 / (1.0 + np.exp(-y)), rtol=1e-14, atol=0.0)
        # the previous tanh form loses everything below ~1e-17 to cancellation in 1 + tanh
        np.testing.assert_allclose(sig, 0.5 * (1.0 + np.tanh(0.5 * y)), rtol=1e-14, atol=1e-16)
        assert np.all((sig > 0.0) & (sig <= 1.0))
        np.testing.assert_allclose(sig[:-3] + _softplus(-x[:-3], scale)[1], 1.0, rtol=1e-15)  # sigmoid(-y) = 1 - ..
    assert _softplus(np.array([0.0]), 0.2)[1][0] == 0.5


def _ttc_direct(dpx, dpy, dvx, dvy, contact):
    """The module docstring's formulas with direct divisions (the form before the speed work)."""
    def softplus(x, scale):
        y = x / scale
        return scale * np.logaddexp(0.0, y), 0.5 * (1.0 + np.tanh(0.5 * y))

    a = dvx * dvx + dvy * dvy + TTC_VELOCITY_EPS
    b = dpx * dvx + dpy * dvy
    t, dt_ds = softplus(-b / a, TTC_TIME_SMOOTHING)
    mx, my = dpx + t * dvx, dpy + t * dvy
    d = np.sqrt(mx * mx + my * my + DISTANCE_EPS**2)
    g, dg_dd = softplus(d - contact, TTC_GAP_SMOOTHING)
    q = t / TTC_TAU0 + 2.0 * np.log((t + TTC_TAU_S) / TTC_TAU_S) + g * g / (2.0 * TTC_SIGMA**2)
    c2 = 2.0 * b / a**2
    ds = (-dvx / a, -dvy / a, -dpx / a + c2 * dvx, -dpy / a + c2 * dvy)
    dt = [dt_ds * x for x in ds]
    ex, ey = mx / d, my / d
    edv = ex * dvx + ey * dvy
    dd = (edv * dt[0] + ex, edv * dt[1] + ey, edv * dt[2] + t * ex, edv * dt[3] + t * ey)
    k1 = 1.0 / TTC_TAU0 + 2.0 / (t + TTC_TAU_S)
    k2 = g * dg_dd / TTC_SIGMA**2
    return np.exp(-q), [k1 * dt[j] + k2 * dd[j] for j in range(4)]


def test_ttc_parts_equal_the_direct_formulas():
    rng = np.random.default_rng(3)
    z = rng.normal(scale=[3.0, 3.0, 1.5, 1.5], size=(5000, 4))
    z[:50, 2:] = 0.0  # equal velocities
    z[50:100, :2] = 0.0  # coincident
    contact = rng.uniform(0.3, 0.8, size=5000)
    e_new, dq_new = ttc_parts(*z.T, contact)
    e_ref, dq_ref = _ttc_direct(*z.T, contact)
    np.testing.assert_allclose(e_new, e_ref, rtol=1e-12, atol=0.0)
    scale = max(float(np.max(np.abs(np.stack(dq_ref)))), 1.0)
    for a, b in zip(dq_new, dq_ref, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-11, atol=1e-14 * scale)
    assert ttc_parts(*z.T, contact, derivatives=False)[1] is None


def test_batched_solve_equals_numpy_solve_and_isolates_a_singular_system():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(4, 12, 12)) + 6.0 * np.eye(12)
    b = rng.normal(size=(4, 12, 25))
    np.testing.assert_array_equal(_batched_solve(a, b), np.linalg.solve(a, b))
    a[2] = 0.0
    with np.errstate(all="ignore"):
        x = _batched_solve(a, b)
    assert np.all(np.isnan(x[2]))
    for k in (0, 1, 3):
        np.testing.assert_array_equal(x[k], np.linalg.solve(a[k], b[k]))


def _two_games():
    from mairl.features import DEFAULT_FEATURES
    from mairl.scenes import DEFAULT_THETA
    from mairl.solver import Game

    theta = np.array([[DEFAULT_THETA[f] for f in DEFAULT_FEATURES]] * 2)
    same = Game.create(dt=0.2, horizon=12, goals=[[8.0, 0.0], [8.0, 0.0]], v_pref=1.2, radii=0.3)
    apart = Game.create(dt=0.2, horizon=12, goals=[[8.0, 0.0], [0.0, 8.0]], v_pref=1.2, radii=0.3)
    x_same = np.array([[0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 1.0, 0.0]])
    x_apart = np.array([[0.0, 0.0, 1.0, 0.0], [3.0, 0.0, 0.0, 1.0]])
    return [same, apart], [x_same, x_apart], [theta, theta]


def test_batched_solve_reports_agents_it_could_not_separate_and_only_those(monkeypatch):
    # without the lateral direction at zero distance the batched quadratization cannot separate coincident agents
    # (the batch tests the last step of every game at once before the per-game test: it must not skip this one)
    import mairl.features.standard as features
    from mairl.solver import solve_games

    games, x0s, thetas = _two_games()
    ok = solve_games(games, x0s, thetas)
    assert all(s.converged and "coincident" not in s.message for s in ok)
    monkeypatch.setattr(features, "_lateral", lambda v: np.zeros_like(v))
    stuck, apart = solve_games(games, x0s, thetas)
    assert not stuck.converged and "agents 0 and 1 stay coincident at every step" in stuck.message
    assert apart.converged and "coincident" not in apart.message
    np.testing.assert_array_equal(apart.states, ok[1].states)


def test_clip_velocity_equals_its_vector_form_bit_for_bit_with_scalar_or_per_agent_limits():
    """socnav.physics.clip_velocity (component arithmetic; the contact reflex calls it with scalar limits) against
    the vector form with norms."""
    from socnav.physics import clip_velocity

    def vector_form(command, current, max_speed, max_accel, dt):
        dv = command - current
        dv_norm = np.linalg.norm(dv, axis=1)
        scale = np.where(dv_norm > max_accel * dt, max_accel * dt / np.maximum(dv_norm, 1e-12), 1.0)
        v = current + dv * scale[:, None]
        speed = np.linalg.norm(v, axis=1)
        return v * np.where(speed > max_speed, max_speed / np.maximum(speed, 1e-12), 1.0)[:, None]

    rng = np.random.default_rng(5)
    v0 = rng.normal(scale=1.2, size=(400, 2))
    want = v0 + rng.normal(scale=0.6, size=(400, 2))
    want[:20] = v0[:20]  # no change
    want[20:40] = 3.0 * v0[20:40]  # beyond the speed limit
    for max_speed, max_accel, dt in ((2.0, 3.0, 0.1), (1.5, 1.0, 0.05)):
        ref = vector_form(want, v0, np.full(400, max_speed), np.full(400, max_accel), dt)
        np.testing.assert_array_equal(clip_velocity(want, v0, max_speed, max_accel, dt), ref)
        np.testing.assert_array_equal(clip_velocity(want, v0, np.full(400, max_speed), np.full(400, max_accel), dt),
                                      ref)
