"""Issue 12, section 3, the scenario side: inputs that cannot hang the machine or give wrong physics.

One test (or one parametrized family) per item: non-finite numbers, the dt range, a dt at which bodies tunnel
through walls or each other, durations that are not a whole number of ticks (a time to goal past the time limit),
the caps on pedestrians and ticks, and paths outside the scenario's directory and the data directory. Each asserts
ScenarioError (or exit code 2 on the command line) and that the message names the file and the key.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from socnav.cli import main
from socnav.crowds import load_weight_population, make_crowd
from socnav.episode import Outcome
from socnav.metrics.efficiency import compute_time_to_goal
from socnav.planners import make_planner
from socnav.rollout import run_episode
from socnav.scenario import (
    DT_MAX,
    DT_MIN,
    TUNNEL_MARGIN,
    Scenario,
    ScenarioError,
    check_scenario_paths,
    load_scenario,
    sink_depth,
)

REPO = Path(__file__).resolve().parents[1]
SCENARIOS = REPO / "scenarios"


# ----------------------------------------------------------------------------------------------------------------
# Fixture builders: a scenario as a dict, written as TOML
# ----------------------------------------------------------------------------------------------------------------


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_value(x)}" for k, x in v.items()) + " }"
    return "[" + ", ".join(_value(x) for x in v) + "]"


def to_toml(d: dict[str, Any], prefix: str = "") -> str:
    """A small TOML writer for the fixtures: scalars and arrays inline, sub-tables and arrays of tables as headers."""
    lines = [f"{k} = {_value(v)}" for k, v in d.items()
             if not isinstance(v, dict) and not (isinstance(v, list) and v and isinstance(v[0], dict))]
    for k, v in d.items():
        name = f"{prefix}{k}"
        if isinstance(v, dict):
            lines += ["", f"[{name}]", to_toml(v, name + ".")]
        elif isinstance(v, list) and v and isinstance(v[0], dict):
            for item in v:
                lines += ["", f"[[{name}]]", to_toml(item, name + ".")]
    return "\n".join(lines)


def plaza() -> dict[str, Any]:
    """A valid scenario using every kind of number: a kiosk and a fence, two arms, an explicit pedestrian, a flow, a
    replay window (not read at load), the crowd and physics tables and a band."""
    return {
        "dt": 0.1, "duration": 20.0,
        "world": {"bounds": [-10.0, 10.0, -10.0, 10.0],
                  "walls": [{"name": "kiosk", "points": [[2.0, 2.0], [4.0, 2.0], [4.0, 4.0], [2.0, 4.0]]},
                            {"name": "fence", "points": [[-10.0, -5.0], [-2.0, -5.0]], "closed": False}],
                  "arms": [{"name": "west", "mouth": [-10.0, 0.0], "inward": [1.0, 0.0], "half_width": 1.0},
                           {"name": "east", "mouth": [10.0, 0.0], "inward": [-1.0, 0.0], "half_width": 1.0}]},
        "robot": {"start": [0.0, -8.0], "goal": [0.0, 8.0], "radius": 0.3, "max_speed": 1.5, "max_accel": 1.0,
                  "preferred_speed": 1.2, "goal_tolerance": 0.3},
        "pedestrians": [{"start": [-5.0, 5.0], "goal": [5.0, 5.0], "via": [[0.0, 6.0]], "preferred_speed": 1.3,
                         "radius": 0.25, "spawn_time": 1.0, "velocity": [1.0, 0.2]}],
        "flows": [{"from": "west", "to": "east", "rate": 0.2, "radius": 0.25, "start_time": 0.0, "end_time": 15.0,
                   "warmup": 2.0, "speed": {"mean": 1.3, "std": 0.1, "min": 1.0, "max": 1.6}}],
        "replay": {"file": "speedway/x.csv", "duration": 10.0, "region": [-10.0, 10.0, -10.0, 10.0],
                   "radius": 0.25},
        "crowd": {"max_speed": 2.5, "max_accel": 5.0, "goal_tolerance": 0.5, "robot_visibility": 1.0,
                  "social_force": {"tau": 0.5, "cutoff": 5.0}, "mairl": {"game_dt": 0.3, "neighbour_radius": 6.0}},
        "physics": {"wall_radius": 0.05, "pedestrian_mass": 70.0, "robot_mass": 50.0, "collision_slop": 0.005,
                    "spawn_clearance": 0.05},
        "expected": {"min_clearance_m": [0.0, math.inf]},
    }


def put(d: dict[str, Any], path: tuple[Any, ...], value: Any) -> dict[str, Any]:
    """A deep copy of `d` with d[path[0]][path[1]]... = value."""
    out = copy.deepcopy(d)
    node = out
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = value
    return out


def write(tmp_path: Path, d: dict[str, Any], name: str = "s.toml") -> Path:
    path = tmp_path / name
    path.write_text(to_toml(d) + "\n")
    return path


def expect(tmp_path: Path, d: dict[str, Any], key: str, *words: str) -> ScenarioError:
    """Loading `d` fails with a ScenarioError naming the file and `key` (and containing `words`)."""
    path = write(tmp_path, d)
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    err = info.value
    assert err.source == str(path) and err.key == key, str(err)
    text = str(err)
    assert text.startswith(f"{path}: {key}: "), text
    for w in words:
        assert w in text, text
    return err


def test_the_fixture_is_valid_and_every_shipped_scenario_still_loads(tmp_path: Path) -> None:
    s = load_scenario(write(tmp_path, plaza()))
    assert s.flows[0].end_time == 15.0 and s.expected["min_clearance_m"] == (0.0, math.inf)
    files = [p for p in sorted(SCENARIOS.glob("*.toml")) if p.name != "regression.toml"]
    assert len(files) == 10
    for p in files:
        sc = load_scenario(p)
        check_scenario_paths(sc)  # the shipped paths are inside the default data dir or scenarios/
        assert sc.num_ticks * sc.dt == pytest.approx(sc.duration, abs=1e-9)


# ----------------------------------------------------------------------------------------------------------------
# 1. inf and nan anywhere a finite number is meant
# ----------------------------------------------------------------------------------------------------------------

FINITE_KEYS = [
    (("dt",), "dt"),
    (("duration",), "duration"),
    (("world", "bounds", 1), "world.bounds[1]"),
    (("world", "walls", 0, "points", 1, 0), "world.walls[0].points[1][0]"),
    (("world", "walls", 1, "points", 0, 1), "world.walls[1].points[0][1]"),
    (("world", "arms", 0, "mouth", 0), "world.arms[0].mouth[0]"),
    (("world", "arms", 0, "inward", 1), "world.arms[0].inward[1]"),
    (("world", "arms", 1, "half_width"), "world.arms[1].half_width"),
    (("robot", "start", 0), "robot.start[0]"),
    (("robot", "goal", 1), "robot.goal[1]"),
    (("robot", "radius"), "robot.radius"),
    (("robot", "max_speed"), "robot.max_speed"),
    (("robot", "max_accel"), "robot.max_accel"),
    (("robot", "preferred_speed"), "robot.preferred_speed"),
    (("robot", "goal_tolerance"), "robot.goal_tolerance"),
    (("pedestrians", 0, "goal", 1), "pedestrians[0].goal[1]"),
    (("pedestrians", 0, "start", 0), "pedestrians[0].start[0]"),
    (("pedestrians", 0, "via", 0, 1), "pedestrians[0].via[0][1]"),
    (("pedestrians", 0, "preferred_speed"), "pedestrians[0].preferred_speed"),
    (("pedestrians", 0, "radius"), "pedestrians[0].radius"),
    (("pedestrians", 0, "spawn_time"), "pedestrians[0].spawn_time"),
    (("pedestrians", 0, "stay_until"), "pedestrians[0].stay_until"),
    (("pedestrians", 0, "velocity", 1), "pedestrians[0].velocity[1]"),
    (("flows", 0, "rate"), "flows[0].rate"),
    (("flows", 0, "radius"), "flows[0].radius"),
    (("flows", 0, "start_time"), "flows[0].start_time"),
    (("flows", 0, "warmup"), "flows[0].warmup"),
    (("flows", 0, "speed", "mean"), "flows[0].speed.mean"),
    (("flows", 0, "speed", "max"), "flows[0].speed.max"),
    (("flows", 0, "speed", "min"), "flows[0].speed.min"),
    (("flows", 0, "speed", "std"), "flows[0].speed.std"),
    (("replay", "duration"), "replay.duration"),
    (("replay", "region", 0), "replay.region[0]"),
    (("replay", "radius"), "replay.radius"),
    (("crowd", "max_speed"), "crowd.max_speed"),
    (("crowd", "max_accel"), "crowd.max_accel"),
    (("crowd", "goal_tolerance"), "crowd.goal_tolerance"),
    (("crowd", "waypoint_radius"), "crowd.waypoint_radius"),
    (("crowd", "robot_visibility"), "crowd.robot_visibility"),
    *[(("crowd", "social_force", k), f"crowd.social_force.{k}") for k in (
        "tau", "ped_strength", "ped_range", "anisotropy", "wall_strength", "wall_range", "robot_strength",
        "robot_range", "max_speed_factor", "cutoff")],
    *[(("crowd", "mairl", k), f"crowd.mairl.{k}") for k in (
        "neighbour_radius", "game_dt", "temperature", "terminal_goal_scale", "solver_tol", "companion_distance",
        "companion_speed_difference")],
    (("physics", "wall_radius"), "physics.wall_radius"),
    (("physics", "pedestrian_mass"), "physics.pedestrian_mass"),
    (("physics", "robot_mass"), "physics.robot_mass"),
    (("physics", "collision_slop"), "physics.collision_slop"),
    (("physics", "collision_bias"), "physics.collision_bias"),
    (("physics", "spawn_clearance"), "physics.spawn_clearance"),
    (("physics", "spawn_reaction_time"), "physics.spawn_reaction_time"),
]


@pytest.mark.parametrize("value", [math.inf, -math.inf, math.nan], ids=["inf", "-inf", "nan"])
@pytest.mark.parametrize(("path", "key"), FINITE_KEYS, ids=[k for _, k in FINITE_KEYS])
def test_a_non_finite_number_is_an_error_naming_file_and_key(tmp_path: Path, path: tuple[Any, ...], key: str,
                                                             value: float) -> None:
    expect(tmp_path, put(plaza(), path, value), key, "expected a finite number")


def test_every_float_of_the_schema_is_in_the_parametrization_or_declared_inf_able() -> None:
    """FINITE_KEYS misses no float field of the schema, so a new field gets a decision (finite, or ALLOW_INF)."""
    import typing

    def floats(cls: type, prefix: str) -> list[tuple[str, bool]]:
        out = []
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            key = f.metadata.get("toml", f.name)
            if key is None:
                continue
            tp = hints[f.name]
            inner = ([a for a in typing.get_args(tp) if a is not type(None)] or [tp])[0]
            if dataclasses.is_dataclass(tp):
                out += floats(tp, f"{prefix}{key}.")
            elif typing.get_origin(tp) is tuple and dataclasses.is_dataclass(inner):
                out += floats(inner, f"{prefix}{key}.")
            elif "float" in str(tp):
                out.append((f"{prefix}{key}", bool(f.metadata.get("allow_inf"))))
        return out

    fields = floats(Scenario, "")
    covered = {".".join(part.split("[")[0] for part in k.split(".")) for _, k in FINITE_KEYS}
    assert sorted(k for k, inf_ok in fields if not inf_ok and k not in covered) == []
    assert sorted(k for k, inf_ok in fields if inf_ok) == ["expected", "flows.end_time"]


def test_inf_is_allowed_exactly_in_flow_end_times_and_bands_and_nan_nowhere(tmp_path: Path) -> None:
    s = load_scenario(write(tmp_path, put(plaza(), ("flows", 0, "end_time"), math.inf)))
    assert s.flows[0].end_time == math.inf
    expect(tmp_path, put(plaza(), ("flows", 0, "end_time"), math.nan), "flows[0].end_time", "finite")
    expect(tmp_path, put(plaza(), ("expected", "min_clearance_m"), [math.nan, 1.0]), "expected.min_clearance_m[0]",
           "finite")
    s = load_scenario(write(tmp_path, put(plaza(), ("expected", "jerk"), [-math.inf, math.inf])))
    assert s.expected["jerk"] == (-math.inf, math.inf)


def test_integer_knobs_that_multiply_the_work_per_tick_are_bounded(tmp_path: Path) -> None:
    expect(tmp_path, put(plaza(), ("physics", "substeps"), 10**9), "physics.substeps", "[1, 1000]")
    expect(tmp_path, put(plaza(), ("physics", "iterations"), 10**9), "physics.iterations", "[1, 1000]")


# ----------------------------------------------------------------------------------------------------------------
# 2. dt: the documented range, and no tunnelling through walls or bodies within a substep
# ----------------------------------------------------------------------------------------------------------------


def fence_run() -> dict[str, Any]:
    """The robot 3 m below a fence across the whole world, its goal 3 m above it; nothing else."""
    return {"dt": 0.5, "duration": 20.0,
            "world": {"bounds": [-20.0, 20.0, -10.0, 10.0],
                      "walls": [{"name": "fence", "points": [[-20.0, 0.0], [20.0, 0.0]], "closed": False}]},
            "robot": {"start": [0.0, -3.1], "goal": [0.0, 3.0], "max_speed": 1.5, "preferred_speed": 1.5,
                      "max_accel": 100.0},
            "physics": {"substeps": 1}}


@pytest.mark.parametrize("dt", [5.0, 0.6, 0.005, 0.0])
def test_a_dt_outside_the_documented_range_is_an_error_naming_dt(tmp_path: Path, dt: float) -> None:
    key = "dt"
    words = ("must be > 0",) if dt == 0.0 else (f"must be in [{DT_MIN:g}, {DT_MAX:g}] s",)
    expect(tmp_path, put(put(fence_run(), ("dt",), dt), ("duration",), 200 * dt or 1.0), key, *words)


def test_the_robot_tunnels_through_a_fence_at_a_long_substep_and_such_a_scenario_is_rejected(tmp_path: Path) -> None:
    d = fence_run()  # dt = 0.5 s in one substep: the robot moves 0.75 m per substep, the fence is 2 x 0.05 m thick
    err = expect(tmp_path, d, "dt", "wall 'fence'", "robot.max_speed 1.5 m/s", "robot.radius + physics.wall_radius",
                 "physics.substeps >= ", "dt <= ")
    # the fix the message proposes loads, and there the fence holds
    substeps = int(str(err).split("physics.substeps >= ")[1].split()[0])
    s = load_scenario(write(tmp_path, put(d, ("physics", "substeps"), substeps), "fixed.toml"))
    assert sink_depth(1.5, 0.5, s.physics) <= TUNNEL_MARGIN * (0.3 + 0.05)
    # the rejected scenario, made in code (no load-time check): the robot really passes the fence and "succeeds"
    unsafe = dataclasses.replace(s, physics=dataclasses.replace(s.physics, substeps=1))
    ep = run_episode(unsafe, make_planner("goal_seek"), make_crowd("straight_line"), seed=0)
    assert ep.outcome is Outcome.SUCCESS and ep.robot_states[-1, 1] > 2.5  # on the far side of the fence
    ep = run_episode(s, make_planner("goal_seek"), make_crowd("straight_line"), seed=0)
    assert ep.outcome is Outcome.TIMEOUT
    face = -(s.robot.radius + s.physics.wall_radius)
    assert ep.robot_states[:, 1].max() < face + TUNNEL_MARGIN * (s.robot.radius + s.physics.wall_radius)
    assert ep.robot_states[-1, 1] == pytest.approx(face, abs=0.05)  # pressed against the fence, on its own side


@pytest.mark.parametrize("speed_factor", [0.5, 0.99])
def test_at_an_accepted_dt_a_robot_driven_into_a_wall_at_its_speed_limit_never_passes(tmp_path: Path,
                                                                                      speed_factor: float) -> None:
    """At the edge of what the check accepts (the speed limit at which the sink depth is speed_factor x the
    margin), pressing into the fence for 20 s never gets the robot's centre past TUNNEL_MARGIN of the way in."""
    d = put(fence_run(), ("physics", "substeps"), 2)
    probe = load_scenario(write(tmp_path, put(put(d, ("robot", "max_speed"), 0.1), ("robot", "preferred_speed"), 0.1),
                                "probe.toml"))
    reach = probe.robot.radius + probe.physics.wall_radius
    v = speed_factor * TUNNEL_MARGIN * reach / sink_depth(1.0, 0.5, probe.physics)
    d = put(put(d, ("robot", "max_speed"), v), ("robot", "preferred_speed"), v)
    s = load_scenario(write(tmp_path, d))
    ep = run_episode(s, make_planner("goal_seek"), make_crowd("straight_line"), seed=0)
    assert ep.outcome is Outcome.TIMEOUT and ep.num_ticks == s.num_ticks
    y = ep.robot_states[:, 1]
    assert y.max() < -reach + TUNNEL_MARGIN * reach + 1e-3  # never deeper than the margin allows
    # 2% above the speed limit the check accepts at this dt and substeps is rejected
    expect(tmp_path, put(put(d, ("robot", "max_speed"), 1.02 * v / speed_factor), ("robot", "preferred_speed"), v),
           "dt", "wall 'fence'")


