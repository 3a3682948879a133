"""Decode raw head outputs into boxes, and non-maximum suppression (OpenCV ``cv2.dnn.NMSBoxes``).

Decoding (YOLOX): for grid point (gx, gy) at stride s with raw outputs (dx, dy, tw, th),
centre = ((gx + dx)·s, (gy + dy)·s), size = (e^tw·s, e^th·s), all in input pixels. ``tw, th`` are
clamped at ``_MAX_LOG_WH`` so that e^t cannot overflow early in training.
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import torch

from detectors.errors import BoxError

_MAX_LOG_WH = 8.0  # e^8·32 ≈ 95 000 px: far beyond any image


def decode_boxes(raw: torch.Tensor, grids: torch.Tensor) -> torch.Tensor:
    """(B, N, ≥4) raw outputs and (N, 3) grids → (B, N, 4) xyxy boxes in input pixels."""
    s = grids[:, 2:3]
    xy = (raw[..., :2] + grids[:, :2]) * s
    wh = torch.exp(raw[..., 2:4].clamp(max=_MAX_LOG_WH)) * s
    return torch.cat([xy - wh / 2, xy + wh / 2], -1)


@dataclasses.dataclass(frozen=True)
class NMSConfig:
    """Post-processing thresholds.

    ``score_threshold`` 0.01 for AP evaluation (the whole precision–recall curve is needed);
    :mod:`detectors.yolo.infer` uses a higher operating threshold. ``class_agnostic``: one UAV is
    one object whatever class it is predicted as, so boxes of different classes also suppress each
    other (default).

    ``multi_label``: every (grid point, class) pair whose score σ(obj)·σ(class) reaches the
    threshold is a candidate, and NMS runs per class, so one box may be reported once per class
    (the candidates and NMS of YOLOv5's ``val.py``, behind the mAP the paper's detector
    reports). For AP only: the operating detector reports one class per object. It needs
    ``class_agnostic=False`` (across classes the second label of a box would suppress the
    first).
    """

    score_threshold: float = 0.01
    iou_threshold: float = 0.5
    max_detections: int = 100
    class_agnostic: bool = True
    multi_label: bool = False

    def __post_init__(self) -> None:
        if self.multi_label and self.class_agnostic:
            raise BoxError("NMSConfig: multi_label=True needs class_agnostic=False (per-class "
                           "NMS)")


def nms(
    boxes: np.ndarray, scores: np.ndarray, classes: np.ndarray, cfg: NMSConfig | None = None
) -> np.ndarray:
    """Indices of the boxes kept by NMS, highest score first.

    boxes: (K, 4) xyxy px; scores: (K,); classes: (K,) int. Uses ``cv2.dnn.NMSBoxes`` (greedy NMS
    on (x, y, w, h) boxes); with ``class_agnostic=False`` runs it per class.
    """
    cfg = cfg or NMSConfig()
    boxes = np.asarray(boxes, dtype=np.float64)
    scores = np.asarray(scores, dtype=np.float64)
    classes = np.asarray(classes)
    if boxes.ndim != 2 or boxes.shape[1] != 4 or scores.shape != (boxes.shape[0],):
        raise BoxError(
            f"nms: boxes must be (K, 4) and scores (K,), got {boxes.shape} and {scores.shape}"
        )
    if boxes.shape[0] == 0:
        return np.zeros(0, dtype=np.int64)
    keep_all = []
    groups = (
        [np.arange(len(boxes))]
        if cfg.class_agnostic
        else [np.nonzero(classes == c)[0] for c in np.unique(classes)]
    )
    for idx in groups:
        b = boxes[idx]
        xywh = np.stack([b[:, 0], b[:, 1], b[:, 2] - b[:, 0], b[:, 3] - b[:, 1]], 1)
        kept = cv2.dnn.NMSBoxes(
            xywh.tolist(), scores[idx].tolist(), cfg.score_threshold, cfg.iou_threshold
        )
        keep_all.extend(idx[np.asarray(kept, dtype=np.int64).reshape(-1)].tolist())
    keep = np.asarray(keep_all, dtype=np.int64)
    keep = keep[np.argsort(-scores[keep], kind="stable")]
    return keep[: cfg.max_detections]


def postprocess(
    raw: torch.Tensor, grids: torch.Tensor, cfg: NMSConfig | None = None
) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Raw model output (B, N, 5 + C) → per image (boxes (K, 4) xyxy px, scores (K,), classes (K,)).

    Score = σ(objectness)·σ(best class logit); the class is that argmax. With
    ``cfg.multi_label`` every class whose σ(objectness)·σ(class logit) reaches the threshold.
    """
    cfg = cfg or NMSConfig()
    boxes = decode_boxes(raw, grids)
    probs = raw[..., 5:].sigmoid() * raw[..., 4:5].sigmoid()
    scores, classes = probs.max(-1)
    out = []
    for b in range(raw.shape[0]):
        if cfg.multi_label:
            point, cl = torch.nonzero(probs[b] >= cfg.score_threshold, as_tuple=True)
            bx = boxes[b][point].numpy().astype(np.float64)
            sc = probs[b][point, cl].numpy().astype(np.float64)
            cl = cl.numpy().astype(np.int64)
        else:
            m = scores[b] >= cfg.score_threshold
            bx = boxes[b][m].numpy().astype(np.float64)
            sc = scores[b][m].numpy().astype(np.float64)
            cl = classes[b][m].numpy().astype(np.int64)
        if len(sc) > 4 * cfg.max_detections:  # pre-NMS top-k keeps NMS cheap
            top = np.argsort(-sc, kind="stable")[: 4 * cfg.max_detections]
            bx, sc, cl = bx[top], sc[top], cl[top]
        keep = nms(bx, sc, cl, cfg)
        out.append((bx[keep], sc[keep], cl[keep]))
    return out
