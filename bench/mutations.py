"""Mutation check of the smoke suite: each planted MPC regression must make `socnav check` fail.

    python bench/mutations.py [--suite scenarios/regression.toml] [--out results/bench/mutations.md]

For each mutation (a one-line source edit of socnav/planners/mpc.py, issue 12), the socnav package is copied to a
temporary directory, the edit is applied there (the text must occur exactly once, so a refactoring that removes
it stops this script instead of silently testing nothing) and `python -m socnav.cli check SUITE` runs with that
copy first on PYTHONPATH. The unmutated copy runs first as the control and must pass. Prints one row per run
(exit code, failed checks, which checks failed, seconds) and exits 1 if the control failed or any mutation
survived (the suite passed with it). `.ci/run` runs it after the suite.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
MPC = "socnav/planners/mpc.py"


@dataclass(frozen=True)
class Mutation:
    name: str
    path: str
    old: str
    new: str


MUTATIONS = (
    Mutation("pedestrian radius dropped from the collision constraint (shape kept)", MPC,
             "robot_r + radius[kp] + cfg.safety_margin", "robot_r + 0.0 * radius[kp] + cfg.safety_margin"),
    Mutation("pedestrian radius dropped from the collision constraint (literally)", MPC,
             "robot_r + radius[kp] + cfg.safety_margin", "robot_r + cfg.safety_margin"),
    Mutation("w_tracking 1 -> 0.3", MPC, "w_tracking: float = 1.0", "w_tracking: float = 0.3"),
    Mutation("safety_margin 0.1 -> 0", MPC, "safety_margin: float = 0.1", "safety_margin: float = 0.0"),
)


@dataclass(frozen=True)
class Outcome:
    name: str
    exit_code: int
    failed: int
    total: int
    checks: str
    seconds: float
    output: str


def mutated_copy(dest: Path, mutation: Mutation | None) -> None:
    """dest/socnav: a copy of the package with `mutation` applied (ValueError unless its text occurs once)."""
    shutil.copytree(REPO / "socnav", dest / "socnav", ignore=shutil.ignore_patterns("__pycache__"))
    if mutation is None:
        return
    target = dest / mutation.path
    text = target.read_text()
    if text.count(mutation.old) != 1:
        raise ValueError(f"{mutation.path}: expected exactly one occurrence of {mutation.old!r}, found "
                         f"{text.count(mutation.old)} (update bench/mutations.py after a refactoring)")
    target.write_text(text.replace(mutation.old, mutation.new))


def run_check(suite: Path, mutation: Mutation | None) -> Outcome:
    with tempfile.TemporaryDirectory(prefix="socnav-mutation-") as d:
        mutated_copy(Path(d), mutation)
        env = dict(os.environ, PYTHONPATH=os.pathsep.join([d, str(REPO), os.environ.get("PYTHONPATH", "")]))
        where = subprocess.run([sys.executable, "-c", "import socnav; print(socnav.__file__)"], env=env, cwd=d,
                               capture_output=True, text=True, check=True).stdout.strip()
        if not Path(where).resolve().is_relative_to(Path(d).resolve()):
            raise RuntimeError(f"the mutated copy is not the socnav that runs ({where}): check PYTHONPATH")
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, "-m", "socnav.cli", "check", str(suite)], env=env, cwd=d,
                              capture_output=True, text=True, timeout=600)
        seconds = time.perf_counter() - t0
    out = proc.stdout + proc.stderr
    m = re.search(r"(\d+) of (\d+) checks FAILED", out)
    failed, total = (int(m.group(1)), int(m.group(2))) if m else (0, 0)
    if not m and (m2 := re.search(r"all (\d+) checks passed", out)):
        total = int(m2.group(1))
    table = out.split("checks FAILED", 1)[-1] if m else ""
    kinds = Counter(line.split()[2] for line in table.splitlines()
                    if len(line.split()) > 2 and line.split()[1].isdigit())
    checks = ", ".join(f"{k} x{n}" for k, n in sorted(kinds.items())) if kinds else "-"
    return Outcome(mutation.name if mutation else "none (control)", proc.returncode, failed, total, checks, seconds,
                   out)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--suite", default=str(REPO / "scenarios" / "regression.toml"), help="suite TOML file")
    parser.add_argument("--out", default=None, help="also write the table to this Markdown file")
    parser.add_argument("--verbose", action="store_true", help="print each run's output")
    args = parser.parse_args(argv)
    suite = Path(args.suite).resolve()
    outcomes = [run_check(suite, m) for m in (None, *MUTATIONS)]
    rows = ["| mutation | exit code | failed checks | failing check kinds | verdict | s |", "|---|---|---|---|---|---|"]
    bad = []
    for i, o in enumerate(outcomes):
        if i == 0:
            verdict = "passes (as it must)" if o.exit_code == 0 else "FAILED: the unmutated suite must pass"
            ok = o.exit_code == 0
        else:
            ok = o.exit_code == 1 and o.failed > 0
            verdict = "caught" if ok else "SURVIVED: the suite passed with it"
        if not ok:
            bad.append(o)
        rows.append(f"| {o.name} | {o.exit_code} | {o.failed} of {o.total} | {o.checks} | {verdict} | "
                    f"{o.seconds:.1f} |")
        if args.verbose:
            print(o.output)
    command = "python bench/mutations.py" + (f" --suite {args.suite}" if args.suite != parser.get_default("suite")
                                             else "")
    text = "\n".join([f"# Mutations of the MPC against `socnav check {os.path.relpath(suite, REPO)}`", "",
                      f"Command: `{command}`", "", *rows, ""])
    print(text)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(text)
    for o in bad:
        print(f"--- output of '{o.name}':\n{o.output}", file=sys.stderr)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