@pytest.mark.parametrize(("case", "words"), [
    ("robot_wall", ("the robot (robot.max_speed", "wall 'fence'")),
    ("pedestrian_wall", ("a pedestrian (crowd.max_speed", "wall 'fence'", "pedestrians[0].radius")),
    ("robot_pedestrian", ("the robot and a pedestrian", "robot.radius + pedestrians[0].radius")),
    ("two_pedestrians", ("two pedestrians closing at 2 x crowd.max_speed", "2 x pedestrians[0].radius")),
])
def test_each_kind_of_tunnelling_is_named_in_the_dt_error(tmp_path: Path, case: str, words: tuple[str, ...]) -> None:
    d = put(put(put(fence_run(), ("dt",), 0.1), ("robot", "max_speed"), 1.0), ("robot", "preferred_speed"), 1.0)
    d["pedestrians"] = [{"start": [5.0, -3.0], "goal": [5.0, -8.0], "radius": 0.25}]
    if case == "robot_wall":
        d = put(put(d, ("robot", "max_speed"), 3.0), ("robot", "preferred_speed"), 1.0)
    elif case == "pedestrian_wall":
        d["crowd"] = {"max_speed": 1.8}
    else:
        d["world"]["walls"] = []
        if case == "robot_pedestrian":
            d = put(put(d, ("robot", "max_speed"), 3.0), ("robot", "preferred_speed"), 1.0)
        else:
            d = put(put(d, ("robot", "max_speed"), 0.2), ("robot", "preferred_speed"), 0.2)
            d["crowd"] = {"max_speed": 1.5}
    expect(tmp_path, d, "dt", "unsafe for the physics", *words)


