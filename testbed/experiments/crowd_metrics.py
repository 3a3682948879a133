"""Scores of a crowd trial against the truth: tracking (motmetrics, GOSPA) and the D-ID mapping.

Ground truth of an epoch (:func:`truth_sets`): the targets inside the camera's frame — with a
box, or hidden entirely behind a nearer target — at that epoch or within the last
:data:`GRACE_S` s (the mapper keeps a track 1 s after its last detection by design,
``pipeline.tracks.Deleter.max_coast``, so a target that just left the view is still fair to
track). Estimates: every track the mapper reports.

Matching (positions in world ENU, m): a track and a truth are within reach when their distance
is at most ``gate(r) = max(GATE_MIN_M, GATE_FRACTION · r)``, ``r`` the truth's range from the
observer. Why range-relative: the camera's range comes from the box size, whose error grows with
the range (the box-size model's attitude dependence alone is ≈ 9 % median, the replay's results
page), while bearings stay sharp; 15 % of the range keeps ~ 9 in 10 correct tracks in reach out
to the box's far face (75 m → 11 m) and stays below half the crowd's mean spacing (≈ 21 m).

- CLEAR-MOT and identity metrics with motmetrics (``MOTAccumulator``; IDF1, IDSW, MOTA, MOTP in
  m): once with the tracks' P-IDs as hypothesis IDs (the fused tracks' identity), once with their
  D-IDs (what the EC service reads: a track relabelled from one D-ID to another is a switch).
- GOSPA per epoch (:mod:`testbed.experiments.crowd_gospa`, c = :data:`GOSPA_C_M`, p = 2, α = 2).
- Mapping (:func:`mapping_rows`): target d is *eligible* at an epoch when it is in the frame and
  has been in the truth set without a break for at least :data:`SEEN_S` s. It is *seen* (the
  camera sees it, :func:`seen_flags`) when, besides, the detector has boxed it — a detection
  box holds the target's projected centre — at this epoch or within the last
  :data:`GRACE_S` s, and without a gap longer than :data:`GRACE_S` s over the last
  :data:`SEEN_S` s: a target the detector misses for longer than the tracks coast cannot be
  mapped from pixels, whatever the mapper does. The accuracy is reported over both sets. Its
  mapping is
  *correct* when the track holding D-ID d is the one the epoch's optimal assignment (Hungarian,
  within the gate) pairs with d's truth; *wrong* when that track is paired with another target
  or with none; *unmapped* when no track holds d. Mapping accuracy = correct / eligible.
  A wrong mapping's cause, first that applies: ``clutter`` (the holder is on no target: a false
  or stale track), ``occlusion`` (d, or the target the holder is on, was partly or wholly hidden
  by a nearer target within the last :data:`CAUSE_WINDOW_S` s), ``look_alike`` (the holder is on
  a target of d's airframe — same type and colour — whose image came within
  :data:`LOOK_ALIKE_FRACTION` of the image width of d's in that window), ``other``.
- D-ID switches: per target, the times the P-ID holding its D-ID changes between eligible epochs.
  Time to first correct mapping: from the target's first entry in the truth set.
- Ranging: signed range error of the track holding d (from the observer's fix) against the true
  observer–d range, at d's eligible epochs, as the replay's ``dpi`` method.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np
from scipy.optimize import linear_sum_assignment

from testbed.experiments.crowd_gospa import gospa
from testbed.experiments.crowd_stages import CrowdEpoch, TrackRecord
from testbed.experiments.replay import method_stats

GATE_MIN_M = 3.0
GATE_FRACTION = 0.15
GOSPA_C_M = 5.0
GRACE_S = 1.0
SEEN_S = 2.0
CAUSE_WINDOW_S = 2.0
LOOK_ALIKE_FRACTION = 0.075  # 48 px at 640 px across
CAUSES = ("clutter", "occlusion", "look_alike", "other")
VERDICTS = ("correct", "wrong", "unmapped")
MAPPING_COLUMNS = ["trial", "t", "vehicle", "d_id", "airframe", "visible", "occluded",
                   "holder", "on", "verdict", "cause", "range_true", "range_est",
                   "holder_distance", "seen"]
_EPS = 1e-9


def gates(e: CrowdEpoch) -> np.ndarray:
    """Each target's match gate (N,) m at epoch ``e``."""
    r = np.linalg.norm(e.positions - e.observer, axis=1)
    return np.maximum(GATE_MIN_M, GATE_FRACTION * r)


