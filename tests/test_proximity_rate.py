"""The proximity kernel's range as part of a weights file (issue 14: the crowd's dispersion).

The proximity feature is (a d + 1)^-10 of the surface gap d; at the paper's rate a = 0.2 /m it still weighs 7 % at
1.5 m (1.3^-10), at a = 1 /m 0.01 % (2.5^-10). A weights file records the rate it was fitted with
(WeightPopulation.proximity_rate, old files: 0.2) and the crowd plays it.
"""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from mairl import Game, GameSolverConfig, solve_game
from mairl.features import FeatureParams
from mairl.features.standard import proximity_feature
from mairl.irl import Demonstration, IRLConfig, fit_shared_weights
from mairl.policy import sample_rollouts
from mairl.population import DEFAULT_PROXIMITY_RATE, WeightPopulation
from socnav.crowds import make_crowd
from socnav.rollout import Parked, run_episode
from socnav.scenario import CrowdSpec, MairlCrowdParams, PedestrianSpec, RobotSpec, Scenario, WorldSpec

FEATURES = ("goal", "speed", "effort", "proximity")
CONFIG = IRLConfig(solver=GameSolverConfig(tol=1e-6, max_iterations=60))


def test_the_kernel_at_a_known_gap_has_the_stated_range():
    """Two discs of radius 0.25 m, centres 2 m apart (gap 1.5 m): kernel (a 1.5 + 1)^-10."""
    x = np.zeros((1, 2, 4))
    x[0, 1, 0] = 2.0
    for rate, want in ((0.2, 1.3**-10), (1.0, 2.5**-10)):
        params = FeatureParams.create(np.zeros((2, 2)), 1.0, 0.25, proximity_rate=rate)
        value = proximity_feature(x, np.zeros((1, 2, 2)), params, derivatives=False).value  # (1, 2)
        assert np.allclose(value, want, rtol=1e-6)  # the distance is smoothed by DISTANCE_EPS


def test_the_rate_round_trips_and_old_files_get_the_papers_kernel(tmp_path):
    pop = WeightPopulation(FEATURES, np.log([0.1, 1.0, 0.5, 0.2]), 1e-4 * np.eye(4), proximity_rate=1.25)
    pop.save(tmp_path / "w.json")
    assert WeightPopulation.load(tmp_path / "w.json").proximity_rate == 1.25
    d = pop.to_dict()
    del d["proximity_rate"]
    (tmp_path / "old.json").write_text(json.dumps(d))
    assert WeightPopulation.load(tmp_path / "old.json").proximity_rate == DEFAULT_PROXIMITY_RATE == 0.2
    d["proximity_rate"] = -1.0
    (tmp_path / "bad.json").write_text(json.dumps(d))
    with pytest.raises(ValueError, match="proximity_rate"):
        WeightPopulation.load(tmp_path / "bad.json")


def _side_by_side(weights: str) -> Scenario:
    """Two walkers abreast, centres 1.0 m apart, both walking +x at 1.2 m/s to goals 16 m ahead, mean actions; the
    companion rule off (with it they walk together and no kernel acts between them: tests/test_companions.py)."""
    peds = (PedestrianSpec(start=(-8.0, 0.5), goal=(8.0, 0.5), preferred_speed=1.2, velocity=(1.2, 0.0)),
            PedestrianSpec(start=(-8.0, -0.5), goal=(8.0, -0.5), preferred_speed=1.2, velocity=(1.2, 0.0)))
    return Scenario(robot=RobotSpec(start=(0.0, -40.0), goal=(0.0, -45.0)),
                    world=WorldSpec(bounds=(-20.0, 20.0, -50.0, 20.0)), pedestrians=peds, duration=10.0,
                    crowd=CrowdSpec(model="mairl", robot_visibility=0.0,
                                    mairl=MairlCrowdParams(weights=weights, temperature=0.0,
                                                           companion_distance=0.0)))


def test_the_crowd_plays_the_files_kernel_and_a_short_range_one_keeps_walkers_abreast(tmp_path):
    """The same weights played at a = 0.2 push two walkers abreast apart (the long-range kernel still pulls at a
    metre's distance); at a = 1 their separation grows by far less."""
    pops = {}
    for r in (0.2, 1.0):
        pop = WeightPopulation(("goal", "speed", "effort", "proximity"), np.log([0.01, 0.4, 0.3, 0.5]),
                               1e-12 * np.eye(4), proximity_rate=r)
        pop.save(tmp_path / f"w{r}.json")
        crowd = make_crowd("mairl")
        ep = run_episode(_side_by_side(str(tmp_path / f"w{r}.json")), Parked(), crowd, seed=0)
        assert crowd.proximity_rate == r
        both = ep.ped_active[:, 0] & ep.ped_active[:, 1]
        sep = np.abs(ep.ped_states[both, 0, 1] - ep.ped_states[both, 1, 1])
        pops[r] = float(sep[-1] - 1.0)
    assert pops[0.2] > 1.0  # long range: they drift more than a metre apart in 10 s (measured 1.74 m)
    assert pops[1.0] < 0.5 * pops[0.2]  # (measured 0.41 m)


def _demos_at_rate(rate: float, num: int = 6, seed: int = 0) -> list[Demonstration]:
    """Pairs of walkers passing head-on 0.3-0.9 m apart laterally, acting on the max-ent policy of TRUE with the
    kernel at `rate` (actions sampled at temperature 1)."""
    rng = np.random.default_rng(seed)
    true = np.array([0.08, 1.0, 0.6, 2.0])
    demos = []
    for _ in range(num):
        off = rng.uniform(0.3, 0.9)
        x0 = np.array([[-3.0, off / 2, 1.2, 0.0], [3.0, -off / 2, -1.2, 0.0]])
        goals = x0[:, :2] + 4.0 * x0[:, 2:] / 1.2
        game = Game.create(0.3, 10, goals, [1.2, 1.2], 0.25, features=FEATURES, proximity_rate=rate)
        pol = solve_game(game, x0, np.tile(true, (2, 1)), CONFIG.solver).policy()
        ro = sample_rollouts(pol, x0.reshape(-1), 1, noise=rng.standard_normal((1, 10, 2, 2)))
        demos.append(Demonstration(game, ro.states[0], ro.controls[0], np.zeros(2, dtype=int)))
    return demos


def _at_rate(demos: list[Demonstration], rate: float) -> list[Demonstration]:
    return [replace(d, game=replace(d.game, params=replace(d.game.params, proximity_rate=rate))) for d in demos]


def test_the_likelihood_identifies_the_kernel_rate_the_actions_were_drawn_with():
    """Actions drawn with a = 1: the weights fitted with a = 1 explain them better than the best weights with the
    paper's a = 0.2 (measured: 2.3693 against 2.3750 nats per action), so a profile of the likelihood over the rate
    can tell a short-range kernel from the long one. It cannot pin the rate finely: a = 1.5 with a larger weight
    scores the same to 1e-4 here (rate and weight trade off)."""
    demos = _demos_at_rate(1.0)
    start = np.array([0.05, 0.5, 0.3, 0.5])
    fits = {r: fit_shared_weights(_at_rate(demos, r), start, CONFIG, gtol=1e-4) for r in (0.2, 1.0)}
    assert all(f.converged for f in fits.values()), {r: f.message for r, f in fits.items()}
    assert fits[1.0].objective < fits[0.2].objective
