"""Every metric on hand-built episodes whose answer is known from geometry or kinematics."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mairl.evaluate import coverage, gaussian_nll, mahalanobis2
from mairl.types import GaussianForecast
from socnav.episode import ROBOT, ContactLog, Episode, ForecastLog, Outcome, PlanLog
from socnav.metrics import (
    DEFAULT_THRESHOLDS,
    MetricSpec,
    MetricThresholds,
    classify_outcome,
    compute_metrics,
    compute_pedestrian_effects,
    find_collision_events,
    metric_names,
    register_metric,
    units,
)
from socnav.metrics import compute as comp
from socnav.metrics import efficiency as eff
from socnav.metrics import prediction as pred
from socnav.metrics import proxemics as prox
from socnav.metrics import safety as saf
from socnav.metrics import smoothness as smooth

R_ROBOT, R_PED, DT = 0.3, 0.25, 0.1


def velocities(xy: np.ndarray, dt: float) -> np.ndarray:
    """Backward differences (the velocity of the tick that ended at each instant); instant 0 repeats instant 1."""
    v = np.diff(xy, axis=0) / dt
    return np.concatenate([v[:1], v], axis=0)


def build_episode(robot_xy: np.ndarray, ped_xy: np.ndarray, *, dt: float = DT, active: np.ndarray | None = None,
                  goal: tuple[float, float] | None = None, tol: float = 0.3, contacts: ContactLog | None = None,
                  forecasts: ForecastLog | None = None, plan_time: np.ndarray | None = None,
                  status: np.ndarray | None = None, error: str = "", ped_commands: np.ndarray | None = None,
                  robot_velocity: np.ndarray | None = None) -> Episode:
    """An Episode from positions: robot_xy (T+1, 2), ped_xy (T+1, N, 2); velocities by backward differences;
    commands = the velocity of each tick's displacement."""
    robot_xy = np.asarray(robot_xy, dtype=float)
    ped_xy = np.asarray(ped_xy, dtype=float).reshape(robot_xy.shape[0], -1, 2)
    t1, n = ped_xy.shape[:2]
    t = t1 - 1
    rv = velocities(robot_xy, dt) if robot_velocity is None else robot_velocity
    pv = velocities(ped_xy, dt) if t1 > 1 else np.zeros_like(ped_xy)
    act = np.ones((t1, n), dtype=bool) if active is None else active
    return Episode(
        scenario="hand", seed=0, planner="p", crowd="c", dt=dt, outcome=Outcome.TIMEOUT,
        time=dt * np.arange(t1), ped_states=np.concatenate([ped_xy, pv], axis=-1), ped_active=act,
        ped_commands=np.diff(ped_xy, axis=0) / dt if ped_commands is None else ped_commands,
        ped_radius=np.full(n, R_PED), ped_goal=np.zeros((n, 2)), ped_spawn_time=np.zeros(n),
        ped_spawn_tick=np.zeros(n, dtype=np.int64), robot_states=np.concatenate([robot_xy, rv], axis=1),
        robot_commands=np.diff(robot_xy, axis=0) / dt, robot_radius=R_ROBOT,
        robot_goal=np.asarray(goal if goal is not None else (1e3, 1e3), dtype=float), robot_goal_tolerance=tol,
        walls=np.zeros((0, 2, 2)), wall_owner=np.zeros(0, dtype=np.int64), wall_names=(),
        bounds=(-20.0, 20.0, -20.0, 20.0), contacts=contacts or ContactLog.empty(),
        plans=PlanLog(velocity=np.zeros((t, 2)), status=np.full(t, "ok") if status is None else status,
                      path=np.zeros((t, 0, 2)), time_s=np.full(t, 1e-3) if plan_time is None else plan_time),
        crowd_time_s=np.zeros(t), physics_time_s=np.zeros(t), forecasts=forecasts, error=error)


def line(start: tuple[float, float], velocity: tuple[float, float], ticks: int, dt: float = DT) -> np.ndarray:
    """(ticks+1, 2) positions of straight constant-velocity motion."""
    return np.asarray(start) + np.asarray(velocity) * dt * np.arange(ticks + 1)[:, None]


def static(point: tuple[float, float], ticks: int) -> np.ndarray:
    return np.repeat(np.asarray(point, dtype=float)[None, None], ticks + 1, axis=0)  # (T+1, 1, 2)


