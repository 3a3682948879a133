"""Time-parametrised reference trajectories, the contract between trajectories and control.

A reference is anything with ``sample(t) -> ReferencePoint`` and a ``duration``. The controller
tracks position with velocity and acceleration feed-forward, and the yaw angle.
"""

from __future__ import annotations

import dataclasses
from typing import Protocol

import numpy as np


@dataclasses.dataclass(frozen=True)
class ReferencePoint:
    """Desired state at one instant.

    ENU position (m), velocity (m/s), acceleration (m/s²), yaw (rad, CCW from east).
    """

    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    yaw: float = 0.0


class Reference(Protocol):
    """A time-parametrised trajectory; ``sample`` holds the last point after ``duration``."""

    duration: float

    def sample(self, t: float) -> ReferencePoint: ...


@dataclasses.dataclass(frozen=True)
class HoldReference:
    """Hold a fixed position and yaw forever (hover)."""

    position: tuple[float, float, float]
    yaw: float = 0.0
    duration: float = float("inf")

    def sample(self, t: float) -> ReferencePoint:
        z = np.zeros(3)
        return ReferencePoint(np.asarray(self.position, dtype=float), z, z.copy(), self.yaw)
