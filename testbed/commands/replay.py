"""``dpi-testbed replay``: the paper's M300/ZF-F1200 experiment end to end (the main job).

The fault options are those of ``swarm`` (:func:`testbed.commands.common.with_fault_options`);
a GNSS outage or clock offset without a D-ID applies to the ZF-F1200, the only beacon sender the
M300 hears. Manoeuvres are refused: the replay's flights are fixed trajectories.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from testbed.commands.common import (
    NO_FAULTS,
    FaultOptions,
    OutputFolder,
    Sensors,
    count_option,
    out_option,
    with_fault_options,
)
from testbed.commands.inputs import (
    check_range_model,
    check_recorded_options,
    check_trajectory,
    check_weights,
    parse_smoothing,
)


@with_fault_options
def replay(
    trials: Annotated[int, count_option("Trials (the paper flew 10).")] = 10,
    seed: Annotated[int, typer.Option(help="Run seed: trial geometry, every noise draw.")] = 0,
    out: Annotated[Path, out_option("Output folder.")] = Path("recordings/replay"),
    camera_hz: Annotated[float, typer.Option(help="Camera frame rate (Hz).")] = 30.0,
    width: Annotated[int, typer.Option(help="Camera image width (px).")] = 640,
    height: Annotated[int, typer.Option(help="Camera image height (px).")] = 480,
    trajectory: Annotated[list[Path] | None, typer.Option(
        exists=True, dir_okay=False,
        help="Replay recorded flights instead: give it twice, the M300's log then the "
             "ZF-F1200's (see --trajectory-format).")] = None,
    trajectory_format: Annotated[str | None, typer.Option(
        help="Recorded logs' format: auto (detected), testbed, airdata, ros_pose or ulog.",
        rich_help_panel="Recorded flights")] = None,
    origin: Annotated[str | None, typer.Option(
        help="World geodetic origin LAT,LON[,ALT] for lat/lon logs (default: the first fix).",
        rich_help_panel="Recorded flights")] = None,
    align: Annotated[str | None, typer.Option(
        help="Put the logs on one clock: start (both from t = 0), utc (absolute time stamps) or "
             "OFFSET s (the second log's τ plays at τ − OFFSET).",
        rich_help_panel="Recorded flights")] = None,
    follow: Annotated[str | None, typer.Option(
        help="flown (the controller flies the shaped log; default) or kinematic (bodies placed "
             "on the recorded path every step).", rich_help_panel="Recorded flights")] = None,
    smoothing: Annotated[str | None, typer.Option(
        help="Trajectory shaping: auto (smoothing spline, λ by GCV; default when flown), none "
             "(exact spline; default when kinematic) or a penalty λ.",
        rich_help_panel="Recorded flights")] = None,
    strict: Annotated[bool | None, typer.Option(
        "--strict", help="Exit 1 when a vehicle's simulated truth strays from its recording "
        "(deviation p95 above the threshold).", rich_help_panel="Recorded flights")] = None,
    rrd: Annotated[bool, typer.Option(help="Write the rerun recording replay.rrd.")] = True,
    workers: Annotated[int, typer.Option(
        min=1, help="Worker processes (one trial each at a time).")] = 2,
    calibration_error: Annotated[bool, typer.Option(
        help="Camera calibration errors (--no-calibration-error: perfect calibration, an "
             "ablation).")] = True,
    sensors: Sensors = None,
    weights: Annotated[Path | None, typer.Option(
        help="Detector weights (default: the shipped model).")] = None,
    range_model: Annotated[Path | None, typer.Option(
        help="Range-from-box model JSON (default: shipped).")] = None,
    faults: FaultOptions = NO_FAULTS,
    mapper: Annotated[list[str] | None, typer.Option(
        help="A track-filter option of every mapper, KEY=VALUE (repeatable), e.g. "
             "vd_angle_error_tau=10, vd_error_consider=true, range_scale_tau=none; the keys "
             "are MapperConfig's.", rich_help_panel="Track filter")] = None,
) -> None:
    """Replay the M300/ZF-F1200 experiment: ranging-error CDFs of AD, VD, radar and DPI."""
    from testbed.experiments.fly_run import PAPER_D_IDS, TARGET
    from testbed.experiments.replay import ReplayConfig, run_replay
    from testbed.sensing.suite import load_sensors_config

    zf = PAPER_D_IDS[TARGET]
    fault_config = faults.config(default_d_id=zf, senders={zf}, unsupported={
        "manoeuvre": "the replay flies fixed trajectories"})
    traj = check_trajectory(trajectory)
    check_recorded_options(traj, {"--trajectory-format": trajectory_format, "--origin": origin,
                                  "--align": align, "--follow": follow,
                                  "--smoothing": smoothing, "--strict": strict})
    recorded = _recorded_options(trajectory_format, origin, align, follow, smoothing)
    check_weights(weights)
    check_range_model(range_model)
    mapper_config = _mapper_config(mapper or [])
    cfg = ReplayConfig(trials=trials, seed=seed, camera_hz=camera_hz, width=width,
                       height=height, record=rrd, workers=workers, trajectory=traj,
                       sensors=load_sensors_config(sensors),
                       calibration_error=calibration_error, faults=fault_config,
                       weights=None if weights is None else str(weights),
                       range_model=None if range_model is None else str(range_model),
                       recorded=recorded, mapper=mapper_config)
    with OutputFolder(out):
        summary = run_replay(cfg, out)
    if strict and not all(f["ok"] for f in (summary.get("fidelity") or {}).values()):
        raise typer.Exit(1)


def _mapper_config(items: list[str]):
    """The mappers' :class:`~pipeline.mapper_config.MapperConfig` from ``--mapper KEY=VALUE``
    items; a bad one is a one-line usage error naming it."""
    from pipeline.errors import InputError
    from pipeline.mapper_config import mapper_config_from_text
    from testbed.experiments.replay_trial import replay_mapper_config

    try:
        return mapper_config_from_text(items, replay_mapper_config())
    except InputError as e:
        raise typer.BadParameter(str(e), param_hint="--mapper") from None


def _recorded_options(fmt: str | None, origin: str | None, align: str | None,
                      follow: str | None, smoothing: str | None):
    """The :class:`~testbed.experiments.recorded_scenario.RecordedOptions` of the command line
    (defaults for what is not given)."""
    from testbed.experiments.recorded_scenario import RecordedOptions
    from testbed.io.geodesy import parse_origin

    follow = follow or "flown"
    return RecordedOptions(follow=follow, smoothing=parse_smoothing(smoothing, follow),
                           fmt=fmt or "auto",
                           origin=None if origin is None else parse_origin(origin),
                           align=align or "start")
