"""The game predictors (mairl, maxent): grouping, goals from the past, fitting and the mairl fit command."""

import json
from dataclasses import replace

import numpy as np
import pytest

from mairl.cli import main as mairl_main
from mairl.estimate import TrackFilter
from mairl.population import WeightPopulation
from mairl.predictors.game import (
    GamePredictor,
    GamePredictorConfig,
    MAIRLPredictor,
    companion_pair_weights,
    infer_start,
)
from mairl.types import Observation


def test_start_state_and_goal_come_from_the_observed_past():
    xy = np.stack([np.stack([np.arange(8) * 0.5, np.full(8, 2.0)], -1)])  # 1.25 m/s along x at dt 0.4
    obs = Observation(xy=xy, dt=0.4, agent=np.array([7]))
    x0, goals, vpref = infer_start(obs, 12, GamePredictorConfig())
    np.testing.assert_allclose(x0, [[3.5, 2.0, 1.25, 0.0]])
    np.testing.assert_allclose(goals, [[3.5 + 12 * 0.4 * 1.25, 2.0]])
    np.testing.assert_allclose(vpref, [1.25])


def test_fitted_track_sets_start_goal_and_speed():
    # A straight 1.25 m/s walker with a speed gain of 0.8: start at the estimate with 0.8 of its velocity, goal at
    # 0.8 of the constant-velocity distance, preferred speed 1.0 m/s.
    xy = np.stack([np.stack([np.arange(8) * 0.5, np.full(8, 2.0)], -1)])
    obs = Observation(xy=xy, dt=0.4, agent=np.array([7]))
    x0, goals, vpref = infer_start(obs, 12, GamePredictorConfig(), TrackFilter(1.0, 0.8))
    np.testing.assert_allclose(x0, [[3.5, 2.0, 1.0, 0.0]], atol=1e-9)
    np.testing.assert_allclose(goals, [[3.5 + 12 * 0.4 * 1.0, 2.0]], atol=1e-9)
    np.testing.assert_allclose(vpref, [1.0])


def test_companions_do_not_avoid_each_other():
    cfg = GamePredictorConfig(companion_distance=1.5, companion_speed=0.3)
    x0 = np.array([[0.0, 0.0, 1.2, 0.0],    # 0 and 1 walk side by side, 0.8 m apart
                   [0.0, 0.8, 1.3, 0.0],
                   [3.0, 0.4, -1.2, 0.0],   # 2 comes head-on, 3 m away
                   [0.5, -0.5, -1.2, 0.0]])  # 3 is close to 0 but walks the other way
    w = companion_pair_weights(x0, cfg)
    np.testing.assert_array_equal(w, w.T)
    assert w[0, 1] == 0.0 and np.all(np.diag(w) == 0.0)
    assert w[0, 2] == 1.0 and w[0, 3] == 1.0 and w[2, 3] == 1.0
    assert np.all(companion_pair_weights(x0, GamePredictorConfig(companion_distance=0.0)) == 1.0 - np.eye(4))


def test_covariance_scales_apply_in_each_agents_track_frame():
    # Agent 0 walks along +y, agent 1 stands. Raw covariance I; along-track scale 4, across 1, standing 9.
    xy = np.array([[[0.0, 0.4 * k] for k in range(8)], [[5.0, 5.0]] * 8])  # 1 m/s along +y; standing
    obs = Observation(xy=xy, dt=0.4, agent=np.array([0, 1]))
    horizon = 3
    scale = np.array([[4.0] * horizon, [1.0] * horizon, [9.0] * horizon])
    model = MAIRLPredictor(weights=np.ones(4), cov_scale=scale, track=TrackFilter())
    cov = np.broadcast_to(np.eye(2), (2, horizon, 2, 2)).copy()
    out = model._scaled_cov(obs, cov, horizon)
    np.testing.assert_allclose(out[0], np.broadcast_to(np.diag([1.0, 4.0]), (horizon, 2, 2)), atol=1e-12)
    np.testing.assert_allclose(out[1], np.broadcast_to(9.0 * np.eye(2), (horizon, 2, 2)), atol=1e-12)
    # an isotropic (1-D) scale, as in the shipped weights, multiplies every block
    iso = MAIRLPredictor(weights=np.ones(4), cov_scale=np.array([2.0]), track=TrackFilter())
    np.testing.assert_allclose(iso._scaled_cov(obs, cov, horizon), 2.0 * cov)


