"""The game predictors (mairl, maxent): grouping, goals from the past, fitting and the mairl fit command."""

import json

import numpy as np
import pytest

from mairl.cli import main as mairl_main
from mairl.forecast import Observation
from mairl.population import WeightPopulation
from mairl.predict_game import GamePredictor, GamePredictorConfig, MAIRLPredictor, group_agents, infer_start


def test_groups_cover_every_agent_once_and_respect_the_cap():
    rng = np.random.default_rng(0)
    pos = np.concatenate([rng.normal(0, 1.0, (9, 2)), rng.normal(50, 1.0, (4, 2))])
    groups = group_agents(pos, radius=4.0, max_size=5)
    flat = np.concatenate(groups)
    assert sorted(flat.tolist()) == list(range(13))
    assert max(len(g) for g in groups) <= 5
    for g in groups:  # the far cluster never shares a game with the near one
        assert np.all(g < 9) or np.all(g >= 9)


def test_start_state_and_goal_come_from_the_observed_past():
    xy = np.stack([np.stack([np.arange(8) * 0.5, np.full(8, 2.0)], -1)])  # 1.25 m/s along x at dt 0.4
    obs = Observation(xy=xy, dt=0.4, agent=np.array([7]))
    x0, goals, vpref = infer_start(obs, 12, GamePredictorConfig())
    np.testing.assert_allclose(x0, [[3.5, 2.0, 1.25, 0.0]])
    np.testing.assert_allclose(goals, [[3.5 + 12 * 0.4 * 1.25, 2.0]])
    np.testing.assert_allclose(vpref, [1.25])


def _straight_walkers(path, n_frames=40, seed=0):
    """Standard-format file: four pedestrians walking straight lines at 1.2-1.4 m/s, 10 frame ids per 0.4 s."""
    rng = np.random.default_rng(seed)
    rows = []
    for ped in range(4):
        p0 = rng.uniform(-5, 5, 2)
        v = rng.normal(size=2)
        v *= rng.uniform(1.2, 1.4) / np.linalg.norm(v)
        for k in range(n_frames):
            x, y = p0 + 0.4 * k * v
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


def test_shipped_weights_load_for_both_predictors():
    joint = MAIRLPredictor.with_default_weights()
    single = GamePredictor.with_default_weights()
    assert joint.fitted and joint.joint
    from mairl.predict_game import MaxEntPredictor

    assert not MaxEntPredictor.with_default_weights().joint
    assert single.weights.shape == (4,)
