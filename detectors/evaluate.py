"""Evaluate a detector on a rendered dataset: AP, recall per distance bin, wing-type accuracy.

Definitions (all at IoU ≥ 0.5 unless named otherwise):

- ``ap50``, ``ap50_95``, per class: COCO AP (:mod:`detectors.yolo.metrics`) from all detections
  with score ≥ 0.01, over the required (non-ignored) truths. ``ap50_3_40m``: the same with truths
  outside 3–40 m also ignored (COCO's treatment of truths outside an evaluated area range).
- ``recall_by_range``: per distance bin, the share of required truths matched (class-agnostic,
  greedy by score) by a detection with score ≥ the operating threshold; ``n`` and ``n_ignored``
  (truths of the bin flagged ignore: tiny or mostly hidden) are given with it.
- ``ap50_agnostic`` (and ``_3_40m``): AP with both classes merged (detection alone).
- ``ap50_multilabel`` (and ``ap50_95_``, ``_3_40m``; :func:`multi_label_ap`, written by
  ``detector eval``): class-aware AP when a box may be reported once per class (multi-label
  candidates and per-class NMS as in YOLOv5's ``val.py``, behind the mAP the paper's detector
  reports; here with score ≥ 0.01, NMS IoU 0.5, ≤ 100 per frame and the 101-point COCO AP,
  where ``val.py`` uses 0.001, 0.6, 300 and its own interpolation). It credits a box whose class
  is uncertain for its second-best class at that class's lower score, so it reads higher than
  ``ap50``; the operating detector reports one class per object, and the floors use ``ap50``.
- ``ap50_3_40m_oracle`` (:func:`ap_error_oracles`, written by ``detector eval``): AP50 at
  3–40 m with the class errors, the background false alarms, or both fixed by an oracle.
- ``class_accuracy``: among those matched truths, the share whose detection has the truth's
  class (the wing-type P-ID feature).
- ``by_visibility``: recall and class accuracy of the required truths per bin of their visible
  fraction (:data:`VISIBILITY_BINS`: the share of the airframe's silhouette neither cut by the
  frame nor hidden by an occluder), in the spirit of KITTI's easy / moderate / hard split.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from tqdm import tqdm

from detectors.dataset import DetectionDataset
from detectors.yolo.infer import OPERATING_SCORE, UavDetector
from detectors.yolo.metrics import (
    ImageDetections,
    ImageTruth,
    average_precision,
    evaluate_ap,
    iou_matrix,
    match_agnostic,
)
from detectors.yolo.model import CLASS_NAMES
from detectors.yolo.postprocess import NMSConfig

RANGE_BINS_M: tuple[tuple[float, float], ...] = ((3, 10), (10, 20), (20, 40), (40, 80))
VISIBILITY_BINS: tuple[tuple[float, float], ...] = ((0.0, 0.5), (0.5, 0.75), (0.75, 0.95),
                                                    (0.95, 1.0))
"""Visible-fraction bins of ``by_visibility`` (the last bin includes 1; required truths start at
the dataset's ignore rule, visible fraction ≥ 0.25)."""


@dataclasses.dataclass
class TruthMatch:
    """One truth of the evaluation set and what the detector made of it (operating threshold)."""

    image: int
    truth: int
    class_id: int
    range_m: float
    ignore: bool
    matched: bool
    det_box: np.ndarray | None
    det_class: int | None
    det_score: float | None
    visible_fraction: float = 1.0


def run_detector(
    detector: UavDetector, ds: DetectionDataset, batch: int = 4, progress: bool = True
) -> list[ImageDetections]:
    """Detections (score ≥ the detector's NMS threshold) for every frame of ``ds``."""
    dets: list[ImageDetections] = []
    for k0 in tqdm(range(0, len(ds), batch), desc="detect", disable=not progress, unit="batch"):
        frames = [ds.image(k) for k in range(k0, min(len(ds), k0 + batch))]
        for b, s, c in detector.raw(frames):
            dets.append(ImageDetections(b, s, c))
    return dets


def truth_sets(ds: DetectionDataset) -> tuple[list[ImageTruth], list[ImageTruth]]:
    """The truths of every frame, and the same with truths outside 3–40 m ignored as well."""
    truths = [ds.truth(k) for k in range(len(ds))]
    near = []
    for k, t in enumerate(truths):
        rng_m = np.array([a.range_m for a in ds.annotations[k]], float)
        out = (rng_m < 3.0) | (rng_m > 40.0)
        near.append(ImageTruth(t.boxes, t.classes, t.ignore_mask() | out))
    return truths, near


def multi_label_ap(truths: list[ImageTruth], near: list[ImageTruth],
                   dets: list[ImageDetections]) -> dict:
    """``ap50_multilabel``, ``ap50_95_multilabel`` and their ``_3_40m`` forms: class-aware AP of
    multi-label detections (a box may carry every class, each with its own score; candidates
    and NMS as in YOLOv5's ``val.py``, :class:`detectors.yolo.postprocess.NMSConfig`).
    ``truths``, ``near``: as :func:`truth_sets` gives them."""
    s = evaluate_ap(dets, truths, len(CLASS_NAMES))
    s_near = evaluate_ap(dets, near, len(CLASS_NAMES))
    return {"ap50_multilabel": s["ap50"], "ap50_95_multilabel": s["ap50_95"],
            "ap50_3_40m_multilabel": s_near["ap50"],
            "ap50_95_3_40m_multilabel": s_near["ap50_95"]}


def _fix_class_errors(d: ImageDetections, t: ImageTruth, iou: np.ndarray) -> ImageDetections:
    """TIDE's class-error fix on one frame: matching at IoU ≥ 0.5 greedily by score, a
    detection with no free truth of its own class but a free truth of another class takes that
    class (and uses the truth up); one whose other-class truths are all used is dropped (it would
    be a duplicate). Everything else is left as it is."""
    cls = np.asarray(d.classes, np.int64).copy()
    keep = np.ones(len(cls), bool)
    tcls = np.asarray(t.classes, np.int64)
    used = np.zeros(len(tcls), bool)
    for j in np.argsort(-np.asarray(d.scores), kind="stable"):
        hit = iou[j] >= 0.5
        own = np.flatnonzero(hit & (tcls == cls[j]) & ~used)
        if own.size:
            used[own[np.argmax(iou[j, own])]] = True
            continue
        other = np.flatnonzero(hit & (tcls != cls[j]))
        if not other.size:
            continue  # a background or duplicate false positive, not a class error
        free = other[~used[other]]
        if free.size:
            g = free[np.argmax(iou[j, free])]
            cls[j], used[g] = tcls[g], True
        else:
            keep[j] = False
    return ImageDetections(np.asarray(d.boxes)[keep], np.asarray(d.scores)[keep], cls[keep])


def ap_error_oracles(truths: list[ImageTruth], near: list[ImageTruth],
                     dets: list[ImageDetections]) -> dict:
    """AP50 at 3–40 m with one kind of error fixed by an oracle (after TIDE, Bolya et al.
    2020), to show what each kind costs:

    - ``classes``: class errors fixed (:func:`_fix_class_errors`: a false positive on a truth of
      another class takes that class, or is dropped if that truth is already found). What a
      perfect re-classification of the same boxes would give, up to the scores, which stay.
    - ``background``: every detection with IoU < 0.1 against every truth is removed (false
      alarms on sky, ground and the distractor bodies).
    - ``both``: the two together. What is left is missed and badly placed targets.

    ``truths``: every truth per frame (any class, range or visibility: the matching uses them
    all); ``near``: those evaluated (:func:`truth_sets`).
    """
    fixed: dict[str, list[ImageDetections]] = {"classes": [], "background": [], "both": []}
    for d, t in zip(dets, truths, strict=True):
        n, m = len(d.scores), len(t.classes)
        iou = iou_matrix(d.boxes, t.boxes) if n and m else np.zeros((n, m))
        fg = iou.max(axis=1) >= 0.1 if m else np.zeros(n, bool)
        b, sc, cls = np.asarray(d.boxes), np.asarray(d.scores), np.asarray(d.classes, np.int64)
        fixed["classes"].append(_fix_class_errors(d, t, iou))
        fixed["background"].append(ImageDetections(b[fg], sc[fg], cls[fg]))
        fixed["both"].append(_fix_class_errors(ImageDetections(b[fg], sc[fg], cls[fg]), t,
                                               iou[fg]))
    out = {}
    for key, dd in fixed.items():
        ap = [average_precision(dd, near, c, 0.5) for c in range(len(CLASS_NAMES))]
        ap = [a for a in ap if not np.isnan(a)]
        out[key] = float(np.mean(ap)) if ap else 0.0
    return out


def evaluate_detections(
    ds: DetectionDataset,
    dets: list[ImageDetections],
    operating_score: float = OPERATING_SCORE,
) -> tuple[dict, list[TruthMatch]]:
    """Metrics dict (see module docstring) and the per-truth matches."""
    truths, near = truth_sets(ds)
    summary = evaluate_ap(dets, truths, len(CLASS_NAMES))
    summary_near = evaluate_ap(dets, near, len(CLASS_NAMES))
    summary_agn, summary_agn_near = _agnostic_ap(dets, truths, near)
    matches = _truth_matches(ds, dets, truths, operating_score)
    bins = _recall_by_range(matches)
    tp = [m for m in matches if m.matched and not m.ignore]
    acc = _class_accuracy(tp)
    per_class_acc = _per_class_accuracy(tp)
    n_fp = _false_positives(dets, truths, operating_score)
    metrics = {
        "frames": len(ds),
        "truths_required": sum(not m.ignore for m in matches),
        "truths_ignored": sum(m.ignore for m in matches),
        "ap50": summary["ap50"],
        "ap50_95": summary["ap50_95"],
        "per_class_ap50": dict(zip(CLASS_NAMES, summary["per_class_ap50"], strict=True)),
        "per_class_ap50_95": dict(zip(CLASS_NAMES, summary["per_class_ap50_95"], strict=True)),
        "ap50_agnostic": summary_agn["ap50"],
        "ap50_95_agnostic": summary_agn["ap50_95"],
        "ap50_agnostic_3_40m": summary_agn_near["ap50"],
        "ap50_3_40m": summary_near["ap50"],
        "ap50_95_3_40m": summary_near["ap50_95"],
        "operating_score": operating_score,
        "recall_by_range": bins,
        "class_accuracy": acc,
        "per_class_accuracy": per_class_acc,
        "by_visibility": _by_visibility(matches),
        "false_positives_per_frame": n_fp / max(1, len(ds)),
    }
    return metrics, matches


def _agnostic_ap(
    dets: list[ImageDetections], truths: list[ImageTruth], near: list[ImageTruth]
) -> tuple[dict, dict]:
    """Class-agnostic AP summaries over ``truths`` and ``near``: detection alone, the wing type
    not required to be right."""
    one = [ImageDetections(d.boxes, d.scores, np.zeros(len(d.scores), np.int64)) for d in dets]
    summary_agn = evaluate_ap(
        one, [ImageTruth(t.boxes, np.zeros(len(t.classes), np.int64), t.ignore) for t in truths], 1
    )
    summary_agn_near = evaluate_ap(
        one, [ImageTruth(t.boxes, np.zeros(len(t.classes), np.int64), t.ignore) for t in near], 1
    )
    return summary_agn, summary_agn_near


def _truth_matches(
    ds: DetectionDataset,
    dets: list[ImageDetections],
    truths: list[ImageTruth],
    operating_score: float,
) -> list[TruthMatch]:
    """Every annotated truth with the detection matched to it (class-agnostic, IoU ≥ 0.5, score
    ≥ ``operating_score``), if any."""
    matches: list[TruthMatch] = []
    for k, (d, t) in enumerate(zip(dets, truths, strict=True)):
        m = match_agnostic(d, t, 0.5, operating_score)
        for g, ann in enumerate(ds.annotations[k]):
            j = int(m.gt_det[g])
            matches.append(
                TruthMatch(
                    k,
                    g,
                    ann.class_id,
                    ann.range_m,
                    ann.ignore,
                    bool(m.gt_matched[g]),
                    d.boxes[j].copy() if j >= 0 else None,
                    int(d.classes[j]) if j >= 0 else None,
                    float(d.scores[j]) if j >= 0 else None,
                    float(ann.visible_fraction),
                )
            )
    return matches


def _recall_by_range(matches: list[TruthMatch]) -> list[dict]:
    """Per :data:`RANGE_BINS_M` bin (the last one closed): required truths ``n``, ignored
    ``n_ignored`` and the recall of the required ones."""
    bins = []
    for lo, hi in RANGE_BINS_M:
        sel = [
            m
            for m in matches
            if lo <= m.range_m < hi or (hi == RANGE_BINS_M[-1][1] and m.range_m == hi)
        ]
        req = [m for m in sel if not m.ignore]
        bins.append(
            {
                "range_m": [lo, hi],
                "n": len(req),
                "n_ignored": len(sel) - len(req),
                "recall": (sum(m.matched for m in req) / len(req)) if req else None,
            }
        )
    return bins


def _per_class_accuracy(tp: list[TruthMatch]) -> dict[str, float | None]:
    """Per class of the truth: the share of its true positives detected with that class."""
    per_class_acc = {}
    for c, name in enumerate(CLASS_NAMES):
        tc = [m for m in tp if m.class_id == c]
        per_class_acc[name] = (sum(m.det_class == c for m in tc) / len(tc)) if tc else None
    return per_class_acc


def _false_positives(
    dets: list[ImageDetections], truths: list[ImageTruth], operating_score: float
) -> int:
    """Detections at or above ``operating_score`` that match no truth, ignored ones included."""
    n_fp = 0
    for d, t in zip(dets, truths, strict=True):
        m = match_agnostic(d, ImageTruth(t.boxes, t.classes), 0.5, operating_score)
        n_fp += int(((np.asarray(d.scores) >= operating_score) & ~m.det_tp).sum())
    return n_fp


def _class_accuracy(tp: list[TruthMatch]) -> float | None:
    return (sum(m.det_class == m.class_id for m in tp) / len(tp)) if tp else None


def _by_visibility(matches: list[TruthMatch]) -> list[dict]:
    """Per :data:`VISIBILITY_BINS` bin: required truths ``n``, ``recall`` (operating threshold),
    true positives ``n_tp`` and their ``class_accuracy``."""
    out = []
    for lo, hi in VISIBILITY_BINS:
        req = [m for m in matches if not m.ignore and lo <= m.visible_fraction
               and (m.visible_fraction < hi or hi == VISIBILITY_BINS[-1][1])]
        tp = [m for m in req if m.matched]
        out.append({"visible_fraction": [lo, hi], "n": len(req),
                    "recall": len(tp) / len(req) if req else None, "n_tp": len(tp),
                    "class_accuracy": _class_accuracy(tp)})
    return out


def second_looks(ds: DetectionDataset, dets: list[ImageDetections], wing,
                 progress: bool = True) -> list:
    """Per frame, the second stage's outputs (:class:`detectors.wing_head.SecondLook`, K rows)
    for every box of ``dets`` (a :class:`detectors.wing_head.SecondStage` ``wing``, from the
    frame and the camera of ``ds``; :meth:`~detectors.wing_head.SecondStage.look_at_boxes`)."""
    from detectors.wing_head import SecondLook

    out = []
    for k, d in enumerate(tqdm(dets, desc="second stage", disable=not progress, unit="frame")):
        if len(d.scores):
            K, R, _ = ds.camera(k)
            out.append(wing.look_at_boxes(ds.image(k), d.boxes, d.classes, K, R))
            continue
        hw = (int(ds.images[k]["height"]), int(ds.images[k]["width"]))
        out.append(SecondLook(np.zeros((0, len(CLASS_NAMES))), np.zeros(0),
                              np.zeros((0, 4)) if wing.refines else None, hw, wing.verifies))
    return out


def with_second_look(dets: list[ImageDetections], looks: list, verify: bool = True,
                     refine: bool = True, multi_label: bool = False,
                     score_threshold: float = 0.01,
                     iou_threshold: float = 0.5) -> list[ImageDetections]:
    """``dets`` after the second stage (``looks`` of :func:`second_looks`), frame by frame
    (:func:`detectors.wing_head.apply_second_look`, whose flags these are)."""
    from detectors.wing_head import apply_second_look

    return [ImageDetections(*apply_second_look(d.boxes, d.scores, look, verify, refine,
                                               multi_label, score_threshold, iou_threshold))
            for d, look in zip(dets, looks, strict=True)]


def second_stage(ds: DetectionDataset, dets: list[ImageDetections], wing,
                 progress: bool = True) -> list[ImageDetections]:
    """``dets`` with the whole second stage ``wing`` applied (:func:`with_second_look`:
    classes, verification, refined boxes)."""
    return with_second_look(dets, second_looks(ds, dets, wing, progress))


def detections_for_ap(detector: UavDetector, ds: DetectionDataset,
                      progress: bool = True, multi_label: bool = False,
                      batch: int = 4) -> list[ImageDetections]:
    """``detector``'s detections on ``ds`` down to the AP threshold (score ≥ 0.01; its own
    NMS settings are restored afterwards). ``multi_label``: YOLOv5's protocol (per-class NMS,
    every class above the threshold; :class:`NMSConfig`). ``batch``: frames per forward pass
    (frames of one batch must share a size)."""
    own = detector.nms
    detector.nms = dataclasses.replace(
        own, score_threshold=0.01,
        **({"multi_label": True, "class_agnostic": False} if multi_label else {}))
    try:
        return run_detector(detector, ds, batch=batch, progress=progress)
    finally:
        detector.nms = own


def evaluate(
    detector: UavDetector, ds: DetectionDataset, progress: bool = True, wing=None
) -> tuple[dict, list[TruthMatch]]:
    """Run ``detector`` with the AP threshold (score ≥ 0.01) and evaluate (see module docstring);
    with ``wing`` (a :class:`detectors.wing_head.SecondStage`: one head or an ensemble) it is
    applied (:func:`second_stage`: classes, verification, refined boxes)."""
    dets = detections_for_ap(detector, ds, progress)
    if wing is not None:
        dets = second_stage(ds, dets, wing, progress)
    return evaluate_detections(ds, dets, max(detector.nms.score_threshold, 0.01))


__all__ = [
    "RANGE_BINS_M",
    "VISIBILITY_BINS",
    "NMSConfig",
    "TruthMatch",
    "ap_error_oracles",
    "detections_for_ap",
    "evaluate",
    "evaluate_detections",
    "multi_label_ap",
    "run_detector",
    "second_looks",
    "second_stage",
    "truth_sets",
    "with_second_look",
]


def _vd_rows(
    ds: DetectionDataset,
    items: list[tuple[int, int, np.ndarray, float, int]],
    range_model,
    calibration_seed: int | None,
    sigma,
) -> np.ndarray:
    """Rows (range m, relative range error, bearing error deg, clean, ln(r̂/r)/σ_ln) of ``items``
    = (image, truth, box xyxy, score, class), in image order."""
    from detectors.vd_features import CalibrationError, vd_features
    from detectors.yolo.infer import Detection

    rows = []
    frames: dict[int, np.ndarray] = {}
    for k, g, box, score, cls in items:
        K, R_wc, cam = ds.camera(k)
        ann = ds.annotations[k][g]
        cal = (
            CalibrationError.draw(np.random.default_rng([calibration_seed, k]), sigma)
            if calibration_seed is not None
            else None
        )
        if k not in frames:
            frames = {k: ds.image(k)}
        det = Detection(tuple(float(v) for v in box), float(score), int(cls))
        f = vd_features(det, frames[k], K, R_wc, range_model, cal, sigma)
        rel = ann.position - cam
        true_dir = rel / np.linalg.norm(rel)
        ce = np.cos(f.elevation)
        meas = np.array([ce * np.cos(f.azimuth), ce * np.sin(f.azimuth), np.sin(f.elevation)])
        ang = float(np.degrees(np.arccos(np.clip(meas @ true_dir, -1.0, 1.0))))
        clean = ann.visible_fraction >= 0.95 and not f.truncated
        z = np.log(f.range_m / ann.range_m) / (f.sigma_range / f.range_m)
        rows.append((ann.range_m, (f.range_m - ann.range_m) / ann.range_m, ang, clean, z))
    return np.array(rows, float).reshape(-1, 5)


def _vd_summary(arr: np.ndarray, sel: np.ndarray) -> dict:
    if not sel.any():
        return {
            "n": 0,
            "range_rel_error_median": None,
            "range_rel_bias_median": None,
            "bearing_error_deg_median": None,
        }
    z = np.abs(arr[sel, 4])
    return {
        "n": int(sel.sum()),
        "range_rel_error_median": float(np.median(np.abs(arr[sel, 1]))),
        "range_rel_error_p90": float(np.percentile(np.abs(arr[sel, 1]), 90)),
        "range_rel_bias_median": float(np.median(arr[sel, 1])),
        "bearing_error_deg_median": float(np.median(arr[sel, 2])),
        "bearing_error_deg_p90": float(np.percentile(arr[sel, 2], 90)),
        "range_within_1sigma": float(np.mean(z <= 1.0)),
        "range_within_2sigma": float(np.mean(z <= 2.0)),
    }


def _vd_table(arr: np.ndarray) -> dict:
    clean = arr[:, 3] > 0
    r = arr[:, 0]
    return {
        "by_range": [
            {
                "range_m": [lo, hi],
                **_vd_summary(arr, clean & ((r >= lo) & (r < hi) if hi < 80 else (r >= lo))),
            }
            for lo, hi in RANGE_BINS_M
        ],
        "range_3_20m": _vd_summary(arr, clean & (r >= 3) & (r < 20)),
        "all": _vd_summary(arr, clean),
        "range_3_20m_including_cut_or_occluded": _vd_summary(arr, (r >= 3) & (r < 20)),
        "all_including_cut_or_occluded": _vd_summary(arr, np.ones(len(r), bool)),
    }


def vd_errors(
    ds: DetectionDataset,
    matches: list[TruthMatch],
    range_model,
    calibration_seed: int | None = None,
    sigma=None,
) -> dict:
    """Errors of the VD features of matched detections against the truth of ``ds``.

    Bearing error: the angle between the measured bearing and the true direction to the body
    origin. Range error: (r̂ − r)/r. With ``calibration_seed`` a calibration error is drawn per
    frame (one trial per frame) from ``numpy.random.default_rng([calibration_seed, frame])``.
    Returns per distance bin the median |relative range error|, median bearing error (deg),
    median signed relative range error (bias), the share of |ln(r̂/r)| within 1σ and 2σ of the
    reported σ_r/r̂ (``range_within_1sigma``/``_2sigma``; 0.683/0.954 if calibrated) and counts,
    plus the same over 3–20 m and over all: over *clean* targets (visible fraction ≥ 0.95, box
    not touching the frame edge: the range estimator's domain; a truncated box is flagged by
    :func:`vd_features`), and over all matched targets (``*_including_cut_or_occluded``).

    The top-level tables are those of ``range_model`` as given (``estimator``: ``"learned"``
    when it carries the range head, else ``"box_size"``). ``estimators`` repeats them per
    estimator (the learned head if present, and always the box-size model), each with
    ``detector_boxes`` (the matched detections, the detector's class) and ``truth_boxes``
    (every required truth's own box and class: the range estimator alone).
    """
    det_items = [
        (m.image, m.truth, m.det_box, m.det_score, m.det_class)
        for m in matches
        if m.matched and not m.ignore and m.det_class is not None
    ]
    truth_items = [
        (k, g, a.box, 1.0, a.class_id)
        for k in range(len(ds))
        for g, a in enumerate(ds.annotations[k])
        if not a.ignore and a.box[2] - a.box[0] >= 1 and a.box[3] - a.box[1] >= 1
    ]
    main = _vd_table(_vd_rows(ds, det_items, range_model, calibration_seed, sigma))
    models = {range_model.estimator: range_model}
    if range_model.estimator != "box_size":
        models["box_size"] = range_model.box_only()
    estimators = {}
    for name, model in models.items():
        estimators[name] = {
            "detector_boxes": main
            if model is range_model
            else _vd_table(_vd_rows(ds, det_items, model, calibration_seed, sigma)),
            "truth_boxes": _vd_table(_vd_rows(ds, truth_items, model, calibration_seed, sigma)),
        }
    return {
        "calibration_seed": calibration_seed,
        "estimator": range_model.estimator,
        **main,
        "estimators": estimators,
    }


def best_f1_threshold(
    ds: DetectionDataset, dets: list[ImageDetections], grid: np.ndarray | None = None
) -> tuple[float, float]:
    """(score threshold, F1) maximising class-agnostic F1 at IoU ≥ 0.5 over required truths
    (detections matched to ignored truths count as neither TP nor FP). ``grid`` of thresholds
    defaults to 0.05, 0.10, ..., 0.90."""
    grid = np.round(np.arange(0.05, 0.91, 0.05), 2) if grid is None else grid
    truths = [ds.truth(k) for k in range(len(ds))]
    best = (float(grid[0]), -1.0)
    for thr in grid:
        tp = fp = fn = 0
        for d, t in zip(dets, truths, strict=True):
            m = match_agnostic(d, t, 0.5, float(thr))
            ign = t.ignore_mask()
            tp += int((m.gt_matched & ~ign).sum())
            fn += int((~m.gt_matched & ~ign).sum())
            on_ignored = np.zeros(len(d.scores), bool)
            on_ignored[m.gt_det[(m.gt_det >= 0) & ign]] = True
            fp += int(((np.asarray(d.scores) >= thr) & ~m.det_tp & ~on_ignored).sum())
        f1 = 2 * tp / max(1, 2 * tp + fp + fn)
        if f1 > best[1]:
            best = (float(thr), float(f1))
    return best
