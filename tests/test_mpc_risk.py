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


def test_the_allocation_sums_to_the_budget_and_weights_light_modes_up() -> None:
    rng = np.random.default_rng(3)
    h = 20
    for _ in range(20):
        j = int(rng.integers(1, 8))
        w = rng.uniform(0.2, 1.0, j)
        matters = rng.random((j, h)) < 0.3
        dropped = float(rng.uniform(0.0, 0.05))
        eps = allocate_risk(0.2, w, matters, dropped, 0.1)
        assert eps.max() < 0.5  # no cap binds at this budget
        assert np.sum(w[:, None] * eps) + dropped == pytest.approx(0.2, abs=1e-12)
        # among the constraints that matter, the share grows linearly in the lead time; elsewhere it is the floor
        share = w[:, None] * eps
        floor = 0.1 * (0.2 - dropped) / (j * h)
        np.testing.assert_allclose(share[~matters], floor, rtol=1e-12)
        if matters.any():
            t = np.arange(1, h + 1)[None].repeat(j, 0)[matters]
            np.testing.assert_allclose((share[matters] - floor) / t, (share[matters] - floor)[0] / t[0], rtol=1e-9)
    # nothing matters: spread evenly
    np.testing.assert_allclose(allocate_risk(0.2, np.ones(2), np.zeros((2, 4), bool), 0.0, 0.1), 0.2 / 8)


def test_light_modes_are_dropped_lightest_first_within_the_allowance() -> None:
    w = np.array([[0.9, 0.06, 0.04], [0.98, 0.015, 0.005], [1.0, 0.0, 0.0]])
    keep = drop_light_modes(w, threshold=0.05, allowance=0.03)
    # lighter than 0.05: 0.04, 0.015, 0.005 (0.06 is not); lightest first while the sum stays <= 0.03
    assert keep.tolist() == [[True, True, True], [True, False, False], [True, False, False]]
    assert drop_light_modes(w, 0.05, 1.0).tolist() == [[True, True, False], [True, False, False],
                                                        [True, False, False]]


def test_a_standing_pedestrian_gets_the_closed_form_tightened_offset() -> None:
    sigma, budget, floor, h = 0.2, 0.2, 0.1, 20
    p = planner(risk_budget=budget, floor_share=floor, matter_band=100.0)  # every constraint matters
    ped = np.array([3.0, 0.4])
    out = p.plan(observe(peds=[ped], forecast=static_forecast([ped], sigma)))
    t = np.arange(1, h + 1)
    eps = budget * (floor / h + (1 - floor) * t / t.sum())  # one pedestrian: J = 1
    r = R_ROBOT + R_PED + MARGIN
    n = p._qp["normals"][0]  # (H, 2): slot 0's normals
    tightened = p._qp["offsets"][0] - n @ ped  # isotropic: n^T Sigma n = sigma^2 for every unit n
    np.testing.assert_allclose(tightened, r + sigma * norm.ppf(1 - eps), atol=1e-9)
    assert out.stats["risk_spent"] == pytest.approx(budget, abs=1e-12)
    assert out.stats["constraints_matter"] == h


def test_the_robot_passes_a_standing_pedestrian_at_the_expected_clearance() -> None:
    sigma, budget, floor, h = 0.2, 0.2, 0.1, 20
    p = planner(risk_budget=budget, floor_share=floor, matter_band=100.0)
    ped = np.array([4.0, 0.2])
    runs = list(drive(p, 120, lambda pos, vel, t: observe(pos, vel, peds=[ped], time=t,
                                                           forecast=static_forecast([ped], sigma))))
    executed = np.array([pos for pos, _, _ in runs])
    closest = float(np.min(np.linalg.norm(executed - ped, axis=1)))
    # passing, the binding constraint is the plan's first step: eps_1 = budget (floor/H + (1-floor) 1/sum t)
    eps1 = budget * (floor / h + (1 - floor) / (h * (h + 1) / 2))
    expected = R_ROBOT + R_PED + MARGIN + sigma * norm.ppf(1 - eps1)
    assert expected - 0.02 <= closest <= expected + 0.1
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
