"""Pinhole camera: intrinsics, poses, projection helpers and off-screen rendering with PyBullet.

Conventions
-----------
- Pixels follow OpenCV: ``u`` to the right, ``v`` down, the *centre* of pixel (col, row) is at
  (u, v) = (col, row); the image spans [−0.5, W − 0.5] × [−0.5, H − 0.5].
- Camera axes follow OpenCV: x right, y down, z forward (optical axis). ``CameraPose.rotation`` is
  R (3, 3) world←camera (its columns are the camera axes in ENU) and ``position`` the optical
  centre in ENU metres; a world point X maps to camera coordinates Rᵀ (X − C).
- Intrinsics: ``K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`` with square pixels, fx = fy from the
  diagonal field of view over the image diagonal (W² + H²)^½ in pixels, and the principal point at
  the image centre, cx = (W − 1)/2, cy = (H − 1)/2 in the convention above.
- Bearings and angles: a unit bearing in the world (ENU) frame is also the bearing in the
  observer's local level frame (ENU axes at the observer); azimuth θ = atan2(y, x) (CCW from east),
  elevation φ = asin(z).

Rendering: PyBullet's TinyRenderer (CPU, ``ER_TINY_RENDERER``), shadows off. The OpenGL projection
matrix is built from K directly (so any principal point and crop windows work, and TinyRenderer's
half-pixel raster offsets are compensated); up to those offsets it equals
``computeProjectionMatrixFOV`` with the *vertical* FOV 2·atan(H / (2 fy)) and aspect W/H.
PyBullet matrices are column-major. The depth buffer is the non-linear z-buffer d ∈ [0, 1]; depth
along the optical axis is z = far·near / (far − (far − near)·d).

Ground-truth boxes: the segmentation mask holds PyBullet body ids (all links of a body share the
id, so a vehicle's links are merged); bodies map to participants through ``world.owner_of``.
``visible_fraction`` = visible pixels / pixels the vehicle would cover if it were alone in the
world (every other body made invisible), counted in an image that extends past the frame edge,
so it falls for occlusion *and* for being cut off. The alone image is a second TinyRenderer render
through a crop window around the vehicle (same K, shifted principal point), grown until the
vehicle's pixels no longer touch the crop border, up to three frame sizes centred on the frame
(beyond that the count, and so the fraction, is a lower bound / upper bound respectively).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Sequence

import cv2
import numpy as np
import pybullet as pb

from testbed.errors import ConfigError

H20_WIDE_DIAGONAL_FOV_DEG = 82.9  # DJI Zenmuse H20 wide camera, DJI spec sheet
# TinyRenderer samples pixel corners of a bottom-up buffer: column/row offsets of its raster from
# OpenCV pixel centres (derivation in gl_projection_matrix).
TINY_U_SHIFT = 0.0
TINY_V_SHIFT = 1.0


@dataclasses.dataclass(frozen=True)
class CameraIntrinsics:
    """Image size and lens of a pinhole camera; defaults from the DJI Zenmuse H20 wide camera.

    ``width``, ``height``: pixels (default 640 × 480, the H20 wide sensor's 4:3 aspect at a
    detector-sized resolution; assumption). ``diagonal_fov_deg``: 82.9° (H20 wide camera spec).
    ``near``, ``far``: clip distances in metres (assumptions: 0.1 m, 500 m; float32 depth then
    resolves about z²·6e-8/near ≈ 0.5 mm at 30 m).
    """

    width: int = 640
    height: int = 480
    diagonal_fov_deg: float = H20_WIDE_DIAGONAL_FOV_DEG
    near: float = 0.1
    far: float = 500.0

    def __post_init__(self) -> None:
        if self.width < 1 or self.height < 1:
            raise ConfigError(
                f"camera: width and height must be >= 1, got {self.width}×{self.height}")
        if not 0.0 < self.diagonal_fov_deg < 180.0:
            raise ConfigError(
                f"camera: diagonal_fov_deg must be in (0, 180), got {self.diagonal_fov_deg}")
        if not 0.0 < self.near < self.far:
            raise ConfigError(f"camera: need 0 < near < far, got near={self.near}, far={self.far}")

    @property
    def focal_px(self) -> float:
        """fx = fy (pixels) = half the image diagonal / tan(diagonal FOV / 2)."""
        half_diag = 0.5 * math.hypot(self.width, self.height)
        return half_diag / math.tan(math.radians(self.diagonal_fov_deg) / 2.0)

    @property
    def cx(self) -> float:
        return (self.width - 1) / 2.0

    @property
    def cy(self) -> float:
        return (self.height - 1) / 2.0

    @property
    def K(self) -> np.ndarray:
        """OpenCV camera matrix (3, 3)."""
        f = self.focal_px
        return np.array([[f, 0.0, self.cx], [0.0, f, self.cy], [0.0, 0.0, 1.0]])

    @property
    def horizontal_fov_deg(self) -> float:
        return math.degrees(2.0 * math.atan(self.width / (2.0 * self.focal_px)))

    @property
    def vertical_fov_deg(self) -> float:
        """The FOV ``computeProjectionMatrixFOV`` expects."""
        return math.degrees(2.0 * math.atan(self.height / (2.0 * self.focal_px)))


def gl_projection_matrix(
    K: np.ndarray, width: int, height: int, near: float, far: float
) -> tuple[float, ...]:
    """PyBullet (column-major, 16 floats) projection matrix that renders exactly as ``K``.

    Derivation: OpenGL camera axes are (x, −y, −z) of OpenCV's, so x_ndc = P00·X/Z − P02 and
    y_ndc = −P11·Y/Z − P12 (X, Y, Z in OpenCV camera coordinates). TinyRenderer fills the pixel
    whose *corner* coordinates (i, j) of its bottom-up buffer satisfy i = (x_ndc + 1)·W/2 and
    j = (y_ndc + 1)·H/2, then flips rows, so image column u = i and row v = H − 1 − j. Requiring
    u = fx·X/Z + cx and v = fy·Y/Z + cy gives P00 = 2fx/W, P02 = 1 − 2(cx + 0)/W,
    P11 = 2fy/H, P12 = 2(cy + 1)/H − 1 (the shifts :data:`TINY_U_SHIFT`, :data:`TINY_V_SHIFT`).
    Checked by ``tests/sensing/test_camera_render.py``: a rendered box's mask equals, pixel for
    pixel, the mask of pixel-centre rays (from K) that hit it. Depth rows are the standard
    perspective ones.
    """
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    P = np.zeros((4, 4))
    P[0, 0] = 2.0 * fx / width
    P[0, 2] = 1.0 - 2.0 * (cx + TINY_U_SHIFT) / width
    P[1, 1] = 2.0 * fy / height
    P[1, 2] = 2.0 * (cy + TINY_V_SHIFT) / height - 1.0
    P[2, 2] = -(far + near) / (far - near)
    P[2, 3] = -2.0 * far * near / (far - near)
    P[3, 2] = -1.0
    return tuple(P.T.ravel())


def depth_from_zbuffer(zbuf: np.ndarray, near: float, far: float) -> np.ndarray:
    """Metric depth along the optical axis (m) from PyBullet's z-buffer; ``inf`` where empty.

    z = far·near / (far − (far − near)·d), evaluated in float64 (the subtraction cancels badly in
    float32) and returned as float32. "Empty" is z ≥ 0.999·far (the cleared buffer reads d ≈ 1).
    """
    empty_d = (far - far * near / (0.999 * far)) / (far - near)  # d at z = 0.999·far
    z = np.asarray(zbuf, dtype=np.float64)
    empty = z >= empty_d
    z *= -(far - near)
    z += far
    np.divide(far * near, z, out=z)
    z[empty] = np.inf
    return z.astype(np.float32)


def _look_rotation(forward: np.ndarray, up: np.ndarray) -> np.ndarray:
    f = np.asarray(forward, float)
    f = f / np.linalg.norm(f)
    right = np.cross(f, np.asarray(up, float))
    n = np.linalg.norm(right)
    if n < 1e-9:  # looking straight along ``up``: pick any right angle
        right = np.cross(f, [1.0, 0.0, 0.0])
        n = np.linalg.norm(right)
    right /= n
    down = np.cross(f, right)
    return np.column_stack([right, down, f])


def yaw_pitch_rotation(yaw: float, pitch: float) -> np.ndarray:
    """R world←camera (OpenCV axes) for a level camera (no roll) facing azimuth ``yaw`` (rad, CCW
    from east) and elevation ``pitch`` (rad, + up)."""
    cy_, sy = math.cos(yaw), math.sin(yaw)
    cp, sp = math.cos(pitch), math.sin(pitch)
    f = np.array([cp * cy_, cp * sy, sp])
    right = np.array([sy, -cy_, 0.0])
    return np.column_stack([right, np.cross(f, right), f])


@dataclasses.dataclass(frozen=True)
class CameraPose:
    """Optical centre ``position`` (3,) ENU m and ``rotation`` (3, 3) world←camera (OpenCV axes)."""

    position: np.ndarray
    rotation: np.ndarray

    @classmethod
    def look_at(cls, position: Sequence[float], target: Sequence[float],
                up: Sequence[float] = (0.0, 0.0, 1.0)) -> CameraPose:
        """Camera at ``position`` looking at ``target`` (both ENU m), image x axis level."""
        p = np.asarray(position, float)
        return cls(p, _look_rotation(np.asarray(target, float) - p, np.asarray(up, float)))

    def world_to_camera(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) ENU points → (N, 3) camera coordinates (m)."""
        return (np.atleast_2d(np.asarray(points, float)) - self.position) @ self.rotation

    def opencv_extrinsics(self) -> tuple[np.ndarray, np.ndarray]:
        """(rvec (3,), tvec (3,)) as ``cv2.projectPoints`` expects: X_cam = R_cw X + t."""
        R_cw = self.rotation.T
        rvec, _ = cv2.Rodrigues(R_cw)
        return rvec.ravel(), -R_cw @ self.position

    def view_matrix(self) -> tuple[float, ...]:
        """PyBullet view matrix (column-major, 16 floats): world → OpenGL camera (x, −y, −z)."""
        R_gl = self.rotation.T * np.array([[1.0], [-1.0], [-1.0]])
        V = np.eye(4)
        V[:3, :3] = R_gl
        V[:3, 3] = -R_gl @ self.position
        return tuple(V.T.ravel())


