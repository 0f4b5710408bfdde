"""The MAIRL crowd's contact reflex (socnav.crowds.mairl.contact_reflex): a pedestrian's own command never walks it
into a standing robot or person. The approach cap can be kept within the acceleration limit; all of a
pedestrian's caps hold at once (the velocity nearest the game's that keeps them, a small linear program), also
when avoiding a neighbour would push it into the robot (the cause of the parked-robot contacts of issue 14:
results/crowd/parked_robot.md); in the pymunk world a pedestrian aimed at a parked robot, wedged between it and a
standing person, or followed closely by another, never touches it, and without the reflex it does."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from experiments.parked_robot import parked
from mairl.grouping import closest_approach
from socnav.crowds import make_crowd
from socnav.crowds.mairl import BRAKE_TIME, CONTACT_MARGIN, approach_cap, contact_reflex
from socnav.episode import ROBOT, WALL, Observation, PlanOutput
from socnav.metrics.safety import compute_min_clearance, find_collision_events
from socnav.physics import World, clip_velocity
from socnav.rollout import EpisodeStop, Parked, run_episode
from socnav.scenario import CrowdSpec, PedestrianSpec, RobotSpec, Scenario, WorldSpec

A, DT, VMAX = 5.0, 0.1, 2.5  # the crowd's default max_accel [m/s^2], a scenario's dt [s], max_speed [m/s]
R_PED, R_ROBOT = 0.25, 0.3


def test_approach_cap_is_linear_near_the_margin_and_can_be_kept_within_the_acceleration_limit() -> None:
    x = np.linspace(0.0, 3.0, 3001)
    cap = approach_cap(x, A, DT)
    assert cap[0] == 0.0 and np.all(np.diff(cap) > 0.0)
    near = x <= A * BRAKE_TIME**2
    np.testing.assert_allclose(cap[near], x[near] / BRAKE_TIME, rtol=1e-12)
    # a tick at the cap leaves x - cap dt (> 0: the margin is never closed), where the cap is at most a dt lower
    after = x - cap * DT
    assert np.all(after[1:] > 0.0)
    assert np.all(approach_cap(after, A, DT) >= cap - A * DT - 1e-12)
    # the far branch is the exact discrete braking curve: decelerating by b dt per tick stops at the margin
    t = BRAKE_TIME
    b = A * t / (2 * t - DT)
    far = ~near & (x > 0.5)
    np.testing.assert_allclose(cap[far] ** 2 + b * DT * cap[far], 2 * b * x[far], rtol=1e-12)


def _disc_at(direction: tuple[float, float], gap: float, r_other: float) -> np.ndarray:
    u = np.asarray(direction, dtype=float) / np.linalg.norm(direction)
    return u * (R_PED + r_other + gap)


def _qp_by_active_sets(want: np.ndarray, normals: np.ndarray, caps: np.ndarray) -> np.ndarray:
    """argmin |v - want|^2 s.t. normals v <= caps in 2D, by enumerating the active sets (none, one, two lines)."""
    cands = [want]
    for n, c in zip(normals, caps, strict=True):
        cands.append(want - (want @ n - c) * n)
    for (n1, c1), (n2, c2) in itertools.combinations(zip(normals, caps, strict=True), 2):
        m = np.vstack([n1, n2])
        if abs(np.linalg.det(m)) > 1e-12:
            cands.append(np.linalg.solve(m, [c1, c2]))
    ok = [v for v in cands if np.all(normals @ v <= caps + 1e-9)]
    return min(ok, key=lambda v: float(np.sum((v - want) ** 2)))


def test_the_reflex_keeps_the_robot_cap_when_avoiding_a_neighbour_would_push_the_pedestrian_into_the_robot() -> None:
    # the robot 4 cm off (cap 0), a neighbour 0.3 m off up-left; the pedestrian walks mostly up, a little toward the
    # robot. Removing the robot approach first and then the neighbour approach (one pass, nearest disc first, the
    # pre-fix reflex) gives (0.23, 0.69): 0.23 m/s into the robot. All caps together:
    robot = _disc_at((1.0, 0.0), 0.04, R_ROBOT)
    neighbour = _disc_at((-0.6, 0.8), 0.3, R_PED)
    want = np.array([[0.2, 1.0], [0.0, 0.0]])  # the pedestrian, the standing neighbour
    pos, vel = np.vstack([np.zeros(2), neighbour]), np.array([[0.1, 0.6], [0.0, 0.0]])
    out = contact_reflex(want, pos, vel, np.full(2, R_PED), robot[None], np.array([R_ROBOT]), VMAX, A, DT)[0]
    normals = np.array([[1.0, 0.0], [-0.6, 0.8]])
    caps = np.array([0.0, float(approach_cap(np.array(0.5 * (0.3 - CONTACT_MARGIN)), A, DT))])
    assert out @ normals[0] <= 1e-12  # not toward the robot
    assert out @ normals[1] <= caps[1] + 1e-12
    best = _qp_by_active_sets(want[0], normals, caps)
    assert np.linalg.norm(best - vel[0]) < A * DT  # the acceleration disc is not binding here
    np.testing.assert_allclose(out, best, atol=1e-9)


def test_the_reflex_keeps_a_free_pedestrians_velocity_and_gives_a_realizable_one_when_it_must_act() -> None:
    rng = np.random.default_rng(4)
    pos = rng.uniform(-2.0, 2.0, (16, 2))
    pos = pos[np.all(np.linalg.norm(pos[:, None] - pos[None], axis=-1) + np.eye(16) * 9 > 2 * R_PED, axis=1)]
    robot = np.array([[0.0, 0.0]])
    pos = pos[np.linalg.norm(pos - robot, axis=1) > R_PED + R_ROBOT + 0.01]
    m = pos.shape[0]
    # walking roughly toward the robot at the origin, so that many are on a collision course with it or each other
    heading = -pos / np.linalg.norm(pos, axis=1)[:, None]
    vel = 1.0 * heading + rng.normal(0.0, 0.4, (m, 2))
    want = vel + rng.normal(0.0, 0.3, (m, 2))
    rad = np.full(m, R_PED)
    out = contact_reflex(want, pos, vel, rad, robot, np.array([R_ROBOT]), VMAX, A, DT)
    # every row either unchanged or within the acceleration disc
    changed = np.any(out != want, axis=1)
    assert changed.any() and not changed.all()
    assert np.all(np.linalg.norm(out[changed] - vel[changed], axis=1) <= A * DT + 1e-12)
    # far from everyone (> 1 m surface distance): never changed
    others = np.vstack([pos, robot])
    other_vel = np.vstack([vel, np.zeros((1, 2))])
    gap = np.linalg.norm(pos[:, None] - others[None], axis=-1) - R_PED - np.r_[rad, R_ROBOT][None]
    gap[np.arange(m), np.arange(m)] = np.inf
    assert not np.any(changed & (gap.min(axis=1) > 1.0))
    share = np.r_[np.full(m, 0.5), 1.0]

    def binding(i: int, v: np.ndarray) -> np.ndarray:
        """The near discs whose cap binds on i's velocity v: the robot, and the pedestrians on a collision course."""
        js = np.flatnonzero(gap[i] < 1.0)
        miss = closest_approach(pos[i][None], v[None], np.inf, others[js], other_vel[js])[0]
        return js[(js == m) | (miss < R_PED + np.r_[rad, R_ROBOT][js] + CONTACT_MARGIN)]

    def caps(i: int, js: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Unit vectors toward discs js and their caps (a receding pedestrian's braking distance counted)."""
        d = others[js] - pos[i]
        n = d / np.linalg.norm(d, axis=1)[:, None]
        recede = np.maximum(np.sum(n * other_vel[js], axis=1), 0.0)
        x = np.maximum(gap[i, js] - CONTACT_MARGIN, 0.0) + recede**2 / (2 * A)
        return n, approach_cap(share[js] * x, A, DT)

    checked = kept = 0
    for i in range(m):
        if np.linalg.norm(out[i] - vel[i]) >= A * DT * (1.0 - 1e-6):
            continue  # the acceleration disc binds (or a row the physics would clip): not a plain projection
        # the result keeps the cap of every disc it is on a collision course with
        js = binding(i, out[i])
        normals, c = caps(i, js)
        assert np.all(normals @ out[i] <= c + 1e-9)
        kept += js.size
        if changed[i]:
            # it also keeps the caps that bind on the command, and it is the nearest velocity to want keeping the
            # caps it is tight against (a projection onto a polygon is the projection onto its active sides)
            first = binding(i, clip_velocity(want[i][None], vel[i][None], VMAX, A, DT)[0])
            normals, c = caps(i, first)
            assert np.all(normals @ out[i] <= c + 1e-9)
            near = np.flatnonzero(gap[i] < 1.0)
            normals, c = caps(i, near)
            tight = near[normals @ out[i] >= c - 1e-9]
            assert tight.size > 0
            best = _qp_by_active_sets(want[i], *caps(i, tight))
            np.testing.assert_allclose(out[i], best, atol=1e-9)
            checked += 1
    assert checked > 0 and kept > 0


def _world(starts: list[tuple[float, float]]) -> tuple[World, Scenario]:
    s = Scenario(robot=RobotSpec(start=(0.0, 0.0), goal=(0.0, -45.0), radius=R_ROBOT),
                 world=WorldSpec(bounds=(-20.0, 20.0, -50.0, 20.0)), duration=10.0, crowd=CrowdSpec(model="mairl"),
                 pedestrians=tuple(PedestrianSpec(start=p, goal=p, radius=R_PED) for p in starts))
    w = World(s, np.full(len(starts), R_PED))
    for i, p in enumerate(starts):
        w.spawn(i, np.asarray(p))
    return w, s


def _walk(starts: list[tuple[float, float]], goals: list[tuple[float, float]], speeds: list[float], reflex: bool,
          ticks: int = 80) -> tuple[int, float]:
    """Pedestrians walking straight to their goals at their speeds (0: standing) around a parked robot at the
    origin, their commands through the reflex or not. Returns (robot contacts, smallest robot surface gap [m])."""
    w, s = _world(starts)
    goal, speed = np.asarray(goals, dtype=float), np.asarray(speeds, dtype=float)
    rad = np.full(len(starts), R_PED)
    smallest = np.inf
    for _ in range(ticks):
        ws, rs = w.state()
        e = goal - ws.position
        dist = np.linalg.norm(e, axis=1)
        want = e / np.maximum(dist, 1e-9)[:, None] * np.minimum(speed, dist / s.dt)[:, None]
        if reflex:
            want = contact_reflex(want, ws.position, ws.velocity, rad, rs.position[None], np.array([rs.radius]),
                                  s.crowd.max_speed, s.crowd.max_accel, s.dt)
        w.command(want, np.zeros(2))
        w.step()
        ws, rs = w.state()
        smallest = min(smallest, float(np.min(np.linalg.norm(ws.position - rs.position, axis=1)) - R_PED - R_ROBOT))
    c = w.contacts()
    return int(np.count_nonzero((c.a == ROBOT) | (c.b == ROBOT))), smallest


CASES = {
    # aimed at the robot's centre at 1.5 m/s and at the crowd's speed limit
    "aimed": ([(0.0, -3.0)], [(0.0, 3.0)], [1.5]),
    "aimed_at_max_speed": ([(0.0, -3.0)], [(0.0, 3.0)], [VMAX]),
    # a walker sliding past the robot into the 0.55 m gap between it and a standing person (too narrow for it
    # with the margins): avoiding the person pushes it toward the robot (the pre-fix reflex let it touch)
    "wedged_by_a_standing_person": ([(0.3, 2.5), (1.1, 0.0)], [(0.0, -2.5), (1.1, 0.0)], [1.0, 0.0]),
    # a slow walker toward the robot with a fast one right behind it
    "followed_closely": ([(0.0, -1.0), (0.0, -3.0)], [(0.0, 3.0), (0.0, 3.0)], [0.3, 1.5]),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_in_the_physics_a_pedestrian_never_touches_a_parked_robot_with_the_reflex_and_does_without(case: str) -> None:
    starts, goals, speeds = CASES[case]
    contacts, smallest = _walk(starts, goals, speeds, reflex=True)
    assert contacts == 0
    assert smallest >= CONTACT_MARGIN - 1e-6
    contacts, smallest = _walk(starts, goals, speeds, reflex=False)
    assert contacts > 0 and smallest < 0.0


class _ParkedUntil(Parked):
    """The parked robot, ending the episode (EpisodeStop) at tick `stop`: the same episode as a full one up to
    there (the pedestrians are expanded for the scenario's whole duration)."""

    def __init__(self, stop: int) -> None:
        self.stop = stop

    def plan(self, observation: Observation) -> PlanOutput:
        if observation.tick >= self.stop:
            raise EpisodeStop
        return super().plan(observation)


@pytest.mark.parametrize(("scenario", "seed", "ticks"),
                         [("intersection_wen", 112, 40), ("intersection_dense", 134, 60)])
def test_the_shipped_crowd_does_not_walk_into_a_parked_robot_in_development_episodes_that_had_a_contact(
        scenario: str, seed: int, ticks: int) -> None:
    # development seeds of experiments/parked_robot.py (not its measuring seeds 0-19): before the fix a pedestrian
    # walked into the robot in tick 20 (intersection_wen) and tick 40 (intersection_dense), squeezed toward it by the
    # one-pass reflex while avoiding a neighbour
    ep = run_episode(parked(scenario), _ParkedUntil(ticks), make_crowd("mairl"), seed)
    assert ep.num_ticks == ticks
    ev = find_collision_events(ep)
    assert ev.count == 0
    assert compute_min_clearance(ep) > 0.0


def test_a_pedestrian_is_not_spawned_on_a_course_into_the_robot_within_the_reaction_time() -> None:
    # 0.15 m from the parked robot's surface (more than spawn_clearance 0.05), entering at 1.3 m/s: toward the robot
    # it would touch it in 0.15 / 1.3 = 0.12 s < physics.spawn_reaction_time (1 s), so it waits (here for ever: the
    # robot stays); away from it, or across at the same distance (closest approach 0.7 m > 0.55 m), it enters at once
    def scenario(velocity: tuple[float, float]) -> Scenario:
        return Scenario(robot=RobotSpec(start=(0.0, 0.0), goal=(0.0, -45.0), radius=R_ROBOT),
                        world=WorldSpec(bounds=(-20.0, 20.0, -50.0, 20.0)), duration=3.0,
                        crowd=CrowdSpec(model="straight_line"),
                        pedestrians=(PedestrianSpec(start=(0.0, -0.7), goal=(0.0, 5.0), radius=R_PED,
                                                    velocity=velocity),))

    toward = run_episode(scenario((0.0, 1.3)), Parked(), make_crowd("straight_line"), 0)
    assert toward.ped_spawn_tick[0] == -1 and toward.spawn_delayed == 1
    assert find_collision_events(toward).count == 0
    for velocity in ((0.0, -1.3), (1.3, 0.0)):
        ep = run_episode(scenario(velocity), Parked(), make_crowd("straight_line"), 0)
        assert ep.ped_spawn_tick[0] == 0


def test_wall_points_are_each_pedestrians_closest_points_of_the_near_wall_edges() -> None:
    from socnav.crowds.mairl import REFLEX_RANGE, wall_points

    segments = np.array([[[0.0, 1.0], [4.0, 1.0]], [[10.0, -5.0], [10.0, 5.0]]])  # a near edge and a far one
    pos = np.array([[1.0, 0.0], [6.0, 0.0], [1.0, -3.0]])
    rad = np.full(3, 0.25)
    pts = wall_points(pos, rad, segments, 0.05)
    # pedestrian 0: (1, 1) at surface gap 1 - 0.3 = 0.7 < REFLEX_RANGE; pedestrian 1: the edge's end (4, 1) at
    # sqrt(5) - 0.3; pedestrian 2 and the far edge: out of range
    assert REFLEX_RANGE == 1.0
    np.testing.assert_allclose(pts, [[1.0, 1.0]])
    assert wall_points(pos, rad, np.zeros((0, 2, 2)), 0.05).shape == (0, 2)


def _into_wall(tmp_path, monkeypatch, walls_in_reflex: bool) -> tuple[int, float]:
    """A MAIRL pedestrian whose goal lies behind a wall straight ahead (the game knows no walls, so its actions
    drive into it): (wall contacts, smallest surface gap to the wall [m]) in a 6 s episode."""
    import socnav.crowds.mairl as crowd_module
    from mairl.population import WeightPopulation
    from socnav.scenario import CrowdSpec, MairlCrowdParams, PedestrianSpec, RobotSpec, Scenario, Wall, WorldSpec

    WeightPopulation(("goal", "speed", "effort", "proximity", "ttc"),
                     np.log([0.01092, 0.2684, 0.3621, 0.00407, 0.0861]), 1e-12 * np.eye(5)).save(tmp_path / "w.json")
    if not walls_in_reflex:
        monkeypatch.setattr(crowd_module, "wall_points", lambda *args: np.zeros((0, 2)))
    wall = Wall("w", ((2.0, -3.0), (2.0, 3.0)), closed=False)
    s = Scenario(robot=RobotSpec(start=(0.0, -40.0), goal=(0.0, -45.0)),
                 world=WorldSpec(bounds=(-20.0, 20.0, -50.0, 20.0), walls=(wall,)), duration=6.0,
                 pedestrians=(PedestrianSpec(start=(-2.0, 0.3), goal=(6.0, 0.0), velocity=(1.3, 0.0)),),
                 crowd=CrowdSpec(model="mairl", mairl=MairlCrowdParams(weights=str(tmp_path / "w.json"),
                                                                       temperature=0.0)))
    ep = run_episode(s, Parked(), make_crowd("mairl"), seed=0)
    x = ep.ped_states[ep.ped_active[:, 0], 0, 0]
    gap = float(np.min(2.0 - x - 0.25 - s.physics.wall_radius))
    return int(np.count_nonzero((ep.contacts.a == 0) & (ep.contacts.b == WALL))), gap


def test_the_reflex_keeps_a_mairl_pedestrian_off_a_wall_its_game_drives_it_into(tmp_path, monkeypatch) -> None:
    contacts, gap = _into_wall(tmp_path, monkeypatch, True)
    assert contacts == 0 and gap >= CONTACT_MARGIN - 1e-6
    contacts, gap = _into_wall(tmp_path, monkeypatch, False)
    assert contacts > 0 and gap < 0.0  # without the wall caps it walks into the wall and sinks into it


FAST = {
    # a mover at 6 m/s heading at a standing person
    "oncoming": ((0.0, 0.0), (0.0, 0.0), (12.0, 0.05), (-6.0, 0.0)),
    # a mover at 4.5 m/s 6 m behind a leader at 2.5 m/s who stops once the mover is within 1.5 m (it arrives)
    "follower": ((0.0, 0.0), (-2.5, 0.0), (6.0, 0.0), (-4.5, 0.0)),
}


@pytest.mark.parametrize("case", sorted(FAST))
def test_a_fast_mover_brakes_before_it_is_within_reflex_range_and_never_touches_the_pedestrian_ahead(
        case: str) -> None:
    """A mover at 4.5-6 m/s (a scooter among Speedway's 'pedestrians') toward a standing or stopping person, with
    the physics' 5 m/s^2: it needs 2-3.6 m to stand, more than REFLEX_RANGE (1 m), so the reflex must take the pair
    in while it is still farther away (approaching faster than its cap allows by the next tick)."""
    from socnav.crowds.mairl import REFLEX_RANGE

    p0, v0, p1, v1 = (np.array(v, dtype=float) for v in FAST[case])
    s = Scenario(robot=RobotSpec(start=(0.0, -40.0), goal=(0.0, -45.0)),
                 world=WorldSpec(bounds=(-30.0, 30.0, -50.0, 20.0)), duration=10.0,
                 crowd=CrowdSpec(model="mairl", max_speed=6.0, max_accel=5.0),
                 pedestrians=(PedestrianSpec(start=tuple(p0), goal=tuple(p0)),
                              PedestrianSpec(start=tuple(p1), goal=(-12.0, p1[1]))))
    w = World(s, np.full(2, R_PED))
    w.spawn(0, p0, v0)
    w.spawn(1, p1, v1)
    rad = np.full(2, R_PED)
    gaps, speeds = [], []
    for _ in range(40):
        ws, _ = w.state()
        lead = v0 if np.linalg.norm(ws.position[1] - ws.position[0]) - 2 * R_PED > 1.5 else np.zeros(2)
        want = np.array([lead, v1])  # the person ahead stands (or walks on, then stops); the mover keeps going
        want = contact_reflex(want, ws.position, ws.velocity, rad, np.zeros((0, 2)), np.zeros(0), 6.0, 5.0, s.dt)
        w.command(want, np.zeros(2))
        w.step()
        ws, _ = w.state()
        gaps.append(float(np.linalg.norm(ws.position[1] - ws.position[0])) - 2 * R_PED)
        speeds.append(float(np.linalg.norm(ws.velocity[1])))
    c = w.contacts()
    assert not np.any((c.a == 0) & (c.b == 1))
    assert min(gaps) >= CONTACT_MARGIN - 1e-6
    # if it came within REFLEX_RANGE at all, it was already slow enough to stand within the range
    k = next((i for i, g in enumerate(gaps) if g < REFLEX_RANGE), None)
    assert k is None or speeds[k] ** 2 / (2 * 5.0) <= REFLEX_RANGE
    assert max(speeds[:2]) > 4.0  # and it did come in fast
