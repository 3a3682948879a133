"""An omnidirectional camera rig: six body-fixed cameras on the faces of a cube.

Each camera looks along one body axis (front, left, back, right, up, down; body axes x forward,
y left, z up) with a 90° × 90° field of view on a square sensor (f = W/2 px), so the six
frusta tile the sphere: every direction lies in exactly one face's view (up to the shared
edges). Some commercial airframes carry surround vision for obstacle sensing; this rig stands
for that, at the resolution of the replay's camera per face (W = 640 by default: a 1.4 m airframe
at 50 m spans ≈ 9 px, against ≈ 13 px in the 82.9° gimbal camera).

The rig's frames are also laid side by side in one *atlas* (face k's pixel (u, v) at
(u + k·W, v)), which the crowd's records and metrics read as one wide image.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from testbed.errors import ConfigError
from testbed.sensing.camera import CameraPose, yaw_pitch_rotation

#: (name, yaw, pitch) of each face in the body frame, rad
FACES = (("front", 0.0, 0.0), ("left", math.pi / 2, 0.0), ("back", math.pi, 0.0),
         ("right", -math.pi / 2, 0.0), ("up", 0.0, math.pi / 2), ("down", 0.0, -math.pi / 2))


@dataclasses.dataclass(frozen=True)
class CubeRig:
    """Six cameras of ``size`` × ``size`` px at the body point ``mount`` (3,) m (body axes)."""

    size: int = 640
    mount: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self):
        if isinstance(self.size, bool) or int(self.size) != self.size or self.size < 32:
            raise ConfigError(f"camera rig: face size must be an integer >= 32 px, got "
                              f"{self.size!r}")

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(n for n, _, _ in FACES)

    @property
    def K(self) -> np.ndarray:
        """The faces' common intrinsics (3, 3): f = W/2 (90° across), centre (W−1)/2."""
        f, c = self.size / 2.0, (self.size - 1) / 2.0
        return np.array([[f, 0.0, c], [0.0, f, c], [0.0, 0.0, 1.0]])

    def body_rotations(self) -> list[np.ndarray]:
        """Body←camera rotation (OpenCV camera axes) of each face."""
        return [yaw_pitch_rotation(yaw, pitch) for _, yaw, pitch in FACES]

    def poses(self, position: np.ndarray, R_world_body: np.ndarray) -> list[CameraPose]:
        """Each face's pose for the body at ``position`` (3,) with attitude ``R_world_body``."""
        R = np.asarray(R_world_body, float)
        centre = np.asarray(position, float) + R @ np.asarray(self.mount, float)
        return [CameraPose(centre, R @ Rb) for Rb in self.body_rotations()]

    def atlas_pixels(self, poses: list[CameraPose], points: np.ndarray) -> np.ndarray:
        """Atlas pixel (u + k·W, v) (M, 2) of each world point (M, 3): in the face k whose
        image holds it nearest the image centre; NaN for a point at the rig's centre."""
        pts = np.atleast_2d(np.asarray(points, float))
        out = np.full((len(pts), 2), np.nan)
        best = np.full(len(pts), np.inf)
        K, W = self.K, self.size
        for k, pose in enumerate(poses):
            p = (pts - pose.position) @ pose.rotation
            with np.errstate(divide="ignore", invalid="ignore"):
                uv = (p @ K.T)[:, :2] / p[:, 2:3]
            ok = (p[:, 2] > 0) & (uv >= -0.5).all(axis=1) & (uv <= W - 0.5).all(axis=1)
            off = np.linalg.norm(uv - K[:2, 2], axis=1)
            take = ok & (off < best)
            out[take] = uv[take] + [k * W, 0.0]
            best[take] = off[take]
        return out
