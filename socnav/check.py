"""Regression suites (`socnav check SUITE`): run a few episodes and compare them with committed expectations.

A suite is a TOML file (scenarios/regression.toml is the smoke suite of CI):

    description = "..."
    golden_dir = "../tests/golden/regression"   # where golden episodes live, relative to the suite file

    [[case]]
    name = "corridor_goal_seek"                 # unique; names the golden files
    scenario = "corridor.toml"                  # relative to the suite file
    planner = "goal_seek"                       # registered name or package.module:Class (default goal_seek)
    predictor = "none"                          # default none
    crowd = ""                                  # default: the scenario's crowd.model
    seeds = [0]                                 # default [0]
    duration = 20.0                             # optional: override the scenario's time limit [s]
    counterfactual = true                       # default true (the ped_* metrics need it)
    golden = true                               # default false: compare the trajectories bit for bit
    [case.expected]                             # optional bands, added to (and overriding) the scenario's
    collisions = [0, 0]                         # [expected] block: column = [lo, hi], inclusive, inf allowed

Checks per (case, seed): the job must not fail (socnav.batch failure column); a golden case's trajectories
(GOLDEN_FIELDS: times, robot and pedestrian states, commands, presence, contacts, planned velocities, outcome)
must equal the golden file GOLDEN_DIR/CASE__seedNNNN.npz exactly; every band must hold (NaN fails a band).
`--update` rewrites the golden files from this run instead of comparing them (bands are still checked).
Errors in the suite file name the file and the key, like scenario files.
"""

from __future__ import annotations

import dataclasses
import io
import math
import os
import time
import tomllib
import types
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from socnav.batch import JobSpec, execute_job, file_sha256
from socnav.episode import Episode
from socnav.metrics import DEFAULT_THRESHOLDS, metric_names
from socnav.scenario import Scenario, load_scenario
from socnav.store import write_atomic

GOLDEN_FIELDS = ("time", "robot_states", "robot_commands", "ped_states", "ped_active", "ped_commands",
                 "ped_spawn_tick", "contacts.tick", "contacts.a", "contacts.b", "contacts.impulse", "plans.velocity",
                 "outcome")
"""Episode fields compared bit for bit in a golden case (dotted: a field of a field)."""

BAND_COLUMNS_EXTRA = ("duration_s", "spawn_delayed", "num_pedestrians")
"""Non-metric columns a band may name."""


class SuiteError(ValueError):
    """A suite file is invalid; the message names the file and the key."""

    def __init__(self, source: str, key: str, message: str) -> None:
        super().__init__(f"{source}: {key}: {message}" if key else f"{source}: {message}")


@dataclass(frozen=True)
class SuiteCase:
    """One case of a suite (see the module docstring); scenario is the resolved path."""

    name: str
    scenario: Path
    planner: str = "goal_seek"
    predictor: str = "none"
    crowd: str = ""
    seeds: tuple[int, ...] = (0,)
    duration: float | None = None
    counterfactual: bool = True
    golden: bool = False
    expected: Mapping[str, tuple[float, float]] = field(default_factory=lambda: types.MappingProxyType({}))


@dataclass(frozen=True)
class Suite:
    source: Path
    description: str
    golden_dir: Path
    cases: tuple[SuiteCase, ...]


_CASE_KEYS = {"name": str, "scenario": str, "planner": str, "predictor": str, "crowd": str, "seeds": list,
              "duration": float, "counterfactual": bool, "golden": bool, "expected": dict}
_TOP_KEYS = {"description": str, "golden_dir": str, "case": list}


def _typed(value: Any, tp: type, source: str, key: str) -> Any:
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise SuiteError(source, key, f"expected a number, got {value!r}")
        return float(value)
    if not isinstance(value, tp) or (tp is not bool and isinstance(value, bool)):
        raise SuiteError(source, key, f"expected {tp.__name__}, got {value!r}")
    return value


def is_suite_file(path: str | os.PathLike[str]) -> bool:
    """True for a TOML file with [[case]] tables and no [robot]: a suite, not a scenario (`socnav run DIR` skips
    these when it expands a directory). An unreadable file is not a suite (the scenario loader reports it)."""
    try:
        table = tomllib.loads(Path(path).read_text())
    except (OSError, tomllib.TOMLDecodeError, UnicodeDecodeError):
        return False
    return "case" in table and "robot" not in table


