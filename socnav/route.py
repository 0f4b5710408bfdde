"""A global route for the robot through the free space of a scenario's walls (grid search + string pulling).

The plane around the walls, the robot and its goal (their bounding box grown by `RouteConfig.margin`) is cut into
square cells of side c. A cell is free when its centre is farther than `clearance` (robot radius + wall half-
thickness + margin) from every wall segment and from every extra disc obstacle (centre, radius: radius +
clearance); free cells are joined to their 8 neighbours with edge length |step| (1 + w_comfort rho), where
rho = max(0, 1 - (d - clearance) / comfort) in [0, 1] grows near walls (d: the distance of the edge's nearer end
to the walls), so the route keeps away from walls where it can without leaving a narrow street. The shortest path
(Dijkstra, scipy.sparse.csgraph) from the start's cell to the goal's cell is then shortened by string pulling: from
each anchor the path jumps to the farthest later cell it sees, a straight segment that keeps `clearance +
pull_margin` from the walls (sampled every `sample` m), at least one cell ahead. The start and the goal join the
path directly; if either lies within the clearance of a wall, it is joined through the nearest free cell within
`snap` m.

`NoRouteError` (a ValueError) names the start, the goal and the clearance when the goal cannot be reached (enclosed,
or behind a gap narrower than twice the clearance), so a scenario with an unreachable goal fails with one line.
Without walls (an open square) the route is the straight segment.

`RouteFollower` keeps one route per (goal, walls, obstacles) and hands the MPC the remaining waypoints from the
robot's position: the farthest route vertex in sight (within the next few) and the ones after it; when none is in
sight (the robot was pushed off the route), or on request (`replan`, e.g. with standing pedestrians as disc
obstacles when the robot is blocked), it plans again from the robot's position.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from socnav.geometry import segment_distances

_SQRT2 = float(np.sqrt(2.0))


class NoRouteError(ValueError):
    """No path through the free space from the start to the goal with the requested clearance."""


@dataclass(frozen=True)
class RouteConfig:
    """Settings of the grid route."""

    cell: float = 0.2
    """Cell side c [m] (raised to keep at most `max_cells` cells; never above the clearance)."""
    max_cells: int = 120_000
    """Upper bound on the number of grid cells."""
    margin: float = 2.0
    """The grid covers the bounding box of walls, start and goal grown by this [m]."""
    comfort: float = 0.6
    """Width of the band beyond the clearance in which edges cost more [m]."""
    w_comfort: float = 2.0
    """Relative extra cost of an edge at the clearance (0 at `comfort` beyond it)."""
    pull_margin: float = 0.2
    """Extra distance to the walls a string-pulled segment keeps [m]."""
    sample: float = 0.05
    """Sampling step of the visibility checks [m]."""
    snap: float = 1.0
    """How far a start or goal inside a wall's clearance may be joined to the nearest free cell [m]."""
    lookahead: int = 4
    """RouteFollower: route vertices ahead of the last one passed that are tested for sight each tick."""

    def __post_init__(self) -> None:
        for name in ("cell", "margin", "comfort", "sample", "snap"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"RouteConfig.{name} must be > 0, got {getattr(self, name)}")
        if self.w_comfort < 0.0 or self.pull_margin < 0.0:
            raise ValueError("RouteConfig.w_comfort and pull_margin must be >= 0")
        if self.max_cells < 100 or self.lookahead < 1:
            raise ValueError("RouteConfig.max_cells must be >= 100 and lookahead >= 1")


def _obstacle_distance(points: np.ndarray, walls: np.ndarray, discs: np.ndarray) -> np.ndarray:
    """Distance (P,) [m] of points (P, 2) to the nearest wall segment (S, 2, 2) or disc surface (D, 3: x, y, r),
    the disc radius counted as part of the obstacle; inf without obstacles."""
    d = np.full(points.shape[0], np.inf)
    if walls.shape[0]:
        # segment_distances gives one distance per segment for a point set; chunk over points for (S, P) memory
        from socnav.geometry import point_segment_distance

        for lo in range(0, points.shape[0], 20_000):
            dist, _ = point_segment_distance(points[lo: lo + 20_000], walls)  # (P', S)
            d[lo: lo + 20_000] = dist.min(axis=1)
    if discs.shape[0]:
        dd = np.linalg.norm(points[:, None] - discs[None, :, :2], axis=-1) - discs[None, :, 2]  # (P, D)
        d = np.minimum(d, dd.min(axis=1))
    return d


