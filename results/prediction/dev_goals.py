"""Development-split check of ``mairl_goals`` against ``cv`` (files and windows no protocol tests on).

    python results/prediction/dev_goals.py --data-dir ../shared/data [--sets ethucy-dev,dense-dev,small-dev]

Prints each set's metrics and the fit report (weights, gradient norm, posterior, covariance scale).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from mairl.data import development_splits
from mairl.evaluate import score_windows, summarize
from mairl.predictors import get_predictor


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data-dir", default="../shared/data")
    ap.add_argument("--sets", default="ethucy-dev,dense-dev,small-dev")
    args = ap.parse_args()
    names = args.sets.split(",")
    for split in development_splits(args.data_dir):
        if split.name not in names:
            continue
        for name in ("cv", "mairl_goals"):
            t0 = time.perf_counter()
            model = get_predictor(name).fit(split.train.windows)
            scores = summarize(score_windows(model, split.test.windows, np.random.default_rng(0)))
            print(split.name, name, f"{time.perf_counter() - t0:.0f} s",
                  {k: round(v, 3) for k, v in scores.items()}, flush=True)
            if getattr(model, "fit_report", None):
                print(json.dumps(model.fit_report), flush=True)


if __name__ == "__main__":
    main()
