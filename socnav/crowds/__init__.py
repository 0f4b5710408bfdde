"""Pedestrian controllers: the CrowdModel protocol and registry (socnav.crowds.base), one module per model.

Baselines:
- `social_force` (socnav.crowds.social_force): radius-aware Helbing-Molnar (goal attraction with relaxation time;
  exponential repulsion in surface distance from pedestrians, walls and the robot, the robot's scaled by
  robot_visibility).
- `cv` (socnav.crowds.cv): straight toward the current route target at the preferred speed, non-reactive.
- `orca` (socnav.crowds.orca): optimal reciprocal collision avoidance (socnav.orca, van den Berg et al. 2011), the
  robot a non-reactive neighbour when visible.
- `replay` (socnav.crowds.replay): follows recorded Speedway tracks (needs a scenario with [replay]), non-reactive.

The game crowd:
- `mairl` (socnav.crowds.mairl): receding-horizon max-ent dynamic games over groups of neighbours (and the robot),
  weights per pedestrian from the learned population, actions sampled from the Gaussian feedback policies.

A crowd model of your own is a class with `reset(scenario, pedestrians, rng)` and `act(world, robot, rng)`, given
by module path (`--crowd my_crowds:Polite`) or registered with `register_crowd`.
"""

from socnav.crowds.base import (
    CROWDS,
    CrowdModel,
    RouteFollower,
    active_col,
    crowd_error,
    crowd_names,
    make_crowd,
    register_crowd,
    unit,
)
from socnav.crowds.cv import ConstantVelocityCrowd
from socnav.crowds.mairl import (
    ARRIVAL_DISTANCE,
    ROBOT_EFFORT_FACTOR,
    MairlCrowd,
    MairlCrowdStats,
    NeighbourGroup,
    closest_approach,
    equilibrium_lookahead_time,
    group_neighbours,
    load_weight_population,
    route_lookahead,
)
from socnav.crowds.orca import OrcaCrowd, OrcaCrowdParams
from socnav.crowds.replay import ReplayCrowd
from socnav.crowds.social_force import SocialForceCrowd, social_force_acceleration

register_crowd("social_force", SocialForceCrowd)
register_crowd("cv", ConstantVelocityCrowd)
register_crowd("replay", ReplayCrowd)
register_crowd("mairl", MairlCrowd)
register_crowd("orca", OrcaCrowd)
