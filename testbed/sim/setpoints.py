"""Time-parametrised trajectories of setpoints, the contract between trajectories and control.

A trajectory is anything with ``sample(t) -> Setpoint`` and a ``duration``. The controller
tracks position with velocity and acceleration feed-forward, and the yaw angle.
"""

from __future__ import annotations

import dataclasses
from typing import Protocol

import numpy as np


@dataclasses.dataclass(frozen=True)
class Setpoint:
    """Desired state at one instant.

    ENU position (m), velocity (m/s), acceleration (m/s²), yaw (rad, CCW from east).
    """

    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    yaw: float = 0.0


class Trajectory(Protocol):
    """A time-parametrised trajectory; ``sample`` holds the last point after ``duration``."""

    duration: float

    def sample(self, t: float) -> Setpoint: ...


@dataclasses.dataclass(frozen=True)
class HoldSetpoint:
    """Hold a fixed position and yaw forever (hover)."""

    position: tuple[float, float, float]
    yaw: float = 0.0
    duration: float = float("inf")

    def sample(self, t: float) -> Setpoint:
        z = np.zeros(3)
        return Setpoint(np.asarray(self.position, dtype=float), z, z.copy(), self.yaw)