# ----------------------------------------------------------------------------------------------------------------
# 3. No time to goal after the time limit
# ----------------------------------------------------------------------------------------------------------------


def test_a_duration_that_is_not_a_whole_number_of_ticks_is_an_error_naming_duration(tmp_path: Path) -> None:
    # with num_ticks = ceil(duration / dt) the last tick of 10.05 s at dt 0.1 would end at 10.1 s
    expect(tmp_path, put(plaza(), ("duration",), 10.05), "duration", "not a whole number of ticks", "10 or 10.1")
    expect(tmp_path, put(plaza(), ("duration",), 0.05), "duration", "use 0.1")
    # the same for a loaded scenario changed in code (a suite case's duration): the error names its file
    path = write(tmp_path, plaza())
    with pytest.raises(ScenarioError, match=rf"^{re.escape(str(path))}: duration: 3.05 s is not a whole number"):
        dataclasses.replace(load_scenario(path), duration=3.05)


def test_the_time_to_goal_and_the_episode_end_never_pass_the_duration(tmp_path: Path) -> None:
    # the robot needs ~2.3 s to its goal; at dt = 0.3 the limit of 2.1 s is 7 ticks: it times out at 2.1 s
    d = {"dt": 0.3, "duration": 2.1, "robot": {"start": [0.0, 0.0], "goal": [0.0, 3.0], "max_speed": 1.2,
                                                "max_accel": 100.0}}
    s = load_scenario(write(tmp_path, d))
    ep = run_episode(s, make_planner("goal_seek"), make_crowd("straight_line"), seed=0)
    assert ep.outcome is Outcome.TIMEOUT and ep.num_ticks == 7
    assert ep.time[-1] == pytest.approx(s.duration, abs=1e-12)
    # with 2.4 s it arrives in the last tick: the time to goal is the duration, not more
    s = load_scenario(write(tmp_path, put(d, ("duration",), 2.4)))
    ep = run_episode(s, make_planner("goal_seek"), make_crowd("straight_line"), seed=0)
    assert ep.outcome is Outcome.SUCCESS
    assert compute_time_to_goal(ep) <= s.duration + 1e-12
    # every accepted (dt, duration) ends its last tick at the duration
    for dt in (0.01, 0.03, 0.1, 0.25, 0.3, 0.5):
        for n in (1, 7, 100, 333, 3600):
            sc = Scenario(robot=s.robot, dt=dt, duration=n * dt)
            assert sc.num_ticks == n and sc.num_ticks * sc.dt == pytest.approx(sc.duration, rel=1e-12)


