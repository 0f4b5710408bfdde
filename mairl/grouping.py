"""The one neighbour grouper: which agents of a scene play one game together.

Used by socnav's MAIRL game crowd (:attr:`GroupSplit.LINKAGE`, with velocities, the robot and a contact time) and by
mairl's game predictor (:attr:`GroupSplit.NEAREST_FIRST`, positions only). Both link two agents whose centres are,
or at constant velocity within ``contact_time`` will be, closer than ``radius``; groups never span two connected
components of that neighbour graph and hold at most ``max_size`` agents. They differ in how a component too large
for one game is split (see :class:`GroupSplit`). The predictor keeps its nearest-first cut so that its forecasts
(and every socnav episode that used them) stay bit-identical: on the development split (mairl.data.development_splits)
the two cuts partition 36 of 157 ETH/UCY scored windows differently, and LINKAGE would move the fitted mairl
predictor's ADE / FDE there by -0.0004 / -0.0008 m (dense Speedway: +0.00003 / +0.00006 m; small: 0), and on the
ETH/UCY leave-one-out benchmark by at most 0.0005 / 0.0013 m per scene (zara2; mean -0.00005 / -0.00014 m).

numpy only; imports nothing else of mairl.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

import numpy as np

__all__ = ["COMPANION_MIN_SPEED", "GroupSplit", "NeighbourGroup", "closest_approach", "companions", "group_neighbours",
           "relative_closest_approach"]

COMPANION_MIN_SPEED = 0.3
"""Both agents of a companion pair walk at least this fast [m/s] (see `companions`)."""


class GroupSplit(StrEnum):
    """How a connected group of neighbours larger than ``max_size`` is cut into games."""

    LINKAGE = "linkage"
    """Single-linkage clustering with a size cap: every agent starts alone, pairs are taken in order of urgency
    (closest approach within ``horizon_time`` at constant velocity, ties by current distance, then indices) and
    merge two groups when the merged group fits. Groups come ordered by their lowest index."""
    NEAREST_FIRST = "nearest_first"
    """Cut greedily: from each component's lowest unassigned index, its ``max_size`` nearest unassigned members
    of the component (by current distance, ties by index) form a game; repeat on the rest. Groups come in the
    order they are cut (components by their lowest index)."""


@dataclass(frozen=True, eq=False)
class NeighbourGroup:
    """The agents of one game: members (M,) indices of agents, ascending; with_robot: the robot is the game's
    last agent."""

    members: np.ndarray
    with_robot: bool

    @property
    def size(self) -> int:
        """Number of agents in the game (members + the robot)."""
        return int(self.members.shape[0]) + int(self.with_robot)


def closest_approach(position: np.ndarray, velocity: np.ndarray, horizon_time: float,
                     other_position: np.ndarray | None = None, other_velocity: np.ndarray | None = None) -> np.ndarray:
    """Closest distances (M, K) [m] within [0, horizon_time] [s] if everyone kept their velocity.

    position, velocity (M, 2) [m, m/s]; the others (K, 2), default the same set (then (M, M)).
    min over tau in [0, H] of |dp + dv tau|, tau* = clip(-dp.dv / |dv|^2, 0, H).
    """
    q = position if other_position is None else other_position
    w = velocity if other_velocity is None else other_velocity
    return relative_closest_approach(position[:, None, :] - q[None, :, :], velocity[:, None, :] - w[None, :, :],
                                     horizon_time)


def relative_closest_approach(dp: np.ndarray, dv: np.ndarray, horizon_time: float) -> np.ndarray:
    """Closest distances (...) [m] within [0, horizon_time] [s] of pairs with relative positions dp and velocities
    dv (..., 2) [m, m/s] kept constant (`closest_approach` on given pairs, element by element the same values)."""
    vv = np.sum(dv * dv, axis=-1)
    tau = np.clip(-np.sum(dp * dv, axis=-1) / np.maximum(vv, 1e-12), 0.0, horizon_time)
    return np.linalg.norm(dp + dv * tau[..., None], axis=-1)


def companions(position: np.ndarray, velocity: np.ndarray, distance: float, speed_difference: float,
               min_speed: float = COMPANION_MIN_SPEED, standing: bool = False) -> np.ndarray:
    """Pairs walking (or standing) together (M, M) bool, symmetric, False on the diagonal: their centres are closer
    than `distance` [m] and either both walk at least `min_speed` [m/s] with velocities differing by less than
    `speed_difference` [m/s] (a walking group in the sense of Moussaid et al. 2010: near each other, same velocity)
    or, with `standing`, both stand (slower than `min_speed`: a group standing together). Such a pair has nothing to
    resolve: at constant velocity it keeps its distance (|dv| small), so the MAIRL crowd takes it out of its
    members' interaction terms (`distance` 0: no pair is a companion pair). A walker and a stander are never
    companions.

    position, velocity (M, 2) [m, m/s].
    """
    m = position.shape[0]
    if distance <= 0.0 or m < 2:
        return np.zeros((m, m), dtype=bool)
    dp = np.linalg.norm(position[:, None, :] - position[None, :, :], axis=-1)  # (M, M)
    dv = np.linalg.norm(velocity[:, None, :] - velocity[None, :, :], axis=-1)  # (M, M)
    walking = np.linalg.norm(velocity, axis=-1) >= min_speed  # (M,)
    together = (dv < speed_difference) & walking[:, None] & walking[None, :]
    if standing:
        together |= ~walking[:, None] & ~walking[None, :]
    out = (dp < distance) & together
    np.fill_diagonal(out, False)
    return out


def group_neighbours(position: np.ndarray, radius: float, max_size: int, robot_position: np.ndarray | None = None,
                     velocity: np.ndarray | None = None, horizon_time: float = 0.0, robot_velocity: np.ndarray | None
                     = None, contact_time: float = 0.0,
                     split: GroupSplit = GroupSplit.LINKAGE) -> list[NeighbourGroup]:
    """Partition agents into games of at most `max_size` agents.

    Neighbours: two agents whose centres are, or at constant velocity will be within `contact_time` [s] (the
    time to the next pass), within `radius` of each other — so fast walkers closing in are grouped before they
    meet. These pairs are the edges of the neighbour graph; groups never span two of its connected components.
    A component that fits in one game becomes one game; a larger one is cut as `split` says. With
    GroupSplit.LINKAGE the most urgent pairs are together first, so that, e.g., an oncoming walker 5 m away is
    grouped before a companion walking alongside at 1 m.

    The robot: a group with a member that is (or within contact_time will be) within `radius` of it
    (robot_position not None) has the robot as an extra agent, which counts toward `max_size` (with max_size 1 it
    is left out; GroupSplit.NEAREST_FIRST cuts without reserving its place, so a full group leaves it out). The
    robot may be in several games: it is only a prediction there.

    position (M, 2) [m]; velocity (M, 2) [m/s] or None (= at rest); robot_position, robot_velocity (2,) or None
    (the robot is not seen; its velocity defaults to zero). Returns the groups (order: see `split`), members
    ascending, indices into `position`; every index is in exactly one group.
    """
    m = position.shape[0]
    if m == 0:
        return []
    vel = np.zeros_like(position) if velocity is None else velocity
    dist = np.linalg.norm(position[:, None, :] - position[None, :, :], axis=-1)  # (M, M)
    soon = closest_approach(position, vel, contact_time)  # (M, M): nearest before the next pass
    near_robot = np.zeros(m, dtype=bool)
    if robot_position is not None:
        rv = np.zeros(2) if robot_velocity is None else robot_velocity
        near_robot = closest_approach(position, vel, contact_time, robot_position[None], rv[None])[:, 0] < radius
    if split is GroupSplit.NEAREST_FIRST:
        return [NeighbourGroup(g, bool(near_robot[g].any()) and g.shape[0] + 1 <= max_size)
                for g in _cut_nearest_first(soon < radius, dist, max_size)]
    urgency = dist if velocity is None else closest_approach(position, vel, horizon_time)  # (M, M)
    ii, jj = np.nonzero(np.triu(soon < radius, k=1))  # candidate pairs i < j, row-major
    order = np.lexsort((jj, ii, dist[ii, jj], urgency[ii, jj]))
    # union-find without path compression (groups are small), on Python lists: a loop over the pairs
    root = list(range(m))
    size = [1] * m
    robot = near_robot.tolist()  # per root: the group needs the robot

    def find(x: int) -> int:
        while root[x] != x:
            x = root[x]
        return x

    for a0, b0 in zip(ii[order].tolist(), jj[order].tolist(), strict=True):
        a, b = find(a0), find(b0)
        if a == b:
            continue
        need = robot[a] or robot[b]
        if size[a] + size[b] + int(need) > max_size:
            continue
        a, b = min(a, b), max(a, b)
        root[b], size[a], robot[a] = a, size[a] + size[b], need
    roots = np.array([find(x) for x in range(m)])
    groups = []
    for r in np.unique(roots):  # ascending = ordered by the lowest member index (roots are the minima)
        members = np.flatnonzero(roots == r)
        groups.append(NeighbourGroup(members, robot[r] and members.shape[0] + 1 <= max_size))
    return groups


def _cut_nearest_first(linked: np.ndarray, dist: np.ndarray, max_size: int) -> list[np.ndarray]:
    """GroupSplit.NEAREST_FIRST on the neighbour graph `linked` (M, M) bool with distances `dist` (M, M) [m]:
    index arrays (ascending) in the order they are cut."""
    m = linked.shape[0]
    unassigned = np.ones(m, dtype=bool)
    groups = []
    for seed in range(m):
        if not unassigned[seed]:
            continue
        comp = np.zeros(m, dtype=bool)  # the connected component of seed among unassigned agents
        comp[seed] = True
        frontier = [seed]
        while frontier:
            i = frontier.pop()
            new = unassigned & ~comp & linked[i]
            comp |= new
            frontier.extend(np.flatnonzero(new))
        members = np.flatnonzero(comp)
        while members.size:
            take = members[np.argsort(dist[members[0], members], kind="stable")][:max_size]
            groups.append(np.sort(take))
            unassigned[take] = False
            members = np.setdiff1d(members, take)
    return groups
