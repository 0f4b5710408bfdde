"""The one pymunk adapter: it builds and owns the Space; nothing else in the project imports pymunk.

Pedestrians and the robot are dynamic circle bodies (infinite moment, no friction, no bounce); walls are static
segments on the space's static body (a polygon becomes a closed loop of segments). Each control tick the caller
sets desired velocities (`command`, clipped to the speed and acceleration limits), then `step` advances dt in
`substeps` fixed substeps; contacts change velocities within the tick and the next command overrides them.
Settings that keep runs bit-identical across processes (FACTS.md): `threads = 1`, the default solver mode, no
`space.copy()`. Reproducing an episode means rebuilding the World from scenario and seed.

Contacts: one record per touch from the `begin` callback (pair, tick, time at the end of that substep). The
impulse is not known in `begin` (it is zero there), so after the substep in which a touch began the adapter reads
that arbiter's `total_impulse` through `body.each_arbiter`: the recorded impulse is the one applied in the first
substep of the touch [N s]. (A post_solve callback would fire on every substep of every contact.)

Positions and velocities are read and written for all bodies at once with `pymunk.batch`; its records follow the
space's native body order and include the static body as an extra record, so records are matched to agents by
body id and buffers are sized to the record count.
"""

from __future__ import annotations

import numpy as np
import pymunk
import pymunk.batch as pb

from socnav.episode import ROBOT, WALL, ContactLog, RobotState, WorldState
from socnav.scenario import Scenario

_PED, _ROBOT, _WALL = 1, 2, 3
_FIELDS = pb.BodyFields.BODY_ID | pb.BodyFields.POSITION | pb.BodyFields.VELOCITY


def _order(code: int) -> tuple[int, int]:
    """Sort key of a contact participant: pedestrians by index, then the robot, then walls."""
    return (0, code) if code >= 0 else ((1, 0) if code == ROBOT else (2, 0))


def clip_velocity(command: np.ndarray, current: np.ndarray, max_speed: np.ndarray | float,
                  max_accel: np.ndarray | float, dt: float) -> np.ndarray:
    """Clip desired velocities to an acceleration limit (relative to `current`) and then a speed limit.

    command, current (M, 2) [m/s]; max_speed, max_accel (M,) or scalars [m/s, m/s^2]; -> (M, 2) [m/s]. In
    component arithmetic (the same values as vector norms, fewer numpy calls: the crowd's contact reflex calls it
    every tick).
    """
    dvx, dvy = command[:, 0] - current[:, 0], command[:, 1] - current[:, 1]
    dv_norm = np.sqrt(dvx * dvx + dvy * dvy)
    dv_max = max_accel * dt
    scale = np.where(dv_norm > dv_max, dv_max / np.maximum(dv_norm, 1e-12), 1.0)
    vx, vy = current[:, 0] + dvx * scale, current[:, 1] + dvy * scale
    speed = np.sqrt(vx * vx + vy * vy)
    scale = np.where(speed > max_speed, max_speed / np.maximum(speed, 1e-12), 1.0)
    return np.stack([vx * scale, vy * scale], axis=-1)


