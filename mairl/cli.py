"""Command line of the mairl package: ``mairl SUBCOMMAND ...``."""

from __future__ import annotations

import argparse
import sys

from mairl import __version__


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="mairl",
        description="Learn and predict pedestrians with multi-agent maximum-entropy inverse RL.",
    )
    parser.add_argument("--version", action="version", version=f"mairl {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    _add_solve(sub)
    return parser


def _add_solve(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("solve", help="solve a built-in max-ent game and print a summary")
    p.add_argument("--scene", choices=["crossing", "head_on"], default="crossing")
    p.add_argument("--horizon", type=int, default=40, help="number of steps T")
    p.add_argument("--dt", type=float, default=0.2, help="time step [s]")
    p.set_defaults(func=_cmd_solve)


def _cmd_solve(args: argparse.Namespace) -> int:
    from mairl.scenes import build_scene
    from mairl.solver import solve_game

    game, x0, theta = build_scene(args.scene, horizon=args.horizon, dt=args.dt)
    sol = solve_game(game, x0, theta)
    print(sol.summary())
    return 0 if sol.converged else 1


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
