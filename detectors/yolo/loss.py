"""Detection loss: objectness BCE over all points, class BCE and GIoU box loss on the positives.

L = (w_box·Σ_fg (1 − GIoU) + Σ_all BCE(obj, fg) + Σ_fg BCE(cls, onehot·IoU)) / max(1, N_fg)

with positives from SimOTA (:mod:`detectors.yolo.assign`). The class target is scaled by the IoU of
the positive's prediction (IoU-aware classification, as in YOLOX), so scores rank well-localised
boxes first. ``w_box`` = 5 as in YOLOX.

Targets without an airframe type
--------------------------------
Labels from elsewhere (a user's own camera frames) usually say "a UAV here", not which of our
airframe types it is. A target of class :data:`UNTYPED` (−1) trains what such a label can teach,
and nothing else:

- **assignment**: the class term of SimOTA's pairing cost uses the best class's probability,
  max_c σ(cls_c), the class-agnostic score the detector ranks by, so the positives are the
  points that would detect it whatever type they call it. An image with any untyped truth is
  assigned this way for all its truths (the data never mixes them in one image: user frames are
  all untyped, rendered frames all typed);
- **objectness** BCE over all points and the **box** GIoU term on its positives, as for any
  target;
- **no class term**: its positives add nothing to the class BCE (the normaliser, the number of
  positives, still counts them), so the class branch gets no gradient from untyped targets.

A batch whose targets are all typed is trained exactly as before this rule existed.

Why not a "UAV" target on both classes: it would teach the class head that every positive is a
quadrotor *and* a hexacopter, erasing the type decision the head exists for. Why not a target on
the best class only: that reinforces whatever type the model currently guesses on frames whose
type nobody labelled.
"""

from __future__ import annotations

import dataclasses

import torch
import torch.nn.functional as F

from detectors.yolo.assign import AssignConfig, simota_assign
from detectors.yolo.boxes import aligned_iou_giou
from detectors.yolo.postprocess import decode_boxes

UNTYPED = -1
"""Class index of a target whose airframe type is not known (module docstring)."""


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
    rows (class, x1, y1, x2, y2) in input pixels (G may be 0); class :data:`UNTYPED` for a
    target of unknown type (module docstring).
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
        cls = t[:, 0].long()
        typed_image = bool((cls >= 0).all())
        if typed_image:
            cls_logits, gt_cls = raw[b, :, 5:].detach(), cls
        else:  # class-agnostic cost: one "class", the best one
            cls_logits = raw[b, :, 5:].detach().max(1, keepdim=True).values
            gt_cls = torch.zeros_like(cls)
        a = simota_assign(grids, boxes[b].detach(), raw[b, :, 4].detach(), cls_logits,
                          t[:, 1:5], gt_cls, cfg.assign)
        if a.num_fg == 0:
            continue
        fg = a.fg
        obj_t[b, fg] = 1.0
        matched = t[a.gt_index[fg]]
        _, giou = aligned_iou_giou(boxes[b, fg], matched[:, 1:5])
        box_terms.append((1.0 - giou).sum())
        mcls, logits, iou = matched[:, 0].long(), raw[b, fg, 5:], a.iou[fg]
        if not typed_image:  # only the typed positives have a class target
            typed = mcls >= 0
            mcls, logits, iou = mcls[typed], logits[typed], iou[typed]
        if mcls.numel():
            cls_target = F.one_hot(mcls, num_classes).float() * iou[:, None]
            cls_terms.append(
                F.binary_cross_entropy_with_logits(logits, cls_target, reduction="sum")
            )
        num_fg += a.num_fg
    norm = max(1.0, float(num_fg))
    obj = F.binary_cross_entropy_with_logits(raw[..., 4], obj_t, reduction="sum") / norm
    zero = raw[..., :5].sum() * 0.0  # keeps the class columns out of the graph
    box = (torch.stack(box_terms).sum() if box_terms else zero) / norm
    cls = (torch.stack(cls_terms).sum() if cls_terms else zero) / norm
    total = cfg.box_weight * box + obj + cls
    return LossParts(
        total, float(box.detach()), float(obj.detach()), float(cls.detach()), float(num_fg)
    )
