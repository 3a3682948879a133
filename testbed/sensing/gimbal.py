"""A gimbal camera mounted on a vehicle: pointing modes, stabilisation, limits.

What the gimbal models (an ideal three-axis stabilised gimbal such as the DJI Zenmuse H20's):

- The camera's optical centre sits at ``mount_offset`` (body FLU, m) from the vehicle's base
  origin and moves rigidly with the body.
- ``stabilised=True`` (default): body roll and pitch are compensated completely and instantly —
  the image x axis stays level and the camera pitch is relative to the local horizontal. Only the
  body's heading (yaw of its x axis) carries over, in ``"fixed"`` mode. ``stabilised=False``: the
  camera is strapped to the body (its angles are relative to the body axes; roll and pitch of the
  body tilt the image).
- Modes: ``"fixed"`` — yaw offset from the vehicle heading and pitch (+ up) held constant;
  ``"look_at"`` — points the optical axis at a target (a participant name, a PyBullet body id, or
  an ENU point) every frame, independent of the vehicle heading.
- Pitch is clamped to [pitch_min_deg, pitch_max_deg]; defaults −90°…+30°, the H20's controllable
  tilt range (DJI spec sheet). Pan is unlimited (the H20's ±320° pan stop is not modelled).
- Not modelled: gimbal dynamics and lag, pointing jitter, lens distortion, rolling shutter.

``hide_host=True`` (default; an assumption) leaves the host airframe out of its own images: the
paper's M300 films the ZF-F1200 *behind* it, a view a nose-mounted gimbal would share with its own
landing gear.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np
import pybullet as pb
from scipy.spatial.transform import Rotation

from testbed.errors import ConfigError
from testbed.sensing.camera import Camera, CameraIntrinsics, CameraPose, Frame, yaw_pitch_rotation

Target = str | int | Sequence[float] | np.ndarray


@dataclasses.dataclass(frozen=True)
class GimbalConfig:
    """Gimbal settings (degrees in the config, radians inside)."""

    mode: str = "fixed"  # "fixed" or "look_at"
    yaw_offset_deg: float = 0.0  # fixed mode: from the vehicle heading, CCW
    pitch_deg: float = 0.0  # fixed mode: + up, relative to the horizon (stabilised) or the body
    target: str | None = None  # look_at mode: participant name (or set with point_at)
    mount_offset: tuple[float, float, float] = (0.0, 0.0, -0.25)  # m FLU, under the body; assumed
    stabilised: bool = True
    pitch_min_deg: float = -90.0  # DJI Zenmuse H20 controllable tilt range
    pitch_max_deg: float = 30.0
    hide_host: bool = True  # assumption, see the module docstring

    def __post_init__(self) -> None:
        if self.mode not in ("fixed", "look_at"):
            raise ConfigError(f"gimbal.mode must be 'fixed' or 'look_at', got {self.mode!r}")
        if not self.pitch_min_deg <= self.pitch_max_deg:
            raise ConfigError("gimbal: pitch_min_deg must be <= pitch_max_deg")


class GimbalCamera:
    """A :class:`~testbed.sensing.camera.Camera` on a gimbal on the body of vehicle ``host``.

    ``host``: a participant name (its ``body_id`` is used) or a PyBullet body id. The camera's own
    participant (``world.owner_of(host body)``) never gets a box.
    """

    def __init__(self, world, host: str | int, intrinsics: CameraIntrinsics | None = None,
                 gimbal: GimbalConfig | None = None, name: str | None = None):
        self.world = world
        self.config = gimbal or GimbalConfig()
        if isinstance(host, str):
            self.host_body = int(world[host].body_id)
        else:
            self.host_body = int(host)
        self.host_name = world.owner_of(self.host_body)
        name = name or f"{self.host_name or self.host_body}/camera"
        self.camera = Camera(world, intrinsics, name)
        self.mode = self.config.mode
        self.yaw_offset = math.radians(self.config.yaw_offset_deg)
        self.pitch = math.radians(self.config.pitch_deg)
        self.target: Target | None = self.config.target
        if self.mode == "look_at" and self.target is None:
            raise ConfigError("gimbal: look_at mode needs a target")

    @property
    def intrinsics(self) -> CameraIntrinsics:
        return self.camera.intrinsics

    def set_angles(self, yaw_offset: float, pitch: float) -> None:
        """Switch to fixed mode with ``yaw_offset`` from the heading and ``pitch`` (rad)."""
        self.mode, self.yaw_offset, self.pitch = "fixed", float(yaw_offset), float(pitch)

    def point_at(self, target: Target) -> None:
        """Switch to look-at mode: a participant name, a body id, or an ENU point (3,) m."""
        self.mode, self.target = "look_at", target

    def _target_position(self) -> np.ndarray:
        t = self.target
        if isinstance(t, str):
            if t not in self.world:
                raise ConfigError(f"gimbal: no participant named {t!r} to look at")
            t = int(self.world[t].body_id)
        if isinstance(t, int | np.integer):
            pos, _ = pb.getBasePositionAndOrientation(int(t), physicsClientId=self.world.client)
            return np.asarray(pos)
        p = np.asarray(t, dtype=float)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ConfigError(f"gimbal: target point must be 3 finite numbers, got {t!r}")
        return p

    def _clamp_pitch(self, pitch: float) -> float:
        lo, hi = math.radians(self.config.pitch_min_deg), math.radians(self.config.pitch_max_deg)
        return min(max(pitch, lo), hi)

    def pose(self) -> CameraPose:
        """The camera pose now, from the host body's pose and the gimbal state."""
        client = self.world.client
        pos, quat = pb.getBasePositionAndOrientation(self.host_body, physicsClientId=client)
        body = Rotation.from_quat(quat)
        centre = np.asarray(pos) + body.apply(self.config.mount_offset)
        if self.mode == "look_at":
            d = self._target_position() - centre
            yaw, pitch = math.atan2(d[1], d[0]), math.atan2(d[2], math.hypot(d[0], d[1]))
            return CameraPose(centre, yaw_pitch_rotation(yaw, self._clamp_pitch(pitch)))
        pitch = self._clamp_pitch(self.pitch)
        if self.config.stabilised:
            fwd = body.apply([1.0, 0.0, 0.0])
            heading = math.atan2(fwd[1], fwd[0])
            return CameraPose(centre, yaw_pitch_rotation(heading + self.yaw_offset, pitch))
        return CameraPose(centre, body.as_matrix() @ yaw_pitch_rotation(self.yaw_offset, pitch))

    def capture(self, *, segmentation: bool = True, visibility: bool = True) -> Frame:
        """Render a frame from the current pose (see :meth:`Camera.capture`)."""
        host = () if self.host_name is None else (self.host_name,)
        return self.camera.capture(
            self.pose(), segmentation=segmentation, visibility=visibility,
            exclude=host, hidden=host if self.config.hide_host else (),
        )
