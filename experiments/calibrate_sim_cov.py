"""Fit the simulator calibration of the shipped mairl forecaster: the gains of its mean (``sim_mean_gain``) and the
scales of its covariance (``sim_cov_scale``) in the weights file.

    python experiments/calibrate_sim_cov.py --seeds 20:25 --out scales.json [--out-weights weights.json]

Runs the given scenarios (default the four intersections; the shipped values: all eight campaign scenarios, see
results/planners/README.md) x the given seeds (the planner comparisons report seeds 0:20 and 400:420, so the shipped
values were fitted on seeds 20:25, which they do not report), ``--jobs`` episodes at a time, with mpc + mairl
forecasts among the mairl crowd, the forecaster uncalibrated (``with_default_weights(calibration="none")``: the
game's nominal mean and unscaled max-ent covariance). Every tick's forecast counts (the planner uses the shifted
ones between game solves too). Then, per lead time:

- the mean gain g_h: the least-squares gain of the forecast's displacement from the present position
  (``mairl.predictors.game.ls_displacement_gains``: sum d . r / sum |d|^2, d the forecast mean minus the present
  position, r the realized position minus it; the calibrated mean is p + g_h d);
- the covariance scales, with the estimator of ``GamePredictor._fit_cov_scale`` on the residuals of the gained
  means, r - g_h d: in each forecast's track frame (the forecaster's raw velocity estimate, the backward difference
  over one 0.4 s step), along and across mean(e^2 / C) for moving pedestrians (estimated speed >= 0.1 m/s),
  mean(e^T C^-1 e) / 2 for standing ones.

Makes ``--out`` (the (H,) gains, the (3, H) scales and the first-lead counts) and, with ``--out-weights PATH``, a
copy of the shipped weights file (mairl/weights/speedway_dense.json, or ``--weights``) whose provenance holds them
as ``sim_mean_gain`` and ``sim_cov_scale`` (the population, which the crowd samples, is not touched). Nothing is
written into the installed packages: a path inside mairl/ or socnav/ is refused. Shipping the result is a copy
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
from mairl.predictors.game import MAIRLPredictor, ls_displacement_gains, ml_scale_terms, pooled_ml_scales
from socnav.crowds import make_crowd
from socnav.planners.base import make_planner
from socnav.predictors import ForecastSetup, MairlForecaster
from socnav.rollout import run_episode
from socnav.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ["intersection_wes", "intersection_wen", "intersection_snw", "intersection_sne"]


def forecast_samples(ep, static_speed: float = 0.1) -> list[dict[str, np.ndarray]]:
    """One episode's pedestrian-forecast pairs per lead h (a list of H dicts of arrays over the pairs): the forecast
    mean's displacement d from the present position and the realized one r (n, 2) [m], the forecast covariance
    (n, 2, 2), the track frame of the raw velocity estimate (n, 2, 2: rows along, across) and moving (n,) (that
    estimate's speed >= static_speed). A pair counts if the pedestrian was present one forecast step before the
    forecast tick, at it and at the lead's tick."""
    fc = ep.forecasts
    step = int(round(fc.dt / ep.dt))
    pos, act = ep.ped_states[:, :, :2], ep.ped_active
    num_ticks, _, horizon = fc.mean.shape[:3]
    t = np.arange(step, num_ticks)  # ticks with one forecast step of history
    vel = (pos[t] - pos[t - step]) / fc.dt  # (T', N, 2): the raw estimate the forecaster's track frame uses
    seen = act[t] & act[t - step]
    frame = np.stack(track_frames(vel.reshape(-1, 2)), axis=1)  # (T' N, 2, 2)
    moving = np.linalg.norm(vel, axis=-1).reshape(-1) >= static_speed
    out = []
    for h in range(horizon):
        tf = t + step * (h + 1)
        ok_t = tf < pos.shape[0]  # a prefix of the ticks, so the first n rows of frame and moving are theirs
        tt, ff = t[ok_t], tf[ok_t]
        n = tt.size * pos.shape[1]
        ok = (seen[ok_t] & act[ff]).reshape(-1)
        now = pos[tt].reshape(n, 2)
        out.append({"d": (fc.mean[tt, :, h].reshape(n, 2) - now)[ok], "r": (pos[ff].reshape(n, 2) - now)[ok],
                    "cov": fc.cov[tt, :, h].reshape(n, 2, 2)[ok], "frame": frame[:n][ok], "moving": moving[:n][ok]})
    return out


def pooled_calibration(samples: list[dict[str, np.ndarray]]) -> tuple[np.ndarray, np.ndarray, list[int]]:
    """From the pooled pairs of every lead (`forecast_samples`, concatenated): the mean gains (H,)
    (:func:`mairl.predictors.game.ls_displacement_gains`), then the (3, H) maximum-likelihood covariance scales
    (:func:`mairl.predictors.game.ml_scale_terms`, rows along, across, standing) of the residuals of the gained
    means, and the pair counts (along, across, standing) at the first lead."""
    horizon = len(samples)
    gains = np.array([ls_displacement_gains(s["d"][:, None], s["r"][:, None])[0] for s in samples])  # (H,)
    scales = []
    for h, s in enumerate(samples):
        resid = (s["r"] - gains[h] * s["d"]).reshape(-1, 1, 2)
        along, across, iso = ml_scale_terms(resid, s["cov"].reshape(-1, 1, 2, 2) + 1e-9 * np.eye(2), s["frame"])
        m = s["moving"]
        scales.append(pooled_ml_scales([along[m]], [across[m]], [iso[~m]], [iso]))
    first = samples[0]["moving"] if horizon else np.zeros(0, dtype=bool)
    counts = [int(first.sum()), int(first.sum()), int((~first).sum())]
    return gains, np.concatenate(scales, axis=1), counts


def episode_samples(job: tuple[str, int]) -> tuple[str, list[dict[str, np.ndarray]]]:
    """One episode (scenario name, seed) of mpc + uncalibrated mairl forecasts (the game's nominal mean and
    max-ent covariance) among the mairl crowd: its outcome and its pairs (`forecast_samples`)."""
    name, seed = job
    predictor = MAIRLPredictor.with_default_weights(calibration="none")
    forecaster = MairlForecaster("mairl", ForecastSetup(crowd="mairl", predictor=predictor))
    scenario = load_scenario(ROOT / "scenarios" / f"{name}.toml")
    ep = run_episode(scenario, make_planner("mpc"), make_crowd("mairl"), seed, predictor=forecaster,
                     planner_name="mpc", crowd_name="mairl", predictor_name="mairl")
    return ep.outcome.value, forecast_samples(ep)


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
                     command: str, gain: list | None = None) -> dict:
    """A copy of the weights document ``base`` with ``sim_cov_scale`` (and ``sim_mean_gain``) and how they were
    fitted in its provenance."""
    data = json.loads(json.dumps(base))
    data["provenance"]["sim_cov_scale"] = scale
    if gain is not None:
        data["provenance"]["sim_mean_gain"] = gain
        data["provenance"]["sim_mean_gain_fit"] = (
            f"{command}: least-squares per-lead gains of the game forecast's displacement from the present "
            f"position (mairl.predictors.game.ls_displacement_gains) on the same episodes; sim_cov_scale is "
            f"fitted on the residuals of the gained means")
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
    parts: list[list[dict[str, np.ndarray]]] = [[] for _ in range(horizon)]
    jobs = [(name, seed) for name in scenarios for seed in range(a, b)]
    with ProcessPoolExecutor(max_workers=args.jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
        results = map(episode_samples, jobs) if args.jobs == 1 else pool.map(episode_samples, jobs)
        # in job order, so the pooled values do not depend on --jobs
        for (name, seed), (outcome, ep_samples) in zip(jobs, results, strict=True):
            for h in range(horizon):
                parts[h].append(ep_samples[h])
            print(f"{name} seed {seed}: {outcome}", flush=True)
    samples = [{k: np.concatenate([p[k] for p in parts[h]]) for k in parts[h][0]} for h in range(horizon)]
    gains, scale_arr, counts = pooled_calibration(samples)
    gain, scale = gains.tolist(), scale_arr.tolist()  # (H,), (3, H)
    args.out.write_text(json.dumps({"sim_mean_gain": gain, "sim_cov_scale": scale, "counts_lead1": counts},
                                   indent=1) + "\n")
    print("mean gains", np.round(gains, 3))
    print(np.round(scale_arr, 3))
    if args.out_weights is not None:
        command = shlex.join(["python", "experiments/calibrate_sim_cov.py", "--seeds", args.seeds, "--out",
                              args.out.name, "--out-weights", args.out_weights.name]
                             + ([] if args.scenarios == ",".join(SCENARIOS) else ["--scenarios", args.scenarios]))
        doc = weights_document(base, scale, counts, args.seeds, scenarios, command, gain)
        args.out_weights.write_text(json.dumps(doc, indent=2) + "\n")
        print(f"wrote {args.out_weights}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
