"""Learned, appearance-aware range from a detection: a small CNN on a rectified crop of the box.

Geometry (all with the observer's believed intrinsics K̂, OpenCV pixel centres)
-------------------------------------------------------------------------------
A box (x1, y1, x2, y2) with centre (u, v) subtends the *angular* extents

    w_ang = ∠(ray(x1, v), ray(x2, v)),   h_ang = ∠(ray(u, y1), ray(u, y2))   (rad),

ray(x, y) = K̂⁻¹ [x, y, 1]ᵀ, and L_ang = max(w_ang, h_ang). On the optical axis L_ang = L/f
(L = max(w, h) px); off the axis a pixel subtends less (the 82.9° lens puts half the targets
more than 24° off the axis, where the box is 1/cos² ≈ 1.2× larger than f·ℓ/r): using L_ang
instead of L/f removes that bias exactly. The airframe's projected extent along the larger box
side is ℓ = g·S (S the class span, tip to tip, m; g the shape factor, set by attitude and view),
so with the small-angle relation ℓ = L_ang·r:

    ln g = ln(L_ang · r / S)        r̂ = ĝ · S / L_ang,   ĝ = exp(μ)

(for a box on the optical axis, ln g = ln(L·r/(f·S)) — the box-size model's shape factor).
The network predicts μ = E[ln g] and s = ln σ_ln (heteroscedastic Gaussian in ln g, so the range
error is log-normal: σ_r/r ≈ σ_ln); S is the span of the class the detector reports, and the
class is an input, so a wrong wing type is partly corrected from the appearance.

Crop
----
A virtual camera at the observer, aimed along the box-centre ray (its x axis the camera's x axis
made orthogonal to the ray), sees the box undistorted by the off-axis projection. Its focal
length is chosen so that ``margin``·L_ang spans ``size`` px, so every crop shows the target at
the same scale (the absolute size in px is a separate input: blur and pixelation depend on it).
The frame is warped into a *super crop* (twice the side, same focal length) and the crop is
warped from it; in training the super crop is made once around the truth box and the crop
around each jittered box, at inference both around the detected box (then the second warp is a
pure integer shift). Frames are area-averaged before the warp when a crop px covers more than
1.25 frame px (no aliasing of near targets). Outside the frame: grey 114.

Geometric inputs (:func:`box_geometry`, F = 10): ln(L/32 px), ln(w/h), truncated (box touches the
frame edge), the centre ray's x/z and y/z (off-axis direction), sin of the line-of-sight
elevation in the local level frame (the view from below/above/side), the world-up direction in
the crop (2), and the class one-hot (2).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import cv2
import numpy as np
import torch
from torch import nn

from detectors.errors import BoxError, ImageError, ModelConfigError, WeightsError
from detectors.yolo.infer import read_weights_doc
from detectors.yolo.model import CLASS_NAMES
from testbed.io.paths import DETECTORS_DIR

RANGE_HEAD_PATH = DETECTORS_DIR / "range_head.pt"
HEAD_FORMAT = "dpi-testbed-range-head/1"
N_GEOM = 10
BORDER_GREY = 114
LN_SIGMA_BOUNDS = (-5.0, 1.5)  # σ_ln between 0.7 % and 4.5 (a wholly uninformative crop)


@dataclasses.dataclass(frozen=True)
class CropConfig:
    """Crop geometry: side ``size`` px showing ``margin`` × L_ang (ASSUMPTION: 1.5 keeps the
    whole body in view for detector boxes up to ≈ 25 % too small and ≈ 10 % off centre; the
    measured detector noise is far smaller)."""

    size: int = 48
    margin: float = 1.5

    def __post_init__(self) -> None:
        if self.size < 16 or self.size % 4:
            raise ModelConfigError(f"CropConfig.size must be ≥ 16 and a multiple of 4: {self.size}")
        if not 1.0 <= self.margin <= 4.0:
            raise ModelConfigError(f"CropConfig.margin must be in [1, 4]: {self.margin}")


@dataclasses.dataclass(frozen=True)
class BoxGeometry:
    """Angular box geometry (rad), the virtual camera rotation ``R_v`` (3, 3; rows: virtual x,
    y, z axes in camera coordinates) and the geometric input vector ``features`` (N_GEOM,)."""

    w_ang: float
    h_ang: float
    R_v: np.ndarray
    truncated: bool
    features: np.ndarray

    @property
    def l_ang(self) -> float:
        return max(self.w_ang, self.h_ang)


def check_box(box: np.ndarray, name: str = "box") -> np.ndarray:
    """``box`` as a float (4,) xyxy array with x2 > x1, y2 > y1, all finite, else BoxError."""
    b = np.asarray(box, float)
    if b.shape != (4,) or not np.all(np.isfinite(b)) or not (b[2] > b[0] and b[3] > b[1]):
        raise BoxError(f"{name} must be finite xyxy with x2 > x1 and y2 > y1, got {tuple(box)}")
    return b


def check_frame(frame: np.ndarray) -> None:
    if not isinstance(frame, np.ndarray) or frame.ndim != 3 or frame.shape[2] != 3:
        raise ImageError(f"range head: frame must be (H, W, 3) uint8 RGB, got "
                         f"{getattr(frame, 'shape', type(frame))}")
    if frame.dtype != np.uint8:
        raise ImageError(f"range head: frame must be uint8, got {frame.dtype}")


def _ray(Ki: np.ndarray, x: float, y: float) -> np.ndarray:
    d = Ki @ np.array([x, y, 1.0])
    return d / np.linalg.norm(d)


def _angle(a: np.ndarray, b: np.ndarray) -> float:
    # atan2 form: accurate for the small angles of far targets (arccos is not)
    return float(math.atan2(np.linalg.norm(np.cross(a, b)), float(a @ b)))


def virtual_rotation(d: np.ndarray) -> np.ndarray:
    """Rows x_v, y_v, d (3, 3): a right-handed camera frame whose z axis is the unit ray ``d``
    (camera coordinates) and whose x axis is the camera's x axis made orthogonal to ``d``."""
    x = np.array([1.0, 0.0, 0.0]) - d[0] * d
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(d, x), d])


