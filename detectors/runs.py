"""End-to-end runs behind ``dpi-testbed detector fit-range`` and ``detector eval``."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from detectors.dataset import DetectionDataset, ensure_dataset
from detectors.evaluate import (
    RANGE_BINS_M,
    ap_error_oracles,
    best_f1_threshold,
    detections_for_ap,
    evaluate_detections,
    multi_label_ap,
    run_detector,
    second_looks,
    truth_sets,
    vd_errors,
    with_second_look,
)
from detectors.vd_features import (
    RANGE_MODEL_PATH,
    RangeModel,
    fit_centre_offset,
    fit_range_model,
)
from detectors.wing_head import wing_files
from detectors.wing_loader import load_wing
from detectors.yolo.infer import UavDetector
from detectors.yolo.metrics import evaluate_ap
from detectors.yolo.model import CLASS_NAMES
from detectors.yolo.train import DATA_SEED_VAL, EVAL_SEED
from testbed.io import atomic

WING_KEYS = ("ap50", "ap50_95", "ap50_3_40m", "ap50_95_3_40m", "ap50_agnostic_3_40m",
             "per_class_ap50", "class_accuracy", "per_class_accuracy", "recall_by_range",
             "false_positives_per_frame", "by_visibility")
"""The metrics of ``detector_eval.json`` repeated under ``"wing_head"`` (after the second
stage: its classes, verification and refined boxes)."""


def second_stage_metrics(ds: DetectionDataset, dets: list, head, truths: list, near: list,
                         operating_score: float, progress: bool = True) -> dict:
    """``detector_eval.json``'s ``"wing_head"`` section: :data:`WING_KEYS` (recall, class
    accuracy and false alarms at ``operating_score``) after the whole second stage
    (:func:`detectors.evaluate.with_second_look`), its multi-label AP and error oracles, and
    ``ap50_3_40m_by_step``: AP50 at 3–40 m with its classes only, with verification added, and
    with refinement added (the whole stage). The whole stage's scores carry P(multirotor) and
    P(class), so at ``operating_score`` it keeps fewer true positives than the detector;
    ``on_detector_true_positives`` gives the head's class accuracy on the detector's own true
    positives (boxes and scores unchanged), comparable with the detector's
    ``class_accuracy``."""
    looks = second_looks(ds, dets, head, progress)
    full = with_second_look(dets, looks)
    m, _ = evaluate_detections(ds, full, operating_score)
    out = {k: m[k] for k in WING_KEYS}
    out.update(multi_label_ap(truths, near, with_second_look(dets, looks, multi_label=True)))
    out["ap50_3_40m_oracle"] = ap_error_oracles(truths, near, full)
    steps = {"classes": with_second_look(dets, looks, verify=False, refine=False),
             "classes_verified": with_second_look(dets, looks, refine=False),
             "classes_verified_refined": full}
    out["ap50_3_40m_by_step"] = {k: evaluate_ap(v, near, len(CLASS_NAMES))["ap50"]
                                 for k, v in steps.items()}
    m0, _ = evaluate_detections(ds, steps["classes"], operating_score)
    out["on_detector_true_positives"] = {k: m0[k] for k in (
        "class_accuracy", "per_class_accuracy", "by_visibility")}
    return out


def _spans() -> tuple[float, ...]:
    from testbed.sim.airframe import load_airframe

    return tuple(float(load_airframe(n).span_m) for n in ("m300", "zf_f1200"))


def fit_range_on_split(
    out: str | Path,
    weights: str | Path | None = None,
    frames: int = 600,
    save_to: str | Path | None = None,
    progress: bool = True,
) -> tuple[RangeModel, Path]:
    """Render (or reuse) the validation split (seed 202) under ``out``, detect, fit the range model.

    Samples: required truths matched by a detection (IoU ≥ 0.5, operating score) and not cut by
    the frame edge (visible fraction ≥ 0.95). The box-centre σ (per axis) is the median distance
    from the detected box centre to the true projected body origin over 1.1774. Also reports the
    score threshold of best F1 on this split (in ``source``), and fits the box centre's metric
    offset from the body (:func:`~detectors.vd_features.fit_centre_offset`). Writes
    ``out/range_model.json``
    (and ``save_to`` if given)."""
    out = Path(out)
    ds = ensure_dataset(
        out / f"val_s{DATA_SEED_VAL}_n{frames}", frames, DATA_SEED_VAL, progress=progress
    )
    det = UavDetector.load(weights)
    operating = det.nms.score_threshold
    det.nms = dataclasses.replace(det.nms, score_threshold=0.01)
    dets = run_detector(det, ds, progress=progress)
    best_thr, best_f1 = best_f1_threshold(ds, dets)
    _, matches = evaluate_detections(ds, dets, operating)
    samples, centre_err, offsets = [], [], []
    for m in matches:
        if not m.matched or m.ignore:
            continue
        ann = ds.annotations[m.image][m.truth]
        if ann.visible_fraction < 0.95:
            continue
        K, _, _ = ds.camera(m.image)
        f = float(0.5 * (K[0, 0] + K[1, 1]))
        if m.det_class == m.class_id:
            samples.append((m.class_id, m.det_box, f, ann.range_m))
        c = np.array([(m.det_box[0] + m.det_box[2]) / 2, (m.det_box[1] + m.det_box[3]) / 2])
        centre_err.append(np.linalg.norm(c - ann.centre_px))
        offsets.append((m.class_id, ann.range_m, *((c - np.asarray(ann.centre_px)) / f)))
    # per-axis σ from the median 2-D error: for isotropic normal errors |e| is Rayleigh with
    # median σ·√(2 ln 2) = 1.1774·σ
    centre_px = float(np.median(np.asarray(centre_err)) / 1.1774)
    model = fit_range_model(
        samples,
        _spans(),
        centre_px,
        source=f"validation split seed {DATA_SEED_VAL}, {frames} frames, "
        f"{len(samples)} matched boxes, weights {weights or 'shipped'}; best-F1 score "
        f"threshold {best_thr} (F1 {best_f1:.4f}), operating threshold {operating}",
    )
    model = dataclasses.replace(model, centre_m=fit_centre_offset(np.array(offsets)))
    path = model.save(out / "range_model.json")
    if save_to is not None:
        model.save(save_to)
    return model, path


def _plot_recall(metrics: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    bins = metrics["recall_by_range"]
    centres = [0.5 * (b["range_m"][0] + b["range_m"][1]) for b in bins]
    widths = [b["range_m"][1] - b["range_m"][0] for b in bins]
    rec = [b["recall"] if b["recall"] is not None else 0.0 for b in bins]
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.bar(centres, rec, width=[0.9 * w for w in widths], color="tab:blue", alpha=0.8)
    for c, r, b in zip(centres, rec, bins, strict=True):
        ax.text(c, r + 0.01, f"{r:.3f}\nn={b['n']}", ha="center", va="bottom", fontsize=8)
    ax.set_xlabel("range to target (m)")
    ax.set_ylabel(f"recall (IoU ≥ 0.5, score ≥ {metrics['operating_score']})")
    ax.set_ylim(0, 1.15)
    ax.set_xticks([b["range_m"][0] for b in bins] + [bins[-1]["range_m"][1]])
    ax.set_title(f"held-out recall vs distance (AP50 {metrics['ap50']:.3f})")
    ax.grid(alpha=0.3, axis="y")
    atomic.write_figure(fig, path, dpi=100)


def evaluate_on_heldout(
    out: str | Path,
    weights: str | Path | None = None,
    frames: int = 1000,
    seed: int = EVAL_SEED,
    range_model: str | Path | None = None,
    calibration_seed: int = 7,
    progress: bool = True,
    wing: str | Path | list | None = "auto",
) -> Path:
    """Render ``frames`` held-out frames (``seed``), evaluate, write ``out/detector_eval.json``
    (metrics of :func:`detectors.evaluate.evaluate_detections`, plus ``vd_errors`` without and
    with calibration error) and ``out/recall_vs_range.png``. ``wing``: the second stage
    evaluated too, under ``"wing_head"`` (:func:`detectors.wing_loader.load_wing`: ``"auto"``
    the shipped one, a path or a list of paths; None: not evaluated)."""
    from detectors.yolo.train import DATA_SEED_TRAIN

    out = Path(out)
    if seed in (DATA_SEED_TRAIN, DATA_SEED_VAL):
        from detectors.errors import DatasetError

        raise DatasetError(f"eval: seed {seed} is a training/validation seed; use another")
    ds: DetectionDataset = ensure_dataset(
        out / f"heldout_s{seed}_n{frames}", frames, seed, progress=progress
    )
    det = UavDetector.load(weights)
    dets = detections_for_ap(det, ds, progress)
    metrics, matches = evaluate_detections(ds, dets, max(det.nms.score_threshold, 0.01))
    truths, near = truth_sets(ds)
    metrics.update(multi_label_ap(truths, near,
                                  detections_for_ap(det, ds, progress, multi_label=True)))
    metrics["ap50_3_40m_oracle"] = ap_error_oracles(truths, near, dets)
    head = load_wing(wing)
    if head is not None:
        metrics["wing_head"] = second_stage_metrics(ds, dets, head, truths, near,
                                                    max(det.nms.score_threshold, 0.01), progress)
        files = wing_files(wing)
        metrics["wing_head"]["file"] = files[0] if len(files) == 1 else files
    rm = RangeModel.load(range_model or RANGE_MODEL_PATH)
    metrics["vd_errors_perfect_calibration"] = vd_errors(ds, matches, rm, None)
    metrics["vd_errors_with_calibration_error"] = vd_errors(ds, matches, rm, calibration_seed)
    metrics["heldout_seed"] = seed
    metrics["weights"] = str(weights or "shipped")
    metrics["range_bins_m"] = [list(b) for b in RANGE_BINS_M]
    path = atomic.write_json(out / "detector_eval.json", metrics)
    _plot_recall(metrics, out / "recall_vs_range.png")
    return path
