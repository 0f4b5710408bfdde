"""Checks of a whole scenario (cross-field): walls and starts, the time step against tunnelling, the caps of
[limits], and the paths a scenario names. load_scenario runs validate_scenario; the command line runs
check_scenario_paths (unless --allow-outside-paths)."""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from socnav.geometry import point_in_polygon, point_segment_distance
from socnav.scenario.pedestrians import flow_route, resolve_data_dir
from socnav.scenario.schema import (
    DT_MAX,
    DT_MIN,
    SPEEDWAY_FRAME_DT,
    TUNNEL_MARGIN,
    FlowSpec,
    PhysicsSpec,
    Scenario,
    ScenarioError,
    Vec2,
    WorldSpec,
)

# ----------------------------------------------------------------------------------------------------------------
# Geometry checks
# ----------------------------------------------------------------------------------------------------------------


def _wall_conflict(world: WorldSpec, point: Vec2, clearance: float, wall_radius: float) -> str | None:
    """Why a disc of radius `clearance` at `point` collides with a wall, or None."""
    p = np.asarray(point, dtype=float)
    for w in world.walls:
        if w.closed and point_in_polygon(p, np.asarray(w.points, dtype=float)):
            return f"inside wall '{w.name}'"
        d = float(np.min(point_segment_distance(p[None], w.segments())[0]))
        if d < clearance + wall_radius:
            return (f"within {clearance + wall_radius:.2f} m of wall '{w.name}' (distance {d:.2f} m; radius "
                    f"{clearance:.2f} m + wall half-thickness {wall_radius:.2f} m)")
    return None


def validate_scenario(s: Scenario) -> None:
    """Cross-field checks that need the whole scenario; raises ScenarioError naming s.source and the key."""
    src, wr = s.source, s.physics.wall_radius
    for key, pt, r in (("robot.start", s.robot.start, s.robot.radius), ("robot.goal", s.robot.goal, 0.0)):
        why = _wall_conflict(s.world, pt, r, wr)
        if why:
            raise ScenarioError(src, key, why)
    arm_names = [a.name for a in s.world.arms]
    for i, fl in enumerate(s.flows):
        for key, name in (("from", fl.from_arm), ("to", fl.to_arm)):
            if name not in arm_names:
                raise ScenarioError(src, f"flows[{i}].{key}",
                                    f"unknown arm '{name}' (world.arms: {', '.join(arm_names) or 'none'})")
        for key, name in (("from", fl.from_arm), ("to", fl.to_arm)):
            arm = s.world.arm(name)
            n = np.array([-arm.direction[1], arm.direction[0]])
            for side in (-1.0, 0.0, 1.0):
                pt = tuple(np.asarray(arm.mouth) + side * arm.half_width * n)
                why = _wall_conflict(s.world, pt, fl.radius, wr)
                if why:
                    raise ScenarioError(src, f"flows[{i}].{key}", f"the lane of arm '{name}' at {pt}: {why}")
    for i, ped in enumerate(s.pedestrians):
        for key, pt in (("start", ped.start), ("goal", ped.goal)):
            why = _wall_conflict(s.world, pt, ped.radius if key == "start" else 0.0, wr)
            if why:
                raise ScenarioError(src, f"pedestrians[{i}].{key}", why)
        for j, via in enumerate(ped.via):
            why = _wall_conflict(s.world, via, 0.0, wr)
            if why:
                raise ScenarioError(src, f"pedestrians[{i}].via[{j}]", why)
    # overlapping agents: explicit pedestrians spawning at the same time, and with the robot at t = 0
    for i, a in enumerate(s.pedestrians):
        if a.spawn_time == 0.0:
            d, reach = math.dist(a.start, s.robot.start), a.radius + s.robot.radius
            if d < reach:
                raise ScenarioError(src, f"pedestrians[{i}].start",
                                    f"overlaps the robot start (distance {d:.2f} m < {reach:.2f} m)")
        for j in range(i):
            b = s.pedestrians[j]
            d = math.dist(a.start, b.start)
            if a.spawn_time == b.spawn_time and d < a.radius + b.radius:
                raise ScenarioError(src, f"pedestrians[{i}].start",
                                    f"overlaps pedestrians[{j}] spawning at the same time "
                                    f"(distance {d:.2f} m < {a.radius + b.radius:.2f} m)")
    if s.replay is not None and s.replay.region is not None:
        r = s.replay.region
        if not (r[0] < r[1] and r[2] < r[3]):
            raise ScenarioError(src, "replay.region", "must be (xmin, xmax, ymin, ymax) with min < max")
    check_timestep(s)
    check_limits(s)