def box_geometry(
    box: np.ndarray, class_id: int, K: np.ndarray, R_wc: np.ndarray, frame_hw: tuple[int, int]
) -> BoxGeometry:
    """Geometry of an xyxy ``box`` (px) of class ``class_id`` in a frame of ``frame_hw`` (H, W)
    px taken with intrinsics ``K`` (3, 3) and attitude ``R_wc`` (3, 3, camera → ENU)."""
    b = check_box(box)
    if not 0 <= int(class_id) < len(CLASS_NAMES):
        raise BoxError(f"class_id must be in [0, {len(CLASS_NAMES)}), got {class_id}")
    Ki = np.linalg.inv(np.asarray(K, float))
    u, v = 0.5 * (b[0] + b[2]), 0.5 * (b[1] + b[3])
    w_ang = _angle(_ray(Ki, b[0], v), _ray(Ki, b[2], v))
    h_ang = _angle(_ray(Ki, u, b[1]), _ray(Ki, u, b[3]))
    d = _ray(Ki, u, v)
    R_v = virtual_rotation(d)
    H, W = frame_hw
    truncated = bool(b[0] <= 0.5 or b[1] <= 0.5 or b[2] >= W - 1.5 or b[3] >= H - 1.5)
    up_cam = np.asarray(R_wc, float).T @ np.array([0.0, 0.0, 1.0])
    up = R_v[:2] @ up_cam
    up = up / max(float(np.linalg.norm(up)), 1e-9)
    sin_el = float((np.asarray(R_wc, float) @ d)[2])
    w, h = b[2] - b[0], b[3] - b[1]
    onehot = np.zeros(len(CLASS_NAMES))
    onehot[int(class_id)] = 1.0
    feats = np.array(
        [
            math.log(max(w, h) / 32.0),
            math.log(w / h),
            float(truncated),
            d[0] / d[2],
            d[1] / d[2],
            sin_el,
            up[0],
            up[1],
            *onehot,
        ],
        np.float32,
    )
    return BoxGeometry(float(w_ang), float(h_ang), R_v, truncated, feats)


def crop_homography(K: np.ndarray, geom: BoxGeometry, side_px: int, cfg: CropConfig) -> np.ndarray:
    """Homography (3, 3) frame px → px of a ``side_px`` square in the box's virtual camera whose
    focal length makes ``cfg.margin``·L_ang span ``cfg.size`` px."""
    fv = cfg.size / (cfg.margin * max(geom.l_ang, 1e-6))
    c = 0.5 * (side_px - 1)
    Kv = np.array([[fv, 0.0, c], [0.0, fv, c], [0.0, 0.0, 1.0]])
    return Kv @ geom.R_v @ np.linalg.inv(np.asarray(K, float))


