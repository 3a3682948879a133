"""The replay's camera images: the physics world seen through the M300's gimbal camera.

Image formation is the simulator's renderer (:mod:`testbed.sensing.render`, which the detector's
training frames use too) driven by the physics world: a render-only PyBullet client holds a copy
of each airframe; every frame, each vehicle in view (all but the camera's host) is placed at its
true pose and rendered by TinyRenderer into a window around its projection (the exact pinhole
geometry of a full-frame render, anti-aliased, at a fraction of its cost — see ``dpi-testbed bench
--only render``), composited far to near over a procedural sky/ground in the same camera
geometry, then sensor noise is added. The background's weather and textures
(:class:`testbed.sensing.scenery.Scenery`) are drawn once per trial (seeded from the trial)
and composed for each frame's camera attitude, so the horizon moves with the camera and nothing
flickers; the sensor noise is drawn per frame.

Ground-truth boxes come from each vehicle's composited coverage (pixels with coverage ≥ 0.3, as
the training labels), with its visible fraction (of its coverage, after the frame edges and the
nearer vehicles) and the nearer vehicles that cover part of it (``occluded_by``). A vehicle whose
own coverage lies in the frame but is hidden entirely by nearer ones gets no box; the frame names
it in ``hidden``.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from testbed.sensing.camera import CameraPose
from testbed.sensing.render import BodyRenderer, TargetSpec, paste_layer
from testbed.sensing.scenery import Scenery
from testbed.sim.airframe import Airframe
from testbed.sim.state import VehicleState

#: a nearer vehicle counts as occluding one behind when it hides this much coverage (px)
OCCLUSION_MIN_PX = 1.0
LABEL_COVERAGE = 0.3  # as the detector's training labels (SynthConfig.label_coverage)
# render settings, as the detector's training frames (SynthConfig's defaults)
SUPERSAMPLE_TARGET_PX = 96  # render windows at least this many px across
MAX_SUPERSAMPLE = 8
NEAR_CLIP_M = 0.05
SENSOR_NOISE_SIGMA = 0.01  # photon-like noise std at full scale (assumption, mid of training range)


@dataclasses.dataclass(frozen=True)
class TruthBox:
    """Ground truth of one vehicle in a replay frame: ``box`` (x0, y0, x1, y1) px,
    ``visible_fraction`` of its coverage inside the frame, ``range_m`` from the camera,
    ``occluded_by``: the nearer vehicles that hide at least :data:`OCCLUSION_MIN_PX` of it."""

    name: str
    box: tuple[float, float, float, float]
    visible_fraction: float
    range_m: float
    occluded_by: tuple[str, ...] = ()


@dataclasses.dataclass(frozen=True)
class ReplayFrame:
    """One camera frame: ``rgb`` (H, W, 3) uint8, true ``K`` and ``pose``, ``truth`` boxes;
    ``hidden``: vehicles inside the frame hidden entirely by nearer ones (no box)."""

    t: float
    rgb: np.ndarray
    K: np.ndarray
    pose: CameraPose
    truth: tuple[TruthBox, ...]
    hidden: tuple[str, ...] = ()


class ReplayCamera:
    """Renders frames of ``airframes`` (participant name → Airframe) seen from a camera pose."""

    def __init__(self, airframes: dict[str, Airframe], K: np.ndarray, width: int, height: int,
                 seed: int):
        self.K = np.asarray(K, float)
        self.width, self.height = int(width), int(height)
        specs = {af.name: TargetSpec(af.name, i, af.urdf_path, float(af.span_m))
                 for i, af in enumerate({a.name: a for a in airframes.values()}.values())}
        self.renderer = BodyRenderer(tuple(specs.values()), self.K, self.width, self.height,
                                     supersample_target_px=SUPERSAMPLE_TARGET_PX,
                                     max_supersample=MAX_SUPERSAMPLE, near_clip_m=NEAR_CLIP_M)
        self.radius = {name: 0.5 * float(af.span_m) * 1.15 for name, af in airframes.items()}
        self.body = {name: self.renderer.bodies[(af.name, 1.0)] for name, af in airframes.items()}
        self.background = Scenery.draw(np.random.default_rng([seed, 2]), self.width,
                                               self.height)
        rng = np.random.default_rng(seed)
        self.light = {  # one light per trial (the sun does not move in 14 s)
            "lightDirection": (rng.normal(size=3) + np.array([0.0, 0.0, 1.5])).tolist(),
            "lightColor": rng.uniform(0.85, 1.0, 3).tolist(),
            "lightAmbientCoeff": float(rng.uniform(0.35, 0.8)),
            "lightDiffuseCoeff": float(rng.uniform(0.3, 0.8)),
            "lightSpecularCoeff": float(rng.uniform(0.0, 0.4)),
        }
        self.noise_rng = np.random.default_rng([seed, 1])

    def close(self) -> None:
        self.renderer.close()

    def capture(self, t: float, pose: CameraPose, states: dict[str, VehicleState]) -> ReplayFrame:
        """Render the vehicles in ``states`` (name → true state) from ``pose``."""
        W, H = self.width, self.height
        R_wc, cam = pose.rotation, pose.position
        img = self.background.compose(self.K, R_wc, float(cam[2]))
        order = sorted(states, key=lambda n: -float(np.linalg.norm(states[n].position - cam)))
        layers = []
        for name in order:
            st = states[name]
            out = self.renderer.render_body(self.body[name], self.radius[name], st.position,
                                            st.quaternion, R_wc, cam, self.light)
            if out is None:
                continue
            u0, v0, prem, a = out
            paste_layer(img, u0, v0, prem, a)
            layers.append((name, u0, v0, a, float(np.linalg.norm(st.position - cam))))
        truth, hidden = [], []
        nearer: list[tuple[str, int, int, np.ndarray]] = []  # windows of the layers in front
        for name, u0, v0, a, rng_m in reversed(layers):  # nearest first
            vis = a.copy()
            by = tuple(nn for nn, nu, nv, na in nearer  # occlusion by nearer layers
                       if _attenuate(vis, u0, v0, nu, nv, na) >= OCCLUSION_MIN_PX)
            nearer.append((name, u0, v0, a))
            # visible coverage inside the frame
            inside = _clip_window(vis, u0, v0, W, H)
            if inside is None:
                continue
            win, du, dv = inside
            ys, xs = np.nonzero(win >= LABEL_COVERAGE)
            if not xs.size:
                own = _clip_window(a, u0, v0, W, H)[0]  # the same window, nothing in front
                if by and (own >= LABEL_COVERAGE).any():
                    hidden.append(name)
                continue
            total = float(a.sum())
            truth.append(TruthBox(name, (float(xs.min() + du) - 0.5, float(ys.min() + dv) - 0.5,
                                         float(xs.max() + du) + 0.5, float(ys.max() + dv) + 0.5),
                                  float(win.sum()) / total if total > 0 else 0.0, rng_m, by))
        noise = self.noise_rng.standard_normal(img.shape, dtype=np.float32)
        noise *= np.float32(SENSOR_NOISE_SIGMA)
        noise *= np.sqrt(np.clip(img, 0.02, 1))
        img += noise
        np.clip(img, 0.0, 1.0, out=img)
        img *= 255.0
        img += 0.5
        rgb = img.astype(np.uint8)
        return ReplayFrame(t, rgb, self.K, pose, tuple(truth), tuple(hidden))


def _clip_window(win: np.ndarray, u0: int, v0: int, W: int, H: int
                 ) -> tuple[np.ndarray, int, int] | None:
    """The part of window ``win`` (top-left at frame pixel (u0, v0)) inside a W × H frame, with
    the frame coordinates of its top-left pixel; None if it lies outside."""
    x0, y0 = max(0, u0), max(0, v0)
    x1, y1 = min(W, u0 + win.shape[1]), min(H, v0 + win.shape[0])
    if x1 <= x0 or y1 <= y0:
        return None
    return win[y0 - v0:y1 - v0, x0 - u0:x1 - u0], x0, y0


def _attenuate(vis: np.ndarray, u0: int, v0: int, nu: int, nv: int, na: np.ndarray) -> float:
    """vis ← vis · (1 − na) where window ``na`` (at (nu, nv)) overlaps window ``vis`` (at (u0,
    v0)), in place: what a nearer layer covers is not visible behind it. Returns the coverage
    removed (px)."""
    x0, y0 = max(u0, nu), max(v0, nv)
    x1 = min(u0 + vis.shape[1], nu + na.shape[1])
    y1 = min(v0 + vis.shape[0], nv + na.shape[0])
    if x1 <= x0 or y1 <= y0:
        return 0.0
    part = vis[y0 - v0:y1 - v0, x0 - u0:x1 - u0]
    before = float(part.sum())
    part *= 1.0 - na[y0 - nv:y1 - nv, x0 - nu:x1 - nu]
    return before - float(part.sum())


def true_range(a: VehicleState, b: VehicleState) -> float:
    """Distance between two vehicles' centres of mass, m."""
    return float(np.linalg.norm(a.position - b.position))


def heading_of(state: VehicleState) -> float:
    """Yaw of the body x axis, rad CCW from east."""
    fwd = state.rotation.apply([1.0, 0.0, 0.0])
    return math.atan2(fwd[1], fwd[0])
