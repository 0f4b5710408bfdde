"""Scenario files: every shipped file loads; each kind of bad file gets an error naming the file and the key;
flows expand deterministically into pedestrians with the stated statistics."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from socnav.check import is_suite_file
from socnav.geometry import point_in_polygon
from socnav.scenario import (
    SOURCE_REPLAY,
    FlowSpec,
    Scenario,
    ScenarioError,
    expand_pedestrians,
    flow_route,
    load_scenario,
    resolve_data_dir,
)

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"

MINIMAL = """
name = "tiny"
dt = 0.1
duration = 10.0

[world]
bounds = [-10.0, 10.0, -10.0, 10.0]

[[world.walls]]
name = "block"
points = [[2.0, 2.0], [4.0, 2.0], [4.0, 4.0], [2.0, 4.0]]

[[world.arms]]
name = "west"
mouth = [-10.0, 0.0]
inward = [1.0, 0.0]
half_width = 1.0

[[world.arms]]
name = "east"
mouth = [10.0, 0.0]
inward = [-1.0, 0.0]
half_width = 1.0

[robot]
start = [0.0, -8.0]
goal = [0.0, 8.0]

[[pedestrians]]
start = [-5.0, -5.0]
goal = [5.0, -5.0]

[[pedestrians]]
start = [-5.0, 5.0]
goal = [5.0, 5.0]

