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
    return parser


def _add_demo(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="solve a 3-pedestrian crossing game; write a figure and a summary")
    p.add_argument("--out", default="results/demo", help="output directory (default: results/demo)")
    p.add_argument("--seed", type=int, default=0, help="seed of the sampled rollouts")
    p.set_defaults(func=_cmd_demo)


def _cmd_demo(args: argparse.Namespace) -> int:
    from socnav.demo import run_demo

    return run_demo(args.out, seed=args.seed)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
