"""Real recordings as track sets, and their simulation by a crowd model.

A recording is read by the one reader of its format (mairl.data.readers: Speedway CSV, or the standard / Social-GAN
format `frame_id ped_id x y`), put on its frame clock (frame 0 = the file's first frame), and cut into one track
per maximal run of >= min_frames consecutive frames of an agent (shorter pieces are counted, not used).

The simulation (`realism_scenario`): one explicit pedestrian per track, in an open world (no walls: the recordings'
buildings are not modelled), the robot parked far outside and invisible. Each pedestrian spawns at its real first
position and time, moving at its real first velocity (p_{f0+1} - p_{f0}) / frame_dt, walks to its real last point
at its preferred speed = the median speed of its track (at least 0.1 m/s), and may leave there only after its
real track's last frame. The crowd runs at dt = 0.1 s; the simulated positions are read at the frame times
(every frame_dt / dt ticks), so both sets are measured on the same clock.
"""

from __future__ import annotations

import hashlib
import os
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from mairl.data import DataError, load_speedway
from mairl.data.readers import load_standard_file
from socnav.crowds import make_crowd
from socnav.episode import Episode
from socnav.realism.measures import Tracks, compute_speeds
from socnav.rollout import Parked, run_episode
from socnav.scenario import (
    CrowdSpec,
    LimitsSpec,
    MairlCrowdParams,
    PedestrianSpec,
    RobotSpec,
    Scenario,
    WorldSpec,
)

MAX_REPLAY_FRAMES = 36_000
"""Default cap on the frames of a recording's clock (1 h at 10 Hz; the shipped Speedway recordings have 401 and
439 frames, the ETH/UCY test files 444-1807 at 2.5 Hz): first to last frame id, so one far-off frame id would
otherwise mean an episode (and per-track arrays) of that many frames; raise it with ``--max-frames``."""
MAX_PEDESTRIANS = 2_000
"""Default cap on the tracks of one recording (the largest shipped one, ETH/UCY students003, has 434); raise it with
``--max-pedestrians``."""
SIM_DT = 0.1
"""Control period of the realism simulations [s]."""
MIN_TRACK_SECONDS = 2.0
"""Default shortest track piece [s] (20 frames at 10 Hz, 5 at 2.5 Hz)."""


@dataclass(frozen=True, eq=False)
class RealRecording:
    """The tracks of one recording: name (its label in reports), dataset, source (the file as given), tracks
    (N, F) on the frame clock (frame f at time f tracks.dt), agent_id (N,) the file's ids, dropped: pieces shorter
    than min_frames, min_frames."""

    name: str
    dataset: str
    source: str
    tracks: Tracks
    agent_id: np.ndarray
    dropped: int
    min_frames: int

    @property
    def count(self) -> int:
        return int(self.agent_id.shape[0])

    @property
    def frame_dt(self) -> float:
        return float(self.tracks.dt)


def default_min_frames(frame_dt: float) -> int:
    """MIN_TRACK_SECONDS in frames of period frame_dt [s] (at least 3: acceleration and turn rate need three)."""
    return max(3, int(round(MIN_TRACK_SECONDS / frame_dt)))


def tracks_from_rows(frame: np.ndarray, agent: np.ndarray, xy: np.ndarray, frame_dt: float, *, name: str,
                     dataset: str, source: str, min_frames: int, max_frames: int = MAX_REPLAY_FRAMES,
                     max_pedestrians: int = MAX_PEDESTRIANS) -> RealRecording:
    """Tracks from rows: frame (M,) int frame indices (0-based on the clock), agent (M,) ids, xy (M, 2) [m].

    One track per maximal run of consecutive frames of an agent with >= min_frames frames, ordered by first frame
    (then agent id, then start). DataError naming `source` when the clock exceeds max_frames, no piece is long
    enough, or more than max_pedestrians pieces are kept."""
    frames = int(frame.max()) + 1 if frame.size else 0
    if frames > max_frames:
        raise DataError(source, f"the frames span {frames} frames ({frames * frame_dt:g} s), more than the cap of "
                        f"{max_frames} (raise it with --max-frames)")
    order = np.lexsort((frame, agent))
    agent_s, frame_s, xy_s = agent[order], frame[order], xy[order]
    pieces: list[tuple[int, int, np.ndarray]] = []
    dropped = 0
    ids, starts = np.unique(agent_s, return_index=True)
    ends = np.r_[starts[1:], agent_s.size]
    for a, s, e in zip(ids, starts, ends, strict=True):
        f = frame_s[s:e]
        for piece in np.split(np.arange(s, e), np.flatnonzero(np.diff(f) > 1) + 1):
            if piece.size < min_frames:
                dropped += 1
            else:
                pieces.append((int(frame_s[piece[0]]), int(a), piece))
    if not pieces:
        raise DataError(source, f"no track piece of >= {min_frames} consecutive frames")
    if len(pieces) > max_pedestrians:
        raise DataError(source, f"{len(pieces)} track pieces of >= {min_frames} frames, more than the cap of "
                        f"{max_pedestrians} pedestrians per recording (raise it with --max-pedestrians)")
    pieces.sort(key=lambda x: (x[0], x[1]))
    pos = np.zeros((len(pieces), frames, 2))
    ok = np.zeros((len(pieces), frames), dtype=bool)
    for k, (_, _, piece) in enumerate(pieces):
        pos[k, frame_s[piece]] = xy_s[piece]
        ok[k, frame_s[piece]] = True
    return RealRecording(name=name, dataset=dataset, source=source, tracks=Tracks(pos, ok, float(frame_dt)),
                         agent_id=np.array([a for _, a, _ in pieces], dtype=np.int64), dropped=dropped,
                         min_frames=int(min_frames))


