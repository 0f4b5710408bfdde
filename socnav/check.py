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
    golden = true                               # default false: compare the trajectories with the golden file
    [case.expected]                             # optional bands, added to (and overriding) the scenario's
    collisions = [0, 0]                         # [expected] block: column = [lo, hi], inclusive, inf allowed

Checks per (case, seed): the job must not fail (socnav.batch failure column); a golden case's trajectories
(GOLDEN_FIELDS: times, robot and pedestrian states, commands, presence, contacts, planned velocities, outcome)
must match the golden file GOLDEN_DIR/CASE__seedNNNN.npz within GOLDEN_TOLERANCES; every band must hold (NaN fails
a band; an edge is widened by BAND_RTOL so that rounding, e.g. a path efficiency of 1 + 2.2e-16, is no failure).

Why a tolerance and not bit for bit: the same code and inputs give bit-identical episodes on one machine (tested:
two processes; serial, process pool and Dask runs), but another CPU or BLAS build may reassociate floating-point
sums (measured: 2.2e-16 in the corridor goldens on another x86-64 CPU with the same numpy). The tolerances of
GOLDEN_TOLERANCES are far above that and far below any change of the simulation, planner or crowd (a change of
behaviour moves positions by millimetres or more). Integer and categorical fields (presence, spawn ticks, contact
ticks and bodies, outcome) must match exactly.

`--update` rewrites the golden files that are missing or moved beyond the tolerance (a file within the tolerance
is left as it is, so an update on another machine does not churn the repository); bands are still checked.
Errors in the suite file, and in the scenario files it names, are SuiteError / ScenarioError naming the file and
the key; a case name must be a plain file stem (no path), so no golden file is ever written outside golden_dir.
"""

from __future__ import annotations

import dataclasses
import io
import math
import os
import re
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
from socnav.scenario import Scenario, ScenarioError, load_scenario
from socnav.store import write_atomic
from socnav.toml_config import ALLOW_INF, ConfigError, build_dataclass, read_toml, require

GOLDEN_FIELDS = ("time", "robot_states", "robot_commands", "ped_states", "ped_active", "ped_commands",
                 "ped_spawn_tick", "contacts.tick", "contacts.a", "contacts.b", "contacts.impulse", "plans.velocity",
                 "outcome")
"""Episode fields compared with the golden file in a golden case (dotted: a field of a field)."""


@dataclass(frozen=True)
class Tolerance:
    """|got - golden| <= atol + rtol * |golden|, elementwise (numpy.isclose); atol = rtol = 0 means exact."""

    atol: float
    rtol: float

    @property
    def exact(self) -> bool:
        return self.atol == 0.0 and self.rtol == 0.0


GOLDEN_TOLERANCES: Mapping[str, Tolerance] = types.MappingProxyType({
    # states [s, m, m/s]: times, robot and pedestrian states (px, py, vx, vy), planned velocities
    "time": Tolerance(1e-9, 1e-9),
    "robot_states": Tolerance(1e-6, 1e-6),
    "ped_states": Tolerance(1e-6, 1e-6),
    "plans.velocity": Tolerance(1e-6, 1e-6),
    # commands [m/s]: desired velocities
    "robot_commands": Tolerance(1e-6, 1e-6),
    "ped_commands": Tolerance(1e-6, 1e-6),
    # contacts: which bodies touched at which tick exactly; impulses [N s]
    "contacts.tick": Tolerance(0.0, 0.0),
    "contacts.a": Tolerance(0.0, 0.0),
    "contacts.b": Tolerance(0.0, 0.0),
    "contacts.impulse": Tolerance(1e-6, 1e-6),
    # presence and outcome: exact
    "ped_active": Tolerance(0.0, 0.0),
    "ped_spawn_tick": Tolerance(0.0, 0.0),
    "outcome": Tolerance(0.0, 0.0),
})
"""Per golden field: how far it may move across machines. States and commands: 1 micrometre (per m/s) absolute
plus 1e-6 relative, about 1e9 times the cross-CPU rounding seen (2.2e-16) and a thousand times below the smallest
behavioural change the suite should see (millimetres)."""

BAND_RTOL = 1e-9
"""A band edge is widened by BAND_RTOL * max(1, |edge|): values equal to an edge up to rounding pass."""

CASE_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._+-]*")
"""A case name: a plain file stem (it names the golden files), no path separators, not starting with a dot."""

BAND_COLUMNS_EXTRA = ("duration_s", "spawn_delayed", "num_pedestrians")
"""Non-metric columns a band may name."""


class SuiteError(ConfigError):
    """A suite file is invalid; the message names the file and the key."""


@dataclass(frozen=True)
class SuiteCase:
    """One [[case]] of a suite (see the module docstring), parsed by socnav.toml_config (the scenario files'
    converter); load_suite resolves `scenario` against the suite file's directory."""

    name: str
    scenario: str
    """Scenario file: relative to the suite file as written; the resolved path once loaded."""
    planner: str = "goal_seek"
    predictor: str = "none"
    crowd: str = ""
    seeds: tuple[int, ...] = (0,)
    duration: float | None = None
    counterfactual: bool = True
    golden: bool = False
    expected: Mapping[str, tuple[float, float]] = field(default_factory=lambda: types.MappingProxyType({}),
                                                        metadata=ALLOW_INF)

    def __post_init__(self) -> None:
        require(bool(CASE_NAME.fullmatch(self.name)), "name", "must be a plain name of letters, digits and ._+- (it "
                f"names the golden files), got {self.name!r}")
        require(len(self.seeds) >= 1, "seeds", "must list at least one seed")
        require(all(s >= 0 for s in self.seeds) and len(set(self.seeds)) == len(self.seeds), "seeds",
                f"seeds must be distinct and >= 0, got {list(self.seeds)}")
        require(self.duration is None or self.duration > 0, "duration", f"must be > 0, got {self.duration}")
        for col, (lo, hi) in self.expected.items():
            require(lo < math.inf and hi > -math.inf, f"expected.{col}",
                    f"band edges must be numbers (lo < inf, hi > -inf), got {[lo, hi]}")
            require(lo <= hi, f"expected.{col}", f"band must be [lo, hi] with lo <= hi, got {[lo, hi]}")


