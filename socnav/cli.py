"""Command line of the socnav package: ``socnav SUBCOMMAND ...``."""

from __future__ import annotations

import argparse
import sys

from socnav import __version__


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="socnav",
        description="Simulation-in-the-loop social navigation evaluator.",
    )
    parser.add_argument("--version", action="version", version=f"socnav {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    _add_demo(sub)
    _add_run(sub)
    _add_show(sub)
    return parser


def _add_demo(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="solve a 3-pedestrian crossing game; write a figure and a summary")
    p.add_argument("--out", default="results/demo", help="output directory (default: results/demo)")
    p.add_argument("--seed", type=int, default=0, help="seed of the sampled rollouts")
    p.set_defaults(func=_cmd_demo)


def _cmd_demo(args: argparse.Namespace) -> int:
    from socnav.demo import run_demo

    return run_demo(args.out, seed=args.seed)


def _seeds(text: str) -> list[int]:
    """Parse --seeds: 'A:B' (A..B-1), 'N', or a comma list 'a,b,c'."""
    try:
        if ":" in text:
            lo, hi = (int(x) for x in text.split(":"))
            if hi <= lo:
                raise ValueError
            return list(range(lo, hi))
        return [int(x) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected A:B (B > A), N or a comma list of integers, got '{text}'") from None


def _figure_path(text: str) -> str:
    if not text.lower().endswith((".png", ".gif")):
        raise argparse.ArgumentTypeError(f"expected a .png or .gif file, got '{text}'")
    return text


def _add_run(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="run episodes of scenarios; write DIR/episodes/*.npz and DIR/episodes.csv")
    p.add_argument("scenarios", nargs="+", metavar="SCENARIO", help="scenario TOML files or directories of them")
    p.add_argument("--planner", default="goal_seek", help="robot planner (default: goal_seek)")
    p.add_argument("--crowd", default=None, help="crowd model (default: the scenario's crowd.model)")
    p.add_argument("--seeds", type=_seeds, default=None, help="A:B, N or a,b,c (default: the scenario's seeds)")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--data-dir", default=None, help="real-data directory (default: $SOCNAV_DATA or ../shared/data)")
    p.set_defaults(func=_cmd_run, parser=p)


def _cmd_run(args: argparse.Namespace) -> int:
    import csv
    from pathlib import Path

    from tqdm import tqdm

    from socnav.crowd import crowd_names, make_crowd
    from socnav.episode import save_episode
    from socnav.metrics import compute_min_clearance, count_robot_collisions
    from socnav.planners import make_planner, planner_names
    from socnav.rollout import run_episode
    from socnav.scenario import ScenarioError, load_scenario

    parser = args.parser
    if args.planner not in planner_names():
        parser.error(f"argument --planner: unknown planner '{args.planner}' (registered: {', '.join(planner_names())})")
    if args.crowd is not None and args.crowd not in crowd_names():
        parser.error(f"argument --crowd: unknown crowd model '{args.crowd}' (registered: {', '.join(crowd_names())})")
    files: list[Path] = []
    for item in args.scenarios:
        path = Path(item)
        if path.is_dir():
            files.extend(sorted(path.glob("*.toml")))
        elif path.is_file():
            files.append(path)
        else:
            parser.error(f"argument SCENARIO: no such file or directory: '{item}'")
    if not files:
        parser.error("argument SCENARIO: no scenario files found")
    try:
        scenarios = [load_scenario(f) for f in files]
    except ScenarioError as e:
        parser.error(str(e))
    for s in scenarios:
        if args.crowd is None and s.crowd.model not in crowd_names():
            parser.error(f"{s.source}: crowd.model: unknown crowd model '{s.crowd.model}' "
                         f"(registered: {', '.join(crowd_names())})")
    jobs = [(s, seed) for s in scenarios for seed in (args.seeds if args.seeds is not None else s.seeds)]
    out = Path(args.out)
    (out / "episodes").mkdir(parents=True, exist_ok=True)
    columns = ["scenario", "seed", "planner", "crowd", "outcome", "duration_s", "min_clearance_m", "collisions",
               "spawn_delayed", "num_pedestrians", "episode"]
    rows = []
    bar = tqdm(jobs, desc="episodes", unit="ep")
    for scenario, seed in bar:
        crowd = args.crowd or scenario.crowd.model
        bar.set_postfix_str(f"{scenario.name} seed {seed}")
        ep = run_episode(scenario, make_planner(args.planner), make_crowd(crowd), seed, data_dir=args.data_dir,
                         planner_name=args.planner, crowd_name=crowd)
        stem = f"{scenario.name}__{args.planner}__{crowd}__seed{seed:04d}"
        save_episode(ep, out / "episodes" / stem)
        rows.append({"scenario": scenario.name, "seed": seed, "planner": args.planner, "crowd": crowd,
                     "outcome": ep.outcome.value, "duration_s": f"{ep.duration_s:.3f}",
                     "min_clearance_m": f"{compute_min_clearance(ep):.4f}", "collisions": count_robot_collisions(ep),
                     "spawn_delayed": ep.spawn_delayed, "num_pedestrians": ep.num_pedestrians,
                     "episode": f"episodes/{stem}.npz"})
    with (out / "episodes.csv").open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=columns)
        writer.writeheader()
        writer.writerows(rows)
    return 0


def _add_show(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("show", help="draw an episode top-down as a PNG or an animated GIF")
    p.add_argument("episode", metavar="EPISODE", help="episode file (.npz or .json, or the path without suffix)")
    p.add_argument("--out", required=True, type=_figure_path, help="FILE.png or FILE.gif")
    p.add_argument("--tick", type=int, default=None, help="PNG: draw agents at this tick (default: the last)")
    p.add_argument("--every", type=int, default=2, help="GIF: one frame every this many ticks (default: 2)")
    p.set_defaults(func=_cmd_show, parser=p)


def _cmd_show(args: argparse.Namespace) -> int:
    from socnav.episode import episode_paths, load_episode
    from socnav.report import save_episode_figure

    npz, js = episode_paths(args.episode)
    if not (npz.is_file() and js.is_file()):
        args.parser.error(f"argument EPISODE: no episode at '{args.episode}' (need {npz.name} and {js.name})")
    ep = load_episode(npz)
    if args.tick is not None and not 0 <= args.tick <= ep.num_ticks:
        args.parser.error(f"argument --tick: expected 0..{ep.num_ticks}, got {args.tick}")
    if args.every < 1:
        args.parser.error(f"argument --every: expected >= 1, got {args.every}")
    save_episode_figure(ep, args.out, tick=args.tick, every=args.every)
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
