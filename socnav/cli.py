"""Command line of the socnav package: ``socnav SUBCOMMAND ...``."""

from __future__ import annotations

import argparse
import math
import sys

from mairl.arguments import check_out_dir
from socnav.version import __version__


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
    _add_realism(sub)
    _add_compare(sub)
    _add_check(sub)
    return parser


def _add_demo(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="solve a 3-pedestrian crossing game; write a figure and a summary")
    p.add_argument("--out", default="results/demo", help="output directory (default: results/demo)")
    p.add_argument("--seed", type=int, default=0, help="seed of the sampled rollouts")
    p.set_defaults(func=_cmd_demo, parser=p)


def _cmd_demo(args: argparse.Namespace) -> int:
    from socnav.demo import run_demo

    if args.seed < 0:
        args.parser.error(f"argument --seed: expected >= 0, got {args.seed}")
    check_out_dir(args.parser, args.out)
    return run_demo(args.out, seed=args.seed)


def _seeds(text: str) -> range | list[int]:
    """Parse --seeds: 'A:B' (A..B-1, as a range: cheap however large; the caller caps it), 'N', or a comma list
    'a,b,c'. Seeds are >= 0 and each given once."""
    try:
        if ":" in text:
            lo, hi = (int(x) for x in text.split(":"))
            if hi <= lo:
                raise ValueError
            seeds: range | list[int] = range(lo, hi)
        else:
            seeds = [int(x) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected A:B (B > A), N or a comma list of integers, got '{text}'") from None
    lowest = seeds.start if isinstance(seeds, range) else min(seeds)  # min() of a range would walk it
    if lowest < 0:
        raise argparse.ArgumentTypeError(f"seeds must be >= 0, got {lowest} in '{text}'")
    if isinstance(seeds, list) and len(set(seeds)) < len(seeds):
        twice = next(x for i, x in enumerate(seeds) if x in seeds[:i])
        raise argparse.ArgumentTypeError(f"seed {twice} is given twice in '{text}' (each seed once)")
    return seeds


def _seed_list(text: str) -> list[int]:
    """--seeds as a list, at most socnav.batch.MAX_JOBS of them (for commands that take no --max-jobs)."""
    from socnav.batch import MAX_JOBS

    seeds = _seeds(text)
    if len(seeds) > MAX_JOBS:
        raise argparse.ArgumentTypeError(f"{len(seeds):,} seeds in '{text}', above the cap of {MAX_JOBS:,}")
    return list(seeds)


def _figure_path(text: str) -> str:
    if not text.lower().endswith((".png", ".gif")):
        raise argparse.ArgumentTypeError(f"expected a .png or .gif file, got '{text}'")
    return text


def _add_run(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="run a grid of episodes (scenarios x planners x predictors x crowds x seeds); write "
                       "DIR/episodes/*.npz, DIR/episodes.csv (a column per metric), DIR/episodes.units.json (units, "
                       "thresholds) and DIR/run.json (the job list); the same command again resumes where it stopped")
    p.add_argument("scenarios", nargs="+", metavar="SCENARIO",
                   help="scenario TOML files, directories of them, or names of shipped scenarios (intersection_wes)")
    p.add_argument("--planner", default=None,
                   help="robot planner: a registered name or a plug-in package.module:Class (default: goal_seek)")
    p.add_argument("--planners", default=None, help="comma list of planners (registered names or package.module:Class)")
    p.add_argument("--predictor", default=None,
                   help="predictor the planner uses: none, cv, robot_free, mairl, maxent or mairl:NAME (default: none)")
    p.add_argument("--predictors", default=None, help="comma list of predictors (crossed with the planners)")
    p.add_argument("--no-counterfactual", dest="counterfactual", action="store_false",
                   help="skip the rerun without the robot (the ped_* metrics are then NaN)")
    p.add_argument("--crowd", default=None,
                   help="crowd model, or a comma list of them (default: the scenario's crowd.model)")
    p.add_argument("--seeds", type=_seeds, default=None,
                   help="A:B, N or a,b,c, each >= 0 and once (default: the scenario's seeds)")
    p.add_argument("--metrics", default="", metavar="PLUGINS",
                   help="comma list of plug-in metrics package.module:NAME (NAME: a socnav.metrics.MetricSpec or a "
                   "list of them), computed for every episode as extra columns")
    p.add_argument("--max-jobs", type=int, default=None, metavar="N",
                   help="refuse a grid of more than N jobs (default: socnav.batch.MAX_JOBS = 100000)")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--jobs", type=int, default=1, help="parallel workers (default: 1)")
    p.add_argument("--executor", choices=("serial", "process", "dask"), default=None,
                   help="serial, process (a local process pool) or dask (default: serial for --jobs 1, else process; "
                   "dask with --scheduler)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="Dask scheduler to connect to, e.g. tcp://host:8786 (default: start a LocalCluster of --jobs "
                   "workers)")
    p.add_argument("--episode-timeout", type=float, default=None, metavar="S",
                   help="wall-clock limit per job [s]; a job over it is recorded as failure wall_clock (default: none)")
    p.add_argument("--no-progress", dest="progress", action="store_false", help="no progress bar")
    p.add_argument("--data-dir", default=None, help="real-data directory (default: $SOCNAV_DATA or ../shared/data)")
    _add_allow_outside_paths(p)
    p.set_defaults(func=_cmd_run, parser=p)


def _add_allow_outside_paths(p: argparse.ArgumentParser) -> None:
    p.add_argument("--allow-outside-paths", action="store_true",
                   help="let scenarios name files (replay.file, crowd.mairl.weights) outside their own directory and "
                   "the data directory (default: such a path is an error)")


def _check_scenario_paths(parser: argparse.ArgumentParser, args: argparse.Namespace, files: list) -> None:
    """parser.error naming the file and key when a scenario names a path outside its directory and the data
    directory, unless --allow-outside-paths (socnav.scenario.check_scenario_paths)."""
    from socnav.scenario import ScenarioError, check_scenario_paths, load_scenario

    if args.allow_outside_paths:
        return
    for f in dict.fromkeys(str(x) for x in files):
        try:
            check_scenario_paths(load_scenario(f), args.data_dir)
        except ScenarioError as e:
            parser.error(str(e))


def _option_list(pairs: list[tuple[str, str | None]], default: str) -> list[tuple[str, str]]:
    """(option, name) for every name of a singular option and its comma-list twin, in order, without repeats."""
    out: dict[str, str] = {}
    for option, text in pairs:
        for name in (text or "").split(","):
            if name.strip():
                out.setdefault(name.strip(), option)
    return [(o, n) for n, o in out.items()] or [(pairs[0][0], default)]


def _scenario_files(parser: argparse.ArgumentParser, items: list[str]) -> list:
    """The scenario files of SCENARIO arguments: files as given; a directory's *.toml files, sorted, except suite
    files (socnav.check.is_suite_file, e.g. scenarios/regression.toml)."""
    from pathlib import Path

    from socnav.check import is_suite_file
    from socnav.scenario import find_shipped_scenario, shipped_scenario_names

    files: list[Path] = []
    for item in items:
        path = Path(item)
        if path.is_dir():
            files.extend(f for f in sorted(path.glob("*.toml")) if not is_suite_file(f))
        elif path.is_file():
            files.append(path)
        elif (shipped := find_shipped_scenario(item)) is not None:  # a shipped scenario by name
            files.append(shipped)
        else:
            parser.error(f"argument SCENARIO: no such file or directory, and no shipped scenario called '{item}' "
                         f"(shipped: {', '.join(n for n in shipped_scenario_names() if 'regression' not in n)})")
    if not files:
        parser.error("argument SCENARIO: no scenario files found")
    return files


def _cmd_run(args: argparse.Namespace) -> int:
    """socnav run; exit code 0 when no job of the grid is a failure row (run now or before), 1 when some are,
    2 for a usage or input error, 130 when interrupted (Ctrl-C)."""
    try:
        return _run(args)
    except KeyboardInterrupt:  # before the batch started (the batch itself reports how far it got)
        print("interrupted before any job ran", file=sys.stderr)
        return 130


def _run(args: argparse.Namespace) -> int:
    import shlex

    from socnav.batch import MAX_JOBS, BatchInterrupted, SchedulerUnreachable, TooManyJobs, expand_grid, run_batch
    from socnav.crowds import crowd_error
    from socnav.metrics import DEFAULT_THRESHOLDS, load_metric_plugin
    from socnav.planners import is_plugin, make_planner, planner_names
    from socnav.predictors import forecaster_error
    from socnav.scenario import ScenarioError
    from socnav.store import RunBusyError

    parser = args.parser
    planners = _option_list([("--planner", args.planner), ("--planners", args.planners)], "goal_seek")
    for option, name in planners:
        if is_plugin(name):
            try:
                make_planner(name)  # import and build it once here: a bad module path fails before any episode
            except ValueError as e:
                parser.error(f"argument {option}: {e}")
        elif name not in planner_names():
            parser.error(f"argument {option}: unknown planner '{name}' (registered: {', '.join(planner_names())}; "
                         "or a plug-in as package.module:Class)")
    predictors = _option_list([("--predictor", args.predictor), ("--predictors", args.predictors)], "none")
    for option, name in predictors:
        why = forecaster_error(name)  # build it once: a bad name fails before any episode
        if why:
            parser.error(f"argument {option}: {why}")
    crowds = [c for _, c in _option_list([("--crowd", args.crowd)], "")]
    for c in crowds:
        why = crowd_error(c) if c else ""
        if why:
            parser.error(f"argument --crowd: {why}")
    if args.jobs < 1:
        parser.error(f"argument --jobs: expected >= 1, got {args.jobs}")
    if args.max_jobs is not None and args.max_jobs < 1:
        parser.error(f"argument --max-jobs: expected >= 1, got {args.max_jobs}")
    if args.episode_timeout is not None and not 0 < args.episode_timeout < math.inf:
        parser.error(f"argument --episode-timeout: expected a number of seconds > 0, got {args.episode_timeout}")
    check_out_dir(parser, args.out)
    if args.scheduler and args.executor not in (None, "dask"):
        parser.error(f"argument --scheduler: needs --executor dask, got --executor {args.executor}")
    executor = args.executor or ("dask" if args.scheduler else "serial" if args.jobs == 1 else "process")
    if executor == "dask":
        try:
            import distributed  # noqa: F401
        except ImportError:
            parser.error("argument --executor: dask needs dask.distributed (pip install 'socnav[dask]')")
    files = _scenario_files(parser, args.scenarios)
    max_jobs = MAX_JOBS if args.max_jobs is None else args.max_jobs
    try:
        specs = expand_grid(files, [n for _, n in planners], [n for _, n in predictors], crowds, args.seeds,
                            args.counterfactual, max_jobs=max_jobs)
    except ScenarioError as e:
        parser.error(str(e))
    except TooManyJobs as e:
        where = "--seeds" if args.seeds is not None else "SCENARIO"
        parser.error(f"argument {where}: {e} (scenario files x planners x predictors x crowds x seeds); use fewer "
                     f"seeds, or pass --max-jobs {e.count} to run it anyway")
    except ValueError as e:
        parser.error(f"argument SCENARIO: {e}")
    _check_scenario_paths(parser, args, files)
    for crowd, path in {s.crowd: s.scenario_path for s in specs}.items():
        why = crowd_error(crowd)
        if why:
            parser.error(f"{path}: crowd.model: {why}")
    metric_plugins = [m.strip() for m in args.metrics.split(",") if m.strip()]
    for spec in metric_plugins:
        try:
            load_metric_plugin(spec)
        except ValueError as e:
            parser.error(f"argument --metrics: {e}")
    command = "socnav " + " ".join(shlex.quote(a) for a in getattr(args, "argv", sys.argv[1:]))
    try:
        summary = run_batch(specs, args.out, executor=executor, jobs=args.jobs, scheduler=args.scheduler,
                            timeout=args.episode_timeout, data_dir=args.data_dir, thresholds=DEFAULT_THRESHOLDS,
                            progress=args.progress, command=command, metric_plugins=metric_plugins)
    except RunBusyError as e:
        parser.error(f"argument --out: {e}")
    except SchedulerUnreachable as e:
        parser.error(f"argument --scheduler: {e}")
    except BatchInterrupted as e:
        done = "" if e.summary is None else f": {e.summary.skipped + e.summary.ran} of {e.summary.total} jobs done"
        print(f"interrupted{done}; run the same command again to resume", file=sys.stderr)
        return 130
    print(summary.line())
    return 0 if summary.ok else 1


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


def _add_realism(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("realism", help="simulate real pedestrian tracks (Speedway, ETH/UCY, any sgan-format files) "
                       "with crowd models, each pedestrian spawned at its real position and velocity; compare ADE/FDE, "
                       "W1 of speed, NN distance, acceleration and turn rate, contact rate and lone walkers' lateral "
                       "deviation; write metrics.json, table.md and a figure")
    p.add_argument("--dataset", choices=("speedway", "ethucy", "sgan"), default="speedway",
                   help="speedway (both recordings), ethucy (each scene's test files) or sgan (--tracks files) "
                   "(default: speedway)")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--data-dir", default=None,
                     help="data directory of speedway / ethucy (e.g. ../shared/data/speedway, ../shared/data/ethucy)")
    src.add_argument("--tracks", nargs="+", default=None, metavar="FILE",
                     help="files in the standard format 'frame_id ped_id x y' (10 frame ids per 0.4 s) for sgan")
    p.add_argument("--crowd", default="mairl,social_force,orca,straight_line", help="comma list of crowd models")
    p.add_argument("--out", default="results/realism", help="output directory (default: results/realism)")
    p.add_argument("--weights", default="", metavar="DATASET=PATH[,DATASET=PATH]",
                   help="weights JSON the mairl crowd plays on each data set, e.g. "
                   "speedway=fit_ethucy.json,ethucy=fit_speedway.json (a single PATH: for any data set; default: "
                   "the shipped file)")
    p.add_argument("--seeds", type=_seed_list, default=[0, 1, 2], help="A:B, N or a,b,c (default: 0,1,2)")
    p.add_argument("--recordings", default=None,
                   help="comma list: speedway CSV names in --data-dir (default: both), or ethucy scenes "
                   "(default: eth,hotel,univ,zara1,zara2)")
    p.add_argument("--min-frames", type=int, default=None,
                   help="shortest track piece kept [frames] (default: 2 s worth, at least 3)")
    p.add_argument("--max-frames", type=int, default=None,
                   help="cap on the frames of a recording's clock (default: 36000)")
    p.add_argument("--max-pedestrians", type=int, default=None,
                   help="cap on the tracks of one recording (default: 2000)")
    p.add_argument("--no-progress", dest="progress", action="store_false", help="no progress bar")
    p.set_defaults(func=_cmd_realism, parser=p)


def _cmd_realism(args: argparse.Namespace) -> int:
    import dataclasses
    import shutil
    from pathlib import Path

    from mairl.data import DataError
    from socnav.crowds import crowd_names
    from socnav.realism import (
        MAX_PEDESTRIANS,
        MAX_REPLAY_FRAMES,
        MAX_SEEDS,
        choose_weights,
        dataset_files,
        evaluate_realism,
        load_dataset,
        parse_weights_spec,
        write_realism_report,
    )

    parser, dataset = args.parser, args.dataset
    if dataset == "sgan":
        if not args.tracks:
            parser.error("argument --tracks: --dataset sgan needs --tracks FILE...")
    else:
        if args.tracks:
            parser.error(f"argument --tracks: only for --dataset sgan (--dataset {dataset} reads --data-dir)")
        if args.data_dir is None:
            parser.error(f"argument --data-dir: --dataset {dataset} needs --data-dir")
        if not Path(args.data_dir).is_dir():
            parser.error(f"argument --data-dir: not a directory: {args.data_dir}")
    check_out_dir(parser, args.out)  # the seeds are checked by their parser (>= 0, each once, capped)
    if len(args.seeds) > MAX_SEEDS:
        parser.error(f"argument --seeds: {len(args.seeds)} seeds, above the realism cap of {MAX_SEEDS}")
    limits = {}
    for name, value, default in (("--max-frames", args.max_frames, MAX_REPLAY_FRAMES),
                                 ("--max-pedestrians", args.max_pedestrians, MAX_PEDESTRIANS)):
        limits[name] = default if value is None else value
        if limits[name] < 1:
            parser.error(f"argument {name}: expected >= 1, got {value}")
    if args.min_frames is not None and args.min_frames < 3:
        parser.error(f"argument --min-frames: expected >= 3 (acceleration and turn rate need three), got "
                     f"{args.min_frames}")
    crowds = [c for c in args.crowd.split(",") if c]
    unknown = [c for c in crowds if c not in crowd_names() or c == "replay"]
    if not crowds or unknown:
        parser.error(f"argument --crowd: unknown or unusable crowd model(s) {unknown} "
                     f"(choose from: {', '.join(c for c in crowd_names() if c != 'replay')})")
    if args.recordings and dataset == "sgan":
        parser.error("argument --recordings: not for --dataset sgan (list the files with --tracks)")
    try:
        spec = parse_weights_spec(args.weights)
        for key in spec:  # every named file is checked, whichever data set runs
            choose_weights(spec, key)
        weights = choose_weights(spec, dataset) if "mairl" in crowds else None
    except (OSError, ValueError) as exc:
        parser.error(f"argument --weights: {exc}")
    source = "--tracks" if dataset == "sgan" else "--recordings" if args.recordings else "--data-dir"
    try:  # read and check every recording before simulating any
        files = dataset_files(dataset, args.data_dir, args.tracks,
                              args.recordings.split(",") if args.recordings else None)
        recordings = load_dataset(dataset, files, min_frames=args.min_frames, max_frames=limits["--max-frames"],
                                  max_pedestrians=limits["--max-pedestrians"])
    except (DataError, OSError, ValueError) as exc:
        parser.error(f"argument {source}: {exc}")
    used, played = Path(args.out) / "weights_used.json", None
    if weights is not None:  # every run reads this copy: the chosen file may change meanwhile
        used.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(weights.file, used)
        played = dataclasses.replace(weights, file=str(used.resolve()))
    results = evaluate_realism(recordings, crowds, args.seeds, weights=played, progress=args.progress)
    where = (f"--tracks {' '.join(args.tracks)}" if dataset == "sgan" else f"--data-dir {args.data_dir}")
    command = (f"socnav realism --dataset {dataset} {where} --crowd {','.join(crowds)} --out {args.out}"
               f" --seeds {','.join(str(x) for x in args.seeds)}"
               + (f" --recordings {args.recordings}" if args.recordings else "")
               + (f" --min-frames {args.min_frames}" if args.min_frames is not None else "")
               + (f" --max-frames {args.max_frames}" if args.max_frames is not None else "")
               + (f" --max-pedestrians {args.max_pedestrians}" if args.max_pedestrians is not None else "")
               + (f" --weights {args.weights}" if args.weights else ""))
    meta = {"dataset": dataset, "data_dir": args.data_dir, "tracks_files": args.tracks, "crowds": crowds,
            "seeds": args.seeds, "min_frames": args.min_frames, "weights_argument": args.weights,
            "weights": weights.as_dict() if weights else None, "weights_used": used.name if weights else None}
    for path in [*write_realism_report(results, args.out, command=command, meta=meta), *([used] if weights else [])]:
        print(f"wrote {path}")
    return 0


def _add_compare(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("compare", help="compare the planners of a run directory: per scenario family and overall, "
                       "means with bootstrap intervals, outcome rates with Wilson intervals, paired differences "
                       "against a baseline; write DIR/report.md and DIR/figures/")
    p.add_argument("run_dir", metavar="DIR", help="output directory of `socnav run`")
    p.add_argument("--baseline", default=None, metavar="PLANNER",
                   help="baseline method: a planner name, or planner/predictor when the run has several predictors "
                   "(default: the first method of the run)")
    p.add_argument("--resamples", type=int, default=2000, help="bootstrap resamples (default: 2000)")
    p.add_argument("--seed", type=int, default=0, help="seed of the bootstrap (default: 0)")
    p.add_argument("--no-figures", dest="figures", action="store_false", help="write report.md only")
    p.add_argument("--crowd", default=None, metavar="CROWDS",
                   help="compare only the episodes of these crowds (comma list; default: all of the run's crowds)")
    p.add_argument("--out", default=None, metavar="OUT",
                   help="directory for report.md and figures/ (default: DIR)")
    p.set_defaults(func=_cmd_compare, parser=p)


def _cmd_compare(args: argparse.Namespace) -> int:
    import shlex

    from socnav.compare import load_comparison, write_report

    parser = args.parser
    if args.resamples < 100:
        parser.error(f"argument --resamples: expected >= 100, got {args.resamples}")
    crowds = None if args.crowd is None else [c.strip() for c in args.crowd.split(",") if c.strip()]
    if crowds is not None and not crowds:
        parser.error("argument --crowd: expected a comma list of crowd names, got an empty one")
    try:
        comparison = load_comparison(args.run_dir, args.baseline, resamples=args.resamples, seed=args.seed,
                                     crowds=crowds)
    except FileNotFoundError as e:
        parser.error(f"argument DIR: {e}")
    except ValueError as e:
        arg = "--baseline" if "baseline" in str(e) else "--crowd" if str(e).startswith("crowd '") else "DIR"
        parser.error(f"argument {arg}: {e}")
    command = "socnav " + " ".join(shlex.quote(a) for a in getattr(args, "argv", sys.argv[1:]))
    for path in write_report(comparison, args.run_dir, figures=args.figures, command=command, out_dir=args.out):
        print(f"wrote {path}")
    return 0


def _add_check(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("check", help="run a regression suite: golden episodes (within stated tolerances) and metric "
                       "bands; print what moved and exit 1 on a failure")
    p.add_argument("suite", metavar="SUITE", help="suite TOML file (e.g. scenarios/regression.toml)")
    p.add_argument("--update", action="store_true", help="rewrite the golden files from this run")
    p.add_argument("--case", default=None, help="comma list of case names to run (default: all)")
    p.add_argument("--data-dir", default=None, help="real-data directory (default: $SOCNAV_DATA or ../shared/data)")
    _add_allow_outside_paths(p)
    p.set_defaults(func=_cmd_check, parser=p)


def _cmd_check(args: argparse.Namespace) -> int:
    import dataclasses

    from socnav.check import SuiteError, format_table, load_suite, run_suite
    from socnav.scenario import ScenarioError

    parser = args.parser
    try:
        suite = load_suite(args.suite)
    except (SuiteError, ScenarioError) as e:
        parser.error(f"argument SUITE: {e}")
    _check_scenario_paths(parser, args, [c.scenario for c in suite.cases])
    if args.case:
        wanted = [c for c in args.case.split(",") if c]
        unknown = [c for c in wanted if c not in {case.name for case in suite.cases}]
        if unknown:
            parser.error(f"argument --case: unknown case(s) {unknown} (in {args.suite}: "
                         f"{', '.join(c.name for c in suite.cases)})")
        suite = dataclasses.replace(suite, cases=tuple(c for c in suite.cases if c.name in wanted))
    report = run_suite(suite, update=args.update, data_dir=args.data_dir, log=print)
    bad = report.failures
    if bad:
        print(f"\n{len(bad)} of {len(report.results)} checks FAILED ({report.seconds:.1f} s):\n")
        print(format_table(bad))
        print(f"\nIf the change is intended: socnav check {args.suite} --update (goldens), or edit the bands.")
        return 1
    print(f"{suite.source}: all {len(report.results)} checks passed ({report.seconds:.1f} s)"
          + (f"; golden files updated in {suite.golden_dir}" if args.update else ""))
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    args.argv = list(argv) if argv is not None else sys.argv[1:]
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
