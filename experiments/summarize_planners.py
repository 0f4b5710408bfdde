"""Summarize the planner comparison runs into the table of results/planners/README.md.

    python results/planners/summarize.py RUN_DIR... > table.md

Reads each RUN_DIR/episodes.csv and groups rows by (planner, predictor).
"""

import csv
import sys
from collections import defaultdict

import numpy as np

rows = defaultdict(list)
for d in sys.argv[1:]:
    with open(f"{d}/episodes.csv") as f:
        for r in csv.DictReader(f):
            rows[(r["planner"], r["predictor"])].append(r)


def col(rs, name):
    return np.array([float(r[name]) for r in rs])


print("| planner | predictor | episodes | success | collision episodes | collision events (at fault) | "
      "personal-zone time [s] mean | intimate-zone time [s] mean | min clearance [m] mean | "
      "time to goal [s] mean (successes) | plan time median [ms] |")
print("|---|---|---|---|---|---|---|---|---|---|---|")
order = [("mpc", "mairl"), ("mpc", "cv"), ("mpc", "none"), ("goal_seek", "none")]
for key in order + [k for k in rows if k not in order]:
    if key not in rows:
        continue
    rs = rows[key]
    n = len(rs)
    outcome = [r["outcome"] for r in rs]
    succ = sum(o == "success" for o in outcome)
    coll_eps = sum(float(r["collisions"]) > 0 for r in rs)
    events = int(col(rs, "collisions").sum())
    fault = int(col(rs, "collisions_at_fault").sum())
    ttg = [float(r["time_to_goal_s"]) for r in rs if r["outcome"] == "success"]
    print(f"| {key[0]} | {key[1]} | {n} | {succ}/{n} | {coll_eps} | {events} ({fault}) | "
          f"{col(rs, 'personal_time_s').mean():.2f} | {col(rs, 'intimate_time_s').mean():.2f} | "
          f"{col(rs, 'min_clearance_m').mean():.3f} | {np.mean(ttg) if ttg else float('nan'):.1f} | "
          f"{np.nanmedian(col(rs, 'plan_time_median_ms')):.2f} |")
