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
    assert is_plugin("crowd_plugins:Still") and not is_plugin("cv")
    assert type(make_crowd("crowd_plugins:Still")).__name__ == "Still"
    assert crowd_error("crowd_plugins:Still") == "" and crowd_error("cv") == ""
    assert "module 'crowd_plugins' has no attribute 'Nope'" in crowd_error("crowd_plugins:Nope")
    assert "cannot import module 'no_such_module'" in crowd_error("no_such_module:X")
    assert "does not implement the CrowdModel protocol" in crowd_error("crowd_plugins:NotACrowd")
    assert "calling it with no arguments failed" in crowd_error("crowd_plugins:NeedsArgs")
    assert "unknown crowd model 'crowdz'" in crowd_error("crowdz")
    assert {"goal_seek", "mpc", "social_force"} <= set(PLANNERS.names())
    assert set(CROWDS.names()) == {"cv", "mairl", "replay", "social_force"}


def test_a_plugin_crowd_drives_the_pedestrians_of_an_episode_and_of_a_batch(tmp_path: Path) -> None:
    d = write_short_scenarios(tmp_path / "s", duration=2.0)
    scenario = load_scenario(d / "crossing_short.toml")
    ep = run_episode(scenario, PLANNERS.make("goal_seek"), make_crowd("crowd_plugins:Still"), 0)
    present = ep.ped_active[1:]  # (T, N): after the first tick
    assert present.any()
    assert np.allclose(ep.ped_states[1:, :, 2:][present], 0.0)  # they stand where they spawned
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
