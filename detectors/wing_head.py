"""Second stage on each detection's rectified crop: wing type, "is it a multirotor at all", and a
refined box.

The detector's class decision is made at stride 8–32 from features shared with detection; on
small and on cut or partly hidden targets it is the weak part of the detector (MODEL_CARD).
This head looks again, at the same rectified, scale-normalised crop the range head uses
(:mod:`detectors.range_head`: a virtual camera along the box-centre ray, ``margin``·L_ang
spanning ``size`` px), and at the box geometry *without* the detector's class (appearance
only: given the class as an input the network learns to copy it). Like the second stage of a
two-stage detector (Fast R-CNN, Girshick 2015) it has, besides the airframe classes,

- a **background** output, "not a multirotor" (``WingConfig.background``): trained on the
  distractor bodies (fixed-wing UAVs, birds) and on the detector's own false alarms, so that
  score·P(multirotor) ranks them down (verification);
- a **box refinement** (``WingConfig.refine``): four deltas (Δx/w, Δy/h, ln w'/w, ln h'/h), in
  frame pixels relative to the detector's box (:func:`encode_deltas`, :func:`apply_deltas`),
  trained on truth boxes jittered by the detector's measured box noise.

The prediction averages the outputs of the crop and of its mirror image (the mirror of a
quadrotor is a quadrotor: test-time flip, the training augmentation); the mirrored Δx changes
sign.
"""

from __future__ import annotations

import abc
import dataclasses
from pathlib import Path

import numpy as np
import torch
from torch import nn

from detectors.errors import ModelConfigError
from detectors.range_head import (
    N_GEOM,
    CropConfig,
    CropNetHead,
    box_geometry,
    check_frame,
    conv_trunk,
    crop_from_super,
    flip_features,
    load_crop_net,
    save_crop_net,
    super_crop,
    to_batch,
)
from detectors.yolo.infer import OPERATING_SCORE, Detection
from detectors.yolo.model import CLASS_NAMES
from detectors.yolo.postprocess import NMSConfig, nms
from testbed.io.paths import DETECTORS_DIR

WING_HEAD_PATH = DETECTORS_DIR / "wing_head.pt"
SHIPPED_WING_HEADS: tuple[Path, ...] = (WING_HEAD_PATH,)
"""The second stage that ``load_wing("auto")`` uses: these heads, combined if several (one
head, trained with the hard targets drawn three times per epoch; chosen on the validation
split, ``assets/detectors/MODEL_CARD.md``)."""
WING_FORMAT = "dpi-testbed-wing-head/2"  # /2: background and refinement outputs
WING_FORMATS = (WING_FORMAT, "dpi-testbed-wing-head/1")  # /1: airframe classes only
N_APPEARANCE_GEOM = N_GEOM - len(CLASS_NAMES)  # the geometry without the class one-hot
BACKGROUND = len(CLASS_NAMES)  # the index of the "not a multirotor" output and training label
# Scale of the box deltas in the loss (Fast R-CNN's normalisation 0.1 / 0.2; ASSUMPTION: of the
# order of the detector's measured box noise, a few % of the box side).
DELTA_STD = np.array([0.1, 0.1, 0.2, 0.2])
MAX_LOG_SCALE = float(np.log(1000.0 / 16.0))  # Detectron's clamp of the log-size deltas


@dataclasses.dataclass(frozen=True)
class WingConfig:
    """Network widths and crop (ASSUMPTION: chosen on the validation split)."""

    widths: tuple[int, ...] = (32, 48, 64, 96, 96, 128)
    hidden: int = 64
    crop: CropConfig = dataclasses.field(default_factory=lambda: CropConfig(size=64))
    background: bool = True  # a "not a multirotor" output
    refine: bool = True  # four box-refinement outputs

    def __post_init__(self) -> None:
        if not self.widths or min(self.widths) < 1 or self.hidden < 1:
            raise ModelConfigError(f"WingConfig: widths and hidden must be ≥ 1, got "
                                   f"{self.widths}, {self.hidden}")

    @property
    def n_logits(self) -> int:
        """Class logits: the airframe classes, and background if the head has it."""
        return len(CLASS_NAMES) + int(self.background)

    @property
    def n_outputs(self) -> int:
        return self.n_logits + 4 * int(self.refine)


