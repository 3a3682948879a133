"""Detection metrics: COCO-style average precision (AP50, AP50:95, per class) and recall.

AP at one IoU threshold t, one class (COCO, Lin et al. 2014, as in pycocotools):
detections of that class over all images are sorted by score (descending, stable); each in turn
is matched to the not-yet-matched truth of the same image and class with the highest IoU ≥ t.
A detection whose best match is an *ignored* truth (too occluded to be required) is neither a
true nor a false positive. Precision is made monotone (p_i = max_{j ≥ i} p_j) and sampled at the
101 recall points 0, 0.01, ..., 1 (zero beyond the highest recall reached); AP is their mean.
AP50:95 averages t = 0.50, 0.55, ..., 0.95. Classes without truths are left out of the mean.

numpy throughout; boxes (K, 4) xyxy px.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from detectors.errors import BoxError

IOU_THRESHOLDS = np.round(np.arange(0.5, 0.951, 0.05), 2)
RECALL_POINTS = np.linspace(0.0, 1.0, 101)


@dataclasses.dataclass
class ImageDetections:
    """Detections of one image: boxes (K, 4) xyxy px, scores (K,), classes (K,) int."""

    boxes: np.ndarray
    scores: np.ndarray
    classes: np.ndarray


@dataclasses.dataclass
class ImageTruth:
    """Truths of one image: boxes (G, 4), classes (G,), ignore (G,) bool (not required)."""

    boxes: np.ndarray
    classes: np.ndarray
    ignore: np.ndarray | None = None

    def ignore_mask(self) -> np.ndarray:
        n = len(self.classes)
        return np.zeros(n, bool) if self.ignore is None else np.asarray(self.ignore, bool)


def iou_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of (M, 4) and (K, 4) xyxy boxes: (M, K)."""
    a = np.asarray(a, float).reshape(-1, 4)
    b = np.asarray(b, float).reshape(-1, 4)
    lt = np.maximum(a[:, None, :2], b[None, :, :2])
    rb = np.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = np.clip(rb - lt, 0, None).prod(-1)
    area = lambda x: np.clip(x[:, 2] - x[:, 0], 0, None) * np.clip(x[:, 3] - x[:, 1], 0, None)  # noqa: E731
    union = area(a)[:, None] + area(b)[None, :] - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)


def _check(dets: list[ImageDetections], truths: list[ImageTruth]) -> None:
    if len(dets) != len(truths):
        raise BoxError(f"metrics: {len(dets)} detection lists for {len(truths)} images")


def _ap_from_pr(tp: np.ndarray, n_pos: int) -> float:
    if n_pos == 0:
        return float("nan")
    if tp.size == 0:
        return 0.0
    ctp = np.cumsum(tp)
    cfp = np.cumsum(~tp)
    recall = ctp / n_pos
    precision = ctp / np.maximum(ctp + cfp, 1e-12)
    precision = np.maximum.accumulate(precision[::-1])[::-1]
    idx = np.searchsorted(recall, RECALL_POINTS, side="left")
    sampled = np.where(idx < len(precision), precision[np.minimum(idx, len(precision) - 1)], 0.0)
    return float(sampled.mean())


