"""The simulated world: scenarios, geometry, the sonar/laser model, kinematics, the run loop.

Pure numpy; imports nothing else of dynobs (design §2, docs/architecture.md).
"""

from sim.kinematics import (
    UnicycleLimits,
    clip_command,
    integrate_pose,
    odometry_increments,
    pursue_goal,
    wrap_angle,
)
from sim.scenario import (
    ObstacleSpec,
    RobotSpec,
    Scenario,
    ScenarioError,
    SensorSpec,
    load_scenario,
    parse_scenario,
    scenario_to_toml,
)
from sim.sensor import RangeSensor, beam_bearings_rad, wedge_ranges
from sim.simulation import SimSample, Simulation
from sim.world import ObjectState, Scene, World

__all__ = [
    "ObjectState",
    "ObstacleSpec",
    "RangeSensor",
    "RobotSpec",
    "Scenario",
    "ScenarioError",
    "Scene",
    "SensorSpec",
    "SimSample",
    "Simulation",
    "UnicycleLimits",
    "World",
    "beam_bearings_rad",
    "clip_command",
    "integrate_pose",
    "load_scenario",
    "odometry_increments",
    "parse_scenario",
    "pursue_goal",
    "scenario_to_toml",
    "wedge_ranges",
    "wrap_angle",
]
