"""The detection loss when some targets have no airframe type (class −1, :data:`UNTYPED`).

Labels from elsewhere (a user's own camera frames) usually say "a UAV here", not which of our
airframe types it is. Such a target trains what a label without a type can teach, and nothing
else:

- **assignment** (SimOTA, :func:`detectors.yolo.assign.simota_assign`): the class term of the
  pairing cost of an untyped truth uses the best class's probability, max_c σ(cls_c): the
  class-agnostic score the detector ranks by (score = σ(obj)·max_c σ(cls_c)), so the positives
  are the points that would detect it, whatever type they call it. An image with any untyped
  truth is assigned this way for all its truths (the data never mixes them in one image:
  user frames are all untyped, rendered frames all typed);
- **objectness** BCE over all points and the **box** GIoU term on its positives, as for any
  target;
- **no class term**: its positives add nothing to the class BCE (the normaliser, the number
  of positives, still counts them). The class branch (``cls_convs``, ``cls_preds``) gets no
  gradient from a batch of untyped targets.

Typed targets (class ≥ 0) are trained exactly as :func:`detectors.yolo.loss.detection_loss`
trains them: with every target typed the two functions give the same loss.

Why not a "UAV" target on both classes: it would teach the class head that every positive is a
quadrotor *and* a hexacopter, erasing the type decision the head exists for. Why not a target
on the best class only: that reinforces whatever type the model currently guesses on frames
whose type nobody labelled.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from detectors.yolo.assign import simota_assign
from detectors.yolo.boxes import aligned_iou_giou
from detectors.yolo.loss import LossConfig, LossParts
from detectors.yolo.postprocess import decode_boxes

UNTYPED = -1
"""Class index of a target whose airframe type is not known."""


def detection_loss_untyped(
    raw: torch.Tensor,
    grids: torch.Tensor,
    targets: list[torch.Tensor],
    cfg: LossConfig | None = None,
) -> LossParts:
    """Loss of a batch (module docstring); ``targets`` as for
    :func:`detectors.yolo.loss.detection_loss`, with class :data:`UNTYPED` allowed."""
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
        if bool((cls >= 0).all()):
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
        mcls = matched[:, 0].long()
        typed = mcls >= 0
        if bool(typed.any()):
            cls_target = (F.one_hot(mcls[typed], num_classes).float()
                          * a.iou[fg][typed, None])
            cls_terms.append(F.binary_cross_entropy_with_logits(
                raw[b, fg, 5:][typed], cls_target, reduction="sum"))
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
