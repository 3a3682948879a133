"""Synthetic training and evaluation frames: our airframes seen by a gimbal camera, randomised.

How a frame is made (all draws from one ``numpy.random.Generator``):

1. A gimbal camera pose: boresight azimuth uniform, elevation uniform in ``camera_pitch_deg``,
   a small roll (a stabilised gimbal keeps the horizon nearly level).
2. 0–``max_targets`` targets (M300-like quadrotor, ZF-F1200-like hexacopter from
   ``assets/airframes``) and, with some probability, distractors that must *not* be detected (a
   fixed-wing UAV, ``assets/detectors/distractors/fixed_wing.urdf``, and a bird-sized blob built
   with ``createMultiBody``). Each is placed at a range drawn from ``range_m`` on the ray through
   a pixel drawn over the frame and a margin around it (so some are cut by the frame edge), with a
   random attitude: yaw uniform; roll and pitch normal with σ = ``tilt_sigma_deg`` (flight
   attitudes), or with probability ``any_attitude_p`` uniformly random (all attitudes).
3. Each body is rendered alone by PyBullet's TinyRenderer into a *window* around its projected
   bounding sphere, with the window's own intrinsics (the frame's K shifted to the window and
   scaled by a supersampling factor), then area-averaged back to frame resolution. That is the
   same pinhole geometry as a full-frame render, anti-aliased, at a fraction of the cost. The
   segmentation mask becomes a coverage (alpha) map.
4. A procedural background in the same camera geometry: sky above the true horizon line (gradient,
   clouds, haze), ground below (multi-scale texture, fields, roads), drawn per frame.
5. Bodies are composited far to near (painter's order: bodies never interpenetrate), then random
   occluder blobs; then global lighting/colour jitter, blur, sensor noise, JPEG artefacts.

Labels come from the composited coverage: the box of a target is the bounding box of its pixels
with visible coverage ≥ ``label_coverage`` inside the frame; its visible fraction is its visible
coverage inside the frame over its full rendered coverage. A target whose visible fraction is below
``ignore_visible_fraction`` or whose box is smaller than ``ignore_min_px`` is flagged ``ignore``
(neither required nor a false positive in AP, as VOC "difficult" / COCO "ignore").

Frames are in the OpenCV camera convention (x right, y down, z forward); world ENU.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import pybullet as pb

from detectors.errors import DatasetError
from testbed.io.paths import DETECTORS_DIR
from testbed.sensing.camera import (
    CameraIntrinsics,
    CameraPose,
    gl_projection_matrix,
    yaw_pitch_rotation,
)

DISTRACTORS_DIR = DETECTORS_DIR / "distractors"


def default_intrinsics(width: int = 640, height: int = 480) -> np.ndarray:
    """OpenCV K (3, 3) of the gimbal camera (:class:`testbed.sensing.camera.CameraIntrinsics`: H20
    wide,
    82.9° diagonal FOV, principal point at the image centre) at ``width`` × ``height`` px."""
    return CameraIntrinsics(width=width, height=height).K


@dataclasses.dataclass(frozen=True)
class TargetSpec:
    """One renderable body type. ``class_id`` −1 for distractors (never labelled as a target)."""

    name: str
    class_id: int
    urdf: Path | None  # None: built procedurally (the bird blob)
    span_m: float  # tip-to-tip size used to size the render window, m
    scales: tuple[float, ...] = (1.0,)


def default_targets() -> tuple[TargetSpec, ...]:
    """The two airframe classes, from ``assets/airframes`` (spans from their TOML files)."""
    from testbed.sim.airframe import load_airframe

    out = []
    for name, cid in (("m300", 0), ("zf_f1200", 1)):
        af = load_airframe(name)
        out.append(TargetSpec(name, cid, Path(af.urdf_path), float(af.span_m)))
    return tuple(out)


def default_distractors() -> tuple[TargetSpec, ...]:
    """A fixed-wing UAV (2 m span, scaled 0.6–1.2) and a bird (0.25–1.0 m wing span)."""
    return (
        TargetSpec("fixed_wing", -1, DISTRACTORS_DIR / "fixed_wing.urdf", 2.0, (0.6, 1.2)),
        TargetSpec("bird", -1, None, 1.0, (0.25, 0.5, 1.0)),
    )


@dataclasses.dataclass(frozen=True)
class SynthConfig:
    """Generator settings. Every value here is an ASSUMPTION chosen for domain randomisation,
    except the camera (H20 wide, DESIGN.md) and the range interval (the issue: 3–80 m)."""

    width: int = 640
    height: int = 480
    range_m: tuple[float, float] = (3.0, 80.0)
    range_far_weight: float = 0.6  # share of targets drawn uniform in range; the rest log-uniform
    max_targets: int = 3
    targets_p: tuple[float, ...] = (0.08, 0.62, 0.22, 0.08)  # P(0, 1, 2, 3 targets)
    distractor_p: float = 0.3  # probability that a frame has a distractor
    edge_margin: float = 0.08  # centres drawn up to this fraction of the size outside the frame
    camera_pitch_deg: tuple[float, float] = (-35.0, 35.0)
    camera_roll_sigma_deg: float = 3.0
    tilt_sigma_deg: float = 15.0
    any_attitude_p: float = 0.15
    occluder_p: float = 0.12  # probability per target of an occluding blob
    label_coverage: float = 0.3
    ignore_visible_fraction: float = 0.25
    ignore_min_px: float = 2.0
    supersample_target_px: int = 96  # render windows at least this many px across
    max_supersample: int = 8
    jpeg_quality: tuple[int, int] = (35, 95)
    near_clip_m: float = 0.05

    def __post_init__(self) -> None:
        if self.width % 32 or self.height % 32:
            raise DatasetError(
                f"synth: width/height must be multiples of 32, got {self.width}×{self.height}"
            )
        lo, hi = self.range_m
        if not 0.5 < lo < hi:
            raise DatasetError(f"synth: range_m must satisfy 0.5 < min < max, got {self.range_m}")
        if len(self.targets_p) != self.max_targets + 1 or abs(sum(self.targets_p) - 1) > 1e-6:
            raise DatasetError(
                f"synth: targets_p needs max_targets+1 entries summing to 1, got {self.targets_p}"
            )


@dataclasses.dataclass
class ObjectLabel:
    """A rendered body in one frame. Boxes xyxy px in the frame; positions world ENU, m."""

    name: str
    class_id: int  # −1: distractor
    box: tuple[float, float, float, float]  # visible pixels (zeros if none visible)
    visible_fraction: float
    ignore: bool
    range_m: float
    position: tuple[float, float, float]
    quaternion: tuple[float, float, float, float]  # body→world, (x, y, z, w) PyBullet order
    centre_px: tuple[float, float]  # projection of the body origin


@dataclasses.dataclass
class Frame:
    """One generated frame: ``image`` (H, W, 3) uint8 RGB, camera K (3, 3), camera-to-world
    rotation ``R_wc`` (3, 3) (columns: camera x, y, z in ENU), camera position (3,) m, objects."""

    image: np.ndarray
    K: np.ndarray
    R_wc: np.ndarray
    cam_pos: np.ndarray
    objects: list[ObjectLabel]
    jpeg_quality: int


# -- geometry ---------------------------------------------------------------------------------
def gimbal_rotation(yaw: float, pitch: float, roll: float = 0.0) -> np.ndarray:
    """Camera-to-world rotation (3, 3) for a boresight at azimuth ``yaw`` (rad, CCW from east),
    elevation ``pitch`` (rad, up positive) and ``roll`` (rad) about the boresight (image x axis
    turned towards image y). Columns: OpenCV camera x (right), y (down), z (forward) in ENU."""
    c, s = math.cos(roll), math.sin(roll)
    return yaw_pitch_rotation(yaw, pitch) @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _random_quaternion(rng: np.random.Generator) -> np.ndarray:
    """Uniform random rotation (Shoemake 1992), (x, y, z, w)."""
    u1, u2, u3 = rng.random(3)
    a, b = math.sqrt(1 - u1), math.sqrt(u1)
    return np.array(
        [
            a * math.sin(2 * math.pi * u2),
            a * math.cos(2 * math.pi * u2),
            b * math.sin(2 * math.pi * u3),
            b * math.cos(2 * math.pi * u3),
        ]
    )


# -- background -------------------------------------------------------------------------------
def _noise(rng: np.random.Generator, h: int, w: int, scales: tuple[int, ...]) -> np.ndarray:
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
            n = _noise(rng, h, w, (160, 64, 24, 8))
            clouds = np.clip((n - (1 - cover) * 0.7 - 0.2) * rng.uniform(2, 6), 0, 1)[..., None]
            shade = rng.uniform(0.75, 1.0) * (
                0.85 + 0.15 * _noise(rng, h, w, (40, 10))[..., None]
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
        tex = _noise(rng, h, w, (96, 32, 8, 3))[..., None]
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
            ridge = (_noise(rng, 1, w, (64, 16))[0] * rng.uniform(3, 25)).astype(np.float32)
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
class SceneRenderer:
    """Owns a PyBullet DIRECT client with every body type loaded once (parked far away when unused).

    Use as a context manager or call :meth:`close`.
    """

    _PARK = (0.0, 0.0, -1.0e5)

    def __init__(
        self,
        cfg: SynthConfig,
        targets: tuple[TargetSpec, ...] | None = None,
        distractors: tuple[TargetSpec, ...] | None = None,
        K: np.ndarray | None = None,
    ):
        self.cfg = cfg
        self.K = default_intrinsics(cfg.width, cfg.height) if K is None else np.asarray(K, float)
        self.targets = default_targets() if targets is None else targets
        self.distractors = default_distractors() if distractors is None else distractors
        self.client = pb.connect(pb.DIRECT)
        self.bodies: dict[tuple[str, float], int] = {}
        for spec in (*self.targets, *self.distractors):
            for s in spec.scales:
                self.bodies[(spec.name, s)] = self._load(spec, s)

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
            raise DatasetError(f"synth: URDF {spec.urdf} of {spec.name!r} not found")
        return pb.loadURDF(
            str(spec.urdf), self._PARK, globalScaling=scale, useFixedBase=True, physicsClientId=c
        )

    def close(self) -> None:
        if self.client is not None and pb.isConnected(self.client):
            pb.disconnect(self.client)
        self.client = None

    def __enter__(self) -> SceneRenderer:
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
        c, cfg, K = self.client, self.cfg, self.K
        rel = pos - cam_pos
        dist = float(np.linalg.norm(rel))
        p_cam = R_wc.T @ rel
        if p_cam[2] <= radius + cfg.near_clip_m or dist <= radius + cfg.near_clip_m:
            return None
        d = rel / dist
        x = R_wc[:, 0] - (R_wc[:, 0] @ d) * d
        x /= np.linalg.norm(x)
        R_v = np.column_stack([x, np.cross(d, x), d])
        half_ang = math.asin(min(0.999, radius / dist))
        # frame-resolution half size of the window in the virtual camera, then its frame footprint
        rho = K[0, 0] * math.tan(half_ang) + 2.0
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
        if u0 >= cfg.width or v0 >= cfg.height or u0 + w <= 0 or v0 + h <= 0:
            return None
        ss = int(np.clip(math.ceil(cfg.supersample_target_px / max(w, h)), 1, cfg.max_supersample))
        n = math.ceil(2 * rho * ss * 1.05) + 2  # virtual render size (square)
        Kv = np.array([[K[0, 0] * ss, 0, (n - 1) / 2], [0, K[1, 1] * ss, (n - 1) / 2], [0, 0, 1.0]])
        near = max(cfg.near_clip_m, dist - radius * 1.5)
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

    # one frame ---------------------------------------------------------------------------------
    def frame(self, rng: np.random.Generator) -> Frame:
        cfg = self.cfg
        W, H, K = cfg.width, cfg.height, self.K
        yaw = rng.uniform(-math.pi, math.pi)
        pitch = math.radians(rng.uniform(*cfg.camera_pitch_deg))
        roll = math.radians(rng.normal(0, cfg.camera_roll_sigma_deg))
        R_wc = gimbal_rotation(yaw, pitch, roll)
        cam_pos = np.array([0.0, 0.0, rng.uniform(5, 60)])
        bg = procedural_background(rng, K, R_wc, W, H)
        n_t = int(rng.choice(cfg.max_targets + 1, p=cfg.targets_p))
        specs = [self.targets[rng.integers(len(self.targets))] for _ in range(n_t)]
        if self.distractors and rng.random() < cfg.distractor_p:
            specs += [
                self.distractors[rng.integers(len(self.distractors))]
                for _ in range(1 + int(rng.random() < 0.25))
            ]
        light = {
            "lightDirection": (rng.normal(size=3) + np.array([0.0, 0.0, 1.5])).tolist(),
            "lightColor": rng.uniform(0.85, 1.0, 3).tolist(),
            "lightAmbientCoeff": float(rng.uniform(0.35, 0.8)),
            "lightDiffuseCoeff": float(rng.uniform(0.3, 0.8)),
            "lightSpecularCoeff": float(rng.uniform(0.0, 0.4)),
        }
        Kinv = np.linalg.inv(K)
        placed = []
        for spec in specs:
            scale = spec.scales[rng.integers(len(spec.scales))]
            lo, hi = cfg.range_m
            r = (
                rng.uniform(lo, hi)
                if rng.random() < cfg.range_far_weight
                else math.exp(rng.uniform(math.log(lo), math.log(hi)))
            )
            m = cfg.edge_margin
            px = np.array([rng.uniform(-m * W, (1 + m) * W), rng.uniform(-m * H, (1 + m) * H), 1.0])
            ray = R_wc @ (Kinv @ px)
            pos = cam_pos + r * ray / np.linalg.norm(ray)
            if rng.random() < cfg.any_attitude_p:
                quat = _random_quaternion(rng)
            else:
                rp = np.radians(rng.normal(0, cfg.tilt_sigma_deg, 2))
                quat = np.asarray(
                    pb.getQuaternionFromEuler([rp[0], rp[1], rng.uniform(-math.pi, math.pi)])
                )
            placed.append((r, spec, scale, pos, quat))
        placed.sort(key=lambda t: -t[0])  # far to near
        img = bg.copy()
        layers = []  # (spec, r, pos, quat, u0, v0, alpha window)
        for r, spec, scale, pos, quat in placed:
            body = self.bodies[(spec.name, scale)]
            out = self.render_body(
                body, 0.5 * spec.span_m * scale * 1.15, pos, quat, R_wc, cam_pos, light
            )
            if out is None:
                continue
            u0, v0, prem, a = out
            paste_layer(img, u0, v0, prem, a)
            layers.append((spec, r, pos, quat, u0, v0, a))
        # visible coverage of each layer: its alpha times the transparency of everything nearer
        vis_full = []
        for _spec, _r, _pos, _quat, u0, v0, a in layers:
            full = np.zeros((H, W), np.float32)
            paste_alpha(full, u0, v0, a)
            vis_full.append(full)
        occl = np.zeros((H, W), np.float32)
        for i, (spec, *_rest) in enumerate(layers):
            if spec.class_id >= 0 and rng.random() < cfg.occluder_p:
                occl = np.maximum(occl, _occluder_mask(rng, vis_full[i], W, H))
        if occl.any():
            col = rng.uniform(0.05, 0.6, 3).astype(np.float32)
            tex = 0.8 + 0.4 * _noise(rng, H, W, (16, 4))[..., None]
            img = img * (1 - occl[..., None]) + np.clip(col * tex, 0, 1) * occl[..., None]
        transp = 1.0 - occl
        visible = [None] * len(layers)
        for i in range(len(layers) - 1, -1, -1):  # nearest first
            visible[i] = vis_full[i] * transp
            transp = transp * (1.0 - vis_full[i])
        objects = []
        for i, (spec, r, pos, quat, _u0, _v0, a) in enumerate(layers):
            total = float(a.sum())
            vis = visible[i]
            frac = float(vis.sum()) / total if total > 0 else 0.0
            ys, xs = np.nonzero(vis >= cfg.label_coverage)
            # outer edges of the extreme pixels, OpenCV centres (as
            # testbed.sensing.camera.VehicleBox)
            box = (
                (
                    float(xs.min()) - 0.5,
                    float(ys.min()) - 0.5,
                    float(xs.max()) + 0.5,
                    float(ys.max()) + 0.5,
                )
                if xs.size
                else (0.0, 0.0, 0.0, 0.0)
            )
            small = min(box[2] - box[0], box[3] - box[1]) < cfg.ignore_min_px
            p_cam = R_wc.T @ (pos - cam_pos)
            centre = (
                float(K[0, 0] * p_cam[0] / p_cam[2] + K[0, 2]),
                float(K[1, 1] * p_cam[1] / p_cam[2] + K[1, 2]),
            )
            objects.append(
                ObjectLabel(
                    name=spec.name,
                    class_id=spec.class_id,
                    box=box,
                    visible_fraction=frac,
                    ignore=bool(frac < cfg.ignore_visible_fraction or small or not xs.size),
                    range_m=float(r),
                    position=tuple(float(x) for x in pos),
                    quaternion=tuple(float(x) for x in quat),
                    centre_px=centre,
                )
            )
        image, q = _camera_effects(rng, img, cfg)
        return Frame(image, K.copy(), R_wc, cam_pos, objects, q)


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


def _occluder_mask(rng: np.random.Generator, cov: np.ndarray, W: int, H: int) -> np.ndarray:
    """A blob (ellipse or polygon, e.g. a branch or a pole) over part of the coverage's box."""
    ys, xs = np.nonzero(cov > 0.3)
    mask = np.zeros((H, W), np.float32)
    if xs.size == 0:
        return mask
    x0, x1, y0, y1 = xs.min(), xs.max() + 1, ys.min(), ys.max() + 1
    bw, bh = max(2, x1 - x0), max(2, y1 - y0)
    cx = rng.uniform(x0 - 0.3 * bw, x1 + 0.3 * bw)
    cy = rng.uniform(y0 - 0.3 * bh, y1 + 0.3 * bh)
    if rng.random() < 0.5:
        axes = (int(max(1, rng.uniform(0.2, 0.6) * bw)), int(max(1, rng.uniform(0.2, 0.6) * bh)))
        cv2.ellipse(
            mask, (int(cx), int(cy)), axes, rng.uniform(0, 180), 0, 360, 1.0, -1, cv2.LINE_AA
        )
    else:  # a straight bar (pole, wire, branch)
        ang = rng.uniform(0, math.pi)
        L = 3 * max(bw, bh)
        p0 = (int(cx - L * math.cos(ang)), int(cy - L * math.sin(ang)))
        p1 = (int(cx + L * math.cos(ang)), int(cy + L * math.sin(ang)))
        cv2.line(mask, p0, p1, 1.0, int(max(1, rng.uniform(0.1, 0.4) * min(bw, bh))), cv2.LINE_AA)
    return mask