def one_contact(tick: int, ped: int = 0) -> ContactLog:
    i = np.array([tick])
    return ContactLog(tick=i, time=i * DT, a=np.array([ped]), b=np.array([ROBOT]), wall=np.array([-1]),
                      impulse=np.array([1.0]))


# ----------------------------------------------------------------------------------------------------------------
# safety, proxemics, efficiency on a robot passing a standing pedestrian
# ----------------------------------------------------------------------------------------------------------------


def pass_by(offset: float) -> Episode:
    """The robot drives from x = -5 to x = 5 at 1 m/s past a pedestrian standing at (0, offset); goal (5, 0)."""
    return build_episode(line((-5.0, 0.0), (1.0, 0.0), 100), static((0.0, offset), 100), goal=(5.0, 0.0))


def test_passing_a_standing_pedestrian_at_2m_gives_the_geometric_clearance_and_no_collision_course() -> None:
    ep = pass_by(2.0)
    m = compute_metrics(ep)
    assert m["min_clearance_m"] == pytest.approx(2.0 - R_ROBOT - R_PED)
    assert m["min_ttc_s"] == math.inf and m["ttc_exposure_s"] == 0.0
    assert m["collisions"] == m["near_misses"] == 0
    assert m["intimate_time_s"] == m["personal_time_s"] == 0.0 and m["personal_intrusions"] == 0
    # mean clearance: mean_k sqrt(x_k^2 + 4) - 0.55
    x = -5.0 + 0.1 * np.arange(101)
    assert m["mean_clearance_m"] == pytest.approx(np.mean(np.hypot(x, 2.0)) - 0.55)
    # efficiency: a straight path to the goal, 10 s, never stalled, no acceleration
    assert m["outcome"] == "success" and m["time_to_goal_s"] == pytest.approx(10.0)
    assert m["path_length_m"] == pytest.approx(10.0) and m["path_efficiency"] == pytest.approx(1.0)
    assert m["stalled_time_s"] == 0.0 and m["accel_mean_mps2"] == pytest.approx(0.0, abs=1e-9)


def test_passing_at_1_5m_enters_the_personal_zone_for_the_ticks_where_the_surface_gap_is_below_1_2m() -> None:
    ep = pass_by(1.5)
    # sqrt(x^2 + 1.5^2) - 0.55 < 1.2  <=>  |x| < sqrt(1.75^2 - 1.5^2) = 0.901: x = -0.9 .. 0.9, 19 ticks
    assert prox.compute_personal_time(ep) == pytest.approx(1.9)
    assert prox.compute_intimate_time(ep) == 0.0
    assert prox.count_intrusions(ep, 1.2) == 1 and prox.count_intrusions(ep, 0.45) == 0


def test_a_pass_at_0_7m_is_one_near_miss_and_an_intimate_intrusion() -> None:
    ep = pass_by(0.7)  # surface gap 0.15 m < 0.2 m at x = 0
    assert saf.count_near_misses(ep, 0.2) == 1 and saf.count_robot_collisions(ep) == 0
    assert prox.count_intrusions(ep, 0.45) == 1
    # intimate: sqrt(x^2 + 0.49) < 1.0 <=> |x| < 0.714: x = -0.7 .. 0.7, 15 ticks
    assert prox.compute_intimate_time(ep) == pytest.approx(1.5)


def test_clearance_is_swept_between_ticks() -> None:
    """Two ticks of 1 m each: the robot is level with the pedestrian only between instants."""
    ep = build_episode(line((-0.5, 0.0), (10.0, 0.0), 1), static((0.0, 1.0), 1))
    assert saf.compute_min_clearance(ep) == pytest.approx(1.0 - 0.55)
    assert saf.robot_clearance(ep).min() == pytest.approx(math.hypot(0.5, 1.0) - 0.55)


# ----------------------------------------------------------------------------------------------------------------
# time to collision
# ----------------------------------------------------------------------------------------------------------------


