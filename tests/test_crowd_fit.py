"""The simulated crowd's fit (mairl.irl.fit_shared_weights, estimate_action_noise) and its weights file fields
(mairl.population.SimNoise)."""

from __future__ import annotations

import numpy as np
import pytest

from mairl import Game, GameSolverConfig, solve_game
from mairl.irl import (
    Demonstration,
    IRLConfig,
    action_log_likelihood,
    estimate_action_noise,
    fit_shared_weights,
    minimize_in_steps,
)
from mairl.policy import sample_rollouts
from mairl.population import DEFAULT_SIM_NOISE_SCALE, SimNoise, WeightPopulation

FEATURES = ("goal", "speed", "effort", "proximity")
TRUE = np.array([0.08, 1.0, 0.6, 0.3])
CONFIG = IRLConfig(solver=GameSolverConfig(tol=1e-6, max_iterations=60))


def _synthetic_demos(num: int = 4, seed: int = 0, scale: float = 1.0) -> list[Demonstration]:
    """Pairs of walkers crossing at right angles, acting on the max-ent policy of TRUE (actions sampled with
    covariance scale x Sigma)."""
    rng = np.random.default_rng(seed)
    demos = []
    for _ in range(num):
        x0 = np.array([[-3.0, rng.uniform(-0.5, 0.5), 1.2, 0.0], [rng.uniform(-0.5, 0.5), -3.0, 0.0, 1.3]])
        goals = x0[:, :2] + 4.0 * x0[:, 2:] / np.linalg.norm(x0[:, 2:], axis=1, keepdims=True)
        game = Game.create(0.3, 10, goals, [1.2, 1.3], 0.25, features=FEATURES)
        sol = solve_game(game, x0, np.tile(TRUE, (2, 1)), CONFIG.solver)
        pol = sol.policy()
        ro = sample_rollouts(pol, x0.reshape(-1), 1, noise=np.sqrt(scale) * rng.standard_normal((1, 10, 2, 2)))
        demos.append(Demonstration(game, ro.states[0], ro.controls[0], np.zeros(2, dtype=int)))
    return demos


def test_shared_fit_from_two_starts_agrees_within_five_percent_and_recovers_the_weights():
    demos = _synthetic_demos()
    a = fit_shared_weights(demos, np.array([0.05, 0.5, 0.3, 0.1]), CONFIG, gtol=1e-4)
    b = fit_shared_weights(demos, np.array([0.3, 3.0, 2.0, 1.0]), CONFIG, gtol=1e-4)
    assert a.converged and b.converged, (a.message, b.message)
    assert a.gradient_norm < 1e-4 and b.gradient_norm < 1e-4
    assert np.max(np.abs(b.weights / a.weights - 1.0)) < 0.05
    assert abs(a.objective - b.objective) < 1e-6
    # the maximum-likelihood weights of 80 sampled actions lie near the truth (the scale is identified here:
    # the actions were sampled at temperature 1)
    assert np.all(np.abs(np.log(a.weights[:3] / TRUE[:3])) < np.log(2.0))
    assert a.history[-1] <= a.history[0]


def test_a_fit_from_rest_reports_the_objective_of_its_weights_alone():
    """warm_start False: the fit's final objective is exactly the likelihood of its weights solved from rest
    (nothing of the optimizer's path in it), and the synthetic weights are still recovered."""
    demos = _synthetic_demos()
    fit = fit_shared_weights(demos, np.array([0.05, 0.5, 0.3, 0.1]), CONFIG, gtol=1e-4, warm_start=False)
    assert fit.converged, fit.message
    n_actions = sum(d.game.horizon * d.game.num_agents for d in demos)
    fresh = -sum(float(action_log_likelihood(solve_game(d.game, d.x0, np.tile(fit.weights, (2, 1)), CONFIG.solver),
                                             d).sum()) for d in demos) / n_actions
    assert fit.objective == fresh
    assert np.all(np.abs(np.log(fit.weights[:3] / TRUE[:3])) < np.log(2.0))


def test_a_fit_counts_the_game_solves_that_did_not_converge_and_is_not_converged_with_any():
    """With each game solve capped at one iteration no solve converges: the fit says so (every evaluation had
    unconverged solves, all 4 games at the end) and is not converged whatever its gradient test said; with the
    normal cap every solve converges and the counts are 0."""
    demos = _synthetic_demos()
    start = np.array([0.05, 0.5, 0.3, 0.1])
    capped = fit_shared_weights(demos, start, IRLConfig(solver=GameSolverConfig(tol=1e-6, max_iterations=1)),
                                max_iterations=3, gtol=1e-4, warm_start=False)
    assert capped.unconverged_solves == len(demos)
    assert capped.unconverged_evaluations == capped.evaluations > 0
    assert not capped.converged
    fit = fit_shared_weights(demos, start, CONFIG, gtol=1e-4, warm_start=False)
    assert fit.converged and fit.unconverged_solves == 0 and fit.unconverged_evaluations == 0


def test_the_fit_moves_a_log_weight_by_at_most_the_step_per_run_and_still_reaches_a_distant_optimum():
    """A convex quadratic whose minimum lies 8 log-units from the start in one coordinate (and at a global bound in
    another): with steps of log 10 the runs stay each within the box of their start, at least 4 runs are needed,
    and the end is the minimum (the bound held) with a vanishing projected gradient."""
    target = np.array([8.0, -1.0, 0.5])
    evaluated: list[np.ndarray] = []

    def fun(x):
        evaluated.append(x.copy())
        return float(np.sum((x - target) ** 2 * [1.0, 3.0, 10.0])), 2.0 * (x - target) * [1.0, 3.0, 10.0]

    lo, hi, step = -0.5, 20.0, np.log(10.0)
    x, iterations, message = minimize_in_steps(fun, np.zeros(3), lo, hi, step, 200, 1e-10)
    np.testing.assert_allclose(x, [8.0, -0.5, 0.5], atol=1e-6)
    assert iterations >= 4
    # the first coordinate never leaps: every evaluated point lies within `step` of one of the run starts before it
    starts = [0.0]
    for e in evaluated:
        if e[0] - starts[-1] > step + 1e-9:
            starts.append(starts[-1] + step)  # a new run starts where the last one hit its box
        assert e[0] - starts[-1] <= step + 1e-9 and e[0] >= -1e-9
    assert len(starts) >= 4