class WingNet(nn.Module):
    """Crop (B, 3, size, size) in [0, 1] and geometry (B, N_APPEARANCE_GEOM) → (B,
    ``cfg.n_outputs``): class logits (airframes, then background if any) from the trunk's
    pooled features, then, if ``cfg.refine``, the four normalised box deltas (delta /
    :data:`DELTA_STD`) from its *unpooled* map (reduced to ``BOX_CHANNELS`` and flattened, as a
    two-stage detector's box branch reads its RoI features: pooling would discard where in the
    crop the body lies)."""

    BOX_CHANNELS = 16

    def __init__(self, cfg: WingConfig | None = None):
        super().__init__()
        self.cfg = cfg or WingConfig()
        self.trunk, cin = conv_trunk(self.cfg.widths)
        self.mlp = nn.Sequential(
            nn.Linear(cin + N_APPEARANCE_GEOM, self.cfg.hidden), nn.SiLU(),
            nn.Linear(self.cfg.hidden, self.cfg.n_logits),
        )
        if self.cfg.refine:
            side = self.cfg.crop.size
            for _ in range(len(self.cfg.widths) // 2):  # the trunk's stride-2 layers
                side = (side + 1) // 2
            self.box_reduce = nn.Sequential(nn.Conv2d(cin, self.BOX_CHANNELS, 1), nn.SiLU())
            self.box_mlp = nn.Sequential(
                nn.Linear(self.BOX_CHANNELS * side * side + N_APPEARANCE_GEOM, self.cfg.hidden),
                nn.SiLU(), nn.Linear(self.cfg.hidden, 4),
            )

    def forward(self, crops: torch.Tensor, geom: torch.Tensor) -> torch.Tensor:
        fmap = self.trunk(crops - 0.5)
        logits = self.mlp(torch.cat([fmap.mean(dim=(2, 3)), geom], dim=1))
        if not self.cfg.refine:
            return logits
        box = self.box_mlp(torch.cat([self.box_reduce(fmap).flatten(1), geom], dim=1))
        return torch.cat([logits, box], dim=1)


def appearance_features(features: np.ndarray) -> np.ndarray:
    """Range-head geometry (…, N_GEOM) → the wing head's input (…, N_APPEARANCE_GEOM): the
    class one-hot (the last C entries) removed."""
    return np.asarray(features, np.float32)[..., :N_APPEARANCE_GEOM]


def encode_deltas(boxes: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """Deltas (N, 4) = (Δcx/w, Δcy/h, ln w_t/w, ln h_t/h) that take xyxy ``boxes`` (N, 4) to
    ``targets`` (N, 4) (frame px; every side > 0)."""
    b = np.asarray(boxes, float).reshape(-1, 4)
    t = np.asarray(targets, float).reshape(-1, 4)
    w, h = b[:, 2] - b[:, 0], b[:, 3] - b[:, 1]
    tw, th = t[:, 2] - t[:, 0], t[:, 3] - t[:, 1]
    return np.stack([0.5 * ((t[:, 0] + t[:, 2]) - (b[:, 0] + b[:, 2])) / w,
                     0.5 * ((t[:, 1] + t[:, 3]) - (b[:, 1] + b[:, 3])) / h,
                     np.log(tw / w), np.log(th / h)], axis=1)


def apply_deltas(boxes: np.ndarray, deltas: np.ndarray) -> np.ndarray:
    """The xyxy boxes (N, 4) that ``deltas`` (N, 4; :func:`encode_deltas`) make of ``boxes``;
    the log-size deltas are clamped to ±:data:`MAX_LOG_SCALE` (no overflow from a wild
    output)."""
    b = np.asarray(boxes, float).reshape(-1, 4)
    d = np.asarray(deltas, float).reshape(-1, 4)
    w, h = b[:, 2] - b[:, 0], b[:, 3] - b[:, 1]
    cx = 0.5 * (b[:, 0] + b[:, 2]) + d[:, 0] * w
    cy = 0.5 * (b[:, 1] + b[:, 3]) + d[:, 1] * h
    ls = np.clip(d[:, 2:], -MAX_LOG_SCALE, MAX_LOG_SCALE)
    hw, hh = 0.5 * w * np.exp(ls[:, 0]), 0.5 * h * np.exp(ls[:, 1])
    return np.stack([cx - hw, cy - hh, cx + hw, cy + hh], axis=1)


def mirror_deltas(deltas: np.ndarray) -> np.ndarray:
    """Deltas of the mirrored crop (x → −x): Δcx/w changes sign."""
    d = np.array(deltas, float, copy=True)
    d[..., 0] = -d[..., 0]
    return d


@dataclasses.dataclass(frozen=True, eq=False)
class SecondLook:
    """The head's outputs for B crops: ``p_class`` (B, C) P(airframe class | a multirotor),
    ``p_multirotor`` (B,) (1 − P(background); ones for a head without that output),
    ``deltas`` (B, 4) (:func:`encode_deltas` units; None for a head without refinement),
    ``frame_hw`` (H, W) of the frame, if known, to which refined boxes are clipped (as the
    detector's and the labels' boxes are), and ``verifies``: whether ``p_multirotor`` comes
    from a background output."""

    p_class: np.ndarray
    p_multirotor: np.ndarray
    deltas: np.ndarray | None
    frame_hw: tuple[int, int] | None = None
    verifies: bool = True

    def scores(self, scores: np.ndarray) -> np.ndarray:
        """Detection scores rescored by the second look: score·P(multirotor)·P(best class)."""
        return np.asarray(scores, float) * self.p_multirotor * self.p_class.max(axis=1)

    def boxes(self, boxes: np.ndarray) -> np.ndarray:
        """``boxes`` (B, 4) refined by the deltas (unchanged without refinement), clipped to
        the frame when ``frame_hw`` is known; a box the clipping would empty keeps its own."""
        b = np.asarray(boxes, float).reshape(-1, 4)
        if self.deltas is None:
            return b.copy()
        r = apply_deltas(b, self.deltas)
        if self.frame_hw is not None:
            H, W = self.frame_hw
            r = np.clip(r, 0.0, [W, H, W, H])
            empty = (r[:, 2] <= r[:, 0]) | (r[:, 3] <= r[:, 1])
            r[empty] = b[empty]
        return r


def apply_second_look(boxes: np.ndarray, scores: np.ndarray, look: SecondLook,
                      verify: bool = True, refine: bool = True, multi_label: bool = False,
                      score_threshold: float = 0.01, iou_threshold: float = 0.5,
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(boxes (K', 4), scores (K',), classes (K',)) of one frame's detections (``boxes`` (K, 4),
    ``scores`` (K,)) after the second stage's ``look`` (K rows), highest score first.

    Classes by the head; ``verify``: scores × P(multirotor)·P(class | multirotor) (the class's
    own with ``multi_label``, the best one otherwise; without it scores × P(class |
    multirotor) for ``multi_label`` and kept otherwise); ``refine``: refined boxes (if the head
    has them), then NMS again (class-agnostic at ``iou_threshold``, per class with
    ``multi_label``), since refined boxes of one body can now overlap more. ``multi_label``:
    each box once per class (the multi-label AP protocol). Boxes below ``score_threshold``
    go."""
    b = np.asarray(boxes, float).reshape(-1, 4)
    s0 = np.asarray(scores, float).reshape(-1)
    refined = refine and look.deltas is not None
    if refined:
        b = look.boxes(b)
    gate = look.p_multirotor if verify else np.ones(len(s0))
    if multi_label:
        sc = (s0 * gate)[:, None] * look.p_class
        i, c = np.nonzero(sc >= score_threshold)
        b, s, c = b[i], sc[i, c], c.astype(np.int64)
    else:
        c = look.p_class.argmax(axis=1).astype(np.int64)
        s = look.scores(s0) if verify else s0
        keep = s >= score_threshold
        b, s, c = b[keep], s[keep], c[keep]
    if refined and len(s):
        # filtered already; cv2's NMS would also drop a score equal to its threshold
        k = nms(b, s, c, NMSConfig(score_threshold=0.0, iou_threshold=iou_threshold,
                                   class_agnostic=not multi_label, max_detections=len(s)))
    else:
        k = np.argsort(-s, kind="stable")
    return b[k], s[k], c[k]


class SecondStage(abc.ABC):
    """What a second stage does with its :meth:`predict` (B crops → :class:`SecondLook`): crops
    of boxes, a look at one box, its class, and the two-stage detector's output for a frame.
    Subclasses give ``crop`` (:class:`detectors.range_head.CropConfig`), ``refines``,
    ``verifies`` (whether it has a background output) and ``predict``."""

    crop: CropConfig
    refines: bool
    verifies: bool

    @abc.abstractmethod
    def predict(self, crops: np.ndarray, feats: np.ndarray) -> SecondLook:
        """The outputs for uint8 crops (B, size, size, 3) and appearance geometry (B,
        N_APPEARANCE_GEOM)."""

    def inputs(self, frame: np.ndarray, box: np.ndarray, K: np.ndarray,
               R_wc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(crop (size, size, 3) uint8, appearance geometry (N_APPEARANCE_GEOM,)) of a box."""
        check_frame(frame)
        geom = box_geometry(box, 0, K, R_wc, frame.shape[:2])
        sup, Hs = super_crop(frame, K, geom, self.crop)
        return crop_from_super(sup, Hs, K, geom, self.crop), appearance_features(geom.features)

    def probabilities(self, crops: np.ndarray, feats: np.ndarray) -> np.ndarray:
        """P(class | a multirotor) (B, C) (:meth:`predict`)."""
        return self.predict(crops, feats).p_class

    def look(self, frame: np.ndarray, box: np.ndarray, K: np.ndarray,
             R_wc: np.ndarray) -> SecondLook:
        """Every output for the xyxy ``box`` (px) in ``frame`` ((H, W, 3) uint8 RGB) seen with
        intrinsics ``K`` (3, 3) and attitude ``R_wc`` (camera → ENU); a batch of one."""
        crop, f = self.inputs(frame, box, K, R_wc)
        return dataclasses.replace(self.predict(crop[None], f[None]),
                                   frame_hw=tuple(frame.shape[:2]))

    def classify(self, frame: np.ndarray, box: np.ndarray, K: np.ndarray,
                 R_wc: np.ndarray) -> tuple[int, np.ndarray]:
        """Class id and P(class | a multirotor) (C,) of ``box`` (:meth:`look`)."""
        p = self.look(frame, box, K, R_wc).p_class[0]
        return int(np.argmax(p)), p

    def look_at_boxes(self, frame: np.ndarray, boxes: np.ndarray, classes: np.ndarray,
                      K: np.ndarray, R_wc: np.ndarray) -> SecondLook:
        """One look (K rows, one batch) at the xyxy ``boxes`` (K, 4) of ``frame``. A box the
        frame clipping left empty (no crop to take) keeps its given ``classes`` entry
        (one-hot), P(multirotor) 1 and its box (zero deltas)."""
        b = np.asarray(boxes, float).reshape(-1, 4)
        cls = np.asarray(classes, np.int64).reshape(-1)
        look = SecondLook(np.eye(len(CLASS_NAMES))[cls], np.ones(len(cls)),
                          np.zeros((len(cls), 4)) if self.refines else None,
                          tuple(frame.shape[:2]), self.verifies)
        ok = np.flatnonzero((b[:, 2] > b[:, 0]) & (b[:, 3] > b[:, 1]))
        if ok.size:
            inp = [self.inputs(frame, b[i], K, R_wc) for i in ok]
            got = self.predict(np.stack([c for c, _ in inp]), np.stack([f for _, f in inp]))
            look.p_class[ok], look.p_multirotor[ok] = got.p_class, got.p_multirotor
            if got.deltas is not None:
                look.deltas[ok] = got.deltas
        return look

    def second_stage(self, frame: np.ndarray, detections: list[Detection], K: np.ndarray,
                     R_wc: np.ndarray, min_score: float = OPERATING_SCORE,
                     iou_threshold: float = 0.5) -> list[Detection]:
        """The two-stage detector's output for one frame: the detector's ``detections``
        (:class:`detectors.yolo.infer.Detection`) at score ≥ ``min_score`` (rescoring only
        lowers a score, so no other can reach it) looked at in one batch
        (:meth:`look_at_boxes`), then classes, scores and boxes as :func:`apply_second_look`
        makes them, those still ≥ ``min_score``."""
        dets = [d for d in detections if d.score >= min_score]
        if not dets:
            return []
        boxes = np.array([d.box for d in dets], float)
        look = self.look_at_boxes(frame, boxes, [d.class_id for d in dets], K, R_wc)
        b, s, c = apply_second_look(boxes, [d.score for d in dets], look,
                                    score_threshold=min_score, iou_threshold=iou_threshold)
        return [Detection(tuple(float(v) for v in bb), float(ss), int(cc))
                for bb, ss, cc in zip(b, s, c, strict=True)]


class WingHead(CropNetHead, SecondStage):
    """One trained second-stage network: ``WingHead.load().look(frame, box, K, R_wc)``,
    ``.classify(...)`` → (class id, P(class) (C,)), ``.second_stage(frame, detections, K, R)``."""

    def __init__(self, net: WingNet, info: dict | None = None):
        self.net = net.eval()
        self.info = dict(info or {})

    @property
    def cfg(self) -> WingConfig:
        return self.net.cfg

    @property
    def refines(self) -> bool:
        return self.cfg.refine

    @property
    def verifies(self) -> bool:
        return self.cfg.background

    def forward(self, crops: np.ndarray, feats: np.ndarray) -> np.ndarray:
        """The network's raw outputs (B, ``cfg.n_outputs``) for uint8 crops (B, size, size, 3)
        and appearance geometry (B, N_APPEARANCE_GEOM): the one step a backend replaces."""
        with torch.inference_mode():
            return self.net(*to_batch(crops, feats)).numpy().astype(float)

    def predict(self, crops: np.ndarray, feats: np.ndarray) -> SecondLook:
        """Outputs for uint8 crops (B, size, size, 3) and appearance geometry (B,
        N_APPEARANCE_GEOM): the mean of each crop's and its mirror's (logits; deltas with the
        mirrored Δx sign-flipped; both in one batch), then softmax."""
        crops = np.asarray(crops)
        feats = np.asarray(feats, np.float32)
        s = self.cfg.crop.size
        if crops.ndim != 4 or crops.shape[1:] != (s, s, 3) or feats.shape != (
                len(crops), N_APPEARANCE_GEOM):
            raise ModelConfigError(
                f"WingHead.predict: crops must be (B, {s}, {s}, 3) and feats (B, "
                f"{N_APPEARANCE_GEOM}), got {crops.shape} and {feats.shape}")
        mirror = flip_features(np.pad(feats, ((0, 0), (0, N_GEOM - feats.shape[1]))))
        both = self.forward(np.concatenate([crops, crops[:, :, ::-1]]),
                            np.concatenate([feats, appearance_features(mirror)]))
        a, b = both[: len(crops)], both[len(crops):]  # one batch: the crops, then the mirrors
        n = self.cfg.n_logits
        logits = 0.5 * (a[:, :n] + b[:, :n])
        p = np.exp(logits - logits.max(axis=1, keepdims=True))
        p /= p.sum(axis=1, keepdims=True)
        c = len(CLASS_NAMES)
        p_multi = p[:, :c].sum(axis=1) if self.cfg.background else np.ones(len(p))
        deltas = None
        if self.cfg.refine:
            deltas = 0.5 * (a[:, n:] + mirror_deltas(b[:, n:])) * DELTA_STD
        return SecondLook(p[:, :c] / p[:, :c].sum(axis=1, keepdims=True), p_multi, deltas,
                          verifies=self.cfg.background)

    # -- files --------------------------------------------------------------------------------
    def save(self, path: str | Path = WING_HEAD_PATH) -> Path:
        """Config, info and weights (a dict of tensors; atomic)."""
        return save_crop_net(path, WING_FORMAT, self.net, self.info,
                             background=self.cfg.background, refine=self.cfg.refine)

    @classmethod
    def load(cls, path: str | Path = WING_HEAD_PATH) -> WingHead:
        return load_crop_net(path, WING_FORMATS, "wing head", WingConfig, WingNet,
                             lambda net, doc: cls(net, doc.get("info")),
                             cfg_fields={"background": False, "refine": False})


def combine_looks(looks: list[SecondLook]) -> SecondLook:
    """One look from several heads' looks at the same crops: P(class | multirotor) the
    normalised geometric mean (the mean of the log-probabilities: logit averaging for softmax
    heads), P(multirotor) the mean over the heads with a background output (``verifies``; 1 if
    none), the deltas the mean over the refining heads (None if none)."""
    if not looks:
        raise ModelConfigError("combine_looks: no looks to combine")
    z = np.mean([np.log(np.clip(lk.p_class, 1e-12, 1.0)) for lk in looks], axis=0)
    p = np.exp(z - z.max(axis=1, keepdims=True))
    p /= p.sum(axis=1, keepdims=True)
    gated = [lk.p_multirotor for lk in looks if lk.verifies]
    refined = [lk.deltas for lk in looks if lk.deltas is not None]
    return SecondLook(p, np.mean(gated, axis=0) if gated else np.ones(len(p)),
                      np.mean(refined, axis=0) if refined else None, looks[0].frame_hw,
                      bool(gated))


class WingEnsemble(SecondStage):
    """Several heads on the same crops, their looks combined (:func:`combine_looks`); the
    heads must share the crop geometry."""

    def __init__(self, heads: list[WingHead]):
        if not heads:
            raise ModelConfigError("WingEnsemble: needs at least one head")
        if any(h.crop != heads[0].crop for h in heads):
            raise ModelConfigError(f"WingEnsemble: heads must share the crop geometry, got "
                                   f"{[h.crop for h in heads]}")
        self.heads = list(heads)
        self.crop = heads[0].crop
        self.refines = any(h.refines for h in heads)
        self.verifies = any(h.verifies for h in heads)

    def predict(self, crops: np.ndarray, feats: np.ndarray) -> SecondLook:
        return combine_looks([h.predict(crops, feats) for h in self.heads])

    def n_parameters(self) -> int:
        return sum(h.n_parameters() for h in self.heads)


def wing_files(wing: str | Path | list | tuple | None = "auto") -> list[str]:
    """The head files :func:`load_wing` reads for ``wing``."""
    if wing is None:
        return []
    if isinstance(wing, str) and wing == "auto":
        return [str(p) for p in SHIPPED_WING_HEADS if p.exists()]
    return [str(p) for p in wing] if isinstance(wing, (list, tuple)) else [str(wing)]