def truth_sets(epochs: Sequence[CrowdEpoch]) -> list[np.ndarray]:
    """Per epoch, which targets (N,) bool are ground truth (module docstring)."""
    out, last = [], None
    for e in epochs:
        if last is None:
            last = np.full(len(e.in_frame), -np.inf)
        last = np.where(e.in_frame, e.t, last)
        out.append(e.t - last <= GRACE_S + _EPS)
    return out


def distances(e: CrowdEpoch, truth: np.ndarray) -> np.ndarray:
    """(|truth|, K) distances (m) from the truth targets ``truth`` (indices) to the epoch's
    tracks, NaN beyond each target's gate (motmetrics' "cannot pair")."""
    pos = np.array([tr.position for tr in e.tracks]).reshape(-1, 3)
    d = np.linalg.norm(e.positions[truth][:, None, :] - pos[None, :, :], axis=2)
    d[d > gates(e)[truth][:, None]] = np.nan
    return d


def associate(e: CrowdEpoch, truth: np.ndarray) -> dict[int, int]:
    """Track index → target index: the optimal one-to-one pairing of the tracks with the truth
    targets ``truth`` (indices) by distance, within the gates."""
    d = distances(e, truth)
    if d.size == 0:
        return {}
    cost = np.where(np.isnan(d), 1e9, d)
    rows, cols = linear_sum_assignment(cost)
    return {int(c): int(truth[r]) for r, c in zip(rows, cols, strict=True)
            if not np.isnan(d[r, c])}


def mot_accumulator(epochs: Sequence[CrowdEpoch], d_ids: Sequence[str], label: str = "p_id"):
    """A motmetrics accumulator of a trial: truth IDs = target index + 1, hypothesis IDs = the
    tracks' P-IDs (``label="p_id"``) or their D-IDs (``"d_id"``: target index + 1 of the D-ID,
    an unmapped track 10⁶ + P-ID)."""
    import motmetrics as mm

    index = {d: i + 1 for i, d in enumerate(d_ids)}
    acc = mm.MOTAccumulator(auto_id=True)
    for e, gt in zip(epochs, truth_sets(epochs), strict=True):
        truth = np.flatnonzero(gt)
        if label == "p_id":
            hyp = [tr.p_id for tr in e.tracks]
        else:
            hyp = [index.get(tr.d_id, 1_000_000 + tr.p_id) for tr in e.tracks]
        acc.update((truth + 1).tolist(), hyp, distances(e, truth))
    return acc


_COUNTS = ("num_", "mostly", "idtp", "idfp", "idfn")
MOT_METRICS = ("idf1", "idp", "idr", "idtp", "idfp", "idfn", "num_switches", "mota", "motp",
               "num_false_positives", "num_misses", "num_objects", "mostly_tracked",
               "num_unique_objects")


def mot_summary(accumulators: Sequence, names: Sequence[str]) -> dict[str, dict]:
    """motmetrics' :data:`MOT_METRICS` per accumulator and ``OVERALL`` (motmetrics' own pooling:
    IDF1 and MOTA from the summed counts)."""
    import motmetrics as mm

    mh = mm.metrics.create()
    df = mh.compute_many(list(accumulators), metrics=list(MOT_METRICS), names=list(names),
                         generate_overall=True)
    out = {}
    for name, row in df.iterrows():
        out[str(name)] = {k: (None if not np.isfinite(float(row[k])) else
                              (int(row[k]) if k.startswith(_COUNTS) else
                               float(row[k]))) for k in MOT_METRICS}
    return out


@dataclasses.dataclass(frozen=True)
class MappingRow:
    """One eligible (epoch, target): the holder's P-ID (-1: none), the target it is on ("" for
    none), the verdict, the cause of a wrong one, ranges (m; NaN without a holder) and the
    holder's distance from the target's true position (m; NaN without a holder)."""

    trial: int
    t: float
    vehicle: str
    d_id: str
    airframe: str
    visible: float
    occluded: bool
    holder: int
    on: str
    verdict: str
    cause: str
    range_true: float
    range_est: float
    holder_distance: float = float("nan")
    seen: bool = True

    def cells(self) -> list:
        return [getattr(self, f.name) for f in dataclasses.fields(self)]


def _holder(tracks: Sequence[TrackRecord], d_id: str) -> int | None:
    """Index of the track holding ``d_id`` (the most hits if several), None if none."""
    held = [i for i, tr in enumerate(tracks) if tr.d_id == d_id]
    return max(held, key=lambda i: tracks[i].hits) if held else None