# ----------------------------------------------------------------------------------------------------------------
# 4. Caps: pedestrians per episode and at once, ticks; an explicit [limits] override
# ----------------------------------------------------------------------------------------------------------------


def test_a_flow_rate_times_duration_above_the_cap_is_an_error_naming_the_flow_rate(tmp_path: Path) -> None:
    d = put(plaza(), ("flows", 0, "rate"), 20.0)  # 1 explicit pedestrian
    d = put(d, ("flows", 0, "end_time"), math.inf)  # 20 /s over 20 s + 2 s warmup: 440; a second flow: 110
    d["flows"].append(put(d["flows"][0], ("rate",), 5.0))
    d["flows"][1]["from"], d["flows"][1]["to"] = "east", "west"
    expect(tmp_path, d, "flows[0].rate", "expected 551 pedestrians per episode",
           "flows[0] alone 440: 20 /s x 22 s arrival window", "limits.max_pedestrians = 500")
    s = load_scenario(write(tmp_path, put(put(d, ("limits",), {"max_pedestrians": 600}), ("limits", "max_alive"),
                                          500)))
    assert s.limits.max_pedestrians == 600


def test_pedestrians_alive_at_once_above_the_cap_is_an_error_naming_the_key(tmp_path: Path) -> None:
    # 20 m at 1.3 m/s: 15.4 s of walking; at 12 /s about 185 on the way at once, with 1 explicit: 186
    d = put(put(plaza(), ("flows", 0, "rate"), 12.0), ("limits",), {"max_alive": 150})
    expect(tmp_path, d, "flows[0].rate", "expected 186 pedestrians in the world at once",
           "flows[0] alone 185: 12 /s x 15.4 s walk", "limits.max_alive = 150")
    d = put(plaza(), ("limits",), {"max_alive": 3})
    d["flows"] = []
    d["pedestrians"] = [{"start": [-8.0 + 2 * i, 8.0], "goal": [8.0, 8.0]} for i in range(4)]
    expect(tmp_path, d, "pedestrians", "expected 4 pedestrians in the world at once", "limits.max_alive = 3")


