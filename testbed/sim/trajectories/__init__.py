"""Reference trajectories that implement :class:`testbed.sim.setpoints.Trajectory`.

- :mod:`~testbed.sim.trajectories.profiles` — smooth scalar ramps (quintic smootherstep, minimum
  jerk).
- :mod:`~testbed.sim.trajectories.paper` — the paper's M300 / ZF-F1200 real-world scenario (§IV-A).
- :mod:`~testbed.sim.trajectories.waypoints` — time-parametrised waypoint lists (quintic segments).
- :mod:`~testbed.sim.trajectories.recorded` — recorded flights imported from CSV (cubic splines).
- :mod:`~testbed.sim.trajectories.importers` — flight logs of other formats (DJI Airdata, ROS
  pose CSV, PX4 ULog), placed through a geodetic origin and aligned in time.
"""

from testbed.sim.trajectories.importers import (
    FlightLog,
    align_logs,
    detect_format,
    load_flight_logs,
)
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
    "FlightLog",
    "PaperScenarioConfig",
    "RampedVelocityTrajectory",
    "RecordedTrajectory",
    "ScenarioTrial",
    "ScenarioVehicle",
    "WaypointTrajectory",
    "align_logs",
    "detect_format",
    "load_csv_trajectory",
    "load_flight_logs",
    "paper_scenario",
    "paper_trial",
]
