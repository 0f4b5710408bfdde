"""Fit the simulator calibration of the shipped mairl forecaster's covariance (``sim_cov_scale`` in the weights file).

    python experiments/calibrate_sim_cov.py --seeds 20:25 --out scales.json [--out-weights weights.json]

Runs the given scenarios (default the four intersections; the shipped scales: all eight campaign scenarios, see
results/planners/README.md) x the given seeds (the planner comparisons report seeds 0:20 and 400:420, so the shipped
scales were fitted on seeds 20:25, which they do not report), ``--jobs`` episodes at a time, with mpc + mairl
forecasts among the mairl crowd, the forecaster using the game's unscaled max-ent covariance
(``with_default_weights(calibration="none")``), and fits per-lead-time scales with the estimator of
``GamePredictor._fit_cov_scale``: in each forecast's track frame (the forecaster's raw velocity estimate, the
backward difference over one 0.4 s step), along and across mean(r^2 / C) for moving pedestrians (estimated speed >=
0.1 m/s), mean(r^T C^-1 r) / 2 for standing ones, r the realized position minus the forecast mean at each lead.
Every tick's forecast counts (the planner uses the shifted ones between game solves too).

Makes ``--out`` (the (3, H) scales and the first-lead counts) and, with ``--out-weights PATH``, a copy of the
shipped weights file (mairl/weights/speedway_dense.json, or ``--weights``) whose provenance holds the scales as
``sim_cov_scale`` (the population, which the crowd samples, is not touched). Nothing is written into the installed
packages: a path inside mairl/ or socnav/ is refused. Shipping the result is a copy
(``cp weights.json mairl/weights/speedway_dense.json``).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import shlex
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

import mairl
import socnav
from mairl.estimate import track_frames
from mairl.population import shipped_weights_path
from mairl.predictors.game import MAIRLPredictor, ml_scale_terms, pooled_ml_scales
from socnav.crowds import make_crowd
from socnav.planners.base import make_planner
from socnav.predictors import ForecastSetup, MairlForecaster
from socnav.rollout import run_episode
from socnav.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ["intersection_wes", "intersection_wen", "intersection_snw", "intersection_sne"]


def residual_terms(ep, terms: list[list[list[np.ndarray]]], static_speed: float = 0.1) -> None:
    """Append one episode's ML terms (:func:`mairl.predictors.game.ml_scale_terms`) to terms[row][h]: rows along and
    across (moving pedestrians), standing, and all (the pooled isotropic fallback)."""
    fc = ep.forecasts
    step = int(round(fc.dt / ep.dt))
    pos, act = ep.ped_states[:, :, :2], ep.ped_active
    num_ticks, _, horizon = fc.mean.shape[:3]
    t = np.arange(step, num_ticks)  # ticks with one forecast step of history
    vel = (pos[t] - pos[t - step]) / fc.dt  # (T', N, 2): the raw estimate the forecaster's track frame uses
    seen = act[t] & act[t - step]
    frame = np.stack(track_frames(vel.reshape(-1, 2)), axis=1)  # (T' N, 2, 2)
    moving = np.linalg.norm(vel, axis=-1).reshape(-1) >= static_speed
    for h in range(horizon):
        tf = t + step * (h + 1)
        ok_t = tf < pos.shape[0]  # a prefix of the ticks, so the first n rows of frame and moving are theirs
        tt, ff = t[ok_t], tf[ok_t]
        n = tt.size * pos.shape[1]
        ok = (seen[ok_t] & act[ff]).reshape(-1)
        r = (pos[ff] - fc.mean[tt, :, h]).reshape(n, 1, 2)
        c = fc.cov[tt, :, h].reshape(n, 1, 2, 2) + 1e-9 * np.eye(2)
        along, across, iso = ml_scale_terms(r, c, frame[:n])
        for row, part in enumerate((along[ok & moving[:n]], across[ok & moving[:n]], iso[ok & ~moving[:n]],
                                    iso[ok])):
            terms[row][h].append(part)


def episode_terms(job: tuple[str, int]) -> tuple[str, list[list[list[np.ndarray]]]]:
    """One episode (scenario name, seed) of mpc + unscaled mairl forecasts among the mairl crowd: its outcome and
    its ML terms (terms[row][h], see :func:`residual_terms`)."""
    name, seed = job
    predictor = MAIRLPredictor.with_default_weights(calibration="none")
    forecaster = MairlForecaster("mairl", ForecastSetup(crowd="mairl", predictor=predictor))
    scenario = load_scenario(ROOT / "scenarios" / f"{name}.toml")
    ep = run_episode(scenario, make_planner("mpc"), make_crowd("mairl"), seed, predictor=forecaster,
                     planner_name="mpc", crowd_name="mairl", predictor_name="mairl")
    terms: list[list[list[np.ndarray]]] = [[[] for _ in range(ForecastSetup().horizon)] for _ in range(4)]
    residual_terms(ep, terms)
    return ep.outcome.value, terms


PACKAGE_DIRS = tuple(Path(p.__file__).resolve().parent for p in (mairl, socnav))
"""The installed packages' directories: never written by an experiment."""


