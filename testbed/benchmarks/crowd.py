"""The crowd's cost: wall time per camera frame with 1 and with 8 targets, split by stage.

One random crowd trial per N (the default scenario, 640×480 at 10 Hz, 6 s; 2 s with --quick)
in this process on one core, N = 1 first (the baseline) then N = 8; the stage split comes from
the trial's own timers (render, detect, pipeline = VD features + mapper + pointing + record,
physics, sensors). The rows give the mean number of targets in the frame beside the cost, since
the random paths do not keep every target in view.
"""

from __future__ import annotations

from testbed.benchmarks.registry import BenchContext, BenchRow, register


@register("crowd")
def frame_cost(ctx: BenchContext) -> list[BenchRow]:
    """ms per frame (all stages and each) at N = 1 and N = 8, the ratio, real-time factors."""
    import numpy as np
    import torch

    from detectors.vd_features import RangeModel
    from detectors.yolo.infer import UavDetector
    from testbed.experiments.crowd import CrowdConfig, plan_trials, settings_of
    from testbed.experiments.crowd_scenario import CrowdScenarioConfig
    from testbed.experiments.crowd_trial import STAGES, run_crowd_trial
    from testbed.experiments.replay import calibrate_rssi

    torch.set_num_threads(1)
    detector, range_model = UavDetector.load(), RangeModel.load()
    duration = 2.0 if ctx.quick else 6.0
    rows, base = [], None
    for n in (1, 8):
        cfg = CrowdConfig(trials=1, seed=ctx.seed, workers=1,
                          scenario=CrowdScenarioConfig(targets=n, duration=duration))
        out = run_crowd_trial(plan_trials(cfg)[0], settings_of(cfg),
                              calibrate_rssi(cfg.sensors, cfg.seed), detector, range_model)
        per_frame = 1000 * sum(out.stage_s.values()) / out.frames
        in_view = float(np.mean([e.in_frame.sum() for e in out.epochs]))
        base = base or per_frame
        rows.append(BenchRow("crowd", f"frame_ms_{n}_targets", per_frame, "ms/frame",
                             baseline=base, ratio=per_frame / base,
                             note=f"{in_view:.1f} targets in the frame on average; baseline: "
                                  f"1 target; real-time factor {out.sim_s / out.wall_s:.2f}x",
                             extra={"frames": out.frames, "in_view": in_view,
                                    "realtime_factor": out.sim_s / out.wall_s}))
        for stage in STAGES:
            rows.append(BenchRow("crowd", f"stage_{stage}_ms_{n}_targets",
                                 1000 * out.stage_s[stage] / out.frames, "ms/frame"))
    return rows