def visible(a: np.ndarray, b: np.ndarray, walls: np.ndarray, clearance: float, sample: float = 0.05,
            discs: np.ndarray | None = None) -> bool:
    """Whether the straight segment a -> b (2,) [m] keeps at least `clearance` from every wall segment (S, 2, 2)
    and disc (D, 3) (sampled every `sample` m, both ends included)."""
    length = float(np.linalg.norm(b - a))
    n = max(int(np.ceil(length / sample)), 1) + 1
    pts = a[None] + np.linspace(0.0, 1.0, n)[:, None] * (b - a)[None]
    discs = np.zeros((0, 3)) if discs is None else discs
    if walls.shape[0] and float(segment_distances(pts, walls).min()) < clearance:
        return False
    if discs.shape[0]:
        dd = np.linalg.norm(pts[:, None] - discs[None, :, :2], axis=-1) - discs[None, :, 2]
        if float(dd.min()) < clearance:
            return False
    return True


def plan_route(start: np.ndarray, goal: np.ndarray, walls: np.ndarray, clearance: float,
               config: RouteConfig | None = None, discs: np.ndarray | None = None) -> np.ndarray:
    """Waypoints (M, 2) [m] from `start` to `goal` (2,) [m] through the free space of walls (S, 2, 2) [m] and disc
    obstacles (D, 3) [m] (x, y, radius), keeping `clearance` [m] (see the module docstring). The first row is the
    start, the last the goal. NoRouteError when there is none."""
    cfg = config or RouteConfig()
    start, goal = np.asarray(start, dtype=float), np.asarray(goal, dtype=float)
    walls = np.asarray(walls, dtype=float).reshape(-1, 2, 2)
    discs = np.zeros((0, 3)) if discs is None else np.asarray(discs, dtype=float).reshape(-1, 3)
    pull = clearance + cfg.pull_margin
    if visible(start, goal, walls, pull, cfg.sample, discs):
        return np.stack([start, goal])
    pts = np.vstack([walls.reshape(-1, 2), start[None], goal[None], discs[:, :2]])
    lo, hi = pts.min(axis=0) - cfg.margin, pts.max(axis=0) + cfg.margin
    cell = cfg.cell
    extent = hi - lo
    if extent[0] * extent[1] / cell**2 > cfg.max_cells:
        cell = float(np.sqrt(extent[0] * extent[1] / cfg.max_cells))
    cell = min(cell, clearance) if clearance > 0.0 else cell
    nx, ny = int(np.ceil(extent[0] / cell)) + 1, int(np.ceil(extent[1] / cell)) + 1
    xs, ys = lo[0] + cell * np.arange(nx), lo[1] + cell * np.arange(ny)
    centres = np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1).reshape(-1, 2)  # (nx ny, 2), index i ny + j
    dist = _obstacle_distance(centres, walls, discs)
    free = dist > clearance
    rho = np.clip(1.0 - (dist - clearance) / cfg.comfort, 0.0, 1.0)

    def endpoint_cell(p: np.ndarray, what: str) -> int:
        d2 = np.sum((centres - p) ** 2, axis=1)
        d2 = np.where(free, d2, np.inf)
        i = int(np.argmin(d2))
        if not np.isfinite(d2[i]) or d2[i] > cfg.snap**2 or not visible(p, centres[i], walls, 0.0, cfg.sample):
            raise NoRouteError(f"route: the {what} {p.round(3).tolist()} is not within {cfg.snap} m of free space "
                               f"(clearance {clearance:.3f} m from the walls)")
        return i

    s_cell, g_cell = endpoint_cell(start, "start"), endpoint_cell(goal, "goal")
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    idx = np.arange(nx * ny).reshape(nx, ny)
    rows, cols, weights = [], [], []
    for di, dj in ((1, 0), (0, 1), (1, 1), (1, -1)):
        a = idx[max(0, -di): nx - max(0, di), max(0, -dj): ny - max(0, dj)].ravel()
        b = idx[max(0, di): nx + min(0, di) or None, max(0, dj): ny + min(0, dj) or None].ravel()
        ok = free[a] & free[b]
        a, b = a[ok], b[ok]
        step = cell * (_SQRT2 if di and dj else 1.0)
        w = step * (1.0 + cfg.w_comfort * np.maximum(rho[a], rho[b]))
        rows += [a, b]
        cols += [b, a]
        weights += [w, w]
    graph = coo_matrix((np.concatenate(weights), (np.concatenate(rows), np.concatenate(cols))),
                       shape=(nx * ny, nx * ny)).tocsr()
    cost, pred = dijkstra(graph, directed=True, indices=s_cell, return_predecessors=True)
    if not np.isfinite(cost[g_cell]):
        raise NoRouteError(f"route: no free path from {start.round(3).tolist()} to {goal.round(3).tolist()} "
                           f"keeping {clearance:.3f} m from the walls (enclosed goal or a gap narrower than "
                           f"{2 * clearance:.3f} m)")
    chain = [g_cell]
    while chain[-1] != s_cell:
        chain.append(int(pred[chain[-1]]))
    path = np.vstack([start[None], centres[chain[::-1]], goal[None]])  # (L, 2)
    # string pulling: from each anchor to the farthest later point in sight (at least the next one)
    out, i = [path[0]], 0
    last = path.shape[0] - 1
    while i < last:
        j = i + 1
        while j < last and visible(path[i], path[j + 1], walls, pull, cfg.sample, discs):
            j += 1
        # look further for a later point in sight (visibility is not monotone along the path)
        for k in range(last, j, -1):
            if visible(path[i], path[k], walls, pull, cfg.sample, discs):
                j = k
                break
        out.append(path[j])
        i = j
    return np.asarray(out)