def test_head_on_ttc_is_the_gap_over_the_closing_speed() -> None:
    # robot at x = 0 at 1 m/s, pedestrian at x = 5 at -0.5 m/s: gap 4.45 m closing at 1.5 m/s; stop at gap 1.45 m
    ep = build_episode(line((0.0, 0.0), (1.0, 0.0), 20), line((5.0, 0.0), (-0.5, 0.0), 20)[:, None])
    ttc = saf.time_to_collision(ep)[:, 0]
    gap = 4.45 - 1.5 * DT * np.arange(21)
    assert ttc == pytest.approx(gap / 1.5)
    assert saf.compute_min_ttc(ep) == pytest.approx(1.45 / 1.5)
    # exposure below 1.5 s: gap < 2.25 m at ticks 15..19
    assert saf.compute_ttc_exposure(ep, 1.5) == pytest.approx(0.5)


def test_ttc_is_zero_when_overlapping_and_infinite_when_moving_apart() -> None:
    ep = build_episode(line((0.0, 0.0), (-1.0, 0.0), 3), line((0.5, 0.0), (1.0, 0.0), 3)[:, None])
    ttc = saf.time_to_collision(ep)[:, 0]
    assert ttc[0] == 0.0  # centre distance 0.5 < 0.55
    assert np.all(np.isinf(ttc[1:]))


# ----------------------------------------------------------------------------------------------------------------
# collisions, fault, outcome
# ----------------------------------------------------------------------------------------------------------------


def bump_twice() -> Episode:
    """The robot drives into a standing pedestrian (x = 2), backs off, and drives into it again."""
    xs = np.concatenate([np.arange(0, 16) * 0.1, [1.5, 1.5], 1.5 - np.arange(1, 6) * 0.1,
                         1.0 + np.arange(1, 6) * 0.1, [1.5]])
    robot = np.stack([xs, np.zeros_like(xs)], axis=1)
    return build_episode(robot, static((2.0, 0.0), len(xs) - 1))


def test_collision_events_are_rising_edges_and_the_robot_driving_in_is_at_fault() -> None:
    ep = bump_twice()
    ev = find_collision_events(ep)
    # surface gap 2 - x - 0.55 < 0 once x > 1.45: first during tick 14 (x 1.4 -> 1.5), again on the way back in
    assert ev.count == 2 and list(ev.pedestrian) == [0, 0]
    assert ev.tick[0] == 14 and ev.robot_at_fault.all()
    assert ev.robot_approach == pytest.approx([1.0, 1.0]) and ev.pedestrian_approach == pytest.approx([0.0, 0.0])
    assert classify_outcome(ep) is Outcome.COLLISION
    m = compute_metrics(ep)
    assert m["collisions"] == 2 and m["collisions_at_fault"] == 2 and m["outcome"] == "collision"
    assert m["min_clearance_m"] == pytest.approx(2.0 - 1.5 - 0.55)


def test_a_pedestrian_walking_into_a_standing_robot_is_not_the_robots_fault() -> None:
    ep = build_episode(static((0.0, 0.0), 10)[:, 0], line((1.5, 0.0), (-1.0, 0.0), 10)[:, None])
    ev = find_collision_events(ep)
    assert ev.count == 1 and not ev.robot_at_fault[0]
    assert ev.pedestrian_approach[0] == pytest.approx(1.0) and ev.robot_approach[0] == pytest.approx(0.0)


def test_a_contact_record_is_a_collision_even_without_overlap_at_the_instants() -> None:
    ep = build_episode(line((-5.0, 0.0), (1.0, 0.0), 20), static((0.0, 3.0), 20), contacts=one_contact(7))
    ev = find_collision_events(ep)
    assert ev.count == 1 and ev.tick[0] == 7


def test_a_robot_tunnelling_through_a_pedestrian_between_ticks_is_caught_by_the_swept_distance() -> None:
    ep = build_episode(line((-1.0, 0.0), (20.0, 0.0), 1), static((0.0, 0.0), 1))
    assert saf.robot_clearance(ep).min() > 0.0  # never overlapping at an instant
    assert saf.count_robot_collisions(ep) == 1