def load_speedway_recording(path: str | os.PathLike[str], *, name: str | None = None, min_frames: int | None = None,
                            max_frames: int = MAX_REPLAY_FRAMES,
                            max_pedestrians: int = MAX_PEDESTRIANS) -> RealRecording:
    """The pedestrian-labelled tracks of a Speedway CSV (mairl.data.load_speedway: DataError naming the file, line
    and column for bad content), on the clock from the file's first frame (any class) at 10 Hz."""
    rec = load_speedway(path, classes=("pedestrian",))
    if rec.n_rows == 0:
        raise DataError(path, "no rows of class 'pedestrian'")
    first = int(rec.summary.first_frame if rec.summary.first_frame is not None else rec.frame.min())
    last = int(rec.summary.last_frame if rec.summary.last_frame is not None else rec.frame.max())
    if last - first + 1 > max_frames:
        raise DataError(path, f"frame ids {first}..{last} span {last - first + 1} frames at 10 Hz, more than the cap "
                        f"of {max_frames} (raise it with --max-frames)")
    return tracks_from_rows(rec.frame - first, rec.agent, rec.xy, rec.dt, name=name or Path(path).name,
                            dataset="speedway", source=str(path),
                            min_frames=default_min_frames(rec.dt) if min_frames is None else min_frames,
                            max_frames=max_frames, max_pedestrians=max_pedestrians)


def load_sgan_recording(path: str | os.PathLike[str], *, name: str | None = None, dataset: str = "sgan",
                        min_frames: int | None = None, max_frames: int = MAX_REPLAY_FRAMES,
                        max_pedestrians: int = MAX_PEDESTRIANS, frame_step: int = 10,
                        frame_dt: float = 0.4) -> RealRecording:
    """A standard-format file (`frame_id ped_id x y`, frame ids on a grid of frame_step per frame_dt [s]; ETH/UCY:
    10 ids per 0.4 s) read by mairl.data.readers.load_standard_file (DataError naming the file and line)."""
    rec = load_standard_file(path, frame_step=frame_step, dt=frame_dt)
    first = int(rec.frame.min())
    span = (int(rec.frame.max()) - first) // frame_step + 1
    if span > max_frames:
        raise DataError(path, f"frame ids span {span} frames of {frame_dt:g} s, more than the cap of {max_frames} "
                        "(raise it with --max-frames)")
    return tracks_from_rows((rec.frame - first) // frame_step, rec.agent, rec.xy, frame_dt,
                            name=name or Path(path).name, dataset=dataset, source=str(path),
                            min_frames=default_min_frames(frame_dt) if min_frames is None else min_frames,
                            max_frames=max_frames, max_pedestrians=max_pedestrians)


# ----------------------------------------------------------------------------------------------------------------
# Simulation
# ----------------------------------------------------------------------------------------------------------------


