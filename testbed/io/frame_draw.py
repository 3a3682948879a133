"""Draw ground-truth and detected boxes on a frame and save it as PNG (atomically)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from testbed.io import atomic

TRUTH_BGR = (90, 220, 40)
DETECTION_BGR = (40, 80, 255)


def draw_boxes(rgb: np.ndarray, boxes: Sequence[tuple[Sequence[float], str]],
               colour_bgr: tuple[int, int, int]) -> np.ndarray:
    """Return a BGR copy of ``rgb`` (H, W, 3 uint8) with ``(x0, y0, x1, y1), label`` boxes drawn."""
    img = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR)
    return draw_boxes_bgr(img, boxes, colour_bgr)


def draw_boxes_bgr(img: np.ndarray, boxes: Sequence[tuple[Sequence[float], str]],
                   colour_bgr: tuple[int, int, int]) -> np.ndarray:
    """Draw boxes in place on a BGR image and return it."""
    for (x0, y0, x1, y1), label in boxes:
        p0 = (round(x0), round(y0))
        cv2.rectangle(img, p0, (round(x1), round(y1)), colour_bgr, 1, cv2.LINE_8)
        cv2.putText(img, label, (p0[0], max(10, p0[1] - 3)), cv2.FONT_HERSHEY_SIMPLEX, 0.4,
                    colour_bgr, 1, cv2.LINE_AA)
    return img


def write_png(path: str | Path, bgr: np.ndarray) -> Path:
    """Encode ``bgr`` as PNG and write it atomically."""
    ok, buf = cv2.imencode(".png", bgr)
    if not ok:  # pragma: no cover - cv2 fails only on invalid arrays
        raise ValueError(f"{path}: PNG encoding failed")
    return atomic.write_bytes(path, buf.tobytes())