def _smallest_pedestrian(s: Scenario) -> tuple[float, str] | None:
    """The smallest pedestrian radius [m] of the scenario and the key that sets it, or None without pedestrians."""
    radii = [(p.radius, f"pedestrians[{i}].radius") for i, p in enumerate(s.pedestrians)]
    radii += [(f.radius, f"flows[{i}].radius") for i, f in enumerate(s.flows) if f.rate > 0.0]
    if s.replay is not None:
        radii.append((s.replay.radius, "replay.radius"))
    return min(radii, key=lambda x: x[0]) if radii else None


def sink_depth(speed: float, dt: float, physics: PhysicsSpec) -> float:
    """How deep [m] a body driven at `speed` [m/s] into an obstacle sinks at steady state.

    pymunk has no continuous collision detection, and each tick's new velocity command moves a body by
    speed x dt / substeps in the first substep before the contact solver acts again; the solver's position correction
    then removes a fraction 1 - collision_bias^dt of the overlap per tick. The overlap settles at
    speed x (dt / substeps) / (1 - collision_bias^dt), and a disc passes a thin wall once that reaches
    radius + wall_radius. Measured in pymunk (a disc of 0.25 m driven into a segment of half-thickness 0.05 m, 17
    phases, dt 0.02-0.5 s, 1-10 substeps, collision_bias 1e-6-0.5): the speed at which discs start to pass is 0.8-1.05
    times the one this predicts (exact with 1 substep), for two discs of 0.25 m head-on 0.95-1.05 times; at 0.5
    times (TUNNEL_MARGIN) none passed."""
    return speed * dt / physics.substeps / (1.0 - physics.collision_bias ** dt)


def check_timestep(s: Scenario) -> None:
    """dt within [DT_MIN, DT_MAX], and no body can pass through a wall or another body (ScenarioError naming `dt`).

    A disc of radius r passes a wall segment of half-thickness w once its overlap (sink_depth) reaches the wall's
    centre line, r + w past first contact; two discs swap sides once their overlap reaches r_a + r_b (closing speed
    v_a + v_b). Required: sink_depth <= TUNNEL_MARGIN x that distance, for the robot (robot.max_speed) and the
    pedestrians (crowd.max_speed, the smallest pedestrian radius).
    """
    src, ph = s.source, s.physics
    if not DT_MIN <= s.dt <= DT_MAX:
        raise ScenarioError(src, "dt", f"must be in [{DT_MIN:g}, {DT_MAX:g}] s, got {s.dt:g}")
    wr = ph.wall_radius
    cases: list[tuple[float, str, float, str]] = []  # speed, whose, distance to the centre line, of what
    wall = f"wall '{s.world.walls[0].name}'" if s.world.walls else ""
    rv = s.robot.max_speed
    if wall:
        cases.append((rv, f"the robot (robot.max_speed {rv:g} m/s)", s.robot.radius + wr,
                      f"{wall} (robot.radius + physics.wall_radius)"))
    smallest = _smallest_pedestrian(s)
    if smallest is not None:
        r, key = smallest
        pv = s.crowd.max_speed
        if wall:
            cases.append((pv, f"a pedestrian (crowd.max_speed {pv:g} m/s)", r + wr,
                          f"{wall} ({key} + physics.wall_radius)"))
        cases.append((rv + pv, f"the robot and a pedestrian closing at robot.max_speed + crowd.max_speed = "
                      f"{rv + pv:g} m/s", s.robot.radius + r, f"each other (robot.radius + {key})"))
        cases.append((2.0 * pv, f"two pedestrians closing at 2 x crowd.max_speed = {2.0 * pv:g} m/s", 2.0 * r,
                      f"each other (2 x {key})"))
    for speed, whose, reach, what in cases:
        depth, allowed = sink_depth(speed, s.dt, ph), TUNNEL_MARGIN * reach
        if depth <= allowed:
            continue
        per_tick = speed * s.dt / (1.0 - ph.collision_bias ** s.dt)
        substeps = per_tick / allowed
        fixes = [f"physics.substeps >= {math.ceil(substeps)}"] if substeps <= 1000 else []
        lo, hi = 0.0, s.dt  # the largest safe dt at these substeps, if any (sink_depth grows with dt)
        if sink_depth(speed, DT_MIN, ph) <= allowed:
            lo = DT_MIN
            for _ in range(60):
                mid = 0.5 * (lo + hi)
                lo, hi = (mid, hi) if sink_depth(speed, mid, ph) <= allowed else (lo, mid)
            fixes.insert(0, f"dt <= {math.floor(lo * 1000.0) / 1000.0:g}")
        raise ScenarioError(src, "dt", f"{s.dt:g} s is unsafe for the physics: {whose}: "
                            f"{speed * s.dt / ph.substeps:.4g} m per substep (dt / physics.substeps), sinking "
                            f"{depth:.4g} m into {what}, more than {TUNNEL_MARGIN:g} x {reach:.3g} m, so they can pass "
                            f"through; use {' or '.join(fixes) or 'a lower speed limit'}")


