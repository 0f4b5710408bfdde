"""Benchmark: one intersection episode through the Gymnasium environment against the same episode through
socnav's loop directly (what `socnav run` executes), pair by pair.

    .venv/bin/python bench/bench_gym.py [--scenario intersection_wes] [--crowd mairl] [--duration 60]
                                        [--repeats 3] [--out results/bench/gym.md]

Both sides drive the robot with the cheapest possible planner, so the environment's own overhead weighs the most:
by default it stands still (socnav.rollout.Parked; zero actions), so the episode lasts the whole duration among
the crowd; `--policy goal_seek` uses goal_seek's rule instead (the episode ends at the goal). The direct side is
socnav.rollout.run_episode with that planner, the environment side reset(seed) then step() with the same rule on
the Dict observation until the episode ends (collisions do not end it, as in socnav run). The two episodes are
checked to be equal (robot and pedestrian states), then timed alternately `repeats` times; reported: each side's
median wall time and the ratio of the medians. Target (issue 17): environment / direct <= 1.2.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # one BLAS thread, set before numpy is imported

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from socnav.crowds import make_crowd  # noqa: E402
from socnav.gym import SocnavEnv, goal_seek_policy, resolve_scenario  # noqa: E402
from socnav.planners import make_planner  # noqa: E402
from socnav.rollout import Parked, run_episode  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--scenario", default="intersection_wes")
    parser.add_argument("--crowd", default="mairl")
    parser.add_argument("--duration", type=float, default=60.0)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--policy", choices=("goal_seek", "still"), default="still",
                        help="goal_seek's rule (the episode ends at the goal), or a robot that stands still, so the "
                        "episode lasts the whole duration (default)")
    parser.add_argument("--out", default=None, help="also write the table to this Markdown file")
    args = parser.parse_args(argv)
    scenario = dataclasses.replace(resolve_scenario(args.scenario), duration=args.duration)
    env = SocnavEnv(scenario, crowd=args.crowd, terminate_on_collision=False)

    def direct() -> object:
        planner = make_planner("goal_seek") if args.policy == "goal_seek" else Parked()
        return run_episode(scenario, planner, make_crowd(args.crowd), args.seed)

    seek = goal_seek_policy(scenario.robot, scenario.dt)

    def act(obs: dict) -> np.ndarray:
        return np.zeros(2) if args.policy == "still" else seek(obs)

    def through_env() -> object:
        obs, _ = env.reset(seed=args.seed)
        while True:
            obs, _, terminated, truncated, info = env.step(act(obs))
            if terminated or truncated:
                return info.get("episode")

    a, b = direct(), through_env()  # warm-up, and the check that both sides run the same episode
    same = b is not None and all(np.array_equal(getattr(a, f), getattr(b, f))
                                 for f in ("robot_states", "ped_states", "ped_active"))
    times: dict[str, list[float]] = {"direct": [], "env": []}
    for _ in range(args.repeats):
        for name, fn in (("direct", direct), ("env", through_env)):
            t0 = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - t0)
    env.close()
    med = {k: statistics.median(v) for k, v in times.items()}
    ratio = med["env"] / med["direct"]
    sim = float(a.time[-1])
    command = "python bench/bench_gym.py " + " ".join(argv if argv is not None else sys.argv[1:])
    lines = [f"# Gymnasium environment vs socnav's loop: {args.scenario}, crowd {args.crowd}, {sim:.1f} s simulated",
             "", f"Command: `{command.strip()}` ({platform.python_version()}, {platform.machine()})", "",
             f"Same episode on both sides: {'yes' if same else 'NO'}", "",
             "| side | median wall time [s] | runs [s] |", "|---|---|---|",
             *(f"| {k} | {med[k]:.3f} | {', '.join(f'{x:.3f}' for x in v)} |" for k, v in times.items()), "",
             f"Ratio env / direct (medians): **{ratio:.3f}** (target <= 1.2)", ""]
    text = "\n".join(lines)
    print(text)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(text)
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
