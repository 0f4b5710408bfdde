"""Best-of-k draws of a mixture (lattice normals) and the leave-own-tracks-out goal sets (issue 15, third pass)."""

import numpy as np
import pytest
from scipy.stats import chi2

from mairl.evaluate import _lattice_generator, lattice_normals, mode_groups, stratified_samples
from mairl.goals import TrackHistory, training_goal_set_without, training_goal_sets
from mairl.types import GaussianMixtureForecast, Window


def _assignment() -> np.ndarray:
    """(20, 3) mode assignments with groups of 1, 2, 3, 4, 7 and 20 samples (sorted, as systematic sampling)."""
    a = np.zeros((20, 3), np.int64)
    a[:, 0] = np.repeat([0, 1, 2, 3], [1, 2, 3, 14])
    a[:, 1] = np.repeat([0, 2, 4], [4, 7, 9])
    return a  # agent 2: one group of 20


def test_mode_groups_rank_and_size():
    mode = np.array([[0], [0], [1], [1], [1], [3]])
    rank, size = mode_groups(mode)
    np.testing.assert_array_equal(rank[:, 0], [0, 1, 0, 1, 2, 0])
    np.testing.assert_array_equal(size[:, 0], [2, 2, 3, 3, 3, 1])
    rank, _ = mode_groups(mode[::-1])  # unsorted: ranks by sample index within each mode
    np.testing.assert_array_equal(rank[:, 0], [0, 0, 1, 2, 0, 1])
    key = np.array([[0.9], [0.1], [0.5], [0.7], [0.2], [0.3]])
    rank, _ = mode_groups(mode, key)
    np.testing.assert_array_equal(rank[:, 0], [1, 0, 1, 2, 0, 0])


def test_lattice_generators_are_coprime():
    for n in range(1, 41):
        g = _lattice_generator(n)
        assert 1 <= g <= n and np.gcd(g, n) == 1
    assert _lattice_generator(13) == 5 and _lattice_generator(21) == 8  # Fibonacci lattices


def test_lattice_normals_are_marginally_standard_normal():
    mode = _assignment()
    rng = np.random.default_rng(0)
    s = 20000
    z = np.stack([lattice_normals(mode, rng) for _ in range(s)])  # (S, 20, 3, 2)
    # every single sample: mean 0 and covariance I within 5 standard errors (se 1/sqrt(S), sqrt(2/S) on the
    # diagonal, 1/sqrt(S) off it)
    np.testing.assert_allclose(z.mean(axis=0), 0.0, atol=5 / np.sqrt(s))
    cov = np.einsum("sjni,sjnk->jnik", z, z) / s
    np.testing.assert_allclose(cov[..., 0, 0], 1.0, atol=5 * np.sqrt(2 / s))
    np.testing.assert_allclose(cov[..., 1, 1], 1.0, atol=5 * np.sqrt(2 / s))
    np.testing.assert_allclose(cov[..., 0, 1], 0.0, atol=5 / np.sqrt(s))
    # and its squared radius is chi-square with 2 degrees of freedom: the fraction inside each quantile matches
    r2 = np.sum(z * z, axis=-1)  # (S, 20, 3)
    for p in (0.1, 0.5, 0.9):
        np.testing.assert_allclose(np.mean(r2 <= chi2.ppf(p, 2), axis=0), p, atol=5 * np.sqrt(p * (1 - p) / s))


def test_lattice_normals_spread_each_group_evenly():
    mode = _assignment()
    z = lattice_normals(mode, np.random.default_rng(3))
    angle = np.arctan2(z[..., 1], z[..., 0])
    u = -np.expm1(-0.5 * np.sum(z * z, axis=-1))  # the probability radius, uniform on [0, 1) per sample
    for agent in range(3):
        for m in np.unique(mode[:, agent]):
            rows = np.flatnonzero(mode[:, agent] == m)
            n = rows.size
            # angles 2 pi / n apart, one sample in every probability stratum [i / n, (i + 1) / n)
            step = np.angle(np.exp(1j * (angle[rows[1:], agent] - angle[rows[:-1], agent])))
            np.testing.assert_allclose(np.mod(step, 2 * np.pi), 2 * np.pi / n if n > 1 else [], atol=1e-9)
            np.testing.assert_array_equal(np.sort(np.floor(u[rows, agent] * n)), np.arange(n))


def test_lattice_best_of_k_draws_beat_independent_draws_on_a_gaussian():
    # (the mode shares and spreads of lattice draws: tests/test_mixture_scores.py, parametrized over both schemes)
    rng = np.random.default_rng(0)
    # one Gaussian, 20 draws: the expected distance from a point to its nearest draw is smaller with the lattice
    g = GaussianMixtureForecast(np.ones((500, 1)), np.zeros((500, 1, 1, 2)), np.broadcast_to(np.eye(2),
                                (500, 1, 1, 2, 2)), 0.4)
    truth = rng.standard_normal((500, 1, 2))
    best = {}
    for normals in ("independent", "lattice"):
        d = [np.linalg.norm(stratified_samples(g, 20, rng, normals) - truth[None], axis=-1).min(axis=0).mean()
             for _ in range(40)]
        best[normals] = np.mean(d)
    assert best["lattice"] < 0.95 * best["independent"]
    with pytest.raises(ValueError, match="normals"):
        stratified_samples(g, 20, rng, normals="sobol")


def _window(source, agents, xy, t0):
    """A window of straight walkers xy (N, 8 + 12, 2) in a recording (frames t0.., step 10)."""
    frames = t0 + 10 * np.arange(xy.shape[1])
    return Window(xy=xy, agent=np.asarray(agents), frame=frames, dt=0.4, n_obs=8, source=source)


def test_leave_out_goal_set_has_no_goal_from_the_left_out_track():
    t = np.arange(20) * 0.4
    # agents 0-5 walk east from x = 0 to x = 11.4; agent 9 alone walks north at x = 50, y 18.6 -> 30
    east = [np.stack([1.5 * t, 0.3 * i + 0.0 * t], axis=-1) for i in range(6)]
    north = np.stack([0.0 * t + 50.0, 30.0 - 1.5 * (t[-1] - t)], axis=-1)
    far = np.array([50.0, 24.0])
    windows = [_window("rec", np.arange(6), np.stack(east), 0), _window("rec", [9], north[None], 0)]
    full = training_goal_sets(windows, 4)["rec"]
    assert np.min(np.linalg.norm(full.centers - far, axis=-1)) < 7.0  # a goal from the north walker's ends
    frame_tracks = TrackHistory.from_windows(windows).of_frame_key("rec")
    out = training_goal_set_without(frame_tracks, "rec", [9], 4)
    assert np.min(np.linalg.norm(out.centers - far, axis=-1)) > 30.0  # none without its track
    assert not np.any(out.field_track == "rec|9")
    # leaving nobody out is the frame's training goal set itself
    same = training_goal_set_without(frame_tracks, "rec", [], 4)
    np.testing.assert_array_equal(same.centers, full.centers)
    np.testing.assert_array_equal(same.field_goal, full.field_goal)
    # another recording's agent 9 is not left out
    other = training_goal_set_without(frame_tracks, "elsewhere", [9], 4)
    np.testing.assert_array_equal(other.centers, full.centers)


def test_config_rejects_unknown_selection_goals():
    from mairl.predictors import GoalMixtureConfig

    assert GoalMixtureConfig().selection_goals == "leave_out"
    with pytest.raises(ValueError, match="selection_goals"):
        GoalMixtureConfig(selection_goals="own")
