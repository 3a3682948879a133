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
3. Each body is rendered alone by PyBullet's TinyRenderer into a window around its projection
   (:class:`testbed.sensing.render.BodyRenderer`, the simulator's image formation, shared with the
   replay's camera); the segmentation mask becomes a coverage (alpha) map.
4. The scenery in the same camera geometry (:class:`testbed.sensing.scenery.Scenery`, drawn per
   frame): sky, cloud deck, tree line and hills, textured ground seen from the camera's height
   (1.5–4 m for an observer on the ground, else 5–60 m).
5. Bodies are composited far to near (painter's order: bodies never interpenetrate), then random
   occluder blobs; then global lighting/colour jitter, vignetting, blur, sensor noise, JPEG
   artefacts.

:meth:`SynthConfig.transfer` is the detector's training config: more airframes (labelled by
rotor layout), random liveries (:data:`LIVERIES`), more drone-free frames and distractors.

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
import tempfile
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import pybullet as pb

from detectors.errors import DatasetError
from detectors.yolo.model import CLASS_NAMES
from testbed.io.paths import DETECTORS_DIR
from testbed.sensing.render import (
    BodyRenderer,
    TargetSpec,
    default_intrinsics,
    gimbal_rotation,
    paste_alpha,
    paste_layer,
)
from testbed.sensing.scenery import Scenery, value_noise

DISTRACTORS_DIR = DETECTORS_DIR / "distractors"


# the type head's classes, by rotor layout (an airframe's ``kind`` is its class name)
CLASS_OF_KIND = {name: k for k, name in enumerate(CLASS_NAMES)}

# Liveries a target may be drawn in (frame, propeller disc, motor RGBA): white, grey and black
# plastic, and an agricultural orange. A spinning propeller reads as a faint disc, so its
# colour is drawn between dark and the frame's.
LIVERIES = {
    "white": ((0.9, 0.9, 0.88, 1), (0.55, 0.55, 0.56, 1), (0.3, 0.3, 0.32, 1)),
    "light": ((0.7, 0.71, 0.72, 1), (0.25, 0.25, 0.26, 1), (0.2, 0.2, 0.22, 1)),
    "dark": ((0.32, 0.33, 0.35, 1), (0.45, 0.45, 0.47, 1), (0.15, 0.15, 0.16, 1)),
    "black": ((0.07, 0.07, 0.08, 1), (0.3, 0.3, 0.31, 1), (0.1, 0.1, 0.1, 1)),
    "orange": ((0.85, 0.45, 0.1, 1), (0.15, 0.15, 0.16, 1), (0.2, 0.2, 0.2, 1)),
}


def default_targets(extra: tuple[str, ...] = ()) -> tuple[TargetSpec, ...]:
    """The two mission airframes (quadrotor class 0, hexacopter class 1) and the ``extra``
    airframes, from ``assets/airframes`` (spans from their TOML files, class by rotor layout)."""
    from testbed.sim.airframe import load_airframe

    out = []
    for name in ("m300", "zf_f1200", *extra):
        af = load_airframe(name)
        if af.kind not in CLASS_OF_KIND:
            raise DatasetError(f"synth: airframe {name!r} is a {af.kind}; the detector's classes "
                               f"are {', '.join(CLASS_OF_KIND)}")
        out.append(TargetSpec(name, CLASS_OF_KIND[af.kind], Path(af.urdf_path),
                              float(af.span_m)))
    return tuple(out)


def default_distractors() -> tuple[TargetSpec, ...]:
    """A fixed-wing UAV (2 m span, scaled 0.6–1.2), a bird (0.25–1.0 m wing span; wings level,
    raised or lowered), a toy balloon and a kite (0.4–1.2 m)."""
    return (
        TargetSpec("fixed_wing", -1, DISTRACTORS_DIR / "fixed_wing.urdf", 2.0, (0.6, 1.2)),
        TargetSpec("bird", -1, None, 1.0, (0.25, 0.5, 1.0)),
        TargetSpec("bird/up", -1, None, 1.0, (0.25, 0.5)),
        TargetSpec("bird/down", -1, None, 1.0, (0.25, 0.5)),
        TargetSpec("balloon", -1, None, 1.0, (0.4, 0.8)),
        TargetSpec("balloon/white", -1, None, 1.0, (0.6,)),
        TargetSpec("kite", -1, None, 1.0, (0.8,)),
        TargetSpec("kite/blue", -1, None, 1.0, (1.2,)),
    )


def livery_variants(spec: TargetSpec, folder: Path) -> tuple[TargetSpec, ...]:
    """``spec`` in every livery of :data:`LIVERIES`: URDF copies with the frame, propeller and
    motor materials recoloured, written into ``folder`` (named ``"airframe/livery"``)."""
    import re

    text = spec.urdf.read_text()
    out = []
    for livery, colours in LIVERIES.items():
        t = text
        for material, rgba in zip(("frame", "prop", "motor"), colours, strict=True):
            t, k = re.subn(rf'(<material name="{material}"><color rgba=")[^"]*(")',
                           rf"\g<1>{' '.join(f'{c:g}' for c in rgba)}\g<2>", t)
            if k != 1:
                raise DatasetError(f"synth: {spec.urdf} has no single {material!r} material")
        path = folder / f"{spec.name}_{livery}.urdf"
        path.write_text(t)
        out.append(dataclasses.replace(spec, name=f"{spec.name}/{livery}", urdf=path))
    return tuple(out)


@dataclasses.dataclass(frozen=True)
class SynthConfig:
    """Generator settings. Every value here is an ASSUMPTION chosen for domain randomisation,
    except the camera (the DJI Zenmuse H20 wide camera) and the range interval (3–80 m, the
    ranges the detector must cover)."""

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
    ground_observer_p: float = 0.35  # share of frames from 1.5-4 m above the ground (else 5-60 m)
    vignetting: float = 0.35  # the most light lost in the frame corners
    extra_airframes: tuple[str, ...] = ()  # more multirotors, labelled by rotor layout
    livery_p: float = 0.0  # probability that a target wears a random livery, not its own

    @classmethod
    def transfer(cls) -> SynthConfig:
        """The detector's training frames: domain randomised for transfer to real cameras (a
        small camera quad beside the mission airframes, random liveries, more drone-free frames
        and distractors, close-ups). The default config keeps the two mission airframes in
        their own liveries: what the held-out evaluation and the range fits measure."""
        return cls(range_m=(1.5, 80.0), targets_p=(0.15, 0.55, 0.22, 0.08), distractor_p=0.4,
                   extra_airframes=("mini_quad",), livery_p=0.6)

    def folder_tag(self) -> str:
        """A prefix for dataset folders made with these settings, so that frames of different
        settings never share a folder: "" for the default, "transfer_" for :meth:`transfer`,
        else "synth<crc32 of the settings>_"."""
        if self == SynthConfig():
            return ""
        if self == SynthConfig.transfer():
            return "transfer_"
        import json
        import zlib

        doc = json.dumps(dataclasses.asdict(self), sort_keys=True).encode()
        return f"synth{zlib.crc32(doc):08x}_"

    def __post_init__(self) -> None:
        if self.width % 32 or self.height % 32:
            raise DatasetError(
                f"synth: width/height must be multiples of 32, got {self.width}×{self.height}"
            )
        lo, hi = self.range_m
        if not 0.5 < lo < hi:
            raise DatasetError(f"synth: range_m must satisfy 0.5 < min < max, got {self.range_m}")
        if not (0 <= self.livery_p <= 1 and 0 <= self.ground_observer_p <= 1
                and 0 <= self.vignetting < 1):
            raise DatasetError("synth: livery_p and ground_observer_p must be in [0, 1] and "
                               f"vignetting in [0, 1), got {self.livery_p}, "
                               f"{self.ground_observer_p}, {self.vignetting}")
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




# -- the training-scene generator ------------------------------------------------------------
class SceneRenderer(BodyRenderer):
    """Randomised training frames of ``targets`` and ``distractors`` (defaults: our airframes, a
    fixed-wing UAV and a bird) seen by a camera with intrinsics ``K`` (default: the H20 wide at
    the config's size), rendered by a :class:`BodyRenderer` with the config's render settings.

    Use as a context manager or call :meth:`close`.
    """

    def __init__(
        self,
        cfg: SynthConfig,
        targets: tuple[TargetSpec, ...] | None = None,
        distractors: tuple[TargetSpec, ...] | None = None,
        K: np.ndarray | None = None,
    ):
        self.cfg = cfg
        K = default_intrinsics(cfg.width, cfg.height) if K is None else np.asarray(K, float)
        self.targets = default_targets(cfg.extra_airframes) if targets is None else targets
        self.distractors = default_distractors() if distractors is None else distractors
        for spec in (*self.targets, *self.distractors):
            if spec.urdf is not None and not spec.urdf.exists():
                raise DatasetError(f"synth: URDF {spec.urdf} of {spec.name!r} not found")
        self._livery_dir = None
        self.liveries: dict[str, tuple[TargetSpec, ...]] = {}
        if cfg.livery_p > 0:
            self._livery_dir = tempfile.TemporaryDirectory(prefix="dpi_liveries_")
            self.liveries = {t.name: livery_variants(t, Path(self._livery_dir.name))
                             for t in self.targets}
        super().__init__(
            (*self.targets, *self.distractors, *(v for vs in self.liveries.values() for v in vs)),
            K,
            cfg.width,
            cfg.height,
            supersample_target_px=cfg.supersample_target_px,
            max_supersample=cfg.max_supersample,
            near_clip_m=cfg.near_clip_m,
        )

    def close(self) -> None:
        super().close()
        if self._livery_dir is not None:
            self._livery_dir.cleanup()
            self._livery_dir = None

    # one frame ---------------------------------------------------------------------------------
    def frame(self, rng: np.random.Generator) -> Frame:
        """One randomised frame: camera, bodies, background, occluders, labels, camera effects
        (every draw from ``rng``, in this order)."""
        cfg = self.cfg
        R_wc, cam_pos = self._draw_camera(rng)
        bg = Scenery.draw(rng, cfg.width, cfg.height).compose(self.K, R_wc, float(cam_pos[2]))
        specs = self._draw_specs(rng)
        light = _draw_light(rng)
        placed = [self._place(rng, spec, R_wc, cam_pos) for spec in specs]
        placed.sort(key=lambda t: -t[0])  # far to near
        img, layers = self._composite(bg, placed, R_wc, cam_pos, light)
        img, visible = self._occlude(rng, img, layers)
        objects = [self._label(layer, vis, R_wc, cam_pos)
                   for layer, vis in zip(layers, visible, strict=True)]
        image, q = _camera_effects(rng, img, cfg)
        return Frame(image, self.K.copy(), R_wc, cam_pos, objects, q)

    def _draw_camera(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """The gimbal's camera-to-world rotation and the camera position: 1.5–4 m up (an
        observer on the ground, with probability ``ground_observer_p``) or 5–60 m."""
        cfg = self.cfg
        yaw = rng.uniform(-math.pi, math.pi)
        pitch = math.radians(rng.uniform(*cfg.camera_pitch_deg))
        roll = math.radians(rng.normal(0, cfg.camera_roll_sigma_deg))
        z = rng.uniform(1.5, 4.0) if rng.random() < cfg.ground_observer_p else rng.uniform(5, 60)
        return gimbal_rotation(yaw, pitch, roll), np.array([0.0, 0.0, z])

    def _draw_specs(self, rng: np.random.Generator) -> list[TargetSpec]:
        """The frame's targets (0–max_targets) and, sometimes, one or two distractors."""
        cfg = self.cfg
        n_t = int(rng.choice(cfg.max_targets + 1, p=cfg.targets_p))
        specs = [self.targets[rng.integers(len(self.targets))] for _ in range(n_t)]
        if self.liveries:
            specs = [self.liveries[t.name][rng.integers(len(LIVERIES))]
                     if rng.random() < cfg.livery_p else t for t in specs]
        if self.distractors and rng.random() < cfg.distractor_p:
            specs += [
                self.distractors[rng.integers(len(self.distractors))]
                for _ in range(1 + int(rng.random() < 0.25))
            ]
        return specs

    def _place(self, rng: np.random.Generator, spec: TargetSpec, R_wc: np.ndarray,
               cam_pos: np.ndarray) -> tuple:
        """A body's range, scale, position on the ray through a drawn pixel, and attitude."""
        cfg = self.cfg
        W, H = cfg.width, cfg.height
        scale = spec.scales[rng.integers(len(spec.scales))]
        lo, hi = cfg.range_m
        r = (
            rng.uniform(lo, hi)
            if rng.random() < cfg.range_far_weight
            else math.exp(rng.uniform(math.log(lo), math.log(hi)))
        )
        m = cfg.edge_margin
        px = np.array([rng.uniform(-m * W, (1 + m) * W), rng.uniform(-m * H, (1 + m) * H), 1.0])
        ray = R_wc @ (np.linalg.inv(self.K) @ px)
        pos = cam_pos + r * ray / np.linalg.norm(ray)
        if rng.random() < cfg.any_attitude_p:
            quat = _random_quaternion(rng)
        else:
            rp = np.radians(rng.normal(0, cfg.tilt_sigma_deg, 2))
            quat = np.asarray(
                pb.getQuaternionFromEuler([rp[0], rp[1], rng.uniform(-math.pi, math.pi)])
            )
        return r, spec, scale, pos, quat

    def _composite(self, bg: np.ndarray, placed: list, R_wc: np.ndarray, cam_pos: np.ndarray,
                   light: dict) -> tuple[np.ndarray, list]:
        """Render the bodies far to near over the background; the layers that reached the frame:
        (spec, range, position, quaternion, u0, v0, alpha window)."""
        img = bg.copy()
        layers = []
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
        return img, layers

    def _occlude(self, rng: np.random.Generator, img: np.ndarray,
                 layers: list) -> tuple[np.ndarray, list[np.ndarray]]:
        """Random occluding blobs over some targets; each layer's visible coverage: its alpha
        times the transparency of everything nearer (the blobs included)."""
        cfg = self.cfg
        W, H = cfg.width, cfg.height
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
            tex = 0.8 + 0.4 * value_noise(rng, H, W, (16, 4))[..., None]
            img = img * (1 - occl[..., None]) + np.clip(col * tex, 0, 1) * occl[..., None]
        transp = 1.0 - occl
        visible = [None] * len(layers)
        for i in range(len(layers) - 1, -1, -1):  # nearest first
            visible[i] = vis_full[i] * transp
            transp = transp * (1.0 - vis_full[i])
        return img, visible

    def _label(self, layer: tuple, vis: np.ndarray, R_wc: np.ndarray,
               cam_pos: np.ndarray) -> ObjectLabel:
        """The label of one layer from its visible coverage ``vis``."""
        cfg, K = self.cfg, self.K
        spec, r, pos, quat, _u0, _v0, a = layer
        total = float(a.sum())
        frac = float(vis.sum()) / total if total > 0 else 0.0
        ys, xs = np.nonzero(vis >= cfg.label_coverage)
        # outer edges of the extreme pixels, OpenCV centres (as testbed.sensing.camera.VehicleBox)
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
        return ObjectLabel(
            name=spec.base,
            class_id=spec.class_id,
            box=box,
            visible_fraction=frac,
            ignore=bool(frac < cfg.ignore_visible_fraction or small or not xs.size),
            range_m=float(r),
            position=tuple(float(x) for x in pos),
            quaternion=tuple(float(x) for x in quat),
            centre_px=centre,
        )


def _draw_light(rng: np.random.Generator) -> dict:
    """TinyRenderer lighting drawn per frame: direction (mostly from above), colour, shading."""
    return {
        "lightDirection": (rng.normal(size=3) + np.array([0.0, 0.0, 1.5])).tolist(),
        "lightColor": rng.uniform(0.85, 1.0, 3).tolist(),
        "lightAmbientCoeff": float(rng.uniform(0.35, 0.8)),
        "lightDiffuseCoeff": float(rng.uniform(0.3, 0.8)),
        "lightSpecularCoeff": float(rng.uniform(0.0, 0.4)),
    }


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
    """Exposure, white balance and gamma jitter, vignetting, defocus and motion blur, noise;
    returns (uint8 RGB, JPEG quality)."""
    gain = (rng.uniform(0.75, 1.25) * rng.uniform(0.92, 1.08, 3)).astype(np.float32)
    img = np.clip(img * gain, 0, 1) ** np.float32(rng.uniform(0.8, 1.25))
    if cfg.vignetting > 0:  # cos⁴-like fall-off toward the corners
        H, W = img.shape[:2]
        r2 = (((np.arange(W, dtype=np.float32) - W / 2) / (W / 2))[None, :] ** 2
              + ((np.arange(H, dtype=np.float32) - H / 2) / (W / 2))[:, None] ** 2) / 1.5625
        img = img * (1 - np.float32(rng.uniform(0, cfg.vignetting)) * r2)[..., None]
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