def test_outcome_priority_planner_error_then_collision_then_success_then_timeout() -> None:
    ok = pass_by(2.0)
    assert classify_outcome(ok) is Outcome.SUCCESS
    short = build_episode(line((-5.0, 0.0), (1.0, 0.0), 50), static((0.0, 2.0), 50), goal=(5.0, 0.0))
    assert classify_outcome(short) is Outcome.TIMEOUT
    bumped = bump_twice()
    assert classify_outcome(bumped) is Outcome.COLLISION
    import dataclasses

    assert classify_outcome(dataclasses.replace(bumped, error="tick 3: planner: boom")) is Outcome.PLANNER_ERROR
    # a collision that happens before the goal spoils the success
    reached = build_episode(line((0.0, 0.0), (1.0, 0.0), 30), static((1.0, 0.0), 30), goal=(3.0, 0.0))
    assert eff.compute_time_to_goal(reached) == pytest.approx(3.0) and classify_outcome(reached) is Outcome.COLLISION


# ----------------------------------------------------------------------------------------------------------------
# efficiency and smoothness
# ----------------------------------------------------------------------------------------------------------------


def test_an_l_shaped_path_has_efficiency_one_over_sqrt2_and_a_pause_counts_as_stalled() -> None:
    leg1 = line((0.0, 0.0), (1.0, 0.0), 30)
    pause = np.repeat(leg1[-1:], 20, axis=0)  # 2 s standing
    leg2 = line((3.0, 0.0), (0.0, 1.0), 30)[1:]
    xy = np.vstack([leg1, pause, leg2])
    ep = build_episode(xy, static((50.0, 50.0), xy.shape[0] - 1), goal=(3.0, 3.0))
    assert eff.compute_path_length(ep) == pytest.approx(6.0)
    assert eff.compute_path_efficiency(ep) == pytest.approx(math.sqrt(18.0) / 6.0)
    assert eff.compute_stalled_time(ep, 0.1) == pytest.approx(2.0)
    assert eff.compute_time_to_goal(ep) == pytest.approx(8.0)


def test_path_efficiency_is_undefined_when_the_goal_is_not_reached() -> None:
    ep = build_episode(line((0.0, 0.0), (1.0, 0.0), 10), static((9.0, 9.0), 10), goal=(5.0, 0.0))
    assert math.isnan(eff.compute_path_efficiency(ep)) and math.isnan(eff.compute_time_to_goal(ep))


def test_a_linear_acceleration_ramp_has_the_known_mean_p95_and_constant_jerk() -> None:
    # a_k = 0.1 k m/s^2 for k = 0..19 (jerk 1 m/s^3): v_k+1 = v_k + a_k dt
    acc = 0.1 * np.arange(20)
    v = np.concatenate([[0.0], np.cumsum(acc * DT)])
    x = np.concatenate([[0.0], np.cumsum(v[1:] * DT)])
    robot_v = np.stack([v, np.zeros_like(v)], axis=1)
    ep = build_episode(np.stack([x, np.zeros_like(x)], axis=1), static((9.0, 9.0), 20), robot_velocity=robot_v)
    assert smooth.robot_acceleration(ep) == pytest.approx(acc)
    assert smooth.compute_mean_acceleration(ep) == pytest.approx(0.95)
    assert smooth.compute_p95_acceleration(ep) == pytest.approx(1.8 + 0.05 * 0.1)  # 0.95 x 19 = 18.05
    assert smooth.compute_mean_jerk(ep) == pytest.approx(1.0) and smooth.compute_p95_jerk(ep) == pytest.approx(1.0)


# ----------------------------------------------------------------------------------------------------------------
# effect on pedestrians
# ----------------------------------------------------------------------------------------------------------------


