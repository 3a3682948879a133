"""SimOTA label assignment (Ge et al. 2021, YOLOX §2.2), one image at a time.

For each ground-truth box the candidates are the grid points whose centre lies inside the box or
within ``centre_radius`` strides of the box centre. The cost of pairing point p with truth g is

    c_pg = BCE(sqrt(σ(cls_p)·σ(obj_p)), onehot(g)) + λ·(−log IoU(pred_p, g)) + 10⁵·[p not in both],

and each truth takes its ``k_g`` cheapest points, ``k_g = max(1, ⌊Σ top-q IoU⌋)`` (dynamic k).
A point claimed by several truths goes to the cheapest one. Different from YOLOX, a truth left
without any point after that conflict step gets its cheapest still-free candidate, so *every* truth
has at least one positive (YOLOX can starve a small box that sits next to a larger one).
"""

from __future__ import annotations

import dataclasses

import torch
import torch.nn.functional as F

from detectors.yolo.boxes import pairwise_iou


@dataclasses.dataclass(frozen=True)
class AssignConfig:
    """SimOTA parameters (YOLOX defaults)."""

    centre_radius: float = 2.5  # strides, YOLOX "center_radius"
    iou_weight: float = 3.0  # λ in the cost
    topq: int = 10  # IoUs summed for dynamic k
    outside_cost: float = 1e5


@dataclasses.dataclass
class Assignment:
    """Result for one image with N grid points and G truths.

    ``fg`` (N,) bool: positive points; ``gt_index`` (N,) long: matched truth for positives (−1
    elsewhere); ``iou`` (N,) float: IoU of the positive's prediction with its truth (0 elsewhere).
    """

    fg: torch.Tensor
    gt_index: torch.Tensor
    iou: torch.Tensor

    @property
    def num_fg(self) -> int:
        return int(self.fg.sum())


@torch.no_grad()
def simota_assign(
    grids: torch.Tensor,
    pred_boxes: torch.Tensor,
    obj_logits: torch.Tensor,
    cls_logits: torch.Tensor,
    gt_boxes: torch.Tensor,
    gt_classes: torch.Tensor,
    cfg: AssignConfig | None = None,
) -> Assignment:
    """Assign grid points to truths.

    Parameters
    ----------
    grids: (N, 3) rows (gx, gy, stride) from :func:`detectors.yolo.model.make_grids`.
    pred_boxes: (N, 4) decoded predicted boxes, xyxy px.
    obj_logits: (N,) objectness logits. cls_logits: (N, C) class logits.
    gt_boxes: (G, 4) xyxy px. gt_classes: (G,) long in [0, C).
    """
    cfg = cfg or AssignConfig()
    n = grids.shape[0]
    fg = torch.zeros(n, dtype=torch.bool, device=grids.device)
    gt_index = torch.full((n,), -1, dtype=torch.long, device=grids.device)
    ious_out = torch.zeros(n, dtype=torch.float32, device=grids.device)
    if gt_boxes.shape[0] == 0:
        return Assignment(fg, gt_index, ious_out)
    found = _candidates(grids, gt_boxes, cfg.centre_radius)
    if found is None:  # every truth off the grid: nothing to assign
        return Assignment(fg, gt_index, ious_out)
    cand_idx, in_both = found
    ious, cost = _pair_costs(cand_idx, in_both, pred_boxes, obj_logits, cls_logits, gt_boxes,
                             gt_classes, cfg)
    matching = _dynamic_k_matching(ious, cost, cfg.topq)
    _resolve_conflicts(matching, cost)
    _feed_starved_truths(matching, cost)

    pos_m = matching.any(0)  # (M,)
    owner = matching.float().argmax(0)  # (M,)
    pos_idx = cand_idx[pos_m]
    fg[pos_idx] = True
    gt_index[pos_idx] = owner[pos_m]
    ious_out[pos_idx] = ious[owner[pos_m], torch.nonzero(pos_m).squeeze(1)]
    return Assignment(fg, gt_index, ious_out)