def realism_scenario(rec: RealRecording, *, radius: float = 0.25, max_speed: float = 6.0, max_accel: float = 5.0,
                     weights: str = "", mairl: MairlCrowdParams | None = None, dt: float = SIM_DT) -> Scenario:
    """The open-world scenario replaying `rec`'s pedestrians for any crowd model (see the module docstring):
    pedestrian speed limit `max_speed` [m/s] (real 'pedestrians' reach 3+ m/s), acceleration limit `max_accel`
    [m/s^2], the mairl crowd's weights file `weights` (or all its settings from `mairl`)."""
    stride = rec.frame_dt / dt
    if abs(stride - round(stride)) > 1e-9 or round(stride) < 1:
        raise ValueError(f"realism_scenario: the frame period {rec.frame_dt} s is not a whole number of ticks of "
                         f"{dt} s")
    t = rec.tracks
    peds = []
    for k in range(rec.count):
        f = np.flatnonzero(t.present[k])
        speeds = compute_speeds(Tracks(t.position[k:k + 1], t.present[k:k + 1], t.dt))
        v0 = (t.position[k, f[1]] - t.position[k, f[0]]) / t.dt
        peds.append(PedestrianSpec(start=tuple(t.position[k, f[0]]), goal=tuple(t.position[k, f[-1]]),
                                   preferred_speed=max(float(np.median(speeds)), 0.1), radius=radius,
                                   spawn_time=float(f[0] * t.dt), stay_until=float(f[-1] * t.dt),
                                   velocity=(float(v0[0]), float(v0[1]))))
    xy = t.position[t.present]
    bounds = (float(xy[:, 0].min()) - 1.0, float(xy[:, 0].max()) + 1.0, float(xy[:, 1].min()) - 1.0,
              float(xy[:, 1].max()) + 1.0)
    far = (bounds[0] - 100.0, bounds[2] - 100.0)
    frames = t.present.shape[1]
    ticks = int(round(frames * rec.frame_dt / dt))
    params = mairl or MairlCrowdParams()
    if weights:
        params = replace(params, weights=str(weights))
    return Scenario(
        name=f"realism_{Path(rec.name).stem}", robot=RobotSpec(start=far, goal=(far[0] - 10.0, far[1])), dt=dt,
        duration=ticks * dt, world=WorldSpec(bounds=bounds), pedestrians=tuple(peds),
        crowd=CrowdSpec(robot_visibility=0.0, max_speed=max_speed, max_accel=max_accel, mairl=params),
        limits=LimitsSpec(max_pedestrians=max(500, rec.count), max_alive=max(200, rec.count),
                          max_ticks=max(36_000, ticks)))


def simulated_tracks(episode: Episode, window: np.ndarray, start: np.ndarray, frame_dt: float) -> Tracks:
    """The episode's pedestrians on the frame clock of `window` (N, F) bool (each real track's frames), read every
    frame_dt / episode.dt ticks. Before its actual spawn a pedestrian is at `start` (N, 2) [m] (a delayed spawn
    waits there); after leaving it stays where it left (the episode keeps that position), so ADE/FDE are defined
    over every real frame. present = window & spawned."""
    n, frames = window.shape
    stride = int(round(frame_dt / episode.dt))
    ticks = np.minimum(np.arange(frames) * stride, episode.ped_states.shape[0] - 1)  # (F,) held past the end
    pos = episode.ped_states[ticks, :, :2].transpose(1, 0, 2)  # (N, F, 2)
    active = episode.ped_active[ticks].T  # (N, F)
    spawned = np.maximum.accumulate(active, axis=1)  # (N, F)
    return Tracks(np.where(spawned[..., None], pos, start[:, None, :]), window & spawned, float(frame_dt))


@dataclass(frozen=True, eq=False)
class RealismRun:
    """One crowd model and seed on one recording: the simulated tracks, the episode's spawn delays, timing and
    pedestrian-pedestrian contact count (physics touches)."""

    crowd: str
    seed: int
    simulated: Tracks
    spawn_delayed: int
    wall_time_s: float
    ped_ped_contacts: int


def simulate_recording(rec: RealRecording, scenario: Scenario, crowd: str, seed: int) -> RealismRun:
    """Run `crowd` on `realism_scenario(rec)` and return the simulated tracks on the frame clock."""
    t0 = time.perf_counter()
    ep = run_episode(replace(scenario, crowd=replace(scenario.crowd, model=crowd)), Parked(), make_crowd(crowd),
                     seed, planner_name="parked", crowd_name=crowd)
    wall = time.perf_counter() - t0
    if ep.num_pedestrians != rec.count:
        raise RuntimeError("simulate_recording: the episode's pedestrians differ from the recording's tracks")
    start = np.array([p.start for p in scenario.pedestrians])
    c = ep.contacts
    return RealismRun(crowd=crowd, seed=seed, simulated=simulated_tracks(ep, rec.tracks.present, start, rec.frame_dt),
                      spawn_delayed=ep.spawn_delayed, wall_time_s=wall,
                      ped_ped_contacts=int(np.count_nonzero((c.a >= 0) & (c.b >= 0))))


def file_md5(path: str | os.PathLike[str]) -> str:
    """md5 hex digest of a file's bytes."""
    return hashlib.md5(Path(path).read_bytes()).hexdigest()


__all__ = ["MAX_PEDESTRIANS", "MAX_REPLAY_FRAMES", "SIM_DT", "RealRecording", "RealismRun", "default_min_frames",
           "file_md5", "load_sgan_recording", "load_speedway_recording", "realism_scenario", "simulate_recording",
           "simulated_tracks", "tracks_from_rows"]
