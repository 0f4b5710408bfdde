"""The interaction-aware MPC (`mpc_ia`): the reaction model `react` (far pedestrians unchanged, mirror symmetry,
the avoidance speed cap), and the planner iterating plan -> conditioned forecast -> plan."""

from __future__ import annotations

import numpy as np

from socnav.planners import make_planner
from socnav.planners.mpc import MPCConfig, react
from tests.test_mpc import observe, scenario, static_forecast

H, DT = 20, 0.2
PATH = np.stack([1.2 * DT * np.arange(1, H + 1), np.zeros(H)], axis=1)  # the robot along +x at 1.2 m/s


def test_a_pedestrian_far_from_the_plan_keeps_its_forecast() -> None:
    mean = np.repeat(np.array([[[5.0, 20.0]]]), H, axis=1)  # (1, H, 2)
    np.testing.assert_allclose(react(mean, PATH, np.array([0.65]), DT, 1.0, 0.5, 0.5), mean, atol=1e-12)


def test_the_reaction_is_mirror_symmetric_away_from_the_plan_and_speed_capped() -> None:
    up = np.repeat(np.array([[[3.0, 0.2]]]), H, axis=1)
    down = up * np.array([1.0, -1.0])
    a = react(np.concatenate([up, down]), PATH, np.full(2, 0.65), DT, 1.0, 0.5, 0.5)
    np.testing.assert_allclose(a[1], a[0] * np.array([1.0, -1.0]), atol=1e-12)
    shift = a[0] - up[0]  # (H, 2)
    assert shift[-1, 1] > 0.1  # it stepped aside, to its own side of the robot's line
    assert np.all(np.linalg.norm(shift, axis=1) <= 0.5 * DT * np.arange(1, H + 1) + 1e-12)


def test_mpc_ia_iterates_and_expects_a_pedestrian_on_its_line_to_step_aside() -> None:
    ped = [3.0, 0.3]
    plain, ia = make_planner("mpc"), make_planner("mpc_ia")
    for p in (plain, ia):
        p.reset(scenario(), 0)
    obs = observe(velocity=(1.2, 0.0), peds=[ped], forecast=static_forecast([ped], 0.1))
    a, b = plain.plan(obs), ia.plan(obs)
    assert a.stats["interaction_iterations"] == 0 and b.stats["interaction_iterations"] == 2
    # it plans with the displaced forecast, so it swerves less than the MPC that expects the pedestrian to stay
    assert np.abs(b.path[:, 1]).max() < np.abs(a.path[:, 1]).max()
    again = make_planner("mpc_ia")
    again.reset(scenario(), 0)
    np.testing.assert_array_equal(again.plan(obs).velocity, b.velocity)
    assert MPCConfig().interaction_iterations == 0  # the shipped mpc is not interaction-aware
