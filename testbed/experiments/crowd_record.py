"""The crowd's rerun recording, ``crowd.rrd``: every detection box labelled with its D-ID.

Through :class:`testbed.io.recorder.Recorder` (one ``sim`` timeline; trial k starts at k·slot s,
``slot`` = the longest trial rounded up, + 1 s, as the replay's):

- ``world/camera`` with its pinhole and, every few frames, the JPEG (with the omni rig:
  ``rig/image``, its six faces side by side, without a pinhole); ``…/image/truth``: the
  true boxes, labelled with the vehicle and its D-ID; ``…/image/mapped``: the detector's boxes,
  each labelled with the D-ID of the track it updated — green when that track is the one paired
  with that D-ID's vehicle, red and marked ``✗ (is tNN)`` / ``✗ (no target)`` when it is not,
  grey for a D-ID not scored at that epoch (its target not yet eligible), ``pNN`` for a track
  without D-ID, ``—`` for a box no track took;
- ``world/targets``: the targets' true positions (labelled, coloured by airframe);
  ``world/tracks``: the mapper's tracks labelled with their D-ID (or P-ID), with their 2σ
  position ellipsoids (``world/tracks/covariance``);
- ``plots/mapping/accuracy``: the epoch's share of eligible targets mapped right.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from testbed.experiments.crowd_metrics import MappingRow
from testbed.experiments.crowd_trial import CrowdOutcome

RIGHT, WRONG, NONE = (40, 220, 90, 255), (255, 60, 40, 255), (170, 170, 170, 255)
AIRFRAME_RGBA = {"m300": (200, 200, 210, 255), "zf_f1200": (40, 40, 40, 255)}


def box_labels(epoch, rows: dict[str, MappingRow]) -> list[tuple[tuple[float, ...], str, tuple]]:
    """(box, label, colour) of each detection of ``epoch``; ``rows``: this epoch's mapping rows
    by D-ID (the eligible targets)."""
    by_det = {tr.vd_index: tr for tr in epoch.tracks if tr.vd_index is not None}
    out = []
    for i, (box, _) in enumerate(epoch.detections):
        tr = by_det.get(i)
        if tr is None:
            out.append((box, "—", NONE))
        elif tr.d_id is None:
            out.append((box, f"p{tr.p_id}", NONE))
        else:
            row = rows.get(tr.d_id)
            if row is None or row.holder != tr.p_id:  # not scored at this epoch
                out.append((box, tr.d_id, NONE))
            elif row.verdict == "correct":
                out.append((box, tr.d_id, RIGHT))
            else:
                where = f"is {row.on}" if row.on else "no target"
                out.append((box, f"{tr.d_id} ✗ ({where})", WRONG))
    return out


def crowd_blueprint(rig: bool):
    """The 3-D world (targets, tracks with their ellipsoids) beside the camera image — the
    gimbal camera's, or the rig's atlas — with its D-ID-labelled boxes, above the mapping
    accuracy over time."""
    import rerun.blueprint as rrb

    image = (rrb.Spatial2DView(name="omni rig (six faces)", origin="rig/image") if rig else
             rrb.Spatial2DView(name="gimbal camera", origin="world/camera/image"))
    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(
                rrb.Spatial3DView(name="world (ENU, m)", origin="world",
                                  background=rrb.BackgroundKind.GradientBright),
                image, column_shares=[2, 3] if rig else [3, 2]),
            rrb.TimeSeriesView(name="mapping accuracy", origin="plots/mapping"),
            row_shares=[4, 1]),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed", play_state="following"),
    )


def write_recording(outcomes: Sequence[CrowdOutcome], scored: Sequence, path: Path,
                    seed: int) -> Path:
    """All trials' epochs into one .rrd (module docstring); ``scored``: the trials'
    :class:`~testbed.experiments.crowd.Scored`, in the same order."""
    import rerun as rr

    from testbed.io.recorder import Recorder

    slot = math.ceil(max(o.sim_s for o in outcomes)) + 1.0
    rig = any(e.K is None for o in outcomes for e in o.epochs[:1])
    with Recorder(path, recording_id=f"dpi-crowd-seed{seed}",
                  blueprint=crowd_blueprint(rig)) as rec:
        for o, s in zip(outcomes, scored, strict=True):
            rows: dict[float, dict[str, MappingRow]] = {}
            for r in s.mapping:
                rows.setdefault(r.t, {})[r.d_id] = r
            colours = [AIRFRAME_RGBA.get(a, NONE) for a in o.airframes]
            for e in o.epochs:
                rec.set_time(o.index * slot + e.t)
                here = rows.get(round(e.t, 6), {})
                truth = [(b, f"{n} {o.d_ids[o.targets.index(n)]}") for b, n in e.truth_boxes]
                if e.K is None:  # a rig: its faces side by side, a 2-D view of their own
                    image = "rig/image"
                    if e.jpeg is not None:
                        rec.rec.log(image, rr.EncodedImage(contents=e.jpeg,
                                                           media_type="image/jpeg"))
                    rec.rec.log(f"{image}/truth", rr.Boxes2D(
                        array=np.array([b for b, _ in truth], float).reshape(-1, 4),
                        array_format=rr.Box2DFormat.XYXY, labels=[lbl for _, lbl in truth],
                        colors=[RIGHT]))
                else:
                    image = "world/camera/image"
                    rec.log_camera(e.cam_position, e.cam_rotation, e.K, None, (), truth)
                    if e.jpeg is not None:
                        rec.log_jpeg(e.jpeg)
                boxes = box_labels(e, here)
                rec.rec.log(f"{image}/mapped", rr.Boxes2D(
                    array=np.array([b for b, _, _ in boxes], float).reshape(-1, 4),
                    array_format=rr.Box2DFormat.XYXY, labels=[lbl for _, lbl, _ in boxes],
                    colors=[c for _, _, c in boxes], show_labels=True))
                rec.rec.log("world/targets", rr.Points3D(
                    e.positions, labels=[f"{n} {d}" for n, d in zip(o.targets, o.d_ids,
                                                                    strict=True)],
                    colors=colours, radii=0.5))
                labels = [tr.d_id or f"p{tr.p_id}" for tr in e.tracks]
                means = np.array([tr.position for tr in e.tracks]).reshape(-1, 3)
                if all(tr.position_cov is not None for tr in e.tracks):
                    rec.log_tracks(labels, means, np.array([tr.position_cov
                                                            for tr in e.tracks]))
                else:
                    rec.log_points("tracks", means, labels=labels, colour=(80, 160, 255, 255),
                                   radius=0.4)
                if here:
                    ok = sum(r.verdict == "correct" for r in here.values()) / len(here)
                    rec.log_scalars({"accuracy": ok}, prefix="plots/mapping")
    return path
