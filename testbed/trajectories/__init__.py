"""Reference trajectories that implement :class:`testbed.reference.Reference`.

- :mod:`~testbed.trajectories.profiles` — smooth scalar ramps (quintic smootherstep, minimum jerk).
- :mod:`~testbed.trajectories.paper` — the paper's M300 / ZF-F1200 real-world scenario (§IV-A).
- :mod:`~testbed.trajectories.waypoints` — time-parametrised waypoint lists (quintic segments).
- :mod:`~testbed.trajectories.recorded` — recorded flights imported from CSV (cubic splines).
"""

from testbed.trajectories.paper import (
    PaperScenarioConfig,
    RampedVelocityReference,
    ScenarioTrial,
    ScenarioVehicle,
    paper_scenario,
    paper_trial,
)
from testbed.trajectories.recorded import RecordedTrajectory, load_csv_trajectory
from testbed.trajectories.waypoints import WaypointTrajectory

__all__ = [
    "PaperScenarioConfig",
    "RampedVelocityReference",
    "RecordedTrajectory",
    "ScenarioTrial",
    "ScenarioVehicle",
    "WaypointTrajectory",
    "load_csv_trajectory",
    "paper_scenario",
    "paper_trial",
]
