"""Image formation shared by the replay's camera and the detector's training frames.

- :class:`BodyRenderer` — a render-only PyBullet client with each body type loaded once (parked
  far away when unused); :meth:`BodyRenderer.render_body` renders one body alone by TinyRenderer
  into a *window* around its projected bounding sphere, with the window's own intrinsics (the
  frame's K shifted to the window and scaled by a supersampling factor), then area-averages it
  back to frame resolution: the pinhole geometry of a full-frame render, anti-aliased, at a
  fraction of the cost. The segmentation mask becomes a coverage (alpha) map.
- the background behind the bodies is :class:`testbed.sensing.scenery.Scenery` (sky, clouds,
  skyline and textured ground laid out in the world and seen through the same camera).
- :func:`paste_layer` / :func:`paste_alpha` — compositing a rendered window into a frame.

Frames are in the OpenCV camera convention (x right, y down, z forward); world ENU.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import cv2
import numpy as np
import pybullet as pb

from testbed.errors import AssetError
from testbed.sensing.camera import (
    CameraIntrinsics,
    CameraPose,
    gl_projection_matrix,
    yaw_pitch_rotation,
)


def default_intrinsics(width: int = 640, height: int = 480) -> np.ndarray:
    """OpenCV K (3, 3) of the gimbal camera (:class:`testbed.sensing.camera.CameraIntrinsics`:
    H20 wide, 82.9° diagonal FOV, principal point at the image centre) at ``width`` × ``height``
    px."""
    return CameraIntrinsics(width=width, height=height).K


@dataclasses.dataclass(frozen=True)
class TargetSpec:
    """One renderable body type. ``class_id`` −1 for distractors (never labelled as a target).

    ``name`` is unique per body: a variant of an airframe or a distractor is ``"base/variant"``
    (a livery, a bird's wing beat); labels carry the base name."""

    name: str
    class_id: int
    urdf: Path | None  # None: built from primitives (bird, balloon, kite)
    span_m: float  # tip-to-tip size used to size the render window, m
    scales: tuple[float, ...] = (1.0,)

    @property
    def base(self) -> str:
        """The airframe or distractor this body is a variant of (the name before "/")."""
        return self.name.partition("/")[0]

    @property
    def variant(self) -> str:
        """The variant ("" for none): a livery, a bird's wing beat, a colour."""
        return self.name.partition("/")[2]


# -- geometry ---------------------------------------------------------------------------------
def gimbal_rotation(yaw: float, pitch: float, roll: float = 0.0) -> np.ndarray:
    """Camera-to-world rotation (3, 3) for a boresight at azimuth ``yaw`` (rad, CCW from east),
    elevation ``pitch`` (rad, up positive) and ``roll`` (rad) about the boresight (image x axis
    turned towards image y). Columns: OpenCV camera x (right), y (down), z (forward) in ENU."""
    c, s = math.cos(roll), math.sin(roll)
    return yaw_pitch_rotation(yaw, pitch) @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


# -- the renderer -----------------------------------------------------------------------------
class BodyRenderer:
    """Owns a PyBullet DIRECT client with every body of ``specs`` (each at each of its scales)
    loaded once, parked far away when unused; renders them one at a time into frame windows.

    ``K`` (3, 3) and ``width`` × ``height`` are the frame's camera; a window is supersampled to at
    least ``supersample_target_px`` px across (at most ``max_supersample``×), and the near clip
    plane is never closer than ``near_clip_m``. Use as a context manager or call :meth:`close`.
    """

    _PARK = (0.0, 0.0, -1.0e5)

    def __init__(
        self,
        specs: tuple[TargetSpec, ...],
        K: np.ndarray,
        width: int,
        height: int,
        *,
        supersample_target_px: int,
        max_supersample: int,
        near_clip_m: float,
    ):
        self.K = np.asarray(K, float)
        self.width, self.height = int(width), int(height)
        self.supersample_target_px = int(supersample_target_px)
        self.max_supersample = int(max_supersample)
        self.near_clip_m = float(near_clip_m)
        self.client = pb.connect(pb.DIRECT)
        self.bodies: dict[tuple[str, float], int] = {}
        try:
            for spec in specs:
                for s in spec.scales:
                    self.bodies[(spec.name, s)] = self._load(spec, s)
        except AssetError:
            self.close()  # a half-loaded renderer is of no use: free its client
            raise

    def _load(self, spec: TargetSpec, scale: float) -> int:
        c = self.client
        if spec.urdf is None:
            return self._procedural(spec.base, spec.span_m * scale, spec.variant)
        if not spec.urdf.exists():
            raise AssetError(f"render: URDF {spec.urdf} of {spec.name!r} not found")
        return pb.loadURDF(
            str(spec.urdf), self._PARK, globalScaling=scale, useFixedBase=True, physicsClientId=c
        )

    def _procedural(self, kind: str, size: float, pose: str) -> int:
        """A distractor body built from primitives, ``size`` m across: ``bird`` (a body and
        two wings, ``pose`` "up"/"down" for a wing beat), ``balloon`` (a sphere on a string)
        or ``kite`` (a thin diamond with a tail)."""
        c = self.client
        half = size / 2

        def vis(geom, colour, **kw):
            return pb.createVisualShape(geom, rgbaColor=colour, physicsClientId=c, **kw)

        if kind == "balloon":
            col = [0.9, 0.15, 0.15, 1] if pose != "white" else [0.92, 0.92, 0.92, 1]
            base = vis(pb.GEOM_SPHERE, col, radius=0.35 * half)
            parts = [(vis(pb.GEOM_BOX, [0.2, 0.2, 0.2, 1], halfExtents=[0.004, 0.004, 0.3 * half]),
                      [0, 0, -0.65 * half], [0, 0, 0, 1])]
        elif kind == "kite":
            col = [0.95, 0.8, 0.1, 1] if pose != "blue" else [0.15, 0.3, 0.85, 1]
            base = vis(pb.GEOM_BOX, col, halfExtents=[0.35 * half, 0.35 * half, 0.005 * half],
                       visualFrameOrientation=pb.getQuaternionFromEuler([0, 0, math.pi / 4]))
            parts = [(vis(pb.GEOM_BOX, [0.3, 0.3, 0.3, 1], halfExtents=[0.004, 0.3 * half, 0.004]),
                      [0, -0.7 * half, 0], [0, 0, 0, 1])]
        else:  # bird: a dark brown body and two wings
            col = [0.22, 0.18, 0.14, 1]
            base = vis(pb.GEOM_SPHERE, col, radius=0.24 * half)
            beat = {"up": 0.6, "down": -0.5}.get(pose, 0.0)  # wing dihedral, rad
            parts = []
            for side in (-1, 1):
                wing = vis(pb.GEOM_BOX, col, halfExtents=[0.2 * half, half / 2, 0.02 * half])
                y = side * half / 2 * math.cos(beat)
                z = half / 2 * math.sin(beat)
                parts.append((wing, [0, y, z], pb.getQuaternionFromEuler([side * beat, 0, 0])))
        n = len(parts)
        body = pb.createMultiBody(
            baseMass=0, baseVisualShapeIndex=base, basePosition=self._PARK,
            linkMasses=[0] * n, linkCollisionShapeIndices=[-1] * n,
            linkVisualShapeIndices=[p[0] for p in parts],
            linkPositions=[p[1] for p in parts], linkOrientations=[p[2] for p in parts],
            linkInertialFramePositions=[[0, 0, 0]] * n,
            linkInertialFrameOrientations=[[0, 0, 0, 1]] * n,
            linkParentIndices=[0] * n, linkJointTypes=[pb.JOINT_FIXED] * n,
            linkJointAxis=[[0, 0, 1]] * n, physicsClientId=c)
        return body

    def close(self) -> None:
        if self.client is not None and pb.isConnected(self.client):
            pb.disconnect(self.client)
        self.client = None

    def __enter__(self) -> BodyRenderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # rendering one body into its window ------------------------------------------------------
    def render_body(
        self,
        body: int,
        radius: float,
        pos: np.ndarray,
        quat: np.ndarray,
        R_wc: np.ndarray,
        cam_pos: np.ndarray,
        light: dict,
    ) -> tuple[int, int, np.ndarray, np.ndarray] | None:
        """Render ``body`` alone around its projection. Returns (u0, v0, premultiplied RGB
        (h, w, 3) float32, coverage (h, w) float32) at frame resolution, the window's top-left
        pixel at (u0, v0) (may be outside the frame); None if it projects nowhere near it.

        TinyRenderer loses bodies under strongly skewed (off-axis) projections, so the body is
        rendered by a *virtual* camera at the same centre looking straight at it (a symmetric
        frustum); a rotation about the centre is a homography, H = K_out R_wcᵀ R_v K_v⁻¹, which
        maps that render into the frame window exactly (pinhole model), at ``ss``× resolution,
        before area-averaging down."""
        rel = pos - cam_pos
        dist = float(np.linalg.norm(rel))
        p_cam = R_wc.T @ rel
        if p_cam[2] <= radius + self.near_clip_m or dist <= radius + self.near_clip_m:
            return None
        R_v, rho = self._virtual_camera(rel / dist, radius, dist, R_wc)
        window = self._frame_window(R_wc, R_v, rho)
        if window is None:
            return None
        u0, v0, w, h = window
        ss = int(np.clip(math.ceil(self.supersample_target_px / max(w, h)), 1,
                         self.max_supersample))
        n = math.ceil(2 * rho * ss * 1.05) + 2  # virtual render size (square)
        K = self.K
        Kv = np.array([[K[0, 0] * ss, 0, (n - 1) / 2], [0, K[1, 1] * ss, (n - 1) / 2], [0, 0, 1.0]])
        rgb, a = self._render_virtual(body, pos, quat, cam_pos, R_v, Kv, n, dist, radius, light)
        # output sub-pixel j ↔ frame coordinate u0 + (j + 0.5)/ss − 0.5 (OpenCV pixel centres)
        Kout = K.copy()
        Kout[:2] *= ss
        Kout[0, 2] = ss * (K[0, 2] - u0 + 0.5) - 0.5
        Kout[1, 2] = ss * (K[1, 2] - v0 + 0.5) - 0.5
        Hm = Kout @ R_wc.T @ R_v @ np.linalg.inv(Kv)
        both = np.dstack([rgb * a[..., None], a])
        warped = cv2.warpPerspective(
            both,
            Hm,
            (w * ss, h * ss),
            flags=cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=0,
        )
        if ss > 1:
            warped = cv2.resize(warped, (w, h), interpolation=cv2.INTER_AREA)
        return u0, v0, np.ascontiguousarray(warped[..., :3]), np.ascontiguousarray(warped[..., 3])

    def _virtual_camera(self, d: np.ndarray, radius: float, dist: float,
                        R_wc: np.ndarray) -> tuple[np.ndarray, float]:
        """The virtual camera's rotation (boresight ``d`` on the body, x as close to the frame's
        x as possible) and the half size ``rho`` [frame px] of the window it renders."""
        x = R_wc[:, 0] - (R_wc[:, 0] @ d) * d
        x /= np.linalg.norm(x)
        R_v = np.column_stack([x, np.cross(d, x), d])
        half_ang = math.asin(min(0.999, radius / dist))
        return R_v, self.K[0, 0] * math.tan(half_ang) + 2.0

    def _frame_window(self, R_wc: np.ndarray, R_v: np.ndarray,
                      rho: float) -> tuple[int, int, int, int] | None:
        """The frame-pixel footprint (u0, v0, w, h) of the virtual window, clipped to one frame
        beyond each edge; None if it lies behind the camera or outside the frame."""
        K = self.K
        Kv1 = np.array([[K[0, 0], 0, 0], [0, K[1, 1], 0], [0, 0, 1.0]])
        corners = np.array([[-rho, -rho, 1], [rho, -rho, 1], [rho, rho, 1], [-rho, rho, 1]]).T
        G = K @ R_wc.T @ R_v @ np.linalg.inv(Kv1)
        pc = G @ corners
        if np.any(pc[2] <= 0):
            return None
        pc = pc[:2] / pc[2]
        u0, v0 = math.floor(pc[0].min()), math.floor(pc[1].min())
        w = math.ceil(pc[0].max()) - u0 + 1
        h = math.ceil(pc[1].max()) - v0 + 1
        if u0 >= self.width or v0 >= self.height or u0 + w <= 0 or v0 + h <= 0:
            return None
        # a body close to the camera near the edge of a wide view projects its window corners
        # almost to infinity: keep at most one frame's size beyond each edge (what lies
        # farther out is never pasted; a window that large would not fit in memory)
        x0, y0 = max(u0, -self.width), max(v0, -self.height)
        x1, y1 = min(u0 + w, 2 * self.width), min(v0 + h, 2 * self.height)
        return x0, y0, x1 - x0, y1 - y0

    def _render_virtual(self, body: int, pos, quat, cam_pos, R_v, Kv, n: int, dist: float,
                        radius: float, light: dict) -> tuple[np.ndarray, np.ndarray]:
        """TinyRenderer's (n, n) RGB [0, 1] and coverage of ``body`` alone, placed at ``pos``
        for the render and parked again after it."""
        c = self.client
        near = max(self.near_clip_m, dist - radius * 1.5)
        far = dist + radius * 1.5
        pb.resetBasePositionAndOrientation(body, pos.tolist(), quat.tolist(), physicsClientId=c)
        img = pb.getCameraImage(
            n,
            n,
            CameraPose(cam_pos, R_v).view_matrix(),
            gl_projection_matrix(Kv, n, n, near, far),
            renderer=pb.ER_TINY_RENDERER,
            shadow=0,
            physicsClientId=c,
            **light,
        )
        pb.resetBasePositionAndOrientation(body, self._PARK, [0, 0, 0, 1], physicsClientId=c)
        rgb = np.reshape(np.asarray(img[2], np.uint8), (n, n, 4))[..., :3].astype(np.float32) / 255
        seg = np.reshape(np.asarray(img[4]), (n, n))
        a = ((seg >= 0) & ((seg & ((1 << 24) - 1)) == body)).astype(np.float32)
        return rgb, a


def _window_slices(u0: int, v0: int, h: int, w: int, H: int, W: int):
    x0, y0 = max(0, u0), max(0, v0)
    x1, y1 = min(W, u0 + w), min(H, v0 + h)
    if x1 <= x0 or y1 <= y0:
        return None
    return (slice(y0, y1), slice(x0, x1)), (slice(y0 - v0, y1 - v0), slice(x0 - u0, x1 - u0))


def paste_layer(img: np.ndarray, u0: int, v0: int, prem: np.ndarray, a: np.ndarray) -> None:
    """Composite a premultiplied window ``prem`` (h, w, 3) with coverage ``a`` (h, w) over
    ``img`` (H, W, 3) at top-left pixel (u0, v0), in place; parts outside the frame are cut."""
    sl = _window_slices(u0, v0, a.shape[0], a.shape[1], img.shape[0], img.shape[1])
    if sl is None:
        return
    dst, src = sl
    img[dst] = img[dst] * (1 - a[src][..., None]) + prem[src]


def paste_alpha(full: np.ndarray, u0: int, v0: int, a: np.ndarray) -> None:
    """Write coverage window ``a`` into the frame-sized map ``full`` at (u0, v0), in place."""
    sl = _window_slices(u0, v0, a.shape[0], a.shape[1], full.shape[0], full.shape[1])
    if sl is not None:
        full[sl[0]] = a[sl[1]]

