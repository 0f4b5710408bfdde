"""Pedestrian-initiated contacts with a robot parked in the middle of its route (issue 14's target: zero with the
MAIRL crowd).

    python experiments/parked_robot.py --seeds 0:20 --crowds mairl,social_force --out results/crowd/parked_robot.md

Each scenario's robot starts at the midpoint of its start-goal segment and stands still there
(``socnav.rollout.Parked``, the counterfactual run's planner) for the scenario's duration. A contact event is a
rising edge of the robot-pedestrian collision mask (socnav.metrics.safety.find_collision_events); with the robot
at rest every event is pedestrian-initiated (the pedestrian moved into the robot faster than the robot moved into
it); the table counts those (robot_at_fault False).
"""

from __future__ import annotations

import argparse
import dataclasses
import shlex
import sys
import time
from pathlib import Path

import numpy as np

from socnav.crowds import make_crowd
from socnav.metrics.safety import find_collision_events
from socnav.rollout import Parked, run_episode
from socnav.scenario import load_scenario

REPO = Path(__file__).resolve().parents[1]
SCENARIOS = ("crossing_low", "crossing_medium", "crossing_high", "intersection_wes", "intersection_wen",
             "intersection_sne", "intersection_snw", "intersection_dense")


def parked(name: str):
    s = load_scenario(REPO / "scenarios" / f"{name}.toml")
    mid = tuple(0.5 * (np.asarray(s.robot.start) + np.asarray(s.robot.goal)))
    return dataclasses.replace(s, robot=dataclasses.replace(s.robot, start=(float(mid[0]), float(mid[1]))))


def _seeds(text: str) -> list[int]:
    if ":" in text:
        a, b = text.split(":")
        return list(range(int(a), int(b)))
    return [int(x) for x in text.split(",")]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="experiments/parked_robot.py", description=__doc__.splitlines()[0])
    p.add_argument("--seeds", default="0:20")
    p.add_argument("--crowds", default="mairl,social_force")
    p.add_argument("--scenarios", default=",".join(SCENARIOS))
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args(argv)
    seeds, crowds = _seeds(args.seeds), args.crowds.split(",")
    header = "| scenario | crowd | episodes | ped-initiated contacts | episodes with any | robot-initiated | s |"
    lines = [header, "|---" * 7 + "|"]
    print(header, flush=True)
    for name in args.scenarios.split(","):
        s = parked(name)
        for crowd in crowds:
            t0 = time.perf_counter()
            ped, robot, hit = 0, 0, 0
            for seed in seeds:
                ep = run_episode(s, Parked(), make_crowd(crowd), seed)
                ev = find_collision_events(ep)
                n_ped = int(np.count_nonzero(~ev.robot_at_fault))
                ped += n_ped
                robot += int(np.count_nonzero(ev.robot_at_fault))
                hit += int(n_ped > 0)
            line = f"| {name} | {crowd} | {len(seeds)} | {ped} | {hit} | {robot} | {time.perf_counter() - t0:.0f} |"
            print(line, flush=True)
            lines.append(line)
    if args.out:
        command = "python experiments/parked_robot.py " + shlex.join(sys.argv[1:] if argv is None else argv)
        text = ["# A parked robot among the crowd", "", f"`{command}`", "", __doc__.split("\n\n")[2].strip(), "",
                *lines, ""]
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text("\n".join(text))
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