def test_the_fit_is_converged_in_the_norm_of_the_gradient_not_only_in_its_largest_component():
    """At the start every one of the 4 gradient components is 0.9 gtol: L-BFGS-B's own test (largest component
    below its tolerance) would pass at once with the tolerance gtol, though the norm is 1.8 gtol. The fit must go
    on to a point whose gradient norm is below gtol (here the minimum of the quadratic)."""
    gtol = 1e-3
    target = np.array([1.0, -2.0, 0.5, 3.0])

    def fun(x):
        return 0.5 * float(np.sum((x - target) ** 2)), x - target

    x0 = target - 0.9 * gtol
    assert np.max(np.abs(fun(x0)[1])) < gtol < np.linalg.norm(fun(x0)[1])
    x, iterations, message = minimize_in_steps(fun, x0, -10.0, 10.0, np.log(10.0), 50, gtol)
    assert np.linalg.norm(fun(x)[1]) < gtol
    assert iterations >= 1


@pytest.mark.parametrize("scale", [0.25, 1.0])
def test_action_noise_estimate_recovers_the_sampling_scale_without_jitter(scale):
    demos = _synthetic_demos(num=30, seed=1, scale=scale)
    est = estimate_action_noise(demos, TRUE, CONFIG)
    assert np.allclose(est.jitter_var, 0.0, atol=1e-4)
    assert est.covariance_scale == pytest.approx(scale, rel=0.25)


def test_action_noise_estimate_removes_white_position_jitter():
    """Positions jittered by 5 cm: the residuals' lag-1 autocovariance gives the jitter back, and the behavioural
    scale stays near the sampling scale."""
    rng = np.random.default_rng(3)
    clean = _synthetic_demos(num=30, seed=2, scale=0.5)
    dt, sd = 0.3, 0.05
    noisy = []
    for d in clean:
        p = d.states[:, :, :2] + rng.normal(0.0, sd, d.states[:, :, :2].shape)  # (T+1, N, 2)
        prev = d.states[0, :, :2] - d.states[0, :, 2:] * dt + rng.normal(0.0, sd, p[0].shape)
        v = np.diff(np.concatenate([prev[None], p]), axis=0) / dt
        u = np.diff(v, axis=0) / dt
        noisy.append(Demonstration(d.game, np.concatenate([p, v], axis=-1), u, d.roles))
    est = estimate_action_noise(noisy, TRUE, CONFIG)
    assert np.sqrt(est.jitter_var.mean()) == pytest.approx(sd, rel=0.3)
    assert est.covariance_scale == pytest.approx(0.5, rel=0.5)
    raw = float(np.mean(est.residual_var) / est.policy_var)
    assert raw > 2.0 * est.covariance_scale  # without the jitter removal the noise would be overstated


def test_sim_noise_round_trips_and_old_files_get_the_stated_default(tmp_path):
    pop = WeightPopulation(FEATURES, np.log(TRUE), 1e-4 * np.eye(4), 10, {"source": "test"},
                           SimNoise(0.2, 0.4, 0.01, 0.3, "lag-1"))
    path = tmp_path / "w.json"
    pop.save(path)
    back = WeightPopulation.load(path)
    assert back.sim_noise == pop.sim_noise and back.sim_noise_scale == 0.2
    old = WeightPopulation(FEATURES, np.log(TRUE), 1e-4 * np.eye(4))
    old.save(path)
    assert WeightPopulation.load(path).sim_noise is None
    assert WeightPopulation.load(path).sim_noise_scale == DEFAULT_SIM_NOISE_SCALE == 1.0


def test_sim_noise_rejects_a_negative_scale_naming_the_field(tmp_path):
    path = tmp_path / "w.json"
    d = WeightPopulation(FEATURES, np.log(TRUE), 1e-4 * np.eye(4)).to_dict()
    d["sim_noise"] = {"covariance_scale": -1.0}
    path.write_text(__import__("json").dumps(d))
    with pytest.raises(ValueError, match="covariance_scale"):
        WeightPopulation.load(path)


@pytest.mark.parametrize("package", ["mairl", "socnav"])
def test_fit_crowd_refuses_to_write_into_a_package(tmp_path, capsys, package):
    from pathlib import Path

    from experiments import fit_crowd

    target = Path(fit_crowd.__file__).resolve().parents[1] / package / "weights" / "x.json"
    with pytest.raises(SystemExit) as info:
        fit_crowd.main(["--dataset", "speedway", "--data-dir", str(tmp_path), "--out", str(target)])
    assert info.value.code == 2 and "--out" in capsys.readouterr().err
    assert not target.exists()


def test_fit_crowd_refuses_a_solver_cap_below_one_before_reading_data(tmp_path, capsys):
    """The data directory is empty: the argument error comes first, naming the argument."""
    from experiments import fit_crowd

    with pytest.raises(SystemExit) as info:
        fit_crowd.main(["--dataset", "speedway", "--data-dir", str(tmp_path), "--solver-iterations", "0",
                        "--out", str(tmp_path / "w.json")])
    assert info.value.code == 2 and "--solver-iterations" in capsys.readouterr().err
