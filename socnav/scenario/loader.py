"""load_scenario: a scenario TOML file -> a validated, frozen Scenario (through socnav.toml_config, the one
dataclass-from-TOML converter, which the check suites reuse)."""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

from socnav.scenario.checks import validate_scenario
from socnav.scenario.schema import Scenario, ScenarioError
from socnav.toml_config import build_dataclass, read_toml


def load_scenario(path: str | os.PathLike[str]) -> Scenario:
    """Parse a scenario TOML file into a validated, frozen `Scenario`.

    Raises ScenarioError naming the file and the key path for unreadable TOML, unknown keys, wrong types, missing
    fields, non-finite numbers (inf only where a field allows it: ALLOW_INF), bad values, a dt outside
    [DT_MIN, DT_MAX] or one at which bodies can pass through walls or each other (check_timestep), a duration that is
    not a whole number of ticks, the caps of [limits] (check_limits), unknown arms, starts or goals inside (or within
    a radius of) a wall, and overlapping agents. The paths the file names are checked separately, by
    check_scenario_paths (the command line does it unless --allow-outside-paths).
    """
    p = Path(path)
    source = str(path)
    table = read_toml(p, ScenarioError)
    scenario = build_dataclass(Scenario, table, source, error=ScenarioError)
    scenario = dataclasses.replace(scenario, name=scenario.name or p.stem, source=source)
    validate_scenario(scenario)
    return scenario




SHIPPED_SCENARIOS = Path(__file__).resolve().parents[1] / "scenario_files"
"""The scenario files shipped with the package (the repository's scenarios/ folder, installed with the wheel)."""


def find_shipped_scenario(name: str) -> Path | None:
    """The shipped scenario file called `name` (its file stem or its scenario name, e.g. 'intersection_wes' or
    'frontal_approach'; 'francis/frontal_approach' also works), or None."""
    if not SHIPPED_SCENARIOS.is_dir() or not name or ".." in Path(name).parts or Path(name).is_absolute():
        return None
    direct = SHIPPED_SCENARIOS / f"{name}.toml"
    if direct.is_file():
        return direct
    for path in sorted(SHIPPED_SCENARIOS.rglob("*.toml")):
        if path.stem == name:
            return path
    return None


def shipped_scenario_names() -> list[str]:
    """Stems of the shipped scenario files (suite files included), relative to the shipped folder."""
    if not SHIPPED_SCENARIOS.is_dir():
        return []
    return sorted(str(p.relative_to(SHIPPED_SCENARIOS).with_suffix("")) for p in SHIPPED_SCENARIOS.rglob("*.toml"))