def load_suite(path: str | os.PathLike[str]) -> Suite:
    """Parse and check a suite file (SuiteError naming the file and key; ScenarioError for a bad scenario)."""
    p = Path(path)
    source = str(path)
    try:
        table = tomllib.loads(p.read_text())
    except OSError as e:
        raise SuiteError(source, "", f"cannot read: {e.strerror}") from None
    except tomllib.TOMLDecodeError as e:
        raise SuiteError(source, "", f"invalid TOML: {e}") from None
    for k, v in table.items():
        if k not in _TOP_KEYS:
            raise SuiteError(source, k, f"unknown key (allowed: {', '.join(_TOP_KEYS)})")
        _typed(v, _TOP_KEYS[k], source, k)
    if not table.get("case"):
        raise SuiteError(source, "case", "a suite needs at least one [[case]]")
    base = p.parent
    cases = []
    names: set[str] = set()
    columns = set(metric_names()) | set(BAND_COLUMNS_EXTRA)
    for i, raw in enumerate(table["case"]):
        at = f"case[{i}]"
        if not isinstance(raw, dict):
            raise SuiteError(source, at, "expected a table")
        for k, v in raw.items():
            if k not in _CASE_KEYS:
                raise SuiteError(source, f"{at}.{k}", f"unknown key (allowed: {', '.join(_CASE_KEYS)})")
            raw[k] = _typed(v, _CASE_KEYS[k], source, f"{at}.{k}")
        for k in ("name", "scenario"):
            if k not in raw:
                raise SuiteError(source, f"{at}.{k}", "missing field")
        if raw["name"] in names:
            raise SuiteError(source, f"{at}.name", f"duplicate case name '{raw['name']}'")
        names.add(raw["name"])
        scen = base / raw["scenario"]
        if not scen.is_file():
            raise SuiteError(source, f"{at}.scenario", f"no such file: {scen}")
        seeds = raw.get("seeds", [0])
        if not seeds or not all(isinstance(s, int) and not isinstance(s, bool) for s in seeds):
            raise SuiteError(source, f"{at}.seeds", f"expected a non-empty array of integers, got {seeds!r}")
        if "duration" in raw and not raw["duration"] > 0:
            raise SuiteError(source, f"{at}.duration", f"must be > 0, got {raw['duration']}")
        bands: dict[str, tuple[float, float]] = {}
        for col, band in raw.get("expected", {}).items():
            key = f"{at}.expected.{col}"
            if col not in columns:
                raise SuiteError(source, key, "unknown column (a metric name or one of "
                                 f"{', '.join(BAND_COLUMNS_EXTRA)})")
            if not (isinstance(band, list) and len(band) == 2):
                raise SuiteError(source, key, f"expected [lo, hi], got {band!r}")
            lo, hi = (_typed(b, float, source, key) for b in band)
            if not lo <= hi:
                raise SuiteError(source, key, f"band must be [lo, hi] with lo <= hi, got {band!r}")
            bands[col] = (lo, hi)
        cases.append(SuiteCase(name=raw["name"], scenario=scen, planner=raw.get("planner", "goal_seek"),
                               predictor=raw.get("predictor", "none"), crowd=raw.get("crowd", ""),
                               seeds=tuple(seeds), duration=raw.get("duration"),
                               counterfactual=raw.get("counterfactual", True), golden=raw.get("golden", False),
                               expected=types.MappingProxyType(bands)))
    golden_dir = Path(os.path.normpath(base / table.get("golden_dir", "golden")))
    return Suite(source=p, description=table.get("description", ""), golden_dir=golden_dir, cases=tuple(cases))


# ----------------------------------------------------------------------------------------------------------------
# Checks
# ----------------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CheckResult:
    """One check of one (case, seed): what was expected, what came out, how far it moved, whether it passed."""

    case: str
    seed: int
    check: str
    expected: str
    got: str
    moved: str
    ok: bool


def golden_arrays(ep: Episode) -> dict[str, np.ndarray]:
    """The GOLDEN_FIELDS of an episode as arrays."""
    out = {}
    for name in GOLDEN_FIELDS:
        value: Any = ep
        for part in name.split("."):
            value = getattr(value, part)
        out[name] = np.asarray(value.value if name == "outcome" else value)
    return out


def golden_path(suite: Suite, case: SuiteCase, seed: int) -> Path:
    return suite.golden_dir / f"{case.name}__seed{seed:04d}.npz"


def write_golden(path: Path, arrays: Mapping[str, np.ndarray]) -> None:
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    write_atomic(path, buf.getvalue())


def _fmt(x: float) -> str:
    return f"{x:.4g}"


def compare_golden(case: str, seed: int, got: Mapping[str, np.ndarray], path: Path) -> list[CheckResult]:
    """Bit-for-bit comparison with a golden file: one failing result per field that moved, else one passing."""
    if not path.is_file():
        return [CheckResult(case, seed, "golden", f"file {path.name}", "missing", "run with --update", False)]
    with np.load(path, allow_pickle=False) as data:
        gold = {k: data[k] for k in data.files}
    out = []
    for name in GOLDEN_FIELDS:
        a, b = got[name], gold.get(name)
        if b is None:
            out.append(CheckResult(case, seed, name, "in the golden file", "absent", "run with --update", False))
        elif a.shape != b.shape:
            out.append(CheckResult(case, seed, name, f"shape {b.shape}", f"shape {a.shape}",
                                   f"{a.shape[0] - b.shape[0]:+d} rows" if a.ndim and b.ndim else "", False))
        elif not np.array_equal(a, b, equal_nan=a.dtype.kind == "f"):
            if a.dtype.kind in "fiu" and a.ndim:
                diff = np.abs(a.astype(float) - b.astype(float))  # same shape
                diff = np.where(np.isnan(diff), np.inf, diff)
                rows = np.flatnonzero(diff.reshape(diff.shape[0], -1).max(axis=1) > 0)
                where = np.unravel_index(int(np.argmax(diff)), diff.shape)
                moved = (f"max |d| {_fmt(float(diff.max()))} at index {tuple(int(i) for i in where)}; "
                         f"first row {rows[0]}")
                out.append(CheckResult(case, seed, name, "bit-identical", f"{rows.size} rows differ", moved, False))
            else:
                out.append(CheckResult(case, seed, name, str(b.tolist() if b.ndim == 0 else b.shape),
                                       str(a.tolist() if a.ndim == 0 else "differs"), "changed", False))
    if not out:
        out.append(CheckResult(case, seed, "golden", "bit-identical", "bit-identical", "", True))
    return out