def route_length(waypoints: np.ndarray) -> float:
    """Length of a polyline (M, 2) [m]."""
    return float(np.sum(np.linalg.norm(np.diff(waypoints, axis=0), axis=1)))


class RouteFollower:
    """The route and where the robot is along it (see the module docstring). Mutable, one per planner."""

    def __init__(self, clearance: float, config: RouteConfig | None = None) -> None:
        self.config = config or RouteConfig()
        self.clearance = float(clearance)
        self.reset()

    def reset(self) -> None:
        self.route: np.ndarray | None = None  # (M, 2) from the planning position to the goal
        self.next = 1  # index of the next route vertex not yet passed
        self._key: tuple | None = None
        self.replans = 0
        self.error = ""
        self.discs = np.zeros((0, 3))  # the disc obstacles of the last (re)plan: kept until the next one

    def replan(self, position: np.ndarray, goal: np.ndarray, walls: np.ndarray,
               discs: np.ndarray | None = None) -> bool:
        """Plan from `position`; True when a route was found (else the previous one, if any, is kept)."""
        try:
            route = plan_route(position, goal, walls, self.clearance, self.config, discs)
        except NoRouteError as exc:
            self.error = str(exc)
            return False
        self.route, self.next, self.error = route, 1, ""
        self.discs = np.zeros((0, 3)) if discs is None else np.asarray(discs, dtype=float).reshape(-1, 3)
        self.replans += 1
        return True

    def next_waypoint(self, position: np.ndarray, goal: np.ndarray, walls: np.ndarray) -> np.ndarray:
        """The point (2,) [m] to head for: the first remaining route waypoint, or the goal itself when there are no
        walls or no route (a planner without a route falls back to heading straight for its goal)."""
        if not walls.shape[0]:
            return goal
        try:
            return self.waypoints(position, goal, walls)[0]
        except NoRouteError:
            return goal

    def waypoints(self, position: np.ndarray, goal: np.ndarray, walls: np.ndarray) -> np.ndarray:
        """The remaining route from `position` (2,): waypoints (M, 2) [m] ending with the goal. NoRouteError when
        the goal cannot be reached at all."""
        position, goal = np.asarray(position, dtype=float), np.asarray(goal, dtype=float)
        walls = np.asarray(walls, dtype=float).reshape(-1, 2, 2)
        key = (goal.tobytes(), walls.tobytes())
        if key != self._key:
            self._key = key
            self.route = None
            if not self.replan(position, goal, walls):
                raise NoRouteError(self.error)
        assert self.route is not None
        cfg = self.config
        route = self.route
        last = route.shape[0] - 1
        # the farthest of the next `lookahead` vertices in sight (the clearance only: the robot may already be near
        # a wall); the ones before it are passed
        seen = -1
        for k in range(min(last, self.next + cfg.lookahead - 1), self.next - 1, -1):
            if visible(position, route[k], walls, self.clearance - 1e-6, cfg.sample, self.discs):
                seen = k
                break
        if seen < 0:
            if self.replan(position, goal, walls, self.discs):
                return self.route[1:].copy()
            return route[self.next:].copy()  # keep the old route; the MPC's wall constraints keep it safe
        self.next = seen
        return route[seen:].copy()


__all__ = ["NoRouteError", "RouteConfig", "RouteFollower", "plan_route", "route_length", "visible"]


class RouteTarget:
    """The point a route-following planner heads for each tick: the next waypoint of the global route through the
    observation's walls, or the goal where there are no walls or no route. One per planner episode (it holds the
    RouteFollower, built at the first tick from the robot's radius + `wall_half` + `margin`)."""

    def __init__(self, wall_half: float, margin: float = 0.1) -> None:
        self.wall_half, self.margin = float(wall_half), float(margin)
        self.follower: RouteFollower | None = None

    def __call__(self, obs) -> np.ndarray:
        """obs: a planner Observation (robot, goal, walls). Returns (2,) [m]."""
        walls = np.asarray(obs.walls, dtype=float).reshape(-1, 2, 2)
        goal = np.asarray(obs.goal, dtype=float)
        if self.follower is None:
            self.follower = RouteFollower(float(obs.robot.radius) + self.wall_half + self.margin)
        return self.follower.next_waypoint(np.asarray(obs.robot.position, dtype=float), goal, walls)
