"""The replay's camera images: the physics world seen through the M300's gimbal camera.

Image formation is the detector's training renderer (:mod:`detectors.synth`) driven by the physics
world: a render-only PyBullet client holds a copy of each airframe; every frame, each vehicle in
view (all but the camera's host) is placed at its true pose and rendered by TinyRenderer into a
window around its projection (the exact pinhole geometry of a full-frame render, anti-aliased, at
a fraction of the cost: a full 640×480 TinyRenderer frame with the ground plane takes ≈ 200 ms
here, a window a few ms — see ``dpi-testbed bench --only render``), composited far to near over a
procedural sky/ground in the same camera geometry, then sensor noise is added. The background's
weather and textures (:class:`detectors.synth.BackgroundStyle`) are drawn once per trial (seeded
from the trial) and composed for each frame's camera attitude, so the horizon moves with the
camera and nothing flickers; the sensor noise is drawn per frame.

Ground-truth boxes come from each vehicle's composited coverage (pixels with coverage ≥ 0.3, as
the training labels), with its visible fraction.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from detectors.synth import (
    BackgroundStyle,
    SceneRenderer,
    SynthConfig,
    TargetSpec,
    paste_alpha,
    paste_layer,
)
from testbed.airframe import Airframe
from testbed.camera import CameraPose
from testbed.state import VehicleState

LABEL_COVERAGE = 0.3  # as the detector's training labels (SynthConfig.label_coverage)
SENSOR_NOISE_SIGMA = 0.01  # photon-like noise std at full scale (assumption, mid of training range)


@dataclasses.dataclass(frozen=True)
class TruthBox:
    """Ground truth of one vehicle in a replay frame: ``box`` (x0, y0, x1, y1) px,
    ``visible_fraction`` of its coverage inside the frame, ``range_m`` from the camera."""

    name: str
    box: tuple[float, float, float, float]
    visible_fraction: float
    range_m: float


@dataclasses.dataclass(frozen=True)
class ReplayFrame:
    """One camera frame: ``rgb`` (H, W, 3) uint8, true ``K`` and ``pose``, ``truth`` boxes."""

    t: float
    rgb: np.ndarray
    K: np.ndarray
    pose: CameraPose
    truth: tuple[TruthBox, ...]


class ReplayCamera:
    """Renders frames of ``airframes`` (participant name → Airframe) seen from a camera pose."""

    def __init__(self, airframes: dict[str, Airframe], K: np.ndarray, width: int, height: int,
                 seed: int):
        self.K = np.asarray(K, float)
        self.width, self.height = int(width), int(height)
        self.cfg = SynthConfig(width=self.width, height=self.height)
        specs = {af.name: TargetSpec(af.name, i, af.urdf_path, float(af.span_m))
                 for i, af in enumerate({a.name: a for a in airframes.values()}.values())}
        self.renderer = SceneRenderer(self.cfg, targets=tuple(specs.values()), distractors=(),
                                      K=self.K)
        self.radius = {name: 0.5 * float(af.span_m) * 1.15 for name, af in airframes.items()}
        self.body = {name: self.renderer.bodies[(af.name, 1.0)] for name, af in airframes.items()}
        self.background = BackgroundStyle.draw(np.random.default_rng([seed, 2]), self.width,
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
        img = self.background.compose(self.K, R_wc)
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
        truth = []
        transp = np.ones((H, W), np.float32)
        for name, u0, v0, a, rng_m in reversed(layers):  # nearest first
            full = np.zeros((H, W), np.float32)
            paste_alpha(full, u0, v0, a)
            vis = full * transp
            transp = transp * (1.0 - full)
            ys, xs = np.nonzero(vis >= LABEL_COVERAGE)
            if not xs.size:
                continue
            total = float(a.sum())
            truth.append(TruthBox(name, (float(xs.min()) - 0.5, float(ys.min()) - 0.5,
                                         float(xs.max()) + 0.5, float(ys.max()) + 0.5),
                                  float(vis.sum()) / total if total > 0 else 0.0, rng_m))
        noise = self.noise_rng.standard_normal(img.shape, dtype=np.float32)
        img = img + noise * np.float32(SENSOR_NOISE_SIGMA) * np.sqrt(np.clip(img, 0.02, 1))
        rgb = np.clip(img * 255 + 0.5, 0, 255).astype(np.uint8)
        return ReplayFrame(t, rgb, self.K, pose, tuple(truth))


def true_range(a: VehicleState, b: VehicleState) -> float:
    """Distance between two vehicles' centres of mass, m."""
    return float(np.linalg.norm(a.position - b.position))


def heading_of(state: VehicleState) -> float:
    """Yaw of the body x axis, rad CCW from east."""
    fwd = state.rotation.apply([1.0, 0.0, 0.0])
    return math.atan2(fwd[1], fwd[0])
