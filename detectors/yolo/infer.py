"""Inference: an RGB frame in, a list of :class:`Detection` out (CPU, torch).

Frames of any size are padded at the right/bottom to multiples of 32 (grey 114/255 as in YOLO) and
the boxes come back in the frame's pixels; no resizing, so small distant targets keep their pixels.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import torch

from detectors.errors import ImageError, WeightsError
from detectors.yolo.model import CLASS_NAMES, ModelConfig, YoloDetector, make_grids
from detectors.yolo.postprocess import NMSConfig, postprocess
from testbed.io.paths import DETECTORS_DIR

WEIGHTS_FORMAT = "dpi-testbed-yolo/1"
DEFAULT_WEIGHTS = DETECTORS_DIR / "uav_yolo_pico.pt"
OPERATING_SCORE = 0.3  # default score threshold of :meth:`UavDetector.detect` (see MODEL_CARD.md)


@dataclasses.dataclass(frozen=True)
class Detection:
    """One detected UAV. ``box`` (x1, y1, x2, y2) px in the frame (x right, y down); ``score`` in
    [0, 1] = P(object)·P(class | object); ``class_id`` index into :data:`CLASS_NAMES`."""

    box: tuple[float, float, float, float]
    score: float
    class_id: int

    @property
    def class_name(self) -> str:
        return CLASS_NAMES[self.class_id]

    @property
    def centre(self) -> tuple[float, float]:
        return ((self.box[0] + self.box[2]) / 2, (self.box[1] + self.box[3]) / 2)


def save_weights(path: str | Path, model: YoloDetector, extra: dict | None = None) -> Path:
    """Write ``model``'s config and weights (a plain dict of tensors; atomic)."""
    from testbed.io import atomic

    doc = {
        "format": WEIGHTS_FORMAT,
        "model_config": dataclasses.asdict(model.cfg),
        "class_names": list(CLASS_NAMES),
        "state_dict": model.state_dict(),
        "extra": extra or {},
    }
    with atomic.atomic_path(path) as tmp:
        torch.save(doc, tmp)
    return Path(path)


def read_weights_doc(path: Path, fmt: str | tuple[str, ...], what: str = "weights") -> dict:
    """The checked torch document of a shipped-model file: it exists, loads with
    ``weights_only``, carries ``format == fmt`` (or one of the formats of a tuple) and our
    ``CLASS_NAMES``; else :class:`WeightsError` naming ``what`` and the path."""
    if not path.exists():
        raise WeightsError(f"{what} {path}: file not found")
    try:
        doc = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise WeightsError(f"{what} {path}: unreadable ({type(exc).__name__}: {exc})") from None
    formats = (fmt,) if isinstance(fmt, str) else tuple(fmt)
    if not isinstance(doc, dict) or doc.get("format") not in formats:
        raise WeightsError(f"{what} {path}: not a {' or '.join(formats)} file")
    if list(doc.get("class_names", [])) != list(CLASS_NAMES):
        raise WeightsError(
            f"{what} {path}: classes {doc.get('class_names')} != {list(CLASS_NAMES)}"
        )
    return doc


def load_weights(path: str | Path | None = None) -> YoloDetector:
    """Model from a weights file (default: the shipped ``assets/detectors/uav_yolo_pico.pt``)."""
    path = Path(path) if path is not None else DEFAULT_WEIGHTS
    doc = read_weights_doc(path, WEIGHTS_FORMAT)
    model = YoloDetector(ModelConfig(**doc["model_config"]))
    try:
        model.load_state_dict(doc["state_dict"])
    except RuntimeError as exc:
        raise WeightsError(
            f"weights {path}: do not fit the model ({str(exc).splitlines()[0]})"
        ) from None
    return model.eval()


def to_tensor(frames: list[np.ndarray]) -> tuple[torch.Tensor, int, int]:
    """Frames (each (H, W, 3) uint8 RGB, same size) → padded (B, 3, H', W') float in [0, 1]."""
    for f in frames:
        if f.ndim != 3 or f.shape[2] != 3 or f.dtype != np.uint8:
            raise ImageError(f"frame must be (H, W, 3) uint8 RGB, got {f.shape} {f.dtype}")
        if f.shape != frames[0].shape:
            raise ImageError(
                f"frames of one batch must share a size: {f.shape} vs {frames[0].shape}"
            )
    h, w = frames[0].shape[:2]
    if h < 32 or w < 32:
        raise ImageError(f"frame must be at least 32×32 px, got {w}×{h}")
    H, W = -(-h // 32) * 32, -(-w // 32) * 32
    arr = np.full((len(frames), H, W, 3), 114, np.uint8)
    for k, f in enumerate(frames):
        arr[k, :h, :w] = f
    x = torch.from_numpy(arr).permute(0, 3, 1, 2).float().div_(255.0)
    return x, H, W


class UavDetector:
    """The detector for frames: ``UavDetector.load().detect(frame)``.

    ``model`` is fused (batch norm folded) for inference. ``nms`` thresholds default to the
    operating point (score ≥ :data:`OPERATING_SCORE`).
    """

    def __init__(self, model: YoloDetector, nms: NMSConfig | None = None):
        self.model = model.fuse()
        self.nms = nms or NMSConfig(score_threshold=OPERATING_SCORE)
        self._grids: dict[tuple[int, int], torch.Tensor] = {}

    @classmethod
    def load(cls, path: str | Path | None = None, nms: NMSConfig | None = None) -> UavDetector:
        return cls(load_weights(path), nms)

    def _grid(self, H: int, W: int) -> torch.Tensor:
        if (H, W) not in self._grids:
            self._grids[(H, W)] = make_grids(H, W)
        return self._grids[(H, W)]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """The network on a padded batch (B, 3, H, W) → raw predictions (B, N, 5 + C)."""
        with torch.inference_mode():
            return self.model(x)

    def raw(self, frames: list[np.ndarray]) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """Per frame (boxes (K, 4) xyxy px, scores (K,), classes (K,)) after NMS."""
        x, H, W = to_tensor(frames)
        out = self.forward(x)
        res = postprocess(out, self._grid(H, W), self.nms)
        h, w = frames[0].shape[:2]
        clipped = []
        for b, s, c in res:
            b = b.copy()
            b[:, [0, 2]] = b[:, [0, 2]].clip(0, w)
            b[:, [1, 3]] = b[:, [1, 3]].clip(0, h)
            clipped.append((b, s, c))
        return clipped

    def detect(self, frame: np.ndarray) -> list[Detection]:
        """Detections in ``frame`` ((H, W, 3) uint8 RGB), highest score first."""
        b, s, c = self.raw([frame])[0]
        return [
            Detection(tuple(float(v) for v in bb), float(ss), int(cc))
            for bb, ss, cc in zip(b, s, c, strict=True)
        ]
