"""Image formation shared by the replay's camera and the detector's training frames.

- :class:`BodyRenderer` — a render-only PyBullet client with each body type loaded once (parked
  far away when unused); :meth:`BodyRenderer.render_body` renders one body alone by TinyRenderer
  into a *window* around its projected bounding sphere, with the window's own intrinsics (the
  frame's K shifted to the window and scaled by a supersampling factor), then area-averages it
  back to frame resolution: the pinhole geometry of a full-frame render, anti-aliased, at a
  fraction of the cost. The segmentation mask becomes a coverage (alpha) map.
- :class:`BackgroundStyle` — a procedural sky/ground drawn once (weather, textures) and composed
  for each camera attitude, so the horizon is where the pixel rays are level.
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
    """One renderable body type. ``class_id`` −1 for distractors (never labelled as a target)."""

    name: str
    class_id: int
    urdf: Path | None  # None: built procedurally (the bird blob)
    span_m: float  # tip-to-tip size used to size the render window, m
    scales: tuple[float, ...] = (1.0,)


# -- geometry ---------------------------------------------------------------------------------
def gimbal_rotation(yaw: float, pitch: float, roll: float = 0.0) -> np.ndarray:
    """Camera-to-world rotation (3, 3) for a boresight at azimuth ``yaw`` (rad, CCW from east),
    elevation ``pitch`` (rad, up positive) and ``roll`` (rad) about the boresight (image x axis
    turned towards image y). Columns: OpenCV camera x (right), y (down), z (forward) in ENU."""
    c, s = math.cos(roll), math.sin(roll)
    return yaw_pitch_rotation(yaw, pitch) @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


# -- background -------------------------------------------------------------------------------
def value_noise(rng: np.random.Generator, h: int, w: int, scales: tuple[int, ...]) -> np.ndarray:
    """Multi-scale value noise in about [0, 1], (h, w) float32."""
    out = np.zeros((h, w), np.float32)
    total = 0.0
    for i, s in enumerate(scales):
        g = rng.random((max(2, h // s), max(2, w // s))).astype(np.float32)
        out += cv2.resize(g, (w, h), interpolation=cv2.INTER_CUBIC) * (0.6**i)
        total += 0.6**i
    return np.clip(out / total, 0, 1)


def procedural_background(
    rng: np.random.Generator, K: np.ndarray, R_wc: np.ndarray, width: int, height: int
) -> np.ndarray:
    """Sky above the true horizon and ground below it, (H, W, 3) float32 RGB in [0, 1].

    The horizon is where the pixel ray is level: n·(R_wc K⁻¹ [u, v, 1]) = 0 with n = up. Drawn at
    half resolution (cost) and upscaled; sensor noise adds the fine grain later. Equivalent to
    ``BackgroundStyle.draw(rng, width, height).compose(K, R_wc)``."""
    return BackgroundStyle.draw(rng, width, height).compose(K, R_wc)


def _half_res_K(K: np.ndarray) -> np.ndarray:
    half = K.astype(float).copy()
    half[:2] *= 0.5
    half[:2, 2] = (K[:2, 2] + 0.5) / 2 - 0.5  # OpenCV pixel centres: u_half = (u + 0.5)/2 − 0.5
    return half


@dataclasses.dataclass(frozen=True)
class BackgroundStyle:
    """Every random choice of a procedural background, drawn once (weather, colours, textures in
    image space at half resolution); :meth:`compose` lays them out for a camera pose.

    Drawing is the costly part (multi-scale noise); composing for a new pose is cheap, so a
    sequence of frames of one scene (the replay) draws one style and composes it per frame."""

    width: int
    height: int
    top: np.ndarray
    hor: np.ndarray
    sky_gamma: float
    clouds: np.ndarray | None  # (h, w, 1) cloud alpha, or None for a clear sky
    cloud_shade: np.ndarray | None  # (h, w, 1)
    ground_base: np.ndarray
    ground: np.ndarray  # (h, w, 3) textured ground with patches, before haze
    haze_k: float
    haze_a: float
    ridge: np.ndarray | None  # (w,) tree line / hill heights in px above the horizon, or None
    dark: np.ndarray | None

    @classmethod
    def draw(cls, rng: np.random.Generator, width: int, height: int) -> BackgroundStyle:
        """Draw a style for a ``width`` × ``height`` frame (textures at half resolution)."""
        w, h = width // 2, height // 2
        kind = rng.choice(4, p=[0.45, 0.3, 0.15, 0.1])  # clear, overcast, hazy/bright, dusk
        if kind == 0:
            top = np.array([0.25, 0.45, 0.85]) * rng.uniform(0.7, 1.1)
            hor = np.array([0.7, 0.8, 0.95]) * rng.uniform(0.85, 1.05)
        elif kind == 1:
            g = rng.uniform(0.45, 0.85)
            top, hor = np.full(3, g) * rng.uniform(0.95, 1.05, 3), np.full(3, min(1.0, g + 0.08))
        elif kind == 2:
            top = np.array([0.75, 0.82, 0.92]) * rng.uniform(0.9, 1.08)
            hor = np.array([0.95, 0.95, 0.97])
        else:
            top = np.array([0.2, 0.25, 0.45]) * rng.uniform(0.7, 1.2)
            hor = np.array([0.95, 0.6, 0.35]) * rng.uniform(0.8, 1.05)
        top, hor = top.astype(np.float32), hor.astype(np.float32)
        sky_gamma = float(rng.uniform(0.5, 1.0))
        cover = rng.uniform(0, 0.9)
        clouds = shade = None
        if cover > 0.1:
            n = value_noise(rng, h, w, (160, 64, 24, 8))
            clouds = np.clip((n - (1 - cover) * 0.7 - 0.2) * rng.uniform(2, 6), 0, 1)[..., None]
            shade = rng.uniform(0.75, 1.0) * (
                0.85 + 0.15 * value_noise(rng, h, w, (40, 10))[..., None]
            )
            shade = np.clip(shade, 0, 1)
        ground_base = rng.choice(
            [
                [0.25, 0.38, 0.18],
                [0.42, 0.36, 0.25],
                [0.45, 0.45, 0.45],
                [0.6, 0.55, 0.4],
                [0.18, 0.28, 0.15],
            ]
        )
        ground_base = (np.asarray(ground_base) * rng.uniform(0.7, 1.2)).astype(np.float32)
        tex = value_noise(rng, h, w, (96, 32, 8, 3))[..., None]
        ground = ground_base * (0.6 + 0.8 * tex)
        for _ in range(rng.integers(0, 4)):  # fields, roads, roofs: straight-edged patches
            mask = np.zeros((h, w), np.uint8)
            pts = rng.uniform([-0.2 * w, -0.2 * h], [1.2 * w, 1.2 * h], (4, 2))
            cv2.fillConvexPoly(mask, cv2.convexHull(pts.astype(np.int32)), 1)
            col = rng.uniform(0.1, 0.8, 3).astype(np.float32)
            ground = np.where(mask[..., None] > 0, 0.5 * ground + 0.5 * col, ground)
        haze_k, haze_a = float(rng.uniform(2, 6)), float(rng.uniform(0.2, 0.7))
        ridge = dark = None
        if rng.random() < 0.4:  # tree line / hills on the horizon
            ridge = (value_noise(rng, 1, w, (64, 16))[0] * rng.uniform(3, 25)).astype(np.float32)
            dark = ground_base * rng.uniform(0.3, 0.7)
        return cls(width, height, top, hor, sky_gamma, clouds, shade, ground_base, ground, haze_k,
                   haze_a, ridge, dark)

    def compose(self, K: np.ndarray, R_wc: np.ndarray) -> np.ndarray:
        """The background seen with intrinsics ``K`` and attitude ``R_wc`` (OpenCV camera → ENU):
        (H, W, 3) float32 RGB in [0, 1]."""
        small = self._compose_half(_half_res_K(np.asarray(K, float)), R_wc)
        return cv2.resize(small, (self.width, self.height), interpolation=cv2.INTER_LINEAR)

    def _compose_half(self, K: np.ndarray, R_wc: np.ndarray) -> np.ndarray:
        width, height = self.width // 2, self.height // 2
        lin = np.array([0.0, 0.0, 1.0]) @ R_wc @ np.linalg.inv(K)  # (3,): a·u + b·v + c
        uu = np.arange(width, dtype=np.float32)[None, :]
        vv = np.arange(height, dtype=np.float32)[:, None]
        norm = float(np.hypot(lin[0], lin[1])) or 1.0
        dist = ((lin[0] * uu + lin[1] * vv + lin[2]) / norm * K[0, 0]).astype(np.float32)
        elev = np.clip(dist / (0.5 * height), -1.5, 1.5)[..., None]
        t = np.clip(elev, 0, 1) ** np.float32(self.sky_gamma)
        sky = self.hor * (1 - t) + self.top * t
        if self.clouds is not None:
            sky = sky * (1 - self.clouds) + self.cloud_shade * self.clouds
        haze = np.clip(1 - (-np.clip(elev, -1.5, 0)) * self.haze_k, 0, 1) * self.haze_a
        ground = self.ground * (1 - haze) + self.hor * haze
        sky_mask = np.clip(dist + 0.5, 0, 1)[..., None]  # anti-aliased horizon
        if self.ridge is not None:
            hill = np.clip(self.ridge[None, :] - dist + 0.5, 0, 1)[..., None] * (
                dist[..., None] > -2)
            sky = sky * (1 - hill) + self.dark * hill
        return np.clip(sky * sky_mask + ground * (1 - sky_mask), 0, 1).astype(np.float32)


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
        if spec.urdf is None:  # bird: an ellipsoid-ish body with two flat wings, dark brown
            half = spec.span_m * scale / 2
            col = [0.22, 0.18, 0.14, 1]
            shapes = [
                pb.createVisualShape(
                    pb.GEOM_SPHERE, radius=0.12 * half * 2, rgbaColor=col, physicsClientId=c
                ),
                pb.createVisualShape(
                    pb.GEOM_BOX,
                    halfExtents=[0.1 * half * 2, half, 0.01 * half * 2],
                    rgbaColor=col,
                    physicsClientId=c,
                ),
            ]
            return pb.createMultiBody(
                baseMass=0,
                baseVisualShapeIndex=shapes[0],
                basePosition=self._PARK,
                linkMasses=[0],
                linkCollisionShapeIndices=[-1],
                linkVisualShapeIndices=[shapes[1]],
                linkPositions=[[0, 0, 0]],
                linkOrientations=[[0, 0, 0, 1]],
                linkInertialFramePositions=[[0, 0, 0]],
                linkInertialFrameOrientations=[[0, 0, 0, 1]],
                linkParentIndices=[0],
                linkJointTypes=[pb.JOINT_FIXED],
                linkJointAxis=[[0, 0, 1]],
                physicsClientId=c,
            )
        if not spec.urdf.exists():
            raise AssetError(f"render: URDF {spec.urdf} of {spec.name!r} not found")
        return pb.loadURDF(
            str(spec.urdf), self._PARK, globalScaling=scale, useFixedBase=True, physicsClientId=c
        )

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

