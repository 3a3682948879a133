"""Second-stage wing-type classifier: the airframe class of a detection from its rectified crop.

The detector's class decision is made at stride 8–32 from features shared with detection; on
small and on cut or partly hidden targets it is the weak part of the detector (MODEL_CARD).
This head looks again, at the same rectified, scale-normalised crop the range head uses
(:mod:`detectors.range_head`: a virtual camera along the box-centre ray, ``margin``·L_ang
spanning ``size`` px), and at the box geometry *without* the detector's class (appearance
only: given the class as an input the network learns to copy it).

Output: P(class | crop, geometry) (C,); the prediction averages the logits of the crop and of
its mirror image (the mirror of a quadrotor is a quadrotor: test-time flip, the training
augmentation).
"""

from __future__ import annotations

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
from detectors.yolo.model import CLASS_NAMES
from testbed.paths import DETECTORS_DIR

WING_HEAD_PATH = DETECTORS_DIR / "wing_head.pt"
WING_FORMAT = "dpi-testbed-wing-head/1"
N_APPEARANCE_GEOM = N_GEOM - len(CLASS_NAMES)  # the geometry without the class one-hot


@dataclasses.dataclass(frozen=True)
class WingConfig:
    """Network widths and crop (ASSUMPTION: chosen on the validation split)."""

    widths: tuple[int, ...] = (32, 48, 64, 96, 96, 128)
    hidden: int = 64
    crop: CropConfig = dataclasses.field(default_factory=lambda: CropConfig(size=64))

    def __post_init__(self) -> None:
        if not self.widths or min(self.widths) < 1 or self.hidden < 1:
            raise ModelConfigError(f"WingConfig: widths and hidden must be ≥ 1, got "
                                   f"{self.widths}, {self.hidden}")


class WingNet(nn.Module):
    """Crop (B, 3, size, size) in [0, 1] and geometry (B, N_APPEARANCE_GEOM) → class logits
    (B, C)."""

    def __init__(self, cfg: WingConfig | None = None):
        super().__init__()
        self.cfg = cfg or WingConfig()
        self.trunk, cin = conv_trunk(self.cfg.widths)
        self.mlp = nn.Sequential(
            nn.Linear(cin + N_APPEARANCE_GEOM, self.cfg.hidden), nn.SiLU(),
            nn.Linear(self.cfg.hidden, len(CLASS_NAMES)),
        )

    def forward(self, crops: torch.Tensor, geom: torch.Tensor) -> torch.Tensor:
        z = self.trunk(crops - 0.5).mean(dim=(2, 3))
        return self.mlp(torch.cat([z, geom], dim=1))


def appearance_features(features: np.ndarray) -> np.ndarray:
    """Range-head geometry (…, N_GEOM) → the wing head's input (…, N_APPEARANCE_GEOM): the
    class one-hot (the last C entries) removed."""
    return np.asarray(features, np.float32)[..., :N_APPEARANCE_GEOM]


class WingHead(CropNetHead):
    """``WingHead.load().classify(frame, box, K, R_wc)`` → (class id, P(class) (C,))."""

    def __init__(self, net: WingNet, info: dict | None = None):
        self.net = net.eval()
        self.info = dict(info or {})

    def inputs(self, frame: np.ndarray, box: np.ndarray, K: np.ndarray,
               R_wc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(crop (size, size, 3) uint8, appearance geometry (N_APPEARANCE_GEOM,)) of a box."""
        check_frame(frame)
        geom = box_geometry(box, 0, K, R_wc, frame.shape[:2])
        sup, Hs = super_crop(frame, K, geom, self.crop)
        return crop_from_super(sup, Hs, K, geom, self.crop), appearance_features(geom.features)

    def probabilities(self, crops: np.ndarray, feats: np.ndarray) -> np.ndarray:
        """P(class) (B, C) for uint8 crops (B, size, size, 3) and appearance geometry
        (B, N_APPEARANCE_GEOM): softmax of the mean logits of each crop and its mirror."""
        crops = np.asarray(crops)
        feats = np.asarray(feats, np.float32)
        mirror = flip_features(np.pad(feats, ((0, 0), (0, N_GEOM - feats.shape[1]))))
        with torch.inference_mode():
            a = self.net(*to_batch(crops, feats))
            b = self.net(*to_batch(crops[:, :, ::-1], appearance_features(mirror)))
            return torch.softmax(0.5 * (a + b), dim=1).numpy().astype(float)

    def classify(self, frame: np.ndarray, box: np.ndarray, K: np.ndarray,
                 R_wc: np.ndarray) -> tuple[int, np.ndarray]:
        """Class id and P(class) (C,) of the xyxy ``box`` (px) in ``frame`` ((H, W, 3) uint8
        RGB) seen with intrinsics ``K`` (3, 3) and attitude ``R_wc`` (camera → ENU)."""
        crop, f = self.inputs(frame, box, K, R_wc)
        p = self.probabilities(crop[None], f[None])[0]
        return int(np.argmax(p)), p

    # -- files --------------------------------------------------------------------------------
    def save(self, path: str | Path = WING_HEAD_PATH) -> Path:
        """Config, info and weights (a dict of tensors; atomic)."""
        return save_crop_net(path, WING_FORMAT, self.net, self.info)

    @classmethod
    def load(cls, path: str | Path = WING_HEAD_PATH) -> WingHead:
        return load_crop_net(path, WING_FORMAT, "wing head", WingConfig, WingNet,
                             lambda net, doc: cls(net, doc.get("info")))


def load_wing(wing: str | Path | None = "auto") -> WingHead | None:
    """``"auto"``: the shipped head (:data:`WING_HEAD_PATH`) if the file exists, else None;
    a path: that head (:class:`WeightsError` if missing or unreadable); None: None."""
    if wing is None:
        return None
    if isinstance(wing, str) and wing == "auto":
        return WingHead.load(WING_HEAD_PATH) if WING_HEAD_PATH.exists() else None
    return WingHead.load(wing)