def _cause(epochs: Sequence[CrowdEpoch], k: int, d: int, on: int | None,
           airframes: Sequence[str], width: int) -> str:
    """Why target ``d``'s mapping is wrong at epoch ``k`` (module docstring)."""
    if on is None:
        return "clutter"
    t = epochs[k].t
    window = [e for e in epochs[:k + 1] if t - e.t <= CAUSE_WINDOW_S + _EPS]
    if any(e.occluded[d] or e.occluded[on] for e in window):
        return "occlusion"
    if airframes[on] == airframes[d]:
        px = [np.linalg.norm(e.pixels[d] - e.pixels[on]) for e in window]
        if np.nanmin(np.array(px, float), initial=np.inf) <= LOOK_ALIKE_FRACTION * width:
            return "look_alike"
    return "other"


def centres_in_boxes(e: CrowdEpoch) -> np.ndarray:
    """(detections, targets) bool: which detection boxes of epoch ``e`` hold which targets'
    projected centres."""
    boxes = np.array([d[0] for d in e.detections], float).reshape(-1, 4)
    u, v = e.pixels[:, 0], e.pixels[:, 1]
    with np.errstate(invalid="ignore"):
        return ((boxes[:, 0:1] <= u) & (u <= boxes[:, 2:3]) & (boxes[:, 1:2] <= v)
                & (v <= boxes[:, 3:4]))


def boxed(e: CrowdEpoch) -> np.ndarray:
    """Which targets (N,) bool a detection box of epoch ``e`` holds the projected centre of."""
    return centres_in_boxes(e).any(axis=0)


def colour_pairs(epochs: Sequence[CrowdEpoch], declared: Sequence[str]) -> list[tuple[str, str]]:
    """(declared, measured) colour of every detection that holds exactly one target's projected
    centre (a merged box says nothing about either colour); ``declared`` per target."""
    pairs = []
    for e in epochs:
        inside = centres_in_boxes(e)
        for i in np.flatnonzero(inside.sum(axis=1) == 1):
            if i < len(e.colours):
                pairs.append((declared[int(np.flatnonzero(inside[i])[0])], e.colours[i]))
    return pairs


def seen_flags(epochs: Sequence[CrowdEpoch]) -> list[np.ndarray]:
    """Per epoch, which targets (N,) bool the camera sees (module docstring): boxed within the
    last :data:`GRACE_S` s, and boxed without a gap longer than that for :data:`SEEN_S` s."""
    out, last, since = [], None, None
    for e in epochs:
        hit = boxed(e)
        if last is None:
            last = np.full(len(hit), -np.inf)
            since = np.full(len(hit), np.nan)
        gap = e.t - last
        since = np.where(hit & ((gap > GRACE_S + _EPS) | np.isnan(since)), e.t, since)
        last = np.where(hit, e.t, last)
        fresh = e.t - last <= GRACE_S + _EPS
        since = np.where(fresh, since, np.nan)
        out.append(fresh & (e.t - since >= SEEN_S - _EPS))
    return out


def mapping_rows(trial: int, epochs: Sequence[CrowdEpoch], targets: Sequence[str],
                 d_ids: Sequence[str], airframes: Sequence[str], width: int
                 ) -> list[MappingRow]:
    """The eligible (epoch, target) pairs of a trial with their verdicts (module docstring)."""
    rows = []
    run_start = np.full(len(targets), np.nan)
    seen = seen_flags(epochs)
    for k, (e, gt) in enumerate(zip(epochs, truth_sets(epochs), strict=True)):
        run_start = np.where(gt, np.where(np.isnan(run_start), e.t, run_start), np.nan)
        eligible = np.flatnonzero(e.in_frame & (e.t - run_start >= SEEN_S - _EPS))
        if not eligible.size:
            continue
        pairs = associate(e, np.flatnonzero(gt))
        for d in eligible:
            h = _holder(e.tracks, d_ids[d])
            true_r = float(np.linalg.norm(e.positions[d] - e.observer))
            on = None if h is None else pairs.get(h)
            if h is None:
                verdict, cause, est, dist = "unmapped", "", float("nan"), float("nan")
            else:
                est = float(np.linalg.norm(e.tracks[h].position - e.own))
                dist = float(np.linalg.norm(e.tracks[h].position - e.positions[d]))
                verdict = "correct" if on == d else "wrong"
                cause = "" if on == d else _cause(epochs, k, int(d), on, airframes, width)
            rows.append(MappingRow(trial, round(e.t, 6), targets[d], d_ids[d], airframes[d],
                                   float(e.visible[d]), bool(e.occluded[d]),
                                   -1 if h is None else e.tracks[h].p_id,
                                   "" if on is None else targets[on], verdict, cause, true_r,
                                   est, dist, bool(seen[k][d])))
    return rows