def _flow_window(s: Scenario, fl: FlowSpec) -> float:
    """Length of a flow's arrival window [s] (warmup included), see expand_pedestrians."""
    return max(0.0, min(fl.end_time, s.duration) - fl.start_time + fl.warmup)


def _count(n: float) -> str:
    return f"{n:.0f}" if n < 1e9 else f"{n:.3g}"


def check_limits(s: Scenario) -> None:
    """The caps of s.limits (ScenarioError naming the key that exceeds one, the number and the cap)."""
    src, lim = s.source, s.limits
    if s.num_ticks > lim.max_ticks:
        raise ScenarioError(src, "duration", f"{s.duration:g} s at dt = {s.dt:g} s is {s.num_ticks} ticks, more than "
                            f"limits.max_ticks = {lim.max_ticks} (raise limits.max_ticks to allow it)")
    if s.replay is not None:
        frames = round(s.replay.duration / SPEEDWAY_FRAME_DT)
        if frames > lim.max_ticks:
            raise ScenarioError(src, "replay.duration", f"{s.replay.duration:g} s is {frames} frames, more than "
                                f"limits.max_ticks = {lim.max_ticks} (raise limits.max_ticks to allow it)")
    explicit = len(s.pedestrians)
    window = [_flow_window(s, fl) for fl in s.flows]  # arrival window per flow [s]
    walk = []  # walk time of each flow's (centre-lane) route at the mean speed [s]
    for fl in s.flows:
        route = flow_route(s.world, fl, 0.0)
        walk.append(float(np.sum(np.linalg.norm(np.diff(route, axis=0), axis=1))) / fl.speed.mean)
    total = [(w, "arrival window") for w in window]
    alive = [(w, "walk") if w < win else (win, "arrival window") for w, win in zip(walk, window, strict=True)]
    for times, cap, name, what in ((total, lim.max_pedestrians, "max_pedestrians", "pedestrians per episode"),
                                   (alive, lim.max_alive, "max_alive", "pedestrians in the world at once")):
        per_flow = [fl.rate * t for fl, (t, _) in zip(s.flows, times, strict=True)]
        n = explicit + sum(per_flow)
        if n <= cap:
            continue
        if per_flow and max(per_flow) > explicit:
            i = int(np.argmax(per_flow))
            key, fix = f"flows[{i}].rate", "lower the rate"
            detail = (f"flows[{i}] alone {_count(per_flow[i])}: {s.flows[i].rate:g} /s x {times[i][0]:.3g} s "
                      f"{times[i][1]}")
        else:
            key, fix, detail = "pedestrians", "use fewer", f"{explicit} explicit pedestrians"
        raise ScenarioError(src, key, f"expected {_count(n)} {what} ({detail}), more than limits.{name} = {cap} "
                            f"({fix}, or raise limits.{name} to allow it)")


def scenario_paths(s: Scenario) -> list[tuple[str, str]]:
    """The file paths a scenario names, as (key, path): replay.file, crowd.mairl.weights (when set)."""
    out = [("replay.file", s.replay.file)] if s.replay is not None else []
    return out + ([("crowd.mairl.weights", s.crowd.mairl.weights)] if s.crowd.mairl.weights else [])


def _inside(path: str | os.PathLike[str], root: str | os.PathLike[str]) -> bool:
    """Lexically (after os.path.abspath, without following symlinks): is `path` `root` or below it?"""
    p, r = os.path.abspath(path), os.path.abspath(root)
    return os.path.commonpath([p, r]) == r


def check_scenario_paths(s: Scenario, data_dir: str | os.PathLike[str] | None = None) -> None:
    """Every path the scenario names must lie inside the scenario file's directory or the data directory
    (resolve_data_dir(data_dir): --data-dir, else env SOCNAV_DATA, else the default), where they are resolved:
    replay.file relative to the data directory, else the scenario's directory; crowd.mairl.weights relative to the
    scenario's directory. An absolute path, or one whose `..` leads out of them, is a ScenarioError naming the file and
    the key (the command line's --allow-outside-paths skips this check)."""
    roots = [resolve_data_dir(data_dir)] + ([Path(s.source).parent] if s.source else [])
    for key, text in scenario_paths(s):
        bases = roots if key == "replay.file" else roots[1:]
        if not any(_inside(os.path.join(base, text), root) for base in bases or [Path.cwd()] for root in roots):
            where = " and ".join(f"'{os.path.abspath(r)}'" for r in roots)
            raise ScenarioError(s.source, key, f"'{text}' is outside {where} (the data and the scenario's directory; "
                                "pass --allow-outside-paths to use it anyway)")


