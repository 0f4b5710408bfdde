"""Scenarios: the schema (frozen configuration dataclasses, socnav.scenario.schema), the loader of scenario TOML
files (socnav.scenario.loader, through the one dataclass-from-TOML converter socnav.toml_config), the whole-scenario
checks (socnav.scenario.checks) and the expansion of explicit agents, flows and replay windows into the pedestrians
of an episode (socnav.scenario.pedestrians).

`load_scenario(path)` converts the file into the dataclasses by walking their fields (type hints), so every table
rejects unknown keys, every value is type-checked, and every error names the file and the key path, e.g.
``scenarios/x.toml: pedestrians[2].start: inside wall 'corner_ne'``.

`expand_pedestrians(scenario, rng)` turns explicit agents, flows and a replay window into one fixed set of
`Pedestrians` (arrays, one row per pedestrian of the episode), deterministically from an `np.random.Generator`.

Units: metres, seconds, m/s, m/s^2, kg. Points are (x, y) pairs in the world frame.
"""

from socnav.scenario.checks import (
    check_limits,
    check_scenario_paths,
    check_timestep,
    scenario_paths,
    sink_depth,
    validate_scenario,
)
from socnav.scenario.loader import SHIPPED_SCENARIOS, find_shipped_scenario, load_scenario, shipped_scenario_names
from socnav.scenario.pedestrians import (
    SOURCE_EXPLICIT,
    SOURCE_REPLAY,
    Pedestrians,
    expand_pedestrians,
    expected_presence,
    flow_route,
    resolve_data_dir,
)
from socnav.scenario.schema import (
    ALLOW_INF,
    DT_MAX,
    DT_MIN,
    SPEEDWAY_FRAME_DT,
    TUNNEL_MARGIN,
    Arm,
    Bounds,
    CrowdSpec,
    FlowSpec,
    LimitsSpec,
    MairlCrowdParams,
    PedestrianSpec,
    PhysicsSpec,
    ReplaySpec,
    RobotSpec,
    Scenario,
    ScenarioError,
    SocialForceParams,
    SpeedDistribution,
    Vec2,
    Wall,
    WorldSpec,
)
