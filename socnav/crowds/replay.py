"""`replay`: follows recorded Speedway tracks (needs a scenario with [replay]), non-reactive."""

from __future__ import annotations

import numpy as np

from socnav.crowds.base import active_col, unit
from socnav.episode import RobotState, WorldState
from socnav.scenario import SOURCE_REPLAY, Pedestrians, Scenario


class ReplayCrowd:
    """Follows the recorded tracks of a replay scenario: velocity = (recorded position at t + dt - position) / dt,
    with the track linearly interpolated in time; after a track's last frame, straight to its goal. Non-reactive
    (the physics still resolves contacts, e.g. with the robot)."""

    def reset(self, scenario: Scenario, pedestrians: Pedestrians, rng: np.random.Generator) -> None:
        if pedestrians.track is None or pedestrians.track_valid is None:
            raise ValueError(f"{scenario.source or scenario.name}: crowd 'replay' needs a scenario with [replay]")
        if np.any(pedestrians.source != SOURCE_REPLAY):
            raise ValueError(f"{scenario.source or scenario.name}: crowd 'replay' cannot drive non-replay "
                             "pedestrians (remove [[pedestrians]] and [[flows]] or choose another crowd)")
        self.peds = pedestrians
        self.dt = scenario.dt
        valid = pedestrians.track_valid
        self.first = np.where(valid.any(axis=1), np.argmax(valid, axis=1), 0)
        self.last = np.where(valid.any(axis=1), valid.shape[1] - 1 - np.argmax(valid[:, ::-1], axis=1), 0)

    def recorded_position(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Interpolated recorded positions (N, 2) [m] at time t [s] and whether t lies inside each track (N,)."""
        p = self.peds
        f = (t - p.track_t0) / p.track_dt
        f0 = np.clip(np.floor(f).astype(np.int64), self.first, self.last)
        f1 = np.clip(f0 + 1, self.first, self.last)
        w = np.clip(f - f0, 0.0, 1.0)[:, None]  # (N, 1)
        rows = np.arange(p.count)
        pos = (1.0 - w) * p.track[rows, f0] + w * p.track[rows, f1]
        inside = (f >= self.first) & (f <= self.last)
        return pos, inside

    def act(self, world: WorldState, robot: RobotState, rng: np.random.Generator) -> np.ndarray:
        want, inside = self.recorded_position(world.time + self.dt)
        v = (want - world.position) / self.dt
        e, dist = unit(self.peds.goal - world.position)
        v_goal = e * np.minimum(self.peds.preferred_speed, dist / self.dt)[:, None]
        return np.where(active_col(world), np.where(inside[:, None], v, v_goal), 0.0)


