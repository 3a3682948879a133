"""The camera's sensing profile measured on rendered crowds, in the form the EC study reads.

The EC study (:mod:`testbed.swarm.sensing`) renders nothing: its camera is a per-range recall,
a log-normal range error, a Gaussian bearing error, independent false alarms and right labels
with a fixed probability. :func:`measure_profile` measures those quantities on the crowd's
records — the rendered frames, the shipped detector and the VD features the mapper got — and
what the study's model leaves out: how long false alarms persist, how correlated the range
error is from frame to frame, how often targets are occluded and boxes merged.

Matching (per epoch): a detection *holds* a target when its box holds the target's projected
centre (:func:`~testbed.experiments.crowd_metrics.centres_in_boxes`); it is a *single* detection
of that target when it holds exactly one, *merged* when it holds two or more, a *false alarm*
when it holds none and overlaps no truth box.

- ``recall_by_range``: per range bin (the EC study's, m), the share of in-frame, not wholly
  hidden target-epochs some detection holds; ``recall_by_elevation``: the same by the line of
  sight's elevation (below −10°, ±10°, above 10°).
- ``false_positives_per_frame``; ``false_alarm_persistence``: false alarms chained frame to
  frame (a false alarm whose centre lies within :data:`CHAIN_PX` px of one in the previous frame
  continues that chain) — the chains' mean length in frames and the share of false alarms in
  chains of at least 5 frames (0.5 s at 10 Hz, what a tracker confirms).
- ``vd_errors_with_calibration_error``: for single detections, ``range_rel_error_median`` =
  median |r̂/r − 1| and ``bearing_error_deg_median`` = median angle between the measured and the
  true line of sight (from the true camera centre), overall (``all``) and per range bin.
- ``range_error_autocorrelation``: the autocorrelation of ln(r̂/r) at lags of 1, 3, 5 and 10
  frames, over runs of consecutive single detections of one target, each run's mean removed
  (the per-view shape factor), and without removing it (what a filter sees).
- ``class_accuracy``, ``colour_accuracy``: right wing type / colour label among single
  detections.
- ``occlusion_rate``: share of in-frame target-epochs partly or wholly hidden by a nearer
  target; ``merged_box_rate``: share of detections that hold two or more targets.

``CameraPerformance.from_eval`` reads ``recall_by_range``, ``false_positives_per_frame``,
``class_accuracy`` and ``vd_errors_with_calibration_error.all``, so ``dpi-testbed swarm
--detector-eval vd_profile.json`` runs the EC study with the measured camera. A range bin with
no measured target takes the recall of the nearest measured bin and is listed in
``extrapolated_bins``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from detectors.yolo.metrics import iou_matrix
from testbed.experiments.crowd_metrics import centres_in_boxes
from testbed.experiments.crowd_stages import CrowdEpoch

RANGE_BINS_M = ((3.0, 10.0), (10.0, 20.0), (20.0, 40.0), (40.0, 80.0))  # the EC study's
ELEVATION_BINS_DEG = ((-90.0, -10.0), (-10.0, 10.0), (10.0, 90.0))
CHAIN_PX = 20.0
CONFIRM_FRAMES = 5
LAGS = (1, 3, 5, 10)


def _unit(theta: float, phi: float) -> np.ndarray:
    return np.array([np.cos(phi) * np.cos(theta), np.cos(phi) * np.sin(theta), np.sin(phi)])


def _bin(value: float, bins) -> int | None:
    for k, (lo, hi) in enumerate(bins):
        if lo <= value < hi:
            return k
    return None


def _autocorrelation(runs: list[np.ndarray], lag: int, demean: bool) -> float | None:
    num = den = 0.0
    for x in runs:
        if x.size <= lag:
            continue
        y = x - x.mean() if demean else x
        num += float(np.sum(y[:-lag] * y[lag:]))
        den += float(np.sum(y[:-lag] ** 2 + y[lag:] ** 2)) / 2
    return num / den if den > 0 else None


class _Trial:
    """One trial's raw counts and error samples."""

    def __init__(self, epochs: Sequence[CrowdEpoch], kinds: Sequence[str],
                 colours: Sequence[str]):
        n_t = len(kinds)
        self.hit = np.zeros(len(RANGE_BINS_M))
        self.tot = np.zeros(len(RANGE_BINS_M))
        self.hit_el = np.zeros(len(ELEVATION_BINS_DEG))
        self.tot_el = np.zeros(len(ELEVATION_BINS_DEG))
        self.frames = len(epochs)
        self.detections = self.false_alarms = self.merged = 0
        self.in_frame = self.occluded = 0
        self.class_ok = self.colour_ok = self.labelled = 0
        self.rel, self.bearing, self.rel_bin = [], [], []
        self.chains: list[int] = []
        runs: dict[int, list[float]] = {}
        self.runs: list[np.ndarray] = []
        open_chains: list[tuple[np.ndarray, int]] = []
        last_k = np.full(n_t, -2)
        for k, e in enumerate(epochs):
            cam = e.cam_position if e.cam_position is not None else e.observer
            rel = e.positions - cam
            rng = np.linalg.norm(rel, axis=1)
            elev = np.degrees(np.arcsin(np.clip(rel[:, 2] / np.maximum(rng, 1e-9), -1, 1)))
            inside = centres_in_boxes(e)
            held = inside.any(axis=0)
            present = e.in_frame & (e.visible > 0)
            self.in_frame += int(e.in_frame.sum())
            self.occluded += int((e.in_frame & e.occluded).sum())
            for i in np.flatnonzero(present):
                b, be = _bin(rng[i], RANGE_BINS_M), _bin(elev[i], ELEVATION_BINS_DEG)
                if b is not None:
                    self.tot[b] += 1
                    self.hit[b] += held[i]
                if be is not None:
                    self.tot_el[be] += 1
                    self.hit_el[be] += held[i]
            boxes = np.array([d[0] for d in e.detections], float).reshape(-1, 4)
            truth = np.array([b for b, _ in e.truth_boxes], float).reshape(-1, 4)
            overlap = (iou_matrix(boxes, truth).max(axis=1) if truth.size and boxes.size
                       else np.zeros(len(boxes)))
            n_held = inside.sum(axis=1)
            self.detections += len(boxes)
            self.merged += int((n_held >= 2).sum())
            fa = np.flatnonzero((n_held == 0) & (overlap < 0.1))
            self.false_alarms += fa.size
            centres = (boxes[fa, :2] + boxes[fa, 2:]) / 2
            still: list[tuple[np.ndarray, int]] = []
            for c in centres:
                near = [j for j, (p, _) in enumerate(open_chains)
                        if np.linalg.norm(p - c) <= CHAIN_PX]
                if near:
                    j = near[0]
                    still.append((c, open_chains.pop(j)[1] + 1))
                else:
                    still.append((c, 1))
            self.chains += [n for _, n in open_chains]  # ended this frame
            open_chains = still
            for d in np.flatnonzero(n_held == 1):
                i = int(np.flatnonzero(inside[d])[0])
                self.labelled += 1
                self.class_ok += e.detections[d][1] == kinds[i]
                if d < len(e.colours):
                    self.colour_ok += e.colours[d] == colours[i]
                if d >= len(e.measured):
                    continue
                r_hat, theta, phi = e.measured[d]
                err = float(np.log(r_hat / rng[i]))
                self.rel.append(abs(r_hat / rng[i] - 1))
                self.rel_bin.append(_bin(rng[i], RANGE_BINS_M))
                cosang = float(np.clip(_unit(theta, phi) @ rel[i] / rng[i], -1, 1))
                self.bearing.append(np.degrees(np.arccos(cosang)))
                if last_k[i] != k - 1 and i in runs:
                    self.runs.append(np.array(runs.pop(i)))
                runs.setdefault(i, []).append(err)
                last_k[i] = k
        self.chains += [n for _, n in open_chains]
        self.runs += [np.array(v) for v in runs.values()]