def test_a_pedestrian_held_up_for_1s_and_one_pushed_onto_a_detour_against_the_counterfactual() -> None:
    t1 = 121
    k = np.arange(t1)
    # pedestrian 0 walks (0, 0) -> (10, 0) at 1 m/s; in the episode it waits 1 s first
    cf0 = np.stack([np.minimum(0.1 * k, 10.0), np.zeros(t1)], axis=1)
    ep0 = np.stack([np.clip(0.1 * (k - 10), 0.0, 10.0), np.zeros(t1)], axis=1)
    act_cf0, act_ep0 = k <= 100, k <= 110
    # pedestrian 1 walks (0, 5) -> (10, 5) in 100 ticks; in the episode via (5, 7), in the same time
    cf1 = np.stack([np.minimum(0.1 * k, 10.0), np.full(t1, 5.0)], axis=1)
    s = np.minimum(k / 100.0, 1.0)
    ep1 = np.stack([10.0 * s, 5.0 + 2.0 * (1.0 - np.abs(2.0 * s - 1.0))], axis=1)
    robot = static((-9.0, -9.0), t1 - 1)[:, 0]
    cf = build_episode(robot, np.stack([cf0, cf1], axis=1), active=np.stack([act_cf0, k <= 100], axis=1))
    ep = build_episode(robot, np.stack([ep0, ep1], axis=1), active=np.stack([act_ep0, k <= 100], axis=1))
    fx = compute_pedestrian_effects(ep, cf)
    detour = 2.0 * math.hypot(5.0, 2.0) - 10.0
    assert fx.path_increase == pytest.approx([0.0, detour])
    assert fx.delay == pytest.approx([1.0, 0.0])
    # pedestrian 0: |0.1 k - 0.1 max(k - 10, 0)| over the common instants 0..100: (5.5 + 90) / 101
    assert fx.deviation[0] == pytest.approx(95.5 / 101)
    m = compute_metrics(ep, counterfactual=cf)
    assert m["ped_delay_mean_s"] == pytest.approx(0.5) and m["ped_delay_max_s"] == pytest.approx(1.0)
    assert m["ped_path_increase_max_m"] == pytest.approx(detour)
    assert m["ped_path_increase_mean_m"] == pytest.approx(detour / 2)
    assert math.isnan(compute_metrics(ep)["ped_delay_mean_s"])  # no counterfactual: NaN


def test_pedestrian_effects_refuse_a_counterfactual_of_another_episode() -> None:
    a = pass_by(2.0)
    b = build_episode(line((0.0, 0.0), (1.0, 0.0), 5), np.zeros((6, 3, 2)))
    with pytest.raises(ValueError, match="counterfactual mismatch"):
        compute_pedestrian_effects(a, b)


# ----------------------------------------------------------------------------------------------------------------
# closed-loop prediction
# ----------------------------------------------------------------------------------------------------------------


def walking_with_forecasts(mean_fn, cov: np.ndarray, ticks: int = 100, h: int = 12, dt_f: float = 0.4) -> Episode:
    """Two pedestrians walking at 1 m/s; forecasts[k] = mean_fn(k) (N, H, 2) with covariance cov (2, 2)."""
    ped = np.stack([line((0.0, 0.0), (1.0, 0.0), ticks), line((0.0, 5.0), (0.0, -1.0), ticks)], axis=1)
    mean = np.stack([mean_fn(k, ped) for k in range(ticks)])
    fl = ForecastLog(mean=mean, cov=np.broadcast_to(cov, (*mean.shape, 2)).copy(), dt=dt_f)
    return build_episode(static((-9.0, -9.0), ticks)[:, 0], ped, forecasts=fl)


def test_a_standing_still_forecast_of_walkers_has_ade_half_the_horizon_and_fde_the_horizon() -> None:
    ep = walking_with_forecasts(lambda k, ped: np.repeat(ped[k][:, None], 12, axis=1), np.eye(2))
    # error at lead tau is tau x 1 m/s; ADE@T averages tau = 0.1 .. T
    ade, fde = pred.compute_ade_fde(ep, 1.0)
    assert (ade, fde) == (pytest.approx(0.55), pytest.approx(1.0))
    ade, fde = pred.compute_ade_fde(ep)
    assert (ade, fde) == (pytest.approx((4.8 + 0.1) / 2), pytest.approx(4.8))
    assert math.isnan(pred.compute_ade_fde(ep, 6.0)[0])  # beyond the forecast horizon


def test_an_exact_constant_velocity_forecast_has_zero_error() -> None:
    vel = np.array([[1.0, 0.0], [0.0, -1.0]])
    ep = walking_with_forecasts(lambda k, ped: ped[k][:, None] + vel[:, None] * 0.4 * np.arange(1, 13)[:, None],
                                0.01 * np.eye(2))
    m = compute_metrics(ep)
    for name in ("pred_ade_m", "pred_fde_m", "pred_ade_1s_m", "pred_fde_2s_m", "pred_fde_4s_m"):
        assert m[name] == pytest.approx(0.0, abs=1e-9), name
    assert m["pred_coverage_50"] == 1.0
    # NLL at e = 0: 0.5 log((2 pi)^2 det S), S = (0.01 + floor) I
    assert m["pred_nll"] == pytest.approx(math.log(2 * math.pi * (0.01 + DEFAULT_THRESHOLDS.nll_cov_floor)))