def test_ticks_above_the_cap_are_an_error_naming_duration_and_the_cap_is_overridable(tmp_path: Path) -> None:
    expect(tmp_path, put(plaza(), ("duration",), 7200.0), "duration", "72000 ticks", "limits.max_ticks = 36000")
    expect(tmp_path, put(plaza(), ("replay", "duration"), 7200.0), "replay.duration", "72000 frames")
    s = load_scenario(write(tmp_path, put(put(plaza(), ("duration",), 7200.0), ("limits",), {"max_ticks": 72000})))
    assert s.num_ticks == 72000
    expect(tmp_path, put(plaza(), ("limits",), {"max_ticks": 0}), "limits.max_ticks", "must be >= 1")


# ----------------------------------------------------------------------------------------------------------------
# 5. Paths inside the scenario's directory or the data directory
# ----------------------------------------------------------------------------------------------------------------


def tiny_run(**extra: Any) -> dict[str, Any]:
    """A 1 s scenario without pedestrians (fast on the command line)."""
    return {"dt": 0.1, "duration": 1.0, "robot": {"start": [0.0, 0.0], "goal": [0.0, 5.0]}, **extra}


@pytest.mark.parametrize(("extra", "key"), [
    ({"replay": {"file": "../outside.csv", "duration": 1.0}}, "replay.file"),
    ({"replay": {"file": "/etc/hosts", "duration": 1.0}}, "replay.file"),
    ({"replay": {"file": "speedway/../../../x.csv", "duration": 1.0}}, "replay.file"),
    ({"crowd": {"mairl": {"weights": "../w.json"}}}, "crowd.mairl.weights"),
    ({"crowd": {"mairl": {"weights": "/etc/w.json"}}}, "crowd.mairl.weights"),
])
def test_a_path_outside_the_scenario_and_data_directories_is_an_error_naming_file_and_key(
        tmp_path: Path, extra: dict[str, Any], key: str) -> None:
    (tmp_path / "scen").mkdir()
    (tmp_path / "data").mkdir()
    path = write(tmp_path / "scen", tiny_run(**extra))
    s = load_scenario(path)
    with pytest.raises(ScenarioError) as info:
        check_scenario_paths(s, tmp_path / "data")
    assert str(info.value).startswith(f"{path}: {key}: ") and "--allow-outside-paths" in str(info.value)