class World:
    """A pymunk world for one episode: N pedestrian slots (spawned and despawned with an active mask) and a robot.

    Agent slots: pedestrians 0..N-1, the robot in slot N of the internal arrays.
    """

    def __init__(self, scenario: Scenario, radius: np.ndarray) -> None:
        """scenario: geometry, physics settings and limits; radius (N,) [m]: pedestrian radii."""
        ph = scenario.physics
        self.dt = float(scenario.dt)
        self.substeps = int(ph.substeps)
        self._h = self.dt / self.substeps
        self.time = 0.0
        self.tick = 0
        n = int(radius.shape[0])
        self.num_pedestrians = n
        self.radius = np.asarray(radius, dtype=float).copy()
        self.robot_radius = float(scenario.robot.radius)
        self.max_speed = np.concatenate([np.full(n, scenario.crowd.max_speed), [scenario.robot.max_speed]])
        self.max_accel = np.concatenate([np.full(n, scenario.crowd.max_accel), [scenario.robot.max_accel]])

        space = pymunk.Space()
        space.threads = 1
        space.iterations = ph.iterations
        space.collision_slop = ph.collision_slop
        space.collision_bias = ph.collision_bias
        space.gravity = (0.0, 0.0)
        space.damping = 1.0
        space.on_collision(begin=self._begin)
        self._space = space

        self._code: dict[pymunk.Shape, tuple[int, int]] = {}
        segments, owner = scenario.world.wall_segments()
        for s in range(segments.shape[0]):
            seg = pymunk.Segment(space.static_body, tuple(segments[s, 0]), tuple(segments[s, 1]), ph.wall_radius)
            seg.collision_type, seg.friction, seg.elasticity = _WALL, 0.0, 0.0
            space.add(seg)
            self._code[seg] = (WALL, int(owner[s]))

        self._bodies: list[pymunk.Body] = []
        self._shapes: list[pymunk.Circle] = []
        for i in range(n + 1):
            is_robot = i == n
            body = pymunk.Body(ph.robot_mass if is_robot else ph.pedestrian_mass, float("inf"))
            shape = pymunk.Circle(body, self.robot_radius if is_robot else float(self.radius[i]))
            shape.collision_type = _ROBOT if is_robot else _PED
            shape.friction, shape.elasticity = 0.0, 0.0
            self._bodies.append(body)
            self._shapes.append(shape)
            self._code[shape] = (ROBOT if is_robot else i, -1)
        self._slot_of_id = {b.id: i for i, b in enumerate(self._bodies)}

        self._pos = np.zeros((n + 1, 2))
        self._vel = np.zeros((n + 1, 2))
        self._active = np.zeros(n + 1, dtype=bool)
        self._records: np.ndarray = np.zeros(0, dtype=np.int64)
        self._records_dirty = True
        self._buffer = pb.Buffer()
        self._pending: list[tuple[int, int, int, pymunk.Shape, pymunk.Shape]] = []
        self._contacts: list[tuple[int, float, int, int, int, float]] = []
        self._substep = 0
        self._add(n, np.asarray(scenario.robot.start, dtype=float), np.zeros(2))

    # -- agents ------------------------------------------------------------------------------------------------

    def _add(self, slot: int, position: np.ndarray, velocity: np.ndarray) -> None:
        body = self._bodies[slot]
        body.position = (float(position[0]), float(position[1]))
        body.velocity = (float(velocity[0]), float(velocity[1]))
        self._space.add(body, self._shapes[slot])
        self._pos[slot], self._vel[slot], self._active[slot] = position, velocity, True
        self._records_dirty = True

    def spawn(self, i: int, position: np.ndarray, velocity: np.ndarray | None = None) -> None:
        """Put pedestrian i into the world at position (2,) [m] with velocity (2,) [m/s] (default 0)."""
        if self._active[i]:
            raise ValueError(f"pedestrian {i} is already in the world")
        self._add(i, np.asarray(position, dtype=float), np.zeros(2) if velocity is None else np.asarray(velocity))

    def despawn(self, i: int) -> None:
        """Take pedestrian i out of the world; its last position is kept, its velocity set to zero."""
        if not self._active[i]:
            raise ValueError(f"pedestrian {i} is not in the world")
        self._space.remove(self._bodies[i], self._shapes[i])
        self._active[i] = False
        self._vel[i] = 0.0
        self._records_dirty = True

    # -- commands and stepping -----------------------------------------------------------------------------------

    def command(self, ped_velocity: np.ndarray, robot_velocity: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Set desired velocities, clipped to the limits; rows of inactive pedestrians are ignored.

        ped_velocity (N, 2) [m/s], robot_velocity (2,) [m/s] -> the applied (N, 2) and (2,) [m/s].
        """
        want = np.concatenate([np.asarray(ped_velocity, dtype=float).reshape(-1, 2),
                               np.asarray(robot_velocity, dtype=float).reshape(1, 2)])
        if want.shape[0] != self.num_pedestrians + 1:
            raise ValueError(f"ped_velocity: expected shape ({self.num_pedestrians}, 2), got {ped_velocity.shape}")
        if not np.all(np.isfinite(want[self._active])):
            raise ValueError("command: non-finite velocity for an active agent")
        applied = clip_velocity(want, self._vel, self.max_speed, self.max_accel, self.dt)
        applied[~self._active] = 0.0
        self._vel = applied
        self._write_velocities()
        return applied[:-1].copy(), applied[-1].copy()

    def step(self) -> None:
        """Advance one control period dt in fixed substeps, recording contacts."""
        for j in range(self.substeps):
            self._substep = j
            self._space.step(self._h)
            if self._pending:
                self._record_contacts()
        self.tick += 1
        self.time = self.tick * self.dt
        self._read_states()

    # -- state -----------------------------------------------------------------------------------------------

    def state(self) -> tuple[WorldState, RobotState]:
        """Frozen copies of the pedestrians' and the robot's state now."""
        n = self.num_pedestrians
        ws = WorldState(time=self.time, tick=self.tick, position=self._pos[:n].copy(),
                        velocity=self._vel[:n].copy(), active=self._active[:n].copy(), radius=self.radius.copy())
        rs = RobotState(position=self._pos[n].copy(), velocity=self._vel[n].copy(), radius=self.robot_radius)
        return ws, rs

    def contacts(self) -> ContactLog:
        """All contacts so far, one per touch, in time order."""
        if not self._contacts:
            return ContactLog.empty()
        c = np.array(self._contacts, dtype=float)
        i64 = np.int64
        return ContactLog(tick=c[:, 0].astype(i64), time=c[:, 1], a=c[:, 2].astype(i64), b=c[:, 3].astype(i64),
                          wall=c[:, 4].astype(i64), impulse=c[:, 5])

    # -- internals ---------------------------------------------------------------------------------------------

    def _begin(self, arbiter: pymunk.Arbiter, space: pymunk.Space, data: object) -> None:
        sa, sb = arbiter.shapes
        (a, wa), (b, wb) = self._code[sa], self._code[sb]
        if _order(a) > _order(b):  # canonical pair: pedestrians (by index), then the robot, then walls
            (a, wa, sa), (b, wb, sb) = (b, wb, sb), (a, wa, sa)
        self._pending.append((a, b, max(wa, wb), sa, sb))

    def _record_contacts(self) -> None:
        time = (self.tick * self.substeps + self._substep + 1) * self._h
        for a, b, wall, sa, sb in sorted(self._pending, key=lambda p: (p[0], p[1], p[2])):
            found: list[float] = []

            def grab(arb: pymunk.Arbiter, sa: pymunk.Shape = sa, sb: pymunk.Shape = sb,
                     found: list[float] = found) -> None:
                if set(arb.shapes) == {sa, sb}:
                    found.append(float(arb.total_impulse.length))

            sa.body.each_arbiter(grab)
            self._contacts.append((self.tick, time, a, b, wall, found[0] if found else 0.0))
        self._pending.clear()

    def _refresh_records(self) -> None:
        self._buffer.clear()
        pb.get_space_bodies(self._space, pb.BodyFields.BODY_ID, self._buffer)
        ids = np.frombuffer(self._buffer.int_buf(), dtype=np.uintp)
        self._records = np.array([self._slot_of_id.get(int(x), -1) for x in ids], dtype=np.int64)
        self._records_dirty = False

    def _read_states(self) -> None:
        if self._records_dirty:
            self._refresh_records()
        self._buffer.clear()
        pb.get_space_bodies(self._space, _FIELDS, self._buffer)
        data = np.frombuffer(self._buffer.float_buf(), dtype=np.float64).reshape(-1, 4)
        slots = self._records
        ok = slots >= 0
        self._pos[slots[ok]] = data[ok, 0:2]
        self._vel[slots[ok]] = data[ok, 2:4]

    def _write_velocities(self) -> None:
        if self._records_dirty:
            self._refresh_records()
        slots = self._records
        buf = np.zeros((slots.shape[0], 2))  # exactly one record per body (the static body's stays 0)
        ok = slots >= 0
        buf[ok] = self._vel[slots[ok]]
        holder = pb.Buffer()
        holder.set_float_buf(buf.reshape(-1))
        pb.set_space_bodies(self._space, pb.BodyFields.VELOCITY, holder)
