"""Command line of the mairl package: ``mairl SUBCOMMAND ...``."""

from __future__ import annotations

import argparse
import os
import shlex
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from mairl import __version__
from mairl.arguments import check_out_dir, check_out_file, int_at_least, positive_float

# ---- argument types: a bad value is a usage error (exit 2) naming the argument --------------------------------


_positive_int = int_at_least(1)
_seed = int_at_least(0)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="mairl",
        description="Learn and predict pedestrians with multi-agent maximum-entropy inverse RL.",
    )
    parser.add_argument("--version", action="version", version=f"mairl {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    _add_solve(sub)
    _add_evaluate(sub)
    _add_fit(sub)
    _add_data(sub)
    return parser


def _add_solve(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("solve", help="solve a built-in max-ent game and print a summary")
    p.add_argument("--scene", choices=["crossing", "head_on"], default="crossing")
    p.add_argument("--horizon", type=_positive_int, default=40, help="number of steps T")
    p.add_argument("--dt", type=positive_float, default=0.2, help="time step [s]")
    p.set_defaults(func=_cmd_solve)


def _cmd_solve(args: argparse.Namespace) -> int:
    from mairl.scenes import build_scene
    from mairl.solver import solve_game

    game, x0, theta = build_scene(args.scene, horizon=args.horizon, dt=args.dt)
    sol = solve_game(game, x0, theta)
    print(sol.summary())
    return 0 if sol.converged else 1


def _predictor_list(text: str) -> list[str]:
    """argparse type for ``--predictors cv,maxent``: registered names only (the error lists them)."""
    from mairl.predictors import predictor_names

    names = [n.strip() for n in text.split(",") if n.strip()]
    known = predictor_names()
    unknown = [n for n in names if n not in known]
    if not names or unknown:
        raise argparse.ArgumentTypeError(
            f"unknown predictor(s) {', '.join(unknown) or repr(text)}; registered predictors: {', '.join(known)}"
        )
    return list(dict.fromkeys(names))


def _add_evaluate(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "evaluate",
        help="benchmark predictors on real pedestrian data (ADE/FDE, minADE/FDE@K, NLL, coverage)",
        description=(
            "Fit each predictor on the training split of each scene and score it on the test split "
            "(observe 8 steps, predict 12). Writes OUT/metrics.json, OUT/table.md and figures."
        ),
    )
    p.add_argument("--dataset", choices=["ethucy", "speedway", "sgan"], required=True,
                   help="ethucy: leave-one-out scenes; speedway: the two BlueCity recordings; "
                        "sgan: any standard-format files given by --train/--test")
    p.add_argument("--data-dir", type=Path, default=None,
                   help="ethucy: the ethucy folder (or the data root holding it); speedway: the speedway folder. "
                        "Default: $SOCNAV_DATA/<dataset>")
    p.add_argument("--train", type=Path, nargs="+", default=None, metavar="PATH",
                   help="sgan: training files or directories (standard format)")
    p.add_argument("--test", type=Path, nargs="+", default=None, metavar="PATH",
                   help="sgan: test files or directories (standard format)")
    p.add_argument("--name", default=None, help="sgan: scene name (default: from the first --test path)")
    p.add_argument("--frame-step", type=_positive_int, default=10, help="sgan: frame ids per step (default 10)")
    p.add_argument("--dt", type=positive_float, default=0.4, help="sgan: seconds per step (default 0.4)")
    p.add_argument("--scenes", default=None, help="ethucy: comma-separated subset of eth,hotel,univ,zara1,zara2")
    p.add_argument("--speedway-training", choices=["own", "both"], default="own",
                   help="speedway: fit each recording's scene on its own recording's training windows (default) or "
                        "on both recordings' (one intersection in one LiDAR frame)")
    p.add_argument("--predictors", type=_predictor_list, default=["cv"],
                   help="comma-separated registered predictor names (default: cv)")
    p.add_argument("--out", type=Path, required=True, help="output directory")
    p.add_argument("--seed", type=_seed, default=0, help="evaluation seed (default 0)")
    p.add_argument("--k", type=_positive_int, default=20, help="samples per forecast for minADE/minFDE (default 20)")
    p.add_argument("--no-figures", action="store_true", help="skip the figures")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_evaluate, _parser=p)


def _evaluate_command(args: argparse.Namespace) -> str:
    """The canonical command line that reproduces this run (written into the reports)."""
    parts = ["mairl", "evaluate", "--dataset", args.dataset]
    if args.dataset == "sgan":
        parts += ["--train", *map(str, args.train), "--test", *map(str, args.test)]
        if args.name:
            parts += ["--name", args.name]
        if args.frame_step != 10 or args.dt != 0.4:
            parts += ["--frame-step", str(args.frame_step), "--dt", str(args.dt)]
    else:
        parts += ["--data-dir", str(args.data_dir)]
    if args.scenes:
        parts += ["--scenes", args.scenes]
    if args.dataset == "speedway" and args.speedway_training != "own":
        parts += ["--speedway-training", args.speedway_training]
    parts += ["--predictors", ",".join(args.predictors), "--out", str(args.out)]
    if args.seed != 0:
        parts += ["--seed", str(args.seed)]
    if args.k != 20:
        parts += ["--k", str(args.k)]
    return shlex.join(parts)


def _sgan_scene_name(path: Path) -> str:
    path = Path(path)
    name = path.stem if path.is_file() else path.name
    if name in ("test", "val", "train") and path.parent.name:
        name = path.parent.name
    return name or "custom"


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from mairl.evaluate_report import evaluate_with_progress, write_report

    parser: argparse.ArgumentParser = args._parser
    if args.k < 1:
        parser.error("--k must be >= 1")
    if args.dataset == "sgan":
        if not args.train or not args.test:
            parser.error("--dataset sgan needs --train PATH... and --test PATH...")
    else:
        if args.train or args.test:
            parser.error(f"--train/--test are for --dataset sgan; --dataset {args.dataset} uses --data-dir")
        if args.data_dir is None:
            root = os.environ.get("SOCNAV_DATA")
            if not root:
                parser.error(f"--dataset {args.dataset} needs --data-dir (or $SOCNAV_DATA)")
            args.data_dir = Path(root) / args.dataset
    if args.scenes and args.dataset != "ethucy":
        parser.error("--scenes is for --dataset ethucy")
    if args.dataset != "speedway" and args.speedway_training != "own":
        parser.error("--speedway-training is for --dataset speedway")
    check_out_dir(parser, args.out)
    splits = _load_splits(args, parser)
    for sp in splits:
        for part in ("train", "test"):
            if not len(getattr(sp, part)):
                parser.error(f"scene {sp.name}: no {part} windows in {_sources(getattr(sp, part))} "
                             f"(each needs {_WINDOW_NEED})")
    evaluation = evaluate_with_progress(
        args.predictors, splits, seed=args.seed, k=args.k, show=not args.no_progress
    )
    command = _evaluate_command(args)
    paths = write_report(evaluation, args.out, dataset=args.dataset, command=command, figures=not args.no_figures)
    results = evaluation.results()
    for pred in evaluation.predictors:
        for scene, row in results[pred].items():
            print(f"{pred:>8s} {scene:>8s}  ADE {row['ade']:.3f}  FDE {row['fde']:.3f}  "
                  f"windows {row['n_windows']}  agent-windows {row['n_agent_windows']}")
    print(f"wrote {', '.join(str(p) for p in paths.values())}")
    return 0


_WINDOW_NEED = "8 + 12 consecutive steps with at least 2 agents present at all of them"


def _sources(windows) -> str:
    """The files a window set was cut from (for messages)."""
    names = [s.source for s in windows.summaries]
    return ", ".join(names[:3]) + (f" and {len(names) - 3} more" if len(names) > 3 else "") if names else "(no files)"


def _load_splits(args: argparse.Namespace, parser: argparse.ArgumentParser):
    """The scene splits named by --dataset/--data-dir/--train/--test/--scenes; a data error is a usage error."""
    from mairl.data import DataError, ethucy_splits, speedway_splits, standard_split

    try:
        if args.dataset == "ethucy":
            from mairl.data import ETHUCY_SCENES

            scenes = tuple(s.strip() for s in args.scenes.split(",")) if args.scenes else ETHUCY_SCENES
            bad = [s for s in scenes if s not in ETHUCY_SCENES]
            if bad:
                parser.error(f"unknown scene(s) {', '.join(bad)}; choose from {', '.join(ETHUCY_SCENES)}")
            splits = ethucy_splits(args.data_dir, scenes)
        elif args.dataset == "speedway":
            # evaluate: --speedway-training (default own); fit: each scene of --scenes contributes its own windows
            splits = speedway_splits(args.data_dir, training=getattr(args, "speedway_training", "own"))
        else:
            name = args.name or _sgan_scene_name(args.test[0])
            splits = (standard_split(name, args.train, args.test, frame_step=args.frame_step, dt=args.dt),)
    except (DataError, OSError, ValueError) as exc:
        parser.error(str(exc))
    if args.command == "fit" and args.scenes:
        wanted = [s.strip() for s in args.scenes.split(",")]
        known = [sp.name for sp in splits]
        bad = [w for w in wanted if w not in known]
        if bad:
            parser.error(f"unknown scene(s) {', '.join(bad)}; choose from {', '.join(known)}")
        splits = tuple(sp for sp in splits if sp.name in wanted)
    return splits


def _add_fit(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "fit",
        help="learn pedestrian cost weights (mairl or maxent) on the training split of a dataset",
        description="Fit a game predictor on the TRAINING windows of the chosen scenes and write its weights "
        "(the population of per-agent weights, the covariance scales) with provenance to a JSON file.",
    )
    p.add_argument("--dataset", choices=["ethucy", "speedway", "sgan"], required=True)
    p.add_argument("--data-dir", type=Path, default=None, help="dataset directory (ethucy or speedway)")
    p.add_argument("--train", type=Path, nargs="+", default=None, metavar="PATH", help="sgan: training files")
    p.add_argument("--test", type=Path, nargs="+", default=None, metavar="PATH",
                   help="sgan: test files (only to build the split; never used for fitting)")
    p.add_argument("--name", default=None)
    p.add_argument("--frame-step", type=_positive_int, default=10)
    p.add_argument("--dt", type=positive_float, default=0.4)
    p.add_argument("--scenes", default=None, help="comma-separated scenes whose training windows are used "
                   "(ethucy: eth,hotel,univ,zara1,zara2; speedway: dense,small); default all")
    p.add_argument("--predictor", choices=["mairl", "maxent"], default="mairl")
    p.add_argument("--goals", choices=["heading", "endpoint"], default="heading",
                   help="training goals: inferred from the past as in prediction (heading), or each window's last "
                   "position (endpoint: the real destinations, for weights that drive simulated pedestrians)")
    p.add_argument("--settings", choices=["default", "shipped"], default="default",
                   help="predictor settings: the current defaults, or those the package's shipped weights were "
                   "fitted with (mairl.predictors.game.SHIPPED_CONFIG)")
    p.add_argument("--out", type=Path, required=True, help="weights JSON to write")
    p.set_defaults(func=_cmd_fit, _parser=p)


def _fit_command(args: argparse.Namespace) -> str:
    parts = ["mairl", "fit", "--dataset", args.dataset]
    if args.dataset == "sgan":
        parts += ["--train", *map(str, args.train), "--test", *map(str, args.test)]
    else:
        parts += ["--data-dir", str(args.data_dir)]
    if args.scenes:
        parts += ["--scenes", args.scenes]
    if args.settings != "default":
        parts += ["--settings", args.settings]
    return shlex.join(parts + ["--predictor", args.predictor, "--goals", args.goals, "--out", str(args.out)])


def _md5(path: Path) -> str:
    import hashlib

    return hashlib.md5(Path(path).read_bytes()).hexdigest()


def _cmd_fit(args: argparse.Namespace) -> int:
    import datetime
    import time

    from mairl.predictors import get_predictor

    parser: argparse.ArgumentParser = args._parser
    if args.dataset != "sgan" and args.data_dir is None:
        root = os.environ.get("SOCNAV_DATA")
        if not root:
            parser.error(f"--dataset {args.dataset} needs --data-dir (or $SOCNAV_DATA)")
        args.data_dir = Path(root) / args.dataset
    check_out_file(parser, args.out)
    splits = _load_splits(args, parser)
    train = [w for sp in splits for w in sp.train.windows]
    if not train:
        parser.error(f"no training windows in {', '.join(_sources(sp.train) for sp in splits)} "
                     f"(each needs {_WINDOW_NEED})")
    t0 = time.perf_counter()
    model = get_predictor(args.predictor)
    from mairl.predictors.game import SHIPPED_CONFIG

    base = SHIPPED_CONFIG if args.settings == "shipped" else model.config
    model = replace(model, config=replace(base, train_goals=args.goals)).fit(train)
    seconds = time.perf_counter() - t0
    sources = sorted({w.source for w in train})
    files = {}
    for src in sources:
        path = Path(src)
        files[src] = _md5(path) if path.is_file() else None
    from mairl.features import DEFAULT_FEATURES
    from mairl.population import WeightPopulation

    pop = model.population or WeightPopulation.fit(np.asarray(model.weights)[None], DEFAULT_FEATURES)
    provenance = {
        "predictor": args.predictor,
        "train_goals": args.goals,
        "command": _fit_command(args),
        "code_version": __version__,
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "data_files_md5": files,
        "scenes": [sp.name for sp in splits],
        "train_windows": len(train),
        "dt": float(train[0].dt),
        "horizon": int(train[0].n_pred),
        "cov_scale": np.asarray(model.cov_scale).tolist(),
        "track": {"smoothing": model.track.smoothing, "speed_gain": model.track.speed_gain},
        "shared_weights": np.asarray(model.weights).tolist(),
        "fit_seconds": round(seconds, 1),
        "config": repr(model.config),
    }
    pop = WeightPopulation(pop.features, pop.log_mean, pop.log_cov, pop.num_agents, provenance)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    pop.save(args.out)
    print(f"fitted {args.predictor} on {len(train)} training windows of {', '.join(provenance['scenes'])} "
          f"in {seconds:.1f} s; median weights {np.round(pop.median, 4).tolist()} ({', '.join(pop.features)})")
    print(f"wrote {args.out}")
    return 0


def _add_data(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("data", help="bring your own data: convert published recordings into the CSV the readers take")
    data_sub = p.add_subparsers(dest="data_command", metavar="DATA_COMMAND")
    data_sub.required = True
    q = data_sub.add_parser(
        "import-speedway", help="convert a Speedway recording as published (a pickle of plain dicts, in the BlueCity "
        "example repository of the paper's authors) into a Speedway CSV; the pickle is read without running anything "
        "it holds (every class or function reference is refused)")
    q.add_argument("src", metavar="IN.pkl", type=Path, help="the published pickle")
    q.add_argument("dst", metavar="OUT.csv", type=Path, help="the CSV to write")
    q.set_defaults(func=_cmd_import_speedway, _parser=q)


def _cmd_import_speedway(args: argparse.Namespace) -> int:
    from mairl.data.pickles import import_speedway_pickle
    from mairl.data.readers import DataError, load_speedway

    parser = args._parser
    if not args.src.is_file():
        parser.error(f"argument IN.pkl: no such file: {args.src}")
    check_out_file(parser, args.dst, "OUT.csv")
    try:
        n = import_speedway_pickle(args.src, args.dst)
        rec = load_speedway(args.dst, classes=None)  # the written file reads back with the one Speedway reader
    except DataError as e:
        parser.error(f"argument IN.pkl: {e}")
    print(f"wrote {args.dst}: {n} rows, {rec.summary.n_agents} objects, frames {rec.summary.first_frame}.."
          f"{rec.summary.last_frame}")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