@dataclass(frozen=True)
class SuiteTable:
    """A suite file as written."""

    case: tuple[SuiteCase, ...] = ()
    description: str = ""
    golden_dir: str = "golden"
    """Where golden episodes live, relative to the suite file."""

    def __post_init__(self) -> None:
        require(len(self.case) >= 1, "case", "a suite needs at least one [[case]]")


@dataclass(frozen=True)
class Suite:
    source: Path
    description: str
    golden_dir: Path
    cases: tuple[SuiteCase, ...]


def _planner_error(name: str) -> str:
    """Why `name` is not a planner (a registered name or a package.module:Class plug-in), or ''."""
    from socnav.planners import is_plugin, planner_names

    if is_plugin(name) or name in planner_names():
        return ""
    return f"unknown planner '{name}' (registered: {', '.join(planner_names())}; or a plug-in package.module:Class)"


def _predictor_error(name: str) -> str:
    from socnav.predictors import forecaster_error

    return forecaster_error(name)


def _crowd_error(name: str) -> str:
    from socnav.crowds import crowd_error

    return crowd_error(name)


def is_suite_file(path: str | os.PathLike[str]) -> bool:
    """True for a TOML file with [[case]] tables and no [robot]: a suite, not a scenario (`socnav run DIR` skips
    these when it expands a directory). An unreadable file is not a suite (the scenario loader reports it)."""
    try:
        table = tomllib.loads(Path(path).read_text())
    except (OSError, tomllib.TOMLDecodeError, UnicodeDecodeError):
        return False
    return "case" in table and "robot" not in table


def load_suite(path: str | os.PathLike[str]) -> Suite:
    """Parse and check a suite file with the scenario files' converter (socnav.toml_config): SuiteError naming the
    file and the key, also for a case whose scenario file is invalid (the scenario's own error is quoted)."""
    p = Path(path)
    source = str(path)
    table = build_dataclass(SuiteTable, read_toml(p, SuiteError), source, error=SuiteError)
    base = p.parent
    cases = []
    names: set[str] = set()
    columns = set(metric_names()) | set(BAND_COLUMNS_EXTRA)
    for i, raw in enumerate(table.case):
        at = f"case[{i}]"
        if raw.name in names:
            raise SuiteError(source, f"{at}.name", f"duplicate case name '{raw.name}'")
        names.add(raw.name)
        scen = base / raw.scenario
        if not scen.is_file():
            raise SuiteError(source, f"{at}.scenario", f"no such file: {scen}")
        try:
            scenario = load_scenario(scen)
        except ScenarioError as e:
            raise SuiteError(source, f"{at}.scenario", str(e)) from None
        for k, check_name in (("planner", _planner_error), ("predictor", _predictor_error), ("crowd", _crowd_error)):
            why = check_name(getattr(raw, k)) if getattr(raw, k) else ""
            if why:
                raise SuiteError(source, f"{at}.{k}", why)
        if raw.duration is not None:
            try:  # the override must make a valid scenario too (e.g. a whole number of ticks)
                dataclasses.replace(scenario, duration=raw.duration)
            except (ScenarioError, ValueError) as e:
                raise SuiteError(source, f"{at}.duration", str(e)) from None
        for col in raw.expected:
            if col not in columns:
                raise SuiteError(source, f"{at}.expected.{col}", "unknown column (a metric name or one of "
                                 f"{', '.join(BAND_COLUMNS_EXTRA)})")
        cases.append(dataclasses.replace(raw, scenario=str(scen)))
    golden_dir = Path(os.path.normpath(base / table.golden_dir))
    if golden_dir.exists() and not golden_dir.is_dir():
        raise SuiteError(source, "golden_dir", f"not a directory: {golden_dir}")
    return Suite(source=p, description=table.description, golden_dir=golden_dir, cases=tuple(cases))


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
    """GOLDEN_DIR/CASE__seedNNNN.npz; ValueError if that would lie outside golden_dir (load_suite already rejects
    case names that are paths; this guards suites built in code)."""
    if not CASE_NAME.fullmatch(case.name):
        raise ValueError(f"case name {case.name!r} is not a plain name (it names the golden files)")
    path = suite.golden_dir / f"{case.name}__seed{seed:04d}.npz"
    if not path.resolve().is_relative_to(suite.golden_dir.resolve()):
        raise ValueError(f"golden file {path} lies outside golden_dir {suite.golden_dir}")
    return path