def test_coverage_and_nll_of_a_calibrated_gaussian_forecast() -> None:
    rng = np.random.default_rng(3)
    cov = np.array([[0.04, 0.01], [0.01, 0.09]])
    chol = np.linalg.cholesky(cov)
    vel = np.array([[1.0, 0.0], [0.0, -1.0]])
    lead = 0.1 * np.arange(1, 5)

    def noisy(k: int, ped: np.ndarray) -> np.ndarray:
        exact = ped[k][:, None] + vel[:, None] * lead[:, None]
        return exact + rng.standard_normal((2, 4, 2)) @ chol.T

    ep = walking_with_forecasts(noisy, cov, ticks=600, h=4, dt_f=0.1)
    th = MetricThresholds(nll_cov_floor=1e-12)
    d2, nll = pred.score_forecasts(ep, th.nll_cov_floor)
    assert d2.size == 2 * sum(601 - h for h in range(1, 5))  # (k, i, h) with the truth t_k + h dt <= 60 s
    for level in (0.5, 0.9, 0.95):
        assert pred.coverage_of(d2, level) == pytest.approx(level, abs=0.03)
    expected = 1.0 + 0.5 * math.log((2 * math.pi) ** 2 * np.linalg.det(cov))  # E[0.5 chi2_2] + 0.5 log det(2 pi S)
    assert pred.nll_of(nll) == pytest.approx(expected, abs=0.06)


def test_closed_loop_scores_are_mairls_gaussian_scores_on_the_floored_covariance() -> None:
    """pred_nll / pred_coverage use mairl.evaluate's scores: the per-(k, i, h) values equal mairl's gaussian_nll
    and mahalanobis2 of each tick's forecast (ForecastLog.at) against the recorded truth, with S = Sigma + floor I."""
    rng = np.random.default_rng(5)
    cov = np.array([[0.04, 0.01], [0.01, 0.09]])
    vel = np.array([[1.0, 0.0], [0.0, -1.0]])
    lead = 0.1 * np.arange(1, 4)

    def noisy(k: int, ped: np.ndarray) -> np.ndarray:
        return ped[k][:, None] + vel[:, None] * lead[:, None] + rng.normal(0.0, 0.1, (2, 3, 2))

    ep = walking_with_forecasts(noisy, cov, ticks=20, h=3, dt_f=0.1)
    floor = 1e-3
    d2, nll = pred.score_forecasts(ep, floor)
    x, ok = pred.truth_at(ep, lead)  # (K, H, N, 2), (K, H, N): the recorded truth at each forecast step
    want_d2, want_nll = [], []
    for k in range(ep.forecasts.mean.shape[0]):
        f = ep.forecasts.at(k)
        floored = GaussianForecast(mean=f.mean, cov=f.cov + floor * np.eye(2), dt=f.dt)
        scorable = ok[k].T  # (N, H)
        want_d2.append(mahalanobis2(floored, x[k].swapaxes(0, 1))[scorable])
        want_nll.append(gaussian_nll(floored, x[k].swapaxes(0, 1))[scorable])
    assert d2.size == 2 * sum(21 - h for h in range(1, 4))  # (k, i, h) with the truth t_k + h dt <= 2 s
    np.testing.assert_array_equal(d2, np.concatenate(want_d2))
    np.testing.assert_array_equal(nll, np.concatenate(want_nll))
    th = MetricThresholds(nll_cov_floor=floor)
    m = compute_metrics(ep, th)
    assert m["pred_nll"] == float(np.mean(nll)) and m["pred_coverage_90"] == coverage(d2, 0.9)


def test_a_pedestrian_who_leaves_is_not_scored_after_leaving() -> None:
    ped = line((0.0, 0.0), (1.0, 0.0), 20)[:, None]
    act = (np.arange(21) <= 10)[:, None]
    mean = np.stack([np.repeat(ped[k][:, None], 2, axis=1) for k in range(20)])
    fl = ForecastLog(mean=mean, cov=np.broadcast_to(np.eye(2), (20, 1, 2, 2, 2)).copy(), dt=0.5)
    ep = build_episode(static((-9.0, -9.0), 20)[:, 0], ped, active=act, forecasts=fl)
    _, ok = pred.truth_at(ep, np.array([0.5, 1.0]))
    assert ok[:, 0, 0].tolist() == [k + 5 <= 10 for k in range(20)]
    assert ok[:, 1, 0].tolist() == [k + 10 <= 10 for k in range(20)]


