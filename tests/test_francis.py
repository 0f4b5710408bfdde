"""The Francis et al. scenario set (scenarios/francis/): every scenario loads, says what it is and what a good robot
does, and the whole folder runs; a standing pedestrian (`stay_until`) stays put and then leaves."""

from __future__ import annotations

import csv
import dataclasses
from pathlib import Path

import numpy as np

from socnav.cli import main
from socnav.crowds import make_crowd
from socnav.planners import make_planner
from socnav.rollout import run_episode
from socnav.scenario import CrowdSpec, PedestrianSpec, RobotSpec, Scenario, load_scenario

FRANCIS = Path(__file__).resolve().parents[1] / "scenarios" / "francis"
KINDS = ("frontal approach", "pedestrian obstruction", "overtaking", "blind corner", "narrow doorway",
         "intersection (wait / proceed)", "join a group", "leave a group", "crowd crossing", "parallel traffic")


def test_every_francis_scenario_loads_and_states_its_kind_and_expected_behaviour() -> None:
    files = sorted(FRANCIS.glob("*.toml"))
    assert len(files) == len(KINDS)
    kinds = []
    for f in files:
        s = load_scenario(f)
        head = f.read_text().splitlines()[:4]
        assert s.name.startswith("francis_") and s.description, f
        assert head[0].startswith("# Francis et al.") and any(line.startswith("# Expected behaviour: ")
                                                               for line in head), f
        kinds.append(head[0].rsplit(": ", 1)[1].rstrip("."))
    assert sorted(kinds) == sorted(KINDS)


def test_a_pedestrian_whose_goal_is_its_start_stands_there_until_stay_until_and_then_leaves() -> None:
    ped = PedestrianSpec(start=(0.0, 3.0), goal=(0.0, 3.0), stay_until=2.0)
    s = Scenario(robot=RobotSpec(start=(-5.0, -5.0), goal=(-5.0, -3.0)), duration=4.0, pedestrians=(ped,),
                 crowd=CrowdSpec(model="straight_line"))
    ep = run_episode(s, make_planner("goal_seek"), make_crowd("straight_line"), 0)
    t = ep.time  # (T,)
    present = ep.ped_active[:, 0]
    assert present[t < 2.0 - 1e-9].all() and not present[t > 2.0 + 0.1 + 1e-9].any()
    assert np.allclose(ep.ped_states[present, 0, :2], [0.0, 3.0], atol=1e-9)
    gone = run_episode(dataclasses.replace(s, pedestrians=(dataclasses.replace(ped, stay_until=0.0),)),
                       make_planner("goal_seek"), make_crowd("straight_line"), 0)
    assert gone.ped_active[:, 0].sum() <= 1  # leaves at its first tick


def test_the_francis_folder_runs_as_one_batch(tmp_path: Path) -> None:
    out = tmp_path / "francis"
    assert main(["run", str(FRANCIS), "--planner", "goal_seek", "--seeds", "0", "--no-counterfactual",
                 "--no-progress", "--out", str(out)]) == 0
    with (out / "episodes.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == len(KINDS) and not any(r["failure"] for r in rows)
    assert {r["outcome"] for r in rows} <= {"success", "collision", "timeout"}