def first_entries(epochs: Sequence[CrowdEpoch], targets: Sequence[str]) -> dict[str, float]:
    """Per target, the first time it entered the truth set (targets never in it left out)."""
    out: dict[str, float] = {}
    for e, gt in zip(epochs, truth_sets(epochs), strict=True):
        for i in np.flatnonzero(gt):
            out.setdefault(targets[i], e.t)
    return out


def mapping_summary(rows: Sequence[MappingRow], first_seen: Sequence[dict[str, float]]
                    ) -> dict:
    """Mapping accuracy and shares, causes, D-ID switches, time to first correct mapping and
    the ranging error of D-ID-mapped tracks, pooled over the trials' ``rows``;
    ``first_seen``: per trial, :func:`first_entries`."""
    n = len(rows)
    counts = {v: sum(r.verdict == v for r in rows) for v in VERDICTS}
    causes = {c: sum(r.cause == c for r in rows) for c in CAUSES}
    switches, onsets, first_ok = 0, 0, {}
    last: dict[tuple[int, str], MappingRow] = {}
    for r in rows:  # rows are in time order within a trial
        key = (r.trial, r.vehicle)
        prev = last.get(key)
        if r.holder >= 0 and prev is not None and prev.holder >= 0 and prev.holder != r.holder:
            switches += 1
        if r.verdict == "wrong" and (prev is None or prev.verdict != "wrong"):
            onsets += 1
        if r.verdict == "correct":
            first_ok.setdefault(key, r.t)
        last[key] = r
    delays = [t - first_seen[trial][v] for (trial, v), t in first_ok.items()]
    never = len(last) - len(first_ok)
    err = np.array([r.range_est - r.range_true for r in rows if r.holder >= 0])
    ok_err = np.array([r.range_est - r.range_true for r in rows if r.verdict == "correct"])
    n_seen = sum(r.seen for r in rows)
    return {
        "eligible": n,
        "accuracy": counts["correct"] / n if n else None,
        "eligible_seen": n_seen,
        "accuracy_seen": (sum(r.seen and r.verdict == "correct" for r in rows) / n_seen
                          if n_seen else None),
        "wrong_share": counts["wrong"] / n if n else None,
        "unmapped_share": counts["unmapped"] / n if n else None,
        "counts": counts,
        "wrong_causes": causes,
        "did_switches": switches,
        "wrong_onsets": onsets,
        "targets_eligible": len(last),
        "targets_never_correct": never,
        "time_to_first_correct_s": _quantiles(np.array(delays)),
        "range_error_m": {"all_mapped": method_stats(err), "correct": method_stats(ok_err)},
    }


def trial_ratio_ci(num: Sequence[float], den: Sequence[float], level: float = 0.9,
                   seed: int = 0, resamples: int = 4000) -> list[float] | None:
    """Percentile bootstrap CI of the pooled ratio Σnum / Σden over trials, the trials
    resampled whole (each trial is one independent draw of paths and noise; the epochs within a
    trial are not independent); trials with nothing to pool (den 0) are left out. None with
    fewer than 2 such trials."""
    from scipy.stats import bootstrap

    num, den = np.asarray(num, float), np.asarray(den, float)
    num, den = num[den > 0], den[den > 0]
    if num.size < 2:
        return None
    if np.ptp(num / den) == 0:  # every trial gives the same ratio: no spread to resample
        return [float(num[0] / den[0])] * 2
    res = bootstrap((num, den), lambda a, b: a.sum() / b.sum() if b.sum() > 0 else np.nan,
                    paired=True, vectorized=False, confidence_level=level, n_resamples=resamples,
                    method="percentile", random_state=np.random.default_rng(seed))
    lo, hi = res.confidence_interval
    return [float(lo), float(hi)]


def _quantiles(x: np.ndarray) -> dict:
    if x.size == 0:
        return {"p50": None, "p90": None, "max": None, "n": 0}
    return {"p50": float(np.percentile(x, 50)), "p90": float(np.percentile(x, 90)),
            "max": float(x.max()), "n": int(x.size)}


def gospa_rows(trial: int, epochs: Sequence[CrowdEpoch]) -> list[list]:
    """Per epoch: trial, t, GOSPA (m), localisation (m²), missed, false, truths, tracks."""
    rows = []
    for e, gt in zip(epochs, truth_sets(epochs), strict=True):
        est = np.array([tr.position for tr in e.tracks]).reshape(-1, 3)
        g = gospa(e.positions[gt], est, c=GOSPA_C_M, p=2.0, alpha=2.0)
        rows.append([trial, round(e.t, 6), g.distance, g.localisation, g.missed, g.false,
                     int(gt.sum()), len(e.tracks)])
    return rows