def _straight_walkers(path, n_frames=40, seed=0, noise=0.0):
    """Standard-format file: four pedestrians walking straight lines at 1.2-1.4 m/s, 10 frame ids per 0.4 s,
    positions with N(0, noise^2) tracking noise."""
    rng = np.random.default_rng(seed)
    rows = []
    for ped in range(4):
        p0 = rng.uniform(-5, 5, 2)
        v = rng.normal(size=2)
        v *= rng.uniform(1.2, 1.4) / np.linalg.norm(v)
        for k in range(n_frames):
            x, y = p0 + 0.4 * k * v + rng.normal(0.0, noise, 2)
            rows.append((10 * k, ped, x, y))
    rows.sort()
    path.write_text("".join(f"{f}\t{p}\t{x:.4f}\t{y:.4f}\n" for f, p, x, y in rows))


@pytest.fixture(scope="module")
def walkers(tmp_path_factory):
    d = tmp_path_factory.mktemp("walkers")
    _straight_walkers(d / "train.txt", seed=1)
    _straight_walkers(d / "test.txt", seed=2)
    return d


def test_mairl_fit_writes_weights_with_provenance(walkers, tmp_path):
    out = tmp_path / "w.json"
    assert mairl_main(["fit", "--dataset", "sgan", "--train", str(walkers / "train.txt"), "--test",
                       str(walkers / "test.txt"), "--out", str(out)]) == 0
    data = json.loads(out.read_text())
    prov = data["provenance"]
    assert prov["predictor"] == "mairl" and prov["train_windows"] > 0
    assert str(walkers / "train.txt") in prov["data_files_md5"]
    assert "test.txt" not in " ".join(prov["data_files_md5"])  # never fitted on test data
    pop = WeightPopulation.load(out)
    assert pop.features == ("goal", "speed", "effort", "proximity")
    assert np.all(pop.median > 0)


def test_mairl_fit_can_use_the_shipped_settings(walkers, tmp_path):
    out = tmp_path / "w.json"
    assert mairl_main(["fit", "--dataset", "sgan", "--train", str(walkers / "train.txt"), "--test",
                       str(walkers / "test.txt"), "--settings", "shipped", "--out", str(out)]) == 0
    prov = json.loads(out.read_text())["provenance"]
    assert "--settings shipped" in prov["command"]
    assert "terminal_goal_scale=5.0" in prov["config"] and "fit_track=False" in prov["config"]
    assert prov["track"] == {"smoothing": None, "speed_gain": 1.0}


def test_fitted_predictor_follows_straight_walkers(walkers):
    from mairl.data import standard_split

    split = standard_split("walkers", walkers / "train.txt", walkers / "test.txt")
    cfg = GamePredictorConfig(fit_windows=10, fit_agents=2, calibration_windows=10)
    model = MAIRLPredictor(config=cfg).fit(split.train.windows)
    w = split.test.windows[0]
    fc = model.predict(w.observation, w.n_pred, np.random.default_rng(0))
    err = np.linalg.norm(fc.mean - w.future, axis=-1)
    assert err.mean() < 0.3  # straight lines are predicted straight (up to the avoidance of distant others)
    assert np.all(np.linalg.eigvalsh(fc.cov) > 0)


def test_fitted_track_filter_beats_the_raw_estimate_on_noisy_tracks(tmp_path):
    # With 0.1 m of tracking noise the fitted predictor smooths the past; constant velocity from the last
    # difference (cv) amplifies the noise by 12 steps.
    from mairl.data import standard_split
    from mairl.predictors.cv import ConstantVelocity

    for name, seed in (("train", 3), ("test", 4)):
        _straight_walkers(tmp_path / f"{name}.txt", n_frames=60, seed=seed, noise=0.1)
    split = standard_split("noisy", tmp_path / "train.txt", tmp_path / "test.txt")
    cfg = GamePredictorConfig(fit_windows=10, fit_agents=0, calibration_windows=10)
    model = MAIRLPredictor(config=cfg).fit(split.train.windows)
    cv = ConstantVelocity().fit(split.train.windows)
    assert model.track.smoothing is not None and model.track.smoothing >= 1.0
    rng = np.random.default_rng(0)

    def ade(p):
        return np.mean([np.linalg.norm(p.predict(w.observation, w.n_pred, rng).mean - w.future, axis=-1).mean()
                        for w in split.test.windows])

    assert ade(model) < 0.7 * ade(cv)


def test_shipped_weights_load_for_both_predictors():
    joint = MAIRLPredictor.with_default_weights()
    single = GamePredictor.with_default_weights()
    assert joint.fitted and joint.joint
    from mairl.predictors.game import MaxEntPredictor

    assert not MaxEntPredictor.with_default_weights().joint
    assert single.weights.shape == (4,)
    # the shipped weights are used with the settings they were fitted with
    from mairl.predictors.game import SHIPPED_CONFIG

    recorded = joint.population.provenance["config"]
    for name in ("min_speed", "terminal_goal_scale", "max_game_size", "group_radius"):
        assert f"{name}={getattr(SHIPPED_CONFIG, name)!r}" in recorded
    assert "companion" not in recorded and SHIPPED_CONFIG.companion_distance == 0.0  # fitted before companions