def _ratio(num, den) -> float | None:
    return float(num / den) if den else None


def _trial_ci(values: list[tuple[float, float]], seed: int) -> list[float] | None:
    from testbed.experiments.crowd_metrics import trial_ratio_ci

    num = [n for n, _ in values]
    den = [d for _, d in values]
    return trial_ratio_ci(num, den, seed=seed)


def measure_profile(outcomes: Sequence, kinds_of: dict[str, str], colours_of: dict[str, str],
                    camera_hz: float, seed: int = 0) -> dict:
    """The profile (module docstring) of the crowd trial ``outcomes`` (``.epochs``,
    ``.airframes``) at ``camera_hz``; ``kinds_of``/``colours_of``: airframe → wing type /
    declared colour; ``seed``: the bootstrap's."""
    trials = [_Trial(o.epochs, [kinds_of[a] for a in o.airframes],
                     [colours_of[a] for a in o.airframes]) for o in outcomes]
    hit = sum(t.hit for t in trials)
    tot = sum(t.tot for t in trials)
    measured = [k for k in range(len(RANGE_BINS_M)) if tot[k] > 0]
    recall_by_range, extrapolated = [], []
    for k, (lo, hi) in enumerate(RANGE_BINS_M):
        if tot[k] > 0:
            rec = float(hit[k] / tot[k])
        elif measured:
            near = min(measured, key=lambda j: abs(j - k))
            rec = float(hit[near] / tot[near])
            extrapolated.append([lo, hi])
        else:
            rec = None
        recall_by_range.append({
            "range_m": [lo, hi], "recall": rec, "n": int(tot[k]),
            "ci90": _trial_ci([(t.hit[k], t.tot[k]) for t in trials], seed)})
    hit_el, tot_el = sum(t.hit_el for t in trials), sum(t.tot_el for t in trials)
    rel = np.concatenate([np.asarray(t.rel, float) for t in trials])
    bearing = np.concatenate([np.asarray(t.bearing, float) for t in trials])
    bins = np.array([-1 if b is None else b for t in trials for b in t.rel_bin], int)
    by_bin = {f"{lo:g}-{hi:g}": {
        "range_rel_error_median": float(np.median(rel[bins == k])) if (bins == k).any()
        else None,
        "bearing_error_deg_median": float(np.median(bearing[bins == k])) if (bins == k).any()
        else None, "n": int((bins == k).sum())} for k, (lo, hi) in enumerate(RANGE_BINS_M)}
    runs = [r for t in trials for r in t.runs]
    chains = np.array([n for t in trials for n in t.chains], float)
    frames = sum(t.frames for t in trials)
    fa = sum(t.false_alarms for t in trials)
    return {
        "source": "rendered crowd trials: " + ", ".join(f"{o.seed}/{o.index}" for o in outcomes),
        "frames": frames,
        "recall_by_range": recall_by_range,
        "extrapolated_bins": extrapolated,
        "recall_by_elevation": [{"elevation_deg": [lo, hi], "n": int(tot_el[k]),
                                 "recall": _ratio(hit_el[k], tot_el[k])}
                                for k, (lo, hi) in enumerate(ELEVATION_BINS_DEG)],
        "false_positives_per_frame": _ratio(fa, frames),
        "false_positives_ci90": _trial_ci([(t.false_alarms, t.frames) for t in trials], seed),
        "false_alarm_persistence": {
            "chain_px": CHAIN_PX, "chains": int(chains.size),
            "mean_chain_frames": float(chains.mean()) if chains.size else None,
            f"share_in_chains_of_{CONFIRM_FRAMES}_or_more": (
                float(chains[chains >= CONFIRM_FRAMES].sum() / chains.sum())
                if chains.size else None)},
        "vd_errors_with_calibration_error": {
            "all": {"range_rel_error_median": float(np.median(rel)) if rel.size else None,
                    "range_rel_error_p90": float(np.percentile(rel, 90)) if rel.size else None,
                    "bearing_error_deg_median": (float(np.median(bearing)) if bearing.size
                                                 else None),
                    "bearing_error_deg_p90": (float(np.percentile(bearing, 90))
                                              if bearing.size else None),
                    "n": int(rel.size)},
            "by_range_m": by_bin},
        "range_error_autocorrelation": {
            "frame_period_s": 1.0 / camera_hz, "lags_frames": list(LAGS),
            "run_mean_removed": [_autocorrelation(runs, lag, True) for lag in LAGS],
            "raw": [_autocorrelation(runs, lag, False) for lag in LAGS],
            "runs": len(runs)},
        "class_accuracy": _ratio(sum(t.class_ok for t in trials),
                                 sum(t.labelled for t in trials)),
        "colour_accuracy": _ratio(sum(t.colour_ok for t in trials),
                                  sum(t.labelled for t in trials)),
        "occlusion_rate": _ratio(sum(t.occluded for t in trials),
                                 sum(t.in_frame for t in trials)),
        "merged_box_rate": _ratio(sum(t.merged for t in trials),
                                  sum(t.detections for t in trials)),
    }