def write_golden(path: Path, arrays: Mapping[str, np.ndarray]) -> None:
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    write_atomic(path, buf.getvalue())


def _fmt(x: float) -> str:
    return f"{x:.4g}"


def _tolerance_text(tol: Tolerance) -> str:
    return "exact" if tol.exact else f"within {_fmt(tol.atol)} + {_fmt(tol.rtol)} |golden|"


def compare_golden(case: str, seed: int, got: Mapping[str, np.ndarray], path: Path,
                   tolerances: Mapping[str, Tolerance] = GOLDEN_TOLERANCES) -> list[CheckResult]:
    """Compare with a golden file within `tolerances` (per field, see GOLDEN_TOLERANCES): one failing result per
    field that moved beyond its tolerance, else one passing result saying whether the episode was bit-identical
    or how far it moved within the tolerance."""
    if not path.is_file():
        return [CheckResult(case, seed, "golden", f"file {path.name}", "missing", "run with --update", False)]
    with np.load(path, allow_pickle=False) as data:
        gold = {k: data[k] for k in data.files}
    out = []
    largest = 0.0  # the largest difference that was within tolerance
    for name in GOLDEN_FIELDS:
        a, b = got[name], gold.get(name)
        tol = tolerances[name]
        if b is None:
            out.append(CheckResult(case, seed, name, "in the golden file", "absent", "run with --update", False))
        elif a.shape != b.shape:
            out.append(CheckResult(case, seed, name, f"shape {b.shape}", f"shape {a.shape}",
                                   f"{a.shape[0] - b.shape[0]:+d} rows" if a.ndim and b.ndim else "", False))
        elif np.array_equal(a, b, equal_nan=a.dtype.kind == "f"):
            continue
        elif a.dtype.kind in "fiub" and b.dtype.kind in "fiub" and a.ndim:
            af, bf = a.astype(float), b.astype(float)
            diff = np.abs(af - bf)  # (same shape)
            both_nan = np.isnan(af) & np.isnan(bf)
            ok = both_nan | (diff <= tol.atol + tol.rtol * np.abs(bf))
            diff = np.where(both_nan, 0.0, np.where(np.isnan(diff), np.inf, diff))
            if ok.all():
                largest = max(largest, float(diff.max()))
                continue
            bad = ~ok
            rows = np.flatnonzero(bad.reshape(bad.shape[0], -1).any(axis=1))
            where = np.unravel_index(int(np.argmax(np.where(bad, diff, -1.0))), diff.shape)
            moved = (f"max |d| {_fmt(float(diff[bad].max()))} at index {tuple(int(i) for i in where)}; "
                     f"first row {rows[0]}")
            out.append(CheckResult(case, seed, name, _tolerance_text(tol), f"{rows.size} rows differ", moved, False))
        else:
            out.append(CheckResult(case, seed, name, str(b.tolist() if b.ndim == 0 else b.shape),
                                   str(a.tolist() if a.ndim == 0 else "differs"), "changed", False))
    if not out:
        same = largest == 0.0
        out.append(CheckResult(case, seed, "golden", "within tolerance", "bit-identical" if same else
                               "within tolerance", "" if same else f"max |d| {_fmt(largest)}", True))
    return out


def check_band(case: str, seed: int, column: str, band: tuple[float, float], value: Any,
               rtol: float = BAND_RTOL) -> CheckResult:
    """lo <= value <= hi, each edge widened by rtol * max(1, |edge|) (rounding is no failure); NaN fails."""
    lo, hi = band
    expected = f"[{_fmt(lo)}, {_fmt(hi)}]"
    if isinstance(value, bool) or not isinstance(value, int | float) or math.isnan(value):
        return CheckResult(case, seed, column, expected, str(value), "not a number", False)
    got = _fmt(value)
    slack_lo = rtol * max(1.0, abs(lo)) if math.isfinite(lo) else 0.0
    slack_hi = rtol * max(1.0, abs(hi)) if math.isfinite(hi) else 0.0
    if value < lo - slack_lo:
        return CheckResult(case, seed, column, expected, got, f"{_fmt(value - lo)} below lo", False)
    if value > hi + slack_hi:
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
                changed = [r.check for r in before if not r.ok]
                if changed:  # missing or moved beyond the tolerance
                    write_golden(path, got)
                results.append(CheckResult(case.name, seed, "golden", "updated" if changed else "kept", path.name,
                                           f"was: {', '.join(changed)}" if changed else before[0].got, True))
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


__all__ = ["BAND_RTOL", "GOLDEN_FIELDS", "GOLDEN_TOLERANCES", "CheckResult", "Suite", "SuiteCase", "SuiteError",
           "SuiteReport", "Tolerance", "format_table", "is_suite_file", "load_suite", "run_case", "run_suite"]