def super_crop(
    frame: np.ndarray, K: np.ndarray, geom: BoxGeometry, cfg: CropConfig
) -> tuple[np.ndarray, np.ndarray]:
    """(super crop (2·size, 2·size, 3) uint8, homography frame px → super-crop px)."""
    n = 2 * cfg.size
    Hs = crop_homography(K, geom, n, cfg)
    fv = cfg.size / (cfg.margin * max(geom.l_ang, 1e-6))
    scale = float(np.asarray(K, float)[0, 0]) / fv  # frame px per crop px near the box
    if scale <= 1.25:
        out = cv2.warpPerspective(
            frame, Hs, (n, n), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
            borderValue=(BORDER_GREY,) * 3,
        )
        return out, Hs
    # area-average the region the super crop sees, then warp from the reduced image
    Hinv = np.linalg.inv(Hs)
    corners = np.array([[-1, -1, 1], [n, -1, 1], [-1, n, 1], [n, n, 1]], float) @ Hinv.T
    corners = corners[:, :2] / corners[:, 2:3]
    FH, FW = frame.shape[:2]
    x0 = int(np.clip(math.floor(corners[:, 0].min()) - 2, 0, FW - 1))
    x1 = int(np.clip(math.ceil(corners[:, 0].max()) + 3, x0 + 1, FW))
    y0 = int(np.clip(math.floor(corners[:, 1].min()) - 2, 0, FH - 1))
    y1 = int(np.clip(math.ceil(corners[:, 1].max()) + 3, y0 + 1, FH))
    roi = frame[y0:y1, x0:x1]
    rw, rh = max(1, round((x1 - x0) / scale)), max(1, round((y1 - y0) / scale))
    small = cv2.resize(roi, (rw, rh), interpolation=cv2.INTER_AREA)
    sx, sy = rw / (x1 - x0), rh / (y1 - y0)
    # small px (pixel centres) = s·(frame px − offset + ½) − ½
    D = np.array([[sx, 0, sx * (0.5 - x0) - 0.5], [0, sy, sy * (0.5 - y0) - 0.5], [0, 0, 1.0]])
    out = cv2.warpPerspective(
        small, Hs @ np.linalg.inv(D), (n, n), flags=cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT, borderValue=(BORDER_GREY,) * 3,
    )
    # what lies outside the frame (not just outside the reduced ROI) is border grey as well
    return out, Hs


def crop_from_super(
    sup: np.ndarray, Hs: np.ndarray, K: np.ndarray, geom: BoxGeometry, cfg: CropConfig
) -> np.ndarray:
    """The (size, size, 3) uint8 crop of the box with geometry ``geom``, warped from a super crop
    ``sup`` made with homography ``Hs`` (frame → super crop)."""
    Hc = crop_homography(K, geom, cfg.size, cfg) @ np.linalg.inv(Hs)
    return cv2.warpPerspective(
        sup, Hc, (cfg.size, cfg.size), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
        borderValue=(BORDER_GREY,) * 3,
    )


def ln_shape_factor(geom: BoxGeometry, range_m: float, span_m: float) -> float:
    """ln g = ln(L_ang·r/S) of a box with geometry ``geom`` at true range ``range_m`` (m)."""
    return math.log(geom.l_ang * range_m / span_m)


# -- network ------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class HeadConfig:
    """Network widths (ASSUMPTION: a small network, ≈ 40 k parameters, whose validation error is
    not limited by its capacity)."""

    widths: tuple[int, ...] = (12, 16, 24, 32, 32, 48)
    hidden: int = 48
    crop: CropConfig = dataclasses.field(default_factory=CropConfig)


def _conv(cin: int, cout: int, stride: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, 3, stride, 1, bias=False), nn.BatchNorm2d(cout), nn.SiLU()
    )


def conv_trunk(widths: tuple[int, ...]) -> tuple[nn.Sequential, int]:
    """3×3 conv + BN + SiLU layers of ``widths`` channels, strides 1, 2, 1, 2, … (each pair
    halves the crop); returns the trunk and its output channels."""
    layers, cin = [], 3
    for k, cout in enumerate(widths):
        layers.append(_conv(cin, cout, 1 + k % 2))
        cin = cout
    return nn.Sequential(*layers), cin