[[flows]]
from = "west"
to = "east"
rate = 0.5
speed = { mean = 1.3, std = 0.1, min = 1.2, max = 1.4 }
"""


def write(tmp_path: Path, text: str, name: str = "bad.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def expect_error(tmp_path: Path, text: str, key: str, words: str) -> ScenarioError:
    path = write(tmp_path, text)
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    message = str(info.value)
    assert message.startswith(f"{path}: {key}: "), message
    assert words in message, message
    return info.value


@pytest.mark.parametrize("path", [p for p in sorted(SCENARIOS.glob("*.toml")) if not is_suite_file(p)],
                         ids=lambda p: p.name)
def test_every_scenario_file_loads_and_expands_deterministically(path: Path) -> None:
    s = load_scenario(path)
    assert s.name == path.stem
    assert s.source == str(path)
    if s.replay is not None and not (resolve_data_dir() / s.replay.file).is_file():
        pytest.skip(f"replay data {s.replay.file} not found under {resolve_data_dir()}")
    a = expand_pedestrians(s, np.random.default_rng(7))
    b = expand_pedestrians(s, np.random.default_rng(7))
    assert a.count > 0
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        assert (x is None and y is None) or np.array_equal(x, y), f.name
    assert np.all(np.diff(a.spawn_time) >= 0.0)
    if s.replay is None:  # shipped synthetic scenarios use the stated pedestrian speeds
        assert np.all((a.preferred_speed >= 1.2) & (a.preferred_speed <= 1.4))


def test_intersection_files_cover_the_four_categories_with_three_flows_and_a_crossing_robot() -> None:
    heading = {"west": np.array([1.0, 0.0]), "east": np.array([-1.0, 0.0]), "south": np.array([0.0, 1.0]),
               "north": np.array([0.0, -1.0])}
    letter = {(-1, 0): "W", (1, 0): "E", (0, -1): "S", (0, 1): "N"}
    for cat in ("wes", "wen", "snw", "sne"):
        s = load_scenario(SCENARIOS / f"intersection_{cat}.toml")
        dirs = sorted(letter[tuple(np.round(-heading[f.to_arm]).astype(int))] for f in s.flows)
        assert dirs == sorted(cat.upper())
        robot_dir = np.subtract(s.robot.goal, s.robot.start)
        robot_letter = letter[tuple(np.sign(np.round(robot_dir)).astype(int))]
        assert robot_letter not in cat.upper()  # it crosses all three flows
        x0, x1, y0, y1 = s.world.bounds
        assert (x0, x1, y0, y1) == (-20.0, 20.0, -10.0, 15.0)
        assert len(s.world.walls) == 4 and all(w.closed for w in s.world.walls)


def test_dense_intersection_holds_20_to_40_pedestrians_at_once() -> None:
    s = load_scenario(SCENARIOS / "intersection_dense.toml")
    peds = expand_pedestrians(s, np.random.default_rng(0))
    # present at time t if spawned and not yet arrived (route length / speed)
    length = np.sum(np.linalg.norm(np.diff(peds.route, axis=1), axis=2), axis=1)
    leave = peds.spawn_time + length / peds.preferred_speed
    counts = [np.count_nonzero((peds.spawn_time <= t) & (leave > t)) for t in np.arange(0.0, s.duration, 1.0)]
    assert 20 <= np.mean(counts) <= 40, np.mean(counts)


def test_unknown_key_is_an_error_naming_file_and_key(tmp_path: Path) -> None:
    expect_error(tmp_path, MINIMAL.replace('goal = [0.0, 8.0]', 'goal = [0.0, 8.0]\ncolour = "red"'),
                 "robot.colour", "unknown key")
    expect_error(tmp_path, MINIMAL.replace("std = 0.1,", "std = 0.1, median = 1.3,"), "flows[0].speed.median",
                 "unknown key")
    expect_error(tmp_path, "horizon = 3\n" + MINIMAL, "horizon", "unknown key")


def test_wrong_type_is_an_error_naming_file_and_key(tmp_path: Path) -> None:
    expect_error(tmp_path, MINIMAL.replace('goal = [0.0, 8.0]', 'goal = [0.0, 8.0]\nradius = "big"'),
                 "robot.radius", "expected a number")
    expect_error(tmp_path, MINIMAL.replace("rate = 0.5", "rate = [0.5]"), "flows[0].rate", "expected a number")
    expect_error(tmp_path, MINIMAL.replace("start = [-5.0, 5.0]", "start = [-5.0, 5.0, 1.0]"),
                 "pedestrians[1].start", "expected an array of 2 values")
    expect_error(tmp_path, MINIMAL.replace("duration = 10.0", "duration = true"), "duration", "expected a number")


def test_missing_field_is_an_error_naming_file_and_key(tmp_path: Path) -> None:
    expect_error(tmp_path, MINIMAL.replace("goal = [0.0, 8.0]\n", ""), "robot.goal", "missing field")
    expect_error(tmp_path, MINIMAL.replace('to = "east"\n', ""), "flows[0].to", "missing field")


def test_start_inside_a_wall_is_an_error_naming_the_wall(tmp_path: Path) -> None:
    expect_error(tmp_path, MINIMAL.replace("start = [-5.0, 5.0]", "start = [3.0, 3.0]"), "pedestrians[1].start",
                 "inside wall 'block'")
    expect_error(tmp_path, MINIMAL.replace("start = [0.0, -8.0]", "start = [2.5, 3.5]"), "robot.start",
                 "inside wall 'block'")


def test_start_within_a_radius_of_a_wall_is_an_error(tmp_path: Path) -> None:
    # 0.2 m left of the block's west face: closer than radius 0.25 + wall half-thickness 0.05
    expect_error(tmp_path, MINIMAL.replace("start = [-5.0, 5.0]", "start = [1.8, 3.0]"), "pedestrians[1].start",
                 "of wall 'block'")


def test_overlapping_agents_are_an_error_naming_both(tmp_path: Path) -> None:
    expect_error(tmp_path, MINIMAL.replace("start = [-5.0, 5.0]", "start = [-5.0, -4.7]"), "pedestrians[1].start",
                 "overlaps pedestrians[0]")
    expect_error(tmp_path, MINIMAL.replace("start = [-5.0, -5.0]", "start = [0.2, -8.0]"), "pedestrians[0].start",
                 "overlaps the robot start")


def test_overlapping_starts_at_different_spawn_times_are_allowed(tmp_path: Path) -> None:
    text = MINIMAL.replace("start = [-5.0, 5.0]\n", "start = [-5.0, -5.0]\nspawn_time = 2.0\n")
    assert len(load_scenario(write(tmp_path, text)).pedestrians) == 2


def test_bad_values_and_references_are_errors_naming_the_key(tmp_path: Path) -> None:
    expect_error(tmp_path, MINIMAL + '\n[crowd]\nrobot_visibility = 1.5\n', "crowd.robot_visibility",
                 "must be in [0, 1]")
    expect_error(tmp_path, MINIMAL.replace('from = "west"', 'from = "nowhere"'), "flows[0].from",
                 "unknown arm 'nowhere'")
    expect_error(tmp_path, MINIMAL.replace('to = "east"', 'to = "west"'), "flows[0].to", "must differ")
    expect_error(tmp_path, MINIMAL + '\n[expected]\ncollisions = [3.0, 1.0]\n', "expected.collisions",
                 "lo <= hi")
    expect_error(tmp_path, MINIMAL.replace("half_width = 1.0", "half_width = -1.0", 1), "world.arms[0].half_width",
                 "must be >= 0")


def test_invalid_toml_and_missing_files_name_the_file(tmp_path: Path) -> None:
    path = write(tmp_path, "dt = = 3\n")
    with pytest.raises(ScenarioError, match=f"^{path}: invalid TOML"):
        load_scenario(path)
    with pytest.raises(ScenarioError, match="cannot read"):
        load_scenario(tmp_path / "absent.toml")


def test_minimal_file_gets_defaults_and_its_stem_as_name(tmp_path: Path) -> None:
    s = load_scenario(write(tmp_path, MINIMAL.replace('name = "tiny"\n', ""), "plaza.toml"))
    assert s.name == "plaza"
    assert s.crowd.model == "social_force" and s.crowd.robot_visibility == 1.0
    assert s.robot.goal_tolerance == 0.3 and s.physics.substeps == 10
    assert s.num_ticks == 100


def _flow_scenario(rate: float, duration: float, warmup: float = 0.0) -> Scenario:
    s = load_scenario(SCENARIOS / "crossing_low.toml")
    flow = dataclasses.replace(s.flows[0], rate=rate, warmup=warmup)
    return dataclasses.replace(s, flows=(flow,), duration=duration)


def test_flow_arrivals_follow_the_rate_and_the_clipped_speed_distribution() -> None:
    s = _flow_scenario(rate=2.0, duration=500.0)
    peds = expand_pedestrians(s, np.random.default_rng(1))
    # Poisson count: mean 1000, std ~32
    assert abs(peds.count - 1000) < 4 * math.sqrt(1000)
    gaps = np.diff(peds.spawn_time)
    assert abs(gaps.mean() - 0.5) < 0.05 and abs(gaps.std() - 0.5) < 0.05  # exponential: mean = std = 1 / rate
    sp = s.flows[0].speed
    assert np.all((peds.preferred_speed >= sp.min) & (peds.preferred_speed <= sp.max))
    assert abs(np.median(peds.preferred_speed) - sp.mean) < 0.01


def test_flow_pedestrians_keep_their_lane_and_turns_go_via_the_lane_crossing() -> None:
    s = load_scenario(SCENARIOS / "intersection_dense.toml")
    straight = flow_route(s.world, s.flows[0], 0.5)  # north -> south at half lane offset
    assert straight.shape == (2, 2)
    assert straight[0, 0] == pytest.approx(straight[1, 0])  # stays at the same x
    turn = flow_route(s.world, FlowSpec(from_arm="west", to_arm="north", rate=1.0), 1.0)
    assert turn.shape == (3, 2)
    assert turn[1, 1] == pytest.approx(turn[0, 1]) and turn[1, 0] == pytest.approx(turn[2, 0])
    for w in s.world.walls:  # the corner waypoint is walkable
        assert not point_in_polygon(turn[1], np.asarray(w.points))


def test_warmup_places_pedestrians_along_their_route_at_time_zero() -> None:
    s = _flow_scenario(rate=1.0, duration=5.0, warmup=10.0)
    peds = expand_pedestrians(s, np.random.default_rng(3))
    early = peds.spawn_time == 0.0
    assert early.sum() >= 3
    start, goal = peds.start[early], peds.goal[early]
    mouth_x = s.world.arm(s.flows[0].from_arm).mouth[0]
    assert np.all(start[:, 0] > mouth_x)  # advanced into the plaza
    assert np.allclose(start[:, 1], goal[:, 1])  # on their straight lane
    assert np.all(start[:, 0] < goal[:, 0])


def test_replay_window_expands_recorded_tracks_in_m_per_s() -> None:
    s = load_scenario(SCENARIOS / "replay_speedway_dense.toml")
    assert s.replay is not None
    if not (resolve_data_dir() / s.replay.file).is_file():
        pytest.skip(f"Speedway data not found under {resolve_data_dir()} (set SOCNAV_DATA)")
    peds = expand_pedestrians(s, np.random.default_rng(0))
    assert np.all(peds.source == SOURCE_REPLAY) and peds.track is not None and peds.track_valid is not None
    x0, x1, y0, y1 = s.world.bounds
    pts = peds.track[peds.track_valid]
    assert np.all((pts[:, 0] >= x0) & (pts[:, 0] <= x1) & (pts[:, 1] >= y0) & (pts[:, 1] <= y1))
    # km/h converted: speeds of walking-to-scooter pedestrians, not 3.6x that
    assert 0.5 < np.median(peds.preferred_speed) < 3.5
    # recorded step length matches the recorded speed (speed = displacement per frame x 10 Hz)
    k = int(np.argmax(peds.track_valid.sum(axis=1)))
    f = np.flatnonzero(peds.track_valid[k])
    step = np.median(np.linalg.norm(np.diff(peds.track[k, f], axis=0), axis=1)) / peds.track_dt
    assert step == pytest.approx(peds.preferred_speed[k], rel=0.3)
    assert peds.spawn_time[0] == 0.0 and peds.dropped_tracks > 0


def _readme_example() -> str:
    text = (SCENARIOS / "README.md").read_text()
    return text.split("```toml\n", 1)[1].split("```", 1)[0]


def test_the_readme_example_loads_and_uses_every_key_of_the_schema(tmp_path: Path) -> None:
    import tomllib
    import typing

    s = load_scenario(write(tmp_path, _readme_example(), "example.toml"))
    assert s.name == "example_plaza" and s.replay is not None and s.expected["min_clearance_m"] == (0.0, math.inf)

    def check(cls: type, table: dict, path: str) -> None:  # every dataclass field appears in the example
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            key = f.metadata.get("toml", f.name)
            if key is None:
                continue
            assert key in table, f"README example lacks {path}{key}"
            tp = hints[f.name]
            inner = [a for a in typing.get_args(tp) if a is not type(None)]
            sub = tp if dataclasses.is_dataclass(tp) else (inner[0] if len(inner) == 1 else None)
            if sub is not None and dataclasses.is_dataclass(sub):
                check(sub, table[key], f"{path}{key}.")
            elif typing.get_origin(tp) is tuple and typing.get_args(tp) and dataclasses.is_dataclass(
                    typing.get_args(tp)[0]):
                merged = {k: v for item in table[key] for k, v in item.items()}  # keys used by any entry
                check(typing.get_args(tp)[0], merged, f"{path}{key}[].")

    check(Scenario, tomllib.loads(_readme_example()), "")
