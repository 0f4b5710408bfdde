"""Fit the simulator calibration of the shipped mairl forecaster's covariance (``sim_cov_scale`` in the weights file).

    python results/planners/calibrate_sim_cov.py --seeds 20:25 --out scales.json [--write-weights]

Runs the four intersection scenarios x the given seeds (the planner comparison reports seeds 0:20, so the shipped
scales were fitted on seeds 20:25, which it does not report) with mpc + mairl forecasts among the mairl crowd,
the forecaster using the game's unscaled max-ent covariance (``with_default_weights(calibration="none")``), and
fits per-lead-time scales with the estimator of ``GamePredictor._fit_cov_scale``: in each forecast's track frame
(the forecaster's raw velocity estimate, the backward difference over one 0.4 s step), along and across
mean(r^2 / C) for moving pedestrians (estimated speed >= 0.1 m/s), mean(r^T C^-1 r) / 2 for standing ones,
r the realized position minus the forecast mean at each lead. Every tick's forecast counts (the planner uses the
shifted ones between game solves too). --write-weights stores the scales in mairl/weights/speedway_dense.json's
provenance (the population, which the crowd samples, is not touched).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from mairl.estimate import track_frames
from mairl.population import shipped_weights_path
from mairl.predictors.game import MAIRLPredictor, ml_scale_terms, pooled_ml_scales
from socnav.crowds import make_crowd
from socnav.planners.base import make_planner
from socnav.predictors import ForecastSetup, MairlForecaster
from socnav.rollout import run_episode
from socnav.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[2]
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


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="20:25", help="A:B seeds (default 20:25)")
    ap.add_argument("--out", type=Path, required=True, help="JSON file for the (3, H) scales")
    ap.add_argument("--write-weights", action="store_true", help="store them as the weights file's sim_cov_scale")
    args = ap.parse_args()
    a, b = (int(x) for x in args.seeds.split(":"))
    predictor = MAIRLPredictor.with_default_weights(calibration="none")
    horizon = ForecastSetup().horizon
    terms: list[list[list[np.ndarray]]] = [[[] for _ in range(horizon)] for _ in range(4)]
    planner = make_planner("mpc")
    for name in SCENARIOS:
        scenario = load_scenario(ROOT / "scenarios" / f"{name}.toml")
        for seed in range(a, b):
            forecaster = MairlForecaster("mairl", ForecastSetup(crowd="mairl", predictor=predictor))
            ep = run_episode(scenario, planner, make_crowd("mairl"), seed, predictor=forecaster,
                             planner_name="mpc", crowd_name="mairl", predictor_name="mairl")
            residual_terms(ep, terms)
            print(f"{name} seed {seed}: {ep.outcome.value}", flush=True)
    scale = np.concatenate([pooled_ml_scales(*(terms[row][h] for row in range(4))) for h in range(horizon)],
                           axis=1).tolist()  # (3, H)
    counts = [int(sum(x.size for x in terms[row][0])) for row in range(3)]
    args.out.write_text(json.dumps({"sim_cov_scale": scale, "counts_lead1": counts}, indent=1) + "\n")
    print(np.round(np.array(scale), 3))
    if args.write_weights:
        path = shipped_weights_path()
        data = json.loads(path.read_text())
        data["provenance"]["sim_cov_scale"] = scale
        data["provenance"]["sim_cov_scale_fit"] = (
            f"python results/planners/calibrate_sim_cov.py --seeds {args.seeds} --out {args.out.name} "
            "--write-weights: maximum-likelihood per-lead scales (rows along, across, standing) of the game's "
            "max-ent covariance on socnav episodes (4 intersection scenarios, mpc + mairl among the mairl crowd, "
            f"seeds {args.seeds}); pedestrian-forecast pairs at the first lead (along, across, standing): "
            f"{counts}")
        path.write_text(json.dumps(data, indent=2) + "\n")
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
