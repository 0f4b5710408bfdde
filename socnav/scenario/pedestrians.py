"""Pedestrians of an episode: `expand_pedestrians(scenario, rng)` turns explicit agents, flows and a replay window
into one fixed set of `Pedestrians` (arrays, one row per pedestrian of the episode), deterministically from an
`np.random.Generator`."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mairl.data.readers import DataError, load_speedway
from socnav.scenario.schema import SPEEDWAY_FRAME_DT, FlowSpec, Scenario, ScenarioError, WorldSpec

# ----------------------------------------------------------------------------------------------------------------
# Pedestrians of an episode
# ----------------------------------------------------------------------------------------------------------------

SOURCE_EXPLICIT = -1
"""Pedestrians.source value of a [[pedestrians]] entry."""
SOURCE_REPLAY = -2
"""Pedestrians.source value of a replayed track."""


@dataclass(frozen=True, eq=False)
class Pedestrians:
    """Every pedestrian of one episode (fixed count N, ordered by spawn time). All fields are (N, ...).

    route (N, K, 2) [m]: start, waypoints, goal; shorter routes are padded by repeating the goal, so
    route[:, 0] is the start and route[:, -1] the goal. preferred_speed (N,) [m/s], radius (N,) [m],
    spawn_time (N,) [s] (scheduled; the world delays a spawn while its start is occupied),
    despawn_after (N,) [s] (earliest time the pedestrian may leave at its goal: 0, or a replayed track's end),
    source (N,) int (flow index, SOURCE_EXPLICIT or SOURCE_REPLAY), track_id (N,) int (replay agent id, else -1).
    track (N, F, 2) [m] and track_valid (N, F) bool: the recorded positions at frame times
    track_t0 + f * track_dt for replayed pedestrians (None otherwise).
    dropped_tracks: replay track pieces left out for being shorter than min_frames.
    initial_velocity (N, 2) [m/s]: velocity at spawn (PedestrianSpec.velocity; 0 for flows and replays), or None
    (all at rest).
    """

    route: np.ndarray
    preferred_speed: np.ndarray
    radius: np.ndarray
    spawn_time: np.ndarray
    despawn_after: np.ndarray
    source: np.ndarray
    track_id: np.ndarray
    track: np.ndarray | None = None
    track_valid: np.ndarray | None = None
    track_t0: float = 0.0
    track_dt: float = SPEEDWAY_FRAME_DT
    dropped_tracks: int = 0
    initial_velocity: np.ndarray | None = None

    @property
    def count(self) -> int:
        return int(self.route.shape[0])

    @property
    def start(self) -> np.ndarray:
        """(N, 2) [m]"""
        return self.route[:, 0]

    @property
    def goal(self) -> np.ndarray:
        """(N, 2) [m]"""
        return self.route[:, -1]


def _pack(routes: list[np.ndarray], v: list[float], r: list[float], t: list[float], after: list[float],
          src: list[int], tid: list[int], **extra: Any) -> Pedestrians:
    k = max((len(x) for x in routes), default=2)
    route = np.zeros((len(routes), k, 2))
    for i, x in enumerate(routes):
        route[i, : len(x)] = x
        route[i, len(x):] = x[-1]
    order = np.argsort(np.asarray(t, dtype=float), kind="stable")
    track = extra.pop("track", None)
    valid = extra.pop("track_valid", None)
    v0 = extra.pop("initial_velocity", None)
    return Pedestrians(
        route=route[order], preferred_speed=np.asarray(v, dtype=float)[order],
        radius=np.asarray(r, dtype=float)[order], spawn_time=np.asarray(t, dtype=float)[order],
        despawn_after=np.asarray(after, dtype=float)[order], source=np.asarray(src, dtype=np.int64)[order],
        track_id=np.asarray(tid, dtype=np.int64)[order],
        track=None if track is None else track[order], track_valid=None if valid is None else valid[order],
        initial_velocity=None if v0 is None else v0[order], **extra)


def _line_intersection(p: np.ndarray, d: np.ndarray, q: np.ndarray, e: np.ndarray) -> np.ndarray | None:
    """Intersection of lines p + a d and q + b e, or None when (nearly) parallel."""
    cross = d[0] * e[1] - d[1] * e[0]
    if abs(cross) < 1e-6:
        return None
    w = q - p
    a = (w[0] * e[1] - w[1] * e[0]) / cross
    return p + a * d


def _advance_along(route: np.ndarray, distance: float) -> np.ndarray | None:
    """The rest of polyline `route` (K, 2) after walking `distance` [m] from its start; None past its end."""
    for k in range(len(route) - 1):
        seg = route[k + 1] - route[k]
        length = float(np.linalg.norm(seg))
        if distance < length:
            here = route[k] + seg * (distance / length)
            return np.vstack([here[None], route[k + 1:]])
        distance -= length
    return None


def flow_route(world: WorldSpec, flow: FlowSpec, lateral: float) -> np.ndarray:
    """Route (K, 2) [m] of a flow pedestrian at lateral position `lateral` in [-1, 1] (left of its heading > 0)."""
    a, b = world.arm(flow.from_arm), world.arm(flow.to_arm)
    d_in, d_out = a.direction, -b.direction
    n_in, n_out = np.array([-d_in[1], d_in[0]]), np.array([-d_out[1], d_out[0]])
    start = np.asarray(a.mouth, dtype=float) + lateral * a.half_width * n_in
    goal = np.asarray(b.mouth, dtype=float) + lateral * b.half_width * n_out
    via = _line_intersection(start, d_in, goal, d_out)
    if via is None or np.dot(via - start, d_in) <= 0.0 or np.dot(goal - via, d_out) <= 0.0:
        return np.stack([start, goal])
    return np.stack([start, via, goal])


def expected_presence(scenario: Scenario) -> float:
    """Mean number of flow pedestrians in the world at steady state: sum of rate x route length / mean speed."""
    total = 0.0
    for fl in scenario.flows:
        route = flow_route(scenario.world, fl, 0.0)
        length = float(np.sum(np.linalg.norm(np.diff(route, axis=0), axis=1)))
        total += fl.rate * length / fl.speed.mean
    return total


def resolve_data_dir(data_dir: str | os.PathLike[str] | None = None) -> Path:
    """The real-data directory: the argument, else env SOCNAV_DATA, else <repo>/../shared/data."""
    if data_dir is not None:
        return Path(data_dir)
    env = os.environ.get("SOCNAV_DATA")
    if env:
        return Path(env)
    return Path(__file__).resolve().parents[2].parent / "shared" / "data"


def expand_pedestrians(scenario: Scenario, rng: np.random.Generator,
                       data_dir: str | os.PathLike[str] | None = None) -> Pedestrians:
    """All pedestrians of one episode, deterministically from `rng`.

    Explicit agents first, then each flow in file order: Poisson arrivals (exponential gaps) from
    start_time - warmup to min(end_time, duration); per arrival a clipped-normal preferred speed and a lateral
    position s ~ U(-1, 1). Arrivals before t = 0 start at t = 0 part-way along their route (dropped if they would
    already have left). A replay window adds one pedestrian per track piece inside the region. Rows are sorted by
    spawn time (stable). Overlapping spawns are not resolved here: the rollout delays them until free.
    """
    routes: list[np.ndarray] = []
    v: list[float] = []
    r: list[float] = []
    t: list[float] = []
    after: list[float] = []
    src: list[int] = []
    tid: list[int] = []
    for ped in scenario.pedestrians:
        routes.append(np.array([ped.start, *ped.via, ped.goal], dtype=float))
        v.append(ped.preferred_speed)
        r.append(ped.radius)
        t.append(ped.spawn_time)
        after.append(ped.stay_until)
        src.append(SOURCE_EXPLICIT)
        tid.append(-1)
    for i, fl in enumerate(scenario.flows):
        t_end = min(fl.end_time, scenario.duration)
        time = fl.start_time - fl.warmup
        while fl.rate > 0.0:
            time += rng.exponential(1.0 / fl.rate)
            if time >= t_end:
                break
            speed = float(np.clip(rng.normal(fl.speed.mean, fl.speed.std), fl.speed.min, fl.speed.max))
            lateral = float(rng.uniform(-1.0, 1.0))
            route = flow_route(scenario.world, fl, lateral)
            spawn = time
            if time < 0.0:
                route = _advance_along(route, -time * speed)
                if route is None:
                    continue
                spawn = 0.0
            routes.append(route)
            v.append(speed)
            r.append(fl.radius)
            t.append(spawn)
            after.append(0.0)
            src.append(i)
            tid.append(-1)
    extra: dict[str, Any] = {}
    if scenario.replay is not None:
        rep = _replay_tracks(scenario, resolve_data_dir(data_dir))
        n_syn = len(routes)
        for k in range(rep.track.shape[0]):
            f = np.flatnonzero(rep.track_valid[k])
            routes.append(rep.track[k, [f[0], f[-1]]])
            v.append(rep.speed[k])
            r.append(scenario.replay.radius)
            t.append(f[0] * SPEEDWAY_FRAME_DT)
            after.append(f[-1] * SPEEDWAY_FRAME_DT)
            src.append(SOURCE_REPLAY)
            tid.append(int(rep.agent_id[k]))
        f_len = rep.track.shape[1]
        track = np.zeros((len(routes), f_len, 2))
        valid = np.zeros((len(routes), f_len), dtype=bool)
        track[n_syn:], valid[n_syn:] = rep.track, rep.track_valid
        extra = {"track": track, "track_valid": valid, "dropped_tracks": rep.dropped}
    if any(ped.velocity != (0.0, 0.0) for ped in scenario.pedestrians):  # else None: everyone spawns at rest
        v0 = np.zeros((len(routes), 2))
        v0[: len(scenario.pedestrians)] = [ped.velocity for ped in scenario.pedestrians]
        extra["initial_velocity"] = v0
    return _pack(routes, v, r, t, after, src, tid, **extra)


@dataclass(frozen=True, eq=False)
class _ReplayTracks:
    """Track pieces of a replay window: track (M, F, 2) [m], track_valid (M, F), speed (M,) [m/s], agent_id (M,)."""

    track: np.ndarray
    track_valid: np.ndarray
    speed: np.ndarray
    agent_id: np.ndarray
    dropped: int


def _replay_tracks(scenario: Scenario, data_dir: Path) -> _ReplayTracks:
    rep = scenario.replay
    assert rep is not None
    path = data_dir / rep.file
    if not path.is_file() and scenario.source and (Path(scenario.source).parent / rep.file).is_file():
        path = Path(scenario.source).parent / rep.file
    if not path.is_file():
        raise ScenarioError(scenario.source, "replay.file",
                            f"recording not found: {path} (set --data-dir or SOCNAV_DATA)")
    n_frames = int(round(rep.duration / SPEEDWAY_FRAME_DT))
    region = rep.region if rep.region is not None else scenario.world.bounds
    try:  # the one Speedway reader (mairl.data.readers): every bad cell is named by file, line and column
        rec = load_speedway(path, classes=rep.classes, dt=SPEEDWAY_FRAME_DT)
    except DataError as e:
        raise ScenarioError(scenario.source, "replay.file", str(e)) from None
    frame = rec.frame - rep.start_frame  # (R,)
    x, y = rec.xy[:, 0], rec.xy[:, 1]
    keep = ((frame >= 0) & (frame < n_frames) & (x >= region[0]) & (x <= region[1]) & (y >= region[2])
            & (y <= region[3]))  # (R,)
    speed = rec.speed if rec.speed is not None else np.zeros(rec.frame.shape[0])
    order = np.lexsort((frame[keep], rec.agent[keep]))  # by agent, then frame (the reader rejects duplicates)
    agent_k, frame_k = rec.agent[keep][order], frame[keep][order]  # (K,)
    xy_k, speed_k = rec.xy[keep][order], speed[keep][order]  # (K, 2), (K,)
    tracks, valids, speeds, ids, dropped = [], [], [], [], 0
    for agent, rows in zip(*np.unique(agent_k, return_index=True), strict=True):
        end = np.searchsorted(agent_k, agent, side="right")
        frames = frame_k[rows:end]
        pieces = np.split(np.arange(rows, end), np.flatnonzero(np.diff(frames) > 1) + 1)
        for piece in pieces:
            if len(piece) < rep.min_frames:
                dropped += 1
                continue
            tr = np.zeros((n_frames, 2))
            ok = np.zeros(n_frames, dtype=bool)
            tr[frame_k[piece]] = xy_k[piece]
            ok[frame_k[piece]] = True
            tracks.append(tr)
            valids.append(ok)
            speeds.append(max(float(np.median(speed_k[piece])), 0.1))
            ids.append(int(agent))
    return _ReplayTracks(
        track=np.array(tracks).reshape(-1, n_frames, 2), track_valid=np.array(valids, dtype=bool).reshape(-1, n_frames),
        speed=np.array(speeds), agent_id=np.array(ids, dtype=np.int64), dropped=dropped)
