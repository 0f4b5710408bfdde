"""Scene goals, the goal posterior and the mixture predictor's causality (issue 15 items 1-3)."""

import numpy as np
import pytest

from mairl.data import load_standard_file, make_windows
from mairl.estimate import TrackFilter
from mairl.evaluate import scene_contexts
from mairl.goals import GoalPosterior, GoalSet, TrackHistory, fit_goal_set, frame_key, track_end_points
from mairl.predictors import ConstantVelocity, GoalMixturePredictor


def test_frames_shared_by_the_ucy_files_and_separate_otherwise():
    assert {frame_key(f"crowds_zara0{i}_train.txt") for i in (1, 2, 3)} == {"zara"}
    assert {frame_key(f) for f in ("students001.txt", "a/students003_val.txt", "uni_examples_train.txt")} == {
        "students"}
    assert frame_key("biwi_eth.txt") == "biwi_eth" and frame_key("biwi_hotel_train.txt") == "biwi_hotel"
    # the two BlueCity recordings: one LiDAR frame (tests/test_speedway_training.py)
    assert frame_key("speedway_20240325-145445.csv") == frame_key("speedway_20240323-134059.csv") == "speedway"


def test_kmeans_recovers_two_exit_regions_and_their_shares():
    rng = np.random.default_rng(0)
    pts = np.concatenate([rng.normal([10.0, 0.0], 0.2, (30, 2)), rng.normal([-10.0, 5.0], 0.2, (10, 2))])
    goals = fit_goal_set(pts, 2, np.random.default_rng(1))
    order = np.argsort(-goals.centers[:, 0])
    np.testing.assert_allclose(goals.centers[order], [[10.0, 0.0], [-10.0, 5.0]], atol=0.15)
    np.testing.assert_allclose(goals.prior[order], [0.75, 0.25])


def test_posterior_prefers_the_goal_ahead_and_standing_agents_keep_still():
    goals = GoalSet(np.array([[20.0, 0.0], [0.0, 20.0], [-20.0, 0.0]]), np.full(3, 1 / 3))
    t = np.arange(8) * 0.4
    walker = np.stack([1.2 * t, 0.0 * t], axis=-1)  # east at 1.2 m/s
    stander = np.zeros((8, 2))
    post = GoalPosterior(kappa=4.0, keep_bias=0.5)
    w = post.weights(np.stack([walker, stander]), 0.4, goals)
    np.testing.assert_allclose(w.sum(axis=1), 1.0)
    assert w[0, 1] > w[0, 2] > w[0, 3]
    # keep going is a goal straight ahead with prior odds e^keep_bias against one of prior share 1 (here 1/3)
    assert w[0, 0] / w[0, 1] == pytest.approx(3.0 * np.exp(0.5))
    # the von Mises ratio: cos = 1 toward the goal ahead, -x / sqrt(x^2 + 400) toward (0, 20) from (x, 0)
    x = walker[1:, 0]
    assert w[0, 1] / w[0, 2] == pytest.approx(np.exp(4.0 * (1.0 + np.mean(x / np.sqrt(x**2 + 400.0)))))
    np.testing.assert_array_equal(w[1], [1.0, 0.0, 0.0, 0.0])


def _scene(tmp_path):
    """Walkers crossing a 20 m square from the four sides, one starting every 2 steps, each for 40 steps."""
    rng = np.random.default_rng(3)
    lines = []
    for a in range(30):
        start = 2 * a
        side = a % 4
        p0 = np.array([[-10.0, rng.uniform(-3, 3)], [10.0, rng.uniform(-3, 3)], [rng.uniform(-3, 3), -10.0],
                       [rng.uniform(-3, 3), 10.0]][side])
        v = -np.sign(p0) * (np.abs(p0) > 5) * 0.5  # 0.5 m per step toward the other side
        for s in range(40):
            p = p0 + s * v + rng.normal(0, 0.02, 2)
            lines.append((10 * (start + s), a, p[0], p[1]))
    lines.sort()
    path = tmp_path / "crossing.txt"
    path.write_text("".join(f"{f}\t{a}\t{x:.4f}\t{y:.4f}\n" for f, a, x, y in lines))
    return make_windows(load_standard_file(path))


