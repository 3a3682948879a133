"""Range-estimator benchmark: CPU cost of the VD features of one detection.

Row (``dpi-testbed bench --only detector_range``):
- ``detector_range.vd_features``: median wall time of :func:`detectors.vd_features.vd_features`
  for one detection on a rendered 640×480 frame with the learned range head (crop, CNN, one
  torch thread); the baseline is the box-size model (same call without the head) in the same
  process, so the ratio is the cost of the learned estimator per detection.
- ``detector_range.vd_features_with_wing_head``: the same call with the shipped second stage
  (:func:`detectors.wing_loader.load_wing`: class, refined box and score); the baseline is the
  call without it (the row above), so the ratio is the second stage's cost per detection.
"""

from __future__ import annotations

from testbed.benchmarks.registry import BenchContext, BenchRow, median_time, register


@register("detector_range")
def vd_features(ctx: BenchContext) -> list[BenchRow]:
    import torch

    from detectors.synth import iter_frames
    from detectors.vd_features import RangeModel
    from detectors.vd_features import vd_features as features
    from detectors.yolo.infer import Detection

    frame = next(f for f in iter_frames(20, ctx.seed + 777) if f.objects)
    o = frame.objects[0]
    box = o.box if o.box[2] > o.box[0] + 2 else (300.0, 200.0, 340.0, 230.0)
    det = Detection(tuple(float(v) for v in box), 0.9, max(o.class_id, 0))
    from detectors.wing_loader import load_wing

    learned = RangeModel.load()
    box_only = learned.box_only()
    wing = load_wing("auto")
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        t = median_time(lambda: features(det, frame.image, frame.K, frame.R_wc, learned),
                        ctx.repeats(200), warmup=5)
        tb = median_time(lambda: features(det, frame.image, frame.K, frame.R_wc, box_only),
                         ctx.repeats(200), warmup=5)
        tw = median_time(lambda: features(det, frame.image, frame.K, frame.R_wc, learned,
                                          wing=wing), ctx.repeats(200), warmup=5)
    finally:
        torch.set_num_threads(old)
    return [
        BenchRow(
            "detector_range", "vd_features_per_detection", t * 1e3, "ms", tb * 1e3, t / tb,
            note=f"estimator {learned.estimator} vs box_size, same process, 1 thread",
            extra={"head_parameters": learned.head.n_parameters() if learned.head else 0},
        ),
        BenchRow(
            "detector_range", "vd_features_with_wing_head", tw * 1e3, "ms", t * 1e3, tw / t,
            note="learned range + the shipped second stage vs learned range alone, same "
                 "process, 1 thread",
            extra={"wing_parameters": wing.n_parameters(),
                   "heads": len(getattr(wing, "heads", [wing]))},
        ),
    ]
