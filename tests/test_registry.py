"""socnav.registry: one registry type for planners, crowd models and forecasters, with module:Class plug-ins."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from short_scenarios import write_short_scenarios

from socnav.cli import main
from socnav.crowds import CROWDS, crowd_error, make_crowd
from socnav.planners import PLANNERS
from socnav.registry import Registry, is_plugin
from socnav.rollout import run_episode
from socnav.scenario import load_scenario


class _Thing:
    def ping(self) -> str:
        return "pong"


def test_a_registry_rejects_duplicates_and_plugin_syntax_in_names_and_lists_names_sorted() -> None:
    reg: Registry[_Thing] = Registry("thing")
    reg.register("b", _Thing)
    reg.register("a", _Thing)
    assert reg.names() == ["a", "b"] and "a" in reg and "c" not in reg
    with pytest.raises(ValueError, match="thing 'a' is already registered"):
        reg.register("a", _Thing)
    with pytest.raises(ValueError, match="without ':'"):
        reg.register("x:y", _Thing)
    assert reg.make("a").ping() == "pong"
    with pytest.raises(ValueError, match=r"unknown thing 'c' \(registered: a, b; or a plug-in"):
        reg.make("c")


def test_plugins_are_loaded_by_module_path_and_every_failure_names_the_plugin() -> None:
    assert is_plugin("crowd_plugins:Still") and not is_plugin("straight_line")
    assert type(make_crowd("crowd_plugins:Still")).__name__ == "Still"
    assert crowd_error("crowd_plugins:Still") == "" and crowd_error("straight_line") == ""
    assert "module 'crowd_plugins' has no attribute 'Nope'" in crowd_error("crowd_plugins:Nope")
    assert "cannot import module 'no_such_module'" in crowd_error("no_such_module:X")
    assert "does not implement the CrowdModel protocol" in crowd_error("crowd_plugins:NotACrowd")
    assert "calling it with no arguments failed" in crowd_error("crowd_plugins:NeedsArgs")
    assert "unknown crowd model 'crowdz'" in crowd_error("crowdz")
    assert {"goal_seek", "mpc", "social_force"} <= set(PLANNERS.names())
    assert set(CROWDS.names()) == {"mairl", "orca", "replay", "social_force", "straight_line"}


def test_a_plugin_crowd_drives_the_pedestrians_of_an_episode_and_of_a_batch(tmp_path: Path) -> None:
    d = write_short_scenarios(tmp_path / "s", duration=2.0)
    scenario = load_scenario(d / "crossing_short.toml")
    ep = run_episode(scenario, PLANNERS.make("goal_seek"), make_crowd("crowd_plugins:Still"), 0)
    # Flow pedestrians enter moving; the plug-in commands zero velocity, so each one only slows down, to a stand.
    speed = np.linalg.norm(ep.ped_states[:, :, 2:4], axis=-1)  # (T+1, N)
    both = ep.ped_active[1:] & ep.ped_active[:-1]  # (T, N): present at consecutive instants
    assert both.any()
    assert np.all(speed[1:][both] <= speed[:-1][both] + 1e-9)
    assert np.any(speed[1:][both] < 1e-9)
    out = tmp_path / "out"
    assert main(["run", str(d / "crossing_short.toml"), "--crowd", "crowd_plugins:Still", "--seeds", "0",
                 "--no-counterfactual", "--no-progress", "--out", str(out)]) == 0
    assert "crowd_plugins:Still" in (out / "episodes.csv").read_text()


def test_a_bad_plugin_crowd_on_the_command_line_is_an_error_naming_the_argument(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    d = write_short_scenarios(tmp_path / "s", duration=2.0)
    with pytest.raises(SystemExit) as info:
        main(["run", str(d / "crossing_short.toml"), "--crowd", "crowd_plugins:Nope", "--out", str(tmp_path / "o")])
    assert info.value.code == 2
    assert "argument --crowd: plug-in crowd model 'crowd_plugins:Nope'" in capsys.readouterr().err


@pytest.fixture
def metric_registry():
    """The metric registry as it was before the test (plug-in metrics registered by a test do not leak)."""
    from socnav.metrics import registry

    saved = dict(registry._REGISTRY)
    yield
    registry._REGISTRY.clear()
    registry._REGISTRY.update(saved)


def test_a_plugin_metric_becomes_a_column_of_every_row_serial_and_in_the_pool(tmp_path: Path,
                                                                              metric_registry: None) -> None:
    scen = Path(__file__).resolve().parents[1] / "scenarios" / "regression" / "probe_empty.toml"
    rows = {}
    for jobs in ("1", "2"):
        out = tmp_path / f"out{jobs}"
        assert main(["run", str(scen), "--planner", "goal_seek", "--seeds", "0,1", "--no-counterfactual",
                     "--no-progress", "--jobs", jobs, "--metrics", "metric_plugins:both", "--out", str(out)]) == 0
        header, *body = (out / "episodes.csv").read_text().splitlines()
        cols = header.split(",")
        rows[jobs] = [dict(zip(cols, line.split(","), strict=True)) for line in body]
    for r in rows["1"] + rows["2"]:
        assert float(r["lateral_offset_max_m"]) == 0.0  # goal_seek drives the straight line in an empty plaza
        assert int(r["ticks_plugin"]) == round(float(r["duration_s"]) / 0.1)
    assert [r["ticks_plugin"] for r in rows["1"]] == [r["ticks_plugin"] for r in rows["2"]]
    units = (tmp_path / "out1" / "episodes.units.json").read_text()
    assert "largest distance from the start-goal line" in units


def test_a_bad_plugin_metric_is_an_error_naming_the_argument(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                             metric_registry: None) -> None:
    scen = Path(__file__).resolve().parents[1] / "scenarios" / "regression" / "probe_empty.toml"
    for spec, words in (("metric_plugins:not_a_metric", "expected a socnav.metrics.MetricSpec"),
                        ("metric_plugins:nope", "has no attribute 'nope'")):
        with pytest.raises(SystemExit) as info:
            main(["run", str(scen), "--metrics", spec, "--out", str(tmp_path / "o")])
        assert info.value.code == 2
        err = capsys.readouterr().err
        assert f"argument --metrics: plug-in metric '{spec}'" in err and words in err


def test_a_retired_crowd_name_says_what_it_became():
    # `cv` now names only the constant-velocity predictor; the straight-walking crowd is `straight_line`.
    from socnav.crowds import make_crowd

    with pytest.raises(ValueError, match="crowd model 'cv' no longer exists: .*'straight_line'"):
        make_crowd("cv")
    assert "straight_line" in crowd_error("cv")