def test_paths_inside_the_scenario_or_data_directory_are_accepted_and_resolved_there(tmp_path: Path,
                                                                                     monkeypatch) -> None:
    from mairl.population import WeightPopulation

    (tmp_path / "scen" / "w").mkdir(parents=True)
    (tmp_path / "data").mkdir()
    median = np.array([0.3, 2.0, 0.7, 5.0])
    WeightPopulation(("goal", "speed", "effort", "proximity"), np.log(median), 1e-12 * np.eye(4)).save(
        tmp_path / "scen" / "w" / "w.json")
    ok = [{"replay": {"file": "speedway/a.csv", "duration": 1.0}},
          {"replay": {"file": str(tmp_path / "data" / "a.csv"), "duration": 1.0}},
          {"replay": {"file": "sub/../a.csv", "duration": 1.0}},
          {"crowd": {"mairl": {"weights": "w/w.json"}}},
          {"crowd": {"mairl": {"weights": str(tmp_path / "data" / "w.json")}}}]
    for extra in ok:
        check_scenario_paths(load_scenario(write(tmp_path / "scen", tiny_run(**extra))), tmp_path / "data")
    # a relative weights path is taken from the scenario's directory, whatever the working directory
    monkeypatch.chdir(tmp_path)
    s = load_scenario(write(tmp_path / "scen", tiny_run(crowd={"mairl": {"weights": "w/w.json"}})))
    assert np.allclose(load_weight_population(s.crowd.mairl.weights, s.source).median, median, rtol=1e-6)
    with pytest.raises(ValueError, match=r"crowd\.mairl\.weights: no such file: .*scen/nope\.json"):
        load_weight_population("nope.json", s.source)


def test_the_command_line_rejects_outside_paths_unless_allowed(tmp_path: Path,
                                                               capsys: pytest.CaptureFixture[str]) -> None:
    from mairl.population import WeightPopulation

    (tmp_path / "scen").mkdir()
    outside = tmp_path / "elsewhere" / "w.json"
    outside.parent.mkdir()
    WeightPopulation.default().save(outside)
    scen = write(tmp_path / "scen", tiny_run(crowd={"model": "straight_line", "mairl": {"weights": str(outside)}}))
    suite = tmp_path / "scen" / "suite.toml"
    suite.write_text(f'golden_dir = "golden"\n\n[[case]]\nname = "c"\nscenario = "{scen.name}"\nseeds = [0]\n'
                     'counterfactual = false\n')
    data = ["--data-dir", str(tmp_path / "data")]
    for argv in (["run", str(scen), "--out", str(tmp_path / "out"), *data], ["check", str(suite), *data]):
        with pytest.raises(SystemExit) as info:
            main(argv)
        assert info.value.code == 2
        err = capsys.readouterr().err
        assert f"{scen}: crowd.mairl.weights: '{outside}' is outside" in err and "Traceback" not in err
        assert main([*argv, "--allow-outside-paths"]) == 0
        capsys.readouterr()
