"""State estimation from the observed past (mairl.estimate): the MAP double-integrator track and its fit."""

import numpy as np
import pytest

from mairl.data.windows import Window
from mairl.estimate import TrackFilter, smoother_weights
from mairl.types import Observation

DT = 0.4


def _obs(xy: np.ndarray) -> Observation:
    return Observation(xy=xy, dt=DT, agent=np.arange(xy.shape[0]))


@pytest.mark.parametrize("lam", [1e-3, 1.0, 1e3])
def test_smoother_is_exact_on_constant_velocity_tracks(lam):
    # Zero acceleration fits the positions exactly at zero penalty, so every lam returns the true state.
    t = np.arange(8) * DT
    p0, v = np.array([1.0, -2.0]), np.array([1.3, 0.4])
    xy = (p0 + t[:, None] * v)[None]
    pos, vel = TrackFilter(lam).state(_obs(xy))
    np.testing.assert_allclose(pos, xy[:, -1], atol=1e-9)
    np.testing.assert_allclose(vel, v[None], atol=1e-9)


def test_smoother_weights_are_translation_invariant_and_reproduce_lines():
    f_p, f_v = smoother_weights(8, 0.3, DT)
    t = np.arange(8) * DT
    assert f_p.sum() == pytest.approx(1.0, abs=1e-10)  # a shifted track shifts the position estimate
    assert f_v.sum() == pytest.approx(0.0, abs=1e-10)  # ... and leaves the velocity unchanged
    assert f_v @ t == pytest.approx(1.0, abs=1e-10)  # slope of a line


def test_heavy_smoothing_tends_to_the_least_squares_line():
    rng = np.random.default_rng(0)
    xy = rng.normal(size=(3, 8, 2))
    pos, vel = TrackFilter(1e9).state(_obs(xy))
    t = np.arange(8) * DT
    a = np.stack([np.ones(8), t], axis=1)
    coef = np.linalg.lstsq(a, xy.transpose(1, 0, 2).reshape(8, -1), rcond=None)[0].reshape(2, 3, 2)
    np.testing.assert_allclose(vel, coef[1], atol=1e-5)
    np.testing.assert_allclose(pos, coef[0] + t[-1] * coef[1], atol=1e-5)


def test_raw_filter_is_the_last_step_estimate():
    xy = np.random.default_rng(1).normal(size=(2, 8, 2))
    obs = _obs(xy)
    pos, vel = TrackFilter().state(obs)
    np.testing.assert_array_equal(pos, obs.position)
    np.testing.assert_array_equal(vel, obs.last_velocity)


def _windows(noise: float, speed_ratio: float, seed: int, turn: float = 0.0, n: int = 30) -> list[Window]:
    """Windows of 3 agents walking at 1-1.5 m/s; at the present they scale their speed by speed_ratio and turn at
    ``turn`` rad/s throughout; positions carry N(0, noise^2) measurement noise."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        xy = np.empty((3, 20, 2))
        for i in range(3):
            heading = rng.uniform(0, 2 * np.pi)
            speed = rng.uniform(1.0, 1.5)
            p = rng.uniform(-5, 5, 2)
            for s in range(20):
                xy[i, s] = p
                spd = speed * (speed_ratio if s >= 7 else 1.0)
                heading += turn * DT
                p = p + DT * spd * np.array([np.cos(heading), np.sin(heading)])
        xy += rng.normal(0.0, noise, xy.shape)
        out.append(Window(xy=xy, agent=np.arange(3), frame=np.arange(20) * 10, dt=DT, n_obs=8, source=f"syn{k}"))
    return out


@pytest.mark.parametrize("gain", ["lsq", "ade"])
def test_fit_recovers_the_speed_gain_of_decelerating_walkers(gain):
    # Straight, noise-free pasts are exactly linear, so every lam gives the true velocity; the future runs at
    # 0.8 of it from the first predicted step on, so both the least-squares and the error-minimising gain are 0.8.
    filt = TrackFilter.fit(_windows(noise=0.0, speed_ratio=0.8, seed=0), gain=gain)
    assert filt.speed_gain == pytest.approx(0.8, abs=1e-4)


def test_fit_smooths_noisy_tracks_and_not_clean_turning_ones():
    noisy = TrackFilter.fit(_windows(noise=0.15, speed_ratio=1.0, seed=1))
    turning = TrackFilter.fit(_windows(noise=0.0, speed_ratio=1.0, seed=2, turn=0.5))
    assert noisy.smoothing is not None and noisy.smoothing >= 1.0
    assert turning.smoothing is None or turning.smoothing <= 1e-2
    # and the fitted filter beats the raw estimate on fresh noisy windows
    test = _windows(noise=0.15, speed_ratio=1.0, seed=3)

    def err(f):
        return np.mean([np.linalg.norm(f.extrapolate(w.observation, w.n_pred) - w.future, axis=-1).mean()
                        for w in test])

    assert err(noisy) < 0.8 * err(TrackFilter())


def test_bad_arguments_are_named():
    with pytest.raises(ValueError, match="smoothing"):
        TrackFilter(0.0)
    with pytest.raises(ValueError, match="speed_gain"):
        TrackFilter(None, -1.0)
    with pytest.raises(ValueError, match="no training windows"):
        TrackFilter.fit([])
    with pytest.raises(ValueError, match="gain"):
        TrackFilter.fit(_windows(0.0, 1.0, seed=0, n=1), gain="median")
