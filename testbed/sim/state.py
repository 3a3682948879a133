"""Typed records that cross module boundaries: a vehicle's kinematic state.

Frames: positions and velocities in the world ENU frame (m, m/s); the attitude quaternion is
PyBullet's (x, y, z, w) order and rotates body FLU vectors into ENU; angular velocity in ENU
(rad/s).
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.spatial.transform import Rotation


@dataclasses.dataclass(frozen=True)
class VehicleState:
    """Ground-truth state of one vehicle at time ``t`` (s)."""

    name: str
    t: float
    position: np.ndarray  # (3,) m, ENU
    velocity: np.ndarray  # (3,) m/s, ENU
    quaternion: np.ndarray  # (4,) x, y, z, w; body FLU → ENU
    angular_velocity: np.ndarray  # (3,) rad/s, ENU

    @property
    def rotation(self) -> Rotation:
        """Body-to-world rotation."""
        return Rotation.from_quat(self.quaternion)

    @property
    def yaw(self) -> float:
        """Heading of the body x axis, counter-clockwise from east (rad)."""
        fwd = self.rotation.apply([1.0, 0.0, 0.0])
        return float(np.arctan2(fwd[1], fwd[0]))
