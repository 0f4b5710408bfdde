"""`mairl`: the game crowd. Pedestrians play receding-horizon max-ent dynamic games over groups of neighbours (and
the robot), with weights per pedestrian drawn from the learned population, and act on the Gaussian feedback
policies (see `MairlCrowd`)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mairl import DoubleIntegrator, Game, GameSolverConfig, solve_game
from mairl.dynamics import constant_velocity_rollout
from mairl.features import FeatureParams
from mairl.grouping import (  # noqa: F401 (socnav.crowds re-exports)
    NeighbourGroup,
    closest_approach,
    companions,
    group_neighbours,
    relative_closest_approach,
)
from mairl.population import WeightPopulation, load_default_crowd_population
from mairl.solver import GamePolicySolution, solve_games
from socnav.crowds.base import RouteFollower, unit
from socnav.episode import RobotState, WorldState
from socnav.geometry import closest_points
from socnav.orca import solve_lp2, solve_lp3
from socnav.physics import clip_velocity
from socnav.scenario import Pedestrians, Scenario

ROBOT_EFFORT_FACTOR = 10.0
"""The robot's row in a pedestrian game: effort weight = this x the population median (a near-constant-velocity
prediction of the robot, not a controller)."""

ROBOT_ROW = -2
"""A stacked plan's row that is the robot (see MairlCrowd._stack_plans)."""
PAD_ROW = -1
"""A stacked plan's padding row."""

CONTACT_MARGIN = 0.05
"""The contact reflex (`contact_reflex`) keeps a pedestrian's own approach from closing a surface gap below this
[m]."""
BRAKE_TIME = 0.3
"""The contact reflex lets a pedestrian close its part of (gap - CONTACT_MARGIN) toward a disc in no less than this
[s] (the game step) near the margin (see `approach_cap`)."""
REFLEX_RANGE = 1.0
"""Discs within this surface distance [m] are checked by the contact reflex."""

REFLEX_ROUNDS = 3
"""The contact reflex adds the caps of pedestrians its own correction puts on a collision course for at most this
many rounds; then every near disc's cap binds (see `contact_reflex`)."""

ARRIVAL_DISTANCE = 1.0
"""Within goal_tolerance + this [m] of its final goal a pedestrian walks straight onto it: the game has no notion
of leaving, and a noisy walker could otherwise pass its goal just outside the tolerance and circle it."""


def equilibrium_lookahead_time(theta_goal: np.ndarray, theta_speed: np.ndarray, theta_effort: np.ndarray,
                               game_dt: float, horizon: int, terminal_goal_scale: float,
                               replan_time: float) -> np.ndarray:
    """Lookahead times tau (N,) [s]: a lone agent replanning every `replan_time` [s] toward a goal v_pref tau ahead
    walks at its preferred speed on average.

    Along its heading a lone agent's game is one-dimensional LQ: state z = (e, w, 1) with e = p - L, w = v - v_pref,
    stage cost theta_g e^2 + theta_s w^2 + theta_e u^2 (the goal term x terminal_goal_scale at T), exact
    double-integrator steps. The backward Riccati pass gives u_t = -K_t z_t, and the closed loop from
    z_0 = (-L, w_0, 1) is affine in (L, w_0). A goal fixed at L makes each plan slow down toward it, so the
    receding-horizon walk is a periodic cycle; its steady state has two conditions, linear in (L, w_0):
    periodic, w(replan_time) = w_0, and on average at v_pref, p(replan_time) - p(0) = v_pref replan_time.
    L is proportional to v_pref, so tau = L / v_pref is a per-agent constant of its weights (the speed feature is
    (|v| - v_pref)^2, linear along the heading while v > 0).

    theta_goal, theta_speed, theta_effort (N,) feature weights (effort > 0) of each agent.
    """
    n = theta_goal.shape[0]
    h = game_dt
    a = np.array([[1.0, h, h], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])  # v_pref = 1: e' = e + (w + 1) h + h^2/2 u
    b = np.array([0.5 * h * h, h, 0.0])
    q = np.zeros((n, 3, 3))
    q[:, 0, 0], q[:, 1, 1] = theta_goal, theta_speed
    v = q.copy()
    v[:, 0, 0] *= terminal_goal_scale  # (N, 3, 3) terminal value Hessian
    gains = np.zeros((horizon, n, 3))
    for t in reversed(range(horizon)):  # backward Riccati pass
        vb = v @ b  # (N, 3)
        s = theta_effort + vb @ b  # (N,)
        gains[t] = (vb @ a) / s[:, None]  # u = -K z
        av = np.einsum("ji,njk->nik", a, v)  # A^T V (N, 3, 3)
        v = q + av @ a - np.einsum("ni,nj->nij", av @ b, gains[t])
    step = min(int(np.floor(replan_time / h + 1e-9)), horizon - 1)
    r = replan_time - step * h
    z = np.zeros((3, n, 3))  # closed loop from the unit parts of z_0: (-1, 0, 0) L, (0, 1, 0) w_0, (0, 0, 1)
    z[0, :, 0], z[1, :, 1], z[2, :, 2] = -1.0, 1.0, 1.0
    for t in range(step):
        u = -np.sum(gains[t] * z, axis=-1)  # (3, N)
        z = z @ a.T + u[..., None] * b
    u = -np.sum(gains[step] * z, axis=-1)  # (3, N)
    w_end = z[..., 1] + u * r  # (3, N) parts of w(replan_time)
    e_end = z[..., 0] + (z[..., 1] + z[..., 2]) * r + 0.5 * u * r * r  # (3, N) parts of e(replan_time)
    # [w_end_L, w_end_w - 1] [L, w0]^T = -w_end_c ;  [e_end_L + 1, e_end_w] [L, w0]^T = replan_time - e_end_c
    m = np.stack([np.stack([w_end[0], w_end[1] - 1.0], -1), np.stack([e_end[0] + 1.0, e_end[1]], -1)], -2)
    rhs = np.stack([-w_end[2], replan_time - e_end[2]], -1)  # (N, 2)
    sol = np.linalg.solve(m, rhs[..., None])[..., 0]  # (N, 2): L, w0
    return np.clip(sol[:, 0], 0.0, 2.0 * horizon * h)