def _model(windows):
    return GoalMixturePredictor(track=TrackFilter(), cv=ConstantVelocity().fit(windows),
                                weights=np.array([1.0, 0.1, 5.0]), goal_sets={},
                                posterior=GoalPosterior(kappa=4.0), cov_scale=0.5)


def test_online_goals_and_forecasts_do_not_depend_on_data_after_the_last_observed_frame(tmp_path):
    windows = list(_scene(tmp_path))
    model = _model(windows)
    i = len(windows) - 15  # late enough that many tracks have ended
    w = windows[i]
    last = int(w.frame[w.n_obs - 1])
    ctx = scene_contexts(windows)[i]
    assert ctx.history.n_rows and int(ctx.history.frame.max()) == last
    goals = model.scene_goals(ctx)
    assert goals.n_goals >= 4  # exits on every side from the tracks that ended before the window's present
    # perturb every position of every window after the last observed frame (the window's own future included)
    perturbed = _perturbed_after(windows, last, np.random.default_rng(9))
    ctx2 = scene_contexts(perturbed)[i]
    goals2 = model.scene_goals(ctx2)
    np.testing.assert_array_equal(goals.centers, goals2.centers)
    f1 = model.predict_in_scene(w.observation, w.n_pred, np.random.default_rng(0), ctx)
    f2 = model.predict_in_scene(perturbed[i].observation, w.n_pred, np.random.default_rng(0), ctx2)
    assert f1.n_modes > 1
    for a, b in ((f1.weights, f2.weights), (f1.mean, f2.mean), (f1.cov, f2.cov)):
        np.testing.assert_array_equal(a, b)
    # and the perturbation does reach the goals when the window's present is later
    assert not np.array_equal(model.scene_goals(scene_contexts(perturbed)[-1]).centers,
                              model.scene_goals(scene_contexts(windows)[-1]).centers)


def test_track_ends_use_only_tracks_that_ended_before_the_frame(tmp_path):
    history = TrackHistory.from_windows(_scene(tmp_path))
    frame = 300
    ended = track_end_points(history.until(frame), ended_before=frame)
    all_ended = track_end_points(history, ended_before=frame)
    np.testing.assert_array_equal(np.sort(ended, axis=0), np.sort(all_ended, axis=0))  # same tracks, same rows
    assert ended.shape[0] < track_end_points(history).shape[0]


def test_mixture_modes_head_for_their_goals(tmp_path):
    windows = list(_scene(tmp_path))
    model = _model(windows)
    i = len(windows) - 15
    w = windows[i]
    f = model.predict_in_scene(w.observation, w.n_pred, np.random.default_rng(0), scene_contexts(windows)[i])
    np.testing.assert_allclose(f.weights.sum(axis=1), 1.0)
    # every agent's most probable mode ends closer to its true endpoint than its least probable one
    top = f.mean[np.arange(f.n_agents), np.argmax(f.weights, axis=1), -1]
    low = f.mean[np.arange(f.n_agents), np.argmin(f.weights, axis=1), -1]
    assert np.mean(np.linalg.norm(top - w.future[:, -1], axis=-1)) < np.mean(
        np.linalg.norm(low - w.future[:, -1], axis=-1))


def test_batched_decoupled_solve_equals_the_one_agent_game_solver():
    from mairl.predictors.goals import DECOUPLED_FEATURES, solve_decoupled_games
    from mairl.solver import Game, GameSolverConfig, solve_game

    rng = np.random.default_rng(0)
    b = 12
    x0 = np.concatenate([rng.normal(size=(b, 2)), rng.normal(size=(b, 2))], axis=1)
    goals = rng.normal(size=(b, 2)) * 10
    vpref = rng.uniform(0.5, 1.5, b)
    theta = np.array([1.0, 0.1, 13.0])
    states, ok = solve_decoupled_games(0.4, 12, x0, goals, vpref, theta, tol=1e-7, max_iterations=60)
    assert ok.all()
    for i in range(0, b, 3):
        game = Game.create(0.4, 12, goals[i:i + 1], vpref[i:i + 1], 0.25, features=DECOUPLED_FEATURES)
        sol = solve_game(game, x0[i], theta[None], GameSolverConfig(tol=1e-9, max_iterations=200))
        np.testing.assert_allclose(states[i], sol.agent_states[:, 0], atol=1e-5)


