"""Robot planners: the Planner protocol, a registry by name, and the built-in planners.

Registered: `mpc` (chance-constrained MPC), `mpc_ia` (the same, interaction-aware: two plan -> conditioned
forecast -> plan iterations per tick, socnav.planners.mpc.react), `dwa` (dynamic window), `orca` (the robot as
an ORCA agent), `social_force`, `goal_seek`, and for each of them `cbf+NAME`: the planner NAME behind the
control-barrier-function safety filter (socnav.planners.cbf; `+` keeps it apart from the `package.module:Class`
plug-in syntax; a plug-in is wrapped in Python with `CBFSafetyFilter(planner)`).
"""

from socnav.planners.base import (
    PLANNERS,
    Planner,
    is_plugin,
    load_planner_factory,
    make_planner,
    planner_names,
    register_planner,
)
from socnav.planners.cbf import CBF_PREFIX, CBFConfig, CBFSafetyFilter
from socnav.planners.dwa import DWAConfig, DWAPlanner
from socnav.planners.goal_seek import GoalSeek
from socnav.planners.mpc import MPCConfig, MPCPlanner
from socnav.planners.orca import ORCAPlanner, ORCAPlannerConfig
from socnav.planners.social_force import SocialForcePlanner, SocialForcePlannerConfig

_BUILTIN = {"goal_seek": GoalSeek, "mpc": MPCPlanner, "social_force": SocialForcePlanner, "dwa": DWAPlanner,
            "orca": ORCAPlanner}

def _mpc_ia() -> MPCPlanner:
    """`mpc_ia`: the interaction-aware MPC (plan -> forecast conditioned on the plan -> plan, twice per tick)."""
    return MPCPlanner(MPCConfig(interaction_iterations=2))


_BUILTIN["mpc_ia"] = _mpc_ia
for _name, _factory in _BUILTIN.items():
    register_planner(_name, _factory)
    register_planner(CBF_PREFIX + _name, lambda _f=_factory: CBFSafetyFilter(_f()))

__all__ = ["CBF_PREFIX", "PLANNERS", "CBFConfig", "CBFSafetyFilter", "DWAConfig", "DWAPlanner", "GoalSeek",
           "MPCConfig", "MPCPlanner", "ORCAPlanner", "ORCAPlannerConfig", "Planner", "SocialForcePlanner",
           "SocialForcePlannerConfig", "is_plugin", "load_planner_factory", "make_planner", "planner_names",
           "register_planner"]