def route_lookahead(position: np.ndarray, route: np.ndarray, index: np.ndarray, distance: np.ndarray) -> np.ndarray:
    """The point `distance` (N,) [m] ahead along each pedestrian's remaining route: its position, then the waypoints
    route[i, index[i]:]. Where the route is shorter, the point lies beyond the route's end along its last leg (on
    the final leg: along the direction from the position to the goal), so a pedestrian walks through its goal
    at its preferred speed instead of stopping (and orbiting) there; it leaves at the goal tolerance.

    position (N, 2) [m], route (N, K, 2) [m], index (N,) current target index -> (N, 2) [m].
    """
    n, k = route.shape[:2]
    out = np.zeros((n, 2))
    cur = position.astype(float).copy()
    last_dir = np.zeros((n, 2))
    remaining = distance.astype(float).copy()
    done = np.zeros(n, dtype=bool)
    for j in range(k):
        take = (j >= index) & ~done  # (N,)
        e, length = unit(route[:, j] - cur)  # (N, 2), (N,)
        last_dir = np.where((take & (length > 1e-9))[:, None], e, last_dir)
        reach = take & (length >= remaining)
        out[reach] = cur[reach] + e[reach] * remaining[reach, None]
        done |= reach
        remaining = np.where(take & ~reach, remaining - length, remaining)
        cur = np.where(take[:, None], route[:, j], cur)
    out[~done] = cur[~done] + last_dir[~done] * remaining[~done, None]
    return out


def approach_cap(x: np.ndarray, max_accel: float, dt: float, brake_time: float = BRAKE_TIME) -> np.ndarray:
    """The largest speed [m/s] at which an agent may approach a disc with x [m] of (its share of) the gap above the
    contact margin left, such that it can keep to the cap on every later tick within its acceleration limit.

    cap(x) = min(x / T, sqrt(2 b x + (b dt / 2)^2) - b dt / 2), T = max(brake_time, dt), b = a T / (2 T - dt).
    Near the margin (x <= a T^2) the linear law: the gap above the margin shrinks by the factor 1 - dt / T per
    tick, so it is never closed, and the speed drop per tick, v dt / T, is at most a dt because v <= a T there.
    Farther out the exact discrete braking curve at deceleration b <= a: from v = cap(x), a tick at v leaves
    x - v dt, where the cap is exactly v - b dt (v^2 + b dt v = 2 b x). The two branches meet at v = a T.

    x (...) [m] >= 0, max_accel a [m/s^2], dt [s] the control period -> (...) [m/s].
    """
    t = max(brake_time, dt)
    b = max_accel * t / (2.0 * t - dt)
    c = 0.5 * b * dt
    return np.minimum(x / t, np.sqrt(2.0 * b * x + c * c) - c)