def test_without_forecasts_the_prediction_metrics_are_nan() -> None:
    m = compute_metrics(pass_by(2.0))
    assert all(math.isnan(m[k]) for k in metric_names() if k.startswith("pred_"))


# ----------------------------------------------------------------------------------------------------------------
# compute time and solver health
# ----------------------------------------------------------------------------------------------------------------


def test_plan_time_statistics_overruns_and_status_counts() -> None:
    times = np.array([0.001] * 8 + [0.2, 0.3])  # two ticks over the 0.1 s period
    status = np.array(["optimal"] * 7 + ["optimal_inaccurate", "fallback", "fallback"])
    ep = build_episode(line((0.0, 0.0), (1.0, 0.0), 10), static((9.0, 9.0), 10), plan_time=times, status=status)
    m = compute_metrics(ep)
    assert m["plan_time_median_ms"] == pytest.approx(1.0) and m["plan_time_max_ms"] == pytest.approx(300.0)
    assert m["plan_time_p95_ms"] == pytest.approx(1e3 * np.percentile(times, 95))
    assert m["plan_overrun_share"] == pytest.approx(0.2)
    assert m["plan_not_ok_ticks"] == 3 and m["plan_fallback_ticks"] == 2
    assert comp.count_statuses(ep) == {"fallback": 2, "optimal": 7, "optimal_inaccurate": 1}
    assert m["plan_status_counts"] == "fallback:2 optimal:7 optimal_inaccurate:1"
    assert math.isnan(m["plan_max_slack_m"])


# ----------------------------------------------------------------------------------------------------------------
# the registry
# ----------------------------------------------------------------------------------------------------------------


def test_the_registry_has_every_metric_with_a_unit_and_rejects_duplicates() -> None:
    names = metric_names()
    assert len(names) == len(set(names))
    for required in ("outcome", "time_to_goal_s", "path_length_m", "path_efficiency", "stalled_time_s", "collisions",
                     "collisions_at_fault", "min_clearance_m", "mean_clearance_m", "near_misses", "min_ttc_s",
                     "ttc_exposure_s", "intimate_time_s", "personal_time_s", "personal_intrusions", "accel_mean_mps2",
                     "accel_p95_mps2", "jerk_mean_mps3", "jerk_p95_mps3", "ped_path_increase_mean_m",
                     "ped_delay_max_s", "ped_deviation_mean_m", "pred_ade_m", "pred_fde_m", "pred_nll",
                     "pred_coverage_50", "pred_coverage_90", "pred_coverage_95", "plan_time_median_ms",
                     "plan_time_p95_ms", "plan_time_max_ms", "plan_overrun_share", "plan_status_counts"):
        assert required in names, required
    table = units()
    assert all(table[n]["unit"] and table[n]["description"] for n in names)
    assert table["min_clearance_m"]["unit"] == "m" and table["plan_time_median_ms"]["unit"] == "ms"
    with pytest.raises(ValueError, match="already registered"):
        register_metric(MetricSpec("collisions", "count", "again", lambda c: 0))
    assert set(compute_metrics(pass_by(2.0))) == set(names)


def test_thresholds_change_the_metrics_and_bad_thresholds_are_rejected() -> None:
    ep = pass_by(0.7)  # surface gap 0.15 m
    assert compute_metrics(ep, MetricThresholds(near_miss_distance=0.1))["near_misses"] == 0
    assert compute_metrics(ep, MetricThresholds(collision_distance=0.16))["collisions"] == 1
    with pytest.raises(ValueError, match="intimate_distance must be < personal_distance"):
        MetricThresholds(intimate_distance=2.0)
    with pytest.raises(ValueError, match="ttc_threshold must be > 0"):
        MetricThresholds(ttc_threshold=0.0)
    assert DEFAULT_THRESHOLDS.to_dict()["personal_distance"] == 1.2
