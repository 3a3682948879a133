"""Detection loss: objectness BCE over all points, class BCE and GIoU box loss on the positives.

L = (w_box·Σ_fg (1 − GIoU) + Σ_all BCE(obj, fg) + Σ_fg BCE(cls, onehot·IoU)) / max(1, N_fg)

with positives from SimOTA (:mod:`detectors.yolo.assign`). The class target is scaled by the IoU of
the positive's prediction (IoU-aware classification, as in YOLOX), so scores rank well-localised
boxes first. ``w_box`` = 5 as in YOLOX.
"""

from __future__ import annotations

import dataclasses

import torch
import torch.nn.functional as F

from detectors.yolo.assign import AssignConfig, simota_assign
from detectors.yolo.boxes import aligned_iou_giou
from detectors.yolo.postprocess import decode_boxes


@dataclasses.dataclass(frozen=True)
class LossConfig:
    box_weight: float = 5.0  # YOLOX reg_weight
    assign: AssignConfig = dataclasses.field(default_factory=AssignConfig)


@dataclasses.dataclass
class LossParts:
    """Total loss (a graph tensor) and its parts as floats, each normalised by the positives."""

    total: torch.Tensor
    box: float
    obj: float
    cls: float
    num_fg: float


def detection_loss(
    raw: torch.Tensor,
    grids: torch.Tensor,
    targets: list[torch.Tensor],
    cfg: LossConfig | None = None,
) -> LossParts:
    """Loss of a batch.

    raw: (B, N, 5 + C) model output; grids: (N, 3); targets: per image a (G, 5) float tensor of
    rows (class, x1, y1, x2, y2) in input pixels (G may be 0).
    """
    cfg = cfg or LossConfig()
    bsz, n, _ = raw.shape
    num_classes = raw.shape[2] - 5
    boxes = decode_boxes(raw, grids)
    obj_t = torch.zeros(bsz, n, device=raw.device)
    box_terms, cls_terms = [], []
    num_fg = 0
    for b in range(bsz):
        t = targets[b]
        if t.numel() == 0:
            continue
        a = simota_assign(
            grids,
            boxes[b].detach(),
            raw[b, :, 4].detach(),
            raw[b, :, 5:].detach(),
            t[:, 1:5],
            t[:, 0].long(),
            cfg.assign,
        )
        if a.num_fg == 0:
            continue
        fg = a.fg
        obj_t[b, fg] = 1.0
        matched = t[a.gt_index[fg]]
        _, giou = aligned_iou_giou(boxes[b, fg], matched[:, 1:5])
        box_terms.append((1.0 - giou).sum())
        cls_target = F.one_hot(matched[:, 0].long(), num_classes).float() * a.iou[fg, None]
        cls_terms.append(
            F.binary_cross_entropy_with_logits(raw[b, fg, 5:], cls_target, reduction="sum")
        )
        num_fg += a.num_fg
    norm = max(1.0, float(num_fg))
    obj = F.binary_cross_entropy_with_logits(raw[..., 4], obj_t, reduction="sum") / norm
    zero = raw.sum() * 0.0
    box = (torch.stack(box_terms).sum() if box_terms else zero) / norm
    cls = (torch.stack(cls_terms).sum() if cls_terms else zero) / norm
    total = cfg.box_weight * box + obj + cls
    return LossParts(
        total, float(box.detach()), float(obj.detach()), float(cls.detach()), float(num_fg)
    )
