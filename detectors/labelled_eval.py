"""Class-agnostic evaluation of the detector on a labelled image folder (``detector eval
--images DIR --labels PATH``), per sequence and pooled, with a sequence-bootstrap CI.

Metrics of a group of frames (:func:`group_metrics`), every box of either class a "target":

- ``ap50``, ``ap30`` (one per ``--iou``): COCO AP at that IoU over the detections with score
  ≥ 0.01, with the project's matching and 101-point AP (:mod:`detectors.yolo.metrics`;
  ignored truths neither true nor false positives). The same as ``ap50_agnostic`` of the
  held-out evaluation (:func:`detectors.evaluate.evaluate_detections`) on the same frames.
- ``recall50_at_operating`` (one per IoU): the share of required truths matched (greedy by
  score, :func:`detectors.yolo.metrics.match_agnostic`) by a detection with score ≥ the
  operating score: the detector's own NMS threshold (:data:`detectors.yolo.infer.OPERATING_SCORE`,
  0.3, for the shipped weights), also after the second stage.
- ``centre_hit_recall_small``: among required truths whose longer side is under ``small_px``
  (32 px in the evaluated frame), the share with the centre of a detection at the operating
  score inside the box (edges included). Loose labels of tiny targets make IoU ≥ 0.5
  unreachable; a detection centred on the target still finds it. ``n_small`` counts them.
- ``false_alarms_per_frame``: detections at the operating score that lie on no target: IoU
  below the smallest ``--iou`` with every truth (ignored ones included) and centre inside none.
  A second box on a found target is no false alarm here (it is a false positive in AP).

Sequences are the independent units (neighbouring frames of a video are near-duplicates): the
90 % CI of a pooled metric is the 5th–95th percentile over ``replicates`` bootstrap sets, each
as many sequences drawn with replacement from the sequences, pooled (seeded:
``numpy.random.default_rng(seed)``). With few sequences the CI is coarse (four sequences give
35 distinct draws).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from detectors.errors import ModelConfigError
from detectors.labelled_set import LabelledSet
from detectors.yolo.metrics import (
    ImageDetections,
    ImageTruth,
    _ap_from_pr,
    _match_image,
    iou_matrix,
    match_agnostic,
)
from testbed.io import atomic

DEFAULT_IOUS = (0.5, 0.3)
SMALL_PX = 32.0
CI_LEVEL = 0.9
RESULT_FILE = "detector_eval_real.json"
PR_FIGURE = "precision_recall_real.png"
FRAMES_FIGURE = "frames_real.png"
SIDE_BY_SIDE_FIGURE = "real_vs_renders.png"
SIDE_BY_SIDE_ROWS = 4
GRID_FRAMES = 6


def iou_tag(iou: float) -> str:
    """``0.5`` → ``"50"``: the suffix of ``ap50`` and ``recall50_at_operating``."""
    return f"{round(100 * iou):02d}"


@dataclasses.dataclass
class FrameStats:
    """What one frame contributes to every metric: its detections ranked by score with their
    COCO match at each IoU (``scores`` (k,), ``tp`` and ``skip`` (T, k), as
    :func:`detectors.yolo.metrics.average_precisions` ranks them), and counts at the operating
    score: required truths ``n_pos``, matched per IoU ``matched`` (T,), small truths ``n_small``
    and those centre-hit ``small_hits``, ``false_alarms``."""

    scores: np.ndarray
    tp: np.ndarray
    skip: np.ndarray
    n_pos: int
    matched: np.ndarray
    n_small: int
    small_hits: int
    false_alarms: int


def _centres_inside(boxes: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """(G, K) bool: centre k lies inside box g (edges included)."""
    b, c = boxes[:, None, :], centres[None, :, :]
    return ((c[..., 0] >= b[..., 0]) & (c[..., 0] <= b[..., 2])
            & (c[..., 1] >= b[..., 1]) & (c[..., 1] <= b[..., 3]))


def frame_stats(d: ImageDetections, t: ImageTruth, ious: tuple[float, ...],
                operating_score: float, small_px: float = SMALL_PX) -> FrameStats:
    """:class:`FrameStats` of one frame (class-agnostic: every class id is taken as 0)."""
    one_d = ImageDetections(np.asarray(d.boxes, float).reshape(-1, 4), np.asarray(d.scores, float),
                            np.zeros(len(d.scores), np.int64))
    one_t = ImageTruth(np.asarray(t.boxes, float).reshape(-1, 4),
                       np.zeros(len(t.classes), np.int64), t.ignore_mask())
    scores, tp, skip = _match_image(one_d, one_t, 0, np.asarray(ious, float))
    req = ~one_t.ignore_mask()
    matched = np.array([int((match_agnostic(one_d, one_t, iou, operating_score).gt_matched
                             & req).sum()) for iou in ious])
    live = one_d.scores >= operating_score
    centres = 0.5 * (one_d.boxes[live, :2] + one_d.boxes[live, 2:])
    inside = _centres_inside(one_t.boxes, centres)  # (G, K live)
    side = np.max(one_t.boxes[:, 2:] - one_t.boxes[:, :2], axis=1) if len(req) else np.zeros(0)
    small = req & (side < small_px)
    iou = iou_matrix(one_t.boxes, one_d.boxes[live])  # (G, K live)
    on_target = (iou >= min(ious)).any(axis=0) | inside.any(axis=0)
    return FrameStats(scores, tp, skip, int(req.sum()), matched, int(small.sum()),
                      int(inside[small].any(axis=1).sum()), int((~on_target).sum()))


def _ranked(stats: list[FrameStats], idx: np.ndarray, ti: int) -> tuple[np.ndarray, np.ndarray]:
    """(scores, tp) of the frames ``idx`` at IoU index ``ti``, ranked over them by score
    (stable: ties in frame order), detections on ignored truths left out."""
    if not len(idx):
        return np.zeros(0), np.zeros(0, bool)
    scores = np.concatenate([stats[i].scores for i in idx])
    tp = np.concatenate([stats[i].tp[ti] for i in idx])
    skip = np.concatenate([stats[i].skip[ti] for i in idx])
    order = np.argsort(-scores, kind="stable")
    keep = ~skip[order]
    return scores[order][keep], tp[order][keep]


def _ratio(num: int, den: int) -> float | None:
    return num / den if den else None


def group_metrics(stats: list[FrameStats], idx: np.ndarray, ious: tuple[float, ...]) -> dict:
    """The metrics (module docstring) of the frames ``idx`` (repeats allowed: a bootstrap
    draw) pooled; None where undefined (no truths, no small truths)."""
    idx = np.asarray(idx, np.int64)
    n_pos = sum(stats[i].n_pos for i in idx)
    out: dict = {"frames": len(idx), "truths": n_pos}
    for ti, iou in enumerate(ious):
        _, tp = _ranked(stats, idx, ti)
        ap = _ap_from_pr(tp, n_pos)
        out[f"ap{iou_tag(iou)}"] = None if np.isnan(ap) else ap
    for ti, iou in enumerate(ious):
        out[f"recall{iou_tag(iou)}_at_operating"] = _ratio(
            sum(int(stats[i].matched[ti]) for i in idx), n_pos)
    n_small = sum(stats[i].n_small for i in idx)
    out["n_small"] = n_small
    out["centre_hit_recall_small"] = _ratio(sum(stats[i].small_hits for i in idx), n_small)
    out["false_alarms_per_frame"] = _ratio(sum(stats[i].false_alarms for i in idx), len(idx))
    return out


def _rate_keys(metrics: dict) -> list[str]:
    """The metrics that get a CI (rates, not counts)."""
    return [k for k in metrics if k not in ("frames", "truths", "n_small")]


def bootstrap_ci(stats: list[FrameStats], units: list[np.ndarray], ious: tuple[float, ...],
                 replicates: int, seed: int, level: float = CI_LEVEL) -> dict:
    """Per rate metric, the ``level`` percentile interval [lo, hi] of :func:`group_metrics`
    over ``replicates`` draws of ``len(units)`` units with replacement (``units``: the frame
    indices of each sequence); None where no draw defines the metric."""
    if replicates < 1:
        raise ModelConfigError(f"bootstrap: replicates must be >= 1, got {replicates}")
    rng = np.random.default_rng(seed)
    draws = rng.integers(0, len(units), size=(replicates, len(units)))
    keys = _rate_keys(group_metrics(stats, np.concatenate(units), ious))
    values: dict[str, list[float]] = {k: [] for k in keys}
    for row in draws:
        m = group_metrics(stats, np.concatenate([units[u] for u in row]), ious)
        for k in keys:
            if m[k] is not None:
                values[k].append(m[k])
    q = [50 * (1 - level), 50 * (1 + level)]
    return {k: [float(v) for v in np.percentile(values[k], q)] if values[k] else None
            for k in keys}


def unit_indices(names: list[str]) -> tuple[list[str], list[np.ndarray]]:
    """Sequence names in order of first appearance and the frame indices of each."""
    order = list(dict.fromkeys(names))
    arr = np.asarray(names, object)
    return order, [np.flatnonzero(arr == n) for n in order]


def stage_report(stats: list[FrameStats], names: list[str], ious: tuple[float, ...],
                 replicates: int, seed: int) -> dict:
    """``{"pooled": metrics + "ci90", "per_sequence": {name: metrics}}`` of one stage."""
    order, units = unit_indices(names)
    pooled = group_metrics(stats, np.arange(len(stats)), ious)
    pooled[f"ci{round(100 * CI_LEVEL)}"] = bootstrap_ci(stats, units, ious, replicates, seed)
    return {"pooled": pooled,
            "per_sequence": {n: group_metrics(stats, u, ious) for n, u in zip(order, units,
                                                                              strict=True)}}


def pr_curve(stats: list[FrameStats], ti: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(recall, precision, score) after each ranked detection of all frames at IoU index
    ``ti`` (precision not made monotone)."""
    scores, tp = _ranked(stats, np.arange(len(stats)), ti)
    n_pos = max(1, sum(s.n_pos for s in stats))
    ctp = np.cumsum(tp)
    return ctp / n_pos, ctp / np.arange(1, len(tp) + 1), scores


