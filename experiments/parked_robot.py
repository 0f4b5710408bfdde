"""Pedestrian-initiated contacts with a robot parked in the middle of its route (issue 14's target: zero with the
MAIRL crowd).

    python experiments/parked_robot.py --seeds 0:20 --crowds mairl,social_force --out results/crowd/parked_robot.md

Each scenario's robot starts at the midpoint of its start-goal segment and stands still there
(``socnav.rollout.Parked``, the counterfactual run's planner) for the scenario's duration. A contact event is a
rising edge of the robot-pedestrian collision mask (socnav.metrics.safety.find_collision_events); with the robot
at rest every event is pedestrian-initiated (the pedestrian moved into the robot faster than the robot moved into
it); the table counts those (robot_at_fault False).

--diagnose prints, for each pedestrian-initiated event with the MAIRL crowd, the ticks before it: the pedestrian's
surface gap to the robot, its speed toward the robot now (v.n), in the game's desired velocity (game.n), after the
contact reflex (reflex.n), as applied by the physics (cmd.n) and as realized after the tick (next.n), the reflex's
cap toward the robot, and the pedestrians within 0.15 m and the contacts of the tick.
"""

from __future__ import annotations

import argparse
import dataclasses
import shlex
import sys
import time
from pathlib import Path

import numpy as np

from socnav.crowds import MairlCrowd, make_crowd
from socnav.crowds.mairl import CONTACT_MARGIN, approach_cap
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


class _Recorded(MairlCrowd):
    """The MAIRL crowd, recording each tick's desired velocities before and after the contact reflex."""

    def reset(self, *args, **kwargs) -> None:
        super().reset(*args, **kwargs)
        self.log: list[tuple[np.ndarray, np.ndarray]] = []

    def _contact_reflex(self, want, world, robot):
        out = super()._contact_reflex(want, world, robot)
        self.log.append((want.copy(), out.copy()))
        return out


def diagnose(name: str, seed: int, ticks_before: int = 8) -> list[str]:
    """The ticks before each pedestrian-initiated event of one MAIRL episode (see the module docstring)."""
    s = parked(name)
    crowd = _Recorded()
    ep = run_episode(s, Parked(), crowd, seed)
    ev = find_collision_events(ep)
    lines = []
    for k, i in zip(ev.tick[~ev.robot_at_fault], ev.pedestrian[~ev.robot_at_fault], strict=True):
        lines.append(f"{name} seed {seed}: contact in tick {k}, pedestrian {i}")
        for t in range(max(0, k - ticks_before), min(k + 2, ep.ped_commands.shape[0])):
            p, v = ep.ped_states[t, i, :2], ep.ped_states[t, i, 2:]
            d = ep.robot_states[t, :2] - p
            n = d / np.linalg.norm(d)  # pedestrian -> robot
            gap = float(np.linalg.norm(d) - ep.robot_radius - ep.ped_radius[i])
            game, reflex = crowd.log[t][0][i], crowd.log[t][1][i]
            cap = float(approach_cap(np.array(max(gap - CONTACT_MARGIN, 0.0)), s.crowd.max_accel, s.dt))
            others = np.linalg.norm(ep.ped_states[t, :, :2] - p, axis=1) - ep.ped_radius - ep.ped_radius[i]
            near = [(int(j), round(float(others[j]), 3)) for j in np.flatnonzero(ep.ped_active[t] & (others < 0.15))
                    if j != i]
            c = ep.contacts
            m = (c.tick == t) & ((c.a == i) | (c.b == i))
            touch = list(zip(c.a[m].tolist(), c.b[m].tolist(), strict=True))
            cmd, nxt = ep.ped_commands[t, i] @ n, ep.ped_states[t + 1, i, 2:] @ n
            lines.append(f"  tick {t} gap {gap:.3f} v.n {v @ n:+.2f} game.n {game @ n:+.2f} reflex.n {reflex @ n:+.2f} "
                         f"cap {cap:.2f} cmd.n {cmd:+.2f} next.n {nxt:+.2f} |v| {np.linalg.norm(v):.2f} near {near} "
                         f"contacts {touch}")
    return lines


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
    p.add_argument("--diagnose", action="store_true", help="print the ticks before each MAIRL event instead")
    args = p.parse_args(argv)
    seeds, crowds = _seeds(args.seeds), args.crowds.split(",")
    if args.diagnose:
        for name in args.scenarios.split(","):
            for seed in seeds:
                for line in diagnose(name, seed):
                    print(line, flush=True)
        return 0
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