def project_points(
    points: np.ndarray, K: np.ndarray, pose: CameraPose
) -> tuple[np.ndarray, np.ndarray]:
    """World points (N, 3) → pixels (N, 2) and depth z (N,) m along the optical axis.

    Points with z ≤ 0 (behind the camera) get NaN pixels.
    """
    pc = pose.world_to_camera(points)
    z = pc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = np.column_stack([K[0, 0] * pc[:, 0] / z + K[0, 2], K[1, 1] * pc[:, 1] / z + K[1, 2]])
    uv[z <= 0] = np.nan
    return uv, z


def pixel_to_bearing_camera(uv: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Pixels (N, 2) → unit bearings (N, 3) in the camera frame (OpenCV axes)."""
    uv = np.atleast_2d(np.asarray(uv, float))
    rays = np.column_stack([(uv[:, 0] - K[0, 2]) / K[0, 0], (uv[:, 1] - K[1, 2]) / K[1, 1],
                            np.ones(len(uv))])
    return rays / np.linalg.norm(rays, axis=1, keepdims=True)


def pixel_to_bearing_world(uv: np.ndarray, K: np.ndarray, pose: CameraPose) -> np.ndarray:
    """Pixels (N, 2) → unit bearings (N, 3) in ENU (= the observer's local level frame)."""
    return pixel_to_bearing_camera(uv, K) @ pose.rotation.T


def azimuth_elevation(bearings: np.ndarray) -> np.ndarray:
    """Bearings (N, 3) in the local level frame → (N, 2) of azimuth θ = atan2(y, x) and
    elevation φ = asin(z / |b|), radians. Bearings need not be unit length."""
    b = np.atleast_2d(np.asarray(bearings, float))
    r = np.linalg.norm(b, axis=1)
    return np.column_stack([np.arctan2(b[:, 1], b[:, 0]), np.arcsin(np.clip(b[:, 2] / r, -1, 1))])


@dataclasses.dataclass(frozen=True)
class VehicleBox:
    """Ground truth of one participant in one frame.

    ``box`` (x_min, y_min, x_max, y_max) in pixels (OpenCV convention): the outer edges of the
    extreme visible pixels, so it contains every visible point's projection. ``pixels``: visible
    pixel count. ``full_pixels``: pixel count if alone, including beyond the frame edge (None when
    visibility was not computed). ``visible_fraction`` = pixels / full_pixels. ``occluded``: some
    in-frame pixels of the alone image are covered by other bodies. ``truncated``: the alone image
    reaches past the frame edge (without visibility: the box touches the frame edge).
    """

    name: str
    body_ids: tuple[int, ...]
    box: tuple[float, float, float, float]
    pixels: int
    full_pixels: int | None = None
    visible_fraction: float | None = None
    occluded: bool | None = None
    truncated: bool = False


@dataclasses.dataclass(frozen=True)
class Frame:
    """One rendered image and its ground truth.

    ``rgb`` (H, W, 3) uint8; ``depth`` (H, W) float32 m along the optical axis (inf: nothing);
    ``segmentation`` (H, W) int32 PyBullet body ids, −1 for background (None if not rendered);
    ``K`` (3, 3); ``pose`` the camera pose; ``boxes`` per visible participant; ``t`` world time s.
    """

    t: float
    rgb: np.ndarray
    depth: np.ndarray
    segmentation: np.ndarray | None
    K: np.ndarray
    pose: CameraPose
    boxes: tuple[VehicleBox, ...] = ()
    camera: str = "camera"

    def box(self, name: str) -> VehicleBox | None:
        """The box of participant ``name``, or None if it is not visible."""
        return next((b for b in self.boxes if b.name == name), None)

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return project_points(points, self.K, self.pose)

    def bearing_camera(self, uv: np.ndarray) -> np.ndarray:
        return pixel_to_bearing_camera(uv, self.K)

    def bearing_world(self, uv: np.ndarray) -> np.ndarray:
        return pixel_to_bearing_world(uv, self.K, self.pose)

    def azimuth_elevation(self, uv: np.ndarray) -> np.ndarray:
        """Pixels (N, 2) → (N, 2) azimuth, elevation (rad) in the camera's local level frame."""
        return azimuth_elevation(self.bearing_world(uv))


class _Hidden:
    """Context manager: make the given bodies invisible to TinyRenderer (rgba alpha 0), restore
    their colours on exit. Touches rendering state only, never physics."""

    def __init__(self, client: int, bodies: Iterable[int]):
        self.client = client
        self.shapes: list[tuple[int, int, int, tuple[float, ...]]] = []
        for body in bodies:
            per_link: dict[int, int] = {}
            for row in pb.getVisualShapeData(body, physicsClientId=client):
                link = row[1]
                idx = per_link.get(link, 0)
                per_link[link] = idx + 1
                self.shapes.append((body, link, idx, tuple(row[7])))

    def __enter__(self) -> _Hidden:
        for body, link, idx, rgba in self.shapes:
            pb.changeVisualShape(body, link, shapeIndex=idx, rgbaColor=[*rgba[:3], 0.0],
                                 physicsClientId=self.client)
        return self

    def __exit__(self, *exc: object) -> None:
        for body, link, idx, rgba in self.shapes:
            pb.changeVisualShape(body, link, shapeIndex=idx, rgbaColor=list(rgba),
                                 physicsClientId=self.client)


def _all_bodies(client: int) -> list[int]:
    return [pb.getBodyUniqueId(i, physicsClientId=client)
            for i in range(pb.getNumBodies(physicsClientId=client))]


def render(
    client: int, K: np.ndarray, width: int, height: int, pose: CameraPose, near: float, far: float,
    *, segmentation: bool = True, rgb: bool = True,
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """One TinyRenderer image: (rgb (H, W, 3) uint8, z-buffer (H, W) float32, seg or None)."""
    flags = 0 if segmentation else pb.ER_NO_SEGMENTATION_MASK
    _, _, rgba, zbuf, seg = pb.getCameraImage(
        width, height, pose.view_matrix(), gl_projection_matrix(K, width, height, near, far),
        shadow=0, renderer=pb.ER_TINY_RENDERER, flags=flags, physicsClientId=client,
    )
    rgba = np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)
    zbuf = np.asarray(zbuf, dtype=np.float32).reshape(height, width)
    seg_arr = np.asarray(seg, dtype=np.int32).reshape(height, width) if segmentation else None
    # cv2's SIMD channel drop is much faster than numpy's strided copy of rgba[..., :3].
    return (cv2.cvtColor(rgba, cv2.COLOR_RGBA2RGB) if rgb else rgba), zbuf, seg_arr


class Camera:
    """Renders frames of a :class:`~testbed.sim.world.World` from any pose.

    ``exclude``: participant names that get no box (the camera's own vehicle); ``hidden``:
    participant names or PyBullet body ids not rendered at all (e.g. ``world.plane_id``: the
    ground plane is most of TinyRenderer's time when it fills the view, see the benchmark).
    """

    def __init__(self, world, intrinsics: CameraIntrinsics | None = None, name: str = "camera"):
        self.world = world
        self.intrinsics = intrinsics or CameraIntrinsics()
        self.name = name

    def _bodies_of(self, owners: Iterable[str | int]) -> list[int]:
        """Body ids owned by the named participants, plus any body ids given directly."""
        names = {o for o in owners if isinstance(o, str)}
        ids = {int(o) for o in owners if not isinstance(o, str)}
        return [b for b in _all_bodies(self.world.client)
                if b in ids or self.world.owner_of(b) in names]

    def capture(
        self, pose: CameraPose, *, segmentation: bool = True, visibility: bool = True,
        exclude: Sequence[str] = (), hidden: Sequence[str | int] = (),
    ) -> Frame:
        """Render one frame from ``pose``.

        ``segmentation=False`` is the fast path (RGB and depth only, no boxes);
        ``visibility=False`` skips the alone renders (boxes without visible fraction / occlusion).
        """
        intr = self.intrinsics
        K = intr.K
        client = self.world.client
        with _Hidden(client, self._bodies_of(hidden)):
            rgb, zbuf, seg = render(client, K, intr.width, intr.height, pose, intr.near, intr.far,
                                    segmentation=segmentation)
            boxes = ()
            if seg is not None:
                skip = set(exclude) | {h for h in hidden if isinstance(h, str)}
                boxes = self._boxes(seg, pose, skip, visibility)
        depth = depth_from_zbuffer(zbuf, intr.near, intr.far)
        return Frame(t=self.world.time, rgb=rgb, depth=depth, segmentation=seg, K=K, pose=pose,
                     boxes=boxes, camera=self.name)

    # -- ground truth -----------------------------------------------------------------------------
    def _boxes(self, seg: np.ndarray, pose: CameraPose, exclude: set[str],
               visibility: bool) -> tuple[VehicleBox, ...]:
        # Only owned bodies can get a box; comparing per candidate body beats a bincount of ids.
        owners: dict[str, list[int]] = {}
        counts: dict[int, int] = {}
        for body in _all_bodies(self.world.client):
            owner = self.world.owner_of(body)
            if owner is None or owner in exclude:
                continue
            n = int(np.count_nonzero(seg == body))
            if n:
                counts[body] = n
                owners.setdefault(owner, []).append(body)
        H, W = seg.shape
        out = []
        for owner, bodies in sorted(owners.items()):
            mask = np.isin(seg, bodies) if len(bodies) > 1 else seg == bodies[0]
            rows = np.flatnonzero(mask.any(axis=1))
            cols = np.flatnonzero(mask.any(axis=0))
            box = (cols[0] - 0.5, rows[0] - 0.5, cols[-1] + 0.5, rows[-1] + 0.5)
            pixels = sum(counts[b] for b in bodies)
            if not visibility:
                edge = rows[0] == 0 or cols[0] == 0 or rows[-1] == H - 1 or cols[-1] == W - 1
                out.append(VehicleBox(owner, tuple(bodies), box, pixels, truncated=bool(edge)))
                continue
            # Every body of the owner, not only those seen: a hidden part still covers pixels.
            all_bodies = self._bodies_of([owner])
            full, in_frame = self._alone_pixels(all_bodies, pose, box)
            frac = pixels / full if full else 0.0
            tol = max(2, int(0.01 * in_frame))  # rasterisation of a shifted window may flip edges
            out.append(VehicleBox(
                owner, tuple(bodies), box, pixels, full_pixels=full,
                visible_fraction=min(1.0, frac), occluded=bool(in_frame - pixels > tol),
                truncated=bool(full > in_frame),
            ))
        return tuple(out)

    def _alone_pixels(self, bodies: list[int], pose: CameraPose,
                      box: tuple[float, float, float, float]) -> tuple[int, int]:
        """(pixels if alone, of which inside the frame) for the union of ``bodies``."""
        intr = self.intrinsics
        W, H = intr.width, intr.height
        K = intr.K
        client = self.world.client
        # Start window: the visible box ∪ the projected collision AABBs, padded by 25 %.
        x0, y0, x1, y1 = box[0] + 0.5, box[1] + 0.5, box[2] + 0.5, box[3] + 0.5
        corners = []
        for b in bodies:
            for link in range(-1, pb.getNumJoints(b, physicsClientId=client)):
                lo, hi = pb.getAABB(b, link, physicsClientId=client)
                corners += [[(lo, hi)[i][0], (lo, hi)[j][1], (lo, hi)[k][2]]
                            for i in (0, 1) for j in (0, 1) for k in (0, 1)]
        uv, z = project_points(np.asarray(corners), K, pose)
        cap = (-W, -H, 2 * W, 2 * H)
        if np.all(z > intr.near):
            x0, y0 = min(x0, uv[:, 0].min()), min(y0, uv[:, 1].min())
            x1, y1 = max(x1, uv[:, 0].max()), max(y1, uv[:, 1].max())
        else:
            x0, y0, x1, y1 = cap
        others = [b for b in _all_bodies(client) if b not in set(bodies)]
        with _Hidden(client, others):
            while True:
                pad_x, pad_y = 0.25 * (x1 - x0) + 2, 0.25 * (y1 - y0) + 2
                cx0 = int(max(cap[0], math.floor(x0 - pad_x)))
                cy0 = int(max(cap[1], math.floor(y0 - pad_y)))
                cx1 = int(min(cap[2], math.ceil(x1 + pad_x)))
                cy1 = int(min(cap[3], math.ceil(y1 + pad_y)))
                Kc = K.copy()
                Kc[0, 2] -= cx0
                Kc[1, 2] -= cy0
                _, _, seg = render(client, Kc, cx1 - cx0, cy1 - cy0, pose, intr.near, intr.far,
                                   segmentation=True, rgb=False)
                mask = np.isin(seg, bodies)
                touches = (mask[0].any() and cy0 > cap[1]) or (mask[-1].any() and cy1 < cap[3]) \
                    or (mask[:, 0].any() and cx0 > cap[0]) or (mask[:, -1].any() and cx1 < cap[2])
                if not touches:
                    break
                w, h = cx1 - cx0, cy1 - cy0  # grow: three times the window, same centre
                x0, y0, x1, y1 = cx0 - w, cy0 - h, cx1 + w, cy1 + h
        full = int(mask.sum())
        fx0, fy0 = max(0, -cx0), max(0, -cy0)
        fx1, fy1 = min(cx1 - cx0, W - cx0), min(cy1 - cy0, H - cy0)
        in_frame = int(mask[fy0:fy1, fx0:fx1].sum()) if fx1 > fx0 and fy1 > fy0 else 0
        return full, in_frame
