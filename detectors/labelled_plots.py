"""Figures of ``detector eval --images``: pooled precision–recall curves per IoU threshold, a
grid of frames with the labels (white) and the detector's boxes at the operating score (green),
and the same real frames beside our own held-out renders (:func:`plot_real_vs_renders`)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from testbed.io import atomic
from testbed.io.frame_draw import draw_boxes_bgr, write_png

LABEL_BGR = (255, 255, 255)
DETECTION_BGR = (0, 220, 0)
TILE_WIDTH_PX = 480
STAGE_NAMES = {"detector": "detector", "wing_head": "+ second stage"}


def plot_pr(curves: dict, ious: tuple[float, ...], operating: float, path: Path) -> Path:
    """One panel per IoU threshold: the pooled precision–recall curve of each stage of
    ``curves`` (stage → per IoU threshold ``(recall, precision, scores, AP)``), the operating
    score marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(ious), figsize=(4.2 * len(ious), 3.8), squeeze=False)
    for ti, (ax, iou) in enumerate(zip(axes[0], ious, strict=True)):
        for stage, per_iou in curves.items():
            rec, prec, scores, ap = per_iou[ti]
            line, = ax.plot(rec, prec, label=f"{STAGE_NAMES.get(stage, stage)} "
                            f"(AP {0.0 if ap is None else ap:.3f})")
            at = np.flatnonzero(scores >= operating)
            if at.size:
                ax.plot(rec[at[-1]], prec[at[-1]], "o", color=line.get_color())
        ax.set_xlim(0, 1.02)
        ax.set_ylim(0, 1.02)
        ax.set_xlabel("recall")
        ax.set_ylabel("precision")
        ax.set_title(f"IoU ≥ {iou} (dot: score ≥ {operating})")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="lower left")
    return atomic.write_figure(fig, path, dpi=100)


def _draw_tile(rgb: np.ndarray, truth_boxes, boxes, scores, operating: float,
               caption: str) -> np.ndarray:
    """``rgb`` (BGR out) scaled to :data:`TILE_WIDTH_PX` wide with the labels and the
    detections at or above ``operating`` drawn, ``caption`` at the bottom."""
    s = TILE_WIDTH_PX / rgb.shape[1]
    img = cv2.resize(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR),
                     (TILE_WIDTH_PX, round(rgb.shape[0] * s)), interpolation=cv2.INTER_AREA)
    draw_boxes_bgr(img, [(np.asarray(b, float) * s, "") for b in truth_boxes], LABEL_BGR)
    scores = np.asarray(scores, float)
    live = scores >= operating
    draw_boxes_bgr(img, [(b * s, f"{sc:.2f}") for b, sc in
                         zip(np.asarray(boxes, float).reshape(-1, 4)[live], scores[live],
                             strict=True)], DETECTION_BGR)
    cv2.putText(img, caption, (4, img.shape[0] - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                LABEL_BGR, 1, cv2.LINE_AA)
    return img


def _tile(ds, k: int, det, operating: float) -> np.ndarray:
    """Frame ``k`` of ``ds`` as a tile with its boxes drawn."""
    return _draw_tile(ds.image(k), ds.truth(k).boxes, det.boxes, det.scores, operating,
                      ds.stems[k])


def _picks(n_frames: int, n: int) -> np.ndarray:
    return np.unique(np.linspace(0, n_frames - 1, min(n, n_frames)).round().astype(int))


def _grid(tiles: list[np.ndarray], cols: int) -> np.ndarray:
    w = max(t.shape[1] for t in tiles)
    h = max(t.shape[0] for t in tiles)
    tiles = [cv2.copyMakeBorder(t, 0, h - t.shape[0], 0, w - t.shape[1], cv2.BORDER_CONSTANT)
             for t in tiles]
    blank = np.zeros_like(tiles[0])
    tiles = tiles + [blank] * (-len(tiles) % cols)
    return np.vstack([np.hstack(tiles[r:r + cols]) for r in range(0, len(tiles), cols)])


def plot_frames(ds, dets: list, operating: float, path: Path, n: int) -> Path:
    """A grid (3 columns) of ``n`` frames spread evenly over ``ds`` with labels and detections."""
    tiles = [_tile(ds, int(k), dets[k], operating) for k in _picks(len(ds), n)]
    return write_png(path, _grid(tiles, min(3, len(tiles))))


def plot_real_vs_renders(ds, dets: list, detector, operating: float, path: Path, n: int,
                         render_seed: int) -> Path:
    """``n`` rows: a held-out render of generator seed ``render_seed`` (its visible targets
    labelled) on the left, a real frame of ``ds`` on the right, each with ``detector``'s
    boxes at the operating score."""
    from detectors.synth import iter_frames

    rows = []
    reals = _picks(len(ds), n)
    for i, frame in enumerate(iter_frames(len(reals), render_seed)):
        truth = [o.box for o in frame.objects if o.class_id >= 0 and not o.ignore
                 and o.visible_fraction > 0]
        found = detector.detect(frame.image)
        rows.append(_draw_tile(frame.image, truth, [d.box for d in found],
                               [d.score for d in found], operating,
                               f"render {render_seed}/{i}"))
        rows.append(_tile(ds, int(reals[i]), dets[reals[i]], operating))
    return write_png(path, _grid(rows, 2))