def inside_package(path: Path) -> Path | None:
    """The package directory that ``path`` lies in (resolved, symlinks followed), or None."""
    target = path.resolve()
    return next((d for d in PACKAGE_DIRS if target == d or d in target.parents), None)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="experiments/calibrate_sim_cov.py", description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="20:25", help="A:B seeds (default 20:25)")
    ap.add_argument("--out", type=Path, required=True, help="JSON file for the (3, H) scales")
    ap.add_argument("--out-weights", type=Path, default=None, metavar="PATH",
                    help="write a weights file with these scales as sim_cov_scale to PATH (outside the packages)")
    ap.add_argument("--weights", type=Path, default=None,
                    help="weights file copied into --out-weights (default: the shipped one)")
    ap.add_argument("--jobs", type=int, default=1, help="episodes run in parallel processes (default 1; the "
                    "scales are the same for any value)")
    ap.add_argument("--scenarios", default=",".join(SCENARIOS), help="comma list of scenarios/NAME.toml "
                    "(default: the four intersection scenarios)")
    return ap


def parse_seeds(parser: argparse.ArgumentParser, text: str) -> tuple[int, int]:
    try:
        a, b = (int(x) for x in text.split(":"))
    except ValueError:
        parser.error(f"argument --seeds: expected A:B, got {text!r}")
    if not 0 <= a < b:
        parser.error(f"argument --seeds: expected 0 <= A < B, got {text!r}")
    return a, b


def weights_document(base: dict, scale: list, counts: list[int], seeds: str, scenarios: list[str],
                     command: str) -> dict:
    """A copy of the weights document ``base`` with ``sim_cov_scale`` and how it was fitted in its provenance."""
    data = json.loads(json.dumps(base))
    data["provenance"]["sim_cov_scale"] = scale
    data["provenance"]["sim_cov_scale_fit"] = (
        f"{command}: maximum-likelihood per-lead scales (rows along, across, standing) of the game's max-ent "
        f"covariance on socnav episodes ({len(scenarios)} scenarios {', '.join(scenarios)}, mpc + mairl among the "
        f"mairl crowd, seeds {seeds}); pedestrian-forecast pairs at the first lead (along, across, standing): "
        f"{counts}")
    return data


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    a, b = parse_seeds(ap, args.seeds)
    if args.jobs < 1:
        ap.error(f"argument --jobs: must be >= 1, got {args.jobs}")
    for flag, path in (("--out", args.out), ("--out-weights", args.out_weights)):
        package = inside_package(path) if path is not None else None
        if package is not None:
            ap.error(f"argument {flag}: {path} is inside the package directory {package}; write it elsewhere "
                     "(shipping the weights file is a copy)")
    scenarios = [s for s in args.scenarios.split(",") if s]
    for name in scenarios:
        if not (ROOT / "scenarios" / f"{name}.toml").is_file():
            ap.error(f"argument --scenarios: no such file: {ROOT / 'scenarios' / f'{name}.toml'}")
    base_path = args.weights or shipped_weights_path()
    try:
        base = json.loads(base_path.read_text())
        base["provenance"]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        ap.error(f"argument --weights: {base_path}: not a weights file ({exc})")
    horizon = ForecastSetup().horizon
    terms: list[list[list[np.ndarray]]] = [[[] for _ in range(horizon)] for _ in range(4)]
    jobs = [(name, seed) for name in scenarios for seed in range(a, b)]
    with ProcessPoolExecutor(max_workers=args.jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
        results = map(episode_terms, jobs) if args.jobs == 1 else pool.map(episode_terms, jobs)
        # in job order, so the pooled scales do not depend on --jobs
        for (name, seed), (outcome, ep_terms) in zip(jobs, results, strict=True):
            for row in range(4):
                for h in range(horizon):
                    terms[row][h].extend(ep_terms[row][h])
            print(f"{name} seed {seed}: {outcome}", flush=True)
    scale = np.concatenate([pooled_ml_scales(*(terms[row][h] for row in range(4))) for h in range(horizon)],
                           axis=1).tolist()  # (3, H)
    counts = [int(sum(x.size for x in terms[row][0])) for row in range(3)]
    args.out.write_text(json.dumps({"sim_cov_scale": scale, "counts_lead1": counts}, indent=1) + "\n")
    print(np.round(np.array(scale), 3))
    if args.out_weights is not None:
        command = shlex.join(["python", "experiments/calibrate_sim_cov.py", "--seeds", args.seeds, "--out",
                              args.out.name, "--out-weights", args.out_weights.name]
                             + ([] if args.scenarios == ",".join(SCENARIOS) else ["--scenarios", args.scenarios]))
        doc = weights_document(base, scale, counts, args.seeds, scenarios, command)
        args.out_weights.write_text(json.dumps(doc, indent=2) + "\n")
        print(f"wrote {args.out_weights}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