def check_band(case: str, seed: int, column: str, band: tuple[float, float], value: Any) -> CheckResult:
    lo, hi = band
    expected = f"[{_fmt(lo)}, {_fmt(hi)}]"
    if not isinstance(value, int | float) or math.isnan(value):
        return CheckResult(case, seed, column, expected, str(value), "not a number", False)
    got = _fmt(value)
    if value < lo:
        return CheckResult(case, seed, column, expected, got, f"{_fmt(value - lo)} below lo", False)
    if value > hi:
        return CheckResult(case, seed, column, expected, got, f"+{_fmt(value - hi)} above hi", False)
    return CheckResult(case, seed, column, expected, got, "", True)


def case_scenario(case: SuiteCase) -> Scenario:
    scenario = load_scenario(case.scenario)
    if case.duration is not None:
        scenario = dataclasses.replace(scenario, duration=case.duration)
    return scenario


def run_case(suite: Suite, case: SuiteCase, update: bool = False,
             data_dir: str | os.PathLike[str] | None = None) -> list[CheckResult]:
    """Run every seed of `case` and check it (see the module docstring)."""
    scenario = case_scenario(case)
    bands = dict(scenario.expected) | dict(case.expected)
    sha = file_sha256(case.scenario)
    results: list[CheckResult] = []
    for seed in case.seeds:
        spec = JobSpec(scenario.name, str(case.scenario), sha, case.planner, case.predictor,
                       case.crowd or scenario.crowd.model, seed, case.counterfactual)
        outcome = execute_job(spec, scenario, thresholds=DEFAULT_THRESHOLDS, data_dir=data_dir)
        row = outcome.row
        if row["failure"]:
            results.append(CheckResult(case.name, seed, "job", "no failure", str(row["failure"]), str(row["error"]),
                                       False))
            continue
        if case.golden:
            assert outcome.episode is not None
            got = golden_arrays(outcome.episode)
            path = golden_path(suite, case, seed)
            if update:
                before = compare_golden(case.name, seed, got, path)
                write_golden(path, got)
                changed = [r.check for r in before if not r.ok]
                results.append(CheckResult(case.name, seed, "golden", "updated", path.name,
                                           f"was: {', '.join(changed)}" if changed else "unchanged", True))
            else:
                results.extend(compare_golden(case.name, seed, got, path))
        for column, band in bands.items():
            results.append(check_band(case.name, seed, column, band, row.get(column)))
    return results


def format_table(results: Sequence[CheckResult]) -> str:
    """A plain-text table of check results (case, seed, check, expected, got, moved)."""
    header = ("case", "seed", "check", "expected", "got", "moved")
    body = [(r.case, str(r.seed), r.check, r.expected, r.got, r.moved) for r in results]
    widths = [max(len(h), *(len(row[i]) for row in body)) for i, h in enumerate(header)]
    line = "  ".join(h.ljust(w) for h, w in zip(header, widths, strict=True)).rstrip()
    out = [line, "  ".join("-" * w for w in widths)]
    out += ["  ".join(c.ljust(w) for c, w in zip(row, widths, strict=True)).rstrip() for row in body]
    return "\n".join(out)


@dataclass(frozen=True)
class SuiteReport:
    results: tuple[CheckResult, ...]
    seconds: float

    @property
    def failures(self) -> list[CheckResult]:
        return [r for r in self.results if not r.ok]


def run_suite(suite: Suite, update: bool = False, data_dir: str | os.PathLike[str] | None = None,
              log: Any = None) -> SuiteReport:
    """Run every case; `log(text)` gets one line per case as it finishes."""
    t0 = time.perf_counter()
    results: list[CheckResult] = []
    for case in suite.cases:
        t = time.perf_counter()
        res = run_case(suite, case, update, data_dir)
        results.extend(res)
        if log is not None:
            bad = sum(not r.ok for r in res)
            log(f"{case.name}: {len(case.seeds)} episode(s), {len(res)} checks, "
                f"{'ok' if not bad else f'{bad} FAILED'} ({time.perf_counter() - t:.1f} s)")
    return SuiteReport(tuple(results), time.perf_counter() - t0)


__all__ = ["GOLDEN_FIELDS", "CheckResult", "Suite", "is_suite_file", "SuiteCase", "SuiteError", "SuiteReport",
           "format_table", "load_suite", "run_case", "run_suite"]