def contact_reflex(want: np.ndarray, position: np.ndarray, velocity: np.ndarray, radius: np.ndarray,
                   obstacle_position: np.ndarray, obstacle_radius: np.ndarray, max_speed: float, max_accel: float,
                   dt: float) -> np.ndarray:
    """Desired velocities (M, 2) [m/s] of M pedestrians with every approach toward a near disc capped, jointly.

    For pedestrian i and each disc j within REFLEX_RANGE surface distance g_ij, or farther but closing faster than
    its cap (below) would allow by the next tick (a fast mover; such a pair of pedestrians counts for both) (the
    other pedestrians, sharing the gap half and half, and the obstacles, e.g. a seen robot or a wall point, whose
    gap is wholly i's), n_ij the unit vector from i
    to j: the half-plane v . n_ij <= approach_cap(share_ij (max(g_ij - CONTACT_MARGIN, 0) + s_ij^2 / (2
    max_accel))), where s_ij = max(v_j . n_ij, 0) is the speed at which another pedestrian j walks away from i (0
    for an obstacle): s_ij^2 / (2 max_accel) is the least distance j covers before it could stand, so the gap
    counted is the gap to j's stopping point, which j's braking leaves unchanged. A walker may follow another at a
    braking-safe distance; its approach to a standing or oncoming disc is capped as before. The caps are >= 0, so
    standing still satisfies all of them at once. A cap binds only on a collision course: an obstacle's always;
    another pedestrian's only while i's velocity against j's current velocity would, kept, bring their centres
    within r_i + r_j + CONTACT_MARGIN (mairl.grouping.closest_approach, no time limit). Walkers passing each other
    clear of the margin keep their pace instead of being slowed by the part of their velocity along the line
    between them. When i's corrected velocity puts another near pedestrian on a collision course, that one's cap
    is added and the correction is redone, for at most REFLEX_ROUNDS rounds; then every near disc's cap binds.
    If the velocity the physics would realize from want_i (socnav.physics.clip_velocity: within max_accel dt of
    velocity_i, then max_speed) is inside every binding half-plane, want_i is kept. Otherwise the result is the
    velocity closest to want_i among those inside all binding half-planes and within max_accel dt of velocity_i
    (so the physics realizes it as is): a 2D linear program over the binding constraints together
    (socnav.orca.solve_lp2). If no such velocity exists (a pedestrian already approaching faster than it can
    brake), the one in that disc with the smallest largest violation (socnav.orca.solve_lp3). The
    speed limit can only shrink a velocity toward 0, which keeps it inside.

    want, position, velocity (M, 2), radius (M,), obstacle_position (K, 2) [m], obstacle_radius (K,) [m];
    max_speed [m/s], max_accel [m/s^2], dt [s] the physics' limits and control period -> (M, 2) [m/s].
    """
    m = position.shape[0]
    if m == 0:
        return want
    other_pos = np.vstack([position, obstacle_position.reshape(-1, 2)])  # (M + K, 2)
    other_rad = np.concatenate([radius, obstacle_radius.reshape(-1)])
    # component arithmetic (the same values as the vector norms and dot products)
    dx = other_pos[None, :, 0] - position[:, None, 0]  # (M, M + K): i -> j
    dy = other_pos[None, :, 1] - position[:, None, 1]
    dist = np.sqrt(dx * dx + dy * dy)  # (M, M + K)
    gap = dist - radius[:, None] - other_rad[None, :]
    near = (gap < REFLEX_RANGE) & (dist > 1e-9)
    near[np.arange(m), np.arange(m)] = False
    safe = np.maximum(dist, 1e-9)
    nx, ny = dx / safe, dy / safe  # (M, M + K) unit vectors i -> j
    other_vel = np.vstack([velocity, np.zeros((obstacle_radius.size, 2))])  # (M + K, 2)
    x = np.maximum(gap - CONTACT_MARGIN, 0.0)
    # a pedestrian walking away from i at s along n covers at least s^2 / (2 max_accel) more before it could stand:
    # the gap to its stopping point, which its braking leaves unchanged
    recede = np.maximum(nx[:, :m] * velocity[None, :, 0] + ny[:, :m] * velocity[None, :, 1], 0.0)  # (M, M)
    x[:, :m] += recede * recede / (2.0 * max_accel)
    x[:, :m] *= 0.5  # the gap to another pedestrian is shared half and half; an obstacle's is wholly i's
    # beyond REFLEX_RANGE a disc is near too when i approaches it faster than its cap (below) allows by the next
    # tick: a fast mover (or a fast follower) must start braking before it is within REFLEX_RANGE of someone
    approach = nx * velocity[:, None, 0] + ny * velocity[:, None, 1]  # (M, M + K): i's own speed toward j
    fast = ~near & (dist > 1e-9) & (approach > max_accel * dt)  # (dist > 0 leaves out i itself)
    if fast.any():
        fi, fj = np.nonzero(fast)
        near[fi, fj] = approach[fi, fj] > approach_cap(x[fi, fj], max_accel, dt) - max_accel * dt
        near[:, :m] |= near[:, :m].T  # a pair of pedestrians is near for both (each keeps its half of the gap)
    if not near.any():
        return want
    cap = approach_cap(x, max_accel, dt)  # (M, M + K)
    contact = radius[:, None] + other_rad[None, :] + CONTACT_MARGIN  # (M, M + K) centre distance of the margin
    obstacle = np.zeros(near.shape, dtype=bool)
    obstacle[:, m:] = True

    ii, jj = np.nonzero(near & ~obstacle)  # the near pedestrian pairs: the only ones whose course is tested

    def binding(v: np.ndarray) -> np.ndarray:
        """(M, M + K): the near discs whose cap binds on velocities v (M, 2): every obstacle, and each pedestrian
        whose straight-line closest approach at v against its current velocity comes within the margin
        (mairl.grouping.closest_approach, element by element on the near pairs only)."""
        out = near & obstacle
        out[ii, jj] = relative_closest_approach(position[ii] - other_pos[jj], v[ii] - other_vel[jj],
                                                np.inf) < contact[ii, jj]
        return out

    out = want.copy()
    result = clip_velocity(out, velocity, max_speed, max_accel, dt)  # (M, 2) what the physics would realize
    active = binding(result)
    for round_ in range(REFLEX_ROUNDS + 1):
        if round_ == REFLEX_ROUNDS:  # still adding discs: every near disc binds, as without the course test
            active = near.copy()
        over = active & (nx * result[:, None, 0] + ny * result[:, None, 1] > cap + 1e-12)  # (M, M + K)
        rows = np.flatnonzero(over.any(axis=1))
        if rows.size == 0:
            break
        out[rows] = _keep_caps(want[rows], velocity[rows], nx[rows], ny[rows], active[rows], cap[rows], gap[rows],
                               max_accel, dt)
        result = clip_velocity(out, velocity, max_speed, max_accel, dt)
        grown = active | binding(result)
        if np.array_equal(grown, active):
            break
        active = grown
    return out


def wall_points(position: np.ndarray, radius: np.ndarray, segments: np.ndarray, wall_radius: float) -> np.ndarray:
    """(W, 2) [m] the wall points the contact reflex treats as obstacle discs of radius `wall_radius`: for each of
    the M pedestrians at position (M, 2) with radius (M,) [m], the closest point of each wall edge of segments
    (S, 2, 2) [m] whose surface gap to it is below REFLEX_RANGE (every point of a wall is an obstacle for everyone,
    so the set is shared)."""
    if segments.shape[0] == 0 or position.shape[0] == 0:
        return np.zeros((0, 2))
    q, _ = closest_points(position, segments)  # (S, M, 2)
    gap = np.linalg.norm(q - position[None], axis=-1) - radius[None] - wall_radius  # (S, M)
    return q[gap < REFLEX_RANGE]