def _check_ious(ious: tuple[float, ...]) -> tuple[float, ...]:
    ious = tuple(float(v) for v in ious)
    if not ious or not all(0.0 < v <= 1.0 for v in ious) or len(set(map(iou_tag, ious))) < len(
            ious):
        raise ModelConfigError(f"--iou: IoU thresholds in (0, 1], distinct in hundredths; got "
                               f"{list(ious)}")
    return ious


def evaluate_labelled_set(
    out: str | Path,
    ds: LabelledSet,
    weights: str | Path | None = None,
    wing: str | Path | list | None = "auto",
    ious: tuple[float, ...] = DEFAULT_IOUS,
    sequences: list[str] | None = None,
    replicates: int = 2000,
    seed: int = 0,
    progress: bool = True,
) -> Path:
    """Evaluate the detector (``weights``; default the shipped ones) on ``ds`` and write
    ``out/detector_eval_real.json`` (the detector under ``"detector"``; with ``wing``, the
    second stage after it under ``"wing_head"``: :func:`detectors.wing_loader.load_wing`,
    ``"auto"`` the shipped one, None none), ``out/precision_recall_real.png`` and
    ``out/frames_real.png`` and ``out/real_vs_renders.png`` (held-out renders of the
    evaluation seed beside real frames). ``sequences``: a sequence name per frame (default:
    every frame its own unit); ``replicates``, ``seed``: the bootstrap's."""
    from detectors.evaluate import detections_for_ap, second_stage
    from detectors.labelled_plots import plot_frames, plot_pr, plot_real_vs_renders
    from detectors.wing_head import wing_files
    from detectors.wing_loader import load_wing
    from detectors.yolo.infer import UavDetector
    from detectors.yolo.train import EVAL_SEED
    from testbed.sensing.camera import H20_WIDE_DIAGONAL_FOV_DEG as DEFAULT_FOV_DEG

    out, ious = Path(out), _check_ious(ious)
    names = list(ds.stems) if sequences is None else list(sequences)
    if len(names) != len(ds):
        raise ModelConfigError(f"sequences: {len(names)} names for {len(ds)} frames")
    det = UavDetector.load(weights)
    operating = max(det.nms.score_threshold, 0.01)
    head = load_wing(wing)
    dets = {"detector": detections_for_ap(det, ds, progress, batch=1 if ds.sizes_differ() else 4)}
    if head is not None:
        dets["wing_head"] = second_stage(ds, dets["detector"], head, progress)
    truths = [ds.truth(k) for k in range(len(ds))]
    stats = {stage: [frame_stats(d, t, ious, operating) for d, t in zip(v, truths, strict=True)]
             for stage, v in dets.items()}
    doc = {
        "frames": len(ds), "truths": sum(s.n_pos for s in stats["detector"]),
        "format": ds.format, "resize": list(ds.resize) if ds.resize else None,
        "iou_thresholds": list(ious), "operating_score": operating, "small_px": SMALL_PX,
        "units": "sequences" if sequences is not None else "images",
        "sequences": {n: len(u) for n, u in zip(*unit_indices(names), strict=True)},
        "bootstrap": {"replicates": replicates, "seed": seed, "level": CI_LEVEL},
        "weights": str(weights or "shipped"),
        "second_stage_camera": {"diagonal_fov_deg": ds.diagonal_fov_deg or DEFAULT_FOV_DEG,
                                "pitch_deg": ds.pitch_deg},
    }
    for stage, st in stats.items():
        doc[stage] = stage_report(st, names, ious, replicates, seed)
    if head is not None:
        files = wing_files(wing)
        doc["wing_head"]["file"] = files[0] if len(files) == 1 else files
    path = atomic.write_json(out / RESULT_FILE, doc)
    curves = {stage: [(*pr_curve(st, ti), group_metrics(st, np.arange(len(st)), ious)[
        f"ap{iou_tag(iou)}"]) for ti, iou in enumerate(ious)] for stage, st in stats.items()}
    plot_pr(curves, ious, operating, out / PR_FIGURE)
    plot_frames(ds, dets["detector"], operating, out / FRAMES_FIGURE, GRID_FRAMES)
    plot_real_vs_renders(ds, dets["detector"], det, operating, out / SIDE_BY_SIDE_FIGURE,
                         SIDE_BY_SIDE_ROWS, EVAL_SEED)
    return path
