"""Summarize the planner comparison runs into the table of results/planners/README.md (Markdown on stdout).

    python experiments/summarize_planners.py RUN_DIR... [--crowd NAME] > table.md

Reads each RUN_DIR/episodes.csv (the output of ``socnav run``) and groups rows by (planner, predictor); with
``--crowd NAME`` only the episodes of that crowd. Timeouts and failures (planner_error or a job that failed
without an episode) are the last two columns.
"""

from __future__ import annotations

import argparse
import csv
from collections import defaultdict
from pathlib import Path

import numpy as np

ORDER = [("mpc", "mairl"), ("mpc", "cv"), ("mpc", "none"), ("goal_seek", "none")]
"""Rows first in this order, then any other (planner, predictor) in the order met."""


def read_rows(run_dirs: list[Path], crowd: str | None = None) -> dict[tuple[str, str], list[dict[str, str]]]:
    """{(planner, predictor): episode rows} of every RUN_DIR/episodes.csv (only crowd `crowd`'s when given)."""
    rows: dict[tuple[str, str], list[dict[str, str]]] = defaultdict(list)
    for d in run_dirs:
        with open(d / "episodes.csv", newline="") as f:
            for r in csv.DictReader(f):
                if crowd is None or r.get("crowd") == crowd:
                    rows[(r["planner"], r["predictor"])].append(r)
    return rows


def _col(rs: list[dict[str, str]], name: str) -> np.ndarray:
    return np.array([float(r[name]) for r in rs])


def summary_table(rows: dict[tuple[str, str], list[dict[str, str]]]) -> list[str]:
    """The Markdown lines of the table: one row per (planner, predictor)."""
    lines = ["| planner | predictor | episodes | success | collision episodes | collision events (at fault) | "
             "personal-zone time [s] mean | intimate-zone time [s] mean | min clearance [m] mean | "
             "time to goal [s] mean (successes) | plan time median [ms] | timeouts | failures |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for key in ORDER + [k for k in rows if k not in ORDER]:
        if key not in rows:
            continue
        rs = rows[key]
        n = len(rs)
        succ = sum(r["outcome"] == "success" for r in rs)
        coll_eps = sum(float(r["collisions"]) > 0 for r in rs)
        events = int(_col(rs, "collisions").sum())
        fault = int(_col(rs, "collisions_at_fault").sum())
        ttg = [float(r["time_to_goal_s"]) for r in rs if r["outcome"] == "success"]
        timeouts = sum(r["outcome"] == "timeout" for r in rs)
        failures = sum(r["outcome"] not in ("success", "collision", "timeout") for r in rs)
        lines.append(f"| {key[0]} | {key[1]} | {n} | {succ}/{n} | {coll_eps} | {events} ({fault}) | "
                     f"{_col(rs, 'personal_time_s').mean():.2f} | {_col(rs, 'intimate_time_s').mean():.2f} | "
                     f"{_col(rs, 'min_clearance_m').mean():.3f} | {np.mean(ttg) if ttg else float('nan'):.1f} | "
                     f"{np.nanmedian(_col(rs, 'plan_time_median_ms')):.2f} | {timeouts} | {failures} |")
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="experiments/summarize_planners.py", description=__doc__.splitlines()[0])
    ap.add_argument("run_dirs", nargs="+", type=Path, metavar="RUN_DIR", help="output directories of socnav run")
    ap.add_argument("--crowd", default=None, metavar="NAME", help="only the episodes of this crowd (default: all)")
    args = ap.parse_args(argv)
    for d in args.run_dirs:
        if not (d / "episodes.csv").is_file():
            ap.error(f"argument RUN_DIR: no episodes.csv in {d}")
    rows = read_rows(args.run_dirs, args.crowd)
    if not rows:
        ap.error(f"argument --crowd: no episodes of crowd '{args.crowd}' in {', '.join(map(str, args.run_dirs))}")
    print("\n".join(summary_table(rows)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