def _keep_caps(want: np.ndarray, velocity: np.ndarray, nx: np.ndarray, ny: np.ndarray, active: np.ndarray,
               cap: np.ndarray, gap: np.ndarray, max_accel: float, dt: float) -> np.ndarray:
    """For R pedestrians: the velocity (R, 2) nearest want (R, 2) inside every active half-plane n . v <= cap
    and within max_accel dt of velocity (R, 2) (see `contact_reflex`). nx, ny, cap, gap (R, D) per disc; active
    (R, D) bool, at least one per row."""
    n = np.stack([nx, ny], axis=-1)  # (R, D, 2)
    out = want.copy()
    reach = max_accel * dt * (1.0 - 1e-9)  # strictly inside the physics' acceleration disc
    # shortcut, exact: if want's projection onto the half-plane it breaks most is inside all the others and the
    # acceleration disc, it is the nearest point of their intersection (which lies in that half-plane)
    w_n = np.einsum("rkd,rd->rk", n, want)  # (R, D)
    excess = np.where(active, w_n - cap, -np.inf)
    worst = np.argmax(excess, axis=1)
    ar = np.arange(want.shape[0])
    e = np.maximum(excess[ar, worst], 0.0)
    proj = want - e[:, None] * n[ar, worst]  # (R, 2)
    inside = np.all(~active | (np.einsum("rkd,rd->rk", n, proj) <= cap + 1e-12), axis=1)
    inside &= np.linalg.norm(proj - velocity, axis=1) <= reach
    out[inside] = proj[inside]
    for r in np.flatnonzero(~inside):
        js = np.flatnonzero(active[r])
        js = js[np.argsort(gap[r, js], kind="stable")]  # nearest first (the LP's order only affects rounding)
        v0 = velocity[r]
        lines = []
        for j in js:  # in w = v - v0: w . n <= cap - v0 . n; the line's permitted side is left of e = (-n_y, n_x)
            ex, ey = float(n[r, j, 0]), float(n[r, j, 1])
            c = float(cap[r, j]) - (ex * float(v0[0]) + ey * float(v0[1]))
            lines.append((c * ex, c * ey, -ey, ex))
        opt = (float(want[r, 0] - v0[0]), float(want[r, 1] - v0[1]))
        w, failed = solve_lp2(lines, reach, opt)
        if failed < len(lines):
            w = solve_lp3(lines, 0, failed, reach, w)
        out[r] = v0 + np.asarray(w)
    return out


def weights_path(path: str, scenario_source: str = "") -> Path | None:
    """The weights file a crowd.mairl.weights value names: None when empty (the shipped weights); an absolute path
    as is; a relative one relative to the scenario file's directory (`scenario_source`), or to the working
    directory for a scenario built in code, without a source file (there is no other base)."""
    if not path:
        return None
    p = Path(path)
    return Path(scenario_source).parent / p if not p.is_absolute() and scenario_source else p


def load_weight_population(path: str, scenario_source: str = "") -> WeightPopulation:
    """The crowd's weight population: the file `path` names (see `weights_path`) or, when empty, mairl's shipped
    crowd population (mairl.population.load_default_crowd_population, mairl/weights/crowd_all.json: weights and
    noise level fitted for simulation; MissingWeightsError when that file is absent). A ValueError naming the
    scenario and the key when the named file does not exist."""
    p = weights_path(path, scenario_source)
    if p is None:
        return load_default_crowd_population()
    if not p.is_file():
        raise ValueError(f"{scenario_source or '<scenario>'}: crowd.mairl.weights: no such file: '{p}'")
    return WeightPopulation.load(p)


@dataclass(frozen=True)
class MairlCrowdStats:
    """Diagnostics of a MAIRL crowd episode so far.

    replans: scheduled passes (every replan_every ticks); newcomer_passes: passes between them over pedestrians
    spawned since the last one (their games join the current plans); solves: games solved; unconverged_solves:
    games that hit the iteration budget (their last pass is still used); unconverged_pedestrians: pedestrian-solves
    in those games; failed_solves: games whose solution was not finite (their pedestrians walk straight until the
    next pass); iterations: summed solver iterations; max_game_size: largest game solved; game_sizes: count of
    games by size (index = agents); fallback_ticks: pedestrian-ticks without a game policy (in a failed game),
    walked straight to the lookahead goal at v_pref.
    """

    replans: int = 0
    newcomer_passes: int = 0
    solves: int = 0
    unconverged_solves: int = 0
    unconverged_pedestrians: int = 0
    failed_solves: int = 0
    iterations: int = 0
    max_game_size: int = 0
    game_sizes: tuple[int, ...] = ()
    fallback_ticks: int = 0


@dataclass(frozen=True, eq=False)
class _GamePlan:
    """A solved game kept until the next pass: members (M,) pedestrian indices, with_robot, solve_tick;
    states (T+1, G, 4) and controls (T, G, 2) of the mean trajectory, gains (T, G, 2, 4G), chol (T, G, 2, 2)
    Cholesky factors of c x Sigma, c the noise scale (None at c = 0)."""

    members: np.ndarray
    with_robot: bool
    solve_tick: int
    states: np.ndarray
    controls: np.ndarray
    gains: np.ndarray
    chol: np.ndarray | None


