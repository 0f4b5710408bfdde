"""The simulator calibration of the mairl forecaster's mean (``sim_mean_gain``): the game's nominal trajectory
toward a goal extrapolated 4.8 s ahead runs ahead of a walker who keeps its speed (the stage goal cost pulls it
forward), which the simulated crowd's walkers do; per-lead least-squares gains of the forecast's displacement,
fitted on simulated episodes (experiments/calibrate_sim_cov.py), take that out. Before, in the planner campaign
the mairl forecaster's ADE over the first 1 s was 0.116 m against constant velocity's 0.028."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from experiments import calibrate_sim_cov
from mairl.population import shipped_weights_path
from mairl.predictors.game import MAIRLPredictor, ls_displacement_gains
from mairl.types import Observation

needs_weights = pytest.mark.skipif(not shipped_weights_path().is_file(), reason="the shipped weights file is absent")


def test_least_squares_gains_recover_a_known_gain_and_are_one_without_displacement() -> None:
    rng = np.random.default_rng(0)
    d = rng.normal(size=(500, 3, 2))
    d[:, 2] = 0.0  # a lead without displacement
    g = np.array([0.8, 1.1, 0.5])
    noise = rng.normal(size=d.shape)
    noise -= np.einsum("nhi,nhi->nh", noise, d)[..., None] * d / np.maximum(
        np.einsum("nhi,nhi->nh", d, d), 1e-12)[..., None]  # orthogonal to d: least squares sees only the gain
    np.testing.assert_allclose(ls_displacement_gains(d, g[None, :, None] * d + noise), [0.8, 1.1, 1.0], atol=1e-12)


def _lone_walkers(speed: float) -> Observation:
    t = np.arange(8) * 0.4
    xy = np.stack([np.stack([speed * t, 0.0 * t], -1), np.stack([speed * t, 20.0 + 0.0 * t], -1)])
    return Observation(xy=xy, dt=0.4, agent=np.array([0, 1]))


@needs_weights
def test_the_gain_scales_the_displacement_from_the_present_position_and_leaves_the_covariance() -> None:
    raw = MAIRLPredictor.with_default_weights(calibration="simulated")
    raw = dataclasses.replace(raw, mean_gain=None)
    gained = dataclasses.replace(raw, mean_gain=np.array([0.5, 0.9]))  # beyond lead 2 the last gain
    obs = _lone_walkers(1.3)
    a, b = raw.predict(obs, 12, np.random.default_rng(0)), gained.predict(obs, 12, np.random.default_rng(0))
    present = obs.xy[:, -1][:, None, :]
    g = np.array([0.5] + [0.9] * 11)
    np.testing.assert_allclose(b.mean, present + g[None, :, None] * (a.mean - present), atol=1e-12)
    np.testing.assert_array_equal(a.cov, b.cov)


@needs_weights
def test_the_shipped_gains_bring_a_lone_walkers_forecast_to_its_constant_speed() -> None:
    """A lone walker at 1.3 m/s in a straight line keeps its speed in the simulator (the crowd's lookahead goal is
    placed so that it does). The uncalibrated forecast is more than 10 cm ahead of it at 1.2 s; with the shipped
    gains (fitted on whole episodes, not on this walker) its error is smaller at 0.4 s and less than half from 0.8 s
    to 2.4 s (measured: 0.016 against 0.030 m at 0.4 s, 0.034 against 0.192 at 1.2 s)."""
    prov = json.loads(shipped_weights_path().read_text())["provenance"]
    assert len(prov["sim_mean_gain"]) == 12 and all(0.5 < g < 1.5 for g in prov["sim_mean_gain"])
    obs = _lone_walkers(1.3)
    cv = obs.xy[:, -1][:, None, :] + 1.3 * 0.4 * np.arange(1, 13)[None, :, None] * np.array([1.0, 0.0])
    raw = MAIRLPredictor.with_default_weights(calibration="none").predict(obs, 12, np.random.default_rng(0))
    cal = MAIRLPredictor.with_default_weights().predict(obs, 12, np.random.default_rng(0))
    raw_err = np.linalg.norm(raw.mean[0] - cv[0], axis=-1)
    cal_err = np.linalg.norm(cal.mean[0] - cv[0], axis=-1)
    assert raw_err[2] > 0.10
    assert cal_err[0] < raw_err[0]
    assert np.all(cal_err[1:6] < 0.5 * raw_err[1:6])


def test_the_calibration_fits_the_gain_first_and_the_scales_on_the_gained_residuals() -> None:
    """Synthetic pairs: realized displacement = 0.9 d exactly plus along-track noise of known variance; the fitted
    gain is 0.9 and the along scale is the noise variance over the forecast variance."""
    rng = np.random.default_rng(1)
    n = 4000
    d = np.zeros((n, 2))
    d[:, 0] = 1.0 + rng.random(n)  # moving along +x
    r = 0.9 * d
    r[:, 0] += rng.choice([-0.2, 0.2], size=n)  # E[e^2] = 0.04 along, 0 across
    frame = np.broadcast_to(np.eye(2), (n, 2, 2)).copy()
    cov = np.broadcast_to(0.01 * np.eye(2), (n, 2, 2)).copy()
    samples = [{"d": d, "r": r, "cov": cov, "frame": frame, "moving": np.ones(n, dtype=bool)}]
    gains, scales, counts = calibrate_sim_cov.pooled_calibration(samples)
    assert abs(gains[0] - 0.9) < 0.01  # the zero-mean noise is nearly orthogonal to d in the sum
    assert abs(scales[0, 0] - 0.04 / 0.01) < 0.1
    assert scales[1, 0] < 1e-5
    assert counts == [n, n, 0]


@needs_weights
@pytest.mark.parametrize("bad", [[], [1.0, float("nan")], [0.9, -0.1], "x"])
def test_a_bad_gain_in_the_weights_file_names_the_field(monkeypatch, bad) -> None:
    import mairl.predictors.game as game

    pop = game.load_default_population()
    prov = dict(pop.provenance or {}, sim_mean_gain=bad)
    monkeypatch.setattr(game, "load_default_population", lambda: dataclasses.replace(pop, provenance=prov))
    with pytest.raises(ValueError, match="sim_mean_gain"):
        MAIRLPredictor.with_default_weights()
    assert MAIRLPredictor.with_default_weights(calibration="recorded").mean_gain is None
