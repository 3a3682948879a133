"""The replay's cost: real-time factor and wall time per camera frame, split by stage.

One paper trial (14 simulated seconds, 640×480 at 30 Hz, shipped detector, no recording) in this
process on one core; the stage split comes from the trial's own timers (physics = world stepping,
render = frame synthesis, detect = the detector, sensors = GNSS/beacons/radar/LRF, pipeline = VD
features + the three mappers). ``dpi-testbed replay`` runs two such trials at once on two cores.
"""

from __future__ import annotations

import dataclasses

from testbed.benchmarks.registry import BenchContext, BenchRow, register


@register("replay")
def one_trial(ctx: BenchContext) -> list[BenchRow]:
    """Real-time factor of one trial on one core, and ms per frame of each stage."""
    import torch

    from detectors.vd_features import RangeModel
    from detectors.yolo.infer import UavDetector
    from pipeline.mapper_config import MapperConfig
    from testbed.experiments.replay import calibrate_rssi
    from testbed.experiments.replay_trial import STAGES, TrialSettings, run_trial
    from testbed.sim.trajectories import paper_trial

    torch.set_num_threads(1)
    settings = TrialSettings(camera_hz=10.0 if ctx.quick else 30.0)
    fit = calibrate_rssi(settings.sensors, ctx.seed)
    detector, range_model = UavDetector.load(), RangeModel.load()
    trial = paper_trial(0, ctx.seed)
    # the same trial with the mapper's plain defaults (IMM tracks, no VD range-error state:
    # the replay's mapper before it carried one), then the replay's default
    base = run_trial(trial, dataclasses.replace(settings, mapper=MapperConfig()), fit,
                     detector, range_model)
    gaussian = run_trial(trial, dataclasses.replace(
        settings, mapper=dataclasses.replace(settings.mapper, camera_outlier_dof=None)),
        fit, detector, range_model)
    out = run_trial(trial, settings, fit, detector, range_model)
    frames = round(out.sim_s * settings.camera_hz) + 1
    rows = [BenchRow("replay", "trial_realtime_factor_1_core", out.sim_s / out.wall_s, "x",
                     note=f"{out.sim_s:.0f} sim s in {out.wall_s:.1f} s wall, one process",
                     extra={"camera_hz": settings.camera_hz, "frames": frames})]
    rows.append(BenchRow("replay", "trial_wall_s", out.wall_s, "s", baseline=base.wall_s,
                         ratio=out.wall_s / base.wall_s,
                         note="the replay's mapper (VD range-error state, bearing error "
                              "analysis, Student-t camera points); baseline: the same trial "
                              "with MapperConfig() (no error state)"))
    rows.append(BenchRow("replay", "stage_pipeline_s", out.stage_s["pipeline"], "s",
                         baseline=base.stage_s["pipeline"],
                         ratio=out.stage_s["pipeline"] / base.stage_s["pipeline"],
                         note="VD features + the mappers; baseline: MapperConfig()"))
    rows.append(BenchRow("replay", "stage_pipeline_s_student_t", out.stage_s["pipeline"], "s",
                         baseline=gaussian.stage_s["pipeline"],
                         ratio=out.stage_s["pipeline"] / gaussian.stage_s["pipeline"],
                         note="the replay's mapper; baseline: the same with Gaussian camera "
                              "points (camera_outlier_dof=None)"))
    for stage in STAGES:
        rows.append(BenchRow("replay", f"stage_{stage}_ms_per_frame",
                             1000 * out.stage_s[stage] / frames, "ms/frame"))
    return rows