class MairlCrowd:
    """Pedestrians playing receding-horizon max-ent dynamic games (Mehr et al. 2023) with their neighbours.

    Every `replan_every` ticks the present pedestrians are grouped (`group_neighbours`: the pairs that are, or at
    constant velocity will be before the next pass, within `neighbour_radius` of each other, merged most urgent
    pair first — smallest closest approach over the game horizon — into games of at most `max_game_size` agents,
    the robot included as an agent when visible and near) and each group's game is solved (`mairl.solve_game`,
    warm-started from each member's previous plan shifted by the elapsed time). The group's other neighbours (near
    a member, but in another game because of the cap) enter its game as non-reactive obstacles moving at constant
    velocity (the proximity feature's obstacle term), so nobody near is ignored. Per pedestrian: the weights theta_i
    drawn at reset from the population; the goal is the point `tau_i v_pref,i` ahead along its remaining route
    (`route_lookahead`), where tau_i (`equilibrium_lookahead_time`) makes a lone walker keep its preferred speed.
    The robot's row: goal ahead along its current velocity, v_pref = its current speed, proximity weight 0 (it is
    not steered by the pedestrians in the prediction), effort ROBOT_EFFORT_FACTOR x the median, proximity and ttc
    weights 0; the pedestrians' pair weight on avoiding it is robot_visibility (0: the robot is not in any game), so
    with visibility 1 (the default) they yield to it as to a person. A seen robot near a group whose game is full
    enters that game as a non-reactive obstacle at constant velocity (like the other neighbours left out).
    Companions (`mairl.grouping.companions`: closer than companion_distance and both walking with velocities
    within companion_speed_difference or, with companions_standing, both standing) keep together: in their game
    neither avoids the other (pair weight 0), since at constant velocity they keep their distance and the
    interaction terms would only push a walking (or standing) group apart;
    the contact reflex still keeps them from touching. (A companion in another game is still an obstacle.)

    Each tick, every pedestrian follows the stored feedback policy of its game around the mean trajectory at the
    elapsed time s since the solve (game step t = floor(s / game_dt), the mean state propagated to s):
    u = u_bar_t - K_t (x_now - x_bar(s)) + sqrt(c) chol(Sigma_t) z, z ~ N(0, I) drawn from the episode's
    Generator once per game step (held for the ticks inside it); the desired velocity is v + u dt. Members who left
    the world enter x_now at their mean state. Sigma_t is the max-ent policy covariance at temperature 1 and the
    noise scale c = crowd.mairl.temperature x the weights file's fitted sim_noise (its covariance_scale, estimated
    on the training walkers at the game step: mairl.irl.estimate_action_noise; a file without it: 1). c = 0 gives
    the Nash means and never draws.

    Pedestrians spawned since the last pass get games of their own at once (grouped among themselves, with the
    robot when near) and join everyone's grouping at the next scheduled pass. A game that did not converge within
    max_iterations still serves its members (its last pass is the policy; counted in the stats); a non-finite one
    leaves them walking straight toward their lookahead goal at v_pref until the next pass.

    Arriving: within goal_tolerance + ARRIVAL_DISTANCE of its final goal a pedestrian walks straight onto it at
    v_pref (as the cv crowd does), and waits there while it may not leave yet (a replayed track's end lies ahead).

    Contact reflex (after the game's actions; `contact_reflex`): a pedestrian's own approach toward each disc within
    REFLEX_RANGE (or farther, when it approaches faster than its cap allows by the next tick: a fast mover) that
    it is on a collision course with (a seen robot or a wall point: always) is capped so that it never closes
    the surface gap below CONTACT_MARGIN, and can keep to the cap within the acceleration limit (`approach_cap`;
    half and half with another pedestrian, wholly its own toward a seen robot). All of a pedestrian's caps hold
    together: when the velocity the physics would realize breaks one,
    the reflex takes the realizable velocity nearest the game's that keeps every cap (a small linear program).
    The game's interaction energies are bounded (a fitted weight times at most ~1 at contact), so without it a
    walker may accept a contact; with it a standing robot (or person) is never walked into by a pedestrian's own
    command.

    Walls: the game has no wall feature; pedestrians keep off walls through their route waypoints, and the
    contact reflex caps their approach toward every wall point within REFLEX_RANGE (for each pedestrian the
    closest point of each near wall edge, an obstacle disc of the physics' wall radius; `wall_points`), so that a
    command never drives a pedestrian into a wall.

    Weights: `population`, loaded once by whoever sets up the run (socnav.batch loads the scenario's for a job; its
    counterfactual run and its episode share it), is used for every episode. Without one (MairlCrowd() from code)
    the crowd loads the population of the scenario's crowd.mairl.weights (load_weight_population) at its first
    reset and keeps it for later resets of the same weights setting.

    Speed: the games of a pass are solved together (mairl.solver.solve_games: one batch, each game iterated as
    mairl.solve_game would, its result equal to solve_game's to rounding). batched=False solves them one by one
    with mairl.solve_game (the reference path, kept for the equivalence tests).
    """

    def __init__(self, population: WeightPopulation | None = None, batched: bool = True) -> None:
        self.population = population
        self.batched = batched
        self._loaded: tuple[tuple[str, str], WeightPopulation] | None = None

    def weight_population(self, scenario: Scenario) -> WeightPopulation:
        """The population this crowd draws the weights of `scenario`'s pedestrians from (see the class docstring)."""
        if self.population is not None:
            return self.population
        key = (scenario.crowd.mairl.weights, scenario.source)
        if self._loaded is None or self._loaded[0] != key:
            self._loaded = (key, load_weight_population(*key))
        return self._loaded[1]

    def reset(self, scenario: Scenario, pedestrians: Pedestrians, rng: np.random.Generator) -> None:
        p = scenario.crowd.mairl
        self.params = p
        self.dt = float(scenario.dt)
        self.visibility = float(scenario.crowd.robot_visibility)
        self.max_speed, self.max_accel = float(scenario.crowd.max_speed), float(scenario.crowd.max_accel)
        self.walls, _ = scenario.world.wall_segments()  # (S, 2, 2): the contact reflex's wall points
        self.wall_radius = float(scenario.physics.wall_radius)
        self.v_pref = pedestrians.preferred_speed
        self.final_goal, self.despawn_after = pedestrians.goal, pedestrians.despawn_after
        self.goal_tolerance = float(scenario.crowd.goal_tolerance)
        self.follower = RouteFollower(pedestrians.route, scenario.crowd.waypoint_radius)
        pop = self.weight_population(scenario)
        self.features = tuple(pop.features)
        self.proximity_rate = float(pop.proximity_rate)  # the kernel the weights were fitted with
        for name in ("goal", "speed", "effort"):
            if name not in self.features:
                raise ValueError(f"crowd 'mairl': the weight population lacks the '{name}' feature "
                                 f"(has {', '.join(self.features)})")
        self.theta = pop.sample(pedestrians.count, rng)  # (N, F)
        col = {f: i for i, f in enumerate(self.features)}
        robot_theta = pop.median.copy()
        robot_theta[col["effort"]] *= ROBOT_EFFORT_FACTOR
        for name in ("proximity", "ttc"):  # the robot is predicted, not steered by the pedestrians
            if name in col:
                robot_theta[col[name]] = 0.0
        self.noise_scale = float(p.temperature) * pop.sim_noise_scale  # c: noise N(0, c Sigma)
        self.robot_theta = robot_theta  # (F,)
        both = np.vstack([self.theta, robot_theta[None]])
        tau = equilibrium_lookahead_time(both[:, col["goal"]], both[:, col["speed"]], both[:, col["effort"]],
                                         p.game_dt, p.horizon, p.terminal_goal_scale, p.replan_every * self.dt)
        self.lookahead_time, self.robot_lookahead_time = tau[:-1], float(tau[-1])  # (N,) [s], [s]
        self.config = GameSolverConfig(tol=p.solver_tol, max_iterations=p.max_iterations)
        n = pedestrians.count
        self.plans: list[_GamePlan] = []
        self._stack: dict | None = None
        self.plan_of = np.full(n, -1, dtype=np.int64)  # (N,) index into plans
        self.attempted = np.zeros(n, dtype=bool)  # (N,) in a game solved since the last scheduled pass
        self.row_of = np.zeros(n, dtype=np.int64)  # (N,) agent row in its game
        self.last_replan = -(10**9)
        self.noise = np.zeros((n, 2))
        self.noise_key = np.full((n, 2), -1, dtype=np.int64)  # (solve tick, game step) of the held draw
        self._counts = {"replans": 0, "newcomer_passes": 0, "solves": 0, "unconverged_solves": 0,
                        "unconverged_pedestrians": 0, "failed_solves": 0, "iterations": 0, "fallback_ticks": 0}
        self._sizes = np.zeros(p.max_game_size + 1, dtype=np.int64)

    @property
    def stats(self) -> MairlCrowdStats:
        """Diagnostics so far (a frozen snapshot)."""
        sizes = np.flatnonzero(self._sizes)
        return MairlCrowdStats(**self._counts, max_game_size=int(sizes.max()) if sizes.size else 0,
                               game_sizes=tuple(int(c) for c in self._sizes))

    def goals(self, position: np.ndarray) -> np.ndarray:
        """Game goals (N, 2) [m]: tau_i v_pref,i ahead along the remaining route (call after follower.targets)."""
        return route_lookahead(position, self.follower.route, self.follower.index,
                               self.lookahead_time * self.v_pref)

    def act(self, world: WorldState, robot: RobotState, rng: np.random.Generator) -> np.ndarray:
        self.follower.targets(world.position)
        goals = None  # the lookahead goals, computed only when a pass or a straight walker needs them
        if world.tick - self.last_replan >= self.params.replan_every:
            goals = self.goals(world.position)
            self._replan(world, robot, goals, np.flatnonzero(world.active), regular=True)
            self._stack_plans()
        else:
            newcomers = np.flatnonzero(world.active & ~self.attempted)  # spawned since the last pass
            if newcomers.size:
                goals = self.goals(world.position)
                self._replan(world, robot, goals, newcomers, regular=False)
                self._stack_plans()
        n = world.active.shape[0]
        u = np.zeros((n, 2))  # (N, 2) [m/s^2]
        chol = np.zeros((n, 2, 2))
        key = np.full((n, 2), -1, dtype=np.int64)
        planned = world.active & (self.plan_of >= 0)
        if planned.any():
            u_all, step, chol_all = self._feedback_all(world, robot)  # (P, G, 2), (P,), (P, G, 2, 2) or None
            idx = np.flatnonzero(planned)
            pl, rw = self.plan_of[idx], self.row_of[idx]
            u[idx] = u_all[pl, rw]
            key[idx, 0], key[idx, 1] = self._stack["solve_tick"][pl], step[pl]
            if chol_all is not None:
                chol[idx] = chol_all[pl, rw]
        if self.noise_scale > 0.0:
            # a fresh N(0, I) per pedestrian and game step, held for the ticks inside the step; drawn in index order
            fresh = planned & np.any(self.noise_key != key, axis=1)
            if fresh.any():
                self.noise[fresh] = rng.standard_normal((int(np.count_nonzero(fresh)), 2))
                self.noise_key[fresh] = key[fresh]
            u[planned] += np.einsum("nij,nj->ni", chol[planned], self.noise[planned])
        out = np.zeros_like(world.velocity)
        out[planned] = world.velocity[planned] + u[planned] * self.dt
        straight = world.active & ~planned
        if straight.any():
            if goals is None:
                goals = self.goals(world.position)
            self._counts["fallback_ticks"] += int(np.count_nonzero(straight))
            e, dist = unit(goals[straight] - world.position[straight])
            speed = np.minimum(self.v_pref[straight], dist / self.dt)
            out[straight] = e * speed[:, None]
        # arriving: near the final goal, straight onto it (and wait there while not yet allowed to leave)
        e, dist = unit(self.final_goal - world.position)
        last_leg = self.follower.index == self.follower.route.shape[1] - 1
        arrive = world.active & last_leg & (dist < self.goal_tolerance + ARRIVAL_DISTANCE)
        out[arrive] = e[arrive] * np.minimum(self.v_pref[arrive], dist[arrive] / self.dt)[:, None]
        return self._contact_reflex(out, world, robot)

    def _contact_reflex(self, want: np.ndarray, world: WorldState, robot: RobotState) -> np.ndarray:
        """Desired velocities (N, 2) [m/s] of the active pedestrians passed through `contact_reflex` (the robot is
        one of its discs when seen: visibility > 0)."""
        act = np.flatnonzero(world.active)
        if act.size == 0:
            return want
        seen = self.visibility > 0.0
        walls = wall_points(world.position[act], world.radius[act], self.walls, self.wall_radius)  # (W, 2)
        obstacles = np.vstack([robot.position[None], walls]) if seen else walls
        obstacle_radii = np.concatenate([[robot.radius] if seen else [], np.full(walls.shape[0], self.wall_radius)])
        out = want.copy()
        out[act] = contact_reflex(want[act], world.position[act], world.velocity[act], world.radius[act],
                                  obstacles, obstacle_radii, self.max_speed, self.max_accel, self.dt)
        return out

    def _stack_plans(self) -> None:
        """Stack the current plans, padded to the largest game, for the vectorized feedback of every tick:
        states (P, T+1, G, 4), controls (P, T, G, 2), gains (P, T, G, 2, 4G) (zero on padding), chol
        (P, T, G, 2, 2) or None, rows (P, G) who each row is (pedestrian index, ROBOT_ROW or PAD_ROW),
        solve_tick (P,)."""
        plans = self.plans
        if not plans:
            self._stack = None
            return
        horizon = plans[0].controls.shape[0]
        g = max(pl.states.shape[1] for pl in plans)
        num = len(plans)
        states = np.zeros((num, horizon + 1, g, 4))
        controls = np.zeros((num, horizon, g, 2))
        gains = np.zeros((num, horizon, g, 2, g, 4))
        chol = np.zeros((num, horizon, g, 2, 2)) if self.noise_scale > 0.0 else None
        rows = np.full((num, g), PAD_ROW, dtype=np.int64)
        for k, pl in enumerate(plans):
            size, m = pl.states.shape[1], pl.members.shape[0]
            states[k, :, :size], controls[k, :, :size] = pl.states, pl.controls
            gains[k, :, :size, :, :size] = pl.gains.reshape(horizon, size, 2, size, 4)
            if chol is not None and pl.chol is not None:
                chol[k, :, :size] = pl.chol
            rows[k, :m] = pl.members
            if pl.with_robot:
                rows[k, m] = ROBOT_ROW
        self._stack = {"states": states, "controls": controls, "gains": gains.reshape(num, horizon, g, 2, 4 * g),
                       "chol": chol, "rows": rows,
                       "solve_tick": np.array([pl.solve_tick for pl in plans], dtype=np.int64)}

    def _feedback_all(self, world: WorldState, robot: RobotState
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """Mean controls (P, G, 2) [m/s^2] of every plan's agents now, the game step used per plan (P,), and the
        noise factors (P, G, 2, 2) at that step (None without noise).

        u = u_bar_t - K_t (x_now - x_bar(s)), x_bar(s) the mean state at s = (tick - solve_tick) dt, exact for the
        double integrator: p_t + v_t r + u_bar_t r^2 / 2, v_t + u_bar_t r with r = s - t game_dt. Members who left
        the world (and padding) enter x_now at their mean state.
        """
        st = self._stack
        num, horizon = st["controls"].shape[:2]
        gdt = self.params.game_dt
        s = (world.tick - st["solve_tick"]) * self.dt  # (P,)
        step = np.minimum(np.floor(s / gdt + 1e-9).astype(np.int64), horizon - 1)
        r = (s - step * gdt)[:, None, None]  # (P, 1, 1)
        p = np.arange(num)
        xs, ub = st["states"][p, step], st["controls"][p, step]  # (P, G, 4), (P, G, 2)
        ref = np.concatenate([xs[..., :2] + xs[..., 2:] * r + 0.5 * ub * r * r, xs[..., 2:] + ub * r], axis=-1)
        now = ref.copy()
        rows = st["rows"]
        ped = rows >= 0
        ped[ped] = world.active[rows[ped]]
        now[ped] = world.states[rows[ped]]
        now[rows == ROBOT_ROW] = robot.state
        u = ub - np.einsum("pgak,pk->pga", st["gains"][p, step], (now - ref).reshape(num, -1))  # (P, G, 2)
        chol = None if st["chol"] is None else st["chol"][p, step]
        return u, step, chol

    def _replan(self, world: WorldState, robot: RobotState, goals: np.ndarray, present: np.ndarray,
                regular: bool) -> None:
        """Group the pedestrians `present` (indices) and solve one game per group, warm-started per member.

        regular: a scheduled pass over everyone (the previous plans are replaced); otherwise a pass over newcomers
        only, whose games are added to the current plans until the next scheduled pass.
        """
        p = self.params
        seen = self.visibility > 0.0
        contact_time = p.replan_every * self.dt
        groups = group_neighbours(world.position[present], p.neighbour_radius, p.max_game_size,
                                  robot.position if seen else None, world.velocity[present], p.horizon * p.game_dt,
                                  robot.velocity, contact_time)
        old_plan_of, old_row_of = self.plan_of, self.row_of
        if regular:
            self.last_replan = world.tick
            self._counts["replans"] += 1
            self.plans = []
            self.plan_of = np.full_like(old_plan_of, -1)
            self.row_of = old_row_of.copy()
            self.attempted[:] = False
        else:
            self._counts["newcomer_passes"] += 1
        self.attempted[present] = True
        horizon = p.horizon
        # who is (or before the next pass will be) within the radius of whom: once per pass for everyone present
        # (the same closest approaches, element by element, as per group)
        act = np.flatnonzero(world.active)
        near = closest_approach(world.position[act], world.velocity[act], contact_time) < p.neighbour_radius
        robot_near = (closest_approach(robot.position[None], robot.velocity[None], contact_time, world.position[act],
                                       world.velocity[act])[0] < p.neighbour_radius) if seen else None  # (A,)
        shifted = self._shifted_all(old_plan_of, old_row_of, world.tick)  # (T, N, 2) warm starts
        built = []
        for group in groups:
            members = present[group.members]
            m, size = members.shape[0], group.size
            g = np.vstack([goals[members]] + ([robot.position + robot.velocity * self.robot_lookahead_time]
                                              if group.with_robot else []))  # (G, 2)
            v_pref = np.concatenate([self.v_pref[members]] + ([[np.linalg.norm(robot.velocity)]]
                                                              if group.with_robot else []))
            radii = np.concatenate([world.radius[members]] + ([[robot.radius]] if group.with_robot else []))
            pair = np.ones((size, size)) - np.eye(size)  # (G, G): w_ij, i avoids j
            together = companions(world.position[members], world.velocity[members], p.companion_distance,
                                  p.companion_speed_difference,
                                  standing=p.companions_standing)  # (M, M): together, nothing to resolve
            pair[:m, :m][together] = 0.0
            if group.with_robot:
                pair[:m, m] = self.visibility
                pair[m, :] = 0.0
            theta = np.vstack([self.theta[members]] + ([self.robot_theta[None]] if group.with_robot else []))
            x0 = np.vstack([world.states[members]] + ([robot.state[None]] if group.with_robot else []))  # (G, 4)
            warm = np.zeros((horizon, size, 2))
            warm[:, :m] = shifted[:, members]
            # everyone else present who is (or before the next pass will be) within the radius of a member:
            # non-reactive obstacles at constant velocity
            cols = np.searchsorted(act, members)  # members' places among the present
            keep = np.any(near[:, cols], axis=1)
            keep[cols] = False
            others = act[keep]
            o_pos, o_vel, o_rad = world.position[others], world.velocity[others], world.radius[others]
            if seen and not group.with_robot and np.any(robot_near[cols]):
                # a seen robot near the group but not in its game (the game is full): a non-reactive obstacle,
                # so that nobody walks into it
                o_pos = np.vstack([o_pos, robot.position[None]])
                o_vel = np.vstack([o_vel, robot.velocity[None]])
                o_rad = np.concatenate([o_rad, [robot.radius]])
            obstacles, obstacle_radii, obstacle_velocities = None, 0.0, None
            if o_pos.shape[0]:
                t = p.game_dt * np.arange(horizon + 1)  # (T+1,)
                obstacles = constant_velocity_rollout(o_pos, o_vel, t).transpose(1, 0, 2)  # (T+1, K, 2)
                obstacle_velocities = np.broadcast_to(o_vel[None], obstacles.shape)
                obstacle_radii = o_rad
            params = FeatureParams.create(g, v_pref, radii, pair, obstacles, obstacle_radii,
                                          proximity_rate=self.proximity_rate,
                                          obstacle_velocities=obstacle_velocities)
            game = Game(DoubleIntegrator(p.game_dt), horizon, params, self.features, p.terminal_goal_scale)
            built.append((group, members, game, x0, theta, warm))
        if self.batched:
            sols = solve_games([b[2] for b in built], [b[3] for b in built], [b[4] for b in built], self.config,
                               [b[5] for b in built])
        else:
            sols = [GamePolicySolution.from_solution(solve_game(game, x0, theta, self.config, initial_controls=warm))
                    for _, _, game, x0, theta, warm in built]
        for (group, members, _, _, _, _), sol in zip(built, sols, strict=True):
            m, size = members.shape[0], group.size
            self._counts["solves"] += 1
            self._counts["iterations"] += int(sol.iterations)
            self._sizes[size] += 1
            if not sol.converged:
                self._counts["unconverged_solves"] += 1
                self._counts["unconverged_pedestrians"] += m
            if not (np.all(np.isfinite(sol.states)) and np.all(np.isfinite(sol.P))):
                self._counts["failed_solves"] += 1
                continue
            chol = None
            if self.noise_scale > 0.0:
                chol = np.sqrt(self.noise_scale) * np.linalg.cholesky(sol.Sigma)  # (T, G, 2, 2)
            self.plan_of[members] = len(self.plans)
            self.row_of[members] = np.arange(m)
            self.plans.append(_GamePlan(members=members, with_robot=group.with_robot, solve_tick=int(world.tick),
                                        states=sol.agent_states, controls=sol.controls, gains=sol.P, chol=chol))

    def _shifted_all(self, plan_of: np.ndarray, row_of: np.ndarray, tick: int) -> np.ndarray:
        """Every pedestrian's previous mean controls (T, N, 2) shifted by the game steps elapsed since its plan's
        solve, zero-padded (piecewise constant in time), zero for those without a plan; from the stacked plans
        (`_stack`, the plans that plan_of indexes)."""
        horizon = self.params.horizon
        out = np.zeros((horizon, plan_of.shape[0], 2))
        who = np.flatnonzero(plan_of >= 0)
        if who.size == 0 or self._stack is None:
            return out
        st = self._stack
        pl, rw = plan_of[who], row_of[who]
        shift = (tick - st["solve_tick"][pl]) * self.dt / self.params.game_dt  # (Q,)
        src = np.floor(np.arange(horizon)[None, :] + shift[:, None] + 1e-9).astype(np.int64)  # (Q, T)
        ok = src < horizon
        q, t = np.nonzero(ok)
        out[t, who[q]] = st["controls"][pl[q], src[q, t], rw[q]]
        return out