def _camera_effects(
    rng: np.random.Generator, img: np.ndarray, cfg: SynthConfig
) -> tuple[np.ndarray, int]:
    """Exposure, white balance and gamma jitter, blur, noise; returns (uint8 RGB, JPEG quality)."""
    gain = (rng.uniform(0.75, 1.25) * rng.uniform(0.92, 1.08, 3)).astype(np.float32)
    img = np.clip(img * gain, 0, 1) ** np.float32(rng.uniform(0.8, 1.25))
    if rng.random() < 0.5:
        s = rng.uniform(0.3, 1.1)
        img = cv2.GaussianBlur(img, (0, 0), s)
    if rng.random() < 0.15:  # motion blur along a random direction
        L = int(rng.integers(3, 7))
        k = np.zeros((L, L), np.float32)
        ang = rng.uniform(0, math.pi)
        c = (L - 1) / 2
        cv2.line(
            k,
            (round(c - c * math.cos(ang)), round(c - c * math.sin(ang))),
            (round(c + c * math.cos(ang)), round(c + c * math.sin(ang))),
            1.0,
            1,
        )
        img = cv2.filter2D(img, -1, k / k.sum())
    sigma = rng.uniform(0.0, 0.025)
    noise = rng.standard_normal(img.shape, dtype=np.float32)
    img = img + noise * np.float32(sigma) * np.sqrt(np.clip(img, 0.02, 1))
    out = np.clip(img * 255 + 0.5, 0, 255).astype(np.uint8)
    q = int(rng.integers(cfg.jpeg_quality[0], cfg.jpeg_quality[1] + 1))
    return out, q


def encode_jpeg(image: np.ndarray, quality: int) -> bytes:
    """RGB uint8 (H, W, 3) → JPEG bytes at ``quality`` (the JPEG artefacts are part of the data)."""
    ok, buf = cv2.imencode(
        ".jpg", cv2.cvtColor(image, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality]
    )
    if not ok:
        raise DatasetError("synth: JPEG encoding failed")
    return buf.tobytes()


def iter_frames(
    n: int, seed: int, cfg: SynthConfig | None = None, K: np.ndarray | None = None
) -> Iterator[Frame]:
    """``n`` frames from generator seed ``seed`` (frame i depends only on (seed, i))."""
    cfg = cfg or SynthConfig()
    with SceneRenderer(cfg, K=K) as r:
        for i in range(n):
            yield r.frame(np.random.default_rng([seed, i]))