def flip_features(features: np.ndarray) -> np.ndarray:
    """Geometry (…, N_GEOM) of the mirrored crop (x → −x): the centre ray's x/z and the
    world-up x in the crop change sign."""
    f = np.array(features, np.float32, copy=True)
    f[..., 3] = -f[..., 3]
    f[..., 6] = -f[..., 6]
    return f


class RangeNet(nn.Module):
    """Crop (B, 3, size, size) in [0, 1] and geometry (B, N_GEOM) → (μ, ln σ) (B, 2) of ln g."""

    def __init__(self, cfg: HeadConfig | None = None):
        super().__init__()
        self.cfg = cfg or HeadConfig()
        self.trunk, cin = conv_trunk(self.cfg.widths)
        self.mlp = nn.Sequential(
            nn.Linear(cin + N_GEOM, self.cfg.hidden), nn.SiLU(), nn.Linear(self.cfg.hidden, 2)
        )

    def forward(self, crops: torch.Tensor, geom: torch.Tensor) -> torch.Tensor:
        z = self.trunk(crops - 0.5).mean(dim=(2, 3))
        out = self.mlp(torch.cat([z, geom], dim=1))
        lo, hi = LN_SIGMA_BOUNDS
        return torch.stack([out[:, 0], out[:, 1].clamp(lo, hi)], dim=1)


