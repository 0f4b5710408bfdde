"""Development split for the learned predictors: where their settings were chosen, away from every test scene.

- ETH/UCY: crowds_zara03 and uni_examples are in every leave-one-out training set and in no test set. Fit on their
  ``train`` parts, score on their ``val`` parts (``<ethucy>/eth/{train,val}``; the same files in every fold).
- Speedway: each recording's training windows (the protocol's first 60 %) split again by start frame: windows
  ending before the 60 % quantile of start frames fit, windows starting after it score.
(:func:`mairl.data.development_splits`.)

Prints ADE / FDE of cv, of the fitted track filter's extrapolation (``track``) and of each game-predictor variant.

    python experiments/dev_predict.py --data-dir ../shared/data [--variants default,tgs5,nocompanion,minspeed]

Makes a Markdown table on stdout (the tables of results/prediction/dev*.md were made this way).
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from mairl.data import development_splits
from mairl.evaluate import ade, displacement_error, fde, score_windows, summarize
from mairl.predictors.cv import ConstantVelocity
from mairl.predictors.game import GamePredictorConfig, MAIRLPredictor, MaxEntPredictor

VARIANTS = {
    "default": GamePredictorConfig(),
    "tgs5": GamePredictorConfig(terminal_goal_scale=5.0),
    "tgs20": GamePredictorConfig(terminal_goal_scale=20.0),
    "nocompanion": GamePredictorConfig(companion_distance=0.0),
    "minspeed": GamePredictorConfig(min_speed=0.1),
    "rawtrack": GamePredictorConfig(fit_track=False),
    "adegain": GamePredictorConfig(track_gain="ade"),
    "fit300": GamePredictorConfig(fit_windows=300),
    "radius2.5": GamePredictorConfig(group_radius=2.5),
    "radius6": GamePredictorConfig(group_radius=6.0),
    "size3": GamePredictorConfig(max_game_size=3),
    "size8": GamePredictorConfig(max_game_size=8),
    "rate0.5": GamePredictorConfig(proximity_rate=0.5),
    "rate1": GamePredictorConfig(proximity_rate=1.0),
    "rate1.5": GamePredictorConfig(proximity_rate=1.5),
    "noadapt": GamePredictorConfig(adapt=False),
    "adapt3": GamePredictorConfig(adapt_iterations=3),
}


def dev_sets(data_dir: Path) -> dict[str, tuple[list, list]]:
    """{name: (fit windows, scored windows)} of :func:`mairl.data.development_splits`."""
    return {sp.name: (list(sp.train), list(sp.test)) for sp in development_splits(data_dir)}


def ade_fde(predict, windows) -> tuple[float, float]:
    err = np.concatenate([displacement_error(predict(w), w.future) for w in windows])
    return ade(err), fde(err)


def scores(model, windows) -> str:
    """ADE | FDE | minADE/minFDE@20 | NLL | coverage_90 cells of a predictor's forecasts (seeded samples)."""
    m = summarize(score_windows(model, windows, np.random.default_rng(0)))
    return (f"{m['ade']:.3f} | {m['fde']:.3f} | {m['min_ade_20']:.3f} / {m['min_fde_20']:.3f} | {m['nll']:.3f} | "
            f"{m['coverage_90']:.2f}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="experiments/dev_predict.py", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data-dir", type=Path, default=Path("../shared/data"))
    ap.add_argument("--variants", default="default", help=f"comma-separated, of {', '.join(VARIANTS)}")
    ap.add_argument("--maxent", action="store_true", help="also the maxent predictor with each variant")
    args = ap.parse_args(argv)
    unknown = [v for v in args.variants.split(",") if v not in VARIANTS]
    if unknown:
        ap.error(f"argument --variants: unknown variant(s) {unknown} (choose from: {', '.join(VARIANTS)})")
    if not args.data_dir.is_dir():
        ap.error(f"argument --data-dir: not a directory: {args.data_dir}")
    print("| set | predictor | variant | ADE | FDE | minADE / minFDE@20 | NLL | cov90 | fit [s] | predict [s] "
          "| fit windows / scored agent-windows |")
    print("|---|---|---|---:|---:|---:|---:|---:|---:|---:|---|")
    for set_name, (train, test) in dev_sets(args.data_dir).items():
        count = f"{len(train)} / {sum(w.n_agents for w in test)}"
        cv = ConstantVelocity().fit(train)
        print(f"| {set_name} | cv | | {scores(cv, test)} | | | {count} |", flush=True)
        for variant in args.variants.split(","):
            for cls in (MAIRLPredictor, MaxEntPredictor) if args.maxent else (MAIRLPredictor,):
                t0 = time.perf_counter()
                model = cls(config=replace(VARIANTS[variant])).fit(train)
                fit_s = time.perf_counter() - t0
                if variant == "default" and cls is MAIRLPredictor:
                    a, f = ade_fde(lambda w, m=model: m.track.extrapolate(w.observation, w.n_pred), test)
                    print(f"| {set_name} | track ({model.track}) | | {a:.3f} | {f:.3f} | | | | | | {count} |")
                t0 = time.perf_counter()
                cells = scores(model, test)
                pred_s = time.perf_counter() - t0
                print(f"| {set_name} | {cls.name} | {variant} | {cells} | {fit_s:.0f} | {pred_s:.0f} | {count} |",
                      flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
