"""Reference trajectories that implement :class:`testbed.sim.setpoints.Trajectory`.

- :mod:`~testbed.sim.trajectories.profiles` — smooth scalar ramps (quintic smootherstep, minimum
  jerk).
- :mod:`~testbed.sim.trajectories.paper` — the paper's M300 / ZF-F1200 real-world scenario (§IV-A).
- :mod:`~testbed.sim.trajectories.waypoints` — time-parametrised waypoint lists (quintic segments).
- :mod:`~testbed.sim.trajectories.recorded` — recorded flights imported from CSV (cubic splines).
"""

from testbed.sim.trajectories.paper import (
    PaperScenarioConfig,
    RampedVelocityTrajectory,
    ScenarioTrial,
    ScenarioVehicle,
    paper_scenario,
    paper_trial,
)
from testbed.sim.trajectories.recorded import RecordedTrajectory, load_csv_trajectory
from testbed.sim.trajectories.waypoints import WaypointTrajectory

__all__ = [
    "PaperScenarioConfig",
    "RampedVelocityTrajectory",
    "RecordedTrajectory",
    "ScenarioTrial",
    "ScenarioVehicle",
    "WaypointTrajectory",
    "load_csv_trajectory",
    "paper_scenario",
    "paper_trial",
]
