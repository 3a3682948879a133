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


def average_precision(
    dets: list[ImageDetections], truths: list[ImageTruth], cls: int, iou_threshold: float
) -> float:
    """AP of class ``cls`` at one IoU threshold over all images (NaN if the class has no truths)."""
    _check(dets, truths)
    records = []  # (score, image, det index)
    n_pos = 0
    for i, (d, t) in enumerate(zip(dets, truths, strict=True)):
        n_pos += int(((np.asarray(t.classes) == cls) & ~t.ignore_mask()).sum())
        for k in np.nonzero(np.asarray(d.classes) == cls)[0]:
            records.append((float(d.scores[k]), i, int(k)))
    records.sort(key=lambda r: -r[0])  # stable: ties keep image order
    matched = [np.zeros(len(t.classes), bool) for t in truths]
    ious = {}
    tp_list = []
    for _, i, k in records:
        t = truths[i]
        gt_sel = np.nonzero(np.asarray(t.classes) == cls)[0]
        if gt_sel.size == 0:
            tp_list.append(False)
            continue
        if i not in ious:
            ious[i] = iou_matrix(dets[i].boxes, t.boxes)
        row = ious[i][k]
        ign = t.ignore_mask()
        # COCO: required truths first, then ignored ones; stop at the ignored ones once a
        # required match is found. An ignored truth may be matched many times.
        order = gt_sel[np.argsort(ign[gt_sel], kind="stable")]
        best, best_iou = -1, iou_threshold
        for g in order:
            if matched[i][g] and not ign[g]:
                continue
            if best >= 0 and not ign[best] and ign[g]:
                break
            if row[g] < best_iou:
                continue
            best, best_iou = int(g), row[g]
        if best < 0:
            tp_list.append(False)
        elif ign[best]:
            continue  # matched an ignored truth: neither TP nor FP
        else:
            matched[i][best] = True
            tp_list.append(True)
    return _ap_from_pr(np.asarray(tp_list, bool), n_pos)


def evaluate_ap(
    dets: list[ImageDetections], truths: list[ImageTruth], num_classes: int
) -> dict[str, object]:
    """AP50, AP50:95 (mean over classes that have truths) and the per-class values."""
    table = np.array(
        [
            [average_precision(dets, truths, c, float(t)) for t in IOU_THRESHOLDS]
            for c in range(num_classes)
        ]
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