def test_fit_on_training_windows_reports_a_converged_likelihood_and_a_fitted_posterior(tmp_path):
    from dataclasses import replace

    from mairl.data.protocols import SceneSplit
    from mairl.data.windows import WindowSet
    from mairl.evaluate import evaluate
    from mairl.evaluate_report import metrics_document
    from mairl.predictors import GoalMixtureConfig

    windows = _scene(tmp_path)
    half = len(windows) // 2
    cfg = GoalMixtureConfig(n_goals=4, fit_windows=4, select_windows=8)
    cfg = replace(cfg, irl=replace(cfg.irl, warm_start_sweeps=2))
    split = SceneSplit("crossing", WindowSet(windows.windows[:half], windows.summaries),
                       WindowSet(windows.windows[half:], windows.summaries), "synthetic: first half fits")
    ev = evaluate({"mairl_goals": GoalMixturePredictor(cfg)}, [split])
    report = ev.fitted["mairl_goals", "crossing"].fit_report
    assert report["irl_converged"] and report["gradient_norm"] < 1e-2
    assert report["goal_sets"] == {"crossing": 4}
    doc = metrics_document(ev, dataset="synthetic", command="test")
    assert doc["fits"]["mairl_goals"]["crossing"]["gradient_norm"] == pytest.approx(report["gradient_norm"])
    res = ev.results()["mairl_goals"]["crossing"]
    assert 0.0 <= res["coverage_90"] <= 1.0 and np.isfinite(res["nll"])
    # the posterior's parameters minimise the training mixture NLL: the projected gradient vanishes there
    assert report["posterior_gradient_norm"] < 1e-3
    # the modes start at the estimated velocity itself (speed gain 1), not the track filter's fitted gain
    model = ev.fitted["mairl_goals", "crossing"]
    assert model.track.speed_gain == 1.0
    # walkers cross straight: among the goals, the posterior's most probable one is the goal nearest the end of
    # the walker's track (where it leaves the square)
    test = windows.windows[half:]
    history = TrackHistory.from_windows(windows)
    track_end = {int(a): history.xy[history.agent == a][-1] for a in np.unique(history.agent)}
    hits, total = 0, 0
    for w, ctx in zip(test, scene_contexts(list(test)), strict=True):
        goals = model.scene_goals(ctx)
        p = model.posterior.weights(w.observation.xy, w.dt, goals)[:, 1:]  # (N, G) goal hypotheses only
        moving = p.sum(axis=1) > 0
        end = np.array([track_end[int(a)] for a in w.agent])  # (N, 2)
        near = np.argmin(np.linalg.norm(end[:, None] - goals.centers[None], axis=-1), axis=1)
        hits += int(np.sum(np.argmax(p, axis=1)[moving] == near[moving]))
        total += int(moving.sum())
    assert total > 20 and hits / total > 0.9


def test_config_rejects_unknown_preferred_speed_and_nonpositive_gain():
    from mairl.predictors import GoalMixtureConfig

    with pytest.raises(ValueError, match="pref_speed"):
        GoalMixtureConfig(pref_speed="max")
    with pytest.raises(ValueError, match="speed_gain"):
        GoalMixtureConfig(speed_gain=0.0)


def _perturbed_after(windows: list, last: int, rng: np.random.Generator) -> list:
    """The windows with every position after frame `last` moved by N(0, 5 m) per axis (their futures included)."""
    out = []
    for v in windows:
        xy = v.xy.copy()
        late = v.frame > last
        xy[:, late] += rng.normal(0, 5.0, xy[:, late].shape)
        out.append(type(v)(xy, v.agent, v.frame, v.dt, v.n_obs, v.source))
    return out