def _match_image(
    d: ImageDetections, t: ImageTruth, cls: int, thresholds: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """COCO greedy matching of one image and class at every threshold.

    Returns (scores (k,), tp (T, k) bool, skip (T, k) bool: matched an ignored truth) for the
    image's detections of ``cls`` in descending score order (stable)."""
    dk = np.nonzero(np.asarray(d.classes) == cls)[0]
    dk = dk[np.argsort(-np.asarray(d.scores)[dk], kind="stable")]
    scores = np.asarray(d.scores, float)[dk]
    T = len(thresholds)
    tp = np.zeros((T, len(dk)), bool)
    skip = np.zeros((T, len(dk)), bool)
    gk = np.nonzero(np.asarray(t.classes) == cls)[0]
    if len(dk) == 0 or len(gk) == 0:
        return scores, tp, skip
    ign_all = t.ignore_mask()[gk]
    # COCO: required truths first, then ignored ones; once a required match is found the ignored
    # ones are not considered. An ignored truth may be matched many times.
    order = np.argsort(ign_all, kind="stable")
    gk, ign = gk[order], ign_all[order]
    ious = iou_matrix(np.asarray(d.boxes)[dk], np.asarray(t.boxes)[gk])  # (k, g)
    for ti, thr in enumerate(thresholds):
        matched = np.zeros(len(gk), bool)
        for j in np.nonzero(ious.max(axis=1) >= thr)[0]:
            best, best_iou = -1, thr
            for g in range(len(gk)):
                if matched[g] and not ign[g]:
                    continue
                if best >= 0 and not ign[best] and ign[g]:
                    break
                if ious[j, g] < best_iou:
                    continue
                best, best_iou = g, ious[j, g]
            if best >= 0:
                if ign[best]:
                    skip[ti, j] = True
                else:
                    matched[best] = True
                    tp[ti, j] = True
    return scores, tp, skip


def average_precisions(
    dets: list[ImageDetections], truths: list[ImageTruth], cls: int, thresholds: np.ndarray
) -> np.ndarray:
    """AP of class ``cls`` at each IoU threshold (T,) over all images (NaN: no truths).

    Detections are ranked over all images by score (stable: ties in image order)."""
    _check(dets, truths)
    n_pos = sum(int(((np.asarray(t.classes) == cls) & ~t.ignore_mask()).sum()) for t in truths)
    thresholds = np.asarray(thresholds, float)
    parts = [_match_image(d, t, cls, thresholds) for d, t in zip(dets, truths, strict=True)]
    scores = np.concatenate([p[0] for p in parts]) if parts else np.zeros(0)
    tp = np.concatenate([p[1] for p in parts], axis=1) if parts else np.zeros((len(thresholds), 0))
    skip = np.concatenate([p[2] for p in parts], axis=1) if parts else tp
    order = np.argsort(-scores, kind="stable")
    out = np.empty(len(thresholds))
    for ti in range(len(thresholds)):
        keep = ~skip[ti, order]
        out[ti] = _ap_from_pr(tp[ti, order][keep], n_pos)
    return out


def average_precision(
    dets: list[ImageDetections], truths: list[ImageTruth], cls: int, iou_threshold: float
) -> float:
    """AP of class ``cls`` at one IoU threshold over all images (NaN if the class has no truths)."""
    return float(average_precisions(dets, truths, cls, np.array([iou_threshold]))[0])


def evaluate_ap(
    dets: list[ImageDetections], truths: list[ImageTruth], num_classes: int
) -> dict[str, object]:
    """AP50, AP50:95 (mean over classes that have truths) and the per-class values."""
    table = np.array(
        [average_precisions(dets, truths, c, IOU_THRESHOLDS) for c in range(num_classes)]
    )  # (C, T)
    present = ~np.isnan(table[:, 0])
    ap50 = float(table[present, 0].mean()) if present.any() else 0.0
    ap5095 = float(table[present].mean()) if present.any() else 0.0
    return {
        "ap50": ap50,
        "ap50_95": ap5095,
        "per_class_ap50": [None if np.isnan(v) else float(v) for v in table[:, 0]],
        "per_class_ap50_95": [
            float(r.mean()) if p else None for p, r in zip(present, table, strict=True)
        ],
    }


@dataclasses.dataclass
class AgnosticMatch:
    """Class-agnostic greedy matching of one image at an operating score threshold.

    ``gt_matched`` (G,) bool; ``gt_det`` (G,) index of the matched detection (−1 if none);
    ``det_tp`` (K,) bool.
    """

    gt_matched: np.ndarray
    gt_det: np.ndarray
    det_tp: np.ndarray


def match_agnostic(
    d: ImageDetections, t: ImageTruth, iou_threshold: float = 0.5, score_threshold: float = 0.0
) -> AgnosticMatch:
    """Greedy by score, each truth at most once, classes ignored (for recall and class accuracy)."""
    g = len(t.classes)
    keep = np.nonzero(np.asarray(d.scores) >= score_threshold)[0]
    order = keep[np.argsort(-np.asarray(d.scores)[keep], kind="stable")]
    gt_det = np.full(g, -1, dtype=np.int64)
    det_tp = np.zeros(len(d.scores), bool)
    if g and order.size:
        ious = iou_matrix(d.boxes, t.boxes)
        for k in order:
            row = np.where(gt_det < 0, ious[k], -1.0)
            best = int(np.argmax(row))
            if row[best] >= iou_threshold:
                gt_det[best] = k
                det_tp[k] = True
    return AgnosticMatch(gt_det >= 0, gt_det, det_tp)