def _adapting_predictor(spread=0.5):
    pop = WeightPopulation.default()
    pop = WeightPopulation(pop.features, pop.log_mean, spread**2 * np.eye(len(pop.features)))
    cfg = GamePredictorConfig()
    return MAIRLPredictor(config=cfg, weights=pop.median, population=pop, cov_scale=np.ones(1), track=TrackFilter())


def test_past_demonstrations_replay_the_observed_steps():
    rng = np.random.default_rng(3)
    xy = np.cumsum(rng.normal(0.5, 0.1, (3, 8, 2)), axis=1)  # (3, 8, 2) three wandering walkers
    xy[1] = 8.0 - xy[1]  # walks toward agent 0: not a companion
    xy[2] += 40.0  # far from the others
    obs = Observation(xy=xy, dt=0.4, agent=np.array([1, 2, 3]))
    demos = _adapting_predictor().past_demonstrations(obs)
    for i, demo in enumerate(demos):
        assert demo.game.horizon == 6 and demo.game.num_agents == 1 and demo.roles.tolist() == [i]
        np.testing.assert_allclose(demo.states[:, 0, :2], xy[i, 1:])  # the observed positions
        v1 = (xy[i, 1] - xy[i, 0]) / 0.4
        np.testing.assert_allclose(demo.states[0, 0, 2:], v1)  # started from the first backward difference
        np.testing.assert_allclose(demo.states[1:, 0, 2:], demo.states[:-1, 0, 2:] + 0.4 * demo.controls[:, 0])
        np.testing.assert_allclose(demo.game.params.goals[0], xy[i, 1] + 6 * 0.4 * v1)  # aimed from the heading
    np.testing.assert_allclose(demos[0].game.params.obstacles[:, 0], xy[1, 1:])  # the neighbour's observed path
    assert demos[2].game.params.obstacles is None  # nobody near


def test_adaptation_reads_smoothness_from_the_observed_past():
    """A walker with zero acceleration is more deliberate than the population (higher effort weight: its
    policy's control covariance, lambda R^-1, shrinks); a zig-zagging one is less. Far apart, they do not
    interact, and the straight walker's forecast stays on its line."""
    t = np.arange(8) * 0.4
    smooth = np.stack([1.2 * t, np.zeros(8)], -1)
    zigzag = np.stack([1.2 * t, 50.0 + 0.15 * (-1.0) ** np.arange(8)], -1)
    obs = Observation(xy=np.stack([smooth, zigzag]), dt=0.4, agent=np.array([0, 1]))
    model = _adapting_predictor()
    effort = model.population.features.index("effort")
    theta = model.adapted_weights(obs, model.weights)
    log_ratio = np.log(theta / model.weights)
    assert log_ratio[0, effort] > 0.1 > -0.1 > log_ratio[1, effort]
    tight = replace(model, population=WeightPopulation(model.population.features, model.population.log_mean,
                                                       1e-8 * np.eye(4)))
    np.testing.assert_allclose(tight.adapted_weights(obs, model.weights), np.tile(model.weights, (2, 1)),
                               rtol=1e-3)  # a prior without spread keeps the median
    fc = model.predict(obs, 12, np.random.default_rng(0))
    np.testing.assert_allclose(fc.mean[0, :, 1], 0.0, atol=1e-6)
    assert np.all(np.diff(fc.mean[0, :, 0]) > 0)
    assert np.all(fc.cov[0, -1].diagonal() < replace(model, config=GamePredictorConfig(adapt=False)).predict(
        obs, 12, np.random.default_rng(0)).cov[0, -1].diagonal())  # the deliberate walker's forecast is tighter


def test_shipped_weights_covariance_calibrations():
    """The simulator's default is the scales fitted on simulated episodes; the real-data fit stays selectable."""
    sim = MAIRLPredictor.with_default_weights()
    prov = sim.population.provenance
    np.testing.assert_array_equal(sim.cov_scale, np.asarray(prov["sim_cov_scale"], dtype=float))
    assert sim.cov_scale.shape == (3, 12)  # along, across, standing per lead time
    recorded = MAIRLPredictor.with_default_weights(calibration="recorded")
    np.testing.assert_array_equal(recorded.cov_scale, np.asarray(prov["cov_scale"], dtype=float))
    np.testing.assert_array_equal(MAIRLPredictor.with_default_weights(calibration="none").cov_scale, [1.0])
    with pytest.raises(ValueError, match="calibration"):
        MAIRLPredictor.with_default_weights(calibration="speedway")
