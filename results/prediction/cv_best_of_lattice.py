"""cv's minADE/minFDE@20 on the protocol test scenes (ETH/UCY five folds, Speedway dense and small) with
independent and with lattice normal pairs (:func:`mairl.evaluate.lattice_normals`), the draws that mixtures'
best-of-k uses since issue 15's third pass. Reporting only: it makes the best-of-20 comparison like for like;
nothing is chosen from it.

    python results/prediction/cv_best_of_lattice.py [--data-dir ../shared/data]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from mairl.data.protocols import ethucy_splits, speedway_splits
from mairl.evaluate import _scene_rng, min_ade_fde, stratified_samples
from mairl.predictors import ConstantVelocity
from mairl.types import as_mixture


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data-dir", type=Path, default=Path("../shared/data"))
    args = ap.parse_args(argv)
    for label, splits in (("ethucy", ethucy_splits(args.data_dir / "ethucy")),
                          ("speedway", speedway_splits(args.data_dir / "speedway"))):
        rows = []
        for s in splits:
            cv = ConstantVelocity().fit(list(s.train.windows))
            out = {}
            for normals in ("independent", "lattice"):
                rng = _scene_rng(0, "cv", s.name)
                a, f = [], []
                for w in s.test.windows:
                    fc = as_mixture(cv.predict(w.observation, w.n_pred, rng))
                    ma, mf = min_ade_fde(stratified_samples(fc, 20, rng, normals=normals), w.future)
                    a.append(ma)
                    f.append(mf)
                out[normals] = (float(np.concatenate(a).mean()), float(np.concatenate(f).mean()))
            rows.append(out)
            print(label, s.name, {k: tuple(round(x, 3) for x in v) for k, v in out.items()}, flush=True)
        for normals in ("independent", "lattice"):
            print(label, "mean", normals, np.round(np.mean([r[normals] for r in rows], axis=0), 3).tolist())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