def _candidates(
    grids: torch.Tensor, gt_boxes: torch.Tensor, centre_radius: float
) -> tuple[torch.Tensor, torch.Tensor] | None:
    """Grid points inside some truth's box or within ``centre_radius`` strides of its centre:
    their indices (M,) and whether each is in both regions of each truth (G, M); None if there
    are none."""
    stride = grids[:, 2]
    cx = (grids[:, 0] + 0.5) * stride  # (N,)
    cy = (grids[:, 1] + 0.5) * stride
    in_box = (
        (cx[None] > gt_boxes[:, None, 0])
        & (cx[None] < gt_boxes[:, None, 2])
        & (cy[None] > gt_boxes[:, None, 1])
        & (cy[None] < gt_boxes[:, None, 3])
    )  # (G, N)
    gcx = (gt_boxes[:, 0] + gt_boxes[:, 2]) / 2
    gcy = (gt_boxes[:, 1] + gt_boxes[:, 3]) / 2
    r = centre_radius * stride[None]
    in_centre = ((cx[None] - gcx[:, None]).abs() < r) & ((cy[None] - gcy[:, None]).abs() < r)
    cand = (in_box | in_centre).any(0)  # (N,)
    if not bool(cand.any()):
        return None
    cand_idx = torch.nonzero(cand).squeeze(1)
    return cand_idx, (in_box & in_centre)[:, cand_idx]  # (M,), (G, M)


def _pair_costs(
    cand_idx: torch.Tensor,
    in_both: torch.Tensor,
    pred_boxes: torch.Tensor,
    obj_logits: torch.Tensor,
    cls_logits: torch.Tensor,
    gt_boxes: torch.Tensor,
    gt_classes: torch.Tensor,
    cfg: AssignConfig,
) -> tuple[torch.Tensor, torch.Tensor]:
    """IoU of each truth with each candidate's prediction and the pairing cost (both (G, M))."""
    g = gt_boxes.shape[0]
    ious = pairwise_iou(gt_boxes, pred_boxes[cand_idx].float())  # (G, M)
    iou_cost = -torch.log(ious + 1e-8)
    num_classes = cls_logits.shape[1]
    p = cls_logits[cand_idx].float().sigmoid() * obj_logits[cand_idx, None].float().sigmoid()
    p = p.sqrt().clamp(1e-6, 1 - 1e-6)  # (M, C)
    target = F.one_hot(gt_classes.long(), num_classes).float()  # (G, C)
    cls_cost = F.binary_cross_entropy(
        p[None].expand(g, -1, -1), target[:, None].expand(-1, p.shape[0], -1), reduction="none"
    ).sum(-1)  # (G, M)
    cost = cls_cost + cfg.iou_weight * iou_cost + cfg.outside_cost * (~in_both).float()
    return ious, cost


def _dynamic_k_matching(ious: torch.Tensor, cost: torch.Tensor, topq: int) -> torch.Tensor:
    """Each truth's ``k_g`` cheapest candidates, ``k_g = max(1, ⌊Σ top-q IoU⌋)``: (G, M) bool."""
    m = ious.shape[1]
    q = min(topq, m)
    dyn_k = torch.topk(ious, q, dim=1).values.sum(1).int().clamp(min=1, max=m)  # (G,)
    matching = torch.zeros_like(cost, dtype=torch.bool)
    for gi in range(cost.shape[0]):
        idx = torch.topk(cost[gi], int(dyn_k[gi]), largest=False).indices
        matching[gi, idx] = True
    return matching


def _resolve_conflicts(matching: torch.Tensor, cost: torch.Tensor) -> None:
    """A candidate claimed by several truths goes to the cheapest one (in place)."""
    multi = matching.sum(0) > 1
    if bool(multi.any()):
        best = cost[:, multi].argmin(0)
        matching[:, multi] = False
        matching[best, torch.nonzero(multi).squeeze(1)] = True


def _feed_starved_truths(matching: torch.Tensor, cost: torch.Tensor) -> None:
    """Every truth keeps at least one positive: a starved truth gets its cheapest free candidate
    (in place)."""
    for gi in torch.nonzero(matching.sum(1) == 0).squeeze(1).tolist():
        free = ~matching.any(0)
        if not bool(free.any()):
            break
        c = torch.where(free, cost[gi], torch.full_like(cost[gi], float("inf")))
        matching[gi, int(c.argmin())] = True
