"""The mpc's joint chance constraint: the risk allocation (Boole's inequality) sums to the budget, a standing
pedestrian gets the closed-form tightened offset and is passed at the expected clearance, mixture modes are
constrained at their share of the risk (light modes dropped and charged once), and the deadlock escape."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import norm

from mairl.types import GaussianForecast, GaussianMixtureForecast
from socnav.planners.mpc import MPCConfig, MPCPlanner, allocate_risk, drop_light_modes
from tests.test_mpc import MARGIN, R_PED, R_ROBOT, drive, observe, scenario, static_forecast


def planner(**config) -> MPCPlanner:
    p = MPCPlanner(MPCConfig(**config))
    p.reset(scenario(), seed=0)
    return p


def test_the_allocation_sums_to_the_budget_active_constraints_share_it_and_light_modes_get_more() -> None:
    rng = np.random.default_rng(3)
    h, budget, floor_share, kappa = 20, 0.2, 0.1, 10.0
    for _ in range(30):
        j = int(rng.integers(1, 8))
        w = rng.uniform(0.3, 1.0, j)
        used = np.where(rng.random((j, h)) < 0.2, rng.uniform(0.0, 1.0, (j, h)), rng.uniform(0.0, 1e-4, (j, h)))
        dropped = float(rng.uniform(0.0, 0.05))
        eps = allocate_risk(budget, w, used, dropped, floor_share, kappa)
        share = w[:, None] * eps
        assert eps.max() <= 0.5
        if np.all(eps < 0.5 - 1e-12):
            assert share.sum() + dropped == pytest.approx(budget, abs=1e-12)
        floor = floor_share * (budget - dropped) / (j * h)
        v = np.minimum(kappa * w[:, None] * used, 0.5 * w[:, None])
        lam = share.max()
        # water-filling: every share is max(floor, min(v, lambda)) with one lambda
        np.testing.assert_allclose(share, np.maximum(floor, np.minimum(v, lam)), rtol=1e-9, atol=1e-15)
        assert np.all(share >= floor * (1 - 1e-12))
    # nothing used at the linearization path: everything spread evenly
    np.testing.assert_allclose(allocate_risk(0.2, np.ones(2), np.zeros((2, 4)), 0.0, 0.1, 10.0), 0.2 / 8)


def test_light_modes_are_dropped_lightest_first_within_the_allowance() -> None:
    w = np.array([[0.9, 0.06, 0.04], [0.98, 0.015, 0.005], [1.0, 0.0, 0.0]])
    keep = drop_light_modes(w, threshold=0.05, allowance=0.03)
    # lighter than 0.05: 0.04, 0.015, 0.005 (0.06 is not); lightest first while the sum stays <= 0.03
    assert keep.tolist() == [[True, True, True], [True, False, False], [True, False, False]]
    assert drop_light_modes(w, 0.05, 1.0).tolist() == [[True, True, False], [True, False, False],
                                                        [True, False, False]]


def test_a_pedestrian_standing_at_the_robot_gets_the_closed_form_tightened_offset() -> None:
    # the robot at rest next to its goal, a pedestrian 0.5 m away (inside the 0.65 m mean clearance): every step's
    # constraint is violated at the linearization path, all are active and share the budget equally: eps = Delta/H
    sigma, budget, h = 0.2, 0.2, 20
    p = planner(risk_budget=budget)
    ped = np.array([0.5, 0.0])
    out = p.plan(observe(goal=(0.0, 0.01), peds=[ped], forecast=static_forecast([ped], sigma)))
    r = R_ROBOT + R_PED + MARGIN
    n = p._qp["normals"][0]  # (H, 2): slot 0's normals
    tightened = p._qp["offsets"][0] - n @ ped  # isotropic: n^T Sigma n = sigma^2 for every unit n
    np.testing.assert_allclose(tightened, r + sigma * norm.ppf(1 - budget / h), atol=1e-9)
    assert out.stats["risk_spent"] == pytest.approx(budget, abs=1e-12)
    assert out.stats["constraints_matter"] == h


def test_the_robot_passes_a_standing_pedestrian_between_the_one_and_all_active_clearances() -> None:
    sigma, budget, h = 0.2, 0.2, 20
    p = planner(risk_budget=budget)
    ped = np.array([4.0, 0.2])
    runs = list(drive(p, 120, lambda pos, vel, t: observe(pos, vel, peds=[ped], time=t,
                                                           forecast=static_forecast([ped], sigma))))
    executed = np.array([pos for pos, _, _ in runs])
    closest = float(np.min(np.linalg.norm(executed - ped, axis=1)))
    # the binding constraints share lambda in [Delta / H (all H active), Delta (one active)]
    r = R_ROBOT + R_PED + MARGIN
    assert r + sigma * norm.ppf(1 - budget) - 0.02 <= closest <= r + sigma * norm.ppf(1 - budget / h) + 0.05
    assert executed[-1, 0] > 7.0  # and gets past it


def test_a_gaussian_and_its_one_mode_mixture_give_the_same_plan() -> None:
    ped = [3.0, 0.5]
    fc = static_forecast([ped], 0.3)
    a = planner().plan(observe(peds=[ped], forecast=fc))
    b = planner().plan(observe(peds=[ped], forecast=GaussianMixtureForecast.from_gaussian(fc)))
    np.testing.assert_array_equal(a.velocity, b.velocity)
    np.testing.assert_array_equal(a.path, b.path)


def two_mode_forecast(w_left: float, steps: int = 20, dt: float = 0.2, sigma: float = 0.2) -> GaussianMixtureForecast:
    """One pedestrian at (3, 0) who either walks north (left of the robot's line) or south, 0.5 m/s."""
    t = dt * np.arange(1, steps + 1)
    north = np.stack([np.full(steps, 3.0), 0.5 * t], axis=1)
    south = north * np.array([1.0, -1.0])
    mean = np.stack([north, south])[None]  # (1, 2, H, 2)
    cov = np.broadcast_to(sigma**2 * np.eye(2), (1, 2, steps, 2, 2)).copy()
    return GaussianMixtureForecast(np.array([[w_left, 1.0 - w_left]]), mean, cov, dt)


def test_every_mode_above_the_threshold_is_its_own_chance_constraint_and_light_ones_are_charged_once() -> None:
    both = planner().plan(observe(peds=[(3.0, 0.0)], forecast=two_mode_forecast(0.6)))
    assert both.stats["num_pedestrians"] == 2 and both.stats["dropped_mass"] == 0.0
    assert both.stats["risk_spent"] == pytest.approx(MPCConfig().risk_budget, abs=1e-12)
    light = planner().plan(observe(peds=[(3.0, 0.0)], forecast=two_mode_forecast(0.98)))
    assert light.stats["num_pedestrians"] == 1 and light.stats["dropped_mass"] == pytest.approx(0.02)
    assert light.stats["risk_spent"] == pytest.approx(MPCConfig().risk_budget, abs=1e-12)
    # the plan keeps away from both modes: the robot's planned path passes neither hypothesis' mean within r
    r = R_ROBOT + R_PED + MARGIN
    fc = two_mode_forecast(0.6)
    for m in range(2):
        d = np.linalg.norm(both.path[1:] - fc.mean[0, m], axis=1)
        assert d.min() >= r - 1e-6


def test_the_escape_level_rises_without_progress_and_falls_with_it() -> None:
    p = planner(deadlock_window=2.0)
    ped = [1.0, 0.0]
    levels, budgets = [], []
    for k in range(60):  # the robot is held in place for 6 s
        out = p.plan(observe(peds=[ped], forecast=static_forecast([ped], 0.3), time=0.1 * k))
        levels.append(out.stats["escape_level"])
        budgets.append(out.stats["risk_budget"])
    assert levels[0] == 0 and levels[25] == 1 and levels[45] == 2
    assert budgets[25] == pytest.approx(2 * MPCConfig().risk_budget)
    moved = p.plan(observe(position=(1.0, 2.0), peds=[ped], forecast=static_forecast([ped], 0.3), time=6.1))
    assert moved.stats["escape_level"] == 1  # 1 m of progress: one level down


def test_per_step_allocation_is_the_former_behaviour() -> None:
    with pytest.raises(ValueError, match="risk_allocation"):
        MPCConfig(risk_allocation="union")
    ped = [3.0, 0.4]
    p = planner(risk_allocation="per_step")
    p.plan(observe(peds=[ped], forecast=static_forecast([ped], 0.2)))
    n = p._qp["normals"][0]
    np.testing.assert_allclose(p._qp["offsets"][0] - n @ np.asarray(ped),
                               R_ROBOT + R_PED + MARGIN + 0.2 * MPCConfig().z, atol=1e-9)


def test_a_robot_between_two_standing_pedestrians_gets_through_at_the_mean_clearance() -> None:
    # the gap is wide enough for the mean clearance but not for the level-0 tightening: the escape lets it through
    peds = [(4.0, 1.0), (4.0, -1.0)]
    p = planner()
    runs = list(drive(p, 300, lambda pos, vel, t: observe(pos, vel, peds=peds, time=t,
                                                           forecast=static_forecast(peds, 0.3))))
    executed = np.array([pos for pos, _, _ in runs])
    dist = np.linalg.norm(executed[:, None] - np.asarray(peds)[None], axis=-1).min()
    assert executed[-1, 0] > 7.0
    assert dist >= R_ROBOT + R_PED - 1e-9  # never in contact
    assert max(out.stats["escape_level"] for _, _, out in runs) >= 1
    _ = GaussianForecast  # the Gaussian type is the K = 1 case above


def test_braking_positions_are_the_closed_form_stopping_curve() -> None:
    from socnav.planners.mpc import braking_positions

    pos = braking_positions(np.array([1.0, 2.0]), np.array([0.6, 0.8]), 1.0, 0.2, 10)  # speed 1: stops at 1 s
    t = np.minimum(0.2 * np.arange(1, 11), 1.0)
    np.testing.assert_allclose(pos, [1.0, 2.0] + (t - 0.5 * t * t)[:, None] * np.array([0.6, 0.8]), atol=1e-12)
    np.testing.assert_allclose(pos[4:], [[1.3, 2.4]] * 6, atol=1e-12)  # stopped after 0.5 m


def test_with_passive_safety_braking_satisfies_every_walking_pedestrian_half_space() -> None:
    # a pedestrian 3 m ahead walking at the robot (moving at 0.8 m/s toward it) at 1 m/s: without passive safety
    # braking violates the predicted clearance (only fleeing satisfies it); with it, braking is always allowed
    from socnav.planners.mpc import braking_positions

    ped, steps, dt = np.array([3.0, 0.0]), 20, 0.2
    t = dt * np.arange(1, steps + 1)
    mean = (ped + t[:, None] * np.array([-1.0, 0.0]))[None]
    fc = GaussianForecast(mean=mean, cov=np.broadcast_to(0.01 * np.eye(2), (1, steps, 2, 2)).copy(), dt=dt)
    obs = observe(velocity=(0.8, 0.0), peds=[ped], ped_velocities=[(-1.0, 0.0)], forecast=fc)
    stop = braking_positions(np.zeros(2), np.array([0.8, 0.0]), 1.0, dt, steps)
    for passive, ok in ((False, False), (True, True)):
        p = planner(passive_safety=passive)
        p.plan(obs)
        n, b = p._qp["normals"][0], p._qp["offsets"][0]  # slot 0: the pedestrian
        assert bool(np.all(np.einsum("hi,hi->h", n, stop) >= b)) == ok