def gaussian_nll(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean heteroscedastic Gaussian NLL (constant dropped): ½((y − μ)/σ)² + ln σ."""
    mu, ls = pred[:, 0], pred[:, 1]
    return (0.5 * ((target - mu) * torch.exp(-ls)) ** 2 + ls).mean()


def to_batch(crops: np.ndarray, geoms: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
    """uint8 crops (B, size, size, 3) and features (B, N_GEOM) → network tensors."""
    x = torch.from_numpy(np.ascontiguousarray(crops)).permute(0, 3, 1, 2).float().div_(255.0)
    return x, torch.from_numpy(np.asarray(geoms, np.float32))


@dataclasses.dataclass(frozen=True)
class RangeEstimate:
    """Learned range of one detection: ``range_m`` (m), ``sigma_ln`` (1σ of ln r̂, i.e. σ_r/r),
    ``ln_g`` the predicted ln shape factor, ``l_ang`` the box's angular extent (rad)."""

    range_m: float
    sigma_ln: float
    ln_g: float
    l_ang: float
    truncated: bool


class CropNetHead:
    """What a head built on a crop network (``self.net`` with a ``cfg.crop``) shares."""

    net: nn.Module

    @property
    def crop(self) -> CropConfig:
        return self.net.cfg.crop

    def n_parameters(self) -> int:
        return sum(p.numel() for p in self.net.parameters())


class RangeHead(CropNetHead):
    """The learned estimator: ``RangeHead.load().estimate(frame, box, class_id, K, R_wc)``.

    ``sigma_scale`` multiplies the network's σ (one factor fitted on the validation split's
    detector boxes, see :mod:`detectors.range_train`)."""

    def __init__(
        self,
        net: RangeNet,
        spans_m: tuple[float, ...],
        sigma_scale: float = 1.0,
        info: dict | None = None,
    ):
        if len(spans_m) != len(CLASS_NAMES) or min(spans_m) <= 0:
            raise ModelConfigError(f"RangeHead: spans_m must be {len(CLASS_NAMES)} > 0: {spans_m}")
        if not (math.isfinite(sigma_scale) and sigma_scale > 0):
            raise ModelConfigError(f"RangeHead: sigma_scale must be > 0, got {sigma_scale}")
        self.net = net.eval()
        self.spans_m = tuple(float(s) for s in spans_m)
        self.sigma_scale = float(sigma_scale)
        self.info = dict(info or {})

    def inputs(
        self, frame: np.ndarray, box: np.ndarray, class_id: int, K: np.ndarray, R_wc: np.ndarray
    ) -> tuple[np.ndarray, BoxGeometry]:
        """(crop (size, size, 3) uint8, geometry) of one detection (shared with training)."""
        check_frame(frame)
        geom = box_geometry(box, class_id, K, R_wc, frame.shape[:2])
        sup, Hs = super_crop(frame, K, geom, self.crop)
        return crop_from_super(sup, Hs, K, geom, self.crop), geom

    def predict(self, crops: np.ndarray, geoms: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(μ = ln ĝ (B,), σ_ln (B,), scaled) for uint8 crops (B, size, size, 3), features
        (B, N_GEOM)."""
        x, g = to_batch(crops, geoms)
        with torch.inference_mode():
            out = self.net(x, g).numpy().astype(float)
        return out[:, 0], np.exp(out[:, 1]) * self.sigma_scale

    def estimate(
        self, frame: np.ndarray, box: np.ndarray, class_id: int, K: np.ndarray, R_wc: np.ndarray
    ) -> RangeEstimate:
        """Range of the xyxy ``box`` (px) of class ``class_id`` in ``frame`` ((H, W, 3) uint8
        RGB) seen with intrinsics ``K`` (3, 3) and attitude ``R_wc`` (3, 3, camera → ENU)."""
        crop, geom = self.inputs(frame, box, class_id, K, R_wc)
        mu, sig = self.predict(crop[None], geom.features[None])
        r = math.exp(mu[0]) * self.spans_m[int(class_id)] / max(geom.l_ang, 1e-9)
        return RangeEstimate(float(r), float(sig[0]), float(mu[0]), geom.l_ang, geom.truncated)

    # -- files --------------------------------------------------------------------------------
    def save(self, path: str | Path = RANGE_HEAD_PATH) -> Path:
        """Write config, spans, σ scale, info and weights (a dict of tensors; atomic)."""
        return save_crop_net(path, HEAD_FORMAT, self.net, self.info,
                             spans_m=list(self.spans_m), sigma_scale=self.sigma_scale)

    @classmethod
    def load(cls, path: str | Path = RANGE_HEAD_PATH) -> RangeHead:
        return load_crop_net(
            path, HEAD_FORMAT, "range head", HeadConfig, RangeNet,
            lambda net, doc: cls(net, tuple(doc["spans_m"]), float(doc["sigma_scale"]),
                                 doc.get("info")))


def save_crop_net(path: str | Path, fmt: str, net: nn.Module, info: dict, **extra) -> Path:
    """Write a crop network's file (atomic): ``format``, class names, the config of ``net.cfg``
    (widths, hidden, crop size and margin), ``extra`` fields, ``info`` and the state dict."""
    from testbed.io import atomic

    cfg = net.cfg
    doc = {"format": fmt, "class_names": list(CLASS_NAMES), "widths": list(cfg.widths),
           "hidden": cfg.hidden, "crop_size": cfg.crop.size, "crop_margin": cfg.crop.margin,
           **extra, "info": info, "state_dict": net.state_dict()}
    with atomic.atomic_path(path) as tmp:
        torch.save(doc, tmp)
    return Path(path)


def crop_net_config(doc: dict) -> tuple[tuple[int, ...], int, CropConfig]:
    """(widths, hidden, crop) of a file written by :func:`save_crop_net` (KeyError/TypeError
    if a field is missing or malformed)."""
    return (tuple(int(w) for w in doc["widths"]), int(doc["hidden"]),
            CropConfig(int(doc["crop_size"]), float(doc["crop_margin"])))


def load_crop_net(path: str | Path, fmt: str | tuple[str, ...], what: str, cfg_cls, net_cls,
                  make, cfg_fields: dict | None = None):
    """Read a file of :func:`save_crop_net` (format ``fmt``, or one of a tuple), build
    ``net_cls(cfg_cls(widths, hidden, crop, **fields))`` with its weights and return
    ``make(net, doc)``; ``fields``: the file's value of each key of ``cfg_fields``, its value
    there where the file has none (an older format). A file that does not fit raises
    :class:`WeightsError` naming ``what`` and the path."""
    path = Path(path)
    doc = read_weights_doc(path, fmt, what)
    try:
        fields = {f: doc.get(f, d) for f, d in (cfg_fields or {}).items()}
        net = net_cls(cfg_cls(*crop_net_config(doc), **fields))
        net.load_state_dict(doc["state_dict"])
        return make(net, doc)
    except (KeyError, TypeError, RuntimeError) as exc:
        raise WeightsError(
            f"{what} {path}: does not fit the model ({str(exc).splitlines()[0]})"
        ) from None
